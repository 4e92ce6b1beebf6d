"""Tests of drake_calib.tasks.ik: closed-form UR branches, branch choice, refinement."""
from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st
from scipy.optimize import brentq

from drake_calib.model.dh import forward_kinematics, load_dh
from drake_calib.model.kinematic_model import build_model, dh_model
from drake_calib.model.spec import ChainSpec, Marker, ModelSpec
from drake_calib.model.terms import Compliance
from drake_calib.paths import models_dir
from drake_calib.model.poses import make_pose, euler_to_matrix, pose_residual
from drake_calib.paths import robot_file
from drake_calib.tasks import ik
from drake_calib.tasks.ik import (choose_branch, flange_target_to_marker, refine_ik, solve_ik,
                                  ur_analytic_ik)

ROBOTS = ("ur10", "ur5", "ur10e")
TABLES = {name: load_dh(robot_file(name)) for name in ROBOTS}
X_MB = make_pose(euler_to_matrix([0.02, -0.03, 1.2]), [2.0, 2.0, 0.1])
X_ER = make_pose(euler_to_matrix([-np.pi / 2, 0, 0]), [0.0, -0.0985, 0.1035])


def wrapped_diff(a, b):
    return (np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi


def assert_reproduces(table, sols, X, tol=1e-9):
    assert len(sols) > 0
    for q in sols:
        assert np.all(q > -np.pi) and np.all(q <= np.pi)
        err = np.abs(forward_kinematics(table, q) - X).max()
        assert err < tol, (q, err)


def contains(sols, q, atol=1e-7):
    return bool(np.any(np.abs(wrapped_diff(sols, q)).max(axis=1) < atol))


def wrist_point(table, q):
    """Origin of the joint-6 axis frame (flange minus d6 along the tool axis)."""
    X = forward_kinematics(table, q)
    return X[:3, 3] - table.d[5] * X[:3, 2]


def well_conditioned(table, q, margin=0.3):
    """Away from the elbow, wrist and shoulder singularities."""
    o5 = wrist_point(table, q)
    D = table.d[3]
    return (abs(math.sin(q[2])) > margin and abs(math.sin(q[4])) > margin
            and math.hypot(o5[0], o5[1]) > abs(D) + 0.1)


@pytest.mark.parametrize("name", ROBOTS)
def test_all_branches_reproduce_target_and_contain_generator(name):
    table = TABLES[name]
    rng = np.random.default_rng(ROBOTS.index(name))
    counts = []
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 6)
        X = forward_kinematics(table, q)
        sols = ur_analytic_ik(table, X)
        assert sols.shape[1] == 6 and len(sols) <= 8
        assert_reproduces(table, sols, X)
        assert contains(sols, q)
        counts.append(len(sols))
    assert max(counts) == 8


@pytest.mark.parametrize("name", ROBOTS)
def test_generic_pose_has_eight_distinct_branches(name):
    table = TABLES[name]
    q = np.array([0.3, -1.2, 1.4, -0.9, 1.1, 0.4])
    sols = ur_analytic_ik(table, forward_kinematics(table, q))
    assert len(sols) == 8
    gaps = [np.abs(wrapped_diff(a, b)).max() for a, b in itertools.combinations(sols, 2)]
    assert min(gaps) > 1e-3


def test_theta_offsets_are_included():
    table = TABLES["ur5"]
    offsets = np.radians([10, -20, 30, 5, -15, 25])
    shifted = dataclasses.replace(table, theta=offsets)
    q = np.array([0.5, -1.0, 1.2, 0.3, -0.8, 2.0])
    X = forward_kinematics(shifted, q)
    sols = ur_analytic_ik(shifted, X)
    assert_reproduces(shifted, sols, X)
    assert contains(sols, q)


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("q5", [0.0, 1e-9, 1e-6, np.pi])
def test_wrist_singularity_still_solves(name, q5):
    table = TABLES[name]
    q = np.array([0.4, -1.1, 1.3, -0.7, q5, 0.9])
    X = forward_kinematics(table, q)
    sols = ur_analytic_ik(table, X)
    assert_reproduces(table, sols, X)
    assert np.any(np.abs(wrapped_diff(sols[:, 4], q5)) < 1e-6)
    gaps = [np.abs(wrapped_diff(a, b)).max() for a, b in itertools.combinations(sols, 2)]
    assert min(gaps, default=1.0) > 1e-9                      # coincident branches returned once
    if q5 in (0.0, np.pi):                                    # exactly singular: q6 free, set to 0
        assert np.all(sols[np.abs(np.sin(sols[:, 4])) < 1e-12, 5] == 0.0)


