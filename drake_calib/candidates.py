"""Candidate models, compared by cross-validation on the calibration data: structures and priors.

A candidate is a **structure** — a term list replacing the set-up's (the geometric term implied) —
optionally with a **prior rung** ``+prior<f>``:

==================  ==========================================================================
geometric           the description's geometric errors (for the study's UR10: its 36 parameters)
complete            per-joint frame errors (JointFrameErrors) on a DH robot: every tilt, also
                    between parallel axes
hayati              + Hayati β tilts for nominally parallel joints (UR joints 3, 4)
compliance-2        + joint compliance c_i·τ_i(q) under gravity on the shoulder (joint 2)
compliance-3        + on the elbow (joint 3)
compliance-23       + on joints 2, 3
compliance-234      + on joints 2, 3, 4
compliance-2345     + on joints 2 … 5
harmonic-23         + first-harmonic joint errors on joints 2, 3
tracker-scale       + a length scale per tracker axis
compliance-23+hayati  both
==================  ==========================================================================

``<structure>+prior<f>`` fits that structure with zero-mean Gaussian priors (MAP): ``f`` times the
set-up's ``estimation.prior_sigma`` (and overrides), or, when it gives none, ``f`` times
``DEFAULT_PRIOR`` (1 mm / 0.2° on the chain's lengths / angles; base and tool frames free) —
``+noprior`` drops the set-up's prior. The default list adds a ladder of rungs (``LADDER``, or
``SETUP_LADDER`` around a set-up's own prior) on the complete structure.

``choose`` applies the one-standard-error rule: the candidate with the lowest mean held-out
position error is the reference; of the candidates within one paired standard error of it, the
simplest — fewest effective parameters ν = trace((H_d + H_p)⁻¹H_d), the rank for a prior-free
model, less as a prior pins directions the data barely see — wins (ties: the lower error). The
held-out error of the model chosen this way is optimistic: the choice looked at those same
errors. ``nested_cross_validate`` measures the whole procedure — selection and fit — on poses
neither of them saw. For the prior rungs the Laplace log evidence (marginal likelihood) is
reported as a cross-check: within one structure it ranks the rungs without any held-out data.
"""
from __future__ import annotations

import dataclasses
import os
import re
import threading
import types

import numpy as np

from drake_calib.errors import InputError
from drake_calib.estimation.crossval import (CrossValidation, cross_validate, fold_indices,
                                             paired_gain)
from drake_calib.estimation.evidence import log_evidence
from drake_calib.estimation.noise_floor import noise_floor
from drake_calib.io.measurements import Measurements
from drake_calib.io.setup import FromMeasurements, PriorSigma, Setup, base_from_measurements
from drake_calib.model.poses import pose_residual
from drake_calib.model.terms import Compliance, Harmonics, Hayati, JointFrameErrors, TrackerScale
from drake_calib.pipeline import (calibration, fit_with_noise, identify_setup, make_problem,
                                  prepare)

#: Each structure is a term list that replaces the set-up's (the geometric term is implied).
STRUCTURES = {
    "geometric": [],
    "complete": [JointFrameErrors()],
    "hayati": [Hayati()],
    "compliance-2": [Compliance([2])],
    "compliance-3": [Compliance([3])],
    "compliance-23": [Compliance([2, 3])],
    "compliance-234": [Compliance([2, 3, 4])],
    "compliance-2345": [Compliance([2, 3, 4, 5])],
    "harmonic-23": [Harmonics([2, 3])],
    "tracker-scale": [TrackerScale()],
    "compliance-23+hayati": [Compliance([2, 3]), Hayati()],
}
#: The prior a rung scales when the set-up gives none: a machined arm's tolerances (1 σ).
DEFAULT_PRIOR = PriorSigma(length_mm=1.0, angle_deg=0.2)
LADDER = (0.1, 0.3, 1.0, 3.0)             # × DEFAULT_PRIOR
SETUP_LADDER = (0.25, 0.5, 2.0, 4.0)      # × the set-up's prior (×1 is the structure itself)
_RUNG = re.compile(r"^(?P<structure>.+?)\+(?:prior(?P<factor>[0-9]*\.?[0-9]+)|(?P<none>noprior))$")


