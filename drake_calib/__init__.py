"""drake-calib: kinematic calibration of serial robots from 6-DOF tracker measurements.

Where things live:
  drake_calib.model       robot descriptions (DH tables), the parametric error model, poses, Drake plant
  drake_calib.io          measurement CSVs, set-up YAML, calibrated model files, exports
  drake_calib.estimation  identification, identifiability, uncertainty, cross-validation
  drake_calib.systems     Drake systems: optical tracker, simulated robot, calibration campaign
  drake_calib.tasks       inverse kinematics, compensation, pose selection, pin insertion
  drake_calib.cli         the ``drake-calib`` command line
"""

__version__ = "0.1.0"
