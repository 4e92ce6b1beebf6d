"""The calibrated model file (YAML): what was identified, how well, and how to rebuild it.

Two views of the same numbers are written:

* ``parameters`` — a table for people: name, unit, value and standard deviation in display units
  (mm, deg, µrad/(N·m), ppm), the prior σ where the set-up gave one (``prior_std``) and a status
  (``identified``, ``prior`` = estimated but pinned only by its prior, ``dependent`` = kept at
  zero because it acts like a combination of others, ``fixed`` = the set-up fixed it);
* ``exact`` — the SI numbers (the robot's geometry, errors, X_MB, the tool, covariance) that
  :func:`load_model` uses, so a file loads back bit for bit (YAML floats are written with
  ``repr``) and needs neither the set-up nor the robot's description file.

Also stored: the model spec (robot, chain, error terms), a readable robot description (DH rows,
or the chain's joints with their limits), the measurement kind and convention (``data.euler``,
which ``evaluate`` and ``report`` use unless told otherwise), the set-up, the solver status,
residual statistics, the dependent combinations, software versions and the date.

:func:`load_model` reads the file like every input (regular file, ≤ 100 MiB, the YAML pre-check)
and refuses, naming the field, anything it could not use safely: missing or mistyped fields,
wrong shapes, non-finite or absurd numbers (``|e| > MAX_ERROR_SI``), a covariance that is not
symmetric positive semi-definite, poses that are not rigid transforms, unknown statuses. Files of
the first format (``drake-calib model 1``, DH robots and marker poses only) still load.
"""
from __future__ import annotations

import dataclasses
import datetime
import os
import platform

import numpy as np
import yaml

from drake_calib.errors import InputError
from drake_calib.files import write_text_atomic
from drake_calib.model.calibration import STATUSES, Calibration
from drake_calib.model.dh import dh_from_dict
from drake_calib.model.geometry import Joint, SerialChain, chain_from_dh
from drake_calib.model.kinematic_model import build_model
from drake_calib.model.poses import check_rotation, check_sequence
from drake_calib.model.spec import Marker, ModelSpec, Targets
from drake_calib.model.terms import Compliance, Harmonics, Hayati, TrackerScale

FORMAT = "drake-calib model 2"
FORMATS = ("drake-calib model 1", FORMAT)
_TABLE_FIELDS = ("alpha", "a", "d", "theta", "lower", "upper", "mass")
MAX_ERROR_SI = 10.0          # |e| in m, rad, rad/(N·m) or relative scale: beyond is not a model
MAX_TRANSLATION_M = 1e3      # X_MB, X_ER translations


def package_version(name: str) -> str:
    """The installed version of a distribution (pydrake has no ``__version__``): from the
    ``<name>-*.dist-info/METADATA`` beside the package when there is one (no importlib.metadata
    import and sys.path scan on every ``calibrate``), else importlib.metadata."""
    import glob
    import importlib.util
    package = {"drake": "pydrake"}.get(name, name)
    try:
        spec = importlib.util.find_spec(package)
        where = os.path.dirname(os.path.dirname(spec.origin)) if spec and spec.origin else None
    except (ImportError, ValueError):
        where = None
    if where:
        found = glob.glob(os.path.join(where, f"{glob.escape(name)}-*.dist-info", "METADATA"))
        if len(found) == 1:
            try:
                with open(found[0], encoding="utf-8") as f:
                    for line in f:
                        if line.startswith("Version:"):
                            return line.split(":", 1)[1].strip()
                        if not line.strip():
                            break
            except OSError:
                pass
    from importlib import metadata
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "unknown"


def _versions() -> dict:
    import numpy

    import drake_calib
    return {"drake_calib": drake_calib.__version__, "drake": package_version("drake"),
            "numpy": numpy.__version__, "scipy": package_version("scipy"),   # no scipy import
            "python": platform.python_version()}


def _floats(a) -> list:
    return np.asarray(a, float).tolist()


