#!/usr/bin/env python
"""drake-calib side by side with its peers (make bench-peers; the extras [peers]).

    .venv/bin/python benchmarks/bench_peers.py                    # N = 30, 1000, 10000
    .venv/bin/python benchmarks/bench_peers.py --sizes 30,1000 --repeats 3

* identification — the same problem as benchmarks/run.py (the study's simulation set-up, its given
  errors, U(±0.1) mm/deg noise, N random configurations): drake-calib ``identify`` (lm), FIGAROH's
  calibration (``BaseCalibration`` with its ``full_params`` model, ``calc_updated_fkm`` and its
  SE(3)-log residual, scipy LM with finite differences) and pybotics' approach
  (``OptimizationHandler`` + ``optimize_accuracy``: position-error norms, scipy ``least_squares``
  with finite differences over the MDH table, world frame and tool position). Methods are timed
  interleaved, repeat by repeat; held-out accuracy = position error of each calibrated model
  against the noise-free truth at 200 unseen configurations.
* batched FK — drake-calib ``poses`` (one call) vs Pinocchio (``forwardKinematics`` +
  ``updateFramePlacement`` per configuration, on the URDF generated from the same DH table) and
  pybotics ``fk`` per configuration.
* IK — ``ur-analytic-ik`` (nominal UR10, closest branch) vs drake-calib ``solve_ik`` on a
  calibrated UR10 model; ur-analytic-ik cannot take calibrated kinematics, so its error on the
  calibrated robot is printed too.

A peer that is not installed or fails gets a row "not available: <reason>". Nothing asserts on
a time. Prints one Markdown table; writes every number to benchmarks/peers.json (``--json``).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import logging
import os
import sys
import tempfile
import time
import traceback

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

HEADER = ["benchmark", "N", "tool", "median", "min", "max", "× drake-calib", "held-out error",
          "notes"]


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="30,1000,10000",
                    help="comma-separated numbers of configurations for identification")
    ap.add_argument("--repeats", type=int, default=3, help="counted repeats per cell (default 3)")
    ap.add_argument("--budget", type=float, default=120.0,
                    help="seconds a peer may spend on one identification cell; a cell whose "
                         "estimated time (from the previous size) exceeds it is skipped")
    ap.add_argument("--fk-sizes", default="1000,10000")
    ap.add_argument("--ik-targets", type=int, default=100)
    ap.add_argument("--json", default=os.path.join(HERE, "peers.json"))
    args = ap.parse_args(argv)
    try:
        args.sizes_list = sorted({int(s) for s in args.sizes.split(",") if s.strip()})
        args.fk_list = sorted({int(s) for s in args.fk_sizes.split(",") if s.strip()})
    except ValueError:
        ap.error("--sizes and --fk-sizes must be comma-separated integers")
    if not args.sizes_list or min(args.sizes_list) < 8:
        ap.error("every size must be ≥ 8 configurations")
    if args.repeats < 1:
        ap.error("--repeats must be ≥ 1")
    return args


@contextlib.contextmanager
def quiet():
    """Silence a peer's prints and log lines."""
    buf = io.StringIO()
    level = logging.root.manager.disable
    logging.disable(logging.WARNING)
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            yield buf
    finally:
        logging.disable(level)


def _reason(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:160]


# ---------------------------------------------------------------------------- identification
class Ours:
    """drake-calib ``identify`` (default method lm) on the problem."""
    name = "drake-calib identify (lm)"
    warm_up = True

    def __init__(self, case):
        self.case = case

    def setup(self, problem):
        self.problem = problem

    def fit(self):
        from drake_calib.estimation.solvers import identify
        self.result = identify(self.problem)

    def predict(self, q):
        return self.case.model.poses(q, self.result.e)[:, :3, 3]

    def notes(self):
        r = self.result
        return f"{r.status}, {r.iterations} it, exact Jacobian, full pose residual"


