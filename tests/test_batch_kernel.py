"""The batched chain kernel (model/batch_chain.py) against the op-by-op reference evaluation it
replaced, on every kind of chain the terms build; and the closed-form rotation conversions
(model/rotations_fast.py) against scipy's Rotation, plus a hand-computed case."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_calib.model.kinematic_model import build_model
from drake_calib.model.poses import (euler_rate_matrix, log_so3, make_pose, matrix_to_euler,
                                     pose_from_xyz_euler)
from drake_calib.model.rotations_fast import (euler_from_matrix, euler_rates_from_omega,
                                              log_so3_fast, pose_residual_fast)
from drake_calib.model.spec import ChainSpec, Marker, ModelSpec, Targets
from drake_calib.model.terms import (Compliance, Harmonics, Hayati, JointFrameErrors,
                                     TrackerScale)
from drake_calib.paths import models_dir

X_MB = pose_from_xyz_euler([1.8, 0.4, -0.3], [0.1, -0.05, 2.4])
X_ER = pose_from_xyz_euler([0.0, 0.05, 0.1], [-np.pi / 2, 0.0, 0.0])
SMRS = Targets(("A", "B", "C"), [[0.0, 0.0, 0.1], [0.08, 0.0, 0.06], [0.0, 0.08, 0.06]])

CASES = {
    "ur10 DH": ("ur10", None, [], Marker(X_ER)),
    "ur10 DH + Hayati, compliance, harmonics, scale": (
        "ur10", None, [Hayati(), Compliance([2, 3]), Harmonics([1, 5]), TrackerScale()],
        Marker(X_ER)),
    "ur10 joint frames, three targets": ("ur10", None, [JointFrameErrors()], SMRS),
    "ur10 DH, one target": ("ur10", None, [Harmonics([4])], Targets(("A",), [[0.0, 0.0, 0.1]])),
    "rail (prismatic joint), URDF": (str(models_dir() / "ur10_rail.urdf"),
                                     ChainSpec("rail_base", "tool0"), [], Marker(X_ER)),
    "panda, URDF": (str(models_dir() / "panda.urdf"), ChainSpec("panda_link0", "panda_link8"),
                    [], Marker(X_ER)),
}


@pytest.mark.parametrize("name", list(CASES))
def test_batched_kernel_matches_the_reference(name):
    robot, chain, terms, tool = CASES[name]
    m = build_model(ModelSpec(robot, chain, terms), X_MB=X_MB, tool=tool)
    rng = np.random.default_rng(3)
    lo, hi = m.geometry.sampling_limits()
    for N in (1, 7, 40):
        q = rng.uniform(lo, hi, (N, len(lo)))
        e = rng.normal(0.0, 2e-3, m.num_parameters)
        f = m.features(q)
        X, J = m.chain.evaluate(q, e, f, True)
        X0, J0 = m.chain.evaluate_reference(q, e, f, True)
        assert X.shape == X0.shape and J.shape == J0.shape
        np.testing.assert_allclose(X, X0, rtol=0, atol=1e-13)
        np.testing.assert_allclose(J, J0, rtol=0, atol=1e-12)
        Xn, Jn = m.chain.evaluate(q, e, f, False)
        assert Jn is None
        np.testing.assert_allclose(Xn, X0, rtol=0, atol=1e-13)
        # a second e after the first (the per-e cache must follow e)
        e2 = e + 1e-3
        np.testing.assert_allclose(m.chain.evaluate(q, e2, f, True)[1],
                                   m.chain.evaluate_reference(q, e2, f, True)[1], atol=1e-12)


def test_batched_kernel_hand_computed_planar_case():
    """A DH table of two revolute joints in a plane: the tool position and the Jacobian column of
    the first joint's θ offset, by hand."""
    from drake_calib.model.dh import DHTable
    from drake_calib.model.kinematic_model import dh_model

    t = DHTable(name="planar", convention="modified", alpha=np.zeros(2), a=np.array([0.0, 0.5]),
                d=np.zeros(2), theta=np.zeros(2), lower=-np.pi * np.ones(2),
                upper=np.pi * np.ones(2), mass=np.ones(2))
    m = dh_model(t, np.eye(4), make_pose(np.eye(3), [0.3, 0.0, 0.0]))
    q = np.array([[0.4, 0.7]])
    X, J = m.chain.evaluate(q, m.zero(), m.features(q), True)
    p = [0.5 * np.cos(0.4) + 0.3 * np.cos(1.1), 0.5 * np.sin(0.4) + 0.3 * np.sin(1.1), 0.0]
    np.testing.assert_allclose(X[0, 0, :3, 3], p, atol=1e-15)
    k = m.parameters.index("theta1")
    np.testing.assert_allclose(J[0, 0, :, k], [-p[1], p[0], 0.0, 0.0, 0.0, 1.0], atol=1e-15)


SEQS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "xyz", "xzy", "yxz", "yzx", "zxy", "zyx", "ZYZ"]


@pytest.mark.parametrize("seq", SEQS)
def test_closed_form_euler_matches_scipy(seq):
    R = Rotation.random(500, random_state=2).as_matrix()
    a = euler_from_matrix(R, seq)
    d = (a - matrix_to_euler(R, seq) + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(d).max() < 1e-12
    J = np.random.default_rng(0).normal(size=(500, 3, 4))
    ref = np.linalg.inv(euler_rate_matrix(a, seq)) @ J
    np.testing.assert_allclose(euler_rates_from_omega(a, seq, J), ref, rtol=0,
                               atol=1e-10 * np.abs(ref).max())


def test_closed_form_euler_hand_case_and_gimbal_lock():
    a = np.array([[0.3, -0.2, 1.1]])
    R = (Rotation.from_euler("X", 0.3) * Rotation.from_euler("Y", -0.2)
         * Rotation.from_euler("Z", 1.1)).as_matrix()[None]
    np.testing.assert_allclose(euler_from_matrix(R, "XYZ"), a, atol=1e-15)
    lock = Rotation.from_euler("XYZ", [0.3, np.pi / 2, 0.2]).as_matrix()[None]
    np.testing.assert_allclose(euler_from_matrix(lock, "XYZ"), matrix_to_euler(lock, "XYZ"),
                               atol=1e-12)


def test_fast_log_matches_scipy_everywhere():
    rng = np.random.default_rng(4)
    w = np.concatenate([rng.normal(size=(200, 3)), 1e-7 * rng.normal(size=(50, 3)),
                        (np.pi - 1e-4) * np.array([[0.0, 0.0, 1.0], [0.6, 0.8, 0.0]])])
    R = Rotation.from_rotvec(w).as_matrix()
    np.testing.assert_allclose(log_so3_fast(R), log_so3(R), rtol=0, atol=1e-12)
    np.testing.assert_allclose(log_so3_fast(np.eye(3)[None]), 0.0, atol=0)
    Xa = make_pose(R[:10], rng.normal(size=(10, 3)))
    Xb = make_pose(R[10:20], rng.normal(size=(10, 3)))
    from drake_calib.model.poses import pose_residual
    np.testing.assert_allclose(pose_residual_fast(Xa, Xb), pose_residual(Xa, Xb), atol=1e-12)
