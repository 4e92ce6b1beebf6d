"""Identification: the calibration round trip (perturb, measure, identify, recover), agreement of
the five methods, statuses that never lie, robust losses, masks, priors and bounds."""
import numpy as np
import pytest

from conftest import given_errors
from drake_calib.errors import CalibrationError, InputError
from drake_calib.estimation.problem import CalibrationProblem
from drake_calib.estimation.result import predicted_pose_std
from drake_calib.estimation.solvers import identify
from drake_calib.model.synthetic import NoiseModel, random_configurations, simulate


@pytest.fixture(scope="module")
def data(sim_model):
    rng = np.random.default_rng(7)
    q = random_configurations(sim_model, 30, rng)
    e_true = given_errors(sim_model)
    return q, e_true, rng


def truth_gap_mm(model, e, e_true, q):
    return np.abs(model.poses(q, e)[:, :3, 3] - model.poses(q, e_true)[:, :3, 3]).max() * 1e3


def test_round_trip_noise_free_recovers_the_robot(sim_model, data):
    q, e_true, _ = data
    X = simulate(sim_model, q, e_true, None)
    res = identify(CalibrationProblem(sim_model, q, X))
    assert res.status == "converged" and res.success
    unseen = random_configurations(sim_model, 50, np.random.default_rng(8))
    assert truth_gap_mm(sim_model, res.e, e_true, unseen) < 2e-3
    assert res.identifiability.rank == 28 and res.identified.sum() == 28
    # not exactly zero: dependent pairs (base_x, a0) act identically only to first order
    assert res.rms_position_mm < 1e-4


@pytest.mark.parametrize("method", ["mp-lm", "snopt", "scipy"])
def test_methods_agree_on_the_identifiable_part(sim_model, data, method):
    q, e_true, _ = data
    X = simulate(sim_model, q, e_true, NoiseModel(), seed=3)
    p = CalibrationProblem(sim_model, q, X)
    ref = identify(p, method="lm")
    other = identify(p, method=method)
    assert other.status == "converged", other.message
    # the identifiable part = the predictions; 1e-6 mm / deg at every configuration
    d = sim_model.poses(q, other.e) - sim_model.poses(q, ref.e)
    assert np.abs(d[:, :3, 3]).max() * 1e3 < 1e-6
    assert np.allclose(other.e[ref.identified], ref.e[ref.identified], atol=1e-9)


def test_study_method_fd_lm_all_36(sim_model, data):
    q, e_true, _ = data
    X = simulate(sim_model, q, e_true, NoiseModel(), seed=3)
    p = CalibrationProblem(sim_model, q, X)
    res = identify(p, method="study")
    assert res.split == "min-norm" and res.identified.sum() == 36
    ref = identify(p)
    d = sim_model.poses(q, res.e)[:, :3, 3] - sim_model.poses(q, ref.e)[:, :3, 3]
    assert np.abs(d).max() < 1e-6  # 1 µm: FD agrees closely, but only approximately


def test_min_norm_split_shares_dependent_pairs_evenly(sim_model, data):
    q, e_true, _ = data
    X = simulate(sim_model, q, e_true, None)
    res = identify(CalibrationProblem(sim_model, q, X), split="min-norm")
    z = sim_model.parameters.as_dict(res.e)
    assert abs(z["base_z"] - z["d1"]) < 0.01 and abs(z["base_z"] + z["d1"] - 0.8) < 0.01
    assert abs(z["d2"] - z["d3"]) < 0.01 and abs(z["d2"] + z["d3"] + z["d4"] - 0.9) < 0.01


def test_dependent_parameters_cannot_drift(sim_model, data):
    """Undamped drift of d2/d3/d4 to metres is impossible on the default path."""
    q, e_true, _ = data
    X = simulate(sim_model, q, e_true, NoiseModel(), seed=5)
    res = identify(CalibrationProblem(sim_model, q, X))
    assert np.max(np.abs(sim_model.parameters.to_display(res.e))) < 5.0


def test_joint_one_fixed_is_rank_deficient(sim_model, data):
    q, e_true, _ = data
    q = q.copy()
    q[:, 0] = 0.3
    X = simulate(sim_model, q, e_true, NoiseModel(), seed=1)
    res = identify(CalibrationProblem(sim_model, q, X))
    assert res.status == "rank_deficient" and not res.success
    assert "identify only" in res.message


def test_too_few_poses_is_rank_deficient(sim_model, data):
    q, e_true, _ = data
    X = simulate(sim_model, q[:4], e_true, None)
    res = identify(CalibrationProblem(sim_model, q[:4], X))
    assert res.status == "rank_deficient"


def test_iteration_cap_is_reported(sim_model, data):
    q, e_true, _ = data
    X = simulate(sim_model, q, e_true, NoiseModel(), seed=2)
    res = identify(CalibrationProblem(sim_model, q, X), max_iterations=1)
    assert res.status == "max_iterations" and not res.success


def test_non_finite_input_is_an_error(sim_model, data):
    q, e_true, _ = data
    X = simulate(sim_model, q, e_true, None)
    X[3, 0, 3] = np.nan
    with pytest.raises(CalibrationError):
        CalibrationProblem(sim_model, q, X)
    with pytest.raises(CalibrationError):
        identify(CalibrationProblem(sim_model, q, simulate(sim_model, q, e_true, None)),
                 e0=np.full(36, np.inf))


