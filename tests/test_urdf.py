"""The committed URDFs are current, load in Drake and realise their DH tables (also with overrides)."""
import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from drake_calib.model.dh import forward_kinematics, load_dh
from drake_calib.model.kinematic_model import dh_model
from drake_calib.model.plant import make_parser
from drake_calib.model.transforms import dh_origins, frame_error_transform
from drake_calib.model.urdf import (SHIPPED_ROBOTS, dh_to_urdf,
                                    shipped_urdf_text, write_urdf)
from drake_calib.paths import models_dir, robot_file


def _load(text=None, url=None):
    plant = MultibodyPlant(0.0)
    parser = make_parser(plant)
    if url is not None:
        (mi,) = parser.AddModels(url=url)
    else:
        (mi,) = parser.AddModels(file_contents=text, file_type="urdf")
    plant.Finalize()
    return plant, mi


def _flange(plant, q, frame="flange"):
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    return plant.CalcRelativeTransform(context, plant.world_frame(),
                                       plant.GetFrameByName(frame)).GetAsMatrix4()


@pytest.mark.parametrize("name", SHIPPED_ROBOTS)
def test_committed_urdf_is_current(name):
    committed = (models_dir() / f"{name}.urdf").read_text()
    assert committed == shipped_urdf_text(name), \
        f"models/{name}.urdf is stale: run python models/generate.py"


@pytest.mark.parametrize("name", SHIPPED_ROBOTS)
def test_urdf_loads_by_package_url_with_limits_and_masses(name):
    table = load_dh(robot_file(name))
    plant, mi = _load(url=f"package://drake_calib_models/{name}.urdf")
    assert plant.GetModelInstanceName(mi) == name
    assert plant.num_positions() == 6
    np.testing.assert_allclose(plant.GetPositionLowerLimits(), table.lower)
    np.testing.assert_allclose(plant.GetPositionUpperLimits(), table.upper)
    assert np.all(plant.GetVelocityUpperLimits() >= 2.09) and np.all(plant.GetVelocityUpperLimits() <= 3.15)
    effort = plant.GetEffortUpperLimits()
    assert np.all(effort > 0) and effort[0] >= effort[3]
    masses = [plant.GetBodyByName(f"link{i}").default_mass() for i in range(1, 7)]
    np.testing.assert_allclose(masses, table.mass)
    weld = plant.GetJointByName("base_weld")
    assert weld.parent_body().name() == "world" and weld.child_body().name() == "base_link"
    assert plant.GetJointByName("flange_joint").child_body().name() == "flange"


def test_ur10_limits_are_the_ur10s():
    plant, _ = _load(url="package://drake_calib_models/ur10.urdf")
    np.testing.assert_allclose(plant.GetEffortUpperLimits(), [330, 330, 150, 56, 56, 56])
    np.testing.assert_allclose(plant.GetVelocityUpperLimits(), np.radians([120, 120, 180, 180, 180, 180]))


@pytest.mark.parametrize("name", SHIPPED_ROBOTS)
def test_loaded_fk_equals_numpy_fk(name):
    table = load_dh(robot_file(name))
    plant, _ = _load(url=f"package://drake_calib_models/{name}.urdf")
    rng = np.random.default_rng(3)
    for q in rng.uniform(-np.pi, np.pi, (10, 6)):
        np.testing.assert_allclose(_flange(plant, q), forward_kinematics(table, q), atol=1e-14)


@pytest.mark.parametrize("name", ["ur10", "ur10e"])
def test_overridden_origins_export_a_calibrated_robot(name):
    """dh_origins with DH errors + base override = the model with those errors (calibrated URDF)."""
    table = load_dh(robot_file(name))
    rng = np.random.default_rng(7)
    e = np.zeros(36)
    e[:30] = rng.normal(0.0, 2e-3, 30)
    origins = dh_origins(table, e[6:30])
    text = dh_to_urdf(table, joint_origins=origins[:-1], flange_origin=origins[-1],
                      base_origin=frame_error_transform(e[:6]))
    plant, _ = _load(text)
    model = dh_model(table, np.eye(4), np.eye(4))
    q = rng.uniform(-np.pi, np.pi, (5, 6))
    X_model = model.poses(q, e)
    for k in range(5):
        np.testing.assert_allclose(_flange(plant, q[k]), X_model[k], atol=1e-13)
    # and it really differs from the nominal robot
    assert np.abs(X_model[0] - forward_kinematics(table, q[0])).max() > 1e-3


