"""Pin insertion on the 24-hole plate (SPEC §6): work cell, teaching, interpolation, misalignment.

Work cell (SI; ``X_AB`` = pose of B in A). World W = the robot's *nominal* base frame; the actual
robot is the nominal UR10 plus hidden errors ``e_true``. Plate 600 (x) × 800 (y) × 10 mm, frame P
at the centre of its top face, z up; hole H_ij (row i = 1..4 along x, column j = 1..6 along y) at
x = (i − 2.5)·p, y = (j − 3.5)·p, pitch p = 120 mm both ways (holes span 360 × 600 mm, margins
120 / 100 mm); default P at (700, 0, 0) mm in W, row 1 nearest the robot. Hole frame H: entrance
centre, z = axis, up. Tool: a Ø19.85 mm pin on flange z, tip 220 mm out, and the study's marker
``X_ER`` = Rx(−90°), (0, −98.5, 103.5) mm. The pin is rigid and known in the marker frame R
(``X_RT``, tip frame T, z_T out of the tool), so marker errors move it, as the study's formula
assumes. "In the hole": tip on the axis ``DEPTH`` = 8 mm below the entrance, z_T = −z_H.

Teaching by hand: the actual robot holds the pin exactly in H11, H41, H16; a model (nominal, or
calibrated ``e_cal``) turns the recorded joints into t11, t41, t16 by FK, interpolates ``t_ij =
t11 + (t16 − t11)(j − 1)/5 + (t41 − t11)(i − 1)/3`` at H11's taught orientation and solves IK
with the same model; the actual robot at those joints gives the pin.

Misalignment (:func:`misalignment`): a = marker pose with the pin exactly in the hole, b = reached,
``d = R_ab t_tip + t_ab − t_tip``, ``δ = d − (d·n)n`` (n = hole axis in a). Geometric rule
(:func:`fits`; rigid, no chamfer): the pin's cross-section (ellipse r/cos θ × r at tilt θ) must fit
the hole at the tip and at the entrance plane (the axis offset is affine in depth, so then
everywhere between): ``max(|δ_tip|, |δ_entrance|) ≤ c − r(1/cos θ − 1)``, c = 0.15 mm. At L = 8 mm
this allows θ ≤ 1.07° ≈ atan(c/L) (tip centred) up to ≈ atan(2c/L) = 2.15° (tip, entrance at ∓c).
"""
import dataclasses
import math
import time
from typing import Optional

import numpy as np

from drake_calib.errors import InputError, check_number
from drake_calib.estimation.problem import CalibrationProblem
from drake_calib.estimation.solvers import identify
from drake_calib.files import check_output_folder, write_files
from drake_calib.model.kinematic_model import KinematicModel, build_model
from drake_calib.model.poses import invert, log_so3, make_pose, pose_from_xyz_euler
from drake_calib.model.spec import ChainSpec, Marker, ModelSpec
from drake_calib.model.synthetic import NoiseModel, hidden_errors, random_configurations, simulate
from drake_calib.tasks.ik import is_ur_like, solve_ik

ROWS, COLS = 4, 6
PITCH = 0.120                               # m, both directions
PLATE_SIZE = (0.600, 0.800, 0.010)          # m: x (4 rows), y (6 columns), thickness
HOLE_DIAMETER = 20.15e-3
PIN_DIAMETER = 19.85e-3
CLEARANCE = (HOLE_DIAMETER - PIN_DIAMETER) / 2   # radial, 0.15 mm
DEPTH = 0.008                               # taught / target depth of the pin tip
PIN_TIP = 0.220                             # tip along flange z (m)
X_ER = pose_from_xyz_euler([0.0, -0.0985, 0.1035], [-math.pi / 2, 0.0, 0.0])  # SPEC §5 marker
HOME_DEG = (166.5, -57.0, 93.0, 54.0, 90.0, 76.5)   # elbow up, wrist above the plate centre
TEACH_HOLES = ("H11", "H41", "H16")
GUIDANCE = ("none", "tracker")


def hole_names() -> list[str]:
    """``H11 … H46`` in row-major order."""
    return [f"H{i}{j}" for i in range(1, ROWS + 1) for j in range(1, COLS + 1)]


