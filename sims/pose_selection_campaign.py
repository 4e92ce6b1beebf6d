"""Selected vs random calibration poses, in the closed-loop campaign Diagram.

    python sims/pose_selection_campaign.py [--seeds 5] [--num-configurations 30]

For each seed the campaign runs twice with the same hidden errors and the same random
validation poses: once with random calibration configurations, once with the D-optimal
selection (greedy + exchange) from 300 visible candidates. Prints the median over seeds of the
RMS position error against the hidden truth and of the validation error.
"""
import argparse
import dataclasses
import json

import numpy as np

from drake_calib.systems.campaign import Scenario, run


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--num-configurations", type=int, default=30)
    a = p.parse_args(argv)
    rows = {"random": [], "d-optimal": []}
    for seed in range(a.seeds):
        for selection in rows:
            out = run(scenario=dataclasses.replace(Scenario(), seed=seed, selection=selection,
                                                   num_configurations=a.num_configurations))
            rows[selection].append((out["truth_rms_mm"], out["calibrated"]["position_mm"]["rms"]))
            print(f"seed {seed} {selection:9s}: truth RMS {out['truth_rms_mm']:.4f} mm, "
                  f"validation RMS {out['calibrated']['position_mm']['rms']:.4f} mm", flush=True)
    summary = {k: {"median_truth_rms_mm": float(np.median([r[0] for r in v])),
                   "median_validation_rms_mm": float(np.median([r[1] for r in v]))}
               for k, v in rows.items()}
    print(json.dumps({"seeds": a.seeds, "num_configurations": a.num_configurations, **summary}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
