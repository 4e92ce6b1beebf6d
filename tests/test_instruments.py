"""Instruments beyond the 6-DOF marker: laser-tracker SMR positions, several targets per pose,
per-axis noise (a camera's depth axis, in the tracker or the tool frame), the laser law
σ = a + b·d — the measurement models, the CSV format, the round trips, identifiability per
instrument, the campaign with a laser tracker and everything downstream on position data."""
import json

import numpy as np
import pytest

from drake_calib.errors import InputError
from drake_calib.estimation.observation import PoseObservation, PositionObservation
from drake_calib.estimation.problem import CalibrationProblem
from drake_calib.estimation.solvers import identify
from drake_calib.io.measurements import read_measurements, write_measurements
from drake_calib.model.kinematic_model import build_model
from drake_calib.model.poses import exp_so3, make_pose, pose_from_xyz_euler
from drake_calib.model.spec import Marker, ModelSpec, Targets
from drake_calib.model.synthetic import hidden_errors, random_configurations
from conftest import cli

X_MB = pose_from_xyz_euler([3.0, 0.5, -0.2], [0.0, 0.0, 2.5])
SMRS = Targets(("A", "B", "C"), [[0.0, 0.0, 0.1], [0.08, 0.0, 0.06], [0.0, 0.08, 0.06]])


def model(tool=SMRS):
    return build_model(ModelSpec("ur10"), X_MB=X_MB, tool=tool)


@pytest.mark.parametrize("obs", ["position", "pose-log", "pose-euler"])
def test_measurement_model_jacobians_against_central_differences(obs):
    m = model(SMRS if obs == "position" else Marker(make_pose(np.eye(3), [0, 0, 0.1])))
    rng = np.random.default_rng(1)
    q = random_configurations(m, 5, rng)
    e = rng.normal(0, 1e-3, m.num_parameters)
    if obs == "position":
        p = m.frames(q, rng.normal(0, 1e-3, m.num_parameters))[0][..., :3, 3]
        p[0, 1] = np.nan                                   # a target not seen: masked rows
        o = PositionObservation(p)
    else:
        o = PoseObservation(m.poses(q, rng.normal(0, 1e-3, m.num_parameters)),
                            rotation=obs.split("-")[1])
    r, J = o.residuals_and_jacobian(m, q, e)
    assert r.shape == (5, o.rows) and o.mask.sum() == (42 if obs == "position" else 30)
    for k in range(m.num_parameters):
        d = np.zeros_like(e)
        d[k] = 1e-7
        fd = (o.residuals(m, q, e + d) - o.residuals(m, q, e - d)) / 2e-7
        np.testing.assert_allclose(J[:, :, k][o.mask], fd[o.mask], atol=2e-7)


def _position_truth(tool, n, seed, noise_m=0.03e-3):
    m = model(tool)
    rng = np.random.default_rng(seed)
    e_true = hidden_errors(m, rng)                         # the study's size, random signs
    q, q_unseen = random_configurations(m, n, rng), random_configurations(m, 30, rng)
    p = m.frames(q, e_true)[0][..., :3, 3]
    return m, e_true, q, q_unseen, p + rng.normal(0, noise_m, p.shape)


def test_three_smrs_predict_unseen_smrs_within_25_micrometres():
    """The issue's target: UR10, three SMRs, 40 configurations, 0.03 mm noise, errors of the
    study's size → the SMRs at 30 unseen configurations within 0.025 mm of the truth (mean)."""
    errors = []
    for seed in range(3):
        m, e_true, q, q_unseen, p = _position_truth(SMRS, 40, seed)
        res = identify(CalibrationProblem(m, q, p_meas=p, sigma_position=0.03e-3))
        assert res.success and abs(res.sigma_factor - 1) < 0.2
        errors.append(np.linalg.norm(m.frames(q_unseen, res.e)[0][..., :3, 3]
                                     - m.frames(q_unseen, e_true)[0][..., :3, 3], axis=2).mean())
    assert max(errors) <= 0.025e-3, errors


def test_one_smr_identifies_less_and_says_so():
    one = Targets(("A",), [[0.0, 0.0, 0.1]])
    m, e_true, q, q_unseen, p = _position_truth(one, 40, 0)
    res = identify(CalibrationProblem(m, q, p_meas=p, sigma_position=0.03e-3))
    err = np.linalg.norm(m.frames(q_unseen, res.e)[0][..., 0, :3, 3]
                         - m.frames(q_unseen, e_true)[0][..., 0, :3, 3], axis=1).mean()
    assert err <= 0.05e-3                                   # at that SMR
    three = identify(CalibrationProblem(model(), q, p_meas=model().frames(q)[0][..., :3, 3]))
    assert res.identifiability.rank == 24 < three.identifiability.rank == 31
    from drake_calib.pipeline import instrument_notes
    note = instrument_notes(CalibrationProblem(m, q, p_meas=p))
    assert len(note) == 1 and "no orientation" in note[0] and "24" in note[0] and "31" in note[0]
    assert not instrument_notes(CalibrationProblem(model(), q, p_meas=model().frames(q)[0][..., :3, 3]))


