"""The 36-parameter model: numpy batch path, Drake scalar path (float, AutoDiffXd, Expression),
exact Jacobians against AutoDiff and central differences, for both DH conventions."""
import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.symbolic import Expression, Variable

from drake_calib.model.dh import forward_kinematics, load_dh
from drake_calib.model.kinematic_model import dh_model
from drake_calib.model.terms import Compliance, Harmonics, Hayati, TrackerScale
from drake_calib.model.poses import pose_from_xyz_euler
from drake_calib.paths import robot_file

ROBOTS = ["ur10", "ur5", "ur10e"]
X_MB = pose_from_xyz_euler([2.0, 1.5, -0.3], [0.2, -0.4, 1.0])
X_ER = pose_from_xyz_euler([0.01, -0.098, 0.1035], [-1.5708, 0.1, 0])


def model(name, *terms):
    return dh_model(load_dh(robot_file(name)), X_MB, X_ER, terms)


@pytest.mark.parametrize("name", ROBOTS)
def test_nominal_matches_dh_reference(name):
    m = model(name)
    q = np.random.default_rng(0).uniform(-3, 3, (20, 6))
    ref = np.array([X_MB @ forward_kinematics(m.table, qq) @ X_ER for qq in q])
    assert np.abs(m.poses(q) - ref).max() < 1e-12
    assert m.num_parameters == 36


@pytest.mark.parametrize("name", ROBOTS)
def test_batch_path_equals_drake_scalar_paths(name):
    m = model(name, Hayati(), Harmonics([2, 3]), TrackerScale())
    rng = np.random.default_rng(1)
    q = rng.uniform(-3, 3, (5, 6))
    e = rng.normal(0, 1e-3, m.num_parameters)
    X, J = m.poses_and_jacobian(q, e)
    e_ad = InitializeAutoDiff(e)[:, 0]
    for k in range(len(q)):
        Xf = m.pose_scalar(q[k], e, float).GetAsMatrix4()
        assert np.abs(Xf - X[k]).max() < 1e-12
        Xa = m.pose_scalar(q[k], e_ad, AutoDiffXd)
        assert np.abs(ExtractValue(Xa.GetAsMatrix4()) - X[k]).max() < 1e-12
        assert np.abs(ExtractGradient(Xa.translation()) - J[k, :3]).max() < 1e-12


def test_symbolic_path_evaluates_to_float():
    m = model("ur10")
    q = np.array([0.1, -0.5, 1.0, 0.3, -1.2, 2.0])
    v = [Variable(f"e{i}") for i in range(36)]
    Xs = m.pose_scalar(q, np.array([Expression(x) for x in v]), Expression)
    env = {x: 0.0 for x in v}
    p = np.array([Xs.translation()[i].Evaluate(env) for i in range(3)])
    assert np.allclose(p, m.poses(q[None])[0, :3, 3], atol=1e-12)


@pytest.mark.parametrize("name,rotation", [("ur10", "log"), ("ur5", "log"), ("ur10", "euler")])
def test_residual_jacobian_against_central_differences(name, rotation):
    m = model(name, Hayati(), Harmonics([2]), TrackerScale())
    rng = np.random.default_rng(2)
    q = rng.uniform(-2.5, 2.5, (6, 6))
    e = rng.normal(0, 1e-3, m.num_parameters)
    X_meas = m.poses(q, e + rng.normal(0, 1e-3, m.num_parameters))
    r, J = m.residuals_and_jacobian(q, X_meas, e, rotation)
    h = 1e-6
    for k in range(m.num_parameters):
        d = np.zeros_like(e)
        d[k] = h
        fd = (m.residuals(q, X_meas, e + d, rotation) - m.residuals(q, X_meas, e - d, rotation)) / (2 * h)
        assert np.abs(fd - J[:, :, k]).max() < 1e-7, m.parameters.names[k]


def test_compliance_column_uses_gravity_torque():
    m = model("ur10", Compliance([2, 3]))
    q = np.random.default_rng(3).uniform(-2, 2, (4, 6))
    g = m.features(q)
    tau = lambda q: np.column_stack([np.zeros(len(q)), g["tau1"], g["tau2"]] + [np.zeros(len(q))] * 3)
    e = np.zeros(m.num_parameters)
    e[m.parameters.index("c2")] = 1e-5
    # a compliance is an extra joint offset c·τ(q): compare with shifting q directly
    q_shift = q.copy()
    q_shift[:, 1] += 1e-5 * tau(q)[:, 1]
    assert np.abs(m.poses(q, e) - m.poses(q_shift)).max() < 1e-14
    _, J = m.poses_and_jacobian(q, np.zeros(m.num_parameters))
    k, t2 = m.parameters.index("c2"), m.parameters.index("theta2")
    assert np.allclose(J[:, :, k], J[:, :, t2] * tau(q)[:, 1][:, None])


