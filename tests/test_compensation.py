"""Compensation: the calibrated robot reaches flange/marker targets; refusals; target/output files."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from drake_calib.errors import InputError
from drake_calib.io.model_file import load_model
from drake_calib.model.calibration import Calibration
from drake_calib.model.dh import forward_kinematics, load_dh
from drake_calib.model.kinematic_model import dh_model
from drake_calib.model.plant import add_robot, set_kinematic_errors
from drake_calib.model.poses import matrix_to_euler, pose_from_xyz_euler, pose_residual
from drake_calib.paths import robot_file
from drake_calib.tasks.compensation import (calibrated_flange_pose, compensate, compensate_file,
                                            flange_to_marker_target, read_targets)
from drake_calib.tasks.ik import ur_analytic_ik

TABLE = load_dh(robot_file("ur10"))
X_MB = pose_from_xyz_euler([2.0, 2.0, 0.1], [0.02, -0.03, 1.2])
X_ER = pose_from_xyz_euler([0.0, -0.0985, 0.1035], [-np.pi / 2, 0.0, 0.0])
MODEL = dh_model(TABLE, X_MB, X_ER)
P = MODEL.num_parameters


def _cal(scale=1e-3, seed=3):
    e = np.random.default_rng(seed).normal(0.0, scale, P)
    return Calibration(MODEL, e, np.eye(P) * 1e-10, np.array(["identified"] * P))


CAL = _cal()


def _well_conditioned(n, seed=0):
    """Configurations away from the elbow, wrist and shoulder singularities."""
    rng, out = np.random.default_rng(seed), []
    while len(out) < n:
        q = rng.uniform(-np.pi, np.pi, 6)
        wrist = forward_kinematics(TABLE, q)[:3, 3]
        if abs(math.sin(q[2])) > 0.4 and abs(math.sin(q[4])) > 0.4 and np.hypot(*wrist[:2]) > 0.4:
            out.append(q)
    return np.array(out)


Q = _well_conditioned(8)
TARGETS = np.array([forward_kinematics(TABLE, q) for q in Q])


def _errors(X, Y):
    r = pose_residual(X, Y)
    return np.linalg.norm(r[:, :3], axis=1).max(), np.linalg.norm(r[:, 3:], axis=1).max()


def test_calibrated_robot_reaches_flange_targets():
    res = compensate(CAL, TARGETS, Q[0], max_correction_deg=5.0)
    assert not any(r.refused for r in res), [r.reasons for r in res]
    q = np.array([r.q for r in res])
    pos, ang = _errors(calibrated_flange_pose(CAL, q), TARGETS)
    assert pos < 1e-9 and ang < 1e-9
    assert max(r.position_error for r in res) < 1e-9
    # the nominal joints are nominal IK solutions, and they differ from the compensated ones
    q_nom = np.array([r.q_nominal for r in res])
    assert _errors(np.array([forward_kinematics(TABLE, qk) for qk in q_nom]), TARGETS)[0] < 1e-9
    corr = np.array([r.correction for r in res])
    assert np.all(np.abs(corr).max(axis=1) > 1e-4)
    assert _errors(calibrated_flange_pose(CAL, q_nom), TARGETS)[0] > 1e-4   # nominal misses
    # least motion: each target's nominal branch starts at its generating configuration
    assert np.allclose(q_nom[0], Q[0], atol=1e-7)
    assert all(np.isfinite(r.pred_position_std) and r.pred_position_std > 0 for r in res)


def test_flange_pose_agrees_with_drake_plant_and_marker_route():
    """inv(X_MB·ΔT_B)·X_MR·inv(X_ER·ΔT_R) equals the flange in base_link of a Drake plant whose
    Context holds the errors (base weld = ΔT_B), and the marker route gives the same joints."""
    plant = MultibodyPlant(0.0)
    h = add_robot(plant, TABLE, X_ER=X_ER)
    plant.Finalize()
    ctx = plant.CreateDefaultContext()
    set_kinematic_errors(plant, ctx, h, MODEL, CAL.e)
    base = plant.GetBodyByName("base_link", h.model_instance).body_frame()
    mine = calibrated_flange_pose(CAL, Q)
    for qk, X in zip(Q, mine):
        plant.SetPositions(ctx, qk)
        X_drake = plant.CalcRelativeTransform(ctx, base, h.flange_frame).GetAsMatrix4()
        assert np.abs(X_drake - X).max() < 1e-12
    X_MR = flange_to_marker_target(CAL, mine)
    assert np.abs(X_MR - MODEL.poses(Q, CAL.e)).max() < 1e-12
    a = compensate(CAL, TARGETS, Q[0], max_correction_deg=5.0)
    b = compensate(CAL, flange_to_marker_target(CAL, TARGETS), Q[0], frame="marker",
                   max_correction_deg=5.0)
    assert not any(r.refused for r in a + b)
    assert np.abs(np.array([r.q for r in a]) - np.array([r.q for r in b])).max() < 1e-8
    assert _errors(MODEL.poses(np.array([r.q for r in b]), CAL.e),
                   flange_to_marker_target(CAL, TARGETS))[0] < 1e-9


def test_refusals_each_say_why():
    X, q0 = TARGETS[:1], Q[0]
    ok = compensate(CAL, X, q0, max_correction_deg=5.0)[0]
    assert not ok.refused
    r = compensate(CAL, X, q0, max_correction_deg=1e-4)[0]
    assert r.refused and "correction" in r.reasons[0] and "exceeds" in r.reasons[0]
    far = X.copy()
    far[0, :3, 3] = [3.0, 0.0, 0.5]
    r = compensate(CAL, far, q0)[0]
    assert r.refused and r.reasons[0].startswith("unreachable") and r.q is None
    assert r.time_s < 0.1   # far out of reach: refused without iterating
    # tight limits around the nominal branch: the compensated joints leave them
    lo, hi = ok.q_nominal - 1e-7, ok.q_nominal + 1e-7
    r = compensate(CAL, X, q0, max_correction_deg=5.0, lower=lo, upper=hi)[0]
    assert r.refused and r.reasons[0].startswith("joint limits") and "leaves" in r.reasons[0]
    r = compensate(CAL, X, q0, lower=ok.q_nominal + 0.5, upper=ok.q_nominal + 0.6)[0]
    assert r.refused and "none of the" in r.reasons[0]
    r = compensate(CAL, X, q0, max_correction_deg=5.0, max_position_std_mm=1e-6)[0]
    assert r.refused and "predicted position std" in r.reasons[0]
    assert not compensate(CAL, X, q0, max_correction_deg=5.0, max_position_std_mm=1.0)[0].refused


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    """A model file written by the real pipeline: the study's simulated poses, calibrated."""
    from drake_calib.io.measurements import read_measurements
    from drake_calib.io.model_file import save_model
    from drake_calib.io.setup import load_setup
    from drake_calib.paths import data_dir, setups_dir
    from drake_calib.pipeline import calibrate

    setup = load_setup(setups_dir() / "paper-simulation.yaml")
    meas = read_measurements(data_dir() / "paper_simulation_calibration.csv")
    path = tmp_path_factory.mktemp("model") / "model.yaml"
    save_model(path, calibrate(setup, meas))
    return path


