"""Position through the gait: an outer loop that moves the tilts to translate a level body.

While the FL (:mod:`tiltcas.track.dynamic_feedback`) holds phi = theta = psi = 0 and the
altitude, the propeller speeds are those of the level hover trim of the current gait
(:mod:`tiltcas.conditions.trim`): tau(alpha) w = 0 and [0 0 1] F(alpha) w = m g, so the horizontal
acceleration is a function of the gait alone,

    (X'', Y'') = Rz(psi) a(alpha),   a(alpha) = [F(alpha) w_trim(alpha)]_xy / m   (Eqs. (1), (3)).

The gait moves on the two-parameter pattern alpha = c + B theta: theta_x tilts rotors 2
and 4 (the x force of Eq. (3)), theta_y rotors 1 and 3 (the y force), each rotor by one
parameter, so |alpha_i'| <= r is |theta'| <= r. Position has relative degree three in
theta': p''' = Rz J(theta) theta' with J = da/dtheta (CasADi derives it), and the outer
loop is the third-order PD of Eq. (14) on the slow gait dynamics,

    nu = p_r''' + k1 (p_r'' - p'') + k2 (p_r' - p') + k3 (p_r - p),

realised by the small QP  min |J theta' - Rz^T nu|^2 + eps |theta'|^2  subject to the
tilt-rate bound |theta'| <= r and the admissible box |theta| <= theta_max, the latter as
theta' in [k_b (-theta_max - theta), k_b (theta_max - theta)] (the box is invariant). The
QP has two variables and box constraints only; :func:`box_qp_2` solves it exactly in
closed form (interior optimum or the best of the four edges), as one CasADi expression,
so the loop compiles with the flight. It is checked against OSQP in the tests.

The trim w(alpha) is solved by Cramer's rule (:func:`trim_solve`) and J is derived at the
gait alpha itself (:func:`build_trim_acceleration`), so inside a flight the loop shares
F(alpha) with the law: a third of the instructions of a tracking step went to a symbolic
QR and its Jacobian before (7229 -> 5448 instructions per RK4 step; 6141 -> 4112 with CSE).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.model.dynamics import thrust_matrix, torque_matrix
from tiltcas.model.params import Vehicle, as_gait, check_positive, check_vector

__all__ = [
    "TILT_PATTERN",
    "GaitRegion",
    "PositionGains",
    "gait_of",
    "box_qp_2",
    "build_gait_acceleration",
    "outer_law",
    "build_trim_acceleration",
    "trim_solve",
]

#: B of alpha = c + B theta: columns theta_x (rotors 2, 4) and theta_y (rotors 1, 3).
TILT_PATTERN: np.ndarray = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])


@dataclass(frozen=True)
class GaitRegion:
    """The admissible box of gaits {c + B theta : |theta_j| <= tilt_max}.

    Attributes
    ----------
    center : tuple of 4 float
        The gait c at theta = 0, rad (default the untilted gait).
    tilt_max : float
        Half-width of the box in theta, rad (> 0).
    """

    center: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    tilt_max: float = 0.3

    def __post_init__(self) -> None:
        c = as_gait(self.center, "center")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "tilt_max", check_positive("tilt_max", self.tilt_max))
        if max(abs(v) for v in c) + self.tilt_max >= math.pi / 2:
            raise ParameterError(
                "tilt_max", self.tilt_max, f"a box inside (-pi/2, pi/2) around the center {c}"
            )


@dataclass(frozen=True)
class PositionGains:
    """Gains and bounds of the outer position loop.

    Attributes
    ----------
    k : tuple of 3 float
        (k1, k2, k3) of nu, 1/s, 1/s^2, 1/s^3 (Hurwitz: default (s + 1.5)^3).
    rate_max : float
        Tilt-rate bound r on every alpha_i', rad/s (a servo's speed; default 2).
    barrier : float
        k_b of the box constraint, 1/s.
    eps : float
        Weight of |theta'|^2 in the QP, (m/s^3)^2 / (rad/s)^2.
    """

    k: tuple[float, float, float] = (4.5, 6.75, 3.375)
    rate_max: float = 2.0
    barrier: float = 10.0
    eps: float = 1e-4

    def __post_init__(self) -> None:
        object.__setattr__(self, "k", check_vector("k", self.k, 3))
        object.__setattr__(self, "rate_max", check_positive("tilt_rate_max", self.rate_max))
        object.__setattr__(self, "barrier", check_positive("barrier", self.barrier))
        object.__setattr__(self, "eps", check_positive("eps", self.eps))

    def as_vector(self) -> np.ndarray:
        """[k1, k2, k3, rate_max, barrier, eps]."""
        return np.array([*self.k, self.rate_max, self.barrier, self.eps])


def gait_of(theta: np.ndarray, center) -> np.ndarray:
    """The gait alpha = c + B theta for numeric theta (..., 2)."""
    return np.asarray(center, float) + np.asarray(theta, float) @ TILT_PATTERN.T


def box_qp_2(H: ca.SX, g: ca.SX, lo: ca.SX, hi: ca.SX) -> ca.SX:
    """Exact solution of min 1/2 x^T H x + g^T x subject to lo <= x <= hi, x in R^2, H > 0.

    The unconstrained minimiser x_u if it is feasible. Otherwise some bound that x_u
    violates is active at the optimum (if none were, the optimum would also solve the
    problem without the violated bounds, whose minimiser is x_u, which violates them), so
    the optimum lies on the edge x_0 = clip(x_u0) or on the edge x_1 = clip(x_u1) (the
    bound x_u violates in that coordinate, or x_u itself); on each edge the
    one-dimensional problem is solved by clipping, and the better of the two edge
    solutions (both feasible) is the optimum. Two edges instead of all four: the same
    optimum (bit for bit on 200,000 random problems), 90 operations instead of 146 at
    each stage of a tracking RK4 step.

    Returns
    -------
    casadi.SX (2,)
    """

    def cost(x: ca.SX) -> ca.SX:
        return 0.5 * ca.dot(x, H @ x) + ca.dot(g, x)

    det = H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0]
    xu = ca.vertcat(-(H[1, 1] * g[0] - H[0, 1] * g[1]) / det, -(H[0, 0] * g[1] - H[1, 0] * g[0]) / det)
    feasible = ca.logic_and(
        ca.logic_and(xu[0] >= lo[0], xu[0] <= hi[0]), ca.logic_and(xu[1] >= lo[1], xu[1] <= hi[1])
    )

    def clip(v: ca.SX, a: ca.SX, b: ca.SX) -> ca.SX:
        return ca.fmin(ca.fmax(v, a), b)

    b0, b1 = clip(xu[0], lo[0], hi[0]), clip(xu[1], lo[1], hi[1])
    e0 = ca.vertcat(b0, clip(-(g[1] + H[1, 0] * b0) / H[1, 1], lo[1], hi[1]))  # x0 on its edge
    e1 = ca.vertcat(clip(-(g[0] + H[0, 1] * b1) / H[0, 0], lo[0], hi[0]), b1)  # x1 on its edge
    return ca.if_else(feasible, xu, ca.if_else(cost(e1) < cost(e0), e1, e0))


def trim_solve(M: ca.SX, weight: float) -> ca.SX:
    """The solution w of M w = (0, 0, 0, weight) for a symbolic 4x4 M, by Cramer's rule.

    w = weight adj(M)[:, 3] / det(M), with det(M) expanded along the last row on the
    same four cofactors: about 60 operations, against several hundred for the symbolic
    QR of ``casadi.solve``, whose Jacobian (which the outer loop needs) costs three
    times as much again. Checked against NumPy's pivoted LU (the Jacobian of a, relative
    error): on the default box (c = 0, |theta| <= 0.3, cond(M) <= 34) the cofactors give
    9e-16 and the QR 2e-13; at gaits with cond(M) up to 2.5e4, 2e-13 and 3e-10.

    Parameters
    ----------
    M : casadi.SX (4, 4)
        [tau(alpha); [0 0 1] F(alpha)] of Eqs. (3), (5).
    weight : float
        m g, N.

    Returns
    -------
    casadi.SX (4,)
    """
    c = ca.adj(M)[:, 3]
    return weight * c / ca.dot(M[3, :].T, c)


@lru_cache(maxsize=16)
def build_trim_acceleration(vehicle: Vehicle = Vehicle()) -> ca.Function:
    """``trim_acceleration(alpha) -> (a, J, w)``: the level hover trim of the gait ``alpha``.

    a (2) = [F(alpha) w]_xy / m with w the trim of :mod:`tiltcas.conditions.trim` (tau w = 0,
    [0 0 1] F w = m g at level attitude, Eqs. (3), (5)); J (2x2) is da/dtheta along the
    pattern alpha = c + B theta, derived by CasADi (``jtimes`` along the columns of B).
    Taking the gait itself (not theta and c), a closed loop that integrates alpha
    shares F(alpha), and the sines and cosines of alpha, with the law.
    """
    alpha = ca.SX.sym("alpha", 4)
    F, T = thrust_matrix(alpha, vehicle), torque_matrix(alpha, vehicle)
    M = ca.vertcat(T, F[2, :])
    w = trim_solve(M, vehicle.m * vehicle.g)
    a = (F[0:2, :] @ w) / vehicle.m
    return ca.Function(
        "trim_acceleration",
        [alpha],
        [a, ca.jtimes(a, alpha, ca.DM(TILT_PATTERN)), w],
        ["alpha"],
        ["a", "J", "w"],
    )


@lru_cache(maxsize=16)
def build_gait_acceleration(vehicle: Vehicle = Vehicle()) -> ca.Function:
    """``gait_acceleration(theta, center) -> (a, J, w)`` at the level hover trim.

    a (2) = [F(alpha) w]_xy / m with w the trim of :mod:`tiltcas.conditions.trim` (tau w = 0,
    [0 0 1] F w = m g at level attitude), J = da/dtheta (2x2, derived by CasADi), w (4).
    """
    theta = ca.SX.sym("theta", 2)
    center = ca.SX.sym("center", 4)
    alpha = center + ca.DM(TILT_PATTERN) @ theta
    a, _, w = build_trim_acceleration(vehicle)(alpha)
    return ca.Function(
        "gait_acceleration",
        [theta, center],
        [a, ca.jacobian(a, theta), w],
        ["theta", "center"],
        ["a", "J", "w"],
    )


def outer_law(
    vehicle: Vehicle,
    p: ca.SX,
    v: ca.SX,
    acc: ca.SX,
    psi: ca.SX,
    theta: ca.SX,
    pref: tuple[ca.SX, ca.SX, ca.SX, ca.SX],
    center: ca.SX,
    tilt_max: ca.SX,
    pgains: ca.SX,
    yaw_trig: tuple[ca.SX, ca.SX] | None = None,
    alpha: ca.SX | None = None,
) -> tuple[ca.SX, ca.SX]:
    """The rate theta' of the outer loop (the QP of the module docstring) and the commanded nu.

    Parameters
    ----------
    vehicle : Vehicle
    p, v, acc : casadi.SX (2,)
        Horizontal position, velocity and acceleration (inertial), m, m/s, m/s^2.
    psi : casadi.SX
        Yaw, rad.
    theta : casadi.SX (2,)
        Current gait parameters.
    pref : 4 casadi.SX (2,)
        p_r, p_r', p_r'', p_r''' (horizontal).
    center : casadi.SX (4,)
    tilt_max : casadi.SX
    pgains : casadi.SX (6,)
        :meth:`PositionGains.as_vector`.
    yaw_trig : (sin psi, cos psi), optional
        If known (a closed loop reads them off W_R, :func:`tiltcas.model.dynamics.trig_from_rotation`),
        used in place of ``sin(psi)``, ``cos(psi)`` (then ``psi`` is not read).
    alpha : casadi.SX (4,), optional
        The gait c + B theta if the caller has it (a closed loop integrates alpha): J is
        then evaluated at it, sharing F(alpha) with the law (equal on the pattern).

    Returns
    -------
    theta_dot, nu : casadi.SX (2,)
    """
    k1, k2, k3, rate, kb, eps = (pgains[i] for i in range(6))
    nu = pref[3] + k1 * (pref[2] - acc) + k2 * (pref[1] - v) + k3 * (pref[0] - p)
    s, c = yaw_trig if yaw_trig is not None else (ca.sin(psi), ca.cos(psi))
    nu_b = ca.vertcat(c * nu[0] + s * nu[1], -s * nu[0] + c * nu[1])  # Rz(psi)^T nu
    if alpha is None:
        alpha = center + ca.DM(TILT_PATTERN) @ theta
    _, J, _ = build_trim_acceleration(vehicle)(alpha)
    H = J.T @ J + eps * ca.DM.eye(2)
    g = -J.T @ nu_b
    lo = ca.fmax(-rate, kb * (-tilt_max - theta))
    hi = ca.fmin(rate, kb * (tilt_max - theta))
    return box_qp_2(H, g, lo, hi), nu
