"""The claims of the identification stage: a vehicle recovered from its own log.

:mod:`tiltcas.experiments.identification` flies an excitation plan on a vehicle whose true
parameters differ from the paper's by 7-12 %, identifies it from the noisy log and passes
what it found here as an :class:`IdentificationContext`. Every claim's wording is built from
those numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from tiltcas.report.claims import Claim, ClaimRegistry

__all__ = ["CLAIMS", "IdentificationContext", "TOLERANCE", "COM_TOLERANCE", "CPU_LIMIT", "RATIO_LIMIT"]

#: The issue's targets.
TOLERANCE = 0.02
#: Accuracy asked of com_x and com_y, m (0.05 mm: under 2 % of the stage's 2-3 mm offsets).
COM_TOLERANCE = 5e-5
RATIO_LIMIT = 2.0
CPU_LIMIT = 30.0
CLAIMS = ClaimRegistry("identification")
_SOURCE = "identification from flight logs (targets of tiltcas, not a claim of the paper)"


@dataclass(frozen=True)
class IdentificationContext:
    """What the stage computed.

    Attributes
    ----------
    truth : dict
        The true parameters (physical units).
    values, std : dict
        Estimates and standard deviations of the free parameters.
    intervals : dict
        95 % interval per free parameter.
    validation : dict
        Held-out rms, noise, ratio per output.
    cpu : float
        CPU seconds of identify.
    refusal : str
        The message of the run without a length given ("" if it was not refused).
    variants : list of (stable, cause)
        Gait 1 flown on plant variants drawn from the vehicle file's covariance.
    variants_no_com : list of (stable, cause)
        The same without the centre-of-mass offset's share.
    label : str
        The configuration (log length, noise, given parameters).
    com_refusal : dict or None
        The run without com_z: ``stage``, ``directions`` (of the UnidentifiableError) and
        ``message``; None if it was not refused.
    by_inertia : dict
        The run with Ixx given in place of L: ``value`` and ``interval`` of L, ``errors``
        (relative, per parameter).
    """

    truth: dict
    values: dict
    std: dict
    intervals: dict
    validation: dict
    cpu: float
    refusal: str
    variants: list = field(default_factory=list)
    variants_no_com: list = field(default_factory=list)
    label: str = ""
    com_refusal: dict | None = None
    by_inertia: dict = field(default_factory=dict)


def _rel(ctx: IdentificationContext, k: str) -> float:
    return ctx.values[k] / ctx.truth[k] - 1.0


@CLAIMS.register
def parameters_within_tolerance(ctx: IdentificationContext) -> Claim:
    keys = [k for k in ("Kf", "Km", "Ixx", "Iyy", "Izz", "L") if k in ctx.values]
    errs = {k: _rel(ctx, k) for k in keys}
    worst = max(errs, key=lambda k: abs(errs[k]))
    ok = all(abs(e) <= TOLERANCE for e in errs.values())
    ours = ", ".join(f"{k} {100 * e:+.2f} %" for k, e in errs.items())
    return Claim(
        claim=f"K_f, K_m and the inertias are recovered within {100 * TOLERANCE:g} % of the truth "
        "(mass and arm length given)",
        source=_SOURCE,
        ours=ours,
        config=ctx.label,
        verdict="reproduced" if ok else "differs",
        reason="" if ok else f"{worst} is off by {100 * errs[worst]:+.2f} %",
        summary=f"worst {worst} {100 * errs[worst]:+.2f} %",
        numbers={"relative_error": errs},
    )


@CLAIMS.register
def truth_inside_intervals(ctx: IdentificationContext) -> Claim:
    inside = {k: lo <= ctx.truth[k] <= hi for k, (lo, hi) in ctx.intervals.items()}
    out = [k for k, v in inside.items() if not v]
    ok = not out
    return Claim(
        claim="Every true parameter lies inside its reported 95 % interval",
        source=_SOURCE,
        ours=f"{sum(inside.values())} of {len(inside)} inside"
        + ("" if ok else " (outside: " + ", ".join(out) + ")"),
        config=ctx.label + "; one log (the 20-seed coverage: benchmarks/bench_identify.py)",
        verdict="reproduced" if ok else "differs",
        reason=""
        if ok
        else "a 95 % interval misses its truth in 1 of 20 logs by design; on this log "
        + ", ".join(f"{k} by {abs(ctx.values[k] - ctx.truth[k]) / ctx.std[k]:.1f} sigma" for k in out),
        numbers={"inside": inside},
    )


@CLAIMS.register
def heldout_prediction(ctx: IdentificationContext) -> Claim:
    ratios = {k: v["ratio"] for k, v in ctx.validation.items()}
    worst = max(ratios, key=ratios.get)
    ok = ratios[worst] <= RATIO_LIMIT
    return Claim(
        claim=f"The held-out prediction error is at most {RATIO_LIMIT:g}x the noise on every output",
        source=_SOURCE,
        ours=", ".join(f"{k} {r:.2f}x" for k, r in ratios.items()),
        config=ctx.label + "; last 20 % of the log, rates over 0.1 s segments",
        verdict="reproduced" if ok else "differs",
        reason="" if ok else f"{worst}: {ratios[worst]:.2f}x its noise",
        summary=f"worst {worst} {ratios[worst]:.2f}x",
        numbers={"ratio": ratios},
    )


@CLAIMS.register
def identify_cpu(ctx: IdentificationContext) -> Claim:
    ok = ctx.cpu <= CPU_LIMIT
    return Claim(
        claim=f"identify takes at most {CPU_LIMIT:g} s of CPU on the log",
        source=_SOURCE,
        ours=f"{ctx.cpu:.1f} s CPU",
        config=ctx.label,
        verdict="reproduced" if ok else "differs",
        reason="" if ok else f"{ctx.cpu:.1f} s on this machine (under load the CPU time grows little)",
        numbers={"cpu": ctx.cpu},
    )


@CLAIMS.register
def scale_refused(ctx: IdentificationContext) -> Claim:
    named = all(k in ctx.refusal for k in ("Ixx", "Iyy", "Izz", "Km", "L"))
    ok = bool(ctx.refusal) and named
    return Claim(
        claim="Without a length or a moment given, the common scale of (I_B, L, K_m) is refused by name",
        source="identification from flight logs (an unidentifiable direction named, not a wrong number)",
        ours=ctx.refusal[ctx.refusal.find("the combination") :][:160] if ctx.refusal else "not refused",
        config="the same log, only m given",
        verdict="reproduced" if ok else "differs",
        reason="" if ok else "the run without L was not refused naming the scale direction",
    )


def _variants_text(v: list) -> str:
    return f"stable on {sum(s for s, _ in v)}/{len(v)} variants"


@CLAIMS.register
def com_offset_recovered(ctx: IdentificationContext) -> Claim | None:
    keys = [k for k in ("com_x", "com_y") if k in ctx.values]
    if not keys:
        return None
    err = {k: ctx.values[k] - ctx.truth[k] for k in keys}
    inside = {k: ctx.intervals[k][0] <= ctx.truth[k] <= ctx.intervals[k][1] for k in keys}
    worst = max(err, key=lambda k: abs(err[k]))
    ok = all(abs(e) <= COM_TOLERANCE for e in err.values()) and all(inside.values())
    ours = ", ".join(
        f"{k} {1e3 * ctx.values[k]:+.4f} mm (truth {1e3 * ctx.truth[k]:+g}, 95 % "
        f"{1e3 * ctx.intervals[k][0]:+.4f} .. {1e3 * ctx.intervals[k][1]:+.4f})"
        for k in keys
    )
    return Claim(
        claim=f"A centre-of-mass offset of a few mm is recovered across the thrust within "
        f"{1e3 * COM_TOLERANCE:g} mm, the truth inside its 95 % interval",
        source=_SOURCE,
        ours=ours,
        config=ctx.label,
        verdict="reproduced" if ok else "differs",
        reason=""
        if ok
        else f"{worst} off by {1e3 * err[worst]:+.4f} mm; inside: "
        + ", ".join(f"{k} {'yes' if v else 'no'}" for k, v in inside.items()),
        summary=f"worst {worst} {1e3 * err[worst]:+.4f} mm",
        numbers={"error_m": err, "inside": inside},
    )


@CLAIMS.register
def com_thrust_line_refused(ctx: IdentificationContext) -> Claim:
    r = ctx.com_refusal
    d = r["directions"][0] if r and r.get("directions") else None
    ok = bool(d) and r["stage"] == "centre of mass" and d["angle_deg"] < 1.0 and d["give"] == ["com_z"]
    ours = (
        f"refused: the offset along [{' '.join(f'{c:+.3f} {k}' for k, c in d['direction'].items())}], "
        f"std {1e3 * d['std']:.3g} mm, {d['angle_deg']:.3f} deg from the mean specific force; give com_z"
        if d
        else "not refused"
    )
    return Claim(
        claim="Without com_z given, the centre-of-mass offset along the thrust line (which makes no moment) "
        "is refused by name",
        source="identification from flight logs (an unidentifiable direction named, not a wrong number)",
        ours=ours,
        config="the same log, m and L given; limit 1 mm (--max-com-std)",
        verdict="reproduced" if ok else "differs",
        reason="" if ok else "the run without com_z was not refused along the thrust line",
        numbers={"std_m": d["std"], "angle_deg": d["angle_deg"]} if d else {},
    )


@CLAIMS.register
def arm_length_from_inertia(ctx: IdentificationContext) -> Claim | None:
    b = ctx.by_inertia
    if not b:
        return None
    errs = b["errors"]
    inside = b["interval"][0] <= ctx.truth["L"] <= b["interval"][1]
    worst = max(errs, key=lambda k: abs(errs[k]))
    ok = all(abs(e) <= TOLERANCE for e in errs.values()) and inside
    return Claim(
        claim=f"With an inertia given in place of the arm length, L, K_f, K_m and the other inertias are "
        f"recovered within {100 * TOLERANCE:g} %",
        source=_SOURCE,
        ours=", ".join(f"{k} {100 * e:+.2f} %" for k, e in errs.items())
        + f"; L inside its 95 % interval: {'yes' if inside else 'no'}",
        config="the same log, m, Ixx and com_z given",
        verdict="reproduced" if ok else "differs",
        reason="" if ok else f"{worst} off by {100 * errs[worst]:+.2f} %" + ("" if inside else ", L outside"),
        summary=f"L {100 * errs['L']:+.2f} %",
        numbers={"relative_error": errs, "L_inside": inside},
    )


def _variants_text(v: list) -> str:
    return f"stable on {sum(s for s, _ in v)}/{len(v)} variants"


@CLAIMS.register
def gait_flies_on_identified_variants(ctx: IdentificationContext) -> Claim | None:
    if not ctx.variants:
        return None
    ok = all(s for s, _ in ctx.variants)
    causes = sorted({str(c) for s, c in ctx.variants if not s})
    no_com = _variants_text(ctx.variants_no_com) if ctx.variants_no_com else "not flown"
    return Claim(
        claim="Gait 1 is stable on every plant variant drawn from the identified vehicle's intervals",
        source="identification from flight logs (log -> vehicle file -> robust check)",
        ours=f"{_variants_text(ctx.variants)}; without the centre-of-mass offset: {no_com}",
        config="rigid plant and design, the log's INDI law designed on the identified vehicle, 20 s, "
        "paper start, variants from the covariance (with the identified offset)",
        verdict="reproduced" if ok else "differs",
        reason="" if ok else "failure causes: " + ", ".join(causes) + f"; without the offset {no_com}",
        numbers={
            "variants": [bool(s) for s, _ in ctx.variants],
            "variants_no_com": [bool(s) for s, _ in ctx.variants_no_com],
        },
    )
