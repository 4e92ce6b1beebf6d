"""A calibration problem: model, data, weights, masks, priors, bounds — and its scaled residual.

The solvers never see SI numbers directly. With ``z = e · s`` (s = the display scale of each
parameter: mm per m, deg per rad, …) and every residual row divided by its noise level
(position σ_p in m, orientation σ_r in rad) and multiplied by √(pose weight), the problem is

    minimise_z  ½ ‖r_w(z)‖² + ½ ‖(z − z_prior) / σ_prior‖²   subject to  lower ≤ z ≤ upper,

which is well scaled (cost ≈ number of rows at the noise floor) — see DRAKE_NOTES "Scale the problem".
"""
from __future__ import annotations

import dataclasses

import numpy as np

from drake_calib.errors import CalibrationError, InputError
from drake_calib.model.kinematic_model import KinematicModel


@dataclasses.dataclass
class CalibrationProblem:
    """Everything an identification needs; arrays in SI.

    Attributes:
        model: the parametric model (nominal X_MB, X_ER, DH table, optional terms).
        q: (N, n) joint angles, rad.
        X_meas: (N, 4, 4) measured marker poses in M, m.
        sigma_position: position noise level σ_p (m) used to weight position rows.
        sigma_rotation: orientation noise level σ_r (rad) used to weight rotation rows.
        pose_weights: (N,) non-negative weights per pose (1 by default).
        free: (P,) bool mask of parameters the user allows to change (all by default).
        prior_mean, prior_sigma: (P,) optional Gaussian prior per parameter (SI; σ = inf → none).
        lower, upper: (P,) optional bounds on the correction e (SI; ±inf → none).
        rotation_residual: ``"log"`` (rotation vector of R_pred R_measᵀ, default) or ``"euler"``
            (wrapped differences of the Euler angles in sequence ``euler``, the study's y-vector
            fit — right when the noise was added to the Euler angles, as in the study's tables).
    """

    model: KinematicModel
    q: np.ndarray
    X_meas: np.ndarray
    sigma_position: float = 0.1e-3
    sigma_rotation: float = float(np.radians(0.1))
    pose_weights: np.ndarray | None = None
    free: np.ndarray | None = None
    prior_mean: np.ndarray | None = None
    prior_sigma: np.ndarray | None = None
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    rotation_residual: str = "log"
    euler: str = "XYZ"

    def __post_init__(self):
        P = self.model.num_parameters
        self.q = np.atleast_2d(np.asarray(self.q, float))
        self.X_meas = np.asarray(self.X_meas, float).reshape(-1, 4, 4)
        N = len(self.q)
        if len(self.X_meas) != N:
            raise InputError(f"{N} joint rows but {len(self.X_meas)} measured poses")
        if not (np.all(np.isfinite(self.q)) and np.all(np.isfinite(self.X_meas))):
            raise CalibrationError("non-finite joint angles or measured poses")
        if not (self.sigma_position > 0 and self.sigma_rotation > 0):
            raise InputError("noise levels sigma_position and sigma_rotation must be positive")
        self.pose_weights = (np.ones(N) if self.pose_weights is None
                             else np.asarray(self.pose_weights, float).copy())
        if self.pose_weights.shape != (N,) or np.any(self.pose_weights < 0):
            raise InputError("pose_weights must be N non-negative numbers")
        self.free = np.ones(P, bool) if self.free is None else np.asarray(self.free, bool).copy()
        self.prior_mean = np.zeros(P) if self.prior_mean is None else np.asarray(self.prior_mean, float)
        self.prior_sigma = (np.full(P, np.inf) if self.prior_sigma is None
                            else np.asarray(self.prior_sigma, float))
        self.lower = np.full(P, -np.inf) if self.lower is None else np.asarray(self.lower, float)
        self.upper = np.full(P, np.inf) if self.upper is None else np.asarray(self.upper, float)
        for name in ("free", "prior_mean", "prior_sigma", "lower", "upper"):
            if getattr(self, name).shape != (P,):
                raise InputError(f"{name} must have {P} entries (one per parameter)")
        if self.rotation_residual not in ("log", "euler"):
            raise InputError(f"rotation_residual must be 'log' or 'euler', "
                             f"got {self.rotation_residual!r}")
        if np.any(self.lower > self.upper):
            raise InputError("a lower bound exceeds its upper bound")

    @property
    def num_poses(self) -> int:
        return len(self.q)

    @property
    def scales(self) -> np.ndarray:
        return self.model.parameters.scales

    def row_scale(self) -> np.ndarray:
        """(N, 6) factor turning SI residuals into weighted, dimensionless ones."""
        s = np.array([1 / self.sigma_position] * 3 + [1 / self.sigma_rotation] * 3)
        return np.sqrt(self.pose_weights)[:, None] * s[None, :]

    def has_prior(self) -> np.ndarray:
        return np.isfinite(self.prior_sigma) & (self.prior_sigma > 0)

    def weighted(self, e: np.ndarray, jacobian: bool = True, row_weights=None):
        """Stacked weighted residual r_w (6N [+ priors],) and its Jacobian w.r.t. z = e·s.

        ``row_weights`` (N,) multiplies the pose weights (used by robust reweighting).
        """
        w = self.row_scale()
        if row_weights is not None:
            w = w * np.sqrt(row_weights)[:, None]
        if jacobian:
            r, J = self.model.residuals_and_jacobian(self.q, self.X_meas, e,
                                                     self.rotation_residual, self.euler,
                                                     self._meas_angles())
        else:
            r, J = self.residuals(e), None
        rw = (r * w).reshape(-1)
        prior = self.has_prior()
        if prior.any():
            s = self.scales[prior]
            rp = (e[prior] - self.prior_mean[prior]) / self.prior_sigma[prior]
            rw = np.concatenate([rw, rp])
        if not jacobian:
            return rw, None
        Jw = (J * w[:, :, None]).reshape(-1, J.shape[2]) / self.scales[None, :]
        if prior.any():
            Jp = np.zeros((prior.sum(), J.shape[2]))
            Jp[np.arange(prior.sum()), np.flatnonzero(prior)] = 1.0 / (self.prior_sigma[prior] * s)
            Jw = np.vstack([Jw, Jp])
        return rw, Jw

    def residuals(self, e: np.ndarray) -> np.ndarray:
        """Unweighted residuals (N, 6) in SI, of the kind this problem fits."""
        return self.model.residuals(self.q, self.X_meas, e, self.rotation_residual, self.euler,
                                    self._meas_angles())

    def _meas_angles(self):
        """Euler angles of the measured poses (computed once) for the Euler residual."""
        if self.rotation_residual != "euler":
            return None
        if getattr(self, "_angles", None) is None:
            from drake_calib.model.poses import matrix_to_euler
            self._angles = matrix_to_euler(self.X_meas[:, :3, :3], self.euler)
        return self._angles

    def subset(self, indices) -> "CalibrationProblem":
        """The same problem on a subset of poses (for cross-validation)."""
        idx = np.asarray(indices)
        return dataclasses.replace(self, q=self.q[idx], X_meas=self.X_meas[idx],
                                   pose_weights=self.pose_weights[idx])
