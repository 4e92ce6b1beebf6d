"""Any serial robot from its URDF: the shipped 7-joint arm, a 6R arm with a spherical wrist and
axes along −z/−x, and a UR10 on a prismatic rail, calibrated through the command line
(set-up with ``robot: X.urdf`` + ``chain:``), checked against the hidden truth and against what
the covariance predicts; identifiability in URDF names; the calibrated URDF reloaded in a fresh
MultibodyPlant; compensation for a redundant arm; DH and URDF descriptions of one robot."""
import json

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from drake_calib.estimation.result import predicted_pose_std
from drake_calib.io.measurements import Measurements, write_measurements
from drake_calib.io.model_file import load_model
from drake_calib.model.kinematic_model import build_model
from drake_calib.model.poses import pose_from_xyz_euler, pose_residual
from drake_calib.model.spec import ChainSpec, Marker, ModelSpec
from drake_calib.model.synthetic import NoiseModel, random_configurations, simulate
from drake_calib.paths import models_dir
from drake_calib.tasks.compensation import compensate
from conftest import cli

ROBOTS = {"panda": ("panda_link0", "panda_link8"), "kuka_kr6r900": ("base_link", "tool0"),
          "ur10_rail": ("rail_base", "tool0")}
X_MB = pose_from_xyz_euler([1.8, 0.4, -0.3], [0.1, -0.05, 2.4])
X_ER = pose_from_xyz_euler([0.0, 0.05, 0.1], [-np.pi / 2, 0.0, 0.0])
NOISE = NoiseModel(position=0.02e-3, angle=np.radians(0.002), distribution="gaussian",
                   frame="marker")


def robot_model(name):
    return build_model(ModelSpec(str(models_dir() / f"{name}.urdf"), ChainSpec(*ROBOTS[name])),
                       X_MB=X_MB, tool=Marker(X_ER))


def perturbed(model, rng):
    """Every joint origin off by ~0.5 mm / 0.05° (random signs), the frames by the same."""
    P = model.parameters
    size = np.where([p.kind == "length" for p in P.params], 0.5, 0.05)
    return P.from_display(size * rng.choice([-1.0, 1.0], len(P)))


def setup_yaml(name, sigma_mm=0.02, sigma_deg=0.002):
    base, flange = ROBOTS[name]
    R, t = X_MB[:3, :3], X_MB[:3, 3] * 1e3
    Re, te = X_ER[:3, :3], X_ER[:3, 3] * 1e3
    rows = lambda M: "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in r) + "]" for r in M) + "]"
    return (f"robot: {models_dir() / (name + '.urdf')}\n"
            f"chain: {{base: {base}, flange: {flange}}}\n"
            f"marker: {{translation_mm: {te.tolist()}, rotation: {rows(Re)}}}\n"
            f"base: {{translation_mm: {t.tolist()}, rotation: {rows(R)}}}\n"
            f"estimation: {{sigma_position_mm: {sigma_mm}, sigma_angle_deg: {sigma_deg}}}\n")


@pytest.fixture(scope="module", params=sorted(ROBOTS))
def campaign(request, tmp_path_factory):
    """A simulated calibration of one URDF robot through the CLI: 60 poses, noise 0.02 mm /
    0.002°, the set-up and CSV files, the truth and 200 unseen configurations."""
    name, tmp = request.param, tmp_path_factory.mktemp(request.param)
    model, rng = robot_model(name), np.random.default_rng(11)
    e_true = perturbed(model, rng)
    q, q_unseen = random_configurations(model, 60, rng), random_configurations(model, 200, rng)
    X = simulate(model, q, e_true, NOISE, seed=3)
    csv, setup = tmp / "meas.csv", tmp / "setup.yaml"
    write_measurements(csv, Measurements(np.arange(1, 61), q, X), kinds=model.geometry.kinds)
    setup.write_text(setup_yaml(name))
    return name, model, e_true, q_unseen, csv, setup, tmp


def test_calibrate_urdf_robot_predicts_unseen_poses_as_the_covariance_says(campaign, capsys):
    name, model, e_true, q_unseen, csv, setup, tmp = campaign
    out = tmp / "model.yaml"
    code, _, err = cli(capsys, "calibrate", csv, "--setup", setup, "-o", out, "--json")
    assert code == 0, err
    cal = load_model(out)
    assert cal.model.geometry.joint_names == model.geometry.joint_names
    r = pose_residual(cal.poses(q_unseen), model.poses(q_unseen, e_true))
    pos, ang = np.linalg.norm(r[:, :3], axis=1), np.degrees(np.linalg.norm(r[:, 3:], axis=1))
    assert pos.mean() <= 0.03e-3 and ang.mean() <= 0.005          # the target
    predicted = predicted_pose_std(cal.model, cal.covariance, q_unseen, cal.e)[:, 0]
    ratio = np.sqrt(np.mean(pos ** 2)) / np.sqrt(np.mean(predicted ** 2))
    assert 1 / 1.5 <= ratio <= 1.5, ratio


