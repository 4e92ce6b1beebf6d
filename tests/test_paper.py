"""The study's published numbers, reproduced from its published tables (SPEC §3–5)."""
import numpy as np

from drake_calib.model.poses import error_stats
from drake_calib.pipeline import calibrate, nominal_model

PUB_BEFORE_SIM = [7.82, 10.23, 8.59, 1.64, 1.14, 1.74]
PUB_AFTER_EXP = [0.08, 0.12, 0.13, 0.06, 0.05, 0.04]
PUB_BEFORE_EXP_ANGLES = [0.50, 0.16, 0.49]


def test_simulation_nominal_errors_match_table(paper_sim):
    setup, meas = paper_sim
    from drake_calib.io.setup import pose_matrix
    model = nominal_model(setup, X_MB=pose_matrix(setup.base, "base"))
    got = error_stats(model.poses(meas.q), meas.X_MR)["mean_abs"]
    assert np.allclose(got, PUB_BEFORE_SIM, atol=0.025)


def test_simulation_calibration_reaches_noise_floor(paper_sim):
    setup, meas = paper_sim
    cal = calibrate(setup, meas)
    assert cal.result.success and cal.result.identifiability.rank == 28
    after = error_stats(cal.model.poses(meas.q, cal.e), meas.X_MR)["mean_abs"]
    assert max(after[:3]) <= 0.035 and max(after[3:]) <= 0.04, after
    combos = cal.result.identifiability.to_dict()["dependent_combinations"]
    assert combos == ["base_x − a0", "base_z − d1", "base_alpha − alpha0", "base_gamma − theta1",
                      "d2 − d4", "d3 − d4", "d6 − marker_z", "theta6 − marker_gamma"]


def test_experiment_reproduces_table_15_and_table_14_angles(paper_exp):
    setup, meas = paper_exp
    for base in ("single_pose", "fit"):
        cal = calibrate(setup, meas, base_method=base)
        after = error_stats(cal.model.poses(meas.q, cal.e), meas.X_MR)["mean_abs"]
        assert np.all(np.abs(np.array(after) - PUB_AFTER_EXP) <= 0.015), (base, after)
    cal = calibrate(setup, meas, base_method="single_pose")
    before = error_stats(cal.model.poses(meas.q), meas.X_MR)["mean_abs"]
    assert np.allclose(before[3:], PUB_BEFORE_EXP_ANGLES, atol=0.01)
