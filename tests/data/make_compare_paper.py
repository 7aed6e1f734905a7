"""Write tests/data/compare_paper.json: ``tiltcas compare --json`` of the paper's vehicle.

Made with the comparison *before* it took the plant options (commit 0075e6d, run as
``PYTHONPATH=<checkout of 0075e6d> python tests/data/make_compare_paper.py --regen``) so
that tests/test_plant_compare.py can check that with every option off compare's numbers
are unchanged bit for bit. The wall times (``solve_ms``) are dropped. Regenerate only on
purpose.
"""

import contextlib
import io
import json
import sys
from pathlib import Path

from tiltcas.cli import main

#: The command line of the reference (also used by the test).
ARGS = [
    "compare",
    "--controllers",
    "gait1",
    "oafl",
    "oafl_attalt",
    "oafl_qp",
    "--starts",
    "perturbed",
    "--duration",
    "0.03",
    "--no-progress",
    "--json",
]

if __name__ == "__main__":
    if "--regen" not in sys.argv:
        sys.exit("pass --regen to overwrite the reference")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(ARGS) == 0
    data = json.loads(buf.getvalue())
    for row in data["runs"]:
        row.pop("solve_ms", None)
    data["args"] = ARGS
    Path(__file__).with_name("compare_paper.json").write_text(json.dumps(data, indent=0))