def _targets_csv(X, labels, q=None, length="mm", angle="deg"):
    ls, ang = (1e3 if length == "mm" else 1.0), (math.degrees(1) if angle == "deg" else 1.0)
    head = (f"target,x_{length},y_{length},z_{length},rx_{angle},ry_{angle},rz_{angle}"
            + "".join(f",j{i}_deg" for i in range(1, 7) if q is not None))
    lines = ["# test targets", head]
    for k, (lab, Xk) in enumerate(zip(labels, X)):
        vals = list(Xk[:3, 3] * ls) + list(matrix_to_euler(Xk[:3, :3]) * ang)
        j = "" if q is None else ("," * 6 if q[k] is None else
                                  "," + ",".join(f"{v:.15g}" for v in np.degrees(q[k])))
        lines.append(lab + "," + ",".join(f"{v:.15g}" for v in vals) + j)
    return "\n".join(lines) + "\n"


def test_compensate_file_round_trip_and_refusal_writes_nothing(tmp_path, model_file):
    cal = load_model(model_file)
    table = cal.model.geometry.dh
    targets = np.array([forward_kinematics(table, q) for q in Q])
    labels = [f"H{k + 1}" for k in range(len(targets))]
    tg = tmp_path / "targets.csv"
    tg.write_text(_targets_csv(targets, labels))
    out = tmp_path / "joints.csv"
    res = compensate_file(model_file, tg, out, q_start=Q[0], max_correction_deg=5.0)
    rows = [ln.split(",") for ln in out.read_text().splitlines() if not ln.startswith("#")]
    head = rows[0]
    assert head[:2] == ["target", "j1_deg"] and "correction_j6_deg" in head
    assert "pred_pos_std_mm" in head and len(rows) == len(targets) + 1
    assert [r[0] for r in rows[1:]] == labels
    q_file = np.radians(np.array([[float(v) for v in r[1:7]] for r in rows[1:]]))
    assert np.abs(q_file - np.array([r.q for r in res])).max() < 1e-11
    assert _errors(calibrated_flange_pose(cal, q_file), targets)[0] < 1e-9
    corr = np.array([[float(v) for v in r[13:19]] for r in rows[1:]])
    assert np.abs(np.radians(corr) - (q_file - np.array([r.q_nominal for r in res]))).max() < 1e-11
    std = np.array([float(r[head.index("pred_pos_std_mm")]) for r in rows[1:]])
    assert np.all((std > 0) & (std < 1.0))          # mm: a calibrated model is sub-mm
    # a refused row: InputError naming file, line and target; the old output stays untouched
    X_bad = targets.copy()
    X_bad[2, :3, 3] = [3.0, 0.0, 0.5]
    tg.write_text(_targets_csv(X_bad, labels))
    out.write_text("old\n")
    new = tmp_path / "new.csv"
    for dest in (out, new):
        with pytest.raises(InputError, match=r"targets\.csv: line 5 \(target H3\): refused: "
                                             r"unreachable"):
            compensate_file(model_file, tg, dest, q_start=Q[0], max_correction_deg=5.0)
    assert out.read_text() == "old\n" and not new.exists()
    assert not list(tmp_path.glob(".*tmp"))
    tg.write_text(_targets_csv(targets, labels))
    with pytest.raises(InputError, match="line 3 \\(target H1\\): refused: correction"):
        compensate_file(model_file, tg, new, q_start=Q[0], max_correction_deg=1e-4)
    assert not new.exists()


