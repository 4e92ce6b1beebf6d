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


# ----------------------------------------------------------------------------------------------
# Known iterates: the LM loop's evaluation points against an independent statement of Nielsen's
# algorithm (Madsen, Nielsen & Tingleff 2004, "Methods for non-linear least squares problems",
# Algorithm 3.16, with Marquardt's diag(JᵀJ) scaling), the gain ratio written as actual over
# predicted decrease of ½‖r + J h‖², hand-computed steps on linear problems, the projection onto
# the bounds, the truncated-rank step and the singular-system fallback.
from drake_calib.estimation.steps import (  # noqa: E402
    _truncated_step, mp_trust_region_loop, snopt_solve)

INF2 = np.inf * np.ones(2)


def _reference_lm_points(fun, z0, count, marquardt):
    z = np.array(z0, float)
    r, J = fun(z)
    points, rhos = [z.copy()], []
    A = J.T @ J
    mu = 1e-6 if marquardt else 1e-6 * np.max(np.diag(A))
    nu = 2.0
    while len(points) < count:
        D = np.diag(np.diag(A) + 1e-12) if marquardt else np.eye(len(z))
        h = np.linalg.solve(A + mu * D, -(J.T @ r))
        r_new, J_new = fun(z + h)
        points.append(z + h)
        rho = (0.5 * r @ r - 0.5 * r_new @ r_new) / (0.5 * r @ r - 0.5 * np.sum((r + J @ h) ** 2))
        rhos.append(rho)
        if rho > 0:
            z, r, J, A = z + h, r_new, J_new, J_new.T @ J_new
            mu *= max(1 / 3, 1 - (2 * rho - 1) ** 3)
            nu = 2.0
        else:
            mu *= nu
            nu *= 2.0
    return np.array(points), np.array(rhos)


@pytest.mark.parametrize("marquardt", [True, False])
def test_lm_iterates_follow_nielsens_damping_update(marquardt):
    count = 20
    ref, rhos = _reference_lm_points(_rosenbrock, [-1.2, 1.0], count, marquardt)
    # the path exercises every branch of the update: rejected steps (ρ ≤ 0), poor (0 < ρ < ½)
    # and good ones (ρ > ½)
    assert (rhos <= 0).any() and ((rhos > 0) & (rhos < 0.5)).any() and (rhos > 0.5).any()
    f, calls = _counted(_rosenbrock)
    lm_loop(f, np.array([-1.2, 1.0]), -INF2, INF2, count - 1, marquardt=marquardt)
    assert np.array(calls) == pytest.approx(ref, rel=1e-9, abs=1e-12)


def test_lm_first_steps_on_a_linear_problem_by_hand():
    # r = diag(1, 10) z − (1, 20): z* = (1, 2). Marquardt: (JᵀJ + λ diag JᵀJ) h = −g gives
    # z1 = z*/(1 + λ) with λ = 1e-6; ρ = 1 (the model is exact) so λ → λ/3 and
    # z2 = z1 + (z* − z1)/(1 + λ/3)
    a, b = np.array([1.0, 10.0]), np.array([1.0, 20.0])
    zs = b / a
    f, calls = _counted(lambda z, jac=True: (a * z - b, np.diag(a)))
    z, _, status, _ = lm_loop(f, np.zeros(2), -INF2, INF2, 50)
    z1 = zs / (1 + 1e-6)
    z2 = z1 + (zs - z1) / (1 + 1e-6 / 3)
    assert calls[1] == pytest.approx(z1, rel=1e-13) and calls[2] == pytest.approx(z2, rel=1e-13)
    assert status == "converged" and z == pytest.approx(zs, rel=1e-12)


