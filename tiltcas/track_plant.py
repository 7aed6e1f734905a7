"""The plant options of ``tiltcas simulate`` for a flight whose gait moves.

:mod:`tiltcas.plant` builds the generalised plant (rigid body, spinning rotors, parameter
error) with its numbers in a per-flight vector computed for a *fixed* gait. In a tracking
flight alpha(t) moves, so here the plant vector is an expression of alpha
(:func:`tiltcas.plant.plant_vector_of`), and with rotor inertia the rate of the spin
momentum h = J_r sum varpi_i n_i(alpha_i) gains the term of the moving axes::

    h' = J_r sum U_i n_i(alpha_i)  +  (dh / dalpha) alpha'

The first term is the reaction torque :func:`tiltcas.plant.build_plant` already applies;
the second is derived by CasADi (``jtimes`` of h along alpha') and subtracted from
I_p omega' here. The motors (:func:`tiltcas.actuators.saturate`) act on the commanded U
before the plant, as in :class:`tiltcas.closed_loop.ExtendedLoop`.

The paper's plant (:attr:`tiltcas.vehicles.PlantOptions.is_paper`) is
:func:`tiltcas.model.build_model`'s ``plant`` unchanged, so the paper's tracking flight is
the same formulation as before these options existed.
"""

from __future__ import annotations

import math
from dataclasses import asdict

import casadi as ca
import numpy as np

from tiltcas.actuators import BOUNDS, bound_activity, saturate
from tiltcas.errors import ParameterError
from tiltcas.model import build_model
from tiltcas.params import SimulationConfig, Vehicle
from tiltcas.plant import build_plant, plant_vector_of, spin_momentum
from tiltcas.vehicles import ControlTiming, PlantOptions, com_offset, perturbed_vehicle

__all__ = ["moving_gait_plant", "control_grid", "substeps", "bound_seconds", "vehicle_blocks"]


def moving_gait_plant(vehicle: Vehicle, plant: PlantOptions) -> ca.Function:
    """The plant that flies, for a gait that moves: ``(x[22], u_cmd[4], alpha, alpha_dot) -> xdot[22]``.

    Parameters
    ----------
    vehicle : Vehicle
        Nominal parameters (the plant's are these with ``plant.errors`` applied).
    plant : PlantOptions

    Returns
    -------
    casadi.Function
        ``track_plant``; ``u_cmd`` is the commanded U (the motor limits act inside).
    """
    x = ca.SX.sym("x", 22)
    u = ca.SX.sym("u", 4)
    alpha = ca.SX.sym("alpha", 4)
    alpha_dot = ca.SX.sym("alpha_dot", 4)
    if plant.is_paper:
        xdot = build_model(vehicle).plant(x, u, alpha)
    else:
        p = plant_vector_of(vehicle, plant, alpha)
        u_applied = saturate(u, x[18:22], plant.limits)
        xdot = build_plant(plant.model, plant.rotor_inertia > 0, vehicle.g)(x, u_applied, p)
        if plant.rotor_inertia > 0:  # the spin axes turn with alpha: h' gains (dh/dalpha) alpha'
            h_axes = ca.jtimes(spin_momentum(p, x[18:22]), alpha, alpha_dot)
            xdot[15:18] = xdot[15:18] - h_axes / p[20:23]
    return ca.Function(
        "track_plant", [x, u, alpha, alpha_dot], [xdot], ["x", "u", "alpha", "alpha_dot"], ["xdot"]
    )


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
    """Seconds each motor bound was active over the samples (per :data:`tiltcas.actuators.BOUNDS` and rotor).

    ``None`` for a plant without limits (as ``tiltcas simulate`` reports it).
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
    }
    return {"plant": p, "design": d}
