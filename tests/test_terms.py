"""Each error term against an independent formula of what it means physically, plus the checks
every term gets (exact Jacobian, the three evaluation paths) and the errors a user sees."""
import numpy as np
import pytest

from drake_calib.errors import InputError
from drake_calib.model.kinematic_model import build_model
from drake_calib.model.poses import make_pose, pose_residual
from drake_calib.model.spec import ChainSpec, Marker, ModelSpec, Targets
from drake_calib.model.terms import (Compliance, DHErrors, Harmonics, Hayati, JointFrameErrors,
                                     TrackerScale, resolve_terms, term_from_dict, term_to_dict)
from drake_calib.paths import models_dir

X_MB = make_pose(np.eye(3), [2.0, 2.0, 0.0])
X_ER = make_pose(np.eye(3), [0.0, 0.0, 0.1])
RNG = np.random.default_rng(7)
Q = RNG.uniform(-2.5, 2.5, (6, 6))


def model(*terms, robot="ur10", tool=None, chain=None):
    return build_model(ModelSpec(robot, chain, list(terms)), X_MB=X_MB, tool=tool or Marker(X_ER))


def test_study_parameter_order():
    names = model().parameters.names
    assert names[:6] == ["base_x", "base_y", "base_z", "base_alpha", "base_beta", "base_gamma"]
    assert names[6:10] == ["alpha0", "a0", "d1", "theta1"] and names[26:30] == ["alpha5", "a5",
                                                                                "d6", "theta6"]
    assert names[30:] == [f"marker_{c}" for c in ("x", "y", "z", "alpha", "beta", "gamma")]
    extra = model(Hayati(), Compliance([3]), Harmonics([2]), TrackerScale()).parameters.names[36:]
    assert extra == ["beta2", "beta3", "c3", "hs2", "hc2", "scale_x", "scale_y", "scale_z"]


def test_joint_frame_gamma_is_a_joint_offset():
    """Rz(γ) on a joint frame whose axis is z, before the motion Rz(q): the same as q + γ."""
    m = model(JointFrameErrors())
    e = m.zero()
    e[m.parameters.index("joint3.gamma")] = 0.01
    q2 = Q.copy()
    q2[:, 2] += 0.01
    np.testing.assert_allclose(m.poses(Q, e), m.poses(q2), atol=1e-14)


def test_compliance_and_harmonics_move_the_joint_as_defined():
    m = model(Compliance([2, 3]), Harmonics([5]))
    P, e = m.parameters, m.zero()
    e[P.indices(["c2", "c3", "hs5", "hc5"])] = [3e-6, 5e-6, 1e-3, -2e-3]
    tau = m.features(Q)
    q_eff = Q.copy()
    q_eff[:, 1] += 3e-6 * tau["tau1"]
    q_eff[:, 2] += 5e-6 * tau["tau2"]
    q_eff[:, 4] += 1e-3 * np.sin(Q[:, 4]) - 2e-3 * np.cos(Q[:, 4])
    np.testing.assert_allclose(m.poses(Q, e), model().poses(q_eff), atol=1e-14)
    # gravity on the shoulder of the arm stretched horizontally is large; pointing up, only the
    # wrist offsets are left to act on it
    tau = m.features(np.array([[0, 0, 0, 0, 0, 0], [0, -np.pi / 2, 0, 0, 0, 0]]))["tau1"]
    assert abs(tau[0]) > 100 and abs(tau[1]) < 0.05 * abs(tau[0])


def test_tracker_scale_scales_positions_in_M():
    m = model(TrackerScale())
    e = m.zero()
    e[m.parameters.indices(["scale_x", "scale_y", "scale_z"])] = [1e-3, -2e-3, 5e-4]
    X0, X = model().poses(Q), m.poses(Q, e)
    np.testing.assert_allclose(X[:, :3, 3], X0[:, :3, 3] * [1.001, 0.998, 1.0005], atol=1e-14)
    np.testing.assert_allclose(X[:, :3, :3], X0[:, :3, :3], atol=1e-15)


