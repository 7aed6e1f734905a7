"""Feedback linearization of attitude and altitude, Eqs. (9)-(15).

Everything here is *derived* by CasADi from the controller model of
:mod:`tiltcas.model.dynamics`; nothing of Eqs. (10)-(12) is transcribed. For the output
y = (phi, theta, psi, Z) of Eq. (9) and the controller-model dynamics
x' = f(x, alpha) + g U (Eqs. (1)-(6), (8)):

* y' = L_f y and y'' = L_f^2 y do not depend on U (relative degree three in each
  output, checked at build time);
* y''' = Delta(x, alpha) U + Ma(x, alpha) (Eq. (12)) with the decoupling matrix
  Delta = d y''' / d U and the drift Ma = y'''|_{U=0};
* the law U = Delta^-1 (v - Ma) (Eq. (13)) with the third-order PD of Eq. (14) for the
  attitude and its altitude counterpart (Eq. (15) as intended):
  v = y_r''' + K1 (y_r'' - y'') + K2 (y_r' - y') + K3 (y_r - y).

The reference is passed as the 16-vector ``ref = [y_r, y_r', y_r'', y_r''']`` (four
entries each, in the order of Eq. (9)); gains as the 12-vector of
:meth:`tiltcas.model.params.Gains.as_vector`.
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
    hat,
    rotation_from_trig,
    rotation_zyx,
    signed_square,
    trig_rates,
)
from tiltcas.model.params import Vehicle

__all__ = [
    "FeedbackLaw",
    "adjugate_solve",
    "build_feedback",
    "output_indices",
    "condition_number_1",
    "solve_decoupled",
]

#: Indices of y = (phi, theta, psi, Z) in the controller-model state.
output_indices: tuple[int, int, int, int] = (0, 1, 2, 5)


def condition_number_1(A: ca.SX, A_inv: ca.SX) -> ca.SX:
    """1-norm condition number ||A||_1 ||A^-1||_1 (largest absolute column sum).

    Parameters
    ----------
    A, A_inv : casadi.SX
        A square matrix and its inverse.

    Returns
    -------
    casadi.SX
        Scalar condition number (exact, not an estimate).
    """

    def norm1(M: ca.SX) -> ca.SX:
        return ca.mmax(ca.sum1(ca.fabs(M)))

    return norm1(A) * norm1(A_inv)


def adjugate_solve(delta: ca.SX, rhs: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Delta^-1 rhs, det(Delta) and Delta^-1 from the cofactors of Delta (4x4 symbolic).

    adj(Delta) (CasADi's ``adj``) gives the determinant by the Laplace expansion along
    the first row on the same cofactors, det = Delta[0, :] adj(Delta)[:, 0], and
    Delta^-1 = adj(Delta) / det; the solution is adj(Delta) rhs / det. Every law of tiltcas
    solves Delta this way (the paper's, the integral and incremental laws, the moving-gait
    law of :mod:`tiltcas.track.dynamic_feedback`). It replaces a symbolic QR
    (``casadi.solve``) with five right-hand sides and a separate ``det``: no square root
    (the QR takes 4), 20 divisions instead of 36 (4 for the solution, 16 for the inverse;
    CasADi folds the product with 1 / det into divisions) and a dependency chain an eighth
    as long (41 against 324 cycles, counted with Zen 3's latencies). A fixed-gait RK4 step
    solves Delta at each of its four stages: 2274 -> 2078 SX instructions, 127 -> 67
    divisions, 24 -> 8 square roots, the chain 1299 -> 337 cycles; CasADi's scalar C of a
    batch takes 16 % less CPU, the vectorised C 5 % less (its time is throughput, not
    latency), the virtual machine 4 %. A tracking step: 5448 -> 5252 instructions. It is
    as accurate as NumPy's pivoted LU on the decoupling matrices of the law, and more
    accurate than the QR it replaces
    (tests/test_schedule.py: relative error below cond_1(Delta) eps on random Delta of the
    law and on Delta made near singular, cond_1 up to 1e8; the QR reached 20 cond_1 eps).
    The expansion is invariant under row and column scaling up to rounding, so the units
    of the rows (attitude and altitude) do not matter.

    Parameters
    ----------
    delta : casadi.SX (4, 4)
    rhs : casadi.SX (4, k)

    Returns
    -------
    x, det, inverse : casadi.SX
        (4, k), scalar, (4, 4).
    """
    adj = ca.adj(delta)
    det = ca.dot(delta[0, :].T, adj[:, 0])
    inv_det = 1 / det
    return (adj @ rhs) * inv_det, det, adj * inv_det