def test_lm_plain_damping_starts_at_1e_6_times_the_largest_diagonal():
    # λ·I with λ = 1e-6 · max diag(JᵀJ) = 1e-4: z1_i = a_i² z*_i / (a_i² + 1e-4)
    a, b = np.array([1.0, 10.0]), np.array([1.0, 20.0])
    f, calls = _counted(lambda z, jac=True: (a * z - b, np.diag(a)))
    lm_loop(f, np.zeros(2), -INF2, INF2, 1, marquardt=False)
    assert calls[1] == pytest.approx(a**2 * (b / a) / (a**2 + 1e-4), rel=1e-13)


def test_lm_start_below_the_lower_bound_is_projected_onto_it():
    f, calls = _counted(lambda z, jac=True: (z - np.array([-5.0, 0.5]), np.eye(2)))
    z, _, status, msg = lm_loop(f, np.array([-3.0, 3.0]), np.zeros(2), np.ones(2), 50)
    assert calls[0] == pytest.approx([0.0, 1.0])          # both bounds applied to the start
    assert all(np.all(c >= 0.0) and np.all(c <= 1.0) for c in calls)
    assert status == "converged" and z == pytest.approx([0.0, 0.5], abs=1e-12)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_lm_holds_a_variable_at_the_bound_its_gradient_pushes_against(sign):
    # r = M z − b, M = [[1, 1], [0, 1]], b = (−4, 1)·sign: unconstrained z* = (−5, 1)·sign. From
    # z = 0 with sign·z0 ≥ 0, g = Mᵀ(−b) = (4, 3)·sign pushes z0 against its bound: it is held,
    # and the first step moves z1 alone, (2 + 2λ) δ = −3·sign: z1 = −1.5·sign/(1 + 1e-6). At the
    # minimum on that face z1 = −1.5·sign ((z1 ± 4)² + (z1 ∓ 1)² is least there)
    M, b = np.array([[1.0, 1.0], [0.0, 1.0]]), sign * np.array([-4.0, 1.0])
    lower = np.array([0.0, -np.inf]) if sign > 0 else np.array([-np.inf, -np.inf])
    upper = np.array([np.inf, np.inf]) if sign > 0 else np.array([0.0, np.inf])
    f, calls = _counted(lambda z, jac=True: (M @ z - b, M))
    z, _, status, msg = lm_loop(f, np.zeros(2), lower, upper, 50)
    assert calls[1] == pytest.approx(sign * np.array([0.0, -1.5 / (1 + 1e-6)]), rel=1e-12)
    assert status == "converged" and z == pytest.approx(sign * np.array([0.0, -1.5]), abs=1e-9)
    assert all(sign * c[0] >= 0.0 for c in calls)


def test_truncated_step_by_hand():
    J, r = np.diag([3.0, 1.0]), np.array([3.0, 1.0])
    assert _truncated_step(J, r, 1, 0.0) == pytest.approx([-1.0, 0.0])        # leading direction
    assert _truncated_step(J, r, 2, 0.0) == pytest.approx([-1.0, -1.0])
    assert _truncated_step(J, r, 1, 1.0) == pytest.approx([-0.9, 0.0])        # 3·3/(9+1)
    # a singular value below 1e-5·σmax is not a direction even if the rank allows it
    assert _truncated_step(np.diag([3.0, 2.9e-5]), r, 2, 0.0) == pytest.approx([-1.0, 0.0])
    assert _truncated_step(np.diag([3.0, 3.1e-5]), r, 2, 0.0)[1] == pytest.approx(-1 / 3.1e-5)
    assert _truncated_step(np.zeros((2, 2)), r, 2, 0.0) == pytest.approx([0.0, 0.0])


def test_lm_truncated_rank_moves_only_along_the_leading_direction():
    # J = diag(2, 1): rank 1 keeps the σ = 2 direction: z0 reaches 1, z1 stays at 0
    f, _ = _counted(lambda z, jac=True: (np.array([2 * (z[0] - 1), z[1] - 1]), np.diag([2.0, 1.0])))
    z, _, status, _ = lm_loop(f, np.zeros(2), -INF2, INF2, 50, truncate_rank=1)
    assert z == pytest.approx([1.0, 0.0], abs=1e-9)
    z, _, _, _ = lm_loop(f, np.zeros(2), -INF2, INF2, 50, truncate_rank=2)
    assert z == pytest.approx([1.0, 1.0], abs=1e-9)


