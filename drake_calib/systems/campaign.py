"""A closed-loop calibration campaign as one Drake Diagram, after Drake's ``hardware_sim.py``.

The Diagram: the actual robot (hidden errors, :mod:`drake_calib.systems.robot`) tracked by an
``InverseDynamicsController`` through a ``TrajectorySource`` that visits every configuration and
dwells there; an ``OpticalTracker`` with its ``RandomSource``; ``VectorLogSink`` s at the tracker
rate for the tracker outputs, the plant state and the commanded state; optionally Meshcat.

:func:`run` plans ``num_configurations`` calibration and ``num_validation`` validation
configurations (uniform in the joint ranges, kept when the *nominal* model puts the marker where
the tracker sees it and every link origin, the marker and the pin tip above ``min_link_height_mm``),
simulates the whole campaign, measures each configuration as the mean of ``samples_per_pose``
valid tracker samples taken once settled (:func:`~drake_calib.systems.robot.settled`), identifies
the 36 errors and validates. When the identification converged it writes, all or none, the
calibration CSV (SPEC §7), beside it the set-up that calibrates it (``<name>.setup.yaml``:
robot, nominal marker and base, the tracker's noise as weights) and the Meshcat recording.

**Cartesian poses** (``poses: {kind: cartesian, …}``,
:mod:`drake_calib.systems.campaign_cartesian`): the ``TrajectorySource`` is replaced by a
``CartesianReference`` of the listed poses feeding ``ModelIK`` on the nominal model, whose
``desired_state`` and ``desired_acceleration`` drive the same ``InverseDynamicsController``; the
IK's ``desired_state`` is logged as the commanded state (the settle rule compares with it) and
its ``valid`` as well (a dwell where it is 0 is skipped). The robot starts at rest at the first
pose's IK solution.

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
from drake_calib.estimation.result import predicted_tool_std
from drake_calib.evaluation import stats as evaluation_stats
from drake_calib.estimation.solvers import identify
from drake_calib.errors import CalibrationError, InputError, check_number
from drake_calib.files import write_files
from drake_calib.io.measurements import Measurements, measurements_text
from drake_calib.io.model_file import yaml_text
from drake_calib.io.setup import PoseSpec, pose_matrix
from drake_calib.model.kinematic_model import KinematicModel, build_model
from drake_calib.model.spec import ChainSpec, Marker, ModelSpec, Targets
from drake_calib.model.synthetic import hidden_errors as synthetic_hidden_errors
from drake_calib.model.poses import invert, make_pose
from drake_calib.progress import Ticker
from drake_calib.systems.campaign_cartesian import (PosesSpec, add_cartesian_drive,
                                                    deviation_report, plan_cartesian,
                                                    validate_poses)
from drake_calib.systems.robot import (PIN_LENGTH, add_actual_robot, add_joint_controller, dwell_trajectory,
                                       measure_dwells, nearest_order)
from drake_calib.tasks.pose_selection import candidate_configurations, select_poses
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
class SMRSpec:
    """A spherically mounted retroreflector on the flange: its name (the CSV's ``target``), its
    centre and the direction its opening faces, both in the flange frame (mm, unit vector)."""
    name: str = "A"
    translation_mm: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 100.0])
    axis: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 1.0])


def _default_smrs() -> list:
    return [SMRSpec("A", [0.0, 0.0, 100.0]), SMRSpec("B", [80.0, 0.0, 60.0]),
            SMRSpec("C", [0.0, 80.0, 60.0])]


@dataclasses.dataclass
class LaserSpec:
    """A laser tracker (``tracker: {kind: laser}``): the SMRs it measures and its
    :class:`~drake_calib.systems.laser_tracker.LaserTrackerConfig` in file units. The noise
    default is the AT960's maximum permissible error 15 µm + 6 µm/m read as 2σ (SPEC §8)."""
    smrs: list[SMRSpec] = dataclasses.field(default_factory=_default_smrs)
    sigma_constant_um: float = 7.5
    sigma_per_m_um: float = 3.0
    acceptance_half_angle_deg: float = 30.0
    min_range_mm: float = 1500.0
    max_range_mm: float = 40000.0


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
    kind: str = "optical"            # optical (6-DOF marker poses) | laser (SMR positions)
    laser: LaserSpec = dataclasses.field(default_factory=LaserSpec)

    def X_WM(self) -> np.ndarray:
        """The tracker frame M in the world: at ``position_mm``, +z towards ``look_at_mm``; image
        x horizontal (image y pointing down). Looking straight down or up (within 0.06°), where
        "horizontal" does not fix x, image x is world +x projected onto the image plane."""
        p, target = np.array(self.position_mm) * 1e-3, np.array(self.look_at_mm) * 1e-3
        distance = np.linalg.norm(target - p)
        if not distance > 1e-6:
            raise InputError(f"tracker: position_mm {list(self.position_mm)} and look_at_mm "
                             f"{list(self.look_at_mm)} coincide: the viewing direction is undefined")
        z = (target - p) / distance
        x = np.cross(z, [0.0, 0.0, 1.0])
        if np.linalg.norm(x) < 1e-3:              # vertical line of sight
            x = np.array([1.0, 0.0, 0.0]) - z[0] * z
        x /= np.linalg.norm(x)
        return make_pose(np.column_stack([x, np.cross(z, x), z]), p)

    def laser_config(self):
        from drake_calib.systems.laser_tracker import LaserTrackerConfig
        L = self.laser
        return LaserTrackerConfig(rate_hz=self.rate_hz, X_WM=self.X_WM(),
                                  min_range=L.min_range_mm * 1e-3, max_range=L.max_range_mm * 1e-3,
                                  acceptance_half_angle_deg=L.acceptance_half_angle_deg,
                                  sigma_constant_m=L.sigma_constant_um * 1e-6,
                                  sigma_per_m=L.sigma_per_m_um * 1e-6)

    def targets(self) -> Targets:
        return Targets(tuple(s.name for s in self.laser.smrs),
                       np.array([s.translation_mm for s in self.laser.smrs], float) * 1e-3)

    def config(self) -> OpticalTrackerConfig:
        return OpticalTrackerConfig(
            rate_hz=self.rate_hz, X_WM=self.X_WM(),
            min_range=self.min_range_mm * 1e-3, max_range=self.max_range_mm * 1e-3,
            half_fov_deg=tuple(self.half_fov_deg),
            position_sigma_bands=tuple(tuple(v * 1e-3 for v in b)
                                       for b in self.position_sigma_bands_mm),
            orientation_sigma=float(np.radians(self.orientation_sigma_deg)), noise=self.noise)


@dataclasses.dataclass
class Scenario:
    """One campaign; loadable with ``yaml_load_typed`` (a YAML map is merged into the defaults:
    ``marker: {translation_mm: …}`` keeps the default ``euler_deg``). Times in s; controller gains
    in 1/s², 1/s, 1/s³ (see ``add_joint_controller``).

    ``poses`` says what is commanded (:class:`~drake_calib.systems.campaign_cartesian.PosesSpec`).
    By default (``kind: joint``) the campaign plans ``num_configurations`` + ``num_validation``
    configurations and plays them as a joint trajectory. ``kind: cartesian`` commands the listed
    marker (or flange) poses instead, in the world frame W, mm and degrees::

        poses:
          kind: cartesian
          target: flange                 # or marker (the frame the tracker measures)
          seed_joints_deg: [0, -90, 90, -90, -90, 0]   # the first pose's IK starts here
          calibration:                   # euler_deg in the sequence `euler` (default XYZ)
            - {translation_mm: [-450, -350, 250], euler_deg: [155, 20, -150]}
            - {translation_mm: [-800, -350, 250], euler_deg: [180, -20, -110]}
          validation:
            - {translation_mm: [-800, 0, 500], euler_deg: [180, 0, -90]}

    through CartesianReference → ModelIK on the nominal model → the same joint controller (a
    straight min-jerk move from each pose to the next, then ``dwell_time_s`` where the tracker
    measures as usual; ``num_configurations``, ``num_validation`` and ``selection`` are unused,
    ``joint_lower_deg`` … ``joint_upper_deg`` bound the IK). A pose that the nominal model cannot
    reach, that the tracker cannot see, or a move that crosses a singularity, a joint limit or
    ``min_link_height_mm`` is refused before simulating, naming the pose. Adding this field
    changed the study hash of every sweep (:mod:`drake_calib.tasks.study` hashes the resolved
    scenario): a results CSV written before it does not resume."""
    robot: str = "ur10"
    chain: Optional[ChainSpec] = None     # URDF/SDF robots: the links bounding the chain
    seed: int = 0
    num_configurations: int = 30
    num_validation: int = 20
    samples_per_pose: int = 8
    hidden_errors: HiddenErrors = dataclasses.field(default_factory=HiddenErrors)
    tracker: TrackerSpec = dataclasses.field(default_factory=TrackerSpec)
    base: PoseSpec = dataclasses.field(default_factory=PoseSpec)       # X_WB
    marker: PoseSpec = dataclasses.field(default_factory=lambda: PoseSpec(  # X_ER: the study's
        translation_mm=[0.0, -98.5, 103.5], euler_deg=[-90.0, 0.0, 0.0]))  # experiment marker
    # where configurations are drawn, per joint (deg; mm for prismatic joints); None: the
    # robot's limits (revolute joints within ±180°). The default keeps a UR's elbow off ±160°.
    joint_lower_deg: Optional[list[float]] = dataclasses.field(
        default_factory=lambda: [-180.0, -180.0, -160.0, -180.0, -180.0, -180.0])
    joint_upper_deg: Optional[list[float]] = dataclasses.field(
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
    # what is commanded: the planned joint trajectory (kind: joint, the default) or the listed
    # Cartesian poses through CartesianReference → ModelIK (kind: cartesian); see PosesSpec
    poses: PosesSpec = dataclasses.field(default_factory=PosesSpec)
    output_csv: Optional[str] = None
    meshcat_html: Optional[str] = None


def validate_scenario(sc: Scenario, where: str) -> Scenario:
    """Refuse values that cannot give a campaign (naming the field); returns ``sc``."""
    for field, low in (("num_configurations", 1), ("num_validation", 1), ("samples_per_pose", 1),
                       ("selection_candidates", 1), ("truth_samples", 1)):
        if not isinstance(getattr(sc, field), int) or getattr(sc, field) < low:
            raise InputError(f"{where}: {field}: {getattr(sc, field)!r} must be an integer ≥ {low}")
    if sc.seed < 0:
        raise InputError(f"{where}: seed: {sc.seed} must be ≥ 0")
    for field in ("move_time_s", "dwell_time_s", "settle_window_s", "settle_velocity_rad_s",
                  "settle_position_rad", "kp", "kd", "time_step_s", "max_joint_speed_deg_s"):
        check_number(getattr(sc, field), f"{where}: {field}", low=0.0, low_open=True, high=1e6)
    check_number(sc.ki, f"{where}: ki", low=0.0, high=1e6)
    check_number(sc.min_link_height_mm, f"{where}: min_link_height_mm", low=-1e4, high=1e4)
    if sc.selection not in ("random", "d-optimal"):
        raise InputError(f"{where}: selection: {sc.selection!r} is not 'random' or 'd-optimal'")
    if sc.selection == "d-optimal" and sc.selection_candidates < sc.num_configurations:
        raise InputError(f"{where}: selection_candidates ({sc.selection_candidates}) must be at "
                         f"least num_configurations ({sc.num_configurations})")
    if (sc.joint_lower_deg is None) != (sc.joint_upper_deg is None) or (
            sc.joint_lower_deg is not None and (
                len(sc.joint_lower_deg) != len(sc.joint_upper_deg) or any(
                    not lo < hi for lo, hi in zip(sc.joint_lower_deg, sc.joint_upper_deg)))):
        raise InputError(f"{where}: joint_lower_deg / joint_upper_deg: one lower < upper pair "
                         "per joint (or both null: the robot's limits)")
    pose_matrix(sc.base, f"{where}: base")
    pose_matrix(sc.marker, f"{where}: marker")
    if sc.tracker.kind not in ("optical", "laser"):
        raise InputError(f"{where}: tracker.kind: {sc.tracker.kind!r} is not optical or laser")
    validate_poses(sc.poses, f"{where}: poses", tracker_kind=sc.tracker.kind)
    try:
        sc.tracker.config()
        if sc.tracker.kind == "laser":
            sc.tracker.laser_config()
            sc.tracker.targets()
            for k, s in enumerate(sc.tracker.laser.smrs):
                if len(s.axis) != 3 or not np.linalg.norm(s.axis) > 0:
                    raise InputError(f"laser.smrs[{k}].axis: a non-zero 3-vector")
    except InputError as e:
        raise InputError(f"{where}: tracker: {e}") from None
    return sc


def setup_path_for(csv_path) -> str:
    """Where the set-up matching a campaign CSV goes: ``<folder>/<stem>.setup.yaml``."""
    from pathlib import Path
    p = Path(csv_path)
    return str(p.with_name(p.stem + ".setup.yaml"))


def matching_setup(scenario: Scenario, model: KinematicModel, noise: dict, csv_name: str) -> str:
    """The set-up YAML that calibrates the campaign's CSV as the campaign did: its robot, the
    nominal tool (marker X_ER, or the SMRs) and base X_MB (= X_WM⁻¹·X_WB) it planned with, its
    noise as weights (a laser tracker's as the law σ = a + b·d)."""
    def pose(X):
        return {"translation_mm": [float(v) for v in X[:3, 3] * 1e3],
                "rotation": [[float(v) for v in row] for row in X[:3, :3]]}
    if model.observation_kind == "pose":
        tool = {"measurement": "pose", "marker": pose(model.X_ER)}
        sigmas = {"sigma_position_mm": float(noise["sigma_position"] * 1e3),
                  "sigma_angle_deg": float(np.degrees(noise["sigma_rotation"]))}
    else:
        tool = {"measurement": "position",
                "targets": [{"name": n, "translation_mm": [float(v) for v in p * 1e3]}
                            for n, p in zip(model.tool.names, model.tool.p_E)]}
        sigmas = {"sigma_position_mm": {"constant": float(noise["sigma_position"] * 1e3),
                                        "per_m": float(noise["sigma_position_per_m"] * 1e3)}}
    data = {"description": f"simulated campaign {csv_name} (robot {scenario.robot}, seed "
                           f"{scenario.seed}, {scenario.tracker.kind} tracker)",
            "robot": scenario.robot,
            **({} if scenario.chain is None else {"chain": dataclasses.asdict(scenario.chain)}),
            **tool, "base": pose(model.X_MB), "data": {"euler": "XYZ"},
            "estimation": {"method": scenario.method, **sigmas, "rotation_residual": "log"}}
    return (f"# Written by drake-calib campaign beside {csv_name}: calibrate it with\n"
            f"#   drake-calib calibrate {csv_name} --setup <this file> -o model.yaml\n"
            + yaml_text(data))


def hidden_errors(scenario: Scenario, model) -> np.ndarray:
    """The true errors (SI) of ``scenario`` in ``model``'s parameter order (the ``dh_*`` sizes
    apply to the chain's errors, DH rows or joint frames)."""
    h, P = scenario.hidden_errors, model.parameters
    if h.values is not None:
        if len(h.values) != len(P):
            raise InputError(f"hidden_errors.values: {len(h.values)} values given, {len(P)} "
                             "needed (mm, deg)")
        return P.from_display(np.asarray(h.values, float))
    return synthetic_hidden_errors(
        model, np.random.default_rng([scenario.seed, 1]), base=(h.base_mm, h.base_deg),
        chain=(h.dh_mm, h.dh_deg), tool=(h.marker_mm, h.marker_deg),
        signs="random-signs" if h.random_signs else "study")


@dataclasses.dataclass
class Campaign:
    """A simulated campaign: set-up, the per-configuration measurements and the logs (SI)."""
    scenario: Scenario
    model: KinematicModel          # nominal model seen from the tracker (X_MB = X_WM⁻¹·X_WB)
    e_true: np.ndarray             # the hidden errors: model.poses(q, e_true) is the true robot
    tracker_config: object          # OpticalTrackerConfig or LaserTrackerConfig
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
    meshcat_html: Optional[str] = None   # the recording's static HTML, when recorded
    commanded: Optional[np.ndarray] = None   # (N + M, 4, 4) commanded X_MR (kind: cartesian)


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


def _ranges(scenario: Scenario, model: KinematicModel) -> dict:
    """Where configurations are drawn (SI) and how high above the floor everything must stay."""
    lo, hi = model.geometry.sampling_limits()
    if scenario.joint_lower_deg is not None:
        if len(scenario.joint_lower_deg) != model.num_joints:
            raise InputError(f"joint_lower_deg / joint_upper_deg: {model.num_joints} values "
                             f"needed for {model.geometry.name!r} (or null: its limits)")
        unit = np.where(model.geometry.revolute, np.pi / 180.0, 1e-3)
        lo = np.asarray(scenario.joint_lower_deg, float) * unit
        hi = np.asarray(scenario.joint_upper_deg, float) * unit
    return {"lower": lo, "upper": hi, "min_height": scenario.min_link_height_mm * 1e-3}


def plan(model: KinematicModel, X_WB, tc, n: int, rng, scenario: Scenario) -> np.ndarray:
    """``n`` configurations where the nominal model puts the tool in the tracker's view (the
    optical tracker's range and field of view; a laser tracker's range and every SMR's
    acceptance cone) and everything above the floor
    (:func:`~drake_calib.tasks.pose_selection.candidate_configurations`)."""
    r = _ranges(scenario, model)
    kw = dict(min_height=r["min_height"], X_WB=X_WB, lower=r["lower"], upper=r["upper"],
              max_draws=1000 * max(200, 4 * n), batch=max(200, 4 * n),
              points_F=[*model.X_tool[:, :3, 3], [0.0, 0.0, PIN_LENGTH]])
    if scenario.tracker.kind == "laser":
        return candidate_configurations(model, n, rng, visible=_laser_visibility(model, scenario),
                                        **kw)
    return candidate_configurations(model, n, rng, tracker=tc, **kw)


def _smr_axes(scenario: Scenario) -> np.ndarray:
    a = np.array([s.axis for s in scenario.tracker.laser.smrs], float)
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def _laser_visibility(model: KinematicModel, scenario: Scenario):
    """q (m, n) → (m,) bool: every SMR of the nominal model within the laser tracker's range and
    its beam within the SMR's acceptance cone (the rule of ``LaserTracker``, vectorised)."""
    cfg, axes = scenario.tracker.laser_config(), _smr_axes(scenario)
    cos_limit = np.cos(np.radians(cfg.acceptance_half_angle_deg))

    def visible(q):
        X = model.frames(q)[0]                                   # (m, K, 4, 4) in M
        p = X[..., :3, 3]
        d = np.linalg.norm(p, axis=2)
        n_M = np.einsum("mkij,kj->mki", X[..., :3, :3], axes)
        cos = np.einsum("mki,mki->mk", -p / d[..., None], n_M)
        return np.all((d >= cfg.min_range) & (d <= cfg.max_range) & (cos >= cos_limit), axis=1)
    return visible


def _add_instrument(builder, robot, model: KinematicModel, e_true, scenario: Scenario, tc):
    """The tracker of the scenario in the Diagram: ``(system, values port, valid port)``. A laser
    tracker measures each SMR where the actual robot carries it (its hidden offset error
    included), on the flange's body."""
    if scenario.tracker.kind != "laser":
        t = add_tracker_with_noise(builder, robot.plant, [(robot.handles.marker_body, np.eye(4))],
                                   tc)
        return t, t.get_measured_poses_output_port(), t.get_valid_output_port()
    from drake_calib.systems.laser_tracker import add_laser_tracker_with_noise
    flange = robot.handles.flange_frame
    X_BF = flange.GetFixedPoseInBodyFrame().GetAsMatrix4()
    d = model.plant_errors(e_true)["tools"]
    smrs = [(flange.body(), (X_BF @ X @ D)[:3, 3], X_BF[:3, :3] @ n)
            for X, D, n in zip(model.X_tool, d, _smr_axes(scenario))]
    t = add_laser_tracker_with_noise(builder, robot.plant, smrs, scenario.tracker.laser_config())
    return t, t.get_measured_positions_output_port(), t.get_valid_output_port()


def simulate_campaign(scenario: Scenario, progress=None) -> Campaign:
    """Plan, build and simulate the campaign; measure every configuration that settles."""
    say = progress or (lambda msg: None)
    validate_scenario(scenario, "scenario")
    X_WB = pose_matrix(scenario.base, "base")
    laser = scenario.tracker.kind == "laser"
    tool = scenario.tracker.targets() if laser else Marker(pose_matrix(scenario.marker, "marker"))
    tc = scenario.tracker.laser_config() if laser else scenario.tracker.config()
    model = build_model(ModelSpec(scenario.robot, scenario.chain), X_MB=invert(tc.X_WM) @ X_WB,
                        tool=tool)
    e_true = hidden_errors(scenario, model)
    n = model.num_joints
    if scenario.poses.kind == "cartesian":
        plan_c = _plan_cartesian(model, X_WB, tc, scenario, say)
        targets, is_val, windows = plan_c.targets, plan_c.is_validation, plan_c.windows
        end_time = plan_c.path.end_time
    else:
        targets, is_val, traj, windows = _plan_joint(model, X_WB, tc, scenario, say)
        end_time = traj.end_time()
    builder = DiagramBuilder()
    robot = add_actual_robot(builder, model=model, X_WB=X_WB, hidden_errors=e_true,
                             time_step=scenario.time_step_s)
    if scenario.poses.kind == "cartesian":
        _, ik = add_cartesian_drive(builder, robot, model, plan_c,
                                    ik_time_step=scenario.poses.ik_time_step_s,
                                    max_joint_speed=np.radians(scenario.max_joint_speed_deg_s),
                                    kp=scenario.kp, kd=scenario.kd, ki=scenario.ki)
        commanded = ik.get_desired_state_output_port()
    else:
        _, desired = add_joint_controller(builder, robot, traj, kp=scenario.kp, kd=scenario.kd,
                                          ki=scenario.ki)
        commanded = desired.get_output_port()
    tracker, values_port, valid_port = _add_instrument(builder, robot, model, e_true, scenario, tc)
    logs = [LogVectorOutput(port, builder, 1.0 / tc.rate_hz) for port in (
        values_port, valid_port,
        robot.plant.get_state_output_port(robot.handles.model_instance), commanded)]
    if scenario.poses.kind == "cartesian":
        logs.append(LogVectorOutput(ik.get_valid_output_port(), builder, 1.0 / tc.rate_hz))
    meshcat, vis, status = (_add_meshcat(builder, robot.scene_graph, tc.X_WM, say)
                            if scenario.meshcat_html else (None, None, "off"))
    diagram = builder.Build()
    context = robot.create_context(diagram, RandomGenerator(scenario.seed))
    if scenario.poses.kind == "cartesian":   # at rest at the first pose's joints
        robot.plant.SetPositions(robot.plant.GetMyMutableContextFromRoot(context),
                                 robot.handles.model_instance, plan_c.q_initial)
    simulator = Simulator(diagram, context)
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="explicit_euler",
                                         max_step_size=scenario.time_step_s), simulator)
    if vis is not None:
        vis.StartRecording(False)
    say(f"simulating {len(targets)} configurations, {end_time:.1f} s ...")
    ticker = Ticker(progress, "simulated", end_time, "s")
    simulator.set_monitor(lambda root: ticker(root.get_time()))
    t0 = time.perf_counter()
    simulator.AdvanceTo(end_time)
    wall = time.perf_counter() - t0
    ticker.close()
    html = None
    if vis is not None:
        vis.StopRecording()
        vis.PublishRecording()
        html = meshcat.StaticHtml()
        status = "recorded"
    poses, valid, state, cmd = (lg.FindLog(context).data() for lg in logs[:4])
    t = logs[2].FindLog(context).sample_times()
    L = min(poses.shape[1], state.shape[1]) - 1   # tracker entry k + 1 <-> state entry k
    log = {"t": t[:L], "q": state[:n, :L].T, "v": state[n:, :L].T, "q_cmd": cmd[:n, :L].T}
    if laser:
        from drake_calib.systems.laser_tracker import unpack_measured_positions
        log.update(p_M=unpack_measured_positions(poses[:, 1:L + 1].T),
                   valid=valid[:, 1:L + 1].T > 0.5)
    else:
        log.update(X_MR=unpack_measured_poses(poses[:, 1:L + 1].T)[:, 0],
                   valid=valid[0, 1:L + 1] > 0.5)
    done, skipped = measure_dwells(log, windows, scenario.samples_per_pose,
                                   velocity_tol=scenario.settle_velocity_rad_s,
                                   position_tol=scenario.settle_position_rad,
                                   window=scenario.settle_window_s)
    if scenario.poses.kind == "cartesian":
        log["ik_valid"] = logs[4].FindLog(context).data()[0, :L] > 0.5
        done, skipped = _drop_ik_failures(log, windows, done, skipped)
    def measurements(ks):
        ids = np.array([k + 1 for k in ks], np.int64)
        q = np.array([done[k][0] for k in ks]).reshape(-1, n)
        values = [done[k][1] for k in ks]
        if laser:
            return Measurements(ids, q, source="simulation", targets=tool.names,
                                p_M=np.array(values).reshape(-1, len(tool.names), 3))
        return Measurements(ids, q, np.array(values).reshape(-1, 4, 4), "simulation")
    cal, val = (measurements([k for k in done if is_val[k] == v]) for v in (False, True))
    times = {k + 1: done[k][2] for k in done}
    return Campaign(scenario, model, e_true, tc, targets, is_val, cal, val, skipped, times,
                    log, float(end_time), wall, status, html,
                    None if scenario.poses.kind != "cartesian" else plan_c.commanded)