def parse_candidate(name: str) -> tuple[str, float | None, bool]:
    """``"complete+prior0.3"`` → ("complete", 0.3, False); ``"geometric+noprior"`` →
    ("geometric", None, True); a structure name → (name, None, False)."""
    m = _RUNG.match(name)
    structure, factor, drop = ((m["structure"], float(m["factor"]) if m["factor"] else None,
                                bool(m["none"])) if m else (name, None, False))
    if structure not in STRUCTURES:
        raise InputError(f"unknown model {name!r}; structures: {', '.join(STRUCTURES)}, each "
                         "optionally with +prior<factor> (e.g. complete+prior1) or +noprior")
    if factor is not None and not 0.0 < factor <= 1e3:
        raise InputError(f"{name}: the prior factor must be in (0, 1000]")
    return structure, factor, drop


def apply_candidate(setup: Setup, name: str) -> Setup:
    """The set-up with candidate ``name``'s terms (and prior rung) instead of its own (a new
    set-up). A compliance payload the set-up gives is kept."""
    structure, factor, drop = parse_candidate(name)
    payload = next((t.payload_kg for t in setup.terms if isinstance(t, Compliance)), 0.0)
    terms = [dataclasses.replace(t, payload_kg=payload) if isinstance(t, Compliance) else t
             for t in STRUCTURES[structure]]
    out = setup.with_terms(terms)
    est = setup.estimation
    if drop:
        out = dataclasses.replace(out, estimation=dataclasses.replace(
            est, prior_sigma=None, prior_overrides={}))
    elif factor is not None:
        base = est.prior_sigma or DEFAULT_PRIOR
        out = dataclasses.replace(out, estimation=dataclasses.replace(
            est, prior_sigma=base.scaled(factor),
            prior_overrides={k: None if v is None else v * factor
                             for k, v in est.prior_overrides.items()}))
    return out


def default_candidates(setup: Setup) -> list[str]:
    """The candidates ``--model auto`` compares for this robot: every structure that applies to
    it (Hayati and ``complete`` need a DH description; a URDF/SDF's geometric term is already
    complete; compliance and harmonics need the joints they name to be revolute) and the prior
    ladder on the complete structure (``complete`` for a DH robot, ``geometric`` for a URDF/SDF):
    a prior cannot stand in for a missing term — DH errors cannot tilt parallel axes — so the
    ladder is on the structure that can represent any small error of the chain."""
    from drake_calib.pipeline import nominal_model
    names = []
    for n in STRUCTURES:
        try:
            nominal_model(apply_candidate(setup, n))
        except InputError:
            continue
        if n == "complete" and setup.model_spec().geometry().dh is None:
            continue
        names.append(n)
    ladder = ((["noprior"] + [f"prior{f:g}" for f in SETUP_LADDER]) if setup.estimation.prior_sigma
              else [f"prior{f:g}" for f in LADDER])
    complete = "complete" if "complete" in names else "geometric"
    return names + [f"{complete}+{r}" for r in ladder]


def _fold_setup(setup: Setup, train: Measurements) -> Setup:
    """The set-up for one fold: a single-pose base (the study's Eq. 8) whose pose is held out
    uses the fold's first training pose instead — Eq. 8 needs one measurement, any one."""
    fm = base_from_measurements(setup)
    if fm is None or fm.method != "single_pose" or fm.pose in train.pose_ids:
        return setup
    base = dataclasses.replace(setup.base, from_measurements=FromMeasurements(
        method="single_pose", pose=int(train.pose_ids[0])))
    return dataclasses.replace(setup, base=base)


def _with_noise_of(problem, like):
    """``problem`` with the noise σ of ``like`` (an estimate made on all poses)."""
    sp, sr = like.sigma_axes
    return dataclasses.replace(problem, sigma_position=sp, sigma_rotation=sr,
                               sigma_position_per_m=like.sigma_position_per_m)


class _Reuse:
    """What the candidates and folds of one comparison share, computed once: each candidate's
    nominal model (the fold set-ups differ from it only in the base), and the base pose X_MB
    of every training set. The base fit uses the nominal model at zero errors, where the
    compliance, harmonic, tracker-scale and Hayati terms change nothing (:func:`_base_signature`):
    the candidates that differ only in those share one base fit per training set, bit for bit;
    the others (complete: another chain of frames) get their own. (Sharing it with complete
    too was tried: its 1e-16 m difference moved complete's held-out errors by 1e-8.)"""

    def __init__(self):
        self.models: dict = {}
        self.bases: dict = {}

    def prepare(self, setup: Setup, meas: Measurements, name: str, indices=None):
        """``pipeline.prepare(setup, meas.subset(indices))`` with the reused parts."""
        from drake_calib import pipeline
        sub = meas if indices is None else meas.subset(indices)
        if name not in self.models:
            self.models[name] = pipeline.nominal_model(setup)
        model = self.models[name]
        key = (None if indices is None else np.asarray(indices).tobytes(), repr(setup.base),
               setup.estimation.use_rotation, _base_signature(setup))
        if key not in self.bases:
            self.bases[key] = pipeline.base_pose(setup, model, sub)
        X_MB, how = self.bases[key]
        return make_problem(setup, model.with_frames(X_MB=X_MB), sub), how


