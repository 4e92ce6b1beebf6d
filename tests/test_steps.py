"""The Levenberg–Marquardt loop on its own: known minima, bounds, and no wasted evaluations."""
import numpy as np
import pytest

from drake_calib.estimation.steps import lm_loop


def _counted(fun):
    calls = []

    def f(z, jac=True):
        calls.append(z.copy())
        return fun(z, jac)
    return f, calls


def _rosenbrock(z, jac=True):
    x, y = z
    r = np.array([10.0 * (y - x * x), 1.0 - x])
    return r, np.array([[-20.0 * x, 10.0], [-1.0, 0.0]]) if jac else None


@pytest.mark.parametrize("jacobian", ["exact", "forward"])
def test_rosenbrock_minimum(jacobian):
    z, its, status, _ = lm_loop(_rosenbrock, np.array([-1.2, 1.0]), -np.inf * np.ones(2),
                                np.inf * np.ones(2), 200, jacobian=jacobian)
    assert status == "converged" and np.allclose(z, [1.0, 1.0], atol=1e-7)


def test_linear_problem_is_solved_exactly():
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(20, 4)), rng.normal(size=20)
    f, calls = _counted(lambda z, jac=True: (A @ z - b, A if jac else None))
    z, _, status, msg = lm_loop(f, np.zeros(4), -np.inf * np.ones(4), np.inf * np.ones(4), 50)
    assert status == "converged" and np.allclose(z, np.linalg.lstsq(A, b, rcond=None)[0],
                                                 rtol=1e-10, atol=1e-12)
    assert len(calls) <= 4, msg


def test_identification_does_not_evaluate_a_negligible_last_step(paper_sim, monkeypatch):
    from drake_calib.estimation.problem import CalibrationProblem
    from drake_calib.estimation.solvers import identify
    from drake_calib.pipeline import make_problem, nominal_model
    from drake_calib.io.setup import pose_matrix
    setup, meas = paper_sim
    problem = make_problem(setup, nominal_model(setup, X_MB=pose_matrix(setup.base, "base")), meas)
    identify(problem)        # fills the per-model structural-rank cache (one evaluation)
    calls = []
    original = CalibrationProblem.weighted
    monkeypatch.setattr(CalibrationProblem, "weighted",
                        lambda self, e, *a, **k: calls.append(1) or original(self, e, *a, **k))
    res = identify(problem)
    # the start and one per accepted step: no evaluation just to confirm a negligible step
    assert res.success and len(calls) == res.iterations + 1, (res.iterations, len(calls))


def test_bounds_hold_at_the_minimum():
    z, _, status, _ = lm_loop(_rosenbrock, np.array([-1.2, 1.0]), np.array([-2.0, -2.0]),
                              np.array([0.5, 2.0]), 200)
    assert status == "converged" and z[0] <= 0.5 + 1e-15 and np.isclose(z[0], 0.5, atol=1e-6)


def test_iteration_limit_is_not_called_converged():
    _, its, status, _ = lm_loop(_rosenbrock, np.array([-1.2, 1.0]), -np.inf * np.ones(2),
                                np.inf * np.ones(2), 2)
    assert status == "max_iterations" and its == 2
