"""Stage ``dynamic_gaits``: moving gaits against the eight-input controllers on the same tracking tasks.

The flights, the table and the figure are :mod:`tiltcas.overactuated.track_compare`'s (the
code behind ``tiltcas track --compare``); this stage flies its tasks, writes the table,
the figures and the rows, and builds the claims with the registry :data:`CLAIMS`.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from tiltcas.model.params import StabilityCriteria
from tiltcas.overactuated.track_compare import (
    CONTROLLERS,
    LABELS,
    TASKS,
    compare_flights,
    fig_comparison,
    table_markdown,
    task_slug,
)
from tiltcas.report.claims import Claim, ClaimRegistry, StageResult

__all__ = ["CLAIMS", "QUICK_TASKS", "QUICK_DURATION", "QUICK_CONTROLLERS", "run"]

#: The claims of the dynamic_gaits stage (built from the rows of :func:`compare`).
CLAIMS = ClaimRegistry("dynamic_gaits")

#: The quick run (CI): one task, short flights.
QUICK_TASKS: dict[str, list[str]] = {"circle 1 10": ["circle", "1", "10"]}
QUICK_DURATION = 0.3
#: Controllers of the quick run: the NMPC's build and first converged solve cost seconds,
#: so it flies in the default run only.
QUICK_CONTROLLERS: tuple[str, ...] = ("gait_position", "oafl", "oafl_qp")


class DynamicGaitsContext:
    """The rows of :func:`compare` and the run's settings, for :data:`CLAIMS`."""

    def __init__(self, rows: list[dict], duration: float, quick: bool) -> None:
        self.rows, self.duration, self.quick = rows, duration, quick

    def of(self, controller: str) -> list[dict]:
        """The rows of one controller."""
        return [r for r in self.rows if r["controller"] == controller]


@CLAIMS.register
def level_translation(ctx: DynamicGaitsContext) -> Claim | None:
    """The position gait law translates a level body with servo-speed tilt rates."""
    gait = ctx.of("gait_position")
    if not gait:
        return None
    rate = max(r["max_abs_alpha_dot"] for r in gait)
    level = max(r["max_abs_attitude"] for r in gait)
    ok = rate <= 2.0 + 1e-9 and level < 1e-6 and all(r["verdict"] == "stable" for r in gait)
    errs = ", ".join(f"{r['task']} {r['rms_position_error']:.3g} m" for r in gait)
    from tiltcas.track.tracker import HURWITZ_GAINS

    g = HURWITZ_GAINS
    kp = f"({g.kp1[0]:g}, {g.kp2[0]:g}, {g.kp3[0]:g})"
    return Claim(
        claim="A moving gait translates the vehicle with a level body (the dynamic gait the paper's "
        "last sentence announces), with tilt rates within a servo's bound: position gait law with "
        f"gains {kp} from the hover trim, idealised plant",
        source="Section 7 (last sentence: a periodical gait to track a more complicated reference)",
        ours=f"position law, {ctx.duration:g} s flights: max |alpha'| {rate:.3g} rad/s (bound 2), "
        f"max |phi|, |theta| {level:.2g} rad, rms error {errs}",
        config="tiltcas track --gait-law position, defaults" + (" (quick run)" if ctx.quick else ""),
        verdict="reproduced" if ok else "differs",
        reason="" if ok else "the rate bound, the level attitude or stability was not kept",
        summary=f"level translation, max |alpha'| {rate:.2g} rad/s",
        numbers={"max_abs_alpha_dot": rate, "max_abs_attitude": level},
    )


