"""Comparing models with measurements: the STATS block every report and ``--json`` output uses.

STATS = ``{"mean_abs": [x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg], "position_mm": {"mean", "std",
"max", "rms"}, "angle_deg": {...}}`` — mean |error| per axis in the set-up's Euler convention and
the position / geodesic-angle error norms. For position data (targets, no orientation) STATS
holds ``mean_abs`` [x_mm, y_mm, z_mm] and ``position_mm`` over every target measured, and
``angle_deg`` is None: no angle is invented.
"""
from __future__ import annotations

import numpy as np

from drake_calib.io.measurements import Measurements
from drake_calib.model.calibration import Calibration
from drake_calib.model.poses import error_stats, norm_stats, pose_residual

#: A nominal model missing the measurements by more than this (median over the poses) is not
#: being compared with its own robot: real kinematic errors are a few mm and below 2°.
PLAUSIBLE_NOMINAL_MM = 50.0
PLAUSIBLE_NOMINAL_DEG = 5.0
#: Fewer residual degrees of freedom (6·poses − rank) than this leave the noise level, the
#: covariance and the outlier test without support (σ̂ uncertain by more than 1/√(2·30) ≈ 13 %).
MIN_RESIDUAL_DOF = 30
#: A fit whose noise estimate exceeds the assumed noise by more than this factor is warned about.
NOISE_FACTOR_WARN = 2.0


def position_stats(p_pred, p_meas) -> dict:
    """STATS of position data: errors of every target measured (NaN in ``p_meas`` = not seen)."""
    d = (np.asarray(p_pred, float) - np.asarray(p_meas, float)).reshape(-1, 3)
    d = d[np.all(np.isfinite(d), axis=1)]
    return {"mean_abs": [float(v) for v in np.abs(d).mean(0) * 1e3],
            "position_mm": norm_stats(np.linalg.norm(d, axis=1) * 1e3), "angle_deg": None}


def stats(model, e, meas: Measurements, euler: str = "XYZ") -> dict:
    """STATS of the model with errors ``e`` (None: nominal) against ``meas``."""
    if meas.kind == "pose":
        return error_stats(model.poses(meas.q, e), meas.X_MR, euler)
    return position_stats(model.frames(meas.q, e)[0][..., :3, 3], meas.p_M)


def evaluate(cal: Calibration, meas: Measurements, euler: str = "XYZ") -> dict:
    """``{"poses": N, "kind", "nominal": STATS, "calibrated": STATS}`` for a calibrated model."""
    return {"poses": len(meas), "kind": meas.kind,
            "nominal": stats(cal.model, None, meas, euler),
            "calibrated": stats(cal.model, cal.e, meas, euler)}


def format_stats_table(rows: dict, published: dict | None = None) -> str:
    """A fixed-width table of mean |error| per axis (mm, deg) and position/angle norms."""
    head = (f"{'':28s}{'x_mm':>8s}{'y_mm':>8s}{'z_mm':>8s}{'rx_deg':>8s}{'ry_deg':>8s}{'rz_deg':>8s}"
            f"  {'pos mean/std/max/rms mm':>29s}  {'angle mean/std/rms deg':>24s}")
    lines = [head]
    for name, s in rows.items():
        p, a = s["position_mm"], s["angle_deg"]
        axes = list(s["mean_abs"]) + [None] * (6 - len(s["mean_abs"]))
        lines.append(f"{name:28s}" + "".join(f"{v:8.3f}" if v is not None else f"{'—':>8s}"
                                             for v in axes)
                     + f"  {p['mean']:7.3f}/{p['std']:6.3f}/{p['max']:6.3f}/{p['rms']:6.3f}"
                     + (f"  {a['mean']:8.4f}/{a['std']:7.4f}/{a['rms']:7.4f}" if a
                        else f"  {'—':>24s}"))
        if published and name in published:
            lines.append(f"{'  published':28s}" + "".join(
                f"{v:8.2f}" if v is not None else f"{'—':>8s}" for v in published[name]))
    return "\n".join(lines)