def test_unknown_options_are_refused(sim_model, data):
    q, e_true, _ = data
    p = CalibrationProblem(sim_model, q, simulate(sim_model, q, e_true, None))
    for kw in ({"method": "newton"}, {"split": "half"}, {"loss": "l1"}):
        with pytest.raises(InputError):
            identify(p, **kw)


@pytest.mark.parametrize("loss", ["huber", "cauchy", "reject"])
def test_robust_loss_rejects_gross_marker_errors(sim_model, data, loss):
    q, e_true, _ = data
    X = simulate(sim_model, q, e_true, NoiseModel(), seed=4)
    bad = [4, 17]
    X[bad, :3, 3] += np.array([[0.02, -0.01, 0.015], [-0.005, 0.03, 0.0]])  # 5–50 mm gross errors
    p = CalibrationProblem(sim_model, q, X)
    plain = identify(p)
    robust = identify(p, loss=loss)
    assert set(bad) <= set(np.flatnonzero(plain.outliers))
    assert set(np.flatnonzero(robust.pose_weights < 0.5)) >= set(bad)
    unseen = random_configurations(sim_model, 50, np.random.default_rng(9))
    assert truth_gap_mm(sim_model, robust.e, e_true, unseen) < 0.5 * truth_gap_mm(
        sim_model, plain.e, e_true, unseen)


def test_fixed_parameters_stay_put_and_bounds_hold(sim_model, data):
    q, e_true, _ = data
    X = simulate(sim_model, q, e_true, NoiseModel(), seed=6)
    free = np.ones(36, bool)
    k = sim_model.parameters.index("marker_x")
    free[k] = False
    res = identify(CalibrationProblem(sim_model, q, X, free=free))
    assert res.e[k] == 0.0 and not res.identified[k] and not res.free[k]
    bound = sim_model.parameters.from_display(np.full(36, 0.4))
    res_b = identify(CalibrationProblem(sim_model, q, X, lower=-bound, upper=bound))
    assert np.all(np.abs(res_b.e) <= bound + 1e-15)


def test_prior_pulls_towards_its_mean(sim_model, data):
    q, e_true, _ = data
    X = simulate(sim_model, q, e_true, NoiseModel(), seed=6)
    k = sim_model.parameters.index("a1")
    sigma = np.full(36, np.inf)
    sigma[k] = 1e-7
    res = identify(CalibrationProblem(sim_model, q, X, prior_sigma=sigma))
    assert abs(res.e[k]) < 1e-6


def test_covariance_predicts_the_error(sim_model, data):
    """Predicted position std from the covariance matches the observed spread (Monte Carlo)."""
    q, e_true, _ = data
    noise = NoiseModel(distribution="gaussian", position=0.05e-3, angle=np.radians(0.05))
    unseen = random_configurations(sim_model, 20, np.random.default_rng(10))
    errs, pred = [], None
    for t in range(25):
        X = simulate(sim_model, q, e_true, noise, seed=100 + t)
        res = identify(CalibrationProblem(sim_model, q, X, sigma_position=0.05e-3,
                                          sigma_rotation=np.radians(0.05), rotation_residual="euler"))
        d = sim_model.poses(unseen, res.e)[:, :3, 3] - sim_model.poses(unseen, e_true)[:, :3, 3]
        errs.append(np.sum(d**2, 1))
        if pred is None:
            pred = predicted_pose_std(sim_model, res.covariance / res.sigma_factor**2, unseen, res.e)[:, 0]
    ratio = np.sqrt(np.mean(errs)) / np.sqrt(np.mean(pred**2))
    assert 0.7 < ratio < 1.4


def test_structural_rank_is_not_reused_across_problems_that_differ_in_rank():
    """The cached structural rank is keyed by what sets it: on one model, trusting the rotation
    rows identifies 28 directions of the 36 (SPEC §3) and positions only 25 (the marker's three
    orientation errors leave the data); asking in either order gives each its own rank."""
    from drake_calib.estimation import solvers
    from drake_calib.model.kinematic_model import build_model
    from drake_calib.model.poses import pose_from_xyz_euler
    from drake_calib.model.spec import Marker, ModelSpec
    from drake_calib.estimation.problem import CalibrationProblem
    m = build_model(ModelSpec("ur10"), X_MB=pose_from_xyz_euler([1.8, 0.4, -0.3], [0.1, -0.05, 2.4]),
                    tool=Marker(pose_from_xyz_euler([0, 0.05, 0.1], [-1.57, 0, 0])))
    lo, hi = m.geometry.sampling_limits()
    q = np.random.default_rng(0).uniform(lo, hi, (40, len(lo)))
    X = m.poses(q)
    full = CalibrationProblem(m, q, X_meas=X, trust_rotation=True)
    positions = CalibrationProblem(m, q, X_meas=X, trust_rotation=False)
    assert (solvers.structural_rank(full), solvers.structural_rank(positions)) == (28, 25)
    m2 = build_model(ModelSpec("ur10"), X_MB=m.X_MB, tool=m.tool)
    p2 = CalibrationProblem(m2, q, X_meas=X, trust_rotation=False)
    assert solvers.structural_rank(p2) == 25
