"""Candidate models beyond the study's 36 geometric parameters, compared by cross-validation.

Each candidate switches on optional terms of the :class:`KinematicModel`:

==================  ==========================================================================
geometric           the study's 36 parameters
hayati              + Hayati β tilts for nominally parallel joints (UR joints 3, 4)
compliance-23       + joint compliance c_i·τ_i(q) under gravity on joints 2, 3
compliance-234      + on joints 2, 3, 4
compliance-2345     + on joints 2 … 5
harmonic-23         + first-harmonic joint errors on joints 2, 3
tracker-scale       + a length scale per tracker axis
compliance-23+hayati  both
==================  ==========================================================================

``select_model`` picks the simplest candidate whose held-out position error beats the geometric
model's by more than two paired standard errors — on the calibration data alone.
"""
from __future__ import annotations

import copy

import numpy as np

from drake_calib.errors import InputError
from drake_calib.estimation.crossval import cross_validate, paired_gain
from drake_calib.io.measurements import Measurements
from drake_calib.io.setup import Setup
from drake_calib.pipeline import base_pose, make_problem, nominal_model

CANDIDATES = {
    "geometric": {},
    "hayati": {"hayati": True},
    "compliance-23": {"compliance_joints": [2, 3]},
    "compliance-234": {"compliance_joints": [2, 3, 4]},
    "compliance-2345": {"compliance_joints": [2, 3, 4, 5]},
    "harmonic-23": {"harmonic_joints": [2, 3]},
    "tracker-scale": {"tracker_scale": True},
    "compliance-23+hayati": {"compliance_joints": [2, 3], "hayati": True},
}
SIGNIFICANCE = 2.0  # paired standard errors


def apply_candidate(setup: Setup, name: str) -> Setup:
    """Switch the set-up's estimation terms to those of candidate ``name`` (in place)."""
    if name not in CANDIDATES:
        raise InputError(f"unknown model {name!r}; candidates: {', '.join(CANDIDATES)}")
    est = setup.estimation
    est.hayati, est.compliance_joints, est.harmonic_joints, est.tracker_scale = False, [], [], False
    for k, v in CANDIDATES[name].items():
        setattr(est, k, copy.copy(v))
    return setup


def _prepare(setup: Setup, meas_all: Measurements):
    """Per-fold problem builder: refit X_MB on the training poses when the set-up fits it."""
    def prepare(sub_problem, train_indices):
        if setup.base is not None and setup.base.from_measurements is None:
            return sub_problem
        train = meas_all.subset(train_indices)
        model = sub_problem.model.replace(X_MB=np.eye(4))
        model = model.replace(X_MB=base_pose(setup, model, train)[0])
        return make_problem(setup, model, train)
    return prepare


def cross_validate_candidate(setup: Setup, meas: Measurements, name: str, k=None, seed=0):
    s = apply_candidate(copy.deepcopy(setup), name)
    model = nominal_model(s)
    model = model.replace(X_MB=base_pose(s, model, meas)[0])
    problem = make_problem(s, model, meas)
    cv = cross_validate(problem, k=k, seed=seed, prepare=_prepare(s, meas),
                        method=s.estimation.method, split="subset", loss=s.estimation.loss)
    return cv, model.num_parameters


def compare_candidates(setup: Setup, meas: Measurements, *, k=None, candidates=None,
                       progress=None, seed=0) -> dict:
    """Cross-validated held-out errors of each candidate and the paired gain over geometric."""
    names = list(candidates or CANDIDATES)
    if "geometric" not in names:
        names.insert(0, "geometric")
    for n in names:
        if n not in CANDIDATES:
            raise InputError(f"unknown candidate {n!r}; candidates: {', '.join(CANDIDATES)}")
    results, cvs = [], {}
    for n in names:
        if progress:
            progress(f"cross-validating {n} …")
        cv, P = cross_validate_candidate(setup, meas, n, k=k, seed=seed)
        cvs[n] = cv
        entry = {"name": n, "parameters": P, **cv.to_dict()}
        results.append(entry)
    for entry in results:
        if entry["name"] != "geometric":
            entry["gain_vs_geometric"] = paired_gain(cvs["geometric"], cvs[entry["name"]])
    chosen, reason = "geometric", "no candidate beats the geometric model by > 2 paired s.e."
    for entry in sorted(results, key=lambda e: e["parameters"]):
        g = entry.get("gain_vs_geometric")
        if g and g["gain_mm"] > 0 and g["z"] > SIGNIFICANCE:
            chosen = entry["name"]
            reason = (f"simplest model with a significant gain: {g['gain_mm']:.4f} mm "
                      f"± {g['se_mm']:.4f} (z = {g['z']:.1f})")
            break
    scheme = "leave-one-out" if k is None else f"{k}-fold"
    return {"scheme": scheme, "candidates": results, "chosen": chosen, "reason": reason}


def select_model(setup: Setup, meas: Measurements, *, k=None, progress=None) -> dict:
    """Compare the candidates and switch the set-up to the chosen one (in place)."""
    out = compare_candidates(setup, meas, k=k, progress=progress)
    apply_candidate(setup, out["chosen"])
    return out
