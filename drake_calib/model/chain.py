"""The kinematic chain as a list of elementary operations, and how to multiply them out.

An :class:`Op` is a rotation about (``"R"``) or a translation along (``"T"``) one axis of the
current frame, or a fixed transform (``"F"``). Its value is ``const + q[joint] + Σ feature·e[k]``:
every error parameter enters exactly one op, linearly, which is what makes the screw Jacobian of
:mod:`drake_calib.model.kinematic_model` exact. Runs of ops that do not depend on the
configuration are multiplied out once per parameter vector (:func:`constant_segments`).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

_PAIRS = [(1, 2), (2, 0), (0, 1)]   # the two columns a rotation about x, y, z mixes


@dataclasses.dataclass(frozen=True)
class Op:
    kind: str                    # "R" rotation, "T" translation, "F" fixed transform
    axis: int = 0                # 0, 1, 2 = x, y, z of the current frame
    const: float = 0.0           # nominal value (rad or m)
    joint: int = -1              # joint whose angle q adds to the value, or -1
    params: tuple = ()           # (parameter index, feature) pairs; value += feature · e[index]
    matrix: np.ndarray | None = None  # for "F"


def frame_ops(first: int) -> list[Op]:
    """Rx(α)·Ry(β)·Rz(γ)·T(x, y, z) with parameters first … first+5 in order x y z α β γ."""
    return ([Op("R", a, params=((first + 3 + a, "one"),)) for a in range(3)]
            + [Op("T", a, params=((first + a, "one"),)) for a in range(3)])


def split_segments(ops: list[Op]) -> list[tuple[str, object]]:
    """The op list split into runs of configuration-independent ops ("const", [ops]) and
    single ops that depend on the configuration ("joint", op)."""
    segs, run = [], []
    for op in ops:
        if op.joint >= 0 or any(f != "one" for _, f in op.params):
            if run:
                segs.append(("const", run))
                run = []
            segs.append(("joint", op))
        else:
            run.append(op)
    if run:
        segs.append(("const", run))
    return segs


def constant_segments(segs, e: np.ndarray) -> dict:
    """Per constant run (keyed by id): its 4×4 product, the parameters in it, and for each the
    local axis and origin before its op and whether it rotates."""
    out = {}
    for kind, seg in segs:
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
            right_multiply(C, op.kind, op.axis, value)
        out[id(seg)] = (C, ks, np.array(axes).T.reshape(3, -1), np.array(origins).T.reshape(3, -1),
                        np.array(rots, bool))
    return out


def right_multiply(C: np.ndarray, kind: str, axis: int, value: float) -> None:
    """C ← C · (elementary op), in place, for one 4×4."""
    if kind == "T":
        C[:3, 3] += C[:3, axis] * value
        return
    c, s = math.cos(value), math.sin(value)
    i, j = _PAIRS[axis]
    ci, cj = C[:3, i].copy(), C[:3, j]
    C[:3, i] = c * ci + s * cj
    C[:3, j] = c * cj - s * ci


def elementary(kind: str, axis: int, value: float) -> np.ndarray:
    """One elementary transform as a 4×4 matrix."""
    T = np.eye(4)
    if kind == "T":
        T[axis, 3] = value
        return T
    c, s = np.cos(value), np.sin(value)
    i, j = _PAIRS[axis]
    T[i, i], T[i, j], T[j, i], T[j, j] = c, -s, s, c
    return T


def apply_batch(X: np.ndarray, kind: str, axis: int, value: np.ndarray) -> np.ndarray:
    """X · (elementary op) for a batch: rotation about / translation along ``axis`` by ``value``."""
    if kind == "T":
        X = X.copy()
        X[:, :3, 3] += X[:, :3, axis] * value[:, None]
        return X
    c, s = np.cos(value)[:, None], np.sin(value)[:, None]
    i, j = _PAIRS[axis]
    out = X.copy()
    out[:, :3, i] = c * X[:, :3, i] + s * X[:, :3, j]
    out[:, :3, j] = -s * X[:, :3, i] + c * X[:, :3, j]
    return out