def test_parameter_names_follow_the_study():
    names = model("ur10").parameters.names
    assert names[:6] == ["base_x", "base_y", "base_z", "base_alpha", "base_beta", "base_gamma"]
    assert names[6:10] == ["alpha0", "a0", "d1", "theta1"] and names[-6] == "marker_x"
    assert model("ur5").parameters.names[6:10] == ["alpha1", "a1", "d1", "theta1"]


def test_hayati_adds_beta_for_parallel_joints():
    assert model("ur10", Hayati()).parameters.names[36:] == ["beta2", "beta3"]


# ----------------------------------------------------------------------------------------------
def test_parameter_groups_and_kinds_of_the_frames_and_targets():
    from drake_calib.model.kinematic_model import build_model
    from drake_calib.model.spec import ModelSpec, Targets
    m = model("ur10")
    P = m.parameters.params
    assert [(p.group, p.kind) for p in P[:6]] == [("base", "length")] * 3 + [("base", "angle")] * 3
    assert [(p.group, p.kind) for p in P[30:]] == ([("marker", "length")] * 3
                                                   + [("marker", "angle")] * 3)
    t = build_model(ModelSpec("ur10", None, []), X_MB=X_MB,
                    tool=Targets(("A", "B"), [[0.0, 0.0, 0.1], [0.05, 0.0, 0.1]]))
    tail = t.parameters.params[30:]
    assert [p.name for p in tail] == ["A.x", "A.y", "A.z", "B.x", "B.y", "B.z"]
    assert {(p.group, p.kind) for p in tail} == {("target", "length")}
    assert m.spec.robot == "ur10" and dh_model(load_dh(robot_file("ur5")), X_MB, X_ER).spec.robot == "ur5"


def test_tracker_scale_scales_the_joint_jacobian_rows_of_positions_only():
    m, plain = model("ur10", TrackerScale()), model("ur10")
    e = m.zero()
    s = np.array([2e-3, -1e-3, 5e-4])
    e[m.parameters.indices(["scale_x", "scale_y", "scale_z"])] = s
    q = np.array([0.3, -1.1, 1.2, -0.4, 0.9, 0.2])
    X, Jq = m.pose_and_joint_jacobian(q, e)
    X0, Jq0 = plain.pose_and_joint_jacobian(q)
    np.testing.assert_allclose(X[:3, 3], (1 + s) * X0[:3, 3], atol=1e-15)
    np.testing.assert_allclose(Jq[:3], (1 + s)[:, None] * Jq0[:3], atol=1e-14)
    np.testing.assert_allclose(Jq[3:], Jq0[3:], atol=1e-14)


def test_joint_jacobian_of_the_second_target_is_that_target_s():
    from drake_calib.model.kinematic_model import build_model
    from drake_calib.model.spec import ModelSpec, Targets
    m = build_model(ModelSpec("ur10", None, []), X_MB=X_MB,
                    tool=Targets(("A", "B"), [[0.0, 0.0, 0.1], [0.2, -0.1, 0.1]]))
    q = np.array([0.3, -1.1, 1.2, -0.4, 0.9, 0.2])
    for k in (0, 1):
        X, Jq = m.pose_and_joint_jacobian(q, None, tool=k)
        np.testing.assert_allclose(X, m.frames(q[None])[0][0, k], atol=1e-14)
        h = 1e-7
        fd = np.array([(m.frames((q + h * np.eye(6)[j])[None])[0][0, k, :3, 3]
                        - m.frames((q - h * np.eye(6)[j])[None])[0][0, k, :3, 3]) / (2 * h)
                       for j in range(6)]).T
        np.testing.assert_allclose(Jq[:3], fd, atol=1e-7)
        Xs = m.pose_scalar(q, m.zero(), float, tool=k).GetAsMatrix4()
        np.testing.assert_allclose(Xs, X, atol=1e-14)


def test_wrong_shapes_and_rotation_names_are_refused():
    m = model("ur10")
    with pytest.raises(ValueError, match=r"q must have 6 columns, got \(2, 5\)"):
        m.poses(np.zeros((2, 5)))
    with pytest.raises(ValueError, match=r"q must have 6 columns, got \(1, 7\)"):
        m.poses(np.zeros(7))
    with pytest.raises(ValueError, match=r"e must have 36 values, got \(35,\)"):
        m.poses(np.zeros(6), np.zeros(35))
    X = m.poses(np.zeros((1, 6)))
    with pytest.raises(ValueError, match="rotation residual must be 'log' or 'euler', got 'quat'"):
        m.residuals(np.zeros((1, 6)), X, rotation="quat")
    assert np.abs(m.residuals(np.zeros((1, 6)), X, rotation="euler")).max() < 1e-12
    with pytest.raises(ValueError, match="rotation residual must be 'log' or 'euler', got 'quat'"):
        m.residuals_and_jacobian(np.zeros((1, 6)), X, rotation="quat")
