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
from typing import Callable, Sequence

import numpy as np

from drake_calib.model import single_config
from drake_calib.model.chain import Op, apply_batch, constant_segments, frame_ops, split_segments
from drake_calib.model.dh import DHTable
from drake_calib.model.parameters import Parameter, ParameterSet, frame_parameters
from drake_calib.model.poses import (euler_errors, euler_rate_matrix, inv_left_jacobian_so3,
                                     matrix_to_euler, pose_residual)

PARALLEL_TOL = 1e-6  # rad: |α| below this makes two consecutive joint axes "parallel"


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
        ops: list[Op] = [Op("F", matrix=self.X_MB)] + frame_ops(0)
        row_ops: list[list[Op]] = []
        for i in range(n):
            base = len(params)
            names = t.row_names(i)
            params += [Parameter(names[0], "angle", "dh"), Parameter(names[1], "length", "dh"),
                       Parameter(names[2], "length", "dh"), Parameter(names[3], "angle", "dh")]
            rx = Op("R", 0, t.alpha[i], params=((base, "one"),))
            tx = Op("T", 0, t.a[i], params=((base + 1, "one"),))
            tz = Op("T", 2, t.d[i], params=((base + 2, "one"),))
            rz = Op("R", 2, t.theta[i], joint=i, params=((base + 3, "one"),))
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
                ry = Op("R", 1, 0.0, params=((k, "one"),))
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
        ops.append(Op("F", matrix=self.X_ER))
        ops += frame_ops(marker_first)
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
        if getattr(self, "_segs", None) is None:
            self._segs = split_segments(self._ops)
        return self._segs

    def _constant_segments(self, e: np.ndarray) -> dict:
        """:func:`~drake_calib.model.chain.constant_segments`, cached for the last e (IK and
        compensation evaluate many configurations with one e)."""
        key = e.tobytes()
        cached = getattr(self, "_const_cache", None)
        if cached is None or cached[0] != key:
            self._const_cache = cached = (key, constant_segments(self._segments(), e))
        return cached[1]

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
                X = apply_batch(X, op.kind, op.axis, value)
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
        # columns: revolute ω × (p_end − o) and ω; prismatic the axis and 0 (built as (N, P, 6))
        JT = np.zeros((N, P, 6))
        r = np.flatnonzero(col_rot)
        t = np.flatnonzero(~col_rot)
        w = col_axis[:, r]
        d = p_end[:, None, :] - col_origin[:, r]
        JT[:, r, 0] = w[..., 1] * d[..., 2] - w[..., 2] * d[..., 1]
        JT[:, r, 1] = w[..., 2] * d[..., 0] - w[..., 0] * d[..., 2]
        JT[:, r, 2] = w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]
        JT[:, r, 3:] = w
        JT[:, t, :3] = col_axis[:, t]
        if self.compliance_joints or self.harmonic_joints:
            JT *= col_coef[..., None]
        J = np.ascontiguousarray(np.swapaxes(JT, 1, 2))
        if self._scale_index is not None:
            J[:, :3, :] *= s[None, :, None]
            for a, k in enumerate(self._scale_index):
                J[:, a, k] = p_end[:, a]
        return X, J

    def pose_and_joint_jacobian(self, q, e=None) -> tuple[np.ndarray, np.ndarray]:
        """One configuration, fast (for IK): see :func:`single_config.pose_and_joint_jacobian`."""
        return single_config.pose_and_joint_jacobian(self, q, e)

    def pose_scalar(self, q, e, T=float):
        """X_MR as a Drake ``RigidTransform_[T]``: see :func:`single_config.pose_scalar`."""
        return single_config.pose_scalar(self, q, e, T)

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
            J[:, 3:, :] = np.linalg.inv(euler_rate_matrix(angles, seq)) @ J[:, 3:, :]  # inv@ beats solve here
        else:
            raise ValueError(f"rotation residual must be 'log' or 'euler', got {rotation!r}")
        return r, J

    @staticmethod
    def _euler_residual(X, X_meas, seq, meas_angles):
        angles = matrix_to_euler(X[:, :3, :3], seq)
        return euler_errors(X, X_meas, seq, pred_angles=angles, meas_angles=meas_angles), angles