def test_noise_free_urdf_calibration_recovers_the_robot(campaign):
    name, model, e_true, q_unseen, *_ = campaign
    from drake_calib.estimation.problem import CalibrationProblem
    from drake_calib.estimation.solvers import identify
    q = random_configurations(model, 60, np.random.default_rng(5))
    res = identify(CalibrationProblem(model, q, model.poses(q, e_true)))
    err = np.linalg.norm(model.poses(q_unseen, res.e)[:, :3, 3]
                         - model.poses(q_unseen, e_true)[:, :3, 3], axis=1)
    assert res.success and err.max() < 1e-6        # m: 1e-3 mm
    g = model.geometry
    expected = 4 * int(g.revolute.sum()) + 2 * int((~g.revolute).sum()) + 6
    assert res.identifiability.rank == expected    # 4 per revolute + 2 per prismatic joint + 6


def test_identifiability_speaks_urdf_names(campaign, capsys):
    name, model, _, _, csv, setup, _ = campaign
    code, out, err = cli(capsys, "identifiability", csv, "--setup", setup, "--json")
    assert code == 0, err
    d = json.loads(out)
    g = model.geometry
    first = g.joint_names[int(np.flatnonzero(g.revolute)[0])]     # the first revolute joint
    assert f"base_x − {first}.x" in d["dependent_combinations"]
    names = {f"{j}.{c}" for j in g.joint_names for c in ("x", "y", "z", "alpha", "beta", "gamma")}
    assert set(d["identifiable_subset"]) <= names | {p.name for p in model.parameters.params
                                                      if p.group in ("base", "marker")}


def test_calibrated_urdf_reloads_to_the_calibrated_kinematics(campaign, capsys):
    name, model, _, q_unseen, csv, setup, tmp = campaign
    out, urdf = tmp / "model.yaml", tmp / "calibrated.urdf"
    if not out.exists():
        assert cli(capsys, "calibrate", csv, "--setup", setup, "-o", out)[0] == 0
    code, _, err = cli(capsys, "export", out, "--urdf", urdf)
    assert code == 0, err
    cal = load_model(out)
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModels(file_contents=urdf.read_text(), file_type="urdf")
    plant.Finalize()
    ctx = plant.CreateDefaultContext()
    base = plant.GetFrameByName(ROBOTS[name][0])
    marker = plant.GetFrameByName("calibrated_marker")
    idx = [plant.GetJointByName(j).position_start() for j in model.geometry.joint_names]
    for q in q_unseen[:10]:
        full = plant.GetPositions(ctx)
        full[idx] = q
        plant.SetPositions(ctx, full)
        X = cal.model.X_MB @ plant.CalcRelativeTransform(ctx, base, marker).GetAsMatrix4()
        np.testing.assert_allclose(X, cal.poses(q)[0], atol=1e-9)
    import difflib
    original = (models_dir() / f"{name}.urdf").read_text().splitlines()
    diff = [line for line in difflib.unified_diff(original, urdf.read_text().splitlines(),
                                                  lineterm="", n=0)
            if line.startswith(("+", "-")) and not line.startswith(("+++", "---"))]
    removed = [line for line in diff if line.startswith("-")]
    added = "\n".join(line for line in diff if line.startswith("+") and "<origin" not in line)
    assert removed and all("<origin" in line for line in removed)   # only origins changed …
    assert added.count("<joint") == 1 and "calibrated_marker" in added   # … and a marker added


def test_compensation_for_a_redundant_arm_stays_near_the_current_joints():
    model, rng = robot_model("panda"), np.random.default_rng(2)
    e = perturbed(model, rng)
    from drake_calib.model.calibration import Calibration
    P = model.num_parameters
    cal = Calibration(model, e, np.eye(P) * 1e-12, np.array(["identified"] * P))
    g = model.geometry
    lo, hi = g.sampling_limits()
    q_goal = rng.uniform(lo + 0.3 * (hi - lo), hi - 0.3 * (hi - lo), (5, 7))
    flange = model.with_frames(X_MB=np.eye(4), tool=Marker(np.eye(4))).poses(q_goal)
    res = compensate(cal, flange, q_current=list(q_goal + 0.01))
    assert not any(r.refused for r in res), [r.reasons for r in res]
    for r, qg in zip(res, q_goal):
        assert r.position_error < 1e-9 and np.abs(r.q - qg).max() < 0.2


