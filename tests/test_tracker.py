"""Tests of the simulated optical tracker: frames, visibility, noise statistics, seeding, sampling."""
import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from drake_calib.errors import InputError
from drake_calib.model.poses import (euler_to_matrix, invert, log_so3, make_pose,
                                     matrix_to_quat)
from drake_calib.systems.tracker import (NOISE_SIZE, OpticalTracker, OpticalTrackerConfig,
                                         add_tracker_with_noise, band_sigma,
                                         unpack_measured_poses)

RATE = 40.0
# Tracker on the floor looking horizontally along world +x (M's z = world x), 1 m up.
X_WM = make_pose(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), [0.5, -0.2, 1.0])
X_BM = make_pose(euler_to_matrix([0.3, -0.2, 0.5]), [0.01, -0.02, 0.1])


def p_M(d, h_deg=0.0, v_deg=0.0):
    """Point at range d whose horizontal/vertical angles from +z of M are h, v."""
    u = np.array([np.tan(np.radians(h_deg)), np.tan(np.radians(v_deg)), 1.0])
    return d * u / np.linalg.norm(u)


def X_MR(d, h=0.0, v=0.0, rpy=(0.1, 0.2, -0.3)):
    return make_pose(euler_to_matrix(rpy), p_M(d, h, v))


