"""What a newcomer hit on a fresh clone (issue 12, items 1–13), each checked against something
independent of the code under test: the measured data, the README, the installed packages."""
import argparse
import importlib.metadata
import importlib.util
import json
import re

import numpy as np
import pytest
import yaml

from drake_calib.cli import build_parser, main
from drake_calib.paths import data_dir, project_root, setups_dir
from conftest import cli

EXP = data_dir() / "paper_experiment_calibration.csv"
SIM = data_dir() / "paper_simulation_calibration.csv"
ROOT = project_root()


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "model.yaml"
    assert main(["calibrate", str(EXP), "--setup", "paper-experiment", "-o", str(path)]) == 0
    return path


# 1 ------------------------------------------------------------------------------------------
def test_evaluate_and_report_use_the_model_files_euler_convention(tmp_path, capsys, model_file):
    """The experiment rewritten in extrinsic xyz angles, calibrated with data.euler: xyz: evaluate
    (and report) without --euler give the same geodesic errors as the original, and the per-axis
    errors of the xyz file equal the xyz-convention errors of the original data."""
    from drake_calib.io.measurements import read_measurements, write_measurements
    meas = read_measurements(EXP)
    xyz_csv = tmp_path / "xyz.csv"
    write_measurements(xyz_csv, meas, euler="xyz")
    setup = tmp_path / "xyz.yaml"
    setup.write_text((setups_dir() / "paper-experiment.yaml").read_text()
                     .replace("euler: XYZ", "euler: xyz"))
    model = tmp_path / "xyz-model.yaml"
    assert cli(capsys, "calibrate", xyz_csv, "--setup", setup, "-o", model)[0] == 0
    assert yaml.safe_load(model.read_text())["data"] == {"euler": "xyz", "measurement": "pose"}
    code, out, err = cli(capsys, "evaluate", model, xyz_csv, "--json")
    xyz = json.loads(out)
    assert code == 0 and "warning" not in err
    from drake_calib.evaluation import evaluate
    from drake_calib.io.model_file import load_model
    reference = evaluate(load_model(model_file), meas, "xyz")     # the original, xyz differences
    np.testing.assert_allclose(xyz["calibrated"]["mean_abs"], reference["calibrated"]["mean_abs"],
                               atol=1e-5)
    code, out, _ = cli(capsys, "evaluate", model_file, EXP, "--json")
    # geodesic: convention-free. The two fits differ slightly (the Euler residual's second-order
    # terms depend on the convention): 2.5e-6 deg measured in the max; a wrong convention gives degrees
    assert json.loads(out)["calibrated"]["angle_deg"] == pytest.approx(
        xyz["calibrated"]["angle_deg"], abs=2e-5)
    assert xyz["calibrated"]["angle_deg"]["mean"] < 0.2
    # read in the wrong convention, the angles are ~90° off and the command says so
    code, out, err = cli(capsys, "evaluate", model, xyz_csv, "--json", "--euler", "XYZ")
    assert json.loads(out)["nominal"]["angle_deg"]["mean"] > 10 and "Euler convention" in err
    code, _, err = cli(capsys, "report", model, xyz_csv, "-o", tmp_path / "rep")
    assert code == 0, err
    assert "extrinsic x-y-z" in (tmp_path / "rep" / "summary.md").read_text()


# 2 ------------------------------------------------------------------------------------------
def _one_json_document(out: str):
    doc = json.loads(out)             # strict: the whole of stdout, NaN refused below
    assert "NaN" not in out and "Infinity" not in out
    return doc


def test_json_means_stdout_is_one_json_document(tmp_path, capsys, model_file):
    commands = [
        ["calibrate", EXP, "--setup", "paper-experiment", "-o", tmp_path / "m.yaml", "--json"],
        ["evaluate", model_file, EXP, "--json"],
        ["identifiability", EXP, "--setup", "paper-experiment", "--json"],
        ["crossval", SIM, "--setup", "paper-simulation", "--k", "3", "--candidates", "geometric",
         "--json"],
        ["insertion", "--json"],
    ]
    for argv in commands:
        code, out, _ = cli(capsys, *argv)
        assert code == 0
        _one_json_document(out)