def _base_signature(setup: Setup) -> tuple:
    """The terms that can change the nominal model's arithmetic at zero errors. The others add
    exactly nothing there: 0·feature to a joint angle (compliance, harmonics), a factor 1 + 0
    (tracker scale), a rotation Ry(0) whose entries are exactly 0 and 1 (Hayati's β)."""
    return tuple(repr(t) for t in setup.terms
                 if not isinstance(t, (Compliance, Harmonics, TrackerScale, Hayati)))


def _prepare(setup: Setup, meas_all: Measurements, noise_from=None, reuse=None, name=None):
    """Per-fold problem builder: refit X_MB on the training poses when the set-up fits it; with
    ``noise_from``, the noise levels estimated on all poses."""
    def prepare_fold(sub_problem, train_indices):
        if setup.base is not None and setup.base.from_measurements is None:
            return sub_problem
        if reuse is None:
            train = meas_all.subset(train_indices)
            fold = prepare(_fold_setup(setup, train), train)[0]
        else:
            fold_setup = _fold_setup(setup, meas_all.subset(train_indices))
            fold = reuse.prepare(fold_setup, meas_all, name, train_indices)[0]
        return fold if noise_from is None else _with_noise_of(fold, noise_from)
    return prepare_fold


def evaluate_candidate(setup: Setup, meas: Measurements, name: str, *, k=None, folds=None,
                       seed=0, reuse=None, record: bool = True):
    """Candidate ``name`` on ``meas``: its fit on all poses (noise levels estimated there when
    the set-up says ``auto``) and its cross-validation. Returns (cv, calibration, the problem
    with the noise levels used). ``reuse``: a :class:`_Reuse` shared with other candidates of
    the same comparison (the same numbers, fewer base fits). ``record=False``: instead of the
    Calibration (its model-file record: identifiability tables, per-axis residuals) only what
    the comparison reads of it — ``model``, ``result``, ``setup``."""
    s = apply_candidate(setup, name)
    problem, how = prepare(s, meas) if reuse is None else reuse.prepare(s, meas, name)
    problem, res, noise = fit_with_noise(s, problem)
    cal = (calibration(s, problem, res, base_method=how, measurements=meas.source, noise=noise)
           if record else types.SimpleNamespace(model=problem.model, result=res, setup=s))
    cv = cross_validate(problem, k=k, folds=folds, seed=seed,
                        prepare=_prepare(s, meas, problem if noise is not None else None,
                                         reuse, name),
                        fit=lambda p: identify_setup(s, p, statistics=False))
    return cv, cal, problem


def cross_validate_candidate(setup: Setup, meas: Measurements, name: str, k=None, seed=0):
    """(cv, number of parameters) of candidate ``name``."""
    cv, cal, _ = evaluate_candidate(setup, meas, name, k=k, seed=seed)
    return cv, cal.model.num_parameters


def _fit_summary(cal, meas: Measurements) -> dict:
    """The fit on all poses: residual RMS, identified directions, condition, the noise floor
    (from the position and geodesic rotation residuals — the error kinds cross-validation
    reports — whatever residual the fit used)."""
    res = cal.result
    if meas.kind == "pose":
        r = pose_residual(cal.poses(meas.q), meas.X_MR)[res.accepted]
        p_err, a_err = r[:, :3], r[:, 3:]
    else:
        p_err, a_err = res.position_residuals(), None
    out = {"status": res.status, "rms_position_mm": res.rms_position_mm,
           "rms_angle_deg": res.rms_angle_deg, "rank": int(res.identifiability.rank),
           "condition_number": float(res.identifiability.condition_number),
           "noise_floor": noise_floor(p_err, a_err, int(res.identifiability.rank)).to_dict()}
    if "noise_estimate" in cal.record:
        out["noise_estimate"] = cal.record["noise_estimate"]
    return out


def _prior_text(setup: Setup) -> str | None:
    ps = setup.estimation.prior_sigma
    if ps is None and not setup.estimation.prior_overrides:
        return None
    parts = []
    if ps is not None and ps.length_mm is not None:
        parts.append(f"{ps.length_mm:.3g} mm")
    if ps is not None and ps.angle_deg is not None:
        parts.append(f"{ps.angle_deg:.3g} deg")
    if setup.estimation.prior_overrides:
        parts.append(f"{len(setup.estimation.prior_overrides)} overrides")
    return " / ".join(parts) or "overrides only"