def test_target_units_euler_and_current_configuration(tmp_path):
    labels = ["a", "b"]
    f1, f2 = tmp_path / "mm.csv", tmp_path / "m.csv"
    f1.write_text(_targets_csv(TARGETS[:2], labels))
    f2.write_text(_targets_csv(TARGETS[:2], labels, length="m", angle="rad"))
    t1, t2 = read_targets(f1), read_targets(f2)
    assert t1.labels == labels and t1.lines == [3, 4]
    assert np.abs(t1.X - TARGETS[:2]).max() < 1e-12 and np.abs(t2.X - TARGETS[:2]).max() < 1e-12
    # extrinsic sequence: the same numbers mean a different rotation
    assert np.abs(read_targets(f1, euler="xyz").X - TARGETS[:2]).max() > 1e-3
    # per-row joint columns pick the branch nearest to them; an empty row uses the previous one
    branches = ur_analytic_ik(TABLE, TARGETS[0])
    other = branches[np.argmax(np.abs(branches - branches[0]).max(axis=1))]
    f3 = tmp_path / "q.csv"
    f3.write_text(_targets_csv(TARGETS[:2], labels, q=[other, None]))
    t3 = read_targets(f3)
    assert t3.q_current[1] is None and np.allclose(t3.q_current[0], other)
    res = compensate(CAL, t3.X, None, q_current=t3.q_current, max_correction_deg=5.0)
    assert np.abs(res[0].q_nominal - other).max() < 1e-9


@pytest.mark.parametrize("text, where", [
    ("target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,w_mm\n", "line 1, column 'w_mm': unknown"),
    ("target,x_in,y_mm,z_mm,rx_deg,ry_deg,rz_deg\n", "line 1, column 'x_in': unknown"),
    ("target,x_mm,y_mm,rx_deg,ry_deg,rz_deg\n", "line 1, column 'z': missing"),
    ("target,x_mm,y_m,z_mm,rx_deg,ry_deg,rz_deg\n", "line 1, column 'y_m'"),
    ("#c\ntarget,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\nA,1,2,3,0,0,0\nB,1,zz,3,0,0,0\n",
     "line 4, column 'y_mm' (target B): not a number: 'zz'"),
    ("target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\nA,1,2,3,0,,0\n",
     "line 2, column 'ry_deg' (target A): missing value"),
    ("target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\nA,1,2,3,0,0,nan\n", "column 'rz_deg'"),
    ("target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\nA,1,2,3,0,0,0\nA,1,2,3,0,0,0\n",
     "line 3, column 'target': duplicate target (also line 2)"),
    ("target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\nA,1,2,3,0,0\n", "line 2: 6 fields"),
    ("target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg," + ",".join(f"j{i}_deg" for i in range(1, 7))
     + "\nA,1,2,3,0,0,0,1,2,,4,5,6\n", "line 2, column 'j3_deg' (target A): joint columns"),
    ("target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,j1_deg\nA,1,2,3,0,0,0,1\n", "line 1, column 'j2'"),
    ("# only a comment\n", "no header"),
    ("target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\n", "no target rows"),
])
def test_bad_target_files_name_file_row_column(tmp_path, text, where):
    f = tmp_path / "t.csv"
    f.write_text(text)
    with pytest.raises(InputError) as info:
        read_targets(f)
    assert str(f) in str(info.value) and where in str(info.value), str(info.value)


