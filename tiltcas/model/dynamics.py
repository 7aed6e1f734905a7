"""Symbolic model of the tilt-rotor, Eqs. (1)-(8) of the paper.

Pure builders of named :class:`casadi.Function` objects; no numerics, no I/O.

Two models are built:

* the **plant** (simulator) of Eqs. (1)-(7): position, velocity, the rotation matrix
  ``W_R`` integrated by ``W_R' = W_R hat(omega_B)`` (Eq. (7)), body rates, propeller
  speeds;
* the **controller model** of Eqs. (1)-(6) and (8): the same, but with the attitude
  described by the Euler angles (phi, theta, psi) whose rates are approximated by the
  body rates (Eq. (8)). The feedback-linearization law is derived on this model.

State layouts (column vectors)::

    plant       x_p = [X Y Z, vX vY vZ, R11 R21 R31 R12 R22 R32 R13 R23 R33, p q r, varpi1..4]
    controller  x_c = [phi theta psi, X Y Z, vX vY vZ, p q r, varpi1..4]

The rotation matrix is stored column-major (CasADi's ``vec``). The input is
``U = d varpi / dt`` (4), the tilt angles ``alpha`` (4) are parameters (Eq. (6)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca

from tiltcas.model.params import Vehicle

__all__ = [
    "PLANT_STATES",
    "CONTROLLER_STATES",
    "INPUTS",
    "OUTPUTS",
    "Model",
    "build_model",
    "thrust_matrix",
    "torque_matrix",
    "rotation_zyx",
    "hat",
    "signed_square",
    "euler_zyx",
    "rotation_from_trig",
    "trig_from_rotation",
    "trig_rates",
    "euler_yaw_rate",
    "euler_rates",
    "controller_rates",
    "rotor_axes",
    "body_acceleration",
]

#: Plant state names, units.
PLANT_STATES: tuple[tuple[str, str], ...] = (
    ("X", "m"),
    ("Y", "m"),
    ("Z", "m"),
    ("vX", "m/s"),
    ("vY", "m/s"),
    ("vZ", "m/s"),
    ("R11", "-"),
    ("R21", "-"),
    ("R31", "-"),
    ("R12", "-"),
    ("R22", "-"),
    ("R32", "-"),
    ("R13", "-"),
    ("R23", "-"),
    ("R33", "-"),
    ("p", "rad/s"),
    ("q", "rad/s"),
    ("r", "rad/s"),
    ("varpi1", "rad/s"),
    ("varpi2", "rad/s"),
    ("varpi3", "rad/s"),
    ("varpi4", "rad/s"),
)
#: Controller-model state names, units.
CONTROLLER_STATES: tuple[tuple[str, str], ...] = (
    ("phi", "rad"),
    ("theta", "rad"),
    ("psi", "rad"),
    ("X", "m"),
    ("Y", "m"),
    ("Z", "m"),
    ("vX", "m/s"),
    ("vY", "m/s"),
    ("vZ", "m/s"),
    ("p", "rad/s"),
    ("q", "rad/s"),
    ("r", "rad/s"),
    ("varpi1", "rad/s"),
    ("varpi2", "rad/s"),
    ("varpi3", "rad/s"),
    ("varpi4", "rad/s"),
)
#: Input names, units: U = d varpi / dt.
INPUTS: tuple[tuple[str, str], ...] = tuple((f"U{i}", "rad/s^2") for i in range(1, 5))
#: Output names of Eq. (9), units, LaTeX.
OUTPUTS: tuple[tuple[str, str, str], ...] = (
    ("phi", "rad", r"$\phi$"),
    ("theta", "rad", r"$\theta$"),
    ("psi", "rad", r"$\psi$"),
    ("Z", "m", r"$Z$"),
)

N_PLANT = len(PLANT_STATES)
N_CTRL = len(CONTROLLER_STATES)


def thrust_matrix(alpha: ca.SX, vehicle: Vehicle) -> ca.SX:
    """Thrust allocation F(alpha), Eq. (3).

    Parameters
    ----------
    alpha : casadi.SX
        Tilt angles (4), rad.
    vehicle : Vehicle
        Physical parameters.

    Returns
    -------
    casadi.SX
        3x4 matrix mapping w = varpi |varpi| to the body-frame force, N.
    """
    kf = vehicle.Kf
    s = [ca.sin(alpha[i]) for i in range(4)]
    c = [ca.cos(alpha[i]) for i in range(4)]
    return ca.vertcat(
        ca.horzcat(0, kf * s[1], 0, -kf * s[3]),
        ca.horzcat(kf * s[0], 0, -kf * s[2], 0),
        ca.horzcat(-kf * c[0], kf * c[1], -kf * c[2], kf * c[3]),
    )


def torque_matrix(alpha: ca.SX, vehicle: Vehicle) -> ca.SX:
    """Torque allocation tau(alpha), Eq. (5).

    Parameters
    ----------
    alpha : casadi.SX
        Tilt angles (4), rad.
    vehicle : Vehicle
        Physical parameters.

    Returns
    -------
    casadi.SX
        3x4 matrix mapping w = varpi |varpi| to the body-frame torque, N m.
    """
    lk, km = vehicle.L * vehicle.Kf, vehicle.Km
    s = [ca.sin(alpha[i]) for i in range(4)]
    c = [ca.cos(alpha[i]) for i in range(4)]
    return ca.vertcat(
        ca.horzcat(0, lk * c[1] - km * s[1], 0, -lk * c[3] + km * s[3]),
        ca.horzcat(lk * c[0] + km * s[0], 0, -lk * c[2] - km * s[2], 0),
        ca.horzcat(
            lk * s[0] - km * c[0],
            -lk * s[1] - km * c[1],
            lk * s[2] - km * c[2],
            -lk * s[3] - km * c[3],
        ),
    )


def rotation_zyx(phi: ca.SX, theta: ca.SX, psi: ca.SX) -> ca.SX:
    """Rotation matrix W_R of Eq. (2), R = Rz(psi) Ry(theta) Rx(phi).

    It maps body-frame vectors to the inertial frame (as it is used in Eq. (1)).

    Parameters
    ----------
    phi, theta, psi : casadi.SX
        Roll, pitch and yaw, rad.

    Returns
    -------
    casadi.SX
        3x3 rotation matrix.
    """
    trig = ca.vertcat(ca.sin(phi), ca.cos(phi), ca.sin(theta), ca.cos(theta), ca.sin(psi), ca.cos(psi))
    return rotation_from_trig(trig)


def rotation_from_trig(trig: ca.SX) -> ca.SX:
    """W_R of Eq. (2) from the sines and cosines of the Euler angles.

    Parameters
    ----------
    trig : casadi.SX
        (sin phi, cos phi, sin theta, cos theta, sin psi, cos psi).

    Returns
    -------
    casadi.SX
        3x3 rotation matrix, polynomial in ``trig``.
    """
    sf, cf, st, ct, sp, cp = (trig[i] for i in range(6))
    return ca.vertcat(
        ca.horzcat(ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp),
        ca.horzcat(ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp),
        ca.horzcat(-st, sf * ct, cf * ct),
    )


def trig_from_rotation(R: ca.SX) -> ca.SX:
    """Sines and cosines of the Euler angles of R, without trigonometric calls.

    For |theta| < pi/2: cos theta = sqrt(R32^2 + R33^2), sin theta = -R31,
    sin phi = R32 / cos theta, cos phi = R33 / cos theta, sin psi = R21 / cos theta,
    cos psi = R11 / cos theta. Equal to ``sin(euler_zyx(R))`` etc. for orthonormal R.

    Parameters
    ----------
    R : casadi.SX
        3x3 rotation matrix.

    Returns
    -------
    casadi.SX
        (sin phi, cos phi, sin theta, cos theta, sin psi, cos psi).
    """
    ct = ca.sqrt(R[2, 1] ** 2 + R[2, 2] ** 2)
    return ca.vertcat(R[2, 1] / ct, R[2, 2] / ct, -R[2, 0], ct, R[1, 0] / ct, R[0, 0] / ct)


def euler_yaw_rate(trig: ca.SX, omega: ca.SX) -> ca.SX:
    """Rate of the Z-Y-X yaw angle of the plant, psi' = (q sin phi + r cos phi) / cos theta.

    The exact kinematics of the yaw of W_R (Eq. (7)); integrating it gives a yaw that is
    continuous across +-pi, which atan2 of W_R is not.

    Parameters
    ----------
    trig : casadi.SX
        (sin phi, cos phi, sin theta, cos theta, sin psi, cos psi).
    omega : casadi.SX
        Body rates (p, q, r), rad/s.

    Returns
    -------
    casadi.SX
        psi', rad/s.
    """
    return (omega[1] * trig[0] + omega[2] * trig[1]) / trig[3]


def euler_rates(trig: ca.SX, omega: ca.SX) -> ca.SX:
    """Rates of the Z-Y-X Euler angles of W_R, the exact kinematics of Eq. (7).

    phi' = p + (q sin phi + r cos phi) tan theta, theta' = q cos phi - r sin phi,
    psi' = (q sin phi + r cos phi) / cos theta: what a gyro and an attitude estimate give
    for y' (Eq. (8) approximates it by omega_B, exact only at phi = theta = 0).

    Parameters
    ----------
    trig : casadi.SX
        (sin phi, cos phi, sin theta, cos theta, sin psi, cos psi).
    omega : casadi.SX
        Body rates (p, q, r), rad/s.

    Returns
    -------
    casadi.SX
        (phi', theta', psi'), rad/s.
    """
    sf, cf, st, ct = trig[0], trig[1], trig[2], trig[3]
    w = omega[1] * sf + omega[2] * cf
    return ca.vertcat(omega[0] + w * st / ct, omega[1] * cf - omega[2] * sf, w / ct)


def trig_rates(trig: ca.SX, omega: ca.SX) -> ca.SX:
    """Time derivative of ``trig`` along Eq. (8), (phi, theta, psi)' = omega_B."""
    sf, cf, st, ct, sp, cp = (trig[i] for i in range(6))
    return ca.vertcat(
        cf * omega[0], -sf * omega[0], ct * omega[1], -st * omega[1], cp * omega[2], -sp * omega[2]
    )


def euler_zyx(R: ca.SX) -> ca.SX:
    """Euler angles (phi, theta, psi) of a rotation matrix of the form of Eq. (2).

    Parameters
    ----------
    R : casadi.SX
        3x3 rotation matrix.

    Returns
    -------
    casadi.SX
        (phi, theta, psi), rad, with theta in [-pi/2, pi/2] and phi, psi in (-pi, pi].
    """
    phi = ca.atan2(R[2, 1], R[2, 2])
    theta = ca.atan2(-R[2, 0], ca.sqrt(R[2, 1] ** 2 + R[2, 2] ** 2))
    psi = ca.atan2(R[1, 0], R[0, 0])
    return ca.vertcat(phi, theta, psi)


def hat(w: ca.SX) -> ca.SX:
    """Skew-symmetric matrix of a 3-vector (the hat operation of Eq. (7)).

    Parameters
    ----------
    w : casadi.SX
        3-vector.

    Returns
    -------
    casadi.SX
        3x3 matrix with hat(w) @ v = cross(w, v).
    """
    return ca.vertcat(
        ca.horzcat(0, -w[2], w[1]),
        ca.horzcat(w[2], 0, -w[0]),
        ca.horzcat(-w[1], w[0], 0),
    )


def signed_square(varpi: ca.SX) -> ca.SX:
    """w_i = varpi_i |varpi_i|, the thrust-producing quantity of Eq. (1).

    Parameters
    ----------
    varpi : casadi.SX
        Propeller speeds (4), rad/s.

    Returns
    -------
    casadi.SX
        w (4), rad^2/s^2. Its derivative is 2 |varpi_i| for every varpi_i (Eq. (11)).
    """
    return varpi * ca.fabs(varpi)


@dataclass(frozen=True)
class Model:
    """Named CasADi functions of the tilt-rotor model, built once per vehicle.

    Attributes
    ----------
    vehicle : Vehicle
        The parameters the functions were built with.
    F : casadi.Function
        ``F(alpha) -> F`` (3x4), Eq. (3).
    tau : casadi.Function
        ``tau(alpha) -> tau`` (3x4), Eq. (5).
    W_R : casadi.Function
        ``W_R(phi, theta, psi) -> R`` (3x3), Eq. (2).
    plant : casadi.Function
        ``plant(x, u, alpha) -> xdot``, Eqs. (1), (4), (6), (7), on the plant layout.
    controller_model : casadi.Function
        ``controller_model(x, u, alpha) -> xdot``, Eqs. (1), (4), (6), (8), on the
        controller layout.
    measure : casadi.Function
        ``measure(x_plant) -> x_ctrl``: the controller's view of a plant state
        (Euler angles extracted from R).
    plant_ft, controller_model_ft : casadi.Function
        The same as ``plant`` and ``controller_model`` with the 3x4 matrices
        ``F`` and ``tau`` as inputs in place of ``alpha``.
    """

    vehicle: Vehicle
    F: ca.Function
    tau: ca.Function
    W_R: ca.Function
    plant: ca.Function
    controller_model: ca.Function
    measure: ca.Function
    plant_ft: ca.Function
    controller_model_ft: ca.Function


def _translational(R: ca.SX, F: ca.SX, w: ca.SX, vehicle: Vehicle) -> ca.SX:
    """Acceleration of Eq. (1) for a given thrust matrix F."""
    gravity = ca.vertcat(0, 0, -vehicle.g)
    return gravity + (R @ F @ w) / vehicle.m


def _rotational(tau: ca.SX, w: ca.SX, vehicle: Vehicle) -> ca.SX:
    """Angular acceleration of Eq. (4) for a given torque matrix (no gyroscopic term)."""
    inv_inertia = ca.diag(ca.DM([1.0 / i for i in vehicle.inertia]))
    return inv_inertia @ tau @ w


def rotor_axes(F: ca.SX, kf: float | ca.SX) -> ca.SX:
    """Unit spin axes n_i of the rotors (columns), from the thrust matrix of Eq. (3).

    Column i of F(alpha) is K_f times the axis of rotor i tilted by alpha_i about its arm,
    signed so that F w is the thrust; with the required spin signs s = (-1, 1, -1, 1) the
    spin vector of rotor i is varpi_i n_i, n_i = s_i F[:, i] / K_f (n_i = e_z at
    alpha = 0 for every rotor; the pairs spin opposite ways through the signs of varpi).

    Parameters
    ----------
    F : casadi.SX
        3x4 thrust matrix.
    kf : float or casadi.SX
        Thrust coefficient the matrix was built with.

    Returns
    -------
    casadi.SX
        3x4 matrix N with the spin vectors varpi_i N[:, i].
    """
    from tiltcas.model.params import REQUIRED_SIGNS

    return F @ ca.diag(ca.DM(REQUIRED_SIGNS)) / kf


def body_acceleration(
    omega: ca.SX,
    torque: ca.SX,
    inertia: ca.SX | tuple[float, float, float],
    rigid: bool,
    momentum: ca.SX | None = None,
    momentum_rate: ca.SX | None = None,
) -> ca.SX:
    """omega_B' from Eq. (4), or from Euler's rigid-body equation with spinning rotors.

    I_B omega' = torque - [rigid] omega x (I_B omega) - omega x h - h', with h the rotors'
    angular momentum relative to the body (sum of J_r varpi_i n_i) and h' its rate with
    the body (sum of J_r U_i n_i, the reaction torque of the motors).

    Parameters
    ----------
    omega : casadi.SX
        Body rates (3), rad/s.
    torque : casadi.SX
        tau(alpha) w, the aerodynamic torque (3), N m.
    inertia : casadi.SX or tuple
        Principal moments (Ixx, Iyy, Izz), kg m^2.
    rigid : bool
        Include omega x (I_B omega) (False: Eq. (4) as printed).
    momentum, momentum_rate : casadi.SX, optional
        h and h' (3 each), N m s and N m; None: massless rotors / no reaction torque.

    Returns
    -------
    casadi.SX
        omega_B' (3), rad/s^2.
    """
    inertia = ca.vertcat(*[inertia[i] for i in range(3)])
    rhs = torque
    if rigid:
        rhs = rhs - ca.cross(omega, inertia * omega)
    if momentum is not None:
        rhs = rhs - ca.cross(omega, momentum)
    if momentum_rate is not None:
        rhs = rhs - momentum_rate
    return rhs / inertia


def controller_rates(
    x: ca.SX,
    R: ca.SX,
    u: ca.SX,
    F: ca.SX,
    tau: ca.SX,
    vehicle: Vehicle,
    design: str = "paper",
    rotor_inertia: float = 0.0,
) -> ca.SX:
    """Right-hand side of the controller model, Eqs. (1), (4), (6), (8), for a given W_R.

    Parameters
    ----------
    x : casadi.SX
        Controller-model state (16, layout of :data:`CONTROLLER_STATES`).
    R : casadi.SX
        W_R as an expression of the state (from the Euler angles, or from their sines
        and cosines when those are states too).
    u : casadi.SX
        U = varpi' (4).
    F, tau : casadi.SX
        Allocation matrices (Eqs. (3), (5)).
    vehicle : Vehicle
    design : str
        ``"paper"``: Eq. (4); ``"rigid"``: Euler's equation with omega x (I_B omega) and,
        when ``rotor_inertia`` > 0, the rotors' gyroscopic torque omega x h (the reaction
        torque h' is left out: it depends on U directly and would lower the relative
        degree of the attitude outputs to 2).
    rotor_inertia : float
        J_r of each rotor, kg m^2 (used by the rigid design only).

    Returns
    -------
    casadi.SX
        x' (16).
    """
    w = signed_square(x[12:16])
    if design == "paper":
        omega_dot = _rotational(tau, w, vehicle)
    else:
        h = None
        if rotor_inertia > 0:
            h = rotor_inertia * rotor_axes(F, vehicle.Kf) @ x[12:16]
        omega_dot = body_acceleration(x[9:12], tau @ w, vehicle.inertia, True, h)
    return ca.vertcat(
        x[9:12],  # Eq. (8): (phi, theta, psi)' = omega_B
        x[6:9],
        _translational(R, F, w, vehicle),
        omega_dot,
        u,
    )


@lru_cache(maxsize=16)
def build_model(vehicle: Vehicle = Vehicle()) -> Model:
    """Build the named CasADi functions of the model for one vehicle.

    The gait enters the dynamics only through F(alpha) and tau(alpha); the functions
    ``plant_ft`` and ``controller_model_ft`` take those two 3x4 matrices instead of
    alpha, so a simulation of a fixed gait evaluates no trigonometry of alpha.

    Parameters
    ----------
    vehicle : Vehicle
        Physical parameters (hashable; the result is cached per vehicle).

    Returns
    -------
    Model
    """
    alpha = ca.SX.sym("alpha", 4)
    u = ca.SX.sym("u", 4)
    # Structural zeros of Eqs. (3) and (5) kept: the generic F and tau have 8 entries each.
    F_alpha = ca.sparsify(thrust_matrix(alpha, vehicle))
    T_alpha = ca.sparsify(torque_matrix(alpha, vehicle))
    Fm = ca.SX.sym("F", F_alpha.sparsity())
    Tm = ca.SX.sym("tau", T_alpha.sparsity())

    F = ca.Function("F", [alpha], [F_alpha], ["alpha"], ["F"])
    tau = ca.Function("tau", [alpha], [T_alpha], ["alpha"], ["tau"])
    ang = ca.SX.sym("eta", 3)
    W_R = ca.Function(
        "W_R",
        [ang[0], ang[1], ang[2]],
        [rotation_zyx(ang[0], ang[1], ang[2])],
        ["phi", "theta", "psi"],
        ["R"],
    )

    # Plant, Eqs. (1)-(7).
    xp = ca.SX.sym("x", N_PLANT)
    vel = xp[3:6]
    R = ca.reshape(xp[6:15], 3, 3)
    omega, varpi = xp[15:18], xp[18:22]
    w = signed_square(varpi)
    xp_dot = ca.vertcat(
        vel,
        _translational(R, Fm, w, vehicle),
        ca.vec(R @ hat(omega)),
        _rotational(Tm, w, vehicle),
        u,
    )
    plant_ft = ca.Function("plant_ft", [xp, u, Fm, Tm], [xp_dot], ["x", "u", "F", "tau"], ["xdot"])
    plant = ca.Function(
        "plant",
        [xp, u, alpha],
        [plant_ft(xp, u, F_alpha, T_alpha)],
        ["x", "u", "alpha"],
        ["xdot"],
    )

    # Controller model, Eqs. (1)-(6) and (8).
    xc = ca.SX.sym("x", N_CTRL)
    eta = xc[0:3]
    xc_dot = controller_rates(xc, rotation_zyx(eta[0], eta[1], eta[2]), u, Fm, Tm, vehicle)
    controller_model_ft = ca.Function(
        "controller_model_ft", [xc, u, Fm, Tm], [xc_dot], ["x", "u", "F", "tau"], ["xdot"]
    )
    controller_model = ca.Function(
        "controller_model",
        [xc, u, alpha],
        [controller_model_ft(xc, u, F_alpha, T_alpha)],
        ["x", "u", "alpha"],
        ["xdot"],
    )

    xm = ca.vertcat(euler_zyx(R), xp[0:6], omega, varpi)
    measure = ca.Function("measure", [xp], [xm], ["x_plant"], ["x_ctrl"])
    return Model(vehicle, F, tau, W_R, plant, controller_model, measure, plant_ft, controller_model_ft)


def plant_state(
    varpi: tuple[float, ...],
    position: tuple[float, float, float] = (0.0, 0.0, 0.0),
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0),
    attitude: tuple[float, float, float] = (0.0, 0.0, 0.0),
    omega: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> list[float]:
    """Assemble a plant state vector.

    Parameters
    ----------
    varpi : tuple of 4 float
        Propeller speeds, rad/s.
    position, velocity : tuple of 3 float
        Inertial position (m) and velocity (m/s).
    attitude : tuple of 3 float
        (phi, theta, psi), rad, converted to W_R by Eq. (2).
    omega : tuple of 3 float
        Body rates, rad/s.

    Returns
    -------
    list of float
        The 22 entries of the plant layout.
    """
    # Numerically: the products of rotation_from_trig in its order, on libm's sine and
    # cosine (those CasADi calls), so the entries equal the CasADi-evaluated W_R bit for bit
    # (tests/test_model.py) at a hundredth of the cost of DM arithmetic, once per flight.
    phi, theta, psi = (float(a) for a in attitude)
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    columns = (  # vec(W_R): column-major
        (ct * cp, ct * sp, -st),
        (sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct),
        (cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct),
    )
    return [*position, *velocity, *(r for col in columns for r in col), *omega, *varpi]
