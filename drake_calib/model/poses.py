"""Rotations and poses: Euler angles, quaternions, rotation vectors, pose residuals, error statistics.

Conventions (stated once, used everywhere):

* A pose is a 4×4 homogeneous matrix ``X_AB`` (frame B in frame A), positions in metres.
* Euler angles use scipy sequence strings: upper case = **intrinsic** (``"XYZ"``: R = Rx(a)·Ry(b)·Rz(c),
  the study's X-Y′-Z″), lower case = **extrinsic** (``"xyz"``: R = Rz(c)·Ry(b)·Rx(a), which is also
  URDF's and Drake's roll-pitch-yaw). Angles are radians.
* Quaternions are **scalar-first** ``(w, x, y, z)``.
* The pose residual of a prediction ``X_pred`` against a measurement ``X_meas`` is
  ``[p_pred − p_meas, log(R_pred · R_measᵀ)]``: position difference and the rotation vector of the
  rotation error expressed in the common (measurement) frame. It never wraps.
"""
from __future__ import annotations

import math

import numpy as np

from drake_calib.errors import InputError


def check_sequence(seq: str) -> str:
    """Validate a scipy Euler sequence string (3 letters, all upper or all lower case)."""
    if not (isinstance(seq, str) and len(seq) == 3 and (seq.isupper() or seq.islower())
            and set(seq.lower()) <= set("xyz") and seq[0].lower() != seq[1].lower()
            and seq[1].lower() != seq[2].lower()):
        raise InputError(f"Euler sequence {seq!r} is not valid: use three of x/y/z, upper case for "
                         "intrinsic (e.g. 'XYZ'), lower case for extrinsic (e.g. 'xyz')")
    return seq


def euler_to_matrix(angles, seq: str = "XYZ") -> np.ndarray:
    """Rotation matrices (…, 3, 3) from Euler angles (…, 3) in rad."""
    return _matrix_from_quat(_quat_from_euler(check_sequence(seq), np.asarray(angles, float)))


def matrix_to_euler(R, seq: str = "XYZ") -> np.ndarray:
    """Euler angles (…, 3) in rad from rotation matrices (…, 3, 3). At gimbal lock the third
    angle is set to zero (scipy's choice; no warning: callers that care, the Euler residual,
    check the distance to the lock themselves: ``pipeline.gimbal_margin_deg``)."""
    seq = check_sequence(seq)
    return _euler_from_quat(_quat_from_matrix(np.asarray(R, float)), seq)


def quat_to_matrix(wxyz) -> np.ndarray:
    """Rotation matrices from scalar-first quaternions (…, 4); normalised first."""
    q = np.asarray(wxyz, float)[..., [1, 2, 3, 0]]
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm == 0):
        raise ValueError("Found zero norm quaternions in `quat`.")
    return _matrix_from_quat(q / norm)


def matrix_to_quat(R) -> np.ndarray:
    """Scalar-first quaternions (…, 4) with w ≥ 0."""
    xyzw = _quat_from_matrix(np.asarray(R, float))
    wxyz = xyzw[..., [3, 0, 1, 2]]
    return np.where(wxyz[..., :1] < 0, -wxyz, wxyz)


