"""Hostile inputs through the command line (issue 12, "No traceback, ever" and "No bad input
accepted"): every one ends in exactly one stderr line naming the file and what is wrong, exit 2,
nothing written — or, for plausibility problems, a warning with the right answer still computed.
Thresholds are tested from both sides with real or realistic files."""
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from drake_calib import files
from drake_calib.cli import main
from drake_calib.io import measurements as measurements_module
from drake_calib.paths import data_dir, setups_dir
from conftest import cli

EXP = data_dir() / "paper_experiment_calibration.csv"
SIM = data_dir() / "paper_simulation_calibration.csv"
EXP_SETUP = (setups_dir() / "paper-experiment.yaml").read_text()


def one_line_error(code, err, *words, exit_code=2):
    lines = err.strip().splitlines()
    assert code == exit_code, err
    assert len(lines) == 1 and lines[0].startswith("drake-calib"), err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def exp_rows():
    return EXP.read_text().splitlines()


def write_csv(path, rows):
    path.write_text("\n".join(rows) + "\n")
    return path


def set_cell(rows, data_row, column, value):
    """The experiment's rows with one cell replaced (data_row 0 = pose 1)."""
    out = list(rows)
    k = 3 + data_row
    fields = out[k].split(",")
    fields[column] = value
    out[k] = ",".join(fields)
    return out


def calibrate(capsys, tmp_path, csv, setup="paper-experiment", *extra):
    out = tmp_path / "model.yaml"
    code, stdout, err = cli(capsys, "calibrate", csv, "--setup", setup, "-o", out, *extra)
    return code, stdout, err, out


# ----------------------------------------------------------------------------- YAML set-ups
BOMB = ("a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(
    f"{n}: &{n} [{', '.join([f'*{p}'] * 9)}]\n" for p, n in zip("abcdef", "bcdefg")))

SETUPS = {
    "syntax error": ("robot: [ur10\n", ["line 2", "not valid YAML"]),
    "unknown tag": ("robot: !!python/object:os.system ur10\n", ["line 1", "python/object",
                                                               "nothing was executed"]),
    "undefined alias": ("robot: *nowhere\n", ["line 1", "undefined alias"]),
    "alias bomb": (BOMB, ["aliases expand to more than"]),
    "recursive alias": ("a: &a [1, *a]\n", ["refers to the node that contains it"]),
    "duplicate key": ("robot: ur10\nrobot: ur5\n", ["line 2", "key 'robot' given twice",
                                                   "first on line 1"]),
    "nested duplicate key": (EXP_SETUP + "  sigma_angle_deg: 0.5\n",
                             ["key 'sigma_angle_deg' given twice"]),
    "marker: 5": ("robot: ur10\nmarker: 5\n", ["line 2", "marker: expected a mapping"]),
    "string for a number": ("robot: ur10\nestimation: {sigma_angle_deg: abc}\n",
                            ["estimation.sigma_angle_deg: expected a number or one of auto, auto-per-axis, got 'abc'"]),
    "unknown field": ("robot: ur10\nestimaton: {}\n", ["unknown field 'estimaton'"]),
    "empty file": ("", ["empty"]),
    "tiny sigma": ("robot: ur10\nestimation: {sigma_position_mm: 1e-300}\n",
                   ["estimation.sigma_position_mm", "≥ 1e-06"]),
    "huge sigma": ("robot: ur10\nestimation: {sigma_angle_deg: 1e30}\n",
                   ["estimation.sigma_angle_deg"]),
    "compliance joint 7": ("robot: ur10\nterms: [!Compliance {joints: [7]}]\n",
                           ["Compliance", "joint 7", "1..6", "joint1"]),
    "compliance joint 0": ("robot: ur10\nterms: [!Compliance {joints: [0]}]\n",
                           ["Compliance", "joint 0"]),
    "compliance joint -1": ("robot: ur10\nterms: [!Compliance {joints: [-1]}]\n",
                            ["Compliance", "joint -1"]),
    "harmonic joint 99": ("robot: ur10\nterms: [!Harmonics {joints: [99]}]\n",
                          ["Harmonics", "joint 99"]),
    "old compliance key": ("robot: ur10\nestimation: {compliance_joints: [2]}\n",
                           ["estimation.compliance_joints moved", "!Compliance"]),
    "unknown term": ("robot: ur10\nterms: [!Gravity {}]\n", ["!Gravity", "not allowed"]),
    "untagged term": ("robot: ur10\nterms: [{joints: [2]}]\n", ["terms[0]", "tag"]),
    "bound -1": ("robot: ur10\nestimation: {bound: -1}\n", ["estimation.bound", "≥ 0"]),
    "bound nan": ("robot: ur10\nestimation: {bound: .nan}\n", ["estimation.bound", "nan"]),
    "max_iterations 0": ("robot: ur10\nestimation: {max_iterations: 0}\n",
                         ["estimation.max_iterations", "≥ 1"]),
    "payload nan": ("robot: ur10\nestimation: {payload_kg: .nan}\n", ["estimation.payload_kg"]),
    "payload -50": ("robot: ur10\nestimation: {payload_kg: -50}\n", ["estimation.payload_kg"]),
    "loss_threshold -1": ("robot: ur10\nestimation: {loss: huber, loss_threshold: -1}\n",
                          ["estimation.loss_threshold"]),
    "every parameter fixed": ("robot: ur10\nestimation:\n  fixed: [" + ", ".join(
        [f"{g}_{c}" for g in ("base", "marker") for c in ("x", "y", "z", "alpha", "beta", "gamma")]
        + [f"{p}{i}" for i in range(6) for p in ("alpha", "a")]
        + [f"{p}{i}" for i in range(1, 7) for p in ("d", "theta")]) + "]\n",
        ["every one of the 36 parameters is fixed"]),
    "translation 1e308": ("robot: ur10\nmarker: {translation_mm: [1e308, 0, 0]}\n",
                          ["marker.translation_mm"]),
    "robot /dev/zero": ("robot: /dev/zero\n", ["/dev/zero", "not a regular file"]),
    "huge pose id": ("robot: ur10\nbase: {from_measurements: {method: single_pose, "
                     "pose: 99999999999999999999999}}\n", ["base.from_measurements.pose"]),
}


