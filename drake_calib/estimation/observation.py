"""Measurement models: what an instrument measures at each configuration, as residual rows.

Each model gives, per configuration, R residual rows, a mask saying which rows were measured, and
the rows' exact Jacobian from the kinematic model's tool frames (SI units):

* :class:`PoseObservation` — a 6-DOF marker pose (optical tracker, camera): R = 6 rows
  ``[p_pred − p_meas; rotation residual]``, the rotation residual the rotation vector of
  ``R_pred·R_measᵀ`` (``"log"``) or the wrapped Euler-angle differences (``"euler"``, the
  study's). ``trust_rotation=False`` masks the rotation rows (a pose whose orientation is not
  trusted counts as a position).
* :class:`PositionObservation` — K points per configuration (laser-tracker SMRs, mocap markers):
  R = 3K rows ``p_pred,k − p_meas,k``; a point not seen at a configuration (NaN in ``p_meas``)
  masks its three rows.

The problem (:mod:`drake_calib.estimation.problem`) weights and stacks whatever rows are measured;
nothing downstream assumes six rows per configuration.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from drake_calib.model.poses import (check_sequence, inv_left_jacobian_so3, nearest_rotations,
                                     wrap_angle)
from drake_calib.model.rotations_fast import (euler_from_matrix, euler_rates_from_omega,
                                              pose_residual_fast)


@dataclasses.dataclass(frozen=True, eq=False)
class PoseObservation:
    """Measured tool poses X_meas (N, 4, 4) in M; see the module docstring."""
    X_meas: np.ndarray
    rotation: str = "log"
    euler: str = "XYZ"
    trust_rotation: bool = True

    kind = "pose"

    def __post_init__(self):
        if self.rotation not in ("log", "euler"):
            raise ValueError(f"rotation residual must be 'log' or 'euler', got {self.rotation!r}")
        X = np.asarray(self.X_meas, float).reshape(-1, 4, 4)
        R_given = X[:, :3, :3]
        R = nearest_rotations(R_given)          # a measured matrix rounded (4 decimals, …):
        if R is not R_given:                    # its nearest rotation, as scipy's path took
            X = X.copy()
            X[:, :3, :3] = R
        object.__setattr__(self, "X_meas", X)
        angles = (euler_from_matrix(self.X_meas[:, :3, :3], check_sequence(self.euler))
                  if self.rotation == "euler" else None)
        object.__setattr__(self, "_angles", angles)

    def __len__(self) -> int:
        return len(self.X_meas)

    @property
    def rows(self) -> int:
        return 6

    @property
    def mask(self) -> np.ndarray:
        m = np.ones((len(self), 6), bool)
        m[:, 3:] = self.trust_rotation
        return m

    def positions(self) -> np.ndarray:
        """(N, 1, 3) measured positions (m), for distance-dependent noise."""
        return self.X_meas[:, None, :3, 3]

    def subset(self, idx) -> "PoseObservation":
        return dataclasses.replace(self, X_meas=self.X_meas[np.asarray(idx)])

    def _residual(self, X):
        """Residuals (N, 6) of predicted poses X and, for the Euler residual, their angles."""
        if self.rotation == "log":
            return pose_residual_fast(X, self.X_meas), None
        angles = euler_from_matrix(X[:, :3, :3], self.euler)
        r = np.empty((len(X), 6))
        r[:, :3] = X[:, :3, 3] - self.X_meas[:, :3, 3]
        r[:, 3:] = wrap_angle(angles - self._angles)
        return r, angles

    def residuals(self, model, q, e) -> np.ndarray:
        return self._residual(model.poses(q, e))[0]

    def residuals_and_jacobian(self, model, q, e):
        X, J = model.poses_and_jacobian(q, e)
        r, angles = self._residual(X)
        if self.rotation == "log":
            J[:, 3:, :] = inv_left_jacobian_so3(r[:, 3:]) @ J[:, 3:, :]
        else:
            J[:, 3:, :] = euler_rates_from_omega(angles, self.euler, J[:, 3:, :])
        return r, J

    def errors(self, model, q, e) -> tuple[np.ndarray, np.ndarray]:
        """Per configuration: position error norm (m) and geodesic angle error (rad), whatever
        residual the fit uses (what held-out errors and reports quote)."""
        r = pose_residual_fast(model.poses(q, e), self.X_meas)
        return np.linalg.norm(r[:, :3], axis=1), np.linalg.norm(r[:, 3:], axis=1)

    @staticmethod
    def synthetic(model, q, e=None) -> "PoseObservation":
        return PoseObservation(model.poses(q, e))

    def like(self, X_or_p) -> "PoseObservation":
        """The same kind of observation with other measured values."""
        return dataclasses.replace(self, X_meas=X_or_p)


@dataclasses.dataclass(frozen=True, eq=False)
class PositionObservation:
    """Measured target positions p_meas (N, K, 3) in M, NaN where a target was not seen."""
    p_meas: np.ndarray

    kind = "position"

    def __post_init__(self):
        p = np.asarray(self.p_meas, float)
        object.__setattr__(self, "p_meas", p.reshape(len(p), -1, 3))

    def __len__(self) -> int:
        return len(self.p_meas)

    @property
    def num_targets(self) -> int:
        return self.p_meas.shape[1]

    @property
    def rows(self) -> int:
        return 3 * self.num_targets

    @property
    def seen(self) -> np.ndarray:
        """(N, K) bool: which targets were measured at each configuration."""
        return np.all(np.isfinite(self.p_meas), axis=2)

    @property
    def mask(self) -> np.ndarray:
        return np.repeat(self.seen, 3, axis=1)

    def positions(self) -> np.ndarray:
        return self.p_meas

    def subset(self, idx) -> "PositionObservation":
        return dataclasses.replace(self, p_meas=self.p_meas[np.asarray(idx)])

    def _check(self, model):
        if model.num_tools != self.num_targets:
            raise ValueError(f"the model has {model.num_tools} targets, the data "
                             f"{self.num_targets}")

    def residuals(self, model, q, e) -> np.ndarray:
        self._check(model)
        p = model.frames(q, e)[0][..., :3, 3]
        return np.nan_to_num(p - self.p_meas).reshape(len(self), -1)

    def residuals_and_jacobian(self, model, q, e):
        self._check(model)
        X, J = model.frames(q, e, jacobian=True)
        r = np.nan_to_num(X[..., :3, 3] - self.p_meas).reshape(len(self), -1)
        return r, J[:, :, :3, :].reshape(len(self), -1, J.shape[-1])

    def errors(self, model, q, e) -> tuple[np.ndarray, np.ndarray]:
        """Per configuration: the mean position error norm (m) over the targets seen, and NaN
        for the angle (positions carry no orientation)."""
        d = np.linalg.norm(model.frames(q, e)[0][..., :3, 3] - self.p_meas, axis=2)
        seen = self.seen
        mean = np.where(seen, np.nan_to_num(d), 0.0).sum(1) / np.maximum(seen.sum(1), 1)
        return np.where(seen.any(1), mean, np.nan), np.full(len(self), np.nan)

    @staticmethod
    def synthetic(model, q, e=None) -> "PositionObservation":
        return PositionObservation(model.frames(q, e)[0][..., :3, 3])

    def like(self, p) -> "PositionObservation":
        return dataclasses.replace(self, p_meas=p)
