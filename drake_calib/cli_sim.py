"""Command-line entries for the simulations and tasks: ``campaign``, ``compensate``, ``insertion``.

Kept apart from ``cli.py`` (the calibration commands) so that the calibration commands do not
import the Drake systems; each handler imports its module when it runs.
"""
from __future__ import annotations

import json


def cmd_campaign(args, progress) -> int:
    import dataclasses

    from drake_calib.systems.campaign import Scenario, run
    from drake_calib.systems.campaign_summary import format_summary, load_scenario

    scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    overrides = {f: getattr(args, f) for f in ("seed", "num_configurations", "num_validation",
                                               "output_csv", "meshcat_html")}
    scenario = dataclasses.replace(scenario, **{k: v for k, v in overrides.items() if v is not None})
    out = run(scenario=scenario, progress=progress)
    print(json.dumps(out) if args.json else format_summary(out))
    return 0 if out["status"] == "converged" else 3


def cmd_compensate(args, progress) -> int:
    from drake_calib.tasks.compensation import compensate_file

    compensate_file(args.model, args.targets, args.output, euler=args.euler, frame=args.frame,
                    max_correction_deg=args.max_correction_deg,
                    max_position_std_mm=args.max_position_std_mm)
    progress(f"wrote {args.output}")
    return 0


def cmd_insertion(args, progress) -> int:
    from drake_calib.tasks.insertion import Scenario, run
    from drake_calib.tasks.insertion_summary import format_summary, load_scenario

    scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    scenario.contact = scenario.contact or bool(args.contact)
    if args.holes:
        scenario.contact_holes = args.holes
    if args.meshcat_html:
        scenario.meshcat_html = args.meshcat_html
    if args.output:
        scenario.figures_dir = args.output
    out = run(scenario=scenario, progress=progress)
    print(json.dumps(out) if args.json else format_summary(out))
    return 0


def cmd_select_poses(args, progress) -> int:
    import numpy as np

    from drake_calib.errors import InputError
    from drake_calib.files import write_text_atomic
    from drake_calib.io.setup import load_setup, pose_matrix
    from drake_calib.pipeline import nominal_model
    from drake_calib.systems.tracker import OpticalTrackerConfig
    from drake_calib.tasks.pose_selection import candidate_configurations, select_poses

    setup = load_setup(args.setup)
    if setup.base is None or setup.base.from_measurements is not None:
        raise InputError(f"{setup.source}: select-poses needs the base pose X_MB given explicitly "
                         "(rotation/euler_deg and translation_mm), not from measurements")
    model = nominal_model(setup, X_MB=pose_matrix(setup.base, f"{setup.source}: base"))
    rng = np.random.default_rng(args.seed)
    progress(f"drawing {args.candidates} candidate configurations …")
    cand = candidate_configurations(model, args.candidates, rng,
                                    tracker=OpticalTrackerConfig() if args.visible else None,
                                    min_height=args.min_height_mm * 1e-3,
                                    self_collision=args.self_collision)
    idx = select_poses(model, cand, args.n, criterion=args.criterion, seed=args.seed)
    lines = [f"# {args.n} {args.criterion}-optimal configurations of {len(cand)} candidates "
             f"(set-up {setup.source}, seed {args.seed})",
             "pose," + ",".join(f"j{i + 1}_deg" for i in range(model.table.num_joints))]
    lines += [f"{k + 1}," + ",".join(f"{v:.4f}" for v in np.degrees(cand[i])) for k, i in enumerate(idx)]
    write_text_atomic(args.output, "\n".join(lines) + "\n")
    progress(f"wrote {args.output}")
    return 0


def add_commands(sub, progress) -> None:
    c = sub.add_parser("campaign", help="simulate a closed-loop calibration campaign (Drake Diagram)")
    c.add_argument("--scenario", help="campaign scenario YAML (default: built-in)")
    c.add_argument("--seed", type=int)
    c.add_argument("--num-configurations", dest="num_configurations", type=int)
    c.add_argument("--num-validation", dest="num_validation", type=int)
    c.add_argument("--output-csv", dest="output_csv", help="measurement CSV to write")
    c.add_argument("--meshcat-html", dest="meshcat_html", help="standalone Meshcat recording")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=lambda a: cmd_campaign(a, progress))

    k = sub.add_parser("compensate", help="joint targets that put the flange where planned")
    k.add_argument("model", help="calibrated model file")
    k.add_argument("targets", help="targets CSV: target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg")
    k.add_argument("-o", "--output", required=True, help="joints CSV to write")
    k.add_argument("--euler", default="XYZ")
    k.add_argument("--frame", default="flange", choices=["flange", "marker"],
                   help="targets are flange poses in the base frame, or marker poses in M")
    k.add_argument("--max-correction-deg", type=float, default=1.0,
                   help="refuse corrections larger than this on any joint")
    k.add_argument("--max-position-std-mm", type=float, default=None,
                   help="refuse targets where the predicted position std exceeds this")
    k.set_defaults(func=lambda a: cmd_compensate(a, progress))

    p = sub.add_parser("select-poses", help="choose calibration configurations (D-optimal)")
    p.add_argument("--setup", required=True, help="set-up with an explicit base pose")
    p.add_argument("-n", "--n", type=int, default=30, help="configurations to select")
    p.add_argument("--candidates", type=int, default=500)
    p.add_argument("--criterion", default="D", choices=["D", "O1"])
    p.add_argument("--min-height-mm", type=float, default=50.0,
                   help="every link origin and the marker at least this high above the base plane")
    p.add_argument("--visible", action="store_true",
                   help="marker within the tracker's range and field of view (default tracker config)")
    p.add_argument("--self-collision", action="store_true", help="reject self-colliding poses")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-o", "--output", required=True, help="joints CSV (pose,j1_deg,…)")
    p.set_defaults(func=lambda a: cmd_select_poses(a, progress))

    i = sub.add_parser("insertion", help="the 24-hole pin insertion, nominal vs calibrated")
    i.add_argument("--scenario", help="insertion scenario YAML")
    i.add_argument("--contact", action="store_true", help="Drake contact simulation of each insertion")
    i.add_argument("--holes", nargs="+", help="holes simulated in contact (default: all 24)")
    i.add_argument("--meshcat-html", help="folder for one nominal and one calibrated recording")
    i.add_argument("-o", "--output", help="folder for the figures (Figs 16, 17, 19)")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=lambda a: cmd_insertion(a, progress))
