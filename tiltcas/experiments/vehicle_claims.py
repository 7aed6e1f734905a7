"""The claims of the vehicle stage: the paper's claims flown on a real vehicle.

:mod:`tiltcas.experiments.vehicle` flies each condition (a)-(e) and passes what it found
here as a :class:`VehicleContext`; :data:`CLAIMS` holds three claim functions per
condition, in the order of the report: Gait 1 stable (Section 6.1), Gait 2 stable
(Section 6.1), the Section 6.2 triangle. Their keys are ``vehicle-1`` .. ``vehicle-15``
(condition (a) gives 1-3, (b) 4-6, ... (e) 13-15), the keys the stage's claims have had
in ``claims.json`` since the stage exists. Nothing here is tuned: a condition that fails
says how, with the cause the stability criterion names.

The statements name the configuration flown (gains, start, condition), since it is not the
paper's: the paper's own Gait 1 claim (paper gains) is a claim of the ``flight_history``
stage, and the two must not read as the same statement with opposite verdicts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

from tiltcas.report.claims import Claim, ClaimRegistry

__all__ = ["CLAIMS", "CONDITIONS", "SOURCE", "ConditionResult", "VehicleContext", "gait_text", "setup_text"]

#: The claims of the vehicle stage.
CLAIMS = ClaimRegistry("vehicle")
#: (key, label) of the conditions, in the order of the report.
CONDITIONS: tuple[tuple[str, str], ...] = (
    ("a", "(a) rigid plant, paper design"),
    ("b", "(b) rigid plant, rigid design"),
    ("c", "(c) motor limits [100, 1000] rad/s, 1e4 rad/s^2"),
    ("d", "(d) 10 % parameter spread"),
    ("e", "(e) 500 Hz sampled controller, 1 sample delay"),
)


def gait_text(outs) -> str:
    """'stable on k/n plant variants' and the first failure (reason, time, detail)."""
    ok = sum(o.stable for o in outs)
    bad = [o for o in outs if not o.stable]
    text = f"stable on {ok}/{len(outs)} plant variant{'s' if len(outs) > 1 else ''}"
    if bad:
        o = bad[0]
        t = "" if o.t_fail is None else f" at t = {o.t_fail:.2f} s"
        text += f"; {o.reason}{t} ({o.detail})"
    return text


@dataclass(frozen=True)
class ConditionResult:
    """What one condition (or the idealised vehicle) gave.

    Attributes
    ----------
    label : str
        ``"(a) rigid plant, paper design"`` ...
    gait1, gait2 : sequence of outcomes
        Gaits 1 and 2 on each plant variant (``stable``, ``reason``, ``t_fail``, ``detail``).
    contains : int
        Cases stable on the whole triangle on every variant.
    agree : int
        Cases whose triangle verdict agrees with Section 6.2.
    notes : list of str
        One line per case that fails somewhere on the triangle.
    lost, gained, total : int
        Grid gaits that lose / gain stability (on some variant) against the idealised
        vehicle, of ``total``.
    """

    label: str
    gait1: Sequence
    gait2: Sequence
    contains: int
    agree: int
    notes: Sequence[str]
    lost: int = 0
    gained: int = 0
    total: int = 0


@dataclass(frozen=True)
class VehicleContext:
    """What the vehicle stage computed.

    Attributes
    ----------
    ideal : ConditionResult
        The idealised vehicle (the reference of every row).
    conditions : dict
        :class:`ConditionResult` per condition key ``a`` .. ``e``.
    n_cases : int
        Cases of the atlas.
    step : float
        Atlas grid step, rad.
    quick : bool
    """

    ideal: ConditionResult
    conditions: dict
    n_cases: int
    step: float
    quick: bool = False
    gains: tuple[float, float, float] = (3.0, 3.0, 1.0)
    start: str = "paper"
    duration: float = 20.0


#: Where the vehicle claims come from: the capability, not a statement of the paper.
SOURCE = "{section}, flown on tiltcas's real-vehicle plant (beyond the paper)"


def setup_text(ctx: VehicleContext, label: str) -> str:
    """The configuration in a statement: ``with gains (3, 3, 1) from the paper start, (a) ...``."""
    kp = ", ".join(f"{k:g}" for k in ctx.gains)
    return f"with gains ({kp}) from the {ctx.start} start, {label}"


def _config(ctx: VehicleContext, label: str) -> str:
    kp = ", ".join(f"{k:g}" for k in ctx.gains)
    return (
        f"{label}; {ctx.start} start, gains ({kp}), {ctx.duration:g} s; atlas {ctx.step:g} rad "
        "over region (22)"
    )


def _gait_claim(ctx: VehicleContext, key: str, gait: str) -> Claim | None:
    """Section 6.1 on condition ``key``: Gait 1 (or 2) is stable on every plant variant."""
    c = ctx.conditions.get(key)
    if c is None:
        return None
    name = "Gait 1" if gait == "gait1" else "Gait 2"
    outs = getattr(c, gait)
    txt = gait_text(outs)
    ok = all(o.stable for o in outs)
    return Claim(
        claim=f"{name} is stable on a real vehicle {setup_text(ctx, c.label)}",
        source=SOURCE.format(section="Section 6.1"),
        ours=txt,
        config=_config(ctx, c.label),
        verdict="reproduced" if ok else "differs",
        reason=""
        if ok
        else f"The idealised vehicle gives: {gait_text(getattr(ctx.ideal, gait))}; "
        f"with {c.label[4:]} the criterion reports {txt.split('; ', 1)[-1]}. A property of the "
        "vehicle, not a tuning: nothing was changed to make it agree.",
        numbers={"stable": [bool(o.stable) for o in outs], "reasons": [o.reason for o in outs]},
    )


def _triangle_claim(ctx: VehicleContext, key: str) -> Claim | None:
    """Section 6.2 on condition ``key``: every case but (0.2, 0.4) is stable on the triangle."""
    c = ctx.conditions.get(key)
    if c is None:
        return None
    n, a0 = ctx.n_cases, ctx.ideal.agree
    ok = c.agree == n
    change = (
        f"Against the idealised vehicle ({a0}/{n} cases agree there), {c.lost} of {c.total} grid "
        f"gaits lose stability and {c.gained} gain it under {c.label[4:]}."
    )
    notes = list(c.notes)
    return Claim(
        claim="All cases but (alpha1, alpha3) = (0.2, 0.4) are stable on the triangle "
        f"(-1.3, 1.3), (1.3, -1.3), (1, 1) on a real vehicle {setup_text(ctx, c.label)}",
        source=SOURCE.format(section="Section 6.2"),
        ours=f"{c.contains}/{n} cases stable on the whole triangle (every variant); agrees "
        f"on {c.agree}/{n} (idealised vehicle: {a0}/{n})",
        config=_config(ctx, c.label) + ("" if not ctx.quick else " (quick: one case)"),
        verdict="reproduced" if ok else "differs",
        reason=""
        if ok
        else change + " Failing cases: " + "; ".join(notes[:4]) + (" ..." if len(notes) > 4 else ""),
        numbers={"contains": c.contains, "agree": c.agree, "cases": n, "lost": c.lost, "gained": c.gained},
    )


def _register(number: int, key: str, what: str) -> None:
    """Register the claim function of one (condition, statement), with its stable key."""

    def claim(ctx: VehicleContext) -> Claim | None:
        c = _triangle_claim(ctx, key) if what == "triangle" else _gait_claim(ctx, key, what)
        return None if c is None else replace(c, key=f"vehicle-{number}")

    claim.__name__ = claim.__qualname__ = f"condition_{key}_{what}"
    claim.__doc__ = f"vehicle-{number}: {what} under condition ({key})."
    CLAIMS.register(claim)


for _i, (_key, _label) in enumerate(CONDITIONS):
    for _j, _what in enumerate(("gait1", "gait2", "triangle")):
        _register(3 * _i + _j + 1, _key, _what)