def test_lm_singular_damped_system_falls_back_to_the_minimum_norm_step():
    # r(s), s = z0 + z1: gentle ε(s − 1e6) up to s_b = 1e6 − 1, then steep (s − s_b) − ε. Plain
    # damping starts at λ = 1e-6·2ε²·… ≈ 1e-18; the first step lands at s ≈ s_b + ½ (accepted),
    # where JᵀJ = [[1, 1], [1, 1]] and λ ≪ eps: JᵀJ + λI is exactly singular. The least-squares
    # fallback then takes the minimum-norm Gauss–Newton step: straight to s = s_b + ε, z0 = z1.
    eps, sb = 1e-6, 1e6 - 1.0

    def fun(z, jac=True):
        s = z[0] + z[1]
        if s <= sb:
            return np.array([eps * (s - 1e6)]), np.array([[eps, eps]])
        return np.array([(s - sb) - eps]), np.array([[1.0, 1.0]])
    f, calls = _counted(fun)
    z, _, status, _ = lm_loop(f, np.zeros(2), -INF2, INF2, 20, marquardt=False)
    assert calls[1].sum() - sb == pytest.approx(0.5, abs=1e-3)
    # along (1, 1) (the minimum-norm direction of the singular system), not a clipped full step
    assert calls[2][0] - calls[2][1] == pytest.approx(calls[1][0] - calls[1][1], abs=1e-9)
    assert calls[2].sum() == pytest.approx(sb + eps, abs=1e-8)
    assert status == "converged" and z.sum() == pytest.approx(sb + eps, abs=1e-8)


def test_lm_stop_callable_ends_at_the_caller_tolerance():
    f, calls = _counted(lambda z, jac=True: (z - 3.0, np.eye(1)))
    z, its, status, msg = lm_loop(f, np.zeros(1), -np.inf * np.ones(1), np.inf * np.ones(1), 50,
                                  stop=lambda r: abs(r[0]) < 1e-3)
    # z1 = 3/(1 + 1e-6): |r| = 3e-6 < 1e-3 after one step; the loop checks before stepping again
    assert status == "converged" and msg == "tolerances met" and its == 1 and len(calls) == 2
    z, its, status, _ = lm_loop(f, np.zeros(1), -np.inf * np.ones(1), np.inf * np.ones(1), 50,
                                stop=lambda r: False)
    assert status == "converged" and z == pytest.approx([3.0], abs=1e-12)


# ---------------------------------------------------------------- the MathematicalProgram loop
def _plain(fun):
    calls = []

    def f(z):
        calls.append(np.array(z, float).copy())
        return fun(z)
    return f, calls


def test_trust_region_doubles_while_steps_fill_it():
    # r = z − 10 from 0, radius 1: steps 1, 2, 4 (each fills the box, ρ = 1), then 3 (the minimum)
    f, calls = _plain(lambda z: (z - 10.0, np.eye(1)))
    z, its, status, _ = mp_trust_region_loop(f, np.zeros(1), -np.inf * np.ones(1),
                                             np.inf * np.ones(1), 50)
    assert np.array(calls)[:5, 0] == pytest.approx([0.0, 1.0, 3.0, 7.0, 10.0], abs=1e-6)
    assert status == "converged" and z == pytest.approx([10.0], abs=1e-7)


