"""The kinematic chain as elementary operations, and how to evaluate it with its exact Jacobian.

An :class:`Op` is a rotation about (``"R"``) or a translation along (``"T"``) one axis of the
current frame, or a fixed transform (``"F"``). Its value is ``const + q[joint] + Σ feature·e[k]``:
every error parameter enters exactly one op, linearly, which makes the Jacobian column of a
parameter the screw of its op, ``[ω × (p_end − p_A); ω]`` for a rotation about the unit axis
ω = R_A·u at frame A and ``[R_A·u; 0]`` for a translation — exact, no finite differences.

An :class:`OpChain` is a *trunk* (base → flange) shared by one or more *branches* (the tool
frames: a marker, or several targets). It is evaluated three ways that must agree:

* :meth:`OpChain.evaluate` — many configurations at once (numpy), poses and Jacobians of every
  branch; runs of configuration-independent ops are multiplied out once per parameter vector;
* :meth:`OpChain.single` — one configuration, plain 4×4 numpy, with the Jacobian with respect to
  the joint values (what inverse kinematics needs, fast);
* :meth:`OpChain.scalar` — Drake ``RigidTransform_[T]`` for T ∈ {float, ``AutoDiffXd``,
  ``symbolic.Expression``}, the scalar-generic reference the numpy paths are checked against.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

_PAIRS = [(1, 2), (2, 0), (0, 1)]   # the two columns a rotation about x, y, z mixes
ONE = "one"                         # the feature of a plain parameter (value += e[k])


@dataclasses.dataclass(frozen=True)
class Op:
    kind: str                    # "R" rotation, "T" translation, "F" fixed transform
    axis: int = 0                # 0, 1, 2 = x, y, z of the current frame
    const: float = 0.0           # nominal value (rad or m)
    joint: int = -1              # joint whose value q adds to the op's value, or -1
    params: tuple = ()           # (parameter index, feature) pairs; value += feature · e[index]
    matrix: np.ndarray | None = None  # for "F"

    @property
    def varies(self) -> bool:
        """Whether the op's value depends on the configuration (a joint or a feature of q)."""
        return self.joint >= 0 or any(f != ONE for _, f in self.params)


def fixed(X) -> Op:
    return Op("F", matrix=np.asarray(X, float))


def frame_ops(first: int) -> list[Op]:
    """ΔT = Rx(α)·Ry(β)·Rz(γ)·T(x, y, z) with parameters first … first+5 in order x y z α β γ."""
    return ([Op("R", a, params=((first + 3 + a, ONE),)) for a in range(3)]
            + [Op("T", a, params=((first + a, ONE),)) for a in range(3)])


def elementary(kind: str, axis: int, value: float) -> np.ndarray:
    """One elementary transform as a 4×4 matrix."""
    T = np.eye(4)
    if kind == "T":
        T[axis, 3] = value
        return T
    c, s = math.cos(value), math.sin(value)
    i, j = _PAIRS[axis]
    T[i, i], T[i, j], T[j, i], T[j, j] = c, -s, s, c
    return T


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


def _apply_batch(X: np.ndarray, kind: str, axis: int, value: np.ndarray) -> np.ndarray:
    """X · (elementary op) for a batch: rotation about / translation along ``axis`` by ``value``."""
    out = X.copy()
    if kind == "T":
        out[:, :3, 3] += X[:, :3, axis] * value[:, None]
        return out
    c, s = np.cos(value)[:, None], np.sin(value)[:, None]
    i, j = _PAIRS[axis]
    out[:, :3, i] = c * X[:, :3, i] + s * X[:, :3, j]
    out[:, :3, j] = -s * X[:, :3, i] + c * X[:, :3, j]
    return out


def _segments(ops: Sequence[Op]) -> list[tuple[str, object]]:
    """The ops split into runs of configuration-independent ops ("const", tuple) and single
    ops that depend on the configuration ("vary", op)."""
    segs, run = [], []
    for op in ops:
        if op.varies:
            if run:
                segs.append(("const", tuple(run)))
                run = []
            segs.append(("vary", op))
        else:
            run.append(op)
    if run:
        segs.append(("const", tuple(run)))
    return segs


def _constant_product(run, e: np.ndarray):
    """A constant run's 4×4 product, its parameters, and for each the local axis and origin
    before its op and whether it rotates."""
    C = np.eye(4)
    ks, axes, origins, rots = [], [], [], []
    for op in run:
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
    return (C, ks, np.array(axes).T.reshape(3, -1), np.array(origins).T.reshape(3, -1),
            np.array(rots, bool))