def _plan_joint(model: KinematicModel, X_WB, tc, scenario: Scenario, say):
    """The joint campaign's plan: ``(targets, is_validation, trajectory, windows)``, the
    calibration configurations (random or D-optimal) then the validation ones, each in
    nearest-neighbour order, played by :func:`~drake_calib.systems.robot.dwell_trajectory`."""
    n_cal, n = scenario.num_configurations, model.num_joints
    rng, M = np.random.default_rng([scenario.seed, 2]), scenario.selection_candidates
    say(f"planning {n_cal} calibration ({scenario.selection}) and {scenario.num_validation} "
        "validation configurations …")
    if scenario.selection == "random":
        q_all = plan(model, X_WB, tc, n_cal + scenario.num_validation, rng, scenario)
    else:   # D-optimal calibration poses from M visible candidates; validation stays random
        cand = plan(model, X_WB, tc, M + scenario.num_validation, rng, scenario)
        q_all = np.concatenate([cand[select_poses(model, cand[:M], n_cal)], cand[M:]])
    g = model.geometry
    q0 = np.clip(np.zeros(n), g.lower, g.upper)
    order = nearest_order(q0, q_all[:n_cal])
    last = q_all[order[-1]] if n_cal else q0
    order = np.concatenate([order, n_cal + nearest_order(last, q_all[n_cal:])]).astype(int)
    targets, is_val = q_all[order], order >= n_cal
    traj, windows = dwell_trajectory(q0, targets, move_time=scenario.move_time_s,
                                     dwell_time=scenario.dwell_time_s,
                                     max_speed=np.radians(scenario.max_joint_speed_deg_s))
    return targets, is_val, traj, windows