def test_missing_files_and_bad_frame(tmp_path):
    with pytest.raises(InputError, match="cannot read targets file"):
        read_targets(tmp_path / "none.csv")
    with pytest.raises(InputError, match="cannot read model file"):
        compensate_file(tmp_path / "none.yaml", tmp_path / "t.csv", tmp_path / "o.csv")
    with pytest.raises(InputError, match="frame"):
        compensate(CAL, TARGETS[:1], frame="tool")
    with pytest.raises(InputError, match="q_start"):
        compensate(CAL, TARGETS[:1], np.zeros(5))


# ----------------------------------------------------------------------------------------------
# Predicted std against its meaning, seeding, the file path with joint columns, refinement that
# fails on the calibrated model.
def _cal_base_covariance(var_x=1e-6, var_gamma=1e-8):
    """CAL's errors with a zero base error, and a covariance on base_x and base_gamma only: the
    marker then moves by δx (no rotation) and turns by δγ about the base z axis, moving by δγ·ρ
    (ρ its distance from that axis): position std √(var_x + var_γ ρ²), rotation std √var_γ."""
    names = MODEL.parameters.names
    e = CAL.e.copy()
    e[[names.index(f"base_{c}") for c in ("x", "y", "z", "alpha", "beta", "gamma")]] = 0.0
    C = np.zeros((P, P))
    C[names.index("base_x"), names.index("base_x")] = var_x
    C[names.index("base_gamma"), names.index("base_gamma")] = var_gamma
    return Calibration(MODEL, e, C, np.array(["identified"] * P))


def _expected_std(cal, q, var_x=1e-6, var_gamma=1e-8):
    p_B = (np.linalg.inv(X_MB) @ MODEL.poses(q, cal.e)[0])[:3, 3]
    return math.sqrt(var_x + var_gamma * (p_B[0] ** 2 + p_B[1] ** 2)), math.sqrt(var_gamma)


def test_predicted_position_and_rotation_std_are_each_their_own():
    cal = _cal_base_covariance()
    for r in compensate(cal, TARGETS[:3], Q[0], max_correction_deg=5.0):
        pos, rot = _expected_std(cal, r.q)
        assert pos > 3 * rot                               # distinguishable: ρ is ~1 m
        assert r.pred_position_std == pytest.approx(pos, rel=1e-9)
        assert r.pred_angle_std == pytest.approx(rot, rel=1e-9)
        assert r.angle_error < 1e-9 and r.position_error < 1e-9


def test_position_std_bound_from_both_sides():
    cal = _cal_base_covariance()
    ok = compensate(cal, TARGETS[:1], Q[0], max_correction_deg=5.0)[0]
    std_mm = ok.pred_position_std * 1e3
    assert not compensate(cal, TARGETS[:1], Q[0], max_correction_deg=5.0,
                          max_position_std_mm=std_mm * (1 + 1e-6))[0].refused
    r = compensate(cal, TARGETS[:1], Q[0], max_correction_deg=5.0,
                   max_position_std_mm=std_mm * (1 - 1e-6))[0]
    assert r.refused and f"predicted position std {std_mm:.4g} mm exceeds" in r.reasons[0]


def test_correction_bound_from_both_sides():
    ok = compensate(CAL, TARGETS[:1], Q[0], max_correction_deg=5.0)[0]
    corr = np.degrees(np.abs(ok.correction))
    j = int(np.argmax(corr))
    assert not compensate(CAL, TARGETS[:1], Q[0], max_correction_deg=corr[j] * (1 + 1e-6))[0].refused
    r = compensate(CAL, TARGETS[:1], Q[0], max_correction_deg=corr[j] * (1 - 1e-6))[0]
    assert r.refused and f"correction {corr[j]:.4g} deg on j{j + 1} " in r.reasons[0]


