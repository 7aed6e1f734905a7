"""The plant that flies, beyond the paper's Eq. (4): rigid body, spinning rotors, errors.

The paper's plant (Eqs. (1)-(7), :func:`tiltcas.model.dynamics.build_model`) stays the default.
:func:`build_plant` builds the generalised plant of a :class:`~tiltcas.flight.vehicles.PlantOptions`
structure as one named :class:`casadi.Function` whose *numbers* (the plant's F(alpha),
tau(alpha), centre-of-mass offset, m, I_B and J_r) are an input vector, :func:`plant_parameters`,
one column per flight: the plant of a parameter error or of a robust-atlas variant is the
same formulation (and the same compiled code) with another column.

Equations (body frame, plant state of :data:`tiltcas.model.dynamics.PLANT_STATES`)::

    p'       = v
    v'       = -g e_z + W_R F_p w / m_p                                Eq. (1)
    W_R'     = W_R hat(omega)                                          Eq. (7)
    I_p omega' = tau_p w - [rigid] omega x I_p omega
                 - omega x (J_r N varpi) - J_r N U_applied             Eq. (4) + Euler
    varpi'   = U_applied                                               Eq. (6)

with w = varpi |varpi|, N the spin axes (:func:`tiltcas.model.dynamics.rotor_axes`,
N = F_p diag(s) / K_f) and tau_p w = tau(alpha) w - c x (F_p w) for a centre-of-mass
offset c (arms measured from the centre of mass).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from types import SimpleNamespace

import casadi as ca
import numpy as np

from tiltcas.flight.vehicles import PlantOptions, com_offset, perturbed_vehicle
from tiltcas.model.dynamics import (
    N_PLANT,
    body_acceleration,
    hat,
    signed_square,
    thrust_matrix,
    torque_matrix,
)
from tiltcas.model.params import REQUIRED_SIGNS, Vehicle

__all__ = [
    "N_PLANT_PARAMS",
    "build_plant",
    "plant_parameters",
    "plant_vector_of",
    "spin_momentum",
    "unpack_plant_vector",
]

#: Entries of the per-flight plant vector: the structural nonzeros of F_p (8) and tau_p (8)
#: of Eqs. (3), (5) with the plant's K_f, K_m, L; the centre-of-mass offset c (3); m;
#: I_B (3); J_r / K_f (the spin axes are the columns of F_p up to sign and K_f).
N_PLANT_PARAMS = 24


@lru_cache(maxsize=1)
def _sparsity() -> tuple[ca.Sparsity, ca.Sparsity]:
    a = ca.SX.sym("alpha", 4)
    v = Vehicle()
    return ca.sparsify(thrust_matrix(a, v)).sparsity(), ca.sparsify(torque_matrix(a, v)).sparsity()


def unpack_plant_vector(p: ca.SX) -> tuple[ca.SX, ...]:
    """Split a plant vector (:data:`N_PLANT_PARAMS`) into (F_p, tau_p, c, m, I_B, J_r / K_f)."""
    sp_f, sp_t = _sparsity()
    F = ca.SX(sp_f, p[0:8])
    T = ca.SX(sp_t, p[8:16])
    return F, T, p[16:19], p[19], p[20:23], p[23]


@lru_cache(maxsize=16)
def build_plant(model: str, rotor: bool, g: float) -> ca.Function:
    """The generalised plant as ``plant_full(x[22], u[4], p[24]) -> xdot[22]``.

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
    F, T, c, m, inertia, jk = unpack_plant_vector(p)
    R = ca.reshape(x[6:15], 3, 3)
    omega, varpi = x[15:18], x[18:22]
    w = signed_square(varpi)
    thrust = F @ w
    torque = T @ w - ca.cross(c, thrust)  # arms measured from the centre of mass
    h = h_dot = None
    if rotor:
        s = ca.DM(REQUIRED_SIGNS)
        h, h_dot = jk * (F @ (s * varpi)), jk * (F @ (s * u))  # J_r sum varpi_i n_i, J_r sum U_i n_i
    xdot = ca.vertcat(
        x[3:6],
        ca.vertcat(0, 0, -g) + R @ thrust / m,
        ca.vec(R @ hat(omega)),
        body_acceleration(omega, torque, inertia, model == "rigid", h, h_dot),
        u,
    )
    return ca.Function("plant_full", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])


