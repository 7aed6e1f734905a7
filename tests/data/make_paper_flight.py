"""Write tests/data/paper_gait1_flight.json: a Gait 1 flight of the paper's case.

Made with the simulator *before* the vehicle options existed (commit bc9ee64) so that
tests/test_vehicle_plant.py can check that the paper plant and paper design still give
the same flight (bit-identical until the law's Delta was solved from its cofactors instead
of a symbolic QR; within 1e-9 since). Regenerate only on purpose:
``python tests/data/make_paper_flight.py --regen``.
"""

import json
import sys
from pathlib import Path

import numpy as np

from tiltcas.flight.simulator import Simulator
from tiltcas.model.params import GAIT_1, Gains

HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)

if __name__ == "__main__":
    if "--regen" not in sys.argv:
        sys.exit("pass --regen to overwrite the reference")
    r = Simulator().run(GAIT_1, HURWITZ)
    keep = np.arange(0, len(r.t), 100)
    out = {
        "gait": list(GAIT_1),
        "gains": "HURWITZ (3, 3, 1)",
        "t": r.t[keep].tolist(),
        "x": r.x[keep].tolist(),
        "u": r.u[keep].tolist(),
        "verdict": r.verdict.label,
    }
    Path(__file__).with_name("paper_gait1_flight.json").write_text(json.dumps(out, indent=0))