def test_hayati_tilts_about_y_of_the_parallel_row():
    """β on row 2 (joint 3, parallel to joint 2) = Ry(β) right after Rx(α2) in that row."""
    from drake_calib.model.dh import link_transform
    m = model(Hayati())
    e = m.zero()
    e[m.parameters.index("beta2")] = 0.02
    t, q = m.table, Q[0]
    c, s = np.cos(0.02), np.sin(0.02)
    Ry = np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])
    X = X_MB.copy()
    for i in range(6):
        A = link_transform("modified", t.alpha[i], t.a[i], t.d[i], q[i] + t.theta[i])
        if i == 2:   # Rx(α2)=I, so A = Tx(a2)·Rz·Tz: insert Ry in front
            A = Ry @ A
        X = X @ A
    np.testing.assert_allclose(m.poses(q, e)[0], X @ X_ER, atol=1e-14)


@pytest.mark.parametrize("terms", [(), (JointFrameErrors(),), (Hayati(), Compliance([2]),
                                                                Harmonics([3]), TrackerScale())])
def test_jacobian_and_scalar_paths(terms):
    m = model(*terms)
    e = RNG.normal(0, 1e-3, m.num_parameters)
    e[[p.group == "compliance" for p in m.parameters.params]] = 2e-6
    X, J = m.poses_and_jacobian(Q, e)
    for k in range(m.num_parameters):
        h = 1e-7 if m.parameters.params[k].group != "compliance" else 1e-9
        d = np.zeros_like(e)
        d[k] = h
        fd = pose_residual(m.poses(Q, e + d), m.poses(Q, e - d)) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], fd, atol=2e-6, err_msg=m.parameters.names[k])
    for qk, Xk in zip(Q[:2], X):
        np.testing.assert_allclose(m.pose_scalar(qk, e).GetAsMatrix4(), Xk, atol=1e-14)
        np.testing.assert_allclose(m.pose_and_joint_jacobian(qk, e)[0], Xk, atol=1e-14)


def test_targets_are_points_on_the_flange():
    tool = Targets(("A", "B"), [[0, 0, 0.1], [0.08, 0, 0.06]])
    m = model(tool=tool)
    assert m.parameters.names[-6:] == ["A.x", "A.y", "A.z", "B.x", "B.y", "B.z"]
    X, J = m.frames(Q, jacobian=True)
    flange = model(tool=Marker(np.eye(4))).poses(Q)
    for k, p in enumerate(tool.p_E):
        np.testing.assert_allclose(X[:, k, :3, 3], (flange @ np.r_[p, 1.0])[:, :3], atol=1e-14)
    # an offset error moves the point along the flange axes
    e = m.zero()
    e[m.parameters.index("B.y")] = 1e-3
    moved = m.frames(Q, e)[0][:, 1, :3, 3] - X[:, 1, :3, 3]
    np.testing.assert_allclose(moved, 1e-3 * flange[:, :3, 1], atol=1e-15)


def test_urdf_and_dh_descriptions_predict_alike():
    dh, urdf = model(), model(robot=str(models_dir() / "ur10.urdf"),
                              chain=ChainSpec("base_link", "flange"))
    np.testing.assert_allclose(urdf.poses(Q), dh.poses(Q), atol=1e-12)
    assert urdf.terms == [JointFrameErrors()] and urdf.parameters.names[6] == "joint1.x"


@pytest.mark.parametrize("terms, match", [
    ((Compliance([7]),), "joint 7 is not one of 1..6"),
    ((Compliance([0]),), "joint 0"), ((Compliance([-1]),), "joint -1"),
    ((Harmonics([99]),), "joint 99"), ((Compliance([2, 2]),), "distinct"),
    ((Compliance([2], payload_kg=-5.0),), "payload_kg"),
    ((JointFrameErrors(), DHErrors()), "one geometric term"),
    ((Hayati(), Hayati()), "listed twice"), ((JointFrameErrors(), Hayati()), "Hayati applies")])
def test_term_errors(terms, match):
    with pytest.raises(InputError, match=match):
        model(*terms)


def test_dh_errors_need_a_dh_table():
    with pytest.raises(InputError, match="DHErrors needs a DH description"):
        model(DHErrors(), robot=str(models_dir() / "ur10.urdf"), chain=ChainSpec("base_link",
                                                                                "flange"))


def test_term_dicts_round_trip():
    terms = [Hayati(), Compliance([2, 3], payload_kg=1.5), Harmonics([4]), TrackerScale()]
    assert [term_from_dict(term_to_dict(t), "f") for t in terms] == terms
    with pytest.raises(InputError, match="type one of"):
        term_from_dict({"type": "Gravity"}, "f")
    with pytest.raises(InputError, match="list of joint numbers"):
        term_from_dict({"type": "Compliance", "joints": ["2"]}, "f")
    assert resolve_terms([TrackerScale()], model().geometry) == [DHErrors(), TrackerScale()]


