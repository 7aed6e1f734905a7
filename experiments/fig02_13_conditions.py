"""Figs. 2-13: invertibility conditions, their zero curves and region (22) (Sections 4, 5.1, 5.2.1).

Usage: ``python experiments/fig02_13_conditions.py [--out DIR] [--quick]``. The code lives in
:mod:`tiltcas.experiments.conditions`, which ``tiltcas reproduce`` calls too.
"""

from tiltcas.experiments._script import main

if __name__ == "__main__":
    main("conditions")
