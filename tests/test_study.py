"""`drake-calib study`: a sweep of tiny campaigns on Dask — on a LocalCluster, on a real `dask
scheduler` with two `dask worker` processes (127.0.0.1 only), interrupted and resumed, with one
and two workers giving identical rows — plus the sweep file's checks, the missing-Dask message,
the summary's smallest-pose-count rule on a hand-made table and the figure."""
import csv
import importlib.util
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drake_calib.cli import main
from drake_calib.errors import InputError
from drake_calib.tasks import study as st
from drake_calib.tasks.study_summary import smallest_from_on, summarize

needs_dask = pytest.mark.skipif(importlib.util.find_spec("distributed") is None,
                                reason="Dask is not installed (pip install -e '.[test]')")

ROOT = Path(__file__).resolve().parents[1]
# mutmut (make mutate) runs the suite on a copy whose package records which test reaches which
# function; study processes started here (Dask workers, a CLI interrupted with Ctrl-C) run that
# package outside mutmut's control. `make test` runs them.
not_under_mutmut = pytest.mark.skipif("MUTANT_UNDER_TEST" in os.environ,
                                      reason="separate study processes under mutmut")
# ~1 s per run: few poses, short dwells, a 2 ms plant step (all poses still settle)
TINY = """\
base: {num_validation: 2, samples_per_pose: 2, dwell_time_s: 0.8, move_time_s: 0.6,
       max_joint_speed_deg_s: 120, truth_samples: 20, selection_candidates: 30,
       time_step_s: 0.002}
sweep:
  num_configurations: [6, 8]
  selection: [random, d-optimal]
seeds: [0, 1]
"""
NUMBERS = ("truth_rms_mm", "validation_rms_mm", "expected_validation_rms_mm", "validation_ratio",
           "calibration_poses", "skipped", "status", "error")


def write(folder, text, name="sweep.yaml"):
    p = Path(folder) / name
    p.write_text(text)
    return p


def read_csv(path):
    """The results CSV's study line and rows (run id -> row); every row whole."""
    text = Path(path).read_text()
    first, _, body = text.partition("\n")
    rows = list(csv.DictReader(io.StringIO(body)))
    assert first.startswith("# drake-calib study; study=")
    assert all(None not in r and None not in r.values() for r in rows)
    return first, {r["run_id"]: r for r in rows}


def without_wall(rows):
    return {k: {c: v for c, v in r.items() if c != "wall_s"} for k, r in rows.items()}


def study_cli(args, capsys):
    code = main(["study", *map(str, args)])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """The tiny sweep on a LocalCluster of two workers: (folder, rows, JSON summary, stderr)."""
    folder = tmp_path_factory.mktemp("local")
    sweep = write(folder, TINY)
    code = main(["study", str(sweep), "-o", str(folder / "results.csv"), "--workers", "2",
                 "--json"])
    assert code == 0
    return folder, sweep


@needs_dask
def test_local_cluster_writes_a_whole_csv_a_figure_and_one_json_document(local, capsys):
    folder, sweep = local
    first, rows = read_csv(folder / "results.csv")
    study = st.load_study(sweep)
    assert list(rows) == [r.run_id for r in study.runs]   # study order, whatever finished first
    assert len(rows) == 8 and {r["status"] for r in rows.values()} == {"converged"}
    assert not any(r["error"] for r in rows.values())
    header = (folder / "results.csv").read_text().splitlines()[1].split(",")
    assert header == ["run_id", "num_configurations", "selection", "seed", *st.METRICS]
    png = (folder / "results.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert not list(folder.glob(".drake-calib-*.tmp"))
    # nothing left to run: the same command summarises at once, one JSON document on stdout
    code, out, err = study_cli([sweep, "-o", folder / "results.csv", "--json"], capsys)
    assert code == 0 and "0 to run now" in err
    summary = json.loads(out)
    assert summary["runs_done"] == 8 and summary["ran_now"] == 0
    assert [c["runs"] for c in summary["combinations"]] == [2, 2, 2, 2]
    assert {tuple(s["values"].items()) for s in summary["smallest_poses"]} == {
        (("selection", "random"),), (("selection", "d-optimal"),)}
    assert read_csv(folder / "results.csv")[1] == rows            # rewritten, unchanged


@needs_dask
@not_under_mutmut
def test_interrupted_study_resumes_only_the_missing_runs_with_identical_rows(local, tmp_path,
                                                                            capsys):
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) on a one-worker study, then
    the rest on two workers: every row equals the two-worker study's."""
    _, full = read_csv(local[0] / "results.csv")
    sweep, out = write(tmp_path, TINY), tmp_path / "results.csv"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    p = subprocess.Popen([sys.executable, "-m", "drake_calib.cli", "study", str(sweep), "-o",
                          str(out), "--workers", "1"], env=env, cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and p.poll() is None:
            if out.exists() and len(read_csv(out)[1]) >= 2:
                break
            time.sleep(0.1)
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10)
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == "drake-calib: interrupted (Ctrl-C)"
    _, partial = read_csv(out)
    k = len(partial)
    assert 2 <= k < 8 and not list(tmp_path.glob(".drake-calib-*.tmp"))
    assert without_wall(partial) == without_wall({r: full[r] for r in partial})
    code, stdout, err = study_cli([sweep, "-o", out, "--workers", "2", "--json"], capsys)
    assert code == 0 and f"{k} already in" in err and f"{8 - k} to run now" in err
    assert json.loads(stdout)["ran_now"] == 8 - k
    assert without_wall(read_csv(out)[1]) == without_wall(full)


