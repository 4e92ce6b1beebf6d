"""Drake contact simulation of pin insertions into the plate (SPEC §6, DRAKE_NOTES "Contact").

Plant: ``MultibodyPlantConfig(time_step=1e-3, discrete_contact_approximation="sap",
contact_model="point")``. The robot (:func:`~drake_calib.model.plant.add_robot`, marker at
``X_ER``) carries a rigid pin body (Ø19.85 × 60 mm cylinder, tip 220 mm from the flange, 0.5 kg
with its adapter) welded to the marker, so the marker error moves the pin; the actual errors are
written into the Context by :func:`set_kinematic_errors`. The plate is ``models/plate.sdf``
(``models/generate_plate.py``: 64-box rings whose inscribed circle is the Ø20.15 mm hole; no
chamfer on hole or pin), copied onto the world body as *anchored* geometry (:func:`add_plate`).
Materials (steel on aluminium): point stiffness 2e7 N/m per geometry (1e7 N/m combined),
μ = 0.3, SAP relaxation time 0.1 s, as SceneGraph's default proximity properties and on the pin.

Arm: every joint actuator has PD gains (implicit in SAP) ``KP`` = (3e4, 3e4, 1.5e4, 3e3, 3e3,
3e3) N·m/rad and ``KD`` critically damping the mass-matrix diagonal at the work pose (M_ii ≈ 4.7,
6.3, 2.1, 0.12, 0.07, 0.005 kg·m²), tracking a ``TrajectorySource`` ([q; q̇]); a
:class:`GravityCompensation` system feeds −τ_g(q) of the actual robot to the actuation port;
torques are clamped at the URDF effort limits. Trajectory (:func:`approach_joints`): hold 0.2 s,
the *commanded* pin moves along its commanded axis from ``approach_mm`` above the entrance to
``depth_mm`` inside (min-jerk, peak ``speed_mm_s``), hold 0.5 s; joints from the robot's own
model (nominal or calibrated), so the actual pin follows the actual kinematics.

Logged each step (Simulator monitor): the force on the pin along the hole axis (point-pair forces
on the pin body from the sampled ContactResults port), its lateral part and the tip depth below
the actual entrance. ``inserted`` = final depth within ``depth_tolerance_mm`` of the contact-free
depth (actual FK at the last command) and peak axial force below ``max_force_N``.

:func:`add_contact_plant`, :func:`contact_monitor` and :func:`verdict` are shared with the
closed-loop insertion (:mod:`~drake_calib.tasks.insertion_loop`, ``--guidance tracker``), which
drives the same plant's PD ``desired_state`` port from an IK system instead of a trajectory.
"""
import dataclasses
import functools
import time

import numpy as np
from pydrake.geometry import (AddContactMaterial, Cylinder, DefaultProximityProperties, Meshcat,
                              MeshcatVisualizer, ProximityProperties, SceneGraphConfig)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.multibody.tree import PdControllerGains, SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_calib.files import check_output_folder
from drake_calib.model.kinematic_model import KinematicModel
from drake_calib.model.plant import PACKAGE_NAME, add_robot, make_parser, set_kinematic_errors
from drake_calib.tasks import insertion as ins
from drake_calib.tasks.ik import solve_ik

KP = (3e4, 3e4, 1.5e4, 3e3, 3e3, 3e3)       # N·m/rad
KD = (750.0, 870.0, 350.0, 38.0, 29.0, 7.5)  # N·m·s/rad
HOLD_BEFORE_S, HOLD_AFTER_S = 0.2, 0.5
PIN_LENGTH, PIN_MASS = 0.060, 0.5
STIFFNESS, FRICTION, RELAXATION_TIME = 2e7, 0.3, 0.1   # N/m, -, s (SAP's linear dissipation)


