"""Which parameters a set of configurations can identify, and how well.

Works on the scaled, weighted Jacobian of a :class:`CalibrationProblem` (columns in display units,
mm and deg, rows divided by the noise). Reports:

* singular values, numerical rank, condition number of the identifiable directions;
* the null space written as readable combinations (``base_z − d1``, ``d2 − d4``): a reduced row
  echelon form of the null-space basis, pivots taken in parameter order;
* the identifiable combination of every dependent group (``base_z + d1``, ``d2 + d3 + d4``: the
  sums the study's Table 8 lists);
* a maximal identifiable subset (column-pivoted QR), and the observability indices O1–O5 of
  Sun & Hollerbach (1997) on that subset;
* parameter correlations of the identifiable subset.
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np

RANK_TOL = 1e-5  # singular values below RANK_TOL · σ_max count as zero
COEF_TOL = 1e-3  # combination coefficients below this (relative) are dropped when printed


@dataclasses.dataclass
class Identifiability:
    """What :func:`analyze` found. The readable combinations, observability indices and
    correlations are derived on first use (the solver itself needs only rank and subset)."""

    names: list[str]
    singular_values: np.ndarray       # of the column-normalised Jacobian of the free columns
    rank: int
    free: np.ndarray                  # (P,) bool: columns analysed
    identifiable: np.ndarray          # (P,) bool: a maximal identifiable subset
    condition_number: float           # σ_max / σ_rank of the identifiable directions (normalised)
    subset_gram: np.ndarray           # JᵀJ of the identifiable subset (display units, weighted)
    rows: int                         # rows of the Jacobian
    reduced: np.ndarray               # R of the column-normalised free Jacobian (Q R = J_n)
    column_norms: np.ndarray          # the norms the free columns were divided by

    @functools.cached_property
    def null_basis(self) -> np.ndarray:
        """(free, nullity) null directions in display units, each scaled to a largest entry of
        1 (the right singular vectors past the rank; computed when first asked for)."""
        _, _, Vt = np.linalg.svd(self.reduced, full_matrices=False)
        null = Vt[self.rank:].T / self.column_norms[:, None]
        if null.shape[1]:
            null = null / np.max(np.abs(null), axis=0)
        return null

    @functools.cached_property
    def _combinations(self):
        return _readable(self.null_basis, [self.names[i] for i in np.flatnonzero(self.free)])

    @property
    def null_combinations(self) -> list[dict]:
        """[{name: coefficient}] readable null directions (e.g. base_z − d1)."""
        return self._combinations[0]

    @property
    def group_sums(self) -> list[dict]:
        """[{name: coefficient}] the identifiable combination of each dependent group."""
        return self._combinations[1]

    @functools.cached_property
    def observability(self) -> dict:
        """O1 … O5 on the identifiable subset."""
        if not self.rank:
            return {}
        s = np.sqrt(np.clip(np.linalg.eigvalsh(self.subset_gram)[::-1], 0.0, None))
        return observability_indices(s, self.rows)

    @functools.cached_property
    def correlations(self) -> np.ndarray:
        """(k, k) parameter correlations of the identifiable subset."""
        if not self.rank:
            return np.zeros((0, 0))
        cov = np.linalg.pinv(self.subset_gram)
        d = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
        return cov / np.outer(d, d)

    @property
    def num_free(self) -> int:
        return int(self.free.sum())

    def strong_correlations(self, threshold: float = 0.9) -> list[tuple[str, str, float]]:
        """Pairs of the identifiable subset with |ρ| ≥ ``threshold``, strongest first."""
        C = self.correlations
        names = [n for n, b in zip(self.names, self.identifiable) if b]
        i, j = np.triu_indices(len(names), 1)
        keep = np.abs(C[i, j]) >= threshold
        pairs = [(names[a], names[b], float(C[a, b])) for a, b in zip(i[keep], j[keep])]
        return sorted(pairs, key=lambda t: -abs(t[2]))

    def confounding(self, groups: dict, threshold: float = 0.9) -> list[str]:
        """Warnings for the terms outside the geometric groups (``groups``: name → group): terms
        in a dependent combination (together they act like no change at all), or a term whose
        estimate trades against another parameter's (|ρ| ≥ ``threshold``) on these poses."""
        geometric = {"base", "dh", "joint", "marker", "target"}
        remedy = {"compliance": "poses that spread the gravity torques further would separate them",
                  "harmonic": "poses that spread the joint over more of its turn would separate them",
                  "scale": "only an independently known length (a calibrated artefact) fixes it"}
        extra = [n for k, n in enumerate(self.names)
                 if self.free[k] and groups.get(n, "dh") not in geometric]
        out, reported = [], set()
        for combo in self.null_combinations:
            names = [n for n in extra if n in combo]
            if names:
                reported.update(names)
                how = remedy.get(groups[names[0]], "more varied poses may separate them")
                out.append(f"{', '.join(names)} not identifiable on these poses: "
                           f"{format_combination(combo)} changes no prediction (only its "
                           f"complement is estimated; {how})")
        strong = self.strong_correlations(threshold)
        for name in extra:
            partners = [(b if a == name else a, r) for a, b, r in strong if name in (a, b)]
            if name not in reported and partners:
                other, r = partners[0]
                how = remedy.get(groups[name], "more varied poses may separate them")
                out.append(f"{name} is confounded with {other} on these poses (correlation "
                           f"{r:+.3f}): their estimates trade against each other; {how}")
        return out

    def summary(self) -> str:
        lines = [f"rank {self.rank} of {self.num_free} free parameters; condition number of the "
                 f"identifiable directions {self.condition_number:.4g}",
                 "dependent combinations (act identically, only their complement is identifiable):"]
        lines += [f"  {format_combination(c)}" for c in self.null_combinations] or ["  none"]
        lines.append("identifiable sums of dependent groups: "
                     + (", ".join(format_combination(c) for c in self.group_sums) or "none"))
        lines.append("observability: " + ", ".join(f"{k} {v:.4g}" for k, v in self.observability.items()))
        strong = self.strong_correlations()
        lines.append(f"strongly correlated pairs (|ρ| ≥ 0.9) of the identifiable subset: {len(strong)}"
                     + "".join(f"\n  {a} ~ {b}: {r:+.3f}" for a, b, r in strong[:10])
                     + ("\n  …" if len(strong) > 10 else ""))
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"rank": self.rank, "free": self.num_free,
                "condition_number": self.condition_number,
                "singular_values": [float(s) for s in self.singular_values],
                "dependent_combinations": [format_combination(c) for c in self.null_combinations],
                "identifiable_sums": [format_combination(c) for c in self.group_sums],
                "identifiable_subset": [n for n, b in zip(self.names, self.identifiable) if b],
                "observability": self.observability,
                "strong_correlations": [{"a": a, "b": b, "rho": r}
                                        for a, b, r in self.strong_correlations()]}