class Pybotics:
    """pybotics' calibration approach: OptimizationHandler + optimize_accuracy (one position-error
    norm per configuration) minimised by scipy least_squares with finite differences over the MDH
    table, the world frame and the tool position."""
    name = "pybotics (least_squares on position errors)"
    warm_up = False          # pure Python, nothing to compile or cache; a run takes seconds

    def __init__(self, case):
        from pybotics.robot import Robot                        # noqa: F401 (availability)
        self.case = case

    def setup(self, problem):
        from pybotics.robot import Robot
        t = self.case.model.table
        robot = Robot.from_parameters(np.column_stack([t.alpha, t.a, t.theta, t.d]))
        robot.world_frame = self.case.model.X_MB.copy()
        robot.tool.matrix = self.case.model.X_ER.copy()
        self.robot0, self.q = robot, problem.q
        self.positions = problem.X_meas[:, :3, 3].copy()

    def fit(self):
        from pybotics.optimization import OptimizationHandler, optimize_accuracy
        from scipy.optimize import least_squares
        h = OptimizationHandler(robot=self.robot0, kinematic_chain_mask=True,
                                tool_mask=[True, True, True, False, False, False],
                                world_mask=True)
        self.sol = least_squares(optimize_accuracy, h.generate_optimization_vector(),
                                 args=(h, self.q, self.positions))
        h.apply_optimization_vector(self.sol.x)
        self.handler = h

    def predict(self, q):
        return np.array([self.handler.robot.fk(qq)[:3, 3] for qq in q])

    def notes(self):
        return (f"status {self.sol.status}, {self.sol.nfev} evaluations, "
                f"{len(self.sol.x)} parameters, finite differences, position norms only")


class Figaroh:
    """FIGAROH's calibration: a BaseCalibration whose cost is calc_updated_fkm + its SE(3)-log
    residual with its measurement weighting (as its UR10 example), full_params model, unknown base
    and marker frames, solved by its solve_optimisation (scipy LM, finite differences, outlier
    loop). Timed: solve_optimisation; set-up (config, data, parameter selection) is not."""
    name = "FIGAROH (BaseCalibration, full_params)"
    warm_up = True

    def __init__(self, case):
        import pinocchio                                          # noqa: F401
        from figaroh.calibration.base_calibration import BaseCalibration
        from figaroh.calibration.calibration_tools import calc_updated_fkm
        from drake_calib.model.urdf import write_urdf

        class Calibration(BaseCalibration):
            def cost_function(self, var):
                est = calc_updated_fkm(self.model, self.data, var, self.q_measured,
                                       self.calib_config)
                return self.apply_measurement_weighting(
                    self._compute_logmap_residuals(self.PEE_measured, est))

        self.case, self.cls, self.fkm = case, Calibration, calc_updated_fkm
        self.dir = tempfile.mkdtemp(prefix="bench_peers_figaroh_")
        self.urdf = os.path.join(self.dir, "robot.urdf")
        write_urdf(case.model.table, self.urdf, marker_origin=case.model.X_ER)

    def setup(self, problem):
        from drake_calib.model.poses import matrix_to_euler
        from figaroh.tools.robot import load_robot
        N = problem.num_poses
        data = os.path.join(self.dir, f"data_{N}.csv")
        X = problem.X_meas
        rows = np.column_stack([X[:, :3, 3], matrix_to_euler(X[:, :3, :3], "xyz"), problem.q])
        header = "x1,y1,z1,phix1,phiy1,phiz1," + ",".join(f"joint{i + 1}" for i in range(6))
        np.savetxt(data, rows, delimiter=",", header=header, comments="", fmt="%.17g")
        cfg = os.path.join(self.dir, f"config_{N}.yaml")
        with open(cfg, "w") as f:
            f.write(_FIGAROH_CONFIG.format(data=data, N=N))
        t0 = time.perf_counter()
        with quiet():
            robot = load_robot(self.urdf, load_by_urdf=True)
            c = self.cls(robot, cfg)
            # the unified config of this FIGAROH version never sets these: unknown frames
            c.calib_config["known_baseframe"] = False
            c.calib_config["known_tipframe"] = False
            c.initialize()
        self.setup_s = time.perf_counter() - t0
        self.calib = c

    def fit(self):
        with quiet():
            self.sol, self.outliers = self.calib.solve_optimisation(enable_logging=False)

    def predict(self, q):
        cfg = dict(self.calib.calib_config, NbSample=len(q))     # its FK loops over NbSample
        with quiet():
            flat = self.fkm(self.calib.model, self.calib.data, self.sol.x, np.asarray(q), cfg)
        return np.asarray(flat).reshape(6, len(q))[:3].T

    def notes(self):
        return (f"success {bool(self.sol.success)}, {self.sol.nfev} evaluations, "
                f"{len(self.sol.x)} parameters, {len(self.outliers)} outliers; set-up "
                f"{self.setup_s:.2f} s not counted")