def test_accepted_solutions_seed_the_next_target_refused_ones_do_not():
    # target a from an explicit current configuration (a non-default branch); target b near it:
    # b's branch must be the one nearest a's solution, not the one nearest the default start
    rest = np.zeros(6)
    branches = ur_analytic_ik(TABLE, TARGETS[0])
    qa = branches[np.argmax(np.abs(branches - rest).max(axis=1))]   # far from the default start
    qb = qa + np.array([0.05, -0.04, 0.03, 0.05, -0.05, 0.04])
    Xa, Xb = forward_kinematics(TABLE, qa), forward_kinematics(TABLE, qb)
    from drake_calib.tasks.ik import rank_branches
    from_rest = rank_branches(ur_analytic_ik(TABLE, Xb), rest, MODEL.geometry.lower,
                              MODEL.geometry.upper)[0]
    assert np.abs(from_rest - qb).max() > 0.5                        # the test can fail
    res = compensate(CAL, np.array([Xa, Xb]), None, q_current=[qa, None], max_correction_deg=5.0)
    assert not any(r.refused for r in res)
    assert np.abs(res[0].q_nominal - qa).max() < 1e-7
    assert np.abs(res[1].q_nominal - qb).max() < 1e-7
    # a refused target (its correction above the bound) does not seed the next one
    tight = compensate(CAL, np.array([Xa]), None, q_current=[qa], max_correction_deg=5.0)[0]
    bound = np.degrees(np.abs(tight.correction)).max() * (1 - 1e-6)
    res = compensate(CAL, np.array([Xa, Xb]), rest, q_current=[qa, None],
                     max_correction_deg=bound)
    assert res[0].refused
    assert np.abs(res[1].q_nominal - from_rest).max() < 1e-7 or res[1].q_nominal is None


def test_compensate_file_reads_joint_columns_and_marker_frame(tmp_path, model_file):
    cal = load_model(model_file)
    table = cal.model.geometry.dh
    branches = ur_analytic_ik(table, forward_kinematics(table, Q[1]))
    other = branches[np.argmax(np.abs(branches - Q[1]).max(axis=1))]
    X_flange = np.array([forward_kinematics(table, q) for q in (Q[1], Q[2])])
    X_marker = flange_to_marker_target(cal, X_flange)
    tg, out = tmp_path / "targets.csv", tmp_path / "joints.csv"
    # row 1 names a far branch as its current configuration, row 2 none (the previous solution)
    tg.write_text(_targets_csv(X_marker, ["A", "B"], q=[other, None]))
    res = compensate_file(model_file, tg, out, frame="marker", q_start=Q[2],
                          max_correction_deg=5.0)
    # (the marker targets hold the calibrated frames: the nominal branch is near, not at, other)
    assert np.abs(res[0].q_nominal - other).max() < 0.1 < np.abs(res[0].q_nominal - Q[1]).max()
    from drake_calib.tasks.ik import rank_branches
    b2 = ur_analytic_ik(table, np.linalg.inv(cal.model.X_MB) @ X_marker[1]
                        @ np.linalg.inv(cal.model.X_ER))
    assert np.abs(res[1].q_nominal - rank_branches(b2, res[0].q)[0]).max() < 1e-7
    reached = cal.model.poses(np.array([r.q for r in res]), cal.e)
    assert _errors(reached, X_marker)[0] < 1e-9                      # marker targets, in M
    text = out.read_text()
    assert "(marker targets)" in text.splitlines()[0]
    rows = [ln.split(",") for ln in text.splitlines()[1:]]
    head = rows[0]
    for r, row in zip(res, rows[1:]):
        vals = dict(zip(head, row))
        assert float(vals["pred_pos_std_mm"]) == pytest.approx(r.pred_position_std * 1e3, rel=1e-9)
        assert float(vals["pred_rot_std_deg"]) == pytest.approx(math.degrees(r.pred_angle_std),
                                                                rel=1e-9)
        assert float(vals["nominal_j1_deg"]) == pytest.approx(math.degrees(r.q_nominal[0]))
    # the same file read as flange targets (in the base frame) lies far out of reach
    with pytest.raises(InputError, match="line 3 \\(target A\\): refused: unreachable"):
        compensate_file(model_file, tg, tmp_path / "f.csv", q_start=Q[2], max_correction_deg=5.0)


