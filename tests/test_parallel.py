"""Worker processes (``--jobs``) change nothing but the time, and keep the command line's
promises; start-up imports only what a command needs (behaviour, never a timing)."""
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from drake_calib.errors import InputError
from drake_calib.parallel import WorkerDied, default_jobs, run_tasks
from drake_calib.paths import data_dir, project_root

EXP = str(data_dir() / "paper_experiment_calibration.csv")
ROOT = str(project_root())


def _square(x):
    return x * x, os.getpid()


def _fail_on_three(x):
    if x == 3:
        raise InputError("item 3 is bad")
    return x


def _die_on_two(x):
    if x == 2:
        os._exit(9)
    return x


def test_run_tasks_same_results_in_order_for_any_jobs():
    assert default_jobs() >= 1
    serial = run_tasks(_square, range(7), 1)
    assert {pid for _, pid in serial} == {os.getpid()}
    parallel = run_tasks(_square, range(7), 3)
    assert [v for v, _ in parallel] == [v for v, _ in serial] == [i * i for i in range(7)]
    assert os.getpid() not in {pid for _, pid in parallel}
    seen = []
    run_tasks(_square, range(4), 2, on_result=lambda i, r: seen.append((i, r[0])))
    assert seen == [(0, 0), (1, 1), (2, 4), (3, 9)]


def test_run_tasks_reraises_task_errors_and_reports_dead_workers():
    for jobs in (1, 2):
        with pytest.raises(InputError, match="item 3 is bad"):
            run_tasks(_fail_on_three, range(6), jobs)
    with pytest.raises(WorkerDied, match="--jobs 1"):
        run_tasks(_die_on_two, range(5), 2)


def _cli(*argv):
    env = {**os.environ, "PYTHONPATH": ROOT}
    return subprocess.run([sys.executable, "-m", "drake_calib.cli", *argv], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)


def test_crossval_nested_same_output_with_1_and_2_jobs(capsys):
    from drake_calib.cli import main
    argv = ["crossval", EXP, "--setup", "paper-experiment", "--k", "4", "--nested",
            "--inner-k", "3", "--candidates", "geometric,compliance-3,complete", "--json"]
    outs = []
    for jobs in ("1", "2"):
        assert main(argv + ["--jobs", jobs]) == 0
        outs.append(capsys.readouterr().out)
    assert outs[0] == outs[1]
    doc = json.loads(outs[0])
    assert len(doc["candidates"]) == 3 and doc["nested"]["folds"] == 4


def test_model_auto_same_model_file_with_1_and_2_jobs(tmp_path, capsys, monkeypatch):
    """The same model file with 1 and 2 jobs — and with 2 the candidates really ran in a pool of
    2 workers (no silent fall-back to this process, which would compare serial with serial)."""
    from drake_calib import parallel
    from drake_calib.cli import main
    pools, run = [], parallel._run

    def spy(func, items, jobs, *rest):      # every pool asked for, the serial fall-back's too
        pools.append(jobs)
        return run(func, items, jobs, *rest)

    monkeypatch.setattr(parallel, "_run", spy)
    texts = []
    for jobs in ("1", "2"):
        out = tmp_path / f"m{jobs}.yaml"
        assert main(["calibrate", EXP, "--setup", "paper-experiment", "--model", "auto",
                     "--jobs", jobs, "-o", str(out)]) == 0
        assert pools[-1] == int(jobs)
        err = capsys.readouterr().err
        assert "model chosen: compliance-3" in err
        texts.append([line for line in out.read_text().splitlines()
                      if not line.startswith(("created:", "  cost_final", "  time_s"))
                      and "time_s" not in line])
    assert texts[0] == texts[1]


def test_contact_insertions_same_with_1_and_2_jobs():
    from drake_calib.tasks import insertion as ins
    runs = [ins.run(scenario=ins.Scenario(contact=True, contact_holes=["H12", "H44"]), jobs=j)
            for j in (1, 2)]
    a, b = ([(e["hole"], e[k]) for e in r["holes"] for k in ("nominal", "calibrated")]
            for r in runs)
    assert a == b
    assert runs[0]["failed_contact_calibrated"] == runs[1]["failed_contact_calibrated"] == []
    assert runs[0]["failed_contact_nominal"] == runs[1]["failed_contact_nominal"] \
        == ["H12", "H44"]


