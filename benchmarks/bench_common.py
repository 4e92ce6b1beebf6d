"""Shared helpers of the benchmarks: timing, statistics, formatting, environment record.

Nothing here asserts on a time: benchmarks measure and print, they never fail on a number.
"""
from __future__ import annotations

import ctypes
import dataclasses
import json
import os
import platform
import resource
import sys
import time
from typing import Callable

import numpy as np


# ---------------------------------------------------------------------------- statistics
def stats(samples) -> dict:
    """Median, min, max, quartiles and count of a list of times (s) — or of any numbers."""
    a = np.asarray(list(samples), float)
    if a.size == 0:
        return {"n": 0, "median": None, "min": None, "max": None, "q1": None, "q3": None}
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    return {"n": int(a.size), "median": float(med), "min": float(a.min()), "max": float(a.max()),
            "q1": float(q1), "q3": float(q3)}


def time_batch(fn: Callable[[], object], *, repeats: int, min_time: float = 0.05,
               warmup: int = 1, max_calls: int = 10000) -> tuple[dict, int]:
    """Per-call times of a fast ``fn``: ``warmup`` uncounted calls, then ``repeats`` samples, each
    the mean over a batch of calls long enough (≥ ``min_time``) for the clock. Returns the
    statistics of the per-call time (s) and the batch size."""
    for _ in range(warmup):
        fn()
    t0 = time.perf_counter()
    fn()
    one = max(time.perf_counter() - t0, 1e-9)
    batch = int(min(max_calls, max(1, np.ceil(min_time / one))))
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(batch):
            fn()
        samples.append((time.perf_counter() - t0) / batch)
    return stats(samples), batch


# ---------------------------------------------------------------------------- formatting
def fmt_time(s) -> str:
    if s is None or not np.isfinite(s):
        return "—"
    if s < 1e-6:
        return f"{s * 1e9:.0f} ns"
    if s < 1e-3:
        return f"{s * 1e6:.1f} µs"
    if s < 1.0:
        return f"{s * 1e3:.2f} ms"
    return f"{s:.2f} s"


def fmt_rate(per_s: float, unit: str) -> str:
    if per_s >= 1e6:
        return f"{per_s / 1e6:.2f} M {unit}/s"
    if per_s >= 1e3:
        return f"{per_s / 1e3:.1f} k {unit}/s"
    return f"{per_s:.1f} {unit}/s"


@dataclasses.dataclass
class Row:
    """One line of the printed table (and one entry of the JSON)."""
    benchmark: str
    n: str = ""
    median: str = "—"
    min: str = "—"
    max: str = "—"
    ratio: str = ""
    notes: str = ""
    data: dict = dataclasses.field(default_factory=dict)   # numbers for the JSON

    def cells(self):
        return [self.benchmark, self.n, self.median, self.min, self.max, self.ratio, self.notes]


HEADER = ["benchmark", "N", "median", "min", "max", "ratio vs study", "notes"]


def time_row(benchmark: str, n, st: dict, *, ratio: str = "", notes: str = "", **data) -> Row:
    return Row(benchmark, str(n), fmt_time(st.get("median")), fmt_time(st.get("min")),
               fmt_time(st.get("max")), ratio, notes, {"stats_s": st, **data})


