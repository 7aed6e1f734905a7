"""Figs. 20-23: admissible (alpha2, alpha4) of the 20 cases, and the Section 6.2 claim.

For each configuration of :data:`CONFIGURATIONS` (paper start or hover trim; the paper's
gains or the Hurwitz diagnostic set (3, 3, 1)) we

* search alpha2M of Eq. (26) along the directions (23)-(25) of every case
  (:func:`tiltcas.gait.explore`), the paper's own method, with the plain scan
  (``method="scan"``: k = 0, 1, 2, ... until the first unstable gait, Eq. (26) as
  written), and measure how the faster coarse-pass + bisection search
  (``method="bisect"``, which assumes no unstable island between stable coarse points)
  compares with it on the same flights;
* simulate every gait of a grid over region (22) and a margin beyond it
  (:func:`tiltcas.atlas.atlas`) and draw it family by family as Figs. 20-23, with the
  triangles of region (22) and of Section 6.2, the exploration end points, the singular
  curves of Condition (19) and the trim-feasible boundary where those are available;
* check the claim of Section 6.2, case by case (:func:`tiltcas.atlas.check_triangle`):
  all cases but (alpha1, alpha3) = (0.2, 0.4) stable on the triangle (-1.3, 1.3),
  (1.3, -1.3), (1, 1).

The claim is about the paper's set-up, whose start is |varpi| = 300 rad/s
(Section 5.3), so the claims table has one row per configuration with the paper's
start. From the hover trim every flight starts at its own gait's equilibrium, which
makes the check close to tautological (it tests where a trim with the required signs
exists and is held); what the trim configurations show is reported in the stage's
text and in the reason of the paper-start row with the same gains and flight time.

Nothing is tuned: thresholds, gains and starts are those of the configuration. All
flights go through the results store in ``<out>/store/admissible.sqlite``, so a rerun
(or a run interrupted and restarted) simulates only what is missing.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tiltcas.atlas import AtlasCase, TriangleCheck, atlas, check_triangle, exploration_covers_triangle
from tiltcas.executors import Runner, make_executor
from tiltcas.families import FAMILIES, REGION_22, TRIANGLE_62, Case, all_cases
from tiltcas.gains import analyse_gains
from tiltcas.gait import Exploration, Outcome, SweepConfig, explore
from tiltcas.params import Gains, SimulationConfig
from tiltcas.report import Claim, StageResult
from tiltcas.store import ResultStore

__all__ = [
    "run",
    "CONFIGURATIONS",
    "configurations",
    "atlas_figure",
    "write_atlas_csv",
    "CAUSE_COLOURS",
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

#: Colour of each cell by verdict / cause.
CAUSE_COLOURS: dict[str, str] = {
    "stable": "#2ca02c",
    "not_settled": "#f2d33c",
    "sign_change": "#d62728",
    "propeller_zero": "#ff7f0e",
    "attitude_limit": "#9467bd",
    "diverged": "#7f7f7f",
    "delta_ill_conditioned": "#000000",
    "not_finite": "#8c564b",
    "integrator_failure": "#e377c2",
    "start_failed": "#dddddd",
    "simulation_error": "#17becf",
}


def configurations(duration: float = 20.0) -> list[tuple[str, SweepConfig]]:
    """The configurations of :data:`CONFIGURATIONS` whose start the simulator knows."""
    from tiltcas.simulate import START_KINDS

    return [
        (name, SweepConfig(start=start, gains=gains, simulation=SimulationConfig(duration=d or duration)))
        for name, start, gains, d in CONFIGURATIONS
        if start in START_KINDS
    ]


# --------------------------------------------------------------------------- overlays
def _singular_curves(case: Case, window: tuple[float, float], n: int = 241) -> list[np.ndarray]:
    """Zero curves of Condition (19) for the case, if :mod:`tiltcas.regions` provides them."""
    try:
        from tiltcas.regions import case_slice_of, zero_curves
    except ImportError:
        return []
    return zero_curves(case_slice_of(case), window, n=n)


def _trim_margin(case: Case, window: tuple[float, float], n: int = 161):
    """Trim margin over the window from :mod:`tiltcas.trim` (its zero level is the boundary)."""
    try:
        from tiltcas.trim import trim_region
    except ImportError:
        return None
    return trim_region(case, n=n, window=window)


# --------------------------------------------------------------------------- figures
def _grid_image(result: AtlasCase) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    r = result.resolution
    idx = np.round(result.points / r).astype(int)
    lo, hi = idx.min(axis=0), idx.max(axis=0)
    names = list(CAUSE_COLOURS)
    img = np.full((hi[1] - lo[1] + 1, hi[0] - lo[0] + 1), np.nan)
    for (i, j), c in zip(idx - lo, result.causes, strict=True):
        img[j, i] = names.index(c) if c in names else names.index("simulation_error")
    x = (np.arange(lo[0], hi[0] + 2) - 0.5) * r
    y = (np.arange(lo[1], hi[1] + 2) - 0.5) * r
    return x, y, img, names


def atlas_figure(
    results: Sequence[AtlasCase],
    path: str | Path,
    title: str,
    explorations: Sequence[Exploration] = (),
    formats: Sequence[str] = ("png", "pdf"),
    overlay_points: int = 161,
) -> list[Path]:
    """One figure, a panel per case: each grid gait coloured by verdict or cause (Figs. 20-23).

    Drawn on the same axes: region (22) (dashed), the Section 6.2 triangle (blue), the
    alpha2M end points of Eq. (26) (white diamonds), the singular curves of
    Condition (19) (black) and the trim-feasible boundary (cyan) when available.

    Parameters
    ----------
    results : sequence of AtlasCase
        One per panel.
    path : str or Path
        Output file (suffix replaced by each format).
    title : str
        Figure title.
    explorations : sequence of Exploration
        End points to mark (matched to the panels by case).
    formats : sequence of str
        File formats.
    overlay_points : int
        Grid points per axis of the singular curves and the trim boundary.

    Returns
    -------
    list of Path
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from tiltcas.plots import save_figure

    n = len(results)
    ncol = min(n, 3)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(
        nrow, ncol, figsize=(4.2 * ncol, 4.1 * nrow + 1.0), squeeze=False, layout="constrained"
    )
    used: set[str] = set()
    names = list(CAUSE_COLOURS)
    cmap = ListedColormap([CAUSE_COLOURS[k] for k in names])
    for ax, res in zip(axes.flat, results, strict=False):
        x, y, img, _ = _grid_image(res)
        ax.pcolormesh(x, y, np.ma.masked_invalid(img), cmap=cmap, vmin=-0.5, vmax=len(names) - 0.5)
        used.update(res.causes)
        window = (float(min(x[0], y[0])), float(max(x[-1], y[-1])))
        for curve in _singular_curves(res.case, window, int(1.5 * overlay_points)):
            ax.plot(curve[:, 0], curve[:, 1], "k-", lw=1.0)
        trim = _trim_margin(res.case, window, overlay_points)
        if trim is not None and np.nanmin(trim.margin) < 0 < np.nanmax(trim.margin):
            ax.contour(trim.alpha2, trim.alpha4, trim.margin, levels=[0.0], colors="c", linewidths=1.4)
        for tri, style in ((REGION_22, "k--"), (TRIANGLE_62, "b-")):
            t = np.array([*tri, tri[0]])
            ax.plot(t[:, 0], t[:, 1], style, lw=1.2)
        for e in explorations:
            if e.case == res.case and e.alpha2M is not None:
                ax.plot([0, e.alpha2M], [0, e.alpha4M], "w-", lw=0.8)
                ax.plot(e.alpha2M, e.alpha4M, "wD", ms=5, mec="k")
        chk = check_triangle(res)
        ax.set_title(
            f"({res.case.alpha1:g}, {res.case.alpha3:g}): {chk.n_stable}/{chk.n_points} "
            "stable in the 6.2 triangle",
            fontsize=9,
        )
        ax.set_xlim(window)
        ax.set_ylim(window)
        ax.set_aspect("equal")
        ax.set_xlabel(r"$\alpha_2$ [rad]")
        ax.set_ylabel(r"$\alpha_4$ [rad]")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    handles = [Patch(color=CAUSE_COLOURS[k], label=k) for k in names if k in used]
    handles += [
        plt.Line2D([], [], color="k", ls="--", label="region (22)"),
        plt.Line2D([], [], color="b", label="Section 6.2 triangle"),
        plt.Line2D([], [], color="k", label="Condition (19) = 0"),
        plt.Line2D([], [], color="c", label="trim feasibility boundary"),
        plt.Line2D([], [], marker="D", color="w", mec="k", ls="", label=r"$\alpha_{2M}$, Eq. (26)"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5), fontsize=8)
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path, formats)