def test_per_axis_noise_in_the_sensor_and_tool_frames_weights_right():
    """A camera: noise 5× larger along one axis. Weighted per axis in the right frame, the fit's
    noise estimate is 1 (the weights are the noise); isotropic weights mis-state it."""
    m = model(Marker(make_pose(np.eye(3), [0, 0, 0.1])))
    rng = np.random.default_rng(3)
    q = random_configurations(m, 200, rng)
    X = m.poses(q, hidden_errors(m, rng))
    sig = np.array([0.3e-3, 0.3e-3, 1.5e-3])
    for frame in ("sensor", "tool"):
        n = rng.normal(0, 1, (200, 3)) * sig
        Xn = X.copy()
        Xn[:, :3, 3] += n if frame == "sensor" else np.einsum("nij,nj->ni", X[:, :3, :3], n)
        Xn[:, :3, :3] = exp_so3(rng.normal(0, 1e-4, (200, 3))) @ X[:, :3, :3]
        right = identify(CalibrationProblem(m, q, Xn, sigma_position=sig, sigma_rotation=1e-4,
                                            noise_frame=frame))
        iso = identify(CalibrationProblem(m, q, Xn, sigma_position=0.3e-3, sigma_rotation=1e-4))
        assert abs(right.sigma_factor - 1) < 0.1, frame
        assert iso.sigma_factor > 1.5, frame


def test_laser_law_weights_grow_with_distance():
    """σ = a + b·d: points 2 and 20 m away; the law's weights give a noise estimate of 1."""
    m = model()
    rng = np.random.default_rng(4)
    q = random_configurations(m, 60, rng)
    a, b = 15e-6, 6e-6
    for X_far in (X_MB, pose_from_xyz_euler([20.0, 0.5, -0.2], [0.0, 0.0, 2.5])):
        mm = m.with_frames(X_MB=X_far)
        p = mm.frames(q)[0][..., :3, 3]
        d = np.linalg.norm(p, axis=2)
        p = p + rng.normal(0, 1, p.shape) * (a + b * d)[..., None]
        res = identify(CalibrationProblem(mm, q, p_meas=p, sigma_position=a,
                                          sigma_position_per_m=b))
        assert abs(res.sigma_factor - 1) < 0.15


# ------------------------------------------------------------------------------------ CSV files
HEADER = "pose,target,j1_deg,j2_deg,j3_deg,j4_deg,j5_deg,j6_deg,x_mm,y_mm,z_mm"


def _row(pose, target, q=(10, -60, 90, -30, 80, 5), p=(100.0, 200.0, 2500.0)):
    return ",".join([str(pose), target, *map(str, q), *map(str, p)])


@pytest.mark.parametrize("rows, words", [
    ([_row(1, "A"), _row(1, "Z")], ["line 3", "(pose 1)", "'target'", "unknown target 'Z'"]),
    ([_row(1, "A"), _row(1, "B", q=(11, -60, 90, -30, 80, 5))],
     ["line 3", "joints differ", "line 2"]),
    ([_row(1, "A"), _row(1, "A")], ["line 3", "target 'A' measured twice", "line 2"]),
    ([_row(1, "A"), _row(1, "")], ["line 3", "'target'", "missing target name"]),
])
def test_position_csv_errors_name_line_and_column(tmp_path, rows, words):
    path = tmp_path / "p.csv"
    path.write_text("\n".join([HEADER, *rows]) + "\n")
    with pytest.raises(InputError) as e:
        read_measurements(path, targets=("A", "B"))
    assert all(w in str(e.value) for w in words), str(e.value)