def test_bad_overrides_are_rejected():
    table = load_dh(robot_file("ur10"))
    with pytest.raises(ValueError, match="6 transforms"):
        dh_to_urdf(table, joint_origins=[np.eye(4)] * 5)
    with pytest.raises(ValueError):
        dh_to_urdf(table, base_origin=np.diag([2.0, 1.0, 1.0, 1.0]))


def test_write_urdf_is_atomic_and_matches(tmp_path):
    table = load_dh(robot_file("ur5"))
    path = write_urdf(table, tmp_path / "ur5.urdf")
    assert path.read_text() == dh_to_urdf(table)
    assert [p.name for p in tmp_path.iterdir()] == ["ur5.urdf"]


@pytest.mark.parametrize("name, chain", [("kuka_kr6r900", ("base_link", "tool0")),
                                         ("ur10_rail", ("rail_base", "tool0"))])
def test_calibrated_description_urdf_reproduces_the_calibrated_kinematics_in_drake(name, chain):
    """The user's URDF with corrected origins, loaded by Drake's parser (independent of the
    model's op chain): X_MB · X_base,calibrated_marker(q) = X_MR(q; e) for random errors."""
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant
    from drake_calib.model.kinematic_model import build_model
    from drake_calib.model.poses import pose_from_xyz_euler
    from drake_calib.model.spec import ChainSpec, Marker, ModelSpec
    from drake_calib.model.urdf import calibrated_description_urdf
    X_MB = pose_from_xyz_euler([1.8, 0.4, -0.3], [0.1, -0.05, 2.4])
    X_ER = pose_from_xyz_euler([0.0, 0.05, 0.1], [-np.pi / 2, 0.0, 0.0])
    m = build_model(ModelSpec(str(models_dir() / f"{name}.urdf"), ChainSpec(*chain)), X_MB=X_MB,
                    tool=Marker(X_ER))
    rng = np.random.default_rng(6)
    e = rng.normal(0.0, 2e-3, m.num_parameters)
    text = calibrated_description_urdf(m, e)
    assert 'name="calibrated_marker"' in text
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(text, "urdf")
    plant.Finalize()
    ctx = plant.CreateDefaultContext()
    lo, hi = m.geometry.sampling_limits()
    for q in rng.uniform(lo, hi, (4, m.num_joints)):
        plant.SetPositions(ctx, q)
        X = plant.CalcRelativeTransform(ctx, plant.GetFrameByName(chain[0]),
                                        plant.GetFrameByName("calibrated_marker")).GetAsMatrix4()
        np.testing.assert_allclose(X_MB @ X, m.poses(q, e)[0], atol=1e-9)
    # a DH robot has no user URDF to correct
    from drake_calib.model.kinematic_model import dh_model
    dh = dh_model(load_dh(robot_file("ur10")), X_MB, X_ER)
    with pytest.raises(ValueError, match="a calibrated URDF is written for URDF robots"):
        calibrated_description_urdf(dh, dh.zero())


def test_lowest_point_of_the_chain_by_hand():
    from drake_calib.model.geometry import chain_from_dh
    g = chain_from_dh(load_dh(robot_file("ur10")))
    q = np.array([[0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0], [0.3, -1.0, 1.2, 0.2, 0.5, 0.1]])
    X = g.link_frames(q)
    np.testing.assert_allclose(g.lowest_point(q), X[:, :, 2, 3].min(axis=1))
    # a point 0.5 m along the flange z, and the base raised by 1 m
    p = (X[:, -1] @ [0.0, 0.0, 0.5, 1.0])[:, 2]
    np.testing.assert_allclose(g.lowest_point(q, points_F=[[0.0, 0.0, 0.5]]),
                               np.minimum(X[:, :, 2, 3].min(axis=1), p))
    up = np.eye(4)
    up[2, 3] = 1.0
    np.testing.assert_allclose(g.lowest_point(q, X_WB=up), X[:, :, 2, 3].min(axis=1) + 1.0)