def _free_port():
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@needs_dask
@not_under_mutmut
def test_real_scheduler_and_two_workers_give_the_same_rows(local, tmp_path, capsys):
    """`dask scheduler` + two `dask worker` processes on 127.0.0.1, started and always stopped
    here; the study connects with --scheduler, first for 3 runs (--max-runs), then the rest."""
    from distributed import Client
    _, full = read_csv(local[0] / "results.csv")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    address = f"tcp://127.0.0.1:{_free_port()}"
    cmds = [[sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
             "--port", address.rsplit(":", 1)[1], "--no-dashboard"]]
    cmds += [[sys.executable, "-m", "distributed.cli.dask_worker", address, "--host",
              "127.0.0.1", "--nthreads", "1", "--no-dashboard", "--death-timeout", "60"]] * 2
    procs = []
    try:
        for cmd in cmds:
            procs.append(subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL, start_new_session=True))
            if len(procs) == 1:
                time.sleep(1.0)
        with Client(address, timeout="30s", set_as_default=False) as client:
            client.wait_for_workers(2, timeout=60)
        sweep, out = write(tmp_path, TINY), tmp_path / "results.csv"
        code, _, err = study_cli([sweep, "-o", out, "--scheduler", address, "--max-runs", "3"],
                                 capsys)
        assert code == 0 and f"running on scheduler {address}" in err, err
        assert "3 to run now (--max-runs; 5 left for later)" in err
        assert len(read_csv(out)[1]) == 3
        code, _, err = study_cli([sweep, "-o", out, "--scheduler", address], capsys)
        assert code == 0 and "3 already in" in err and "5 to run now" in err, err
    finally:
        for p in reversed(procs):
            with _quiet():
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)
    assert without_wall(read_csv(out)[1]) == without_wall(full)


class _quiet:
    def __enter__(self):
        return self

    def __exit__(self, kind, value, tb):
        return kind is ProcessLookupError


@needs_dask
def test_a_changed_sweep_never_mixes_silently(local, tmp_path):
    folder, _ = local
    results = folder / "results.csv"
    more = write(tmp_path, TINY.replace("seeds: [0, 1]", "seeds: [0, 1, 2]"), "more.yaml")
    kept = st.read_results(results, st.load_study(more))
    assert len(kept.rows) == 8 and "changed since" in kept.notes[0]
    fewer = write(tmp_path, TINY.replace("[6, 8]", "[8]"), "fewer.yaml")
    kept = st.read_results(results, st.load_study(fewer))
    assert len(kept.rows) == 4 and len(kept.foreign) == 4 and "no longer swept" in kept.notes[0]
    other = write(tmp_path, TINY.replace("truth_samples: 20", "truth_samples: 25"), "other.yaml")
    with pytest.raises(InputError, match="holds runs of another study"):
        st.read_results(results, st.load_study(other))
    stranger = write(tmp_path, "a,b\n1,2\n", "stranger.csv")
    with pytest.raises(InputError, match="is not the results of a drake-calib study"):
        st.read_results(stranger, st.load_study(more))


# --------------------------------------------------------------------------- no cluster needed


