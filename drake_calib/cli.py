"""The ``drake-calib`` command line.

Exit codes: 0 success, 1 an internal error (a bug: one line; ``--debug`` shows the traceback),
2 bad input (one line naming file, row and column), 3 an identification that cannot be trusted
(not converged, rank deficient, non-finite), 130 interrupted (Ctrl-C). Inputs are only read;
outputs are written whole or not at all and never onto an input (:mod:`drake_calib.files`).
Progress and warnings go to stderr; with ``--json`` stdout holds exactly one JSON document.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from drake_calib.cli_common import (Parser, add_debug_flag, euler_sequence, fold_count,
                                    positive_int, print_json, run_command)
from drake_calib.errors import CalibrationError, InputError

#: Cross-validation needs this many poses: every training set must identify the 28 directions
#: of a UR's 36 geometric parameters, which takes at least 5 poses (6 rows each).
MIN_CROSSVAL_POSES = 6


def _progress(msg: str) -> None:
    print(f"[drake-calib] {msg}", file=sys.stderr, flush=True)


def _warn(messages) -> None:
    for m in messages:
        _progress(f"warning: {m}")


def _load(args, need_setup=True):
    """Set-up and measurements of a calibration command, with the set-up's robot's checks; an
    Euler residual near gimbal lock falls back to the log residual (with a warning)."""
    from drake_calib.io.measurements import read_measurements
    from drake_calib.io.setup import load_setup
    from drake_calib.pipeline import euler_residual_fallback, robot_geometry

    setup = load_setup(args.setup) if need_setup else None
    if setup is not None:
        _warn(_missing_mesh_warning(setup))
    meas = read_measurements(args.measurements, euler=setup.data.euler if setup else "XYZ",
                             geometry=robot_geometry(setup) if setup else None,
                             targets=_target_names(setup),
                             drop_invalid=getattr(args, "drop_invalid", False))
    for row, reason in meas.dropped:
        _progress(f"warning: {args.measurements}: dropped line {row}: {reason}")
    _report_missing_targets(meas)
    if setup is not None:
        setup, warning = euler_residual_fallback(setup, meas)
        _warn(filter(None, [warning]))
    return setup, meas


def _missing_mesh_warning(setup) -> list[str]:
    """One warning when the set-up's URDF/SDF refers to mesh files that cannot be found here."""
    from drake_calib.model.geometry import is_description, missing_meshes
    robot = setup.robot_path()
    if not is_description(robot):
        return []
    missing = missing_meshes(robot)
    if not missing:
        return []
    return [f"{robot}: {len(missing)} mesh file(s) not found (e.g. {missing[0]}); geometry is "
            "not needed for kinematics, so the calibration goes on without them"]


def _target_names(setup):
    return (tuple(t.name for t in setup.targets)
            if setup is not None and setup.measurement == "position" else None)


def _report_missing_targets(meas) -> None:
    import numpy as np
    if meas.kind == "position":
        seen = np.all(np.isfinite(meas.p_M), axis=2)
        for k, t in np.argwhere(~seen):
            _progress(f"note: {meas.source}: pose {meas.pose_ids[k]}: target "
                      f"{meas.targets[t]!r} not measured (its rows are left out)")


def _apply_overrides(setup, args):
    """A copy of the set-up with the command line's choices (``--method``, ``--split``,
    ``--loss``, a ``--model`` candidate's terms)."""
    setup = setup.with_estimation(**{f: getattr(args, f, None) or None
                                     for f in ("method", "split", "loss")})
    model = getattr(args, "model", None)
    if model and model != "auto":          # a candidate name replaces the set-up's terms
        from drake_calib.candidates import apply_candidate
        setup = apply_candidate(setup, model)
    return setup


