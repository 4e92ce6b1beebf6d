"""Denavit–Hartenberg robot descriptions: the table, its YAML file format, and its link transforms.

A DH file is YAML with the units named in every key (see ``models/robots/ur10.dh.yaml``)::

    name: ur10
    convention: modified        # modified (Craig) or standard
    source: where the numbers come from
    joints:                      # one row per revolute joint, base to tool
      - {alpha_deg: 0, a_mm: 0, d_mm: 127.3, theta_deg: 0,
         lower_deg: -360, upper_deg: 360, mass_kg: 7.1}

Row ``i`` holds (α, a, d, θ-offset). For ``modified`` it is (α_{i-1}, a_{i-1}, d_i, θ_i) and the
link transform is ``Rx(α_{i-1}) Tx(a_{i-1}) Rz(q_i + θ_i) Tz(d_i)``; for ``standard`` it is
(α_i, a_i, d_i, θ_i) and ``Rz(q_i + θ_i) Tz(d_i) Tx(a_i) Rx(α_i)``. Internally everything is SI
(metres, radians, kilograms).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import yaml

from drake_calib.errors import InputError

CONVENTIONS = ("modified", "standard")

_ROW_KEYS = {
    "alpha_deg": math.radians, "alpha_rad": float,
    "a_mm": lambda v: v * 1e-3, "a_m": float,
    "d_mm": lambda v: v * 1e-3, "d_m": float,
    "theta_deg": math.radians, "theta_rad": float,
    "lower_deg": math.radians, "lower_rad": float,
    "upper_deg": math.radians, "upper_rad": float,
    "mass_kg": float,
}


@dataclasses.dataclass(frozen=True)
class DHTable:
    """A serial chain of revolute joints in DH form; all values SI.

    ``alpha``, ``a``, ``d``, ``theta`` are arrays of shape (n,); ``lower``/``upper`` are joint
    limits in rad; ``mass`` link masses in kg (used for simulation and gravity torques).
    """

    name: str
    convention: str
    alpha: np.ndarray
    a: np.ndarray
    d: np.ndarray
    theta: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    mass: np.ndarray
    source: str = ""

    def __post_init__(self):
        if self.convention not in CONVENTIONS:
            raise ValueError(f"DH convention must be one of {CONVENTIONS}, got {self.convention!r}")

    @property
    def num_joints(self) -> int:
        return len(self.alpha)

    @property
    def reach(self) -> float:
        """An upper bound of the distance from the base origin to the flange, in m."""
        return float(np.sum(np.abs(self.a)) + np.sum(np.abs(self.d)))

    def row_names(self, i: int) -> tuple[str, str, str, str]:
        """Parameter names of row ``i`` (0-based) in the study's notation, e.g. alpha0 a0 d1 theta1."""
        if self.convention == "modified":
            return (f"alpha{i}", f"a{i}", f"d{i + 1}", f"theta{i + 1}")
        return (f"alpha{i + 1}", f"a{i + 1}", f"d{i + 1}", f"theta{i + 1}")

    def as_rows(self) -> np.ndarray:
        """(n, 4) array of (α, a, d, θ) rows in SI."""
        return np.column_stack([self.alpha, self.a, self.d, self.theta])

    def with_rows(self, rows: np.ndarray) -> "DHTable":
        rows = np.asarray(rows, dtype=float)
        return dataclasses.replace(self, alpha=rows[:, 0].copy(), a=rows[:, 1].copy(),
                                   d=rows[:, 2].copy(), theta=rows[:, 3].copy())

    def to_dict(self) -> dict:
        """The file form (mm, deg), loadable by :func:`dh_from_dict`."""
        joints = []
        for i in range(self.num_joints):
            joints.append({
                "alpha_deg": float(np.degrees(self.alpha[i])), "a_mm": float(self.a[i] * 1e3),
                "d_mm": float(self.d[i] * 1e3), "theta_deg": float(np.degrees(self.theta[i])),
                "lower_deg": float(np.degrees(self.lower[i])),
                "upper_deg": float(np.degrees(self.upper[i])), "mass_kg": float(self.mass[i]),
            })
        return {"name": self.name, "convention": self.convention, "source": self.source,
                "joints": joints}


