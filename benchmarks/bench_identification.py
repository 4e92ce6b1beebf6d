"""Identification time on the study's simulation set-up, every method, several N.

Set-up: ``load_setup("paper-simulation")`` (UR10 generator table, marker 100 mm along the flange
z axis, Euler residual), X_MB = the set-up's base (translation (2, 2, 0) m), the study's given
errors (base 0.5, DH 0.3, marker 0.5 in mm / deg), U(−0.1, 0.1) mm / deg noise on the pose vector,
N random configurations inside the joint limits.

Per N the methods are timed interleaved (repeat 1 of every method, then repeat 2, …) so that a
change of background load on a shared machine hits them alike. The first call of each method in
the process is a warm-up and is not counted.
"""
from __future__ import annotations

import cProfile
import pstats
import time

import numpy as np

from bench_common import Row, fmt_time, stats, time_row

METHODS = ("lm", "mp-lm", "snopt", "scipy", "study")
LM_1T = "lm [BLAS 1 thread]"   # diagnostic: the default path with OpenBLAS switched to one thread
GIVEN = {"base": 0.5, "dh": 0.3, "marker": 0.5}   # mm and deg


class StudyCase:
    """The study's simulation set-up and a data set of N configurations on it."""

    def __init__(self, seed: int = 0):
        from drake_calib.io.setup import load_setup, pose_matrix
        from drake_calib.model.synthetic import NoiseModel
        from drake_calib.pipeline import nominal_model

        self.setup = load_setup("paper-simulation")
        X_MB = pose_matrix(self.setup.base, f"{self.setup.source}: base")
        self.model = nominal_model(self.setup, X_MB=X_MB)
        P = self.model.parameters
        z = np.zeros(len(P))
        for group, value in GIVEN.items():
            z[P.group_indices(group)] = value
        self.e_true = P.from_display(z)
        self.noise = NoiseModel(distribution="uniform")
        self.seed = seed

    def problem(self, N: int):
        from drake_calib.io.measurements import Measurements
        from drake_calib.model.synthetic import random_configurations, simulate
        from drake_calib.pipeline import make_problem

        rng = np.random.default_rng(self.seed + N)
        q = random_configurations(self.model, N, rng)
        X = simulate(self.model, q, self.e_true, self.noise, seed=self.seed + 7 * N + 1)
        meas = Measurements(pose_ids=np.arange(1, N + 1), q=q, X_MR=X, source=f"simulated N={N}")
        return make_problem(self.setup, self.model, meas)

    def unseen(self, n: int = 200) -> np.ndarray:
        from drake_calib.model.synthetic import random_configurations
        return random_configurations(self.model, n, np.random.default_rng(self.seed + 12345))


def _positions(model, q, e) -> np.ndarray:
    return model.poses(q, e)[:, :3, 3]


def _max_dp_mm(model, q, e_a, e_b) -> float:
    d = _positions(model, q, e_a) - _positions(model, q, e_b)
    return float(np.max(np.linalg.norm(d, axis=1)) * 1e3)


