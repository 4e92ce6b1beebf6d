#!/usr/bin/env python
"""Whole commands as a user runs them: wall-clock of ``drake-calib …`` processes (issue 17).

Each command runs as a subprocess (``python -m drake_calib.cli …``, what the ``drake-calib``
console script calls, from the repository root, this checkout on ``PYTHONPATH``), interleaved
repeat by repeat with ``python -c "import numpy"``, so a change of background load hits both
alike; a ratio is the median of the command over the median of ``import numpy`` in the same run.
Every command must exit 0 and print what the README quotes (the model ``--model auto`` picks,
the nested numbers); a command that does not counts as missed, whatever its time.

    python benchmarks/bench_commands.py            # prints the targets table (and the rows)
    python benchmarks/bench_commands.py --quick    # one repeat of the slow commands, fewer fast
    benchmarks/run.py                              # the same rows in `make bench` (--no-commands)

:func:`measure` returns the numbers (JSON-able), :func:`target_rows` the targets as
``(name, target_text, measured_text, met)`` and :func:`rows` the lines of run.py's table.
Nothing asserts on a time.
"""
from __future__ import annotations

import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
DATA = ["data/paper_experiment_calibration.csv", "--setup", "paper-experiment"]


def _commands(tmp: str) -> list[dict]:
    """name, argv after ``-m drake_calib.cli``, repeats (full / quick), target, checks (regexes
    on stderr + stdout that must match)."""
    return [
        {"name": "drake-calib --help", "argv": ["--help"], "repeats": (7, 3),
         "ratio_max": 2.0, "checks": [r"calibrate"],
         "target": "≤ 2× `import numpy` (instant: no scipy, pydrake or numpy import)"},
        {"name": "drake-calib calibrate (experiment)",
         "argv": ["calibrate", *DATA, "-o", os.path.join(tmp, "model.yaml")], "repeats": (7, 3),
         "ratio_max": 3.5, "checks": [r"lm: converged", r"wrote "],
         "target": "≤ 3.5× `import numpy`"},
        {"name": "drake-calib calibrate --model auto (experiment)",
         "argv": ["calibrate", *DATA, "--model", "auto", "-o", os.path.join(tmp, "auto.yaml")],
         "repeats": (3, 1), "wall_max": 2.0,
         "checks": [r"model chosen: compliance-3 .*: 0\.2496 mm"], "target": "≤ 2 s"},
        {"name": "drake-calib crossval --nested (experiment)",
         "argv": ["crossval", *DATA, "--nested"], "repeats": (1, 1), "wall_max": 20.0,
         "checks": [r"chosen: compliance-3", r"0\.2574 ± 0\.0247 mm", r"0\.1060 deg"],
         "target": "≤ 20 s"},
        {"name": "drake-calib insertion --contact (24 holes)",
         "argv": ["insertion", "--contact", "--json"], "repeats": (1, 1), "wall_max": 30.0,
         "checks": [r'"failed_contact_calibrated": \[\]'], "target": "≤ 30 s"},
    ]


def _cpu() -> float:
    """User + system CPU seconds of the finished children (the command and its workers)."""
    try:
        import resource
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime
    except (ImportError, AttributeError):
        return float("nan")


def _run(argv: list[str], env: dict, timeout_s: float) -> tuple[float, int, str, float]:
    """(wall s, exit code, stderr + stdout, CPU s of the process and its workers)."""
    c0, t0 = _cpu(), time.perf_counter()
    try:
        p = subprocess.run([sys.executable, *argv], cwd=ROOT, env=env, capture_output=True,
                           text=True, timeout=timeout_s)
        code, text = p.returncode, p.stderr + p.stdout
    except subprocess.TimeoutExpired:
        code, text = -1, f"timed out after {timeout_s:.0f} s"
    return time.perf_counter() - t0, code, text, _cpu() - c0


