"""The parametric system model ``X_MR(q; e)`` of SPEC §2 and its exact Jacobian.

    X_MR = X_MB · ΔT_B(e_B) · Π_i A_i(q_i; p_i + Δp_i) · X_ER · ΔT_R(e_R)

The whole chain is written once as a list of *elementary operations* (a rotation about, or a
translation along, one axis of the current frame, or a fixed transform). Every parameter enters
exactly one operation, linearly in that operation's value, so

* the batched float path (:meth:`KinematicModel.poses`, numpy, many configurations at once) and
* the scalar-generic path (:meth:`KinematicModel.pose_scalar`, Drake ``RigidTransform_[T]`` for
  ``float``, ``AutoDiffXd`` and ``symbolic.Expression``)

evaluate the same list, and the Jacobian column of a parameter is the screw of its operation,
``[v; ω] = [ω × (p_end − p_A); R_A u]`` for a rotation about axis u at frame A and ``[R_A u; 0]``
for a translation — exact, no finite differences (:meth:`KinematicModel.poses_and_jacobian`).

Optional terms beyond the study's 36 (each adds named parameters, see ``parameters.py``):
``hayati`` (a tilt β about y for each joint whose axis is nominally parallel to the previous one),
``compliance_joints`` (effective angle q_i + c_i·τ_i(q), τ = gravity torque from a callable),
``harmonic_joints`` (a_i·sin q_i + b_i·cos q_i) and ``tracker_scale`` (a length scale per tracker
axis, applied to the predicted position in M).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import numpy as np

from drake_calib.model.dh import DHTable
from drake_calib.model.parameters import Parameter, ParameterSet, frame_parameters
from drake_calib.model.poses import (euler_rate_matrix, inv_left_jacobian_so3, matrix_to_euler,
                                     pose_residual, wrap_angle)

_AXES = np.eye(3)
PARALLEL_TOL = 1e-6  # rad: |α| below this makes two consecutive joint axes "parallel"


@dataclasses.dataclass(frozen=True)
class _Op:
    kind: str                    # "R" rotation, "T" translation, "F" fixed transform
    axis: int = 0                # 0, 1, 2 = x, y, z of the current frame
    const: float = 0.0           # nominal value (rad or m)
    joint: int = -1              # joint whose angle q adds to the value, or -1
    params: tuple = ()           # (parameter index, feature) pairs; value += feature · e[index]
    matrix: np.ndarray | None = None  # for "F"


def _frame_ops(first: int) -> list[_Op]:
    """Rx(α)·Ry(β)·Rz(γ)·T(x, y, z) with parameters first … first+5 in order x y z α β γ."""
    return ([_Op("R", a, params=((first + 3 + a, "one"),)) for a in range(3)]
            + [_Op("T", a, params=((first + a, "one"),)) for a in range(3)])


class KinematicModel:
    """The calibration model of one robot, marker and tracker set-up.

    Args:
        table: the robot's nominal DH table.
        X_MB: nominal base pose in the tracker's measurement frame M (4×4, m).
        X_ER: nominal marker pose on the flange E (4×4, m).
        hayati: add a β tilt (about y) to every joint whose axis is nominally parallel to the
            previous joint's axis (UR joints 3 and 4).
        compliance_joints: 1-based joints with a compliance c_i (rad/(N·m)); needs ``gravity_torque``.
        harmonic_joints: 1-based joints with first-harmonic errors hs_i·sin q_i + hc_i·cos q_i.
        tracker_scale: add a scale factor per axis of the tracker (predicted p_M ← (1 + s) ∘ p_M).
        gravity_torque: callable ``q (N, n) -> τ (N, n)`` in N·m (gravity torque at each joint).
    """

    def __init__(self, table: DHTable, X_MB: np.ndarray, X_ER: np.ndarray, *, hayati: bool = False,
                 compliance_joints: Sequence[int] = (), harmonic_joints: Sequence[int] = (),
                 tracker_scale: bool = False,
                 gravity_torque: Callable[[np.ndarray], np.ndarray] | None = None):
        self.table = table
        self.X_MB = np.array(X_MB, dtype=float)
        self.X_ER = np.array(X_ER, dtype=float)
        self.hayati = bool(hayati)
        self.compliance_joints = tuple(int(j) for j in compliance_joints)
        self.harmonic_joints = tuple(int(j) for j in harmonic_joints)
        self.tracker_scale = bool(tracker_scale)
        self.gravity_torque = gravity_torque
        n = table.num_joints
        for j in self.compliance_joints + self.harmonic_joints:
            if not 1 <= j <= n:
                raise ValueError(f"joint {j} is not in 1..{n}")
        if self.compliance_joints and gravity_torque is None:
            raise ValueError("compliance terms need a gravity_torque callable")
        self._build()

    # ------------------------------------------------------------------ construction
    def _build(self):
        t = self.table
        n = t.num_joints
        params: list[Parameter] = frame_parameters("base", "base")
        ops: list[_Op] = [_Op("F", matrix=self.X_MB)] + _frame_ops(0)
        row_ops: list[list[_Op]] = []
        for i in range(n):
            base = len(params)
            names = t.row_names(i)
            params += [Parameter(names[0], "angle", "dh"), Parameter(names[1], "length", "dh"),
                       Parameter(names[2], "length", "dh"), Parameter(names[3], "angle", "dh")]
            rx = _Op("R", 0, t.alpha[i], params=((base, "one"),))
            tx = _Op("T", 0, t.a[i], params=((base + 1, "one"),))
            tz = _Op("T", 2, t.d[i], params=((base + 2, "one"),))
            rz = _Op("R", 2, t.theta[i], joint=i, params=((base + 3, "one"),))
            row_ops.append([rx, tx, rz, tz] if t.convention == "modified" else [rz, tz, tx, rx])
        params += frame_parameters("marker", "marker")
        marker_first = len(params) - 6

        # optional terms, appended after the study's 36 so those keep their indices
        extra: list[Parameter] = []

        def add(p: Parameter) -> int:
            extra.append(p)
            return len(params) + len(extra) - 1

        if self.hayati:
            for i in self.parallel_rows():
                name = (f"beta{i}" if t.convention == "modified" else f"beta{i + 1}")
                k = add(Parameter(name, "angle", "hayati"))
                ry = _Op("R", 1, 0.0, params=((k, "one"),))
                # modified: Rx(α) Ry(β) Tx(a) Rz Tz; standard: Rz Tz Tx Rx(α) Ry(β)
                pos = 1 if t.convention == "modified" else 4
                row_ops[i].insert(pos, ry)
        for j in sorted(set(self.compliance_joints) | set(self.harmonic_joints)):
            i = j - 1
            k_rz = next(k for k, op in enumerate(row_ops[i]) if op.joint == i)
            extra_params = list(row_ops[i][k_rz].params)
            if j in self.compliance_joints:
                extra_params.append((add(Parameter(f"c{j}", "compliance", "compliance")), f"tau{i}"))
            if j in self.harmonic_joints:
                extra_params.append((add(Parameter(f"hs{j}", "angle", "harmonic")), f"sin{i}"))
                extra_params.append((add(Parameter(f"hc{j}", "angle", "harmonic")), f"cos{i}"))
            row_ops[i][k_rz] = dataclasses.replace(row_ops[i][k_rz], params=tuple(extra_params))
        for row in row_ops:
            ops += row
        ops.append(_Op("F", matrix=self.X_ER))
        ops += _frame_ops(marker_first)
        self._scale_index = None
        if self.tracker_scale:
            self._scale_index = [add(Parameter(f"scale_{c}", "scale", "scale")) for c in "xyz"]
        self.parameters = ParameterSet(tuple(params + extra))
        self._ops = ops

    def parallel_rows(self) -> list[int]:
        """0-based rows whose joint axis is nominally parallel to the previous joint's axis."""
        t = self.table
        if t.convention == "modified":
            return [i for i in range(1, t.num_joints) if abs(np.sin(t.alpha[i])) < PARALLEL_TOL]
        return [i for i in range(t.num_joints - 1) if abs(np.sin(t.alpha[i])) < PARALLEL_TOL]

    def replace(self, **kwargs) -> "KinematicModel":
        """A copy with some constructor arguments changed (e.g. ``X_MB=…``, ``hayati=True``)."""
        args = dict(table=self.table, X_MB=self.X_MB, X_ER=self.X_ER, hayati=self.hayati,
                    compliance_joints=self.compliance_joints, harmonic_joints=self.harmonic_joints,
                    tracker_scale=self.tracker_scale, gravity_torque=self.gravity_torque)
        args.update(kwargs)
        return KinematicModel(**args)

    @property
    def num_parameters(self) -> int:
        return len(self.parameters)

    def zero(self) -> np.ndarray:
        return np.zeros(self.num_parameters)

    # ------------------------------------------------------------------ evaluation
    def _features(self, q: np.ndarray) -> dict[str, np.ndarray]:
        f: dict[str, np.ndarray] = {"one": np.ones(len(q))}
        for j in self.harmonic_joints:
            f[f"sin{j - 1}"] = np.sin(q[:, j - 1])
            f[f"cos{j - 1}"] = np.cos(q[:, j - 1])
        if self.compliance_joints:
            tau = np.asarray(self.gravity_torque(q), float)
            for j in self.compliance_joints:
                f[f"tau{j - 1}"] = tau[:, j - 1]
        return f

    def _check_q(self, q) -> np.ndarray:
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.shape[1] != self.table.num_joints:
            raise ValueError(f"q must have {self.table.num_joints} columns, got {q.shape}")
        return q

    def poses(self, q, e=None) -> np.ndarray:
        """Predicted marker poses X_MR (N, 4, 4) for joint angles q (N, n) and errors e (SI)."""
        return self._evaluate(q, e, jacobian=False)[0]

    def poses_and_jacobian(self, q, e=None) -> tuple[np.ndarray, np.ndarray]:
        """Poses (N, 4, 4) and the exact Jacobian J (N, 6, P) of [p_M; φ] where a change δe moves
        the position by J[:, :3] δe and rotates the marker by exp([J[:, 3:] δe]×) (in frame M)."""
        return self._evaluate(q, e, jacobian=True)

    def _segments(self):
        """The op list split into runs of configuration-independent ops and joint ops."""
        if getattr(self, "_segs", None) is None:
            segs, run = [], []
            for op in self._ops:
                if op.joint >= 0 or any(f != "one" for _, f in op.params):
                    if run:
                        segs.append(("const", run))
                        run = []
                    segs.append(("joint", op))
                else:
                    run.append(op)
            if run:
                segs.append(("const", run))
            self._segs = segs
        return self._segs

    def _constant_segments(self, e: np.ndarray) -> dict:
        """Per constant run: its 4×4 product, and for each parameter in it the local axis and
        origin before its op. Depends on e only, so it is cached for the last e (IK and
        compensation evaluate many configurations with one e)."""
        key = e.tobytes()
        cached = getattr(self, "_const_cache", None)
        if cached is not None and cached[0] == key:
            return cached[1]
        out = {}
        for kind, seg in self._segments():
            if kind != "const":
                continue
            C = np.eye(4)
            ks, axes, origins, rots = [], [], [], []
            for op in seg:
                if op.kind == "F":
                    C = C @ op.matrix
                    continue
                value = op.const
                for k, _ in op.params:
                    value += e[k]
                    ks.append(k)
                    axes.append(C[:3, op.axis].copy())
                    origins.append(C[:3, 3].copy())
                    rots.append(op.kind == "R")
                _right_multiply(C, op.kind, op.axis, value)
            out[id(seg)] = (C, ks, np.array(axes).T.reshape(3, -1), np.array(origins).T.reshape(3, -1),
                            np.array(rots, bool))
        self._const_cache = (key, out)
        return out

    def _evaluate(self, q, e, jacobian: bool):
        q = self._check_q(q)
        e = self.zero() if e is None else np.asarray(e, dtype=float)
        if e.shape != (self.num_parameters,):
            raise ValueError(f"e must have {self.num_parameters} values, got {e.shape}")
        N = len(q)
        feats = self._features(q)
        X = np.broadcast_to(np.eye(4), (N, 4, 4)).copy()
        P = self.num_parameters
        if jacobian:
            col_axis = np.zeros((N, P, 3))
            col_origin = np.zeros((N, P, 3))
            col_coef = np.ones((N, P))
            col_rot = np.zeros(P, dtype=bool)
        consts = self._constant_segments(e)
        for kind, seg in self._segments():
            if kind == "joint":
                op = seg
                value = np.full(N, op.const)
                if op.joint >= 0:
                    value = value + q[:, op.joint]
                for k, feat in op.params:
                    value = value + feats[feat] * e[k]
                    if jacobian:
                        col_axis[:, k] = X[:, :3, op.axis]
                        col_origin[:, k] = X[:, :3, 3]
                        col_coef[:, k] = feats[feat]
                        col_rot[k] = op.kind == "R"
                X = _apply(X, op.kind, op.axis, value)
                continue
            # a run of configuration-independent ops: one constant 4×4, with the local frame
            # before each parameterised op kept for the Jacobian columns
            C, ks, axes, origins, rots = consts[id(seg)]
            if jacobian:
                col_rot[ks] = rots
            if jacobian and ks:
                R, p = X[:, :3, :3], X[:, :3, 3]
                col_axis[:, ks] = np.swapaxes(R @ axes, 1, 2)
                col_origin[:, ks] = p[:, None, :] + np.swapaxes(R @ origins, 1, 2)
            X = X @ C
        if self._scale_index is not None:
            s = 1.0 + e[self._scale_index]
            p_end = X[:, :3, 3].copy()
            X[:, :3, 3] = p_end * s
        if not jacobian:
            return X, None
        p_end = X[:, :3, 3] if self._scale_index is None else p_end
        J = np.empty((N, 6, P))
        lin = np.where(col_rot[None, :, None],
                       np.cross(col_axis, p_end[:, None, :] - col_origin), col_axis)
        J[:, :3, :] = np.swapaxes(lin * col_coef[..., None], 1, 2)
        J[:, 3:, :] = np.swapaxes(np.where(col_rot[None, :, None], col_axis, 0.0)
                                  * col_coef[..., None], 1, 2)
        if self._scale_index is not None:
            J[:, :3, :] *= s[None, :, None]
            for a, k in enumerate(self._scale_index):
                J[:, a, k] = p_end[:, a]
        return X, J

    def pose_and_joint_jacobian(self, q, e=None) -> tuple[np.ndarray, np.ndarray]:
        """One configuration, fast (for IK): X_MR (4×4) and the spatial Jacobian (6×n) of
        [p_M; φ] with respect to the joint angles. With compliance or harmonic terms the effective
        angle depends on q through them too; the columns then ignore that (small) dependence."""
        q = np.asarray(q, float).reshape(-1)
        e = self.zero() if e is None else np.asarray(e, dtype=float)
        consts = self._constant_segments(e)
        feats = None
        X = np.eye(4)
        axes, origins = [], []
        for kind, seg in self._segments():
            if kind == "const":
                X = X @ consts[id(seg)][0]
                continue
            value = seg.const + (q[seg.joint] if seg.joint >= 0 else 0.0)
            for k, feat in seg.params:
                if feat == "one":
                    value += e[k]
                else:
                    if feats is None:
                        feats = {f: v[0] for f, v in self._features(q[None]).items()}
                    value += feats[feat] * e[k]
            if seg.joint >= 0:
                axes.append(X[:3, seg.axis].copy())
                origins.append(X[:3, 3].copy())
            X = X @ _elementary(seg.kind, seg.axis, value)
        if self._scale_index is not None:
            s = 1.0 + e[self._scale_index]
            p_end = X[:3, 3].copy()
            X[:3, 3] = p_end * s
        else:
            s, p_end = np.ones(3), X[:3, 3]
        W = np.array(axes).T
        J = np.vstack([np.cross(W.T, p_end - np.array(origins)).T * s[:, None], W])
        return X, J

    def residuals(self, q, X_meas, e=None, rotation: str = "log", seq: str = "XYZ",
                  meas_angles=None) -> np.ndarray:
        """Pose residuals (N, 6) in m and rad. ``rotation="log"``: ``[p_pred − p_meas,
        log(R_pred R_measᵀ)]`` (default, never wraps); ``"euler"``: wrapped Euler-angle
        differences in ``seq`` (the study's formulation; singular at gimbal lock).
        ``meas_angles``: the measured poses' Euler angles, if already known."""
        X = self.poses(q, e)
        if rotation == "log":
            return pose_residual(X, X_meas)
        return self._euler_residual(X, X_meas, seq, meas_angles)[0]

    def residuals_and_jacobian(self, q, X_meas, e=None, rotation: str = "log",
                               seq: str = "XYZ", meas_angles=None) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (N, 6) (see :meth:`residuals`) and their exact Jacobian (N, 6, P)."""
        X, J = self.poses_and_jacobian(q, e)
        J = J.copy()
        if rotation == "log":
            r = pose_residual(X, X_meas)
            J[:, 3:, :] = inv_left_jacobian_so3(r[:, 3:]) @ J[:, 3:, :]
        elif rotation == "euler":
            r, angles = self._euler_residual(X, X_meas, seq, meas_angles)
            J[:, 3:, :] = np.linalg.solve(euler_rate_matrix(angles, seq), J[:, 3:, :])
        else:
            raise ValueError(f"rotation residual must be 'log' or 'euler', got {rotation!r}")
        return r, J

    @staticmethod
    def _euler_residual(X, X_meas, seq, meas_angles):
        angles = matrix_to_euler(X[:, :3, :3], seq)
        if meas_angles is None:
            meas_angles = matrix_to_euler(np.asarray(X_meas)[:, :3, :3], seq)
        dp = X[:, :3, 3] - np.asarray(X_meas)[:, :3, 3]
        return np.concatenate([dp, wrap_angle(angles - meas_angles)], axis=1), angles

    # ------------------------------------------------------------------ scalar-generic path
    def pose_scalar(self, q, e, T=float):
        """X_MR as a Drake ``RigidTransform_[T]`` for one configuration, T ∈ {float, AutoDiffXd,
        Expression}. ``e`` may hold T values (e.g. from ``InitializeAutoDiff``); ``q`` floats or T."""
        from pydrake.math import RigidTransform_, RotationMatrix_

        RT, RM = RigidTransform_[T], RotationMatrix_[T]
        make_rot = (RM.MakeXRotation, RM.MakeYRotation, RM.MakeZRotation)
        e = np.asarray(e).reshape(-1)
        feats = None
        if any(f != "one" for op in self._ops for _, f in op.params):
            feats = {k: v[0] for k, v in self._features(np.asarray([q], dtype=float)).items()}
        X = RT()
        for op in self._ops:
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
        if self._scale_index is not None:
            p = X.translation()
            p = np.array([p[a] * (1.0 + e[k]) for a, k in enumerate(self._scale_index)])
            X = RT(X.rotation(), p)
        return X


def _right_multiply(C: np.ndarray, kind: str, axis: int, value: float) -> None:
    """C ← C · (elementary op), in place, for one 4×4."""
    if kind == "T":
        C[:3, 3] += C[:3, axis] * value
        return
    c, s = math.cos(value), math.sin(value)
    i, j = _PAIRS[axis]
    ci, cj = C[:3, i].copy(), C[:3, j]
    C[:3, i] = c * ci + s * cj
    C[:3, j] = c * cj - s * ci


_PAIRS = [(1, 2), (2, 0), (0, 1)]


def _elementary(kind: str, axis: int, value: float) -> np.ndarray:
    """One elementary transform as a 4×4 matrix."""
    T = np.eye(4)
    if kind == "T":
        T[axis, 3] = value
        return T
    c, s = np.cos(value), np.sin(value)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    T[i, i], T[i, j], T[j, i], T[j, j] = c, -s, s, c
    return T


def _apply(X: np.ndarray, kind: str, axis: int, value: np.ndarray) -> np.ndarray:
    """X · (elementary op) for a batch: rotation about / translation along ``axis`` by ``value``."""
    if kind == "T":
        X = X.copy()
        X[:, :3, 3] += X[:, :3, axis] * value[:, None]
        return X
    c, s = np.cos(value)[:, None], np.sin(value)[:, None]
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out = X.copy()
    out[:, :3, i] = c * X[:, :3, i] + s * X[:, :3, j]
    out[:, :3, j] = -s * X[:, :3, i] + c * X[:, :3, j]
    return out
