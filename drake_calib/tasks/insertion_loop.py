"""Pin insertion through the closed-loop Diagram, with contact (issue 16; ``insertion --contact
--guidance tracker``).

One Diagram per arm, built once, one Context per hole (the contact plant of
:mod:`~drake_calib.tasks.insertion_contact`: SAP point contact, joint PD, gravity compensation,
the plate's rings)::

    open loop: CartesianReference ─X_MR, V_MR─▶ ModelIK ─desired_state─▶ plant (PD)
    guided:    CartesianReference ─▶ TrackerGuidance ─▶ CorrectionLatch ─▶ ModelIK ─▶ plant
               CartesianReference ─segment─▶ SegmentGate ─▶ freeze, latch
    plant ─body_poses─▶ OpticalTracker ─measured_poses, valid─▶ TrackerGuidance

Arms:

* ``nominal`` / ``calibrated`` — open loop: :class:`~drake_calib.systems.ik_system.ModelIK` on
  the nominal / calibrated model (frame M = W, the robot's nominal base frame), commanded the
  hole's marker poses of :func:`~drake_calib.tasks.insertion.plan` (teaching by the robot's
  encoders and its model). Per hole: hold 0.2 s at the approach pose, the commanded pin moves
  along its commanded axis from ``approach_mm`` above the entrance to ``depth_mm`` inside
  (min-jerk, peak ``speed_mm_s``), hold 0.5 s — the joint path of today's
  ``insertion --contact``, now solved every IK step — then retract to the approach pose in
  ``retract_s``. (IK every ``ik_time_step_s`` = 8 ms, first-order hold between: < 1 µm at
  20 mm/s.)
* ``guided`` — ModelIK on the *nominal* model seen from the tracker (M = the tracker frame, the
  base where the cell drawing puts it), the command corrected by
  :class:`~drake_calib.systems.guidance.TrackerGuidance` from an
  :class:`~drake_calib.systems.tracker.OpticalTracker` in the Diagram that sees the marker
  (40 Hz, Gaussian noise of its distance band, seeded per hole). No kinematic model enters the
  targets: the three taught holes are *measured by the tracker* (:func:`teach_by_tracker`: the
  actual robot holds the pin in H11, H41, H16; each taught marker pose is the mean of
  ``teach_samples`` tracker samples) and interpolated in M as the study does
  (:func:`plan_in_tracker_frame`). Per hole: from the approach pose the pin descends (min-jerk,
  peak ``speed_mm_s``) to ``latch_height_mm`` above the entrance while the guidance closes the
  nominal model's error (8–12 mm and up to 1.8° against the tracker-taught targets), dwells
  ``settle_s`` plus ``average_samples`` tracker periods, then the correction is **latched**
  (:class:`~drake_calib.systems.guidance.CorrectionLatch`: the mean of the guided command over
  the last ``average_samples`` samples at rest, held in M) and the guidance frozen, and the pin
  goes in the remaining ``latch_height_mm + depth_mm``, holds 0.5 s and retracts.

**Why latch, why that low, why average.** (Measured on this cell, nominal UR10, hidden errors of
seed 0.) The tracker's orientation noise (0.05° per axis) levered to the pin tip, 153 mm from
the marker, is 0.13 mm per axis — the radial clearance is 0.15 mm — so the correction cannot
stay live during the insert (and in contact the marker is moved by the hole, not by the model).
Frozen, it must stay right over the rest of the stroke, and it does not over long strokes: the
nominal model's error changes by 0.30–0.64 mm over the 28 mm stroke (axis-twist errors act in
proportion to the joint motion), 0.12–0.30 mm when the correction is held in M; over the last
2 mm to the entrance the change is hundredths of a millimetre, and inside the hole the walls
guide the pin. The guidance's own filter (K = 0.5) passes 0.58 of the noise; the mean of 20
samples at rest brings it to about 0.22. All 24 holes, guided: latched 2 mm above the entrance
with the mean, 24/24 go in at 0 N (the tip within 0.09 mm of the axis where it enters); without
the mean 3 jam; latched 19 mm above, 4 jam.

**Verdicts** as :mod:`~drake_calib.tasks.insertion_contact` (at the end of the hold: final depth
within ``depth_tolerance_mm`` of the contact-free depth of the commanded joints, peak axial force
below ``max_force_N``), plus ``misalignment_mm`` / ``tilt_deg`` / ``fits_geometric`` of the
joints the loop commands at the end of the hold (the study's δ, on the actual robot; for the open
loop arms the planned joints' values), for the guided arm ``entry_misalignment_mm`` (the tip's
distance from the hole axis for the latched command at the latch pose, i.e. where it enters)
and, after the retract, ``retracted`` (the tip is back above the entrance).

**Line of sight.** The :class:`~drake_calib.systems.tracker.OpticalTracker` has no occlusion
model: it sees a marker in range and field of view whatever stands between. At the latch instant
of every guided hole :func:`line_of_sight_clearance` measures the clearance of the straight
sight line (tracker → marker origin, its last 10 mm left out) from every collision geometry of
the contact scene (the robot's link cylinders, the pin, the plate): > 0 means nothing of the
scene crosses it there (the marker's own body and its facing are not modelled).
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Optional

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_calib.errors import InputError
from drake_calib.model.plant import set_kinematic_errors
from drake_calib.model.poses import exp_so3, invert, make_pose
from drake_calib.systems.cartesian import (CartesianPath, CartesianReference, Dwell, Line,
                                           SegmentGate, TimeScaling)
from drake_calib.systems.guidance import (HOLDING, REFUSED, TRACKING, CorrectionLatch,
                                          TrackerGuidance)
from drake_calib.systems.ik_system import ModelIK
from drake_calib.systems.robot import mean_pose
from drake_calib.systems.tracker import (OpticalTrackerConfig, add_tracker_with_noise, band_sigma,
                                         visible)
from drake_calib.tasks import insertion as ins
from drake_calib.tasks.insertion import LoopConfig
from drake_calib.tasks.ik import solve_ik
from drake_calib.tasks.insertion_contact import (HOLD_AFTER_S, HOLD_BEFORE_S, add_contact_plant,
                                                 contact_monitor, monitor_log, verdict)

ARMS = ("nominal", "calibrated", "guided")
STATUS = {TRACKING: "tracking", HOLDING: "holding", REFUSED: "refused"}
_SIGHT_STEP, _SIGHT_END, _SIGHT_THRESHOLD = 0.005, 0.010, 0.25   # m


def look_at(position, target) -> np.ndarray:
    """X_WM of a tracker at ``position`` (m) whose cameras (+z of M) look at ``target``."""
    from drake_calib.tasks.path_accuracy import look_at as _look_at
    return _look_at(position, target)


def tracker_config(loop: LoopConfig) -> OpticalTrackerConfig:
    """The tracker of the cell: the default OpticalTracker (40 Hz, bands, 0.05°) at
    ``tracker_position_mm`` looking at ``tracker_target_mm``."""
    return OpticalTrackerConfig(X_WM=look_at(np.asarray(loop.tracker_position_mm) * 1e-3,
                                             np.asarray(loop.tracker_target_mm) * 1e-3))


# ---------------------------------------------------------------------------- teaching, plan
def teach_by_tracker(model_M, e_true, taught: dict, config: OpticalTrackerConfig, samples: int,
                     rng: np.random.Generator) -> dict:
    """``{hole: X_MR}``: the tracker's mean of ``samples`` samples of the actual marker at each
    taught configuration (``taught``: joints of the actual robot, pin in the hole), with the
    tracker's noise law (Gaussian, the band's σ per axis, ``orientation_sigma``). InputError if
    the tracker cannot see a taught marker."""
    out = {}
    for h, q in taught.items():
        X = model_M.poses(q, e_true)[0]
        p = X[:3, 3]
        if not visible(p, config)[0]:
            raise InputError(f"insertion: the tracker cannot see the marker at the taught hole {h} "
                             f"({np.round(p * 1e3, 1).tolist()} mm in its frame); move it "
                             "(loop.tracker_position_mm, loop.tracker_target_mm)")
        sigma = band_sigma(float(np.linalg.norm(p)), config)
        S = np.tile(X, (samples, 1, 1))
        S[:, :3, 3] += sigma * rng.standard_normal((samples, 3))
        S[:, :3, :3] = exp_so3(config.orientation_sigma * rng.standard_normal((samples, 3))) \
            @ X[:3, :3]
        out[h] = mean_pose(S)
    return out


def plan_in_tracker_frame(measured: dict, X_RT) -> dict:
    """``{hole: X_MR target}`` from the measured taught marker poses (:func:`teach_by_tracker`):
    the taught tips interpolated (:func:`~drake_calib.tasks.insertion.interpolate_holes`) at
    H11's measured orientation, as :func:`~drake_calib.tasks.insertion.plan` does with a
    model's FK."""
    X_MT = {h: X @ X_RT for h, X in measured.items()}
    tips = ins.interpolate_holes(*(X_MT[h][:3, 3] for h in ins.TEACH_HOLES))
    return {h: make_pose(X_MT["H11"][:3, :3], t) @ invert(X_RT) for h, t in tips.items()}