def measure(*, quick: bool = False, only=None, jobs: int | None = None, log=None,
            timeout_s: float = 900.0) -> dict:
    """Time every command (``only``: names containing one of these strings), interleaved with
    ``import numpy``. ``jobs``: passed as ``--jobs`` to the commands that take it (default:
    theirs, the number of cores). Returns {"commands": [...], "numpy_s": stats, "load": …}."""
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.pop("PYTHONWARNINGS", None)
    # As a user runs it: with the package's bytecode cached (pip compiles an installed package;
    # an editable one caches on its first run). Machines that set PYTHONDONTWRITEBYTECODE (these
    # do) would otherwise compile every module of drake_calib in every run (+30 ms of calibrate).
    bytecode = subprocess.run([sys.executable, "-m", "compileall", "-q",
                               os.path.join(ROOT, "drake_calib")], capture_output=True).returncode
    numpy_times, out = [], []
    load0 = os.getloadavg() if hasattr(os, "getloadavg") else None
    with tempfile.TemporaryDirectory() as tmp:
        cmds = [c for c in _commands(tmp) if not only or any(o in c["name"] for o in only)]
        for c in cmds:
            argv = ["-m", "drake_calib.cli", *c["argv"]]
            if jobs is not None and c["argv"][0] in ("calibrate", "crossval", "insertion") \
                    and ("--model" in c["argv"] or c["argv"][0] != "calibrate"):
                argv += ["--jobs", str(jobs)]
            n = c["repeats"][1 if quick else 0]
            if log:
                log(f"  {c['name']} ×{n} (interleaved with import numpy) …")
            times, cpus, numpy_here, failures = [], [], [], []
            _run(["-c", "import numpy"], env, 60)                # warm the file cache
            for _ in range(n):
                t, code, _, _ = _run(["-c", "import numpy"], env, 60)
                numpy_here.append(t)
                t, code, text, cpu = _run(argv, env, timeout_s)
                times.append(t)
                cpus.append(cpu)
                missing = [rx for rx in c["checks"] if not re.search(rx, text)]
                if code != 0 or missing:
                    failures.append(f"exit {code}" + (f", output lacks {missing}" if missing
                                                      else "") + f": {text.strip()[-200:]}")
            numpy_times += numpy_here
            med, np_med = statistics.median(times), statistics.median(numpy_here)
            out.append({"name": c["name"], "argv": argv, "target": c["target"],
                        "times_s": times, "cpu_s": cpus, "cpu_median_s": statistics.median(cpus),
                        "median_s": med, "min_s": min(times),
                        "max_s": max(times), "numpy_median_s": np_med, "ratio": med / np_med,
                        "ratio_max": c.get("ratio_max"), "wall_max_s": c.get("wall_max"),
                        "failures": failures})
    load1 = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {"commands": out, "numpy_times_s": numpy_times,
            "loadavg_start": list(load0) if load0 else None,
            "loadavg_end": list(load1) if load1 else None, "cpu_count": os.cpu_count(),
            "bytecode_cached": bytecode == 0}


def _met(c: dict) -> bool:
    if c["failures"]:
        return False
    if c.get("ratio_max") is not None:
        return c["ratio"] <= c["ratio_max"]
    return c["median_s"] <= c["wall_max_s"]


def target_rows(result: dict) -> list[tuple[str, str, str, bool]]:
    """(name, target_text, measured_text, met) per command of :func:`measure`'s result."""
    rows = []
    for c in result["commands"]:
        spread = (f" (min {c['min_s']:.2f}, max {c['max_s']:.2f}, {len(c['times_s'])} runs)"
                  if len(c["times_s"]) > 1 else "")
        if c.get("ratio_max") is not None:
            text = (f"{c['ratio']:.2f}× ({c['median_s']:.3f} s / {c['numpy_median_s']:.3f} s)"
                    + spread)
        else:
            text = f"{c['median_s']:.2f} s" + spread + f"; CPU {c['cpu_median_s']:.1f} s"
        if c["failures"]:
            text += f"; FAILED: {c['failures'][0][:120]}"
        rows.append((c["name"], c["target"], text, _met(c)))
    return rows


def rows(result: dict) -> list:
    """The lines of run.py's table (bench_common.Row)."""
    import bench_common as bc
    out = []
    for c, (name, target, text, met) in zip(result["commands"], target_rows(result)):
        out.append(bc.Row(name, "", bc.fmt_time(c["median_s"]), bc.fmt_time(c["min_s"]),
                          bc.fmt_time(c["max_s"]), f"{c['ratio']:.2f}× numpy",
                          f"target {target}: {'met' if met else 'MISSED'}", c))
    return out


def format_targets(result: dict) -> str:
    lines = ["| command | target | measured | |", "|---|---|---|---|"]
    lines += [f"| {n} | {t} | {m} | {'met' if ok else 'missed'} |"
              for n, t, m, ok in target_rows(result)]
    la, lb = result.get("loadavg_start"), result.get("loadavg_end")
    if la and lb:
        lines.append(f"\nload average {la[0]:.2f} at start, {lb[0]:.2f} at end; "
                     f"{result.get('cpu_count')} CPUs; `import numpy` median "
                     f"{statistics.median(result['numpy_times_s']):.3f} s")
    return "\n".join(lines)


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--only", nargs="+", help="commands whose name contains one of these")
    ap.add_argument("--jobs", type=int, default=None, help="--jobs for the commands taking it")
    args = ap.parse_args(argv)
    result = measure(quick=args.quick, only=args.only, jobs=args.jobs,
                     log=lambda m: print(m, file=sys.stderr, flush=True))
    print(format_targets(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
