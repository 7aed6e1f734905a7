"""The claims of Section 3.2 and 6.1: the paper's gains and the flights of Gaits 1 and 2.

:mod:`tiltcas.experiments.flight_history` flies both gaits and passes the flights here as
a :class:`FlightContext`; each function of :data:`CLAIMS` builds one claim from them.
Every explanation is built from the gain analysis (:func:`tiltcas.model.gains.analyse_gains`)
and the recorded flights.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltcas.flight.simulator import FlightResult
from tiltcas.model.gains import LoopAnalysis
from tiltcas.model.params import PAPER_INITIAL_SPEED, SimulationConfig
from tiltcas.report.claims import Claim, ClaimRegistry

__all__ = ["CLAIMS", "FlightContext", "GaitFlight", "summary"]

#: The claims of the flight_history stage.
CLAIMS = ClaimRegistry("flight_history")


@dataclass(frozen=True)
class GaitFlight:
    """One gait flown with the paper's gains and start, and the checks beside it.

    Attributes
    ----------
    name : str
        ``"Gait 1"`` or ``"Gait 2"``.
    gait : tuple of 4 float
    rk4, cvodes : FlightResult
        The flight with the fixed-step integrator and with CVODES.
    deviation : float
        Largest relative state deviation between the two up to ``t_compare``.
    t_compare : float
        End of the comparison, s (0.1 s before a failure).
    min_varpi_before : float
        Smallest |varpi_i| up to ``t_compare``, rad/s.
    diagnostic : FlightResult
        The same flight with the Hurwitz diagnostic attitude gains.
    diagnostic_gains : tuple of 3 float
        Their attitude gains (k1, k2, k3).
    printed : FlightResult
        The same flight with Eq. (12)'s drift as printed.
    acceleration : ndarray
        y''(0) of (phi, theta, psi, Z).
    amplitude : ndarray
        |y''(0)| / sqrt(2) of (phi, theta, psi), the predicted oscillation amplitude, rad.
    controller_model_late : ndarray
        Largest |phi|, |theta|, |psi| over the second half on the design model, rad.
    """

    name: str
    gait: tuple[float, float, float, float]
    rk4: FlightResult
    cvodes: FlightResult
    deviation: float
    t_compare: float
    min_varpi_before: float
    diagnostic: FlightResult
    diagnostic_gains: tuple[float, float, float]
    printed: FlightResult
    acceleration: np.ndarray
    amplitude: np.ndarray
    controller_model_late: np.ndarray


@dataclass(frozen=True)
class FlightContext:
    """The gain analysis of the paper's gains and the flights of both gaits."""

    loops: dict[str, LoopAnalysis]
    flights: tuple[GaitFlight, ...]
    config: SimulationConfig
    varpi_min: float


def summary(r: FlightResult) -> str:
    """``stable`` or ``unstable: cause at t = ... s (detail)``."""
    v = r.verdict
    if v.stable:
        return "stable"
    return f"unstable: {v.cause} at t = {v.t_fail:.2f} s ({v.detail})"


def _poles(a: LoopAnalysis, digits: int = 2) -> str:
    return ", ".join(f"{p.real:+.{digits}f}{p.imag:+.{digits}f}j" for p in a.poles)


def _routh(a: LoopAnalysis) -> str:
    """Why the Routh-Hurwitz verdict of s^3 + k1 s^2 + k2 s + k3 is what it is."""
    k1, k2, k3 = a.gains
    rel = "=" if k1 * k2 == k3 else (">" if k1 * k2 > k3 else "<")
    return f"k1 k2 = {k1 * k2:g} {rel} k3 = {k3:g}"


@CLAIMS.register
def paper_gains_stabilise(ctx: FlightContext) -> Claim:
    """Section 3.2: the third-order PD controllers with the paper's gains stabilise the outputs."""
    att, alt = ctx.loops["phi"], ctx.loops["Z"]
    ok = att.verdict == "hurwitz"
    what = {
        "marginal": "puts two poles on the imaginary axis: the attitude errors are only marginally "
        "stable, never asymptotically",
        "unstable": "puts poles in the right half-plane: the attitude errors grow",
    }.get(att.verdict, "")
    return Claim(
        claim="The third-order PD controllers of Eqs. (14)-(15) with the Section 3.2 gains stabilise "
        "the linearised outputs",
        source="Section 3.2",
        ours=f"attitude loops {att.verdict} (poles {_poles(att)}); altitude loop {alt.verdict}",
        config="Routh-Hurwitz on s^3 + k1 s^2 + k2 s + k3",
        verdict="reproduced" if ok else "differs",
        reason="" if ok else f"{_routh(att)} {what}.",
        summary=f"attitude loops {att.verdict} ({_routh(att)}), altitude loop {alt.verdict}",
    )