def test_trust_region_shrinks_by_a_quarter_after_a_rejected_step():
    # linear up to 0.5, then a steep quadratic wall: the trial at 1 is rejected (radius → ¼), 0.25
    # accepted and fills the box (→ ½), 0.75 rejected (→ ⅛), 0.375 accepted (→ ¼), 0.625 …
    def fun(z):
        w = max(z[0] - 0.5, 0.0)
        return np.array([z[0] - 10.0 + 1000.0 * w * w]), np.array([[1.0 + 2000.0 * w]])
    f, calls = _plain(fun)
    z, _, status, _ = mp_trust_region_loop(f, np.zeros(1), -np.inf * np.ones(1),
                                           np.inf * np.ones(1), 100)
    assert np.array(calls)[:6, 0] == pytest.approx([0.0, 1.0, 0.25, 0.75, 0.375, 0.625], abs=1e-6)
    y = (-1.0 + np.sqrt(1.0 + 4000.0 * 9.5)) / 2000.0      # root of 1000 y² + y − 9.5
    assert status == "converged" and z == pytest.approx([0.5 + y], abs=1e-7)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_trust_region_steps_stop_at_the_parameter_bounds(sign):
    f, calls = _plain(lambda z: (z - sign * 10.0, np.eye(1)))
    lower = np.array([-2.5 if sign < 0 else -np.inf])
    upper = np.array([2.5 if sign > 0 else np.inf])
    z, _, status, msg = mp_trust_region_loop(f, np.zeros(1), lower, upper, 50)
    assert np.array(calls)[:3, 0] == pytest.approx(sign * np.array([0.0, 1.0, 2.5]), abs=1e-6)
    assert all(lower[0] - 1e-9 <= c[0] <= upper[0] + 1e-9 for c in calls)
    assert status == "converged" and z == pytest.approx([sign * 2.5], abs=1e-7), msg


def test_trust_region_truncated_rank_keeps_the_weak_direction_still():
    f, _ = _plain(lambda z: (np.array([2 * (z[0] - 1), z[1] - 1]), np.diag([2.0, 1.0])))
    z, _, status, _ = mp_trust_region_loop(f, np.zeros(2), -INF2, INF2, 50, truncate_rank=1)
    assert status == "converged" and z == pytest.approx([1.0, 0.0], abs=1e-6)


# ---------------------------------------------------------------- SNOPT on the whole problem
def test_snopt_solves_a_bounded_linear_least_squares_problem():
    M, b = np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([-4.0, 1.0])
    fun = lambda z, jac=True: (M @ z - b, M)   # noqa: E731
    z, _, status, msg = snopt_solve(fun, np.array([1.0, 0.0]), -INF2, INF2, 100)
    assert status == "converged" and z == pytest.approx([-5.0, 1.0], abs=1e-6), msg
    # z0 ≥ 0: held at 0, z1 = −1.5 (see the LM case above); the returned cost is checked at zs
    z, _, status, msg = snopt_solve(fun, np.array([1.0, 0.0]), np.array([0.0, -np.inf]), INF2, 100)
    assert z == pytest.approx([0.0, -1.5], abs=1e-6), msg


def test_snopt_rosenbrock_minimum_and_its_iteration_limit():
    z, _, status, msg = snopt_solve(_rosenbrock, np.array([-1.2, 1.0]), -INF2, INF2, 500)
    assert status == "converged" and z == pytest.approx([1.0, 1.0], abs=1e-5), msg
    z, its, status, msg = snopt_solve(_rosenbrock, np.array([-1.2, 1.0]), -INF2, INF2, 2)
    assert (its, status, msg) == (2, "max_iterations", "SNOPT major iteration limit")


# ---------------------------------------------------------------- how each loop ends, exactly
def _strict(fun):
    """``fun`` that must be told whether to return the Jacobian (jac=True or jac=False)."""
    calls = []

    def f(z, jac=None):
        if jac is not True and jac is not False:
            raise AssertionError(f"jac must be True or False, got {jac!r}")
        calls.append(np.array(z, float).copy())
        r, J = fun(z)
        return r, (J if jac else None)
    return f, calls


_A, _B = np.array([1.0, 10.0]), np.array([1.0, 20.0])


def _diag(z):
    return _A * z - _B, np.diag(_A)


