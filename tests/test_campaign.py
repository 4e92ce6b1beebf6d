"""The closed-loop campaign: the actual robot carries its hidden errors, samples are paired with the
joints they were taken at, nothing is measured while moving, runs are reproducible, and the script
writes a CSV that reads back. Short campaigns only (the 30-pose run is the demo)."""
import dataclasses
import importlib.util
import json

import numpy as np

from drake_calib.model.dh import load_dh
from drake_calib.model.kinematic_model import dh_model
from drake_calib.paths import robot_file
import pytest
from pydrake.common import RandomGenerator
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.framework import DiagramBuilder

from drake_calib.io.measurements import read_measurements
from drake_calib.model.poses import log_so3, make_pose
from drake_calib.paths import project_root
from drake_calib.systems.campaign import Scenario, simulate_campaign
from drake_calib.systems.robot import (add_actual_robot, dwell_trajectory, measure_dwells,
                                       settled)
from drake_calib.systems.tracker import band_sigma

SMALL = Scenario(seed=4, num_configurations=6, num_validation=2, samples_per_pose=2,
                 move_time_s=1.0, dwell_time_s=1.0, max_joint_speed_deg_s=120.0)


@pytest.fixture(scope="module")
def campaign():
    return simulate_campaign(SMALL)


def sigma_of(c, X):
    return np.array([band_sigma(np.linalg.norm(x[:3, 3]), c.tracker_config) for x in X])


def test_actual_robot_carries_the_hidden_errors_in_every_context_it_makes():
    e = np.random.default_rng(0).uniform(-1.0, 1.0, 36) * 1e-3   # ~0.06°, 1 mm
    builder = DiagramBuilder()
    X_WB = make_pose(np.eye(3), [0.1, -0.2, 0.05])
    model = dh_model(load_dh(robot_file("ur10")), np.eye(4), make_pose(np.eye(3), [0, 0, 0.1]))
    robot = add_actual_robot(builder, model=model, X_WB=X_WB, hidden_errors=e)
    diagram = builder.Build()
    q = np.array([0.3, -1.0, 1.2, 0.4, 0.5, 0.6])

    def marker(ctx):
        pc = robot.plant.GetMyMutableContextFromRoot(ctx)
        robot.plant.SetPositions(pc, q)
        return robot.plant.EvalBodyPoseInWorld(pc, robot.handles.marker_body).GetAsMatrix4()
    nominal, actual = marker(diagram.CreateDefaultContext()), marker(robot.create_context(diagram))
    assert np.linalg.norm((X_WB @ nominal)[:3, 3] - actual[:3, 3]) > 1e-3
    np.testing.assert_allclose(actual, robot.model().poses(q[None], e)[0], atol=1e-12)
    # a default Context holds the URDF defaults: nominal links, base weld at the world origin
    np.testing.assert_allclose(X_WB @ nominal, robot.model().poses(q[None])[0], atol=1e-12)
    # SetRandomContext resets parameters to the (nominal) defaults: errors must come after it.
    ctx = robot.create_context(diagram, RandomGenerator(5))
    np.testing.assert_allclose(marker(ctx), actual, atol=1e-12)
    diagram.SetRandomContext(ctx, RandomGenerator(5))
    np.testing.assert_allclose(marker(ctx), nominal, atol=1e-12)
    assert np.linalg.norm(nominal[:3, 3] - actual[:3, 3]) > 0.1   # X_WB is lost as well


def test_measurements_agree_with_the_true_robot_not_the_nominal(campaign):
    c, K = campaign, SMALL.samples_per_pose
    assert len(c.calibration) == 6 and len(c.validation) == 2 and not c.skipped
    for m in (c.calibration, c.validation):
        X_true = c.model.poses(m.q, c.e_true)
        dp = m.X_MR[:, :3, 3] - X_true[:, :3, 3]
        assert np.all(np.abs(dp) < 5 * sigma_of(c, X_true)[:, None] / np.sqrt(K))
        dw = log_so3(m.X_MR[:, :3, :3] @ np.swapaxes(X_true[:, :3, :3], 1, 2))
        assert np.all(np.abs(dw) < 5 * c.tracker_config.orientation_sigma / np.sqrt(K))
        assert np.all(np.linalg.norm(m.X_MR[:, :3, 3] - c.model.poses(m.q)[:, :3, 3], axis=1)
                      > 1e-3)
        # the encoders report the commanded joints once settled (errors are kinematic only)
        ids = m.pose_ids - 1
        assert np.abs(m.q - c.targets[ids]).max() < SMALL.settle_position_rad


