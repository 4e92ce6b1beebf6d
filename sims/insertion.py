"""Pin insertion on the 24-hole plate, nominal vs calibrated model (SPEC §6).

    python sims/insertion.py                                   # geometric rule, all 24 holes
    python sims/insertion.py --contact --holes H11 H44 H45 H46 # + Drake contact simulation
    python sims/insertion.py --scenario_file my.yaml --scenario_name study -o out/insertion.json

The scenario is :class:`drake_calib.tasks.insertion.Scenario` (YAML through
``pydrake.common.yaml.yaml_load_typed``: a file, optionally a named child of it, then
``--scenario_text`` overrides, then the flags). Prints one line per hole and the summary; ``-o``
writes the whole result as JSON (atomically).
"""
import argparse
import dataclasses
import json
import sys
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed

from drake_calib.files import write_text_atomic
from drake_calib.tasks.insertion import Scenario, run
from drake_calib.tasks.insertion_summary import format_summary, load_scenario


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario_file", help="YAML file with a Scenario (or named children)")
    parser.add_argument("--scenario_name", help="child of --scenario_file to use")
    parser.add_argument("--scenario_text", default="{}", help="YAML overrides, e.g. '{contact: true}'")
    parser.add_argument("--contact", action="store_true", help="run the Drake contact simulation")
    parser.add_argument("--holes", nargs="+", help="holes to simulate in contact (default: all)")
    parser.add_argument("--figures", help="directory for the PNG figures")
    parser.add_argument("--meshcat_html", help="directory for the Meshcat HTML recordings")
    parser.add_argument("-o", "--output", help="write the result as JSON here")
    args = parser.parse_args(argv)
    scenario = Scenario()
    if args.scenario_file:
        scenario = load_scenario(args.scenario_file, args.scenario_name)
    scenario = yaml_load_typed(schema=Scenario, data=args.scenario_text, defaults=scenario)
    changes = {"contact": args.contact or None, "contact_holes": args.holes,
               "figures_dir": args.figures, "meshcat_html": args.meshcat_html}
    scenario = dataclasses.replace(scenario, **{k: v for k, v in changes.items() if v})
    result = run(scenario=scenario, progress=lambda msg: print(f"[insertion] {msg}",
                                                               file=sys.stderr, flush=True))
    print(format_summary(result))
    if args.output:
        path = Path(args.output)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(path, json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