@pytest.mark.parametrize("name", ROBOTS)
def test_elbow_and_shoulder_singularities_still_solve(name):
    table = TABLES[name]
    q = np.array([0.4, -1.1, 0.0, -0.7, 0.8, 0.9])          # elbow stretched
    X = forward_kinematics(table, q)
    assert_reproduces(table, ur_analytic_ik(table, X), X)
    assert contains(ur_analytic_ik(table, X), q, atol=1e-6)

    q = shoulder_singular_q(table)
    X = forward_kinematics(table, q)
    sols = ur_analytic_ik(table, X)
    assert_reproduces(table, sols, X)
    assert contains(sols, q, atol=1e-5)
    # 30 nm inside the cylinder nothing reaches: no false (clamped) branches
    o5 = wrist_point(table, q)
    X_in = X.copy()
    X_in[:2, 3] -= 3e-8 * o5[:2] / np.linalg.norm(o5[:2])
    assert ur_analytic_ik(table, X_in).shape == (0, 6)


def shoulder_singular_q(table):
    """A configuration with the wrist point on the cylinder r = |d2 + d3 + d4| around axis 1."""
    def signed(q2):   # wrist point's distance from the plane of axis 1 normal to axis 2
        p = wrist_point(table, [0.4, q2, 1.0, -0.7, 0.8, 0.9])
        return p[:2] @ np.array([math.cos(0.4), math.sin(0.4)])

    grid = np.linspace(-np.pi, np.pi, 721)
    vals = [signed(g) for g in grid]
    k = next(i for i in range(720) if vals[i] * vals[i + 1] < 0)
    q = np.array([0.4, brentq(signed, grid[k], grid[k + 1], xtol=1e-15), 1.0, -0.7, 0.8, 0.9])
    o5 = wrist_point(table, q)
    assert abs(math.hypot(o5[0], o5[1]) - abs(table.d[3])) < 1e-12
    return q


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("q", [[0.7, 0.7, 0.0, -np.pi / 2, 0.0, 0.7],     # wrist + elbow
                               [0.0, 0.0, 0.0, -1.0, 0.0, 1.0]])
def test_wrist_singular_with_stretched_elbow(name, q):
    """q6 = 0 cannot work here (the elbow cannot reach); another q6 on the self-motion must."""
    table = TABLES[name]
    X = forward_kinematics(table, q)
    sols = ur_analytic_ik(table, X)
    assert_reproduces(table, sols, X)


@pytest.mark.parametrize("name", ROBOTS)
def test_just_beyond_reach_gives_no_false_branch(name):
    """A target 30 nm beyond the stretched arm's reach: branches may only be exact ones."""
    table = TABLES[name]
    q = np.array([0.3, -0.8, 0.0, 0.4, 1.0, 0.2])
    k = 2 if table.convention == "modified" else 1            # the row holding a2
    longer = dataclasses.replace(table, a=table.a.copy())
    longer.a[k] += 3e-8 * np.sign(longer.a[k])
    X = forward_kinematics(longer, q)
    sols = ur_analytic_ik(table, X)
    for s in sols:
        assert np.abs(forward_kinematics(table, s) - X).max() < 1e-9
    assert not contains(sols, q, atol=1e-3)


