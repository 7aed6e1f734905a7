"""The eight-input plant of a real vehicle (Section 6.3 flown beyond Eq. (4)).

:func:`tiltcas.overactuated.model.build_oa_model` is the paper's eight-input plant: states
w_i = varpi_i |varpi_i| and alpha_i, inputs d w_i/dt and d alpha_i/dt, and Eq. (4) without
omega x (I omega). :func:`build_oa_plant` builds the same layout with the options of a
:class:`~tiltcas.flight.vehicles.PlantOptions`, from the pieces of :mod:`tiltcas.flight.plant` (the plant
vector of :func:`~tiltcas.flight.plant.plant_vector_of`, evaluated at the *state* alpha, and
:func:`~tiltcas.model.dynamics.body_acceleration`)::

    v'         = -g e_z + W_R F_p(alpha) w / m_p                        Eq. (1)
    W_R'       = W_R hat(omega)                                         Eq. (7)
    I_p omega' = tau_p(alpha) w - [rigid] omega x I_p omega
                 - omega x h - h'                                       Eq. (4) + Euler
    w'         = sat(d w/dt),   alpha' = d alpha/dt

with tau_p w = tau(alpha) w - c x (F_p w) (centre-of-mass offset c), h = J_r sum varpi_i
n_i(alpha_i) the rotors' spin momentum (:func:`~tiltcas.flight.plant.spin_momentum`) and h' its
rate along the state, derived by CasADi (``jtimes`` of h along (w', alpha'): the reaction
torque of the motors *and* the turning of the spin axes with alpha_i). ``sat`` is the
motors (:func:`saturate_w`): the speed bounds act on |varpi_i| with the spin sign fixed,
the acceleration bound on |varpi_i'| = |w_i'| / (2 |varpi_i|).

The paper's plant (:attr:`~tiltcas.flight.vehicles.PlantOptions.is_paper`) is
:func:`~tiltcas.overactuated.model.build_oa_model`'s ``plant`` itself, so the paper's
comparison is the same formulation as before these options existed.

:func:`noisy_measurement` is the measurement of the discrete controller of a
:class:`~tiltcas.flight.vehicles.ControlTiming` for the eight-input loops (sampling, zero-order
hold, delay and seeded noise live in :class:`~tiltcas.overactuated.simulate.SampledLoop`,
the sampled FL law in :class:`~tiltcas.overactuated.simulate.SampledFL`).
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from tiltcas.flight.actuators import gaussian_noise, saturate
from tiltcas.flight.closed_loop import NOISY_STATES
from tiltcas.flight.plant import plant_vector_of, spin_momentum, unpack_plant_vector
from tiltcas.flight.timing import bound_seconds
from tiltcas.flight.vehicles import ActuatorLimits, PlantOptions
from tiltcas.model.dynamics import body_acceleration, euler_zyx, hat, rotation_zyx
from tiltcas.model.params import Vehicle
from tiltcas.overactuated.model import ALPHA, N_U, N_X, OMEGA, ROT, VEL, W, build_oa_model, varpi_of_w

__all__ = ["build_oa_plant", "saturate_w", "oa_bound_seconds", "noisy_measurement"]


def saturate_w(dw: ca.SX, w: ca.SX, limits: ActuatorLimits) -> ca.SX:
    """The d w/dt the motors apply for a commanded d w/dt (w_i = varpi_i |varpi_i|).

    The rule of :func:`tiltcas.flight.actuators.saturate` in the eight-input variables: w' = 2
    |varpi| varpi', so |varpi'| <= U_max is |w'| <= 2 |varpi| U_max, and w' has the sign of
    varpi' (the speed bounds stop the part that would leave [varpi_min, varpi_max]).

    Parameters
    ----------
    dw : casadi.SX
        Commanded d w/dt (4), rad^2/s^3.
    w : casadi.SX
        w (4), rad^2/s^2.
    limits : ActuatorLimits

    Returns
    -------
    casadi.SX
    """
    varpi = varpi_of_w(w)
    if limits.accel_max is not None:
        a = 2 * ca.fabs(varpi) * limits.accel_max
        dw = ca.fmin(ca.fmax(dw, -a), a)
    if limits.speed is not None:
        dw = saturate(dw, varpi, ActuatorLimits(limits.speed, None))
    return dw


@lru_cache(maxsize=16)
def build_oa_plant(vehicle: Vehicle, plant: PlantOptions) -> ca.Function:
    """The eight-input plant that flies, ``oa_plant(x[26], u[8]) -> xdot[26]``.

    Parameters
    ----------
    vehicle : Vehicle
        Nominal parameters (the plant's are these with ``plant.errors`` applied).
    plant : PlantOptions

    Returns
    -------
    casadi.Function
        ``u`` is the commanded input (the motor limits act inside). For the paper's plant,
        :func:`~tiltcas.overactuated.model.build_oa_model`'s ``plant``.
    """
    if plant.is_paper:
        return build_oa_model(vehicle).plant
    x = ca.SX.sym("x", N_X)
    u = ca.SX.sym("u", N_U)
    w, alpha, omega = x[W], x[ALPHA], x[OMEGA]
    p = plant_vector_of(vehicle, plant, alpha)
    F, T, c, m, inertia, _ = unpack_plant_vector(p)
    dw = saturate_w(u[0:4], w, plant.limits)
    thrust = F @ w
    torque = T @ w - ca.cross(c, thrust)  # arms measured from the centre of mass
    h = h_dot = None
    if plant.rotor_inertia > 0:
        h = spin_momentum(p, varpi_of_w(w))
        h_dot = ca.jtimes(h, ca.vertcat(w, alpha), ca.vertcat(dw, u[4:8]))
    R = ca.reshape(x[ROT], 3, 3)
    xdot = ca.vertcat(
        x[VEL],
        ca.vertcat(0, 0, -vehicle.g) + R @ thrust / m,
        ca.vec(R @ hat(omega)),
        body_acceleration(omega, torque, inertia, plant.model == "rigid", h, h_dot),
        dw,
        u[4:8],
    )
    return ca.Function("oa_plant_full", [x, u], [xdot], ["x", "u"], ["xdot"])


def oa_bound_seconds(plant: PlantOptions, varpi: np.ndarray, varpi_dot: np.ndarray, dt: float) -> dict | None:
    """Seconds each motor bound was active over a flight's samples (None without limits).

    Parameters
    ----------
    plant : PlantOptions
    varpi, varpi_dot : ndarray (N, 4)
        Speeds and *commanded* d varpi/dt at the samples (those of an
        :class:`~tiltcas.overactuated.flight.OAFlight`).
    dt : float
        Sample spacing, s.
    """
    vd = np.nan_to_num(np.asarray(varpi_dot, float), nan=0.0, posinf=0.0, neginf=0.0)
    return bound_seconds(plant, np.asarray(varpi, float), vd, dt)


@lru_cache(maxsize=1)
def noisy_measurement() -> ca.Function:
    """``oa_noisy_measurement(x[26], s) -> (x_meas[26], s_next)``: the sampled controller's view.

    Standard normal numbers from the seeded generator of
    :func:`tiltcas.flight.actuators.gaussian_noise` (one per quantity of
    :data:`tiltcas.flight.closed_loop.NOISY_STATES`: phi, theta, psi, Z, vZ, p, q, r, the quantities
    the gait loop perturbs), times ``sigma``, are added to the state: the attitude is
    perturbed on its Euler angles and W_R rebuilt from them (Eq. (2)), so the measurement
    stays a rotation; w and alpha are measured exactly (as the gait loop measures varpi).
    ``s`` is the generator's state (:func:`tiltcas.flight.actuators.noise_seed` starts it).
    """
    x = ca.SX.sym("x", N_X)
    s = ca.SX.sym("s")
    sigma = ca.SX.sym("sigma")
    noise, s_next = gaussian_noise(s, len(NOISY_STATES))
    n = dict(zip(NOISY_STATES, (sigma * noise[j] for j in range(len(NOISY_STATES))), strict=True))
    R = ca.reshape(x[ROT], 3, 3)
    eta = euler_zyx(R)
    Rm = rotation_zyx(eta[0] + n[0], eta[1] + n[1], eta[2] + n[2])
    xm = ca.vertcat(
        x[0],
        x[1],
        x[2] + n[5],
        x[3],
        x[4],
        x[5] + n[8],
        ca.vec(Rm),
        x[OMEGA] + ca.vertcat(n[9], n[10], n[11]),
        x[18:26],
    )
    return ca.Function(
        "oa_noisy_measurement", [x, s, sigma], [xm, s_next], ["x", "s", "sigma"], ["x_meas", "s_next"]
    )