def run(case: StudyCase, sizes, *, repeats: int, skip_study: bool, study_max_n: int,
        budget_s: float, blas1: bool = True, log=print) -> tuple[list[Row], dict]:
    from drake_calib.estimation.solvers import identify

    from bench_common import OpenBLASThreads

    threads = OpenBLASThreads()
    blas1 = blas1 and threads.available and any(orig > 1 for *_x, orig in threads.libs)

    def call(problem, m):
        if m != LM_1T:
            return identify(problem, method=m)
        threads.set(1)
        try:
            return identify(problem, method="lm")
        finally:
            threads.restore()

    rows: list[Row] = []
    out: dict = {"sizes": list(sizes), "cells": {}}
    warmed: dict[str, float] = {}
    unseen = case.unseen()
    for N in sizes:
        problem = case.problem(N)
        methods = [m for m in METHODS if m != "study" or (not skip_study and N <= study_max_n)]
        methods += [LM_1T] if blas1 else []
        cells = {m: {"times": [], "result": None, "cap": repeats} for m in methods}
        for m in methods:                                   # warm-up: first call of each method
            if m not in warmed:
                t0 = time.perf_counter()
                cells[m]["result"] = call(problem, m)
                warmed[m] = time.perf_counter() - t0
                log(f"  warm-up {m:6s} N={N}: {fmt_time(warmed[m])}")
        for r in range(repeats):
            for m in methods:
                c = cells[m]
                if len(c["times"]) >= c["cap"]:
                    continue
                spent = sum(c["times"])
                if c["times"] and spent + c["times"][-1] > budget_s:
                    c["cap"] = len(c["times"])              # out of this cell's time budget
                    continue
                t0 = time.perf_counter()
                c["result"] = call(problem, m)
                dt = time.perf_counter() - t0
                c["times"].append(dt)
                if r == 0 and N >= 1000 and dt > 1.0:       # slow at large N: 1–2 repeats only
                    c["cap"] = min(c["cap"], 2)
            log(f"  N={N} repeat {r + 1}/{repeats} done")
        # agreement on the identifiable part: the predictions, not the parameters
        ref = cells["lm"]["result"]
        X_true_p = _positions(case.model, problem.q, case.e_true)
        study_med = (stats(cells["study"]["times"])["median"] if "study" in cells else None)
        out["cells"][str(N)] = {}
        for m in METHODS + ((LM_1T,) if blas1 else ()):
            if m not in cells:
                rows.append(Row(f"identify {m}", str(N), "skipped", "—", "—", "—",
                                "study FD+LM skipped at this N (--study-max-n / --skip-study)",
                                {"skipped": True}))
                out["cells"][str(N)][m] = {"skipped": True}
                continue
            c, res = cells[m], cells[m]["result"]
            st = stats(c["times"])
            dp_lm = _max_dp_mm(case.model, problem.q, res.e, ref.e)
            dp_unseen = _max_dp_mm(case.model, unseen, res.e, ref.e)
            dp_truth = float(np.max(np.linalg.norm(_positions(case.model, problem.q, res.e)
                                                   - X_true_p, axis=1)) * 1e3)
            ratio, speedup = None, None
            if study_med:
                ratio = st["median"] / study_med
                speedup = study_med / st["median"]
            ratio_s = ("study not run" if ratio is None else "1" if m == "study" else
                       f"{ratio:.2g} ({_speed(speedup)})")
            notes = (f"{res.status}, {res.iterations} it, rank {res.identifiability.rank}; "
                     f"max|Δp| vs lm {dp_lm:.1e} mm (unseen {dp_unseen:.1e}), vs truth "
                     f"{dp_truth:.3f} mm; {st['n']} rep")
            if res.status != "converged":
                notes += f"; message: {res.message}"
            data = {"method": m, "N": N, "times_s": c["times"], "status": res.status,
                    "iterations": res.iterations, "rank": res.identifiability.rank,
                    "message": res.message, "max_dp_vs_lm_mm": dp_lm,
                    "max_dp_vs_lm_unseen_mm": dp_unseen, "max_dp_vs_truth_mm": dp_truth,
                    "rms_position_mm": res.rms_position_mm, "ratio_vs_study": ratio,
                    "speedup_vs_study": speedup, "warmup_s": warmed.get(m)
                    if N == sizes[0] else None}
            if m == LM_1T:
                lm_med = stats(cells["lm"]["times"])["median"]
                notes = (f"diagnostic: default-threads lm takes {lm_med / st['median']:.2g}× as long; "
                         + notes)
            rows.append(time_row(f"identify {m}", N, st, ratio=ratio_s, notes=notes, **data))
            out["cells"][str(N)][m] = {"stats_s": st, **data}
        out["cells"][str(N)]["_lm_e"] = ref.e.tolist()
    growth_rows, out["growth"] = _growth_rows(out, sizes)
    rows.extend(growth_rows)
    if blas1:
        growth_rows, out["growth_blas1"] = _growth_rows(out, sizes, LM_1T, per_n=False)
        rows.extend(growth_rows)
    return rows, out


def _speed(speedup: float) -> str:
    if speedup >= 1:
        return f"{speedup:.0f}× faster" if speedup >= 10 else f"{speedup:.1f}× faster"
    return f"{1 / speedup:.1f}× slower"


def _growth_rows(out: dict, sizes, method: str = "lm", per_n: bool = True
                 ) -> tuple[list[Row], dict]:
    """Cost growth of ``method``: time per configuration at each N and its trend."""
    med = {N: out["cells"][str(N)][method]["stats_s"]["median"] for N in sizes}
    rows = []
    for N in sizes if per_n else ():
        rows.append(Row(f"{method} time per configuration", str(N), fmt_time(med[N] / N), "—",
                        "—", "", f"fit {fmt_time(med[N])} / {N}", {"per_config_s": med[N] / N}))
    data: dict = {"median_s": {str(k): v for k, v in med.items()}}
    if len(sizes) >= 2:
        a, b = sizes[0], sizes[-1]
        ratio = (med[b] / b) / (med[a] / a)
        slope = float(np.log(med[b] / med[a]) / np.log(b / a))
        tail = float(np.log(med[sizes[-1]] / med[sizes[-2]]) / np.log(sizes[-1] / sizes[-2]))
        # fixed costs dominate small N: judge the growth on the two largest sizes
        verdict = ("linear or better" if tail <= 1.1 else "super-linear")
        data.update({"per_config_ratio_largest_vs_smallest": ratio, "loglog_slope": slope,
                     "loglog_slope_last_pair": tail, "verdict": verdict})
        rows.append(Row(f"{method} cost growth (t/N ratio)", f"{a}→{b}", f"{ratio:.3g}", "—", "—", "",
                        f"(t/N)@{b} ÷ (t/N)@{a}; log-log slope {slope:.2f} overall, "
                        f"{tail:.2f} for {sizes[-2]}→{sizes[-1]} (1 = linear): {verdict}", data))
    return rows, data