def _geometry_dict(g: SerialChain) -> tuple[dict, dict]:
    """(readable, exact) descriptions of the robot: DH rows, or the chain's joints."""
    if g.dh is not None:
        return g.dh.to_dict(), {"table": {k: _floats(getattr(g.dh, k)) for k in _TABLE_FIELDS}}
    readable = {"name": g.name, "description": g.description, "source": g.source,
                "chain": {"base": g.base, "flange": g.flange},
                "joints": [{"name": j.name, "kind": j.kind,
                            "lower": j.lower * (180 / np.pi if j.kind == "revolute" else 1e3),
                            "upper": j.upper * (180 / np.pi if j.kind == "revolute" else 1e3),
                            "unit": j.unit} for j in g.joints]}
    exact = {"joints": [{"name": j.name, "kind": j.kind, "X_PJ": _floats(j.X_PJ),
                         "axis": _floats(j.axis), "lower": float(j.lower),
                         "upper": float(j.upper), "velocity": float(j.velocity),
                         "effort": float(j.effort)} for j in g.joints],
             "X_LF": _floats(g.X_LF), "first_fixed": g.first_fixed}
    return readable, exact


def _tool_dict(tool) -> dict:
    if isinstance(tool, Marker):
        return {"X_ER": _floats(tool.X_ER)}
    return {"targets": list(tool.names), "p_E": _floats(tool.p_E)}


def model_to_dict(cal: Calibration) -> dict:
    """The file content of a :class:`Calibration`."""
    model = cal.model
    readable, exact_geometry = _geometry_dict(model.geometry)
    return {
        "format": FORMAT,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "versions": _versions(),
        "data": {"euler": cal.euler, "measurement": model.observation_kind},
        "model": model.spec.to_dict(),
        "robot": readable,
        **cal.record,
        "exact": {"geometry": exact_geometry, "names": model.parameters.names,
                  "e": _floats(cal.e), "X_MB": _floats(model.X_MB), "tool": _tool_dict(model.tool),
                  "covariance": _floats(cal.covariance), "status": [str(s) for s in cal.status]},
    }


def yaml_text(data: dict) -> str:
    """The YAML text drake-calib writes (keys in order, Unicode kept, no aliases). libyaml's
    emitter when PyYAML has it (4× faster: 5 ms instead of 19 for a model file, a tenth of a
    ``calibrate``); the pure-Python one otherwise. The two differ only in where a long quoted
    string is folded: the same YAML."""
    return yaml.dump(data, Dumper=_NoAliasDumper, sort_keys=False, allow_unicode=True, width=100,
                     default_flow_style=None)


class _NoAliasDumper(getattr(yaml, "CSafeDumper", yaml.SafeDumper)):
    def ignore_aliases(self, data):
        return True


def write_yaml_atomic(path: str | os.PathLike, data: dict) -> None:
    """Write YAML whole or not at all (:func:`drake_calib.files.write_files`)."""
    write_text_atomic(path, yaml_text(data))


def save_model(path, cal: Calibration) -> dict:
    """Write the model file of a :class:`Calibration`; returns its content."""
    data = model_to_dict(cal)
    write_yaml_atomic(path, data)
    return data


def load_model(path: str | os.PathLike) -> Calibration:
    """Rebuild the calibrated model from a file written by :func:`save_model` (module docstring
    for what is refused)."""
    from drake_calib.io.yaml_check import load_plain

    return model_from_dict(load_plain(path, "model file"), str(path))