def parse_hole(name: str) -> tuple[int, int]:
    """``"H34"`` → (3, 4); ValueError for anything that is not a hole of the plate."""
    if isinstance(name, str) and name in hole_names():
        return int(name[1]), int(name[2])
    raise ValueError(f"{name!r} is not a hole: use H11 … H{ROWS}{COLS}")


def plate_pose(xyz_mm=(700.0, 0.0, 0.0), rpy_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    """X_WP from mm and roll-pitch-yaw degrees (extrinsic x-y-z, Drake's RollPitchYaw)."""
    return pose_from_xyz_euler(np.asarray(xyz_mm, float) * 1e-3, np.radians(rpy_deg), "xyz")


def hole_frames(X_WP, pitch: float = PITCH) -> dict[str, np.ndarray]:
    """``{name: X_WH}``: every hole's entrance frame (z = hole axis, up) in W."""
    ij = {n: parse_hole(n) for n in hole_names()}
    return {n: X_WP @ make_pose(np.eye(3), [(i - 2.5) * pitch, (j - 3.5) * pitch, 0.0])
            for n, (i, j) in ij.items()}


def interpolate_holes(t11, t41, t16) -> dict[str, np.ndarray]:
    """The study's ``t_ij = t11 + (t16 − t11)(j − 1)/5 + (t41 − t11)(i − 1)/3`` for all holes."""
    t11, t41, t16 = (np.asarray(t, float) for t in (t11, t41, t16))
    return {n: t11 + (t16 - t11) * (parse_hole(n)[1] - 1) / (COLS - 1)
            + (t41 - t11) * (parse_hole(n)[0] - 1) / (ROWS - 1) for n in hole_names()}


def tool_in_marker(X_ER=X_ER, tip: float = PIN_TIP) -> np.ndarray:
    """X_RT: the pin-tip frame T (z along the pin, out of the tool) in the marker frame R."""
    return invert(X_ER) @ make_pose(np.eye(3), [0.0, 0.0, tip])


def pin_in_hole(X_WH, depth: float = DEPTH) -> np.ndarray:
    """X_WT of a pin exactly in the hole: tip on the axis, ``depth`` below the entrance."""
    return np.asarray(X_WH, float) @ make_pose(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, -depth])


def misalignment(R_ab, t_ab, t_tip, n) -> np.ndarray:
    """The study's δ = d − (d·n)n, d = R_ab t_tip + t_ab − t_tip (all in frame a; n unit)."""
    d = np.asarray(R_ab, float) @ np.asarray(t_tip, float) + np.asarray(t_ab, float) - t_tip
    n = np.asarray(n, float) / np.linalg.norm(n)
    return d - (d @ n) * n


def fits(delta_tip, delta_entrance, tilt: float, clearance: float = CLEARANCE,
         r_pin: float = PIN_DIAMETER / 2) -> bool:
    """The geometric rule of the module docstring (offsets in m, tilt in rad)."""
    allowed = clearance - r_pin * (1.0 / math.cos(tilt) - 1.0)
    return bool(max(np.linalg.norm(delta_tip), np.linalg.norm(delta_entrance)) <= allowed)


def pin_errors(X_WRa, X_WRb, X_RT, n_W) -> dict:
    """How the reached marker pose b puts the pin into the hole that pose a fills exactly.

    Returns SI values: ``delta`` (3, world, tip offset ⊥ axis), ``misalignment`` |δ|, ``tilt``
    (rad, reached pin axis vs hole axis), ``depth_error`` (d·n: > 0 = tip short of the target),
    ``delta_entrance`` (axis offset at the entrance plane, world) and ``fits``."""
    X_ab, R_Wa, t_tip = invert(X_WRa) @ X_WRb, X_WRa[:3, :3], X_RT[:3, 3]
    n_a = R_Wa.T @ np.asarray(n_W, float)
    along = float((X_ab[:3, :3] @ t_tip + X_ab[:3, 3] - t_tip) @ n_a)   # d·n
    delta = R_Wa @ misalignment(X_ab[:3, :3], X_ab[:3, 3], t_tip, n_a)
    u = (X_WRb @ X_RT)[:3, 2]                                           # reached pin axis
    cos_t = float(np.clip(-u @ n_W, -1.0, 1.0))
    delta_e = delta - max(DEPTH - along, 0.0) / max(cos_t, 1e-9) * (u - (u @ n_W) * n_W)
    tilt = math.acos(cos_t)
    return {"delta": delta, "misalignment": float(np.linalg.norm(delta)), "tilt": tilt,
            "depth_error": along, "delta_entrance": delta_e, "fits": fits(delta, delta_e, tilt)}


