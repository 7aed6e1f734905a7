"""The identification model: the flying plant of :mod:`tiltcas.flight.plant` with symbolic parameters.

Nothing of the dynamics is retyped here. The plant vector of
:func:`tiltcas.flight.plant.build_plant` (the structural nonzeros of F(alpha) and tau(alpha)
of Eqs. (3) and (5), the centre-of-mass offset, m, I_B and J_r / K_f) is built as a CasADi
expression of the physical parameters (:func:`plant_vector`), and the two equations a log
can check are read off the plant's right-hand side evaluated at the logged signals:

* the **moment equation** (Eq. (4) with Euler's omega x I_B omega on the rigid plant, the
  centre-of-mass offset and the rotors' gyroscopic and reaction torques): omega_B' =
  xdot[15:18] of ``plant_full(x, U, p)``;
* the **thrust equation** (Eq. (1) in body axes): the specific force an accelerometer at
  the centre of mass measures, f = W_R^T (v' + g e_z) = F_p w / m, read off the same
  right-hand side with W_R = I (the body-frame equations do not depend on the attitude).

Parameters are handled in a scaled vector z (:data:`PARAMETERS`): a positive parameter is
``init * z`` (z = 1 at the initial guess, so z is relative), the centre-of-mass offset is
``L_init * z`` (z in units of the initial arm length) and the rotor inertia ``JR_SCALE * z``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from types import SimpleNamespace

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.flight.plant import build_plant, unpack_plant_vector
from tiltcas.model.dynamics import N_PLANT, thrust_matrix, torque_matrix

__all__ = [
    "PARAMETERS",
    "UNITS",
    "JR_SCALE",
    "ADDITIVE",
    "Scaling",
    "plant_vector",
    "rate_and_force",
    "parameters_of",
]

#: Physical parameters the estimator knows, in the order of its vector. com_* are the
#: centre-of-mass offset in body axes (m, from the geometric centre of the arms), Jr the
#: rotor inertia about its spin axis.
PARAMETERS: tuple[str, ...] = ("m", "Kf", "Km", "L", "Ixx", "Iyy", "Izz", "com_x", "com_y", "com_z", "Jr")
#: Units of :data:`PARAMETERS`.
UNITS: dict[str, str] = {
    "m": "kg",
    "Kf": "N s^2",
    "Km": "N m s^2",
    "L": "m",
    "Ixx": "kg m^2",
    "Iyy": "kg m^2",
    "Izz": "kg m^2",
    "com_x": "m",
    "com_y": "m",
    "com_z": "m",
    "Jr": "kg m^2",
}
#: Scale of the rotor inertia in the scaled vector, kg m^2 (a small propeller's J_r is 1e-5 .. 1e-4).
JR_SCALE = 1.0e-4
#: Parameters that are additive (their scaled value is not relative): offsets and J_r.
ADDITIVE: tuple[str, ...] = ("com_x", "com_y", "com_z", "Jr")
_ADDITIVE = ADDITIVE


@dataclass(frozen=True)
class Scaling:
    """Map between the physical parameters and the scaled vector z.

    Attributes
    ----------
    init : dict
        The initial value of every parameter of :data:`PARAMETERS` (physical units).
    """

    init: Mapping[str, float]

    def scale(self, name: str) -> float:
        """Physical value of one unit of z for ``name``."""
        if name in ("com_x", "com_y", "com_z"):
            return float(self.init["L"])
        if name == "Jr":
            return JR_SCALE
        return float(self.init[name])

    def to_z(self, values: Mapping[str, float]) -> np.ndarray:
        """The scaled vector of physical values (every name of :data:`PARAMETERS`)."""
        return np.array([values[k] / self.scale(k) for k in PARAMETERS])

    def to_physical(self, z: np.ndarray) -> dict[str, float]:
        """The physical values of a scaled vector."""
        return {k: float(z[i] * self.scale(k)) for i, k in enumerate(PARAMETERS)}

    def scales(self) -> np.ndarray:
        """The scale of every entry of z (physical = scale * z)."""
        return np.array([self.scale(k) for k in PARAMETERS])


def plant_vector(theta: ca.SX, alpha: ca.SX) -> ca.SX:
    """The plant vector of :func:`tiltcas.flight.plant.build_plant` as an expression of the parameters.

    Parameters
    ----------
    theta : casadi.SX
        Physical parameters (11), the order of :data:`PARAMETERS`.
    alpha : casadi.SX
        Tilt angles (4), rad.

    Returns
    -------
    casadi.SX
        (24,): the nonzeros of F(alpha) (Eq. (3)) and tau(alpha) (Eq. (5)) in the sparsity
        of :func:`tiltcas.flight.plant.unpack_plant_vector`, c, m, I_B, J_r / K_f.
    """
    m, kf, km, arm = theta[0], theta[1], theta[2], theta[3]
    v = SimpleNamespace(Kf=kf, Km=km, L=arm)
    sp_f, sp_t = (a.sparsity() for a in unpack_plant_vector(ca.SX.sym("p", 24))[0:2])
    F = ca.project(ca.sparsify(thrust_matrix(alpha, v)), sp_f)
    T = ca.project(ca.sparsify(torque_matrix(alpha, v)), sp_t)
    return ca.vertcat(F.nz[:], T.nz[:], theta[7:10], m, theta[4:7], theta[10] / kf)


@lru_cache(maxsize=8)
def rate_and_force(model: str, rotor: bool, g: float) -> ca.Function:
    """``rate_and_force(theta[11], alpha[4], omega[3], varpi[4], U[4]) -> (omega_dot[3], f[3])``.

    omega_dot is the body angular acceleration of the plant (:func:`tiltcas.flight.plant.build_plant`
    with ``model`` and ``rotor``), f the specific force at the centre of mass in body axes,
    both from the plant's own right-hand side (W_R = I, zero velocity: the body-frame
    equations do not depend on them).
    """
    plant = build_plant(model, rotor, g)
    theta = ca.SX.sym("theta", len(PARAMETERS))
    alpha, omega, varpi, u = (
        ca.SX.sym(n, k) for n, k in (("alpha", 4), ("omega", 3), ("varpi", 4), ("U", 4))
    )
    x = ca.vertcat(ca.DM.zeros(6), ca.vec(ca.DM.eye(3)), omega, varpi)
    assert x.numel() == N_PLANT
    xdot = plant(x, u, plant_vector(theta, alpha))
    f = xdot[3:6] + ca.vertcat(0, 0, g)
    return ca.Function(
        "rate_and_force",
        [theta, alpha, omega, varpi, u],
        [xdot[15:18], f],
        ["theta", "alpha", "omega", "varpi", "U"],
        ["omega_dot", "f"],
    )


def parameters_of(values: Mapping[str, float]) -> dict[str, float]:
    """Validate a full set of physical parameters (every name of :data:`PARAMETERS`)."""
    out = {}
    for k in PARAMETERS:
        if k not in values:
            raise ParameterError("parameters", k, "a value for every one of " + ", ".join(PARAMETERS))
        v = float(values[k])
        if not np.isfinite(v) or (k not in _ADDITIVE and v <= 0) or (k == "Jr" and v < 0):
            raise ParameterError(k, v, "a finite value > 0" if k not in _ADDITIVE else "a finite value")
        out[k] = v
    return out
