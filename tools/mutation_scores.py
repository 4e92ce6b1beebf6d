"""Per-module mutation scores from mutmut's results (``make mutate``): a Markdown table.

Reads ``mutants/<module>.py.meta`` (written by ``mutmut run``) for every module of
``[tool.mutmut] only_mutate`` in pyproject.toml. Score = killed ÷ all mutants, where killed counts
mutants a test failed on, timed out on or crashed (segfault: the test run fails), and "no tests"
(no test reaches the mutated function) counts as a survivor. A module with mutants not yet checked is marked "partial" (or "not run").

    python tools/mutation_scores.py [--root DIR] [--target 0.8]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

KILLED = {1, 3, 36, 24, -24, 152, 255, 37, -11, -9}   # failed, pytest error, timeouts,
#                                                          type check, crashed
SURVIVED = {0}
NO_TESTS = {5, 33}


def _modules(root: Path) -> list[str]:
    import tomllib
    cfg = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["mutmut"]
    return list(cfg["only_mutate"])


def scores(root: Path) -> list[dict]:
    out = []
    for module in _modules(root):
        meta = root / "mutants" / (module + ".meta")
        codes = (list(json.loads(meta.read_text())["exit_code_by_key"].values())
                 if meta.is_file() else [])
        row = {"module": module, "mutants": len(codes),
               "killed": sum(c in KILLED for c in codes),
               "survived": sum(c in SURVIVED for c in codes),
               "no_tests": sum(c in NO_TESTS for c in codes),
               "unchecked": sum(c is None for c in codes)}
        row["other"] = row["mutants"] - sum(row[k] for k in ("killed", "survived", "no_tests",
                                                             "unchecked"))
        out.append(row)
    return out


def table(rows: list[dict], target: float) -> str:
    lines = ["| module | mutants | killed | survived | no tests | score | ≥ %d %% |" % (target * 100),
             "|---|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        checked = r["mutants"] - r["unchecked"]
        if checked == 0:
            score, ok = "not run", "—"
        else:
            s = r["killed"] / checked
            score = f"{100 * s:.1f} %" + (f" (partial: {checked} of {r['mutants']})"
                                          if r["unchecked"] else "")
            ok = "met" if s >= target else "missed"
        lines.append(f"| `{r['module']}` | {r['mutants']} | {r['killed']} | {r['survived']} | "
                     f"{r['no_tests']} | {score} | {ok} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1])
    ap.add_argument("--target", type=float, default=0.8)
    args = ap.parse_args(argv)
    if not (args.root / "mutants").is_dir():
        print("no mutants/ folder: run `make mutate` (mutmut run) first", file=sys.stderr)
        return 2
    print(table(scores(args.root), args.target))
    return 0


if __name__ == "__main__":
    sys.exit(main())