def simulate_calibration(model: KinematicModel, e_true, *, poses: int = 30, seed: int = 0,
                         noise: Optional[NoiseModel] = None, X_MB=None):
    """Simulated campaign → ``(e_cal, result)``: ``poses`` random configurations, the tracker
    (base at ``X_MB``, default SPEC §4) measures the actual marker with ``noise``, then
    :func:`identify`. ``e_cal`` holds base-frame errors, valid for ``model`` whatever its X_MB."""
    X_MB = pose_from_xyz_euler([2.0, 2.0, 0.0], [0.0, 0.0, 0.0]) if X_MB is None else X_MB
    noise, cal = NoiseModel() if noise is None else noise, model.with_frames(X_MB=X_MB)
    q = random_configurations(cal, poses, np.random.default_rng(seed))
    X = simulate(cal, q, e_true, noise, seed=seed + 1)
    result = identify(CalibrationProblem(cal, q, X, sigma_position=noise.position or 1e-4,
                                         sigma_rotation=noise.angle or 1e-3))
    return result.e, result


def home(model: KinematicModel, e_true, frames: dict, X_RT, sc) -> np.ndarray:
    """The start configuration (rad, m): the scenario's ``home_deg``, a UR's ``HOME_DEG``, or
    the actual robot's joints with the pin 50 mm above the plate's centre, pointing down (IK from
    the middle of the joint ranges, with restarts)."""
    g = model.geometry
    if sc.home_deg is not None:
        if len(sc.home_deg) != g.num_joints:
            raise InputError(f"home_deg: {g.num_joints} values needed for {g.name!r}")
        return np.asarray(sc.home_deg, float) * np.where(g.revolute, np.pi / 180.0, 1e-3)
    if is_ur_like(model) and g.num_joints == len(HOME_DEG):
        return np.radians(HOME_DEG)
    centre = np.mean([X[:3, 3] for X in frames.values()], axis=0)
    X_WT = pin_in_hole(make_pose(frames["H11"][:3, :3], centre), depth=-0.05)
    lo, hi = g.sampling_limits()
    q, info = solve_ik(model, e_true, X_WT @ invert(X_RT), 0.5 * (lo + hi), restarts=32)
    if not info.converged:
        raise InputError(f"insertion: no configuration of {g.name!r} puts the pin above the "
                         f"plate at {np.round(centre * 1e3, 1).tolist()} mm ({info.message}); "
                         "move the plate (plate_xyz_mm) or give home_deg")
    return q


def _ik(model, e, X_WR, q_current) -> np.ndarray:
    q, info = solve_ik(model, e, X_WR, q_current)
    if not info.converged:
        raise RuntimeError(f"IK failed: {info.message} ({info.position_error:.3g} m)")
    return q


def teach(model: KinematicModel, e_true, frames: dict, X_RT, q_home, holes=TEACH_HOLES) -> dict:
    """Joints of the actual robot (``e_true``) with the pin exactly in each hole, near q_home."""
    return {h: _ik(model, e_true, pin_in_hole(frames[h]) @ invert(X_RT), q_home) for h in holes}


def plan(model: KinematicModel, e_model, taught: dict, X_RT) -> tuple[dict, dict]:
    """The robot's plan with its model (errors ``e_model``: zero = nominal, or calibrated):
    taught tip positions by FK, every hole interpolated at H11's taught orientation, IK near the
    H11 joints. Returns ``({hole: X_WR target}, {hole: q})``."""
    X_WT = {h: model.poses(q, e_model)[0] @ X_RT for h, q in taught.items()}
    tips = interpolate_holes(*(X_WT[h][:3, 3] for h in TEACH_HOLES))
    targets = {h: make_pose(X_WT["H11"][:3, :3], t) @ invert(X_RT) for h, t in tips.items()}
    return targets, {h: _ik(model, e_model, X, taught["H11"]) for h, X in targets.items()}


