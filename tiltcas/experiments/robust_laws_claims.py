"""The claims of the robust-laws stage: which gait law keeps gaits stable on an uncertain vehicle.

:mod:`tiltcas.experiments.robust_laws` flies the paper's law, the integral law and INDI
(:mod:`tiltcas.model.laws`) on the region (22) grid of every case, on the idealised
vehicle and on N plant variants of a 10 % parameter spread under three conditions, and
Gaits 1 and 2 on a heavier vehicle with weaker rotors. These are our targets, not the
paper's claims: a row that misses its target says by how much, with the failure causes
the unchanged stability criterion names. Keys ``laws-1`` .. ``laws-16`` (four per law, in the
order of :data:`LAWS`), then ``laws-17`` .. ``laws-20``: each law on RotorPy's plant.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

from tiltcas.report.claims import Claim, ClaimRegistry

__all__ = ["CLAIMS", "LAWS", "CONDITIONS", "TARGET", "LawCondition", "LawsContext"]

#: The claims of the stage.
CLAIMS = ClaimRegistry("robust_laws")
#: (key, label) of the laws, in the order of the report.
LAWS: tuple[tuple[str, str], ...] = (
    ("paper", "paper law (Eqs. (13)-(15))"),
    ("integral", "integral law"),
    ("indi", "INDI law"),
    ("integral_tuned", "integral law with tuned gains"),
)
#: (key, label) of the conditions every variant flies under.
CONDITIONS: tuple[tuple[str, str], ...] = (
    ("spread", "10 % spread of m, I, K_f, K_m, L"),
    ("sampled", "the same, 250 Hz sampled controller, 1 sample delay, noise 0.002"),
    ("limits", "the same, motor limits [100, 1000] rad/s, 1e4 rad/s^2"),
)
#: The fraction of the gaits stable on the idealised vehicle that must stay stable on every variant.
TARGET = 0.9


@dataclass(frozen=True)
class LawCondition:
    """One (law, condition) of the grid.

    Attributes
    ----------
    ideal_stable : int
        Grid gaits the law flies stably on the idealised vehicle.
    robust : int
        Of those, the gaits stable on every variant.
    no_trim : int
        Grid gaits without a level hover trim (the trim start fails; counted apart).
    total : int
        Grid gaits (summed over the cases).
    causes : dict
        Most frequent failure cause of the judged gaits that lost stability, counted.
    judged : int
        Of the gaits stable on the idealised vehicle, those with a feasible level hover
        trim on every variant (the denominator of the target; the others need a reversed
        or stopped propeller, or a speed beyond the motor limits, to hover on some variant).
    robust_judged : int
        Of those, the gaits stable on every variant.
    """

    ideal_stable: int
    robust: int
    no_trim: int
    total: int
    causes: dict
    judged: int = 0
    robust_judged: int = 0

    @property
    def fraction(self) -> float | None:
        """The share robust_judged / judged (None when no gait is judged)."""
        return self.robust_judged / self.judged if self.judged else None

    @property
    def fraction_all(self) -> float | None:
        """The share robust / ideal_stable, every gait stable on the idealised vehicle counted."""
        return self.robust / self.ideal_stable if self.ideal_stable else None


@dataclass(frozen=True)
class LawsContext:
    """What the stage computed.

    Attributes
    ----------
    grid : dict
        ``{(law, condition): LawCondition}``.
    gaits : dict
        ``{law: (gait 1 outcome, gait 2 outcome)}`` on the heavier vehicle (outcomes with
        ``stable``, ``reason``, ``t_fail``, ``detail``).
    gains : dict
        ``{law: text}`` the gains each law flew.
    n_variants, n_cases : int
    step : float
    quick : bool
    rotorpy : dict, optional
        ``{law: [outcome per gait]}`` on RotorPy's plant (outcomes: dicts with ``stable``,
        ``reason``, ``t_fail``, ``detail``, ``seconds``); None when not flown.
    rotorpy_gaits : tuple of str
        The gaits of those outcomes ("Gait 1", "Gait 2").
    rotorpy_rate : float
        Their control rate, Hz.
    """

    grid: dict
    gaits: dict
    gains: dict
    n_variants: int
    n_cases: int
    step: float
    quick: bool = False
    rotorpy: dict | None = None
    rotorpy_gaits: tuple[str, ...] = ()
    rotorpy_rate: float = 250.0


def _law_label(key: str) -> str:
    return dict(LAWS)[key]


def _grid_claim(ctx: LawsContext, law: str, cond: str) -> Claim | None:
    c = ctx.grid.get((law, cond))
    if c is None:
        return None
    label = dict(CONDITIONS)[cond]
    frac = c.fraction
    ok = frac is not None and frac >= TARGET

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.1f} %"

    ours = (
        f"{c.robust_judged} of the {c.judged} grid gaits stable on the idealised vehicle and with a feasible "
        f"hover trim on every variant stay stable on all {ctx.n_variants} variants ({pct(frac)}); counting "
        f"the {c.ideal_stable - c.judged} whose trim some variant cannot hold, {c.robust} of "
        f"{c.ideal_stable} ({pct(c.fraction_all)}); {c.no_trim} of {c.total} grid gaits have no level "
        "hover trim at all"
    )
    causes = ", ".join(f"{k} {v}" for k, v in sorted(c.causes.items(), key=lambda kv: -kv[1])) or "none"
    return Claim(
        claim=f"With the {_law_label(law)}, at least {100 * TARGET:.0f} % of the grid gaits of region (22) "
        f"that it flies stably on the idealised vehicle stay stable on all {ctx.n_variants} plant variants "
        f"(gaits whose hover trim some variant cannot hold counted apart) - {label}; trim start, gains "
        f"{ctx.gains[law]}",
        source="robust gait laws (target of tiltcas, not a claim of the paper)",
        ours=ours,
        config=f"{_law_label(law)}, gains {ctx.gains[law]}; trim start, 20 s; {label}; "
        f"{ctx.n_cases} cases at {ctx.step:g} rad" + (" (quick)" if ctx.quick else ""),
        verdict="reproduced" if ok else "differs",
        reason=""
        if ok
        else f"Below the target: the gaits that lost stability on some variant failed by {causes} (the "
        "most frequent cause per gait). Nothing was tuned to change it.",
        numbers={
            "ideal_stable": c.ideal_stable,
            "robust": c.robust,
            "no_trim": c.no_trim,
            "total": c.total,
            "fraction": frac,
            "judged": c.judged,
            "robust_judged": c.robust_judged,
            "fraction_all": c.fraction_all,
            "causes": dict(c.causes),
        },
    )


def _outcome_text(o) -> str:
    if o.stable:
        return "stable"
    t = "" if o.t_fail is None else f" at t = {o.t_fail:.2f} s"
    return f"{o.reason}{t} ({o.detail})"


def _gaits_claim(ctx: LawsContext, law: str) -> Claim | None:
    outs: Sequence | None = ctx.gaits.get(law)
    if outs is None:
        return None
    ok = all(o.stable for o in outs)
    ours = f"Gait 1 {_outcome_text(outs[0])}; Gait 2 {_outcome_text(outs[1])}"
    return Claim(
        claim=f"With the {_law_label(law)}, Gaits 1 and 2 settle every output to its tolerance (0.02 rad, "
        f"0.02 m) within 20 s on a rigid vehicle with +10 % mass and -10 % K_f; trim start, gains "
        f"{ctx.gains[law]}",
        source="robust gait laws (target of tiltcas, not a claim of the paper)",
        ours=ours,
        config=f"{_law_label(law)}, gains {ctx.gains[law]}; rigid plant, m +10 %, K_f -10 %; "
        "trim start, 20 s",
        verdict="reproduced" if ok else "differs",
        reason=""
        if ok
        else "The law cancels the nominal model exactly and has no integral action: the heavier vehicle "
        "keeps a steady error (the stability criterion's settling test fails). Nothing was tuned.",
        numbers={"stable": [bool(o.stable) for o in outs], "reasons": [o.reason for o in outs]},
    )


def _rotorpy_claim(ctx: LawsContext, law: str) -> Claim | None:
    if ctx.rotorpy is None:
        return None
    outs = ctx.rotorpy[law]
    ok = all(o["stable"] for o in outs)

    def text(o: dict) -> str:
        if o["stable"]:
            return "stable"
        return f"{o['reason']} at t = {o['t_fail']:.2f} s ({o['detail']})"

    names = " and ".join(ctx.rotorpy_gaits)
    ours = "; ".join(f"{n} {text(o)}" for n, o in zip(ctx.rotorpy_gaits, outs, strict=True))
    if ok:
        reason = ""
    elif law == "paper":
        reason = (
            "The law cancels tiltcas's model exactly; RotorPy's rotor drag, inflow and translational lift "
            "grow with the airspeed as the gait accelerates sideways, and nothing in the law rejects them "
            "(docs/rotorpy.md). Reported as it is: no target for the paper's law."
        )
    else:
        reason = (
            "The integrators reject a constant residual of the cancellation; RotorPy's aerodynamic wrench "
            "grows with the airspeed and the loops at these gains do not follow it. Nothing was tuned to "
            "change it here; the tuned gains are another row."
        )
    return Claim(
        claim=f"With the {_law_label(law)}, {names} {'are' if len(outs) > 1 else 'is'} stable on RotorPy's "
        "multirotor with tilted rotors (its default motor time constant and aerodynamics), the law exported "
        "as C; start of Section 5.3, "
        f"gains {ctx.gains[law]}",
        source="robust gait laws on RotorPy's plant (target of tiltcas, not a claim of the paper)",
        ours=ours,
        config=f"{_law_label(law)} exported as C at {ctx.rotorpy_rate:g} Hz, gains {ctx.gains[law]}; RotorPy "
        "Multirotor, default motor time constant and aerodynamics; start of Section 5.3, 20 s"
        + (" (quick: Gait 1 only)" if ctx.quick else ""),
        verdict="reproduced" if ok else "differs",
        reason=reason,
        numbers={
            "gaits": list(ctx.rotorpy_gaits),
            "stable": [bool(o["stable"]) for o in outs],
            "reasons": [o["reason"] for o in outs],
            "t_fail": [o["t_fail"] for o in outs],
            "seconds": [o["seconds"] for o in outs],
        },
    )


def _register_rotorpy(number: int, law: str) -> None:
    def claim(ctx: LawsContext) -> Claim | None:
        c = _rotorpy_claim(ctx, law)
        return None if c is None else replace(c, key=f"laws-{number}")

    claim.__name__ = claim.__qualname__ = f"{law}_rotorpy"
    claim.__doc__ = f"laws-{number}: the {law} law, Gaits 1 and 2 on RotorPy's plant."
    CLAIMS.register(claim)


def _register(number: int, law: str, cond: str | None) -> None:
    def claim(ctx: LawsContext) -> Claim | None:
        c = _gaits_claim(ctx, law) if cond is None else _grid_claim(ctx, law, cond)
        return None if c is None else replace(c, key=f"laws-{number}")

    claim.__name__ = claim.__qualname__ = f"{law}_{cond or 'gaits'}"
    claim.__doc__ = f"laws-{number}: the {law} law, {cond or 'Gaits 1 and 2 on the heavier vehicle'}."
    CLAIMS.register(claim)


_n = 0
for _law, _ in LAWS:
    for _cond in (*[k for k, _ in CONDITIONS], None):
        _n += 1
        _register(_n, _law, _cond)
for _law, _ in LAWS:
    _n += 1
    _register_rotorpy(_n, _law)