@pytest.mark.parametrize("case", sorted(SETUPS))
def test_bad_setup_is_one_line(tmp_path, capsys, case):
    text, words = SETUPS[case]
    setup = tmp_path / "s.yaml"
    setup.write_text(text)
    code, _, err, out = calibrate(capsys, tmp_path, EXP, setup)
    one_line_error(code, err, "s.yaml" if "dev/zero" not in case else "/dev/zero", *words)
    assert not out.exists()


def test_setup_that_is_not_utf8_or_a_file(tmp_path, capsys):
    setup = tmp_path / "s.yaml"
    setup.write_bytes(b"\xffrobot: ur10\n")
    code, _, err, _ = calibrate(capsys, tmp_path, EXP, setup)
    one_line_error(code, err, "s.yaml", "not UTF-8")
    code, _, err, _ = calibrate(capsys, tmp_path, EXP, "/dev/zero")
    one_line_error(code, err, "/dev/zero", "not a regular file")


def test_a_duplicate_robot_key_was_a_silent_ur5_fit(tmp_path, capsys):
    """The same set-up without the duplicate is fine: the refusal is about the key, not ur5."""
    setup = tmp_path / "s.yaml"
    setup.write_text(EXP_SETUP + "robot: ur5\n")
    code, _, err, _ = calibrate(capsys, tmp_path, EXP, setup)
    one_line_error(code, err, "key 'robot' given twice")
    setup.write_text(EXP_SETUP)
    code, _, err, out = calibrate(capsys, tmp_path, EXP, setup)
    assert code == 0 and out.exists(), err


def test_scenarios_get_the_same_yaml_checks(tmp_path, capsys):
    bad = tmp_path / "scenario.yaml"
    bad.write_text("seed: 1\nseed: 2\n")
    for command in ("campaign", "insertion"):
        code, _, err = cli(capsys, command, "--scenario", bad)
        one_line_error(code, err, "scenario.yaml", "key 'seed' given twice")
    code, _, err = cli(capsys, "campaign", "--scenario", tmp_path / "missing.yaml")
    one_line_error(code, err, "missing.yaml", "No such file")
    bad.write_text("num_configurations: lots\n")
    code, _, err = cli(capsys, "campaign", "--scenario", bad)
    one_line_error(code, err, "num_configurations: expected an integer, got 'lots'")
    code, _, err = cli(capsys, "insertion", "--holes", "H11", "ZZ99")
    one_line_error(code, err, "--holes", "'ZZ99' is not a hole")


# ----------------------------------------------------------------------------- measurement CSVs
def _radians(rows, columns):
    return rows[:3] + [",".join(f"{math.radians(float(v)):.6f}" if i in columns else v
                                for i, v in enumerate(r.split(","))) for r in rows[3:]]