def _plan_cartesian(model: KinematicModel, X_WB, tc, scenario: Scenario, say):
    """The Cartesian campaign's plan (:func:`~drake_calib.systems.campaign_cartesian.
    plan_cartesian`) within the scenario's joint ranges and floor clearance."""
    p = scenario.poses
    say(f"planning {len(p.calibration)} calibration and {len(p.validation)} validation "
        f"Cartesian poses ({p.target}, world frame) on the nominal model …")
    r = _ranges(scenario, model)
    g = model.geometry
    return plan_cartesian(model, p, X_WB=X_WB, tracker_config=tc,
                          lower=np.maximum(r["lower"], g.lower),
                          upper=np.minimum(r["upper"], g.upper), min_height=r["min_height"],
                          points_F=[*model.X_tool[:, :3, 3], [0.0, 0.0, PIN_LENGTH]],
                          move_time=scenario.move_time_s, dwell_time=scenario.dwell_time_s,
                          max_joint_speed=np.radians(scenario.max_joint_speed_deg_s))


def _drop_ik_failures(log: dict, windows, done: dict, skipped: list):
    """Skip (and report) every dwell in which the in-loop IK did not reach the command."""
    done, skipped = dict(done), list(skipped)
    for k, (a, b) in enumerate(windows):
        in_dwell = (log["t"] >= a - 1e-9) & (log["t"] <= b + 1e-9)
        if k in done and not log["ik_valid"][in_dwell].all():
            del done[k]
            skipped.append((k + 1, "the IK did not reach the commanded pose (valid = 0)"))
    return done, sorted(skipped)


