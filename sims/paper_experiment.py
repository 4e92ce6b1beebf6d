"""Reproduce the study's experiment (Section 6): `python sims/paper_experiment.py [-o DIR] [--quick]`."""
import sys

from drake_calib.reproduction.paper_experiment import main

if __name__ == "__main__":
    sys.exit(main())
