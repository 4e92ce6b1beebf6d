"""The robot as a Drake ``MultibodyPlant``: loading, the tracker marker, an "actual" robot set through
Context parameters, and gravity torques.

* :func:`add_robot` loads a shipped robot by ``package://drake_calib_models/<name>.urdf`` (or a URDF
  generated from any :class:`DHTable`) and welds a rigid-body marker to the flange at ``X_ER``
  through a ``FixedOffsetFrame`` (``marker_weld``), so the marker pose is a Context parameter too.
* :func:`set_kinematic_errors` writes ``X_WB·ΔT_B``, the erroneous DH joint origins and
  ``X_ER·ΔT_R`` into the eight parent frames (base weld, six joints, marker weld) of a Context: the
  plant then *is* the robot of ``KinematicModel.poses(q, e)`` while the URDF and the plant's
  defaults stay nominal. Works on float plants and on ``plant.ToAutoDiffXd()`` (frames are looked
  up by name on the given plant; ``e`` may hold ``AutoDiffXd`` values for an exact Jacobian).
  Newer Drake parsers attach identity-origin joints to the parent body frame, which has no pose
  parameter; :func:`parameter_frames` rebuilds those joints on a ``<joint>_parent`` frame.
* :func:`gravity_torque_function` gives the joint torques gravity applies, for compliance terms.
"""
from __future__ import annotations

import dataclasses
import os
from typing import Callable

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.geometry import Cylinder
from pydrake.math import RigidTransform, RigidTransform_
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant, MultibodyPlant_
from pydrake.multibody.tree import (FixedOffsetFrame, ModelInstanceIndex, RevoluteJoint,
                                    SpatialInertia, WeldJoint)
from pydrake.symbolic import Expression

from drake_calib.model.dh import DHTable, load_dh
from drake_calib.model.kinematic_model import KinematicModel
from drake_calib.model.transforms import dh_origins, frame_error_transform
from drake_calib.model.urdf import SHIPPED_ROBOTS, dh_to_urdf
from drake_calib.paths import models_dir, robot_file

PACKAGE_NAME = "drake_calib_models"
MARKER_MASS = 0.4          # kg (SPEC §1: about 400 g)
MARKER_RADIUS = 0.068      # m (136 mm diameter)
MARKER_HEIGHT = 0.0165     # m


@dataclasses.dataclass(frozen=True)
class RobotHandles:
    """What :func:`add_robot` added: the model instance and the frames that carry the parameters.

    ``base_weld_frame`` is the parent frame of the world→base_link weld, ``joint_frames`` the
    joints' parent frames (``joint{i}_parent``), ``flange_weld_frame`` the parent frame of the
    link{n}→flange weld (it carries row n's Tz·Tx·Rx for standard DH), ``marker_weld_frame`` (or
    None) the frame on the flange the marker body is welded to. Frames belong to the plant they
    were added to; :meth:`frames_in` finds them in a scalar-converted copy."""

    model_instance: ModelInstanceIndex
    table: DHTable
    base_weld_frame: FixedOffsetFrame
    joint_frames: tuple
    flange_weld_frame: FixedOffsetFrame
    flange_frame: object
    marker_weld_frame: FixedOffsetFrame | None = None
    marker_body: object | None = None
    X_ER: np.ndarray | None = None

    @property
    def marker_frame(self):
        return None if self.marker_body is None else self.marker_body.body_frame()

    def frames_in(self, plant) -> dict:
        """The parameter frames looked up by name in ``plant`` (e.g. ``plant.ToAutoDiffXd()``):
        keys ``base_weld``, ``joints`` (tuple), ``flange_weld``, ``marker_weld`` (or None)."""
        mi = self.model_instance

        def get(frame):
            return None if frame is None else plant.GetFrameByName(frame.name(), mi)
        return {"base_weld": get(self.base_weld_frame),
                "joints": tuple(get(f) for f in self.joint_frames),
                "flange_weld": get(self.flange_weld_frame),
                "marker_weld": get(self.marker_weld_frame)}


