"""Where the shipped files live: robot descriptions, set-ups and the study's data.

The repository layout is ``models/`` (robots, URDF, work cell), ``setups/`` (calibration set-ups)
and ``data/`` (the study's measurement tables) beside the ``drake_calib`` package. Looked up in
this order: ``DRAKE_CALIB_ROOT`` if set; the repository beside the package (an editable install,
as ``make`` does); ``<prefix>/share/drake-calib`` where a wheel or ``pip install .`` puts them.
"""
from __future__ import annotations

import os
import sys
import sysconfig
from pathlib import Path

from drake_calib.errors import InputError


def _candidate_roots() -> list[Path]:
    roots = [Path(__file__).resolve().parents[1]]
    for prefix in (sys.prefix, sysconfig.get_config_var("userbase") or ""):
        if prefix:
            roots.append(Path(prefix) / "share" / "drake-calib")
    return roots


def project_root() -> Path:
    env = os.environ.get("DRAKE_CALIB_ROOT")
    if env:
        return Path(env)
    roots = _candidate_roots()
    for root in roots:
        if all((root / d).is_dir() for d in ("models/robots", "setups", "data")):
            return root
    raise InputError("the shipped models/, setups/ and data/ were not found in "
                     + ", ".join(str(r) for r in roots)
                     + "; reinstall drake-calib or set DRAKE_CALIB_ROOT")


def models_dir() -> Path:
    return project_root() / "models"


def data_dir() -> Path:
    return project_root() / "data"


def setups_dir() -> Path:
    return project_root() / "setups"


def robot_file(name_or_path: str | os.PathLike) -> Path:
    """A DH file by shipped robot name (``ur10``, ``ur5``, ``ur10e``) or by path."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.exists():
            raise InputError(f"{p}: robot DH file not found")
        return p
    shipped = models_dir() / "robots" / f"{name_or_path}.dh.yaml"
    if not shipped.exists():
        known = sorted(f.name.split(".")[0] for f in (models_dir() / "robots").glob("*.dh.yaml"))
        raise InputError(f"{name_or_path}: neither a file nor a shipped robot (known: {known})")
    return shipped
