"""Single-configuration paths of the :class:`~drake_calib.model.kinematic_model.KinematicModel`.

* :func:`pose_scalar` — the chain with Drake's ``RigidTransform_[T]`` for T ∈ {float,
  ``AutoDiffXd``, ``symbolic.Expression``}: the scalar-generic forward kinematics the batched numpy
  path is checked against (AutoDiff gives the same exact Jacobian).
* :func:`pose_and_joint_jacobian` — one configuration, plain 4×4 numpy, with the Jacobian with
  respect to the joint angles: what inverse kinematics needs, fast.
"""
from __future__ import annotations

import numpy as np

from drake_calib.model.chain import elementary


def pose_scalar(model, q, e, T=float):
        """X_MR as a Drake ``RigidTransform_[T]`` for one configuration, T ∈ {float, AutoDiffXd,
        Expression}. ``e`` may hold T values (e.g. from ``InitializeAutoDiff``); ``q`` floats or T."""
        from pydrake.math import RigidTransform_, RotationMatrix_

        RT, RM = RigidTransform_[T], RotationMatrix_[T]
        make_rot = (RM.MakeXRotation, RM.MakeYRotation, RM.MakeZRotation)
        e = np.asarray(e).reshape(-1)
        feats = None
        if any(f != "one" for op in model._ops for _, f in op.params):
            feats = {k: v[0] for k, v in model._features(np.asarray([q], dtype=float)).items()}
        X = RT()
        for op in model._ops:
            if op.kind == "F":
                X = X.multiply(RT(op.matrix.astype(object) if T is not float else op.matrix))
                continue
            value = T(op.const) if T is not float else op.const
            if op.joint >= 0:
                value = value + q[op.joint]
            for k, feat in op.params:
                value = value + (e[k] if feat == "one" else feats[feat] * e[k])
            if op.kind == "R":
                X = X.multiply(RT(make_rot[op.axis](value), np.array([T(0.0)] * 3 if T is not float
                                                                      else np.zeros(3))))
            else:
                p = [T(0.0)] * 3 if T is not float else [0.0] * 3
                p[op.axis] = value
                X = X.multiply(RT(np.array(p)))
        if model._scale_index is not None:
            p = X.translation()
            p = np.array([p[a] * (1.0 + e[k]) for a, k in enumerate(model._scale_index)])
            X = RT(X.rotation(), p)
        return X


def pose_and_joint_jacobian(model, q, e=None) -> tuple[np.ndarray, np.ndarray]:
        """One configuration, fast (for IK): X_MR (4×4) and the spatial Jacobian (6×n) of
        [p_M; φ] with respect to the joint angles. With compliance or harmonic terms the effective
        angle depends on q through them too; the columns then ignore that (small) dependence."""
        q = np.asarray(q, float).reshape(-1)
        e = model.zero() if e is None else np.asarray(e, dtype=float)
        consts = model._constant_segments(e)
        feats = None
        X = np.eye(4)
        axes, origins = [], []
        for kind, seg in model._segments():
            if kind == "const":
                X = X @ consts[id(seg)][0]
                continue
            value = seg.const + (q[seg.joint] if seg.joint >= 0 else 0.0)
            for k, feat in seg.params:
                if feat == "one":
                    value += e[k]
                else:
                    if feats is None:
                        feats = {f: v[0] for f, v in model._features(q[None]).items()}
                    value += feats[feat] * e[k]
            if seg.joint >= 0:
                axes.append(X[:3, seg.axis].copy())
                origins.append(X[:3, 3].copy())
            X = X @ elementary(seg.kind, seg.axis, value)
        if model._scale_index is not None:
            s = 1.0 + e[model._scale_index]
            p_end = X[:3, 3].copy()
            X[:3, 3] = p_end * s
        else:
            s, p_end = np.ones(3), X[:3, 3]
        W = np.array(axes).T
        J = np.vstack([np.cross(W.T, p_end - np.array(origins)).T * s[:, None], W])
        return X, J
