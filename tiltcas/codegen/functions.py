"""The named CasADi Functions that tiltcas generates as C.

The gait FL controller of Eqs. (13)-(15) (exported, and compiled for tests and
benchmarks) and the closed-loop RK4 chunk of the simulator (compiled backend), both
rebuilt with common-subexpression elimination (``{"cse": True}``). Their names become C
symbols.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

from tiltcas.errors import ParameterError
from tiltcas.model.dynamics import N_PLANT, build_model, trig_from_rotation
from tiltcas.model.feedback import build_feedback
from tiltcas.model.params import Vehicle, as_gait
from tiltcas.model.rk4 import rk4_chunk

__all__ = [
    "CONTROLLER_NAME",
    "MEASUREMENTS",
    "LAW_PARAM_NAMES",
    "with_cse",
    "controller_function",
    "law_symbol",
    "law_functions",
    "chunk_function",
]

#: C symbol of the exported controller.
CONTROLLER_NAME = "tiltcas_fl_control"
#: What the exported controller reads: ``"euler"`` the controller-model state (Euler
#: angles first, ``x[16]``); ``"rotation"`` the plant state of Eqs. (1)-(7) with W_R
#: (``xp[22]``), the formulation :class:`tiltcas.flight.simulator.Simulator` flies.
MEASUREMENTS = ("euler", "rotation")


def with_cse(fn: ca.Function, name: str | None = None) -> ca.Function:
    """The same SX Function rebuilt with common-subexpression elimination (``{"cse": True}``).

    Parameters
    ----------
    fn : casadi.Function
        An SX Function (input and output names are kept).
    name : str, optional
        New name (default: the same).

    Returns
    -------
    casadi.Function
    """
    if not fn.is_a("SXFunction"):
        raise ParameterError("fn", fn.name(), "an SX Function")
    ins = fn.sx_in()
    return ca.Function(name or fn.name(), ins, fn.call(ins), fn.name_in(), fn.name_out(), {"cse": True})


def controller_function(
    vehicle: Vehicle = Vehicle(), gait: Sequence[float] | None = None, measurement: str = "euler"
) -> ca.Function:
    """The gait FL controller to export, Eqs. (13)-(15), with CSE.

    Parameters
    ----------
    vehicle : Vehicle
        Physical parameters (baked into the code as constants).
    gait : sequence of 4 float, optional
        If given, alpha (rad) is baked in as constants (F(alpha), tau(alpha) of Eqs. (3),
        (5) folded) and the Function has no ``alpha`` input.
    measurement : {"euler", "rotation"}
        ``"euler"`` (default): the input is the controller-model state ``x[16]`` with the
        Euler angles (phi, theta, psi) first, and the law is ``fl_control``.
        ``"rotation"``: the input is the plant state ``xp[22]`` of Eqs. (1)-(7), with the
        rotation matrix W_R column-major (what an attitude estimator gives); the law reads
        the sines and cosines of the Euler angles off W_R algebraically
        (``fl_control_trig`` with :func:`tiltcas.model.dynamics.trig_from_rotation`, no sin/cos of
        the attitude) and psi = atan2(R21, R11) in (-pi, pi]: the formulation that
        :class:`tiltcas.flight.simulator.Simulator` flies (whose yaw additionally follows the
        integrated branch across +-pi; a caller near psi = +-pi keeps ``ref`` on the same
        branch).

    Returns
    -------
    casadi.Function
        ``tiltcas_fl_control(x[16], ref[16], alpha[4], gains[12]) -> (u[4], det_delta,
        cond_delta)`` (``xp[22]`` in place of ``x[16]`` for ``"rotation"``), or without
        ``alpha`` when ``gait`` is given.
    """
    if measurement not in MEASUREMENTS:
        raise ParameterError("measurement", measurement, f"one of {MEASUREMENTS}")
    law = build_feedback(vehicle)
    model = build_model(vehicle)
    ref, gains = ca.SX.sym("ref", 16), ca.SX.sym("gains", 12)
    alpha = ca.SX.sym("alpha", 4)
    g = alpha if gait is None else as_gait(gait)
    F, tau = model.F(g), model.tau(g)
    if measurement == "euler":
        x = ca.SX.sym("x", 16)
        # The alpha-input law is fl_control itself (F, tau substituted symbolically).
        outs = (
            law.control(x, ref, alpha, gains)[:3]
            if gait is None
            else law.control_ft(x, ref, F, tau, gains)[:3]
        )
    else:
        x = ca.SX.sym("xp", N_PLANT)
        trig = trig_from_rotation(ca.reshape(x[6:15], 3, 3))
        outs = law.control_trig(model.measure(x), trig, ref, F, tau, gains)[:3]
    ins, names = [x, ref, alpha, gains], ["x" if measurement == "euler" else "xp", "ref", "alpha", "gains"]
    if gait is not None:
        del ins[2], names[2]
    return ca.Function(
        CONTROLLER_NAME, ins, list(outs), names, ["u", "det_delta", "cond_delta"], {"cse": True}
    )


#: Name of the run-time parameter input of each sampled law's export (``p_law`` of
#: :meth:`tiltcas.model.laws.ControlLaw.params`): the integral gains, or INDI's filter.
LAW_PARAM_NAMES = {"integral": "ki", "indi": "indi_filter"}


def law_symbol(law: str) -> str:
    """Prefix of the C symbols of a sampled law's export: ``tiltcas_integral``, ``tiltcas_indi``."""
    if law not in LAW_PARAM_NAMES:
        raise ParameterError("law", law, "one of " + ", ".join(LAW_PARAM_NAMES))
    return f"tiltcas_{law}"