def dh_from_dict(data: dict, where: str = "<dict>") -> DHTable:
    """Build a :class:`DHTable` from the file form; errors name ``where`` and the row/key."""
    if not isinstance(data, dict):
        raise InputError(f"{where}: a DH file must be a mapping with 'convention' and 'joints'")
    convention = data.get("convention")
    if convention not in CONVENTIONS:
        raise InputError(f"{where}: 'convention' must be one of {CONVENTIONS}, got {convention!r}")
    rows = data.get("joints")
    if not isinstance(rows, list) or not rows:
        raise InputError(f"{where}: 'joints' must be a non-empty list of rows")
    values = {k: [] for k in ("alpha", "a", "d", "theta", "lower", "upper", "mass")}
    for i, row in enumerate(rows, start=1):
        if not isinstance(row, dict):
            raise InputError(f"{where}: joint row {i} must be a mapping")
        parsed = {}
        for key, value in row.items():
            if key not in _ROW_KEYS:
                raise InputError(f"{where}: joint row {i}: unknown key {key!r} "
                                 f"(expected one of {sorted(_ROW_KEYS)})")
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise InputError(f"{where}: joint row {i}, key {key!r}: "
                                 f"not a number: {value!r}") from None
            if not math.isfinite(number):
                raise InputError(f"{where}: joint row {i}, key {key!r}: not finite: {value!r}")
            base = key.rsplit("_", 1)[0]
            if base in parsed:
                raise InputError(f"{where}: joint row {i}: {base!r} given twice")
            parsed[base] = _ROW_KEYS[key](number)
        for base in ("alpha", "a", "d", "theta"):
            if base not in parsed:
                raise InputError(f"{where}: joint row {i}: missing {base!r} "
                                 f"(e.g. '{base}_{'deg' if base in ('alpha', 'theta') else 'mm'}')")
        parsed.setdefault("lower", -2 * math.pi)
        parsed.setdefault("upper", 2 * math.pi)
        parsed.setdefault("mass", 1.0)
        if parsed["lower"] >= parsed["upper"]:
            raise InputError(f"{where}: joint row {i}: lower limit must be below the upper limit")
        for k in values:
            values[k].append(parsed[k])
    arrays = {k: np.array(v, dtype=float) for k, v in values.items()}
    return DHTable(name=str(data.get("name", Path(where).stem)), convention=convention,
                   source=str(data.get("source", "")), **arrays)


def load_dh(path: str | Path) -> DHTable:
    """Load a DH YAML file (see the module docstring for the format)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise InputError(f"{path}: cannot read DH file: {e.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise InputError(f"{path}: not valid YAML: {e}") from None
    return dh_from_dict(data, str(path))


def link_transform(convention: str, alpha: float, a: float, d: float, angle: float) -> np.ndarray:
    """The 4×4 transform of one DH row with joint angle already added (``angle = q + θ``)."""
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(angle), math.sin(angle)
    if convention == "modified":
        return np.array([[ct, -st, 0.0, a],
                         [ca * st, ca * ct, -sa, -sa * d],
                         [sa * st, sa * ct, ca, ca * d],
                         [0.0, 0.0, 0.0, 1.0]])
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def forward_kinematics(table: DHTable, q) -> np.ndarray:
    """Flange pose ``X_BE`` (4×4) of the DH chain at joint angles ``q`` (rad). Reference path."""
    X = np.eye(4)
    for i in range(table.num_joints):
        X = X @ link_transform(table.convention, table.alpha[i], table.a[i], table.d[i],
                               q[i] + table.theta[i])
    return X