def _median(values) -> float:
    """The median of the finite values (``np.nanmedian``'s value; NaN if there are none) by a
    sort: ``np.median`` imports ``numpy.ma`` (10 ms of every ``calibrate``) for one warning."""
    v = np.sort(np.asarray(values, float).ravel())
    v = v[np.isfinite(v)]
    n = len(v)
    return float(0.5 * (v[(n - 1) // 2] + v[n // 2])) if n else float("nan")


def nominal_mismatch(model, meas: Measurements, what: str) -> list[str]:
    """A warning when the nominal ``model`` misses the measurements by far more than any
    calibration error (``PLAUSIBLE_NOMINAL_MM`` / ``_DEG``, median over poses): data from another
    robot, set-up or Euler convention."""
    if meas.kind == "pose":
        r = pose_residual(model.poses(meas.q), meas.X_MR)
        pos = _median(np.linalg.norm(r[:, :3], axis=1)) * 1e3
        ang = float(np.degrees(_median(np.linalg.norm(r[:, 3:], axis=1))))
    else:
        d = np.linalg.norm(model.frames(meas.q)[0][..., :3, 3] - meas.p_M, axis=2)
        pos, ang = _median(d) * 1e3, 0.0
    if pos <= PLAUSIBLE_NOMINAL_MM and ang <= PLAUSIBLE_NOMINAL_DEG:
        return []
    return [f"{meas.source}: the nominal model of {what} misses these measurements by a median "
            f"{pos:.4g} mm / {ang:.3g} deg (plausible kinematic errors stay below "
            f"{PLAUSIBLE_NOMINAL_MM:g} mm / {PLAUSIBLE_NOMINAL_DEG:g} deg): are they from another "
            "robot, set-up or Euler convention?"]


def residual_dof_warning(result, num_poses: int) -> list[str]:
    """A warning when the fit leaves fewer than ``MIN_RESIDUAL_DOF`` residual degrees of freedom."""
    rows = int(result.row_mask[result.accepted].sum())
    dof = rows - int(result.identifiability.rank)
    if dof >= MIN_RESIDUAL_DOF:
        return []
    return [f"only {dof} residual degrees of freedom ({num_poses} poses, {rows} rows − rank "
            f"{result.identifiability.rank}); the residual, the noise estimate and the "
            f"uncertainties mean little below {MIN_RESIDUAL_DOF}: measure more poses"]


def noise_level_warning(cal: Calibration) -> list[str]:
    """A warning when the fitted noise is far above the assumed one (σ̂ > ``NOISE_FACTOR_WARN`` ×
    the set-up's), with the residual RMS per axis of the noise frame beside the assumed σ.
    Silent when the set-up had the noise estimated from the data (``auto``)."""
    res = cal.result
    if res is None or "noise_estimate" in cal.record or not res.sigma_factor > NOISE_FACTOR_WARN:
        return []
    axes = cal.record["residuals"]["per_axis"]

    def triple(values, unit):
        return "/".join(f"{v:.3g}" for v in values) + f" {unit}"
    text = (f"residual RMS per axis ({axes['frame']} frame x/y/z): position "
            f"{triple(axes['rms_position_mm'], 'mm')} (assumed σ "
            f"{triple(axes['sigma_position_mm'], 'mm')})")
    if axes["rms_angle_deg"] is not None:
        text += (f", angle {triple(axes['rms_angle_deg'], 'deg')} (assumed σ "
                 f"{triple(axes['sigma_angle_deg'], 'deg')})")
    return [f"the fitted noise is {res.sigma_factor:.3g}× the assumed one: the model may be "
            f"missing terms or the noise levels are wrong; {text}. Try --model auto, or let the "
            "data set the noise (estimation.sigma_position_mm / sigma_angle_deg: auto or "
            "auto-per-axis)"]