def make_parser(plant) -> Parser:
    """A Parser for ``plant`` whose PackageMap knows ``package://drake_calib_models`` (models/)."""
    parser = Parser(plant)
    if not parser.package_map().Contains(PACKAGE_NAME):
        parser.package_map().AddPackageXml(os.fspath(models_dir() / "package.xml"))
    return parser


def parameter_frames(plant, model_instance, joint_names) -> list:
    """The parent frames (``<joint>_parent``, FixedOffsetFrame) of the named joints of an
    unfinalized plant, creating them where the parser elided them.

    Drake up to ~1.51 gives every URDF joint such a frame; newer parsers (e.g. 1.58) attach a joint
    whose origin is the identity directly to the parent's body frame, which has no pose
    parameter. Such weld and revolute joints are rebuilt on a new identity FixedOffsetFrame (same
    name, limits and damping); the model instance's actuators are re-added in their order."""
    mi = model_instance
    joints = [plant.GetJointByName(name, mi) for name in joint_names]
    elided = [j for j in joints if not isinstance(j.frame_on_parent(), FixedOffsetFrame)]
    for j in elided:
        if j.type_name() not in (WeldJoint.kTypeName, RevoluteJoint.kTypeName):
            raise ValueError(f"joint {j.name()!r}: cannot give a {j.type_name()} joint a parent frame")
    actuators = []
    if any(j.type_name() == RevoluteJoint.kTypeName for j in elided):
        actuators = [a for a in map(plant.get_joint_actuator, plant.GetJointActuatorIndices())
                     if a.model_instance() == mi]  # GetJointActuatorIndices(mi) needs Finalize
    saved = [(a.name(), a.joint().name(), a.effort_limit(), a.default_rotor_inertia(),
              a.default_gear_ratio()) for a in actuators]
    for a in actuators:
        plant.RemoveJointActuator(a)
    for j in elided:
        name, F, child = j.name(), j.frame_on_parent(), j.frame_on_child()
        if j.type_name() == WeldJoint.kTypeName:
            X_FJ = j.X_FM()
            plant.RemoveJoint(j)
            J = plant.AddFrame(FixedOffsetFrame(f"{name}_parent", F, X_FJ, mi))
            plant.AddJoint(WeldJoint(name, J, child, RigidTransform()))
            continue
        axis, damping = j.revolute_axis(), j.default_damping()
        limits = [(j.position_lower_limit(), j.position_upper_limit()),
                  (j.velocity_lower_limits(), j.velocity_upper_limits()),
                  (j.acceleration_lower_limits(), j.acceleration_upper_limits())]
        angle = j.get_default_angle()
        plant.RemoveJoint(j)
        J = plant.AddFrame(FixedOffsetFrame(f"{name}_parent", F, RigidTransform(), mi))
        new = plant.AddJoint(RevoluteJoint(name, J, child, axis, *limits[0], damping))
        new.set_velocity_limits(*limits[1])
        new.set_acceleration_limits(*limits[2])
        new.set_default_angle(angle)
    for name, joint_name, effort, rotor_inertia, gear_ratio in saved:
        a = plant.AddJointActuator(name, plant.GetJointByName(joint_name, mi), effort)
        a.set_default_rotor_inertia(rotor_inertia)
        a.set_default_gear_ratio(gear_ratio)
    return [plant.GetJointByName(name, mi).frame_on_parent() for name in joint_names]


def _as_matrix(X) -> np.ndarray:
    X = X.GetAsMatrix4() if hasattr(X, "GetAsMatrix4") else np.asarray(X, dtype=float)
    if X.shape != (4, 4) or not np.all(np.isfinite(X)):
        raise ValueError(f"expected a finite 4×4 transform, got shape {X.shape}")
    return X


