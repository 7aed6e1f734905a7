"""The claims of the allocation stage: the cbf-qp safety filter beside the exact FL.

:mod:`tiltcas.experiments.allocation` flies the comparisons and passes their rows here
as an :class:`AllocationContext`; each function of :data:`CLAIMS` builds one claim from
them. Only :func:`gait2_exact_crosses_zero` is a statement of the paper; the others are
questions beyond it about the filter, answered with the numbers found (never tuned). Their
statements name the configuration flown (gains, start, plant) and their source names the
capability (:data:`SOURCE`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from tiltcas.allocation.cbf_qp import CbfLimits
from tiltcas.report.claims import Claim, ClaimRegistry, Configuration

__all__ = ["CLAIMS", "SOURCE", "AllocationContext"]

#: The claims of the allocation stage.
CLAIMS = ClaimRegistry("allocation")
#: Source of the claims beyond the paper: the capability they test.
SOURCE = "not in the paper: tiltcas's cbf-qp safety filter (tiltcas.allocation)"
#: Controllers of the Section 6.3 comparison rows (gait FL under each allocation, eight-input QP).
COMPARED = (
    ("gait1", "exact"),
    ("gait1", "cbf-qp"),
    ("gait2", "exact"),
    ("gait2", "cbf-qp"),
    ("oafl_qp", "qp"),
)


@dataclass(frozen=True)
class AllocationContext:
    """What the allocation stage computed.

    Attributes
    ----------
    rows : list of dict
        Gaits 1 and 2, both gain sets, both allocations (:func:`~.allocation._row`).
    triangle : list of dict
        Per case of the Section 6.2 triangle grid: stable counts with each allocation.
    limits : CbfLimits
        The filter's bounds (also the speed band of ``oafl_qp``).
    quick : bool
        Whether the stage ran at quick settings.
    comparison : list of dict
        The Section 6.3 task flown by the gait FL (both allocations) and ``oafl_qp``:
        per start and controller the verdict, settling time, peak errors and bound
        activity (:func:`~.allocation.comparison_rows`).
    comparison_duration : float
        Flight time of the comparison, s.
    """

    rows: list
    triangle: list
    limits: CbfLimits
    quick: bool
    comparison: list = field(default_factory=list)
    comparison_duration: float = 0.0


def _find(rows, gait, gains, alloc):
    return next(r for r in rows if r["gait"] == gait and r["gains"] == gains and r["allocation"] == alloc)


@CLAIMS.register
def gait2_exact_crosses_zero(ctx: AllocationContext) -> Claim:
    """Section 6.1: Gait 2's exact FL fails when a propeller speed crosses zero."""
    e2 = _find(ctx.rows, "Gait 2", "paper", "exact")
    crossed = e2["cause"] in ("propeller_zero", "sign_change")
    return Claim(
        claim="Gait 2 fails when a propeller speed crosses zero (exact FL)",
        source="Section 6.1, Figs. 17-19",
        ours=f"exact FL: {e2['cause']} at t = {e2['t_fail']:.2f} s, "
        f"min s_i varpi_i = {e2['min_s_varpi']:.1f} rad/s",
        config="paper start and gains, RK4 dt = 0.01 s",
        verdict="reproduced" if crossed else "differs",
        reason="" if crossed else f"the exact-FL flight ended by {e2['cause']}, not a zero crossing",
        numbers={"cause": e2["cause"], "t_fail": e2["t_fail"], "min_s_varpi": e2["min_s_varpi"]},
    )


@CLAIMS.register
def cbf_qp_keeps_sign(ctx: AllocationContext) -> Claim:
    """Beyond the paper: the filter keeps every propeller on its side of zero on Gait 2."""
    lim = ctx.limits
    f2 = _find(ctx.rows, "Gait 2", "paper", "cbf-qp")
    kept = f2["min_s_varpi"] >= lim.varpi_min - 1.0
    return Claim(
        claim="The cbf-qp filter keeps every propeller on its side of zero on Gait 2, with the paper's "
        "gains from the paper start, idealised plant",
        source=SOURCE,
        ours=f"cbf-qp: min s_i varpi_i = {f2['min_s_varpi']:.1f} rad/s (bound {lim.varpi_min:g}); verdict "
        f"{f2['verdict']} ({f2['cause']}, t = {_num(f2['t_fail'])} s); QP in {f2.get('qp_steps')} steps",
        config=f"paper start and gains, bounds [{lim.varpi_min:g}, {lim.varpi_max:g}] rad/s, "
        f"U_max {lim.u_max:g}, gamma {lim.gamma:g}",
        verdict="reproduced" if kept else "differs",
        reason="" if kept else "a propeller left the band: the sampled barrier is not exact",
        numbers={"min_s_varpi": f2["min_s_varpi"], "qp_steps": f2.get("qp_steps"), "cause": f2["cause"]},
    )