# ----------------------------------------------------------------------------------------------
# Hayati β: the tilt a DH table cannot hold. The "actual" robot is written here by hand (the DH
# link transforms with Ry(β) inserted where Hayati (1983) puts it), independent of the model's
# op chain; the model must reproduce it (both conventions), and an identification must recover β
# with the Hayati term and fail to explain the data without it.
def _Ry(b):
    c, s = np.cos(b), np.sin(b)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])


def _hand_fk(table, q, tilts):
    """X_MB · Π A_i · X_ER with Ry(β) right after Rx(α_i) of row i (modified: Rx(α) Ry(β) Tx(a)
    Rz(θ) Tz(d); standard: Rz(θ) Tz(d) Tx(a) Rx(α) Ry(β))."""
    from drake_calib.model.dh import link_transform
    X = X_MB.copy()
    for i in range(table.num_joints):
        A = link_transform(table.convention, table.alpha[i], table.a[i], table.d[i],
                           q[i] + table.theta[i])
        if i in tilts:
            if table.convention == "modified":     # Rx(α)·Ry(β)·[Tx(a)·Rz·Tz]
                ca, sa = np.cos(table.alpha[i]), np.sin(table.alpha[i])
                Rx = np.array([[1, 0, 0, 0], [0, ca, -sa, 0], [0, sa, ca, 0], [0, 0, 0, 1.0]])
                A = Rx @ _Ry(tilts[i]) @ Rx.T @ A
            else:
                A = A @ _Ry(tilts[i])
        X = X @ A
    return X @ X_ER


@pytest.mark.parametrize("robot, names, rows", [("ur10", ["beta2", "beta3"], [2, 3]),
                                                ("ur5", ["beta2", "beta3"], [1, 2])])
def test_hayati_beta_is_ry_after_rx_alpha_in_both_conventions(robot, names, rows):
    m = model(Hayati(), robot=robot)
    assert m.parameters.names[36:] == names
    t = m.table
    assert all(abs(np.sin(t.alpha[i])) < 1e-9 for i in rows)      # the parallel rows
    e = m.zero()
    e[m.parameters.index(names[0])], e[m.parameters.index(names[1])] = 0.02, -0.013
    for q in Q:
        np.testing.assert_allclose(m.poses(q, e)[0], _hand_fk(t, q, {rows[0]: 0.02,
                                                                    rows[1]: -0.013}),
                                   atol=1e-13)
    # a β of one row does not act like the other's
    e2 = m.zero()
    e2[m.parameters.index(names[1])] = 0.02
    assert np.abs(m.poses(Q, e2)[:, :3, 3] - m.poses(Q, e)[:, :3, 3]).max() > 1e-3


@pytest.mark.parametrize("robot", ["ur10", "ur5"])
def test_hayati_recovers_a_tilt_of_parallel_axes_that_dh_cannot_hold(robot):
    from drake_calib.estimation.problem import CalibrationProblem
    from drake_calib.estimation.solvers import identify
    from drake_calib.model.synthetic import random_configurations
    m = model(Hayati(), robot=robot)
    row = 2 if m.table.convention == "modified" else 1       # joint 3's axis tilted against 2's
    beta = np.radians(0.3)
    q = random_configurations(m, 40, np.random.default_rng(11))
    X = np.array([_hand_fk(m.table, qk, {row: beta}) for qk in q])
    res = identify(CalibrationProblem(m, q, X_meas=X))
    assert res.success
    assert res.e[m.parameters.index("beta2")] == pytest.approx(beta, abs=1e-8)
    assert np.abs(m.poses(q, res.e)[:, :3, 3] - X[:, :3, 3]).max() < 1e-8      # m
    dh = model(robot=robot)
    res = identify(CalibrationProblem(dh, q, X_meas=X))
    # without β the best DH fit leaves residuals far above a tracker's 0.01 mm
    assert np.abs(dh.poses(q, res.e)[:, :3, 3] - X[:, :3, 3]).max() > 1e-4


def test_harmonics_on_two_joints_read_each_its_own_joint():
    m = model(Harmonics([2, 4]))
    P, e = m.parameters, m.zero()
    e[P.indices(["hs2", "hc2", "hs4", "hc4"])] = [1e-3, 2e-3, -3e-3, 4e-3]
    q_eff = Q.copy()
    q_eff[:, 1] += 1e-3 * np.sin(Q[:, 1]) + 2e-3 * np.cos(Q[:, 1])
    q_eff[:, 3] += -3e-3 * np.sin(Q[:, 3]) + 4e-3 * np.cos(Q[:, 3])
    np.testing.assert_allclose(m.poses(Q, e), model().poses(q_eff), atol=1e-14)


