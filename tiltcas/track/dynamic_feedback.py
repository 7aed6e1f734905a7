"""Feedback linearization with a moving gait: alpha(t) and alpha'(t) known to the law.

The law of :mod:`tiltcas.model.feedback` (Eqs. (9)-(15)) treats the gait as a constant. When
the tilt angles follow a schedule (:mod:`tiltcas.track.schedule`) or an outer loop, alpha is a
state of the controller model with a known rate: CasADi derives y''' along the model
augmented by ``alpha' = alpha_dot``,

    y''' = Delta(x, alpha) U + Ma(x, alpha) + Gamma(x, alpha) alpha',

where Delta is the decoupling matrix of Eq. (12) (unchanged: alpha' does not enter it)
and Gamma = d y'' / d alpha the new drift terms. y' does not depend on alpha and y'' does
not depend on alpha', so the relative degree stays (3, 3, 3, 3) and alpha'' is not
needed. The law is U = Delta^-1 (v - Ma - Gamma alpha') with the same PD of Eqs. (14),
(15) (Delta^-1 from its cofactors, :func:`adjugate_solve`); with alpha' = 0 it is the
fixed-gait law. Nothing here is transcribed: every term is derived from the builders of
:mod:`tiltcas.model.dynamics`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca

from tiltcas.errors import ParameterError
from tiltcas.model.dynamics import (
    N_CTRL,
    build_model,
    controller_rates,
    rotation_from_trig,
    rotation_zyx,
    thrust_matrix,
    torque_matrix,
    trig_rates,
)
from tiltcas.model.feedback import adjugate_solve, condition_number_1, output_indices
from tiltcas.model.params import Vehicle

__all__ = ["DynamicFeedbackLaw", "adjugate_solve", "build_dynamic_feedback", "pd_command"]


@dataclass(frozen=True)
class DynamicFeedbackLaw:
    """CasADi functions of the dynamic-gait FL law.

    Attributes
    ----------
    vehicle : Vehicle
    derivatives : casadi.Function
        ``dfl_derivatives(x, alpha, alpha_dot) -> (y, y1, y2, Delta, Ma, Gamma)``: y of
        Eq. (9), its first two derivatives, the decoupling matrix of Eq. (12), the drift at
        alpha' = 0 and Gamma = d y''' / d alpha'.
    ydddot : casadi.Function
        ``dfl_ydddot(x, u, alpha, alpha_dot) -> y3`` along the augmented controller model.
    control : casadi.Function
        ``dfl_control(x, ref, alpha, alpha_dot, gains) -> (u, det_delta, cond_delta, v)``.
    control_trig : casadi.Function
        ``dfl_control_trig(x, trig, ref, alpha, alpha_dot, gains)``: the same law derived
        with the sines and cosines of the Euler angles as extra states (the plant closed
        loop reads them off W_R without trigonometric calls).
    parts_trig : casadi.Function
        ``dfl_parts_trig(x, trig, alpha, alpha_dot) -> (y, y1, y2, Delta, drift)`` on the
        same states: drift = Ma + Gamma alpha', the U-free part of the third derivative
        (what the integral and INDI laws of :mod:`tiltcas.model.laws` take).
    """

    vehicle: Vehicle
    derivatives: ca.Function
    ydddot: ca.Function
    control: ca.Function
    control_trig: ca.Function
    parts_trig: ca.Function | None = None


def pd_command(y: ca.SX, y1: ca.SX, y2: ca.SX, ref: ca.SX, gains: ca.SX) -> ca.SX:
    """The PD command v = y_r''' + K1 (y_r'' - y'') + K2 (y_r' - y') + K3 (y_r - y), Eqs. (14), (15).

    ``ref`` is [y_r, y_r', y_r'', y_r'''] (16), ``gains`` the 12-vector of
    :meth:`tiltcas.model.params.Gains.as_vector`.
    """
    r0, r1, r2, r3 = ref[0:4], ref[4:8], ref[8:12], ref[12:16]
    k1 = ca.vertcat(gains[0:3], gains[9])
    k2 = ca.vertcat(gains[3:6], gains[10])
    k3 = ca.vertcat(gains[6:9], gains[11])
    return r3 + k1 * (r2 - y2) + k2 * (r1 - y1) + k3 * (r0 - y)


def _derive(xa: ca.SX, xa_dot: ca.SX, u: ca.SX, alpha_dot: ca.SX) -> tuple[ca.SX, ...]:
    y = ca.vertcat(*[xa[i] for i in output_indices])
    y1 = ca.jtimes(y, xa, xa_dot)
    y2 = ca.jtimes(y1, xa, xa_dot)
    for order, expr in ((1, y1), (2, y2)):
        if ca.depends_on(expr, ca.vertcat(u, alpha_dot)):
            raise RuntimeError(f"y derivative of order {order} depends on U or alpha': relative degree < 3")
    y3 = ca.jtimes(y2, xa, xa_dot)
    delta = ca.jacobian(y3, u)
    gamma = ca.jacobian(y3, alpha_dot)
    ma = ca.substitute(y3, ca.vertcat(u, alpha_dot), ca.DM.zeros(8))
    if ca.depends_on(ca.vertcat(delta, gamma), ca.vertcat(u, alpha_dot)):
        raise RuntimeError("y''' is not affine in U and alpha'")
    return y, y1, y2, y3, delta, ma, gamma


def _law(parts: tuple[ca.SX, ...], ref: ca.SX, alpha_dot: ca.SX, gains: ca.SX) -> list[ca.SX]:
    y, y1, y2, _, delta, ma, gamma = parts
    v = pd_command(y, y1, y2, ref, gains)
    u, det, inv = adjugate_solve(delta, v - ma - gamma @ alpha_dot)
    return [u, det, condition_number_1(delta, inv), v]


@lru_cache(maxsize=16)
def build_dynamic_feedback(
    vehicle: Vehicle = Vehicle(), design: str = "paper", rotor_inertia: float = 0.0
) -> DynamicFeedbackLaw:
    """Derive the dynamic-gait FL law for one vehicle and design model (cached).

    Parameters
    ----------
    vehicle : Vehicle
    design : str
        ``"paper"`` (default): the controller model of Eqs. (1)-(6), (8). ``"rigid"``:
        Euler's equation with omega x (I_B omega) and, when ``rotor_inertia`` > 0, the
        rotors' gyroscopic torque omega x h(alpha, varpi)
        (:func:`tiltcas.model.dynamics.controller_rates`; the reaction torque h' is left out, as
        in :func:`tiltcas.model.feedback.build_feedback`, since it depends on U). CasADi
        derives the law on that model with alpha a state of rate alpha'; if the relative
        degree were not (3, 3, 3, 3) the derivation raises.
    rotor_inertia : float
        Nominal J_r of each rotor, kg m^2 (rigid design only).

    Returns
    -------
    DynamicFeedbackLaw

    Raises
    ------
    ParameterError
        On an unknown design model or a negative rotor inertia.
    """
    if design not in ("paper", "rigid"):
        raise ParameterError("design", design, "'paper' or 'rigid'")
    if not rotor_inertia >= 0:
        raise ParameterError("rotor_inertia", rotor_inertia, "a rotor inertia >= 0, kg m^2")
    jr = float(rotor_inertia) if design == "rigid" else 0.0
    model = build_model(vehicle)
    x = ca.SX.sym("x", N_CTRL)
    u = ca.SX.sym("u", 4)
    alpha = ca.SX.sym("alpha", 4)
    alpha_dot = ca.SX.sym("alpha_dot", 4)
    ref = ca.SX.sym("ref", 16)
    gains = ca.SX.sym("gains", 12)

    xa = ca.vertcat(x, alpha)
    if design == "paper":
        x_dot = model.controller_model(x, u, alpha)
    else:
        R = rotation_zyx(x[0], x[1], x[2])
        F, T = thrust_matrix(alpha, vehicle), torque_matrix(alpha, vehicle)
        x_dot = controller_rates(x, R, u, F, T, vehicle, design, jr)
    xa_dot = ca.vertcat(x_dot, alpha_dot)
    parts = _derive(xa, xa_dot, u, alpha_dot)
    y, y1, y2, y3, delta, ma, gamma = parts
    derivatives = ca.Function(
        "dfl_derivatives",
        [x, alpha, alpha_dot],
        [y, y1, y2, delta, ma, gamma],
        ["x", "alpha", "alpha_dot"],
        ["y", "y1", "y2", "Delta", "Ma", "Gamma"],
    )
    ydddot = ca.Function(
        "dfl_ydddot", [x, u, alpha, alpha_dot], [y3], ["x", "u", "alpha", "alpha_dot"], ["y3"]
    )
    control = ca.Function(
        "dfl_control",
        [x, ref, alpha, alpha_dot, gains],
        _law(parts, ref, alpha_dot, gains),
        ["x", "ref", "alpha", "alpha_dot", "gains"],
        ["u", "det_delta", "cond_delta", "v"],
    )

    trig = ca.SX.sym("trig", 6)
    xt = ca.vertcat(x, trig, alpha)
    F, T = thrust_matrix(alpha, vehicle), torque_matrix(alpha, vehicle)
    xt_dot = ca.vertcat(
        controller_rates(x, rotation_from_trig(trig), u, F, T, vehicle, design, jr),
        trig_rates(trig, x[9:12]),
        alpha_dot,
    )
    parts_t = _derive(xt, xt_dot, u, alpha_dot)
    control_trig = ca.Function(
        "dfl_control_trig",
        [x, trig, ref, alpha, alpha_dot, gains],
        _law(parts_t, ref, alpha_dot, gains),
        ["x", "trig", "ref", "alpha", "alpha_dot", "gains"],
        ["u", "det_delta", "cond_delta", "v"],
    )
    y_t, y1_t, y2_t, _, delta_t, ma_t, gamma_t = parts_t
    parts_trig = ca.Function(
        "dfl_parts_trig",
        [x, trig, alpha, alpha_dot],
        [y_t, y1_t, y2_t, delta_t, ma_t + gamma_t @ alpha_dot],
        ["x", "trig", "alpha", "alpha_dot"],
        ["y", "y1", "y2", "Delta", "drift"],
    )
    return DynamicFeedbackLaw(vehicle, derivatives, ydddot, control, control_trig, parts_trig)
