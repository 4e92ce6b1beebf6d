"""Closed-form rotation conversions for the identification hot path (no scipy ``Rotation``).

* :func:`euler_from_matrix` — Tait–Bryan angles (the six intrinsic sequences ``XYZ`` … and the six
  extrinsic ``xyz`` …) from rotation matrices by ``atan2``; the same angles as scipy's
  ``Rotation.as_euler`` to rounding. Proper Euler sequences (``ZYZ`` …) and rows within 1e-6 of
  gimbal lock are handed to scipy (:func:`drake_calib.model.poses.matrix_to_euler`), so the
  convention at the lock stays scipy's.
* :func:`euler_rates_from_omega` — ``E⁻¹ · J`` for the Euler rate matrix E of
  :func:`drake_calib.model.poses.euler_rate_matrix`, in closed form (no batched inverse).
* :func:`log_so3_fast` — rotation vectors by ``θ = atan2(‖w‖, c)``, ``w = vee(R − Rᵀ)/2``;
  rows near θ = π (cos θ < −0.99, where that loses accuracy) go to scipy.

A test compares every function with the scipy / poses.py path it replaces.
"""
from __future__ import annotations

import functools

import numpy as np

GIMBAL_COS = 1e-6   # |cos(middle angle)| below this: scipy's gimbal-lock convention applies


@functools.lru_cache(maxsize=None)
def _intrinsic(seq: str):
    """(i, j, k, sign, reversed) of a Tait–Bryan sequence as an intrinsic one; None for a
    proper Euler sequence. ``reversed``: extrinsic, angles listed in the opposite order."""
    rev = seq.islower()
    s = seq.upper()[::-1] if rev else seq
    i, j, k = ("XYZ".index(c) for c in s)
    if len({i, j, k}) != 3:
        return None
    sign = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    return i, j, k, sign, rev


def euler_from_matrix(R: np.ndarray, seq: str = "XYZ") -> np.ndarray:
    """Euler angles (N, 3) in rad of rotation matrices R (N, 3, 3) in sequence ``seq`` (scipy's
    notation: upper case intrinsic, lower case extrinsic)."""
    R = np.asarray(R, float)
    spec = _intrinsic(seq)
    if spec is None:
        from drake_calib.model.poses import matrix_to_euler
        return matrix_to_euler(R, seq)
    i, j, k, s, rev = spec
    # R = R_i(a) R_j(b) R_k(c): R[i,k] = s·sin b, R[j,k] = −s·sin a cos b, R[k,k] = cos a cos b,
    # R[i,j] = −s·cos b sin c, R[i,i] = cos b cos c
    cb = np.hypot(R[:, i, i], R[:, i, j])
    out = np.empty((len(R), 3))
    out[:, 0] = np.arctan2(-s * R[:, j, k], R[:, k, k])
    out[:, 1] = np.arctan2(s * R[:, i, k], cb)
    out[:, 2] = np.arctan2(-s * R[:, i, j], R[:, i, i])
    lock = cb < GIMBAL_COS
    if rev:
        out = out[:, ::-1]
    if lock.any():
        from drake_calib.model.poses import matrix_to_euler
        out[lock] = matrix_to_euler(R[lock], seq)
    return out


def euler_rates_from_omega(angles: np.ndarray, seq: str, J: np.ndarray) -> np.ndarray:
    """E(angles)⁻¹ · J for J (N, 3, P) whose rows are angular-velocity components in the fixed
    frame (E as in :func:`drake_calib.model.poses.euler_rate_matrix`); returns (N, 3, P) rows
    of angle rates in the order of ``seq``."""
    spec = _intrinsic(seq)
    if spec is None:
        from drake_calib.model.poses import euler_rate_matrix
        return np.linalg.inv(euler_rate_matrix(angles, seq)) @ J
    i, j, k, s, rev = spec
    a = angles[:, ::-1] if rev else angles
    ca, sa = np.cos(a[:, 0])[:, None], np.sin(a[:, 0])[:, None]
    cb, sb = np.cos(a[:, 1])[:, None], np.sin(a[:, 1])[:, None]
    wi, wj, wk = J[:, i], J[:, j], J[:, k]
    # in the basis (e_i, e_j, e_k): E = [[1, 0, s·sb], [0, ca, −s·sa·cb], [0, s·sa, ca·cb]], so
    # rate_c = (ca·ω_k − s·sa·ω_j) / cb, rate_b = ca·ω_j + s·sa·ω_k, rate_a = ω_i − s·sb·rate_c
    out = np.empty_like(J)
    r0, r1, r2 = (out[:, 2], out[:, 1], out[:, 0]) if rev else (out[:, 0], out[:, 1], out[:, 2])
    tmp = np.empty_like(wi)
    np.multiply(wk, ca / cb, out=r2)
    np.multiply(wj, s * sa / cb, out=tmp)
    r2 -= tmp
    np.multiply(wj, ca, out=r1)
    np.multiply(wk, s * sa, out=tmp)
    r1 += tmp
    np.multiply(r2, s * sb, out=tmp)
    np.subtract(wi, tmp, out=r0)
    return out


def log_so3_fast(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (N, 3) of rotation matrices R (N, 3, 3); the angle lies in [0, π]."""
    R = np.asarray(R, float)
    w = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0],
                        R[:, 1, 0] - R[:, 0, 1]], axis=1)
    c = 0.5 * (R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0)
    sn = np.sqrt(np.sum(w * w, axis=1))
    th = np.arctan2(sn, c)
    small = th < 1e-4
    k = np.where(small, 1.0 + th * th / 6.0, th / np.where(small, 1.0, sn))
    out = k[:, None] * w
    far = c < -0.99
    if far.any():
        from drake_calib.model.poses import log_so3
        out[far] = log_so3(R[far])
    return out


def pose_residual_fast(X_pred: np.ndarray, X_meas: np.ndarray) -> np.ndarray:
    """(N, 6) ``[p_pred − p_meas, log(R_pred R_measᵀ)]`` as
    :func:`drake_calib.model.poses.pose_residual`, without scipy on the common path."""
    dp = X_pred[:, :3, 3] - X_meas[:, :3, 3]
    dR = X_pred[:, :3, :3] @ np.swapaxes(X_meas[:, :3, :3], -1, -2)
    return np.concatenate([dp, log_so3_fast(dR)], axis=-1)