def test_lm_at_the_minimum_stops_on_the_gradient_without_a_step():
    # g = Aᵀ(A z − b) = (1e-13, 1e-11) < GTOL = 1e-10 at z* + 1e-13: no step, one evaluation
    f, calls = _strict(_diag)
    z, its, status, msg = lm_loop(f, _B / _A + 1e-13, -INF2, INF2, 50)
    assert (its, status, msg) == (0, "converged", "(projected) gradient below tolerance")
    assert len(calls) == 1 and z == pytest.approx(_B / _A + 1e-13, rel=0, abs=0)


def test_lm_linear_problem_ends_on_the_gradient_after_two_steps():
    # z1 = z*/(1 + 1e-6), z2 = z1 + (z* − z1)/(1 + 1e-6/3): error 1e-6·3.3e-7·z* ≈ 7e-12 → g ≈ 7e-12
    f, calls = _strict(_diag)
    z, its, status, msg = lm_loop(f, np.zeros(2), -INF2, INF2, 50)
    assert (its, status, msg) == (2, "converged", "(projected) gradient below tolerance")
    assert len(calls) == 3


@pytest.mark.parametrize("g0", [5.0, 0.5])
def test_lm_every_variable_held_is_converged_at_once(g0):
    # r = z + g0 on z ≥ 0 from 0: the gradient g0 > 0 pushes against the bound: nothing is free
    f, calls = _strict(lambda z: (z + g0, np.eye(1)))
    z, its, status, msg = lm_loop(f, np.zeros(1), np.zeros(1), np.inf * np.ones(1), 50)
    assert (its, status, msg) == (0, "converged", "(projected) gradient below tolerance")
    assert len(calls) == 1 and z[0] == 0.0


def test_lm_held_at_the_bound_with_the_rest_optimal_is_converged_at_once():
    # r = M z − (0, 1), z0 ≥ 0: at (0, ½) the free gradient is 0 and g0 = ½ > 0 holds z0
    M = np.array([[1.0, 1.0], [0.0, 1.0]])
    f, calls = _strict(lambda z: (M @ z - np.array([0.0, 1.0]), M))
    z, its, status, msg = lm_loop(f, np.array([0.0, 0.5]), np.array([0.0, -np.inf]), INF2, 50)
    assert (its, status, msg) == (0, "converged", "(projected) gradient below tolerance")
    assert len(calls) == 1


def test_lm_one_tiny_step_is_evaluated_before_the_model_is_trusted():
    # inconsistent least squares started 1e-9 from its minimum: the first step is tiny and predicts
    # a negligible decrease, but the quadratic model is not yet trusted: it is taken (and stops)
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(6, 2)), rng.normal(size=6)
    zs = np.linalg.lstsq(A, b, rcond=None)[0]
    f, calls = _strict(lambda z: (A @ z - b, A))
    z, its, status, msg = lm_loop(f, zs + 1e-9, -INF2, INF2, 50)
    assert (its, status, msg) == (1, "converged", "step or cost change below tolerance")
    assert len(calls) == 2 and z == pytest.approx(zs, abs=1e-14)


@pytest.mark.parametrize("scale, marquardt", [(1.0, True), (100.0, True), (100.0, False)])
def test_lm_trusted_model_skips_a_negligible_last_step(scale, marquardt):
    # from far away (1e3): two good steps (ρ ≈ 1, trusted), then the third predicts a relative
    # decrease below FTOL with a step below SKIP_XTOL: not evaluated. λ relative to diag(JᵀJ) is
    # 1e-6/9 either way (×100 scales diag(JᵀJ) by 1e4 and the cost by 1e4)
    rng = np.random.default_rng(0)
    A, b = scale * rng.normal(size=(6, 2)), scale * rng.normal(size=6)
    f, calls = _strict(lambda z: (A @ z - b, A))
    z, its, status, msg = lm_loop(f, np.array([1e3, -1e3]), -INF2, INF2, 50, marquardt=marquardt)
    assert (its, status, msg) == (2, "converged", "the next step predicts a decrease below tolerance")
    assert len(calls) == 3
    assert z == pytest.approx(np.linalg.lstsq(A, b, rcond=None)[0], abs=1e-7 * np.linalg.norm(z))