def markdown_table(rows: list[Row]) -> str:
    cells = [HEADER] + [r.cells() for r in rows]
    widths = [max(len(str(c[i])) for c in cells) for i in range(len(HEADER))]
    line = lambda c: "| " + " | ".join(str(x).ljust(w) for x, w in zip(c, widths)) + " |"  # noqa: E731
    out = [line(HEADER), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    out += [line(r.cells()) for r in rows]
    return "\n".join(out)


# ---------------------------------------------------------------------------- targets
@dataclasses.dataclass
class Target:
    """One row of the printed "Targets" table: what was asked, what was measured, and whether
    it was met (None: not measured in this run, e.g. a size or a step that was skipped). Any
    bench module contributes rows by returning a list of these; ``run.py`` prints them all."""
    name: str
    target: str
    measured: str
    met: bool | None
    notes: str = ""

    def cells(self):
        verdict = "not measured" if self.met is None else "met" if self.met else "missed"
        return [self.name, self.target, self.measured, verdict, self.notes]


TARGET_HEADER = ["target", "asked", "measured", "met/missed", "notes"]


def targets_table(targets: list[Target]) -> str:
    """The targets as one Markdown table."""
    cells = [TARGET_HEADER] + [t.cells() for t in targets]
    widths = [max(len(str(c[i])) for c in cells) for i in range(len(TARGET_HEADER))]
    line = lambda c: "| " + " | ".join(str(x).ljust(w) for x, w in zip(c, widths)) + " |"  # noqa: E731
    return "\n".join([line(TARGET_HEADER), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
                     + [line(t.cells()) for t in targets])


# ---------------------------------------------------------------------------- environment
def peak_rss_mib() -> float:
    """Peak resident set size of this process (ru_maxrss is KiB on Linux, bytes on macOS)."""
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / (1024 * 1024) if sys.platform == "darwin" else r / 1024


def _loaded_openblas() -> list[str]:
    try:
        with open("/proc/self/maps") as f:
            paths = {line.split()[-1] for line in f if "openblas" in line.lower() and "/" in line}
    except OSError:
        return []
    return sorted(p for p in paths if ".so" in p)


def _openblas_fn(lib, what: str):
    for prefix in ("scipy_openblas_", "openblas_"):
        for suffix in ("64_", ""):
            f = getattr(lib, f"{prefix}{what}{suffix}", None)
            if f is not None:
                return f
    return None


class OpenBLASThreads:
    """Switch the thread count of every loaded OpenBLAS at run time (ctypes), for a diagnostic
    comparison inside one process; ``restore()`` puts the previous counts back."""

    def __init__(self):
        self.libs = []
        for path in _loaded_openblas():
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            get, set_ = _openblas_fn(lib, "get_num_threads"), _openblas_fn(lib, "set_num_threads")
            if get is None or set_ is None:
                continue
            get.restype = ctypes.c_int
            set_.argtypes = [ctypes.c_int]
            set_.restype = None
            self.libs.append((path, get, set_, int(get())))

    @property
    def available(self) -> bool:
        return bool(self.libs)

    def set(self, n: int) -> None:
        for _path, _get, set_, _orig in self.libs:
            set_(int(n))

    def restore(self) -> None:
        for _path, _get, set_, orig in self.libs:
            set_(orig)


def openblas_runtime() -> list[dict]:
    """Threads and kernel of every OpenBLAS this process loaded, asked through ctypes (works
    without threadpoolctl; numpy and scipy may each bring their own copy)."""
    out = []
    for path in _loaded_openblas():
        info = {"library": path}
        try:
            lib = ctypes.CDLL(path)
        except OSError as e:
            info["error"] = str(e)
            out.append(info)
            continue
        for prefix in ("scipy_openblas_", "openblas_"):
            for suffix in ("64_", ""):
                threads = getattr(lib, f"{prefix}get_num_threads{suffix}", None)
                core = getattr(lib, f"{prefix}get_corename{suffix}", None)
                config = getattr(lib, f"{prefix}get_config{suffix}", None)
                if threads is None:
                    continue
                threads.restype = ctypes.c_int
                info["num_threads"] = int(threads())
                for key, f in (("corename", core), ("config", config)):
                    if f is not None:
                        f.restype = ctypes.c_char_p
                        info[key] = f().decode(errors="replace")
                break
            if "num_threads" in info:
                break
        out.append(info)
    return out


def blas_info() -> dict:
    info: dict = {"env": {k: v for k, v in os.environ.items()
                          if k.startswith(("OPENBLAS", "OMP_", "MKL_", "GOTO"))}}
    try:
        cfg = np.show_config(mode="dicts")
        deps = cfg.get("Build Dependencies", {})
        info["numpy_build"] = {k: deps.get(k) for k in ("blas", "lapack")}
        info["numpy_simd"] = cfg.get("SIMD Extensions")
    except Exception as e:  # pragma: no cover - older numpy
        info["numpy_build"] = f"show_config failed: {e}"
    try:
        import threadpoolctl  # optional
        info["threadpoolctl"] = threadpoolctl.threadpool_info()
    except ImportError:
        info["threadpoolctl"] = "not installed"
    info["openblas_runtime"] = openblas_runtime()
    return info


def environment() -> dict:
    import scipy
    env = {"python": sys.version.split()[0], "platform": platform.platform(),
           "machine": platform.machine(), "cpu_count": os.cpu_count(),
           "numpy": np.__version__, "scipy": scipy.__version__,
           "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}
    try:
        import pydrake
        env["drake"] = getattr(pydrake, "__version__", None) or _dist_version("drake")
    except ImportError:
        env["drake"] = None
    try:
        with open("/proc/cpuinfo") as f:
            env["cpu"] = next((line.split(":", 1)[1].strip() for line in f
                               if line.startswith("model name")), None)
    except OSError:
        env["cpu"] = None
    return env


def _dist_version(name: str):
    try:
        from importlib.metadata import version
        return version(name)
    except Exception:
        return None


def write_json_atomic(path: str, payload: dict) -> None:
    """Write ``payload`` to ``path`` whole or not at all (drake_calib.files.write_files)."""
    from drake_calib.files import write_files
    write_files({path: json.dumps(payload, indent=2, default=_json_default) + "\n"},
                create_folders=True)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