def _field(data, dotted: str, where: str, kind=dict):
    """``data["a"]["b"]`` for ``"a.b"``, of type ``kind``; else :class:`InputError`."""
    value = data
    for k, key in enumerate(dotted.split(".")):
        if not isinstance(value, dict):
            raise InputError(f"{where}: {'.'.join(dotted.split('.')[:k]) or 'the file'}: "
                             "expected a mapping")
        if key not in value:
            raise InputError(f"{where}: missing field {dotted!r}")
        value = value[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if kind is not None and (not isinstance(value, kind)
                             or (isinstance(value, bool) and bool not in kinds)):
        raise InputError(f"{where}: {dotted}: expected {_KIND.get(kind, kind.__name__)}, got "
                         f"{_show(value)}")
    return value


_KIND = {dict: "a mapping", list: "a list", bool: "true or false", str: "a string",
         int: "an integer", float: "a number", (int, float): "a number"}


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _array(data, dotted: str, where: str, shape: tuple, limit: float) -> np.ndarray:
    """A finite float array of ``shape`` with ``|x| ≤ limit`` from ``data[dotted]``."""
    value = _field(data, dotted, where, kind=list)
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{where}: {dotted}: expected numbers only (a string or a ragged row "
                         "is in it)") from None
    if a.shape != shape:
        raise InputError(f"{where}: {dotted}: shape {a.shape}, expected {shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{where}: {dotted}: non-finite value (NaN or inf)")
    if a.size and np.abs(a).max() > limit:
        raise InputError(f"{where}: {dotted}: |value| {np.abs(a).max():.3g} beyond {limit:g} "
                         "(SI); not a calibration result")
    return a


def _rigid(data, dotted: str, where: str) -> np.ndarray:
    X = _array(data, dotted, where, (4, 4), max(MAX_TRANSLATION_M, 1.0))
    if not np.array_equal(X[3], [0.0, 0.0, 0.0, 1.0]):
        raise InputError(f"{where}: {dotted}: last row must be [0, 0, 0, 1]")
    check_rotation(X[:3, :3], f"{where}: {dotted}")
    return X


def _joints(data, dotted: str, where: str, n: int) -> list[int]:
    joints = _field(data, dotted, where, kind=list)
    if (not all(isinstance(j, int) and not isinstance(j, bool) and 1 <= j <= n for j in joints)
            or len(set(joints)) != len(joints)):
        raise InputError(f"{where}: {dotted}: {_show(joints)} must be distinct joint numbers in "
                         f"1..{n}")
    return joints


def _limit(v, where: str) -> float:
    """A joint limit: a number (YAML ``.inf`` for a continuous joint)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or np.isnan(v):
        raise InputError(f"{where}: expected a number, got {_show(v)}")
    return float(v)


def _geometry(data: dict, where: str, spec: ModelSpec) -> SerialChain:
    """The robot's geometry from ``exact.geometry`` (format 2) or ``exact.table`` (format 1)."""
    exact = _field(data, "exact", where)
    if "table" in exact or "table" in exact.get("geometry", {}):
        key = "exact.table" if "table" in exact else "exact.geometry.table"
        described = dh_from_dict(_field(data, "robot", where), f"{where}: robot")  # readable copy
        n = described.num_joints
        table = dataclasses.replace(described, **{
            k: _array(data, f"{key}.{k}", where, (n,), 1e3) for k in _TABLE_FIELDS})
        if np.any(table.lower >= table.upper) or np.any(table.mass < 0):
            raise InputError(f"{where}: {key}: joint limits must be lower < upper and masses ≥ 0")
        from drake_calib.model.urdf import SHIPPED_ROBOTS
        return chain_from_dh(table, source=spec.robot if spec.robot in SHIPPED_ROBOTS else None)
    g = _field(data, "exact.geometry", where)
    rows = _field(data, "exact.geometry.joints", where, kind=list)
    joints = []
    for i, j in enumerate(rows):
        at = f"exact.geometry.joints[{i}]"
        if not isinstance(j, dict) or j.get("kind") not in ("revolute", "prismatic") or not (
                isinstance(j.get("name"), str) and j["name"]):
            raise InputError(f"{where}: {at}: expected name and kind revolute|prismatic")
        X = _rigid(j, "X_PJ", f"{where}: {at}")
        axis = _array(j, "axis", f"{where}: {at}", (3,), 1.0 + 1e-9)
        if abs(np.linalg.norm(axis) - 1.0) > 1e-9:
            raise InputError(f"{where}: {at}.axis: not a unit vector")
        lo, hi = (_limit(j.get(k), f"{where}: {at}.{k}") for k in ("lower", "upper"))
        if not lo < hi:
            raise InputError(f"{where}: {at}: lower limit must be below the upper limit")
        joints.append(Joint(j["name"], j["kind"], X, axis, lo, hi,
                            _limit(j.get("velocity", np.inf), f"{where}: {at}.velocity"),
                            _limit(j.get("effort", np.inf), f"{where}: {at}.effort")))
    readable = _field(data, "robot", where)
    chain = _field(data, "robot.chain", where)
    return SerialChain(str(readable.get("name", "robot")), tuple(joints),
                       _rigid(data, "exact.geometry.X_LF", where), str(chain.get("base", "")),
                       str(chain.get("flange", "")), str(readable.get("source", spec.robot)),
                       str(readable.get("description", "urdf")),
                       first_fixed=g.get("first_fixed"))


def _format1_spec(data: dict, where: str, n: int) -> ModelSpec:
    """The model spec a first-format file describes (its terms were flags)."""
    terms = []
    if _field(data, "terms.hayati", where, kind=bool):
        terms.append(Hayati())
    compliance = _joints(data, "terms.compliance_joints", where, n)
    payload = float(_field(data, "terms.payload_kg", where, kind=(int, float)))
    if not (np.isfinite(payload) and 0.0 <= payload <= 1e3):
        raise InputError(f"{where}: terms.payload_kg: {payload!r} must be within [0, 1000]")
    if compliance:
        terms.append(Compliance(compliance, payload_kg=payload))
    harmonic = _joints(data, "terms.harmonic_joints", where, n)
    if harmonic:
        terms.append(Harmonics(harmonic))
    if _field(data, "terms.tracker_scale", where, kind=bool):
        terms.append(TrackerScale())
    return ModelSpec(str(_field(data, "robot", where).get("name", "ur10")), None, terms)


def _tool(data: dict, where: str):
    exact = _field(data, "exact", where)
    if "tool" not in exact:                          # format 1: a marker
        return Marker(_rigid(data, "exact.X_ER", where))
    tool = _field(data, "exact.tool", where)
    if "targets" in tool:
        names = _field(data, "exact.tool.targets", where, kind=list)
        if not (names and all(isinstance(t, str) for t in names)):
            raise InputError(f"{where}: exact.tool.targets: expected a list of names")
        p = _array(data, "exact.tool.p_E", where, (len(names), 3), MAX_TRANSLATION_M)
        return Targets(tuple(names), p)
    return Marker(_rigid(data, "exact.tool.X_ER", where))


def model_euler(data: dict, where: str) -> str:
    """The measurement convention of a model file: ``data.euler``; for older files the set-up
    text's ``data.euler``; else ``"XYZ"``."""
    euler = (data.get("data") or {}).get("euler") if isinstance(data.get("data"), dict) else None
    if euler is None:
        text = (data.get("setup") or {}).get("text") if isinstance(data.get("setup"), dict) else None
        if isinstance(text, str) and text.strip():
            from drake_calib.io.yaml_check import parse_text
            setup = parse_text(text, f"{where}: setup.text")
            if isinstance(setup, dict) and isinstance(setup.get("data"), dict):
                euler = setup["data"].get("euler")
    euler = "XYZ" if euler is None else euler
    try:
        return check_sequence(euler)
    except InputError as e:
        raise InputError(f"{where}: data.euler: {e}") from None


def model_from_dict(data, where: str) -> Calibration:
    """A :class:`Calibration` from the file's content (see :func:`load_model`)."""
    if not isinstance(data, dict) or data.get("format") not in FORMATS:
        raise InputError(f"{where}: not a drake-calib model file (expected format: {FORMAT!r})")
    if data["format"] == FORMAT:
        spec = ModelSpec.from_dict(_field(data, "model", where), f"{where}: model")
    else:
        n = len(_field(data, "robot.joints", where, kind=list))
        spec = _format1_spec(data, where, n)
    geometry = _geometry(data, where, spec)
    X_MB, tool = _rigid(data, "exact.X_MB", where), _tool(data, where)
    try:
        model = build_model(spec, X_MB=X_MB, tool=tool, geometry=geometry)
    except InputError as e:
        raise InputError(f"{where}: model: {e}") from None
    P = model.num_parameters
    names = _field(data, "exact.names", where, kind=list)
    if sorted(map(str, names)) != sorted(model.parameters.names) or len(names) != P:
        raise InputError(f"{where}: exact.names: the parameter names do not match the model "
                         "they describe")
    order = np.array([names.index(n) for n in model.parameters.names])   # format-1 orders
    e = _array(data, "exact.e", where, (P,), MAX_ERROR_SI)[order]
    cov = _array(data, "exact.covariance", where, (P, P), MAX_ERROR_SI ** 2)[np.ix_(order, order)]
    if np.abs(cov - cov.T).max() > 1e-9 * max(np.abs(cov).max(), 1e-300):
        raise InputError(f"{where}: exact.covariance is not symmetric")
    if np.any(np.diag(cov) < 0) or np.linalg.eigvalsh(cov).min() < -1e-9 * max(np.abs(cov).max(),
                                                                                1e-300):
        raise InputError(f"{where}: exact.covariance is not positive semi-definite (a negative "
                         "variance)")
    status = _field(data, "exact.status", where, kind=list)
    if len(status) != P or any(s not in STATUSES for s in status):
        raise InputError(f"{where}: exact.status: expected {P} entries, each one of "
                         f"{', '.join(STATUSES)}")
    return Calibration(model=model, e=e, covariance=cov, status=np.array(status, dtype=str)[order],
                       euler=model_euler(data, where), record=data)
