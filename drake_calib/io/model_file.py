"""The calibrated model file (YAML): what was identified, how well, and how to rebuild it.

Two views of the same numbers are written:

* ``parameters`` — a table for people: name, unit, value and standard deviation in display units
  (mm, deg, µrad/(N·m), ppm) and a status (``identified``, ``dependent`` = kept at zero because
  it acts like a combination of others, ``fixed`` = the set-up fixed it);
* ``exact`` — the SI numbers (errors, X_MB, X_ER, covariance) that :func:`load_model` uses, so a
  file loads back bit for bit (YAML floats are written with ``repr``).

Also stored: the nominal DH description, the set-up, the solver status, residual statistics,
the dependent combinations, software versions and the date.
"""
from __future__ import annotations

import dataclasses
import datetime
import os
import platform
from pathlib import Path

import numpy as np
import yaml

from drake_calib.errors import InputError
from drake_calib.model.dh import dh_from_dict
from drake_calib.model.kinematic_model import KinematicModel
from drake_calib.files import write_text_atomic

FORMAT = "drake-calib model 1"
_TABLE_FIELDS = ("alpha", "a", "d", "theta", "lower", "upper", "mass")


@dataclasses.dataclass
class CalibratedModel:
    model: KinematicModel        # nominal model (with the X_MB used)
    e: np.ndarray                # (P,) identified errors, SI
    covariance: np.ndarray       # (P, P) SI
    status: np.ndarray           # (P,) str: identified | dependent | fixed
    payload_kg: float = 0.0
    info: dict = dataclasses.field(default_factory=dict)   # everything else in the file

    def poses(self, q) -> np.ndarray:
        """Calibrated marker poses X_MR at configurations q."""
        return self.model.poses(q, self.e)


def _versions() -> dict:
    import numpy
    import scipy

    import drake_calib
    try:
        import pydrake
        drake_version = getattr(pydrake, "__version__", "unknown")
    except ImportError:  # pragma: no cover
        drake_version = "unavailable"
    return {"drake_calib": drake_calib.__version__, "drake": drake_version,
            "numpy": numpy.__version__, "scipy": scipy.__version__,
            "python": platform.python_version()}


def _floats(a) -> list:
    return np.asarray(a, float).tolist()


def model_to_dict(cal, setup_text: str = "", measurements: str = "") -> dict:
    """The file content for a :class:`drake_calib.pipeline.Calibration`."""
    res, model = cal.result, cal.model
    params = model.parameters
    std = res.std
    status = np.where(res.identified, "identified", np.where(res.free, "dependent", "fixed"))
    table = [{"name": p.name, "unit": p.unit, "value": float(v * p.scale),
              "std": float(s * p.scale), "status": str(st)}
             for p, v, s, st in zip(params.params, res.e, std, status)]
    ident = res.identifiability
    from drake_calib.estimation.identifiability import combination_vector, format_combination
    sums = [{"combination": format_combination(c),
             "value": float(combination_vector(c, ident.names) @ params.to_display(res.e))}
            for c in ident.group_sums]
    return {
        "format": FORMAT,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "versions": _versions(),
        "measurements": measurements,
        "setup": {"source": cal.setup.source, "text": setup_text},
        "base_method": cal.base_method,
        "robot": model.table.to_dict(),
        "terms": {"hayati": model.hayati, "compliance_joints": list(model.compliance_joints),
                  "harmonic_joints": list(model.harmonic_joints),
                  "tracker_scale": model.tracker_scale,
                  "payload_kg": float(cal.setup.estimation.payload_kg)},
        "solver": {"method": res.method, "split": res.split, "status": res.status,
                   "message": res.message, "iterations": int(res.iterations),
                   "cost_initial": float(res.cost_initial), "cost_final": float(res.cost_final),
                   "time_s": float(res.time_s)},
        "residuals": {"poses": int(len(res.residuals)), "accepted": int(res.accepted.sum()),
                      "rms_position_mm": res.rms_position_mm,
                      "rms_angle_deg": res.rms_angle_deg,
                      "noise_factor": float(res.sigma_factor),
                      "outlier_rows": [int(i) + 1 for i in np.flatnonzero(res.outliers)],
                      "rejected_rows": [int(i) + 1 for i in np.flatnonzero(~res.accepted)]},
        "identifiability": ident.to_dict(),
        "identifiable_sums": sums,
        "parameters": table,
        "exact": {"table": {k: _floats(getattr(model.table, k)) for k in _TABLE_FIELDS},
                  "names": params.names, "e": _floats(res.e), "X_MB": _floats(model.X_MB),
                  "X_ER": _floats(model.X_ER), "covariance": _floats(res.covariance),
                  "status": [str(s) for s in status]},
    }


def write_yaml_atomic(path: str | os.PathLike, data: dict) -> None:
    """Write YAML whole or not at all (temp file in the same folder, then rename)."""
    write_text_atomic(path, yaml.safe_dump(data, sort_keys=False, allow_unicode=True, width=100))


def save_model(path, cal, setup_text: str = "", measurements: str = "") -> dict:
    data = model_to_dict(cal, setup_text, measurements)
    write_yaml_atomic(path, data)
    return data


def load_model(path: str | os.PathLike) -> CalibratedModel:
    """Rebuild the calibrated model from a file written by :func:`save_model`."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise InputError(f"{path}: cannot read model file: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise InputError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(f"{path}: not a drake-calib model file (expected format: {FORMAT!r})")
    try:
        terms, exact = data["terms"], data["exact"]
        described = dh_from_dict(data["robot"], f"{path}: robot")  # checks the readable copy
        table = dataclasses.replace(described, **{k: np.array(exact["table"][k], float)
                                                  for k in _TABLE_FIELDS})
        gravity = None
        X_ER = np.array(exact["X_ER"], float)
        if terms["compliance_joints"]:
            from drake_calib.model.plant import gravity_torque_function
            gravity = gravity_torque_function(table, X_ER=X_ER, payload_mass=terms["payload_kg"])
        model = KinematicModel(table, np.array(exact["X_MB"], float), X_ER,
                               hayati=terms["hayati"], compliance_joints=terms["compliance_joints"],
                               harmonic_joints=terms["harmonic_joints"],
                               tracker_scale=terms["tracker_scale"], gravity_torque=gravity)
        if model.parameters.names != exact["names"]:
            raise InputError(f"{path}: parameter names do not match the model they describe")
        e = np.array(exact["e"], float)
        cov = np.array(exact["covariance"], float)
        status = np.array(exact["status"], dtype=str)
    except KeyError as e:
        raise InputError(f"{path}: missing field {e.args[0]!r}") from None
    if e.shape != (model.num_parameters,) or cov.shape != (model.num_parameters,) * 2:
        raise InputError(f"{path}: exact.e / exact.covariance have the wrong size")
    return CalibratedModel(model=model, e=e, covariance=cov, status=status,
                           payload_kg=float(terms["payload_kg"]), info=data)