def test_dh_and_urdf_descriptions_calibrate_alike():
    """The UR10 as a DH table and as the URDF generated from it: identical nominal predictions
    (1e-12 m), and after calibrating both on noise-free data of a DH-perturbed robot the same
    predictions on unseen poses, to the solvers' tolerance (1e-7 m: LM skips a last step below
    1e-7 relative, steps.SKIP_XTOL; a run here measured 1.3e-8 m)."""
    from drake_calib.estimation.problem import CalibrationProblem
    from drake_calib.estimation.solvers import identify
    dh = build_model(ModelSpec("ur10"), X_MB=X_MB, tool=Marker(X_ER))
    urdf = build_model(ModelSpec(str(models_dir() / "ur10.urdf"), ChainSpec("base_link", "flange")),
                       X_MB=X_MB, tool=Marker(X_ER))
    rng = np.random.default_rng(4)
    q, q_unseen = random_configurations(dh, 40, rng), random_configurations(dh, 50, rng)
    np.testing.assert_allclose(urdf.poses(q_unseen), dh.poses(q_unseen), atol=1e-12)
    e_true = dh.parameters.from_display(rng.choice([-0.3, 0.3], dh.num_parameters))
    X = dh.poses(q, e_true)
    pred = [m.poses(q_unseen, identify(CalibrationProblem(m, q, X)).e) for m in (dh, urdf)]
    assert np.abs(pred[0][:, :3, 3] - pred[1][:, :3, 3]).max() < 1e-7


def test_missing_meshes_warn_once_and_calibrate(tmp_path, capsys):
    """A user's URDF whose meshes (package://…) are not here: one warning, a calibration."""
    name = "kuka_kr6r900"
    text = (models_dir() / f"{name}.urdf").read_text()
    text = text.replace("<visual", '<visual><geometry><mesh filename="package://kuka_resources/'
                        'm.stl"/></geometry></visual><visual', 1)
    urdf = tmp_path / "kuka_with_meshes.urdf"
    urdf.write_text(text)
    model = build_model(ModelSpec(str(urdf), ChainSpec(*ROBOTS[name])), X_MB=X_MB,
                        tool=Marker(X_ER))
    q = random_configurations(model, 40, np.random.default_rng(0))
    csv = tmp_path / "meas.csv"
    write_measurements(csv, Measurements(np.arange(1, 41), q, model.poses(q)))
    setup = tmp_path / "setup.yaml"
    setup.write_text(setup_yaml(name).replace(str(models_dir() / f"{name}.urdf"), urdf.name))
    code, _, err = cli(capsys, "calibrate", csv, "--setup", setup, "-o", tmp_path / "m.yaml")
    assert code == 0, err
    assert err.count("mesh file(s) not found") == 1 and "package://kuka_resources" in err


def test_campaign_diagram_runs_a_prismatic_rail_robot():
    """The closed-loop campaign Diagram (dynamic plant with hidden errors in its Context, joint
    controller, optical tracker) for the UR10 on its rail, tiny: it identifies the robot."""
    import dataclasses
    from drake_calib.systems.campaign import Scenario, run
    sc = Scenario(robot=str(models_dir() / "ur10_rail.urdf"), chain=ChainSpec(*ROBOTS["ur10_rail"]),
                  joint_lower_deg=None, joint_upper_deg=None, num_configurations=12,
                  num_validation=4, samples_per_pose=3, dwell_time_s=0.6, move_time_s=1.0,
                  tracker=dataclasses.replace(Scenario().tracker, position_mm=[2000.0, 300.0, 900.0],
                                              look_at_mm=[0.0, 0.0, 400.0]))
    out = run(scenario=sc)
    assert out["status"] == "converged" and out["calibration_poses"] >= 10
    assert out["truth_rms_mm"] < 0.3 and out["nominal"]["position_mm"]["mean"] > 2.0


@pytest.mark.parametrize("name, plate", [("panda", [450.0, 0.0, -150.0]),
                                         ("kuka_kr6r900", [550.0, 0.0, -100.0])])
def test_insertion_task_for_other_arms(name, plate):
    from drake_calib.tasks.insertion import Scenario, run
    out = run(scenario=Scenario(robot=str(models_dir() / f"{name}.urdf"),
                                chain=ChainSpec(*ROBOTS[name]), plate_xyz_mm=plate))
    assert len(out["failed_geometric_nominal"]) >= 10 and not out["failed_geometric_calibrated"]