def _stable_reason(ctx: FlightContext, f: GaitFlight) -> str:
    att = ctx.loops["phi"]
    acc, amp, cm = f.acceleration, f.amplitude, f.controller_model_late
    if att.verdict == "hurwitz":
        cause = f"the attitude loops are Hurwitz (poles {_poles(att)}), so the failure is the plant's"
    else:
        w = max(abs(p.imag) for p in att.poles)
        cause = (
            f"Genuine disagreement explained by the gains: with attitude gains {att.gains} the attitude "
            f"error loops are {att.verdict} ({_routh(att)}, poles {_poles(att)}). The tilted rotors at "
            f"equal |varpi| = {PAPER_INITIAL_SPEED:g} rad/s give a nonzero initial angular acceleration "
            f"({acc[0]:.2f}, {acc[1]:.2f}, {acc[2]:.2f}) rad/s^2, which the loops turn into an undamped "
            f"{w:.3g} rad/s oscillation of predicted amplitude ({amp[0]:.2f}, {amp[1]:.2f}, {amp[2]:.2f}) "
            f"rad; on the design model (Eq. (8)) the simulated amplitudes are ({cm[0]:.2f}, {cm[1]:.2f}, "
            f"{cm[2]:.2f}) rad, and on the plant (Eq. (7)) the Euler-rate approximation couples the axes "
            "at such angles"
        )
    return f"{cause}. With Hurwitz attitude gains {f.diagnostic_gains} the flight is {summary(f.diagnostic)}."


def _stable(index: int):
    def claim(ctx: FlightContext) -> Claim | None:
        if index >= len(ctx.flights):
            return None
        f = ctx.flights[index]
        r, ref = f.rk4, f.cvodes
        return Claim(
            claim=f"{f.name} {f.gait} is stable (attitude and altitude regulated to zero)",
            source="Section 6.1, Figs. 14-19",
            ours=summary(r),
            config=f"paper gains and start, RK4 dt = {ctx.config.dt:g} s, {ctx.config.duration:g} s; "
            f"CVODES: {ref.verdict.label} ({ref.verdict.cause}), max rel. deviation from RK4 "
            f"{f.deviation:.1e} up to t = {f.t_compare:.2f} s",
            verdict="reproduced" if r.stable else "differs",
            reason="" if r.stable else _stable_reason(ctx, f),
            summary="stable"
            if r.stable
            else f"{r.verdict.cause} at t = {r.verdict.t_fail:.2f} s (CVODES: {ref.verdict.cause}); "
            f"attitude loops {ctx.loops['phi'].verdict}, predicted oscillation up to "
            f"{f.amplitude.max():.2f} rad",
        )

    claim.__name__ = f"gait{index + 1}_stable"
    claim.__doc__ = f"Section 6.1: Gait {index + 1} is stable."
    return claim


def _speeds(index: int):
    def claim(ctx: FlightContext) -> Claim | None:
        if index >= len(ctx.flights):
            return None
        f = ctx.flights[index]
        r = f.rk4
        touched = bool(np.any(r.min_abs_varpi <= ctx.varpi_min) or r.sign_change)
        return Claim(
            claim=f"{f.name}: no propeller speed touches 0",
            source="Section 6.1",
            ours=f"min |varpi_i| = {r.min_abs_varpi.min():.1f} rad/s, sign change: {r.sign_change}"
            + ("" if r.stable else f" (up to t = {r.t[-1]:.2f} s)"),
            config=f"paper gains and start, RK4 dt = {ctx.config.dt:g} s",
            verdict="differs" if touched else "reproduced",
            reason=(
                ""
                if not touched
                else f"The speeds stay above {f.min_varpi_before:.0f} rad/s in magnitude until "
                f"t = {f.t_compare:.2f} s; the sign change comes with the failure itself "
                f"({r.verdict.cause} at t = {r.verdict.t_fail:.2f} s)."
                if not r.stable
                else f"A stable flight with min |varpi_i| = {r.min_abs_varpi.min():.1f} rad/s "
                f"(threshold {ctx.varpi_min:g} rad/s), sign change: {r.sign_change}."
            ),
            summary=(
                f"|varpi_i| >= {f.min_varpi_before:.0f} rad/s until t = {f.t_compare:.2f} s, then the failure"
                if touched
                else f"min |varpi_i| = {r.min_abs_varpi.min():.1f} rad/s"
            ),
        )

    claim.__name__ = f"gait{index + 1}_speeds_nonzero"
    claim.__doc__ = f"Section 6.1: no propeller speed of Gait {index + 1} touches 0."
    return claim


for _i in range(2):
    CLAIMS.register(_stable(_i))
    CLAIMS.register(_speeds(_i))
