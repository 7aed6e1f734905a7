"""Figs. 14-19: flight histories of Gaits 1 and 2 (Section 6.1).

Usage: ``python experiments/fig14_19_flight_history.py [--out DIR]``. The code lives in
:mod:`tiltcas.experiments.flight_history`, which ``tiltcas reproduce`` calls too.
"""

from tiltcas.experiments._script import main

if __name__ == "__main__":
    main("flight_history")
