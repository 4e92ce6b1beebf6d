"""Simulate a closed-loop calibration campaign (Drake Diagram) and identify the robot.

The robot with hidden kinematic errors is driven through random visible configurations, the
optical tracker measures the marker once the arm has settled, the measurements are written as a
SPEC §7 CSV, the 36 errors are identified and the result is checked on fresh configurations.

    python sims/calibration_campaign.py                       # the defaults (30 + 20 poses)
    python sims/calibration_campaign.py --scenario my.yaml --json
    python sims/calibration_campaign.py --num-configurations 10 --meshcat-html campaign.html

A scenario YAML holds any fields of ``drake_calib.systems.campaign.Scenario``, e.g.::

    seed: 3
    num_configurations: 30
    samples_per_pose: 8
    tracker: {position_mm: [2500, 0, 1000], look_at_mm: [0, 0, 500]}
    marker: {translation_mm: [0, 0, 100], euler_deg: [0, 0, 0]}   # merged into the defaults
    hidden_errors: {base_mm: 0.5, dh_deg: 0.3, random_signs: true}

Progress goes to stderr; the table (or, with ``--json``, one JSON object) to stdout.
"""
import argparse
import dataclasses
import json
import sys

from drake_calib.systems.campaign import Scenario, run
from drake_calib.systems.campaign_summary import format_summary, load_scenario


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", help="scenario YAML (fields of campaign.Scenario)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    parser.add_argument("--output-csv", help="write the calibration measurements here")
    parser.add_argument("--meshcat-html", help="record the run and write Meshcat's static HTML")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--num-configurations", type=int)
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    overrides = {"output_csv": args.output_csv, "meshcat_html": args.meshcat_html,
                 "seed": args.seed, "num_configurations": args.num_configurations}
    scenario = dataclasses.replace(scenario,
                                   **{k: v for k, v in overrides.items() if v is not None})
    out = run(scenario=scenario, progress=lambda msg: print(msg, file=sys.stderr, flush=True))
    print(json.dumps(out) if args.json else format_summary(out))
    return 0 if out["status"] in ("converged", "rank_deficient") else 1


if __name__ == "__main__":
    sys.exit(main())