# ---------------------------------------------------------------------------- one hole's path
@dataclasses.dataclass
class HoleProgram:
    """A hole's Cartesian path and the instants that matter (s from its start)."""
    path: CartesianPath
    t_latch: Optional[float]           # guided: the latch (end of the dwell at the latch pose)
    t_verdict: float                   # the end of the hold in the hole
    latch_segments: tuple              # segments during which the correction is latched


def _ceil(t: float, period: float) -> float:
    return period * math.ceil(t / period - 1e-9)


def hole_program(X_target, X_RT, cfg, loop: LoopConfig, *, guided: bool,
                 period: float = 1.0 / 40.0) -> HoleProgram:
    """The marker path of one hole (module docstring) for a planned marker pose ``X_target``
    (pin tip ``ins.DEPTH`` deep, commanded pin axis z of ``X_target·X_RT``)."""
    axis = -(X_target @ X_RT)[:3, 2]                 # out of the hole, as commanded
    s0, s1 = cfg.approach_mm * 1e-3 + ins.DEPTH, ins.DEPTH - cfg.depth_mm * 1e-3

    def back(s):
        X = np.array(X_target, float)
        X[:3, 3] += s * axis
        return X
    X_up, X_in = back(s0), back(s1)
    v = cfg.speed_mm_s * 1e-3
    retract = Line(X_in, X_up, TimeScaling.min_jerk(loop.retract_s))
    if not guided:
        T = 1.875 * (s0 - s1) / v
        segs = [Dwell(X_up, HOLD_BEFORE_S), Line(X_up, X_in, TimeScaling.min_jerk(T)),
                Dwell(X_in, HOLD_AFTER_S), retract]
        return HoleProgram(CartesianPath(segs), None, HOLD_BEFORE_S + T + HOLD_AFTER_S, ())
    s_l = ins.DEPTH + loop.latch_height_mm * 1e-3
    X_l = back(s_l)
    T1 = _ceil(1.875 * (s0 - s_l) / v, period)
    dwell = _ceil(loop.settle_s + loop.average_samples * period, period)
    T2 = 1.875 * (s_l - s1) / v
    segs = [Line(X_up, X_l, TimeScaling.min_jerk(T1)), Dwell(X_l, dwell),
            Line(X_l, X_in, TimeScaling.min_jerk(T2)), Dwell(X_in, HOLD_AFTER_S), retract]
    return HoleProgram(CartesianPath(segs), T1 + dwell, T1 + dwell + T2 + HOLD_AFTER_S, (2, 3, 4))


