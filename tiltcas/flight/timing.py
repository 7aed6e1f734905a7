"""Timing of a flight on a real vehicle: the control grid, RK4 substeps, and the result's vehicle blocks.

Shared by every engine that flies a :class:`~tiltcas.flight.vehicles.VehicleSpec` with a
sampled controller: the fixed-gait simulator, the tracker and the eight-input comparison.
"""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.flight.actuators import BOUNDS, bound_activity
from tiltcas.flight.vehicles import ControlTiming, PlantOptions, com_offset, perturbed_vehicle
from tiltcas.model.params import SimulationConfig, Vehicle

__all__ = ["control_grid", "substeps", "bound_seconds", "vehicle_blocks"]


def control_grid(timing: ControlTiming, config: SimulationConfig) -> tuple[float, int]:
    """Sample time and count of a flight: ``(dt, n_steps)``, or ``(1 / rate, duration * rate)`` when sampled.

    Raises
    ------
    ParameterError
        If the timing does not fit the flight (:meth:`ControlTiming.check_flight`) or the
        duration is not a whole number of control periods.
    """
    if not timing.discrete:
        return config.dt, config.n_steps
    timing.check_flight(config.duration, config.dt)
    rate = float(timing.rate)  # type: ignore[arg-type]
    n = int(round(config.duration * rate))
    if abs(n / rate - config.duration) > 1e-9 * max(1.0, config.duration):
        raise ParameterError(
            "duration", config.duration, f"a whole number of control periods (1/{rate:g} Hz)"
        )
    return 1.0 / rate, n


def substeps(timing: ControlTiming, dt: float) -> int:
    """RK4 steps per control period: the fewest with a step no longer than ``dt``."""
    return max(1, math.ceil(1.0 / (float(timing.rate) * dt) - 1e-9))  # type: ignore[arg-type]


def bound_seconds(plant: PlantOptions, varpi: np.ndarray, u: np.ndarray, dt: float) -> dict | None:
    """Seconds each motor bound was active over the samples, per rotor and bound.

    The bounds are :data:`tiltcas.flight.actuators.BOUNDS`; ``None`` for a plant without
    limits (as ``tiltcas simulate`` reports it).
    """
    if not plant.limits.active:
        return None
    counts = bound_activity(varpi, u, plant.limits).sum(axis=0)  # (3, 4)
    return {b: [float(c * dt) for c in counts[k]] for k, b in enumerate(BOUNDS)}


def vehicle_blocks(
    vehicle: Vehicle, plant: PlantOptions, design: str, timing: ControlTiming, bound_time: dict | None
) -> dict:
    """The ``plant`` and ``design`` blocks of a result, laid out as ``tiltcas simulate --json`` has them."""
    p = plant.to_dict()
    p["effective"] = {
        **asdict(perturbed_vehicle(vehicle, plant.errors)),
        "com_offset": list(com_offset(vehicle, plant.errors)),
    }
    p["bound_time"] = bound_time
    d = {
        "nominal": asdict(vehicle),
        "model": design,
        "rotor_inertia": plant.rotor_inertia if design == "rigid" else 0.0,
        "drift": "derived",
        "timing": timing.to_dict(),
        "law": {"name": "paper"},  # the engines of these blocks (tracker, comparisons) fly the paper law
    }
    return {"plant": p, "design": d}
