"""Rotations: Euler/quaternion/rotation-vector round trips, residuals that never wrap, statistics."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from drake_calib.errors import InputError
from drake_calib.model import poses

angles = st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3)
SEQS = ["XYZ", "xyz", "ZYX", "zyx", "ZYZ"]


@pytest.mark.filterwarnings("ignore:Gimbal lock")
@settings(max_examples=60, deadline=None)
@given(a=angles, seq=st.sampled_from(SEQS))
def test_euler_round_trip(a, seq):
    R = poses.euler_to_matrix(a, seq)
    R2 = poses.euler_to_matrix(poses.matrix_to_euler(R, seq), seq)
    # within 1e-7 rad of gimbal lock scipy sets the third angle to 0 and keeps the middle one:
    # exact only to O(middle angle) there (hypothesis found ZYZ [0, 1e-9, 2]: 2e-9)
    assert np.allclose(R, R2, atol=1e-6)
    middle = poses.matrix_to_euler(R, seq)[1]
    if (abs(np.sin(middle)) if seq == "ZYZ" else abs(np.cos(middle))) > 1e-6:   # away from it
        assert np.allclose(R, R2, atol=1e-9)


def test_intrinsic_xyz_is_rx_ry_rz():
    a, b, c = 0.3, -0.7, 1.1
    Rx = Rotation.from_euler("x", a).as_matrix()
    Ry = Rotation.from_euler("y", b).as_matrix()
    Rz = Rotation.from_euler("z", c).as_matrix()
    assert np.allclose(poses.euler_to_matrix([a, b, c], "XYZ"), Rx @ Ry @ Rz)
    assert np.allclose(poses.euler_to_matrix([a, b, c], "xyz"), Rz @ Ry @ Rx)


@settings(max_examples=60, deadline=None)
@given(a=angles)
def test_quaternion_scalar_first_round_trip(a):
    R = poses.euler_to_matrix(a, "XYZ")
    q = poses.matrix_to_quat(R)
    assert q[0] >= 0 and np.isclose(np.linalg.norm(q), 1.0)
    assert np.allclose(poses.quat_to_matrix(q), R, atol=1e-12)
    assert np.allclose(poses.quat_to_matrix(-q), R, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(w=st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3))
def test_rotation_vector_round_trip(w):
    assert np.allclose(poses.log_so3(poses.exp_so3(w)), w, atol=1e-9)


def test_residual_does_not_wrap_near_pi():
    """Euler angles of 179.99° and −179.99° are 0.02° apart, and so is the residual."""
    X1 = poses.pose_from_xyz_euler([0, 0, 0], np.radians([179.99, 0, 0]), "XYZ")
    X2 = poses.pose_from_xyz_euler([0, 0, 0], np.radians([-179.99, 0, 0]), "XYZ")
    r = poses.pose_residual(X1[None], X2[None])[0]
    assert np.isclose(np.degrees(np.linalg.norm(r[3:])), 0.02, atol=1e-9)
    e = poses.euler_errors(X1[None], X2[None], "XYZ")[0]
    assert np.isclose(abs(np.degrees(e[3])), 0.02, atol=1e-9)


def test_inverse_left_jacobian_matches_log_perturbation():
    rng = np.random.default_rng(0)
    w = rng.normal(size=3)
    d = 1e-7 * rng.normal(size=3)
    lhs = poses.log_so3(poses.exp_so3(d) @ poses.exp_so3(w)) - w
    assert np.allclose(lhs, poses.inv_left_jacobian_so3(w) @ d, atol=1e-12)


@pytest.mark.parametrize("seq", SEQS[:4])
def test_euler_rate_matrix(seq):
    rng = np.random.default_rng(1)
    a = rng.uniform(-1, 1, 3)
    da = 1e-7 * rng.normal(size=3)
    R0, R1 = poses.euler_to_matrix(a, seq), poses.euler_to_matrix(a + da, seq)
    omega = poses.log_so3(R1 @ R0.T)
    assert np.allclose(poses.euler_rate_matrix(a, seq)[0] @ da, omega, atol=1e-12)


def test_error_stats_units_and_keys():
    X = np.tile(np.eye(4), (3, 1, 1))
    Y = X.copy()
    Y[:, 0, 3] += 1e-3  # 1 mm in x
    s = poses.error_stats(Y, X)
    assert np.allclose(s["mean_abs"], [1, 0, 0, 0, 0, 0])
    assert np.isclose(s["position_mm"]["rms"], 1.0) and s["angle_deg"]["max"] == 0.0


def test_bad_sequence_and_rotation_are_refused():
    with pytest.raises(InputError):
        poses.check_sequence("XYx")
    with pytest.raises(InputError):
        poses.check_rotation(np.diag([1.0, 1.0, -1.0]), "test")
    with pytest.raises(InputError, match="orthonormal"):
        poses.check_rotation(np.eye(3) * 1.01, "test")


@settings(max_examples=80, deadline=None)
@given(w=st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3))
def test_single_pose_residual_matches_batch(w):
    X = poses.make_pose(poses.exp_so3(w), [0.1, 0.2, 0.3])
    Y = poses.make_pose(poses.exp_so3([0.01, -0.02, 0.03]), [0.0, 0.0, 0.0])
    assert np.allclose(poses.pose_residual_single(X, Y), poses.pose_residual(X[None], Y[None])[0],
                       atol=1e-9)


# --- the numpy rotation conversions against scipy's Rotation (the oracle they replace) --------
SEQUENCES = [a + b + c for a in "xyz" for b in "xyz" for c in "xyz" if a != b and b != c]


@pytest.mark.parametrize("seq", SEQUENCES + [s.upper() for s in SEQUENCES])
def test_euler_conversions_match_scipy(seq):
    from drake_calib.model.poses import euler_to_matrix, matrix_to_euler
    rng = np.random.default_rng(7)
    angles = rng.uniform(-np.pi, np.pi, (200, 3))
    angles[:, 1] = rng.uniform(-np.pi / 2, np.pi / 2, 200) if seq[0].lower() != seq[2].lower() \
        else rng.uniform(0, np.pi, 200)
    R = Rotation.from_euler(seq, angles).as_matrix()
    # bit for bit: the fits downstream amplify a last-bit difference to ~1e-7
    np.testing.assert_array_equal(euler_to_matrix(angles, seq), R)
    np.testing.assert_array_equal(euler_to_matrix(angles[0], seq), R[0])
    # at and near gimbal lock too (scipy's choice: third angle zero; its warning silenced)
    lock = angles.copy()[:20]
    lock[:, 1] = (np.pi / 2 if seq[0].lower() != seq[2].lower() else 0.0) + \
        np.r_[np.zeros(10), rng.uniform(-1e-6, 1e-6, 10)]
    M = np.concatenate([R, Rotation.from_euler(seq, lock).as_matrix()])
    with np.errstate(all="ignore"), pytest.warns(UserWarning):
        want = Rotation.from_matrix(M).as_euler(seq)
    np.testing.assert_array_equal(matrix_to_euler(M, seq), want)
    np.testing.assert_array_equal(matrix_to_euler(M[0], seq), want[0])


def test_rotvec_and_quaternion_conversions_match_scipy():
    from drake_calib.model.poses import exp_so3, log_so3, matrix_to_quat, quat_to_matrix
    rng = np.random.default_rng(3)
    R = Rotation.random(300, random_state=3)
    M = R.as_matrix()
    M_noisy = M + rng.normal(0, 1e-9, M.shape)          # not orthogonal to 1e-12: SVD first
    w = np.concatenate([R.as_rotvec(), rng.normal(0, 1e-4, (20, 3)), np.zeros((1, 3)),
                        [[np.pi, 0, 0], [0, -np.pi, 0]]])
    np.testing.assert_array_equal(exp_so3(w), Rotation.from_rotvec(w).as_matrix())
    for m in (M, M_noisy, Rotation.from_rotvec(w).as_matrix()):
        np.testing.assert_array_equal(log_so3(m), Rotation.from_matrix(m).as_rotvec())
        q = Rotation.from_matrix(m).as_quat()[..., [3, 0, 1, 2]]
        np.testing.assert_array_equal(matrix_to_quat(m), np.where(q[..., :1] < 0, -q, q))
    q = rng.normal(size=(50, 4))
    np.testing.assert_array_equal(quat_to_matrix(q),
                                  Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix())
    np.testing.assert_array_equal(log_so3(M[0]), Rotation.from_matrix(M[0]).as_rotvec())
    with pytest.raises(ValueError):
        log_so3(-np.eye(3))
    with pytest.raises(ValueError):
        quat_to_matrix(np.zeros(4))