PROFILE_KEYS = (
    ("identify", "solvers.py", "identify"),
    ("problem.weighted (r, J)", "problem.py", "weighted"),
    ("  residuals_and_jacobian", "observation.py", "residuals_and_jacobian"),
    ("    batched FK + exact J", "batch_chain.py", "evaluate"),
    ("    Euler angles (closed form)", "rotations_fast.py", "euler_from_matrix"),
    ("    matrix_to_euler (scipy Rotation)", "poses.py", "matrix_to_euler"),
    ("lm_loop", "steps.py", "lm_loop"),
    ("identifiability.analyze", "identifiability.py", "analyze"),
    ("result.finish (covariance etc.)", "result.py", "finish"),
    ("numpy svd", "_linalg.py", "svd"),
    ("scipy qr (pivoted)", "_decomp_qr.py", "qr"),
)


def profile_default(problem, calls: int = 20) -> dict:
    """Where the time of ``identify(problem)`` goes (cProfile cumulative time per call)."""
    from drake_calib.estimation.solvers import identify

    identify(problem)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    for _ in range(calls):
        identify(problem)
    prof.disable()
    wall = (time.perf_counter() - t0) / calls
    st = pstats.Stats(prof).stats
    out = {"wall_per_call_s (profiled)": wall}
    for label, file, func in PROFILE_KEYS:
        cum, n = 0.0, 0
        for (fname, _line, fn), (_cc, nc, _tt, ct, _callers) in st.items():
            if fn == func and fname.endswith(file):
                cum += ct
                n += nc
        out[label] = {"cum_s_per_call": cum / calls, "calls_per_fit": n / calls}
    return out


# issue 17's identification targets (benchmarks, never timed tests)
TARGET_SPEEDUP_30 = 300.0     # identify lm at N = 30 vs the study's FD+LM in the same run
TARGET_ABS_30_S = 1.5e-3      # the equivalent when it was set ("today 104×, i.e. ≈ 1.5 ms")
TARGET_10000_S = 0.4          # identify lm at N = 10 000
TARGET_SLOPE = 1.1            # log-log slope of the two largest sizes: "growth stays linear"


def _time_target(name: str, asked: str, cell, limit_s: float, absent: str, *,
                 repeats: bool = False):
    """A Targets row "median ≤ limit" for one identification cell (None: not measured)."""
    from bench_common import Target
    if cell is None:
        return Target(name, asked, absent, None)
    st = cell["stats_s"]
    notes = f"min {fmt_time(st['min'])}, max {fmt_time(st['max'])}" + (
        f", {st['n']} rep" if repeats else "")
    return Target(name, asked, fmt_time(st["median"]), st["median"] <= limit_s, notes)


def targets(out: dict) -> list:
    """The identification rows of the Targets table from :func:`run`'s output."""
    from bench_common import Target

    cells, rows = out["cells"], []

    def lm(N):
        c = cells.get(str(N), {}).get("lm")
        return None if not c or c.get("skipped") else c

    c30 = lm(30)
    sp = c30.get("speedup_vs_study") if c30 else None
    rows.append(Target(
        "identify lm N=30 vs study FD+LM (same run)", f"≥ {TARGET_SPEEDUP_30:.0f}× faster",
        "not run" if sp is None else f"{sp:.0f}× ({fmt_time(c30['stats_s']['median'])} vs "
        f"{fmt_time(c30['stats_s']['median'] * sp)})", None if sp is None else sp >= TARGET_SPEEDUP_30,
        "the study FD+LM runs on the same residual kernel, so it gains from it too"
        if sp is not None else "needs N=30 and the study method (no --skip-study)"))
    rows.append(_time_target("identify lm N=30, absolute",
                             f"≤ {fmt_time(TARGET_ABS_30_S)} (the issue's equivalent)", c30,
                             TARGET_ABS_30_S, "not run"))
    rows.append(_time_target("identify lm N=10000", f"≤ {TARGET_10000_S:g} s", lm(10000),
                             TARGET_10000_S, "not run (--large)", repeats=True))
    g = out.get("growth") or {}
    slope = g.get("loglog_slope_last_pair")
    sizes = out.get("sizes", [])
    rows.append(Target(
        "lm cost growth", f"linear (log-log slope ≤ {TARGET_SLOPE:g} between the two largest N)",
        "one size only" if slope is None else f"{slope:.2f} ({sizes[-2]}→{sizes[-1]})",
        None if slope is None else slope <= TARGET_SLOPE))
    return rows