def test_a_target_the_nominal_arm_reaches_but_the_calibrated_one_cannot_is_refused():
    # the arm stretched (elbow at 0): the nominal arm reaches the target exactly; the calibrated
    # one, its upper arm 5 mm shorter, falls short of it: refinement cannot converge (within
    # ±0.5 rad of the configuration: another branch would reach it, turned by 174° on j6)
    names = MODEL.parameters.names
    e = np.zeros(P)
    e[names.index("a2")] = 5e-3           # a2 = −612 mm: +5 mm shortens the upper arm
    cal = Calibration(MODEL, e, np.eye(P) * 1e-10, np.array(["identified"] * P))
    q = np.array([0.3, -0.7, 0.0, 0.4, 1.1, 0.2])
    X = forward_kinematics(TABLE, q)
    r = compensate(cal, X[None], q, max_correction_deg=90.0, lower=q - 0.5, upper=q + 0.5)[0]
    assert r.refused and r.reasons[0].startswith("unreachable: refinement on the calibrated "
                                                 "model"), r.reasons
    assert np.abs(r.q_nominal - q).max() < 1e-9      # the nominal arm reached it
    # it stops short by about the 5 mm the upper arm lacks
    assert 1e-3 < r.position_error < 6e-3 and f"error {r.position_error * 1e3:.3g} mm" in r.reasons[0]


def test_a_refused_result_holds_no_joints_and_nan_errors_and_default_labels():
    far = TARGETS[:2].copy()
    far[1, :3, 3] = [3.0, 0.0, 0.5]
    res = compensate(CAL, far, Q[0], max_correction_deg=5.0)
    assert [r.label for r in res] == ["1", "2"]
    r = res[1]
    assert r.refused and r.q is None and r.q_nominal is None and r.correction is None
    assert all(math.isnan(v) for v in (r.position_error, r.angle_error, r.pred_position_std,
                                       r.pred_angle_std))
    assert not res[0].refused and res[0].label == "1" and res[0].time_s > 0
    # no branch within the limits: the same, the reason names the limits
    r = compensate(CAL, TARGETS[:1], Q[0], lower=Q[0] + 0.5, upper=Q[0] + 0.6,
                   labels=["X"])[0]
    assert r.label == "X" and r.reasons[0].startswith("joint limits: none of the")
    assert r.q is None and r.q_nominal is None and math.isnan(r.position_error)
    assert math.isnan(r.pred_angle_std) and math.isnan(r.angle_error)


def test_without_a_start_the_branch_nearest_the_middle_of_the_limits_is_taken():
    from drake_calib.tasks.ik import rank_branches
    g = MODEL.geometry
    for lo, hi in ((g.lower, g.upper), (np.full(6, -1.0), np.full(6, 2 * np.pi))):
        rest = 0.5 * (np.maximum(lo, -np.pi) + np.minimum(hi, np.pi))   # 0, or (π−1)/2
        for X in TARGETS[:4]:
            want = rank_branches(ur_analytic_ik(TABLE, X), rest, lo, hi)
            if not len(want):
                continue
            r = compensate(CAL, X[None], None, max_correction_deg=5.0, lower=lo, upper=hi)[0]
            assert np.abs(r.q_nominal - want[0]).max() < 1e-7


def test_tracker_scale_errors_are_the_tracker_s_not_the_robot_s():
    from drake_calib.model.terms import TrackerScale
    m = dh_model(TABLE, X_MB, X_ER, [TrackerScale()])
    e = np.zeros(m.num_parameters)
    e[:36] = CAL.e
    e[m.parameters.indices(["scale_x", "scale_y", "scale_z"])] = [2e-3, -1e-3, 1.5e-3]
    cal = Calibration(m, e, np.eye(m.num_parameters) * 1e-10,
                      np.array(["identified"] * m.num_parameters))
    # flange targets: reached by the robot (scale zeroed), as the plain calibration reaches them
    a = compensate(cal, TARGETS[:2], Q[0], max_correction_deg=5.0)
    b = compensate(CAL, TARGETS[:2], Q[0], max_correction_deg=5.0)
    assert np.abs(np.array([r.q for r in a]) - np.array([r.q for r in b])).max() < 1e-9
    # marker targets in M are measured through the tracker: its scale applies
    X_M = m.poses(Q[:2], e)
    c = compensate(cal, X_M, Q[0], frame="marker", q_current=list(Q[:2]), max_correction_deg=5.0)
    assert _errors(m.poses(np.array([r.q for r in c]), e), X_M)[0] < 1e-9
    assert np.abs(np.array([r.q for r in c]) - Q[:2]).max() < 1e-7