_FIGAROH_CONFIG = """robot:
  name: "ur10_paper_generator"
  properties:
    joints:
      active_joints: [joint1, joint2, joint3, joint4, joint5, joint6]
tasks:
  calibration:
    enabled: true
    type: kinematic_calibration
    parameters:
      calibration_level: "full_params"
      include_non_geometric: false
      outlier_threshold: 0.05
    kinematics:
      base_frame: "universe"
      tool_frame: "flange"
    measurements:
      markers:
        - name: "marker"
          reference_joint: "joint6"
          measurable_dof: [true, true, true, true, true, true]
      poses:
        base_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        tool_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    data:
      source_file: "{data}"
      number_of_samples: {N}
"""


def identification(args, log):
    import bench_identification as bi
    from bench_common import stats

    case = bi.StudyCase()
    unseen = case.unseen(200)
    truth = case.model.poses(unseen, case.e_true)[:, :3, 3]
    tools, rows, out = [], [], {}
    for cls in (Ours, Figaroh, Pybotics):
        try:
            tools.append(cls(case))
        except Exception as exc:                     # a missing peer is a row, not a crash
            rows.append([f"identify", "", cls.name, "not available", "—", "—", "—", "—",
                         _reason(exc)])
            out[cls.name] = {"available": False, "reason": _reason(exc)}
    last: dict = {}
    for N in args.sizes_list:
        problem = case.problem(N)
        active, cells = [], {}
        for t in tools:
            est = last.get(t.name)
            if est is not None and est * N > args.budget:
                cells[t.name] = {"skipped": f"estimated {est * N:.0f} s > --budget {args.budget:g} s"}
                continue
            active.append(t)
            cells[t.name] = {"times": []}
        for r in range(args.repeats):
            for t in active:
                c = cells[t.name]
                if "error" in c or (c["times"] and sum(c["times"]) + c["times"][-1] > args.budget):
                    continue
                try:
                    t.setup(problem)
                    if N == args.sizes_list[0] and r == 0 and t.warm_up:
                        t.fit()                               # warm-up at the smallest size
                    t0 = time.perf_counter()
                    t.fit()
                    c["times"].append(time.perf_counter() - t0)
                except Exception as exc:
                    c["error"] = _reason(exc)
                    c["trace"] = traceback.format_exc(limit=3)
            log(f"  identification N={N} repeat {r + 1}/{args.repeats} done")
        ours = stats(cells[Ours.name]["times"])["median"] if cells[Ours.name].get("times") else None
        for t in tools:
            c = cells[t.name]
            if "skipped" in c:
                rows.append(["identify", str(N), t.name, "skipped", "—", "—", "—", "—", c["skipped"]])
                continue
            if "error" in c:
                rows.append(["identify", str(N), t.name, "not available", "—", "—", "—", "—",
                             c["error"]])
                continue
            st = stats(c["times"])
            last[t.name] = st["median"] / N
            try:
                d = np.linalg.norm(t.predict(unseen) - truth, axis=1) * 1e3
                acc = f"RMS {np.sqrt(np.mean(d ** 2)):.3f} mm, max {d.max():.3f} mm"
                c.update(heldout_rms_mm=float(np.sqrt(np.mean(d ** 2))), heldout_max_mm=float(d.max()))
            except Exception as exc:
                acc = f"n/a ({_reason(exc)})"
            ratio = "1" if t.name == Ours.name else (f"{st['median'] / ours:.3g}×"
                                                     if ours else "—")
            rows.append(["identify", str(N), t.name, _fmt(st["median"]), _fmt(st["min"]),
                         _fmt(st["max"]), ratio, acc, f"{t.notes()}; {st['n']} rep"])
            c.update(stats_s=st, ratio_vs_ours=None if not ours else st["median"] / ours)
        out[str(N)] = {k: {kk: vv for kk, vv in v.items() if kk != "trace"} for k, v in cells.items()}
    return rows, out