@functools.lru_cache(maxsize=1)
def _plate_geometries() -> tuple:
    """(name, X_PG, shape, rgba or None for collision) of plate.sdf, parsed once (≈ 3 s)."""
    tmp, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), DiagramBuilder())
    (mi,) = make_parser(tmp).AddModels(url=f"package://{PACKAGE_NAME}/plate.sdf")
    body, inspector = tmp.GetBodyByName("plate", mi), scene_graph.model_inspector()
    out = [(inspector.GetName(g).split("::")[-1], inspector.GetPoseInFrame(g),
            inspector.GetShape(g), None) for g in tmp.GetCollisionGeometriesForBody(body)]
    out += [(inspector.GetName(g).split("::")[-1], inspector.GetPoseInFrame(g),
             inspector.GetShape(g),
             inspector.GetIllustrationProperties(g).GetProperty("phong", "diffuse").rgba)
            for g in tmp.GetVisualGeometriesForBody(body)]
    return tuple(out)


def add_plate(plant, X_WP, holes=None) -> int:
    """Register the plate's geometry at ``X_WP`` on the world body of ``plant``; hole rings only
    for ``holes`` (names; None = all). Returns the number of collision geometries.

    A body welded to the world is not anchored in SceneGraph: its ~1600 boxes were re-posed every
    step (3–7 ms a step measured, against 0.2–0.35 ms anchored)."""
    X_WP, world, n = RigidTransform(np.asarray(X_WP, float)), plant.world_body(), 0
    for name, X_PG, shape, rgba in _plate_geometries():
        if holes is not None and name.startswith("H") and name[:3] not in holes:
            continue
        if rgba is None:
            plant.RegisterCollisionGeometry(world, X_WP @ X_PG, shape, name, ProximityProperties())
            n += 1
        else:
            plant.RegisterVisualGeometry(world, X_WP @ X_PG, shape, name, rgba)
    return n


class GravityCompensation(LeafSystem):
    """Actuation −τ_g(q) for the state input [q; v]: gravity forces of ``plant`` evaluated in a
    private ``context`` that holds the actual kinematic parameters."""

    def __init__(self, plant, context):
        super().__init__()
        self._plant, self._context = plant, context
        self._nq = plant.num_positions()
        self._state = self.DeclareVectorInputPort("state", plant.num_multibody_states())
        self.DeclareVectorOutputPort("actuation", plant.num_actuators(), self._calc)

    def _calc(self, context, output):
        q = self._state.Eval(context)[: self._nq]
        self._plant.SetPositions(self._context, q)
        output.SetFromVector(-self._plant.CalcGravityGeneralizedForces(self._context))


def approach_joints(model: KinematicModel, e_model, X_WR_target, X_RT, q_seed,
                    cfg: ins.ContactConfig) -> tuple[np.ndarray, np.ndarray]:
    """Times (k,) and joints (k, 6) of the commanded pin moving along its own axis from
    ``approach_mm`` above the entrance to ``depth_mm`` inside (min-jerk), by IK on ``model`` with
    ``e_model``; ``X_WR_target`` is the planned marker pose (pin tip ``ins.DEPTH`` deep)."""
    s0, s1 = cfg.approach_mm * 1e-3 + ins.DEPTH, ins.DEPTH - cfg.depth_mm * 1e-3  # back from it
    T = 1.875 * (s0 - s1) / (cfg.speed_mm_s * 1e-3)       # min-jerk peak speed = 1.875 × mean
    axis = (X_WR_target @ X_RT)[:3, 2]
    t = np.concatenate([[0.0], HOLD_BEFORE_S + np.linspace(0.0, T, 60),
                        [HOLD_BEFORE_S + T + HOLD_AFTER_S]])
    tau = np.clip((t - HOLD_BEFORE_S) / T, 0.0, 1.0)
    s = s0 + (s1 - s0) * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    q, out = np.asarray(q_seed, float), []
    for sk in s:
        X = X_WR_target.copy()
        X[:3, 3] -= sk * axis
        q, info = solve_ik(model, e_model, X, q)
        if not info.converged:
            raise RuntimeError(f"approach IK failed: {info.message}")
        out.append(q)
    return t, np.array(out)


@dataclasses.dataclass
class ContactPlant:
    """What :func:`add_contact_plant` added."""
    plant: object
    scene_graph: object
    handles: object
    pin: object
    X_RT: np.ndarray
    num_plate_geometries: int