def skew(v) -> np.ndarray:
    """[v]× for v of shape (…, 3)."""
    v = np.asarray(v, float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def exp_so3(w) -> np.ndarray:
    """Rotation matrices from rotation vectors (…, 3)."""
    return _matrix_from_quat(_quat_from_rotvec(np.asarray(w, float)))


def log_so3(R) -> np.ndarray:
    """Rotation vectors (…, 3) of rotation matrices; the angle lies in [0, π]."""
    return _rotvec_from_quat(_quat_from_matrix(np.asarray(R, float)))


def inv_left_jacobian_so3(w) -> np.ndarray:
    """J_l⁻¹(w) (…, 3, 3): maps a small left perturbation δφ of exp(w) to the change of log."""
    w = np.asarray(w, float)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    W = skew(w)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    coef = np.where(small, 1.0 / 12.0,
                    1.0 / ths**2 - (1.0 + np.cos(ths)) / (2.0 * ths * np.sin(np.where(small, 1.0, ths))))
    return np.eye(3) - 0.5 * W + coef * (W @ W)


def euler_rate_matrix(angles, seq: str = "XYZ") -> np.ndarray:
    """E (…, 3, 3) with ω = E · d(angles)/dt, ω the angular velocity in the fixed frame, for the
    Euler sequence ``seq`` (intrinsic upper case, extrinsic lower case)."""
    seq = check_sequence(seq)
    a = np.atleast_2d(np.asarray(angles, float))
    axes = [np.eye(3)["xyz".index(c)] for c in seq.lower()]
    if seq.isupper():   # R = R1(a1) R2(a2) R3(a3): ω = u1 ȧ1 + R1 u2 ȧ2 + R1 R2 u3 ȧ3
        R1 = exp_so3(a[:, :1] * axes[0])
        R12 = R1 @ exp_so3(a[:, 1:2] * axes[1])
        cols = [np.broadcast_to(axes[0], a.shape), R1 @ axes[1], R12 @ axes[2]]
    else:               # R = R3(a3) R2(a2) R1(a1): ω = u3 ȧ3 + R3 u2 ȧ2 + R3 R2 u1 ȧ1
        R3 = exp_so3(a[:, 2:3] * axes[2])
        R32 = R3 @ exp_so3(a[:, 1:2] * axes[1])
        cols = [R32 @ axes[0], R3 @ axes[1], np.broadcast_to(axes[2], a.shape)]
    return np.stack(cols, axis=-1)


def make_pose(R, p) -> np.ndarray:
    """4×4 (or …×4×4) homogeneous transforms from rotations and positions."""
    R = np.asarray(R, float)
    p = np.asarray(p, float)
    X = np.zeros(R.shape[:-2] + (4, 4))
    X[..., :3, :3] = R
    X[..., :3, 3] = p
    X[..., 3, 3] = 1.0
    return X


def pose_from_xyz_euler(xyz, angles, seq: str = "XYZ") -> np.ndarray:
    """Poses from positions (…, 3) in m and Euler angles (…, 3) in rad."""
    return make_pose(euler_to_matrix(angles, seq), xyz)


def invert(X) -> np.ndarray:
    """Inverse of homogeneous transforms (…, 4, 4)."""
    X = np.asarray(X, float)
    Rt = np.swapaxes(X[..., :3, :3], -1, -2)
    return make_pose(Rt, -np.einsum("...ij,...j->...i", Rt, X[..., :3, 3]))


def check_rotation(R, where: str, tol: float = 1e-6) -> np.ndarray:
    """Raise InputError unless R is orthonormal with det +1 (to ``tol``)."""
    R = np.asarray(R, float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise InputError(f"{where}: a rotation must be a finite 3×3 matrix")
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > tol or np.linalg.det(R) < 0:
        raise InputError(f"{where}: rotation is not orthonormal with det +1 "
                         f"(|RᵀR − I| = {err:.2g}, det = {np.linalg.det(R):.4f})")
    return R


def pose_residual(X_pred, X_meas) -> np.ndarray:
    """(N, 6) residuals ``[p_pred − p_meas, log(R_pred R_measᵀ)]`` in m and rad."""
    X_pred, X_meas = np.asarray(X_pred, float), np.asarray(X_meas, float)
    dp = X_pred[..., :3, 3] - X_meas[..., :3, 3]
    dR = X_pred[..., :3, :3] @ np.swapaxes(X_meas[..., :3, :3], -1, -2)
    return np.concatenate([dp, log_so3(dR)], axis=-1)


def log_so3_single(R: np.ndarray) -> np.ndarray:
    """Rotation vector of one rotation matrix, without scipy's batch overhead (for IK loops);
    falls back to :func:`log_so3` near θ = π where the closed form loses accuracy."""
    c = (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) * 0.5
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if c < -0.99:
        return log_so3(R)
    theta = math.acos(min(1.0, c))
    k = 0.5 + theta * theta / 12.0 if theta < 1e-4 else 0.5 * theta / math.sin(theta)
    return k * w


def pose_residual_single(X_pred: np.ndarray, X_meas: np.ndarray) -> np.ndarray:
    """:func:`pose_residual` for one pair of 4×4 poses (fast path)."""
    dp = X_pred[:3, 3] - X_meas[:3, 3]
    return np.concatenate([dp, log_so3_single(X_pred[:3, :3] @ X_meas[:3, :3].T)])


def wrap_angle(a) -> np.ndarray:
    """Angles wrapped to [−π, π)."""
    return (np.asarray(a, float) + np.pi) % (2 * np.pi) - np.pi


def euler_errors(X_pred, X_meas, seq: str = "XYZ", *, pred_angles=None,
                 meas_angles=None) -> np.ndarray:
    """(N, 6) per-axis errors as the study tabulates them: position difference (m) and wrapped
    Euler-angle differences (rad) in the sequence ``seq``. The Euler angles of either side may be
    passed in when already known."""
    X_pred, X_meas = np.asarray(X_pred, float), np.asarray(X_meas, float)
    if pred_angles is None:
        pred_angles = matrix_to_euler(X_pred[..., :3, :3], seq)
    if meas_angles is None:
        meas_angles = matrix_to_euler(X_meas[..., :3, :3], seq)
    dp = X_pred[..., :3, 3] - X_meas[..., :3, 3]
    return np.concatenate([dp, wrap_angle(pred_angles - meas_angles)], axis=-1)


def norm_stats(values: np.ndarray) -> dict:
    v = np.asarray(values, float)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
            "max": float(v.max()), "rms": float(np.sqrt(np.mean(v**2)))}


def error_stats(X_pred, X_meas, seq: str = "XYZ") -> dict:
    """The report every command prints, in file units (mm, deg)::

        {"mean_abs": [x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg],
         "position_mm": {"mean", "std", "max", "rms"}, "angle_deg": {...}}

    ``mean_abs`` uses Euler differences in ``seq``; ``angle_deg`` the geodesic angle between rotations.
    """
    e = euler_errors(X_pred, X_meas, seq)
    r = pose_residual(X_pred, X_meas)
    mean_abs = np.concatenate([np.abs(e[:, :3]).mean(0) * 1e3, np.degrees(np.abs(e[:, 3:]).mean(0))])
    return {"mean_abs": [float(v) for v in mean_abs],
            "position_mm": norm_stats(np.linalg.norm(r[:, :3], axis=1) * 1e3),
            "angle_deg": norm_stats(np.degrees(np.linalg.norm(r[:, 3:], axis=1)))}


def nearest_rotations(R: np.ndarray) -> np.ndarray:
    """Matrices (…, 3, 3) that are not orthogonal to 1e-12 replaced by the nearest rotation
    (SVD, as scipy's ``Rotation.from_matrix`` does); the others returned as they are (R itself
    when all are)."""
    ortho = np.all(np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)) <= 1e-12, axis=(-2, -1))
    if np.all(ortho):
        return R
    R = R.copy()
    U, _, Vt = np.linalg.svd(R[~ortho], full_matrices=False)
    R[~ortho] = U @ Vt
    return R


