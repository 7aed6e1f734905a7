"""Figs. 20-23: admissible (alpha2, alpha4) of the 20 cases, and the Section 6.2 claim.

For each configuration of :data:`CONFIGURATIONS` (paper start or hover trim; the paper's
gains or the Hurwitz diagnostic set (3, 3, 1)) we

* search alpha2M of Eq. (26) along the directions (23)-(25) of every case
  (:func:`tiltcas.sweep.explore.explore`), the paper's own method, with the plain scan
  (``method="scan"``: k = 0, 1, 2, ... until the first unstable gait, Eq. (26) as
  written), and measure how the faster coarse-pass + bisection search
  (``method="bisect"``, which assumes no unstable island between stable coarse points)
  compares with it on the same flights;
* simulate every gait of a grid over region (22) and a margin beyond it
  (:func:`tiltcas.sweep.atlas.atlas`) and draw it family by family as Figs. 20-23, with the
  triangles of region (22) and of Section 6.2, the exploration end points, the singular
  curves of Condition (19) and the trim-feasible boundary where those are available;
* check the claim of Section 6.2, case by case (:func:`tiltcas.sweep.atlas.check_triangle`):
  all cases but (alpha1, alpha3) = (0.2, 0.4) stable on the triangle (-1.3, 1.3),
  (1.3, -1.3), (1, 1).

The claim is about the paper's set-up, whose start is |varpi| = 300 rad/s
(Section 5.3): it is ONE claim (:mod:`tiltcas.experiments.admissible_claims`) whose
verdict is the paper configuration's, with every configuration as a sub-row with its
own verdict. From the hover trim every flight starts at its own gait's equilibrium,
which makes the check close to tautological (it tests where a trim with the required
signs exists and is held); the trim sub-rows say so, and the paper-start rows cite them.

Nothing is tuned: thresholds, gains and starts are those of the configuration. All
flights go through the results store in ``<out>/store/admissible.sqlite``, so a rerun
(or a run interrupted and restarted) simulates only what is missing.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from tiltcas.conditions.families import FAMILIES, Case, all_cases
from tiltcas.experiments.admissible_claims import (
    CLAIMS,
    AdmissibleContext,
    ConfigurationOutcome,
    case_failures,
    trim_caveat,
)
from tiltcas.model.params import Gains, SimulationConfig
from tiltcas.report import StageResult
from tiltcas.sweep.atlas import AtlasCase, TriangleCheck, atlas, check_triangle, exploration_covers_triangle
from tiltcas.sweep.atlas_plots import atlas_figure, write_atlas_csv
from tiltcas.sweep.executors import Runner, make_executor
from tiltcas.sweep.explore import Exploration, Outcome, SweepConfig, explore
from tiltcas.sweep.store import ResultStore

__all__ = [
    "run",
    "CONFIGURATIONS",
    "configurations",
    "HURWITZ",
]

#: Diagnostic attitude gains (not the paper's): (s + 1)^3 on each axis.
HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)

#: (name, start, gains, duration) of the configurations compared with the paper; a duration
#: of None is the stage's ``duration`` (20 s). ``paper-hurwitz-40s`` is a sensitivity check
#: of the settling test (the paper does not state its flight time), not a tuning.
CONFIGURATIONS: tuple[tuple[str, str, Gains, float | None], ...] = (
    ("paper", "paper", Gains(), None),
    ("paper-hurwitz", "paper", HURWITZ, None),
    ("paper-hurwitz-40s", "paper", HURWITZ, 40.0),
    ("trim", "trim", Gains(), None),
    ("trim-hurwitz", "trim", HURWITZ, None),
)


def configurations(duration: float = 20.0) -> list[tuple[str, SweepConfig]]:
    """The configurations of :data:`CONFIGURATIONS` whose start the simulator knows."""
    from tiltcas.flight.simulator import START_KINDS

    return [
        (name, SweepConfig(start=start, gains=gains, simulation=SimulationConfig(duration=d or duration)))
        for name, start, gains, d in CONFIGURATIONS
        if start in START_KINDS
    ]


def _fmt(a: float | None) -> str:
    return "none" if a is None else f"{a:+.2f}"


def _examples(outcomes: Sequence[tuple[str, Outcome]]) -> list[str]:
    """One example (case label, gait, time, detail) per distinct failure reason."""
    seen: dict[str, str] = {}
    for label, o in outcomes:
        if o.stable or o.reason in seen:
            continue
        when = "" if o.t_fail is None else f" at t = {o.t_fail:.2f} s"
        seen[o.reason] = (
            f"**{o.reason}** e.g. {label}, (alpha2, alpha4) = ({o.gait[1]:g}, {o.gait[3]:g})"
            f"{when}: {o.detail[:160]}"
        )
    return list(seen.values())


def run(
    out: str | Path = "out",
    quick: bool = False,
    executor: str = "processes",
    workers: int | None = None,
    duration: float = 20.0,
    resolution: float | None = None,
    compare_resolution: float | None = None,
    explore_resolution: float | None = None,
    margin: float = 0.1,
    progress: bool = True,
    names: Sequence[str] | None = None,
) -> StageResult:
    """Explorations, atlases, Figs. 20-23 and the Section 6.2 claim per configuration.

    Parameters
    ----------
    out : str or Path
        Output directory (figures, data, and the store ``store/admissible.sqlite``).
    quick : bool
        Coarse grids (atlas 0.25 rad, exploration 0.05 rad) for CI.
    executor : str
        ``serial``, ``processes`` or ``dask``.
    workers : int, optional
        Processes (default: all cores).
    duration : float
        Flight time of the configurations that do not fix their own, s.
    resolution : float, optional
        Atlas grid step of the paper's configuration, Figs. 20-23 proper (default 0.05 rad;
        quick 0.25).
    compare_resolution : float, optional
        Atlas grid step of the other configurations (default 0.1 rad; quick 0.25).
    explore_resolution : float, optional
        Exploration step (default 0.01 rad; quick 0.05).
    margin : float
        How far the atlas reaches beyond region (22), rad.
    progress : bool
        Progress bars.
    names : sequence of str, optional
        Configurations to run (default: all of :func:`configurations`).

    Returns
    -------
    StageResult
    """
    t0 = time.perf_counter()
    out = Path(out)
    res = StageResult("admissible", "Section 6.2: admissible gaits (Figs. 20-23) and the triangle claim")
    paper_res = resolution or (0.25 if quick else 0.05)
    other_res = compare_resolution or (0.25 if quick else 0.1)
    expl_res = explore_resolution or (0.05 if quick else 0.01)
    cases = all_cases()
    lines = [
        f"Atlas: every gait of a grid within {margin:g} rad of region (22) ({paper_res:g} rad for the "
        f"paper's configuration, {other_res:g} rad for the others), one stability criterion "
        f"(docs/stability.md). Exploration: Eq. (26) along Eqs. (23)-(25) at {expl_res:g} rad, plain scan "
        "(k = 0, 1, 2, ... until the first unstable gait, Eq. (26) as written); the coarse-pass + bisection "
        "search (`tiltcas explore --method bisect`, which assumes no unstable gait between stable coarse "
        "points) was also run on each configuration, and each section says how often it gave the scan's "
        "alpha2M. The Section 6.2 claim is one claim with a sub-row per configuration; its verdict is "
        "the paper configuration's. Cells coloured by verdict or cause; "
        "blue: the Section 6.2 triangle; dashed: region (22); black: Condition (19) = 0; cyan: trim "
        "feasibility boundary. Configurations: paper or trim start, paper gains or the Hurwitz "
        "diagnostic set (3, 3, 1) (poles (s + 1)^3), and a 40 s flight as a check of the settling test.",
        "",
    ]
    summary: dict[str, dict] = {}
    ctx = AdmissibleContext(explore_resolution=expl_res)
    store = ResultStore(out / "store" / "admissible.sqlite")
    ex = make_executor(executor, workers)
    try:
        for name, config in configurations(duration):
            if names and name not in names:
                continue
            atlas_res = paper_res if name == "paper" else other_res
            flown = _fly(name, config, cases, ex, store, progress, expl_res, atlas_res, margin)
            _figures(res, out, name, config, flown, quick)
            res.data.append(write_atlas_csv(out / "data" / f"fig20_23_atlas_{name}.csv", flown.grid))
            outcome = ConfigurationOutcome(
                config, flown.checks, flown.explorations, sum(flown.covers.values()), atlas_res
            )
            ctx.outcomes[name] = outcome
            summary[name] = _summary(flown, config, atlas_res)
            lines += _section(name, flown, outcome)
    finally:
        ex.close()
        store.close()
    res.claims = CLAIMS.evaluate(ctx)
    data = out / "data" / "fig20_23_admissible.json"
    data.parent.mkdir(parents=True, exist_ok=True)
    data.write_text(json.dumps(summary, indent=1, default=str))
    res.data.append(data)
    res.markdown = "\n".join(lines)
    res.seconds = time.perf_counter() - t0
    return res


@dataclass(frozen=True)
class _Flown:
    """The flights of one configuration: explorations (scan and bisect), atlas, checks."""

    explorations: list[Exploration]
    bisect: list[Exploration]
    grid: list[AtlasCase]
    checks: list[TriangleCheck]
    covers: dict[Case, bool]
    key: str
    simulations: dict
    computed: int
    reused: int
    n_scan: int
    seconds: float
    explore_seconds: float

    def by_case(self, case: Case) -> list[Exploration]:
        return [e for e in self.explorations if e.case == case]


def _fly(name, config, cases, ex, store, progress, expl_res, atlas_res, margin) -> _Flown:
    """Explore (scan, then bisect for comparison) and map one configuration."""
    tc = time.perf_counter()
    runner = Runner(config, ex, store, progress=progress, desc=f"admissible {name}")
    try:
        expl = explore(cases, runner, expl_res, method="scan")
        t_expl = time.perf_counter() - tc
        n_scan = runner.computed + runner.reused
        bisect = explore(cases, runner, expl_res, method="bisect")  # measured comparison only
        grid = atlas(cases, runner, atlas_res, margin)
    finally:
        runner.close()
    covers = {c: exploration_covers_triangle([e for e in expl if e.case == c]) for c in cases}
    return _Flown(
        expl,
        bisect,
        grid,
        [check_triangle(g) for g in grid],
        covers,
        runner.key,
        runner.describe(),
        runner.computed,
        runner.reused,
        n_scan,
        time.perf_counter() - tc,
        t_expl,
    )


def _figures(res: StageResult, out: Path, name: str, config: SweepConfig, flown: _Flown, quick: bool) -> None:
    """Figs. 20-23 of one configuration (suffixed by its name unless it is the paper's)."""
    suffix = "" if name == "paper" else f"_{name}"
    for fam in FAMILIES.values():
        part = [g for g in flown.grid if g.case.family == fam.name]
        num = fam.figures[3]
        title = (
            f"Fig. {num}: admissible (alpha2, alpha4), {fam.name} family (alpha1 = "
            f"{fam.ratio:g} alpha3) - configuration {name}: {config.label}"
        )
        res.figures += atlas_figure(
            part,
            out / f"fig{num}_admissible_{fam.name}{suffix}",
            title,
            flown.explorations,
            overlay_points=81 if quick else 161,
        )


def _bisect_comparison(flown: _Flown) -> dict:
    """How often the bisection search gave the scan's alpha2M, and at what cost."""
    pairs = list(zip(flown.explorations, flown.bisect, strict=True))
    missed = [(a, b) for a, b in pairs if a.alpha2M != b.alpha2M]
    return {
        "directions": len(pairs),
        "same_alpha2M": len(pairs) - len(missed),
        "scan_gaits": sum(e.n_evaluated for e in flown.explorations),
        "bisect_gaits": sum(e.n_evaluated for e in flown.bisect),
        "differ": [
            {"case": a.case.label, "direction": a.direction.name, "scan": a.alpha2M, "bisect": b.alpha2M}
            for a, b in missed
        ],
    }


def _summary(flown: _Flown, config: SweepConfig, atlas_res: float) -> dict:
    """The JSON entry of one configuration in ``fig20_23_admissible.json``."""
    return {
        "config": config.to_dict(),
        "config_key": flown.key,
        "resolution": atlas_res,
        "seconds": flown.seconds,
        "explore_seconds": flown.explore_seconds,
        "simulations": flown.simulations,
        "explore_method": "scan",
        "bisect_comparison": _bisect_comparison(flown),
        "cases": [
            {
                "label": c.case.label,
                **c.to_dict(),
                "exploration_covers": flown.covers[c.case],
                "explorations": [e.to_dict() for e in flown.by_case(c.case)],
            }
            for c in flown.checks
        ],
    }


def _section(name: str, flown: _Flown, outcome: ConfigurationOutcome) -> list[str]:
    """The report section of one configuration: counts, bisection, the per-case table."""
    checks, expl = flown.checks, flown.explorations
    compare = _bisect_comparison(flown)
    missed = compare["differ"]
    config = outcome.config
    lines = [
        f"### Configuration `{name}`: {config.label}",
        "",
        f"Atlas at {outcome.atlas_resolution:g} rad. {flown.computed} flights simulated, {flown.reused} "
        f"from the store, {flown.seconds:.1f} s (scan exploration {flown.explore_seconds:.1f} s, "
        f"{flown.n_scan} flights). Our atlas agrees with Section 6.2 on "
        f"{len(checks) - len(outcome.differ)} of {len(checks)} cases.",
        "",
        f"Bisection (coarse pass every 5 steps) against the scan, measured here: the same alpha2M on "
        f"{compare['same_alpha2M']} of {compare['directions']} directions, with {compare['bisect_gaits']} "
        f"gaits looked at instead of {compare['scan_gaits']}"
        + (
            ""
            if not missed
            else "; it differs on "
            + ", ".join(
                f"{m['case']} Eq. ({m['direction']}) (scan {_fmt(m['scan'])}, bisect {_fmt(m['bisect'])})"
                for m in missed[:6]
            )
            + (" ..." if len(missed) > 6 else "")
        )
        + ". The table uses the scan.",
        "",
        "| case | alpha2M (23) | (24) | (25) | first failure along (23) / (24) / (25) | triangle "
        "stable | contains | paper | agrees | causes in the triangle |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in checks:
        ex3 = flown.by_case(c.case)
        first = " / ".join(e.first_unstable.reason if e.first_unstable else "-" for e in ex3)
        lines.append(
            f"| {c.case.label} | "
            + " | ".join(_fmt(e.alpha2M) for e in ex3)
            + f" | {first} | {c.n_stable}/{c.n_points} | {c.contains} | {c.expected} | "
            f"{'yes' if c.agrees else '**no**'} | "
            + ", ".join(f"{k} x{v}" for k, v in list(c.causes.items())[:3])
            + " |"
        )
    failures = [
        (e.case.label + f" along Eq. ({e.direction.name})", e.first_unstable)
        for e in expl
        if e.first_unstable is not None
    ]
    failures += [
        (c.case.label + " in the triangle", c.nearest_failure)
        for c in checks
        if c.nearest_failure is not None
    ]
    lines += ["", "What fails, one example per cause (cause and detail of the verdict):", ""]
    lines += [f"- {x}" for x in _examples(failures)] + [""]
    if config.start == "trim":
        lines += [
            f"A sub-row of the Section 6.2 claim (its verdict is the paper start's): {outcome.ours()}"
            f"{trim_caveat(checks)}. Cases failing the triangle: {case_failures(checks)}.",
            "",
        ]
    return lines
