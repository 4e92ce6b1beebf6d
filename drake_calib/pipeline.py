"""From a set-up and measurements to a calibrated model: the steps every entry point shares.

    Setup + Measurements ──► nominal KinematicModel (build_model: the set-up's ModelSpec + tool)
                         ──► X_MB (given, single pose, or fitted over all poses)
                         ──► CalibrationProblem (measurement model, noise, fixed parameters, bounds)
                         ──► identify() ──► Calibration (model, errors, covariance, the record)

A set-up is never changed here: overrides (``--method``, a candidate's terms, the Euler-residual
fallback) make a new one.
"""
from __future__ import annotations

import numpy as np

from drake_calib.errors import InputError
from drake_calib.estimation.identifiability import combination_vector, format_combination
from drake_calib.estimation.problem import CalibrationProblem
from drake_calib.estimation.result import IdentificationResult
from drake_calib.estimation.solvers import identify
from drake_calib.io.measurements import Measurements
from drake_calib.io.setup import Setup, base_from_measurements, pose_matrix
from drake_calib.model.calibration import Calibration
from drake_calib.model.kinematic_model import KinematicModel, build_model
from drake_calib.model.poses import check_sequence, invert, make_pose, matrix_to_euler
from drake_calib.model.transforms import frame_error_transform

#: Poses closer than this to the singularity of the Euler sequence (middle angle ±90° for
#: Tait–Bryan, 0°/180° for proper Euler sequences) make the Euler residual fall back to ``log``.
#: Measured: poses within 1° of it made the Euler fit fail (3.8 mm residual, log: 0.08 mm); the
#: study's simulation poses come to 8.8° and fit well.
GIMBAL_MARGIN_DEG = 5.0


def robot_geometry(setup: Setup):
    """The set-up's robot geometry (a SerialChain; read and checked like every input)."""
    return setup.model_spec().geometry()


def nominal_model(setup: Setup, X_MB=None) -> KinematicModel:
    """The set-up's model (robot, error terms, tool); X_MB identity unless given."""
    return build_model(setup.model_spec(), X_MB=np.eye(4) if X_MB is None else X_MB,
                       tool=setup.tool())


