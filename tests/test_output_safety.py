"""Data safety through the command line: no output ever replaces an input of the same command,
nothing but a regular file is replaced, several outputs are written all or none, and every
output-folder problem is one line and exit 2 with nothing written (issue 12, "Data safety")."""
import hashlib
import os
import re
import resource
import shutil
import subprocess
import sys

import numpy as np
import pytest

from drake_calib import files
from drake_calib.cli import main
from drake_calib.paths import data_dir, setups_dir
from conftest import cli

EXP = data_dir() / "paper_experiment_calibration.csv"
TARGETS = "target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\nA,700,-150,600,180,0,0\n"


def one_line_error(code, err, *words):
    """Exit 2, exactly one stderr line, naming every word, no traceback."""
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("drake-calib"), err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def digest(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def no_temp_files(folder):
    return not [p for p in os.listdir(folder) if p.startswith(files.TEMP_PREFIX)]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "model.yaml"
    assert main(["calibrate", str(EXP), "--setup", "paper-experiment", "-o", str(path)]) == 0
    return path


@pytest.fixture
def work(tmp_path, model_file):
    """A folder with copies of the inputs: m.csv, s.yaml, model.yaml, t.csv, r.dh.yaml."""
    shutil.copy(EXP, tmp_path / "m.csv")
    shutil.copy(setups_dir() / "paper-experiment.yaml", tmp_path / "s.yaml")
    shutil.copy(model_file, tmp_path / "model.yaml")
    (tmp_path / "t.csv").write_text(TARGETS)
    (tmp_path / "sub").mkdir()
    return tmp_path


def _same_path_cases(w):
    """(argv, the input the output resolves to) for every writer and every way to name it."""
    os.symlink(w / "m.csv", w / "link.csv")
    os.link(w / "m.csv", w / "hard.csv")
    from drake_calib.paths import robot_file
    shutil.copy(robot_file("ur10"), w / "r.dh.yaml")
    (w / "own-robot.yaml").write_text((w / "s.yaml").read_text().replace("robot: ur10",
                                                                          "robot: r.dh.yaml"))
    (w / "scenario.yaml").write_text("seed: 1\n")
    cal = ["calibrate", w / "m.csv", "--setup"]
    return {
        "calibrate -o the CSV": (cal + ["paper-experiment", "-o", w / "m.csv"], "m.csv"),
        "calibrate -o sub/../CSV": (cal + ["paper-experiment", "-o", f"{w}/sub/../m.csv"], "m.csv"),
        "calibrate -o a symlink to the CSV": (cal + ["paper-experiment", "-o", w / "link.csv"],
                                              "m.csv"),
        "calibrate -o a hard link of the CSV": (cal + ["paper-experiment", "-o", w / "hard.csv"],
                                                "m.csv"),
        "calibrate -o the set-up": (cal + [w / "s.yaml", "-o", w / "s.yaml"], "s.yaml"),
        "calibrate -o the set-up's robot file": (cal + [w / "own-robot.yaml", "-o",
                                                        w / "r.dh.yaml"], "r.dh.yaml"),
        "compensate -o the targets": (["compensate", w / "model.yaml", w / "t.csv", "-o",
                                       w / "t.csv"], "t.csv"),
        "compensate -o the model": (["compensate", w / "model.yaml", w / "t.csv", "-o",
                                     w / "model.yaml"], "model.yaml"),
        "export --urdf the model": (["export", w / "model.yaml", "--urdf", w / "model.yaml"],
                                    "model.yaml"),
        "export --frames the model": (["export", w / "model.yaml", "--urdf", w / "ok.urdf",
                                       "--frames", w / "model.yaml"], "model.yaml"),
        "report -o the folder of the CSV named summary.md": (
            ["report", w / "model.yaml", w / "sub" / "summary.md", "-o", w / "sub"],
            "sub/summary.md"),
        "select-poses -o the set-up": (["select-poses", "--setup", w / "sim.yaml", "-o",
                                        w / "sim.yaml"], "sim.yaml"),
        "campaign --output-csv the scenario": (["campaign", "--scenario", w / "scenario.yaml",
                                                "--output-csv", w / "scenario.yaml"],
                                               "scenario.yaml"),
        "campaign: the CSV's set-up file is the scenario": (
            ["campaign", "--scenario", w / "c.setup.yaml", "--output-csv", w / "c.csv"],
            "c.setup.yaml"),
    }


CASES = ["calibrate -o the CSV", "calibrate -o sub/../CSV", "calibrate -o a symlink to the CSV",
         "calibrate -o a hard link of the CSV", "calibrate -o the set-up",
         "calibrate -o the set-up's robot file", "compensate -o the targets",
         "compensate -o the model", "export --urdf the model", "export --frames the model",
         "report -o the folder of the CSV named summary.md", "select-poses -o the set-up",
         "campaign --output-csv the scenario", "campaign: the CSV's set-up file is the scenario"]


@pytest.mark.parametrize("case", CASES)
def test_an_output_never_replaces_an_input(work, capsys, case):
    shutil.copy(EXP, work / "sub" / "summary.md")
    shutil.copy(setups_dir() / "paper-simulation.yaml", work / "sim.yaml")
    (work / "c.setup.yaml").write_text("seed: 2\n")
    argv, victim = _same_path_cases(work)[case]
    before = {p: digest(p) for p in work.rglob("*") if p.is_file() and not p.is_symlink()}
    code, out, err = cli(capsys, *argv)
    one_line_error(code, err, "is also an input of this command", "nothing written")
    after = {p: digest(p) for p in work.rglob("*") if p.is_file() and not p.is_symlink()}
    assert after == before                        # the input and everything else unchanged
    assert no_temp_files(work) and no_temp_files(work / "sub")
    assert not (work / "ok.urdf").exists()        # the other export was not written either


@pytest.mark.parametrize("target", ["/dev/null", "fifo"])
def test_a_device_or_fifo_is_never_replaced(work, capsys, target):
    path = target if target.startswith("/") else str(work / target)
    if target == "fifo":
        os.mkfifo(path)
    code, _, err = cli(capsys, "export", work / "model.yaml", "--frames", path)
    one_line_error(code, err, "not a regular file", "refusing to replace it")
    assert not os.path.isfile(path)               # still the device / FIFO
    code, _, err = cli(capsys, "calibrate", work / "m.csv", "--setup", "paper-experiment",
                       "-o", path)
    one_line_error(code, err, "not a regular file")


def test_export_writes_all_or_none(work, capsys, monkeypatch):
    a, u = work / "a.urdf", work / "nodir" / "u.yaml"
    code, _, err = cli(capsys, "export", work / "model.yaml", "--urdf", a, "--ur-yaml", u)
    one_line_error(code, err, "does not exist")
    assert not a.exists()
    # a failure while rendering the second export: the first is not written
    from drake_calib.errors import InputError
    from drake_calib.io import export

    def refuse(cal):
        raise InputError("the UR yaml needs a modified-DH table")
    monkeypatch.setattr(export, "ur_kinematics", refuse)
    code, _, err = cli(capsys, "export", work / "model.yaml", "--urdf", a, "--ur-yaml",
                       work / "u.yaml")
    one_line_error(code, err, "modified-DH")
    assert not a.exists() and not (work / "u.yaml").exists()
    monkeypatch.undo()
    # a disk that fills while writing the second file: nothing renamed, no temporary file left
    calls = []

    def full(fd):
        calls.append(fd)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
    monkeypatch.setattr(files.os, "fsync", full)
    code, _, err = cli(capsys, "export", work / "model.yaml", "--urdf", a, "--frames",
                       work / "f.yaml")
    one_line_error(code, err, "No space left on device", "nothing written")
    assert not a.exists() and not (work / "f.yaml").exists() and no_temp_files(work)
    monkeypatch.undo()
    code, _, _ = cli(capsys, "export", work / "model.yaml", "--urdf", a, "--frames",
                     work / "f.yaml", "--ur-yaml", work / "u.yaml")
    assert code == 0 and a.read_text().startswith("<?xml")


def test_the_same_output_twice_is_refused(work, capsys):
    code, _, err = cli(capsys, "export", work / "model.yaml", "--urdf", work / "a.urdf",
                       "--ur-yaml", f"{work}/sub/../a.urdf")
    one_line_error(code, err, "given twice")
    assert not (work / "a.urdf").exists()


@pytest.mark.parametrize("output, words", [
    ("", ["the output path is empty"]),
    (".", ["is a folder"]),
    ("sub", ["is a folder"]),
    ("sub/", ["is a folder"]),
    ("missing/m.yaml", ["does not exist"]),
    ("afile/m.yaml", ["is not a folder"]),
    ("x" * 256, ["256 bytes, longer than the 255"]),
])
def test_output_folder_problems_are_one_line(work, capsys, monkeypatch, output, words):
    (work / "afile").write_text("in the way\n")
    monkeypatch.chdir(work)
    code, _, err = cli(capsys, "calibrate", "m.csv", "--setup", "paper-experiment", "-o", output)
    one_line_error(code, err, *words)
    assert no_temp_files(work) and sorted(os.listdir(work)) == sorted(
        ["m.csv", "s.yaml", "model.yaml", "t.csv", "sub", "afile"])


def test_a_250_byte_name_is_written_with_a_short_temporary_name(work, capsys, monkeypatch):
    name = "m" * 245 + ".yaml"                      # 250 bytes: legal, but name + suffix is not
    seen = []
    real_replace = os.replace

    def spy(src, dst):
        seen.append(os.path.basename(src))
        real_replace(src, dst)
    monkeypatch.setattr(files.os, "replace", spy)
    code, _, err = cli(capsys, "calibrate", work / "m.csv", "--setup", "paper-experiment",
                       "-o", work / name)
    assert code == 0, err
    assert (work / name).read_text().startswith("format: drake-calib model 2")
    assert len(seen) == 1 and re.fullmatch(r"\.drake-calib-\w{8}\.tmp", seen[0])
    assert no_temp_files(work)


def test_report_onto_an_existing_file_is_refused(work, capsys):
    (work / "rep").write_text("not a folder\n")
    code, _, err = cli(capsys, "report", work / "model.yaml", work / "m.csv", "-o", work / "rep")
    one_line_error(code, err, "exists and is not a folder")
    assert (work / "rep").read_text() == "not a folder\n"


def test_replacing_keeps_the_mode_and_follows_symlinks(work, capsys):
    target = work / "sub" / "real.yaml"
    target.write_text("old\n")
    os.chmod(target, 0o600)
    os.symlink(target, work / "via-link.yaml")
    code, _, err = cli(capsys, "calibrate", work / "m.csv", "--setup", "paper-experiment",
                       "-o", work / "via-link.yaml")
    assert code == 0, err
    assert os.path.islink(work / "via-link.yaml")              # the link stays a link
    assert target.read_text().startswith("format: drake-calib model 2")
    assert (os.stat(target).st_mode & 0o777) == 0o600


def _without_root_privileges():
    """A command prefix under which root obeys file permissions (or [] when not root)."""
    if os.geteuid() != 0:
        return []
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("running as root without setpriv: permissions cannot be tested")
    return [setpriv, "--bounding-set=-dac_override,-dac_read_search"]


def _run_cli(argv, **kwargs):
    return subprocess.run([*kwargs.pop("prefix", []), sys.executable, "-m", "drake_calib.cli",
                           *map(str, argv)], capture_output=True, text=True, timeout=120, **kwargs)


def test_a_read_only_folder_is_one_line(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    try:
        r = _run_cli(["calibrate", EXP, "--setup", "paper-experiment", "-o", ro / "m.yaml"],
                     prefix=_without_root_privileges())
    finally:
        os.chmod(ro, 0o755)
    one_line_error(r.returncode, r.stderr, "permission denied")
    assert os.listdir(ro) == []


def test_ulimit_f_is_one_line_and_leaves_nothing(tmp_path):
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
    out = tmp_path / "m.yaml"
    r = _run_cli(["calibrate", EXP, "--setup", "paper-experiment", "-o", out], preexec_fn=limit)
    one_line_error(r.returncode, r.stderr.splitlines()[-1] + "\n", "File too large",
                   "nothing written")
    assert os.listdir(tmp_path) == []


def test_campaign_writes_all_or_none(tmp_path, capsys):
    """Bad counts are refused before anything runs; an untrusted identification writes nothing."""
    csv = tmp_path / "c.csv"
    code, _, err = cli(capsys, "campaign", "--num-configurations", "0", "--output-csv", csv)
    one_line_error(code, err, "--num-configurations", "integer ≥ 1")
    (tmp_path / "zero.yaml").write_text("num_configurations: 0\n")
    code, _, err = cli(capsys, "campaign", "--scenario", tmp_path / "zero.yaml",
                       "--output-csv", csv)
    one_line_error(code, err, "zero.yaml", "num_configurations")
    (tmp_path / "two.yaml").write_text(
        "seed: 4\nnum_configurations: 2\nnum_validation: 1\nsamples_per_pose: 2\n"
        "move_time_s: 1.0\ndwell_time_s: 1.0\nmax_joint_speed_deg_s: 120\ntruth_samples: 5\n")
    code, out, err = cli(capsys, "campaign", "--scenario", tmp_path / "two.yaml", "--output-csv",
                         csv, "--json")
    assert code == 3 and "rank_deficient" in out and "nothing written" in err
    assert sorted(os.listdir(tmp_path)) == ["two.yaml", "zero.yaml"]


def test_examples_never_overwrites(tmp_path, capsys):
    code, _, err = cli(capsys, "examples", tmp_path / "ex")
    assert code == 0, err
    setup = tmp_path / "ex" / "setups" / "paper-experiment.yaml"
    setup.write_text(setup.read_text() + "# my edit\n")
    code, _, err = cli(capsys, "examples", tmp_path / "ex")
    one_line_error(code, err, "exists; examples never overwrites")
    assert setup.read_text().endswith("# my edit\n")


def test_write_files_leaves_no_temporary_file_on_interrupt(tmp_path, monkeypatch):
    def interrupted(fd):
        raise KeyboardInterrupt
    monkeypatch.setattr(files.os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        files.write_files({tmp_path / "a.txt": "a", tmp_path / "b.txt": "b"})
    assert os.listdir(tmp_path) == []
    np.testing.assert_equal(files.TEMP_PREFIX + "XXXXXXXX" + files.TEMP_SUFFIX,
                            ".drake-calib-XXXXXXXX.tmp")   # the pattern the README names
