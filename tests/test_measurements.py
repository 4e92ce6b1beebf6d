"""Measurement CSV reader/writer: the study's files, round trips, every input error, unit checks."""
from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from drake_calib.errors import InputError
from drake_calib.io.measurements import Measurements, read_measurements, write_measurements
from drake_calib.model.geometry import chain_from_dh
from drake_calib.model.dh import load_dh
from drake_calib.model.poses import euler_to_matrix, make_pose
from drake_calib.paths import data_dir, robot_file

PAPER = ["paper_simulation_calibration.csv", "paper_experiment_calibration.csv"]
EXPERIMENT = data_dir() / "paper_experiment_calibration.csv"


@pytest.fixture(scope="module")
def ur10():
    return chain_from_dh(load_dh(robot_file("ur10")))


def _base_lines(n_rows: int = 6) -> list[str]:
    """The experiment file's 2 comment lines, header (line 3) and first rows (lines 4..)."""
    return EXPERIMENT.read_text().splitlines()[:3 + n_rows]


def _write(tmp_path: Path, lines: list[str], name: str = "meas.csv") -> Path:
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def _set(lines: list[str], line: int, column: str, value: str) -> list[str]:
    """Replace the value of ``column`` in the 1-based file ``line``."""
    lines = list(lines)
    c = lines[2].split(",").index(column)
    fields = lines[line - 1].split(",")
    fields[c] = value
    lines[line - 1] = ",".join(fields)
    return lines


def _header(lines: list[str], old: str, new: str) -> list[str]:
    lines = list(lines)
    lines[2] = ",".join(new if f == old else f for f in lines[2].split(","))
    return lines


def _raises(path: Path, *needles: str, **kwargs) -> str:
    with pytest.raises(InputError) as info:
        read_measurements(path, **kwargs)
    msg = str(info.value)
    for needle in (path.name, *needles):
        assert needle in msg, f"{needle!r} not in {msg!r}"
    return msg


@pytest.mark.parametrize("name", PAPER)
def test_paper_files(name, ur10):
    m = read_measurements(data_dir() / name, geometry=ur10)
    assert len(m) == 30 and m.q.shape == (30, 6) and m.X_MR.shape == (30, 4, 4)
    assert m.pose_ids.tolist() == list(range(1, 31)) and m.dropped == ()
    first = (data_dir() / name).read_text().splitlines()[3].split(",")
    v = np.array(first[1:], float)
    np.testing.assert_allclose(m.q[0], np.radians(v[:6]), atol=1e-15)
    np.testing.assert_allclose(m.X_MR[0, :3, 3], v[6:9] * 1e-3, atol=1e-15)
    np.testing.assert_allclose(m.X_MR[0, :3, :3], euler_to_matrix(np.radians(v[9:]), "XYZ"),
                               atol=1e-15)
    assert m.source.endswith(name)


def test_other_euler_sequence_is_scipy_order():
    m = read_measurements(EXPERIMENT, euler="ZYX")
    v = np.array(EXPERIMENT.read_text().splitlines()[3].split(",")[10:], float)
    np.testing.assert_allclose(m.X_MR[0, :3, :3],
                               Rotation.from_euler("ZYX", v, degrees=True).as_matrix(), atol=1e-14)


def test_subset_and_len():
    m = read_measurements(EXPERIMENT)
    s = m.subset([4, 0, 2])
    assert len(s) == 3 and s.pose_ids.tolist() == [5, 1, 3]
    np.testing.assert_array_equal(s.X_MR[1], m.X_MR[0])
    assert len(m.subset(m.pose_ids % 2 == 0)) == 15


def test_writer_comment_matches_data_files(tmp_path):
    out = tmp_path / "out.csv"
    write_measurements(out, read_measurements(EXPERIMENT), comment="first\nsecond")
    written, original = out.read_text().splitlines(), EXPERIMENT.read_text().splitlines()
    assert written[:2] == ["# first", "# second"]
    assert written[2:4] == original[1:3]  # convention line and header identical
    assert not [p for p in os.listdir(tmp_path) if p != "out.csv"]


_unit = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def _measurements(draw):
    N, n = draw(st.integers(1, 5)), draw(st.integers(1, 7))
    q = np.array(draw(st.lists(st.floats(-6.0, 6.0), min_size=N * n, max_size=N * n))).reshape(N, n)
    p = np.array(draw(st.lists(st.floats(-5.0, 5.0), min_size=3 * N, max_size=3 * N))).reshape(N, 3)
    quats = []
    for _ in range(N):
        wxyz = np.array(draw(st.lists(_unit, min_size=4, max_size=4)))
        quats.append(wxyz if np.linalg.norm(wxyz) > 0.1 else np.array([1.0, 0, 0, 0]))
    R = Rotation.from_quat(np.array(quats)[:, [1, 2, 3, 0]]).as_matrix()
    ids = draw(st.lists(st.integers(-10**6, 10**6), min_size=N, max_size=N, unique=True))
    return Measurements(np.array(ids, dtype=np.int64), q, make_pose(R, p), "<drawn>")