def test_each_sample_is_paired_with_the_joints_it_was_taken_at(campaign):
    """Also while the arm moves fast (> 0.3 rad/s): the true pose at the paired q matches within
    noise, and pairing with the neighbouring log entry (the logger's off-by-one) would not."""
    c, log = campaign, campaign.log
    ok = log["valid"] & (np.max(np.abs(log["v"]), axis=1) > 0.3)
    assert ok.sum() > 20

    def err(shift):
        i = np.flatnonzero(ok)
        i = i[(i + shift >= 0) & (i + shift < len(log["t"]))]
        X = c.model.poses(log["q"][i + shift], c.e_true)
        return np.abs(log["X_MR"][i, :3, 3] - X[:, :3, 3]).max(axis=1) / sigma_of(c, log["X_MR"][i])
    # Drake's default sampled plant ports would put every fast sample ~20σ off (one 1 ms step)
    assert err(0).max() < 6.0
    assert np.median(err(1)) > 20.0 and np.median(err(-1)) > 20.0


def test_no_measurement_while_moving(campaign):
    c, log, s = campaign, campaign.log, SMALL
    for pid, times in c.sample_times.items():
        assert len(times) == s.samples_per_pose
        for t in times:
            w = (log["t"] >= t - s.settle_window_s - 1e-9) & (log["t"] <= t + 1e-9)
            assert w.sum() >= 4
            assert np.abs(log["v"][w]).max() < s.settle_velocity_rad_s
            assert np.abs(log["q"][w] - log["q_cmd"][w]).max() < s.settle_position_rad
            assert np.all(log["q_cmd"][w] == c.targets[pid - 1])   # the move has ended
    # and the arm really moved between the dwells
    assert np.abs(log["v"]).max() > 1.0


def test_same_seed_reproduces_the_measurements_another_seed_does_not(campaign):
    again = simulate_campaign(SMALL)
    for a, b in zip((campaign.calibration, campaign.validation),
                    (again.calibration, again.validation)):
        assert np.array_equal(a.q, b.q) and np.array_equal(a.X_MR, b.X_MR)
    other = simulate_campaign(dataclasses.replace(SMALL, seed=5))
    assert not np.allclose(other.calibration.q, campaign.calibration.q)
    assert not np.allclose(other.e_true, campaign.e_true)


def test_settle_rule_and_skips_on_synthetic_logs():
    t = np.arange(40) / 40.0
    q_cmd = np.zeros((40, 6))
    q = np.zeros((40, 6))
    q[:10, 0] = np.linspace(0.1, 0.0, 10)       # still converging for the first 10 samples
    v = np.zeros((40, 6))
    v[:10, 0] = -0.4
    ok = settled(t, q, v, q_cmd, window=0.1)
    assert not ok[:14].any() and ok[14:].all()  # 4 clean samples (0.1 s) after the last bad one
    valid = np.ones(40, bool)
    valid[20:] = False
    log = {"t": t, "q": q, "v": v, "q_cmd": q_cmd, "X_MR": np.tile(np.eye(4), (40, 1, 1)),
           "valid": valid}
    done, skipped = measure_dwells(log, [(0.0, 0.3), (0.0, 0.9), (0.5, 0.9)], 5, window=0.1)
    assert list(done) == [1] and np.allclose(done[1][2], t[14:19])
    assert skipped[0][0] == 1 and "never settled" in skipped[0][1]
    assert skipped[1][0] == 3 and "0 valid settled samples < 5" in skipped[1][1]


