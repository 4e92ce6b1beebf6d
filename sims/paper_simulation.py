"""Reproduce the study's simulation (Section 5): `python sims/paper_simulation.py [-o DIR] [--quick]`."""
import sys

from drake_calib.reproduction.paper_simulation import main

if __name__ == "__main__":
    sys.exit(main())
