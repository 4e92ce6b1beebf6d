"""χ² quantiles for integer degrees of freedom without scipy.stats.

``scipy.stats`` costs ~0.25 s to import — a third of a whole ``calibrate`` run — for the one
number per fit this module gives: the χ²(k) quantile of the outlier flag (and the robust losses'
thresholds). For an integer k the tail Q(x) = P(χ²(k) > x) has a closed form (a finite sum, with
erfc for odd k); bisection on it reaches the quantile to a few ulp of scipy's ``chi2.ppf``
(tests/test_chi2.py compares them). Other arguments fall back to scipy.
"""
from __future__ import annotations

import functools
import math

import numpy as np


def _sf(x: float, k: int) -> float:
    """P(χ²(k) > x) for integer k ≥ 1."""
    if x <= 0.0:
        return 1.0
    h = 0.5 * x
    if k % 2 == 0:
        term, total = 1.0, 1.0
        for j in range(1, k // 2):
            term *= h / j
            total += term
        return math.exp(-h) * total
    total = math.erfc(math.sqrt(h))
    term = math.sqrt(h) / math.gamma(1.5)                 # h^(1/2) / Γ(3/2)
    acc = 0.0
    for j in range((k - 1) // 2):
        acc += term
        term *= h / (j + 1.5)
    return total + math.exp(-h) * acc


@functools.lru_cache(maxsize=256)
def _ppf_int(p: float, k: int) -> float:
    q = 1.0 - p                                           # the tail the quantile leaves
    lo, hi = 0.0, max(2.0 * k, 1.0)
    while _sf(hi, k) > q:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if _sf(mid, k) > q:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def chi2_ppf(p: float, dof):
    """The χ²(dof) quantile at probability p (scipy's ``chi2.ppf``), elementwise over ``dof``."""
    d = np.asarray(dof)
    flat = d.ravel()
    if (0.5 <= p < 1.0 and flat.size and np.all(flat == np.round(flat))
            and np.all((flat >= 1) & (flat <= 1000))):
        out = np.array([_ppf_int(float(p), int(v)) for v in flat], float).reshape(d.shape)
        return out if d.ndim else float(out)
    import scipy.stats
    return scipy.stats.chi2.ppf(p, dof)


def chi2_median(dof):
    """The χ²(dof) median (scipy's ``chi2.median``)."""
    return chi2_ppf(0.5, dof)
