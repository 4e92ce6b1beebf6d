"""Comparing models with measurements: the STATS block every report and ``--json`` output uses.

STATS = ``{"mean_abs": [x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg], "position_mm": {"mean", "std",
"max", "rms"}, "angle_deg": {...}}`` — mean |error| per axis in the set-up's Euler convention and
the position / geodesic-angle error norms.
"""
from __future__ import annotations

from drake_calib.io.measurements import Measurements
from drake_calib.io.model_file import CalibratedModel
from drake_calib.model.poses import error_stats


def evaluate(cal: CalibratedModel, meas: Measurements, euler: str = "XYZ") -> dict:
    """``{"poses": N, "nominal": STATS, "calibrated": STATS}`` for a calibrated model."""
    nominal = cal.model.poses(meas.q)
    calibrated = cal.poses(meas.q)
    return {"poses": len(meas), "nominal": error_stats(nominal, meas.X_MR, euler),
            "calibrated": error_stats(calibrated, meas.X_MR, euler)}


def format_stats_table(rows: dict, published: dict | None = None) -> str:
    """A fixed-width table of mean |error| per axis (mm, deg) and position/angle norms."""
    head = (f"{'':28s}{'x_mm':>8s}{'y_mm':>8s}{'z_mm':>8s}{'rx_deg':>8s}{'ry_deg':>8s}{'rz_deg':>8s}"
            f"  {'pos mean/std/max mm':>22s}  {'angle mean/std deg':>19s}")
    lines = [head]
    for name, s in rows.items():
        p, a = s["position_mm"], s["angle_deg"]
        lines.append(f"{name:28s}" + "".join(f"{v:8.3f}" for v in s["mean_abs"])
                     + f"  {p['mean']:7.3f}/{p['std']:6.3f}/{p['max']:6.3f}"
                     + f"  {a['mean']:8.4f}/{a['std']:7.4f}")
        if published and name in published:
            lines.append(f"{'  published':28s}" + "".join(
                f"{v:8.2f}" if v is not None else f"{'—':>8s}" for v in published[name]))
    return "\n".join(lines)