def add_contact_plant(builder, model: KinematicModel, e_true, X_WP, holes=None) -> ContactPlant:
    """The contact plant of the module docstring in ``builder``: the robot with its pin, the
    plate at ``X_WP`` (rings for ``holes``, None = all), joint PD gains, gravity compensation of
    the actual robot (``model`` + ``e_true``) into the actuation. The PD ``desired_state`` port
    of the robot's model instance is left for the caller to connect."""
    props = DefaultProximityProperties(point_stiffness=STIFFNESS, dynamic_friction=FRICTION,
                                       static_friction=FRICTION,
                                       relaxation_time=RELAXATION_TIME)
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=1e-3, discrete_contact_approximation="sap",
                             contact_model="point"),
        SceneGraphConfig(default_proximity_properties=props), builder)
    h = add_robot(plant, model.geometry, X_ER=model.X_ER)
    pin = plant.AddRigidBody("pin", h.model_instance,
                             SpatialInertia.SolidCylinderWithMassAboutEnd(
                                 PIN_MASS, ins.PIN_DIAMETER / 2, PIN_LENGTH, [0.0, 0.0, -1.0]))
    X_RT = ins.tool_in_marker(model.X_ER)
    plant.WeldFrames(h.marker_frame, pin.body_frame(), RigidTransform(X_RT))
    pp, grey = ProximityProperties(), np.array([0.3, 0.3, 0.35, 1.0])
    AddContactMaterial(None, STIFFNESS, CoulombFriction(FRICTION, FRICTION), pp)
    pp.AddProperty("material", "relaxation_time", RELAXATION_TIME)
    X_pin = RigidTransform([0.0, 0.0, -PIN_LENGTH / 2])
    shape = Cylinder(ins.PIN_DIAMETER / 2, PIN_LENGTH)
    plant.RegisterCollisionGeometry(pin, X_pin, shape, "pin", pp)
    plant.RegisterVisualGeometry(pin, X_pin, shape, "pin", grey)
    adapter = ins.PIN_TIP - PIN_LENGTH - 0.01
    plant.RegisterVisualGeometry(pin, RigidTransform([0, 0, -PIN_LENGTH - adapter / 2]),
                                 Cylinder(0.02, adapter), "adapter", grey)
    num_plate = add_plate(plant, X_WP, holes)
    for k, i in zip(plant.GetJointActuatorIndices(), range(len(KP))):
        plant.get_joint_actuator(k).set_controller_gains(PdControllerGains(p=KP[i], d=KD[i]))
    plant.Finalize()
    gc_context = plant.CreateDefaultContext()
    set_kinematic_errors(plant, gc_context, h, model, e_true)
    gravity = builder.AddSystem(GravityCompensation(plant, gc_context))
    builder.Connect(plant.get_state_output_port(h.model_instance), gravity.get_input_port())
    builder.Connect(gravity.get_output_port(), plant.get_actuation_input_port(h.model_instance))
    return ContactPlant(plant, scene_graph, h, pin, X_RT, num_plate)


def contact_monitor(plant, pin, X_WH, log: list):
    """A ``Simulator`` monitor appending, each step, the raw values (time, pin origin in W
    (3, m), net contact force on the pin (3, N), number of contacts not involving the pin) to
    ``log``; :func:`monitor_log` turns them into the per-step table. The monitor runs every
    step (~3300 per insertion) and was half of an insertion's wall time: it does only the
    Drake calls in Python (plain floats, no numpy per contact) and leaves the arithmetic to one
    vectorised pass afterwards (the same operations in the same order: the same numbers)."""
    pin_index = pin.index()
    port = plant.get_contact_results_output_port()

    def monitor(root):
        c = plant.GetMyContextFromRoot(root)
        results = port.Eval(c)
        fx = fy = fz = 0.0
        others = 0
        for k in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(k)
            sign = (info.bodyB_index() == pin_index) - (info.bodyA_index() == pin_index)
            if sign:
                f = info.contact_force().tolist()
                fx, fy, fz = fx + sign * f[0], fy + sign * f[1], fz + sign * f[2]
            else:
                others += 1
        px, py, pz = plant.EvalBodyPoseInWorld(c, pin).translation().tolist()
        log.append((root.get_time(), px, py, pz, fx, fy, fz, others))
        return EventStatus.Succeeded()
    return monitor