def build(markers_M, config, noise_free=False, seed=1):
    """Diagram: one body welded to the world per marker (so that the marker sits at X_MR), tracker,
    noise source (or zeros), loggers at the tracker rate. Returns (simulator, tracker, loggers)."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(0.0))
    entries = []
    for i, X in enumerate(markers_M):
        body = plant.AddRigidBody(f"b{i}", SpatialInertia.SolidSphereWithMass(0.4, 0.07))
        X_WB = config.X_WM @ X @ invert(X_BM)
        plant.WeldFrames(plant.world_frame(), body.body_frame(), RigidTransform(X_WB))
        entries.append((body, X_BM))
    plant.Finalize()
    if noise_free:
        tracker = builder.AddSystem(OpticalTracker([b.index() for b, _ in entries],
                                                   [X for _, X in entries], config))
        zeros = builder.AddSystem(ConstantVectorSource(np.zeros(NOISE_SIZE * len(entries))))
        builder.Connect(plant.get_body_poses_output_port(), tracker.get_body_poses_input_port())
        builder.Connect(zeros.get_output_port(), tracker.get_noise_input_port())
    else:
        tracker = add_tracker_with_noise(builder, plant, entries, config)
    logs = (LogVectorOutput(tracker.get_measured_poses_output_port(), builder, 1.0 / RATE),
            LogVectorOutput(tracker.get_valid_output_port(), builder, 1.0 / RATE))
    diagram = builder.Build()
    sim = Simulator(diagram)
    diagram.SetRandomContext(sim.get_mutable_context(), RandomGenerator(seed))
    return sim, tracker, logs


def run(markers_M, config, t_end=10.0, **kw):
    """(times, measured (N, 7K), valid (N, K)) without the t = 0 log entry (logged before the first
    sample, see DRAKE_NOTES), so row i is the sample taken at i / rate."""
    sim, tracker, logs = build(markers_M, config, **kw)
    sim.AdvanceTo(t_end)
    ctx = sim.get_context()
    pose_log, valid_log = (log.FindLog(ctx) for log in logs)
    first = pose_log.data()[:, 0]
    assert np.all(np.isnan(first)) and np.all(valid_log.data()[:, 0] == 0)
    return pose_log.sample_times()[1:], pose_log.data()[:, 1:].T, valid_log.data()[:, 1:].T


def errors(measured, truth):
    """Per-sample (N, K, 3) position errors and (N, K, 3) rotation vectors log(R_meas R_trueᵀ)."""
    X = unpack_measured_poses(measured)
    T = np.asarray(truth)
    dp = X[..., :3, 3] - T[:, :3, 3]
    dw = log_so3(X[..., :3, :3] @ np.swapaxes(T[:, :3, :3], -1, -2))
    return dp, dw


def test_band_sigma_and_boundaries():
    c = OpticalTrackerConfig()
    assert band_sigma(2.0, c) == 0.08e-3 and band_sigma(2.999, c) == 0.08e-3
    assert band_sigma(3.0, c) == 0.14e-3 and band_sigma(4.5, c) == 0.21e-3
    assert band_sigma(5.0, c) == 0.21e-3
    assert np.isnan(band_sigma(1.99, c)) and np.isnan(band_sigma(5.01, c))


@pytest.mark.parametrize("kwargs", [
    dict(noise="laplace"), dict(min_range=3.0, max_range=2.0), dict(half_fov_deg=(95.0, 20.0)),
    dict(position_sigma_bands=((2.0, 3.0, 1e-4), (3.5, 5.0, 1e-4))),
    dict(position_sigma_bands=((2.5, 5.0, 1e-4),)), dict(X_WM=np.diag([1.0, 1.0, -1.0, 1.0])),
    dict(rate_hz=0.0)])
def test_config_rejects_bad_values(kwargs):
    with pytest.raises(InputError):
        OpticalTrackerConfig(**kwargs)


def test_constructor_rejects_mismatched_markers():
    with pytest.raises(InputError):
        OpticalTracker([1, 2], [np.eye(4)])


def test_noise_free_measurement_is_the_true_pose_in_M():
    c = OpticalTrackerConfig(X_WM=X_WM)
    truth = [X_MR(2.5, 10, -5), X_MR(3.7, -20, 15, rpy=(2.0, -1.0, 3.0))]
    _, meas, valid = run(truth, c, t_end=0.1, noise_free=True)
    assert np.all(valid == 1)
    for k, T in enumerate(truth):
        np.testing.assert_allclose(meas[:, 7 * k:7 * k + 3], np.tile(T[:3, 3], (len(meas), 1)),
                                   atol=1e-12)
        np.testing.assert_allclose(meas[:, 7 * k + 3:7 * k + 7],
                                   np.tile(matrix_to_quat(T[:3, :3]), (len(meas), 1)), atol=1e-12)
    np.testing.assert_allclose(unpack_measured_poses(meas[0]), np.array(truth), atol=1e-12)


def test_gaussian_noise_matches_band_sigma_and_is_unbiased():
    c = OpticalTrackerConfig(X_WM=X_WM)
    truth = [X_MR(2.5, 12, 8), X_MR(3.5, -15, -10), X_MR(4.5, 0, 20), X_MR(2.2, 25, -20)]
    times, meas, valid = run(truth, c)
    assert len(times) == 400 and np.all(valid == 1)
    dp, dw = errors(meas, truth)
    for k, T in enumerate(truth):
        sigma = band_sigma(np.linalg.norm(T[:3, 3]), c)
        np.testing.assert_allclose(dp[:, k].std(axis=0, ddof=1), sigma, rtol=0.15)
        assert np.all(np.abs(dp[:, k].mean(axis=0)) < 0.25 * sigma)
        np.testing.assert_allclose(dw[:, k].std(axis=0, ddof=1), c.orientation_sigma, rtol=0.15)
        assert np.all(np.abs(dw[:, k].mean(axis=0)) < 0.25 * c.orientation_sigma)
    # Marker noise is independent between markers and axes.
    corr = np.corrcoef(dp.reshape(len(dp), -1).T)
    assert np.abs(corr - np.eye(len(corr))).max() < 0.2


def test_uniform_noise_is_bounded_with_the_right_spread():
    c = OpticalTrackerConfig(X_WM=X_WM, noise="uniform", orientation_sigma=np.radians(0.1))
    truth = [X_MR(2.6, 5, 5), X_MR(4.2, -5, 0)]
    _, meas, valid = run(truth, c)
    assert np.all(valid == 1)
    dp, dw = errors(meas, truth)
    for k, T in enumerate(truth):
        a = band_sigma(np.linalg.norm(T[:3, 3]), c)
        assert np.abs(dp[:, k]).max() <= a * (1 + 1e-9) and np.abs(dp[:, k]).max() > 0.95 * a
        np.testing.assert_allclose(dp[:, k].std(axis=0, ddof=1), a / np.sqrt(3), rtol=0.15)
        assert np.all(np.abs(dp[:, k].mean(axis=0)) < 0.2 * a)
        assert np.abs(dw[:, k]).max() < c.orientation_sigma * 1.01  # small-angle: |ω_i| ≤ a
        np.testing.assert_allclose(dw[:, k].std(axis=0, ddof=1), c.orientation_sigma / np.sqrt(3),
                                   rtol=0.15)


def test_out_of_range_or_view_markers_are_invalid_with_nan_pose():
    c = OpticalTrackerConfig(X_WM=X_WM)  # half FOV 30° horizontal, 25° vertical
    visible = [X_MR(2.05), X_MR(4.95), X_MR(3.0, 28, 0), X_MR(3.0, 0, 23), X_MR(3.0, -28, -23)]
    hidden = [X_MR(1.9), X_MR(5.1), X_MR(3.0, 32, 0), X_MR(3.0, -32, 0), X_MR(3.0, 0, 27),
              X_MR(3.0, 0, -27), make_pose(np.eye(3), [0.0, 0.0, -3.0])]
    _, meas, valid = run(visible + hidden, c, t_end=1.0)
    nv = len(visible)
    assert np.all(valid[:, :nv] == 1) and np.all(valid[:, nv:] == 0)
    assert np.all(np.isfinite(meas[:, :7 * nv])) and np.all(np.isnan(meas[:, 7 * nv:]))


def test_same_seed_is_bit_identical_and_another_seed_differs():
    c = OpticalTrackerConfig(X_WM=X_WM)
    truth = [X_MR(2.5), X_MR(4.5, 10, 10)]
    a = run(truth, c, t_end=2.0, seed=7)[1]
    b = run(truth, c, t_end=2.0, seed=7)[1]
    other = run(truth, c, t_end=2.0, seed=8)[1]
    assert np.array_equal(a, b)
    assert not np.any(a == other)


def test_samples_at_40_hz_and_holds_between_samples():
    c = OpticalTrackerConfig(X_WM=X_WM)
    sim, tracker, logs = build([X_MR(3.2)], c)
    ctx = tracker.GetMyContextFromRoot(sim.get_context())
    port = tracker.get_measured_poses_output_port()
    period = 1.0 / RATE
    held = []
    for k in range(40):
        sim.AdvanceTo((k + 0.2) * period)
        early = port.Eval(ctx).copy()
        sim.AdvanceTo((k + 0.8) * period)
        np.testing.assert_array_equal(port.Eval(ctx), early)  # constant within a period
        held.append(early)
    held = np.array(held)
    assert np.all(np.any(held[1:] != held[:-1], axis=1))  # a new sample every period
    # The logger at t = k/40 records the sample taken at (k-1)/40 (publish before update).
    logged = logs[0].FindLog(sim.get_context()).data().T
    np.testing.assert_array_equal(logged[1:40], held[:39])
