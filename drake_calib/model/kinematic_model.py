"""The parametric system model ``X_M,tool(q; e)`` of SPEC §2 and its exact Jacobian.

    X_MR = X_MB · ΔT_B(e_B) · chain(q; e_chain) · X_ER · ΔT_R(e_R)

:func:`build_model` is the only way a :class:`KinematicModel` is made: from a
:class:`~drake_calib.model.spec.ModelSpec` (geometry + error terms), the nominal base pose X_MB in
the tracker frame M and a tool (:class:`~drake_calib.model.spec.Marker` or
:class:`~drake_calib.model.spec.Targets`). The parameter vector is ordered base (6), the
geometric term's, the tool's (6 for a marker, 3 per target), then the other terms' in their order
— for the study's UR10 the first 36 are its base, DH and marker errors.

The chain is one :class:`~drake_calib.model.chain.OpChain`: every parameter enters one elementary
op linearly, so the batched numpy path (:meth:`KinematicModel.frames`), the one-configuration path
(:meth:`KinematicModel.pose_and_joint_jacobian`) and the Drake scalar-generic path
(:meth:`KinematicModel.pose_scalar`: float, AutoDiffXd, Expression) evaluate the same list, and
every Jacobian column is exact.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from drake_calib.errors import InputError
from drake_calib.model.chain import OpChain, Op, fixed, frame_ops
from drake_calib.model.geometry import SerialChain
from drake_calib.model.parameters import ParameterSet, frame_parameters
from drake_calib.model.poses import (check_sequence, euler_errors, inv_left_jacobian_so3,
                                     make_pose)
from drake_calib.model.rotations_fast import (euler_from_matrix, euler_rates_from_omega,
                                              pose_residual_fast)
from drake_calib.model.spec import Marker, ModelSpec, Targets
from drake_calib.model.terms import APPLY, GEOMETRIC, ModelBuilder, resolve_terms
from drake_calib.model.transforms import dh_origins, frame_error_transform

REALISABLE = ("base", "dh", "hayati", "joint", "marker", "target")


def build_model(spec: ModelSpec, *, X_MB, tool, geometry: SerialChain | None = None
                ) -> "KinematicModel":
    """The model of ``spec`` seen from a tracker whose frame M holds the base at ``X_MB`` (4×4,
    m), measuring ``tool`` (a Marker or Targets). ``geometry`` stands in for the description
    ``spec.robot`` names when the chain is already at hand (e.g. a DH table made in memory).
    Errors name the term or field at fault."""
    if not isinstance(tool, (Marker, Targets)):
        raise TypeError(f"tool must be a Marker or Targets, got {type(tool).__name__}")
    geometry = spec.geometry() if geometry is None else geometry
    terms = resolve_terms(spec.terms, geometry)
    X_MB = np.array(X_MB, dtype=float)
    X_tool_mass = (tool.X_ER if isinstance(tool, Marker)
                   else make_pose(np.eye(3), tool.p_E.mean(axis=0)))
    b = ModelBuilder(geometry, np.asarray(X_tool_mass, float))
    b.params += frame_parameters("base", "base")
    APPLY[type(terms[0])](terms[0], b)
    branches = _tool_branches(b, tool)
    for term in terms[1:]:
        APPLY[type(term)](term, b)
    trunk = [fixed(X_MB)] + frame_ops(0) + [op for ops in b.joints for op in ops] + b.flange_ops
    return KinematicModel(dataclasses.replace(spec, terms=terms), geometry, X_MB, tool, b,
                          OpChain(trunk, branches, len(b.params)))


def _tool_branches(b: ModelBuilder, tool) -> list[list[Op]]:
    if isinstance(tool, Marker):
        first = len(b.params)
        b.params += frame_parameters("marker", "marker")
        return [[fixed(tool.X_ER)] + frame_ops(first)]
    out = []
    for name, p in zip(tool.names, tool.p_E):
        k = [b.param(f"{name}.{c}", "length", "target") for c in "xyz"]
        out.append([fixed(make_pose(np.eye(3), p))]
                   + [Op("T", a, params=((k[a], "one"),)) for a in range(3)])
    return out


class KinematicModel:
    """The calibration model of one robot, tool and tracker set-up (made by :func:`build_model`).

    Attributes:
        spec: the ModelSpec with its full term list.
        geometry: the robot's nominal :class:`~drake_calib.model.geometry.SerialChain`.
        X_MB: nominal base pose in the tracker frame M (4×4, m).
        tool: the :class:`Marker` or :class:`Targets` the instrument sees.
        parameters: the ordered :class:`ParameterSet` (names, units, groups).
    """

    def __init__(self, spec: ModelSpec, geometry: SerialChain, X_MB: np.ndarray, tool,
                 builder: ModelBuilder, chain: OpChain):
        self.spec, self.geometry, self.X_MB, self.tool = spec, geometry, X_MB, tool
        self.parameters = ParameterSet(tuple(builder.params))
        self.chain = chain
        self._features = tuple(builder.feature_fns)
        self._scale = None if builder.scale_index is None else np.array(builder.scale_index)
        self._style = builder.style
        self._dh_index, self._beta_index = builder.dh_index, dict(builder.beta_index)
        self._frame_index = builder.frame_index

    # ------------------------------------------------------------------ what it is
    @property
    def terms(self) -> list:
        return list(self.spec.terms)

    def has_term(self, cls) -> bool:
        return any(isinstance(t, cls) for t in self.spec.terms)

    @property
    def table(self):
        """The DH table of a DH description (None for a URDF/SDF robot)."""
        return self.geometry.dh

    @property
    def num_joints(self) -> int:
        return self.geometry.num_joints

    @property
    def num_parameters(self) -> int:
        return len(self.parameters)

    @property
    def observation_kind(self) -> str:
        """What the instrument measures of the tool: ``pose`` (a marker) or ``position``."""
        return "pose" if isinstance(self.tool, Marker) else "position"

    @property
    def num_tools(self) -> int:
        return len(self.tool.names)

    @property
    def X_ER(self) -> np.ndarray:
        """The nominal marker pose on the flange (marker tools only)."""
        if not isinstance(self.tool, Marker):
            raise InputError("this model measures target positions: it has no marker pose X_ER")
        return self.tool.X_ER

    @property
    def X_tool(self) -> np.ndarray:
        """(K, 4, 4) nominal tool frames on the flange (targets: flange orientation)."""
        if isinstance(self.tool, Marker):
            return self.tool.X_ER[None]
        return make_pose(np.broadcast_to(np.eye(3), (len(self.tool.p_E), 3, 3)), self.tool.p_E)

    def nominal_values(self) -> np.ndarray:
        """(P,) the nominal value a parameter corrects, where it has one — a DH row's α, a, d,
        θ (SI) — and NaN for every other parameter (frame errors, compliance, …: their nominal
        is zero, the correction is the value)."""
        out = np.full(self.num_parameters, np.nan)
        if self._dh_index is not None:
            out[self._dh_index.reshape(-1)] = self.table.as_rows().reshape(-1)
        return out

    def zero(self) -> np.ndarray:
        return np.zeros(self.num_parameters)

    def with_frames(self, *, X_MB=None, tool=None) -> "KinematicModel":
        """The same spec with another nominal base pose and/or tool."""
        return build_model(self.spec, X_MB=self.X_MB if X_MB is None else X_MB,
                           tool=self.tool if tool is None else tool, geometry=self.geometry)

    def with_terms(self, terms) -> "KinematicModel":
        """The same robot and frames with another term list."""
        return build_model(self.spec.with_terms(terms), X_MB=self.X_MB, tool=self.tool,
                           geometry=self.geometry)

    def geometric_terms_only(self) -> "KinematicModel":
        return self.with_terms([t for t in self.terms if isinstance(t, GEOMETRIC)])

    # ------------------------------------------------------------------ evaluation
    def _check_q(self, q) -> np.ndarray:
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.ndim != 2 or q.shape[1] != self.num_joints:
            raise ValueError(f"q must have {self.num_joints} columns, got {q.shape}")
        return q

    def _check_e(self, e) -> np.ndarray:
        e = self.zero() if e is None else np.asarray(e, dtype=float)
        if e.shape != (self.num_parameters,):
            raise ValueError(f"e must have {self.num_parameters} values, got {e.shape}")
        return e

    def features(self, q) -> dict:
        """Feature values (N,) of configurations q: ``one`` and those the terms use."""
        q = np.atleast_2d(q)
        f = {"one": np.ones(len(q))}
        for fn in self._features:
            f.update(fn(q))
        return f

    def frames(self, q, e=None, jacobian: bool = False):
        """Tool frames X (N, K, 4, 4) in M and, with ``jacobian``, J (N, K, 6, P): a change δe
        moves tool k's origin by J[:, k, :3] δe and rotates it by exp([J[:, k, 3:] δe]×) in M."""
        q, e = self._check_q(q), self._check_e(e)
        X, J = self.chain.evaluate(q, e, self.features(q), jacobian)
        if self._scale is not None:
            s = 1.0 + e[self._scale]
            p = X[..., :3, 3].copy()
            X[..., :3, 3] = p * s
            if jacobian:
                J[..., :3, :] *= s[:, None]
                for a, k in enumerate(self._scale):
                    J[..., a, k] = p[..., a]
        return X, J

    def poses(self, q, e=None) -> np.ndarray:
        """Predicted poses (N, 4, 4) of the first tool (the marker) at configurations q (N, n)."""
        return self.frames(q, e)[0][:, 0]

    def poses_and_jacobian(self, q, e=None) -> tuple[np.ndarray, np.ndarray]:
        """Poses (N, 4, 4) and the exact Jacobian J (N, 6, P) of the first tool (see frames)."""
        X, J = self.frames(q, e, jacobian=True)
        return X[:, 0], J[:, 0]

    def pose_and_joint_jacobian(self, q, e=None, tool: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """One configuration, fast (for IK): tool frame (4×4) and the Jacobian (6 × n) of
        [p_M; φ] with respect to the joint values. With compliance or harmonic terms the
        effective joint value depends on q through them too; the columns ignore that (small)
        dependence."""
        q = np.asarray(q, float).reshape(-1)
        e = self._check_e(e)
        feats = ({k: float(v[0]) for k, v in self.features(q[None]).items()}
                 if self.chain.features_used else None)
        X, J = self.chain.single(q, e, feats, tool)
        if self._scale is not None:
            s = 1.0 + e[self._scale]
            X[:3, 3] *= s
            J[:3] *= s[:, None]
        return X, J

    def pose_scalar(self, q, e, T=float, tool: int = 0):
        """Tool frame as a Drake ``RigidTransform_[T]`` for one configuration, T ∈ {float,
        AutoDiffXd, Expression}; ``e`` may hold T values (e.g. from ``InitializeAutoDiff``)."""
        feats = None
        if self.chain.features_used:
            feats = {k: v[0] for k, v in self.features(np.asarray([q], dtype=float)).items()}
        X = self.chain.scalar(q, np.asarray(e).reshape(-1), feats, T, tool)
        if self._scale is not None:
            from pydrake.math import RigidTransform_
            p = X.translation()
            p = np.array([p[a] * (1.0 + e[k]) for a, k in enumerate(self._scale)])
            X = RigidTransform_[T](X.rotation(), p)
        return X

    # ------------------------------------------------------------------ pose residuals
    def residuals(self, q, X_meas, e=None, rotation: str = "log", seq: str = "XYZ",
                  meas_angles=None) -> np.ndarray:
        """Pose residuals (N, 6) in m and rad. ``rotation="log"``: ``[p_pred − p_meas,
        log(R_pred R_measᵀ)]`` (default, never wraps); ``"euler"``: wrapped Euler-angle
        differences in ``seq`` (the study's formulation; singular at gimbal lock)."""
        X = self.poses(q, e)
        if rotation == "log":
            return pose_residual_fast(X, np.asarray(X_meas, float).reshape(-1, 4, 4))
        if rotation != "euler":
            raise ValueError(f"rotation residual must be 'log' or 'euler', got {rotation!r}")
        return self._euler_residual(X, X_meas, seq, meas_angles)[0]

    def residuals_and_jacobian(self, q, X_meas, e=None, rotation: str = "log",
                               seq: str = "XYZ", meas_angles=None) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (N, 6) (see :meth:`residuals`) and their exact Jacobian (N, 6, P)."""
        X, J = self.poses_and_jacobian(q, e)
        if rotation == "log":
            r = pose_residual_fast(X, np.asarray(X_meas, float).reshape(-1, 4, 4))
            J[:, 3:, :] = inv_left_jacobian_so3(r[:, 3:]) @ J[:, 3:, :]
        elif rotation == "euler":
            r, angles = self._euler_residual(X, X_meas, seq, meas_angles)
            J[:, 3:, :] = euler_rates_from_omega(angles, seq, J[:, 3:, :])
        else:
            raise ValueError(f"rotation residual must be 'log' or 'euler', got {rotation!r}")
        return r, J

    @staticmethod
    def _euler_residual(X, X_meas, seq, meas_angles):
        """Euler residual (N, 6) and the predicted angles (closed form, no scipy Rotation)."""
        X_meas = np.asarray(X_meas, float).reshape(-1, 4, 4)
        angles = euler_from_matrix(X[:, :3, :3], check_sequence(seq))
        if meas_angles is None:
            meas_angles = euler_from_matrix(X_meas[:, :3, :3], seq)
        return euler_errors(X, X_meas, seq, pred_angles=angles, meas_angles=meas_angles), angles

    # ------------------------------------------------------------------ a plant realises it
    def plant_errors(self, e) -> dict:
        """The geometric errors as frame changes a MultibodyPlant can hold, each post-multiplied
        on the nominal pose of a parameter frame: ``base`` (the base weld), ``joints`` (each moving
        joint's parent frame), ``flange`` (the weld to the flange; DH descriptions) and ``tools``
        (each tool weld). 4×4 float or object (AutoDiffXd) arrays. Non-geometric terms cannot be
        realised: they must be zero."""
        e = np.asarray(e).reshape(-1)
        if e.shape != (self.num_parameters,):
            raise ValueError(f"e must have {self.num_parameters} values, got {e.shape}")
        P = self.parameters
        nonzero = [p.name for k, p in enumerate(P.params)
                   if p.group not in REALISABLE and _value(e[k]) != 0.0]
        if nonzero:
            raise ValueError("a plant realises only the geometric parameters; nonzero: "
                             + ", ".join(nonzero))
        n = self.num_joints
        base = frame_error_transform(e[P.group_indices("base")])
        if self._style == "dh":
            beta = np.zeros(n, dtype=e.dtype)
            for row, k in self._beta_index.items():
                beta[row] = e[k]
            nominal = dh_origins(self.table)
            actual = dh_origins(self.table, e[self._dh_index.reshape(-1)], beta=beta)
            joints = [_relative(a, b) for a, b in zip(nominal[:n], actual[:n])]
            flange = _relative(nominal[n], actual[n])
        else:
            joints = [frame_error_transform(e[k]) for k in self._frame_index]
            flange = np.eye(4)
        if isinstance(self.tool, Marker):
            tools = [frame_error_transform(e[P.group_indices("marker")])]
        else:
            k = np.array(P.group_indices("target")).reshape(-1, 3)
            tools = [_translation(e[kk]) for kk in k]
        return {"base": base, "joints": joints, "flange": flange, "tools": tools}


def dh_model(table, X_MB, X_ER, terms=()) -> "KinematicModel":
    """The model of a DH table held in memory (a shipped robot's, or one a test or a study
    varies), with a marker at ``X_ER``: :func:`build_model` with that table's chain."""
    from drake_calib.model.geometry import chain_from_dh
    return build_model(ModelSpec(table.name, None, list(terms)), X_MB=X_MB, tool=Marker(X_ER),
                       geometry=chain_from_dh(table))


def _value(x) -> float:
    return float(x.value()) if hasattr(x, "value") else float(x)


def _relative(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A⁻¹·B for rigid 4×4 transforms (float or object)."""
    Rt = A[:3, :3].T
    out = np.empty((4, 4), dtype=np.result_type(A, B))
    out[:3, :3] = Rt @ B[:3, :3]
    out[:3, 3] = Rt @ (B[:3, 3] - A[:3, 3])
    out[3] = [0.0, 0.0, 0.0, 1.0]
    return out


def _translation(p) -> np.ndarray:
    X = np.eye(4, dtype=np.asarray(p).dtype)
    X[:3, 3] = p
    return X