def add_robot(plant, table_or_name: DHTable | str, *, X_ER=None, model_name: str | None = None,
              marker_mass: float = MARKER_MASS) -> RobotHandles:
    """Add a robot (shipped name, DH file path or :class:`DHTable`) to an unfinalized ``plant``.

    A shipped robot is parsed from its committed URDF by package URL; anything else from
    :func:`dh_to_urdf`. With ``X_ER`` (4×4 or RigidTransform, marker in flange), a body ``marker``
    (solid cylinder 136 × 16.5 mm, ``marker_mass``) is welded to the flange at ``X_ER``.
    ``model_name`` renames the model instance (default: the table's name, auto-renamed on clash)."""
    parser = make_parser(plant)
    parser.SetAutoRenaming(True)
    if isinstance(table_or_name, DHTable):
        table = table_or_name
        (mi,) = parser.AddModels(file_contents=dh_to_urdf(table), file_type="urdf")
    else:
        table = load_dh(robot_file(table_or_name))
        if str(table_or_name) in SHIPPED_ROBOTS:
            (mi,) = parser.AddModels(url=f"package://{PACKAGE_NAME}/{table_or_name}.urdf")
        else:
            (mi,) = parser.AddModels(file_contents=dh_to_urdf(table), file_type="urdf")
    if model_name is not None:
        plant.RenameModelInstance(mi, model_name)
    n = table.num_joints
    names = ["base_weld"] + [f"joint{i}" for i in range(1, n + 1)] + ["flange_joint"]
    frames = parameter_frames(plant, mi, names)
    base, joints, flange_weld = frames[0], tuple(frames[1:-1]), frames[-1]
    flange = plant.GetFrameByName("flange", mi)
    if X_ER is None:
        return RobotHandles(mi, table, base, joints, flange_weld, flange)
    X_ER = _as_matrix(X_ER)
    weld = plant.AddFrame(FixedOffsetFrame("marker_weld", flange, RigidTransform(X_ER)))
    if not marker_mass >= 0.0:
        raise ValueError(f"marker_mass must be >= 0, got {marker_mass}")
    inertia = (SpatialInertia.Zero() if marker_mass == 0.0 else SpatialInertia.SolidCylinderWithMass(
        marker_mass, MARKER_RADIUS, MARKER_HEIGHT, np.array([0.0, 0.0, 1.0])))
    marker = plant.AddRigidBody("marker", mi, inertia)
    plant.WeldFrames(weld, marker.body_frame(), RigidTransform())
    if plant.geometry_source_is_registered():
        plant.RegisterVisualGeometry(marker, RigidTransform(),
                                     Cylinder(MARKER_RADIUS, MARKER_HEIGHT), "marker_visual",
                                     np.array([0.15, 0.15, 0.15, 1.0]))
    return RobotHandles(mi, table, base, joints, flange_weld, flange, weld, marker, X_ER.copy())


def _scalar_type(plant):
    for T in (float, AutoDiffXd, Expression):
        if isinstance(plant, MultibodyPlant_[T]):
            return T
    raise TypeError(f"not a MultibodyPlant: {type(plant).__name__}")


def _value(x) -> float:
    return float(x.value()) if isinstance(x, AutoDiffXd) else float(x)


def error_origins(model: KinematicModel, e, X_WB=np.eye(4)) -> dict:
    """The eight parent-frame poses (4×4, float or object) of the robot ``model`` with errors ``e``:
    ``base_weld`` = X_WB·ΔT_B, ``joints`` (n) and ``flange`` from the erroneous DH rows,
    ``marker_weld`` = X_ER·ΔT_R. Only the 6 + 4n + 6 geometric parameters may be nonzero."""
    n = model.table.num_joints
    e = np.asarray(e).reshape(-1)
    if e.shape != (model.num_parameters,):
        raise ValueError(f"e must have {model.num_parameters} values, got {e.shape}")
    P = model.parameters
    base, dh, marker = (P.group_indices(g) for g in ("base", "dh", "marker"))
    if len(base) != 6 or len(dh) != 4 * n or len(marker) != 6:
        raise ValueError("the model does not have the geometric base/DH/marker parameters")
    others = sorted(set(range(len(P))) - set(base) - set(dh) - set(marker))
    nonzero = [P.names[k] for k in others if _value(e[k]) != 0.0]
    if nonzero:
        raise ValueError("a plant realises only the geometric parameters; nonzero: "
                         + ", ".join(nonzero))
    origins = dh_origins(model.table, e[dh])
    return {"base_weld": _as_matrix(X_WB) @ frame_error_transform(e[base]),
            "joints": origins[:n], "flange": origins[n],
            "marker_weld": model.X_ER @ frame_error_transform(e[marker])}