@pytest.mark.parametrize("text, message", [
    ("sweeps: {}\n", "line 1: unknown key 'sweeps'"),
    ("sweep: {num_poses: [5]}\n", "line 1: sweep: unknown field 'num_poses'"),
    ("sweep: {tracker.position: [[1, 2, 3]]}\n", "unknown field 'tracker.position' (fields of "
                                                  "tracker: position_mm"),
    ("sweep:\n  selection: [random]\n  num_configurations: [6, many]\n",
     "line 3: sweep.num_configurations[1]: expected an integer, got 'many'"),
    ("sweep:\n  num_configurations: 6\n", "line 2: sweep.num_configurations: expected a "
                                          "non-empty list"),
    ("sweep:\n  selection: [random, random]\n",
     "line 2: sweep.selection[1]: random given twice (also sweep.selection[0])"),
    ("sweep:\n  hidden_errors.dh_mm: [0.1, 0.10]\n", "0.1 given twice"),
    ("sweep:\n  tracker: [{rate_hz: 20}, {rate_hz: 20.0}]\n", '{"rate_hz": 20.0} given twice'),
    ("sweep: {seed: [1, 2]}\n", "sweep.seed: give the seeds in 'seeds:'"),
    ("base: {output_csv: a.csv}\n", "line 1: base.output_csv: a study writes no per-run files"),
    ("base: {tracker: {rate: 40}}\n", "line 1: unknown field 'base.tracker.rate'"),
    ("sweep: {tracker: [{}], tracker.rate_hz: [40]}\n", "lies inside the swept 'tracker'"),
    ("seeds: [0, 1, 0]\n", "line 1: seeds: 0 given twice"),
    ("seeds: [-1]\n", "seeds: -1 must lie in 0"),
    ("seeds: []\n", "give at least one seed"),
    ("sweep:\n  selection: [random, d-optimal]\n  num_configurations: [10, 400]\n",
     "sweep combination selection=d-optimal, num_configurations=400 (lines 2, 3): "
     "selection_candidates (300) must be at least num_configurations (400)"),
    ("sweep:\n  tracker.rate_hz: [40, -1]\n", "sweep combination tracker.rate_hz=-1.0 (line 2)"),
    ("sweep:\n  robot: [ur10, ur11]\n", "robot: ur11: neither a file nor a shipped robot"),
    ("", "empty"),
])
def test_sweep_file_errors_name_the_line_and_field(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(InputError) as e:
        st.load_study(path)
    assert str(e.value).startswith(str(path)) and message in str(e.value), str(e.value)


def test_a_bad_sweep_is_one_line_and_exit_2_before_any_cluster(tmp_path, capsys):
    path = write(tmp_path, "sweep: {num_poses: [5]}\n")
    code, out, err = study_cli([path, "-o", tmp_path / "r.csv"], capsys)
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "unknown field 'num_poses'" in err and not (tmp_path / "r.csv").exists()
    code, _, err = study_cli([path, "-o", tmp_path / "r.csv", "--scheduler", "127.0.0.1"], capsys)
    assert code == 2 and "must be tcp://HOST:PORT" in err
    code, _, err = study_cli([path, "-o", tmp_path / "r.csv", "--scheduler", "tcp://127.0.0.1:1",
                              "--workers", "2"], capsys)
    assert code == 2 and "--workers sizes the local cluster" in err
    good = write(tmp_path, TINY, "good.yaml")
    code, _, err = study_cli([good, "-o", good], capsys)          # the sweep is an input
    assert code == 2 and "is also an input of this command" in err
    assert good.read_text() == TINY


def test_dotted_fields_reach_the_scenario_and_run_ids_ignore_key_order(tmp_path):
    a = st.load_study(write(tmp_path, "sweep:\n  tracker.position_mm: [[2500, 0, 1000], "
                                      "[3000, 500, 1200]]\n  hidden_errors.dh_mm: [0.1, 0.3]\n"
                                      "seeds: [3]\n", "a.yaml"))
    b = st.load_study(write(tmp_path, "sweep:\n  hidden_errors.dh_mm: [0.3, 0.1]\n"
                                      "  tracker.position_mm: [[3000, 500, 1200], "
                                      "[2500, 0, 1000]]\nseeds: [3]\n", "b.yaml"))
    assert len(a.runs) == 4 and {r.run_id for r in a.runs} == {r.run_id for r in b.runs}
    assert a.study_hash == b.study_hash
    run = a.runs[1]
    assert run.cells == ("[2500.0, 0.0, 1000.0]", "0.3") and run.scenario.seed == 3
    assert run.scenario.tracker.position_mm == [2500.0, 0.0, 1000.0]
    assert run.scenario.tracker.look_at_mm == [0.0, 0.0, 500.0]      # the rest stays default
    assert run.scenario.hidden_errors.dh_mm == 0.3 and run.scenario.hidden_errors.base_mm == 0.5
    assert run.run_id == st.run_id(a.fields, run.cells, 3)


def test_without_dask_the_command_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)      # import distributed -> ImportError
    path = write(tmp_path, TINY)
    code, out, err = study_cli([path, "-o", tmp_path / "r.csv"], capsys)
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "pip install 'drake-calib[study]'" in err and not (tmp_path / "r.csv").exists()


