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
