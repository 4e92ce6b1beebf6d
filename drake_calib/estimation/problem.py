"""A calibration problem: model, data, noise, weights, masks, priors, bounds — and its scaled residual.

The data are a measurement model (:mod:`drake_calib.estimation.observation`): marker poses
(``X_meas``) or target positions (``p_meas``), R residual rows per configuration with a mask of
the rows measured. The solvers never see SI numbers directly. With ``z = e · s`` (s = the display
scale of each parameter: mm per m, deg per rad, …) and every residual row whitened by its noise
— divided by its σ (per axis, in the tracker frame M or the tool frame; for positions optionally
``σ = a + b·distance`` as a laser tracker's error grows with range) and multiplied by √(pose
weight) — the problem is

    minimise_z  ½ ‖r_w(z)‖² + ½ ‖(z − z_prior) / σ_prior‖²   subject to  lower ≤ z ≤ upper,

which is well scaled (cost ≈ number of rows at the noise floor) — see DRAKE_NOTES "Scale the problem".
"""
from __future__ import annotations

import dataclasses

import numpy as np

from drake_calib.errors import CalibrationError, InputError
from drake_calib.estimation.observation import PoseObservation, PositionObservation
from drake_calib.model.kinematic_model import KinematicModel

NOISE_FRAMES = ("sensor", "tool")


