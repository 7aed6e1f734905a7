"""Dynamic gaits (issue 15): the position gait law against the eight-input FL on tracking tasks.

Usage: ``python experiments/dynamic_gaits_comparison.py [--out DIR] [--quick]``. The code
lives in :mod:`tiltcas.experiments.dynamic_gaits` (not yet a ``tiltcas reproduce`` stage).
"""

from tiltcas.experiments._script import main

if __name__ == "__main__":
    main("dynamic_gaits")