@pytest.mark.parametrize("marquardt, stop", [(True, None), (False, None),
                                             (True, lambda r: False)])
def test_lm_wrong_jacobian_ends_at_the_numerical_floor_after_ten_rejections(marquardt, stop):
    # r = z − 1 with J = −1 (the wrong sign): every step goes uphill and is rejected, λ_k =
    # 1e-6·2^(k(k−1)/2) at iteration k; the step 1/(1 + λ_k) changes the cost by less than
    # FTOL·cost = 5e-11 first at k = 11 (λ = 3.6e10): 10 iterations counted, 12 evaluations
    f, calls = _strict(lambda z: (z - 1.0, -np.eye(1)))
    z, its, status, msg = lm_loop(f, np.zeros(1), -np.inf * np.ones(1), np.inf * np.ones(1), 50,
                                  marquardt=marquardt, stop=stop)
    assert (its, status, msg) == (10, "converged", "at the numerical floor: no further decrease")
    assert len(calls) == 12 and z[0] == 0.0
    steps = [-c[0] for c in calls[1:]]
    lam = [1e-6 * 2.0 ** (k * (k - 1) / 2) for k in range(1, 12)]
    assert steps == pytest.approx([1 / (1 + x) for x in lam], rel=1e-12)


def test_lm_stop_met_after_the_last_iteration_is_converged():
    f, calls = _strict(lambda z: (z - 3.0, np.eye(1)))
    z, its, status, msg = lm_loop(f, np.zeros(1), -np.inf * np.ones(1), np.inf * np.ones(1), 1,
                                  stop=lambda r: abs(r[0]) < 1e-3)
    assert (its, status, msg) == (1, "converged", "tolerances met") and len(calls) == 2
    z, its, status, msg = lm_loop(f, np.zeros(1), -np.inf * np.ones(1), np.inf * np.ones(1), 1,
                                  stop=lambda r: abs(r[0]) < 1e-9)
    assert (its, status, msg) == (1, "max_iterations",
                                  "iteration limit 1 reached before convergence")


def test_forward_differences_step_by_sqrt_eps_relative_to_each_variable():
    f, calls = _strict(_diag)
    z0 = np.array([0.5, 4.0])
    z, _, status, _ = lm_loop(f, z0, -INF2, INF2, 1, jacobian="forward")
    h = np.sqrt(np.finfo(float).eps) * np.array([1.0, 4.0])          # max(1, |z_j|)
    assert calls[1] == pytest.approx(z0 + [h[0], 0.0], rel=0, abs=0)
    assert calls[2] == pytest.approx(z0 + [0.0, h[1]], rel=0, abs=0)
    # the forward-difference Jacobian of a linear residual is exact to rounding: the same step
    f2, calls2 = _strict(_diag)
    lm_loop(f2, z0, -INF2, INF2, 1)
    assert calls[3] == pytest.approx(calls2[1], rel=1e-7)


def test_truncated_step_threshold_and_small_singular_values():
    r = np.array([1.0, 1.0])
    # exactly 1e-5·σmax is not a direction; a Jacobian with σmax < 1 still has one
    assert _truncated_step(np.diag([1.0, 1e-5]), r, 2, 0.0) == pytest.approx([-1.0, 0.0])
    assert _truncated_step(np.diag([0.5, 0.25]), r, 2, 0.0) == pytest.approx([-2.0, -4.0])
    assert _truncated_step(np.array([[2.0], [0.0]]), r, 1, 0.0) == pytest.approx([-0.5])