CSVS = {
    "pose id of 24 digits": (lambda r: set_cell(r, 0, 0, "1" + "0" * 23),
                             ["line 4", "pose id out of range"]),
    "cell over 131072 characters": (lambda r: set_cell(r, 0, 7, "1" * 140_000),
                                    ["line 4", "characters in one line"]),
    "1e308": (lambda r: set_cell(r, 0, 7, "1e308"), ["line 4", "x_mm", "implausible value"]),
    "-49_1.67": (lambda r: set_cell(r, 0, 7, "-49_1.67"), ["line 4", "x_mm",
                                                           "not a number: '-49_1.67'"]),
    "infinity": (lambda r: set_cell(r, 0, 8, "infinity"), ["y_mm", "not finite"]),
    "0x10": (lambda r: set_cell(r, 0, 8, "0x10"), ["y_mm", "not a number"]),
    "radians in _deg Euler columns": (lambda r: _radians(r, (10, 11, 12)),
                                      ["looks like radians in a _deg column", "rx_rad"]),
    "degrees in _rad Euler columns": (
        lambda r: [x.replace("rx_deg", "rx_rad").replace("ry_deg", "ry_rad")
                   .replace("rz_deg", "rz_rad") for x in r], ["looks like degrees in a _rad"]),
    "not UTF-8": (None, ["not UTF-8"]),
}


@pytest.mark.parametrize("case", sorted(CSVS))
def test_bad_measurements_are_one_line(tmp_path, capsys, case):
    transform, words = CSVS[case]
    csv = tmp_path / "m.csv"
    if transform is None:
        csv.write_bytes(b"\xff\xfe" + EXP.read_bytes())
    else:
        write_csv(csv, transform(exp_rows()))
    code, _, err, out = calibrate(capsys, tmp_path, csv)
    one_line_error(code, err, "m.csv", *words)
    assert not out.exists()


def test_the_drop_invalid_hint_names_the_flag(tmp_path, capsys):
    csv = write_csv(tmp_path / "m.csv", set_cell(exp_rows(), 2, 7, "nan"))
    code, _, err, _ = calibrate(capsys, tmp_path, csv)
    one_line_error(code, err, "line 6", "--drop-invalid")
    assert "pass drop_invalid" not in err and "(--drop-invalid drops" in err


def _euler_file(tmp_path, name, scale):
    """A realistic file whose orientations stay within a few degrees of one another: the
    experiment's robot moving its shoulder and elbow with the wrist compensating (q2 + q3 + q4
    constant), measured by a tracker whose frame M has pose 1's orientation. ``scale``
    multiplies the Euler angles as written, to bring the largest to a chosen value."""
    from drake_calib.io.measurements import Measurements, write_measurements
    from drake_calib.io.setup import load_setup
    from drake_calib.model.poses import matrix_to_euler, make_pose
    from drake_calib.pipeline import nominal_model
    setup = load_setup("paper-experiment")
    model = nominal_model(setup)
    rng = np.random.default_rng(7)
    q2 = rng.uniform(-100, -50, 12)
    q3 = rng.uniform(60, 120, 12)
    q = np.radians(np.column_stack([rng.uniform(-155, -145, 12), q2, q3, -170 - q2 - q3,
                                    rng.uniform(-94, -86, 12), rng.uniform(-4, 4, 12)]))
    X = model.poses(q)
    R0 = X[0, :3, :3]
    X = make_pose(R0.T @ X[:, :3, :3], X[:, :3, 3] + [0, 0, 3.0])   # M: rotated, 3 m away
    e = matrix_to_euler(X[:, :3, :3], "XYZ")
    from drake_calib.model.poses import euler_to_matrix
    X = make_pose(euler_to_matrix(e * scale, "XYZ"), X[:, :3, 3])
    path = tmp_path / name
    write_measurements(path, Measurements(np.arange(1, 13), q, X), euler="XYZ")
    return path, np.degrees(np.abs(e * scale)).max()


def test_radians_in_deg_euler_threshold_from_both_sides(tmp_path, capsys):
    """A valid degree file whose angles reach just above 2π (6.28) is accepted; the same file
    with every angle just below it is read as radians and refused."""
    largest = _euler_file(tmp_path, "probe.csv", 1.0)[1]
    above, top = _euler_file(tmp_path, "above.csv", 7.0 / largest)
    below, low = _euler_file(tmp_path, "below.csv", 6.2 / largest)
    assert 6.9 < top < 7.1 and 6.1 < low < 6.3
    code, _, err = cli(capsys, "identifiability", above, "--setup", "paper-experiment")
    assert code == 0 and "radians" not in err, err
    code, _, err = cli(capsys, "identifiability", below, "--setup", "paper-experiment")
    one_line_error(code, err, "below.csv", "looks like radians in a _deg column")


