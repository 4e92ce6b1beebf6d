"""What an identification returns — never a bare success flag — and the uncertainty it implies.

An :class:`IdentificationResult` carries the status and its reason, iterations, costs, residual
RMS in mm/deg, the noise level estimated from the residuals (σ̂² = ‖r_w‖² / (m − rank)), per-pose
residuals with outliers flagged, and the covariance of the identified parameters, from which
:func:`predicted_pose_std` gives the accuracy to expect at any configuration.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from drake_calib.estimation.chi2 import chi2_ppf
from drake_calib.estimation.identifiability import RANK_TOL, Identifiability
from drake_calib.model.kinematic_model import KinematicModel

STATUSES = ("converged", "max_iterations", "rank_deficient", "non_finite", "solver_failed")
OUTLIER_PROBABILITY = 1e-3  # a configuration is flagged when its χ² statistic exceeds this tail


@dataclasses.dataclass
class IdentificationResult:
    method: str
    status: str                     # one of STATUSES
    message: str
    e: np.ndarray                   # (P,) identified errors, SI
    identified: np.ndarray          # (P,) bool: parameters estimated
    free: np.ndarray                # (P,) bool: parameters the user allowed to change
    iterations: int
    cost_initial: float             # ½‖r_w‖² at the start
    cost_final: float
    residuals: np.ndarray           # (N, R) final residuals, SI (rows not measured: 0)
    sigma_factor: float             # σ̂ relative to the assumed noise (≈1 if the noise model is right)
    covariance: np.ndarray          # (P, P) SI; zero rows/columns for parameters not identified
    identifiability: Identifiability
    pose_weights: np.ndarray        # (N,) final weights (robust losses lower them)
    outliers: np.ndarray            # (N,) bool
    time_s: float = 0.0
    split: str = "subset"           # "subset" (dependent ones fixed) or "min-norm" (study's split)
    row_mask: np.ndarray | None = None   # (N, R) rows measured (all, if None)
    kind: str = "pose"              # "pose" (6 rows: position, rotation) or "position" (3 per target)
    effective_parameters: float = float("nan")   # ν = trace((H_d + H_p)⁻¹ H_d); the rank without priors
    prior_sigma: np.ndarray | None = None        # (P,) prior σ (SI; inf = none)

    @property
    def prior_only(self) -> np.ndarray:
        """(P,) bool: estimated, but pinned only by its prior (the data alone leave it dependent)."""
        return self.identified & ~self.identifiability.identifiable

    @property
    def success(self) -> bool:
        return self.status == "converged"

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    @property
    def accepted(self) -> np.ndarray:
        """Configurations the estimate rests on (not down-weighted below ½ by a robust loss)."""
        return self.pose_weights >= 0.5

    def _mask(self) -> np.ndarray:
        return np.ones(self.residuals.shape, bool) if self.row_mask is None else self.row_mask

    def position_residuals(self) -> np.ndarray:
        """(M, 3) position residuals (m) of every measured point of the accepted configurations."""
        N = len(self.residuals)
        cols = 3 if self.kind == "pose" else self.residuals.shape[1]
        r = self.residuals[:, :cols].reshape(N, -1, 3)
        seen = self._mask()[:, :cols].reshape(N, -1, 3).all(axis=2) & self.accepted[:, None]
        return r[seen]

    def angle_residuals(self) -> np.ndarray | None:
        """(N', 3) rotation residuals (rad) of the accepted configurations; None for positions
        or untrusted rotations."""
        if self.kind != "pose" or not self._mask()[:, 3:].all():
            return None
        return self.residuals[self.accepted, 3:]

    @property
    def rms_position_mm(self) -> float:
        """RMS position residual over the accepted configurations' measured points (mm)."""
        r = self.position_residuals()
        return float(np.sqrt(np.mean(np.sum(r**2, 1))) * 1e3) if len(r) else float("nan")

    @property
    def rms_angle_deg(self) -> float:
        """RMS rotation residual over the accepted configurations (deg); NaN without rotations."""
        r = self.angle_residuals()
        return float(np.degrees(np.sqrt(np.mean(np.sum(r**2, 1))))) if r is not None and len(r) \
            else float("nan")

    def summary(self, names) -> str:
        angle = (f", {self.rms_angle_deg:.4f} deg" if np.isfinite(self.rms_angle_deg) else
                 " (positions only)")
        status = self.status + (f" ({self.message})" if self.message else "")
        lines = [f"{self.method}: {status}; {self.iterations} iterations, "
                 f"cost {self.cost_initial:.6g} -> {self.cost_final:.6g}, {self.time_s * 1e3:.1f} ms",
                 f"residual RMS {self.rms_position_mm:.4f} mm{angle}; "
                 f"noise estimate {self.sigma_factor:.3f} x assumed; "
                 f"rank {self.identifiability.rank}; outliers: "
                 f"{[int(i) + 1 for i in np.flatnonzero(self.outliers)] or 'none'}"]
        return "\n".join(lines)


def effective_parameters(info_data: np.ndarray, info_prior: np.ndarray, basis=None) -> float:
    """The effective number of parameters, trace((H_d + H_p)⁻¹ H_d) (on the feasible directions
    ``basis`` of any constraints): the rank for a prior-free fit, less as priors pin directions
    the data barely see (the degrees of freedom of a ridge regression)."""
    if not info_data.size:
        return 0.0
    N = np.eye(len(info_data)) if basis is None else basis
    Hd, H = N.T @ info_data @ N, N.T @ (info_data + info_prior) @ N
    # normalised columns (units drop out), as identifiability counts its rank
    d = np.sqrt(np.clip(np.diag(H), 1e-300, None))
    Hd, H = Hd / np.outer(d, d), H / np.outer(d, d)
    if not info_prior.any():
        w = np.linalg.eigvalsh(Hd)
        return float(np.sum(w > RANK_TOL ** 2 * max(w.max(), 1e-300)))
    return float(np.trace(np.linalg.pinv(H, rcond=1e-12, hermitian=True) @ Hd))


def finish(method, status, message, problem, e, identified, iterations, cost0, ident, *,
           pose_weights=None, time_s=0.0, split="subset", evaluated=None,
           constraint_basis=None, statistics: bool = True) -> IdentificationResult:
    """Compute the statistics of a finished solve (residuals, σ̂, covariance, outliers; with
    ``statistics=False`` only residuals and costs: σ̂, covariance and ν are NaN, no outliers);
    ``evaluated`` = (r_w, J_w) at ``e`` with these weights, if the solver already has them;
    ``constraint_basis`` (k, k') spans the directions of the k estimated parameters that a
    program's active constraints leave free.

    σ̂² = ‖r_w,data‖² / (m − ν) with ν the effective number of parameters; the covariance is the
    posterior (JᵀJ/σ̂² + prior information)⁻¹ — without priors the familiar σ̂²(JᵀJ)⁻¹."""
    N = problem.num_poses
    pw = np.ones(N) if pose_weights is None else pose_weights
    if not np.all(np.isfinite(e)):
        status, message = "non_finite", "the solver produced non-finite parameters"
        e = np.where(np.isfinite(e), e, 0.0)
    rw, Jw = evaluated if evaluated is not None else problem.weighted(e, row_weights=pw)
    cost = 0.5 * float(rw @ rw)
    white, r = problem.unwhiten(rw, pw)
    if np.any(pw == 0):
        r = problem.residuals(e)
    P = len(e)
    if not statistics:   # the caller reads e and the status only (cross-validation folds)
        return IdentificationResult(
            method=method, status=status, message=message, e=e,
            identified=np.asarray(identified, bool), free=problem.free.copy(),
            iterations=iterations, cost_initial=cost0, cost_final=cost, residuals=r,
            sigma_factor=float("nan"), covariance=np.full((P, P), np.nan), identifiability=ident,
            pose_weights=pw, outliers=pw < 0.5, time_s=time_s, split=split,
            row_mask=problem.mask.copy(), kind=problem.observation.kind,
            effective_parameters=float("nan"),
            prior_sigma=np.where(problem.has_prior(), problem.prior_sigma, np.inf))
    idx = np.flatnonzero(identified)
    m = problem.num_rows                       # measured rows; prior rows follow them
    Jd, Jp = Jw[:m, idx], Jw[m:, idx]
    info_d, info_p = Jd.T @ Jd, Jp.T @ Jp
    edf = effective_parameters(info_d, info_p, constraint_basis)
    dof = m - edf
    rd = rw[:m]
    sigma2 = float(rd @ rd) / dof if dof > 0.5 else float("nan")
    cov = np.zeros((P, P))
    if idx.size and np.isfinite(sigma2):
        # the posterior: the data's information scaled by the noise level the residuals show,
        # plus the prior's as stated; restricted to the constraints' feasible directions
        N = np.eye(idx.size) if constraint_basis is None else constraint_basis
        if sigma2 > 0 or not info_d.any():
            H, f = info_d / sigma2 + info_p if info_d.any() else info_p, 1.0
        else:                                  # noise-free data: σ̂ = 0
            H, f = info_d + sigma2 * info_p, sigma2
        Hn = N.T @ H @ N
        try:
            C = f * (N @ np.linalg.inv(Hn) @ N.T)
        except np.linalg.LinAlgError:
            C = f * (N @ np.linalg.pinv(Hn) @ N.T)
        s = problem.scales[idx]
        cov[np.ix_(idx, idx)] = C / np.outer(s, s)
    d2 = np.sum(white**2, axis=1) / (sigma2 if np.isfinite(sigma2) and sigma2 > 0 else 1.0)
    rows = problem.mask.sum(axis=1)
    limit = np.where(rows > 0, chi2_ppf(1 - OUTLIER_PROBABILITY, np.maximum(rows, 1)), np.inf)
    outliers = (d2 > limit) | (pw < 0.5)
    return IdentificationResult(
        method=method, status=status, message=message, e=e, identified=np.asarray(identified, bool),
        free=problem.free.copy(), iterations=iterations, cost_initial=cost0, cost_final=cost,
        residuals=r, sigma_factor=float(np.sqrt(sigma2)), covariance=cov, identifiability=ident,
        pose_weights=pw, outliers=outliers, time_s=time_s, split=split,
        row_mask=problem.mask.copy(), kind=problem.observation.kind, effective_parameters=edf,
        prior_sigma=np.where(problem.has_prior(), problem.prior_sigma, np.inf))


def predicted_tool_std(model: KinematicModel, covariance: np.ndarray, q, e) -> np.ndarray:
    """(N, K, 2): predicted position std (m, root of the trace of the 3×3 block) and orientation
    std (rad) of each tool frame of the calibrated model at configurations q, from the parameter
    covariance."""
    _, J = model.frames(q, e, jacobian=True)
    S = np.einsum("nkip,pq,nkjq->nkij", J, covariance, J)
    pos = np.sqrt(np.clip(np.trace(S[..., :3, :3], axis1=-2, axis2=-1), 0, None))
    rot = np.sqrt(np.clip(np.trace(S[..., 3:, 3:], axis1=-2, axis2=-1), 0, None))
    return np.stack([pos, rot], axis=-1)


def predicted_pose_std(model: KinematicModel, covariance: np.ndarray, q, e) -> np.ndarray:
    """(N, 2): :func:`predicted_tool_std` of the first tool (the marker)."""
    return predicted_tool_std(model, covariance, q, e)[:, 0]