def test_paper_reproductions_print_only_json_with_json(tmp_path, capsys, monkeypatch):
    from drake_calib import report
    from drake_calib.reproduction import paper_experiment

    monkeypatch.setattr(paper_experiment, "candidate_section", lambda *a, **k: ["(skipped)"])
    monkeypatch.setattr(report, "render_report",
                        lambda *a, **k: {name: b"" for name in report.FILES})
    code, out, err = cli(capsys, "paper-experiment", "-o", tmp_path / "pe", "--json")
    assert code == 0, err
    doc = _one_json_document(out)
    assert set(doc) >= {"runs", "leave_one_out"} and "# The study" not in out
    assert (tmp_path / "pe" / "summary.md").read_text().startswith("# The study's experiment")
    code, out, _ = cli(capsys, "paper-experiment", "-o", tmp_path / "pe2")
    assert code == 0 and out.startswith("# The study's experiment")


# 3 ------------------------------------------------------------------------------------------
def test_compensation_default_accepts_the_experiments_own_robot(tmp_path, capsys, model_file):
    """Measured claim in the README: the nominal flange poses of the 30 experiment configurations
    as targets need corrections up to 1.09° (median 0.78°); the 2° default refuses none."""
    from drake_calib.io.measurements import read_measurements
    from drake_calib.model.dh import forward_kinematics
    from drake_calib.model.poses import matrix_to_euler
    from drake_calib.tasks.compensation import DEFAULT_MAX_CORRECTION_DEG
    meas = read_measurements(EXP)
    from drake_calib.io.model_file import load_model
    table = load_model(model_file).model.geometry.dh
    X = np.array([forward_kinematics(table, q) for q in meas.q])
    rpy = np.degrees(matrix_to_euler(X[:, :3, :3], "XYZ"))
    rows = ["target,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg," + ",".join(f"j{i}_deg" for i in range(1, 7))]
    rows += [f"T{k + 1}," + ",".join(f"{v:.9f}" for v in (*X[k, :3, 3] * 1e3, *rpy[k],
                                                          *np.degrees(meas.q[k])))
             for k in range(len(meas))]
    targets = tmp_path / "targets.csv"
    targets.write_text("\n".join(rows) + "\n")
    out = tmp_path / "joints.csv"
    code, _, err = cli(capsys, "compensate", model_file, targets, "-o", out)
    assert code == 0, err
    corr = np.loadtxt(out, delimiter=",", comments="#", skiprows=2,
                      usecols=range(13, 19), ndmin=2)
    worst = np.abs(corr).max(axis=1)
    assert len(worst) == 30 and 1.0 < worst.max() < 1.2 and 0.7 < np.median(worst) < 0.85
    assert worst.max() < DEFAULT_MAX_CORRECTION_DEG
    code, _, err = cli(capsys, "compensate", model_file, targets, "-o", out,
                       "--max-correction-deg", "1")
    assert code == 2 and err.count("refused") == int(np.sum(worst > 1.0)) == 3
    # the command line's default is the library's
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    flag = next(a for a in sub.choices["compensate"]._actions
                if "--max-correction-deg" in a.option_strings)
    assert flag.default == DEFAULT_MAX_CORRECTION_DEG


# 4 ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("setup, csv", [("paper-experiment", EXP), ("paper-simulation", SIM)])
def test_the_setups_tracker_sees_the_measured_markers(setup, csv):
    """Every pose the study's tracker actually measured is visible to the set-up's tracker view
    (markers at z ≈ −3 m in M for the experiment), and none to a tracker looking along +z."""
    from drake_calib.io.measurements import read_measurements
    from drake_calib.io.setup import load_setup
    from drake_calib.cli_sim import visible_model
    from drake_calib.pipeline import nominal_model
    from drake_calib.systems.tracker import visible as marker_visible
    s = load_setup(setup)
    meas = read_measurements(csv)
    stub = nominal_model(s)
    seen_from_camera, config = visible_model(s, stub)
    p_C = (seen_from_camera.X_MB @ meas.X_MR)[:, :3, 3]      # X_CB with B := M here
    assert marker_visible(p_C, config).all()
    assert not marker_visible(meas.X_MR[:, :3, 3], config).any()