def test_trust_region_loop_ends_exactly():
    one = (-np.inf * np.ones(1), np.inf * np.ones(1))
    f, calls = _plain(lambda z: (z - 10.0, np.eye(1)))
    z, its, status, msg = mp_trust_region_loop(f, np.zeros(1), *one, 50)
    # steps 1, 2, 4, 3 (to within the QP solver's tolerance, ~1e-8), then one tiny last step
    assert (its, status, msg) == (5, "converged", "step or cost change below tolerance")
    assert len(calls) == 6
    z, its, status, msg = mp_trust_region_loop(f, np.array([10.0]), *one, 50)
    assert (its, status, msg) == (0, "converged", "gradient below tolerance")
    z, its, status, msg = mp_trust_region_loop(f, np.zeros(1), *one, 3)
    assert (its, status, msg) == (3, "max_iterations", "iteration limit 3 reached before convergence")
    assert z == pytest.approx([7.0], abs=1e-6)
    # a start outside the bounds is projected onto them first
    f, calls = _plain(lambda z: (z - 0.5, np.eye(1)))
    mp_trust_region_loop(f, np.array([-3.0]), np.zeros(1), np.ones(1), 50)
    mp_trust_region_loop(f, np.array([3.0]), np.zeros(1), np.ones(1), 50)
    assert 0.0 in [c[0] for c in calls] and 1.0 in [c[0] for c in calls]
    assert calls[0][0] == 0.0


def test_trust_region_stops_at_the_bound_when_no_step_is_left():
    # steps 1, then 1.5 to the bound 2.5, then a null step (the box is empty): 3 iterations
    f, calls = _plain(lambda z: (z - 10.0, np.eye(1)))
    z, its, status, msg = mp_trust_region_loop(f, np.zeros(1), -np.inf * np.ones(1),
                                               2.5 * np.ones(1), 50)
    assert (its, status, msg) == (3, "converged", "step or cost change below tolerance")
    assert len(calls) == 4 and z == pytest.approx([2.5], abs=1e-7)


def _reference_tr_points(fun, z0, count, radius=1.0):
    """1-D trust-region Gauss–Newton by hand: the step −r/J clipped to ±radius; radius ×2 after
    a step filling it with ρ > ¾, ×¼ after ρ < ¼ or a rejected step."""
    z = z0
    r, J = fun(z)
    points = [z]
    while len(points) < count:
        s = float(np.clip(-r / J, -radius, radius))
        r2, J2 = fun(z + s)
        points.append(z + s)
        pred = 0.5 * r * r - 0.5 * (r + J * s) ** 2
        rho = (0.5 * r * r - 0.5 * r2 * r2) / pred if pred > 0 else -1.0
        if rho > 0:
            filled = abs(s) > 0.99 * radius
            z, r, J = z + s, r2, J2
            radius = radius * 2 if (rho > 0.75 and filled) else radius * 0.25 if rho < 0.25 else radius
        else:
            radius *= 0.25
    return np.array(points)


def test_trust_region_iterates_follow_the_radius_rules():
    # a wall past 0.5: the first step (to 1) decreases the cost by 13 % of the prediction
    # (ρ < ¼: accepted, radius → ¼), the next ones land inside the region with ρ > ¾
    def wall(z):
        w = max(z - 0.5, 0.0)
        return z - 10.0 + 75.5 * w * w, 1.0 + 151.0 * w
    ref = _reference_tr_points(wall, 0.0, 6)
    calls_fun = lambda z: (np.array([wall(float(z[0]))[0]]),   # noqa: E731
                           np.array([[wall(float(z[0]))[1]]]))
    f, calls = _plain(calls_fun)
    z, its, status, msg = mp_trust_region_loop(f, np.zeros(1), -np.inf * np.ones(1),
                                               np.inf * np.ones(1), 50)
    assert np.array(calls)[:6, 0] == pytest.approx(ref, abs=1e-6)
    assert (its, status, msg) == (6, "converged", "step or cost change below tolerance")


