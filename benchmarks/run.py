#!/usr/bin/env python
"""drake-calib benchmarks: one table on stdout, every number in a JSON file.

    .venv/bin/python benchmarks/run.py                   # N = 30, 100, 1000 (make bench)
    .venv/bin/python benchmarks/run.py --large           # adds N = 10000
    .venv/bin/python benchmarks/run.py --sizes 30 --repeats 3 --skip-study

Measures (see benchmarks/README.md): identification time per method on the study's simulation
set-up with ratios to the study's FD+LM measured in the same run, the agreement of the methods'
predictions, residual+Jacobian and forward-kinematics throughput, the AutoDiffXd path, IK per
target, cost growth with N, the campaign/insertion real-time factors when those modules exist,
and the peak memory. Prints and records; never asserts on a time.
"""
from __future__ import annotations

import argparse
import os
import sys
import time


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="30,100,1000",
                    help="comma-separated numbers of configurations for identification")
    ap.add_argument("--large", action="store_true", help="add N = 10000")
    ap.add_argument("--repeats", type=int, default=7, help="counted repeats per cell (default 7)")
    ap.add_argument("--json", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                   "results.json"), help="where to write the JSON")
    ap.add_argument("--skip-study", action="store_true", help="do not run the study's FD+LM")
    ap.add_argument("--study-max-n", type=int, default=100,
                    help="largest N at which the slow study FD+LM runs (default 100)")
    ap.add_argument("--budget", type=float, default=20.0,
                    help="seconds of counted time per identification cell before repeats stop")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-profile", action="store_true",
                    help="skip the cProfile breakdown of the default path at the smallest N")
    ap.add_argument("--no-systems", action="store_true", help="skip campaign / insertion")
    ap.add_argument("--no-commands", action="store_true",
                    help="skip the whole-command timings (bench_commands.py, a few minutes)")
    ap.add_argument("--no-blas1", action="store_true",
                    help="skip the diagnostic 'lm [BLAS 1 thread]' row (OpenBLAS switched to one "
                         "thread at run time through ctypes, interleaved with the other methods)")
    ap.add_argument("--blas-threads", type=int, default=None,
                    help="set OPENBLAS_NUM_THREADS (and OMP_NUM_THREADS) for this run only; "
                         "default: leave the environment as it is")
    args = ap.parse_args(argv)
    try:
        sizes = sorted({int(s) for s in args.sizes.split(",") if s.strip()})
    except ValueError:
        ap.error(f"--sizes must be comma-separated integers, got {args.sizes!r}")
    if args.large and 10000 not in sizes:
        sizes.append(10000)
    if not sizes or min(sizes) < 8:
        ap.error("every size must be ≥ 8 configurations (6N rows must exceed the 36 parameters)")
    if args.repeats < 1:
        ap.error("--repeats must be ≥ 1")
    args.sizes_list = sizes
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.blas_threads is not None:          # before numpy is imported
        os.environ["OPENBLAS_NUM_THREADS"] = str(args.blas_threads)
        os.environ["OMP_NUM_THREADS"] = str(args.blas_threads)
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

    import bench_common as bc
    import bench_identification as bi
    import bench_kinematics as bk
    import bench_systems as bs

    t_start = time.perf_counter()
    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731 (progress on stderr)
    payload = {"args": {k: v for k, v in vars(args).items()}, "environment": bc.environment()}
    rows: list[bc.Row] = []
    targets: list[bc.Target] = []   # the Targets table: every bench module may add rows

    log(f"identification on the study's simulation set-up, N = {args.sizes_list} …")
    case = bi.StudyCase(seed=args.seed)
    id_rows, payload["identification"] = bi.run(
        case, args.sizes_list, repeats=args.repeats, skip_study=args.skip_study,
        study_max_n=args.study_max_n, budget_s=args.budget, blas1=not args.no_blas1, log=log)
    rows += id_rows
    targets += bi.targets(payload["identification"])

    if not args.no_profile:
        log("profiling the default path …")
        payload["profile_default_path"] = {
            "N": args.sizes_list[0],
            "breakdown": bi.profile_default(case.problem(args.sizes_list[0]))}

    log("kinematics throughput …")
    jr, payload["jacobian"] = bk.jacobian_rows(case, sizes=(30, 1000), repeats=args.repeats)
    fr, payload["forward_kinematics"] = bk.fk_rows(case, sizes=(1000, 10000), repeats=args.repeats)
    rows += jr + fr

    log("IK on the calibrated model …")
    ik_N = 30 if 30 in args.sizes_list else args.sizes_list[0]
    e_cal = payload["identification"]["cells"][str(ik_N)]["_lm_e"]
    import numpy as np
    ir, payload["ik"] = bk.ik_rows(case, np.asarray(e_cal), repeats=args.repeats)
    ir[0].notes += f"; model calibrated by lm at N={ik_N}"
    rows += ir

    log("pose selection …")
    pr, payload["pose_selection"] = bk.pose_selection_rows(case, repeats=args.repeats)
    rows += pr

    payload["systems"] = {}
    for name in bs.MODULES:
        if args.no_systems:
            res = {"available": False, "reason": "skipped (--no-systems)"}
        else:
            log(f"{name} real-time factor …")
            res = bs.measure(name)
        payload["systems"][name] = res
        if res.get("available"):
            rows.append(bc.Row(f"{name} real-time factor", "", f"{res['real_time_factor']:.3g}",
                               "—", "—", "", f"wall {res['wall_s']:.1f} s; {res.get('scenario', '')}",
                               res))
        else:
            rows.append(bc.Row(f"{name} real-time factor", "", "not available", "—", "—", "",
                               res.get("reason", ""), res))

    if not args.no_commands:                # whole commands as subprocesses (bench_commands.py)
        import bench_commands
        log("whole commands (subprocesses, interleaved with import numpy) …")
        payload["commands"] = bench_commands.measure(quick=args.repeats < 3, log=log)
        payload["command_targets"] = bench_commands.target_rows(payload["commands"])
        targets += [bc.Target(*row) for row in payload["command_targets"]]
        rows += bench_commands.rows(payload["commands"])

    payload["blas"] = bc.blas_info()        # at the end: every OpenBLAS is loaded by now
    rss = bc.peak_rss_mib()
    rows.append(bc.Row("peak memory (ru_maxrss, this process)", "", f"{rss:.0f} MiB", "—", "—", "",
                       "children (systems) not included", {"peak_rss_mib": rss}))
    total = time.perf_counter() - t_start
    payload["peak_rss_mib"] = rss
    payload["environment"]["loadavg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    payload["total_wall_s"] = total
    payload["table"] = [dict(zip(bc.HEADER, r.cells()), data=r.data) for r in rows]
    payload["targets"] = [dict(zip(bc.TARGET_HEADER, t.cells())) for t in targets]

    bc.write_json_atomic(args.json, payload)
    print(bc.markdown_table(rows))
    print()
    _print_footer(payload, args)
    print("\nTargets (issue 17; load average "
          f"{_load(payload['environment'].get('loadavg_start'))} at start, "
          f"{_load(payload['environment'].get('loadavg_end'))} at end):\n")
    print(bc.targets_table(targets))
    print(f"\nwrote {args.json} ({total:.0f} s wall)")
    return 0


def _print_footer(payload, args):
    env, blas = payload["environment"], payload["blas"]
    rt = blas.get("openblas_runtime") or []
    rt_s = "; ".join(f"{x['library'].split('site-packages/')[-1]}: {x.get('num_threads', '?')} "
                     f"threads, core {x.get('corename', '?')}" for x in rt) or "no OpenBLAS found"
    print(f"Environment: Python {env['python']}, numpy {env['numpy']}, scipy {env['scipy']}, "
          f"drake {env['drake']}, {env['cpu_count']} CPUs ({env.get('cpu')}); load average "
          f"{_load(env.get('loadavg_start'))} at start, {_load(env.get('loadavg_end'))} at end.")
    print(f"BLAS: {rt_s}; env {blas.get('env') or '{}'}; threadpoolctl "
          f"{'present' if not isinstance(blas.get('threadpoolctl'), str) else 'not installed'}.")
    prof = payload.get("profile_default_path")
    if prof:
        b = prof["breakdown"]
        parts = [f"{k.strip()} {v['cum_s_per_call'] * 1e3:.2f} ms ×{v['calls_per_fit']:.0f}"
                 for k, v in b.items() if isinstance(v, dict) and v["calls_per_fit"]]
        print(f"Where the default path's time goes (N={prof['N']}, cProfile, cumulative per fit; "
              f"{b['wall_per_call_s (profiled)'] * 1e3:.2f} ms/fit profiled): " + "; ".join(parts))


def _load(x):
    return "?" if not x else f"{x[0]:.2f}"


if __name__ == "__main__":
    sys.exit(main())