@pytest.mark.parametrize("setup", ["paper-experiment-printed-base", "paper-simulation"])
def test_select_poses_visible_works_with_shipped_setups(tmp_path, capsys, setup):
    out = tmp_path / "configs.csv"
    code, _, err = cli(capsys, "select-poses", "--setup", setup, "-n", "8", "--candidates", "60",
                       "--visible", "-o", out)
    assert code == 0, err
    q = np.radians(np.loadtxt(out, delimiter=",", comments="#", skiprows=2, ndmin=2)[:, 1:])
    from drake_calib.cli_sim import visible_model
    from drake_calib.io.setup import load_setup, pose_matrix
    from drake_calib.pipeline import nominal_model
    from drake_calib.systems.tracker import visible as marker_visible
    s = load_setup(setup)
    model = nominal_model(s, X_MB=pose_matrix(s.base, "base"))
    seen, config = visible_model(s, model)
    assert len(q) == 8 and marker_visible(seen.poses(q)[:, :3, 3], config).all()


# 5 ------------------------------------------------------------------------------------------
def test_model_file_records_the_installed_drake_version(model_file):
    versions = yaml.safe_load(model_file.read_text())["versions"]
    assert versions["drake"] == importlib.metadata.version("drake") != "unknown"


# 6 ------------------------------------------------------------------------------------------
def test_help_texts_say_what_the_flags_do(capsys):
    assert main(["paper-experiment", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "nested cross-validation" in text and "Monte Carlo" not in text
    assert main(["paper-simulation", "--help"]) == 0
    assert "Monte Carlo" in capsys.readouterr().out


# 7 ------------------------------------------------------------------------------------------
def test_readme_stands_alone():
    """No pointer outside the clone, and every repository path the README names exists."""
    text = (ROOT / "README.md").read_text()
    assert "../shared" not in text and "/work/" not in text
    named = set(re.findall(r"(?<![\w/.])((?:data|setups|sims|models|benchmarks|tests|drake_calib)"
                           r"/[\w./-]*\w)", text))
    assert len(named) > 10
    generated = {"benchmarks/results.json"}          # written by `make bench`, said so there
    missing = [p for p in sorted(named - generated) if "*" not in p and "NAME" not in p
               and not (ROOT / p).exists()]
    assert not missing, missing


# 8 ------------------------------------------------------------------------------------------
def _script_parser(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "sims" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    parsers = []
    real = argparse.ArgumentParser.parse_args

    def grab(self, args=None, namespace=None):
        parsers.append(self)
        raise SystemExit(0)
    argparse.ArgumentParser.parse_args = grab
    try:
        with pytest.raises(SystemExit):
            module.main([])
    finally:
        argparse.ArgumentParser.parse_args = real
    return parsers[0]


def _all_parsers():
    root = build_parser()
    sub = next(a for a in root._actions if isinstance(a, argparse._SubParsersAction))
    yield "drake-calib", root
    yield from ((f"drake-calib {k}", p) for k, p in sub.choices.items())
    for name in ("calibration_campaign", "insertion", "compliance_check",
                 "pose_selection_campaign", "paper_simulation", "paper_experiment", "few_poses"):
        yield f"sims/{name}.py", _script_parser(name)


def test_every_option_has_help_dashes_and_shown_defaults():
    for name, parser in _all_parsers():
        assert isinstance(parser.formatter_class(prog="x"), argparse.ArgumentDefaultsHelpFormatter), name
        for action in parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._VersionAction,
                                   argparse._SubParsersAction)):
                continue
            assert action.help, (name, action.dest)
            for flag in action.option_strings:
                assert "_" not in flag, (name, flag)


# 9 ------------------------------------------------------------------------------------------
def test_campaign_csv_comes_with_the_setup_that_calibrates_it(tmp_path, capsys):
    scenario = tmp_path / "small.yaml"
    scenario.write_text("seed: 4\nnum_configurations: 6\nnum_validation: 2\nsamples_per_pose: 2\n"
                        "move_time_s: 1.0\ndwell_time_s: 1.0\nmax_joint_speed_deg_s: 120\n"
                        "truth_samples: 10\n")
    csv = tmp_path / "campaign.csv"
    code, out, err = cli(capsys, "campaign", "--scenario", scenario, "--output-csv", csv, "--json")
    assert code == 0, err
    campaign = json.loads(out)
    setup = tmp_path / "campaign.setup.yaml"
    assert setup.exists() and f"wrote {setup}" in err
    code, out, err = cli(capsys, "calibrate", csv, "--setup", setup, "-o", tmp_path / "m.yaml",
                         "--json")
    assert code == 0 and "misses these measurements" not in err, err
    fit = json.loads(out)
    assert fit["solver"]["status"] == "converged"
    assert fit["residuals"]["rms_position_mm"] == pytest.approx(
        campaign["calibration_rms_position_mm"], rel=1e-6)
    code, _, err = cli(capsys, "calibrate", csv, "--setup", "paper-simulation", "-o",
                       tmp_path / "wrong.yaml")
    assert "misses these measurements by a median" in err     # the old trap, now warned


# 10 -----------------------------------------------------------------------------------------
def test_examples_copies_the_shipped_data_and_setups(tmp_path, capsys, monkeypatch):
    code, out, _ = cli(capsys, "examples", "--path")
    assert code == 0 and out.strip() == str(ROOT)
    code, _, err = cli(capsys, "examples", tmp_path / "ex")
    assert code == 0, err
    for sub, src in (("data", data_dir()), ("setups", setups_dir())):
        for f in src.iterdir():
            if f.suffix in (".csv", ".yaml"):
                assert (tmp_path / "ex" / sub / f.name).read_bytes() == f.read_bytes()
    monkeypatch.chdir(tmp_path / "ex")
    code, _, err = cli(capsys, "calibrate", "data/paper_experiment_calibration.csv", "--setup",
                       "setups/paper-experiment.yaml", "-o", "model.yaml")
    assert code == 0, err


# 11 -----------------------------------------------------------------------------------------
class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class _Stream:
    def __init__(self, tty):
        self.tty, self.text = tty, ""

    def isatty(self):
        return self.tty

    def write(self, s):
        self.text += s

    def flush(self):
        pass


def test_progress_reports_long_stretches(monkeypatch):
    from drake_calib import progress
    clock = _Clock()
    monkeypatch.setattr(progress.time, "perf_counter", clock)
    lines = []
    t = progress.Ticker(lines.append, "simulated", 245.0, "s", every=2.0, stream=_Stream(False))
    for k in range(100):
        clock.t = 0.1 * k               # 10 s of wall time, one tick every 0.1 s
        t(2.45 * k)
    assert len(lines) == 4 and lines[0].startswith("simulated: ") and "%" in lines[0]
    bar = _Stream(True)
    t = progress.Ticker(lines.append, "simulated", 10.0, "s", every=0.0, stream=bar)
    clock.t += 1
    t(5.0)
    t.close()
    assert bar.text.startswith("\r[drake-calib] simulated [###") and bar.text.endswith("\n")
    assert len(lines) == 4                      # a terminal gets the bar, not lines


def test_make_demo_does_not_install_silently():
    makefile = (ROOT / "Makefile").read_text()
    install = [line for line in makefile.splitlines() if "pip install" in line and "-e" in line]
    assert install and all("--quiet" not in line and "-q " not in line for line in install)


# 12 -----------------------------------------------------------------------------------------
def test_positions_3d_panels_share_limits_and_show_minus_signs(model_file):
    from drake_calib.io.measurements import read_measurements
    from drake_calib.io.model_file import load_model
    from drake_calib.report import positions_3d_figure
    cal = load_model(model_file)
    meas = read_measurements(EXP)
    fig = positions_3d_figure(cal, meas)
    fig.canvas.draw()
    a, b = fig.axes[:2]
    for get in ("get_xlim", "get_ylim", "get_zlim"):
        assert getattr(a, get)() == getattr(b, get)()
    z = meas.X_MR[:, 2, 3] * 1e3
    lo, hi = a.get_zlim()
    assert lo <= z.min() and z.max() <= hi                     # every marker inside both panels
    labels = [t.get_text() for t in a.zaxis.get_ticklabels() if t.get_text()]
    assert labels and all(t.startswith("\u2212") for t in labels)   # z < 0: minus signs drawn
    assert a.zaxis.labelpad >= 15


def test_insertion_figures_have_titles_axis_labels_and_no_lost_zeros():
    from drake_calib.tasks import insertion as ins
    result = ins.run(scenario=ins.Scenario())
    figs = ins.figure_objects(result)
    for name, fig in figs.items():
        assert fig._suptitle is not None and fig._suptitle.get_text(), name
        for ax in fig.axes:
            assert ax.get_xlabel().startswith("hole") and ax.get_ylabel()
    ax = figs["insertion_misalignment.png"].axes[0]
    heights = [p.get_height() for p in ax.patches]
    assert len(heights) == 48 and min(heights) >= ins.LOG_FLOOR_MM   # H11's 0 is drawn at the floor
    assert ax.get_ylim()[0] < ins.LOG_FLOOR_MM


# 13 -----------------------------------------------------------------------------------------
def test_contact_verdicts_never_mix_with_the_geometric_rule(monkeypatch):
    """With --holes only the simulated holes get (and appear in) contact verdicts; the rule's
    list stays over all 24 holes. A fake simulation inserts everything."""
    from drake_calib.tasks import insertion as ins
    from drake_calib.tasks import insertion_contact as contact
    from drake_calib.tasks.insertion_summary import format_summary

    class FakeSim:
        def __init__(self, *a, **k):
            self.X_RT, self.cfg = ins.tool_in_marker(), ins.ContactConfig()

        def insert(self, t, q, X_WH):
            return {"inserted": True, "peak_force_N": 0.5, "peak_lateral_N": 0.0,
                    "final_depth_mm": 8.0, "free_depth_mm": 8.0, "other_contacts": 0,
                    "sim_time_s": 1.0, "wall_time_s": 0.1, "log": None}
    monkeypatch.setattr(contact, "InsertionSim", FakeSim)
    monkeypatch.setattr(contact, "approach_joints", lambda *a: (np.zeros(2), np.zeros((2, 6))))
    r = ins.run(scenario=ins.Scenario(contact=True, contact_holes=["H46", "H16"]))
    assert r["contact_holes"] == ["H16", "H46"]
    assert r["failed_contact_nominal"] == [] and len(r["failed_geometric_nominal"]) >= 20
    simulated = {e["hole"] for e in r["holes"] if e["nominal"]["inserted_contact"] is not None}
    assert simulated == {"H16", "H46"}
    text = format_summary(r)
    assert "contact simulation (2 holes simulated): 0 fail" in text
    assert "geometric rule (all 24 holes)" in text and "joint servo yields" in text


def test_the_status_line_says_converged_once():
    from drake_calib.io.measurements import read_measurements
    from drake_calib.io.setup import load_setup
    from drake_calib.pipeline import calibrate, robot_geometry
    setup = load_setup("paper-experiment")
    cal = calibrate(setup, read_measurements(EXP, geometry=robot_geometry(setup)))
    line = cal.result.summary(cal.model.parameters.names).splitlines()[0]
    assert line.startswith("lm: converged;") and line.count("converged") == 1
