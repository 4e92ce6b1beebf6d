"""Joint compliance under gravity, identified from simulated measurements.

    python sims/compliance_check.py             # open-loop check over 20 seeds (seconds)
    python sims/compliance_check.py --campaign  # in the closed-loop campaign Diagram (~30 s)
"""
import argparse
import json

from drake_calib.reproduction import compliance_check
from drake_calib.systems import compliant_campaign
from drake_calib.systems.campaign import Scenario

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--campaign", action="store_true", help="run it in the campaign Diagram")
    a = p.parse_args()
    if a.campaign:
        out = compliant_campaign.run(scenario=Scenario())
    else:
        out = compliance_check.run(scenario=compliance_check.Scenario())
    print(json.dumps(out, indent=1))