# --- Rotation conversions in numpy (scipy's algorithms, without importing scipy.spatial: its
# package import costs ~0.2 s, a third of a `calibrate` run). scipy's Rotation is the test oracle
# (tests/test_poses.py): the results agree to a few ulp.

def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """(…, 4) unit quaternions, scalar last, of rotation matrices (…, 3, 3); a matrix that is not
    orthogonal to 1e-12 is replaced by the nearest one (SVD) first, as scipy does."""
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"Expected `matrix` to have shape (3, 3) or (N, 3, 3), got {R.shape}")
    bad = np.linalg.det(R) <= 0
    if np.any(bad):
        raise ValueError("Non-positive determinant (left-handed or null coordinate frame) in "
                         "rotation matrix")
    R = nearest_rotations(R)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    choice = np.argmax(np.stack([R[..., 0, 0], R[..., 1, 1], R[..., 2, 2], tr], axis=-1),
                       axis=-1)[..., None]
    cases = [
        [1 - tr + 2 * R[..., 0, 0], R[..., 1, 0] + R[..., 0, 1], R[..., 2, 0] + R[..., 0, 2],
         R[..., 2, 1] - R[..., 1, 2]],
        [R[..., 1, 0] + R[..., 0, 1], 1 - tr + 2 * R[..., 1, 1], R[..., 2, 1] + R[..., 1, 2],
         R[..., 0, 2] - R[..., 2, 0]],
        [R[..., 2, 0] + R[..., 0, 2], R[..., 2, 1] + R[..., 1, 2], 1 - tr + 2 * R[..., 2, 2],
         R[..., 1, 0] - R[..., 0, 1]],
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1],
         1 + tr]]
    quat = np.empty(R.shape[:-2] + (4,))
    for i, c in enumerate(cases):
        quat = np.where(choice == i, np.stack(c, axis=-1), quat)
    return quat / np.linalg.norm(quat, axis=-1, keepdims=True)


def _matrix_from_quat(quat: np.ndarray) -> np.ndarray:
    """(…, 3, 3) rotation matrices of unit quaternions (…, 4), scalar last."""
    x, y, z, w = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return np.stack([x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw),
                     2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw),
                     2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2],
                    axis=-1).reshape(quat.shape[:-1] + (3, 3))