def run(*, scenario: Scenario, progress=None) -> dict:
    """Simulate, write the CSV, identify, validate. Returns a JSON-able dict (mm, deg): pose
    counts, skips, ``error_stats`` of the nominal and calibrated model on the validation poses,
    RMS position error vs the hidden truth (``truth_samples`` pre-filtered configurations; and at
    the validation ones), the RMS position std the covariance predicts at the validation poses,
    the validation RMS expected from it plus tracker noise, their ratio, timing, status; with
    ``poses.kind: cartesian`` also ``cartesian``, the commanded against the measured poses
    (:func:`~drake_calib.systems.campaign_cartesian.deviation_report`)."""
    return evaluate(simulate_campaign(scenario, progress), progress=progress)


def evaluate(c: Campaign, *, progress=None) -> dict:
    """:func:`run` after the simulation: identify from a simulated campaign ``c``, validate,
    write its outputs and return the result dict."""
    say, scenario = progress or (lambda msg: None), c.scenario
    say(f"simulated {c.sim_time:.1f} s in {c.wall_time:.2f} s (real-time factor "
        f"{c.sim_time / c.wall_time:.1f}); {len(c.skipped)} configurations skipped")
    for pid, why in c.skipped:
        say(f"  configuration {pid} skipped: {why}")
    if not len(c.calibration) or not len(c.validation):
        raise CalibrationError(f"{len(c.calibration)} calibration and {len(c.validation)} "
                               "validation configurations settled; nothing to identify or "
                               "validate (nothing written)")
    tc, K, model, cal, val = (c.tracker_config, scenario.samples_per_pose, c.model,
                              c.calibration, c.validation)
    noise, sigma = _noise(scenario, tc, cal, K)
    problem = CalibrationProblem(model, cal.q, **cal.problem_data(), **noise)
    result = identify(problem, method=scenario.method)
    for line in result.summary(model.parameters.names).splitlines():
        say(line)

    def truth_rms(q):
        d = (model.frames(q, result.e)[0] - model.frames(q, c.e_true)[0])[..., :3, 3]
        return float(np.sqrt(np.mean(np.sum(d ** 2, -1)))) * 1e3
    q_truth = plan(model, tc.X_WM @ model.X_MB, tc, scenario.truth_samples,
                   np.random.default_rng([scenario.seed, 3]), scenario)
    pred = predicted_tool_std(model, result.covariance, val.q, result.e)[..., 0]   # (N, K)
    seen = np.all(np.isfinite(val.positions()), axis=2)
    stats = evaluation_stats(model, result.e, val)
    expected = float(np.sqrt(np.mean((pred ** 2 + 3 * sigma(val.positions()) ** 2 / K)[seen])))
    expected *= 1e3
    out = {"tracker": scenario.tracker.kind, "calibration_poses": len(cal),
           "validation_poses": len(val), "skipped": [list(s) for s in c.skipped],
           "nominal": evaluation_stats(model, None, val), "calibrated": stats,
           "truth_rms_mm": truth_rms(q_truth), "truth_validation_rms_mm": truth_rms(val.q),
           "predicted_rms_mm": float(np.sqrt(np.mean(pred[seen] ** 2))) * 1e3,
           "expected_validation_rms_mm": expected,
           "validation_ratio": stats["position_mm"]["rms"] / expected,
           "sim_time_s": c.sim_time, "wall_time_s": c.wall_time,
           "real_time_factor": c.sim_time / c.wall_time, "status": result.status,
           "calibration_rms_position_mm": result.rms_position_mm,
           "calibration_rms_angle_deg": result.rms_angle_deg, "meshcat": c.meshcat}
    if c.commanded is not None:
        out["cartesian"] = deviation_report(scenario.poses, c.commanded, tc.X_WM, (cal, val))
    _write_outputs(c, result, noise, say)
    out["meshcat"] = c.meshcat
    return out


