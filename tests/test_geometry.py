"""The robot geometry from DH tables and URDF/SDF files: chain walking, joint kinds, axes, roots,
missing meshes and the errors a user sees."""
import math

import numpy as np
import pytest

from drake_calib.errors import InputError
from drake_calib.model.dh import forward_kinematics, load_dh
from drake_calib.model.geometry import (chain_from_description, chain_from_dh, load_geometry,
                                        missing_meshes)
from drake_calib.paths import models_dir, robot_file

# A hand-made arm: a rail along x (prismatic), a revolute joint about −y 0.3 m up, a fixed
# 0.2 m offset, a revolute joint about x, a fixed tool 0.1 m along z. Meshes nobody has.
ARM = """<?xml version="1.0"?>
<robot name="toy">
  {root}
  <link name="base_link"><visual><geometry><mesh filename="package://nobody/meshes/b.dae"/></geometry></visual></link>
  <joint name="rail" type="prismatic">
    <parent link="base_link"/><child link="carriage"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="2" effort="100" velocity="0.5"/>
  </joint>
  <link name="carriage"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <joint name="shoulder" type="revolute">
    <parent link="carriage"/><child link="arm"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-2" upper="2" effort="50" velocity="1"/>
  </joint>
  <link name="arm"><collision><geometry><mesh filename="meshes/missing.stl"/></geometry></collision></link>
  <joint name="offset" type="fixed">
    <parent link="arm"/><child link="elbow_housing"/><origin xyz="0.2 0 0" rpy="0 0 0"/>
  </joint>
  <link name="elbow_housing"/>
  <joint name="wrist" type="continuous">
    <parent link="elbow_housing"/><child link="hand"/><axis xyz="1 0 0"/>
  </joint>
  <link name="hand"/>
  <joint name="tool_joint" type="fixed">
    <parent link="hand"/><child link="tool0"/><origin xyz="0 0 0.1" rpy="0 0 0"/>
  </joint>
  <link name="tool0"/>
</robot>
"""
ROOTS = {"free": "", "world weld": '<link name="world"/><joint name="w" type="fixed"><parent '
         'link="world"/><child link="base_link"/><origin xyz="1 2 3" rpy="0 0 1"/></joint>',
         "floating": '<link name="world"/><joint name="f" type="floating"><parent link="world"/>'
         '<child link="base_link"/></joint>'}


def toy_fk(q):
    """The toy arm's flange in its base link, by hand: Tx(q0) · Tz(0.3) · Ry(−q1) · Tx(0.2) ·
    Rx(q2) · Tz(0.1)."""
    s, c = math.sin(-q[1]), math.cos(-q[1])
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    s2, c2 = math.sin(q[2]), math.cos(q[2])
    Rx = np.array([[1, 0, 0], [0, c2, -s2], [0, s2, c2]])
    p = np.array([q[0], 0.0, 0.3]) + Ry @ (np.array([0.2, 0, 0]) + Rx @ [0, 0, 0.1])
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = Ry @ Rx, p
    return X


@pytest.fixture(params=sorted(ROOTS))
def toy(tmp_path, request):
    path = tmp_path / "toy.urdf"
    path.write_text(ARM.format(root=ROOTS[request.param]))
    return path


def test_urdf_chain_matches_hand_computed_fk(toy):
    g = chain_from_description(toy, "base_link", "tool0")
    assert g.joint_names == ["rail", "shoulder", "wrist"]
    assert g.kinds == ["prismatic", "revolute", "revolute"]
    assert g.lower[0] == 0 and g.upper[0] == 2 and g.lower[2] == -np.inf
    assert g.joints[0].unit == "mm" and g.joints[1].unit == "deg"
    for q in np.random.default_rng(0).uniform(-1.5, 1.5, (5, 3)):
        np.testing.assert_allclose(g.flange_poses(q)[0], toy_fk(q), atol=1e-14)


def test_missing_meshes_are_listed_not_fatal(toy):
    assert sorted(missing_meshes(toy)) == ["meshes/missing.stl", "package://nobody/meshes/b.dae"]
    assert load_geometry(str(toy), "base_link", "tool0").num_joints == 3


def test_chain_errors_name_the_links(toy):
    with pytest.raises(InputError, match="no link 'nope'"):
        chain_from_description(toy, "nope", "tool0")
    with pytest.raises(InputError, match="not below link 'arm'"):
        chain_from_description(toy, "arm", "carriage")
    with pytest.raises(InputError, match="no moving joint"):
        chain_from_description(toy, "hand", "tool0")
    with pytest.raises(InputError, match="chain: {base"):
        load_geometry(str(toy))
    with pytest.raises(InputError, match="applies to URDF/SDF"):
        load_geometry("ur10", "base_link", "flange")


def test_dh_chain_equals_dh_fk_and_generated_urdf():
    table = load_dh(robot_file("ur10"))
    dh = chain_from_dh(table)
    urdf = chain_from_description(models_dir() / "ur10.urdf", "base_link", "flange")
    for q in np.random.default_rng(1).uniform(-3, 3, (5, 6)):
        ref = forward_kinematics(table, q)
        np.testing.assert_allclose(dh.flange_poses(q)[0], ref, atol=1e-13)
        np.testing.assert_allclose(urdf.flange_poses(q)[0], ref, atol=1e-13)


