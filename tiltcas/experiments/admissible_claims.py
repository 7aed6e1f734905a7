"""The Section 6.2 claim (triangle of admissible gaits), one claim over every configuration.

The stage :mod:`tiltcas.experiments.admissible` flies the atlases and explorations of
each configuration and passes them here as an :class:`AdmissibleContext`; the claim
function of :data:`CLAIMS` turns them into one :class:`~tiltcas.report.claims.Claim` whose
sub-rows are the configurations (its verdict is the paper configuration's, see
:mod:`tiltcas.report.claims`). Every sentence is built from the recorded verdicts and causes.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

from tiltcas.model.gains import analyse_gains
from tiltcas.report.claims import Claim, ClaimRegistry, Configuration
from tiltcas.sweep.atlas import TriangleCheck
from tiltcas.sweep.explore import Exploration, SweepConfig

__all__ = ["CLAIMS", "AdmissibleContext", "ConfigurationOutcome"]

#: The claims of the admissible stage.
CLAIMS = ClaimRegistry("admissible")


@dataclass(frozen=True)
class ConfigurationOutcome:
    """What one configuration of the admissible stage gave.

    Attributes
    ----------
    config : SweepConfig
    checks : list of TriangleCheck
        One per case, the Section 6.2 triangle against our atlas.
    explorations : list of Exploration
        Eq. (26) along Eqs. (23)-(25), plain scan.
    covers : int
        Cases whose exploration reaches all three vertices of the triangle.
    atlas_resolution : float
        Grid step of the atlas, rad.
    """

    config: SweepConfig
    checks: list[TriangleCheck]
    explorations: list[Exploration]
    covers: int
    atlas_resolution: float

    @property
    def differ(self) -> list[TriangleCheck]:
        """The cases where our atlas and Section 6.2 disagree."""
        return [c for c in self.checks if not c.agrees]

    @property
    def contains(self) -> int:
        """Cases stable on the whole triangle."""
        return sum(c.contains for c in self.checks)

    def ours(self) -> str:
        """One sentence of what this configuration shows."""
        agree = len(self.checks) - len(self.differ)
        n = len(self.checks)
        return (
            f"{self.contains}/{n} cases stable on the whole triangle; agrees on {agree}/{n}"
            + (f"; differs on {', '.join(c.case.label for c in self.differ)}" if self.differ else "")
            + f"; exploration (Eq. 26, scan) reaches all three vertices for {self.covers}/{n} cases"
        )


@dataclass(frozen=True)
class AdmissibleContext:
    """Every configuration the stage ran, by name, in order (the paper's first)."""

    outcomes: dict[str, ConfigurationOutcome] = field(default_factory=dict)
    explore_resolution: float = 0.01


def trim_caveat(checks: Sequence[TriangleCheck]) -> str:
    """What a trim start means for the verdicts, with the evidence of the failing case."""
    bad = [c for c in checks if not c.contains and c.nearest_failure is not None]
    text = (
        "; caveat: from the trim every flight starts at its gait's closed-loop equilibrium, so this "
        "checks where a hover trim with varpi_1,3 < 0, varpi_2,4 > 0 exists (and is held), not "
        "convergence from a disturbed start"
    )
    for c in bad[:2]:
        example = c.nearest_failure.detail.split(": gait ")[-1][:170]
        text += f"; {c.case.label} has no such trim, e.g. gait {example}"
    return text


def case_failures(checks: Sequence[TriangleCheck]) -> str:
    """e.g. ``half (0.2, 0.4): start_failed x441/441``, for the cases that fail the triangle."""
    parts = []
    for c in checks:
        if not c.contains:
            top = ", ".join(f"{k} x{v}" for k, v in list(c.causes.items())[:2])
            parts.append(f"{c.case.label}: {top} of {c.n_points} triangle gaits")
    return "; ".join(parts) or "none"


def trim_note(name: str, config: SweepConfig, checks: Sequence[TriangleCheck], paper_contains: int) -> str:
    """What the trim configuration with the same gains and flight time shows, for a paper-start row."""
    n = sum(c.contains for c in checks)
    agree = sum(c.agrees for c in checks)
    no_trim = [c for c in checks if not c.contains and all(k.startswith("start_failed") for k in c.causes)]
    text = (
        f"From the hover trim instead (configuration `{name}`, same gains and flight time) "
        f"{n}/{len(checks)} cases hold the whole triangle (agreeing with Section 6.2 on "
        f"{agree}/{len(checks)})"
    )
    for c in no_trim:
        text += (
            f"; {c.case.label} has no feasible hover trim (start_failed) at "
            f"{c.n_points - c.n_stable} of its {c.n_points} triangle gaits, its only cause"
        )
    others = [c for c in checks if not c.contains and c not in no_trim]
    if others:
        text += "; failing from the trim: " + case_failures(others)
    text += (
        ". Each trim flight starts at its gait's closed-loop equilibrium, so this shows where a trim "
        "with varpi_1,3 < 0 < varpi_2,4 exists and is held, not convergence"
    )
    if n > paper_contains:
        loops = {a.verdict for k, a in analyse_gains(config.gains).items() if k != "Z"}
        what = (
            "the start's excitation of the marginal attitude loops"
            if loops == {"marginal"}
            else "the transient the start excites"
        )
        text += (
            f": with the same gains, gaits and criterion, the failures from the paper start "
            f"(|varpi| = 300 rad/s) come from {what}, not from the gaits' equilibria"
        )
    return text + "."


def why(config: SweepConfig, checks: Sequence[TriangleCheck], explorations: Sequence[Exploration]) -> str:
    """Why our atlas differs from Section 6.2, from the configuration and the recorded causes."""
    causes: Counter = Counter()
    for c in checks:
        causes.update(c.causes)
    top = ", ".join(f"{k} x{v}" for k, v in causes.most_common(4))
    first = Counter(e.first_unstable.reason for e in explorations if e.first_unstable is not None)
    if config.start == "trim":
        note = (
            "From the hover trim every flight starts at the closed-loop equilibrium of its gait, so a "
            "gait with a feasible trim holds it; the cells that fail have no trim with the sign pattern "
            "varpi_1,3 < 0, varpi_2,4 > 0 (start_failed)."
        )
    else:
        loops = analyse_gains(config.gains)
        att, alt = loops["phi"], loops["Z"]
        if att.verdict == "marginal":
            w = max(abs(p.imag) for p in att.poles)
            note = (
                f"With attitude gains {att.gains} the attitude error loops are marginal (poles "
                + ", ".join(f"{p.real:+.2f}{p.imag:+.2f}j" for p in att.poles)
                + f"): the initial angular acceleration of a tilted gait at the start's equal |varpi| "
                f"leaves an undamped {w:.3g} rad/s oscillation, which on the plant grows through the "
                "Euler-rate approximation of Eq. (8)."
            )
        else:
            slow = max(alt.poles, key=lambda p: p.real)
            slow_z = (
                f", so after {config.simulation.duration:g} s |Z error| can still exceed z_tol = "
                f"{config.criteria.z_tol:g} m (not_settled)"
                if "not_settled" in causes | first
                else ""
            )
            note = (
                f"With attitude gains {att.gains} the attitude loops are {att.verdict}. The altitude loop's "
                f"slowest poles are {slow.real:.2f} +- {abs(slow.imag):.2f}j for K_PZ = {alt.gains}{slow_z}."
            )
    return (
        f"{note} Unstable gaits inside the triangle fail by: {top or 'none'}; the first unstable gait "
        "along Eqs. (23)-(25) by: " + ", ".join(f"{k} x{v}" for k, v in first.most_common(4)) + "."
    )


def _configuration(name: str, o: ConfigurationOutcome, ctx: AdmissibleContext) -> Configuration:
    """The sub-row of one configuration, its verdict and reason from its own checks."""
    differ = o.differ
    config = (
        f"{o.config.label}, atlas {o.atlas_resolution:g} rad, exploration {ctx.explore_resolution:g} "
        "rad (scan)"
    )
    if o.config.start == "trim":
        return Configuration(
            name=name,
            ours=o.ours() + trim_caveat(o.checks),
            config=config,
            verdict="differs" if differ else "reproduced",
            reason=why(o.config, differ, o.explorations) if differ else "",
        )
    trims = [
        (n, t)
        for n, t in ctx.outcomes.items()
        if t.config.start == "trim"
        and t.config.gains == o.config.gains
        and t.config.simulation == o.config.simulation
    ]
    notes = [trim_note(n, t.config, t.checks, o.contains) for n, t in trims]
    reason = " ".join(([why(o.config, differ, o.explorations)] if differ else []) + notes)
    return Configuration(
        name=name,
        ours=o.ours(),
        config=config,
        verdict="differs" if differ else "reproduced",
        reason=reason,
    )


@CLAIMS.register
def triangle_62(ctx: AdmissibleContext) -> Claim | None:
    """Section 6.2: all cases but (0.2, 0.4) stable on the triangle (-1.3, 1.3), (1.3, -1.3), (1, 1)."""
    if not ctx.outcomes:
        return None
    rows = [_configuration(n, o, ctx) for n, o in ctx.outcomes.items()]
    primary = "paper" if "paper" in ctx.outcomes else rows[0].name
    p = ctx.outcomes[primary]
    n = len(p.checks)
    others = ", ".join(f"{r.name} {r.verdict}" for r in rows if r.name != primary)
    summary = (
        f"{primary} configuration: {p.contains}/{n} cases stable on the whole triangle, "
        f"{n - len(p.differ)}/{n} as the paper says"
        + (f" (other configurations: {others})" if others else "")
    )
    return Claim.from_configurations(
        claim="All 20 cases but (alpha1, alpha3) = (0.2, 0.4) are stable on the triangle "
        "(-1.3, 1.3), (1.3, -1.3), (1, 1)",
        source="Section 6.2, Figs. 20-23",
        configurations=rows,
        primary=primary,
        summary=summary,
    )