@pytest.mark.parametrize("side", ["upper", "lower"])
def test_joint_limit_after_refinement_from_both_sides(side):
    ok = compensate(CAL, TARGETS[:1], Q[0], max_correction_deg=5.0)[0]
    c = ok.correction
    j = int(np.argmax(c)) if side == "upper" else int(np.argmin(c))
    assert (c[j] > 1e-5) if side == "upper" else (c[j] < -1e-5)
    lo, hi = MODEL.geometry.lower.copy(), MODEL.geometry.upper.copy()
    # exactly at the refined value: accepted
    (hi if side == "upper" else lo)[j] = ok.q[j]
    assert not compensate(CAL, TARGETS[:1], Q[0], max_correction_deg=5.0, lower=lo, upper=hi)[0].refused
    # between the nominal and the refined value: refused, naming the joint, value and limits
    (hi if side == "upper" else lo)[j] = ok.q_nominal[j] + 0.5 * c[j]
    r = compensate(CAL, TARGETS[:1], Q[0], max_correction_deg=5.0, lower=lo, upper=hi)[0]
    name = MODEL.geometry.joints[j].name
    assert r.reasons == (f"joint limits: j{j + 1} ({name}) at {math.degrees(ok.q[j]):.6g} deg "
                         f"leaves its limits [{math.degrees(lo[j]):.6g} deg, "
                         f"{math.degrees(hi[j]):.6g} deg]",)
    assert r.q is not None and r.q_nominal is not None


# ----------------------------------------------------------------------------------------------
_TARGET_FILE_ERRORS = [
    ('unknown column', ['target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,w_mm'], "T: line 1, column 'w_mm': unknown column (expected target, x/y/z_mm|m, rx/ry/rz_deg|rad, j<k>_deg|rad (revolute) or j<k>_mm|m (prismatic))"),
    ('unknown unit', ['target,x_in,y_mm,z_mm,rx_deg,ry_deg,rz_deg'], "T: line 1, column 'x_in': unknown column (expected target, x/y/z_mm|m, rx/ry/rz_deg|rad, j<k>_deg|rad (revolute) or j<k>_mm|m (prismatic))"),
    ('rot unit mm', ['target,x_mm,y_mm,z_mm,rx_mm,ry_mm,rz_mm'], "T: line 1, column 'rx_mm': unknown column (expected target, x/y/z_mm|m, rx/ry/rz_deg|rad, j<k>_deg|rad (revolute) or j<k>_mm|m (prismatic))"),
    ('mixed rot', ['target,x_mm,y_mm,z_mm,rx_deg,ry_rad,rz_deg'], "T: line 1, column 'ry_rad': duplicate column or mixed units in a group"),
    ('duplicate', ['target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,x_mm'], "T: line 1, column 'x_mm': duplicate column or mixed units in a group"),
    ('missing z', ['target,x_mm,y_mm,rx_deg,ry_deg,rz_deg'], "T: line 1, column 'z': missing column"),
    ('missing target', ['x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg'], "T: line 1, column 'target': missing column"),
    ('joints short', ['target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,j1_deg,j2_deg'], "T: line 1, column 'j3': missing column"),
    ('joint gap', ['target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,j1_deg,j2_deg,j3_deg,j4_deg,j5_deg,j7_deg'], "T: line 1, column 'j6': missing column"),
    ('missing name', ['target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg', ',1,2,3,0,0,0'], "T: line 2, column 'target': missing target name"),
    ('implausible pos', ['target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg', 'A,1.1e8,2,3,0,0,0'], "T: line 2, column 'x_mm' (target A): implausible value 1.1e+08 (|value| must stay within 1e+08)"),
    ('implausible rot', ['target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg', 'A,1,2,3,0,60000,0'], "T: line 2, column 'ry_deg' (target A): implausible value 60000 (|value| must stay within 57295.8)"),
    ('partial joints', ['target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,j1_deg,j2_deg,j3_deg,j4_deg,j5_deg,j6_deg', 'A,1,2,3,0,0,0,1,,3,4,5,6'], "T: line 2, column 'j2_deg' (target A): joint columns must be all filled or all empty"),
    ('fields', ['target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg', 'A,1,2,3,0,0'], 'T: line 2: 6 fields but the header has 7'),
    ('seven joints', ['target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,'
                      + ','.join(f'j{i}_deg' for i in range(1, 8))],
     "T: line 1: joint columns must be exactly j1..j6"),
]


