"""Regenerate the committed URDFs (models/ur10.urdf, ur5.urdf, ur10e.urdf) from models/robots/*.dh.yaml.

Usage: ``python models/generate.py`` (same as ``python -m drake_calib.model.urdf``).
"""
from drake_calib.model.urdf import main

if __name__ == "__main__":
    raise SystemExit(main())