@lru_cache(maxsize=1)
def _allocation() -> ca.Function:
    """Structural nonzeros of F(alpha), tau(alpha) for symbolic K_f, K_m, L."""
    a, kf, km, arm = ca.SX.sym("alpha", 4), ca.SX.sym("Kf"), ca.SX.sym("Km"), ca.SX.sym("L")
    v = SimpleNamespace(Kf=kf, Km=km, L=arm)
    sp_f, sp_t = _sparsity()
    F, T = thrust_matrix(a, v), torque_matrix(a, v)
    nz = ca.vertcat(*[F[i, j] for j, i in _pairs(sp_f)], *[T[i, j] for j, i in _pairs(sp_t)])
    return ca.Function("plant_allocation", [a, kf, km, arm], [nz])


def _pairs(sp: ca.Sparsity) -> list[tuple[int, int]]:
    """(column, row) of each structural nonzero, in CasADi's (column-major) order."""
    rows, cols = sp.get_triplet()
    return list(zip(cols, rows, strict=True))


def plant_parameters(vehicle: Vehicle, plant: PlantOptions, gaits: Sequence[Sequence[float]]) -> np.ndarray:
    """The per-flight plant vectors of :func:`build_plant`, one column per gait.

    Parameters
    ----------
    vehicle : Vehicle
        Nominal parameters; the plant's are these with ``plant.errors`` applied
        (:func:`tiltcas.flight.vehicles.perturbed_vehicle`, :func:`tiltcas.flight.vehicles.com_offset`).
    plant : PlantOptions
    gaits : sequence of gaits
        Tilt angles, rad.

    Returns
    -------
    ndarray (24, n)
    """
    pv = perturbed_vehicle(vehicle, plant.errors)
    n = len(gaits)
    alloc = np.asarray(_allocation().map(n)(np.asarray(gaits, float).T, pv.Kf, pv.Km, pv.L)).reshape(16, n)
    rest = np.array([*com_offset(vehicle, plant.errors), pv.m, *pv.inertia, plant.rotor_inertia / pv.Kf])
    return np.vstack([alloc, np.tile(rest[:, None], (1, n))])


def plant_vector_of(vehicle: Vehicle, plant: PlantOptions, alpha: ca.SX) -> ca.SX:
    """The plant vector of :func:`plant_parameters` as an expression of a *moving* gait alpha.

    The same numbers as :func:`plant_parameters` (F_p, tau_p nonzeros of the perturbed
    vehicle, centre-of-mass offset, m, I_B, J_r / K_f), but F_p(alpha), tau_p(alpha) are
    built symbolically, so a flight whose tilt angles follow alpha(t) gets the plant's
    allocation at every instant.

    Parameters
    ----------
    vehicle : Vehicle
        Nominal parameters (``plant.errors`` applied as in :func:`plant_parameters`).
    plant : PlantOptions
    alpha : casadi.SX
        Tilt angles (4), rad.

    Returns
    -------
    casadi.SX
        (24,), the layout of :data:`N_PLANT_PARAMS`.
    """
    pv = perturbed_vehicle(vehicle, plant.errors)
    rest = [*com_offset(vehicle, plant.errors), pv.m, *pv.inertia, plant.rotor_inertia / pv.Kf]
    return ca.vertcat(_allocation()(alpha, pv.Kf, pv.Km, pv.L), ca.DM(rest))


def spin_momentum(p: ca.SX, varpi: ca.SX) -> ca.SX:
    """The rotors' spin momentum h = J_r sum varpi_i n_i(alpha) in the body frame, from a plant vector.

    Parameters
    ----------
    p : casadi.SX
        Plant vector (24) of :func:`plant_parameters` or :func:`plant_vector_of`.
    varpi : casadi.SX
        Propeller speeds (4), rad/s.

    Returns
    -------
    casadi.SX
        (3,), N m s; the term :func:`build_plant` uses with ``rotor=True``.
    """
    F, _, _, _, _, jk = unpack_plant_vector(p)
    return jk * (F @ (ca.DM(REQUIRED_SIGNS) * varpi))