def test_degrees_in_rad_euler_threshold_from_both_sides(tmp_path, capsys):
    """Unwrapped angles up to 2π in a _rad file are valid; beyond 2π they are degrees."""
    rows = _radians(exp_rows(), (10, 11, 12))
    rows = [r.replace("rx_deg", "rx_rad").replace("ry_deg", "ry_rad").replace("rz_deg", "rz_rad")
            for r in rows]
    unwrapped = rows[:3] + [",".join(f"{float(v) + 2 * math.pi:.6f}" if i == 10 and float(v) < 0
                                     else v for i, v in enumerate(r.split(","))) for r in rows[3:]]
    ok = write_csv(tmp_path / "ok.csv", unwrapped)
    code, _, err, _ = calibrate(capsys, tmp_path, ok, "paper-experiment", "--json")
    assert code == 0, err
    reference = write_csv(tmp_path / "ref.csv", exp_rows())
    code, stdout, _, _ = calibrate(capsys, tmp_path, reference, "paper-experiment", "--json")
    code_ok, stdout_ok, _, _ = calibrate(capsys, tmp_path, ok, "paper-experiment", "--json")
    import json
    a, b = json.loads(stdout)["residuals"], json.loads(stdout_ok)["residuals"]
    assert abs(a["rms_position_mm"] - b["rms_position_mm"]) < 1e-3   # the same rotations
    beyond = write_csv(tmp_path / "beyond.csv", set_cell(unwrapped, 0, 10, f"{2 * math.pi + 0.01:.6f}"))
    code, _, err, _ = calibrate(capsys, tmp_path, beyond)
    one_line_error(code, err, "beyond.csv", "line 4", "looks like degrees in a _rad column")


def test_size_limits(tmp_path, capsys, monkeypatch):
    csv = write_csv(tmp_path / "m.csv", exp_rows())
    monkeypatch.setattr(files, "MAX_INPUT_BYTES", 2000)   # the DH file (1.2 kB) passes
    code, _, err, _ = calibrate(capsys, tmp_path, csv)
    one_line_error(code, err, "m.csv", "larger than")
    monkeypatch.undo()
    monkeypatch.setattr(measurements_module, "MAX_ROWS", 10)
    code, _, err, _ = calibrate(capsys, tmp_path, csv)
    one_line_error(code, err, "m.csv", "more than 10 data rows")
    monkeypatch.undo()
    for path in ("/dev/zero", tmp_path):
        code, _, err, _ = calibrate(capsys, tmp_path, path)
        one_line_error(code, err, str(path))


