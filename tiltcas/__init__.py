"""tiltcas: control of tilt-rotor quadrotors with fixed gaits, built on CasADi.

The package reproduces and extends "Gait Analysis for a Tiltrotor: The Dynamic
Invertible Gait". One module per concept; the data flow one way, from the parameters to
the reports:

* :mod:`tiltcas.model.params`, :mod:`tiltcas.model.dynamics`: vehicle, gains, the plant of Eqs. (1)-(7)
  and the controller model of Eq. (8), as CasADi Functions;
* :mod:`tiltcas.model.feedback`, :mod:`tiltcas.model.gains`: the feedback-linearization law of
  Eqs. (9)-(15), derived by CasADi, and its gain analysis;
* :mod:`tiltcas.flight.simulator`, :mod:`tiltcas.flight.stability`: the closed loop (RK4 or CVODES) and
  the one stability criterion;
* :mod:`tiltcas.conditions.derived`, :mod:`tiltcas.conditions.regions`, :mod:`tiltcas.conditions.switching`,
  :mod:`tiltcas.conditions.trim`: the invertibility conditions of Eqs. (16)-(22);
* :mod:`tiltcas.sweep.explore`, :mod:`tiltcas.sweep.atlas`: the sweeps of Eqs. (23)-(26);
* :mod:`tiltcas.overactuated`: the eight-input comparison of Section 6.3;
* :mod:`tiltcas.codegen`: generated C code; :mod:`tiltcas.cli`: the ``tiltcas`` command.

Submodules are imported on use (``from tiltcas.flight.simulator import Simulator``), so that
``import tiltcas`` stays cheap.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("tiltcas")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