# ---------------------------------------------------------------------------- batched FK
def forward_kinematics(args, log):
    import bench_identification as bi
    from bench_common import stats

    case = bi.StudyCase()
    model = case.model.with_frames(X_MB=np.eye(4))
    rows, out = [], {}
    tools = {"drake-calib poses (batched)": lambda q: model.poses(q)}
    try:
        import pinocchio as pin
        from drake_calib.model.urdf import write_urdf
        d = tempfile.mkdtemp(prefix="bench_peers_pin_")
        path = os.path.join(d, "robot.urdf")
        write_urdf(case.model.table, path, marker_origin=case.model.X_ER)
        pm = pin.buildModelFromUrdf(path)
        pd = pm.createData()
        fid = pm.getFrameId("marker")

        def pin_fk(q):
            out = np.empty((len(q), 4, 4))
            for k, qq in enumerate(q):
                pin.forwardKinematics(pm, pd, qq)
                out[k] = pin.updateFramePlacement(pm, pd, fid).homogeneous
            return out
        tools["Pinocchio (loop of forwardKinematics)"] = pin_fk
    except Exception as exc:
        rows.append(["batched FK", "", "Pinocchio", "not available", "—", "—", "—", "—", _reason(exc)])
    try:
        from pybotics.robot import Robot
        t = case.model.table
        robot = Robot.from_parameters(np.column_stack([t.alpha, t.a, t.theta, t.d]))
        robot.tool.matrix = case.model.X_ER.copy()
        tools["pybotics (loop of fk)"] = lambda q: np.array([robot.fk(qq) for qq in q])
    except Exception as exc:
        rows.append(["batched FK", "", "pybotics", "not available", "—", "—", "—", "—", _reason(exc)])
    rng = np.random.default_rng(5)
    from drake_calib.model.synthetic import random_configurations
    for N in args.fk_list:
        q = random_configurations(model, N, rng)
        ref = model.poses(q)
        times = {k: [] for k in tools}
        diff = {}
        for name, fn in tools.items():
            X = fn(q)                                          # warm-up and agreement
            diff[name] = float(np.abs(X - ref).max())
        for _r in range(args.repeats):
            for name, fn in tools.items():
                t0 = time.perf_counter()
                fn(q)
                times[name].append(time.perf_counter() - t0)
        ours = stats(times["drake-calib poses (batched)"])["median"]
        out[str(N)] = {}
        for name in tools:
            st = stats(times[name])
            ratio = "1" if name.startswith("drake-calib") else f"{st['median'] / ours:.2g}×"
            rows.append(["batched FK", str(N), name, _fmt(st["median"]), _fmt(st["min"]),
                         _fmt(st["max"]), ratio, "—",
                         f"{N / st['median'] / 1e3:.0f} k configs/s; max |X − drake-calib| "
                         f"{diff[name]:.1e}; {st['n']} rep"])
            out[str(N)][name] = {"stats_s": st, "max_abs_diff": diff[name]}
        log(f"  FK N={N} done")
    return rows, out


