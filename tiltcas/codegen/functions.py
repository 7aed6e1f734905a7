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

__all__ = ["CONTROLLER_NAME", "MEASUREMENTS", "with_cse", "controller_function", "chunk_function"]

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
