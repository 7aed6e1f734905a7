"""The claims of Sections 4, 5 and 7: invertibility conditions, region (22), gait switching.

:mod:`tiltcas.experiments.conditions` derives and certifies and passes what it computed
here as a :class:`ConditionsContext`; each function of :data:`CLAIMS` builds one claim
from it, in the order of the report. Each claim also carries machine-readable
``numbers`` (misprinted terms, certified cases ...) that the tests compare with
independent computations.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from tiltcas.conditions.derived import IdentityCheck, SymmetryCheck
from tiltcas.conditions.expansion import Expansion
from tiltcas.conditions.families import Case
from tiltcas.conditions.printed import ConditionReport, printed_expansion
from tiltcas.model.params import PAPER_INITIAL_SPEED, Vehicle
from tiltcas.report.claims import Claim, ClaimRegistry

__all__ = ["CLAIMS", "ConditionsContext", "Switching", "TOLERANCES", "ordinal"]

#: The claims of the conditions stage.
CLAIMS = ClaimRegistry("conditions")

#: Tolerances of the numerical checks that decide the verdicts of this stage: relative
#: error of det(Delta) = k(varpi) det(M18) and of Delta = P M Q at random states, largest
#: coefficient difference between two derived expansions, and the rounding of the
#: print (4 significant digits) when two printed conditions are compared.
TOLERANCES: dict[str, float] = {
    "det_rel": 1e-11,
    "matrix_rel": 1e-13,
    "coefficient": 1e-9,
    "print_rounding": 1e-3,
}


def ordinal(n: int) -> str:
    """``1st``, ``2nd``, ``3rd``, ``9th``, ``27th`` ..."""
    return f"{n}{'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')}"


def _span(values) -> str:
    """``98`` or ``97-99`` (percent, of fractions)."""
    lo, hi = f"{100 * min(values):.0f}", f"{100 * max(values):.0f}"
    return lo if lo == hi else f"{lo}-{hi}"


@dataclass(frozen=True)
class Switching:
    """The switch (1, 1) -> (-1, -1) of every case: straight, via (0, 0, 0, 0), unavoidable."""

    cases: tuple[Case, ...]
    direct: tuple[bool, ...]
    via: tuple[bool, ...]
    unavoidable: tuple[bool, ...]


@dataclass(frozen=True)
class ConditionsContext:
    """What the conditions stage derived, certified and measured.

    Attributes
    ----------
    vehicle : Vehicle
    r17, r19 : ConditionReport
        Derived Conditions (17) and (19) compared with the print.
    identity : IdentityCheck
        det(Delta) = k(varpi) det(M18) and Delta = P M Q at random states.
    e17 : Expansion
        The derived Condition (17).
    certificates : dict
        Case label -> certificate of region (22) (:func:`tiltcas.conditions.regions.certify_polygon`).
    switching : Switching
    symmetries : list of SymmetryCheck
    hover_margin : float
        |varpi| of the hover trim of the gait (0, 0, 0, 0), rad/s.
    nearest_gait1 : tuple of 2 float or None
        Nearest singular attitude (phi, theta) of Gait 1 (Remark 2).
    trim_share_22 : dict
        Case label -> share of region (22) where the hover trim is feasible (grid).
    trim_grid : int
        Points per axis of that grid.
    """

    vehicle: Vehicle
    r17: ConditionReport
    r19: ConditionReport
    identity: IdentityCheck
    e17: Expansion
    certificates: dict[str, Any]
    switching: Switching
    symmetries: list[SymmetryCheck]
    hover_margin: float
    nearest_gait1: tuple[float, float] | None
    trim_share_22: dict[str, float]
    trim_grid: int


def misprints(r: ConditionReport) -> list[dict[str, Any]]:
    """The discrepancies of a printed condition, with their position in the print (1-based)."""
    order = [t.monomial for t in r.printed.terms]
    out = []
    for d in r.discrepancies:
        pos = order.index(d.printed.monomial) + 1 if d.printed is not None else None
        out.append(
            {
                "position": pos,
                "kind": d.kind,
                "printed": None if d.printed is None else d.printed.monomial,
                "printed_coefficient": None if d.printed is None else d.printed.coefficient,
                "derived": None if d.derived is None else d.derived.monomial,
                "derived_coefficient": None if d.derived is None else d.derived.coefficient,
            }
        )
    return out


@CLAIMS.register
def proposition_1(ctx: ConditionsContext) -> Claim:
    """Section 4: Delta invertible iff Condition (17) (and every varpi_i nonzero)."""
    ident = ctx.identity
    bad = [
        f"{what} {err:.1e} > {TOLERANCES[key]:g}"
        for what, err, key in (
            ("det(Delta) relative error", ident.max_rel_error_det, "det_rel"),
            ("Delta = P M Q relative error", ident.max_rel_error_matrix, "matrix_rel"),
            ("expansion coefficient difference", ident.max_coefficient_difference, "coefficient"),
        )
        if not err <= TOLERANCES[key]
    ]
    return Claim(
        claim="Proposition 1: the decoupling matrix is invertible iff Condition (17) holds (Eq. (16)), "
        "provided every propeller speed varpi_i is nonzero (implicit in the paper)",
        source="Section 4, Eqs. (16)-(18)",
        ours=f"det(Delta) = {ident.factor_expression} * det(M18), max rel. error "
        f"{ident.max_rel_error_det:.1e} at {ident.n_points} random states; Delta = P M Q to "
        f"{ident.max_rel_error_matrix:.1e}; the factor vanishes when any varpi_i = 0, so Delta is then "
        "singular whatever Condition (17) says",
        config="CasADi Delta of Eq. (12) (tiltcas.model.feedback) vs. the matrix of Eq. (18); tolerances "
        f"{TOLERANCES['det_rel']:g} (det), {TOLERANCES['matrix_rel']:g} (P M Q)",
        verdict="reproduced" if not bad else "differs",
        reason="" if not bad else "the identity check fails: " + "; ".join(bad),
        summary=f"det(Delta) = {ident.factor_expression} det(M18) to {ident.max_rel_error_det:.0e} "
        f"at {ident.n_points} random states",
        numbers={
            "max_rel_error_det": ident.max_rel_error_det,
            "max_rel_error_matrix": ident.max_rel_error_matrix,
            "n_points": ident.n_points,
        },
    )


def _misprint_text(m: dict[str, Any]) -> str:
    if m["position"] is None:
        return f"{m['kind']}: derived {m['derived_coefficient']:+.4g} {m['derived']} not printed"
    where = f"{ordinal(m['position'])} term"
    if m["derived"] is None:
        return f"{where} printed {m['printed_coefficient']:+.4g} {m['printed']}, not derived ({m['kind']})"
    p, d = set(m["printed"].split("*")), set(m["derived"].split("*"))
    change = {
        "wrong_factor": f"{', '.join(sorted(p - d))} printed for {', '.join(sorted(d - p))}",
        "missing_factor": f"factor {', '.join(sorted(d - p))} missing",
        "extra_factor": f"extra factor {', '.join(sorted(p - d))}",
    }.get(m["kind"], m["kind"])
    return f"{where}: {change} (printed {m['printed']}, derived {m['derived']})"


@CLAIMS.register
def eq17_printed(ctx: ConditionsContext) -> Claim:
    """Eq. (17) as printed, term by term against the derivation."""
    r17 = ctx.r17
    n = len(r17.printed.terms)
    ms = misprints(r17)
    agree = n - sum(m["position"] is not None for m in ms)
    what = "; ".join(_misprint_text(m) for m in ms)
    return Claim(
        claim=f"Condition (17) as printed ({n} terms)",
        source="Eq. (17)",
        ours=f"{agree} of {n} printed terms agree within the print's rounding; "
        + ("; ".join(d.describe() for d in r17.discrepancies) or "no discrepancy"),
        config="exact monomial expansion of the CasADi det of Eq. (18), normalised c1 c2 c3 s4 s_theta = 1",
        verdict="differs" if ms else "reproduced",
        reason=""
        if not ms
        else f"Typos in the print (docs/errata.md): {what}. The coefficients of those terms agree, so the "
        "monomials are misprinted, not the numbers.",
        summary=f"{agree} of {n} terms agree" + (f"; {what}" if ms else ""),
        numbers={"printed_terms": n, "agree": agree, "misprints": ms},
    )


def _meanings(r: ConditionReport) -> dict[str, float]:
    """Distinct non-integer |coefficient| of the derived condition -> its meaning in rho."""
    out: dict[str, float] = {}
    for t in r.derived.terms:
        m = r.meanings.get(t.monomial, "").lstrip("-").strip()
        v = abs(t.coefficient)
        if m and abs(v - round(v)) > 1e-9 and m not in out:
            out[m.removeprefix("(").removesuffix(")") if m.startswith("(") else m] = v
    return out


@CLAIMS.register
def eq19_printed(ctx: ConditionsContext) -> Claim:
    """Eq. (19) as printed, term by term against the derivation."""
    r19 = ctx.r19
    n = len(r19.printed.terms)
    ms = misprints(r19)
    agree = n - sum(m["position"] is not None for m in ms)
    return Claim(
        claim=f"Condition (19) as printed ({n} terms, coefficients "
        + ", ".join(sorted({t.text for t in r19.printed.terms}, key=float, reverse=True))
        + ")",
        source="Eq. (19)",
        ours=f"{agree} of {n} agree; "
        + ", ".join(f"{v:.4g} = {m}" for m, v in _meanings(r19).items())
        + " with rho = L Kf / Km",
        config="exact expansion of det(M18) at phi = theta = 0, normalised c1 c2 c3 c4 = 4",
        verdict="differs" if ms else "reproduced",
        reason="" if not ms else "; ".join(d.describe() for d in r19.discrepancies),
        summary=f"{agree} of {n} printed terms agree with the derivation",
        numbers={"printed_terms": n, "agree": agree, "misprints": ms},
    )


@CLAIMS.register
def eq17_gives_eq19(ctx: ConditionsContext) -> Claim:
    """Proof of Proposition 2: (17) at theta = phi = 0 gives (19), derived and printed."""
    r17, r19 = ctx.r17, ctx.r19
    hov = ctx.e17.restrict({4: 0.0, 5: 0.0})
    monos = {t.monomial for t in hov.terms} | {t.monomial for t in r19.derived.terms}
    diff = max(abs(hov.coefficient(m) - r19.derived.coefficient(m)) for m in monos)
    derived_ok = diff <= TOLERANCES["coefficient"]
    p17 = printed_expansion(r17.printed).restrict({4: 0.0, 5: 0.0})
    p19 = printed_expansion(r19.printed)
    pmonos = sorted({t.monomial for t in p17.terms} | {t.monomial for t in p19.terms})
    off = [
        (m, p17.coefficient(m), p19.coefficient(m))
        for m in pmonos
        if abs(p17.coefficient(m) - p19.coefficient(m)) > TOLERANCES["print_rounding"]
    ]
    # Misprints of (17) that survive theta = phi = 0 (derived monomial without sphi, stheta).
    culprits = [
        f"its {ordinal(m['position'])} term, printed {m['printed_coefficient']:+.4g} {m['printed']} where "
        f"the derivation has {m['derived_coefficient']:+.4g} {m['derived']}"
        for m in misprints(r17)
        if m["position"] is not None
        and m["derived"] is not None
        and not {"sphi", "stheta"} & set(m["derived"].split("*"))
    ]
    printed_text = (
        "the printed (17) at zero attitude gives the printed (19)"
        if not off
        else "the printed (17) at zero attitude does not give the printed (19): it "
        + ", ".join(
            f"lacks its term {b:+.4g} {m}" if a == 0 else f"has {a:+.4g} {m} where (19) has {b:+.4g}"
            for m, a, b in off
        )
        + (" because of " + "; ".join(culprits) if culprits else "")
    )
    if derived_ok:
        reason = (
            ""
            if not off
            else "The derivation holds; the print's (17) misprints break it for the printed equations."
        )
    else:
        reason = f"the derived (17) at zero attitude differs from the derived (19) by {diff:.1e}"
    return Claim(
        claim="Substituting theta = 0, phi = 0 (Eqs. (20), (21)) into Condition (17) yields Condition (19)",
        source="Proof of Proposition 2",
        ours=f"derived (17) at zero attitude vs derived (19): max coefficient difference {diff:.1e} over "
        f"{len(monos)} monomials; {printed_text}",
        config="restriction of the derived Eq. (17) expansion vs. the independent Eq. (19) expansion; "
        f"tolerance {TOLERANCES['coefficient']:g}; printed ones compared to {TOLERANCES['print_rounding']:g}",
        verdict="reproduced" if derived_ok else "differs",
        reason=reason,
        summary=f"derived: equal to {diff:.0e}; printed: "
        + ("equal" if not off else f"{len(off)} term(s) off, from the misprints of (17)"),
        numbers={"max_coefficient_difference": diff, "printed_off": [m for m, _, _ in off]},
    )


@CLAIMS.register
def zero_gait_invertible(ctx: ConditionsContext) -> Claim:
    """Section 7: the gait (0, 0, 0, 0) is always invertible."""
    zero = ctx.e17.restrict({0: 0.0, 1: 0.0, 2: 0.0, 3: 0.0})
    pzero = printed_expansion(ctx.r17.printed).restrict({0: 0.0, 1: 0.0, 2: 0.0, 3: 0.0})
    terms = " + ".join(f"{t.coefficient:g} {t.monomial}" for t in zero.terms) or "0"
    pterms = " + ".join(f"{t.coefficient:g} {t.monomial}" for t in pzero.terms) or "0"
    only = [t.monomial for t in zero.terms] == ["cphi*ctheta"]
    return Claim(
        claim="The decoupling matrix of the gait (0, 0, 0, 0) is always invertible",
        source="Section 7",
        ours=f"Condition (17) at alpha = 0 is {terms}, nonzero for |phi|, |theta| < pi/2 "
        f"(with nonzero propeller speeds); the printed (17) would give {pterms}",
        config="derived expansion restricted to alpha = 0",
        verdict="reproduced" if only else "differs",
        reason="" if only else f"other terms survive: {terms}",
        summary=f"(17) at alpha = 0 is {terms}",
    )


@CLAIMS.register
def region_22(ctx: ConditionsContext) -> Claim:
    """Section 5.2.1: region (22) satisfies Condition (19) in each of the 20 cases."""
    certs = ctx.certificates
    n = len(certs)
    free = [k for k, c in certs.items() if c.verdict == "free"]
    closest = min(certs.values(), key=lambda c: c.min_sampled)
    return Claim(
        claim="Any (alpha2, alpha4) within or on the triangle of region (22) satisfies Condition (19), "
        f"in each of the {n} cases",
        source="Section 5.2.1, Eq. (22), Figs. 10-13",
        ours=f"proved free for {len(free)} of {n} cases (certified Taylor bound, "
        f"{sum(c.cells for c in certs.values())} cells in all); the smallest |det| seen is "
        f"{closest.min_sampled:.3f} ({closest.label}), the smallest proved lower bound "
        f"{min(c.lower_bound for c in certs.values()):.3g}",
        config="branch-and-bound over the triangle, |f(x) - f(c)| <= (|f_2| + |f_4|) h + 2 S h^2",
        verdict="reproduced" if len(free) == n else "differs",
        reason=""
        if len(free) == n
        else "some case is not proved free: "
        + ", ".join(f"{k}: {c.verdict}" for k, c in certs.items() if c.verdict != "free"),
        summary=f"proved free for {len(free)} of {n} cases",
        numbers={
            "cases": n,
            "free": free,
            "sign": {k: c.sign for k, c in certs.items()},
            "lower_bound": {k: c.lower_bound for k, c in certs.items()},
        },
    )


@CLAIMS.register
def switching_crosses(ctx: ConditionsContext) -> Claim:
    """Section 5.2: switching (1, 1) -> (-1, -1) violates Condition (19) for any case."""
    sw = ctx.switching
    n = len(sw.cases)
    no_cross_cases = [c for c, d in zip(sw.cases, sw.direct, strict=True) if not d]
    no_cross = [c.label for c in no_cross_cases]
    pairs = {(c.alpha1, c.alpha3) for c in no_cross_cases}
    mirrored = sorted(p for p in pairs if p[0] < p[1] and (p[1], p[0]) in pairs)
    mirror_note = (
        " "
        + ", ".join(f"({a:g}, {b:g}) and ({b:g}, {a:g})" for a, b in mirrored)
        + " are one case: the exchange alpha1 <-> alpha3 leaves Condition (19) unchanged "
        "(docs/conditions.md, mirror symmetries)."
        if mirrored and all(c.holds for c in ctx.symmetries)
        else ""
    )
    ok = all(sw.direct)
    return Claim(
        claim="Switching from (alpha2, alpha4) = (1, 1) to (-1, -1) violates Condition (19) for any case",
        source="Section 5.2",
        ours=f"the straight switch crosses a singular curve in {sum(sw.direct)} of {n} cases; not in "
        + (", ".join(no_cross) or "none"),
        config="certified 1-D bound along the segment (tiltcas.conditions.switching.switching_path)",
        verdict="reproduced" if ok else "differs",
        reason=""
        if ok
        else (
            f"Genuine disagreement for {len(no_cross)} cases: det stays away from zero along the whole "
            "segment (proved lower bound in data/gait_switching.csv), so (1, 1) and (-1, -1) lie in the same "
            f"region of the (alpha2, alpha4) plane. The paper's statement holds for the other "
            f"{n - len(no_cross)} cases." + mirror_note
        ),
        summary=f"crosses in {sum(sw.direct)} of {n} cases"
        + (f"; not in {', '.join(no_cross)}" if no_cross else ""),
        numbers={"crosses": [c.label for c, d in zip(sw.cases, sw.direct, strict=True) if d]},
    )


@CLAIMS.register
def middle_step(ctx: ConditionsContext) -> Claim:
    """Section 7: returning to (0, 0, 0, 0) as a middle step may avoid the singular curves."""
    sw = ctx.switching
    n = len(sw.cases)
    ok = not any(sw.via)
    return Claim(
        claim="Returning to the gait (0, 0, 0, 0) as a middle step may avoid crossing the singular curves",
        source="Section 7",
        ours=f"for the paper's example switch (1, 1) -> (-1, -1) the route via (0, 0, 0, 0) still crosses in "
        f"{sum(sw.via)} of {n} cases; in {sum(sw.unavoidable)} cases det has opposite signs at the two "
        "gaits, so every continuous switch crosses",
        config="two certified straight legs; sign of det at both ends",
        verdict="reproduced" if ok else "differs",
        reason=""
        if ok
        else (
            "The sign of det(M) cannot change along a switch that avoids singular gaits (intermediate value "
            "theorem), so no intermediate gait, (0, 0, 0, 0) included, helps between gaits of opposite "
            "sign; the remedy can only join regions of the same sign. The paper's example is of opposite "
            f"sign in {sum(sw.unavoidable)} of {n} cases."
        ),
        summary=f"via (0, 0, 0, 0) still crosses in {sum(sw.via)} of {n} cases; "
        f"{sum(sw.unavoidable)} of {n} have opposite signs at the ends",
    )


@CLAIMS.register
def hover_speed_insufficient(ctx: ConditionsContext) -> Claim:
    """Section 5.3: |varpi| = 300 rad/s does not compensate gravity, even for (0, 0, 0, 0)."""
    veh = ctx.vehicle
    frac = (4 * veh.Kf * PAPER_INITIAL_SPEED**2) / (veh.m * veh.g)
    ok = ctx.hover_margin > PAPER_INITIAL_SPEED
    return Claim(
        claim=f"|varpi| = {PAPER_INITIAL_SPEED:g} rad/s is not sufficient to compensate gravity, even for "
        "the gait (0, 0, 0, 0)",
        source="Section 5.3",
        ours=f"hover trim of (0, 0, 0, 0): |varpi| = {ctx.hover_margin:.1f} rad/s; "
        f"{PAPER_INITIAL_SPEED:g} rad/s gives {100 * frac:.0f} % of m g",
        config="tiltcas.conditions.trim.hover_trim at zero attitude",
        verdict="reproduced" if ok else "differs",
        reason="" if ok else f"the trim speed {ctx.hover_margin:.1f} rad/s is below {PAPER_INITIAL_SPEED:g}",
        summary=f"hover needs {ctx.hover_margin:.1f} rad/s; {PAPER_INITIAL_SPEED:g} rad/s gives "
        f"{100 * frac:.0f} % of m g",
    )


@CLAIMS.register
def remark_2(ctx: ConditionsContext) -> Claim:
    """Section 4, Remark 2: a gait can violate Condition (17) at specific attitudes."""
    near = ctx.nearest_gait1
    return Claim(
        claim="A gait can violate Condition (17) at specific attitudes (Remark 2)",
        source="Section 4, Remark 2",
        ours=f"Gait 1 is singular at roll {near[0]:.4f} rad for every pitch (alpha2 = alpha4 cancels the "
        "s_theta terms); see attitude_singular_set.png"
        if near
        else "Gait 1 has no singular attitude in (-pi/2, pi/2)^2",
        config="closed-form zero set of the derived Eq. (17) over (phi, theta) in (-pi/2, pi/2)^2",
        verdict="reproduced" if near else "differs",
        reason="" if near else "Gait 1 has no singular attitude",
        summary=f"Gait 1 is singular at roll {near[0]:.4f} rad" if near else "no singular attitude",
    )


@CLAIMS.register
def exceptional_case(ctx: ConditionsContext) -> Claim:
    """Section 6.2: (alpha1, alpha3) = (0.2, 0.4) is the exceptional case (trim proxy)."""
    share = ctx.trim_share_22
    worst = min(share, key=share.get)
    others = [v for k, v in share.items() if k != worst]
    exceptional = worst == "half (0.2, 0.4)" and share[worst] == 0.0 and min(others) > 0.0
    return Claim(
        claim="(alpha1, alpha3) = (0.2, 0.4) is the exceptional case of the 20 (Section 6.2 singles it out "
        "as the only one that led to instability)",
        source="Section 6.2",
        ours=f"hover trim (zero attitude, required signs) is feasible on {100 * share[worst]:.0f} % of "
        f"region (22) for {worst}, and on {_span(others)} % for each of the {len(others)} others"
        + (
            ": (0.2, 0.4) is the only case with no feasible hover trim anywhere in region (22) (on the "
            "grid). Trim feasibility is a necessary-condition proxy, not a flight: whether the others "
            "share a stable triangle is the admissible stage's claim"
            if exceptional
            else ""
        ),
        config=f"tiltcas.conditions.trim.trim_region, {ctx.trim_grid} x {ctx.trim_grid} grid of the window, "
        "points in region (22)",
        verdict="reproduced" if exceptional else "differs",
        reason=""
        if exceptional
        else (
            f"proxy, not a flight, and it does not single out (0.2, 0.4) alone: the trim's worst case is "
            f"{worst} ({100 * share[worst]:.0f} % feasible), the others {100 * min(others):.0f} % or more"
        ),
        summary=f"trim feasible on {100 * share[worst]:.0f} % of region (22) for {worst}, "
        f"{_span(others)} % for the others",
        numbers={"trim_share_22": dict(share), "worst": worst},
    )
