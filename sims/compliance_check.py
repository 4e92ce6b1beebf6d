"""Simulation check of joint compliance identification: `python sims/compliance_check.py`."""
import json

from drake_calib.reproduction.compliance_check import Scenario, run

if __name__ == "__main__":
    print(json.dumps(run(scenario=Scenario()), indent=1))
