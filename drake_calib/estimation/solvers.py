"""Identification: nonlinear least squares on a :class:`CalibrationProblem`, five ways.

``method``:

* ``"lm"`` (default, the fastest that agrees with the others) — Levenberg–Marquardt in numpy on
  the exact Jacobian;
* ``"mp-lm"`` — a trust-region Gauss–Newton loop whose every step is a small Drake
  ``MathematicalProgram`` (``Add2NormSquaredCost`` on the linearised residual plus a bounding-box
  trust region and the parameter bounds), solved by Drake's QP solvers;
* ``"snopt"`` — the whole nonlinear program (cost ½‖r_w‖², bounds) handed to SNOPT with the exact
  gradient;
* ``"scipy"`` — ``scipy.optimize.least_squares`` on the same residual and Jacobian (cross-check);
* ``"study"`` — the study's own method: LM with forward finite differences over every free
  parameter, zero start, at most 500 iterations (slow, kept for honest comparison).

``split``: ``"subset"`` (default) estimates a maximal identifiable subset (column-pivoted QR) and
keeps the dependent parameters at their start values, so unidentifiable directions cannot drift;
``"min-norm"`` estimates every free parameter with rank-truncated Gauss–Newton steps from zero,
the even split a damped LM from zero returns (what the study's tables print).

``loss``: ``"linear"``, or a robust per-pose reweighting (``"huber"``, ``"cauchy"``, ``"reject"``)
by iteratively reweighted least squares on the χ(6) statistic of each pose.
"""
from __future__ import annotations

import time

import numpy as np

from drake_calib.blas import ONE_THREAD_BLAS
from drake_calib.errors import CalibrationError, InputError
from drake_calib.estimation.identifiability import analyze, format_combination, numerical_rank
from drake_calib.estimation.problem import CalibrationProblem
from drake_calib.estimation.result import IdentificationResult, finish
from drake_calib.estimation.steps import lm_loop, mp_trust_region_loop, snopt_solve
from drake_calib.io.setup import LOSSES, METHODS, SPLITS   # the set-up's vocabulary


def structural_rank(problem: CalibrationProblem, samples: int = 60, seed: int = 0) -> int:
    """Rank of the free columns over random configurations inside the joint limits: what a
    well-spread pose set identifies. A data set with a lower rank is rank deficient.
    Cached on the robot's geometry, keyed by the mask and everything else the rank depends on
    (:func:`_structure_key`)."""
    key = (samples, seed, problem.free.tobytes()) + _structure_key(problem)
    shared = problem.model.geometry.__dict__.setdefault("_structural_rank_cache", {})
    if key not in shared:
        if len(shared) > 256:
            shared.clear()
        shared[key] = _structural_rank(problem, samples, seed)
    return shared[key]


def _structure_key(problem: CalibrationProblem) -> tuple:
    """What the structural rank depends on besides the robot (the cache lives on its geometry,
    shared by every model of it): terms, tool, residual and noise model — not the nominal base
    pose X_MB, which only rotates and moves the measured frames rigidly (the rank of the free
    columns is invariant; each cross-validation fold refits X_MB, and recomputing the same rank
    per fold was a fifth of ``--model auto``)."""
    m = problem.model
    tool = m.tool
    tool_key = (tool.X_ER.tobytes() if hasattr(tool, "X_ER") else
                (tuple(tool.names), np.asarray(tool.p_E).tobytes()))
    return (repr(m.spec.terms), tool_key, m.num_parameters, problem.observation.kind,
            problem.rotation_residual, problem.euler, repr(problem.sigma_position),
            repr(problem.sigma_rotation), float(problem.sigma_position_per_m),
            problem.noise_frame, bool(problem.trust_rotation))


def _structural_rank(problem, samples, seed):
    rng = np.random.default_rng(seed)
    lo, hi = problem.model.geometry.sampling_limits()
    q = rng.uniform(lo, hi, (samples, len(lo)))
    p = problem.synthetic(q)
    p.prior_sigma = np.full(problem.model.num_parameters, np.inf)   # the data's rank, not the prior's
    _, J = p.weighted(np.zeros(problem.model.num_parameters))
    Jf = J[:, problem.free]
    norms = np.linalg.norm(Jf, axis=0)
    return numerical_rank(np.linalg.svd(Jf / np.where(norms > 0, norms, 1.0), compute_uv=False))


