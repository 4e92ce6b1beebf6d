"""The IK system alone: one-step convergence on a calibrated model, rates, infeasible targets held,
branch jumps refused, the plant kinematics equal to the model's, a 7-joint arm."""
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_calib.model.kinematic_model import build_model, dh_model
from drake_calib.model.dh import load_dh
from drake_calib.model.poses import make_pose, pose_from_xyz_euler
from drake_calib.model.spec import ChainSpec, Marker, ModelSpec
from drake_calib.paths import models_dir, robot_file
from drake_calib.systems.cartesian import (CartesianPath, CartesianReference, Dwell, Line,
                                           TimeScaling, pose_to_vector)
from drake_calib.systems.ik_system import ModelIK, PlantKinematics

X_ER = pose_from_xyz_euler([0.0, -0.0985, 0.1035], [-math.pi / 2, 0.0, 0.0])
X_MB = pose_from_xyz_euler([-2.0, 0.5, 0.9], [0.1, -0.2, 2.5])     # base seen from a tracker
Q_HOME = np.radians([166.5, -57.0, 93.0, 54.0, 90.0, 76.5])


@pytest.fixture(scope="module")
def calibrated():
    model = dh_model(load_dh(robot_file("ur10")), X_MB, X_ER)
    e = model.parameters.from_display(
        np.random.default_rng(7).choice([-1.0, 1.0], 36) * np.r_[[0.5] * 6, [0.3] * 24, [0.5] * 6])
    return model, e


def run(ik, source_port_fn, end_time, q_start):
    """Simulate ik fed by a source; log its outputs at every 1 ms step."""
    builder = DiagramBuilder()
    builder.AddSystem(ik)
    source_port_fn(builder)
    logs = {name: LogVectorOutput(port, builder, 1e-3) for name, port in (
        ("state", ik.get_desired_state_output_port()), ("valid", ik.get_valid_output_port()),
        ("acc", ik.get_desired_acceleration_output_port()))}
    sim = Simulator(builder.Build())
    ik.set_initial_positions(ik.GetMyMutableContextFromRoot(sim.get_mutable_context()), q_start)
    sim.AdvanceTo(end_time)
    return {k: lg.FindLog(sim.get_context()) for k, lg in logs.items()}


def test_small_motions_converge_within_one_step(calibrated):
    """A 3 mm line in 30 ms (0.19 m/s peak) with a 0.1° turn: at every 1 ms step the output
    joints put the calibrated model on the command of that instant to 1e-9 m / 1e-8 rad, and the
    output velocity is J⁻¹·V."""
    model, e = calibrated
    X0 = model.poses(Q_HOME, e)[0]
    X1 = X0 @ make_pose(np.eye(3), [0.002, -0.002, 0.001])
    X1[:3, :3] = X1[:3, :3] @ pose_from_xyz_euler([0, 0, 0], [0, 0, math.radians(0.1)])[:3, :3]
    path = CartesianPath([Dwell(X0, 0.005), Line(X0, X1, TimeScaling.min_jerk(0.03)),
                          Dwell(X1, 0.005)])
    ik = ModelIK(model, e, q0=Q_HOME)
    assert isinstance(ik.kinematics, PlantKinematics)
    assert ik.HasDirectFeedthrough(ik.get_pose_input_port().get_index(),
                                   ik.get_desired_state_output_port().get_index())
    ref = CartesianReference(path)

    def connect(b):
        b.AddSystem(ref)
        b.Connect(ref.get_pose_output_port(), ik.get_pose_input_port())
        b.Connect(ref.get_velocity_output_port(), ik.get_velocity_input_port())
        b.Connect(ref.get_acceleration_output_port(), ik.get_acceleration_input_port())
    logs = run(ik, connect, path.end_time, Q_HOME)
    t, x = logs["state"].sample_times(), logs["state"].data().T
    assert len(t) >= 40 and logs["valid"].data().min() == 1.0
    for tk, xk in zip(t, x):
        X, V, _ = path.evaluate(tk)
        Xq, J = model.pose_and_joint_jacobian(xk[:6], e)
        assert np.linalg.norm(Xq[:3, 3] - X[:3, 3]) <= 1e-9
        assert np.linalg.norm(Xq[:3, :3] - X[:3, :3]) <= 1e-8
        np.testing.assert_allclose(xk[6:], np.linalg.solve(J, np.r_[V[3:], V[:3]]), atol=1e-9)
    assert ik.solve_time / ik.num_solves < 0.05          # sanity: no fall-back storm


def test_infeasible_target_is_reported_and_the_last_solution_held(calibrated):
    model, e = calibrated
    X_ok = model.poses(Q_HOME, e)[0]
    X_far = X_ok.copy()
    X_far[:3, 3] += model.X_MB[:3, :3] @ [3.0, 0.0, 0.0]          # 3 m further: out of reach
    times = np.array([0.0, 0.0045, 0.0095, 1.0])
    values = np.column_stack([pose_to_vector(X) for X in (X_ok, X_far, X_ok, X_ok)])
    src = TrajectorySource(PiecewisePolynomial.ZeroOrderHold(times, values))
    ik = ModelIK(model, e, q0=Q_HOME)

    def connect(b):
        b.AddSystem(src)
        b.Connect(src.get_output_port(), ik.get_pose_input_port())
    logs = run(ik, connect, 0.015, Q_HOME)
    t, x, valid = (logs["state"].sample_times(), logs["state"].data().T,
                   logs["valid"].data()[0])
    bad = (t > 0.0045) & (t < 0.0095)
    assert np.all(valid[bad] == 0.0) and np.all(valid[~bad] == 1.0)
    last_good = np.flatnonzero(bad)[0] - 1
    np.testing.assert_array_equal(x[bad, :6], np.broadcast_to(x[last_good, :6], x[bad, :6].shape))
    np.testing.assert_allclose(x[bad, 6:], 0.0)                    # held: at rest
    np.testing.assert_allclose(model.poses(x[-1, :6], e)[0], X_ok, atol=1e-9)   # recovered


