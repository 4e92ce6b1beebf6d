"""A closed-loop calibration campaign as one Drake Diagram, after Drake's ``hardware_sim.py``.

The Diagram: the actual robot (hidden errors, :mod:`drake_calib.systems.robot`) tracked by an
``InverseDynamicsController`` through a ``TrajectorySource`` that visits every configuration and
dwells there; an ``OpticalTracker`` with its ``RandomSource``; ``VectorLogSink`` s at the tracker
rate for the tracker outputs, the plant state and the commanded state; optionally Meshcat.

:func:`run` plans ``num_configurations`` calibration and ``num_validation`` validation
configurations (uniform in the joint ranges, kept when the *nominal* model puts the marker where
the tracker sees it and every link origin, the marker and the pin tip above ``min_link_height_mm``),
simulates the whole campaign, measures each configuration as the mean of ``samples_per_pose``
valid tracker samples taken once settled (:func:`~drake_calib.systems.robot.settled`), writes the
calibration CSV (SPEC §7), identifies the 36 errors and validates.

**Pairing samples with joints.** A periodic logger publishes at t_k = k/rate *before* the discrete
updates at t_k. So plant-state log entry k is the state the tracker read at t_k (both see the state
before the plant's update at t_k), while tracker log entry k holds the sample taken at t_{k−1}: the
sample taken at t_k is tracker entry k + 1.
"""
import dataclasses
import time
from typing import Optional

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.geometry import Box, Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Rgba
from pydrake.math import RigidTransform
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_calib.estimation.problem import CalibrationProblem
from drake_calib.estimation.result import predicted_pose_std
from drake_calib.estimation.solvers import identify
from drake_calib.io.setup import PoseSpec, pose_matrix
from drake_calib.io.measurements import Measurements, write_measurements
from drake_calib.files import write_text_atomic
from drake_calib.model.dh import load_dh
from drake_calib.model.kinematic_model import KinematicModel
from drake_calib.model.poses import error_stats, invert, make_pose
from drake_calib.paths import robot_file
from drake_calib.systems.robot import (add_actual_robot, add_joint_controller, dwell_trajectory,
                                       measure_dwells, nearest_order, plan_configurations)
from drake_calib.tasks.pose_selection import select_poses
from drake_calib.systems.tracker import (OpticalTrackerConfig, add_tracker_with_noise, band_sigma,
                                         unpack_measured_poses)


@dataclasses.dataclass
class HiddenErrors:
    """The true robot's errors: magnitudes (mm, deg) with random signs from the seed, as in the
    study's simulation (base 0.5, DH 0.3, marker 0.5), or ``values``: all 36 in mm/deg."""
    base_mm: float = 0.5
    base_deg: float = 0.5
    dh_mm: float = 0.3
    dh_deg: float = 0.3
    marker_mm: float = 0.5
    marker_deg: float = 0.5
    random_signs: bool = True
    values: Optional[list[float]] = None


@dataclasses.dataclass
class TrackerSpec:
    """Tracker pose (cameras at ``position_mm`` looking at ``look_at_mm``, world frame) and the
    ``OpticalTrackerConfig`` fields in file units."""
    position_mm: list[float] = dataclasses.field(default_factory=lambda: [2500.0, 0.0, 1000.0])
    look_at_mm: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 500.0])
    rate_hz: float = 40.0
    min_range_mm: float = 2000.0
    max_range_mm: float = 5000.0
    half_fov_deg: list[float] = dataclasses.field(default_factory=lambda: [30.0, 25.0])
    position_sigma_bands_mm: list[list[float]] = dataclasses.field(default_factory=lambda: [
        [2000.0, 3000.0, 0.08], [3000.0, 4000.0, 0.14], [4000.0, 5000.0, 0.21]])
    orientation_sigma_deg: float = 0.05
    noise: str = "gaussian"

    def config(self) -> OpticalTrackerConfig:
        p, target = np.array(self.position_mm) * 1e-3, np.array(self.look_at_mm) * 1e-3
        z = (target - p) / np.linalg.norm(target - p)
        x = np.cross(z, [0.0, 0.0, 1.0])          # image x horizontal, image y pointing down
        x /= np.linalg.norm(x)
        return OpticalTrackerConfig(
            rate_hz=self.rate_hz, X_WM=make_pose(np.column_stack([x, np.cross(z, x), z]), p),
            min_range=self.min_range_mm * 1e-3, max_range=self.max_range_mm * 1e-3,
            half_fov_deg=tuple(self.half_fov_deg),
            position_sigma_bands=tuple(tuple(v * 1e-3 for v in b)
                                       for b in self.position_sigma_bands_mm),
            orientation_sigma=float(np.radians(self.orientation_sigma_deg)), noise=self.noise)


