"""Real-time factors of the closed-loop campaign and the peg insertion, when those modules exist.

Each is run in a child process (a Drake abort or a hang cannot take the benchmark down) with a
time limit. A module counts as available when it imports and exposes ``run(*, scenario)``
returning a dict with ``"real_time_factor"``. The scenario is the module's ``Scenario()`` (if it
has one) made small: ``quick=True``, durations capped, output in a temporary folder — only for
fields with those names. Anything else is reported as "not available", never as a failure.

Child usage: ``python benchmarks/bench_systems.py MODULE`` prints one JSON line.
"""
from __future__ import annotations

import dataclasses
import inspect
import json
import os
import subprocess
import sys
import tempfile
import time

MODULES = {"campaign": "drake_calib.systems.campaign", "insertion": "drake_calib.tasks.insertion"}
SMALL = {"quick": True, "smoke": True, "fast": True}
DURATION_FIELDS = ("duration", "duration_s", "sim_time", "sim_time_s", "t_final", "seconds",
                   "horizon_s", "simulation_time")
COUNT_FIELDS = ("trials", "num_trials", "repeats", "episodes", "num_poses", "poses",
                "monte_carlo_trials", "attempts")
MAX_DURATION_S = 2.0
MAX_COUNT = 3
# known sizes of the campaign's Scenario: enough poses to identify (rank 28 needs ≥ 5), fewer moves
CAPS = {"num_configurations": 12, "num_validation": 4}
# the insertion's real-time factor exists only with its contact simulation: turn it on, one hole
FORCE = {"contact": True}
LIST_CAPS = {"contact_holes": 1}


def _small_scenario(mod, tmp: str):
    cls = getattr(mod, "Scenario", None)
    if cls is None:
        return None, "module has no Scenario class: run(scenario=None)"
    kwargs, changed = {}, []
    if dataclasses.is_dataclass(cls):
        for f in dataclasses.fields(cls):
            default = (f.default if f.default is not dataclasses.MISSING else
                       f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
            if f.name in SMALL and isinstance(default, bool):
                kwargs[f.name] = SMALL[f.name]
            elif f.name in DURATION_FIELDS and isinstance(default, (int, float)) and default > MAX_DURATION_S:
                kwargs[f.name] = type(default)(MAX_DURATION_S)
            elif f.name in COUNT_FIELDS and isinstance(default, int) and not isinstance(default, bool) \
                    and default > MAX_COUNT:
                kwargs[f.name] = MAX_COUNT
            elif f.name in FORCE and isinstance(default, bool) and default != FORCE[f.name]:
                kwargs[f.name] = FORCE[f.name]
            elif f.name in LIST_CAPS and isinstance(default, list) and len(default) > LIST_CAPS[f.name]:
                kwargs[f.name] = default[:LIST_CAPS[f.name]]
            elif f.name in CAPS and isinstance(default, int) and default > CAPS[f.name]:
                kwargs[f.name] = CAPS[f.name]
            elif f.name in ("output_dir", "out_dir", "output") and isinstance(default, str):
                kwargs[f.name] = tmp
            else:
                continue
            changed.append(f"{f.name}={kwargs[f.name]!r}")
    return cls(**kwargs), "Scenario(" + ", ".join(changed) + ")"


def child(name: str) -> dict:
    import importlib
    try:
        mod = importlib.import_module(MODULES[name])
    except Exception as e:  # ImportError, or the module failing at import
        return {"available": False, "reason": f"import {MODULES[name]} failed: {type(e).__name__}: {e}"}
    fn = getattr(mod, "run", None)
    if fn is None or "scenario" not in inspect.signature(fn).parameters:
        return {"available": False, "reason": f"{MODULES[name]} has no run(*, scenario)"}
    with tempfile.TemporaryDirectory() as tmp:
        scenario, how = _small_scenario(mod, tmp)
        t0 = time.perf_counter()
        try:
            res = fn(scenario=scenario)
        except Exception as e:
            return {"available": False, "reason": f"run() raised {type(e).__name__}: {e}",
                    "scenario": how}
        wall = time.perf_counter() - t0
    rtf = res.get("real_time_factor") if isinstance(res, dict) else None
    try:
        rtf = float(rtf)
    except (TypeError, ValueError):
        return {"available": False, "scenario": how, "wall_s": wall,
                "reason": f"run() returned real_time_factor={rtf!r}" if isinstance(res, dict)
                and "real_time_factor" in res else "run() returned no 'real_time_factor'"}
    small = {k: v for k, v in res.items() if isinstance(v, (int, float, str, bool)) and len(str(v)) < 200}
    return {"available": True, "real_time_factor": rtf,
            "wall_s": wall, "scenario": how, "result_scalars": small}


def measure(name: str, timeout_s: float = 180.0) -> dict:
    """Run the child for ``name`` and parse its JSON; never raises."""
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        p = subprocess.run([sys.executable, os.path.join(here, "bench_systems.py"), name],
                           capture_output=True, text=True, timeout=timeout_s,
                           cwd=os.path.dirname(here))
    except subprocess.TimeoutExpired:
        return {"available": False, "reason": f"timed out after {timeout_s:.0f} s"}
    for line in reversed(p.stdout.strip().splitlines()):
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                break
    tail = (p.stderr or p.stdout).strip().splitlines()[-1:] or [""]
    return {"available": False, "reason": f"child exited {p.returncode}: {tail[0][:200]}"}


if __name__ == "__main__":
    print(json.dumps(child(sys.argv[1]), default=str))
