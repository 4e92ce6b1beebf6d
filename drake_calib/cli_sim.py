"""Command-line entries for the simulations and tasks: ``campaign``, ``study``, ``compensate``,
``select-poses``, ``insertion``, ``path-accuracy``, ``iso9283``.

Kept apart from ``cli.py`` (the calibration commands) so that the calibration commands do not
import the Drake systems; each handler imports its module when it runs.
"""
from __future__ import annotations

from drake_calib.cli_common import (euler_sequence, finite_float, nonnegative_int, positive_float,
                                    positive_int, print_json)


def cmd_campaign(args, progress) -> int:
    from drake_calib.files import check_outputs
    from drake_calib.systems.campaign import Scenario, run, setup_path_for
    from drake_calib.systems.campaign_summary import format_summary, load_scenario, with_overrides

    scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    scenario = with_overrides(scenario, {f: getattr(args, f) for f in (
        "seed", "num_configurations", "num_validation", "output_csv", "meshcat_html")})
    outputs = [p for p in (scenario.output_csv, scenario.meshcat_html) if p]
    if scenario.output_csv:
        outputs.append(setup_path_for(scenario.output_csv))
    check_outputs(outputs)
    out = run(scenario=scenario, progress=progress)
    if args.json:
        print_json(out)
    else:
        print(format_summary(out))
    return 0 if out["status"] == "converged" else 3


def scheduler_address(text: str) -> str:
    """A Dask scheduler address ``tcp://HOST:PORT`` (or ``tls://``)."""
    import argparse
    import re
    if not re.fullmatch(r"(tcp|tls)://[^\s/:]+(:\d{1,5})", text or ""):
        raise argparse.ArgumentTypeError(f"must be tcp://HOST:PORT (the address `dask scheduler` "
                                         f"prints), got {text!r}")
    return text


def cmd_study(args, progress) -> int:
    from drake_calib.errors import InputError
    from drake_calib.tasks.study import load_study, require_dask, run_study
    from drake_calib.tasks.study_summary import format_summary

    if args.scheduler and args.workers:
        raise InputError("--workers sizes the local cluster; with --scheduler the workers are "
                         "those started with `dask worker` (drop --workers)")
    require_dask()
    study = load_study(args.sweep)
    out = run_study(study, args.output, scheduler=args.scheduler, workers=args.workers,
                    max_runs=args.max_runs, target_mm=args.target_mm, progress=progress)
    if args.json:
        print_json(out)
    else:
        print(format_summary(out))
    return 0


def cmd_compensate(args, progress) -> int:
    from drake_calib.files import check_outputs
    from drake_calib.tasks.compensation import compensate_file

    check_outputs([args.output])
    compensate_file(args.model, args.targets, args.output, euler=args.euler, frame=args.frame,
                    max_correction_deg=args.max_correction_deg,
                    max_position_std_mm=args.max_position_std_mm)
    progress(f"wrote {args.output}")
    return 0


def cmd_insertion(args, progress) -> int:
    from drake_calib.errors import InputError
    from drake_calib.files import check_output_folder
    from drake_calib.tasks.insertion import Scenario, parse_hole, run
    from drake_calib.tasks.insertion_summary import format_summary, load_scenario

    scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    scenario.contact = scenario.contact or bool(args.contact)
    if args.holes:
        for h in args.holes:
            try:
                parse_hole(h)
            except ValueError as e:
                raise InputError(f"--holes: {e}") from None
        scenario.contact_holes = args.holes
    if args.meshcat_html:
        scenario.meshcat_html = args.meshcat_html
    if args.guidance is not None:
        scenario.guidance = args.guidance
    if args.output:
        scenario.figures_dir = args.output
    for folder in (scenario.figures_dir, scenario.meshcat_html):
        if folder:
            check_output_folder(folder)
    jobs = args.jobs
    if jobs is None:
        from drake_calib.parallel import default_jobs
        jobs = default_jobs()
    out = run(scenario=scenario, progress=progress, jobs=jobs)
    if args.json:
        print_json(out)
    else:
        print(format_summary(out))
    return 0


