"""Figs. 20-23: admissible (alpha2, alpha4) of the 20 cases and the Section 6.2 claim.

Usage: ``python experiments/fig20_23_admissible.py [--out DIR] [--quick]``. The code lives
in :mod:`tiltcas.experiments.admissible`, which ``tiltcas reproduce`` calls too; the
flights are kept in ``DIR/store/admissible.sqlite``, so a rerun only draws.
"""

from tiltcas.experiments._script import main

if __name__ == "__main__":
    main("admissible")