def monitor_log(log: list, X_WH) -> np.ndarray:
    """(steps, 5) from a :func:`contact_monitor` log: time, tip depth below the entrance of
    ``X_WH`` (m), axial force on the pin (N, + = pushing it out), lateral force (N), number of
    contacts not involving the pin."""
    n_W, o_W = X_WH[:3, 2], X_WH[:3, 3]
    raw = np.array(log, float).reshape(-1, 8)
    P, F = raw[:, 1:4], raw[:, 4:7]
    # row by row as `(p − o) @ n` and `norm(v)` compute them (3-term sums, left to right)
    depth = -((P - o_W) * n_W).sum(axis=1)
    f_axis = (F * n_W).sum(axis=1)
    V = F - f_axis[:, None] * n_W
    return np.column_stack([raw[:, 0], depth, f_axis, np.sqrt((V * V).sum(axis=1)), raw[:, 7]])


def verdict(L: np.ndarray, free: float, t_end: float, cfg) -> dict:
    """The insertion verdict of the module docstring from a monitor log ``L`` up to ``t_end``
    (final depth = mean over its last 50 ms) and the contact-free depth ``free`` (m)."""
    final = float(np.mean(L[L[:, 0] > t_end - 0.05, 1]))
    peak = float(L[:, 2].max())
    ok = free - final <= cfg.depth_tolerance_mm * 1e-3 and peak < cfg.max_force_N
    return {"inserted": bool(ok), "peak_force_N": peak, "peak_lateral_N": float(L[:, 3].max()),
            "final_depth_mm": final * 1e3, "free_depth_mm": float(free) * 1e3,
            "other_contacts": int(L[:, 4].max())}


class InsertionSim:
    """The contact diagram for an actual robot (``model`` + ``e_true``) and a plate at ``X_WP``
    (rings for ``holes``, None = all), built once; :meth:`insert` runs one insertion."""

    def __init__(self, model: KinematicModel, e_true, X_WP, cfg=None, holes=None,
                 meshcat: Meshcat | None = None):
        if model.num_joints != len(KP):
            from drake_calib.errors import InputError
            raise InputError(f"insertion --contact: the joint gains are tuned for 6-joint arms; "
                             f"{model.geometry.name!r} has {model.num_joints} joints (the "
                             "geometric evaluation runs without --contact)")
        self.cfg, self.model, self.e_true = cfg or ins.ContactConfig(), model, e_true
        builder = DiagramBuilder()
        cp = add_contact_plant(builder, model, e_true, X_WP, holes)
        plant, scene_graph, h = cp.plant, cp.scene_graph, cp.handles
        self.X_RT, self.num_plate_geometries = cp.X_RT, cp.num_plate_geometries
        n = plant.num_positions()
        self.source = builder.AddSystem(TrajectorySource(
            PiecewisePolynomial.FirstOrderHold([0.0, 1.0], np.zeros((n, 2))), 1))
        builder.Connect(self.source.get_output_port(),
                        plant.get_desired_state_input_port(h.model_instance))
        self.visualizer = (None if meshcat is None else
                           MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat))
        self.diagram, self.plant, self.handles, self.pin = builder.Build(), plant, h, cp.pin

    def insert(self, t, q, X_WH) -> dict:
        """Simulate the joint path (t, q) against the actual hole ``X_WH``; see the module doc.
        The result's ``log`` columns: time, tip depth (m), axial force (N, + = pushing the pin
        out), lateral force (N), number of contacts not involving the pin."""
        cfg, plant = self.cfg, self.plant
        self.source.UpdateTrajectory(PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
            t, q.T, np.zeros(q.shape[1]), np.zeros(q.shape[1])))
        context = self.diagram.CreateDefaultContext()
        pc = plant.GetMyMutableContextFromRoot(context)
        set_kinematic_errors(plant, pc, self.handles, self.model, self.e_true)
        plant.SetPositions(pc, q[0])
        log = []
        simulator = Simulator(self.diagram, context)
        simulator.set_monitor(contact_monitor(plant, self.pin, X_WH, log))
        wall = time.perf_counter()
        simulator.AdvanceTo(float(t[-1]))
        wall = time.perf_counter() - wall
        L = monitor_log(log, X_WH)
        free = -((self.model.poses(q[-1], self.e_true)[0] @ self.X_RT)[:3, 3] - X_WH[:3, 3]) \
            @ X_WH[:3, 2]
        return {**verdict(L, free, float(t[-1]), cfg), "sim_time_s": float(t[-1]),
                "wall_time_s": wall, "log": L}