def cmd_path_accuracy(args, progress) -> int:
    import dataclasses
    import io

    from drake_calib.files import check_output_folder, check_outputs, write_files
    from drake_calib.io.yaml_check import load_typed
    from drake_calib.tasks import path_accuracy as pa

    sc = (load_typed(args.scenario, pa.Scenario, what="path-accuracy scenario",
                     defaults=pa.Scenario()) if args.scenario else pa.Scenario())
    if args.cycles is not None:
        sc = dataclasses.replace(sc, cycles=args.cycles)
    pa.validate_scenario(sc, args.scenario or "scenario")
    figure = (check_output_folder(args.output) / "path_accuracy.png" if args.output
              else sc.figure)                  # written below, through files.write_files
    if figure:
        check_outputs([figure], create_folders=True)
    out = pa.run(scenario=dataclasses.replace(sc, figure=None), progress=progress,
                 keep_figure=bool(figure))
    fig = out.pop("figure_object", None)
    if figure:
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        out["figure"] = str(write_files({figure: buf.getvalue()}, create_folders=True)[0])
    if args.json:
        print_json(out)
    else:
        from drake_calib.tasks.path_accuracy import format_summary
        print(format_summary(out))
    return 0


def cmd_iso9283(args, progress) -> int:
    from drake_calib.tasks.iso9283 import format_report, iso9283_report

    out = iso9283_report(args.measured, args.commanded, euler=args.euler,
                         path_points=args.path_points)
    if args.json:
        print_json(out)
    else:
        print(format_report(out))
    return 0


def visible_model(setup, model):
    """``model`` seen from the set-up's camera frame C (``X_CB = X_MC⁻¹ · X_MB``) and the
    :class:`OpticalTrackerConfig` of its range and field of view, for the visibility filter
    (which looks along +z of the frame the marker positions are given in)."""
    from drake_calib.io.setup import tracker_view
    from drake_calib.model.poses import invert
    from drake_calib.systems.tracker import OpticalTrackerConfig

    X_MC, lo, hi, fov = tracker_view(setup)
    config = OpticalTrackerConfig(min_range=lo, max_range=hi, half_fov_deg=fov,
                                  position_sigma_bands=((lo, hi, 1e-4),))
    return model.with_frames(X_MB=invert(X_MC) @ model.X_MB), config


def cmd_select_poses(args, progress) -> int:
    import numpy as np

    from drake_calib.errors import InputError
    from drake_calib.files import check_outputs, write_text_atomic
    from drake_calib.io.setup import load_setup, pose_matrix
    from drake_calib.pipeline import nominal_model
    from drake_calib.tasks.pose_selection import candidate_configurations, select_poses

    setup = load_setup(args.setup)
    if setup.base is None or setup.base.from_measurements is not None:
        raise InputError(f"{setup.source}: select-poses needs the base pose X_MB given explicitly "
                         "(rotation/euler_deg and translation_mm), not from measurements "
                         "(e.g. --setup paper-experiment-printed-base)")
    if args.n > args.candidates:
        raise InputError(f"-n {args.n}: more configurations than the {args.candidates} "
                         "candidates (raise --candidates)")
    check_outputs([args.output])
    model = nominal_model(setup, X_MB=pose_matrix(setup.base, f"{setup.source}: base"))
    rng = np.random.default_rng(args.seed)
    progress(f"drawing {args.candidates} candidate configurations …")
    filter_model, tracker = visible_model(setup, model) if args.visible else (model, None)
    try:
        cand = candidate_configurations(filter_model, args.candidates, rng, tracker=tracker,
                                        min_height=args.min_height_mm * 1e-3,
                                        self_collision=args.self_collision)
    except InputError as e:
        hint = (" (the set-up's tracker: section says where the cameras look)" if args.visible
                else "")
        raise InputError(f"{setup.source}: {e}{hint}") from None
    progress(f"selecting {args.n} {args.criterion}-optimal configurations …")
    idx = select_poses(model, cand, args.n, criterion=args.criterion, seed=args.seed)
    lines = [f"# {args.n} {args.criterion}-optimal configurations of {len(cand)} candidates "
             f"(set-up {setup.source}, seed {args.seed}"
             + (", visible to the set-up's tracker" if args.visible else "") + ")",
             "pose," + ",".join(f"j{i + 1}_{j.unit}" for i, j in enumerate(model.geometry.joints))]
    scale = np.where(model.geometry.revolute, np.degrees(1.0), 1e3)
    lines += [f"{k + 1}," + ",".join(f"{v:.4f}" for v in cand[i] * scale)
              for k, i in enumerate(idx)]
    write_text_atomic(args.output, "\n".join(lines) + "\n")
    progress(f"wrote {args.output}")
    return 0