def _compose_quat(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    cross = np.cross(p[..., :3], q[..., :3])
    return np.stack([p[..., 3] * q[..., 0] + q[..., 3] * p[..., 0] + cross[..., 0],
                     p[..., 3] * q[..., 1] + q[..., 3] * p[..., 1] + cross[..., 1],
                     p[..., 3] * q[..., 2] + q[..., 3] * p[..., 2] + cross[..., 2],
                     p[..., 3] * q[..., 3] - p[..., 0] * q[..., 0] - p[..., 1] * q[..., 1]
                     - p[..., 2] * q[..., 2]], axis=-1)


def _quat_from_euler(seq: str, angles: np.ndarray) -> np.ndarray:
    angles = np.atleast_1d(angles)
    if angles.shape[-1] != 3:
        raise ValueError("Expected last dimension of `angles` to match number of sequence axes "
                         f"specified, got {angles.shape[-1]}.")
    intrinsic = seq.isupper()

    def elementary(axis, angle):
        quat = np.zeros(angle.shape + (4,))
        quat[..., 3] = np.cos(angle / 2.0)
        quat[..., axis] = np.sin(angle / 2.0)
        return quat

    axes = ["xyz".index(c) for c in seq.lower()]
    quat = elementary(axes[0], angles[..., 0])
    for i in (1, 2):
        qi = elementary(axes[i], angles[..., i])
        quat = _compose_quat(quat, qi) if intrinsic else _compose_quat(qi, quat)
    return quat


def _euler_from_quat(quat: np.ndarray, seq: str) -> np.ndarray:
    """scipy's ``as_euler`` (Bernardes & Viollet 2022); at gimbal lock the third angle is 0."""
    extrinsic = seq.islower()
    axes = ["xyz".index(c) for c in seq.lower()]
    i, j, k = axes if extrinsic else axes[::-1]
    symmetric = i == k
    k = 3 - i - j if symmetric else k
    sign = (i - j) * (j - k) * (k - i) // 2
    if symmetric:
        a, b, c, d = quat[..., 3], quat[..., i], quat[..., j], quat[..., k] * sign
    else:
        a = quat[..., 3] - quat[..., j]
        b = quat[..., i] + quat[..., k] * sign
        c = quat[..., j] + quat[..., 3]
        d = quat[..., k] * sign - quat[..., i]
    eps = 1e-7
    half_sum, half_diff = _atan2(b, a), _atan2(d, c)
    angles = np.zeros(a.shape + (3,))
    angles[..., 1] = 2 * _atan2(np.hypot(c, d), np.hypot(a, b))
    first, third = (0, 2) if extrinsic else (2, 0)
    case1 = np.abs(angles[..., 1]) <= eps
    case2 = np.abs(angles[..., 1] - np.pi) <= eps
    case0 = ~(case1 | case2)
    angles[..., 0] = np.where(case1, 2 * half_sum, 2 * half_diff * (-1 if extrinsic else 1))
    angles[..., first] = np.where(case0, half_sum - half_diff, angles[..., first])
    a3 = np.where(case0, half_sum + half_diff, angles[..., third])
    if not symmetric:
        a3 = a3 * sign
        angles[..., 1] = angles[..., 1] - np.pi / 2
    angles[..., third] = a3
    return np.where(angles < -np.pi, angles + 2 * np.pi,
                    np.where(angles > np.pi, angles - 2 * np.pi, angles))


def _quat_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    if rotvec.shape[-1] != 3:
        raise ValueError(f"Expected `rot_vec` to have shape (..., 3), got {rotvec.shape}")
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    small = angle <= 1e-3
    angle2 = angle**2
    scale = np.where(small, 0.5 - angle2 / 48 + angle2**2 / 3840,
                     np.sin(angle / 2) / (angle + small))
    return np.concatenate([rotvec * scale, np.cos(angle / 2)], axis=-1)


def _rotvec_from_quat(quat: np.ndarray) -> np.ndarray:
    quat = np.where(quat[..., 3:4] < 0, -quat, quat)        # w ≥ 0: 0 ≤ angle ≤ π
    angle = 2 * _atan2(np.sqrt(quat[..., 0] * quat[..., 0] + quat[..., 1] * quat[..., 1]
                               + quat[..., 2] * quat[..., 2]), quat[..., 3])[..., None]
    small = angle <= 1e-3
    angle2 = angle * angle
    scale = np.where(small, 2 + angle2 / 12 + 7 * angle2 * angle2 / 2880,
                     angle / np.sin(np.where(small, 1.0, angle) / 2))
    return scale * quat[..., :3]


_ATAN2 = np.frompyfunc(math.atan2, 2, 1)


def _atan2(y, x) -> np.ndarray:
    """atan2 of the C library (what scipy's compiled Rotation calls); numpy's own (SIMD)
    arctan2 differs from it in the last bit for ~5 % of arguments, and the fits downstream of
    an Euler angle or a rotation vector amplify such a bit to ~1e-7."""
    return np.asarray(_ATAN2(y, x), dtype=float)