def evaluate(model: KinematicModel, e_true, joints: dict, frames: dict, X_RT) -> dict:
    """``{hole: pin_errors(...)}`` of the actual robot at the planned ``joints``."""
    return {h: pin_errors(pin_in_hole(frames[h]) @ invert(X_RT), model.poses(q, e_true)[0], X_RT,
                          frames[h][:3, 2]) for h, q in joints.items()}


@dataclasses.dataclass
class ContactConfig:
    """One simulated insertion (see ``insertion_contact`` for the arm's gains): mm, s, N."""
    approach_mm: float = 20.0      # start this far above the entrance
    depth_mm: float = DEPTH * 1e3  # commanded depth of the tip below the entrance
    speed_mm_s: float = 20.0       # peak speed of the min-jerk profile
    max_force_N: float = 50.0      # "inserted" needs the peak axial force below this ...
    depth_tolerance_mm: float = 1.0  # ... and the tip within this of its contact-free depth


@dataclasses.dataclass
class LoopConfig:
    """The closed-loop insertion (``guidance: tracker``); mm, deg, s."""
    tracker_position_mm: list[float] = dataclasses.field(
        default_factory=lambda: [3000.0, 0.0, 1500.0])
    tracker_target_mm: list[float] = dataclasses.field(       # where its cameras look
        default_factory=lambda: [700.0, 0.0, 300.0])
    teach_samples: int = 80            # tracker samples averaged per taught hole (2 s at 40 Hz)
    gain: float = 0.5                  # TrackerGuidance K
    max_step_position_mm: float = 1.0  # its bound on the change per sample
    max_step_angle_deg: float = 0.1
    latch_height_mm: float = 2.0       # the pin tip this far above the entrance at the latch
    settle_s: float = 0.1              # at the latch pose before the averaged samples
    average_samples: int = 20          # tracker samples averaged into the latched correction
    retract_s: float = 0.5             # every arm: back to the approach pose (min-jerk)
    ik_time_step_s: float = 0.008      # ModelIK solves every 8 ms (first-order hold between)


def validate_loop(loop: LoopConfig, cfg, where: str) -> LoopConfig:
    """Refuse values that cannot give a closed-loop insertion (naming the field)."""
    for field in ("tracker_position_mm", "tracker_target_mm"):
        values = getattr(loop, field)
        if len(values) != 3:
            raise InputError(f"{where}: loop.{field}: give three numbers")
        for v in values:
            check_number(v, f"{where}: loop.{field}", low=-1e5, high=1e5)
    for field, low, high in (("teach_samples", 1, 10**5), ("average_samples", 1, 10**4)):
        v = getattr(loop, field)
        if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high:
            raise InputError(f"{where}: loop.{field}: {v!r} must be an integer in {low} … {high}")
    check_number(loop.gain, f"{where}: loop.gain", low=0.0, low_open=True, high=1.0)
    for field in ("max_step_position_mm", "max_step_angle_deg", "retract_s", "ik_time_step_s"):
        check_number(getattr(loop, field), f"{where}: loop.{field}", low=0.0, low_open=True,
                     high=1e3)
    check_number(loop.settle_s, f"{where}: loop.settle_s", low=0.0, high=1e3)
    check_number(loop.latch_height_mm, f"{where}: loop.latch_height_mm", low=0.0, high=1e3)
    if not loop.latch_height_mm < cfg.approach_mm:
        raise InputError(f"{where}: loop.latch_height_mm: {loop.latch_height_mm} must be below "
                         f"contact_config.approach_mm ({cfg.approach_mm})")
    if not loop.ik_time_step_s >= 1e-3 - 1e-12:
        raise InputError(f"{where}: loop.ik_time_step_s: {loop.ik_time_step_s} is below the "
                         "plant's 1 ms step")
    return loop