def cmd_calibrate(args) -> int:
    from drake_calib.evaluation import nominal_mismatch, noise_level_warning, residual_dof_warning
    from drake_calib.files import check_outputs
    from drake_calib.io.model_file import save_model
    from drake_calib.pipeline import calibrate

    setup, meas = _load(args)
    setup = _apply_overrides(setup, args)
    check_outputs([args.output])           # before the work: a bad -o fails at once
    t0 = time.perf_counter()
    if getattr(args, "model", None) == "auto":
        from drake_calib.candidates import select_model
        _check_crossval_size(meas, None)
        _progress("selecting the model by cross-validation on the calibration data …")
        setup, choice = select_model(setup, meas, progress=_progress, jobs=_jobs(args))
        _progress(f"model chosen: {choice['chosen']} ({choice['reason']})")
    cal = calibrate(setup, meas, base_method=args.base)
    res = cal.result
    _progress(res.summary(cal.model.parameters.names).replace("\n", "\n[drake-calib] "))
    if "noise_estimate" in cal.record:
        from drake_calib.estimation.noise_estimate import NoiseEstimate
        _progress(NoiseEstimate.describe(cal.record["noise_estimate"]))
    _warn(res.identifiability.confounding({p.name: p.group for p in cal.model.parameters.params}))
    _warn(nominal_mismatch(cal.model, meas, f"set-up {setup.source}"))
    _warn(residual_dof_warning(res, len(meas)))
    _warn(noise_level_warning(cal))
    from drake_calib.pipeline import structure_notes
    _warn(structure_notes(cal.model, selected=getattr(args, "model", None) == "auto"))
    if not res.success and not args.allow_unconverged:
        raise CalibrationError(f"{args.measurements}: identification {res.status}: {res.message}"
                               " (nothing written; --allow-unconverged writes it anyway)")
    data = save_model(args.output, cal)
    _progress(f"wrote {args.output} ({time.perf_counter() - t0:.2f} s)")
    if args.json:
        print_json({k: data[k] for k in ("solver", "residuals", "identifiable_sums",
                                         "noise_estimate") if k in data})
    return 0


def _model_and_measurements(args):
    """The model file, its measurement convention (or ``--euler``) and the measurements."""
    from drake_calib.io.measurements import read_measurements
    from drake_calib.io.model_file import load_model

    cal = load_model(args.model)
    euler = args.euler or cal.euler
    targets = cal.model.tool.names if cal.model.observation_kind == "position" else None
    meas = read_measurements(args.measurements, euler=euler, geometry=cal.model.geometry,
                             targets=targets)
    if meas.kind != cal.model.observation_kind:
        raise InputError(f"{args.measurements}: {meas.kind} data, but the model file "
                         f"{args.model} describes {cal.model.observation_kind} measurements")
    return cal, euler, meas


def cmd_evaluate(args) -> int:
    from drake_calib.evaluation import evaluate, format_stats_table, nominal_mismatch

    cal, euler, meas = _model_and_measurements(args)
    _warn(nominal_mismatch(cal.model, meas, f"model file {args.model}"))
    out = evaluate(cal, meas, euler)
    if args.json:
        print_json(out)
    else:
        what = ("mean |error| per axis (Euler {euler}), error norms" if meas.kind == "pose" else
                "target position errors (no orientation is measured)")
        print(f"{out['poses']} poses; {what.format(euler=euler)}")
        print(format_stats_table({"nominal": out["nominal"], "calibrated": out["calibrated"]}))
    return 0


