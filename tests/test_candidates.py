"""Non-geometric terms: compliance round trip, exact columns with Drake's gravity torques, and
model selection by cross-validation that keeps the geometric model on geometric data."""
import copy

import numpy as np
import pytest

from conftest import given_errors
from drake_calib.candidates import apply_candidate, compare_candidates
from drake_calib.errors import InputError
from drake_calib.estimation.problem import CalibrationProblem
from drake_calib.estimation.solvers import identify
from drake_calib.io.measurements import Measurements
from drake_calib.model.synthetic import NoiseModel, random_configurations, simulate
from drake_calib.reproduction.compliance_check import build_models


@pytest.fixture(scope="module")
def models():
    return build_models()


def test_compliance_columns_match_central_differences(models):
    _, m = models
    rng = np.random.default_rng(0)
    q = random_configurations(m, 5, rng)
    e = rng.normal(0, 1e-4, m.num_parameters)
    X = m.poses(q, e)
    r, J = m.residuals_and_jacobian(q, X, e)
    for name in ("c2", "c3"):
        k = m.parameters.index(name)
        h = 1e-7
        d = np.zeros_like(e)
        d[k] = h
        fd = (m.residuals(q, X, e + d) - m.residuals(q, X, e - d)) / (2 * h)
        assert np.abs(fd - J[:, :, k]).max() < 1e-6 * max(1.0, np.abs(J[:, :, k]).max())


def test_compliance_round_trip(models):
    geometric, compliant = models
    P = compliant.parameters
    rng = np.random.default_rng(5)
    e_true = given_errors(compliant)
    k = P.indices(["c2", "c3"])
    e_true[k] = [2e-6, 3e-6]
    q = random_configurations(compliant, 30, rng)
    X = simulate(compliant, q, e_true, None)
    res = identify(CalibrationProblem(compliant, q, X))
    assert res.success and np.allclose(res.e[k], e_true[k], atol=1e-9)
    noisy = simulate(compliant, q, e_true, NoiseModel(position=3e-5, angle=np.radians(0.01),
                                                    distribution="gaussian"), seed=2)
    res = identify(CalibrationProblem(compliant, q, noisy, sigma_position=3e-5,
                                      sigma_rotation=np.radians(0.01)))
    assert np.all(np.abs(res.e[k] - e_true[k]) < 4 * res.std[k])
    geo = identify(CalibrationProblem(geometric, q, noisy, sigma_position=3e-5,
                                      sigma_rotation=np.radians(0.01)))
    assert geo.sigma_factor > 1.3 and res.sigma_factor < 1.2  # geometry alone misses the floor


def test_selection_keeps_geometric_on_geometric_data(paper_sim):
    setup, meas = paper_sim
    model_setup = copy.deepcopy(setup)
    from drake_calib.pipeline import nominal_model
    from drake_calib.io.setup import pose_matrix
    model = nominal_model(model_setup, X_MB=pose_matrix(setup.base, "base"))
    X = simulate(model, meas.q, given_errors(model), NoiseModel(), seed=11)
    sim = Measurements(meas.pose_ids, meas.q, X, source="simulated")
    out = compare_candidates(setup, sim, k=5, candidates=["geometric", "compliance-23", "harmonic-23"])
    assert out["chosen"] == "geometric", out["reason"]


def test_unknown_candidate_is_refused(paper_sim):
    setup, _ = paper_sim
    with pytest.raises(InputError, match="unknown model"):
        apply_candidate(copy.deepcopy(setup), "quadratic")


def test_encoder_readings_invert_the_joint_sag(models):
    from drake_calib.systems.compliant_campaign import encoder_readings
    _, compliant = models
    c = np.array([0, 2e-6, 3e-6, 0, 0, 0])
    q_enc = random_configurations(compliant, 10, np.random.default_rng(1))
    q_link = q_enc + c * compliant.gravity_torque(q_enc)
    assert np.abs(encoder_readings(q_link, c, compliant.gravity_torque) - q_enc).max() < 1e-12
