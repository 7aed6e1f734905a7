"""Eight-input model of the tilt-rotor: the tilt angles become states (Section 6.3).

The same physics as :mod:`tiltcas.model.dynamics` (Eqs. (1)-(5), (7); no gyroscopic term),
with two changes of variables that the authors' over-actuated simulator makes:

* the thrust-producing quantities w_i = varpi_i |varpi_i| are states, with inputs
  d w_i / dt, and varpi_i = sign(w_i) sqrt(|w_i|);
* the tilt angles alpha_i are states (Eq. (6) no longer holds), with inputs
  d alpha_i / dt.

State and input layouts::

    plant       x = [X Y Z, vX vY vZ, R (9, column-major), p q r, w1..4, alpha1..4]   (26)
    euler       x_e = [phi theta psi, X Y Z, vX vY vZ, p q r, w1..4, alpha1..4]      (24)
    input       u = [dw1..4/dt, dalpha1..4/dt]                                          (8)

The *euler* model replaces Eq. (7) by the approximation of Eq. (8)
(d(phi, theta, psi)/dt = omega_B): it is the controller model of the gait experiments
with eight inputs, used by the attitude-altitude output choice.

Design models (``design``, :data:`tiltcas.flight.vehicles.DESIGN_MODELS`): ``"paper"`` is
Eq. (4) as printed; ``"rigid"`` replaces it, in both layouts, by Euler's equation

    I_B omega' = tau(alpha) w - omega x (I_B omega) - omega x h,   h = J_r sum varpi_i n_i(alpha_i)

(:func:`tiltcas.model.dynamics.body_acceleration`; n_i the spin axis of rotor i tilted by alpha_i,
:func:`tiltcas.model.dynamics.rotor_axes`), the rigid design of the gait FL
(:func:`tiltcas.model.dynamics.controller_rates`) in the eight-input variables. The rate h' of the
spin momentum (the motors' reaction torque and the turning of the axes) is *not* in it:
h' is linear in u = (w', alpha'), so omega' would depend on u and the attitude outputs
would lose their relative degree 3 (the law of :mod:`~.fl` could not be derived). The
plant of :func:`tiltcas.overactuated.plant.build_oa_plant` has h'; the NMPC, which needs
no relative degree, predicts with that plant (:func:`~.nmpc.prediction_plant`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.flight.vehicles import DESIGN_MODELS
from tiltcas.model.dynamics import (
    PLANT_STATES,
    body_acceleration,
    euler_zyx,
    hat,
    rotation_zyx,
    rotor_axes,
    thrust_matrix,
    torque_matrix,
)
from tiltcas.model.params import Vehicle

__all__ = [
    "STATES",
    "EULER_STATES",
    "INPUTS",
    "N_X",
    "N_XE",
    "N_U",
    "OAModel",
    "build_oa_model",
    "oa_state",
    "from_gait_state",
    "varpi_of_w",
]

#: Plant state names and units (26).
STATES: tuple[tuple[str, str], ...] = (
    *PLANT_STATES[0:18],  # position, velocity, W_R, body rates: as the gait plant
    *((f"w{i}", "rad^2/s^2") for i in range(1, 5)),
    *((f"alpha{i}", "rad") for i in range(1, 5)),
)
#: Euler-model state names and units (20).
EULER_STATES: tuple[tuple[str, str], ...] = (
    ("phi", "rad"),
    ("theta", "rad"),
    ("psi", "rad"),
    *STATES[0:6],
    *STATES[15:26],
)
#: Input names and units (8).
INPUTS: tuple[tuple[str, str], ...] = tuple(
    [(f"dw{i}", "rad^2/s^3") for i in range(1, 5)] + [(f"dalpha{i}", "rad/s") for i in range(1, 5)]
)
N_X, N_XE, N_U = len(STATES), len(EULER_STATES), len(INPUTS)
#: Slices of the plant layout.
POS, VEL, ROT, OMEGA, W, ALPHA = (
    slice(0, 3),
    slice(3, 6),
    slice(6, 15),
    slice(15, 18),
    slice(18, 22),
    slice(22, 26),
)


def varpi_of_w(w):
    """Propeller speeds from w: varpi_i = sign(w_i) sqrt(|w_i|) (CasADi or numpy)."""
    if isinstance(w, (ca.SX, ca.MX, ca.DM)):
        return ca.sign(w) * ca.sqrt(ca.fabs(w))
    w = np.asarray(w, dtype=float)
    return np.sign(w) * np.sqrt(np.abs(w))


def wrench_matrix(alpha: ca.SX, vehicle: Vehicle) -> ca.SX:
    """[F; tau](alpha), the 6x4 body-frame force and torque map of Eqs. (3) and (5)."""
    return ca.vertcat(thrust_matrix(alpha, vehicle), torque_matrix(alpha, vehicle))


@dataclass(frozen=True)
class OAModel:
    """Named CasADi functions of the eight-input model.

    Attributes
    ----------
    vehicle : Vehicle
    design : str
        ``"paper"`` (Eq. (4)) or ``"rigid"`` (Euler's equation, gyroscopic rotor torque).
    rotor_inertia : float
        J_r of the rigid design's rotors, kg m^2 (0: massless; always 0 for ``"paper"``).
    plant : casadi.Function
        ``oa_plant(x, u) -> xdot`` on the 26-state layout (Eqs. (1), (4), (7)).
    euler_model : casadi.Function
        ``oa_euler_model(x_e, u) -> xdot`` on the 20-state layout (Eqs. (1), (4), (8)).
    to_euler : casadi.Function
        ``oa_to_euler(x) -> x_e``: Euler angles extracted from R (the controller's
        view of the plant).
    wrench : casadi.Function
        ``oa_wrench(alpha) -> B`` the 6x4 [F; tau](alpha).
    """

    vehicle: Vehicle
    design: str
    rotor_inertia: float
    plant: ca.Function
    euler_model: ca.Function
    to_euler: ca.Function
    wrench: ca.Function


def _rigid_rates(omega: ca.SX, T: ca.SX, F: ca.SX, w: ca.SX, vehicle: Vehicle, jr: float) -> ca.SX:
    """The body acceleration of the rigid design: Euler's equation with the rotors' gyroscopic torque."""
    h = None
    if jr > 0:
        h = jr * rotor_axes(F, vehicle.Kf) @ varpi_of_w(w)
    return body_acceleration(omega, T @ w, vehicle.inertia, True, h)


def build_oa_model(
    vehicle: Vehicle = Vehicle(), design: str = "paper", rotor_inertia: float = 0.0
) -> OAModel:
    """Build the eight-input model functions for one vehicle and design model (cached).

    Parameters
    ----------
    vehicle : Vehicle
    design : str
        ``"paper"`` (Eq. (4), the default) or ``"rigid"`` (Euler's equation with
        omega x (I_B omega) and, for ``rotor_inertia`` > 0, the gyroscopic torque
        omega x h of the spinning rotors about their tilted axes; see the module notes).
    rotor_inertia : float
        J_r of each rotor, kg m^2 (rigid design only).

    Returns
    -------
    OAModel

    Raises
    ------
    ParameterError
        For an unknown design, a negative or non-finite rotor inertia, or a rotor inertia
        with the paper's design (Eq. (4) has no rotor terms).
    """
    if design not in DESIGN_MODELS:
        raise ParameterError("design", design, "one of " + ", ".join(DESIGN_MODELS))
    jr = float(rotor_inertia)
    if not np.isfinite(jr) or jr < 0:
        raise ParameterError("rotor_inertia", rotor_inertia, "a rotor inertia >= 0, kg m^2")
    if design == "paper" and jr != 0.0:
        raise ParameterError("rotor_inertia", jr, "0 with the paper's design (Eq. (4) has no rotors)")
    return _build_oa_model(vehicle, design, jr)  # one cache entry per model, however it is asked


@lru_cache(maxsize=16)
def _build_oa_model(vehicle: Vehicle, design: str, jr: float) -> OAModel:
    rigid = design == "rigid"
    inv_inertia = ca.diag(ca.DM([1.0 / i for i in vehicle.inertia]))
    gravity = ca.DM([0.0, 0.0, -vehicle.g])
    u = ca.SX.sym("u", N_U)

    x = ca.SX.sym("x", N_X)
    R = ca.reshape(x[ROT], 3, 3)
    omega, w, alpha = x[OMEGA], x[W], x[ALPHA]
    F, T = thrust_matrix(alpha, vehicle), torque_matrix(alpha, vehicle)
    xdot = ca.vertcat(
        x[VEL],
        gravity + R @ F @ w / vehicle.m,  # Eq. (1)
        ca.vec(R @ hat(omega)),  # Eq. (7)
        _rigid_rates(omega, T, F, w, vehicle, jr) if rigid else inv_inertia @ T @ w,  # Eq. (4)
        u[0:4],
        u[4:8],
    )
    tag = "_rigid" if rigid else ""  # the paper's names unchanged
    plant = ca.Function(f"oa_plant{tag}", [x, u], [xdot], ["x", "u"], ["xdot"])

    xe = ca.SX.sym("x", N_XE)
    eta, vel, om, we, al = xe[0:3], xe[6:9], xe[9:12], xe[12:16], xe[16:20]
    Re = rotation_zyx(eta[0], eta[1], eta[2])
    Fe, Te = thrust_matrix(al, vehicle), torque_matrix(al, vehicle)
    xe_dot = ca.vertcat(
        om,  # Eq. (8)
        vel,
        gravity + Re @ Fe @ we / vehicle.m,
        _rigid_rates(om, Te, Fe, we, vehicle, jr) if rigid else inv_inertia @ Te @ we,
        u[0:4],
        u[4:8],
    )
    euler_model = ca.Function(f"oa_euler_model{tag}", [xe, u], [xe_dot], ["x", "u"], ["xdot"])
    to_euler = ca.Function(
        "oa_to_euler", [x], [ca.vertcat(euler_zyx(R), x[0:6], omega, w, alpha)], ["x"], ["x_e"]
    )
    a = ca.SX.sym("alpha", 4)
    wrench = ca.Function("oa_wrench", [a], [wrench_matrix(a, vehicle)], ["alpha"], ["B"])
    return OAModel(vehicle, design, jr, plant, euler_model, to_euler, wrench)


def oa_state(
    varpi: tuple[float, ...],
    alpha: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0),
    position: tuple[float, float, float] = (0.0, 0.0, 0.0),
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0),
    attitude: tuple[float, float, float] = (0.0, 0.0, 0.0),
    omega: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Assemble a 26-entry plant state.

    Parameters
    ----------
    varpi : tuple of 4 float
        Propeller speeds, rad/s (converted to w = varpi |varpi|).
    alpha : tuple of 4 float
        Tilt angles, rad.
    position, velocity, attitude, omega : tuple of 3 float
        As in :func:`tiltcas.model.dynamics.plant_state`; attitude (phi, theta, psi) by Eq. (2).

    Returns
    -------
    numpy.ndarray
    """
    eta = ca.DM(attitude)
    R = np.asarray(ca.evalf(rotation_zyx(eta[0], eta[1], eta[2])))
    v = np.asarray(varpi, dtype=float)
    return np.concatenate([position, velocity, R.ravel(order="F"), omega, v * np.abs(v), alpha])


def from_gait_state(x22: np.ndarray, alpha) -> np.ndarray:
    """The 26-entry state of a gait-simulator plant state (22 entries) and tilt angles.

    Parameters
    ----------
    x22 : array_like (22,)
        State in the layout of :data:`tiltcas.model.dynamics.PLANT_STATES`.
    alpha : array_like (4,)
        Tilt angles, rad.

    Returns
    -------
    numpy.ndarray
    """
    x22 = np.asarray(x22, dtype=float)
    v = x22[18:22]
    return np.concatenate([x22[0:18], v * np.abs(v), np.asarray(alpha, float)])