def _aligned_base(model: KinematicModel, meas: Measurements) -> np.ndarray:
    """X_MB by the least-squares rigid alignment (Kabsch) of the nominal tool positions in the
    base frame with the measured ones in M, over every point measured."""
    unit = model.with_frames(X_MB=np.eye(4))
    a = unit.frames(meas.q)[0][..., :3, 3].reshape(-1, 3)
    b = meas.positions().reshape(-1, 3)
    ok = np.all(np.isfinite(b), axis=1)
    a, b = a[ok], b[ok]
    if len(a) < 3:
        raise InputError(f"{meas.source}: at least 3 measured points are needed to place the base")
    ca, cb = a.mean(0), b.mean(0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return make_pose(R, cb - R @ ca)


def base_pose(setup: Setup, model: KinematicModel, meas: Measurements,
              method: str | None = None) -> tuple[np.ndarray, str]:
    """X_MB as the set-up says, or by ``method`` ∈ {"given", "single_pose", "fit"}. The fit
    starts from the study's Eq. 8 for pose data and from a rigid alignment of the points for
    position data (and for poses whose rotation the set-up does not trust)."""
    fm = base_from_measurements(setup)
    method = method or ("given" if fm is None else fm.method)
    if method == "given":
        if setup.base is None:
            raise InputError(f"{setup.source}: base: no explicit pose given")
        return pose_matrix(setup.base, f"{setup.source}: base"), "given in the set-up"
    if method not in ("single_pose", "fit"):
        raise InputError(f"unknown base method {method!r}")
    unit = model.with_frames(X_MB=np.eye(4))
    if meas.kind == "pose" and (setup.estimation.use_rotation or method == "single_pose"):
        pose_id = fm.pose if fm is not None else 1
        rows = np.flatnonzero(meas.pose_ids == pose_id)
        k = int(rows[0]) if rows.size else 0
        if method == "single_pose" and not rows.size:
            raise InputError(f"{meas.source}: base.from_measurements.pose {pose_id} is not in the "
                             "file")
        # Eq. 8: X_MB = X_MR,k · (g(q_k) · X_ER)⁻¹, using the nominal chain
        X_MB = meas.X_MR[k] @ invert(unit.poses(meas.q[k:k + 1])[0])
        if method == "single_pose":
            return X_MB, f"single pose {pose_id} (the study's Eq. 8)"
    elif method == "single_pose":
        raise InputError(f"{setup.source}: base.from_measurements: single_pose needs pose "
                         "measurements; position data place the base by method: fit")
    else:
        X_MB = _aligned_base(model, meas)
    # fit: the six base parameters over all poses, nominal kinematics
    m = unit.with_frames(X_MB=X_MB)
    free = np.zeros(m.num_parameters, bool)
    free[m.parameters.group_indices("base")] = True
    res = identify(CalibrationProblem(m, meas.q, free=free, **meas.problem_data(),
                                      trust_rotation=setup.estimation.use_rotation),
                   statistics=False)
    X_fit = X_MB @ frame_error_transform(res.e[m.parameters.group_indices("base")])
    return X_fit, f"fitted over all {len(meas)} poses (nominal kinematics)"


def gimbal_margin_deg(meas: Measurements, seq: str) -> tuple[float, int]:
    """(smallest distance in degrees of a measured orientation from the Euler sequence's
    singularity, pose id where it occurs)."""
    seq = check_sequence(seq)
    middle = np.degrees(matrix_to_euler(meas.X_MR[:, :3, :3], seq)[:, 1])
    if seq[0].lower() == seq[2].lower():          # proper Euler: singular at 0° and 180°
        margin = np.minimum(np.abs(middle), np.abs(180.0 - np.abs(middle)))
    else:                                          # Tait–Bryan: singular at ±90°
        margin = 90.0 - np.abs(middle)
    k = int(np.argmin(margin))
    return float(margin[k]), int(meas.pose_ids[k])


def euler_residual_fallback(setup: Setup, meas: Measurements) -> tuple[Setup, str | None]:
    """With ``rotation_residual: euler`` and a measured pose within ``GIMBAL_MARGIN_DEG`` of the
    Euler singularity: a set-up that fits the log residual instead, and the warning; otherwise
    the set-up itself and None."""
    if setup.estimation.rotation_residual != "euler" or not len(meas) or meas.kind != "pose":
        return setup, None
    margin, pose = gimbal_margin_deg(meas, setup.data.euler)
    if margin >= GIMBAL_MARGIN_DEG:
        return setup, None
    return setup.with_estimation(rotation_residual="log"), (
        f"{meas.source}: pose {pose} lies {margin:.2g} deg from the gimbal lock of the Euler "
        f"sequence {setup.data.euler!r} (closer than {GIMBAL_MARGIN_DEG:g} deg), where Euler "
        "differences are ill-defined: fitting with rotation_residual: log instead of euler")


def make_problem(setup: Setup, model: KinematicModel, meas: Measurements) -> CalibrationProblem:
    """The calibration problem of the set-up's estimation section on ``meas``."""
    est = setup.estimation
    P = model.num_parameters
    free = np.ones(P, bool)
    for name in est.fixed:
        try:
            free[model.parameters.index(name)] = False
        except KeyError as e:
            raise InputError(f"{setup.source}: estimation.fixed: {e.args[0]}") from None
    if not free.any():
        raise InputError(f"{setup.source}: estimation.fixed: every one of the {P} parameters is "
                         "fixed; nothing is left to identify")
    if meas.kind != ("pose" if setup.measurement == "pose" else "position"):
        raise InputError(f"{meas.source}: {meas.kind} data, but the set-up {setup.source} says "
                         f"measurement: {setup.measurement}")
    lower = upper = None
    if est.bound > 0:
        upper = est.bound / model.parameters.scales
        lower = -upper
    return CalibrationProblem(model, meas.q, free=free, lower=lower, upper=upper,
                              prior_sigma=est.prior_sigmas(model.parameters, setup.source),
                              rotation_residual=est.rotation_residual, euler=setup.data.euler,
                              trust_rotation=est.use_rotation, **est.noise(),
                              **meas.problem_data())


def structure_notes(model: KinematicModel, *, selected: bool = False) -> list[str]:
    """What the model's structure cannot represent, in words: a tilt between (nearly) parallel
    consecutive joint axes under DH errors without Hayati's β. ``selected``: the model was chosen
    by ``--model auto``, which compared the structures that can."""
    from drake_calib.model.terms import untilted_parallel_pairs

    pairs = untilted_parallel_pairs(model.geometry, model.terms)
    if not pairs:
        return []
    text = ", ".join(f"{a}–{b}" for a, b in pairs)
    return [f"joints {text} have (nearly) parallel axes: DH errors cannot represent a small tilt "
            "of one such axis against the other (about the axis normal to both the joint axis "
            "and the common normal), so a real misalignment there stays in the residuals and "
            "distorts the other estimates; "
            + ("--model auto compared the structures that can (hayati, complete) and did not "
               "choose them on these poses" if selected else
               "add terms: [!Hayati {}] (β tilts) or use terms: [!JointFrameErrors {}] "
               "(complete) — the 'hayati' and 'complete' candidates of --model auto")]


def instrument_notes(problem: CalibrationProblem) -> list[str]:
    """What the instrument cannot see, in words: one target measures no orientation of the
    tool, targets on one line none about that line; the rank is then lower than three
    non-collinear targets would give at the same configurations — both ranks are given."""
    model = problem.model
    if problem.observation.kind != "position":
        return []
    p = model.tool.p_E
    if len(p) > 1 and np.linalg.matrix_rank(p - p.mean(axis=0), tol=1e-6) >= 2:
        return []
    from drake_calib.estimation.solvers import structural_rank
    from drake_calib.model.spec import Targets
    three = model.with_frames(tool=Targets(("A", "B", "C"), p[0] + 0.08 * np.array(
        [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])))
    full = CalibrationProblem(three, problem.q, p_meas=three.frames(problem.q)[0][..., :3, 3])
    what = ("one target measures no orientation of the tool" if len(p) == 1 else
            f"{len(p)} targets on one line measure no rotation of the tool about it")
    return [f"{what}: these poses identify {structural_rank(problem)} directions, three "
            f"non-collinear targets would identify {structural_rank(full)} (with 9 target "
            "offsets); the lost ones are among the dependent combinations above (the last "
            "joints' angles and lengths with the target offsets along the flange)"]


def record(result: IdentificationResult, model: KinematicModel, *, setup: Setup | None = None,
           base_method: str = "", measurements: str = "", setup_text: str = "") -> dict:
    """What a model file keeps of how a calibration was obtained (display units: mm, deg, …)."""
    params = model.parameters
    status = statuses(result)
    prior = (np.full(len(params), np.inf) if result.prior_sigma is None else result.prior_sigma)
    table = [{"name": p.name, "unit": p.unit, "value": float(v * p.scale),
              "std": float(s * p.scale), "status": str(st),
              **({"prior_std": float(ps * p.scale)} if np.isfinite(ps) else {})}
             for p, v, s, st, ps in zip(params.params, result.e, result.std, status, prior)]
    ident = result.identifiability
    sums = [{"combination": format_combination(c),
             "value": float(combination_vector(c, ident.names) @ params.to_display(result.e))}
            for c in ident.group_sums]
    return {
        "measurements": measurements,
        "setup": {"source": "" if setup is None else setup.source, "text": setup_text},
        "base_method": base_method,
        "solver": {"method": result.method, "split": result.split, "status": result.status,
                   "message": result.message, "iterations": int(result.iterations),
                   "cost_initial": float(result.cost_initial),
                   "cost_final": float(result.cost_final), "time_s": float(result.time_s)},
        "residuals": {"poses": int(len(result.residuals)), "accepted": int(result.accepted.sum()),
                      "kind": result.kind, "rms_position_mm": result.rms_position_mm,
                      "rms_angle_deg": result.rms_angle_deg,
                      "noise_factor": float(result.sigma_factor),
                      "effective_parameters": float(result.effective_parameters),
                      "outlier_rows": [int(i) + 1 for i in np.flatnonzero(result.outliers)],
                      "rejected_rows": [int(i) + 1 for i in np.flatnonzero(~result.accepted)]},
        "identifiability": ident.to_dict(),
        "identifiable_sums": sums,
        "parameters": table,
    }


def statuses(result: IdentificationResult) -> np.ndarray:
    """(P,) per parameter: identified (by the data) | prior (estimated, but pinned only by its
    prior: the data alone leave it dependent) | dependent | fixed."""
    return np.where(result.prior_only, "prior",
                    np.where(result.identified, "identified",
                             np.where(result.free, "dependent", "fixed"))).astype(str)


def calibration(setup: Setup, problem: CalibrationProblem, result: IdentificationResult, *,
                base_method: str = "", measurements: str = "", noise=None) -> Calibration:
    """The :class:`Calibration` of a finished identification of ``problem`` (with the
    NoiseEstimate ``noise`` when the set-up left noise levels to the data)."""
    from drake_calib.estimation.noise_estimate import per_axis_rms

    text = ""
    if setup.source:
        from drake_calib.files import read_input_text
        text = read_input_text(setup.source, "set-up file")
    model = problem.model
    rec = record(result, model, setup=setup, base_method=base_method,
                 measurements=measurements, setup_text=text)
    rms = per_axis_rms(problem, result)
    sp, sr = problem.sigma_axes
    rec["residuals"]["per_axis"] = {
        "frame": rms["frame"],
        "rms_position_mm": [float(v) for v in rms["position"] * 1e3],
        "rms_angle_deg": None if rms["angle"] is None else [float(v) for v in
                                                            np.degrees(rms["angle"])],
        "sigma_position_mm": [float(v) for v in sp * 1e3],
        "sigma_angle_deg": [float(v) for v in np.degrees(sr)]}
    if noise is not None:
        rec["noise_estimate"] = noise.to_dict()
    return Calibration(model=model, e=result.e, covariance=result.covariance,
                       status=statuses(result), euler=setup.data.euler, record=rec,
                       result=result, setup=setup)


def prepare(setup: Setup, meas: Measurements,
            base_method: str | None = None) -> tuple[CalibrationProblem, str]:
    """The set-up's problem on ``meas``: its model with the base pose placed as the set-up says
    (or by ``base_method``), and how the base was placed."""
    model = nominal_model(setup)
    X_MB, how = base_pose(setup, model, meas, base_method)
    return make_problem(setup, model.with_frames(X_MB=X_MB), meas), how


def calibrate(setup: Setup, meas: Measurements, *, base_method: str | None = None,
              method: str | None = None, split: str | None = None) -> Calibration:
    """Run the whole identification the set-up describes (``method``/``split`` override it)."""
    problem, how = prepare(setup, meas, base_method)
    problem, res, noise = fit_with_noise(setup, problem, method=method, split=split)
    return calibration(setup, problem, res, base_method=how, measurements=meas.source,
                       noise=noise)


def fit_with_noise(setup: Setup, problem: CalibrationProblem, *, method: str | None = None,
                   split: str | None = None):
    """:func:`identify_setup`, with the noise levels the set-up leaves to the data (``auto``)
    estimated alongside (:mod:`drake_calib.estimation.noise_estimate`). Returns (the problem
    with the σ used, the result, the NoiseEstimate or None)."""
    groups = setup.estimation.estimated_noise()
    if not groups:
        return problem, identify_setup(setup, problem, method=method, split=split), None
    from drake_calib.estimation.noise_estimate import estimate_noise
    return estimate_noise(problem, groups,
                          lambda p: identify_setup(setup, p, method=method, split=split))


def identify_setup(setup: Setup, problem: CalibrationProblem, *, method: str | None = None,
                   split: str | None = None, statistics: bool = True) -> IdentificationResult:
    """The identification the set-up's estimation section asks for on ``problem``: its solver,
    split and loss — or, with ``estimation.constraints``, the identification program with them
    (SNOPT; ``method: snopt`` or IPOPT with ``--method``… only SNOPT/IPOPT solve programs)."""
    est = setup.estimation
    if est.constraints:
        from drake_calib.io.constraints import parse_constraints
        cons = parse_constraints(est.constraints, problem.model, setup.source)
        return identify(problem, program=problem.to_program(constraints=cons),
                        method=method or est.method)
    return identify(problem, method=method or est.method, split=split or est.split,
                    loss=est.loss, loss_threshold=est.loss_threshold,
                    max_iterations=est.max_iterations, statistics=statistics)
