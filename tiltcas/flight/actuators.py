"""Between the law's U and the plant: motor limits, and the noise of a sampled controller.

* :func:`saturate` is the motors: the vehicle cannot exceed its speed bounds (on
  |varpi_i|, with the spin sign of Eq. (1) fixed) or its acceleration bound
  |varpi_i'| <= U_max, whatever the controller asks. It acts on the commanded U, inside
  the plant's right-hand side, so the integrator sees the saturated vehicle.
* :func:`bound_activity` tells, at recorded samples, which bound was active, so a flight
  reports how long each one was.
* :func:`gaussian_noise` is a seeded Gaussian stream *inside* the CasADi graph
  (Park-Miller minimal-standard generator, exact in double precision, and the
  Box-Muller transform), so the noisy sampled controller runs in the compiled RK4 chunks
  with no per-step input; :func:`noise_seed` gives each flight its own stream.
"""

from __future__ import annotations

import hashlib

import casadi as ca
import numpy as np

from tiltcas.flight.vehicles import ActuatorLimits
from tiltcas.model.params import REQUIRED_SIGNS

__all__ = ["BOUNDS", "saturate", "bound_activity", "gaussian_noise", "noise_seed", "LCG_MODULUS"]

#: The bounds whose active time a flight records, in this order (each per rotor).
BOUNDS: tuple[str, ...] = ("varpi_min", "varpi_max", "accel_max")
#: Modulus 2^31 - 1 and multiplier 7^5 of the Park-Miller generator.
LCG_MODULUS = 2147483647.0
LCG_MULTIPLIER = 16807.0


def saturate(u: ca.SX, varpi: ca.SX, limits: ActuatorLimits) -> ca.SX:
    """The U the motors apply for a commanded U.

    Parameters
    ----------
    u : casadi.SX
        Commanded U = varpi' (4), rad/s^2.
    varpi : casadi.SX
        Propeller speeds (4), rad/s.
    limits : ActuatorLimits

    Returns
    -------
    casadi.SX
        U clipped to [-accel_max, accel_max]; a rotor at or beyond a speed bound gets
        zero for the part that would leave [varpi_min, varpi_max] further.
    """
    if limits.accel_max is not None:
        a = limits.accel_max
        u = ca.fmin(ca.fmax(u, -a), a)
    if limits.speed is not None:
        lo, hi = limits.speed
        s = ca.DM(REQUIRED_SIGNS)
        mag, push = s * varpi, s * u  # magnitude (for the right spin sign) and its rate
        stop = ca.logic_or(ca.logic_and(mag >= hi, push > 0), ca.logic_and(mag <= lo, push < 0))
        u = ca.if_else(stop, 0, u)
    return u


def bound_activity(varpi: np.ndarray, u: np.ndarray, limits: ActuatorLimits) -> np.ndarray:
    """Which bound is active at samples (the rule of :func:`saturate`).

    Parameters
    ----------
    varpi, u : ndarray (..., 4)
        Speeds and *commanded* U at the samples.
    limits : ActuatorLimits

    Returns
    -------
    ndarray (..., 3, 4) of bool
        Per :data:`BOUNDS` and rotor.
    """
    s = np.asarray(REQUIRED_SIGNS, float)
    mag, push = s * varpi, s * u
    out = np.zeros((*np.shape(varpi)[:-1], 3, 4), dtype=bool)
    if limits.speed is not None:
        lo, hi = limits.speed
        out[..., 0, :] = (mag <= lo) & (push < 0)
        out[..., 1, :] = (mag >= hi) & (push > 0)
    if limits.accel_max is not None:
        out[..., 2, :] = np.abs(u) > limits.accel_max
    return out


def noise_seed(seed: int, gait) -> float:
    """A flight's start state of the generator, in [1, 2^31 - 2], from a seed and its gait.

    The gait enters rounded to 1e-12 rad, so batching and executors never change it.
    """
    key = ",".join(f"{round(float(a), 12) + 0.0:.12f}" for a in gait)
    h = int(hashlib.sha256(f"{int(seed)}:{key}".encode()).hexdigest()[:12], 16)
    return float(1 + h % (int(LCG_MODULUS) - 1))


def _lcg(s: ca.SX) -> ca.SX:
    # 16807 * s < 2^46: exact in double precision, and so is fmod.
    return ca.fmod(LCG_MULTIPLIER * s, LCG_MODULUS)


def gaussian_noise(state: ca.SX, n: int) -> tuple[ca.SX, ca.SX]:
    """``n`` standard normal numbers and the next generator state.

    Parameters
    ----------
    state : casadi.SX
        Generator state (scalar, integer-valued in [1, 2^31 - 2]).
    n : int
        How many numbers (even counts use every Box-Muller pair fully).

    Returns
    -------
    tuple
        (noise (n), new state).
    """
    out = []
    s = state
    while len(out) < n:
        s1 = _lcg(s)
        s = _lcg(s1)
        u1, u2 = s1 / LCG_MODULUS, s / LCG_MODULUS  # in (0, 1): the state never reaches 0
        r = ca.sqrt(-2 * ca.log(u1))
        out += [r * ca.cos(2 * np.pi * u2), r * ca.sin(2 * np.pi * u2)]
    return ca.vertcat(*out[:n]), s
