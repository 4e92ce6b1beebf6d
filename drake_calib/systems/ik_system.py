"""Inverse kinematics as a Drake system: a commanded marker pose in, joint targets out, solved
every control step on a given kinematic model (nominal, or calibrated: a KinematicModel and its
errors e).

:class:`ModelIK` reaches the commanded pose X_MR on ``model.poses(q, e)`` with
:func:`~drake_calib.tasks.ik.refine_ik` (Levenberg–Marquardt to 1e-9 m / 1e-8 rad), warm-started
from its previous solution plus the previous joint velocity times the step (one LM iteration for a
smooth path). If that does not converge it falls back to :func:`~drake_calib.tasks.ik.solve_ik`
(UR-like DH robots: the closed-form nominal branches, least motion from the previous solution,
refined on the model; other arms: damped least squares from the previous solution, then random
restarts). A solution is accepted only if it converged, lies within the joint limits and is no
further from the previous one than ``max_joint_speed × step`` (a branch flip is not a motion).
Otherwise the system **holds** the last good solution with zero velocity and acceleration and
reports ``valid = 0``.

**Why this and not Drake's ``DifferentialInverseKinematicsIntegrator``.** Measured with
``benchmarks/bench_closed_loop.py`` (this machine, 2 cores, shared: times vary by ~±30 % between
runs, the ranges are of three runs of the benchmark): the calibrated UR10 (errors of the study's
size) follows a 500 mm line at 0.25 m/s (trapezoid, 1 m/s²) at 1 ms steps, each IK alone; error
= the pose the calibrated model reaches at the output joints against the command of the same
instant; the integrator runs on a ``MultibodyPlant`` holding the same calibrated model in its
Context parameters (default ``DifferentialInverseKinematicsParameters``).

=====================================  =========  ========  ===========  ===================
solver                                 max pos.   max rad   µs per step  notes
=====================================  =========  ========  ===========  ===================
ModelIK: warm refine, plant (default)  1.4e-11 m  2.8e-12   410–430      solve 320 µs
ModelIK: warm refine, model (numpy)    1.4e-11 m  2.8e-12   1170–1470    same joints
ModelIK: ``solve_ik`` every step       1.8e-14 m  2.9e-15   1020–1330    UR closed form + LM
ModelIK: warm refine every 4 ms        4.5e-6 m   5.5e-9    110–125      first-order hold
DiffIK integrator                      2.5e-4 m   6.1e-10   140–300      one step late
DiffIK vs the pose of t_{k−1}          1.0e-7 m                          its own accuracy
DiffIK fed X(t + 1 ms)                 1.0e-7 m             140–240      known paths only
=====================================  =========  ========  ===========  ===================

The integrator is a velocity-level method whose output is its state: it reaches the previous
step's pose to 0.1 µm, so the plant gets the command one step late (0.25 mm along the path at
0.25 m/s) unless the reference is fed one step ahead — possible for a known path, not for the
tracker-corrected command, which is only known at its instant. It is 1.4–3× cheaper per step.
The default is the warm refine on the plant kinematics because it reaches the command of the
current instant to 1e-11 m, reports targets it cannot reach (``valid``) instead of drifting
towards them, chooses UR branches in closed form when it must re-seed, and runs on any
KinematicModel — with ``kinematics="model"`` also on non-geometric terms (the experiment's
best model has an elbow compliance) that no plant can hold. 0.33 ms per solve keeps the whole
loop (plant, controller, IK, tracker) at a real-time factor of 1.3–1.8. Where speed matters more
than the last micrometre, ``time_step=4e-3`` solves every 4 ms (4.5 µm between solves).

**Kinematics backend.** ``refine_ik`` only calls ``pose_and_joint_jacobian(q, e)``. With
``kinematics="plant"`` (the default for a geometric model) that call goes to a float
``MultibodyPlant`` realising the model (:func:`~drake_calib.model.plant.set_kinematic_errors`,
base at ``X_MB`` so its world is M), checked against the model to 1e-10 at construction: about
10 µs instead of ~140 µs for the model's numpy path (its per-joint ``np.cross`` calls dominate).
Most of the remaining 0.3 ms is ``refine_ik``'s own overhead (``lm_loop``, the inverse left
Jacobian per evaluation). ``kinematics="model"`` evaluates the KinematicModel itself (needed for non-geometric terms:
compliance, harmonics, scale).

**Timing of the output.** The solve is a direct-feedthrough output: at a sample instant t_k
(multiples of ``time_step``) the output is the solution for the *current* input X_MR(t_k), warm
started from the discrete state; the periodic discrete update at t_k latches that same value (a
cache entry: one solve per step). So a plant updating at t_k sees the joints of t_k, not of
t_{k−1} (a sampled output lags one step: 0.25 mm at 0.25 m/s and 1 ms). Between sample instants
(a time step larger than the plant's) the output is the latched solution extrapolated with its
joint velocity (first-order hold).

``solve_time`` and ``num_solves`` are wall-clock diagnostics of the solves (Python attributes,
not Context state).

Velocity and acceleration: with ``V_MR_desired`` connected, ``v = J⁺·[v; ω]`` at the solution
(J the model's exact joint Jacobian, damped pseudo-inverse); with ``A_MR_desired`` too,
``a = J⁺·([a; α] − J̇v)`` (J̇v by a forward difference of J along v). Unconnected, backward
differences of the solutions over the step.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from drake_calib.errors import InputError
from drake_calib.model.kinematic_model import KinematicModel
from drake_calib.model.plant import add_robot, set_kinematic_errors
from drake_calib.systems.cartesian import POSE_SIZE, pose_from_vector, python_value
from drake_calib.tasks.ik import IKInfo, refine_ik, solve_ik

KINEMATICS = ("auto", "plant", "model")
_PLANT_CHECK_TOL = 1e-10   # m and rad: the plant must reproduce the model to this


class PlantKinematics:
    """``pose_and_joint_jacobian`` of ``model`` with errors ``e`` evaluated by a float
    ``MultibodyPlant`` (world = M). Every other attribute is the model's, so
    :func:`~drake_calib.tasks.ik.solve_ik` and :func:`~drake_calib.tasks.ik.refine_ik` accept it
    in place of the model; the ``e`` they pass is ignored (it is fixed here)."""

    def __init__(self, model: KinematicModel, e=None, *, check_configurations: int = 5):
        self._model = model
        self._e = model.zero() if e is None else np.asarray(e, float).copy()
        plant = MultibodyPlant(0.0)
        handles = add_robot(plant, model.geometry, X_ER=model.X_ER, marker_mass=0.0)
        plant.Finalize()
        self._plant, self._handles = plant, handles
        self._context = plant.CreateDefaultContext()
        set_kinematic_errors(plant, self._context, handles, model, self._e, model.X_MB)
        self._q_index = handles.position_indices(plant)
        self._q_full = plant.GetPositions(self._context)
        self._world, self._frame = plant.world_frame(), handles.marker_frame
        rng = np.random.default_rng(0)
        lo, hi = model.geometry.sampling_limits()
        for q in rng.uniform(lo, hi, (check_configurations, model.num_joints)):
            X1, J1 = model.pose_and_joint_jacobian(q, self._e)
            X2, J2 = self.pose_and_joint_jacobian(q)
            diff = max(np.abs(X1 - X2).max(), np.abs(J1 - J2).max())
            if diff > _PLANT_CHECK_TOL:
                raise ValueError(f"the plant does not reproduce the model to 1e-10 (max "
                                 f"difference {diff:.3g})")

    def __getattr__(self, name):
        return getattr(self._model, name)

    @property
    def plant(self) -> MultibodyPlant:
        return self._plant

    def pose_and_joint_jacobian(self, q, e=None, tool: int = 0):
        """Marker pose X_MR (4×4) and the 6 × n Jacobian of [p; φ] in M w.r.t. q."""
        self._q_full[self._q_index] = q
        self._plant.SetPositions(self._context, self._q_full)
        X = self._plant.CalcRelativeTransform(self._context, self._world, self._frame)
        J = self._plant.CalcJacobianSpatialVelocity(
            self._context, JacobianWrtVariable.kQDot, self._frame, np.zeros(3), self._world,
            self._world)[:, self._q_index]
        return X.GetAsMatrix4(), np.vstack([J[3:], J[:3]])


def make_kinematics(model: KinematicModel, e=None, kinematics: str = "auto"):
    """The object ``ModelIK`` evaluates: a :class:`PlantKinematics` (``"plant"``; ``"auto"``
    when the model's errors are all geometric) or the model itself (``"model"``)."""
    if kinematics not in KINEMATICS:
        raise InputError(f"kinematics must be one of {KINEMATICS}, got {kinematics!r}")
    if kinematics == "model":
        return model
    try:
        return PlantKinematics(model, e)
    except ValueError:
        if kinematics == "plant":
            raise
        return model


@dataclasses.dataclass
class _Solution:
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    valid: float
    position_error: float
    angle_error: float
    iterations: int = 0


def _damped_pinv(J: np.ndarray, damping: float = 1e-6) -> np.ndarray:
    """Jᵀ (J Jᵀ + λ² I)⁻¹: the damped pseudo-inverse of a 6 × n Jacobian (λ = ``damping``)."""
    return J.T @ np.linalg.inv(J @ J.T + damping ** 2 * np.eye(J.shape[0]))


class ModelIK(LeafSystem):
    """Joint targets reaching a commanded marker pose on a kinematic model, every control step
    (see the module docstring for the method, the fall-back and the timing).

    .. pydrake_system::

        name: ModelIK
        input_ports:
        - X_MR_desired
        - V_MR_desired (optional)
        - A_MR_desired (optional)
        output_ports:
        - desired_state
        - desired_acceleration
        - valid
        - ik_error

    ``X_MR_desired``: 7 values, the commanded marker pose in the model's frame M (x, y, z m;
    qw, qx, qy, qz), as from :class:`~drake_calib.systems.cartesian.CartesianReference` or the
    tracker guidance. ``V_MR_desired``: 6 values ``[ω; v]`` in M; ``A_MR_desired``: ``[α; a]``.
    ``desired_state``: 2n values ``[q; v]`` (rad, rad/s) for ``InverseDynamicsController``'s
    ``desired_state`` or a plant's PD ``desired_state`` port. ``desired_acceleration``: n values
    (rad/s²). ``valid``: 1 when the output reaches the current command to tolerance, 0 when the
    command could not be reached (out of reach, not converged, joint limits, a jump beyond
    ``max_joint_speed``) and the last good solution is held with v = a = 0. ``ik_error``: the
    position (m) and angle (rad) error on the model of the last attempt at the command.

    Discrete state (one vector): the latched q, v, a, the time of the last latch, valid, the
    two errors and an ``initialized`` flag. Before the first solve q is ``q0``; the first solve
    is global (``solve_ik`` from ``q0``): start the robot at :meth:`initial_positions`.
    """

    def __init__(self, model: KinematicModel, e=None, *, q0, time_step: float = 1e-3,
                 lower=None, upper=None, tol_position: float = 1e-9, tol_rotation: float = 1e-8,
                 max_iterations: int = 10, max_joint_speed: float = math.pi,
                 kinematics: str = "auto", warm_start: bool = True):
        """Args:
            model: the kinematic model the joints are solved on (its frame M is the frame of the
                commands).
            e: its errors (SI, ``model``'s parameter order); None = nominal.
            q0: the joints at the start (the warm start of the first solve), rad.
            time_step: the control step (s): solves and latches at its multiples.
            lower, upper: joint limits (default the model's).
            tol_position, tol_rotation: IK tolerances (m, rad).
            max_iterations: LM iterations of the warm-started refine per step.
            max_joint_speed: rad/s; a solution further than this × step from the previous one
                is refused.
            kinematics: ``"auto"``, ``"plant"`` or ``"model"`` (module docstring).
            warm_start: False solves with ``solve_ik`` every step (the closed-form UR branches
                from scratch; for the benchmark).
        """
        super().__init__()
        if not isinstance(model, KinematicModel):
            raise TypeError(f"model must be a KinematicModel, got {type(model).__name__}")
        n = model.num_joints
        self._n = n
        self._model = model
        self._e = model.zero() if e is None else np.asarray(e, float).copy()
        if self._e.shape != (model.num_parameters,) or not np.all(np.isfinite(self._e)):
            raise InputError(f"ModelIK: e must be {model.num_parameters} finite values")
        q0 = np.asarray(q0, float).reshape(-1)
        if q0.shape != (n,) or not np.all(np.isfinite(q0)):
            raise InputError(f"ModelIK: q0 must be {n} finite joint values")
        if not (math.isfinite(time_step) and time_step > 0):
            raise InputError(f"ModelIK: time_step must be positive, got {time_step}")
        if not (max_joint_speed > 0 and max_iterations >= 1):
            raise InputError("ModelIK: max_joint_speed and max_iterations must be positive")
        g = model.geometry
        self._lower = g.lower if lower is None else np.asarray(lower, float)
        self._upper = g.upper if upper is None else np.asarray(upper, float)
        self._kin = make_kinematics(model, self._e, kinematics)
        self._step = float(time_step)
        self._tol = (float(tol_position), float(tol_rotation))
        self._max_iter = int(max_iterations)
        self._max_speed = float(max_joint_speed)
        self._warm = bool(warm_start)
        self._q0 = q0.copy()

        # state layout: q, v, a (n each), t_last, valid, e_pos, e_rot, initialized
        self._i_t, self._i_valid, self._i_err, self._i_init = 3 * n, 3 * n + 1, 3 * n + 2, 3 * n + 4
        x0 = np.concatenate([q0, np.zeros(2 * n), [-np.inf, 0.0, np.nan, np.nan, 0.0]])
        self._state = self.DeclareDiscreteState(x0)
        self._pose_port = self.DeclareVectorInputPort("X_MR_desired", POSE_SIZE)
        self._velocity_port = self.DeclareVectorInputPort("V_MR_desired", 6)
        self._acceleration_port = self.DeclareVectorInputPort("A_MR_desired", 6)
        self._solution = self.DeclareCacheEntry(
            "ik solution", ValueProducer(allocate=python_value,
                                         calc=self._calc_solution),
            {self.time_ticket(), self.all_input_ports_ticket(), self.xd_ticket()})
        deps = {self._solution.ticket()}
        self._desired_state_port = self.DeclareVectorOutputPort(
            "desired_state", BasicVector(2 * n), self._calc_desired_state, deps)
        self._desired_acceleration_port = self.DeclareVectorOutputPort(
            "desired_acceleration", BasicVector(n), self._calc_desired_acceleration, deps)
        self._valid_port = self.DeclareVectorOutputPort(
            "valid", BasicVector(1), lambda c, o: o.SetFromVector([self._solve(c).valid]), deps)
        self._error_port = self.DeclareVectorOutputPort(
            "ik_error", BasicVector(2), lambda c, o: o.SetFromVector(
                [self._solve(c).position_error, self._solve(c).angle_error]), deps)
        self.DeclarePeriodicDiscreteUpdateEvent(self._step, 0.0, self._latch)
        self.solve_time = 0.0      # wall time spent in solves (s) and their number, for timing
        self.num_solves = 0

    # ------------------------------------------------------------------ ports and accessors
    def get_pose_input_port(self):
        """``X_MR_desired`` (7)."""
        return self._pose_port

    def get_velocity_input_port(self):
        """``V_MR_desired`` (6, [ω; v]; optional)."""
        return self._velocity_port

    def get_acceleration_input_port(self):
        """``A_MR_desired`` (6, [α; a]; optional)."""
        return self._acceleration_port

    def get_desired_state_output_port(self):
        """``desired_state`` (2n: [q; v])."""
        return self._desired_state_port

    def get_desired_acceleration_output_port(self):
        """``desired_acceleration`` (n)."""
        return self._desired_acceleration_port

    def get_valid_output_port(self):
        """``valid`` (1)."""
        return self._valid_port

    def get_ik_error_output_port(self):
        """``ik_error`` (2: position m, angle rad)."""
        return self._error_port

    @property
    def model(self) -> KinematicModel:
        return self._model

    @property
    def errors(self) -> np.ndarray:
        return self._e.copy()

    @property
    def time_step(self) -> float:
        return self._step

    @property
    def kinematics(self):
        """What the solves evaluate (a :class:`PlantKinematics` or the model)."""
        return self._kin

    def initial_positions(self, X_MR) -> np.ndarray:
        """The joints the first step will output for the command ``X_MR`` (4×4): ``solve_ik``
        from ``q0``. Start the robot there. :class:`InputError` (a ValueError) if it does not
        converge: the first commanded pose is the user's, and it cannot be reached on this model."""
        q, info = self._global(np.asarray(X_MR, float), self._q0)
        if not info.converged:
            p_mm = np.round(np.asarray(X_MR, float)[:3, 3] * 1e3, 1).tolist()
            raise InputError(f"ModelIK: the first commanded pose (at {p_mm} mm) is not reachable "
                             f"on the model from q0 within the joint limits: {info.message}")
        return q

    def set_initial_positions(self, context, q) -> None:
        """Set the warm start of the first solve (this system's context)."""
        x = context.get_mutable_discrete_state(self._state).get_mutable_value()
        x[:self._n] = np.asarray(q, float)

    # ------------------------------------------------------------------ solving
    def _global(self, X, q_from):
        """The general IK from ``q_from``; a target no branch reaches inside the limits (the
        closed-form UR path raises) is an unconverged solve — ``valid`` = 0 — never an error
        inside a simulation."""
        try:
            return solve_ik(self._kin, self._e, X, q_from, self._lower, self._upper,
                            tol_pos=self._tol[0], tol_rot=self._tol[1])
        except ValueError as e:
            return np.asarray(q_from, float).copy(), IKInfo(False, 0, math.nan, math.nan, str(e))

    def _solve(self, context) -> _Solution:
        return self._solution.Eval(context)

    def _calc_solution(self, context, value):
        value.set_value(self._compute(context))

    def _compute(self, context) -> _Solution:
        n, x = self._n, context.get_discrete_state(self._state).get_value()
        q_l, v_l, a_l = x[:n], x[n:2 * n], x[2 * n:3 * n]
        t, t_l, initialized = context.get_time(), x[self._i_t], x[self._i_init] > 0.5
        held = _Solution(q_l.copy(), v_l.copy(), a_l.copy(), x[self._i_valid], x[self._i_err],
                         x[self._i_err + 1])
        if initialized and t - t_l < 1e-12:                    # latched at this instant
            return held
        k_now = math.floor(t / self._step + 1e-9)
        if initialized and k_now * self._step <= t_l + 1e-12:  # between samples: first-order hold
            dt = t - t_l
            return _Solution(q_l + v_l * dt, v_l.copy(), a_l.copy(), held.valid,
                             held.position_error, held.angle_error)
        X = pose_from_vector(self._pose_port.Eval(context))
        dt = t - t_l if initialized else None
        start = time.perf_counter()
        if not np.all(np.isfinite(X)):
            ok, q, info = False, q_l, None
        elif not initialized or not self._warm:
            q, info = self._global(X, q_l)
            ok = info.converged
        else:
            seed = q_l + v_l * dt if x[self._i_valid] > 0.5 else q_l
            q, info = refine_ik(self._kin, X, np.clip(seed, self._lower, self._upper), self._e,
                                tol_pos=self._tol[0], tol_rot=self._tol[1],
                                max_iter=self._max_iter, lower=self._lower, upper=self._upper)
            ok = info.converged
            if not ok:
                q, info = self._global(X, q_l)
                ok = info.converged
        if ok and initialized:
            ok = float(np.max(np.abs(q - q_l))) <= self._max_speed * max(dt, self._step)
        v, a = np.zeros(n), np.zeros(n)
        if ok:
            v, a = self._rates(context, q, q_l, v_l, dt)
        self.solve_time += time.perf_counter() - start
        self.num_solves += 1
        ep = math.nan if info is None else info.position_error
        er = math.nan if info is None else info.angle_error
        if not ok:
            return _Solution(q_l.copy(), np.zeros(n), np.zeros(n), 0.0, ep, er)
        return _Solution(q, v, a, 1.0, ep, er, info.iterations)

    def _rates(self, context, q, q_l, v_l, dt):
        """Joint velocity and acceleration at the new solution (module docstring)."""
        n = self._n
        if self._velocity_port.HasValue(context):
            V = np.asarray(self._velocity_port.Eval(context), float)
            _, J = self._kin.pose_and_joint_jacobian(q, self._e)
            J_pinv = _damped_pinv(J)
            v = J_pinv @ np.concatenate([V[3:], V[:3]])
            if self._acceleration_port.HasValue(context):
                A = np.asarray(self._acceleration_port.Eval(context), float)
                h = 1e-7 / max(float(np.linalg.norm(v)), 1e-7)
                _, J2 = self._kin.pose_and_joint_jacobian(q + h * v, self._e)
                return v, J_pinv @ (np.concatenate([A[3:], A[:3]]) - (J2 - J) @ v / h)
        else:
            v = (q - q_l) / dt if dt else np.zeros(n)
        a = (v - v_l) / dt if dt else np.zeros(n)
        return v, a

    def _latch(self, context, discrete_state):
        s = self._solve(context)
        n = self._n
        x = discrete_state.get_mutable_vector(self._state).get_mutable_value()
        x[:n], x[n:2 * n], x[2 * n:3 * n] = s.q, s.v, s.a
        x[self._i_t], x[self._i_valid] = context.get_time(), s.valid
        x[self._i_err], x[self._i_err + 1], x[self._i_init] = (s.position_error, s.angle_error,
                                                               1.0 if s.valid else x[self._i_init])

    def _calc_desired_state(self, context, output):
        s = self._solve(context)
        output.SetFromVector(np.concatenate([s.q, s.v]))

    def _calc_desired_acceleration(self, context, output):
        output.SetFromVector(self._solve(context).a)


def add_joint_controller_from_ports(builder, robot, desired_state, desired_acceleration, *,
                                    kp: float = 400.0, kd: float = 40.0, ki: float = 2000.0):
    """:func:`~drake_calib.systems.robot.add_joint_controller` fed by output ports (e.g. a
    :class:`ModelIK`'s) instead of a joint trajectory: an ``InverseDynamicsController`` (PID
    gains multiplying M(q); see there) on the nominal control plant of ``robot``
    (:func:`~drake_calib.systems.robot.control_plant`), its estimated state from the actual plant
    and its torque into the plant's actuation. Returns the controller."""
    from drake_calib.systems.robot import control_plant
    plant, ctx = control_plant(robot)
    n = plant.num_positions()
    ctrl = builder.AddNamedSystem("controller", InverseDynamicsController(
        plant, np.full(n, kp), np.full(n, ki), np.full(n, kd), True, ctx))
    ctrl.control_plant = plant   # keep the control plant alive as long as the controller
    mi = robot.handles.model_instance
    builder.Connect(robot.plant.get_state_output_port(mi), ctrl.get_input_port_estimated_state())
    builder.Connect(desired_state, ctrl.get_input_port_desired_state())
    builder.Connect(desired_acceleration, ctrl.get_input_port_desired_acceleration())
    builder.Connect(ctrl.get_output_port_control(), robot.plant.get_actuation_input_port(mi))
    return ctrl