def test_a_failed_run_is_a_row_with_its_error_not_a_crash():
    from drake_calib.systems.campaign import Scenario
    from drake_calib.systems.campaign import HiddenErrors
    metrics = st.run_campaign_row(Scenario(hidden_errors=HiddenErrors(values=[0.1] * 5)))
    assert metrics["status"] == "failed" and "36 needed" in metrics["error"]
    run = st.Run("abc", ("6",), 0, None)
    row = st.row_of(run, ("num_configurations",), metrics)
    assert row["truth_rms_mm"] == "" and row["status"] == "failed" and row["error"]
    lost = st.lost_row(run, ("num_configurations",), RuntimeError("worker died"))
    assert lost["status"] == "lost" and lost["error"] == "RuntimeError: worker died"


def _row(n, selection, seed, truth, status="converged", error=""):
    return {"num_configurations": str(n), "selection": selection, "seed": str(seed),
            "truth_rms_mm": "" if truth is None else repr(truth), "status": status,
            "error": error}


def test_summary_finds_the_smallest_pose_count_from_which_the_target_holds():
    """Hand-made table, target 0.05 mm: random reaches it in the median at 20 (every seed at
    30); d-optimal's lucky 10 is followed by a miss at 20, so it counts from 30; a failed or
    unconverged run is a miss."""
    table = {("random", 10): [0.09, 0.08, 0.10], ("random", 20): [0.06, 0.05, 0.04],
             ("random", 30): [0.04, 0.045, 0.03],
             ("d-optimal", 10): [0.05, 0.04, 0.07], ("d-optimal", 20): [0.06, 0.05, None],
             ("d-optimal", 30): [0.03, 0.02, 0.04]}
    rows = []
    for (sel, n), values in table.items():
        for seed, v in enumerate(values):
            rows.append(_row(n, sel, seed, v, *(("failed", "boom") if v is None else ())))
    rows.append(_row(30, "d-optimal", 3, 0.01, status="rank_deficient"))
    s = summarize(rows, ["num_configurations", "selection"], target_mm=0.05)
    best = {x["values"]["selection"]: x for x in s["smallest_poses"]}
    assert (best["random"]["median"], best["random"]["every_seed"]) == (20, 30)
    assert (best["d-optimal"]["median"], best["d-optimal"]["every_seed"]) == (30, None)
    assert best["d-optimal"]["counts"] == [10, 20, 30]
    combos = {(c["values"]["selection"], c["values"]["num_configurations"]): c
              for c in s["combinations"]}
    assert combos[("d-optimal", "20")]["failed"] == 1
    assert combos[("d-optimal", "20")]["truth_rms_mm"]["median"] == pytest.approx(0.055)
    assert combos[("d-optimal", "30")]["converged"] == 3
    assert s["runs_failed"] == 1 and s["runs_not_converged"] == 1
    assert smallest_from_on([10, 20, 30], [False, False, False]) is None
    assert smallest_from_on([30, 10, 20], [True, True, True]) == 10


def test_figure_draws_every_panel_of_the_other_fields(tmp_path):
    from drake_calib.tasks.study_summary import figure, figure_png
    rows = [{**_row(n, sel, s, 0.1 / n * 10 + 0.001 * s), "tracker.position_mm": pos}
            for n in (10, 20) for sel in ("random", "d-optimal") for s in range(3)
            for pos in ("[2500.0, 0.0, 1000.0]", "[3000.0, 0.0, 1500.0]")]
    fields = ["num_configurations", "selection", "tracker.position_mm"]
    fig = figure(rows, fields, target_mm=0.05, title="t")
    assert len(fig.axes) == 2 and "tracker.position_mm=[3000.0" in fig.axes[1].get_title()
    assert figure_png(rows, fields, target_mm=0.05, title="t")[:4] == b"\x89PNG"