# ---------------------------------------------------------------------------- IK
def inverse_kinematics(args, log):
    from bench_common import stats
    from drake_calib.model.kinematic_model import build_model
    from drake_calib.model.spec import Marker, ModelSpec
    from drake_calib.model.synthetic import random_configurations
    from drake_calib.tasks.ik import solve_ik

    model = build_model(ModelSpec("ur10"), X_MB=np.eye(4), tool=Marker(np.eye(4)))
    P = model.parameters
    rng = np.random.default_rng(11)
    z = np.zeros(len(P))                       # a calibrated robot: errors of the study's size
    for g, s in (("dh", 0.3), ("base", 0.5), ("marker", 0.5)):
        idx = P.group_indices(g)
        z[idx] = rng.uniform(-s, s, len(idx))
    e_cal = P.from_display(z)
    n = args.ik_targets
    q_true = random_configurations(model, n, rng)
    targets = model.poses(q_true, e_cal)
    q_start = q_true + 0.2
    rows, out = [], {}
    times = {"drake-calib solve_ik (calibrated model)": [], "ur-analytic-ik (nominal UR10)": []}
    err = {k: [] for k in times}
    try:
        import ur_analytic_ik as uik
        q0 = np.zeros(6)
        A = model.poses(q0[None])[0] @ np.linalg.inv(uik.ur10.forward_kinematics(*q0))
        Ainv = np.linalg.inv(A)
    except Exception as exc:
        uik = None
        rows.append(["IK", "", "ur-analytic-ik", "not available", "—", "—", "—", "—", _reason(exc)])
        del times["ur-analytic-ik (nominal UR10)"]
    solve_ik(model, e_cal, targets[0], q_start[0])             # warm-up
    for k in range(n):
        t0 = time.perf_counter()
        q, _info = solve_ik(model, e_cal, targets[k], q_start[k])
        times["drake-calib solve_ik (calibrated model)"].append(time.perf_counter() - t0)
        err["drake-calib solve_ik (calibrated model)"].append(
            np.linalg.norm(model.poses(q[None], e_cal)[0, :3, 3] - targets[k, :3, 3]))
        if uik is not None:
            T = np.ascontiguousarray(Ainv @ targets[k])
            t0 = time.perf_counter()
            sols = uik.ur10.inverse_kinematics_closest(T, *q_start[k])
            times["ur-analytic-ik (nominal UR10)"].append(time.perf_counter() - t0)
            if sols:
                qs = np.asarray(sols[0])
                err["ur-analytic-ik (nominal UR10)"].append(
                    np.linalg.norm(model.poses(qs[None], e_cal)[0, :3, 3] - targets[k, :3, 3]))
            else:
                err["ur-analytic-ik (nominal UR10)"].append(np.nan)
    ours = stats(times["drake-calib solve_ik (calibrated model)"])["median"]
    for name in times:
        st = stats(times[name])
        e = np.asarray(err[name]) * 1e3
        ratio = "1" if name.startswith("drake-calib") else f"{st['median'] / ours:.2g}×"
        rows.append(["IK per target", str(n), name, _fmt(st["median"]), _fmt(st["min"]),
                     _fmt(st["max"]), ratio,
                     f"on the calibrated robot: median {np.nanmedian(e):.3g} mm, max "
                     f"{np.nanmax(e):.3g} mm", "targets: poses of the calibrated UR10 model; "
                     "start 0.2 rad away" + ("" if name.startswith("drake") else
                                             "; nominal kinematics only (no calibrated model)")])
        out[name] = {"stats_s": st, "position_error_mm_median": float(np.nanmedian(e)),
                     "position_error_mm_max": float(np.nanmax(e))}
    log("  IK done")
    return rows, out


# ---------------------------------------------------------------------------- output
def _fmt(s):
    from bench_common import fmt_time
    return fmt_time(s)


def _table(rows) -> str:
    cells = [HEADER] + rows
    widths = [max(len(str(c[i])) for c in cells) for i in range(len(HEADER))]
    line = lambda c: "| " + " | ".join(str(x).ljust(w) for x, w in zip(c, widths)) + " |"  # noqa: E731
    return "\n".join([line(HEADER), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
                     + [line(r) for r in rows])


def _versions() -> str:
    import importlib.metadata as md
    out = []
    for dist in ("drake", "numpy", "scipy", "pin", "figaroh", "pybotics", "ur-analytic-ik"):
        try:
            out.append(f"{dist} {md.version(dist)}")
        except md.PackageNotFoundError:
            out.append(f"{dist} not installed")
    return ", ".join(out)


def main(argv=None) -> int:
    args = parse_args(argv)
    from bench_common import write_json_atomic
    from drake_calib.blas import ONE_THREAD_BLAS

    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    load0 = os.getloadavg()
    t_start = time.perf_counter()
    payload = {"args": {k: v for k, v in vars(args).items()}}
    rows = []
    with ONE_THREAD_BLAS:      # every tool under the same BLAS setting (one thread, as identify)
        for name, fn in (("identification", identification), ("forward_kinematics", forward_kinematics),
                         ("inverse_kinematics", inverse_kinematics)):
            log(f"{name} …")
            r, payload[name] = fn(args, log)
            rows += r
    load1 = os.getloadavg()
    payload.update(loadavg_start=list(load0), loadavg_end=list(load1), versions=_versions(),
                   table=[dict(zip(HEADER, r)) for r in rows],
                   total_wall_s=time.perf_counter() - t_start)
    write_json_atomic(args.json, payload)
    print(_table(rows))
    print(f"\nVersions: {_versions()}; {os.cpu_count()} CPUs; load average {load0[0]:.2f} at "
          f"start, {load1[0]:.2f} at end; BLAS held at one thread for every tool.")
    print(f"wrote {args.json} ({time.perf_counter() - t_start:.0f} s wall)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
