"""Stage ``vehicle``: whether the admissible region survives a real vehicle.

The paper's claims (Gaits 1 and 2 of Section 6.1 stable; Section 6.2: every case but
(alpha1, alpha3) = (0.2, 0.4) stable on the triangle (-1.3, 1.3), (1.3, -1.3), (1, 1))
flown again on vehicles that depart from the paper's idealisation, one departure at a time:

(a) rigid plant (omega x I omega) with the paper's design;
(b) rigid plant with the rigid design (the law cancels omega x I omega);
(c) motor limits: |varpi_i| in [100, 1000] rad/s, |varpi_i'| <= 1e4 rad/s^2;
(d) 10 % parameter spread on m, I_B (all moments together), K_f, K_m, L: N seeded
    plant variants (:mod:`tiltcas.sweep.robust`);
(e) a 500 Hz sampled controller (zero-order hold) with one sample of delay.

Every condition uses the paper's start and the Hurwitz diagnostic gains (3, 3, 1)
(:data:`tiltcas.experiments.admissible.HURWITZ`, the admissible stage's diagnostic
configuration, on which Gaits 1 and 2 are stable on the idealised vehicle); that idealised
case is flown too, as the reference of each row. The motor numbers of (c) are an assumption of ours (a small
quadrotor's motor: hover at about 360 rad/s, about three times that at full throttle, a
time constant of some 0.1 s), not the paper's. Nothing here is tuned: a row that fails
says how, with the cause the stability criterion names.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tiltcas.conditions.families import TRIANGLE_62, all_cases
from tiltcas.experiments.vehicle_claims import CLAIMS, CONDITIONS, ConditionResult, VehicleContext, gait_text
from tiltcas.flight.vehicles import ActuatorLimits, ControlTiming, PlantOptions, Spread
from tiltcas.model.params import GAIT_1, GAIT_2, SimulationConfig
from tiltcas.report import StageResult
from tiltcas.sweep.atlas import in_triangle, paper_expects_triangle
from tiltcas.sweep.atlas_plots import robust_figure
from tiltcas.sweep.executors import Runner, make_executor
from tiltcas.sweep.explore import SweepConfig
from tiltcas.sweep.robust import RobustCase, robust_atlas, variant_configs
from tiltcas.sweep.store import ResultStore

__all__ = ["CONDITIONS", "SPREAD_D", "LIMITS_C", "conditions", "run"]

#: Motor limits of condition (c) (our assumption, see the module docstring).
LIMITS_C = ActuatorLimits((100.0, 1000.0), 1.0e4)
#: Parameter spread of condition (d): 10 % on m, I_B, K_f, K_m, L.
SPREAD_D = Spread((("m", 0.1), ("I", 0.1), ("Kf", 0.1), ("Km", 0.1), ("L", 0.1)))


def conditions(base: SweepConfig, n_variants: int, seed: int = 0) -> dict[str, list[SweepConfig]]:
    """The sweep configurations of each condition (one, or the variants of (d))."""
    return {
        "a": [base.with_spec(plant=PlantOptions("rigid"))],
        "b": [base.with_spec(plant=PlantOptions("rigid"), design="rigid")],
        "c": [base.with_spec(plant=PlantOptions(limits=LIMITS_C))],
        "d": variant_configs(base, SPREAD_D, n_variants, seed),
        "e": [base.with_spec(timing=ControlTiming(500.0, 1))],
    }


# --------------------------------------------------------------------------- stage
def _triangle(results: Sequence[RobustCase]) -> tuple[int, int, list[str]]:
    """Cases stable on the whole triangle on every variant, agreement with the paper, failures."""
    contains, agree, notes = 0, 0, []
    for res in results:
        mask = in_triangle(res.points, TRIANGLE_62)
        full = bool(np.all(res.fraction[mask] == 1.0))
        contains += full
        agree += full == paper_expects_triangle(res.case)
        if not full:
            worst = int(np.argmin(np.where(mask, res.fraction, 2.0)))
            a2, a4 = res.points[worst]
            notes.append(
                f"{res.case.label}: {int(np.sum(res.fraction[mask] < 1))}/{int(mask.sum())} triangle gaits "
                f"fail on some variant (worst ({a2:+.2f}, {a4:+.2f}): {res.fraction[worst]:.2f} stable, "
                f"{res.top_cause[worst]})"
            )
    return contains, agree, notes


def _changes(grid: Sequence[RobustCase], ideal: Sequence[RobustCase]) -> tuple[int, int, int]:
    """Grid gaits that lose stability (on some variant) and that gain it, against the idealised vehicle."""
    lost = gained = total = 0
    for g, i in zip(grid, ideal, strict=True):
        was = i.fraction == 1.0
        now = g.fraction == 1.0
        lost += int(np.sum(was & ~now))
        gained += int(np.sum(~was & now))
        total += len(now)
    return lost, gained, total


def run(
    out: str | Path = "out",
    quick: bool = False,
    executor: str = "processes",
    workers: int | None = None,
    resolution: float | None = None,
    n_variants: int | None = None,
    seed: int = 0,
    progress: bool = True,
) -> StageResult:
    """Claim rows (a)-(e) for Gaits 1 and 2 and the Section 6.2 triangle.

    Parameters
    ----------
    out : str or Path
        Output directory (figures, data, store ``store/vehicle.sqlite``: resumable).
    quick : bool
        CI: one case, atlas at 1.3 rad (the triangle's vertices and the origin), 2 variants,
        the SX backend.
    executor, workers
        See :func:`tiltcas.sweep.executors.make_executor`.
    resolution : float, optional
        Atlas grid step over region (22), rad (default 0.1; quick 1.3).
    n_variants : int, optional
        Plant variants of condition (d) (default 16; quick 2).
    seed : int
        Seed of the variants.
    progress : bool
        Progress bars.

    Returns
    -------
    StageResult
    """
    from tiltcas.experiments.admissible import HURWITZ

    t0 = time.perf_counter()
    out = Path(out)
    res = StageResult("vehicle", "Does the admissible region survive a real vehicle?")
    step = resolution or (1.3 if quick else 0.1)
    nv = n_variants or (2 if quick else 16)
    cases = all_cases()[:1] if quick else all_cases()
    base = SweepConfig(
        start="paper",
        gains=HURWITZ,
        simulation=SimulationConfig(duration=20.0),
        backend="sx" if quick else "auto",  # quick: no C compilation of the new formulations
    )
    plan = {"ideal": [base], **conditions(base, nv, seed)}
    labels = {"ideal": "idealised vehicle (the paper's model)", **dict(CONDITIONS)}
    store = ResultStore(out / "store" / "vehicle.sqlite")
    ex = make_executor(executor, workers)
    found: dict[str, dict] = {}
    runners: list[Runner] = []

    def evaluate_for(config: SweepConfig) -> Runner:
        r = Runner(config, ex, store, progress=progress, desc=f"vehicle {key}")
        runners.append(r)
        return r

    try:
        for key, configs in plan.items():
            tc = time.perf_counter()
            gaits = [evaluate_for(c)([GAIT_1, GAIT_2]) for c in configs]
            grid = robust_atlas(cases, evaluate_for, configs, step, 0.0)
            found[key] = {
                "gait1": [g[0] for g in gaits],
                "gait2": [g[1] for g in gaits],
                "grid": grid,
                "seconds": time.perf_counter() - tc,
                "configs": configs,
            }
            title = f"{labels[key]}: fraction of {len(configs)} plant variant(s) stable - {base.label}"
            res.figures += robust_figure(grid, out / f"vehicle_{key}_atlas", title)
    finally:
        for r in runners:
            r.close()
        ex.close()
        store.close()

    ideal = found["ideal"]
    c0, a0, n0 = _triangle(ideal["grid"])
    lines = [
        f"Gaits 1 and 2 and an atlas over region (22) at {step:g} rad ({len(cases)} cases), paper start, "
        f"gains (3, 3, 1), 20 s flights, one condition at a time; (d) flies {nv} plant variants "
        f"(scrambled Halton, seed {seed}) and colours each gait by the fraction of them that is stable. "
        f"Idealised vehicle (reference): Gait 1 {gait_text(ideal['gait1'])}, Gait 2 "
        f"{gait_text(ideal['gait2'])}; triangle stable for {c0}/{len(cases)} cases, agrees with the "
        f"paper on {a0}/{len(cases)}.",
        "",
        "| condition | Gait 1 | Gait 2 | cases stable on the triangle | agree with Section 6.2 | grid gaits "
        "that lose / gain stability vs idealised | time |",
        "|---|---|---|---|---|---|---|",
    ]
    summary, results = {}, {}
    for key, label in CONDITIONS:
        f = found[key]
        contains, agree, notes = _triangle(f["grid"])
        lost, gained, total = _changes(f["grid"], ideal["grid"])
        g1, g2 = gait_text(f["gait1"]), gait_text(f["gait2"])
        lines.append(
            f"| {label} | {g1} | {g2} | {contains}/{len(cases)} | {agree}/{len(cases)} | {lost} / {gained} "
            f"of {total} | {f['seconds']:.0f} s |"
        )
        results[key] = ConditionResult(
            label, f["gait1"], f["gait2"], contains, agree, notes, lost, gained, total
        )
        summary[key] = {
            "label": label,
            "configs": [c.to_dict() for c in f["configs"]],
            "gait1": [o.reason for o in f["gait1"]],
            "gait2": [o.reason for o in f["gait2"]],
            "triangle_contains": contains,
            "triangle_agree": agree,
            "grid_lost": lost,
            "grid_gained": gained,
            "seconds": f["seconds"],
            "cases": [g.to_dict() for g in f["grid"]],
        }
    ctx = VehicleContext(
        ConditionResult(labels["ideal"], ideal["gait1"], ideal["gait2"], c0, a0, n0),
        results,
        len(cases),
        step,
        quick,
        gains=(base.gains.kp1[0], base.gains.kp2[0], base.gains.kp3[0]),
        start=base.start,
        duration=base.simulation.duration,
    )
    res.claims.extend(CLAIMS.evaluate(ctx))
    lines += ["", "Figures: `vehicle_<condition>_atlas.png`, each gait coloured by the fraction stable.", ""]
    data = out / "data" / "vehicle_conditions.json"
    data.parent.mkdir(parents=True, exist_ok=True)
    data.write_text(json.dumps({"ideal_triangle_agree": a0, "conditions": summary}, indent=1, default=str))
    res.data.append(data)
    res.markdown = "\n".join(lines)
    res.seconds = time.perf_counter() - t0
    return res