def _single_threaded_blas():
    """BLAS limited to one thread: the matrices here are tall and thin (6N × ≤ 50), where
    OpenBLAS threads cost more than they give (measured 3–10× slower on 2 busy cores)."""
    from drake_calib.estimation.identifiability import _scipy_lapack
    _scipy_lapack()        # scipy's LAPACK (the pivoted QR) loaded first, so it is held too
    return ONE_THREAD_BLAS


def identify(problem: CalibrationProblem, *, method: str = "lm", split: str = "subset",
             loss: str = "linear", loss_threshold: float | None = None, e0=None,
             max_iterations: int | None = None, program=None,
             statistics: bool = True) -> IdentificationResult:
    """Identify the parameter errors; the result says how it went (see ``IdentificationResult``).

    ``program``: an :class:`~drake_calib.estimation.program.IdentificationProgram` from
    ``problem.to_program()``, possibly extended by the user, solved by SNOPT (``method="ipopt"``:
    IPOPT) instead of the least-squares methods; ``split`` and ``loss`` do not apply to it.
    ``statistics=False``: no covariance, σ̂, ν or outlier flags (NaN) — for callers that read
    the estimate and the status only (cross-validation folds, the base fit); the same fit."""
    if program is not None:
        from drake_calib.estimation.program import IdentificationProgram, solve_program
        if not isinstance(program, IdentificationProgram) or program.problem is not problem:
            raise InputError("program: pass the IdentificationProgram that this problem's "
                             "to_program() returned")
        if loss != "linear":
            raise InputError("a program is solved with the linear loss only")
        with _single_threaded_blas():
            return solve_program(program, method=method if method in ("snopt", "ipopt")
                                 else "snopt", max_iterations=max_iterations)
    with _single_threaded_blas():
        return _identify(problem, method, split, loss, loss_threshold, e0, max_iterations,
                         statistics)


def _identify(problem, method, split, loss, loss_threshold, e0, max_iterations,
              statistics=True):
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; choose one of {METHODS}")
    if split not in SPLITS:
        raise InputError(f"unknown split {split!r}; choose one of {SPLITS}")
    if loss not in LOSSES:
        raise InputError(f"unknown loss {loss!r}; choose one of {LOSSES}")
    t0 = time.perf_counter()
    P = problem.model.num_parameters
    e_start = np.zeros(P) if e0 is None else np.asarray(e0, float).copy()
    if not np.all(np.isfinite(e_start)):
        raise CalibrationError("the start values are not finite")
    N = problem.num_poses
    rw, Jw = problem.weighted(e_start)
    if not (np.all(np.isfinite(rw)) and np.all(np.isfinite(Jw))):
        raise CalibrationError("the residual or Jacobian at the start is not finite")
    names = problem.model.parameters.names
    ident = analyze(Jw[: problem.num_rows], names, problem.free)
    prior = problem.has_prior() & problem.free
    if method == "study" or split == "min-norm":
        estimated, split_used = problem.free.copy(), "min-norm"
    else:
        estimated, split_used = (ident.identifiable | prior) & problem.free, "subset"
    status, message = "converged", ""
    full = structural_rank(problem)
    if ident.rank < full:
        status = "rank_deficient"
        message = (f"the poses identify only {ident.rank} of the {full} directions a spread pose "
                   f"set identifies ({N} poses); dependent: "
                   + ", ".join(format_combination(c) for c in ident.null_combinations))
    weights = np.ones(N)
    cost0 = 0.5 * float(rw @ rw)
    e = e_start
    its_total = 0
    memo = {(e_start.tobytes(), weights.tobytes()): (rw, Jw)}
    for _outer in range(1 if loss == "linear" else 12):
        e, its, st, msg = _solve(problem, method, e, estimated, split_used == "min-norm",
                                 ident.rank, weights, max_iterations, memo)
        its_total += its
        if st != "converged":
            if status == "rank_deficient":   # the rank problem is the cause to report first
                message += f"; and the solver stopped: {msg}"
            else:
                status, message = st, msg
            break
        if loss == "linear":
            break
        new = _robust_weights(problem, e, loss, loss_threshold)
        if np.allclose(new, weights, atol=1e-3):
            weights = new
            break
        weights = new
    if status == "converged":
        rejected = int(np.sum(weights < 0.5))
        message = message or (f"{rejected} poses down-weighted by the {loss} loss" if rejected
                              else "")
    last = memo.get((e.tobytes(), weights.tobytes()))
    return finish(method, status, message, problem, e, estimated, its_total, cost0, ident,
                  pose_weights=weights, time_s=time.perf_counter() - t0, split=split_used,
                  evaluated=last, statistics=statistics)