# ---------------------------------------------------------------------------- the Diagram
def line_of_sight_clearance(query, p_from, p_to, *, ignore_end: float = _SIGHT_END,
                            step: float = _SIGHT_STEP,
                            threshold: float = _SIGHT_THRESHOLD) -> float:
    """The smallest signed distance (m) from the points of the segment ``p_from`` → ``p_to``
    (every ``step``, its last ``ignore_end`` left out) to any geometry of ``query`` (a SceneGraph
    QueryObject), capped at ``threshold``; < 0 means the segment passes through a geometry."""
    p_from, p_to = np.asarray(p_from, float), np.asarray(p_to, float)
    L = float(np.linalg.norm(p_to - p_from))
    u = (p_to - p_from) / L
    best = threshold
    for s in np.arange(0.0, max(L - ignore_end, 0.0), step):
        for r in query.ComputeSignedDistanceToPoint(p_from + s * u, threshold):
            best = min(best, float(r.distance))
    return best


class LoopInsertionSim:
    """The contact Diagram of one arm (module docstring), built once; :meth:`insert` runs one
    hole in a fresh Context.

    ``ik_model``/``ik_errors``: the model (its frame M is the frame of the commands) and errors
    the IK solves on; ``tracker`` (an OpticalTrackerConfig) makes it the guided arm."""

    def __init__(self, model, e_true, X_WP, *, ik_model, ik_errors=None, cfg=None,
                 loop: LoopConfig | None = None, holes=None,
                 tracker: OpticalTrackerConfig | None = None):
        if model.num_joints != 6:
            raise InputError(f"insertion --contact: the joint gains are tuned for 6-joint arms; "
                             f"{model.geometry.name!r} has {model.num_joints} joints")
        self.cfg, self.loop = cfg or ins.ContactConfig(), loop or LoopConfig()
        self.model, self.e_true, self.guided = model, e_true, tracker is not None
        self.tracker_config = tracker
        t0 = time.perf_counter()
        builder = DiagramBuilder()
        cp = add_contact_plant(builder, model, e_true, X_WP, holes)
        self.plant, self.scene_graph, self.handles, self.pin = (cp.plant, cp.scene_graph,
                                                                cp.handles, cp.pin)
        self.X_RT = cp.X_RT
        placeholder = CartesianPath([Dwell(np.eye(4), 1.0)])
        self.reference = builder.AddNamedSystem("cartesian_reference",
                                                CartesianReference(placeholder))
        self.ik = builder.AddNamedSystem("ik", ModelIK(
            ik_model, ik_errors, q0=np.zeros(6), time_step=self.loop.ik_time_step_s))
        ref, ik = self.reference, self.ik
        self.guidance = self.latch = self.tracker = None
        if self.guided:
            self.period = 1.0 / tracker.rate_hz
            self.tracker = add_tracker_with_noise(
                builder, self.plant, [(self.handles.marker_body, np.eye(4))], tracker)
            g = self.guidance = builder.AddNamedSystem("guidance", TrackerGuidance(
                period=self.period, gain=self.loop.gain, gradient_gain=0.0,
                max_step_position=self.loop.max_step_position_mm * 1e-3,
                max_step_angle=math.radians(self.loop.max_step_angle_deg)))
            gate = builder.AddNamedSystem("latch_gate", SegmentGate((2, 3, 4)))
            la = self.latch = builder.AddNamedSystem("correction_latch", CorrectionLatch(
                period=self.period, window=self.loop.average_samples))
            builder.Connect(ref.get_segment_output_port(), gate.get_input_port())
            builder.Connect(ref.get_pose_output_port(), g.get_desired_input_port())
            builder.Connect(ref.get_velocity_output_port(), g.get_desired_velocity_input_port())
            builder.Connect(self.tracker.get_measured_poses_output_port(),
                            g.get_measured_poses_input_port())
            builder.Connect(self.tracker.get_valid_output_port(), g.get_valid_input_port())
            builder.Connect(gate.get_output_port(), g.get_freeze_input_port())
            builder.Connect(ref.get_pose_output_port(), la.get_desired_input_port())
            builder.Connect(ref.get_velocity_output_port(), la.get_desired_velocity_input_port())
            builder.Connect(g.get_command_output_port(), la.get_guided_input_port())
            builder.Connect(g.get_command_velocity_output_port(),
                            la.get_guided_velocity_input_port())
            builder.Connect(gate.get_output_port(), la.get_latch_input_port())
            builder.Connect(la.get_command_output_port(), ik.get_pose_input_port())
            builder.Connect(la.get_command_velocity_output_port(), ik.get_velocity_input_port())
        else:
            builder.Connect(ref.get_pose_output_port(), ik.get_pose_input_port())
            builder.Connect(ref.get_velocity_output_port(), ik.get_velocity_input_port())
        builder.Connect(ik.get_desired_state_output_port(),
                        self.plant.get_desired_state_input_port(self.handles.model_instance))
        self.diagram = builder.Build()
        self.build_time_s = time.perf_counter() - t0

    def start_joints(self, program: HoleProgram, q_near) -> np.ndarray:
        """The joints the IK gives the program's first command, near ``q_near``."""
        q, info = solve_ik(self.ik.kinematics, self.ik.errors, program.path.start, q_near)
        if not info.converged:
            raise RuntimeError(f"IK of the approach pose failed: {info.message}")
        return q

    def insert(self, program: HoleProgram, q_start, X_WH, *, seed: int = 0) -> dict:
        """Run one hole (``program`` in the IK's frame M) from rest at ``q_start`` against the
        actual hole ``X_WH``: the verdict at the end of the hold, the loop's misalignment there,
        the retract, and for the guided arm the guidance's state and the line of sight at the
        latch."""
        plant, h = self.plant, self.handles
        self.reference.set_path(program.path)
        context = self.diagram.CreateDefaultContext()
        if self.guided:
            self.diagram.SetRandomContext(context, RandomGenerator(seed))
        pc = plant.GetMyMutableContextFromRoot(context)
        set_kinematic_errors(plant, pc, h, self.model, self.e_true)   # after SetRandomContext
        plant.SetPositions(pc, h.model_instance, q_start)
        self.ik.set_initial_positions(self.ik.GetMyMutableContextFromRoot(context), q_start)
        log, out = [], {}
        simulator = Simulator(self.diagram, context)
        simulator.set_monitor(contact_monitor(plant, self.pin, X_WH, log))
        wall = time.perf_counter()
        ik_ctx = self.ik.GetMyContextFromRoot(context)
        n_W, o_W = X_WH[:3, 2], X_WH[:3, 3]
        if program.t_latch is not None:
            simulator.AdvanceTo(program.t_latch)
            out.update(self._at_latch(context))
            simulator.AdvanceTo(program.t_latch + 2.0 * self.ik.time_step)   # latched, solved
            q = np.array(self.ik.get_desired_state_output_port().Eval(ik_ctx))[:6]
            d = (self.model.poses(q, self.e_true)[0] @ self.X_RT)[:3, 3] - o_W
            out["entry_misalignment_mm"] = float(np.linalg.norm(d - (d @ n_W) * n_W)) * 1e3
        simulator.AdvanceTo(program.t_verdict)
        q_cmd = np.array(self.ik.get_desired_state_output_port().Eval(ik_ctx))[:6]
        ik_valid = bool(self.ik.get_valid_output_port().Eval(ik_ctx)[0] > 0.5)
        simulator.AdvanceTo(program.path.end_time)
        wall = time.perf_counter() - wall
        L = monitor_log(log, X_WH)
        X_WR = self.model.poses(q_cmd, self.e_true)[0]
        free = -((X_WR @ self.X_RT)[:3, 3] - o_W) @ n_W
        before = L[:, 0] <= program.t_verdict + 1e-9
        r = verdict(L[before], free, program.t_verdict, self.cfg)
        ev = ins.pin_errors(ins.pin_in_hole(X_WH) @ invert(self.X_RT), X_WR, self.X_RT, n_W)
        retract = L[~before]
        out.update(r, misalignment_mm=ev["misalignment"] * 1e3, tilt_deg=math.degrees(ev["tilt"]),
                   depth_error_mm=ev["depth_error"] * 1e3, fits_geometric=ev["fits"],
                   ik_valid=ik_valid, retracted=bool(len(retract) and retract[-1, 1] < 0.0),
                   retract_peak_force_N=float(np.abs(retract[:, 2]).max()) if len(retract)
                   else 0.0, sim_time_s=program.path.end_time, wall_time_s=wall, log=L)
        return out

    def _at_latch(self, context) -> dict:
        """The guidance's correction and status and the line of sight, just before the latch."""
        g_ctx = self.guidance.GetMyContextFromRoot(context)
        c = np.array(self.guidance.get_correction_output_port().Eval(g_ctx))
        status = float(self.guidance.get_status_output_port().Eval(g_ctx)[0])
        sg_ctx = self.scene_graph.GetMyContextFromRoot(context)
        query = self.scene_graph.get_query_output_port().Eval(sg_ctx)
        pc = self.plant.GetMyContextFromRoot(context)
        p_marker = self.plant.EvalBodyPoseInWorld(pc, self.handles.marker_body).translation()
        sight = line_of_sight_clearance(query, self.tracker_config.X_WM[:3, 3], p_marker)
        return {"correction_mm": float(np.linalg.norm(c[:3]) * 1e3),
                "correction_deg": math.degrees(float(np.linalg.norm(c[3:]))),
                "guidance_status": STATUS.get(status, str(status)),
                "line_of_sight_mm": sight * 1e3}