# ----------------------------------------------------------------------------- model files
def _model_case(model, case):
    """(text of a model file damaged as ``case`` says, words its error must contain)."""
    import copy

    import yaml
    text = model.read_text()

    def edit(fn):
        d = copy.deepcopy(yaml.safe_load(text))
        fn(d)
        return yaml.safe_dump(d)

    def set_e(v):
        return lambda: edit(lambda d: d["exact"]["e"].__setitem__(0, v))

    def set_xmb(v):
        return lambda: edit(lambda d: d["exact"]["X_MB"][0].__setitem__(3, v))
    cases = {
        "truncated": (lambda: text[: len(text) // 2], ["not valid YAML"]),
        "string in exact.e": (lambda: edit(lambda d: d["exact"]["e"].__setitem__(3, "abc")),
                              ["exact.e", "numbers only"]),
        "short exact.table row": (lambda: edit(lambda d: d["exact"]["geometry"]["table"].__setitem__(
            "a", d["exact"]["geometry"]["table"]["a"][:3])), ["exact.geometry.table.a", "shape"]),
        "exact: [1, 2]": (lambda: edit(lambda d: d.__setitem__("exact", [1, 2])),
                          ["exact", "expected a mapping"]),
        "NaN in exact.e": (set_e(float("nan")), ["exact.e", "non-finite"]),
        "inf in exact.e": (set_e(float("inf")), ["exact.e", "non-finite"]),
        "1e308 in exact.e": (set_e(1e308), ["exact.e", "beyond"]),
        "NaN in X_MB": (set_xmb(float("nan")), ["exact.X_MB", "non-finite"]),
        "1e308 in X_MB": (set_xmb(1e308), ["exact.X_MB", "beyond"]),
        "negative covariance": (lambda: edit(lambda d: d["exact"]["covariance"][0].__setitem__(
            0, -1.0)), ["exact.covariance", "positive semi-definite"]),
        "NaN covariance": (lambda: edit(lambda d: d["exact"]["covariance"][1].__setitem__(
            1, float("nan"))), ["exact.covariance", "non-finite"]),
        "non-rigid X_ER": (lambda: edit(lambda d: d["exact"]["tool"]["X_ER"][0].__setitem__(0, 2.0)),
                           ["exact.tool.X_ER", "orthonormal"]),
        "truncated status": (lambda: edit(lambda d: d["exact"].__setitem__(
            "status", d["exact"]["status"][:10])), ["exact.status", "36 entries"]),
        "alias bomb": (lambda: text + BOMB, ["aliases expand"]),
        "duplicate key": (lambda: text + "format: drake-calib model 1\n",
                          ["key 'format' given twice"]),
        "python tag": (lambda: text.replace("format: drake-calib model 2",
                                            "format: !!python/object/apply:os.system [echo hi]"),
                       ["python/object"]),
    }
    make, words = cases[case]
    return make(), words


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "model.yaml"
    assert main(["calibrate", str(EXP), "--setup", "paper-experiment", "-o", str(path)]) == 0
    return path


MODEL_CASES = ["truncated", "string in exact.e", "short exact.table row", "exact: [1, 2]",
               "NaN in exact.e", "inf in exact.e", "1e308 in exact.e", "NaN in X_MB",
               "1e308 in X_MB", "negative covariance", "NaN covariance", "non-rigid X_ER",
               "truncated status", "alias bomb", "duplicate key", "python tag"]


@pytest.mark.parametrize("case", MODEL_CASES)
def test_bad_model_file_is_refused_on_load(tmp_path, capsys, model_file, case):
    text, words = _model_case(model_file, case)
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    for argv in (["evaluate", bad, EXP], ["export", bad, "--frames", tmp_path / "f.yaml"],
                 ["report", bad, EXP, "-o", tmp_path / "rep"],
                 ["compensate", bad, EXP, "-o", tmp_path / "j.csv"]):
        code, _, err = cli(capsys, *argv)
        one_line_error(code, err, "bad.yaml", *words)
    assert sorted(os.listdir(tmp_path)) == ["bad.yaml"]
    bad.write_bytes(b"\xff" + model_file.read_bytes())
    code, _, err = cli(capsys, "evaluate", bad, EXP)
    one_line_error(code, err, "not UTF-8")


# ----------------------------------------------------------------------------- flags
@pytest.mark.parametrize("argv, words", [
    (["--max-correction-deg", "nan"], ["--max-correction-deg", "finite number > 0", "'nan'"]),
    (["--max-correction-deg", "-1"], ["--max-correction-deg"]),
    (["--max-position-std-mm", "nan"], ["--max-position-std-mm", "finite number > 0"]),
    (["--max-position-std-mm", "inf"], ["--max-position-std-mm"]),
    (["--euler", "XXZ"], ["--euler", "not valid"]),
])
def test_flags_that_would_switch_a_safety_check_off_are_refused(tmp_path, capsys, model_file,
                                                                argv, words):
    t = tmp_path / "t.csv"
    t.write_text("target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\nA,700,-150,600,180,0,0\n")
    code, _, err = cli(capsys, "compensate", model_file, t, "-o", tmp_path / "j.csv", *argv)
    one_line_error(code, err, *words)
    assert not (tmp_path / "j.csv").exists()


def test_crossval_on_too_few_poses_and_too_many_folds(tmp_path, capsys):
    few = write_csv(tmp_path / "few.csv", exp_rows()[:6])
    code, _, err = cli(capsys, "crossval", few, "--setup", "paper-experiment")
    one_line_error(code, err, "few.csv", "3 poses", "at least 6")
    code, _, err = cli(capsys, "crossval", EXP, "--setup", "paper-experiment", "--k", "100")
    one_line_error(code, err, "--k 100", "more folds than the 30 poses")


# ----------------------------------------------------------------------------- plausibility
def test_too_few_residual_degrees_of_freedom_warn_from_both_sides(tmp_path, capsys):
    """9 poses leave 54 − 28 = 26 residual degrees of freedom (< 30: warned), 10 leave 32."""
    for n, warned in ((5, True), (9, True), (10, False), (30, False)):
        csv = write_csv(tmp_path / f"p{n}.csv", exp_rows()[:3 + n])
        code, _, err, out = calibrate(capsys, tmp_path, csv)
        assert code == 0 and out.exists(), err
        assert ("residual degrees of freedom" in err) == warned, (n, err)


def test_another_robots_data_warns_and_own_data_does_not(tmp_path, capsys, model_file):
    code, _, err = cli(capsys, "evaluate", model_file, EXP)
    assert code == 0 and "warning" not in err
    code, out, err = cli(capsys, "evaluate", model_file, SIM, "--json")
    assert code == 0 and "misses these measurements by a median" in err
    import json
    assert json.loads(out)["nominal"]["position_mm"]["mean"] > 1000   # metres: the warning's case
    ur5 = tmp_path / "ur5.yaml"
    ur5.write_text(EXP_SETUP.replace("robot: ur10", "robot: ur5"))
    code, _, err, _ = calibrate(capsys, tmp_path, EXP, ur5)
    assert "misses these measurements by a median" in err


def _rotated_tracker(tmp_path, margin_deg):
    """The experiment's data seen from a tracker frame turned so that the pose closest to gimbal
    lock lies ``margin_deg`` from it (every pose turned alike: the same calibration problem)."""
    from drake_calib.io.measurements import Measurements, read_measurements, write_measurements
    from drake_calib.model.poses import euler_to_matrix, make_pose
    from drake_calib.pipeline import gimbal_margin_deg
    m = read_measurements(EXP)
    for k in range(len(m)):                       # a pivot pose that ends up the closest one
        R = euler_to_matrix(np.radians([20.0, 90.0 - margin_deg, 30.0]), "XYZ") @ m.X_MR[k, :3, :3].T
        turned = Measurements(m.pose_ids, m.q, make_pose(R, [0.0, 0.0, 0.0]) @ m.X_MR, "x")
        if abs(gimbal_margin_deg(turned, "XYZ")[0] - margin_deg) < 1e-6:
            break
    path = tmp_path / f"lock{margin_deg}.csv"
    write_measurements(path, turned, euler="XYZ")
    return path


def test_euler_residual_near_gimbal_lock_falls_back_to_log(tmp_path, capsys):
    import json
    euler_setup = tmp_path / "euler.yaml"
    euler_setup.write_text(EXP_SETUP.replace("rotation_residual: log", "rotation_residual: euler"))
    code, out, _, _ = calibrate(capsys, tmp_path, EXP, "paper-experiment", "--json")
    reference = json.loads(out)["residuals"]["rms_position_mm"]       # log residual, unrotated
    near = _rotated_tracker(tmp_path, 0.5)
    code, out, err, _ = calibrate(capsys, tmp_path, near, euler_setup, "--json")
    assert code == 0 and "gimbal lock" in err and "rotation_residual: log" in err
    assert abs(json.loads(out)["residuals"]["rms_position_mm"] - reference) < 1e-3
    for margin, falls_back in ((4.9, True), (5.1, False), (8.0, False)):   # the 5° threshold
        path = _rotated_tracker(tmp_path, margin)
        code, out, err, _ = calibrate(capsys, tmp_path, path, euler_setup, "--json")
        assert code == 0 and ("gimbal lock" in err) == falls_back, (margin, err)


# ----------------------------------------------------------------------------- crashes
def test_an_internal_error_is_one_line_and_debug_shows_the_traceback(capsys, monkeypatch,
                                                                    model_file):
    import drake_calib.evaluation

    def broken(*args, **kwargs):
        raise ZeroDivisionError("simulated bug")
    monkeypatch.setattr(drake_calib.evaluation, "evaluate", broken)
    code, _, err = cli(capsys, "evaluate", model_file, EXP)
    one_line_error(code, err, "internal error: ZeroDivisionError: simulated bug", "--debug",
                   exit_code=1)
    for argv in (["--debug", "evaluate", model_file, EXP], ["evaluate", model_file, EXP, "--debug"]):
        code, _, err = cli(capsys, *argv)
        assert code == 1 and "Traceback" in err and "ZeroDivisionError" in err


def test_ctrl_c_exits_130_with_one_line(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "drake_calib.cli", "crossval", str(SIM),
                             "--setup", "paper-simulation", "--nested"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            # a terminal's Ctrl-C, even when this runner ignores SIGINT (mutmut)
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    line = proc.stderr.readline()                 # the first progress line: it is computing
    assert "cross-validating" in line, line
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]      # what swallowed the interrupt, if one did
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == "drake-calib: interrupted (Ctrl-C)"
