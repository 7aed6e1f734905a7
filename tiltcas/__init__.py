"""tiltcas: control of tilt-rotor quadrotors with fixed gaits, built on CasADi.

The package reproduces and extends "Gait Analysis for a Tiltrotor: The Dynamic
Invertible Gait". This module is its face: the names a user needs, loaded on first use
(PEP 562), so ``import tiltcas`` imports neither CasADi nor NumPy::

    import tiltcas as tc

    sim = tc.Simulator(tc.VehicleSpec(), backend="sx")
    result = sim.run(tc.GAIT_1, tc.Gains(), config=tc.SimulationConfig(duration=20.0))

The implementation lives in subpackages by role, each importing only those below it
(``docs/architecture.md``), from the ground up:

* :mod:`tiltcas.model`: parameters, the dynamics of Eqs. (1)-(8), the FL law of
  Eqs. (9)-(15), gains, references, the RK4 chunk;
* :mod:`tiltcas.conditions`: the invertibility conditions of Eqs. (16)-(22), regions,
  switching, trim;
* :mod:`tiltcas.codegen`: generated C (the only place that writes C or calls a compiler);
* :mod:`tiltcas.flight`: one flight (simulator, stability criterion, starts, results,
  the vehicle spec and a real vehicle's plant, motors and timing);
* :mod:`tiltcas.allocation`: the ``cbf-qp`` safety filter;
* :mod:`tiltcas.track`: dynamic gaits and position tracking;
* :mod:`tiltcas.sweep`: exploration (Eqs. (23)-(26)), the atlases, stores and executors;
* :mod:`tiltcas.overactuated`: the eight-input comparison of Section 6.3 and its
  controller registry;
* :mod:`tiltcas.report`: claims and the reproduction report;
* :mod:`tiltcas.experiments`: the reproduce stages; :mod:`tiltcas.cli`: the command.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from tiltcas.version import __version__

#: Each public name of the face -> the module that defines it.
_FACE: dict[str, str] = {
    # parameters and the vehicle
    "Vehicle": "tiltcas.model.params",
    "Gains": "tiltcas.model.params",
    "SimulationConfig": "tiltcas.model.params",
    "StabilityCriteria": "tiltcas.model.params",
    "GAIT_1": "tiltcas.model.params",
    "GAIT_2": "tiltcas.model.params",
    "VehicleSpec": "tiltcas.flight.vehicles",
    "PlantOptions": "tiltcas.flight.vehicles",
    "ControlTiming": "tiltcas.flight.vehicles",
    "ActuatorLimits": "tiltcas.flight.vehicles",
    "ParameterErrors": "tiltcas.flight.vehicles",
    "Spread": "tiltcas.flight.vehicles",
    "load_vehicle": "tiltcas.flight.vehicles",
    # the model, the law and the conditions
    "build_model": "tiltcas.model.dynamics",
    "build_feedback": "tiltcas.model.feedback",
    "analyse_gains": "tiltcas.model.gains",
    "ControlLaw": "tiltcas.model.laws",
    "default_gains": "tiltcas.model.laws",
    "load_gains": "tiltcas.model.gains_file",
    "build_conditions": "tiltcas.conditions.derived",
    "hover_trim": "tiltcas.conditions.trim",
    # flights
    "Simulator": "tiltcas.flight.simulator",
    "FlightResult": "tiltcas.flight.results",
    "CbfLimits": "tiltcas.allocation.cbf_qp",
    "CbfSimulator": "tiltcas.allocation.flight",
    "fly_rotorpy": "tiltcas.flight.rotorpy_flight",
    "RotorpyOptions": "tiltcas.flight.rotorpy_flight",
    "Tracker": "tiltcas.track.tracker",
    "TrackResult": "tiltcas.track.tracker",
    "position_reference": "tiltcas.track.reference",
    # sweeps
    "SweepConfig": "tiltcas.sweep.explore",
    "explore": "tiltcas.sweep.explore",
    "atlas": "tiltcas.sweep.atlas",
    "robust_atlas": "tiltcas.sweep.robust",
    "tune": "tiltcas.sweep.tune",
    "Grid4D": "tiltcas.sweep.atlas4d",
    "run_atlas4d": "tiltcas.sweep.atlas4d",
    "load_atlas": "tiltcas.sweep.query",
    "query": "tiltcas.sweep.query",
    # the eight-input comparison
    "Comparison": "tiltcas.overactuated.compare",
    "CONTROLLERS": "tiltcas.overactuated.controllers",
    # export and report
    "export_controller": "tiltcas.codegen.export",
    "export_allocation": "tiltcas.allocation.export",
    "write_report": "tiltcas.report.document",
    "docs_page": "tiltcas.report.document",
    # errors
    "TiltcasError": "tiltcas.errors",
    "ParameterError": "tiltcas.errors",
}

__all__ = [
    "__version__",
    "Vehicle",
    "Gains",
    "SimulationConfig",
    "StabilityCriteria",
    "GAIT_1",
    "GAIT_2",
    "VehicleSpec",
    "PlantOptions",
    "ControlTiming",
    "ActuatorLimits",
    "ParameterErrors",
    "Spread",
    "load_vehicle",
    "build_model",
    "build_feedback",
    "analyse_gains",
    "ControlLaw",
    "default_gains",
    "load_gains",
    "build_conditions",
    "hover_trim",
    "Simulator",
    "FlightResult",
    "CbfLimits",
    "CbfSimulator",
    "fly_rotorpy",
    "RotorpyOptions",
    "Tracker",
    "TrackResult",
    "position_reference",
    "SweepConfig",
    "explore",
    "atlas",
    "robust_atlas",
    "tune",
    "Grid4D",
    "run_atlas4d",
    "load_atlas",
    "query",
    "Comparison",
    "CONTROLLERS",
    "export_controller",
    "export_allocation",
    "write_report",
    "docs_page",
    "TiltcasError",
    "ParameterError",
]


def __getattr__(name: str) -> object:
    """Load a name of the face from its module on first use (PEP 562)."""
    module = _FACE.get(name)
    if module is None:
        raise AttributeError(f"module 'tiltcas' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # the same names for type checkers and IDEs, never imported at run time
    from tiltcas.allocation.cbf_qp import CbfLimits
    from tiltcas.allocation.export import export_allocation
    from tiltcas.allocation.flight import CbfSimulator
    from tiltcas.codegen.export import export_controller
    from tiltcas.conditions.derived import build_conditions
    from tiltcas.conditions.trim import hover_trim
    from tiltcas.errors import ParameterError, TiltcasError
    from tiltcas.flight.results import FlightResult
    from tiltcas.flight.rotorpy_flight import RotorpyOptions, fly_rotorpy
    from tiltcas.flight.simulator import Simulator
    from tiltcas.flight.vehicles import (
        ActuatorLimits,
        ControlTiming,
        ParameterErrors,
        PlantOptions,
        Spread,
        VehicleSpec,
        load_vehicle,
    )
    from tiltcas.model.dynamics import build_model
    from tiltcas.model.feedback import build_feedback
    from tiltcas.model.gains import analyse_gains
    from tiltcas.model.gains_file import load_gains
    from tiltcas.model.laws import ControlLaw, default_gains
    from tiltcas.model.params import GAIT_1, GAIT_2, Gains, SimulationConfig, StabilityCriteria, Vehicle
    from tiltcas.overactuated.compare import Comparison
    from tiltcas.overactuated.controllers import CONTROLLERS
    from tiltcas.report.document import docs_page, write_report
    from tiltcas.sweep.atlas import atlas
    from tiltcas.sweep.atlas4d import Grid4D, run_atlas4d
    from tiltcas.sweep.explore import SweepConfig, explore
    from tiltcas.sweep.query import load_atlas, query
    from tiltcas.sweep.robust import robust_atlas
    from tiltcas.sweep.tune import tune
    from tiltcas.track.reference import position_reference
    from tiltcas.track.tracker import Tracker, TrackResult