def compare_candidates(setup: Setup, meas: Measurements, *, k=None, folds=None, candidates=None,
                       progress=None, seed=0, calibration_fit: bool = True,
                       jobs: int = 1) -> dict:
    """Cross-validated held-out errors of each candidate (``k`` folds, leave-one-out by default,
    or the user's ``folds``), its effective number of parameters, the paired comparisons with
    the geometric model and with the best, the choice, and — with ``calibration_fit`` — each
    candidate's fit on all poses with its noise floor. ``jobs`` > 1 evaluates the candidates in
    that many worker processes (:mod:`drake_calib.parallel`): the same numbers."""
    names = list(candidates or default_candidates(setup))
    if "geometric" not in names:
        names.insert(0, "geometric")
    for n in names:
        parse_candidate(n)
    token = _next_token()
    tasks = [(token, setup, meas, n, k, folds, seed, calibration_fit) for n in names]
    say = (lambda i: progress(f"cross-validating {names[i]} …")) if progress else None
    from drake_calib.parallel import run_tasks
    try:
        done = run_tasks(_candidate_task, tasks, jobs, progress=say)
    finally:
        _WORKER_REUSE.pop(token, None)
    results = [entry for entry, _ in done]
    cvs = {entry["name"]: cv for entry, cv in done}
    best = min(results, key=lambda e: e["position_mm"]["mean"])["name"]
    for entry in results:
        if entry["name"] != "geometric":
            entry["gain_vs_geometric"] = paired_gain(cvs["geometric"], cvs[entry["name"]])
        g = paired_gain(cvs[entry["name"]], cvs[best])
        entry["excess_over_best"] = {"excess_mm": g["gain_mm"], "se_mm": g["se_mm"]}
    _mark_evidence_choice(results)
    chosen, reason = choose(results)
    n = len(meas)
    scheme = ("user folds" if folds is not None else
              "leave-one-out" if k is None or k >= n else f"{k}-fold")
    return {"scheme": scheme, "candidates": results, "chosen": chosen, "reason": reason}


#: Per process: the :class:`_Reuse` of each comparison running in it (a worker serves several
#: candidates of one comparison; the token names the comparison).
_WORKER_REUSE: dict = {}
_TOKENS = iter(range(1, 2**62))


_REUSE_LOCK = threading.Lock()


def _next_token() -> tuple:
    return (os.getpid(), next(_TOKENS))


def _reuse_for(token: tuple) -> "_Reuse":
    """The :class:`_Reuse` of comparison ``token`` in this process. A worker process (another
    pid than the comparison's) forgets earlier comparisons; the calling process keeps the
    entries of comparisons other threads are running (each removes its own when it ends)."""
    with _REUSE_LOCK:
        reuse = _WORKER_REUSE.get(token)
        if reuse is None:
            if token[0] != os.getpid():
                _WORKER_REUSE.clear()
            reuse = _WORKER_REUSE[token] = _Reuse()
        return reuse


def _candidate_task(task) -> tuple[dict, CrossValidation]:
    """One candidate of :func:`compare_candidates`: its entry (plain values) and its folds'
    errors. Runs in the calling process or in a worker."""
    token, setup, meas, n, k, folds, seed, calibration_fit = task
    cv, cal, problem = evaluate_candidate(setup, meas, n, k=k, folds=folds, seed=seed,
                                          reuse=_reuse_for(token), record=calibration_fit)
    res = cal.result
    entry = {"name": n, "parameters": cal.model.num_parameters,
             "effective_parameters": float(res.effective_parameters),
             "prior": _prior_text(cal.setup), **cv.to_dict()}
    if res.prior_sigma is not None and np.isfinite(res.prior_sigma).any():
        entry["log_evidence"] = log_evidence(problem, res)
    if calibration_fit:
        entry["calibration"] = _fit_summary(cal, meas)
    return entry, cv


def _mark_evidence_choice(results: list[dict]) -> None:
    """Per structure, the prior rung with the highest log evidence (``evidence_best``)."""
    by_structure: dict = {}
    for e in results:
        if "log_evidence" in e:
            by_structure.setdefault(parse_candidate(e["name"])[0], []).append(e)
    for entries in by_structure.values():
        top = max(entries, key=lambda e: e["log_evidence"])
        for e in entries:
            e["evidence_best"] = e is top