def test_not_ur_like_and_unreachable():
    t = TABLES["ur5"]
    bad = dataclasses.replace(t, alpha=t.alpha.copy())
    bad.alpha[1] = math.radians(30)
    with pytest.raises(ValueError, match="not UR-like"):
        ur_analytic_ik(bad, np.eye(4))
    offset = dataclasses.replace(t, a=t.a.copy())
    offset.a[4] = 0.01
    with pytest.raises(ValueError, match="a_5"):
        ur_analytic_ik(offset, np.eye(4))
    far = make_pose(np.eye(3), [3.0, 0.0, 0.5])
    assert ur_analytic_ik(t, far).shape == (0, 6)


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(ROBOTS),
       q=st.lists(st.floats(-np.pi, np.pi, allow_nan=False), min_size=6, max_size=6))
@example(name="ur10", q=[0.0, 0.0, -0.65625, np.pi, 1.0, 0.0])      # wraps to exactly ±π
@example(name="ur10", q=[1.6725495423396106, 0.0, 0.0, 0.0, 0.0, 0.0])
@example(name="ur10", q=[0.7, 1e-9, np.pi, np.pi, 0.7, np.pi])      # elbow folded
@example(name="ur10", q=[0.0, 0.0, 0.0, -1.0, -5.960464477539063e-08, 0.0])  # stretched, near-singular wrist
@example(name="ur10", q=[0.0, 0.0, 0.0, -1.0, -1e-09, 0.0])
def test_property_round_trip(name, q):
    table = TABLES[name]
    q = np.array(q)
    X = forward_kinematics(table, q)
    sols = ur_analytic_ik(table, X)
    # the closed form keeps a branch whose FK is within _VERIFY_TOL (1e-7 m): near the wrist
    # singularity (q5 → 0) it loses digits, which solve_ik's refinement then recovers
    assert_reproduces(table, sols, X, tol=ik._VERIFY_TOL)
    # generating configuration among the branches, except where q6 (wrist) or q1 is free
    if abs(math.sin(q[4])) > 1e-6:
        assert contains(sols, q, atol=1e-5)


def brute_force_best(sols, qc, lo, hi):
    best, best_cost = None, None
    for s in sols:
        cands = []
        for j in range(len(qc)):
            opts = [v for v in s[j] + 2 * np.pi * np.arange(-3, 4) if lo[j] <= v <= hi[j]]
            if not opts:
                break
            cands.append(min(opts, key=lambda v: abs(v - qc[j])))
        else:
            dq = np.abs(np.array(cands) - qc)
            cost = (dq.max(), np.linalg.norm(dq))
            if best_cost is None or cost < best_cost:
                best, best_cost = np.array(cands), cost
    return best


def test_choose_branch_least_motion_and_limits():
    sols = np.array([[3.0, 0, 0, 0, 0, 0], [0.5, 0.5, 0.5, 0, 0, 0]])
    qc = np.array([-3.0, 0, 0, 0, 0, 0])
    q = choose_branch(sols, qc)
    np.testing.assert_allclose(q, [3.0 - 2 * np.pi, 0, 0, 0, 0, 0])
    lo, hi = np.full(6, -3.1), np.full(6, 3.1)      # -3.28 is outside: the other branch wins
    np.testing.assert_allclose(choose_branch(sols, qc, lo, hi), sols[1])
    with pytest.raises(ValueError, match="limits"):
        choose_branch(sols[:1], qc, np.full(6, 3.5), np.full(6, 4.0))
    rng = np.random.default_rng(3)
    lo, hi = np.full(6, -2 * np.pi), np.full(6, 2 * np.pi)
    lo[1], hi[1] = -np.pi, 0.5
    for _ in range(100):
        sols = rng.uniform(-np.pi, np.pi, (8, 6))
        qc = rng.uniform(-np.pi, 0.5, 6)
        expected = brute_force_best(sols, qc, lo, hi)
        np.testing.assert_allclose(choose_branch(sols, qc, lo, hi), expected)


def calibrated_model(name, seed=7, scale=1e-3):
    model = dh_model(TABLES[name], X_MB, X_ER)
    e = np.random.default_rng(seed).uniform(-scale, scale, model.num_parameters)
    return model, e


