"""Independent tasks in worker processes: cross-validation's candidates and nested outer folds.

``run_tasks(func, items, jobs)`` returns ``[func(item) for item in items]`` — the same list, in
the same order, whatever ``jobs`` is. With ``jobs`` ≤ 1 (or one item) nothing is started. Else
``jobs`` processes (never more than items) run the items, each a plain, picklable value (a
set-up, measurements, names, index arrays: never a pydrake object) handed to a module-level
``func``, so the design works with any start method. Workers are forked on Linux, where they
start at once with everything already imported; elsewhere they are spawned (a fresh
interpreter imports what ``func`` needs).

Failures keep the command line's promises (README "Reliability"): an exception raised by a task
(bad input, an identification that cannot be trusted, a bug) is raised again in the parent, so it
is reported as the same one line with the same exit code as without workers; a worker that dies
(killed, out of memory) becomes one error line; Ctrl-C stops the workers (they ignore SIGINT
themselves, so no traceback comes from them) and exits 130 as before.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
from typing import Callable, Sequence


def default_jobs() -> int:
    """The cores this process may run on (its CPU affinity; ``os.cpu_count()`` elsewhere)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _context():
    import multiprocessing
    if sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


def _worker_init() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the parent's to handle


class WorkerDied(RuntimeError):
    """A worker process ended without an answer (killed, out of memory)."""


_SHARED: list = [None]


def shared():
    """The ``shared`` object of the :func:`run_tasks` call this task belongs to."""
    return _SHARED[0]


def run_tasks(func: Callable, items: Sequence, jobs: int = 1,
              progress: Callable[[int], None] | None = None,
              on_result: Callable[[int, object], None] | None = None, shared=None) -> list:
    """``[func(item) for item in items]``, with up to ``jobs`` worker processes (module
    docstring). ``progress(i)`` is called before item i starts (serial) or when its result
    arrives (parallel, in order); ``on_result(i, result)`` after each result, in order.

    ``shared``: an object the tasks read with :func:`shared` instead of receiving it (a built
    Drake diagram, which does not pickle). Workers then must be forked (they inherit it); where
    processes are not forked, the tasks run in this process."""
    items = list(items)
    jobs = min(int(jobs), len(items))
    if shared is not None and _context().get_start_method() != "fork":
        jobs = 1
    _SHARED[0] = shared
    try:
        return _run(func, items, jobs, progress, on_result)
    finally:
        _SHARED[0] = None


def _run(func, items, jobs, progress, on_result) -> list:
    if jobs <= 1:
        out = []
        for i, item in enumerate(items):
            if progress:
                progress(i)
            out.append(func(item))
            if on_result:
                on_result(i, out[-1])
        return out
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    try:
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=_context(),
                                   initializer=_worker_init)
    except (OSError, ImportError, NotImplementedError):   # no /dev/shm, no semaphores: serial
        return _run(func, items, 1, progress, on_result)
    release = _hold_sigint() if threading.current_thread() is threading.main_thread() else None
    try:
        try:
            futures = [pool.submit(func, item) for item in items]
        except OSError:                     # no process could be started (limits): serial
            _stop(pool)
            return _run(func, items, 1, progress, on_result)
        except BrokenProcessPool:
            raise WorkerDied("a worker process ended while the tasks were handed out; rerun "
                             "with --jobs 1") from None
        finally:
            if release:
                release()                   # a Ctrl-C pressed meanwhile arrives here
        out = []
        for i, f in enumerate(futures):
            try:
                out.append(f.result())
            except BrokenProcessPool:
                raise WorkerDied("a worker process ended without an answer (killed or out of "
                                 "memory?); rerun with --jobs 1") from None
            if progress:
                progress(i)
            if on_result:
                on_result(i, out[-1])
        pool.shutdown(wait=True)
        return out
    except BaseException:
        _stop(pool)
        raise


def _hold_sigint():
    """Hold Ctrl-C while the workers start (forked, they inherit this state until their
    initializer ignores SIGINT): blocked, so one pressed meanwhile is delivered when released,
    not lost; where signals cannot be blocked, ignored. Returns the release function."""
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        return lambda: signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    return lambda: signal.signal(signal.SIGINT, old)


def _stop(pool) -> None:
    """Cancel what has not started and end the workers now (an error or Ctrl-C in the parent)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        try:
            p.terminate()
        except (OSError, AttributeError, ValueError):
            pass
    for p in procs:
        try:
            p.join(timeout=5)
        except (OSError, AttributeError, ValueError, AssertionError):
            pass