def cmd_identifiability(args) -> int:
    import numpy as np

    from drake_calib.estimation.identifiability import analyze
    from drake_calib.pipeline import instrument_notes, prepare, structure_notes

    if args.model == "auto":
        raise InputError("identifiability --model auto: name a candidate (see `crossval`)")
    setup, meas = _load(args)
    setup = _apply_overrides(setup, args)
    problem = prepare(setup, meas)[0]
    model = problem.model
    _, J = problem.weighted(model.zero())
    ident = analyze(J[: problem.num_rows], model.parameters.names, problem.free)
    warnings = ident.confounding({p.name: p.group for p in model.parameters.params})
    warnings += structure_notes(model) + instrument_notes(problem)
    names = model.parameters.names
    prior_only = [names[i] for i in np.flatnonzero(problem.has_prior() & problem.free
                                                   & ~ident.identifiable)]
    if args.json:
        print_json({**ident.to_dict(), "prior_only": prior_only, "warnings": warnings})
    else:
        print(ident.summary())
        if problem.has_prior().any():
            print(f"with priors on {int(problem.has_prior().sum())} parameters; pinned only by "
                  "their prior (the data leave them dependent): "
                  + (", ".join(prior_only) or "none"))
        for w in warnings:
            print(f"warning: {w}")
    return 0


def _jobs(args) -> int:
    """``--jobs``, or the cores this process may use."""
    if getattr(args, "jobs", None):
        return args.jobs
    from drake_calib.parallel import default_jobs
    return default_jobs()


def _add_jobs_flag(sp) -> None:
    sp.add_argument("--jobs", type=positive_int, default=None,
                    help="worker processes for the cross-validation (candidates, outer folds); "
                         "1 = none; the results are the same for any number (default: the "
                         "number of cores this process may use)")


def _check_crossval_size(meas, k) -> None:
    n = len(meas)
    if n < MIN_CROSSVAL_POSES:
        raise InputError(f"{meas.source}: {n} poses; cross-validation needs at least "
                         f"{MIN_CROSSVAL_POSES} (each training set must identify the model)")
    if k is not None and k > n:
        raise InputError(f"--k {k}: more folds than the {n} poses; use --k ≤ {n} (--k {n} is "
                         "leave-one-out, as is omitting --k)")