def choose(results: list[dict]) -> tuple[str, str]:
    """The one-standard-error rule on ``compare_candidates`` entries (module docstring)."""
    best = min(results, key=lambda e: e["position_mm"]["mean"])

    def within(e):
        x = e.get("excess_over_best")
        return e is best or (x is not None and x["excess_mm"] <= x["se_mm"])

    eligible = [e for e in results if within(e)]
    pick = min(eligible, key=lambda e: (round(e["effective_parameters"], 1),
                                        e["position_mm"]["mean"]))
    m, b = pick["position_mm"]["mean"], best["position_mm"]["mean"]
    if pick is best:
        return pick["name"], (f"lowest held-out error ({m:.4f} mm) and no simpler candidate "
                              "within one paired standard error of it")
    x = pick["excess_over_best"]
    return pick["name"], (f"simplest candidate (ν = {pick['effective_parameters']:.1f} "
                          f"effective parameters) within one paired standard error of the "
                          f"best, {best['name']} ({b:.4f} mm): {m:.4f} mm, +{x['excess_mm']:.4f}"
                          f" ± {x['se_mm']:.4f}")


def select_model(setup: Setup, meas: Measurements, *, k=None, folds=None,
                 progress=None, jobs: int = 1) -> tuple[Setup, dict]:
    """Compare the candidates; the set-up with the chosen one's terms, and the comparison."""
    out = compare_candidates(setup, meas, k=k, folds=folds, progress=progress,
                             calibration_fit=False, jobs=jobs)
    return apply_candidate(setup, out["chosen"]), out


def nested_cross_validate(setup: Setup, meas: Measurements, *, k=None, folds=None, inner_k=10,
                          candidates=None, progress=None, seed=0, jobs: int = 1) -> dict:
    """Held-out error of the whole procedure ``calibrate --model auto`` runs.

    Outer folds (leave-one-out when ``k`` is None, or the user's ``folds``) hold poses out of
    everything: on the remaining poses the candidates are compared by ``inner_k``-fold
    cross-validation, the chosen model is calibrated (the base pose refitted as the set-up says,
    noise levels estimated if it says ``auto``) and predicts the held-out poses. The result is
    what a user should expect on poses the calibration never saw, selection included. ``jobs``
    > 1 runs the outer folds in that many worker processes: the same numbers."""
    n = len(meas)
    pos, ang = np.full(n, np.nan), np.full(n, np.nan)
    outer = folds if folds is not None else fold_indices(n, k, seed)
    tasks = [(setup, meas, held, inner_k, candidates, seed) for held in outer]
    say = ((lambda i: progress(f"nested cross-validation: outer fold {i + 1}/{len(outer)} …"))
           if progress else None)
    from drake_calib.parallel import run_tasks
    done = run_tasks(_outer_fold_task, tasks, jobs, progress=say)
    chosen, inner_schemes, converged = [], set(), 0
    for held, (p_err, a_err, name, scheme, ok) in zip(outer, done):
        pos[held], ang[held] = p_err, a_err
        chosen.append(name)
        inner_schemes.add(scheme)
        converged += ok
    cv = CrossValidation(folds=len(outer), position_mm=pos, angle_deg=ang, converged=converged)
    names, counts = np.unique(chosen, return_counts=True)
    return {"scheme": ("user folds" if folds is not None else
                       "leave-one-out" if k is None or k >= n else f"{k}-fold"),
            "inner_scheme": " / ".join(sorted(inner_schemes)),
            **cv.to_dict(), "chosen_per_fold": chosen,
            "chosen_counts": {str(a): int(b) for a, b in zip(names, counts)}}


def _outer_fold_task(task):
    """One outer fold of :func:`nested_cross_validate`: selection and fit on its training
    poses, the held-out errors (mm, deg), the choice, the inner scheme, converged or not."""
    from drake_calib.pipeline import calibrate
    setup, meas, held, inner_k, candidates, seed = task
    n = len(meas)
    train = meas.subset(np.setdiff1d(np.arange(n), held))
    s = _fold_setup(setup, train)
    inner = compare_candidates(s, train, k=inner_k if inner_k < len(train) else None,
                               candidates=candidates, seed=seed, calibration_fit=False)
    cal = calibrate(apply_candidate(s, inner["chosen"]), train)
    test = make_problem(cal.setup, cal.model, meas.subset(held))
    p_err, a_err = test.errors(cal.e)
    return (p_err * 1e3, np.degrees(a_err), inner["chosen"], inner["scheme"],
            cal.result.status == "converged")
