"""Measurement models on hand-made measurements: a known offset and turn give known residual rows
(log and Euler), masks and per-configuration errors by hand, unseen targets, and the Jacobian
rows of each model taken from the right block of the tool frames' Jacobian."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_calib.estimation.observation import PoseObservation, PositionObservation
from drake_calib.model.dh import load_dh
from drake_calib.model.kinematic_model import build_model, dh_model
from drake_calib.model.poses import make_pose
from drake_calib.model.spec import ModelSpec, Targets
from drake_calib.paths import robot_file

X_MB = make_pose(np.eye(3), [2.0, 1.0, 0.0])
X_ER = make_pose(np.eye(3), [0.0, 0.0, 0.1])
POSE = dh_model(load_dh(robot_file("ur10")), X_MB, X_ER)
SMR = build_model(ModelSpec("ur10", None, []), X_MB=X_MB,
                  tool=Targets(("A", "B"), [[0.0, 0.0, 0.1], [0.05, 0.0, 0.1]]))
Q = np.array([[0.3, -1.1, 1.2, -0.4, 0.9, 0.2], [-0.5, -0.8, 1.6, 0.3, -1.0, 1.1],
              [1.0, -1.5, 0.7, -1.2, 0.4, -0.3]])


def _moved(X, dp, rotvec):
    """X_meas whose position is X's minus dp and whose rotation is R(rotvec)ᵀ·R: then
    p_pred − p_meas = dp and R_pred·R_measᵀ = R(rotvec)."""
    Y = X.copy()
    Y[:3, 3] = X[:3, 3] - dp
    Y[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix().T @ X[:3, :3]
    return Y


def test_pose_residual_rows_are_the_offset_and_the_rotation_vector():
    X = POSE.poses(Q)
    dp = np.array([[1e-3, -2e-3, 0.5e-3], [0.0, 0.0, 3e-3], [-1e-3, 0.0, 0.0]])
    w = np.array([[0.0, 0.0, 0.01], [0.02, -0.01, 0.0], [0.0, 0.003, 0.0]])
    obs = PoseObservation(np.array([_moved(X[k], dp[k], w[k]) for k in range(3)]))
    r = obs.residuals(POSE, Q, None)
    np.testing.assert_allclose(r[:, :3], dp, atol=1e-15)
    np.testing.assert_allclose(r[:, 3:], w, atol=1e-12)
    r2, J = obs.residuals_and_jacobian(POSE, Q, None)
    np.testing.assert_allclose(r2, r, atol=1e-15)
    pos, ang = obs.errors(POSE, Q, None)
    np.testing.assert_allclose(pos, np.linalg.norm(dp, axis=1), rtol=1e-12)
    np.testing.assert_allclose(ang, np.linalg.norm(w, axis=1), rtol=1e-9)
    assert obs.rows == 6 and len(obs) == 3 and obs.kind == "pose"
    np.testing.assert_allclose(obs.positions()[:, 0], obs.X_meas[:, :3, 3])
    assert obs.positions().shape == (3, 1, 3)


def test_pose_jacobian_rows_are_the_frames_jacobian_with_the_log_correction():
    X = POSE.poses(Q)
    obs = PoseObservation(X)                   # at the measurement: zero residual
    r, J = obs.residuals_and_jacobian(POSE, Q, None)
    _, Jf = POSE.poses_and_jacobian(Q)
    assert np.abs(r).max() < 1e-12
    np.testing.assert_allclose(J, Jf, atol=1e-12)   # the log correction is I at zero rotation


def test_euler_residual_rows_are_wrapped_angle_differences():
    X = POSE.poses(Q)
    ang = Rotation.from_matrix(X[:, :3, :3]).as_euler("XYZ")
    d = np.array([0.01, -0.02, 0.005])
    meas = X.copy()
    meas[:, :3, :3] = Rotation.from_euler("XYZ", ang - d).as_matrix()
    obs = PoseObservation(meas, rotation="euler", euler="XYZ")
    r = obs.residuals(POSE, Q, None)
    np.testing.assert_allclose(r[:, 3:], np.tile(d, (3, 1)), atol=1e-12)
    np.testing.assert_allclose(r[:, :3], 0.0, atol=1e-15)
    r2, J = obs.residuals_and_jacobian(POSE, Q, None)
    np.testing.assert_allclose(r2, r, atol=1e-15)
    # the rotation rows are the Euler-rate rows: a small change of e moves the angles by J δe
    k = POSE.parameters.index("marker_gamma")
    h = 1e-7
    e = np.zeros(POSE.num_parameters)
    e[k] = h
    fd = (obs.residuals(POSE, Q, e) - obs.residuals(POSE, Q, -e)) / (2 * h)
    np.testing.assert_allclose(J[:, :, k], fd, atol=1e-7)
    # another sequence reads the same rotations differently
    assert np.abs(PoseObservation(meas, rotation="euler", euler="xyz").residuals(
        POSE, Q, None)[:, 3:] - d).max() > 1e-4


def test_untrusted_rotation_masks_the_rotation_rows_and_bad_names_are_refused():
    X = POSE.poses(Q)
    assert PoseObservation(X).mask.all()
    m = PoseObservation(X, trust_rotation=False).mask
    assert m.shape == (3, 6) and m[:, :3].all() and not m[:, 3:].any()
    with pytest.raises(ValueError, match="rotation residual must be 'log' or 'euler', got 'rpy'"):
        PoseObservation(X, rotation="rpy")
    sub = PoseObservation(X, rotation="euler").subset([2, 0])
    np.testing.assert_allclose(sub.X_meas, X[[2, 0]])
    assert sub.rotation == "euler"
    other = PoseObservation(X).like(X[:1])
    assert len(other) == 1 and isinstance(other, PoseObservation)
    syn = PoseObservation.synthetic(POSE, Q)
    np.testing.assert_allclose(syn.X_meas, X)
    assert PoseObservation(X[0]).X_meas.shape == (1, 4, 4)


def test_position_rows_unseen_targets_and_errors_by_hand():
    p = SMR.frames(Q)[0][..., :3, 3]                      # (3, 2, 3)
    meas = p.copy()
    meas[0, 0] -= [1e-3, 0.0, 0.0]                         # error 1 mm
    meas[0, 1] -= [0.0, 3e-3, 0.0]                         # error 3 mm
    meas[1, 1] = np.nan                                    # B not seen at configuration 2
    meas[1, 0] -= [0.0, 0.0, 2e-3]
    meas[2] = np.nan                                       # nothing seen at configuration 3
    obs = PositionObservation(meas.reshape(3, 6))          # rows of 3K values are accepted
    assert obs.num_targets == 2 and obs.rows == 6 and len(obs) == 3 and obs.kind == "position"
    assert obs.seen.tolist() == [[True, True], [True, False], [False, False]]
    assert obs.mask.tolist() == [[True] * 6, [True] * 3 + [False] * 3, [False] * 6]
    r = obs.residuals(SMR, Q, None)
    np.testing.assert_allclose(r, [[1e-3, 0, 0, 0, 3e-3, 0], [0, 0, 2e-3, 0, 0, 0], [0] * 6],
                               atol=1e-15)
    pos, ang = obs.errors(SMR, Q, None)
    np.testing.assert_allclose(pos[:2], [2e-3, 2e-3], rtol=1e-12)    # mean of 1 and 3; 2 alone
    assert math.isnan(pos[2]) and np.isnan(ang).all()
    r2, J = obs.residuals_and_jacobian(SMR, Q, None)
    np.testing.assert_allclose(r2, r, atol=1e-15)
    _, Jf = SMR.frames(Q, None, jacobian=True)
    assert J.shape == (3, 6, SMR.num_parameters)
    np.testing.assert_allclose(J[:, 3:6], Jf[:, 1, :3], atol=1e-15)   # target B's position rows
    np.testing.assert_allclose(J[:, 0:3], Jf[:, 0, :3], atol=1e-15)
    np.testing.assert_allclose(obs.positions(), obs.p_meas)
    sub = obs.subset([1])
    assert sub.seen.tolist() == [[True, False]]
    assert len(obs.like(p)) == 3 and np.isfinite(obs.like(p).p_meas).all()
    np.testing.assert_allclose(PositionObservation.synthetic(SMR, Q).p_meas, p)


def test_position_data_and_model_must_have_the_same_targets():
    one = PositionObservation(np.zeros((3, 1, 3)))
    with pytest.raises(ValueError, match="the model has 2 targets, the data 1"):
        one.residuals(SMR, Q, None)
    with pytest.raises(ValueError, match="the model has 2 targets, the data 1"):
        one.residuals_and_jacobian(SMR, Q, None)


def test_a_rounded_measured_rotation_is_taken_as_its_nearest_rotation():
    """Tracker matrices rounded to 4 decimals are not rotations: the pose residual uses the
    nearest rotation (SVD), so the fast closed-form path agrees with scipy's quaternion path
    (which projects the same way); exact rotations are used as given."""
    from scipy.spatial.transform import Rotation
    from drake_calib.estimation.observation import PoseObservation
    from drake_calib.model.poses import make_pose, pose_residual
    rng = np.random.default_rng(3)
    R = Rotation.random(20, random_state=4).as_matrix()
    X_meas = make_pose(np.round(R, 4), rng.normal(size=(20, 3)))
    X_pred = make_pose(Rotation.random(20, random_state=5).as_matrix(), rng.normal(size=(20, 3)))
    obs = PoseObservation(X_meas)
    Rn = obs.X_meas[:, :3, :3]
    np.testing.assert_allclose(Rn @ np.swapaxes(Rn, 1, 2), np.broadcast_to(np.eye(3), Rn.shape),
                               atol=1e-12)
    np.testing.assert_allclose(obs._residual(X_pred)[0], pose_residual(X_pred, X_meas), atol=1e-12)
    exact = make_pose(R, np.zeros((20, 3)))
    assert np.array_equal(PoseObservation(exact).X_meas, exact)
