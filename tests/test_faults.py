"""Fault injection through the command line: each fault ends in a clear error and a non-zero exit
or in a recovery that reports what it rejected; inputs never change, no partial output exists."""
import hashlib
import json

import numpy as np
import pytest

from drake_calib.cli import main
from drake_calib.paths import data_dir

EXP = data_dir() / "paper_experiment_calibration.csv"


def lines():
    return EXP.read_text().splitlines()


def write(tmp_path, rows, name="meas.csv"):
    p = tmp_path / name
    p.write_text("\n".join(rows) + "\n")
    return p, hashlib.sha256(p.read_bytes()).hexdigest()


def calibrate(tmp_path, path, *extra):
    out = tmp_path / "model.yaml"
    code = main(["calibrate", str(path), "--setup", "paper-experiment", "-o", str(out), "--json", *extra])
    return code, out


def unchanged(path, digest):
    return hashlib.sha256(path.read_bytes()).hexdigest() == digest


def no_partial(tmp_path):
    return not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_dropped_row_still_calibrates(tmp_path, capsys):
    rows = lines()
    path, digest = write(tmp_path, rows[:10] + rows[11:])
    code, out = calibrate(tmp_path, path)
    res = json.loads(capsys.readouterr().out)
    assert code == 0 and out.exists() and res["residuals"]["poses"] == 29
    assert unchanged(path, digest)


def test_swapped_row_order_is_detected(tmp_path, capsys):
    """Joints of rows 8 and 9 paired with each other's poses: both rows are flagged."""
    rows = lines()
    head, data = rows[:3], rows[3:]
    a, b = data[7].split(","), data[8].split(",")
    data[7] = ",".join(a[:7] + b[7:])
    data[8] = ",".join(b[:7] + a[7:])
    path, digest = write(tmp_path, head + data)
    code, _ = calibrate(tmp_path, path)
    res = json.loads(capsys.readouterr().out)
    assert code == 0 and {8, 9} <= set(res["residuals"]["outlier_rows"])
    code, _ = calibrate(tmp_path, path, "--loss", "reject")
    res_r = json.loads(capsys.readouterr().out)
    assert code == 0 and res_r["residuals"]["rms_position_mm"] < 0.5 * res["residuals"]["rms_position_mm"]
    assert unchanged(path, digest) and no_partial(tmp_path)


@pytest.mark.parametrize("offset_mm", [5.0, 50.0])
def test_corrupted_markers_rejected_by_robust_loss(tmp_path, capsys, offset_mm):
    rows = lines()
    head, data = rows[:3], rows[3:]
    for k in (4, 20):  # 2 of 30 poses ≈ 5 %
        f = data[k].split(",")
        f[7] = f"{float(f[7]) + offset_mm:.2f}"
        data[k] = ",".join(f)
    path, digest = write(tmp_path, head + data)
    code, _ = calibrate(tmp_path, path, "--loss", "reject")
    out = capsys.readouterr()
    res = json.loads(out.out)
    assert code == 0 and res["residuals"]["outlier_rows"] == [5, 21]
    assert "down-weighted" in out.err and res["residuals"]["rms_position_mm"] < 0.5
    assert unchanged(path, digest)


def test_iteration_cap_is_a_failure(tmp_path, capsys):
    setup = tmp_path / "setup.yaml"
    setup.write_text((data_dir().parent / "setups" / "paper-experiment.yaml").read_text()
                     + "  max_iterations: 1\n")
    out = tmp_path / "model.yaml"
    code = main(["calibrate", str(EXP), "--setup", str(setup), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 3 and "max_iterations" in err and not out.exists() and no_partial(tmp_path)
    code = main(["calibrate", str(EXP), "--setup", str(setup), "-o", str(out), "--allow-unconverged"])
    assert code == 0 and out.exists()


def test_tracker_in_metres_and_joints_in_radians(tmp_path, capsys):
    rows = lines()
    metres = rows[:3] + [",".join(v if not 7 <= i <= 9 else f"{float(v) / 1000:.6f}"
                                  for i, v in enumerate(r.split(","))) for r in rows[3:]]
    path, digest = write(tmp_path, metres)
    code, out = calibrate(tmp_path, path)
    assert code == 2 and "metres" in capsys.readouterr().err and not out.exists()
    rad = rows[:3] + [",".join(v if not 1 <= i <= 6 else f"{np.radians(float(v)):.6f}"
                               for i, v in enumerate(r.split(","))) for r in rows[3:]]
    path, digest = write(tmp_path, rad, "rad.csv")
    code, out = calibrate(tmp_path, path)
    assert code == 2 and "radians" in capsys.readouterr().err and not out.exists()
    assert unchanged(path, digest)
