"""The claims of Section 6.3: the eight-input controller against the gait FL.

:mod:`tiltcas.experiments.overactuated` flies the comparison and passes the flights here
as an :class:`OAContext`; each function of :data:`CLAIMS` builds one claim from the
flights' metrics. Each claim is checked from two starts, the paper's (|varpi| = 300 rad/s,
zero tilt, level) and a perturbed attitude; they are sub-rows of one claim whose verdict
is the paper start's (:mod:`tiltcas.report.claims`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltcas.model.gains import analyse_loop
from tiltcas.model.params import Gains
from tiltcas.overactuated.compare import Run
from tiltcas.overactuated.config import AllocationLimits, OAGains
from tiltcas.report.claims import Claim, ClaimRegistry, Configuration

__all__ = ["CLAIMS", "OAContext", "FAST_TILT_RATE", "fmt"]

#: The claims of the overactuated stage.
CLAIMS = ClaimRegistry("overactuated")

#: A tilt rate above this is "over-rapid": the tilt-rate limit of the bounded
#: allocation and the NMPC (a fast hobby servo turns about 5-10 rad/s), rad/s.
FAST_TILT_RATE: float = AllocationLimits().alpha_rate_max

#: Starts of the comparison, the paper's first.
STARTS: tuple[str, ...] = ("paper", "perturbed")


@dataclass(frozen=True)
class OAContext:
    """The flights of the comparison (both integrators) and their duration, s."""

    runs: list[Run]
    duration: float

    def get(self, controller: str, start: str, integrator: str = "rk4") -> Run | None:
        """The flight of a controller from a start with an integrator, if flown."""
        return next(
            (
                r
                for r in self.runs
                if (r.controller, r.start, r.integrator) == (controller, start, integrator)
            ),
            None,
        )


def fmt(v, digits: int = 3) -> str:
    """A metric for a table: ``-`` for None, ``digits`` significant digits for a float."""
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def _pole(p: complex) -> str:
    """e.g. ``-1.25+-0.72j`` (parts below 1e-9 of the modulus shown as 0)."""
    tiny = 1e-9 * max(abs(p), 1.0)
    re = 0.0 if abs(p.real) < tiny else p.real
    return f"{re:.3g}" + ("" if abs(p.imag) < tiny else f"+-{abs(p.imag):.2g}j")


def _dominant(k: tuple[float, float, float]) -> complex:
    """The slowest pole (largest real part) of s^3 + k1 s^2 + k2 s + k3 (:func:`analyse_loop`)."""
    return max(analyse_loop("", *k).poles, key=lambda p: (p.real, abs(p.imag)))


def _loops_text() -> str:
    """The loops behind the speed comparison, poles from :func:`tiltcas.model.gains.analyse_loop`."""
    g, gait = OAGains(), Gains().loops()
    att, alt = analyse_loop("phi", *gait["phi"]), analyse_loop("Z", *gait["Z"])
    authors = [analyse_loop(n, *k) for n, k in (("position", g.position), ("attitude", g.attitude))]
    verdicts = "/".join(sorted({a.verdict for a in authors}))
    return (
        f"the authors' loops are {verdicts} with dominant poles {_pole(_dominant(g.position))} "
        f"(position) and {_pole(_dominant(g.attitude))} (attitude); the gait gains give {att.verdict} "
        f"attitude loops (poles {', '.join(_pole(p) for p in att.poles if p.imag >= 0)}) and a "
        f"{alt.verdict} altitude loop whose dominant pair is {_pole(_dominant(gait['Z']))}"
    )


def _worst(m) -> dict[str, float]:
    return {k: max(m.overshoot[k], m.excursion[k]) for k in ("phi", "theta", "psi", "Z")}


def _compare(oa: Run, gr: Run, gait: str, duration: float) -> tuple[str, bool, str]:
    """One comparison: its sentence, whether it is faster with less overshoot, and its kind."""
    mo, mg = oa.metrics, gr.metrics
    so, sg = mo.settling_time["all"], mg.settling_time["all"]
    wo, wg = _worst(mo), _worst(mg)
    ok = so is not None and (sg is None or so < sg) and all(wo[k] <= wg[k] + 1e-12 for k in wo)
    cause = "" if mg.cause is None else ", " + mg.cause
    if so is not None and sg is None:
        kind = "unsettled"
        speed = (
            f"the over-actuated FL settles (5% band) in {fmt(so)} s where the gait controller "
            f"does not settle ({mg.verdict}{cause})"
        )
    elif so is None and sg is None:
        kind = "neither"
        speed = (
            f"neither settles (5% band) within the {duration:g} s flight (over-actuated FL: "
            f"{mo.verdict}; gait controller: {mg.verdict}{cause})"
        )
    elif so is None:
        kind = "slower"
        speed = (
            f"the over-actuated FL does not settle within the {duration:g} s flight "
            f"({mo.verdict}), the gait controller settles in {fmt(sg)} s"
        )
    else:
        kind = "both"
        speed = f"settling (5% band) {fmt(so)} s vs {fmt(sg)} s ({mg.verdict}{cause})"
    text = (
        f"vs {gait}: {speed}; worst overshoot/excursion attitude "
        f"{max(list(wo.values())[:3]):.2g} vs {max(list(wg.values())[:3]):.2g} rad, "
        f"Z {wo['Z']:.2g} vs {wg['Z']:.2g} m"
    )
    return text, ok, kind


def _speed_row(ctx: OAContext, start: str) -> Configuration | None:
    oa = ctx.get("oafl", start)
    pairs = [(g, ctx.get(g, start)) for g in ("gait1", "gait2")]
    pairs = [(g, r) for g, r in pairs if r is not None]
    if oa is None or not pairs:
        return None
    done = [_compare(oa, r, g, ctx.duration) for g, r in pairs]
    ok = all(d[1] for d in done)
    n = len(done)
    unsettled, neither = sum(d[2] == "unsettled" for d in done), sum(d[2] == "neither" for d in done)
    gg = ctx.get("oafl_attalt_gait_gains", start, "cvodes") or ctx.get(
        "oafl_attalt_gait_gains", "perturbed", "cvodes"
    )
    why = (
        "The speed comes from the gains, not from the four extra inputs: " + _loops_text() + "; the "
        "eight-input FL on the gait outputs with the gait gains "
        + (f"is {gg.metrics.verdict} ({gg.metrics.cause}) like the gait FL." if gg else "was not flown.")
    )
    if neither:
        what = "any" if neither == n else f"{neither} of {n}"
        why = (
            f"No settling time to compare in {what} comparison: neither controller settles within the "
            f"{ctx.duration:g} s flight, so 'faster' is not shown. " + why
        )
    if unsettled:
        what = "every" if unsettled == n else f"{unsettled} of {n}"
        why = (
            f"'Faster' in {what} comparison means only that the over-actuated FL settles within "
            f"{ctx.duration:g} s where the gait controller does not settle at all; no two settling times "
            "are compared there. " + why
        )
    return Configuration(
        name=f"{start} start",
        ours="; ".join(d[0] for d in done),
        config=f"authors' FL (pinv, 1e-4 s RK4) vs gait FL (paper gains, 1e-2 s RK4), {ctx.duration:g} s",
        verdict="reproduced" if ok else "differs",
        reason=why if ok else "At least one comparison is not faster or has more overshoot. " + why,
    )


@CLAIMS.register
def faster_response(ctx: OAContext) -> Claim | None:
    """Section 6.3: the over-actuated controller answers faster, with less overshoot."""
    rows = [r for r in (_speed_row(ctx, s) for s in STARTS) if r is not None]
    if not rows:
        return None
    return Claim.from_configurations(
        claim="The over-actuated controller answers faster, with less overshoot, than the gait FL",
        source="Section 6.3, Section 7, Figs. 24-25",
        configurations=rows,
    )


def _roundoff_text(rk: Run, cv: Run) -> str:
    """What the round-off reruns and the RK4 stiffness check say about a tilt-rate peak."""
    # Runs without the round-off reruns (compare --no-sensitivity) carry no such fields.
    if any(
        getattr(r, k, None) is None for r, k in ((rk, "sensitivity"), (cv, "sensitivity"), (rk, "stiffness"))
    ):
        return ""
    st = rk.stiffness
    moved_rk = rk.sensitivity["shift"]["max_abs_alpha_dot"]
    moved_cv = cv.sensitivity["shift"]["max_abs_alpha_dot"]
    peak = rk.metrics.max_abs_alpha_dot
    rel = moved_rk / peak if peak > 0 else float("nan")
    text = (
        f"; round-off check (start perturbed at {rk.sensitivity['perturbation']:.0e}): the RK4 "
        f"max|alpha-dot| moved by {moved_rk:.3g} rad/s ({100 * rel:.3g} % of it), the CVODES one by "
        f"{moved_cv:.3g} rad/s; along the RK4 run the largest |h lambda| is {st.max_abs_h_lambda:.3g} "
        f"(t = {st.t_max_abs_h_lambda:.3g} s) against RK4's bound {st.rk4_bound:.4g} in its direction, "
        f"largest amplification per step {st.max_amplification:.3g}: the fixed step is "
        f"{'inside' if st.fixed_step_trusted else 'outside'} RK4's stability region"
    )
    if not st.fixed_step_trusted:
        text += (
            ", so the fixed-step tilt rates are not a resolved solution of the closed loop (the "
            "figure's peak is a property of the integrator); the CVODES run carries the claim"
        )
    return text


def _tilt_row(ctx: OAContext, start: str) -> Configuration | None:
    rk, cv = ctx.get("oafl", start, "rk4"), ctx.get("oafl", start, "cvodes")
    if rk is None or cv is None:
        return None
    m, mc = rk.metrics, cv.metrics
    fast = mc.max_abs_alpha_dot > FAST_TILT_RATE and m.max_abs_alpha_dot > FAST_TILT_RATE
    final = float(np.abs(cv.flight.alpha[-1]).max())
    ours = (
        f"max|alpha| {m.max_abs_alpha:.3g} rad (CVODES {mc.max_abs_alpha:.3g}), "
        f"max|alpha-dot| {m.max_abs_alpha_dot:.3g} rad/s at the 1e-4 s samples "
        f"(CVODES {mc.max_abs_alpha_dot:.3g}), tilt travel {m.tilt_travel:.3g} rad, "
        f"final max|alpha| {final:.3g} rad"
    ) + _roundoff_text(rk, cv)
    reason = ""
    if not fast:
        rates = f"RK4 {m.max_abs_alpha_dot:.2g} rad/s, CVODES {mc.max_abs_alpha_dot:.2g} rad/s"
        reason = (
            f"The tilt rates are not above {FAST_TILT_RATE:g} rad/s with both integrators ({rates}); "
            f"the tilts stay within {max(m.max_abs_alpha, mc.max_abs_alpha):.1e} rad."
        )
        if start == "paper" and max(m.max_abs_alpha, mc.max_abs_alpha) < 1e-3:
            reason += (
                " The paper start is symmetric (equal |varpi|, zero tilt, level): the tilt columns of "
                "Delta produce no net force or torque there, so the pinv commands no tilt; a rate seen "
                "at such tiny tilts is integrator round-off differentiated. The paper's Fig. 27 shows "
                "tilts moving, so its model or start breaks this symmetry in a way the paper does not state."
            )
    return Configuration(
        name=f"{start} start",
        ours=ours,
        config=f"authors' FL, RK4 1e-4 s and CVODES, {ctx.duration:g} s; 'over-rapid' = above "
        f"{FAST_TILT_RATE:g} rad/s",
        verdict="reproduced" if fast else "differs",
        reason=reason,
    )


@CLAIMS.register
def tilt_over_rapid(ctx: OAContext) -> Claim | None:
    """Section 6.3, Fig. 27: the over-actuated controller's tilts change over-rapidly."""
    rows = [r for r in (_tilt_row(ctx, s) for s in STARTS) if r is not None]
    if not rows:
        return None
    return Claim.from_configurations(
        claim="The over-actuated controller's tilt angles change over-rapidly and intensively",
        source="Section 6.3, Section 7, Fig. 27",
        configurations=rows,
    )