def _noise(scenario: Scenario, tc, cal: Measurements, K: int):
    """The noise of the averaged measurements as the problem takes it (SI), and σ of one
    tracker sample at measured positions (…, 3) → (…) in m: the optical tracker's distance band
    (per-axis 1σ; uniform noise's std), a laser tracker's a + b·d."""
    if scenario.tracker.kind == "laser":
        from drake_calib.systems.laser_tracker import position_sigma
        k = 1.0 / np.sqrt(K)
        return ({"sigma_position": tc.sigma_constant_m * k,
                 "sigma_position_per_m": tc.sigma_per_m * k},
                lambda p: position_sigma(np.nan_to_num(np.linalg.norm(p, axis=-1)), tc))
    uniform = 1.0 / np.sqrt(3.0) if tc.noise == "uniform" else 1.0

    def sigma(p):   # per-axis 1σ of one tracker sample at each pose (m)
        d = np.linalg.norm(p, axis=-1)
        return np.vectorize(lambda x: band_sigma(float(x), tc))(d) * uniform
    sig_p = float(np.sqrt(np.mean(sigma(cal.positions()) ** 2) / K))
    return {"sigma_position": sig_p,
            "sigma_rotation": tc.orientation_sigma * uniform / np.sqrt(K)}, sigma


def _write_outputs(c: Campaign, result, noise: dict, say) -> None:
    """The CSV, its set-up and the Meshcat HTML, all or none, and only if the identification
    converged (an untrusted campaign writes nothing, like ``calibrate``)."""
    sc = c.scenario
    wanted = [p for p in (sc.output_csv, sc.meshcat_html) if p]
    if not wanted:
        return
    if result.status != "converged":
        say(f"identification {result.status}: nothing written ({', '.join(wanted)})")
        return
    files = []
    if sc.output_csv:
        from pathlib import Path
        name = Path(sc.output_csv).name
        files.append((sc.output_csv, measurements_text(c.calibration, comment=(
            f"simulated campaign: robot {sc.robot}, seed {sc.seed}, {sc.samples_per_pose} "
            f"{sc.tracker.kind} tracker samples averaged per pose"),
            kinds=c.model.geometry.kinds)))
        files.append((setup_path_for(sc.output_csv), matching_setup(sc, c.model, noise, name)))
    if sc.meshcat_html and c.meshcat_html is not None:
        files.append((sc.meshcat_html, c.meshcat_html))
    for path in write_files(files):
        say(f"wrote {path}")
    if sc.meshcat_html and c.meshcat_html is not None:
        c.meshcat = f"wrote {sc.meshcat_html}"