def _robust_weights(problem, e, loss, threshold):
    """Per-configuration weights from the χ² statistic of each configuration's whitened rows,
    scaled by the median (robust to the outliers themselves) for the typical number of rows."""
    from drake_calib.estimation.chi2 import chi2_median, chi2_ppf

    d2 = np.sum(problem.whitened_residuals(e) ** 2, axis=1)
    rows = max(int(np.median(problem.mask.sum(axis=1))), 1)
    s2 = max(np.median(d2) / chi2_median(rows), 1e-12)
    u = np.sqrt(d2 / s2)
    c = threshold if threshold is not None else {
        "huber": np.sqrt(chi2_ppf(0.99, rows)),
        "cauchy": np.sqrt(chi2_ppf(0.99, rows)),
        "reject": np.sqrt(chi2_ppf(0.999, rows))}[loss]
    if loss == "huber":
        return np.where(u <= c, 1.0, c / u)
    if loss == "cauchy":
        return 1.0 / (1.0 + (u / c) ** 2)
    return (u <= c).astype(float)


def _solve(problem, method, e_start, estimated, min_norm, rank, weights, max_iterations, memo):
    """Run one solver on the estimated columns; returns (e, iterations, status, message).
    ``memo`` holds the last full evaluation (key: e and weights), so neither the solver's first
    evaluation nor the final statistics repeat one already made."""
    idx = np.flatnonzero(estimated)
    s = problem.scales[idx]
    z0 = e_start[idx] * s
    lower, upper = problem.lower[idx] * s, problem.upper[idx] * s

    def expand(z):
        e = e_start.copy()
        e[idx] = z / s
        return e

    wkey = weights.tobytes()

    def fun(z, jac=True):
        e = expand(z)
        if not np.all(np.isfinite(e)):
            raise CalibrationError("non-finite parameters during the solve")
        key = (e.tobytes(), wkey)
        if key in memo:
            rw, Jw = memo[key]
        else:
            rw, Jw = problem.weighted(e, jacobian=jac, row_weights=weights)
            if jac:
                while len(memo) >= 2:      # keep the current point and the last trial
                    memo.pop(next(iter(memo)))
                memo[key] = (rw, Jw)
        return rw, (Jw[:, idx] if jac else None)

    if method in ("lm", "study"):
        jac = "exact" if method == "lm" else "forward"
        it_max = max_iterations or (100 if method == "lm" else 500)
        z, its, st, msg = lm_loop(fun, z0, lower, upper, it_max, jacobian=jac,
                                  truncate_rank=rank if min_norm and method == "lm" else None,
                                  marquardt=method == "lm" and not min_norm)
    elif method == "mp-lm":
        z, its, st, msg = mp_trust_region_loop(fun, z0, lower, upper, max_iterations or 100,
                                               truncate_rank=rank if min_norm else None)
    elif method == "snopt":
        z, its, st, msg = snopt_solve(fun, z0, lower, upper, max_iterations or 500)
    else:
        import scipy.optimize

        bounded = np.any(np.isfinite(lower)) or np.any(np.isfinite(upper))
        if min_norm:
            raise InputError("the scipy method supports split='subset' only")
        sol = scipy.optimize.least_squares(
            lambda z: fun(z, jac=False)[0], z0, jac=lambda z: fun(z)[1],
            method="trf" if bounded else "lm", bounds=(lower, upper) if bounded else (-np.inf, np.inf),
            xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=max_iterations or 200)
        z, its = sol.x, int(sol.nfev)
        st = "converged" if sol.status > 0 else "max_iterations"
        msg = f"scipy least_squares: {sol.message}"
    return expand(z), its, st, msg