@pytest.mark.parametrize("name", ROBOTS)
def test_refine_on_calibrated_model(name):
    model, e = calibrated_model(name)
    rng = np.random.default_rng(11)
    done = 0
    while done < 50:
        q_true = rng.uniform(-np.pi, np.pi, 6)
        if not well_conditioned(model.table, q_true):
            continue
        done += 1
        target = model.poses(q_true, e)[0]
        q, info = solve_ik(model, e, target, q_true + rng.normal(0, 0.05, 6))
        assert info.converged, info
        assert info.iterations <= 5
        assert info.position_error <= 1e-9 and info.angle_error <= 1e-8
        r = pose_residual(model.poses(q, e)[0], target)
        assert np.linalg.norm(r[:3]) <= 1e-9 and np.linalg.norm(r[3:]) <= 1e-8
        np.testing.assert_allclose(wrapped_diff(q, q_true), 0, atol=1e-7)
        correction = np.abs(q - info.q_nominal).max()
        assert 1e-5 < correction < 0.1
        # the nominal branch alone misses the target by about the size of the errors
        miss = pose_residual(model.poses(info.q_nominal, e)[0], target)
        assert np.linalg.norm(miss[:3]) > 1e-4


def test_refine_reports_failure_honestly():
    model, e = calibrated_model("ur10")
    q_true = np.array([0.3, -1.2, 1.4, -0.9, 1.1, 0.4])
    target = model.poses(q_true, e)[0]
    q, info = refine_ik(model, target, q_true + 0.3, e, max_iter=1)
    assert not info.converged and "not converged" in info.message
    q, info = refine_ik(model, target, q_true + 1e-3, e, max_iter=1)   # close, but not 1e-9
    assert not info.converged and 1e-9 < info.position_error < 1e-3
    q, info = refine_ik(model, target, q_true + 0.01, e)
    assert info.converged and info.iterations <= 5


def test_unreachable_target_fails_clearly():
    model, e = calibrated_model("ur10")
    X_BE = make_pose(np.eye(3), [2.5, 0.0, 0.3])
    try:
        q, info = solve_ik(model, e, flange_target_to_marker(model, X_BE), np.zeros(6))
    except ValueError as err:
        assert "reach" in str(err) or "limits" in str(err)
    else:
        assert not info.converged and info.message and info.position_error > 0.1


def test_flange_target_and_nominal_model():
    model = dh_model(TABLES["ur10e"], X_MB, X_ER)
    q_true = np.array([-0.6, -1.9, 1.7, -1.4, -1.5, 0.2])
    X_BE = forward_kinematics(model.table, q_true)
    target = flange_target_to_marker(model, X_BE)
    np.testing.assert_allclose(target, model.poses(q_true)[0], atol=1e-12)
    q, info = solve_ik(model, model.zero(), target, q_true + 0.1)
    assert info.converged and info.iterations == 0 and info.num_branches == 8
    np.testing.assert_allclose(q, q_true, atol=1e-9)


def test_refine_with_compliance_terms():
    table = TABLES["ur10"]
    model = dh_model(table, X_MB, X_ER, [Compliance([2, 3])])
    e = np.zeros(model.num_parameters)
    e[:36] = np.random.default_rng(5).uniform(-1e-3, 1e-3, 36)
    e[36:] = 2e-6
    q_true = np.array([0.3, -1.2, 1.4, -0.9, 1.1, 0.4])
    q, info = solve_ik(model, e, model.poses(q_true, e)[0], q_true)
    assert info.converged
    np.testing.assert_allclose(wrapped_diff(q, q_true), 0, atol=1e-7)


URDF_ARMS = {"panda": ("panda_link0", "panda_link8"), "kuka_kr6r900": ("base_link", "tool0"),
             "ur10_rail": ("rail_base", "tool0")}