@CLAIMS.register
def cbf_qp_widens_triangle(ctx: AllocationContext) -> Claim:
    """Beyond the paper: whether the filter widens the admissible region on the Section 6.2 triangle."""
    tri = ctx.triangle
    gained = sum(t["gained"] for t in tri)
    lost = sum(t["lost"] for t in tri)
    n = sum(t["points"] for t in tri)
    widened = gained > 0 and lost == 0
    return Claim(
        claim="Does the cbf-qp filter widen the admissible region on the Section 6.2 triangle, with "
        "gains (3, 3, 1) from the paper start, idealised plant?",
        source=SOURCE,
        ours=f"{n} gaits in {len(tri)} cases: stable exact {sum(t['stable_exact'] for t in tri)}, "
        f"cbf-qp {sum(t['stable_cbf_qp'] for t in tri)} ({gained} gained, {lost} lost)",
        config=f"Hurwitz gains (3, 3, 1), paper start{', quick grid' if ctx.quick else ''}",
        verdict="reproduced" if widened else "differs",
        reason=""
        if widened
        else f"the filter does not widen it here ({gained} gained, {lost} lost of {n}): flights it "
        "saves from a zero crossing still leave the admissible set by another cause (see the stage text)",
        numbers={"gaits": n, "gained": gained, "lost": lost},
    )


def _num(v, spec=".2f") -> str:
    return "-" if v is None else format(v, spec)


def _cmp(rows, start, controller, alloc):
    return next(
        (
            r
            for r in rows
            if r["start"] == start and r["controller"] == controller and r["allocation"] == alloc
        ),
        None,
    )


def _describe(r) -> str:
    if r["verdict"] == "stable":
        head = f"stable, settling {_num(r['settling_time'])} s"
    else:
        head = f"{r['cause']} at {_num(r['t_fail'])} s"
    ba = r["bound_activity"]
    return (
        f"{head}, peak |att. err.| {r['peak_attitude_error']:.3g} rad, "
        f"peak |Z err.| {r['peak_z_error']:.3g} m, "
        f"at a speed bound {100 * ba['fraction']:.1f} % of samples"
        + (f", QP at {r['qp_steps']} steps" if r.get("qp_steps") is not None else "")
    )


@CLAIMS.register
def cbf_qp_against_eight_input_qp(ctx: AllocationContext) -> Claim | None:
    """Beyond the paper: the four-input filter beside the eight-input QP allocation of Section 6.3."""
    rows = ctx.comparison
    if not rows:
        return None
    lim = ctx.limits
    configs, numbers = [], {}
    for start in dict.fromkeys(r["start"] for r in rows):
        q = _cmp(rows, start, "oafl_qp", "qp")
        cbf = {g: _cmp(rows, start, g, "cbf-qp") for g in ("gait1", "gait2")}
        ex = {g: _cmp(rows, start, g, "exact") for g in ("gait1", "gait2")}
        parts = [
            f"{g} exact: {_describe(ex[g])}; {g} cbf-qp: {_describe(cbf[g])}" for g in ("gait1", "gait2")
        ]
        parts.append(f"oafl_qp: {_describe(q)}")
        as_good = all(r["verdict"] == "stable" for r in cbf.values()) and q["verdict"] == "stable"
        worse = [g for g, r in cbf.items() if r["verdict"] != "stable"]
        reason = (
            ""
            if as_good
            else "the eight-input QP allocation "
            + ("regulates the task" if q["verdict"] == "stable" else f"fails too ({q['cause']})")
            + " with the same speed band while the four-input filter does not on "
            + ", ".join(f"{g} ({cbf[g]['cause']} at {_num(cbf[g]['t_fail'])} s)" for g in worse)
            + ": with four inputs the filter can only trade tracking for the bounds, the tilt rates "
            "give the eight-input allocation room to meet v inside them"
        )
        configs.append(
            Configuration(
                name=f"{start} start",
                ours="; ".join(parts),
                config=f"RK4, {ctx.comparison_duration:g} s, paper gains for the gait FL; speed band "
                f"[{lim.varpi_min:g}, {lim.varpi_max:g}] rad/s for both allocations",
                verdict="reproduced" if as_good else "differs",
                reason=reason,
            )
        )
        numbers[start] = {f"{r['controller']}/{r['allocation']}": r for r in rows if r["start"] == start}
    starts = " and ".join(dict.fromkeys(r["start"] for r in rows))
    return Claim.from_configurations(
        claim="With the same speed band, the cbf-qp gait FL (paper gains) regulates the Section 6.3 task "
        f"as the eight-input QP allocation does, from the {starts} start{'s' if ' and ' in starts else ''}, "
        "idealised plant",
        source=SOURCE + ", on the task of Section 6.3",
        configurations=configs,
        numbers=numbers,
    )
