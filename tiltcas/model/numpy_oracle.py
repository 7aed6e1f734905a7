"""Hand-written NumPy implementation of the plant and the gait FL law.

This is what a user would write without CasADi: the derivatives of Eqs. (10)-(12)
worked out by hand, a NumPy right-hand side and ``scipy.integrate.solve_ivp``. It is
the baseline of the benchmarks, and because it is derived independently of the
CasADi code it doubles as a cross-check of :mod:`tiltcas.model.feedback` in the tests.

Hand derivation (controller model, Eq. (8): eta' = omega). With e3^T R(eta) =
(-s_theta, s_phi c_theta, c_phi c_theta), which does not depend on psi:

* y'' = (I_B^-1 tau w, -g + e3^T R F w / m);
* y''' = Delta U + Ma with
  Delta = [I_B^-1 tau; e3^T R F / m] diag(2 |varpi|) and
  Ma = (0, 0, 0, d(e3^T R)/dt F w / m), where
  d(e3^T R)/dt = (-c_theta q, c_phi c_theta p - s_phi s_theta q, -s_phi c_theta p - c_phi s_theta q).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from tiltcas.model.params import Gains, Vehicle

__all__ = ["allocation_matrices", "decoupling", "control", "closed_loop_rhs", "simulate_scipy"]


def allocation_matrices(alpha: np.ndarray, v: Vehicle) -> tuple[np.ndarray, np.ndarray]:
    """F(alpha) of Eq. (3) and tau(alpha) of Eq. (5) as NumPy arrays."""
    s, c = np.sin(alpha), np.cos(alpha)
    kf, lk, km = v.Kf, v.L * v.Kf, v.Km
    F = np.array(
        [
            [0.0, kf * s[1], 0.0, -kf * s[3]],
            [kf * s[0], 0.0, -kf * s[2], 0.0],
            [-kf * c[0], kf * c[1], -kf * c[2], kf * c[3]],
        ]
    )
    T = np.array(
        [
            [0.0, lk * c[1] - km * s[1], 0.0, -lk * c[3] + km * s[3]],
            [lk * c[0] + km * s[0], 0.0, -lk * c[2] - km * s[2], 0.0],
            [lk * s[0] - km * c[0], -lk * s[1] - km * c[1], lk * s[2] - km * c[2], -lk * s[3] - km * c[3]],
        ]
    )
    return F, T


def _e3R(phi: float, theta: float) -> np.ndarray:
    return np.array([-np.sin(theta), np.sin(phi) * np.cos(theta), np.cos(phi) * np.cos(theta)])


def decoupling(xc: np.ndarray, F: np.ndarray, T: np.ndarray, v: Vehicle) -> tuple[np.ndarray, np.ndarray]:
    """Delta and Ma of Eq. (12) at a controller-model state (hand-derived).

    Parameters
    ----------
    xc : ndarray (16,)
        Controller-model state (phi, theta, psi, X, Y, Z, vX, vY, vZ, p, q, r, varpi1..4).
    F, T : ndarray (3, 4)
        Allocation matrices.
    v : Vehicle

    Returns
    -------
    Delta : ndarray (4, 4)
    Ma : ndarray (4,)
    """
    phi, theta = xc[0], xc[1]
    p, q = xc[9], xc[10]
    varpi = xc[12:16]
    w = varpi * np.abs(varpi)
    inv_i = 1.0 / np.asarray(v.inertia)
    top = inv_i[:, None] * T
    bottom = _e3R(phi, theta) @ F / v.m
    delta = np.vstack([top, bottom]) * (2.0 * np.abs(varpi))[None, :]
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    de3R = np.array([-ct * q, cp * ct * p - sp * st * q, -sp * ct * p - cp * st * q])
    ma = np.array([0.0, 0.0, 0.0, de3R @ F @ w / v.m])
    return delta, ma


def control(xc: np.ndarray, F: np.ndarray, T: np.ndarray, gains: Gains, v: Vehicle) -> np.ndarray:
    """U of Eqs. (13)-(15) for the zero reference (hand-derived).

    Returns
    -------
    ndarray (4,)
    """
    varpi = xc[12:16]
    w = varpi * np.abs(varpi)
    y = np.array([xc[0], xc[1], xc[2], xc[5]])
    y1 = np.array([xc[9], xc[10], xc[11], xc[8]])
    inv_i = 1.0 / np.asarray(v.inertia)
    y2 = np.concatenate([inv_i * (T @ w), [-v.g + _e3R(xc[0], xc[1]) @ F @ w / v.m]])
    k1 = np.array([*gains.kp1, gains.kpz1])
    k2 = np.array([*gains.kp2, gains.kpz2])
    k3 = np.array([*gains.kp3, gains.kpz3])
    vcmd = -k1 * y2 - k2 * y1 - k3 * y
    delta, ma = decoupling(xc, F, T, v)
    return np.linalg.solve(delta, vcmd - ma)


def _measure(x: np.ndarray) -> np.ndarray:
    R = x[6:15].reshape(3, 3, order="F")
    phi = np.arctan2(R[2, 1], R[2, 2])
    theta = np.arctan2(-R[2, 0], np.hypot(R[2, 1], R[2, 2]))
    psi = np.arctan2(R[1, 0], R[0, 0])
    return np.concatenate([[phi, theta, psi], x[0:6], x[15:18], x[18:22]])


def closed_loop_rhs(
    t: float, x: np.ndarray, F: np.ndarray, T: np.ndarray, gains: Gains, v: Vehicle
) -> np.ndarray:
    """Right-hand side of the plant (Eqs. (1)-(7)) under the FL law, plant layout.

    Parameters
    ----------
    t : float
        Time (unused: zero reference).
    x : ndarray (22,)
        Plant state.
    F, T : ndarray (3, 4)
        Allocation matrices of the gait.
    gains : Gains
    v : Vehicle

    Returns
    -------
    ndarray (22,)
    """
    u = control(_measure(x), F, T, gains, v)
    R = x[6:15].reshape(3, 3, order="F")
    omega, varpi = x[15:18], x[18:22]
    w = varpi * np.abs(varpi)
    acc = np.array([0.0, 0.0, -v.g]) + R @ (F @ w) / v.m
    om_hat = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    rdot = (R @ om_hat).ravel(order="F")
    omdot = (T @ w) / np.asarray(v.inertia)
    return np.concatenate([x[3:6], acc, rdot, omdot, u])


def simulate_scipy(
    gait,
    x0: np.ndarray,
    duration: float,
    gains: Gains = Gains(),
    vehicle: Vehicle = Vehicle(),
    rtol: float = 1e-8,
    atol: float = 1e-8,
    t_eval: np.ndarray | None = None,
    method: str = "RK45",
):
    """Integrate the closed loop with ``scipy.integrate.solve_ivp`` (the baseline).

    Returns
    -------
    scipy.integrate OdeResult
    """
    F, T = allocation_matrices(np.asarray(gait, float), vehicle)
    return solve_ivp(
        closed_loop_rhs,
        (0.0, duration),
        np.asarray(x0, float),
        method=method,
        rtol=rtol,
        atol=atol,
        t_eval=t_eval,
        args=(F, T, gains, vehicle),
    )