@dataclasses.dataclass
class Scenario:
    """One campaign; loadable with ``yaml_load_typed`` (a YAML map is merged into the defaults:
    ``marker: {translation_mm: …}`` keeps the default ``euler_deg``). Times in s; controller gains
    in 1/s², 1/s, 1/s³ (see ``add_joint_controller``)."""
    robot: str = "ur10"
    seed: int = 0
    num_configurations: int = 30
    num_validation: int = 20
    samples_per_pose: int = 8
    hidden_errors: HiddenErrors = dataclasses.field(default_factory=HiddenErrors)
    tracker: TrackerSpec = dataclasses.field(default_factory=TrackerSpec)
    base: PoseSpec = dataclasses.field(default_factory=PoseSpec)       # X_WB
    marker: PoseSpec = dataclasses.field(default_factory=lambda: PoseSpec(  # X_ER: the study's
        translation_mm=[0.0, -98.5, 103.5], euler_deg=[-90.0, 0.0, 0.0]))  # experiment marker
    joint_lower_deg: list[float] = dataclasses.field(
        default_factory=lambda: [-180.0, -180.0, -160.0, -180.0, -180.0, -180.0])
    joint_upper_deg: list[float] = dataclasses.field(
        default_factory=lambda: [180.0, 180.0, 160.0, 180.0, 180.0, 180.0])
    min_link_height_mm: float = 50.0
    move_time_s: float = 2.0
    max_joint_speed_deg_s: float = 60.0
    dwell_time_s: float = 1.5
    settle_window_s: float = 0.1
    settle_velocity_rad_s: float = 1e-3
    settle_position_rad: float = 1e-4
    kp: float = 400.0
    kd: float = 40.0
    ki: float = 2000.0
    time_step_s: float = 1e-3
    method: str = "lm"
    selection: str = "random"        # random | d-optimal (calibration poses; see pose_selection)
    selection_candidates: int = 300
    truth_samples: int = 200
    output_csv: Optional[str] = None
    meshcat_html: Optional[str] = None


def hidden_errors(scenario: Scenario, model) -> np.ndarray:
    """The 36 true errors (SI) of ``scenario`` in ``model``'s parameter order."""
    h, P = scenario.hidden_errors, model.parameters
    if h.values is not None:
        if len(h.values) != len(P):
            raise ValueError(f"hidden_errors.values needs {len(P)} values (mm, deg)")
        return P.from_display(np.asarray(h.values, float))
    mag = np.array([getattr(h, f"{p.group}_{p.unit}") for p in P.params])
    signs = (np.random.default_rng([scenario.seed, 1]).choice([-1.0, 1.0], len(mag))
             if h.random_signs else np.ones(len(mag)))
    return P.from_display(mag * signs)


@dataclasses.dataclass
class Campaign:
    """A simulated campaign: set-up, the per-configuration measurements and the logs (SI)."""
    scenario: Scenario
    model: KinematicModel          # nominal model seen from the tracker (X_MB = X_WM⁻¹·X_WB)
    e_true: np.ndarray             # the hidden errors: model.poses(q, e_true) is the true robot
    tracker_config: OpticalTrackerConfig
    targets: np.ndarray            # (N + M, n) commanded configurations, in visiting order
    is_validation: np.ndarray      # (N + M,) bool; pose id k + 1 is targets[k]
    calibration: Measurements
    validation: Measurements
    skipped: list                  # (pose id, reason)
    sample_times: dict             # pose id -> times of the tracker samples averaged
    log: dict                      # per tracker sample t_k: t, q, v, q_cmd, X_MR, valid
    sim_time: float
    wall_time: float
    meshcat: str = "off"


def _add_meshcat(builder, scene_graph, X_WM, say):
    """Meshcat and its visualizer, or (None, None, reason) when Meshcat cannot start."""
    try:
        meshcat = Meshcat()
        vis = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat,
                                             MeshcatVisualizerParams(publish_period=0.1))
        meshcat.SetObject("tracker", Box(0.1, 0.3, 0.08), Rgba(0.1, 0.1, 0.1, 1.0))
        meshcat.SetTransform("tracker", RigidTransform(X_WM))
        return meshcat, vis, "recording"
    except Exception as exc:  # e.g. no free port: report and continue without
        say(f"meshcat unavailable: {exc}")
        return None, None, f"unavailable: {exc}"


