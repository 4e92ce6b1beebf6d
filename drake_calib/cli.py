"""The ``drake-calib`` command line.

Every command exits 0 on success, 2 on bad input (one line naming file/row/column), 3 when the
identification cannot be trusted (not converged, rank deficient, non-finite). Outputs are written
whole or not at all. Progress goes to stderr; ``--json`` output to stdout.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from drake_calib.errors import CalibrationError, InputError


def _progress(msg: str) -> None:
    print(f"[drake-calib] {msg}", file=sys.stderr, flush=True)


def _load(args, need_setup=True):
    from drake_calib.io.measurements import read_measurements
    from drake_calib.io.setup import load_setup
    from drake_calib.pipeline import robot_table

    setup = load_setup(args.setup) if need_setup else None
    table = robot_table(setup) if setup else None
    meas = read_measurements(args.measurements, euler=setup.data.euler if setup else "XYZ",
                             table=table, drop_invalid=getattr(args, "drop_invalid", False))
    for row, reason in meas.dropped:
        _progress(f"warning: {args.measurements}: dropped line {row}: {reason}")
    return setup, meas


def _apply_overrides(setup, args):
    est = setup.estimation
    for field in ("method", "split", "loss"):
        v = getattr(args, field, None)
        if v:
            setattr(est, field, v)
    model = getattr(args, "model", None)
    if model and model != "auto":          # a candidate name replaces the set-up's terms
        from drake_calib.candidates import apply_candidate
        apply_candidate(setup, model)
    return setup


def cmd_calibrate(args) -> int:
    from drake_calib.io.model_file import save_model
    from drake_calib.pipeline import calibrate

    setup, meas = _load(args)
    setup = _apply_overrides(setup, args)
    t0 = time.perf_counter()
    if getattr(args, "model", None) == "auto":
        from drake_calib.candidates import select_model
        _progress("selecting the model by cross-validation on the calibration data …")
        choice = select_model(setup, meas, progress=_progress)
        _progress(f"model chosen: {choice['chosen']} ({choice['reason']})")
    cal = calibrate(setup, meas, base_method=args.base)
    res = cal.result
    _progress(res.summary(cal.model.parameters.names).replace("\n", "\n[drake-calib] "))
    for w in res.identifiability.confounding({p.name: p.group for p in cal.model.parameters.params}):
        _progress(f"warning: {w}")
    if not res.success and not args.allow_unconverged:
        raise CalibrationError(f"{args.measurements}: identification {res.status}: {res.message}"
                               " (nothing written; --allow-unconverged writes it anyway)")
    setup_text = Path(setup.source).read_text() if setup.source else ""
    data = save_model(args.output, cal, setup_text, str(args.measurements))
    _progress(f"wrote {args.output} ({time.perf_counter() - t0:.2f} s)")
    if args.json:
        print(json.dumps({k: data[k] for k in ("solver", "residuals", "identifiable_sums")}))
    return 0


def cmd_evaluate(args) -> int:
    from drake_calib.evaluation import evaluate, format_stats_table
    from drake_calib.io.measurements import read_measurements
    from drake_calib.io.model_file import load_model

    cal = load_model(args.model)
    meas = read_measurements(args.measurements, euler=args.euler, table=cal.model.table)
    out = evaluate(cal, meas, args.euler)
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{out['poses']} poses; mean |error| per axis (Euler {args.euler}), error norms")
        print(format_stats_table({"nominal": out["nominal"], "calibrated": out["calibrated"]}))
    return 0


def cmd_identifiability(args) -> int:
    from drake_calib.estimation.identifiability import analyze
    from drake_calib.pipeline import base_pose, make_problem, nominal_model

    if args.model == "auto":
        raise InputError("identifiability --model auto: name a candidate (see `crossval`)")
    setup, meas = _load(args)
    setup = _apply_overrides(setup, args)
    model = nominal_model(setup)
    model = model.replace(X_MB=base_pose(setup, model, meas)[0])
    problem = make_problem(setup, model, meas)
    _, J = problem.weighted(model.zero())
    ident = analyze(J[: 6 * len(meas)], model.parameters.names, problem.free)
    warnings = ident.confounding({p.name: p.group for p in model.parameters.params})
    if args.json:
        print(json.dumps({**ident.to_dict(), "warnings": warnings}))
    else:
        print(ident.summary())
        for w in warnings:
            print(f"warning: {w}")
    return 0


def cmd_crossval(args) -> int:
    from drake_calib.candidates import compare_candidates, nested_cross_validate

    setup, meas = _load(args)
    setup = _apply_overrides(setup, args)
    names = args.candidates.split(",") if args.candidates else None
    if args.k is not None and args.k < 2:
        raise InputError(f"--k {args.k}: k-fold needs at least 2 folds (omit --k for leave-one-out)")
    if args.inner_k is not None and not args.nested:
        raise InputError("--inner-k is the selection inside nested folds: give --nested too")
    if args.inner_k is not None and args.inner_k < 2:
        raise InputError(f"--inner-k {args.inner_k}: needs at least 2 folds")
    out = compare_candidates(setup, meas, k=args.k, candidates=names, progress=_progress)
    if args.nested:
        out["nested"] = nested_cross_validate(setup, meas, k=args.k, inner_k=args.inner_k or 10,
                                              candidates=names, progress=_progress)
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{out['scheme']} on {len(meas)} calibration poses (held-out error per pose)")
    print(f"{'model':22s}{'params':>7s}{'pos mean mm':>12s}{'± se':>8s}{'angle deg':>10s}"
          f"{'gain vs geometric mm':>23s}{'floor mm':>10s}{'floor deg':>10s}")
    for c in out["candidates"]:
        g = c.get("gain_vs_geometric")
        gain = f"{g['gain_mm']:+.4f} ± {g['se_mm']:.4f}" if g else "—"
        nf = c["calibration"]["noise_floor"]
        print(f"{c['name']:22s}{c['parameters']:7d}{c['position_mm']['mean']:12.4f}"
              f"{c['position_mm']['se']:8.4f}{c['angle_deg']['mean']:10.4f}{gain:>23s}"
              f"{nf['position_mm']:10.4f}{nf['angle_deg']:10.4f}")
    print(f"chosen: {out['chosen']} ({out['reason']})")
    print("floor: the held-out error the measurement noise alone causes, estimated from the "
          "model's residuals on all poses (systematic error a model leaves counts as noise, so "
          "the most flexible model's floor is the best estimate)")
    if args.nested:
        n = out["nested"]
        counts = ", ".join(f"{k} ×{v}" for k, v in n["chosen_counts"].items())
        print(f"nested ({n['scheme']} outside, {n['inner_scheme']} selection inside): the whole "
              f"procedure on poses it never saw: {n['position_mm']['mean']:.4f} ± "
              f"{n['position_mm']['se']:.4f} mm, {n['angle_deg']['mean']:.4f} deg; chosen {counts}")
    return 0


def cmd_export(args) -> int:
    from drake_calib.io.export import export_frames, export_ur_yaml, export_urdf
    from drake_calib.io.model_file import load_model

    cal = load_model(args.model)
    if not (args.urdf or args.ur_yaml or args.frames):
        raise InputError("export: give at least one of --urdf, --ur-yaml, --frames")
    if args.urdf:
        export_urdf(cal, args.urdf)
    if args.ur_yaml:
        export_ur_yaml(cal, args.ur_yaml)
    if args.frames:
        export_frames(cal, args.frames)
    return 0


def cmd_report(args) -> int:
    from drake_calib.io.measurements import read_measurements
    from drake_calib.io.model_file import load_model
    from drake_calib.report import write_report

    cal = load_model(args.model)
    meas = read_measurements(args.measurements, euler=args.euler, table=cal.model.table)
    files = write_report(cal, meas, args.output, euler=args.euler)
    _progress(f"wrote {len(files)} files to {args.output}")
    return 0


def cmd_paper(args, which: str) -> int:
    from drake_calib.reproduction import paper_experiment, paper_simulation

    mod = paper_simulation if which == "simulation" else paper_experiment
    scenario = mod.Scenario(output_dir=args.output, quick=args.quick)
    out = mod.run(scenario=scenario, progress=_progress)
    if args.json:
        print(json.dumps(out["json"]))
    return 0


def cmd_demo(args) -> int:
    from drake_calib.reproduction import paper_experiment, paper_simulation

    out = Path(args.output)
    paper_simulation.run(scenario=paper_simulation.Scenario(output_dir=str(out / "paper-simulation"),
                                                            quick=args.quick), progress=_progress)
    paper_experiment.run(scenario=paper_experiment.Scenario(output_dir=str(out / "paper-experiment"),
                                                            quick=args.quick), progress=_progress)
    _progress(f"reports written under {out}/")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="drake-calib", description=__doc__.splitlines()[0] + " "
                                "Kinematic calibration of serial robots from 6-DOF tracker poses.")
    sub = p.add_subparsers(dest="command", required=True)

    def setup_args(sp):
        sp.add_argument("measurements", help="measurement CSV (pose,j1_deg..,x_mm..,rx_deg..)")
        sp.add_argument("--setup", required=True,
                        help="set-up YAML, or a shipped name: paper-simulation, paper-experiment")
        sp.add_argument("--drop-invalid", action="store_true",
                        help="drop rows with missing/non-finite values (reported) instead of failing")
        sp.add_argument("--method", choices=["lm", "mp-lm", "snopt", "scipy", "study"])
        sp.add_argument("--split", choices=["subset", "min-norm"])
        sp.add_argument("--loss", choices=["linear", "huber", "cauchy", "reject"])

    c = sub.add_parser("calibrate", help="identify the model errors from measurements")
    setup_args(c)
    c.add_argument("-o", "--output", required=True, help="model file to write (YAML)")
    c.add_argument("--base", choices=["given", "single_pose", "fit"],
                   help="how to get the nominal base pose X_MB (default: as the set-up says)")
    c.add_argument("--model", default=None,
                   help="default: the set-up's terms; geometric | auto (chosen by "
                        "cross-validation) | a candidate name "
                        "(see `crossval`)")
    c.add_argument("--allow-unconverged", action="store_true",
                   help="write the model file even if the identification did not converge")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_calibrate)

    e = sub.add_parser("evaluate", help="compare nominal and calibrated model with measurements")
    e.add_argument("model")
    e.add_argument("measurements")
    e.add_argument("--euler", default="XYZ", help="Euler sequence of the CSV (scipy string)")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_evaluate)

    i = sub.add_parser("identifiability", help="rank, dependent combinations, observability")
    setup_args(i)
    i.add_argument("--model", help="a candidate model (see `crossval`) instead of the set-up's terms")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=cmd_identifiability)

    x = sub.add_parser("crossval", help="generalisation error of candidate models (LOO / k-fold)")
    setup_args(x)
    x.add_argument("--k", type=int, default=None, help="k-fold (default: leave-one-out)")
    x.add_argument("--candidates", help="comma-separated candidate names (default: all)")
    x.add_argument("--nested", action="store_true",
                   help="also the held-out error of selection + fit together (nested folds)")
    x.add_argument("--inner-k", type=int, default=None,
                   help="folds of the selection inside each outer fold (default 10)")
    x.add_argument("--json", action="store_true")
    x.set_defaults(func=cmd_crossval)

    r = sub.add_parser("report", help="PNG figures and a Markdown summary")
    r.add_argument("model")
    r.add_argument("measurements")
    r.add_argument("-o", "--output", required=True, help="output folder")
    r.add_argument("--euler", default="XYZ")
    r.set_defaults(func=cmd_report)

    xp = sub.add_parser("export", help="calibrated URDF, UR kinematics yaml, base/marker frames")
    xp.add_argument("model")
    xp.add_argument("--urdf")
    xp.add_argument("--ur-yaml")
    xp.add_argument("--frames", help="YAML with X_MB and X_ER (calibrated)")
    xp.set_defaults(func=cmd_export)

    for which in ("simulation", "experiment"):
        sp = sub.add_parser(f"paper-{which}", help=f"reproduce the study's {which} with its tables")
        sp.add_argument("-o", "--output", default=f"out/paper-{which}")
        sp.add_argument("--quick", action="store_true", help="fewer Monte Carlo trials")
        sp.add_argument("--json", action="store_true")
        sp.set_defaults(func=lambda a, w=which: cmd_paper(a, w))

    d = sub.add_parser("demo", help="the main job: both reproductions with reports (out/)")
    d.add_argument("-o", "--output", default="out")
    d.add_argument("--quick", action="store_true")
    d.set_defaults(func=cmd_demo)

    from drake_calib import cli_sim
    cli_sim.add_commands(sub, _progress)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except InputError as e:
        print(f"drake-calib: error: {e}", file=sys.stderr)
        return 2
    except CalibrationError as e:
        print(f"drake-calib: calibration failed: {e}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
