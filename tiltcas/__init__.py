"""tiltcas: control of tilt-rotor quadrotors with fixed gaits, built on CasADi.

The package reproduces and extends "Gait Analysis for a Tiltrotor: The Dynamic
Invertible Gait". One module per concept; the data flow one way, from the parameters to
the reports:

* :mod:`tiltcas.params`, :mod:`tiltcas.model`: vehicle, gains, the plant of Eqs. (1)-(7)
  and the controller model of Eq. (8), as CasADi Functions;
* :mod:`tiltcas.feedback`, :mod:`tiltcas.gains`: the feedback-linearization law of
  Eqs. (9)-(15), derived by CasADi, and its gain analysis;
* :mod:`tiltcas.simulate`, :mod:`tiltcas.stability`: the closed loop (RK4 or CVODES) and
  the one stability criterion;
* :mod:`tiltcas.conditions`, :mod:`tiltcas.regions`, :mod:`tiltcas.switching`,
  :mod:`tiltcas.trim`: the invertibility conditions of Eqs. (16)-(22);
* :mod:`tiltcas.gait`, :mod:`tiltcas.atlas`: the sweeps of Eqs. (23)-(26);
* :mod:`tiltcas.overactuated`: the eight-input comparison of Section 6.3;
* :mod:`tiltcas.codegen`: generated C code; :mod:`tiltcas.cli`: the ``tiltcas`` command.

Submodules are imported on use (``from tiltcas.simulate import Simulator``), so that
``import tiltcas`` stays cheap.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("tiltcas")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