def set_kinematic_errors(plant, context, handles: RobotHandles, model: KinematicModel, e,
                         X_WB=np.eye(4)) -> None:
    """Make ``context`` hold the actual robot of ``model`` with errors ``e`` (SI; see
    :func:`error_origins`), the base welded at ``X_WB``. All origins come from ``model`` (its
    table and X_ER), whatever the plant's defaults; ``plant`` may be float or AutoDiffXd, and
    ``e`` may hold AutoDiffXd values when ``plant`` is AutoDiffXd."""
    T = _scalar_type(plant)
    frames = handles.frames_in(plant)
    poses = error_origins(model, e, X_WB)
    if len(frames["joints"]) != len(poses["joints"]):
        raise ValueError(f"the model has {len(poses['joints'])} joints, the robot in the plant "
                         f"{len(frames['joints'])}")
    todo = [(frames["base_weld"], poses["base_weld"]), (frames["flange_weld"], poses["flange"])]
    todo += list(zip(frames["joints"], poses["joints"]))
    if frames["marker_weld"] is not None:
        todo.append((frames["marker_weld"], poses["marker_weld"]))
    elif any(_value(v) != 0.0 for v in np.asarray(e).reshape(-1)[
            model.parameters.group_indices("marker")]):
        raise ValueError("marker errors given but the robot has no marker (add_robot without X_ER)")
    for frame, X in todo:
        if T is float:
            X_T = RigidTransform(np.asarray(X, dtype=float))
        else:
            X_T = RigidTransform_[T](np.vectorize(lambda x: x if isinstance(x, T) else T(float(x)),
                                                  otypes=[object])(X))
        frame.SetPoseInParentFrame(context, X_T)


def gravity_torque_function(table: DHTable, *, X_ER, marker_mass: float = MARKER_MASS,
                            payload_mass: float = 0.0,
                            tool_mass: float = 0.1) -> Callable[[np.ndarray], np.ndarray]:
    """``q (N, n) -> τ (N, n)``: the generalized force (N·m) gravity applies at each joint.

    A private float plant: base upright (gravity −z of the base frame), the robot's link masses,
    the marker at ``X_ER``, a tool (``tool_mass``) halfway between flange and marker and a payload
    at the marker origin. A joint yielding by compliance c moves to q + c·τ."""
    plant = MultibodyPlant(0.0)
    h = add_robot(plant, table, X_ER=X_ER, marker_mass=marker_mass)
    X_ER = _as_matrix(X_ER)
    for name, mass, p in (("tool", tool_mass, 0.5 * X_ER[:3, 3]),
                          ("payload", payload_mass, X_ER[:3, 3])):
        if mass > 0:
            body = plant.AddRigidBody(name, h.model_instance,
                                      SpatialInertia.SolidSphereWithMass(mass, 0.01))
            plant.WeldFrames(h.flange_frame, body.body_frame(), RigidTransform(p))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    n = table.num_joints

    def gravity_torque(q) -> np.ndarray:
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.shape[1] != n or not np.all(np.isfinite(q)):
            raise ValueError(f"q must be finite with {n} columns, got shape {q.shape}")
        tau = np.empty_like(q)
        for k, qk in enumerate(q):
            plant.SetPositions(context, qk)
            tau[k] = plant.CalcGravityGeneralizedForces(context)
        return tau

    return gravity_torque