@dataclasses.dataclass
class Scenario:
    """The insertion study (YAML via ``pydrake.common.yaml.yaml_load_typed``; mm / deg)."""
    robot: str = "ur10"
    chain: Optional[ChainSpec] = None      # URDF/SDF robots: the links bounding the chain
    home_deg: Optional[list[float]] = None  # start configuration (deg, mm for prismatic joints);
                                            # None: a UR's HOME_DEG, else found by IK
    random_seed: int = 0
    hidden_errors: str = "random-signs"   # study | random-signs | uniform
    base_error: float = 0.5               # mm and deg
    dh_error: float = 0.3
    marker_error: float = 0.5
    plate_xyz_mm: list[float] = dataclasses.field(default_factory=lambda: [700.0, 0.0, 0.0])
    plate_rpy_deg: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    calibration_poses: int = 30
    noise_position_mm: float = 0.1        # tracker noise, uniform ±
    noise_angle_deg: float = 0.1
    contact: bool = False                 # False: geometric rule only (fast)
    contact_holes: list[str] = dataclasses.field(default_factory=hole_names)
    contact_config: ContactConfig = dataclasses.field(default_factory=ContactConfig)
    guidance: str = "none"                # none | tracker: the three-arm closed-loop Diagram
    loop: LoopConfig = dataclasses.field(default_factory=LoopConfig)   # its settings
    meshcat_html: Optional[str] = None    # directory: one nominal and one calibrated recording
    figures_dir: Optional[str] = None


def validate_scenario(sc: Scenario, where: str) -> Scenario:
    """Refuse values that cannot give an insertion study (naming the field); returns ``sc``."""
    if sc.hidden_errors not in ("study", "random-signs", "uniform"):
        raise InputError(f"{where}: hidden_errors: {sc.hidden_errors!r} is not one of study, "
                         "random-signs, uniform")
    if not isinstance(sc.calibration_poses, int) or sc.calibration_poses < 6:
        raise InputError(f"{where}: calibration_poses: {sc.calibration_poses!r} must be an "
                         "integer ≥ 6 (the identification needs them)")
    if sc.random_seed < 0:
        raise InputError(f"{where}: random_seed: {sc.random_seed} must be ≥ 0")
    for field in ("base_error", "dh_error", "marker_error", "noise_position_mm",
                  "noise_angle_deg"):
        check_number(getattr(sc, field), f"{where}: {field}", low=0.0, high=100.0)
    for field, values in (("plate_xyz_mm", sc.plate_xyz_mm), ("plate_rpy_deg", sc.plate_rpy_deg)):
        if len(values) != 3:
            raise InputError(f"{where}: {field}: give three numbers")
        for v in values:
            check_number(v, f"{where}: {field}", low=-1e5, high=1e5)
    cc = sc.contact_config
    for field in ("approach_mm", "depth_mm", "speed_mm_s", "max_force_N", "depth_tolerance_mm"):
        check_number(getattr(cc, field), f"{where}: contact_config.{field}", low=0.0,
                     low_open=True, high=1e6)
    for h in sc.contact_holes:
        try:
            parse_hole(h)
        except ValueError as e:
            raise InputError(f"{where}: contact_holes: {e}") from None
    if sc.guidance not in GUIDANCE:
        raise InputError(f"{where}: guidance: {sc.guidance!r} is not one of "
                         f"{', '.join(GUIDANCE)}")
    if sc.guidance != "none" and not sc.contact:
        raise InputError(f"{where}: guidance: {sc.guidance!r} runs in the contact simulation; "
                         "ask for it too (--contact, or contact: true)")
    if sc.guidance != "none":
        validate_loop(sc.loop, cc, where)
    return sc


def _entry(ev: dict) -> dict:
    """One model's verdict on one hole: the geometric rule (always) and the contact simulation
    (``inserted_contact``, ``peak_force_N``: None unless the hole was simulated)."""
    return {"misalignment_mm": ev["misalignment"] * 1e3, "tilt_deg": math.degrees(ev["tilt"]),
            "depth_error_mm": ev["depth_error"] * 1e3, "fits_geometric": ev["fits"],
            "inserted_contact": None, "peak_force_N": None}