def law_functions(
    command: ca.Function,
    update: ca.Function,
    law: str,
    vehicle: Vehicle = Vehicle(),
    gait: Sequence[float] | None = None,
) -> tuple[ca.Function, ca.Function, ca.Function]:
    """A sampled gait law (integral or INDI) with the plant-state measurement, to export.

    ``command`` and ``update`` are the law's two Functions of its measurements,
    :meth:`tiltcas.flight.closed_loop.ExtendedLoop.law_step_functions` (built a layer above
    this one and handed in). They are composed here with the measurement an export reads,
    the formulation the simulator's sampled controller flies:

    * the plant state ``xp[22]`` of Eqs. (1)-(7) with W_R column-major: the controller-model
      state by :meth:`tiltcas.model.dynamics.Model.measure` (psi = atan2(R21, R11)) and the
      sines and cosines of the Euler angles off W_R (:func:`~tiltcas.model.dynamics.trig_from_rotation`);
    * INDI only, the accelerometer's specific force ``f_b[3]`` (body frame, m/s^2; (0, 0, g)
      at rest, level): the measured vertical acceleration is Z'' = (W_R f_b)_3 - g, the
      specific force rotated to the world frame plus gravity (the vehicle's g, baked in);
    * alpha an input, or baked in (F(alpha), tau(alpha) folded) as :func:`controller_function`.

    Parameters
    ----------
    command, update : casadi.Function
        ``law_command`` and ``law_update`` of ``law_step_functions``.
    law : {"integral", "indi"}
    vehicle : Vehicle
        Nominal parameters (the measurement's g, F and tau).
    gait : sequence of 4 float, optional
        Bake alpha in.

    Returns
    -------
    (casadi.Function, casadi.Function, casadi.Function)
        With CSE, named ``tiltcas_<law>_command``, ``tiltcas_<law>_update``,
        ``tiltcas_<law>_init``:

        * ``command(xp, [f_b,] s, ref, [alpha,] gains, p) -> (u[4], det_delta, cond_delta)``;
        * ``update(xp, [f_b,] s, ref, [alpha,] gains, p, u_held[4], u_applied[4], dt) -> s_next``;
        * ``init(xp[, f_b]) -> s0``: the law's states at the start of a flight, as the
          simulator starts them (integrators at 0; INDI's filters at rest on the first
          measurement, H y' = y', H Z'' = Z'', derivatives 0, U_f = 0).

        ``p`` is named ``ki`` (4, 1/s^4) or ``indi_filter`` (wc rad/s, zeta).
    """
    from tiltcas.model.dynamics import euler_rates

    symbol = law_symbol(law)
    indi = law == "indi"
    model = build_model(vehicle)
    n = command.nnz_in(command.index_in("s"))
    xp = ca.SX.sym("xp", N_PLANT)
    f_b = ca.SX.sym("f_b", 3)
    s, ref, gains = ca.SX.sym("s", n), ca.SX.sym("ref", 16), ca.SX.sym("gains", 12)
    alpha = ca.SX.sym("alpha", 4)
    p_name = LAW_PARAM_NAMES[law]
    p = ca.SX.sym(p_name, command.nnz_in(command.index_in("p_law")))
    u_held, u_applied, dt = ca.SX.sym("u_held", 4), ca.SX.sym("u_applied", 4), ca.SX.sym("dt")
    g = alpha if gait is None else as_gait(gait)
    F, tau = model.F(g), model.tau(g)
    R = ca.reshape(xp[6:15], 3, 3)
    xc, trig = model.measure(xp), trig_from_rotation(R)
    acc = ca.mtimes(R[2, :], f_b) - vehicle.g if indi else ca.SX(0)
    law_in = [xc, trig, acc, s, ref, F, tau, gains, p]
    ins = [xp, f_b, s, ref, alpha, gains, p]
    names = ["xp", "f_b", "s", "ref", "alpha", "gains", p_name]
    drop = ([] if indi else [1]) + ([4] if gait is not None else [])
    ins = [v for i, v in enumerate(ins) if i not in drop]
    names = [v for i, v in enumerate(names) if i not in drop]
    cse = {"cse": True}
    cmd = ca.Function(
        f"{symbol}_command", ins, list(command(*law_in)), names, ["u", "det_delta", "cond_delta"], cse
    )
    upd = ca.Function(
        f"{symbol}_update",
        [*ins, u_held, u_applied, dt],
        [update(*law_in, u_held, u_applied, dt)],
        [*names, "u_held", "u_applied", "dt"],
        ["s_next"],
        cse,
    )
    if indi:
        s0 = ca.vertcat(euler_rates(trig, xp[15:18]), ca.SX.zeros(3), acc, ca.SX.zeros(9))
        init = ca.Function(f"{symbol}_init", [xp, f_b], [s0], ["xp", "f_b"], ["s0"], cse)
    else:
        init = ca.Function(f"{symbol}_init", [xp], [ca.SX.zeros(n)], ["xp"], ["s0"], cse)
    return cmd, upd, init


def chunk_function(step: ca.Function, n_steps: int) -> ca.Function:
    """``n_steps`` RK4 steps as one Function, the loop to be generated in C.

    The formulation of :meth:`tiltcas.flight.simulator.Simulator.chunk_function` for one flight
    (:func:`tiltcas.model.rk4.rk4_chunk`), built on the CSE'd step.

    Parameters
    ----------
    step : casadi.Function
        ``rk4_step(z[24], alloc[16], gains[12], offset[4], dt) -> (z_next, sample[32])``.
    n_steps : int
        Steps per call (>= 1).

    Returns
    -------
    casadi.Function
        ``tiltcas_rk4_chunk_<n>(z, alloc, gains, offset, dt) -> (z_end[24], S[n x 32])``.
    """
    return rk4_chunk(with_cse(step, "tiltcas_rk4_step"), n_steps, "tiltcas_rk4_chunk")