def solve_decoupled(delta: ca.SX, rhs: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Delta^-1 rhs, det Delta and the 1-norm condition number, from Delta's cofactors.

    What every law needs of Delta (:func:`adjugate_solve`, :func:`condition_number_1`).
    """
    x, det, inv = adjugate_solve(delta, rhs)
    return x, det, condition_number_1(delta, inv)


@dataclass(frozen=True)
class FeedbackLaw:
    """CasADi functions of the gait feedback-linearization controller.

    Attributes
    ----------
    vehicle : Vehicle
        The parameters the law was derived for.
    outputs : casadi.Function
        ``fl_outputs(x, alpha) -> (y, y1, y2)``: y of Eq. (9) and its first two
        derivatives along the controller model (Eq. (10) is y2).
    decoupling : casadi.Function
        ``fl_decoupling(x, alpha) -> (Delta, Ma)`` of Eq. (12).
    ydddot : casadi.Function
        ``fl_ydddot(x, u, alpha) -> y3``, the third derivative along the controller model.
    control : casadi.Function
        ``fl_control(x, ref, alpha, gains) -> (u, det_delta, cond_delta, v)``:
        the law of Eqs. (13)-(15); ``v`` is the commanded third derivative.
    control_ft : casadi.Function
        ``fl_control_ft(x, ref, F, tau, gains)``: the same law with the allocation
        matrices F(alpha) (Eq. (3)) and tau(alpha) (Eq. (5)) as inputs.
    control_trig : casadi.Function
        ``fl_control_trig(x, trig, ref, F, tau, gains)``: the same law derived with
        trig = (sin phi, cos phi, sin theta, cos theta, sin psi, cos psi) as extra states
        of the controller model; equal to ``control_ft`` when trig is consistent with x.
    parts_trig : casadi.Function
        ``fl_parts_trig(x, trig, F, tau) -> (y, y1, y2, Delta, Ma)``: the pieces of the
        law on the same trig-extended derivation, for the laws beside the paper's
        (:mod:`tiltcas.model.laws`: the integral law adds an integral of the error to v,
        the incremental law replaces y2 and the drift by measurements).
    """

    vehicle: Vehicle
    outputs: ca.Function
    decoupling: ca.Function
    ydddot: ca.Function
    control: ca.Function
    control_ft: ca.Function
    control_trig: ca.Function
    parts_trig: ca.Function


def _lie(expr: ca.SX, x: ca.SX, xdot: ca.SX) -> ca.SX:
    """Time derivative of ``expr(x)`` along ``x' = xdot``."""
    return ca.jtimes(expr, x, xdot)


def _derive(x: ca.SX, xdot: ca.SX, u: ca.SX) -> tuple[ca.SX, ...]:
    """Output y of Eq. (9), its derivatives along ``x' = xdot``, Delta and Ma (Eq. (12))."""
    y = ca.vertcat(*[x[i] for i in output_indices])
    y1 = _lie(y, x, xdot)
    y2 = _lie(y1, x, xdot)
    for order, expr in ((1, y1), (2, y2)):
        if ca.depends_on(expr, u):
            raise RuntimeError(f"y derivative of order {order} depends on U: relative degree < 3")
    y3 = _lie(y2, x, xdot)
    delta = ca.jacobian(y3, u)
    ma = ca.substitute(y3, u, ca.DM.zeros(4))
    if ca.depends_on(delta, u):
        raise RuntimeError("the third derivative of y is not affine in U")
    return y, y1, y2, y3, delta, ma


def _law(y, y1, y2, delta, ma, ref: ca.SX, gains: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """U = Delta^-1 (v - Ma) with the PD of Eqs. (14), (15); det and cond of Delta."""
    r0, r1, r2, r3 = ref[0:4], ref[4:8], ref[8:12], ref[12:16]
    k1 = ca.vertcat(gains[0:3], gains[9])
    k2 = ca.vertcat(gains[3:6], gains[10])
    k3 = ca.vertcat(gains[6:9], gains[11])
    v = r3 + k1 * (r2 - y2) + k2 * (r1 - y1) + k3 * (r0 - y)  # Eqs. (14), (15)
    u, det, cond = solve_decoupled(delta, v - ma)  # from the cofactors of Delta
    return u, det, cond, v


@lru_cache(maxsize=16)
def build_feedback(
    vehicle: Vehicle = Vehicle(), drift: str = "derived", design: str = "paper", rotor_inertia: float = 0.0
) -> FeedbackLaw:
    """Derive the feedback-linearization law for one vehicle.

    Parameters
    ----------
    vehicle : Vehicle
        Physical parameters (the result is cached per vehicle and drift).
    drift : str
        ``"derived"`` (default): Ma as CasADi derives it along the controller model,
        Eq. (8), so that the third derivative of y equals v exactly on that model.
        ``"printed"``: the altitude drift as Eq. (12) prints it,
        [0 0 1] W_R hat(omega_B) F w / m (Eq. (7) kinematics; without the print's extra
        K_f, see errata), for sensitivity checks only: the command then no longer
        linearises the controller model exactly.
    design : str
        Design model the law is derived on: ``"paper"`` (default, Eqs. (1)-(6), (8)) or
        ``"rigid"`` (Euler's equation with omega x (I_B omega), and the rotors' gyroscopic
        torque when ``rotor_inertia`` > 0; :func:`tiltcas.model.dynamics.controller_rates`).
    rotor_inertia : float
        Nominal J_r of each rotor, kg m^2 (rigid design only).

    Returns
    -------
    FeedbackLaw

    Raises
    ------
    RuntimeError
        If an output derivative below the third depends on U (the relative degree
        is not (3, 3, 3, 3)); this would be a modelling error.
    """
    if drift not in ("derived", "printed"):
        raise ParameterError("drift", drift, "'derived' or 'printed'")
    if design not in ("paper", "rigid"):
        raise ParameterError("design", design, "'paper' or 'rigid'")
    if not rotor_inertia >= 0:
        raise ParameterError("rotor_inertia", rotor_inertia, "a rotor inertia >= 0, kg m^2")
    if design == "paper":
        rotor_inertia = 0.0  # the paper's design model has no rotor terms
    model = build_model(vehicle)
    x = ca.SX.sym("x", N_CTRL)
    u = ca.SX.sym("u", 4)
    alpha = ca.SX.sym("alpha", 4)
    Fm = ca.SX.sym("F", model.F.sparsity_out(0))  # structural zeros of Eq. (3)
    Tm = ca.SX.sym("tau", model.tau.sparsity_out(0))  # and of Eq. (5)
    ref = ca.SX.sym("ref", 16)
    gains = ca.SX.sym("gains", 12)
    # Derive on generic allocation matrices: the gait enters only through F and tau.
    if design == "paper":
        xdot = model.controller_model_ft(x, u, Fm, Tm)
    else:
        R_eta = rotation_zyx(x[0], x[1], x[2])
        xdot = controller_rates(x, R_eta, u, Fm, Tm, vehicle, design, rotor_inertia)
    y, y1, y2, y3, delta, ma = _derive(x, xdot, u)
    w = signed_square(x[12:16])

    def used_drift(ma_derived: ca.SX, R: ca.SX) -> ca.SX:
        if drift == "derived":
            return ma_derived
        printed = (R @ hat(x[9:12]) @ Fm @ w)[2] / vehicle.m  # Eq. (12) as printed, no extra K_f
        return ca.vertcat(ma_derived[0:3], printed)

    ma = used_drift(ma, rotation_zyx(x[0], x[1], x[2]))
    u_cmd, det, cond, v = _law(y, y1, y2, delta, ma, ref, gains)
    control_ft = ca.Function(
        "fl_control_ft",
        [x, ref, Fm, Tm, gains],
        [u_cmd, det, cond, v],
        ["x", "ref", "F", "tau", "gains"],
        ["u", "det_delta", "cond_delta", "v"],
    )

    # The same derivation with the sines and cosines of the Euler angles as extra states
    # (their rates by Eq. (8)): identical values, but a caller that has W_R can supply
    # them without trigonometric calls (tiltcas.model.dynamics.trig_from_rotation).
    trig = ca.SX.sym("trig", 6)
    xa = ca.vertcat(x, trig)
    xa_dot = ca.vertcat(
        controller_rates(x, rotation_from_trig(trig), u, Fm, Tm, vehicle, design, rotor_inertia),
        trig_rates(trig, x[9:12]),
    )
    ya, ya1, ya2, _, delta_a, ma_a = _derive(xa, xa_dot, u)
    ma_a = used_drift(ma_a, rotation_from_trig(trig))
    parts_trig = ca.Function(
        "fl_parts_trig",
        [x, trig, Fm, Tm],
        [ya, ya1, ya2, delta_a, ma_a],
        ["x", "trig", "F", "tau"],
        ["y", "y1", "y2", "Delta", "Ma"],
    )
    control_trig = ca.Function(
        "fl_control_trig",
        [x, trig, ref, Fm, Tm, gains],
        list(_law(ya, ya1, ya2, delta_a, ma_a, ref, gains)),
        ["x", "trig", "ref", "F", "tau", "gains"],
        ["u", "det_delta", "cond_delta", "v"],
    )

    # The same functions of alpha (Eqs. (3), (5) substituted).
    F_a, T_a = model.F(alpha), model.tau(alpha)

    def of_alpha(expr: ca.SX) -> ca.SX:
        return ca.substitute([expr], [Fm, Tm], [F_a, T_a])[0]

    outputs = ca.Function(
        "fl_outputs",
        [x, alpha],
        [of_alpha(y), of_alpha(y1), of_alpha(y2)],
        ["x", "alpha"],
        ["y", "y1", "y2"],
    )
    decoupling = ca.Function(
        "fl_decoupling",
        [x, alpha],
        [of_alpha(delta), of_alpha(ma)],
        ["x", "alpha"],
        ["Delta", "Ma"],
    )
    ydddot = ca.Function("fl_ydddot", [x, u, alpha], [of_alpha(y3)], ["x", "u", "alpha"], ["y3"])
    control = ca.Function(
        "fl_control",
        [x, ref, alpha, gains],
        control_ft(x, ref, F_a, T_a, gains),
        ["x", "ref", "alpha", "gains"],
        ["u", "det_delta", "cond_delta", "v"],
    )
    return FeedbackLaw(vehicle, outputs, decoupling, ydddot, control, control_ft, control_trig, parts_trig)