def add_commands(command, progress) -> None:
    """Add the simulation and task commands; ``command(name, help=…)`` makes a sub-parser."""
    c = command("campaign", help="simulate a closed-loop calibration campaign (Drake Diagram)")
    c.add_argument("--scenario", help="campaign scenario YAML (fields of campaign.Scenario; "
                                      "default: the built-in scenario)")
    c.add_argument("--seed", type=nonnegative_int, help="random seed (default: the scenario's, 0)")
    c.add_argument("--num-configurations", dest="num_configurations", type=positive_int,
                   help="calibration configurations (default: the scenario's, 30)")
    c.add_argument("--num-validation", dest="num_validation", type=positive_int,
                   help="validation configurations (default: the scenario's, 20)")
    c.add_argument("--output-csv", dest="output_csv",
                   help="measurement CSV to write; its set-up is written beside it as "
                        "<name>.setup.yaml, so `calibrate CSV --setup <name>.setup.yaml` works")
    c.add_argument("--meshcat-html", dest="meshcat_html", help="standalone Meshcat recording")
    c.add_argument("--json", action="store_true", help="print the result as one JSON document")
    c.set_defaults(func=lambda a: cmd_campaign(a, progress))

    s = command("study", help="plan a campaign: a sweep of simulated campaigns on Dask (needs "
                              "pip install 'drake-calib[study]')")
    s.add_argument("sweep", help="sweep YAML: base (campaign scenario fields), sweep (field: "
                                 "[values], dotted keys for nested fields), seeds")
    s.add_argument("-o", "--output", required=True,
                   help="results CSV, one row per run, rewritten as runs finish; an existing one "
                        "of the same study is resumed; the figure goes beside it (<name>.png)")
    s.add_argument("--scheduler", type=scheduler_address,
                   help="a running Dask scheduler, tcp://HOST:PORT (default: a LocalCluster on "
                        "this machine)")
    s.add_argument("--workers", type=positive_int,
                   help="worker processes of the LocalCluster, one thread each (default: the "
                        "machine's cores)")
    s.add_argument("--target-mm", dest="target_mm", type=positive_float, default=0.05,
                   help="truth RMS target for the smallest-pose-count summary")
    s.add_argument("--max-runs", dest="max_runs", type=positive_int,
                   help="run at most this many of the missing runs now (rerun to continue)")
    s.add_argument("--json", action="store_true", help="print the summary as one JSON document")
    s.set_defaults(func=lambda a: cmd_study(a, progress))

    k = command("compensate", help="joint targets that put the flange where planned")
    k.add_argument("model", help="calibrated model file")
    k.add_argument("targets", help="targets CSV: target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg")
    k.add_argument("-o", "--output", required=True, help="joints CSV to write")
    k.add_argument("--euler", type=euler_sequence, default="XYZ",
                   help="Euler sequence of the targets' rx, ry, rz (scipy string)")
    k.add_argument("--frame", default="flange", choices=["flange", "marker"],
                   help="targets are flange poses in the base frame, or marker poses in M")
    k.add_argument("--max-correction-deg", type=positive_float,
                   default=2.0,   # compensation.DEFAULT_MAX_CORRECTION_DEG (tested equal)
                   help="refuse corrections larger than this on any joint (the experiment's "
                        "robot needs up to 1.09°)")
    k.add_argument("--max-position-std-mm", type=positive_float, default=None,
                   help="refuse targets where the predicted position std exceeds this "
                        "(default: no limit)")
    k.set_defaults(func=lambda a: cmd_compensate(a, progress))

    p = command("select-poses", help="choose calibration configurations (D-optimal)")
    p.add_argument("--setup", required=True, help="set-up with an explicit base pose")
    p.add_argument("-n", "--n", type=positive_int, default=30, help="configurations to select")
    p.add_argument("--candidates", type=positive_int, default=500,
                   help="random candidate configurations to choose from")
    p.add_argument("--criterion", default="D", choices=["D", "O1"],
                   help="D: log det of the information matrix; O1: its normalised root")
    p.add_argument("--min-height-mm", type=finite_float, default=50.0,
                   help="every link origin and the marker at least this high above the base plane")
    p.add_argument("--visible", action="store_true",
                   help="marker within the range and field of view of the set-up's tracker "
                        "(its tracker: section)")
    p.add_argument("--self-collision", action="store_true", help="reject self-colliding poses")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="random seed")
    p.add_argument("-o", "--output", required=True, help="joints CSV (pose,j1_deg,…)")
    p.set_defaults(func=lambda a: cmd_select_poses(a, progress))

    i = command("insertion", help="the 24-hole pin insertion, nominal vs calibrated")
    i.add_argument("--scenario", help="insertion scenario YAML (fields of insertion.Scenario)")
    i.add_argument("--contact", action="store_true",
                   help="also a Drake contact simulation of each insertion in --holes")
    i.add_argument("--holes", nargs="+",
                   help="holes simulated in contact, H11 … H46 (default: all 24)")
    i.add_argument("--meshcat-html", help="folder for one nominal and one calibrated recording")
    i.add_argument("-o", "--output", help="folder for the figures (Figs 16, 17, 19)")
    i.add_argument("--guidance", choices=["none", "tracker"],
                   help="with --contact, tracker: the three arms (nominal, calibrated, guided by "
                        "the tracker) through the closed-loop Diagram (default: the scenario's, "
                        "none)")
    i.add_argument("--jobs", type=positive_int, default=None,
                   help="worker processes for the contact simulations (holes); 1 = none; the "
                        "results are the same for any number (default: the number of cores "
                        "this process may use)")
    i.add_argument("--json", action="store_true", help="print the result as one JSON document")
    i.set_defaults(func=lambda a: cmd_insertion(a, progress))

    a = command("path-accuracy", help="ISO 9283 path test in the closed-loop Diagram: nominal, "
                                      "calibrated and tracker-guided arms")
    a.add_argument("--scenario", help="path-accuracy scenario YAML (fields of "
                                      "path_accuracy.Scenario; default: the built-in one)")
    a.add_argument("--cycles", type=positive_int,
                   help="cycles per path, ≥ 2 (default: the scenario's, 10; the standard's "
                        "full test 30)")
    a.add_argument("-o", "--output", help="folder for the figure path_accuracy.png (commanded "
                                          "vs attained paths)")
    a.add_argument("--json", action="store_true", help="print the result as one JSON document")
    a.set_defaults(func=lambda a: cmd_path_accuracy(a, progress))

    s = command("iso9283", help="ISO 9283 AP/RP (poses) or AT/RT (paths) of measured cycles")
    s.add_argument("measured", help="CSV: cycle,pose,x_mm,y_mm,z_mm[,rx_deg,ry_deg,rz_deg] or "
                                    "cycle,t_s,x_mm,…; rows with an empty cycle (or 'commanded') "
                                    "are the commanded poses or path")
    s.add_argument("--commanded", help="CSV of the commanded poses (pose,x_mm,…) or path "
                                       "(t_s,x_mm,…) instead of commanded rows")
    s.add_argument("--euler", type=euler_sequence, default="XYZ",
                   help="Euler sequence of rx, ry, rz (scipy string)")
    s.add_argument("--path-points", dest="path_points", type=positive_int, default=100,
                   help="evaluation planes on the commanded path (paths only)")
    s.add_argument("--json", action="store_true", help="print the result as one JSON document")
    s.set_defaults(func=lambda a: cmd_iso9283(a, progress))