# ----------------------------------------------------------------------------------------------
def test_rotation_taking_z_to_a_direction_is_the_smallest_one():
    from drake_calib.model.terms import _rotation_z_to
    rng = np.random.default_rng(3)
    dirs = [rng.normal(size=3) for _ in range(5)] + [np.array([1.0, 0, 0]), np.array([0, 0, 1.0]),
                                                     np.array([0, 1.0, -1.0])]
    for u in dirs:
        u = u / np.linalg.norm(u)
        R = _rotation_z_to(u)[:3, :3]
        np.testing.assert_allclose(R @ [0, 0, 1.0], u, atol=1e-14)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0)
        # the smallest rotation: by the angle between z and u (trace = 1 + 2 cos θ), about z × u
        assert np.trace(R) == pytest.approx(1 + 2 * u[2], abs=1e-12)
        axis = np.cross([0, 0, 1.0], u)
        if np.linalg.norm(axis) > 1e-9:
            np.testing.assert_allclose(R @ axis, axis, atol=1e-14)
    np.testing.assert_allclose(_rotation_z_to(np.array([0, 0, -1.0])),
                               np.diag([1.0, -1.0, -1.0, 1.0]))
    assert _rotation_z_to(np.array([0, 0, 1.0])) == pytest.approx(np.eye(4))


def test_describe_names_the_term_and_its_joints():
    from drake_calib.model.terms import describe
    assert describe(Compliance([2, 3])) == "Compliance on joints 2, 3"
    assert describe(Harmonics([5])) == "Harmonics on joints 5"
    assert describe(Hayati()) == "Hayati" and describe(TrackerScale()) == "TrackerScale"


def test_parallel_rows_of_both_conventions():
    from drake_calib.model.terms import parallel_rows
    assert parallel_rows(model().geometry) == [2, 3]               # modified: rows 2, 3
    assert parallel_rows(model(robot="ur5").geometry) == [1, 2]    # standard: rows 1, 2


def _tilted_ur10(alpha_deg):
    """The UR10 with DH row 2's α (nominally 0: joints 2 and 3 parallel) set to ``alpha_deg``."""
    import dataclasses
    from drake_calib.model.dh import load_dh
    from drake_calib.model.geometry import chain_from_dh
    from drake_calib.paths import robot_file
    t = load_dh(robot_file("ur10"))
    rows = t.as_rows().copy()
    rows[2, 0] = np.radians(alpha_deg)
    return chain_from_dh(dataclasses.replace(t.with_rows(rows), name="ur10-tilted"))


@pytest.mark.parametrize("terms, alpha_deg, pairs", [
    ([], 0.0, [(2, 3), (3, 4)]),
    ([Hayati()], 0.0, []),
    ([JointFrameErrors()], 0.0, []),
    ([Hayati()], 0.9, [(2, 3)]),         # nearly parallel (< 1°), not exactly: no β on that row
    ([], 0.9, [(2, 3), (3, 4)]),
    ([], 1.1, [(3, 4)]),                 # beyond 1°: DH handles it
])
def test_untilted_parallel_pairs(terms, alpha_deg, pairs):
    from drake_calib.model.terms import untilted_parallel_pairs
    assert untilted_parallel_pairs(_tilted_ur10(alpha_deg), terms) == pairs


def test_untilted_parallel_pairs_standard_convention_and_urdf():
    from drake_calib.model.terms import untilted_parallel_pairs
    assert untilted_parallel_pairs(model(robot="ur5").geometry, []) == [(2, 3), (3, 4)]
    urdf = model(robot=str(models_dir() / "ur10.urdf"), chain=ChainSpec("base_link", "flange"))
    assert untilted_parallel_pairs(urdf.geometry, []) == []          # no DH table: joint frames