@pytest.mark.parametrize("name", sorted(URDF_ARMS))
def test_general_ik_for_urdf_arms(name):
    """Any arm (7 joints, a rail, a spherical wrist): damped least squares from the current joints
    reaches calibrated targets to 1e-9 m; a redundant arm stays near the current joints."""
    model = build_model(ModelSpec(str(models_dir() / f"{name}.urdf"), ChainSpec(*URDF_ARMS[name])),
                        X_MB=X_MB, tool=Marker(X_ER))
    g, rng = model.geometry, np.random.default_rng(3)
    e = rng.normal(0, 1e-3, model.num_parameters)
    lo, hi = g.sampling_limits()
    for _ in range(10):
        q_true = rng.uniform(lo + 0.3 * (hi - lo), hi - 0.3 * (hi - lo))
        q0 = q_true + rng.normal(0, 0.05, len(q_true))
        q, info = solve_ik(model, e, model.poses(q_true, e)[0], q0)
        assert info.converged and "current joints" in info.message, info
        assert info.position_error <= 1e-9 and info.angle_error <= 1e-8
        assert np.abs(q - q0).max() < 0.3
        if g.num_joints == 6 and g.kinds.count("prismatic") == 0:
            np.testing.assert_allclose(q, q_true, atol=1e-6)   # not redundant: the same joints


def test_general_ik_restarts_and_refuses():
    model = build_model(ModelSpec(str(models_dir() / "panda.urdf"), ChainSpec("panda_link0",
                                                                           "panda_link8")),
                        X_MB=np.eye(4), tool=Marker(np.eye(4)))
    q_true = np.array([0.5, 0.3, -0.4, -1.8, 0.2, 1.9, 0.3])
    target = model.poses(q_true)[0]
    far = np.array([-2.5, -1.5, 2.5, -0.2, -2.5, 0.1, -2.5])   # far from it: LM may not get there
    q, info = solve_ik(model, model.zero(), target, far)
    assert info.converged and info.position_error < 1e-9
    out_of_reach = target.copy()
    out_of_reach[:3, 3] = [3.0, 0.0, 0.5]
    q, info = solve_ik(model, model.zero(), out_of_reach, q_true)
    assert not info.converged and info.position_error > 1.0


def test_a_branch_whose_refined_joints_leave_the_limits_is_passed_over_for_a_later_one():
    """The least-motion UR branch lies inside the limits, but its refinement on the calibrated
    model crosses one (a limit set between the nominal and the refined value of a joint): the
    next branch is refined and returned, inside the limits and on the target."""
    model, e = calibrated_model("ur10")
    rng = np.random.default_rng(5)
    while True:
        q_true = rng.uniform(-np.pi, np.pi, 6)
        if well_conditioned(model.table, q_true):
            break
    target = model.poses(q_true, e)[0]
    q1, info1 = solve_ik(model, e, target, q_true)
    assert info1.converged and np.abs(wrapped_diff(q1, q_true)).max() < 1e-7
    d = q1 - info1.q_nominal
    j = int(np.argmax(np.abs(d)))
    lower, upper = model.geometry.lower.copy(), model.geometry.upper.copy()
    mid = info1.q_nominal[j] + 0.5 * d[j]
    if d[j] > 0:
        upper[j] = mid
    else:
        lower[j] = mid
    from drake_calib.tasks.ik import _inside, rank_branches
    X_BE = np.linalg.inv(model.X_MB) @ target @ np.linalg.inv(model.X_ER)
    ranked = rank_branches(ur_analytic_ik(model.table, X_BE), q_true, lower, upper)
    assert np.abs(ranked[0] - info1.q_nominal).max() < 1e-12       # still tried first
    q2, info2 = solve_ik(model, e, target, q_true, lower, upper)
    assert info2.converged and _inside(q2, lower, upper), info2.message
    assert np.abs(info2.q_nominal - info1.q_nominal).max() > 0.1     # a later branch
    assert any(np.abs(info2.q_nominal - b).max() < 1e-12 for b in ranked[1:])
    r = pose_residual(model.poses(q2, e)[0], target)
    assert np.linalg.norm(r[:3]) <= 1e-9 and np.linalg.norm(r[3:]) <= 1e-8
    # no iterations allowed: no branch converges, and the first one's outcome is reported
    q3, info3 = solve_ik(model, e, target, q_true, lower, upper, max_iter=0)
    assert not info3.converged and np.abs(info3.q_nominal - ranked[0]).max() < 1e-12