def test_lm_a_step_across_the_lower_bound_is_clipped_to_it():
    f, calls = _strict(lambda z: (z + 5.0, np.eye(1)))
    z, its, status, msg = lm_loop(f, np.ones(1), np.zeros(1), np.inf * np.ones(1), 50)
    assert calls[1][0] == 0.0 and all(c[0] >= 0.0 for c in calls)
    assert z[0] == 0.0 and status == "converged" and msg == "(projected) gradient below tolerance"
    f, calls = _strict(lambda z: (z - 5.0, np.eye(1)))
    z, its, status, msg = lm_loop(f, -np.ones(1), -np.inf * np.ones(1), np.zeros(1), 50)
    assert calls[1][0] == 0.0 and all(c[0] <= 0.0 for c in calls) and z[0] == 0.0


@pytest.mark.parametrize("seed, scale, info", [(2, 1e6, 3), (0, 1e6, 41)])
def test_snopt_at_the_numerical_floor_is_converged_when_no_gauss_newton_step_is_left(seed, scale,
                                                                                    info):
    # inconsistent least squares with residuals ~1e6: SNOPT stops with info 3 ("requested
    # accuracy could not be achieved") or 41 ("current point cannot be improved") at the
    # minimum; the remaining Gauss–Newton step is below 1e-6, so it counts as converged
    rng = np.random.default_rng(seed)
    A, b = rng.normal(size=(6, 2)), scale * rng.normal(size=6)
    z, its, status, msg = snopt_solve(lambda z, jac=True: (A @ z - b, A), np.zeros(2), -INF2, INF2,
                                      200)
    assert (its, status) == (info, "converged") and msg.startswith(f"SNOPT info {info}, gradient ")
    assert "remaining Gauss-Newton step" in msg
    assert z == pytest.approx(np.linalg.lstsq(A, b, rcond=None)[0], rel=1e-9)


def test_snopt_with_crossed_bounds_fails_and_says_so():
    f = lambda z, jac=True: (z - 1.0, np.eye(2))   # noqa: E731
    z, its, status, msg = snopt_solve(f, np.zeros(2), np.ones(2), np.zeros(2), 100)
    assert (its, status) == (0, "solver_failed")
    assert msg.startswith("SNOPT info 91 (SolutionResult.kInvalidInput), gradient ")


@pytest.mark.parametrize("k, radius", [(15.5, 4.0), (12.0, 4.0), (40.0, 2.0)])
def test_trust_region_radius_after_poor_and_fair_steps(k, radius):
    # a wall past 3 (past 1 for the third): the first step fills the region; its ρ is poor
    # (k = 15.5: radius → ¼ of it, the next step clipped to it) or fair (radius kept)
    def wall(z):
        w = max(z - (3.0 if radius > 2 else 1.0), 0.0)
        return np.array([z - 10.0 + k * w * w]), np.array([[1.0 + 2 * k * w]])
    ref = _reference_tr_points(lambda z: tuple(float(v.ravel()[0]) for v in wall(np.array([z]))),
                               0.0, 8, radius)
    f, calls = _plain(lambda z: wall(float(z[0])))
    mp_trust_region_loop(f, np.zeros(1), -np.inf * np.ones(1), np.inf * np.ones(1), 7,
                         radius=radius)
    n = min(len(calls), 8)
    assert np.array(calls)[:n, 0] == pytest.approx(ref[:n], abs=1e-6)


def test_forward_differences_never_ask_for_a_jacobian():
    # jacobian="forward" is for residuals without one: fun is only ever called with jac=False
    asked = []

    def fun(z, jac=None):
        asked.append(jac)
        if jac is not False:
            raise AssertionError("asked for a Jacobian")
        return _A * z - _B, None
    z, _, status, _ = lm_loop(fun, np.zeros(2), -INF2, INF2, 50, jacobian="forward")
    assert status == "converged" and z == pytest.approx(_B / _A, rel=1e-6)
    assert set(asked) == {False} and len(asked) > 3