# ---------------------------------------------------------------------------- the study
_KEPT = ("peak_force_N", "peak_lateral_N", "final_depth_mm", "free_depth_mm")


def _empty_guided() -> dict:
    keys = ("misalignment_mm", "tilt_deg", "depth_error_mm", "fits_geometric",
            "entry_misalignment_mm", "inserted",
            "inserted_contact", "peak_force_N", "peak_force_n", "peak_lateral_N",
            "final_depth_mm", "free_depth_mm", "retracted", "correction_mm", "correction_deg",
            "guidance_status", "line_of_sight_mm")
    return dict.fromkeys(keys)


def run_loop_contact(model, e_true, e_models: dict, X_WP, frames, plans, holes, taught, sc,
                     say) -> dict:
    """Simulate ``sc.contact_holes`` with the three arms through the closed-loop Diagram;
    updates the per-hole entries of ``holes`` in place (``guided`` added) and returns the
    summary (timings per arm, the tracker, the loop settings)."""
    loop, cfg = sc.loop, sc.contact_config
    wanted = set(sc.contact_holes)
    names = [h for h in ins.hole_names() if h in wanted]
    tc = tracker_config(loop)
    X_MW = invert(tc.X_WM)
    model_M = model.with_frames(X_MB=X_MW @ model.X_MB)
    rng = np.random.default_rng([sc.random_seed, 16])
    measured = teach_by_tracker(model_M, e_true, taught, tc, loop.teach_samples, rng)
    targets_M = plan_in_tracker_frame(measured, ins.tool_in_marker(model.X_ER))
    arms = {}
    for e in holes:
        e["guided"] = _empty_guided()
    for arm in ARMS:
        say(f"building the {arm} arm's closed-loop Diagram ...")
        guided = arm == "guided"
        sim = LoopInsertionSim(model, e_true, X_WP, cfg=cfg, loop=loop, holes=names,
                               ik_model=model_M if guided else model,
                               ik_errors=None if guided else e_models[arm],
                               tracker=tc if guided else None)
        stats = {"sim_time_s": 0.0, "wall_time_s": 0.0, "build_time_s": sim.build_time_s}
        for k, entry in enumerate(e for e in holes if e["hole"] in wanted):
            h = entry["hole"]
            target = targets_M[h] if guided else plans[arm][0][h]
            program = hole_program(target, sim.X_RT, cfg, loop, guided=guided,
                                   period=1.0 / tc.rate_hz)
            q0 = sim.start_joints(program, plans["nominal" if guided else arm][1][h])
            r = sim.insert(program, q0, frames[h], seed=1000 * sc.random_seed
                           + ins.hole_names().index(h) + 1)
            stats["sim_time_s"] += r["sim_time_s"]
            stats["wall_time_s"] += r["wall_time_s"]
            d = entry[arm]
            if guided:
                d.update({k2: r[k2] for k2 in ("misalignment_mm", "tilt_deg", "depth_error_mm",
                                               "fits_geometric", "entry_misalignment_mm",
                                               "correction_mm",
                                               "correction_deg", "guidance_status",
                                               "line_of_sight_mm")})
            d.update({k2: r[k2] for k2 in _KEPT})
            d.update(inserted_contact=r["inserted"], inserted=r["inserted"],
                     peak_force_n=r["peak_force_N"], retracted=r["retracted"])
            if r["other_contacts"]:
                say(f"warning: {h} {arm}: {r['other_contacts']} contacts not involving the pin")
            extra = (f", |δ| at entry {r['entry_misalignment_mm']:.3f} mm, at the bottom "
                     f"{r['misalignment_mm']:.3f} mm, sight {r['line_of_sight_mm']:.0f} mm"
                     if guided else "")
            say(f"{h} {arm}: {'inserted' if r['inserted'] else 'FAILED'}, peak "
                f"{r['peak_force_N']:.1f} N, depth {r['final_depth_mm']:.2f} mm{extra}")
        stats["real_time_factor"] = (stats["sim_time_s"] / stats["wall_time_s"]
                                     if stats["wall_time_s"] else None)
        arms[arm] = stats
    pages = []
    if sc.meshcat_html and names:     # the open-loop recordings of today's contact run
        from drake_calib.tasks.insertion_contact import _record
        worst = max(names, key=lambda h: next(e["nominal"]["misalignment_mm"] for e in holes
                                              if e["hole"] == h))
        pages = _record(model, e_true, e_models, X_WP, frames, plans, worst, sc)
    sim_time = sum(a["sim_time_s"] for a in arms.values())
    wall = sum(a["wall_time_s"] for a in arms.values())
    sight = [e["guided"]["line_of_sight_mm"] for e in holes if e["hole"] in wanted]
    return {"guidance": "tracker", "contact_holes": names,
            "real_time_factor": sim_time / wall if wall else None,
            "contact_sim_time_s": sim_time, "contact_wall_time_s": wall,
            "contact_build_time_s": sum(a["build_time_s"] for a in arms.values()),
            "arms": arms, "loop": dataclasses.asdict(loop),
            "tracker": {"position_mm": list(loop.tracker_position_mm),
                        "looking_at_mm": list(loop.tracker_target_mm), "rate_hz": tc.rate_hz,
                        "position_sigma_mm": [b[2] * 1e3 for b in tc.position_sigma_bands],
                        "orientation_sigma_deg": math.degrees(tc.orientation_sigma),
                        "occlusion_model": False,
                        "min_line_of_sight_mm": min(sight) if sight else None},
            "teaching_by_tracker": {"holes": list(ins.TEACH_HOLES),
                                    "samples": loop.teach_samples},
            **({"meshcat_pages": pages} if pages else {})}
