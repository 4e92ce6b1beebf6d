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
import os
import sys
import tempfile
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed

from drake_calib.tasks.insertion import Scenario, run


def _table(result: dict) -> str:
    lines = ["hole | nominal: |δ| mm  tilt°  in  peak N | calibrated: |δ| mm  tilt°  in  peak N"]
    for e in result["holes"]:
        cells = []
        for k in ("nominal", "calibrated"):
            r, f = e[k], e[k]["peak_force_N"]
            cells.append(f"{r['misalignment_mm']:8.3f} {r['tilt_deg']:6.3f} "
                         f"{'yes' if r['inserted'] else 'NO ':>3} {'-' if f is None else f'{f:7.1f}':>7}")
        lines.append(f"{e['hole']:>4} | {cells[0]}          | {cells[1]}")
    lines.append(f"failed, nominal: {', '.join(result['failed_nominal']) or 'none'}")
    lines.append(f"failed, calibrated: {', '.join(result['failed_calibrated']) or 'none'}")
    if result["real_time_factor"] is not None:
        lines.append(f"contact: {result['contact_sim_time_s']:.1f} s simulated in "
                     f"{result['contact_wall_time_s']:.1f} s (real-time factor "
                     f"{result['real_time_factor']:.2f}; build {result['contact_build_time_s']:.1f} s)")
    lines.append(f"wall time {result['wall_time_s']:.1f} s")
    return "\n".join(lines)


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
        scenario = yaml_load_typed(schema=Scenario, filename=args.scenario_file,
                                   child_name=args.scenario_name, defaults=scenario)
    scenario = yaml_load_typed(schema=Scenario, data=args.scenario_text, defaults=scenario)
    changes = {"contact": args.contact or None, "contact_holes": args.holes,
               "figures_dir": args.figures, "meshcat_html": args.meshcat_html}
    scenario = dataclasses.replace(scenario, **{k: v for k, v in changes.items() if v})
    result = run(scenario=scenario, progress=lambda msg: print(f"[insertion] {msg}",
                                                               file=sys.stderr, flush=True))
    print(_table(result))
    if args.output:
        path = Path(args.output)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        with os.fdopen(fd, "w") as f:
            json.dump(result, f, indent=1)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
