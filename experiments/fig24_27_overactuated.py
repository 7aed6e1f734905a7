"""Figs. 24-27: the eight-input comparison controllers of Section 6.3.

Usage: ``python experiments/fig24_27_overactuated.py [--out DIR] [--quick]``. The code
lives in :mod:`tiltcas.experiments.overactuated`, which ``tiltcas reproduce`` calls too.
"""

from tiltcas.experiments._script import main

if __name__ == "__main__":
    main("overactuated")