@pytest.mark.parametrize("case, lines, message", _TARGET_FILE_ERRORS, ids=[c[0] for c in _TARGET_FILE_ERRORS])
def test_target_file_error_messages_in_full(tmp_path, case, lines, message):
    f = tmp_path / "t.csv"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as info:
        read_targets(f)
    assert str(info.value).replace(str(f), "T") == message


def test_target_joint_columns_in_radians_and_millimetres(tmp_path):
    f = tmp_path / "t.csv"
    f.write_text("target,x_m,y_m,z_m,rx_rad,ry_rad,rz_rad,j1_rad,j2_deg,j3_rad,j4_deg,j5_rad,j6_deg\n"
                 "A,1,2,3,0.1,0.2,0.3,0.5,30,-0.5,-30,1,90\n")
    t = read_targets(f)
    np.testing.assert_allclose(t.q_current[0], [0.5, math.radians(30), -0.5, math.radians(-30), 1,
                                                math.radians(90)])
    np.testing.assert_allclose(t.X[0, :3, 3], [1, 2, 3])
    f.write_text("target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,j1_mm\nA,1,2,3,0,0,0,250\n")
    assert read_targets(f, num_joints=1).q_current[0] == pytest.approx([0.25])


def test_compensate_file_output_columns_values_and_refusals(tmp_path, model_file):
    cal = load_model(model_file)
    table = cal.model.geometry.dh
    targets = np.array([forward_kinematics(table, q) for q in Q[:3]])
    tg, out = tmp_path / "targets.csv", tmp_path / "joints.csv"
    # the file written in the extrinsic xyz convention, read with euler="xyz"
    lines = ["target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg"]
    for k, X in enumerate(targets):
        ang = np.degrees(matrix_to_euler(X[:3, :3], "xyz"))
        lines.append(f"T{k}," + ",".join(f"{v:.15g}" for v in [*X[:3, 3] * 1e3, *ang]))
    tg.write_text("\n".join(lines) + "\n")
    res = compensate_file(model_file, tg, out, euler="xyz", q_start=Q[0], max_correction_deg=5.0)
    assert _errors(calibrated_flange_pose(cal, np.array([r.q for r in res])), targets)[0] < 1e-9
    assert np.abs(res[0].q_nominal - Q[0]).max() < 1e-7          # q_start picks the first branch
    text = out.read_text().splitlines()
    assert text[0] == f"# compensated joints for {tg} (flange targets) with model {model_file}"
    units = [f"j{i}_deg" for i in range(1, 7)]
    assert text[1].split(",") == (["target"] + units + ["nominal_" + u for u in units]
                                  + ["correction_" + u for u in units]
                                  + ["pred_pos_std_mm", "pred_rot_std_deg", "pos_error_mm",
                                     "rot_error_deg"])
    for r, line in zip(res, text[2:]):
        v = line.split(",")
        assert v[0] == r.label
        nums = np.array([float(x) for x in v[1:]])
        np.testing.assert_allclose(nums[:18], np.degrees(np.concatenate(
            [r.q, r.q_nominal, r.correction])), rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(nums[18:], [r.pred_position_std * 1e3,
                                               math.degrees(r.pred_angle_std),
                                               r.position_error * 1e3,
                                               math.degrees(r.angle_error)], rtol=1e-11,
                                   atol=1e-15)
    # two refused rows, one with two reasons: each named, joined by "; ", reasons by ", "
    bad = targets.copy()
    bad[0, :3, 3] = [3.0, 0.0, 0.5]
    lines = ["target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg"]
    for k, X in enumerate(bad):
        lines.append(f"T{k}," + ",".join(f"{v:.15g}" for v in [*X[:3, 3] * 1e3,
                                                                 *np.degrees(matrix_to_euler(
                                                                     X[:3, :3]))]))
    tg.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as info:
        compensate_file(model_file, tg, tmp_path / "n.csv", q_start=Q[0],
                        max_correction_deg=1e-4, max_position_std_mm=1e-9)
    msg = str(info.value)
    assert msg.startswith(f"{tg}: line 2 (target T0): refused: unreachable")
    assert f"; {tg}: line 3 (target T1): refused: correction " in msg
    assert f"; {tg}: line 4 (target T2): refused: correction " in msg
    assert msg.count(" mm, predicted position std ") + msg.count(" deg, predicted position std ") == 2
    assert msg.endswith(f" — nothing written to {tmp_path / 'n.csv'}")