@pytest.mark.filterwarnings("ignore:Gimbal lock")
@settings(max_examples=60, deadline=None)
@given(meas=_measurements(), euler=st.sampled_from(["XYZ", "xyz", "ZYX", None]),
       angle_unit=st.sampled_from(["deg", "rad"]), length_unit=st.sampled_from(["mm", "m"]))
def test_round_trip(meas, euler, angle_unit, length_unit):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "rt.csv"
        write_measurements(path, meas, euler=euler, angle_unit=angle_unit,
                           length_unit=length_unit, comment="round trip")
        back = read_measurements(path, euler=euler or "XYZ", allow_duplicate_configurations=True)
    np.testing.assert_array_equal(back.pose_ids, meas.pose_ids)
    np.testing.assert_allclose(back.q, meas.q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(back.X_MR, meas.X_MR, rtol=0, atol=1e-9)


# Each case: (edit of the base lines, substrings the message must hold besides the file name).
_CASES = {
    "missing column": (lambda L: [",".join(l.split(",")[:-1]) for l in L],
                       ["line 3", "'rz_deg'", "missing column"]),
    "duplicate column": (lambda L: _header(L, "y_mm", "x_mm"), ["line 3", "'x_mm'", "duplicate"]),
    "unknown column": (lambda L: _header(L, "y_mm", "foo"), ["line 3", "'foo'", "unknown column"]),
    "unknown unit": (lambda L: _header(L, "x_mm", "x_cm"), ["line 3", "'x_cm'", "'cm'"]),
    "missing unit": (lambda L: _header(L, "x_mm", "x"), ["line 3", "'x'", "missing unit"]),
    "mixed units": (lambda L: _header(L, "y_mm", "y_m"), ["line 3", "'y_m'", "mixed units"]),
    "euler and quaternion": (lambda L: _header(L, "pose", "qw"), ["line 3", "'qw'", "both"]),
    "joints not contiguous": (lambda L: _header(L, "j3_deg", "j7_deg"), ["line 3", "'j3_deg'"]),
    "non-numeric": (lambda L: _set(L, 5, "x_mm", "abc"), ["line 5", "pose 2", "'x_mm'", "abc"]),
    "empty value": (lambda L: _set(L, 6, "ry_deg", " "), ["line 6", "pose 3", "'ry_deg'", "missing"]),
    "nan": (lambda L: _set(L, 7, "j2_deg", "nan"), ["line 7", "pose 4", "'j2_deg'", "not finite"]),
    "inf": (lambda L: _set(L, 4, "z_mm", "-inf"), ["line 4", "pose 1", "'z_mm'", "not finite"]),
    "bad pose id": (lambda L: _set(L, 5, "pose", "2.5"), ["line 5", "'pose'", "not an integer"]),
    "duplicate pose id": (lambda L: _set(L, 8, "pose", "1"),
                          ["line 8", "pose 1", "'pose'", "line 4"]),
    "too few fields": (lambda L: L[:6] + [L[6].rsplit(",", 2)[0]] + L[7:],
                       ["line 7", "pose 4", "'ry_deg'", "11 fields"]),
    "too many fields": (lambda L: L[:4] + [L[4] + ",1"] + L[5:], ["line 5", "'rz_deg'", "14"]),
    "duplicate configuration": (lambda L: L[:5] + [L[3].replace("1,", "99,", 1)] + L[6:],
                                ["line 6", "pose 99", "'j1_deg'", "line 4"]),
}


@pytest.mark.parametrize("case", sorted(_CASES))
def test_input_errors(case, tmp_path):
    edit, needles = _CASES[case]
    path = _write(tmp_path, edit(_base_lines()))
    before = path.read_bytes()
    _raises(path, *needles)
    assert path.read_bytes() == before  # the input is only read


def test_quaternion_file_errors(tmp_path):
    lines = ["pose,j1_rad,x_m,y_m,z_m,qw,qx,qy,qz", "1,0.1,1,2,3,1,0,0,0", "2,0.2,1,2,3,0.5,0,0,0"]
    _raises(_write(tmp_path, lines), "line 3", "pose 2", "'qw'", "norm 0.5")
    ok = read_measurements(_write(tmp_path, lines[:2] + ["2,0.2,1,2,3,0.0005,0,0,1"]))
    np.testing.assert_allclose(ok.X_MR[1, :3, :3], np.diag([-1.0, -1.0, 1.0]), atol=2e-3)
    _raises(_write(tmp_path, lines[:1] + ["1,0.1,1,2,3,1,0,0"]), "line 2", "'qz'")
    _raises(_write(tmp_path, ["pose,j1_rad,x_m,y_m,z_m,qw,qx,qy", "1,0,1,2,3,1,0,0"]),
            "line 1", "'qz'", "missing column")


def test_row_count_and_table_mismatch(tmp_path, ur10):
    path = _write(tmp_path, _base_lines(0))
    _raises(path, "0 valid configurations")
    _raises(_write(tmp_path, _base_lines(6)), "6 valid configurations", "at least 10", min_rows=10)
    _raises(_write(tmp_path, ["# only a comment"]), "no header")
    few = _write(tmp_path, ["pose,j1_deg,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg", "1,10,1,2,3,0,0,0"])
    _raises(few, "line 1", "'j1_deg'", "1 joint columns", geometry=ur10)
    _raises(tmp_path / "absent.csv", "cannot read")


def test_drop_invalid(tmp_path):
    lines = _set(_set(_base_lines(), 5, "x_mm", "nan"), 7, "rz_deg", "")
    path = _write(tmp_path, lines)
    m = read_measurements(path, drop_invalid=True)
    assert len(m) == 4 and m.pose_ids.tolist() == [1, 3, 5, 6]
    assert [row for row, _ in m.dropped] == [5, 7]
    assert "'x_mm'" in m.dropped[0][1] and "pose 2" in m.dropped[0][1]
    assert "'rz_deg'" in m.dropped[1][1] and "missing" in m.dropped[1][1]
    # structural errors are never dropped
    _raises(_write(tmp_path, lines[:4] + [lines[4] + ",1"] + lines[5:]), "line 5",
            drop_invalid=True)


def test_duplicate_configurations_allowed(tmp_path):
    lines = _base_lines()
    path = _write(tmp_path, lines[:5] + [lines[3].replace("1,", "99,", 1)] + lines[6:])
    assert len(read_measurements(path, allow_duplicate_configurations=True)) == 6


def _converted(tmp_path, joints_scale=1.0, pos_scale=1.0, joint_hdr="deg", pos_hdr="mm"):
    """The experiment file with joints/positions rescaled but the header naming other units."""
    lines = EXPERIMENT.read_text().splitlines()
    header = [f"{f[:-4]}_{joint_hdr}" if f.startswith("j") else
              f"{f[:-3]}_{pos_hdr}" if f.endswith("_mm") else f for f in lines[2].split(",")]
    out = lines[:2] + [",".join(header)]
    for line in lines[3:]:
        v = line.split(",")
        v[1:7] = [f"{float(x) * joints_scale:.10g}" for x in v[1:7]]
        v[7:10] = [f"{float(x) * pos_scale:.10g}" for x in v[7:10]]
        out.append(",".join(v))
    return _write(tmp_path, out, "converted.csv")


def test_radians_in_degree_columns(tmp_path, ur10):
    path = _converted(tmp_path, joints_scale=math.pi / 180)
    before = path.read_bytes()
    _raises(path, "looks like radians", "line ", "pose ", "'j", geometry=ur10)
    assert path.read_bytes() == before
    assert len(read_measurements(path)) == 30  # without a table no plausibility checks
    rad = read_measurements(_converted(tmp_path, math.pi / 180, joint_hdr="rad"), geometry=ur10)
    np.testing.assert_allclose(rad.q, read_measurements(EXPERIMENT).q, atol=1e-9)


def test_metres_in_mm_and_mm_in_metre_columns(tmp_path, ur10):
    _raises(_converted(tmp_path, pos_scale=1e-3), "looks like metres", "'x_mm'", "line ",
            geometry=ur10)
    _raises(_converted(tmp_path, pos_hdr="m"), "looks like millimetres", "line 4", "pose 1",
            "'x_m'", geometry=ur10)
    m = read_measurements(_converted(tmp_path, pos_scale=1e-3, pos_hdr="m"), geometry=ur10)
    np.testing.assert_allclose(m.X_MR, read_measurements(EXPERIMENT).X_MR, atol=1e-12)


def test_joint_limits(tmp_path, ur10):
    path = _write(tmp_path, _set(_base_lines(), 6, "j4_deg", "-400"))
    _raises(path, "line 6", "pose 3", "'j4_deg'", "outside the limits", geometry=ur10)
    assert len(read_measurements(path)) == 6


def test_writer_failures_leave_no_file(tmp_path, monkeypatch):
    good = read_measurements(EXPERIMENT)
    bad_q = good.q.copy()
    bad_q[3, 2] = np.nan
    out = tmp_path / "new.csv"
    with pytest.raises(InputError, match="pose 4"):
        write_measurements(out, Measurements(good.pose_ids, bad_q, good.X_MR))
    X = good.X_MR.copy()
    X[0, :3, :3] *= 2.0
    with pytest.raises(InputError, match="rotation"):
        write_measurements(out, Measurements(good.pose_ids, good.q, X))
    with pytest.raises(InputError, match="unique integer"):
        write_measurements(out, Measurements(np.ones(30, int), good.q, good.X_MR))
    with pytest.raises(InputError):
        write_measurements(out, good, length_unit="cm")
    assert os.listdir(tmp_path) == []
    # a failure while moving into place keeps the old file and removes the temporary one
    write_measurements(out, good.subset([0]))
    before = out.read_bytes()

    def fail(*_):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(InputError, match="disk full; nothing written"):
        write_measurements(out, good)
    assert out.read_bytes() == before and os.listdir(tmp_path) == ["new.csv"]


# ----------------------------------------------------------------------------------------------
# Every plausibility threshold from both sides: a real, valid file just inside is accepted, one
# just outside refused (the module docstring states each threshold).
_JOINTS_WIDE = np.array([[10.0, -20.0, 30.0, -40.0, 50.0, -60.0]]) + np.arange(6)[:, None]
_EUL_WIDE = np.array([[15.0, -25.0, 35.0]]) + np.arange(6)[:, None]
_POS_MM = np.array([[1000.0, 200.0, 300.0]]) + 10.0 * np.arange(6)[:, None]


def _pose_file(tmp_path, q=_JOINTS_WIDE, p=_POS_MM, eul=_EUL_WIDE, units=("deg", "mm", "deg"),
               name="near.csv", comments=()):
    ju, pu, eu = units
    n = q.shape[1]
    head = ",".join(["pose", *[f"j{i + 1}_{ju}" for i in range(n)],
                     *[f"{c}_{pu}" for c in "xyz"], *[f"r{c}_{eu}" for c in "xyz"]])
    rows = [",".join([str(k + 1), *[f"{v:.10g}" for v in (*q[k], *p[k], *eul[k])]])
            for k in range(len(q))]
    return _write(tmp_path, [*comments, head, *rows], name)


def _small(rows=6, top=1.0):
    """rows × 6 (or 3) values within ±1 whose largest |value| is ``top`` (row 1, first column)."""
    v = np.linspace(-0.9, 0.9, rows)[:, None] * np.linspace(0.5, 1.0, 6)[None]
    v[0, 0] = top
    return v


@pytest.mark.parametrize("top, refused", [(2 * math.pi - 1e-3, True), (2 * math.pi + 0.02, False),
                                          (-(2 * math.pi - 1e-3), True)])
def test_radians_in_degree_joint_columns_threshold_is_2pi(tmp_path, ur10, top, refused):
    path = _pose_file(tmp_path, q=_small(top=top))
    if refused:
        _raises(path, "looks like radians", "line 2", "pose 1", "'j1_deg'", geometry=ur10)
    else:
        assert read_measurements(path, geometry=ur10).q[0, 0] == pytest.approx(math.radians(top))


@pytest.mark.parametrize("rows, refused", [(4, False), (5, True)])
def test_radians_in_degree_columns_needs_five_rows(tmp_path, ur10, rows, refused):
    path = _pose_file(tmp_path, q=_small(rows), p=_POS_MM[:rows], eul=_EUL_WIDE[:rows])
    if refused:
        _raises(path, "looks like radians", geometry=ur10)
    else:
        assert len(read_measurements(path, geometry=ur10)) == rows
    eul = _small(rows)[:, :3]
    path = _pose_file(tmp_path, p=_POS_MM[:rows], q=_JOINTS_WIDE[:rows], eul=eul, name="e.csv")
    if refused:
        _raises(path, "looks like radians", "Euler", geometry=ur10)
    else:
        assert len(read_measurements(path, geometry=ur10)) == rows


@pytest.mark.parametrize("top, refused", [(2 * math.pi - 1e-3, True), (2 * math.pi + 0.02, False)])
def test_radians_in_degree_euler_columns_threshold_is_2pi(tmp_path, ur10, top, refused):
    path = _pose_file(tmp_path, eul=_small(top=top)[:, :3])
    if refused:
        _raises(path, "looks like radians in a _deg column", "'rx_deg'", "line 2",
                geometry=ur10)
    else:
        assert len(read_measurements(path, geometry=ur10)) == 6


@pytest.mark.parametrize("top, refused", [(2 * math.pi - 1e-6, False), (2 * math.pi + 1e-6, True),
                                          (-(2 * math.pi + 1e-6), True)])
def test_degrees_in_radian_euler_columns_threshold_is_2pi(tmp_path, ur10, top, refused):
    eul = np.radians(_EUL_WIDE)
    eul[2, 1] = top
    path = _pose_file(tmp_path, eul=eul, units=("deg", "mm", "rad"))
    if refused:
        _raises(path, "looks like degrees in a _rad column", "line 4", "pose 3", "'ry_rad'",
                geometry=ur10)
    else:
        assert len(read_measurements(path, geometry=ur10)) == 6


@pytest.mark.parametrize("largest_mm, refused", [(9.99, True), (10.01, False)])
def test_metres_in_mm_columns_threshold_is_10_mm(tmp_path, ur10, largest_mm, refused):
    p = np.full((6, 3), 1.0) + 0.1 * np.arange(6)[:, None]     # all within 10 mm of the origin
    p[3] = [largest_mm, 0.0, 0.0]
    path = _pose_file(tmp_path, p=p)
    if refused:
        _raises(path, "looks like metres", "line 5", "pose 4", "'x_mm'", geometry=ur10)
    else:
        assert len(read_measurements(path, geometry=ur10)) == 6


def _scaled(geometry, factor):
    """The chain with every link offset scaled (its reach scales with it)."""
    def scale(X):
        X = X.copy()
        X[:3, 3] *= factor
        return X
    import dataclasses
    return dataclasses.replace(geometry, joints=tuple(dataclasses.replace(j, X_PJ=scale(j.X_PJ))
                                                      for j in geometry.joints),
                               X_LF=scale(geometry.X_LF))


@pytest.mark.parametrize("reach, refused", [(0.29, False), (0.31, True)])
def test_metres_in_mm_check_applies_to_robots_reaching_at_least_300_mm(tmp_path, ur10, reach,
                                                                        refused):
    small = _scaled(ur10, reach / ur10.reach)
    assert small.reach == pytest.approx(reach)
    path = _pose_file(tmp_path, p=np.full((6, 3), 2.0) + 0.1 * np.arange(6)[:, None])
    if refused:
        _raises(path, "looks like metres", geometry=small)
    else:
        assert len(read_measurements(path, geometry=small)) == 6


@pytest.mark.parametrize("coordinate_m, refused", [(99.9, False), (100.1, True), (-100.1, True)])
def test_millimetres_in_metre_columns_threshold_is_100_m(tmp_path, ur10, coordinate_m, refused):
    p = _POS_MM / 1000.0
    p[4, 2] = coordinate_m
    path = _pose_file(tmp_path, p=p, units=("deg", "m", "deg"))
    if refused:
        _raises(path, "looks like millimetres", "line 6", "pose 5", "'z_m'", geometry=ur10)
    else:
        assert read_measurements(path, geometry=ur10).X_MR[4, 2, 3] == pytest.approx(coordinate_m)


@pytest.mark.parametrize("value, refused", [(360.0, False), (-360.0, False), (360.001, True),
                                            (-360.001, True)])
def test_joint_limit_from_both_sides(tmp_path, ur10, value, refused):
    q = _JOINTS_WIDE.copy()
    q[1, 3] = value                                   # the UR10's limits are ±360°
    path = _pose_file(tmp_path, q=q)
    if refused:
        _raises(path, "line 3", "pose 2", "'j4_deg'", f"j4 (", f"value {value:.6g} deg outside "
                "the limits [-360, 360] of 'ur10'", geometry=ur10)
    else:
        assert read_measurements(path, geometry=ur10).q[1, 3] == pytest.approx(math.radians(value))


@pytest.mark.parametrize("norm, refused", [(1.0009, False), (0.9991, False), (1.0011, True),
                                           (0.9989, True)])
def test_quaternion_norm_tolerance_from_both_sides(tmp_path, norm, refused):
    q = np.array([0.5, 0.5, 0.5, 0.5]) * norm            # a 120° turn about (1, 1, 1)
    lines = ["pose,j1_rad,x_m,y_m,z_m,qw,qx,qy,qz",
             "1,0.1,1,2,3," + ",".join(f"{v:.10g}" for v in q)]
    path = _write(tmp_path, lines)
    if refused:
        _raises(path, "line 2", "pose 1", "'qw'", f"norm {norm:.6g}, not 1")
    else:
        R = read_measurements(path).X_MR[0, :3, :3]      # normalised: x → y → z → x
        np.testing.assert_allclose(R, [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-12)


@pytest.mark.parametrize("column, inside, outside", [
    ("j1_rad", "999.9", "1000.1"),       # SANITY_LIMITS (SI): joints 1e3 rad
    ("x_m", "99999", "100001"),          # positions 1e5 m
    ("rx_rad", "-999.9", "-1000.1"),     # Euler angles 1e3 rad
])
def test_sanity_limits_from_both_sides(tmp_path, column, inside, outside):
    head = "pose,j1_rad,x_m,y_m,z_m,rx_rad,ry_rad,rz_rad"
    c = head.split(",").index(column)

    def row(v):
        f = "1,0.5,1,2,3,0.1,0.2,0.3".split(",")
        f[c] = v
        return ",".join(f)
    assert len(read_measurements(_write(tmp_path, [head, row(inside)]))) == 1
    _raises(_write(tmp_path, [head, row(outside)]), "line 2", "pose 1", repr(column),
            "implausible value")


def test_an_indented_comment_is_skipped_and_lines_still_counted(tmp_path):
    lines = _base_lines(3)
    lines.insert(4, "   # an indented comment between rows")
    lines.insert(5, "\t# and one after a tab")
    m = read_measurements(_write(tmp_path, lines))
    assert m.pose_ids.tolist() == [1, 2, 3]
    path = _write(tmp_path, _set(lines, 7, "x_mm", "abc"))       # pose 2, now on line 7
    _raises(path, "line 7", "pose 2", "'x_mm'")
    # a '#' that does not start the line is data (a bad number), not a comment
    _raises(_write(tmp_path, lines[:4] + ["1 # not a comment" + lines[3][1:]] + lines[4:]),
            "line 5", "'pose'", "not an integer")


def test_a_gap_in_the_joint_columns_is_refused_naming_the_missing_column(tmp_path):
    path = _write(tmp_path, _header(_base_lines(), "j3_deg", "j7_deg"))
    _raises(path, "line 3", "'j3_deg'", "missing column", "j1..j6")
    lines = ["pose,j1_deg,j2_deg,j4_deg,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg",
             "1,1,2,4,1,2,3,10,20,30"]
    _raises(_write(tmp_path, lines), "line 1", "'j3_deg'", "missing column", "j1..j3")


def test_a_missing_j1_is_refused(tmp_path):
    lines = ["pose,j2_deg,j3_deg,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg", "1,2,3,1,2,3,10,20,30"]
    _raises(_write(tmp_path, lines), "line 1", "'j1_deg'", "missing column")
    _raises(_write(tmp_path, ["pose,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg", "1,1,2,3,10,20,30"]),
            "line 1", "'j1_deg'", "missing column")


def test_cell_and_line_length_limits_from_both_sides(tmp_path):
    from drake_calib.io.measurements import MAX_CELL, split_csv_rows
    assert MAX_CELL == 1000
    ok = "0" * 999 + "1"                                      # 1000 characters: a valid 1
    assert split_csv_rows("f", f"a,{ok}\n")[0][1][1] == ok
    with pytest.raises(InputError, match="field 2 has 1001 characters"):
        split_csv_rows("f", f"a,0{ok}\n")
    wide = ",".join(["1"] * 32000)                            # 63 999 characters in one line
    assert len(split_csv_rows("f", wide + "1")[0][1]) == 32000     # 64 000: the limit
    with pytest.raises(InputError, match="64001 characters in one line"):
        split_csv_rows("f", wide + ",1")


def test_row_count_limit_from_both_sides():
    from drake_calib.io.measurements import MAX_ROWS, split_csv_rows
    assert MAX_ROWS == 1_000_000
    text = "h\n" + "1\n" * MAX_ROWS                            # a header and 10⁶ data rows
    assert len(split_csv_rows("f", text)) == MAX_ROWS + 1
    with pytest.raises(InputError, match="more than 1000000 data rows"):
        split_csv_rows("f", text + "1\n")


@pytest.mark.parametrize("text, value", [("-491.67", -491.67), ("1e-3", 1e-3), (".5", 0.5),
                                         ("5.", 5.0), ("+2E+2", 200.0), (" 7 ", 7.0)])
def test_parse_number_accepts_strict_decimals(text, value):
    from drake_calib.io.measurements import parse_number
    assert parse_number(text) == value


@pytest.mark.parametrize("text, reason", [("", "missing value"), ("  ", "missing value"),
                                          ("-49_1.67", "not a number"), ("0x10", "not a number"),
                                          ("infinity", "not finite"), ("-NaN", "not finite"),
                                          ("1e999", "overflows"), ("1e", "not a number")])
def test_parse_number_refuses_the_rest(text, reason):
    from drake_calib.io.measurements import parse_number
    with pytest.raises(ValueError, match=reason):
        parse_number(text)


@pytest.mark.parametrize("pid, ok", [("9" * 18, True), ("-" + "9" * 18, True), ("9" * 19, False)])
def test_pose_id_has_at_most_18_digits(tmp_path, pid, ok):
    path = _write(tmp_path, ["pose,j1_rad,x_m,y_m,z_m,rx_rad,ry_rad,rz_rad",
                             f"{pid},0.5,1,2,3,0.1,0.2,0.3"])
    if ok:
        assert read_measurements(path).pose_ids.tolist() == [int(pid)]
    else:
        _raises(path, "line 2", "'pose'", "pose id out of range")


# ----------------------------------------------------------------------------------------------
# Every error message in full (the format of the module docstring: file, line, pose, column,
# reason), and position files: targets grouped by pose, unseen targets NaN.
_H = "pose,j1_deg,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg"
_R = "1,10,1,2,3,10,20,30"
_P = "pose,target,j1_deg,x_mm,y_mm,z_mm"
_MESSAGE_CASES = {
 "missing unit": ["pose,j1,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg", _R],
 "unknown joint unit": ["pose,j1_cm,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg", _R],
 "unknown pos unit": ["pose,j1_deg,x_cm,y_mm,z_mm,rx_deg,ry_deg,rz_deg", _R],
 "unknown eul unit": ["pose,j1_deg,x_mm,y_mm,z_mm,rx_mm,ry_deg,rz_deg", _R],
 "unknown column": ["pose,j1_deg,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,w", _R + ",1"],
 "duplicate": ["pose,j1_deg,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,x_m", _R + ",1"],
 "mixed": ["pose,j1_deg,x_mm,y_m,z_mm,rx_deg,ry_deg,rz_deg", _R],
 "both": ["pose,j1_deg,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,qw", _R + ",1"],
 "target in pose file": ["pose,target,j1_deg,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg", "1,A,10,1,2,3,10,20,30"],
 "missing x": ["pose,j1_deg,y_mm,z_mm,rx_deg,ry_deg,rz_deg", "1,10,2,3,10,20,30"],
 "missing rz": ["pose,j1_deg,x_mm,y_mm,z_mm,rx_deg,ry_deg", "1,10,1,2,3,10,20"],
 "missing pose": ["j1_deg,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg", "10,1,2,3,10,20,30"],
 "missing qx": ["pose,j1_deg,x_mm,y_mm,z_mm,qw,qy,qz", "1,10,1,2,3,1,0,0"],
 "too few": [_H, "1,10,1,2,3,10"],
 "too many": [_H, _R + ",5"],
 "pose missing": [_H, ",10,1,2,3,10,20,30"],
 "pose range": [_H, "1234567890123456789,10,1,2,3,10,20,30"],
 "pose not int": [_H, "x1,10,1,2,3,10,20,30"],
 "implausible": [_H, "1,10,1,2,3,10,20,60000000"],
 "few rows": [_H],
 "missing target name": [_P, "1,,10,1,2,3"],
 "unknown target": [_P, "1,A,10,1,2,3", "1,C,10,1,2,3"],
 "joints differ": [_P, "1,A,10,1,2,3", "1,B,11,1,2,3"],
 "twice": [_P, "1,A,10,1,2,3", "1,A,10,1,2,3"],
 "quat norm": ["pose,j1_deg,x_mm,y_mm,z_mm,qw,qx,qy,qz", "1,10,1,2,3,2,0,0,0"],
 "duplicate pose": [_H, _R, "1,11,1,2,3,10,20,30"],
 "same config": [_H, _R, "2,10,1,2,3,10,20,31"],
}

_MESSAGES = dict([
    ('missing unit', "F: line 1 (header), column 'j1': missing unit suffix (expected _deg or _rad (revolute), _mm or _m (prismatic))"),
    ('unknown joint unit', "F: line 1 (header), column 'j1_cm': unknown unit suffix 'cm' (expected _deg or _rad (revolute), _mm or _m (prismatic))"),
    ('unknown pos unit', "F: line 1 (header), column 'x_cm': unknown unit suffix 'cm' (expected _mm or _m)"),
    ('unknown eul unit', "F: line 1 (header), column 'rx_mm': unknown unit suffix 'mm' (expected _deg or _rad)"),
    ('unknown column', "F: line 1 (header), column 'w': unknown column (expected pose, target, j<k>_deg|rad|mm|m, x/y/z_mm|m, rx/ry/rz_deg|rad or qw/qx/qy/qz)"),
    ('duplicate', "F: line 1 (header), column 'x_m': duplicate column (also 'x_mm')"),
    ('mixed', "F: line 1 (header), column 'y_m': mixed units ('x_mm' and 'y_m') in one group"),
    ('both', "F: line 1 (header), column 'qw': both Euler (rx, ry, rz) and quaternion (qw, qx, qy, qz) columns; use one"),
    ('target in pose file', "F: line 1 (header), column 'target': a target column belongs to a position file (pose,target,j…,x_mm,y_mm,z_mm); this one has orientation columns"),
    ('missing x', "F: line 1 (header), column 'x_mm': missing column"),
    ('missing rz', "F: line 1 (header), column 'rz_deg': missing column"),
    ('missing pose', "F: line 1 (header), column 'pose': missing column"),
    ('missing qx', "F: line 1 (header), column 'qx': missing column"),
    ('too few', "F: line 2 (pose 1), column 'ry_deg': 6 fields but the header has 8 (missing from this column on)"),
    ('too many', "F: line 2 (pose 1), column 'rz_deg': 9 fields but the header has 8 (extra fields after this column)"),
    ('pose missing', "F: line 2, column 'pose': missing value (--drop-invalid drops such rows and reports them)"),
    ('pose range', "F: line 2, column 'pose': pose id out of range: '1234567890123456789' (--drop-invalid drops such rows and reports them)"),
    ('pose not int', "F: line 2, column 'pose': not an integer: 'x1' (--drop-invalid drops such rows and reports them)"),
    ('implausible', "F: line 2 (pose 1), column 'rz_deg': implausible value 6e+07 (|value| must stay within 57295.8) (--drop-invalid drops such rows and reports them)"),
    ('few rows', 'F: 0 valid configurations, at least 1 needed'),
    ('missing target name', "F: line 2 (pose 1), column 'target': missing target name (--drop-invalid drops such rows and reports them)"),
    ('unknown target', "F: line 3 (pose 1), column 'target': unknown target 'C' (the set-up's targets: A, B)"),
    ('joints differ', "F: line 3 (pose 1), column 'j1_deg': the joints differ from the same pose's row on line 2; every target row of a pose must hold the configuration the pose was measured at"),
    ('twice', "F: line 3 (pose 1), column 'target': target 'A' measured twice for this pose (also line 2)"),
    ('quat norm', "F: line 2 (pose 1), column 'qw': quaternion (qw, qx, qy, qz) has norm 2, not 1"),
    ('duplicate pose', "F: line 3 (pose 1), column 'pose': duplicate pose id (also line 2)"),
    ('same config', "F: line 3 (pose 2), columns 'j1_deg'..'j1_deg': same joint configuration as line 2 (pose 1)"),
])


@pytest.mark.parametrize("case", sorted(_MESSAGE_CASES))
def test_every_error_message_in_full(tmp_path, case):
    path = _write(tmp_path, _MESSAGE_CASES[case], "F.csv")
    with pytest.raises(InputError) as info:
        read_measurements(path, targets=("A", "B") if case == "unknown target" else None)
    assert str(info.value).replace(str(path), "F") == _MESSAGES[case]


def test_position_file_groups_targets_by_pose_with_nan_where_unseen(tmp_path):
    path = _write(tmp_path, [_P, "7,B,10,1,2,3", "7,A,10,4,5,6", "3,A,20,7,8,9",
                             "5,B,30,1000,0,0"])
    m = read_measurements(path)
    assert m.kind == "position" and m.targets == ("B", "A")          # in order of appearance
    assert m.pose_ids.tolist() == [7, 3, 5]
    np.testing.assert_allclose(np.degrees(m.q[:, 0]), [10, 20, 30])
    nan = np.nan
    np.testing.assert_allclose(m.p_M * 1e3, [[[1, 2, 3], [4, 5, 6]], [[nan, nan, nan], [7, 8, 9]],
                                             [[1000, 0, 0], [nan, nan, nan]]])
    assert m.problem_data().keys() == {"p_meas"} and m.positions() is m.p_M
    given = read_measurements(path, targets=("A", "B", "C"))          # the set-up's order
    assert given.targets == ("A", "B", "C") and np.isnan(given.p_M[:, 2]).all()
    np.testing.assert_allclose(given.p_M[0, 0] * 1e3, [4, 5, 6])
    sub = m.subset([2, 0])
    assert sub.pose_ids.tolist() == [5, 7] and sub.X_MR is None and sub.targets == ("B", "A")
    np.testing.assert_allclose(sub.p_M[1], m.p_M[0])


def test_position_file_without_target_column(tmp_path):
    path = _write(tmp_path, ["pose,j1_deg,x_mm,y_mm,z_mm", "1,10,1,2,3", "2,20,4,5,6"])
    m = read_measurements(path)
    assert m.targets == ("target",) and m.p_M.shape == (2, 1, 3)
    assert read_measurements(path, targets=("smr",)).targets == ("smr",)
    with pytest.raises(InputError) as info:
        read_measurements(path, targets=("A", "B"))
    assert str(info.value) == (f"{path}: no target column, but the set-up has 2 targets (A, B); "
                               "add a target column naming them")


def test_pose_file_helpers_return_the_pose_data():
    X = np.broadcast_to(np.eye(4), (2, 4, 4)).copy()
    X[:, :3, 3] = [[1, 2, 3], [4, 5, 6]]
    m = Measurements(np.array([4, 9]), np.zeros((2, 1)), X)
    assert m.kind == "pose" and list(m.problem_data()) == ["X_meas"]
    assert m.problem_data()["X_meas"] is X
    np.testing.assert_allclose(m.positions(), [[[1, 2, 3]], [[4, 5, 6]]])
    sub = m.subset(np.array([False, True]))
    assert sub.pose_ids.tolist() == [9] and sub.p_M is None and sub.X_MR.shape == (1, 4, 4)
    np.testing.assert_allclose(sub.X_MR[0], X[1])


@pytest.mark.parametrize("p_mm, refused", [(9.99, True), (10.01, False)])
def test_metres_in_mm_check_on_position_files_ignores_unseen_targets(tmp_path, ur10, p_mm,
                                                                      refused):
    rows = [f"{k + 1},{'A' if k % 2 else 'B'},{10 + k},-20,30,-40,50,-60,{1 + 0.1 * k},1,1"
            for k in range(6)]
    rows[3] = rows[3].rsplit(",", 3)[0] + f",{p_mm},0,0"
    path = _write(tmp_path, ["pose,target,j1_deg,j2_deg,j3_deg,j4_deg,j5_deg,j6_deg,x_mm,y_mm,z_mm",
                             *rows])
    if refused:
        _raises(path, "looks like metres", "line 5", "pose 4", "'x_mm'", geometry=ur10,
                targets=("A", "B"))
    else:
        m = read_measurements(path, geometry=ur10, targets=("A", "B"))
        assert np.isnan(m.p_M).sum() == 18                             # 6 poses × 1 unseen × 3