def test_a_target_no_branch_reaches_inside_the_limits_is_invalid_not_an_error(calibrated):
    """Joint limits ±0.1 rad about home and a target 1 rad away on joint 1: every closed-form
    branch lies outside the limits (solve_ik raises there); inside the Diagram the system reports
    valid = 0 and holds, the simulation goes on."""
    model, e = calibrated
    X_ok = model.poses(Q_HOME, e)[0]
    X_out = model.poses(Q_HOME + np.r_[1.0, 0, 0, 0, 0, 0], e)[0]
    times = np.array([0.0, 0.0045, 0.0095, 1.0])
    values = np.column_stack([pose_to_vector(X) for X in (X_ok, X_out, X_ok, X_ok)])
    src = TrajectorySource(PiecewisePolynomial.ZeroOrderHold(times, values))
    ik = ModelIK(model, e, q0=Q_HOME, lower=Q_HOME - 0.1, upper=Q_HOME + 0.1)

    def connect(b):
        b.AddSystem(src)
        b.Connect(src.get_output_port(), ik.get_pose_input_port())
    logs = run(ik, connect, 0.015, Q_HOME)
    t, valid = logs["state"].sample_times(), logs["valid"].data()[0]
    bad = (t > 0.0045) & (t < 0.0095)
    assert np.all(valid[bad] == 0.0) and np.all(valid[~bad] == 1.0)


def test_a_jump_beyond_the_joint_speed_is_refused(calibrated):
    model, e = calibrated
    X0 = model.poses(Q_HOME, e)[0]
    X1 = X0 @ make_pose(np.eye(3), [0.01, 0.0, 0.0])               # 10 mm within one step
    src = TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        np.array([0.0, 0.0025, 1.0]), np.column_stack([pose_to_vector(X0), pose_to_vector(X1),
                                                       pose_to_vector(X1)])))
    ik = ModelIK(model, e, q0=Q_HOME, max_joint_speed=1.0)        # ≤ 1 mrad per 1 ms step

    def connect(b):
        b.AddSystem(src)
        b.Connect(src.get_output_port(), ik.get_pose_input_port())
    logs = run(ik, connect, 0.006, Q_HOME)
    t, valid = logs["state"].sample_times(), logs["valid"].data()[0]
    assert np.all(valid[t < 0.0025] == 1.0) and np.all(valid[t > 0.0025] == 0.0)


def test_plant_kinematics_is_the_model(calibrated):
    model, e = calibrated
    kin = PlantKinematics(model, e)
    for q in np.random.default_rng(2).uniform(-3, 3, (5, 6)):
        X1, J1 = model.pose_and_joint_jacobian(q, e)
        X2, J2 = kin.pose_and_joint_jacobian(q)
        np.testing.assert_allclose(X2, X1, atol=1e-12)
        np.testing.assert_allclose(J2, J1, atol=1e-12)
    ik_model = ModelIK(model, e, q0=Q_HOME, kinematics="model")
    assert ik_model.kinematics is model
    X = model.poses(Q_HOME + 0.01, e)[0]                # both reach the calibrated model's pose
    for ik in (ik_model, ModelIK(model, e, q0=Q_HOME)):
        q = ik.initial_positions(X)
        np.testing.assert_allclose(model.poses(q, e)[0], X, atol=1e-9)


def test_a_seven_joint_arm_by_damped_least_squares():
    model = build_model(ModelSpec(str(models_dir() / "panda.urdf"), ChainSpec("panda_link0",
                                                                           "panda_link8")),
                        X_MB=np.eye(4), tool=Marker(np.eye(4)))
    q0 = np.array([0.5, 0.3, -0.4, -1.8, 0.2, 1.9, 0.3])
    X0 = model.poses(q0)[0]
    X1 = X0 @ make_pose(np.eye(3), [0.002, 0.001, -0.001])
    path = CartesianPath([Line(X0, X1, TimeScaling.min_jerk(0.01))])
    ik = ModelIK(model, q0=q0)
    ref = CartesianReference(path)

    def connect(b):
        b.AddSystem(ref)
        b.Connect(ref.get_pose_output_port(), ik.get_pose_input_port())
    logs = run(ik, connect, path.end_time, q0)
    t, x = logs["state"].sample_times(), logs["state"].data().T
    assert logs["valid"].data().min() == 1.0
    for tk, xk in zip(t, x):
        assert np.linalg.norm(model.poses(xk[:7])[0][:3, 3] - path.evaluate(tk)[0][:3, 3]) <= 1e-9
    assert np.abs(x[-1, :7] - q0).max() < 0.01          # redundant: stays near the start


def test_an_unreachable_first_command_is_one_input_error_before_simulating(calibrated):
    """The path's first pose out of reach (3 m from a 1.3 m-reach UR10) is the user's input:
    an InputError naming the pose in mm, raised while the diagram is built, not a crash later."""
    from drake_calib.errors import InputError
    model, e = calibrated
    X = model.poses(Q_HOME, e)[0].copy()
    X[:3, 3] += [3.0, 0.0, 0.0]
    with pytest.raises(InputError, match=r"first commanded pose \(at \[.*\] mm\) is not reachable"):
        ModelIK(model, e, q0=Q_HOME).initial_positions(X)
