"""Stage ``robust_laws``: gait laws that fly on an uncertain vehicle.

The robust atlas of the vehicle stage answers "no" for the paper's law: with a 10 %
parameter spread no grid gait stays stable on every variant. This stage flies the same
question for the three laws of :mod:`tiltcas.model.laws` (paper, integral, INDI), each from
the level hover trim of the nominal vehicle (the ``trim`` start: the model error is the only
disturbance), with the same designed closed-loop pole for all three: the paper law the
Hurwitz diagnostic gains (3, 3, 1) = (s + 1)^3 on the attitude (altitude (10, 5, 10), the
paper's), the new laws the pole placement of :func:`tiltcas.model.laws.default_gains` at
s = -1 for every loop. A fourth row flies the integral law with the gains ``tiltcas tune``
chooses for Gait 1 on the same variants (:func:`tiltcas.sweep.tune.tune`, continuous loop),
applied to every gait: the pipeline a user would follow. Nothing is tuned per gait.

Conditions, each on the same N variants (scrambled Halton, seed 0) of a 10 % spread of
m, I, K_f, K_m, L on the paper's plant: continuous control; a 250 Hz sampled controller
with one sample of delay and measurement noise of 0.002 (rad, m, rad/s); motor limits
[100, 1000] rad/s and 1e4 rad/s^2. The reference of each law is its own idealised flight:
the claims count the grid gaits a law flies stably on the idealised vehicle and how many
of them stay stable on every variant, counting apart the gaits whose level hover trim some
variant cannot hold (a reversed or stopped propeller, or a speed beyond the motor limits:
no gait law holds that vehicle level). Gaits 1 and 2 are also flown on a rigid vehicle with
+10 % mass and -10 % K_f, and on a plant tiltcas did not write: RotorPy's multirotor with
tilted rotors (:mod:`tiltcas.flight.rotorpy_flight`), its default motor time constant and
aerodynamics, each law exported as C and flown at 250 Hz from the start of Section 5.3
(a quick run: Gait 1 only).
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from pathlib import Path

import numpy as np

from tiltcas.conditions.families import all_cases
from tiltcas.errors import TiltcasError
from tiltcas.experiments.robust_laws_claims import CLAIMS, CONDITIONS, LAWS, LawCondition, LawsContext
from tiltcas.flight.vehicles import ActuatorLimits, ControlTiming, ParameterErrors, PlantOptions, Spread
from tiltcas.model.laws import ControlLaw, default_gains
from tiltcas.model.params import GAIT_1, GAIT_2, Gains, SimulationConfig
from tiltcas.report import StageResult
from tiltcas.sweep.atlas_plots import robust_figure
from tiltcas.sweep.executors import Runner, make_executor
from tiltcas.sweep.explore import SweepConfig
from tiltcas.sweep.robust import robust_atlas, trim_on_every_variant, variant_configs
from tiltcas.sweep.store import ResultStore

__all__ = [
    "SPREAD",
    "TIMING",
    "LIMITS",
    "ROTORPY_RATE",
    "ROTORPY_TOLERANCES",
    "law_config",
    "rotorpy_rows",
    "run",
]

#: The parameter spread of every condition.
SPREAD = Spread((("m", 0.1), ("I", 0.1), ("Kf", 0.1), ("Km", 0.1), ("L", 0.1)))
#: The sampled controller of condition ``sampled``.
TIMING = ControlTiming(250.0, 1, 0.002, 0)
#: The motor limits of condition ``limits`` (those of the vehicle stage).
LIMITS = ActuatorLimits((100.0, 1000.0), 1.0e4)
#: The paper law's gains here: the vehicle stage's Hurwitz diagnostic gains.
PAPER_GAINS = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)
#: Control rate of the RotorPy flights, Hz.
ROTORPY_RATE = 250.0
#: (rtol, atol) of RotorPy's RK45 here: the final states differ from those at tiltcas's
#: default (1e-9, 1e-9) by about 2e-6 on a 10 s INDI flight of Gait 1, at 2.5x less time.
ROTORPY_TOLERANCES = (1e-6, 1e-8)


def _gains_text(law: str, tuned=None) -> str:
    if law == "paper":
        return "(3, 3, 1), altitude (10, 5, 10)"
    if law == "integral_tuned":
        p = tuned.params
        g, ki = tuned.gains, tuned.law.integral_gains
        return (
            f"attitude ({g.kp1[0]:.3g}, {g.kp2[0]:.3g}, {g.kp3[0]:.3g}), ki {ki[0]:.3g}; altitude "
            f"({g.kpz1:.3g}, {g.kpz2:.3g}, {g.kpz3:.3g}), ki {ki[3]:.3g} (poles at -{p['pole']:.3g}, "
            f"-{p['pole_z']:.3g}: tiltcas tune on Gait 1, {len(tuned.variants)} variants)"
        )
    g, ki = default_gains(law)
    text = f"({g.kp1[0]:g}, {g.kp2[0]:g}, {g.kp3[0]:g})"
    return text + (f", ki {ki[0]:g}" if ki else "") + " on every loop (poles at -1)"


def law_config(law: str, backend: str, tuned=None) -> SweepConfig:
    """The idealised-vehicle configuration of a law (trim start, 20 s); ``tuned``: a TuneResult."""
    if law == "integral_tuned":
        control, gains = tuned.law, tuned.gains
    else:
        gains, ki = (PAPER_GAINS, None) if law == "paper" else default_gains(law)
        control = ControlLaw(law, ki=ki)
    return SweepConfig(
        start="trim",
        gains=gains,
        simulation=SimulationConfig(duration=20.0),
        backend=backend,
        law=control,
    )


def _condition(base: SweepConfig, key: str, n: int, seed: int) -> list[SweepConfig]:
    if key == "sampled":
        base = base.with_spec(timing=TIMING)
    elif key == "limits":
        base = base.with_spec(plant=PlantOptions(limits=LIMITS))
    return variant_configs(base, SPREAD, n, seed)


def _rotorpy_flight(job: tuple) -> dict:
    """One RotorPy flight of a law (a worker's task): its verdict and how long it took."""
    from tiltcas.flight.rotorpy_flight import RotorpyOptions, fly_rotorpy

    law, gains, gait = job
    t0 = time.perf_counter()
    rtol, atol = ROTORPY_TOLERANCES
    f = fly_rotorpy(
        gait, gains, law=law, control_rate=ROTORPY_RATE, options=RotorpyOptions(rtol=rtol, atol=atol)
    )
    v = f.result.verdict
    return {
        "stable": bool(v.stable),
        "reason": "stable" if v.stable else str(v.cause),
        "t_fail": v.t_fail,
        "detail": v.detail,
        "seconds": time.perf_counter() - t0,
    }


def rotorpy_rows(jobs: dict, cache: Path, workers: int = 1) -> dict:
    """RotorPy flights ``{key: (law, gains, gait)}`` -> ``{key: outcome}``, resumable.

    Each outcome is written to ``cache`` (JSON) as it arrives, so an interrupted stage flies
    only the rest when run again; keys whose law, gains or gait changed are flown again.
    Flights run in ``workers`` processes tied to this one (each builds its C laws once).
    """
    done: dict = {}
    if cache.exists():
        try:
            done = json.loads(cache.read_text())
        except (OSError, ValueError):
            done = {}
    sig = {
        k: repr((law.to_dict(), gains.as_vector().tolist(), list(gait)))
        for k, (law, gains, gait) in jobs.items()
    }
    out = {k: done[k]["outcome"] for k in jobs if k in done and done[k].get("job") == sig[k]}
    todo = [k for k in jobs if k not in out]

    def keep(k: str, outcome: dict) -> None:
        out[k] = outcome
        done[k] = {"job": sig[k], "outcome": outcome}
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_suffix(".tmp")
        tmp.write_text(json.dumps(done, indent=1, default=str))
        tmp.replace(cache)

    if workers > 1 and len(todo) > 1:
        from tiltcas.processes import process_pool

        with process_pool(min(workers, len(todo))) as pool:
            futures = {k: pool.submit(_rotorpy_flight, jobs[k]) for k in todo}
            for k, fut in futures.items():
                keep(k, fut.result())
    else:
        for k in todo:
            keep(k, _rotorpy_flight(jobs[k]))
    return out


class _RotorpyRows:
    """:func:`rotorpy_rows` in a thread of this process: ``result()`` waits for it.

    Without rotorpy or a C compiler the rows are not flown and ``result()`` says why.
    A daemon thread: an interrupted stage does not wait for RotorPy's flights (their
    workers die with this process; the finished ones are in the cache).
    """

    def __init__(self, jobs: dict, gaits: list, cache: Path, workers: int) -> None:
        import threading

        self.seconds = 0.0
        self._out: tuple = (None, "")
        self._error: BaseException | None = None
        t0 = time.perf_counter()
        try:
            from tiltcas.codegen import find_compiler
            from tiltcas.flight.rotorpy_plant import require_rotorpy

            require_rotorpy()
            find_compiler()
        except TiltcasError as exc:  # no rotorpy or no C compiler: the rows say why
            self._out, self._thread = (None, str(exc)), None
            return

        def fly() -> None:
            try:
                flown = rotorpy_rows(jobs, cache, workers)
                self._out = ({law: [flown[f"{law}/{n}"] for n, _ in gaits] for law, _ in LAWS}, "")
            except BaseException as exc:  # noqa: BLE001 - raised again by result()
                self._error = exc
            self.seconds = time.perf_counter() - t0

        self._thread = threading.Thread(target=fly, name="tiltcas-rotorpy-rows", daemon=True)
        self._thread.start()

    def result(self) -> tuple[dict | None, str]:
        """``(rows by law, "")``, or ``(None, why they were not flown)``."""
        if self._thread is not None:
            self._thread.join()
        if self._error is not None:
            raise self._error
        return self._out


def _summary(ideal, grid, configs) -> LawCondition:
    stable = robust = no_trim = total = 0
    judged = robust_judged = 0
    causes: Counter = Counter()
    for i, g in zip(ideal, grid, strict=True):
        was = i.fraction == 1.0
        now = g.fraction == 1.0
        trim = np.array([c == "start_failed" for c in i.top_cause])
        every = trim_on_every_variant(i.case, i.points, configs)
        stable += int(np.sum(was))
        robust += int(np.sum(was & now))
        judged += int(np.sum(was & every))
        robust_judged += int(np.sum(was & every & now))
        no_trim += int(np.sum(trim))
        total += len(was)
        causes.update(
            str(c) for c, w, n_, e in zip(g.top_cause, was, now, every, strict=True) if w and e and not n_
        )
    return LawCondition(stable, robust, no_trim, total, dict(causes), judged, robust_judged)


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
    """Claim rows per law: the robust grid under three conditions, Gaits 1 and 2 on a heavier vehicle.

    Parameters
    ----------
    out : str or Path
        Output directory (figures, data, store ``store/robust_laws.sqlite``: resumable).
    quick : bool
        CI: one case, the grid at 1.3 rad, 2 variants, the SX backend.
    executor, workers
        See :func:`tiltcas.sweep.executors.make_executor`.
    resolution : float, optional
        Grid step over region (22), rad (default 0.5; quick 1.3).
    n_variants : int, optional
        Plant variants (default 16; quick 2).
    seed : int
        Seed of the variants.
    progress : bool
        Progress bars.

    Returns
    -------
    StageResult
    """
    t0 = time.perf_counter()
    out = Path(out)
    res = StageResult("robust_laws", "Gait laws that fly on an uncertain vehicle")
    step = resolution or (1.3 if quick else 0.5)
    nv = n_variants or (2 if quick else 16)
    cases = all_cases()[:1] if quick else all_cases()
    backend = "sx" if quick else "auto"
    store = ResultStore(out / "store" / "robust_laws.sqlite")
    ex = make_executor(executor, workers)
    runners: list[Runner] = []
    grid: dict = {}
    gaits: dict = {}
    seconds: dict = {}
    atlases: dict = {}

    def evaluate_for(config: SweepConfig) -> Runner:
        r = Runner(config, ex, store, progress=progress, desc=f"laws {desc}")
        runners.append(r)
        return r

    from tiltcas.sweep.tune import tune

    # The tuned row: tiltcas tune's gains for Gait 1 on the same spread (continuous loop).
    tuned = tune(GAIT_1, "integral", SPREAD, nv, seed, config=SimulationConfig(duration=20.0))
    # Gaits 1 and 2 on RotorPy's plant, each law exported as C (the gains of its grid rows):
    # started here, in worker processes beside the grid's flights (they need only the tuned
    # gains); their outcomes are collected after the grid.
    rp_gaits = [("Gait 1", GAIT_1)] if quick else [("Gait 1", GAIT_1), ("Gait 2", GAIT_2)]
    jobs = {}
    for law, _ in LAWS:
        cfg = law_config(law, backend, tuned)
        for name, gait in rp_gaits:
            jobs[f"{law}/{name}"] = (cfg.law, cfg.gains, tuple(gait))
    n_workers = 1 if executor == "serial" else (workers or os.cpu_count() or 1)
    background = _RotorpyRows(jobs, rp_gaits, out / "store" / "robust_laws_rotorpy.json", n_workers)
    try:
        for law, law_label in LAWS:
            base = law_config(law, backend, tuned)
            tl = time.perf_counter()
            desc = f"{law} ideal"
            ideal = robust_atlas(cases, evaluate_for, [base], step, 0.0)
            for key, label in CONDITIONS:
                desc = f"{law} {key}"
                configs = _condition(base, key, nv, seed)
                atlas = robust_atlas(cases, evaluate_for, configs, step, 0.0)
                grid[(law, key)] = _summary(ideal, atlas, configs)
                atlases[(law, key)] = atlas
                if key == "spread" or not quick:  # a quick run draws one figure per law
                    title = f"{law_label}: fraction of {nv} plant variants stable - {label}; trim start"
                    res.figures += robust_figure(atlas, out / f"robust_laws_{law}_{key}", title)
            desc = f"{law} gaits"
            heavy = base.with_spec(
                plant=PlantOptions("rigid", errors=ParameterErrors({"m": 0.1, "Kf": -0.1}))
            )
            gaits[law] = evaluate_for(heavy)([GAIT_1, GAIT_2])
            seconds[law] = time.perf_counter() - tl
    finally:
        for r in runners:
            r.close()
        ex.close()
        store.close()

    rotorpy, rotorpy_note = background.result()  # the RotorPy flights started before the grid
    seconds["rotorpy"] = background.seconds

    gains_text = {law: _gains_text(law, tuned) for law, _ in LAWS}
    ctx = LawsContext(
        grid,
        gaits,
        gains_text,
        nv,
        len(cases),
        step,
        quick,
        rotorpy,
        tuple(n for n, _ in rp_gaits),
        ROTORPY_RATE,
    )
    res.claims.extend(CLAIMS.evaluate(ctx))
    lines = [
        f"The gait laws on the region (22) grid at {step:g} rad ({len(cases)} cases), trim start, 20 s "
        f"flights, each on the idealised vehicle and on {nv} plant variants of a 10 % spread of m, I, K_f, "
        "K_m, L (scrambled Halton, seed 0). Per law and condition: the grid gaits it flies stably on the "
        "idealised vehicle, those of them whose level hover trim every variant can hold, and how many of "
        "those stay stable on every variant. The last law is the integral law with the gains tiltcas tune "
        "chose for Gait 1 on the same variants.",
        "",
        "| law | gains | condition | stable on the idealised vehicle | of those, trim on every variant "
        "| of those, stable on every variant | no trim | time |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for law, law_label in LAWS:
        for key, label in CONDITIONS:
            c = grid[(law, key)]
            frac = "-" if c.fraction is None else f"{100 * c.fraction:.1f} %"
            lines.append(
                f"| {law_label} | {gains_text[law]} | {label} | {c.ideal_stable}/{c.total} | {c.judged} | "
                f"{c.robust_judged} ({frac}) | {c.no_trim} | {seconds[law]:.0f} s (law total) |"
            )
    lines += [
        "",
        "Gaits 1 and 2 on a rigid vehicle with +10 % mass and -10 % K_f: "
        + "; ".join(
            f"{label}: " + ", ".join("stable" if o.stable else o.reason for o in gaits[law])
            for law, label in LAWS
        )
        + ".",
        "",
        "RotorPy's multirotor with tilted rotors (its default motor time constant and aerodynamics), "
        f"each law exported as C at {ROTORPY_RATE:g} Hz, 20 s from the start of Section 5.3 (RK45 at rtol "
        f"{ROTORPY_TOLERANCES[0]:g}, atol {ROTORPY_TOLERANCES[1]:g}): "
        + (
            "; ".join(
                f"{label}: "
                + ", ".join(
                    f"{name} " + ("stable" if o["stable"] else f"{o['reason']} at {o['t_fail']:.2f} s")
                    for (name, _), o in zip(rp_gaits, rotorpy[law], strict=True)
                )
                for law, label in LAWS
            )
            + f" ({seconds['rotorpy']:.0f} s)."
            if rotorpy is not None
            else f"not flown: {rotorpy_note}."
        ),
        "",
        "Figures: `robust_laws_<law>_<condition>.png`, each gait coloured by the fraction of variants "
        "stable (a quick run draws the spread condition only).",
        "",
    ]
    data = out / "data" / "robust_laws.json"
    data.parent.mkdir(parents=True, exist_ok=True)
    summary = {
        "resolution": step,
        "n_variants": nv,
        "cases": len(cases),
        "laws": {
            law: {
                "gains": gains_text[law],
                "seconds": seconds[law],
                "gaits": [o.reason for o in gaits[law]],
                "rotorpy": None if rotorpy is None else rotorpy[law],
                "conditions": {
                    key: {
                        "ideal_stable": grid[(law, key)].ideal_stable,
                        "robust": grid[(law, key)].robust,
                        "judged": grid[(law, key)].judged,
                        "robust_judged": grid[(law, key)].robust_judged,
                        "no_trim": grid[(law, key)].no_trim,
                        "total": grid[(law, key)].total,
                        "fraction": grid[(law, key)].fraction,
                        "causes": grid[(law, key)].causes,
                        "configs": [
                            c.to_dict() for c in _condition(law_config(law, backend, tuned), key, nv, seed)
                        ],
                    }
                    for key, _ in CONDITIONS
                },
            }
            for law, _ in LAWS
        },
    }
    data.write_text(json.dumps(summary, indent=1, default=str))
    res.data.append(data)
    res.markdown = "\n".join(lines)
    res.seconds = time.perf_counter() - t0
    return res
