"""The plant that flies, beyond the paper's Eq. (4): rigid body, spinning rotors, errors.

The paper's plant (Eqs. (1)-(7), :func:`tiltcas.model.build_model`) stays the default.
:func:`build_plant` builds the generalised plant of a :class:`~tiltcas.vehicles.PlantOptions`
structure as one named :class:`casadi.Function` whose *numbers* (the plant's F(alpha),
tau(alpha), rotor axes, m, I_B and J_r) are an input vector, :func:`plant_parameters`,
one column per flight: the plant of a parameter error or of a robust-atlas variant is the
same formulation (and the same compiled code) with another column.

Equations (body frame, plant state of :data:`tiltcas.model.PLANT_STATES`)::

    p'       = v
    v'       = -g e_z + W_R F_p w / m_p                                Eq. (1)
    W_R'     = W_R hat(omega)                                          Eq. (7)
    I_p omega' = tau_p w - [rigid] omega x I_p omega
                 - omega x (J_r N varpi) - J_r N U_applied             Eq. (4) + Euler
    varpi'   = U_applied                                               Eq. (6)

with w = varpi |varpi|, N the spin axes (:func:`tiltcas.model.rotor_axes`) and
tau_p = tau(alpha) - hat(c) F(alpha) for a centre-of-mass offset c (arms measured from
the centre of mass).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import casadi as ca
import numpy as np

from tiltcas.model import N_PLANT, body_acceleration, hat, signed_square, thrust_matrix, torque_matrix
from tiltcas.params import REQUIRED_SIGNS, Vehicle
from tiltcas.vehicles import PlantOptions, com_offset, perturbed_vehicle

__all__ = ["N_PLANT_PARAMS", "build_plant", "plant_parameters"]

#: Entries of the per-flight plant vector: F_p (12), tau_p (12), N (12), m, I_B (3), J_r.
N_PLANT_PARAMS = 41


def _unpack(p: ca.SX) -> tuple[ca.SX, ...]:
    F = ca.reshape(p[0:12], 3, 4)
    T = ca.reshape(p[12:24], 3, 4)
    N = ca.reshape(p[24:36], 3, 4)
    return F, T, N, p[36], p[37:40], p[40]


@lru_cache(maxsize=16)
def build_plant(model: str, rotor: bool, g: float) -> ca.Function:
    """The generalised plant as ``plant_full(x[22], u[4], p[41]) -> xdot[22]``.

    Parameters
    ----------
    model : str
        ``"paper"`` (Eq. (4)) or ``"rigid"`` (with omega x I_B omega).
    rotor : bool
        Include the rotors' gyroscopic and reaction torques (J_r from ``p``).
    g : float
        Gravitational acceleration, m/s^2.

    Returns
    -------
    casadi.Function
        ``u`` is the applied U (after the motor limits).
    """
    x = ca.SX.sym("x", N_PLANT)
    u = ca.SX.sym("u", 4)
    p = ca.SX.sym("p", N_PLANT_PARAMS)
    F, T, N, m, inertia, jr = _unpack(p)
    R = ca.reshape(x[6:15], 3, 3)
    omega, varpi = x[15:18], x[18:22]
    w = signed_square(varpi)
    h = h_dot = None
    if rotor:
        h, h_dot = jr * (N @ varpi), jr * (N @ u)
    xdot = ca.vertcat(
        x[3:6],
        ca.vertcat(0, 0, -g) + R @ F @ w / m,
        ca.vec(R @ hat(omega)),
        body_acceleration(omega, T @ w, inertia, model == "rigid", h, h_dot),
        u,
    )
    return ca.Function("plant_full", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])


def plant_parameters(vehicle: Vehicle, plant: PlantOptions, gaits: Sequence[Sequence[float]]) -> np.ndarray:
    """The per-flight plant vectors of :func:`build_plant`, one column per gait.

    Parameters
    ----------
    vehicle : Vehicle
        Nominal parameters; the plant's are these with ``plant.errors`` applied
        (:func:`tiltcas.vehicles.perturbed_vehicle`, :func:`tiltcas.vehicles.com_offset`).
    plant : PlantOptions
    gaits : sequence of gaits
        Tilt angles, rad.

    Returns
    -------
    ndarray (41, n)
    """
    pv = perturbed_vehicle(vehicle, plant.errors)
    c = ca.DM(com_offset(vehicle, plant.errors))
    signs = ca.diag(ca.DM(REQUIRED_SIGNS))
    cols = []
    for gait in gaits:
        a = ca.DM(np.asarray(gait, float))
        F = ca.evalf(thrust_matrix(a, pv))
        T = ca.evalf(torque_matrix(a, pv)) - ca.evalf(hat(c)) @ F
        N = F @ signs / pv.Kf
        cols.append(
            np.concatenate(
                [
                    np.asarray(ca.vec(F)).ravel(),
                    np.asarray(ca.vec(T)).ravel(),
                    np.asarray(ca.vec(N)).ravel(),
                    [pv.m, *pv.inertia, plant.rotor_inertia],
                ]
            )
        )
    return np.array(cols, dtype=float).T.reshape(N_PLANT_PARAMS, len(cols))