def _corrections(model, q_n, q_c) -> dict:
    """Joint and pose corrections (compensated − nominal, the pose by the nominal model's FK)."""
    X_n, X_c = model.poses(np.array([q_n, q_c]))
    return {"joint_correction_deg": list(np.degrees(q_c - q_n)),
            "pose_correction": {"xyz_mm": list((X_c[:3, 3] - X_n[:3, 3]) * 1e3),
                                "rot_deg": list(np.degrees(log_so3(X_c[:3, :3] @ X_n[:3, :3].T)))}}


def run(*, scenario: Scenario, progress=None, jobs: int = 1) -> dict:
    """Teach, calibrate, plan with both models, evaluate every hole (and simulate contact;
    ``jobs`` > 1: the holes in that many worker processes, the same results)."""
    say, t_start, sc = progress or (lambda msg: None), time.perf_counter(), scenario
    validate_scenario(sc, "scenario")
    if sc.figures_dir:
        check_output_folder(sc.figures_dir)
    model = build_model(ModelSpec(sc.robot, sc.chain), X_MB=np.eye(4), tool=Marker(X_ER))  # M = W
    e_true = hidden_errors(model, np.random.default_rng(sc.random_seed),
                           base=(sc.base_error,) * 2, chain=(sc.dh_error,) * 2,
                           tool=(sc.marker_error,) * 2, signs=sc.hidden_errors)
    X_WP = plate_pose(sc.plate_xyz_mm, sc.plate_rpy_deg)
    frames, X_RT = hole_frames(X_WP), tool_in_marker(model.X_ER)
    taught = teach(model, e_true, frames, X_RT, home(model, e_true, frames, X_RT, sc))
    noise = NoiseModel(sc.noise_position_mm * 1e-3, math.radians(sc.noise_angle_deg))
    e_cal, cal = simulate_calibration(model, e_true, poses=sc.calibration_poses,
                                      seed=sc.random_seed + 1, noise=noise)
    say(f"calibration {cal.status}: residual {cal.rms_position_mm:.3f} mm {cal.rms_angle_deg:.3f}°")
    e_models = {"nominal": model.zero(), "calibrated": e_cal}
    plans = {k: plan(model, e, taught, X_RT) for k, e in e_models.items()}
    evals = {k: evaluate(model, e_true, p[1], frames, X_RT) for k, p in plans.items()}
    holes = [{"hole": h, **{k: _entry(evals[k][h]) for k in plans},
              **_corrections(model, plans["nominal"][1][h], plans["calibrated"][1][h])}
             for h in hole_names()]
    out = {"pitch_mm": PITCH * 1e3, "plate_size_mm": [v * 1e3 for v in PLATE_SIZE],
           "plate_pose": {"xyz_mm": list(sc.plate_xyz_mm), "rpy_deg": list(sc.plate_rpy_deg)},
           "clearance_mm": CLEARANCE * 1e3, "hidden_errors": sc.hidden_errors,
           "calibration": {"status": cal.status, "poses": sc.calibration_poses,
                           "rms_position_mm": cal.rms_position_mm,
                           "rms_angle_deg": cal.rms_angle_deg},
           "holes": holes, "real_time_factor": None}
    arms = list(plans)
    if sc.contact and sc.guidance == "tracker":
        from drake_calib.tasks.insertion_loop import run_loop_contact
        out.update(run_loop_contact(model, e_true, e_models, X_WP, frames, plans, holes, taught,
                                    sc, say))
        arms.append("guided")
    elif sc.contact:
        from drake_calib.tasks.insertion_contact import run_contact
        out.update(run_contact(model, e_true, e_models, X_WP, frames, plans, holes, sc, say,
                               jobs=jobs))
    out.update({f"failed_geometric_{k}": [e["hole"] for e in holes if not e[k]["fits_geometric"]]
                for k in plans})
    if sc.contact:       # only the simulated holes: a contact list never holds a rule verdict
        out.update({f"failed_contact_{k}": [e["hole"] for e in holes
                                            if e[k]["inserted_contact"] is False] for k in arms})
    pages = out.pop("meshcat_pages", [])
    if sc.figures_dir:      # figures and recordings together, all or none
        folder = check_output_folder(sc.figures_dir)
        pages += [(folder / n, b) for n, b in figures(out).items()]
    if pages:
        written = [str(p) for p in write_files(pages, create_folders=True)]
        out["figures"] = [p for p in written if p.endswith(".png")]
        out["meshcat_html"] = [p for p in written if p.endswith(".html")]
    out["wall_time_s"] = time.perf_counter() - t_start
    return out