def cmd_crossval(args) -> int:
    from drake_calib.candidates import compare_candidates, nested_cross_validate

    if args.inner_k is not None and not args.nested:
        raise InputError("--inner-k is the selection inside nested folds: give --nested too")
    setup, meas = _load(args)
    setup = _apply_overrides(setup, args)
    names = args.candidates.split(",") if args.candidates else None
    folds = None
    if args.folds:
        if args.k is not None:
            raise InputError("--folds and --k both choose the folds: give one")
        from drake_calib.io.folds import read_folds
        folds = read_folds(args.folds, meas.pose_ids)
    _check_crossval_size(meas, args.k)
    if args.nested:
        outer = (min(len(meas) - len(f) for f in folds) if folds is not None else
                 len(meas) - (len(meas) + args.k - 1) // args.k if args.k else len(meas) - 1)
        if args.inner_k is not None and args.inner_k > outer:
            raise InputError(f"--inner-k {args.inner_k}: more folds than the {outer} poses of an "
                             "outer training set")
    jobs = _jobs(args)
    out = compare_candidates(setup, meas, k=args.k, folds=folds, candidates=names,
                             progress=_progress, jobs=jobs)
    if args.nested:
        out["nested"] = nested_cross_validate(setup, meas, k=args.k, folds=folds,
                                              inner_k=args.inner_k or 10, candidates=names,
                                              progress=_progress, jobs=jobs)
    if args.json:
        print_json(out)
        return 0
    print(f"{out['scheme']} on {len(meas)} calibration poses (held-out error per pose; ν: "
          "effective parameters; *: the prior rung the evidence favours)")
    print(f"{'model':22s}{'params':>7s}{'ν':>6s}{'pos mean mm':>12s}{'± se':>8s}{'rms mm':>8s}"
          f"{'angle deg':>10s}{'rms deg':>8s}{'gain vs geometric mm':>23s}{'floor mm':>10s}"
          f"{'floor deg':>10s}")
    for c in out["candidates"]:
        g = c.get("gain_vs_geometric")
        gain = f"{g['gain_mm']:+.4f} ± {g['se_mm']:.4f}" if g else "—"
        nf = c["calibration"]["noise_floor"]
        a = c["angle_deg"]
        angle, angle_rms = ("—", "—") if a is None else (f"{a['mean']:.4f}", f"{a['rms']:.4f}")
        floor_angle = "—" if nf["angle_deg"] is None else f"{nf['angle_deg']:.4f}"
        name = c["name"] + ("*" if c.get("evidence_best") else "")
        print(f"{name:22s}{c['parameters']:7d}{c['effective_parameters']:6.1f}"
              f"{c['position_mm']['mean']:12.4f}{c['position_mm']['se']:8.4f}"
              f"{c['position_mm']['rms']:8.4f}{angle:>10s}{angle_rms:>8s}{gain:>23s}"
              f"{nf['position_mm']:10.4f}{floor_angle:>10s}")
    print(f"chosen: {out['chosen']} ({out['reason']})")
    print("floor: the held-out error the measurement noise alone causes, estimated from the "
          "model's residuals on all poses (systematic error a model leaves counts as noise, so "
          "the most flexible model's floor is the best estimate)")
    if args.nested:
        n = out["nested"]
        counts = ", ".join(f"{k} ×{v}" for k, v in n["chosen_counts"].items())
        print(f"nested ({n['scheme']} outside, {n['inner_scheme']} selection inside): the whole "
              f"procedure on poses it never saw: {n['position_mm']['mean']:.4f} ± "
              f"{n['position_mm']['se']:.4f} mm (rms {n['position_mm']['rms']:.4f})"
              + ("" if n["angle_deg"] is None else f", {n['angle_deg']['mean']:.4f} deg "
                 f"(rms {n['angle_deg']['rms']:.4f})")
              + f"; chosen {counts}")
    return 0


def cmd_export(args) -> int:
    from drake_calib.files import check_outputs
    from drake_calib.io.export import export
    from drake_calib.io.model_file import load_model

    wanted = [p for p in (args.urdf, args.ur_yaml, args.frames) if p is not None]
    if not wanted:
        raise InputError("export: give at least one of --urdf, --ur-yaml, --frames")
    cal = load_model(args.model)
    check_outputs(wanted)
    for path in export(cal, urdf=args.urdf, ur_yaml=args.ur_yaml, frames=args.frames):
        _progress(f"wrote {path}")
    return 0


def cmd_report(args) -> int:
    from drake_calib.evaluation import nominal_mismatch
    from drake_calib.files import check_output_folder
    from drake_calib.report import write_report

    cal, euler, meas = _model_and_measurements(args)
    check_output_folder(args.output)
    _warn(nominal_mismatch(cal.model, meas, f"model file {args.model}"))
    files = write_report(cal, meas, args.output, euler=euler)
    _progress(f"wrote {len(files)} files to {args.output}")
    return 0


def cmd_paper(args, which: str) -> int:
    from drake_calib.files import check_output_folder
    from drake_calib.reproduction import paper_experiment, paper_simulation

    mod = paper_simulation if which == "simulation" else paper_experiment
    check_output_folder(args.output)
    out = mod.run(scenario=mod.Scenario(output_dir=args.output, quick=args.quick),
                  progress=_progress)
    if args.json:
        print_json(out["json"])
    else:
        print(out["text"])
    return 0


def cmd_demo(args) -> int:
    from drake_calib.files import check_output_folder
    from drake_calib.reproduction import paper_experiment, paper_simulation

    out = Path(args.output)
    for sub in ("paper-simulation", "paper-experiment"):
        check_output_folder(out / sub)
    for mod, sub in ((paper_simulation, "paper-simulation"), (paper_experiment, "paper-experiment")):
        mod.run(scenario=mod.Scenario(output_dir=str(out / sub), quick=args.quick),
                progress=_progress)
    _progress(f"reports written under {out}/ (summary.md in each folder)")
    return 0


def cmd_examples(args) -> int:
    from drake_calib.files import check_output_folder, read_input_text, write_files
    from drake_calib.paths import data_dir, project_root, setups_dir

    if args.path:
        print(project_root())
        return 0
    if not args.folder:
        raise InputError("examples: give a folder to copy the shipped data and set-ups into "
                         "(or --path to print where they are)")
    folder = check_output_folder(args.folder)
    files = {folder / sub / f.name: read_input_text(f, "shipped file")
             for sub, src, pattern in (("data", data_dir(), "*.csv"), ("setups", setups_dir(), "*.yaml"))
             for f in sorted(src.glob(pattern))}
    taken = [str(p) for p in files if p.exists()]
    if taken:
        raise InputError(f"{taken[0]}: exists; examples never overwrites a file (choose an empty "
                         "folder)")
    for path in write_files(files, create_folders=True):
        _progress(f"wrote {path}")
    _progress(f"try: cd {args.folder} && drake-calib calibrate data/paper_experiment_calibration.csv "
              "--setup setups/paper-experiment.yaml -o model.yaml")
    return 0


def build_parser() -> Parser:
    p = Parser(prog="drake-calib", description="Kinematic calibration of serial robots from "
               "6-DOF tracker poses, on Drake. Exit codes: 0 success, 1 internal error, 2 bad "
               "input, 3 identification not trustworthy, 130 interrupted.")
    from drake_calib import __version__
    p.add_argument("--version", action="version", version=f"drake-calib {__version__}")
    add_debug_flag(p)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name, **kw):
        sp = sub.add_parser(name, **kw)
        add_debug_flag(sp, default=argparse.SUPPRESS)
        return sp

    def setup_args(sp):
        sp.add_argument("measurements", help="measurement CSV (pose,j1_deg..,x_mm..,rx_deg..)")
        sp.add_argument("--setup", required=True,
                        help="set-up YAML, or a shipped name: paper-simulation, paper-experiment")
        sp.add_argument("--drop-invalid", action="store_true",
                        help="drop rows with missing/non-finite values (reported) instead of failing")
        sp.add_argument("--method", choices=["lm", "mp-lm", "snopt", "scipy", "study"],
                        help="identification method (default: the set-up's estimation.method)")
        sp.add_argument("--split", choices=["subset", "min-norm"],
                        help="dependent parameters (default: the set-up's estimation.split)")
        sp.add_argument("--loss", choices=["linear", "huber", "cauchy", "reject"],
                        help="per-pose robust loss (default: the set-up's estimation.loss)")

    c = command("calibrate", help="identify the model errors from measurements")
    setup_args(c)
    c.add_argument("-o", "--output", required=True, help="model file to write (YAML)")
    c.add_argument("--base", choices=["given", "single_pose", "fit"],
                   help="how to get the nominal base pose X_MB (default: as the set-up says)")
    c.add_argument("--model", default=None,
                   help="non-geometric terms: geometric | auto (chosen by cross-validation) | a "
                        "candidate name (see `crossval`); default: the set-up's terms")
    _add_jobs_flag(c)
    c.add_argument("--allow-unconverged", action="store_true",
                   help="write the model file even if the identification did not converge")
    c.add_argument("--json", action="store_true",
                   help="print solver, residuals and identifiable sums as one JSON document")
    c.set_defaults(func=cmd_calibrate)

    e = command("evaluate", help="compare nominal and calibrated model with measurements")
    e.add_argument("model", help="model file written by `calibrate`")
    e.add_argument("measurements", help="measurement CSV")
    e.add_argument("--euler", type=euler_sequence, default=None,
                   help="Euler sequence of the CSV (scipy string; default: the model file's "
                        "data.euler)")
    e.add_argument("--json", action="store_true", help="print the result as one JSON document")
    e.set_defaults(func=cmd_evaluate)

    i = command("identifiability", help="rank, dependent combinations, observability")
    setup_args(i)
    i.add_argument("--model", help="a candidate model (see `crossval`) instead of the set-up's terms")
    i.add_argument("--json", action="store_true", help="print the result as one JSON document")
    i.set_defaults(func=cmd_identifiability)

    x = command("crossval", help="generalisation error of candidate models (LOO / k-fold)")
    setup_args(x)
    x.add_argument("--k", type=fold_count, default=None,
                   help="k-fold, 2 ≤ k ≤ poses (default: leave-one-out)")
    x.add_argument("--candidates", help="comma-separated candidate names (default: every "
                                        "structure that applies to the robot and the prior "
                                        "ladder; see README 'Choosing the model')")
    x.add_argument("--folds", help="CSV pose,fold: your own folds (e.g. another tool's split) "
                                   "instead of leave-one-out or --k")
    x.add_argument("--nested", action="store_true",
                   help="also the held-out error of selection + fit together (nested folds)")
    x.add_argument("--inner-k", type=fold_count, default=None,
                   help="folds of the selection inside each outer fold (default 10)")
    _add_jobs_flag(x)
    x.add_argument("--json", action="store_true", help="print the result as one JSON document")
    x.set_defaults(func=cmd_crossval)

    r = command("report", help="PNG figures and a Markdown summary")
    r.add_argument("model", help="model file written by `calibrate`")
    r.add_argument("measurements", help="measurement CSV")
    r.add_argument("-o", "--output", required=True,
                   help="output folder (created if missing; its report files are replaced)")
    r.add_argument("--euler", type=euler_sequence, default=None,
                   help="Euler sequence of the CSV (default: the model file's data.euler)")
    r.set_defaults(func=cmd_report)

    xp = command("export", help="calibrated URDF, UR kinematics yaml, base/marker frames")
    xp.add_argument("model", help="model file written by `calibrate`")
    xp.add_argument("--urdf", help="calibrated URDF to write (world = nominal base frame)")
    xp.add_argument("--ur-yaml", help="UR default_kinematics.yaml to write")
    xp.add_argument("--frames", help="YAML with X_MB and X_ER (nominal and calibrated) to write")
    xp.set_defaults(func=cmd_export)

    quick = {"simulation": "quicker: 3 fresh-noise seeds instead of 10 and 30 Monte Carlo trials",
             "experiment": "quicker: candidates by 10-fold instead of leave-one-out, nested "
                           "cross-validation 5 × 5 instead of leave-one-out × 10"}
    for which in ("simulation", "experiment"):
        sp = command(f"paper-{which}", help=f"reproduce the study's {which} with its tables")
        sp.add_argument("-o", "--output", default=f"out/paper-{which}",
                        help="output folder (summary.md, results.json, model.yaml, report/)")
        sp.add_argument("--quick", action="store_true", help=quick[which])
        sp.add_argument("--json", action="store_true",
                        help="print results.json on stdout instead of the Markdown summary")
        sp.set_defaults(func=lambda a, w=which: cmd_paper(a, w))

    d = command("demo", help="the main job: both reproductions with reports (out/)")
    d.add_argument("-o", "--output", default="out", help="output folder")
    d.add_argument("--quick", action="store_true", help="both reproductions' --quick")
    d.set_defaults(func=cmd_demo)

    ex = command("examples", help="copy the shipped data and set-ups into a folder (for a "
                                  "pip-installed drake-calib)")
    ex.add_argument("folder", nargs="?", help="folder to create data/ and setups/ in")
    ex.add_argument("--path", action="store_true",
                    help="print where the shipped models/, setups/ and data/ are, copy nothing")
    ex.set_defaults(func=cmd_examples)

    from drake_calib import cli_sim
    cli_sim.add_commands(command, _progress)
    return p


def main(argv=None) -> int:
    """Parse ``argv`` and run the command; returns the exit code (also for --help and usage
    errors, which argparse reports with SystemExit)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    return run_command(args.func, args, prog="drake-calib", debug=bool(args.debug))


if __name__ == "__main__":
    sys.exit(main())