def test_dwell_trajectory_moves_smoothly_and_dwells():
    qs = np.array([[1.0, 0, 0, 0, 0, 0], [1.0, -2.0, 0.5, 0, 0, 0]])
    traj, windows = dwell_trajectory(np.zeros(6), qs, move_time=1.0, dwell_time=0.5, max_speed=1.0)
    for q, (a, b) in zip(qs, windows):
        for t in np.linspace(a, b, 5):
            np.testing.assert_allclose(traj.value(t).ravel(), q, atol=1e-12)
            np.testing.assert_allclose(traj.EvalDerivative(t, 1).ravel(), 0.0, atol=1e-12)
    assert windows[1][0] - windows[0][1] == pytest.approx(3.0)   # 1.5·|Δq|/v_max = 3 s
    speed = [np.abs(traj.EvalDerivative(t, 1)).max() for t in np.linspace(0, traj.end_time(), 999)]
    assert max(speed) <= 1.0 + 1e-9


def test_script_writes_a_csv_that_reads_back(campaign, tmp_path, capsys):
    spec = importlib.util.spec_from_file_location(
        "calibration_campaign", project_root() / "sims" / "calibration_campaign.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    yaml_file = tmp_path / "s.yaml"
    yaml_file.write_text("seed: 4\nnum_configurations: 6\nnum_validation: 2\nsamples_per_pose: 2\n"
                         "move_time_s: 1.0\ndwell_time_s: 1.0\nmax_joint_speed_deg_s: 120\n"
                         "truth_samples: 20\n")
    csv = tmp_path / "campaign.csv"
    assert script.main(["--scenario", str(yaml_file), "--json", "--output-csv", str(csv)]) == 0
    out = json.loads(capsys.readouterr().out)
    meas = read_measurements(csv)
    assert len(meas) == out["calibration_poses"] == 6 and out["validation_poses"] == 2
    assert out["status"] == "converged"
    assert out["real_time_factor"] > 0 and out["nominal"]["position_mm"]["rms"] > 1.0
    for key in ("truth_rms_mm", "predicted_rms_mm", "status", "calibrated"):
        assert key in out
    # the file holds the same numbers as the campaign (same seed as SMALL)
    c = campaign
    np.testing.assert_allclose(meas.q, c.calibration.q, atol=1e-12)
    np.testing.assert_allclose(meas.X_MR, c.calibration.X_MR, atol=1e-9)
    # yaml_load_typed fills nested specs and keeps the defaults of unnamed fields
    s = yaml_load_typed(schema=Scenario, data="tracker: {position_mm: [2600, 0, 900]}\n"
                        "marker: {translation_mm: [0, 0, 100]}\n", defaults=Scenario())
    assert s.tracker.position_mm == [2600, 0, 900] and s.tracker.rate_hz == 40.0
    assert s.marker.translation_mm == [0, 0, 100] and s.num_configurations == 30


def test_a_tracker_on_the_ceiling_looking_straight_down_has_a_proper_frame():
    """Looking straight down, "image x horizontal" does not fix x: the frame is still a proper
    rotation with +z down, image x along world +x, and a point straight below the tracker lies on
    its optical axis at the right depth; position = look_at is one clear error."""
    from drake_calib.errors import InputError
    from drake_calib.systems.campaign import TrackerSpec
    spec = TrackerSpec(position_mm=[300.0, -200.0, 3500.0], look_at_mm=[300.0, -200.0, 0.0])
    X_WM = spec.X_WM()
    R = X_WM[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(R[:, 0], [1.0, 0.0, 0.0], atol=1e-12)
    p_W = np.array([0.3, -0.2, 1.0])                        # 2.5 m below the cameras
    np.testing.assert_allclose(R.T @ (p_W - X_WM[:3, 3]), [0.0, 0.0, 2.5], atol=1e-12)
    spec.config()                                            # builds without NaN
    assert np.isfinite(spec.config().X_WM).all()
    tilted = TrackerSpec(position_mm=[2500.0, 0.0, 1000.0], look_at_mm=[0.0, 0.0, 500.0]).X_WM()
    assert abs(tilted[2, 0]) < 1e-12                        # the usual case: image x horizontal
    with pytest.raises(InputError, match="coincide"):
        TrackerSpec(position_mm=[1.0, 2.0, 3.0], look_at_mm=[1.0, 2.0, 3.0]).X_WM()