LOG_FLOOR_MM = 1e-4      # misalignments below this are drawn at it (a log axis has no zero)


def figures(result: dict) -> dict[str, bytes]:
    """The study's Figs 16, 17, 19 as PNG bytes (:func:`figure_objects`)."""
    import io

    out = {}
    for name, fig in figure_objects(result).items():
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        out[name] = buf.getvalue()
    return out


def figure_objects(result: dict) -> dict:
    """The study's Figs 16, 17, 19 as matplotlib Figures: joint corrections, pose corrections,
    misalignment (log scale, values below ``LOG_FLOOR_MM`` drawn at it)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    H, x = result["holes"], np.arange(len(result["holes"]))
    joints = np.array([e["joint_correction_deg"] for e in H])
    xyz = np.array([e["pose_correction"]["xyz_mm"] for e in H])
    rot = np.array([e["pose_correction"]["rot_deg"] for e in H])
    mis = np.array([[e[k]["misalignment_mm"] for k in ("nominal", "calibrated")] for e in H])
    specs = {"insertion_joint_corrections.png": (
                 "Joint corrections per hole: compensated (calibrated model) − nominal joints",
                 [("correction, deg", joints, [f"q{k}" for k in range(1, 7)])]),
             "insertion_pose_corrections.png": (
                 "Pose corrections per hole (nominal model's FK of the compensated − nominal joints)",
                 [("position correction, mm", xyz, list("xyz")),
                  ("rotation correction, deg", rot, ["about x", "about y", "about z"])]),
             "insertion_misalignment.png": (
                 f"Pin-tip misalignment |δ| per hole (log scale; values below {LOG_FLOOR_MM:g} mm, "
                 "e.g. the taught holes' 0, drawn at it)",
                 [("misalignment |δ|, mm", mis, ["nominal", "calibrated"])])}
    out = {}
    for name, (title, panels) in specs.items():
        fig = Figure(figsize=(10, 3.2 * len(panels) + 0.6), layout="constrained")
        FigureCanvasAgg(fig)
        for k, (label, Y, legend) in enumerate(panels):
            ax, w = fig.add_subplot(len(panels), 1, k + 1), 0.8 / Y.shape[1]
            Y = np.maximum(Y, LOG_FLOOR_MM) if Y is mis else Y
            for c in range(Y.shape[1]):
                ax.bar(x + (c - (Y.shape[1] - 1) / 2) * w, Y[:, c], w, label=legend[c])
            if Y.shape == mis.shape and label.startswith("misalignment"):
                ax.axhline(result["clearance_mm"], color="k", ls="--", lw=1,
                           label=f"radial clearance {result['clearance_mm']:.2f} mm")
                ax.set(yscale="log", ylim=(0.5 * LOG_FLOOR_MM, 2 * Y.max()))
            else:
                ax.axhline(0.0, color="gray", lw=0.6)
            ax.set_xticks(x, [e["hole"] for e in H], fontsize=7)
            ax.set_xlabel("hole (H<row><column>; row 1 nearest the robot)")
            ax.set_ylabel(label)
            ax.legend(fontsize=7, ncol=4)
            ax.grid(axis="y", alpha=0.3)
        fig.suptitle(title, fontsize=11)
        out[name] = fig
    return out


def save_figures(result: dict, directory) -> list[str]:
    """:func:`figures` written into ``directory`` (created if missing), all or none."""
    folder = check_output_folder(directory)
    return [str(p) for p in write_files({folder / n: b for n, b in figures(result).items()},
                                        create_folders=True)]