def test_jobs_flag_refuses_zero():
    p = _cli("crossval", EXP, "--setup", "paper-experiment", "--jobs", "0")
    assert p.returncode == 2 and "--jobs" in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_ctrl_c_with_workers_exits_130_without_tracebacks():
    env = {**os.environ, "PYTHONPATH": ROOT}
    p = subprocess.Popen([sys.executable, "-m", "drake_calib.cli", "crossval", EXP, "--setup",
                          "paper-experiment", "--nested", "--jobs", "2"], cwd=ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True,   # Ctrl-C as a terminal gives it, even when
                         # this test runs with SIGINT ignored (a background job, nohup, mutmut)
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        line = p.stderr.readline()            # the first progress line: the work has begun
        assert "drake-calib" in line
        time.sleep(1.0)
        os.killpg(p.pid, signal.SIGINT)       # what Ctrl-C in a terminal sends: the whole group
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, err
    assert "interrupted (Ctrl-C)" in err and "Traceback" not in err


@pytest.mark.parametrize("argv,absent", [
    (["--help"], ("numpy", "scipy", "pydrake", "yaml", "matplotlib", "multiprocessing")),
    (["calibrate", "--help"], ("numpy", "scipy", "pydrake", "matplotlib")),
    (["calibrate", EXP, "--setup", "paper-experiment", "-o", "{tmp}/m.yaml"],
     ("scipy", "numpy.ma", "matplotlib", "multiprocessing", "pydrake.multibody",
      "pydrake.systems")),
])
def test_commands_import_only_what_they_need(argv, absent, tmp_path):
    """A behaviour test of lazy imports: the modules a command does not use are not imported
    (checked in a fresh interpreter's sys.modules), so ``--help`` stays instant and
    ``calibrate`` runs without scipy at all (scipy.stats alone was 0.2 s; its version for the model
    file is read from its metadata) and without numpy.ma (``np.median`` imports it)."""
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    code = ("import sys\nfrom drake_calib.cli import main\ncode = main(%r)\n"
            "print('MODULES', sorted(sys.modules))\nsys.exit(code)" % (argv,))
    env = {**os.environ, "PYTHONPATH": ROOT}
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    modules = eval(p.stdout.split("MODULES", 1)[1])
    loaded = [a for a in absent if any(m == a or m.startswith(a + ".") for m in modules)]
    assert loaded == [], loaded
    if argv[0] == "calibrate" and len(argv) > 2:
        assert np.isfinite(1.0) and "numpy" in modules      # the fit itself ran


def test_run_tasks_falls_back_to_this_process_when_no_worker_can_start(monkeypatch):
    import concurrent.futures

    def refuse(*args, **kwargs):
        raise OSError("no semaphores here")
    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", refuse)
    out = run_tasks(_square, range(4), 2)
    assert [v for v, _ in out] == [0, 1, 4, 9] and {p for _, p in out} == {os.getpid()}


def test_a_ctrl_c_while_workers_start_is_delivered_after_not_lost():
    """While the pool forks its workers Ctrl-C is held (blocked), not ignored: one pressed then
    raises KeyboardInterrupt as soon as it is released, so the command still stops with 130."""
    from drake_calib.parallel import _hold_sigint
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        release = _hold_sigint()
        # pressed while the workers start (sent to this thread, the one that forks: another
        # thread of the process receiving it raises here at once, which stops the pool too)
        signal.pthread_kill(threading.get_ident(), signal.SIGINT)
        time.sleep(0.05)                                 # nothing happens yet
        with pytest.raises(KeyboardInterrupt):
            release()
            time.sleep(0.05)                             # (delivered at the next bytecode)
    finally:
        signal.signal(signal.SIGINT, old)