def _ranges(scenario: Scenario) -> dict:
    return {"lower": np.radians(scenario.joint_lower_deg),
            "upper": np.radians(scenario.joint_upper_deg),
            "min_height": scenario.min_link_height_mm * 1e-3}


def simulate_campaign(scenario: Scenario, progress=None) -> Campaign:
    """Plan, build and simulate the campaign; measure every configuration that settles."""
    say = progress or (lambda msg: None)
    table, X_WB = load_dh(robot_file(scenario.robot)), pose_matrix(scenario.base, "base")
    X_ER = pose_matrix(scenario.marker, "marker")
    tc = scenario.tracker.config()
    model = KinematicModel(table, invert(tc.X_WM) @ X_WB, X_ER)
    e_true = hidden_errors(scenario, model)
    n_cal, n = scenario.num_configurations, table.num_joints
    rng, M = np.random.default_rng([scenario.seed, 2]), scenario.selection_candidates
    if scenario.selection not in ("random", "d-optimal"):
        raise ValueError(f"selection must be 'random' or 'd-optimal', got {scenario.selection!r}")
    if scenario.selection == "random":
        q_all = plan_configurations(model, X_WB, tc, n_cal + scenario.num_validation, rng,
                                    **_ranges(scenario))
    else:   # D-optimal calibration poses from M visible candidates; validation stays random
        cand = plan_configurations(model, X_WB, tc, M + scenario.num_validation, rng,
                                   **_ranges(scenario))
        q_all = np.concatenate([cand[select_poses(model, cand[:M], n_cal)], cand[M:]])
    q0 = np.zeros(n)
    order = nearest_order(q0, q_all[:n_cal])
    last = q_all[order[-1]] if n_cal else q0
    order = np.concatenate([order, n_cal + nearest_order(last, q_all[n_cal:])]).astype(int)
    targets, is_val = q_all[order], order >= n_cal
    traj, windows = dwell_trajectory(q0, targets, move_time=scenario.move_time_s,
                                     dwell_time=scenario.dwell_time_s,
                                     max_speed=np.radians(scenario.max_joint_speed_deg_s))
    builder = DiagramBuilder()
    robot = add_actual_robot(builder, table=table, X_ER=X_ER, X_WB=X_WB, hidden_errors=e_true,
                             time_step=scenario.time_step_s)
    _, desired = add_joint_controller(builder, robot, traj, kp=scenario.kp, kd=scenario.kd,
                                      ki=scenario.ki)
    tracker = add_tracker_with_noise(builder, robot.plant,
                                     [(robot.handles.marker_body, np.eye(4))], tc)
    logs = [LogVectorOutput(port, builder, 1.0 / tc.rate_hz) for port in (
        tracker.get_measured_poses_output_port(), tracker.get_valid_output_port(),
        robot.plant.get_state_output_port(robot.handles.model_instance), desired.get_output_port())]
    meshcat, vis, status = (_add_meshcat(builder, robot.scene_graph, tc.X_WM, say)
                            if scenario.meshcat_html else (None, None, "off"))
    diagram = builder.Build()
    context = robot.create_context(diagram, RandomGenerator(scenario.seed))
    simulator = Simulator(diagram, context)
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="explicit_euler",
                                         max_step_size=scenario.time_step_s), simulator)
    if vis is not None:
        vis.StartRecording(False)
    say(f"simulating {len(targets)} configurations, {traj.end_time():.1f} s ...")
    t0 = time.perf_counter()
    simulator.AdvanceTo(traj.end_time())
    wall = time.perf_counter() - t0
    if vis is not None:
        vis.StopRecording()
        vis.PublishRecording()
        write_text_atomic(scenario.meshcat_html, meshcat.StaticHtml())
        status = f"wrote {scenario.meshcat_html}"
    poses, valid, state, cmd = (lg.FindLog(context).data() for lg in logs)
    t = logs[2].FindLog(context).sample_times()
    L = min(poses.shape[1], state.shape[1]) - 1   # tracker entry k + 1 <-> state entry k
    log = {"t": t[:L], "q": state[:n, :L].T, "v": state[n:, :L].T, "q_cmd": cmd[:n, :L].T,
           "X_MR": unpack_measured_poses(poses[:, 1:L + 1].T)[:, 0],
           "valid": valid[0, 1:L + 1] > 0.5}
    done, skipped = measure_dwells(log, windows, scenario.samples_per_pose,
                                   velocity_tol=scenario.settle_velocity_rad_s,
                                   position_tol=scenario.settle_position_rad,
                                   window=scenario.settle_window_s)
    cal, val = (Measurements(np.array([k + 1 for k in ks], np.int64),
                             np.array([done[k][0] for k in ks]).reshape(-1, n),
                             np.array([done[k][1] for k in ks]).reshape(-1, 4, 4), "simulation")
                for ks in ([k for k in done if is_val[k] == v] for v in (False, True)))
    times = {k + 1: done[k][2] for k in done}
    return Campaign(scenario, model, e_true, tc, targets, is_val, cal, val, skipped, times,
                    log, float(traj.end_time()), wall, status)