def test_bad_xml_and_unsupported_joints(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><link name='a'>")
    with pytest.raises(InputError, match="not a valid URDF"):
        chain_from_description(bad, "a", "b")
    ball = tmp_path / "ball.urdf"
    ball.write_text(ARM.format(root="").replace('type="revolute"', 'type="planar"'))
    with pytest.raises(InputError, match="planar"):
        chain_from_description(ball, "base_link", "tool0")


def test_description_text_keeps_found_meshes_with_absolute_paths(tmp_path):
    """keep_found: a visual whose mesh exists stays, its path made absolute (filename attribute
    for URDF, <uri> for SDF); one whose mesh is missing is dropped; without keep_found all go."""
    from drake_calib.model.geometry import description_text
    import xml.etree.ElementTree as ET
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "a.stl").write_text("solid a\nendsolid a\n")
    urdf = tmp_path / "r.urdf"
    urdf.write_text('<robot name="r"><link name="l"><visual><geometry><mesh filename="meshes/a.stl"/>'
                    '</geometry></visual><collision><geometry><mesh filename="meshes/none.stl"/>'
                    '</geometry></collision></link></robot>')
    kept = ET.fromstring(description_text(urdf, keep_found=True))
    meshes = [m.get("filename") for m in kept.iter("mesh")]
    assert meshes == [str(tmp_path / "meshes" / "a.stl")]
    assert [c.tag for c in kept.find("link")] == ["visual"]
    assert list(ET.fromstring(description_text(urdf)).iter("mesh")) == []
    assert missing_meshes(urdf) == ["meshes/none.stl"]
    sdf = tmp_path / "r.sdf"
    sdf.write_text('<sdf version="1.7"><model name="r"><link name="l"><visual name="v"><geometry>'
                   '<mesh><uri>meshes/a.stl</uri></mesh></geometry></visual></link></model></sdf>')
    kept = ET.fromstring(description_text(sdf, keep_found=True))
    assert [u.text for u in kept.iter("uri")] == [str(tmp_path / "meshes" / "a.stl")]
    assert missing_meshes(sdf) == []


def test_read_dh_names_the_file_in_every_error(tmp_path):
    from drake_calib.model.geometry import read_dh
    t = read_dh(robot_file("ur10"))
    ref = load_dh(robot_file("ur10"))
    assert t.name == "ur10" and np.allclose(t.as_rows(), ref.as_rows())
    with pytest.raises(InputError, match="cannot read robot DH file"):
        read_dh(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nname: y\n")
    with pytest.raises(InputError) as info:
        read_dh(bad)
    assert str(bad) in str(info.value) and "name" in str(info.value)
    bad.write_text("name: x\nconvention: modified\njoints: []\n")
    with pytest.raises(InputError) as info:
        read_dh(bad)
    assert str(info.value).startswith(str(bad))


def test_dh_chain_fields():
    t = load_dh(robot_file("ur10"))
    g = chain_from_dh(t)
    assert (g.name, g.base, g.flange, g.description, g.first_fixed) == (
        "ur10", "base_link", "flange", "dh", "joint1")
    assert g.source == "ur10 (in memory)" and chain_from_dh(t, source="here").source == "here"
    assert g.joint_names == [f"joint{i}" for i in range(1, 7)] and g.dh is t
    np.testing.assert_allclose(g.lower, np.radians(-360.0))
    np.testing.assert_allclose(g.upper, np.radians(360.0))
    assert all(np.allclose(j.axis, [0, 0, 1]) and j.kind == "revolute" for j in g.joints)


def test_urdf_chain_fields_and_limits_from_the_file():
    """Names, links, source, first joint and every joint's limits as the URDF states them
    (read here with ElementTree, independent of Drake's parser)."""
    import xml.etree.ElementTree as ET
    path = models_dir() / "kuka_kr6r900.urdf"
    g = chain_from_description(path, "base_link", "tool0")
    assert (g.base, g.flange, g.description, g.source) == ("base_link", "tool0", "urdf", str(path))
    root = ET.parse(path).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}   # not the transmissions' own
    assert g.first_fixed in joints and g.name == root.get("name")
    for j in g.joints:
        lim = joints[j.name].find("limit")
        assert j.lower == pytest.approx(float(lim.get("lower")))
        assert j.upper == pytest.approx(float(lim.get("upper")))
        assert j.velocity == pytest.approx(float(lim.get("velocity")))
        assert j.effort == pytest.approx(float(lim.get("effort")))
        axis = np.array([float(v) for v in joints[j.name].find("axis").get("xyz").split()])
        np.testing.assert_allclose(j.axis, axis / np.linalg.norm(axis), atol=1e-15)
    low = g.lowest_point(np.zeros((1, g.num_joints)), points_F=[[0.0, 0.0, 0.1], [0.0, 0.0, -0.3]])
    X = g.link_frames(np.zeros((1, g.num_joints)))
    pts = [(X[0, -1] @ [0, 0, z, 1.0])[2] for z in (0.1, -0.3)]
    assert low[0] == pytest.approx(min(X[0, :, 2, 3].min(), *pts))