def _sigma3(value, name: str) -> np.ndarray:
    s = np.broadcast_to(np.asarray(value, float), (3,)).copy() if np.ndim(value) <= 1 else None
    if s is None or s.shape != (3,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise InputError(f"{name} must be a positive number or three positive numbers, got {value!r}")
    return s


@dataclasses.dataclass
class CalibrationProblem:
    """Everything an identification needs; arrays in SI.

    Attributes:
        model: the parametric model (its tool is a Marker for poses, Targets for positions).
        q: (N, n) joint values (rad, m for prismatic joints).
        X_meas: (N, 4, 4) measured marker poses in M (pose data), or None.
        sigma_position: position noise σ (m): one value or one per axis.
        sigma_rotation: orientation noise σ (rad): one value or one per axis.
        pose_weights: (N,) non-negative weights per configuration (1 by default).
        free: (P,) bool mask of parameters the user allows to change (all by default).
        prior_mean, prior_sigma: (P,) optional Gaussian prior per parameter (SI; σ = inf → none).
        lower, upper: (P,) optional bounds on the correction e (SI; ±inf → none).
        rotation_residual: ``"log"`` (rotation vector of R_pred R_measᵀ, default) or ``"euler"``
            (wrapped differences of the Euler angles in sequence ``euler``, the study's y-vector
            fit — right when the noise was added to the Euler angles, as in the study's tables).
        p_meas: (N, K, 3) measured target positions in M, NaN where not seen (position data).
        sigma_position_per_m: b of the law σ = sigma_position + b·d, d the measured point's
            distance from M's origin (a laser tracker at M); 0 = constant σ.
        noise_frame: axes of a per-axis σ: ``"sensor"`` (the tracker frame M, e.g. a camera's
            depth axis when M is the camera) or ``"tool"`` (the marker frame: a camera on the
            flange looking at a fixed board).
        trust_rotation: False masks the rotation rows of pose data.
    """

    model: KinematicModel
    q: np.ndarray
    X_meas: np.ndarray | None = None
    sigma_position: object = 0.1e-3
    sigma_rotation: object = float(np.radians(0.1))
    pose_weights: np.ndarray | None = None
    free: np.ndarray | None = None
    prior_mean: np.ndarray | None = None
    prior_sigma: np.ndarray | None = None
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    rotation_residual: str = "log"
    euler: str = "XYZ"
    p_meas: np.ndarray | None = None
    sigma_position_per_m: float = 0.0
    noise_frame: str = "sensor"
    trust_rotation: bool = True

    def __post_init__(self):
        P = self.model.num_parameters
        self.q = np.atleast_2d(np.asarray(self.q, float))
        N = len(self.q)
        if (self.X_meas is None) == (self.p_meas is None):
            raise InputError("give either measured poses (X_meas) or measured positions (p_meas)")
        if self.rotation_residual not in ("log", "euler"):
            raise InputError(f"rotation_residual must be 'log' or 'euler', "
                             f"got {self.rotation_residual!r}")
        if self.X_meas is not None:
            self.observation = PoseObservation(self.X_meas, self.rotation_residual, self.euler,
                                               self.trust_rotation)
            self.X_meas = data = self.observation.X_meas
        else:
            self.p_meas = np.asarray(self.p_meas, float).reshape(len(self.p_meas), -1, 3)
            data = np.nan_to_num(self.p_meas)
            self.observation = PositionObservation(self.p_meas)
            if self.p_meas.shape[1] != self.model.num_tools:
                raise InputError(f"{self.p_meas.shape[1]} measured targets per configuration but "
                                 f"the model has {self.model.num_tools}")
        if len(self.observation) != N:
            raise InputError(f"{N} joint rows but {len(self.observation)} measurements")
        if not (np.all(np.isfinite(self.q)) and np.all(np.isfinite(data))):
            raise CalibrationError("non-finite joint values or measurements")
        self._sigma_p = _sigma3(self.sigma_position, "sigma_position")
        self._sigma_r = _sigma3(self.sigma_rotation, "sigma_rotation")
        if not (np.isfinite(self.sigma_position_per_m) and self.sigma_position_per_m >= 0):
            raise InputError("sigma_position_per_m must be a finite number >= 0")
        if self.noise_frame not in NOISE_FRAMES:
            raise InputError(f"noise_frame must be one of {NOISE_FRAMES}, got {self.noise_frame!r}")
        if self.noise_frame == "tool" and self.observation.kind != "pose":
            raise InputError("noise_frame 'tool' needs pose data (the tool orientation is measured)")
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
        if np.any(self.lower > self.upper):
            raise InputError("a lower bound exceeds its upper bound")
        self._scale, self._rot = self._whitening()
        # the observation is fixed once made: its mask and the parameter scales do not change
        self._mask = self.observation.mask
        self._mask.flags.writeable = False
        self._all_rows = bool(self._mask.all())
        self._scales = self.model.parameters.scales

    # ------------------------------------------------------------------ sizes
    @property
    def num_poses(self) -> int:
        """N, the number of configurations."""
        return len(self.q)

    @property
    def rows(self) -> int:
        """R, residual rows per configuration (6 for poses, 3 per target for positions)."""
        return self.observation.rows

    @property
    def mask(self) -> np.ndarray:
        """(N, R) bool: the rows measured (a fresh copy)."""
        return self._mask.copy()

    @property
    def num_rows(self) -> int:
        """The number of measured residual rows (priors not counted)."""
        return self._mask.size if self._all_rows else int(self._mask.sum())

    @property
    def scales(self) -> np.ndarray:
        return self._scales.copy()

    def has_prior(self) -> np.ndarray:
        return np.isfinite(self.prior_sigma) & (self.prior_sigma > 0)

    # ------------------------------------------------------------------ noise
    def _whitening(self):
        """(N, R) per-row 1/σ and, for tool-frame noise, (N, 2, 3, 3) rotations R_MRᵀ that
        express each 3-row block in the tool frame first."""
        N = self.num_poses
        d = np.linalg.norm(self.observation.positions(), axis=2)            # (N, K)
        s_p = self._sigma_p[None, None, :] + self.sigma_position_per_m * d[..., None]   # (N, K, 3)
        if self.observation.kind == "pose":
            s = np.concatenate([s_p[:, 0], np.broadcast_to(self._sigma_r, (N, 3))], axis=1)
        else:
            s = s_p.reshape(N, -1)
        rot = None
        if self.noise_frame == "tool":
            Rt = np.swapaxes(self.X_meas[:, :3, :3], 1, 2)
            rot = np.stack([Rt, Rt], axis=1)
        return 1.0 / s, rot

    @property
    def sigma_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """(3,) position σ (m; a distance law's constant part) and (3,) rotation σ (rad) per
        axis of the noise frame."""
        return self._sigma_p.copy(), self._sigma_r.copy()

    def row_sigma(self) -> np.ndarray:
        """(N, R) noise σ of each row (SI), in the frame of ``noise_frame``."""
        return 1.0 / self._scale

    def whiten(self, r: np.ndarray, J: np.ndarray | None = None, row_weights=None):
        """Residuals (N, R) (and Jacobian (N, R, P)) whitened and weighted; unmeasured rows 0."""
        w = self._scale * np.sqrt(self.pose_weights)[:, None]
        if row_weights is not None:
            w = w * np.sqrt(row_weights)[:, None]
        w = np.where(self._mask, w, 0.0)
        if self._rot is not None:
            N = len(r)
            r = np.einsum("nbij,nbj->nbi", self._rot, r.reshape(N, 2, 3)).reshape(N, 6)
            if J is not None:
                J = np.einsum("nbij,nbjp->nbip", self._rot, J.reshape(N, 2, 3, -1)).reshape(J.shape)
        rw = r * w
        return (rw, None) if J is None else (rw, J * w[:, :, None])

    # ------------------------------------------------------------------ residuals
    def weighted(self, e: np.ndarray, jacobian: bool = True, row_weights=None,
                 include_prior: bool = True):
        """Stacked weighted residual r_w (measured rows [+ priors],) and its Jacobian w.r.t.
        z = e·s. ``row_weights`` (N,) multiplies the pose weights (robust reweighting)."""
        if jacobian:
            r, J = self.observation.residuals_and_jacobian(self.model, self.q, e)
        else:
            r, J = self.observation.residuals(self.model, self.q, e), None
        prior = self.has_prior() & include_prior
        if self._all_rows and self._rot is None:
            # every row measured, noise in M: the same products as whiten + mask, without the
            # masking copies (the hot path of the solvers)
            w = self._scale * np.sqrt(self.pose_weights)[:, None]
            if row_weights is not None:
                w = w * np.sqrt(row_weights)[:, None]
            rw = (r * w).reshape(-1)
            if jacobian:
                Jw = np.multiply(J, w[:, :, None], out=J).reshape(-1, J.shape[-1])
                Jw /= self._scales[None, :]
        else:
            rw, Jw = self.whiten(r, J, row_weights)
            rw = rw[self._mask]
            if jacobian:
                Jw = Jw[self._mask] / self._scales[None, :]
        if prior.any():
            rw = np.concatenate([rw, (e[prior] - self.prior_mean[prior]) / self.prior_sigma[prior]])
        if not jacobian:
            return rw, None
        if prior.any():
            Jp = np.zeros((prior.sum(), Jw.shape[1]))
            Jp[np.arange(prior.sum()), np.flatnonzero(prior)] = 1.0 / (
                self.prior_sigma[prior] * self.scales[prior])
            Jw = np.vstack([Jw, Jp])
        return rw, Jw

    def unwhiten(self, rw: np.ndarray, row_weights=None) -> tuple[np.ndarray, np.ndarray]:
        """From a stacked weighted residual (as :meth:`weighted` returns it) back to the (N, R)
        whitened matrix and the SI residuals; rows with weight 0 are returned as 0 in SI."""
        N, R = self.num_poses, self.rows
        full = np.zeros((N, R))
        full[self._mask] = rw[: self.num_rows]
        w = self._scale * np.sqrt(self.pose_weights)[:, None]
        if row_weights is not None:
            w = w * np.sqrt(row_weights)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(w > 0, full / w, 0.0)
        if self._rot is not None:
            r = np.einsum("nbji,nbj->nbi", self._rot, r.reshape(N, 2, 3)).reshape(N, R)
        return full, r

    def residuals(self, e: np.ndarray) -> np.ndarray:
        """Unweighted residuals (N, R) in SI, of the kind this problem fits (unmeasured rows 0)."""
        return np.where(self._mask, self.observation.residuals(self.model, self.q, e), 0.0)

    def whitened_residuals(self, e: np.ndarray, row_weights=None) -> np.ndarray:
        """(N, R) whitened, weighted residuals (unmeasured rows 0)."""
        return self.whiten(self.residuals(e), None, row_weights)[0]

    def jacobian_blocks(self, e: np.ndarray) -> np.ndarray:
        """(N, R, P) whitened Jacobian blocks per configuration with respect to z = e·s
        (unmeasured rows 0): the information each configuration brings (pose selection)."""
        r, J = self.observation.residuals_and_jacobian(self.model, self.q, e)
        return self.whiten(r, J)[1] / self.scales[None, None, :]

    def errors(self, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per configuration: position error (m) and geodesic angle error (rad; NaN for
        positions) of the model with errors e against the data."""
        return self.observation.errors(self.model, self.q, e)

    # ------------------------------------------------------------------ as a program
    def to_program(self, e0=None, constraints=()):
        """This identification as a Drake MathematicalProgram to extend: an
        :class:`~drake_calib.estimation.program.IdentificationProgram` (unpacks as ``prog, z,
        decode``; solve it with ``identify(problem, program=...)``). ``constraints``: parsed
        set-up constraints (:func:`~drake_calib.io.constraints.parse_constraints`)."""
        from drake_calib.estimation.program import build_program
        return build_program(self, e0, constraints)

    # ------------------------------------------------------------------ variants
    def subset(self, indices) -> "CalibrationProblem":
        """The same problem on a subset of configurations (for cross-validation)."""
        idx = np.asarray(indices)
        data = ({"X_meas": self.X_meas[idx]} if self.X_meas is not None
                else {"p_meas": self.p_meas[idx]})
        return dataclasses.replace(self, q=self.q[idx], pose_weights=self.pose_weights[idx],
                                   **data)

    def synthetic(self, q, e=None) -> "CalibrationProblem":
        """The same kind of problem (noise, mask, free parameters) at configurations ``q`` with
        the noise-free measurements of the model with errors ``e`` (nominal by default)."""
        q = np.atleast_2d(np.asarray(q, float))
        obs = self.observation.synthetic(self.model, q, e)
        data = ({"X_meas": obs.X_meas} if obs.kind == "pose" else {"p_meas": obs.p_meas})
        return dataclasses.replace(self, q=q, pose_weights=None, **data)
