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

    i = sub.add_parser("insertion", help="the 24-hole pin insertion, nominal vs calibrated")
    i.add_argument("--scenario", help="insertion scenario YAML")
    i.add_argument("--contact", action="store_true", help="Drake contact simulation of each insertion")
    i.add_argument("--holes", nargs="+", help="holes simulated in contact (default: all 24)")
    i.add_argument("--meshcat-html", help="folder for one nominal and one calibrated recording")
    i.add_argument("-o", "--output", help="folder for the figures (Figs 16, 17, 19)")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=lambda a: cmd_insertion(a, progress))