def format_combination(combo: dict) -> str:
    """``{'base_z': 1, 'd1': -1}`` → ``'base_z − d1'``; non-unit coefficients printed."""
    out = ""
    for i, (name, c) in enumerate(combo.items()):
        sign = "−" if c < 0 else "+"
        mag = abs(c)
        term = name if abs(mag - 1) < 1e-6 else f"{mag:.4g}·{name}"
        out += (("−" if c < 0 else "") + term) if i == 0 else f" {sign} {term}"
    return out


def observability_indices(s: np.ndarray, m: int) -> dict:
    """O1–O5 (Sun & Hollerbach) from the singular values s of an m-row Jacobian."""
    s = np.asarray(s, float)
    return {"O1": float(np.exp(np.mean(np.log(s))) / np.sqrt(m)), "O2": float(s[-1] / s[0]),
            "O3": float(s[-1]), "O4": float(s[-1] ** 2 / s[0]), "O5": float(1.0 / np.sum(1.0 / s))}


def _rref(A: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Reduced row echelon form, pivots in column order (partial pivoting for stability)."""
    A = A.copy()
    rows, cols = A.shape
    r = 0
    for c in range(cols):
        if r == rows:
            break
        p = r + int(np.argmax(np.abs(A[r:, c])))
        if abs(A[p, c]) < tol:
            continue
        A[[r, p]] = A[[p, r]]
        A[r] /= A[r, c]
        for k in range(rows):
            if k != r:
                A[k] -= A[k, c] * A[r]
        r += 1
    return A[:r]


def _combo(vec: np.ndarray, names: list[str]) -> dict:
    vec = vec / np.max(np.abs(vec))
    return {names[i]: float(round(v, 6)) for i, v in enumerate(vec) if abs(v) > COEF_TOL}


def numerical_rank(s: np.ndarray, rank_tol: float = RANK_TOL) -> int:
    """Number of singular values above ``rank_tol`` times the largest."""
    return int(np.sum(s > rank_tol * s[0])) if s.size and s[0] > 0 else 0


def analyze(J: np.ndarray, names: list[str], free=None, rank_tol: float = RANK_TOL,
            priority=None) -> Identifiability:
    """Identifiability of the columns ``free`` of a scaled Jacobian J (m, P).

    Rank, null space, subset choice and condition number are computed on the column-normalised
    Jacobian (every column scaled to unit norm), so they do not depend on the parameters' units;
    the combinations are then written in display units (mm, deg, …). The observability indices
    use the noise-weighted Jacobian in display units, as is customary. ``priority`` (P,) breaks
    ties between columns that act identically (e.g. base_z and d1): the higher one is kept in
    the identifiable subset; by default base > marker > the rest, so the frames absorb the
    dependent DH terms and the DH table stays nominal there.
    """
    P = J.shape[1]
    free = np.ones(P, bool) if free is None else np.asarray(free, bool)
    cols = np.flatnonzero(free)
    Jf = J[:, cols]
    norms = np.linalg.norm(Jf, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    Jn = Jf / norms
    # one thin QR of the tall Jacobian; SVD and pivoting on the small R give the same singular
    # values, right singular vectors and pivot order (Q is orthonormal)
    Rn = np.linalg.qr(Jn, mode="r") if Jn.shape[0] > Jn.shape[1] else Jn
    s = np.linalg.svd(Rn, compute_uv=False)
    rank = numerical_rank(s, rank_tol)

    # maximal identifiable subset by column-pivoted QR
    if priority is None:
        priority = [2 if n.startswith("base_") else 1 if n.startswith("marker_") else 0 for n in names]
    tie = 1.0 + 1e-6 * np.asarray(priority, float)[cols]
    piv = qr_pivots(Rn * tie)
    chosen = np.sort(piv[:rank])
    identifiable = np.zeros(P, bool)
    identifiable[cols[chosen]] = True
    return Identifiability(
        names=list(names), singular_values=s, rank=rank, free=free, identifiable=identifiable,
        condition_number=float(s[0] / s[rank - 1]) if rank else float("inf"),
        subset_gram=Jf[:, chosen].T @ Jf[:, chosen], rows=J.shape[0], reduced=Rn,
        column_norms=norms)


def qr_pivots(A: np.ndarray) -> np.ndarray:
    """The column order of the column-pivoted QR of A, as ``scipy.linalg.qr(A, pivoting=True)``
    returns it — LAPACK's ``dgeqp3`` from the library scipy ships, called directly so that the
    ``scipy.linalg`` package (≈ 0.1 s of imports, a third of a ``calibrate`` run) is not
    imported by every fit. Exactly tied columns (d2/d3 of parallel joints) are split by that
    library's rounding, so the same library is used; without it, scipy.linalg itself."""
    lapack = _scipy_lapack()
    if lapack is None:
        import scipy.linalg
        return scipy.linalg.qr(A, mode="economic", pivoting=True)[2]
    import ctypes
    a = np.array(A, dtype=np.float64, order="F")
    m, n = a.shape
    if m == 0 or n == 0:
        return np.arange(n)
    c_int = ctypes.c_int
    jpvt = np.zeros(n, np.int32)
    tau = np.zeros(min(m, n))
    info, M, N, LDA = c_int(0), c_int(m), c_int(n), c_int(max(1, m))
    query = np.zeros(1)
    ptr = ctypes.c_void_p
    lapack(ctypes.byref(M), ctypes.byref(N), ptr(a.ctypes.data), ctypes.byref(LDA),
           ptr(jpvt.ctypes.data), ptr(tau.ctypes.data), ptr(query.ctypes.data),
           ctypes.byref(c_int(-1)), ctypes.byref(info))
    work = np.zeros(max(1, int(query[0])))
    lapack(ctypes.byref(M), ctypes.byref(N), ptr(a.ctypes.data), ctypes.byref(LDA),
           ptr(jpvt.ctypes.data), ptr(tau.ctypes.data), ptr(work.ctypes.data),
           ctypes.byref(c_int(work.size)), ctypes.byref(info))
    if info.value != 0:
        import scipy.linalg
        return scipy.linalg.qr(A, mode="economic", pivoting=True)[2]
    return jpvt.astype(np.intp) - 1


_LAPACK: list = []


def _scipy_lapack():
    """``dgeqp3`` of the OpenBLAS in scipy's wheel (``scipy.libs/libscipy_openblas*.so``, LP64:
    the library ``scipy.linalg`` calls), loaded with ctypes once; None when scipy was installed
    otherwise (conda, a distribution package) — then scipy.linalg is used."""
    if not _LAPACK:
        func = None
        try:
            import ctypes
            import glob
            import importlib.util
            import os
            spec = importlib.util.find_spec("scipy")
            if spec is not None and spec.origin:
                libs = os.path.join(os.path.dirname(os.path.dirname(spec.origin)), "scipy.libs")
                for path in sorted(glob.glob(os.path.join(libs, "libscipy_openblas-*.so"))):
                    lib = ctypes.CDLL(path)
                    func = getattr(lib, "scipy_dgeqp3_", None)
                    if func is not None:
                        func.restype = None
                        from drake_calib.blas import ONE_THREAD_BLAS
                        ONE_THREAD_BLAS.rescan()    # a BLAS loaded without an import
                        break
        except (OSError, ImportError, AttributeError, ValueError):
            func = None
        _LAPACK.append(func)
    return _LAPACK[0]


def null_space(A: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the null space of A (``scipy.linalg.null_space``'s rule: singular
    values ≤ max(M, N)·eps·σ_max count as zero), in numpy."""
    u, s, vh = np.linalg.svd(A, full_matrices=True)
    M, N = u.shape[0], vh.shape[1]
    rcond = np.finfo(s.dtype).eps * max(M, N)
    tol = np.amax(s, initial=0.0) * rcond
    num = np.sum(s > tol, dtype=int)
    return vh[num:, :].T.conj()


def _readable(null: np.ndarray, free_names: list[str]) -> tuple[list[dict], list[dict]]:
    """Null directions as combinations (reduced row echelon form, pivots in parameter order)
    and, for every group of parameters they connect, the identifiable combination(s)."""
    null_combos, group_sums = [], []
    if not null.shape[1]:
        return null_combos, group_sums
    R = _rref(null.T)
    R[np.abs(R) < 1e-8] = 0.0
    null_combos = [_combo(row, free_names) for row in R]
    involved = np.abs(R) > COEF_TOL
    groups: list[set] = []
    for row in involved:
        members = set(np.flatnonzero(row))
        merged = [g for g in groups if g & members]
        for g in merged:
            members |= g
            groups.remove(g)
        groups.append(members)
    for g in sorted(groups, key=min):
        idx = sorted(g)
        Ng = R[:, idx]
        Ng = Ng[np.any(np.abs(Ng) > COEF_TOL, axis=1)]
        comp = null_space(Ng)
        for v in _rref(comp.T):
            group_sums.append(_combo(v, [free_names[i] for i in idx]))
    return null_combos, group_sums


def combination_vector(combo: dict, names: list[str]) -> np.ndarray:
    """Coefficient vector (P,) of a combination over the parameter list."""
    v = np.zeros(len(names))
    for n, c in combo.items():
        v[names.index(n)] = c
    return v