# --------------------------------------------------------------------------- data
def write_atlas_csv(path: Path, results: Sequence[AtlasCase]) -> Path:
    """One row per grid gait: case, (alpha2, alpha4), verdict, cause, propeller, t_fail, detail."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "family",
                "alpha1",
                "alpha3",
                "alpha2",
                "alpha4",
                "stable",
                "cause",
                "propeller",
                "t_fail",
                "detail",
            ]
        )
        for res in results:
            for (a2, a4), o in zip(res.points, res.outcomes, strict=True):
                w.writerow(
                    [
                        res.case.family,
                        res.case.alpha1,
                        res.case.alpha3,
                        f"{a2:.6g}",
                        f"{a4:.6g}",
                        int(o.stable),
                        o.cause or "",
                        o.propeller or "",
                        "" if o.t_fail is None else f"{o.t_fail:.4g}",
                        o.detail,
                    ]
                )
    return path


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


def _trim_caveat(checks: Sequence[TriangleCheck]) -> str:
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


def _case_failures(checks: Sequence[TriangleCheck]) -> str:
    """e.g. ``half (0.2, 0.4): start_failed x441/441``, for the cases that fail the triangle."""
    parts = []
    for c in checks:
        if not c.contains:
            top = ", ".join(f"{k} x{v}" for k, v in list(c.causes.items())[:2])
            parts.append(f"{c.case.label}: {top} of {c.n_points} triangle gaits")
    return "; ".join(parts) or "none"


def _trim_note(name: str, config: SweepConfig, checks: Sequence[TriangleCheck], paper_contains: int) -> str:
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
        text += "; failing from the trim: " + _case_failures(others)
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


def _why(config: SweepConfig, checks: Sequence[TriangleCheck], explorations: Sequence[Exploration]) -> str:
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
    elif config.gains == Gains():
        note = (
            "With the paper's gains the attitude error loops are (s + 1)(s^2 + 1), only marginally "
            "stable: the initial angular acceleration of a tilted gait at the paper's equal "
            "|varpi| = 300 rad/s leaves an undamped 1 rad/s oscillation (not_settled, mostly in psi), "
            "which on the plant grows through the Euler-rate approximation of Eq. (8) until a "
            "propeller speed crosses zero (sign_change) or the attitude reaches pi/2 (attitude_limit)."
        )
    else:
        k = config.gains.loops()["Z"]
        slow = min((p for p in np.roots([1.0, *k])), key=lambda p: -p.real)
        slow_z = (
            (
                f", so after {config.simulation.duration:g} s |Z error| can still exceed z_tol = "
                f"{config.criteria.z_tol:g} m (not_settled)"
            )
            if "not_settled" in causes | first
            else ""
        )
        note = (
            f"With Hurwitz attitude gains the attitude loops converge. The altitude loop is slow (poles "
            f"{slow.real:.2f} +- {abs(slow.imag):.2f}j for K_PZ = {k}){slow_z}. Away from the origin "
            "propeller speeds are driven through zero or diverge and attitudes reach pi/2."
        )
    return (
        f"{note} Unstable gaits inside the triangle fail by: {top or 'none'}; the first unstable gait "
        "along Eqs. (23)-(25) by: " + ", ".join(f"{k} x{v}" for k, v in first.most_common(4)) + "."
    )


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
        "alpha2M. The claims table has one row per paper-start configuration; the trim configurations "
        "are reported below and in the reason of those rows. Cells coloured by verdict or cause; "
        "blue: the Section 6.2 triangle; dashed: region (22); black: Condition (19) = 0; cyan: trim "
        "feasibility boundary. Configurations: paper or trim start, paper gains or the Hurwitz "
        "diagnostic set (3, 3, 1) (poles (s + 1)^3), and a 40 s flight as a check of the settling test.",
        "",
    ]
    summary: dict[str, dict] = {}
    done: dict[str, tuple] = {}
    store = ResultStore(out / "store" / "admissible.sqlite")
    ex = make_executor(executor, workers)
    try:
        for name, config in configurations(duration):
            if names and name not in names:
                continue
            atlas_res = paper_res if name == "paper" else other_res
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
            secs = time.perf_counter() - tc
            checks = [check_triangle(g) for g in grid]
            by_case = {c: [e for e in expl if e.case == c] for c in cases}
            suffix = "" if name == "paper" else f"_{name}"
            for fam in FAMILIES.values():
                part = [g for g in grid if g.case.family == fam.name]
                num = fam.figures[3]
                title = (
                    f"Fig. {num}: admissible (alpha2, alpha4), {fam.name} family (alpha1 = "
                    f"{fam.ratio:g} alpha3) - configuration {name}: {config.label}"
                )
                res.figures += atlas_figure(
                    part,
                    out / f"fig{num}_admissible_{fam.name}{suffix}",
                    title,
                    expl,
                    overlay_points=81 if quick else 161,
                )
            res.data.append(write_atlas_csv(out / "data" / f"fig20_23_atlas_{name}.csv", grid))
            agree = [c for c in checks if c.agrees]
            differ = [c for c in checks if not c.agrees]
            covers = {c: exploration_covers_triangle(by_case[c]) for c in cases}
            same = [a.alpha2M == b.alpha2M for a, b in zip(expl, bisect, strict=True)]
            missed = [(a, b) for a, b, ok in zip(expl, bisect, same, strict=True) if not ok]
            compare = {
                "directions": len(same),
                "same_alpha2M": sum(same),
                "scan_gaits": sum(e.n_evaluated for e in expl),
                "bisect_gaits": sum(e.n_evaluated for e in bisect),
                "differ": [
                    {
                        "case": a.case.label,
                        "direction": a.direction.name,
                        "scan": a.alpha2M,
                        "bisect": b.alpha2M,
                    }
                    for a, b in missed
                ],
            }
            summary[name] = {
                "config": config.to_dict(),
                "config_key": runner.key,
                "resolution": atlas_res,
                "seconds": secs,
                "explore_seconds": t_expl,
                "simulations": runner.describe(),
                "explore_method": "scan",
                "bisect_comparison": compare,
                "cases": [
                    {
                        "label": c.case.label,
                        **c.to_dict(),
                        "exploration_covers": covers[c.case],
                        "explorations": [e.to_dict() for e in by_case[c.case]],
                    }
                    for c in checks
                ],
            }
            lines += [
                f"### Configuration `{name}`: {config.label}",
                "",
                f"Atlas at {atlas_res:g} rad. {runner.computed} flights simulated, {runner.reused} from the "
                f"store, {secs:.1f} s (scan exploration {t_expl:.1f} s, {n_scan} flights). Our atlas agrees "
                f"with Section 6.2 on {len(agree)} of {len(checks)} cases.",
                "",
                f"Bisection (coarse pass every 5 steps) against the scan, measured here: the same alpha2M on "
                f"{sum(same)} of {len(same)} directions, with {compare['bisect_gaits']} gaits looked at "
                f"instead of {compare['scan_gaits']}"
                + (
                    ""
                    if not missed
                    else "; it differs on "
                    + ", ".join(
                        f"{a.case.label} Eq. ({a.direction.name}) (scan {_fmt(a.alpha2M)}, bisect "
                        f"{_fmt(b.alpha2M)})"
                        for a, b in missed[:6]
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
                ex3 = by_case[c.case]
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
            ours = (
                f"{sum(c.contains for c in checks)}/20 cases stable on the whole triangle; agrees on "
                f"{len(agree)}/20"
                + (f"; differs on {', '.join(c.case.label for c in differ)}" if differ else "")
                + "; exploration (Eq. 26, scan) reaches all three vertices for "
                f"{sum(covers.values())}/20 cases"
            )
            if config.start == "trim":
                lines += [
                    f"Not a row of the claims table (the claim is about the paper's start): {ours}"
                    f"{_trim_caveat(checks)}. Cases failing the triangle: {_case_failures(checks)}.",
                    "",
                ]
            done[name] = (config, checks, differ, expl, ours, atlas_res)
    finally:
        ex.close()
        store.close()
    for name, (config, checks, differ, expl, ours, atlas_res) in done.items():
        if config.start == "trim":
            continue
        trim = [
            (n, d)
            for n, d in done.items()
            if d[0].start == "trim" and d[0].gains == config.gains and d[0].simulation == config.simulation
        ]
        notes = [_trim_note(n, d[0], d[1], sum(c.contains for c in checks)) for n, d in trim]
        reason = " ".join(([_why(config, differ, expl)] if differ else []) + notes)
        res.claims.append(
            Claim(
                claim="All 20 cases but (alpha1, alpha3) = (0.2, 0.4) are stable on the triangle "
                "(-1.3, 1.3), (1.3, -1.3), (1, 1)",
                source="Section 6.2, Figs. 20-23",
                ours=ours,
                config=f"{name}: {config.label}, atlas {atlas_res:g} rad, exploration {expl_res:g} "
                "rad (scan)",
                verdict="reproduced" if not differ else "differs",
                reason=reason,
            )
        )
    data = out / "data" / "fig20_23_admissible.json"
    data.parent.mkdir(parents=True, exist_ok=True)
    data.write_text(json.dumps(summary, indent=1, default=str))
    res.data.append(data)
    res.markdown = "\n".join(lines)
    res.seconds = time.perf_counter() - t0
    return res