@dataclasses.dataclass
class _State:
    """Batch evaluation state: current frames and, per parameter column, the axis and origin of
    its op (in the root frame), its feature value and whether it rotates."""
    X: np.ndarray
    axis: np.ndarray | None = None
    origin: np.ndarray | None = None
    coef: np.ndarray | None = None
    rot: np.ndarray | None = None

    def copy(self) -> "_State":
        return _State(*(None if a is None else a.copy() for a in dataclasses.astuple(self)))


class OpChain:
    """A trunk of ops shared by ``branches`` (one op list per tool frame); see the module docstring.

    Args:
        trunk: ops from the root frame (the tracker frame M) to the flange.
        branches: for each tool frame, the ops from the flange to it.
        num_parameters: P, the length of the parameter vector ``e``.
    """

    def __init__(self, trunk: Sequence[Op], branches: Sequence[Sequence[Op]], num_parameters: int):
        self.trunk = tuple(trunk)
        self.branches = tuple(tuple(b) for b in branches)
        self.num_parameters = int(num_parameters)
        self._trunk_segs = _segments(self.trunk)
        self._branch_segs = [_segments(b) for b in self.branches]
        self._cache = None   # (e bytes, {id(run): constant product})
        self._plan = None    # BatchPlan, made on the first batched evaluation
        self.features_used = sorted({f for op in self.ops() for _, f in op.params} - {ONE})

    def ops(self):
        """Every op, trunk then branches."""
        yield from self.trunk
        for b in self.branches:
            yield from b

    def _constants(self, e: np.ndarray) -> dict:
        """Constant products for ``e``, cached for the last e (IK and compensation evaluate many
        configurations with one e)."""
        key = e.tobytes()
        if self._cache is None or self._cache[0] != key:
            runs = [s for segs in [self._trunk_segs, *self._branch_segs] for k, s in segs
                    if k == "const"]
            self._cache = (key, {id(r): _constant_product(r, e) for r in runs})
        return self._cache[1]

    # ------------------------------------------------------------------ batch
    def evaluate(self, q: np.ndarray, e: np.ndarray, features: dict, jacobian: bool):
        """Tool frames X (N, K, 4, 4) and, with ``jacobian``, J (N, K, 6, P): rows [position of
        the tool origin; rotation vector in the root frame] per unit change of each parameter.
        ``features`` maps feature names to (N,) values (``"one"`` included). Evaluated by
        :class:`~drake_calib.model.batch_chain.BatchPlan` (few, large numpy operations);
        :meth:`evaluate_reference` is the op-by-op oracle it is tested against."""
        if self._plan is None:
            from drake_calib.model.batch_chain import BatchPlan
            self._plan = BatchPlan(self)
        return self._plan.evaluate(q, e, features, jacobian)

    def evaluate_reference(self, q: np.ndarray, e: np.ndarray, features: dict, jacobian: bool):
        """:meth:`evaluate` op by op (the original implementation, kept as the test oracle)."""
        N, P = len(q), self.num_parameters
        consts = self._constants(e)
        st = _State(np.broadcast_to(np.eye(4), (N, 4, 4)).copy())
        if jacobian:
            st.axis, st.origin = np.zeros((N, P, 3)), np.zeros((N, P, 3))
            st.coef, st.rot = np.ones((N, P)), np.zeros(P, dtype=bool)
        self._run(st, self._trunk_segs, q, e, features, consts)
        Xs, Js = [], []
        for segs in self._branch_segs:
            b = st.copy() if len(self._branch_segs) > 1 else st
            self._run(b, segs, q, e, features, consts)
            Xs.append(b.X)
            if jacobian:
                Js.append(self._screw_jacobian(b))
        X = np.stack(Xs, axis=1)
        return X, (np.stack(Js, axis=1) if jacobian else None)

    @staticmethod
    def _run(st: _State, segs, q, e, features, consts) -> None:
        jac = st.axis is not None
        for kind, seg in segs:
            if kind == "vary":
                op = seg
                value = np.full(len(q), op.const)
                if op.joint >= 0:
                    value = value + q[:, op.joint]
                for k, feat in op.params:
                    value = value + features[feat] * e[k]
                    if jac:
                        st.axis[:, k] = st.X[:, :3, op.axis]
                        st.origin[:, k] = st.X[:, :3, 3]
                        st.coef[:, k] = features[feat]
                        st.rot[k] = op.kind == "R"
                st.X = _apply_batch(st.X, op.kind, op.axis, value)
                continue
            # a run of configuration-independent ops: one constant 4×4, with the local frame
            # before each parameterised op kept for the Jacobian columns
            C, ks, axes, origins, rots = consts[id(seg)]
            if jac and ks:
                st.rot[ks] = rots
                R, p = st.X[:, :3, :3], st.X[:, :3, 3]
                st.axis[:, ks] = np.swapaxes(R @ axes, 1, 2)
                st.origin[:, ks] = p[:, None, :] + np.swapaxes(R @ origins, 1, 2)
            st.X = st.X @ C

    def _screw_jacobian(self, st: _State) -> np.ndarray:
        """(N, 6, P): revolute columns ω × (p_end − o) and ω, prismatic the axis and 0."""
        N, P = st.X.shape[0], self.num_parameters
        p_end = st.X[:, :3, 3]
        JT = np.zeros((N, P, 6))
        r, t = np.flatnonzero(st.rot), np.flatnonzero(~st.rot)
        w = st.axis[:, r]
        d = p_end[:, None, :] - st.origin[:, r]
        JT[:, r, 0] = w[..., 1] * d[..., 2] - w[..., 2] * d[..., 1]
        JT[:, r, 1] = w[..., 2] * d[..., 0] - w[..., 0] * d[..., 2]
        JT[:, r, 2] = w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]
        JT[:, r, 3:] = w
        JT[:, t, :3] = st.axis[:, t]
        if self.features_used:
            JT *= st.coef[..., None]
        return np.ascontiguousarray(np.swapaxes(JT, 1, 2))

    # ------------------------------------------------------------------ one configuration
    def single(self, q: np.ndarray, e: np.ndarray, features: dict | None,
               branch: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """One configuration: tool frame X (4×4) of ``branch`` and the Jacobian (6 × n) of
        [p; φ] with respect to the joint values (columns of joints 0 … max joint index).
        ``features``: feature name → float; only needed when the chain uses features."""
        consts = self._constants(e)
        X = np.eye(4)
        cols = {}
        for kind, seg in [*self._trunk_segs, *self._branch_segs[branch]]:
            if kind == "const":
                X = X @ consts[id(seg)][0]
                continue
            value = seg.const + (q[seg.joint] if seg.joint >= 0 else 0.0)
            for k, feat in seg.params:
                value += e[k] * (1.0 if feat == ONE else features[feat])
            if seg.joint >= 0:
                cols[seg.joint] = (seg.kind, X[:3, seg.axis].copy(), X[:3, 3].copy())
            X = X @ elementary(seg.kind, seg.axis, value)
        J = np.zeros((6, len(q)))
        for j, (kind, w, o) in cols.items():
            if kind == "R":
                J[:3, j], J[3:, j] = np.cross(w, X[:3, 3] - o), w
            else:
                J[:3, j] = w
        return X, J

    def scalar(self, q, e, features: dict | None, T=float, branch: int = 0):
        """Tool frame ``branch`` as a Drake ``RigidTransform_[T]`` for one configuration;
        ``e`` (and ``q``) may hold T values (e.g. from ``InitializeAutoDiff``)."""
        from pydrake.math import RigidTransform_, RotationMatrix_

        RT, RM = RigidTransform_[T], RotationMatrix_[T]
        make_rot = (RM.MakeXRotation, RM.MakeYRotation, RM.MakeZRotation)
        zero = (lambda: T(0.0)) if T is not float else (lambda: 0.0)
        X = RT()
        for op in [*self.trunk, *self.branches[branch]]:
            if op.kind == "F":
                X = X.multiply(RT(op.matrix.astype(object) if T is not float else op.matrix))
                continue
            value = T(op.const) if T is not float else op.const
            if op.joint >= 0:
                value = value + q[op.joint]
            for k, feat in op.params:
                value = value + (e[k] if feat == ONE else features[feat] * e[k])
            if op.kind == "R":
                X = X.multiply(RT(make_rot[op.axis](value), np.array([zero() for _ in range(3)])))
            else:
                p = [zero() for _ in range(3)]
                p[op.axis] = value
                X = X.multiply(RT(np.array(p)))
        return X