def test_position_csv_missing_targets_and_round_trip(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("\n".join([HEADER, _row(1, "A"), _row(1, "B"), _row(2, "B", q=(20, -50, 80,
                                                                              -20, 70, 0))]) + "\n")
    m = read_measurements(path, targets=("A", "B"))
    assert m.kind == "position" and m.targets == ("A", "B") and m.p_M.shape == (2, 2, 3)
    assert np.isnan(m.p_M[1, 0]).all() and np.allclose(m.p_M[1, 1], [0.1, 0.2, 2.5])
    out = tmp_path / "back.csv"
    write_measurements(out, m)
    back = read_measurements(out, targets=("A", "B"))
    np.testing.assert_array_equal(back.q, m.q)
    np.testing.assert_allclose(back.p_M, m.p_M, atol=1e-15)
    one = tmp_path / "one.csv"   # one target: the target column may be left out
    one.write_text("pose,j1_deg,j2_deg,j3_deg,j4_deg,j5_deg,j6_deg,x_mm,y_mm,z_mm\n"
                   + _row(1, "x").replace(",x,", ",") + "\n")
    assert read_measurements(one, targets=("A",)).p_M.shape == (1, 1, 3)
    with pytest.raises(InputError, match="has 2 targets"):
        read_measurements(one, targets=("A", "B"))
    with pytest.raises(InputError, match="target column belongs to a position file"):
        bad = tmp_path / "bad.csv"
        bad.write_text(HEADER + ",rx_deg,ry_deg,rz_deg\n")
        read_measurements(bad)


# ------------------------------------------------------------------------ the laser campaign
@pytest.fixture(scope="module")
def laser_campaign(tmp_path_factory):
    """A small laser-tracker campaign (the Diagram, three SMRs) writing its CSV and set-up."""
    from drake_calib.systems.campaign import Scenario, TrackerSpec, run
    tmp = tmp_path_factory.mktemp("laser")
    sc = Scenario(num_configurations=20, num_validation=6, samples_per_pose=3,
                  dwell_time_s=0.8, move_time_s=1.2, truth_samples=40,
                  tracker=TrackerSpec(kind="laser"), output_csv=str(tmp / "laser.csv"))
    return run(scenario=sc), tmp


def test_laser_campaign_validates_as_the_covariance_predicts(laser_campaign):
    out, _ = laser_campaign
    assert out["tracker"] == "laser" and out["status"] == "converged"
    assert out["calibrated"]["angle_deg"] is None                    # no angle is invented
    assert 1 / 1.5 <= out["validation_ratio"] <= 1.5, out["validation_ratio"]
    assert out["truth_rms_mm"] < 0.02 < out["nominal"]["position_mm"]["mean"]


def test_laser_campaign_outputs_calibrate_evaluate_crossval_report(laser_campaign, capsys):
    _, tmp = laser_campaign
    csv, setup, model = tmp / "laser.csv", tmp / "laser.setup.yaml", tmp / "model.yaml"
    assert "measurement: position" in setup.read_text()
    code, out, err = cli(capsys, "calibrate", csv, "--setup", setup, "-o", model, "--json")
    assert code == 0, err
    assert json.loads(out)["residuals"]["kind"] == "position"
    code, out, err = cli(capsys, "evaluate", model, csv, "--json")
    d = json.loads(out)
    assert code == 0 and d["kind"] == "position" and d["calibrated"]["angle_deg"] is None
    assert len(d["calibrated"]["mean_abs"]) == 3
    code, out, err = cli(capsys, "crossval", csv, "--setup", setup, "--k", "4", "--candidates",
                         "geometric", "--json")
    d = json.loads(out)
    assert code == 0 and d["candidates"][0]["angle_deg"] is None
    nf = d["candidates"][0]["calibration"]["noise_floor"]
    assert nf["angle_deg"] is None and nf["position_mm"] < 0.02
    code, _, err = cli(capsys, "report", model, csv, "-o", tmp / "report")
    assert code == 0, err
    summary = (tmp / "report" / "summary.md").read_text()
    assert "positions only" in summary and "rx deg" in summary
    code, out, err = cli(capsys, "identifiability", csv, "--setup", setup, "--json")
    warnings = json.loads(out)["warnings"]      # three SMRs: no instrument note, the UR's axes
    assert code == 0 and json.loads(out)["rank"] == 31
    assert len(warnings) == 1 and "joints 2–3, 3–4 have (nearly) parallel axes" in warnings[0]


def test_pose_selection_on_position_data():
    from drake_calib.tasks.pose_selection import (criterion_value, design_jacobian,
                                                  identifiable_subset, select_poses)
    m = model()
    cand = random_configurations(m, 200, np.random.default_rng(6))
    sub = identifiable_subset(m)
    assert sub.sum() == 31
    idx = select_poses(m, cand, 20, subset=sub)
    rand = np.random.default_rng(7).choice(200, 20, replace=False)
    blocks = design_jacobian(m, cand)[:, :, sub]
    assert blocks.shape[1] == 9                                      # 3 rows per SMR
    assert criterion_value(blocks[idx]) > criterion_value(blocks[rand])


def test_untrusted_rotation_rows_are_masked(paper_exp, tmp_path, capsys):
    """``use_rotation: false``: the fit uses positions only (3 rows per pose), so corrupting
    every measured orientation changes nothing."""
    from drake_calib.paths import data_dir, setups_dir
    setup = tmp_path / "s.yaml"
    setup.write_text((setups_dir() / "paper-experiment.yaml").read_text()
                     + "  use_rotation: false\n")
    csv = data_dir() / "paper_experiment_calibration.csv"
    bad = tmp_path / "bad.csv"
    lines = csv.read_text().splitlines()
    head = [i for i, l in enumerate(lines) if l.startswith("pose,")][0]
    rng = np.random.default_rng(0)
    bad.write_text("\n".join(lines[:head + 1] + [",".join(f.split(",")[:10] + [
        f"{v:.3f}" for v in rng.uniform(-170, 170, 3)]) for f in lines[head + 1:]]) + "\n")
    outs = []
    for data in (csv, bad):
        code, out, err = cli(capsys, "calibrate", data, "--setup", setup, "-o",
                             tmp_path / "m.yaml", "--json")
        assert code == 0, err
        outs.append(json.loads(out)["residuals"]["rms_position_mm"])
    assert outs[0] == pytest.approx(outs[1], rel=1e-6)