@CLAIMS.register
def eight_input_tilt_rates(ctx: DynamicGaitsContext) -> Claim | None:
    """Section 6.3: the eight-input controllers move the tilts over-rapidly, on the tracking tasks too."""
    gait = ctx.of("gait_position")
    others = [c for c in ("oafl", "oafl_qp", "nmpc") if ctx.of(c)]
    if not gait or not others:
        return None
    g_travel = max(r["tilt_travel"] for r in gait)
    g_rate = max(r["max_abs_alpha_dot"] for r in gait)
    parts, fast = [], []
    for c in others:
        rows = ctx.of(c)
        rate = max(r["max_abs_alpha_dot"] for r in rows)
        travel = max(r["tilt_travel"] for r in rows)
        err = max(r["rms_position_error"] for r in rows)
        parts.append(
            f"{c}: max |alpha'| {rate:.3g} rad/s, tilt travel up to {travel:.3g} rad, "
            f"rms error up to {err:.3g} m"
        )
        fast.append((c, rate > 2.0 and travel > g_travel))
    ok = all(f for _, f in fast)
    slow = [c for c, f in fast if not f]
    return Claim(
        claim="The eight-input controllers move the tilts over-rapidly and intensively",
        source="Section 6.3",
        ours="; ".join(parts)
        + f" (position gait law: {g_rate:.3g} rad/s, {g_travel:.3g} rad), {ctx.duration:g} s flights",
        config="compare's settings: pinv 1e-4 s RK4, QP 1 ms, NMPC RTI 20 ms; time-varying reference",
        verdict="reproduced" if ok else "differs",
        reason=""
        if ok
        else ", ".join(slow) + " stayed within 2 rad/s or moved the tilts less than the gait law",
        summary="eight-input tilt rates "
        + ", ".join(f"{c} {max(r['max_abs_alpha_dot'] for r in ctx.of(c)):.3g}" for c in others)
        + " rad/s",
    )


def run(out: str | Path = "out/dynamic_gaits", quick: bool = False) -> StageResult:
    """The comparison stage: table, figures, claims.

    The figures: tracking error against tilt rate and travel (``dynamic_gaits_comparison``),
    and per task the X-Y path and the tilts of each controller
    (``dynamic_gaits_paths_<task>``).

    Parameters
    ----------
    out : path
        Output directory.
    quick : bool
        One task (:data:`QUICK_TASKS`), :data:`QUICK_DURATION` s flights of
        :data:`QUICK_CONTROLLERS`, instead of :data:`TASKS` over 20 s by every controller.

    Returns
    -------
    StageResult
    """
    from tiltcas.flight.plots import save_figure

    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    duration = QUICK_DURATION if quick else 20.0
    # The quick run's flights are shorter than the default 2 s settling window: judged over the
    # whole flight, said so (the full run keeps the default criteria).
    criteria = StabilityCriteria(settle_window=duration) if quick else StabilityCriteria()
    # The (task, controller) flights side by side on every core (the same rows as one by one).
    rows, series = compare_flights(
        duration,
        *((QUICK_TASKS, QUICK_CONTROLLERS) if quick else (TASKS, CONTROLLERS)),
        criteria=criteria,
        workers=os.cpu_count() or 1,
    )
    data = out / "dynamic_gaits.json"
    data.write_text(json.dumps(rows, indent=2))
    figs = save_figure(fig_comparison(rows), out / "dynamic_gaits_comparison", ("png", "pdf"))
    from tiltcas.track.plots import fig_controller_paths

    for task, per in series.items():
        rates = {r["controller"]: r["max_abs_alpha_dot"] for r in rows if r["task"] == task}
        flown = {LABELS[c] + f"\nmax |alpha'| {rates[c]:.3g} rad/s": per[c] for c in per if c != "reference"}
        fig = fig_controller_paths(task, per["reference"], flown)
        figs += save_figure(fig, out / f"dynamic_gaits_paths_{task_slug(task)}", ("png", "pdf"))
    claims = CLAIMS.evaluate(DynamicGaitsContext(rows, duration, quick))
    md = "## Dynamic gaits against the eight-input controllers\n\n" + table_markdown(rows)
    return StageResult("dynamic_gaits", "Dynamic gaits", figs, [data], claims, md, time.perf_counter() - t0)
