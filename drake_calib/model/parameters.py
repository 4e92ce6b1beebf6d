"""The error-parameter vector: names, units, groups and the file/display scale of every parameter.

The study's 36 geometric parameters, in its order:

* ``base_x, base_y, base_z, base_alpha, base_beta, base_gamma`` — ΔT_B = Rx(α)·Ry(β)·Rz(γ)·T(x, y, z),
  post-multiplied on the nominal base pose X_MB;
* 24 DH errors, four per row in the row's own notation (modified DH: ``alpha0 a0 d1 theta1 …
  alpha5 a5 d6 theta6``; standard DH: ``alpha1 a1 d1 theta1 …``);
* ``marker_x … marker_gamma`` — ΔT_R, post-multiplied on the nominal marker pose X_ER.

Optional non-geometric terms append further parameters (Hayati ``beta*`` tilts for parallel axes,
joint compliances ``c*``, first-harmonic joint errors ``hs*``/``hc*``, tracker scale ``scale_*``).
Values are SI internally (m, rad, rad/(N·m), dimensionless); ``scale`` converts to display units.
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np

# unit kind -> (display unit, SI-to-display factor)
UNITS = {
    "length": ("mm", 1e3),
    "angle": ("deg", float(np.degrees(1.0))),
    "compliance": ("urad/Nm", 1e6),
    "scale": ("ppm", 1e6),
}


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One error parameter: its name, unit kind (a key of ``UNITS``) and group."""

    name: str
    kind: str
    group: str

    @property
    def unit(self) -> str:
        return UNITS[self.kind][0]

    @property
    def scale(self) -> float:
        return UNITS[self.kind][1]


def frame_parameters(prefix: str, group: str) -> list[Parameter]:
    """The six parameters of a post-multiplied frame error Rx(α)Ry(β)Rz(γ)T(x,y,z), in file order."""
    return ([Parameter(f"{prefix}_{c}", "length", group) for c in "xyz"]
            + [Parameter(f"{prefix}_{c}", "angle", group) for c in ("alpha", "beta", "gamma")])


@dataclasses.dataclass(frozen=True)
class ParameterSet:
    """An ordered tuple of parameters with name lookup and unit conversion."""

    params: tuple[Parameter, ...]

    def __len__(self) -> int:
        return len(self.params)

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.params]

    @property
    def scales(self) -> np.ndarray:
        """SI-to-display factor per parameter (mm per m, deg per rad, …); a fresh copy."""
        return self._scales.copy()

    @functools.cached_property
    def _scales(self) -> np.ndarray:
        return np.array([p.scale for p in self.params])

    def index(self, name: str) -> int:
        for i, p in enumerate(self.params):
            if p.name == name:
                return i
        raise KeyError(f"unknown parameter {name!r}; known: {', '.join(self.names)}")

    def indices(self, names) -> list[int]:
        return [self.index(n) for n in names]

    def group_indices(self, group: str) -> list[int]:
        return [i for i, p in enumerate(self.params) if p.group == group]

    def to_display(self, values_si) -> np.ndarray:
        return np.asarray(values_si, float) * self.scales

    def from_display(self, values_display) -> np.ndarray:
        return np.asarray(values_display, float) / self.scales

    def as_dict(self, values_si) -> dict[str, float]:
        """``{name: value in display units}``."""
        return {p.name: float(v) for p, v in zip(self.params, self.to_display(values_si))}
