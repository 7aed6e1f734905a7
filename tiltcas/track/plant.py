"""The plant options of ``tiltcas simulate`` for a flight whose gait moves.

:mod:`tiltcas.flight.plant` builds the generalised plant (rigid body, spinning rotors, parameter
error) with its numbers in a per-flight vector computed for a *fixed* gait. In a tracking
flight alpha(t) moves, so here the plant vector is an expression of alpha
(:func:`tiltcas.flight.plant.plant_vector_of`), and with rotor inertia the rate of the spin
momentum h = J_r sum varpi_i n_i(alpha_i) gains the term of the moving axes::

    h' = J_r sum U_i n_i(alpha_i)  +  (dh / dalpha) alpha'

The first term is the reaction torque :func:`tiltcas.flight.plant.build_plant` already applies;
the second is derived by CasADi (``jtimes`` of h along alpha') and subtracted from
I_p omega' here. The motors (:func:`tiltcas.flight.actuators.saturate`) act on the commanded U
before the plant, as in :class:`tiltcas.flight.closed_loop.ExtendedLoop`.

The paper's plant (:attr:`tiltcas.flight.vehicles.PlantOptions.is_paper`) is
:func:`tiltcas.model.dynamics.build_model`'s ``plant`` unchanged, so the paper's tracking flight is
the same formulation as before these options existed.
"""

from __future__ import annotations

import casadi as ca

from tiltcas.flight.actuators import saturate
from tiltcas.flight.plant import build_plant, plant_vector_of, spin_momentum
from tiltcas.flight.vehicles import PlantOptions
from tiltcas.model.dynamics import build_model
from tiltcas.model.params import Vehicle

__all__ = ["moving_gait_plant"]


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