def run(*, scenario: Scenario, progress=None) -> dict:
    """Simulate, write the CSV, identify, validate. Returns a JSON-able dict (mm, deg): pose
    counts, skips, ``error_stats`` of the nominal and calibrated model on the validation poses,
    RMS position error vs the hidden truth (``truth_samples`` pre-filtered configurations; and at
    the validation ones), the RMS position std the covariance predicts at the validation poses,
    the validation RMS expected from it plus tracker noise, their ratio, timing, status."""
    say = progress or (lambda msg: None)
    c = simulate_campaign(scenario, progress)
    say(f"simulated {c.sim_time:.1f} s in {c.wall_time:.2f} s (real-time factor "
        f"{c.sim_time / c.wall_time:.1f}); {len(c.skipped)} configurations skipped")
    for pid, why in c.skipped:
        say(f"  configuration {pid} skipped: {why}")
    tc, K, model, cal, val = (c.tracker_config, scenario.samples_per_pose, c.model,
                              c.calibration, c.validation)
    uniform = 1.0 / np.sqrt(3.0) if tc.noise == "uniform" else 1.0

    def sigma(X):   # per-axis 1σ of one tracker sample at each pose (m)
        return np.array([band_sigma(np.linalg.norm(x[:3, 3]), tc) for x in X]) * uniform
    if scenario.output_csv:
        write_measurements(scenario.output_csv, cal, comment=(
            f"simulated campaign: robot {scenario.robot}, seed {scenario.seed}, "
            f"{K} tracker samples averaged per pose"))
        say(f"wrote {scenario.output_csv} ({len(cal)} poses)")
    problem = CalibrationProblem(model, cal.q, cal.X_MR,
                                 sigma_position=float(np.sqrt(np.mean(sigma(cal.X_MR) ** 2) / K)),
                                 sigma_rotation=tc.orientation_sigma * uniform / np.sqrt(K))
    result = identify(problem, method=scenario.method)
    say(result.summary(model.parameters.names))

    def truth_rms(q):
        d = (model.poses(q, result.e) - model.poses(q, c.e_true))[:, :3, 3]
        return float(np.sqrt(np.mean(np.sum(d ** 2, 1)))) * 1e3
    q_truth = plan_configurations(model, tc.X_WM @ model.X_MB, tc, scenario.truth_samples,
                                  np.random.default_rng([scenario.seed, 3]), **_ranges(scenario))
    pred = predicted_pose_std(model, result.covariance, val.q, result.e)[:, 0]
    stats = error_stats(model.poses(val.q, result.e), val.X_MR, "XYZ")
    expected = float(np.sqrt(np.mean(pred ** 2 + 3 * sigma(val.X_MR) ** 2 / K))) * 1e3
    return {"calibration_poses": len(cal), "validation_poses": len(val),
            "skipped": [list(s) for s in c.skipped],
            "nominal": error_stats(model.poses(val.q), val.X_MR, "XYZ"), "calibrated": stats,
            "truth_rms_mm": truth_rms(q_truth), "truth_validation_rms_mm": truth_rms(val.q),
            "predicted_rms_mm": float(np.sqrt(np.mean(pred ** 2))) * 1e3,
            "expected_validation_rms_mm": expected,
            "validation_ratio": stats["position_mm"]["rms"] / expected,
            "sim_time_s": c.sim_time, "wall_time_s": c.wall_time,
            "real_time_factor": c.sim_time / c.wall_time, "status": result.status,
            "meshcat": c.meshcat}