def _record(model, e_true, e_models, X_WP, frames, plans, hole, sc) -> list[tuple]:
    """``(path, html)`` of a Meshcat recording of ``hole`` inserted by each model, for the folder
    ``sc.meshcat_html`` (written by the caller with the other outputs)."""
    meshcat, pages = Meshcat(), []
    sim = InsertionSim(model, e_true, X_WP, sc.contact_config, holes=[hole], meshcat=meshcat)
    directory = check_output_folder(sc.meshcat_html)
    for label, (targets, joints) in plans.items():
        t, q = approach_joints(model, e_models[label], targets[hole], sim.X_RT, joints[hole],
                               sim.cfg)
        sim.visualizer.StartRecording()
        sim.insert(t, q, frames[hole])
        sim.visualizer.StopRecording()
        sim.visualizer.PublishRecording()
        pages.append((directory / f"insertion-{label}-{hole}.html", meshcat.StaticHtml()))
        sim.visualizer.DeleteRecording()
    return pages


def run_contact(model, e_true, e_models: dict, X_WP, frames, plans, holes, sc, say,
                jobs: int = 1) -> dict:
    """Simulate ``sc.contact_holes`` with every model of ``plans`` ({label: (targets, joints)});
    updates the per-hole entries of ``holes`` in place and returns the timing summary. ``jobs``
    > 1 simulates the holes in that many forked worker processes, each with the diagram built
    here (every insertion starts from a fresh Context: the same results)."""
    from drake_calib.parallel import run_tasks
    wanted = {h for h in sc.contact_holes if ins.parse_hole(h)}   # checked by validate_scenario
    names = [h for h in ins.hole_names() if h in wanted]
    build = time.perf_counter()
    sim = InsertionSim(model, e_true, X_WP, sc.contact_config, holes=names)
    build = time.perf_counter() - build
    entries = [e for e in holes if e["hole"] in names]
    totals = [0.0, 0.0]

    def report(i, results):
        entry, h = entries[i], entries[i]["hole"]
        for label, r in results:
            totals[0] += r["sim_time_s"]
            totals[1] += r["wall_time_s"]
            entry[label].update({k: r[k] for k in ("peak_force_N", "peak_lateral_N",
                                                   "final_depth_mm", "free_depth_mm")})
            entry[label]["inserted_contact"] = r["inserted"]
            if r["other_contacts"]:
                say(f"warning: {h} {label}: {r['other_contacts']} contacts not involving the pin")
            say(f"{h} {label}: {'inserted' if r['inserted'] else 'FAILED'}, peak "
                f"{r['peak_force_N']:.1f} N, depth {r['final_depth_mm']:.2f} mm")

    run_tasks(_insert_hole, [e["hole"] for e in entries], jobs, on_result=report,
              shared=(sim, model, e_models, frames, plans))
    sim_time, wall = totals
    out = {"contact_holes": names, "real_time_factor": sim_time / wall if wall else None,
           "contact_sim_time_s": sim_time, "contact_wall_time_s": wall,
           "contact_build_time_s": build}
    if sc.meshcat_html and names:
        worst = max(names, key=lambda h: next(e["nominal"]["misalignment_mm"] for e in holes
                                              if e["hole"] == h))
        out["meshcat_pages"] = _record(model, e_true, e_models, X_WP, frames, plans, worst, sc)
    return out


def _insert_hole(hole: str) -> list:
    """Both models' insertions of ``hole`` (a task of :func:`run_contact`): [(label, result
    without its log)]."""
    from drake_calib.parallel import shared
    sim, model, e_models, frames, plans = shared()
    out = []
    for label, (targets, joints) in plans.items():
        t, q = approach_joints(model, e_models[label], targets[hole], sim.X_RT, joints[hole],
                               sim.cfg)
        r = sim.insert(t, q, frames[hole])
        r.pop("log")
        out.append((label, r))
    return out