def _hand_joint_frames(geometry, q, e_frames, X_MB_, X_tool):
    """X_MB · Π (X_PJ · ΔT_j · motion about/along the joint's own axis) · X_LF · X_tool, with
    ΔT = Rx(α)·Ry(β)·Rz(γ)·T(x, y, z) and the motion from scipy's axis–angle."""
    from scipy.spatial.transform import Rotation
    from drake_calib.model.transforms import frame_error_transform
    X = X_MB_.copy()
    for j, qj, ej in zip(geometry.joints, q, e_frames):
        M = np.eye(4)
        if j.kind == "revolute":
            M[:3, :3] = Rotation.from_rotvec(np.asarray(j.axis) * qj).as_matrix()
        else:
            M[:3, 3] = np.asarray(j.axis) * qj
        X = X @ j.X_PJ @ frame_error_transform(ej) @ M
    return X @ geometry.X_LF @ X_tool


@pytest.mark.parametrize("name, chain", [("kuka_kr6r900", ("base_link", "tool0")),
                                         ("ur10_rail", ("rail_base", "tool0"))])
def test_joint_frame_errors_act_before_the_motion_about_each_joint_s_own_axis(name, chain):
    # the KR6's axes are −z, y, y, −x, y, −x; the rail's first joint is prismatic
    m = model(robot=str(models_dir() / f"{name}.urdf"), chain=ChainSpec(*chain))
    g = m.geometry
    assert m.terms == [JointFrameErrors()]
    rng = np.random.default_rng(4)
    e = rng.normal(0.0, 1e-3, m.num_parameters)
    e[:6] = 0.0
    e[-6:] = 0.0
    lo, hi = g.sampling_limits()
    for q in rng.uniform(lo, hi, (4, g.num_joints)):
        frames = e[6:6 + 6 * g.num_joints].reshape(-1, 6)
        np.testing.assert_allclose(m.poses(q, e)[0], _hand_joint_frames(g, q, frames, X_MB, X_ER),
                                   atol=1e-12)
    P = m.parameters.params
    assert [(p.kind, p.group) for p in P[6:12]] == [("length", "joint")] * 3 + [("angle", "joint")] * 3
    assert P[6].name == f"{g.joints[0].name}.x" and P[11].name == f"{g.joints[0].name}.gamma"


def test_every_term_s_parameters_have_their_unit_kind_and_group():
    m = model(Hayati(), Compliance([3]), Harmonics([2]), TrackerScale())
    got = {p.name: (p.kind, p.group) for p in m.parameters.params}
    assert got["alpha0"] == ("angle", "dh") and got["a2"] == ("length", "dh")
    assert got["d1"] == ("length", "dh") and got["theta6"] == ("angle", "dh")
    assert got["beta2"] == ("angle", "hayati") and got["c3"] == ("compliance", "compliance")
    assert got["hs2"] == ("angle", "harmonic") and got["hc2"] == ("angle", "harmonic")
    assert got["scale_y"] == ("scale", "scale")


@pytest.mark.parametrize("terms, message", [
    ([Compliance([7])], "Compliance: joint 7 is not one of 1..6 (joint1, joint2, joint3, joint4, "
                        "joint5, joint6)"),
    ([Harmonics([0])], "Harmonics: joint 0 is not one of 1..6"),
    ([Compliance([2], payload_kg=1e4)], "Compliance: payload_kg must be a mass in [0, 1e4) kg, "
                                        "got 10000.0"),
    ([Harmonics([3, 3])], "Harmonics: joints must be distinct and at least one, got [3, 3]"),
    ([Harmonics([])], "Harmonics: joints must be distinct and at least one, got []"),
    ([Hayati(), Hayati()], "terms: Hayati listed twice; list each term once"),
    ([JointFrameErrors(), DHErrors()], "terms: list one geometric term (DHErrors or "
                                       "JointFrameErrors), not JointFrameErrors, DHErrors"),
])
def test_term_error_messages_in_full(terms, message):
    with pytest.raises(InputError) as info:
        model(*terms)
    assert str(info.value).startswith(message), str(info.value)


def test_first_and_last_joint_and_heavy_payload_are_accepted():
    m = model(Compliance([1, 6], payload_kg=9999.0), Harmonics([1, 6]))
    assert [n for n in m.parameters.names[36:]] == ["c1", "c6", "hs1", "hc1", "hs6", "hc6"]


def test_a_joint_term_on_a_prismatic_joint_is_refused():
    with pytest.raises(InputError) as info:
        model(Harmonics([1]), robot=str(models_dir() / "ur10_rail.urdf"),
              chain=ChainSpec("rail_base", "tool0"))
    assert "Harmonics: j1 (" in str(info.value) and "is prismatic; the term applies to revolute " \
        "joints" in str(info.value)
