"""Figs. 24-27 and the claims of Section 6.3: the eight-input controllers against the gait FL.

The paper flies "an over-actuated controller with eight control inputs" on the same
task and reports a faster response with less overshoot, bought with tilt angles that
change "over-rapidly and intensively". We fly the authors' reference configuration
(position-attitude FL, Moore-Penrose pseudo-inverse, gains 750/1875/1562 and
750/1500/2577.3, 1e-4 s fixed step, 6 s), the same law on the attitude-altitude
outputs (with the authors' and with the paper's gait gains), the FL with a bounded QP
allocation and an NMPC, against the gait FL of Gaits 1 and 2, from the paper's start
and a perturbed attitude, each with RK4 and with CVODES, and judge every flight with
the one stability criterion.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from tiltcas.experiments.overactuated_claims import CLAIMS, FAST_TILT_RATE, OAContext, fmt
from tiltcas.model.gains import analyse_loop
from tiltcas.model.params import Gains
from tiltcas.overactuated.compare import (
    DEFAULT_CONTROLLERS,
    PERTURBED_ATTITUDE,
    Comparison,
    Run,
    oa_start_state,
)
from tiltcas.overactuated.config import AUTHORS_DURATION, OAGains
from tiltcas.overactuated.simulate import FLLoop
from tiltcas.report import StageResult

__all__ = ["run", "metrics_table", "FAST_TILT_RATE"]


def metrics_table(runs: list[Run]) -> str:
    """Markdown table of the metrics, one row per flight (both integrators)."""
    head = (
        "| start | controller | integrator | verdict | settling 5% phi/theta/psi/Z [s] | "
        "overshoot phi/theta/psi [rad], Z [m] | excursion phi/theta/psi/Z | max abs alpha [rad] | "
        "max abs alpha-dot [rad/s] | "
        "tilt travel [rad] | effort [rad/s] | solve ms median/p95/max (CPU median/p95) |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for r in runs:
        m = r.metrics
        st = "/".join(fmt(m.settling_time[k]) for k in ("phi", "theta", "psi", "Z"))
        ov = "/".join(fmt(m.overshoot[k], 2) for k in ("phi", "theta", "psi", "Z"))
        ex = "/".join(fmt(m.excursion[k], 2) for k in ("phi", "theta", "psi", "Z"))
        verdict = m.verdict + ("" if m.cause is None else f" ({m.cause} at {m.t_fail:.3g} s)")
        sm = (
            "-"
            if not m.solve_ms or "median" not in m.solve_ms
            else f"{m.solve_ms['median']:.2f}/{m.solve_ms['p95']:.2f}/{m.solve_ms['max']:.2f}"
        )
        cpu = m.solve_cpu_ms or {}
        if "median" in cpu:  # the thread's CPU time: the wall time less the waits for a core
            sm += f" ({cpu['median']:.2f}/{cpu['p95']:.2f})"
        rows.append(
            f"| {m.start} | {m.controller} | {m.integrator} | {verdict} | {st} | {ov} | {ex} | "
            f"{fmt(m.max_abs_alpha)} | {fmt(m.max_abs_alpha_dot)} | {fmt(m.tilt_travel)} | "
            f"{fmt(m.control_effort, 4)} | {sm} |"
        )
    return head + "\n".join(rows) + "\n"


def _write_data(out: Path, runs: list[Run]) -> list[Path]:
    data_dir = out / "data"
    data_dir.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for r in runs:
        key = f"{r.start}_{r.controller}_{r.integrator}"
        f = r.flight
        step = max(1, int(round(1e-3 / max(np.median(np.diff(f.t)) if len(f.t) > 1 else 1e-3, 1e-12))))
        for name in ("t", "attitude", "position", "varpi", "alpha", "alpha_dot"):
            arrays[f"{key}_{name}"] = getattr(f, name)[::step]
    npz = data_dir / "fig24_27_overactuated.npz"
    np.savez_compressed(npz, **arrays)
    csv_path = data_dir / "fig24_27_metrics.csv"
    fields = [
        "start",
        "controller",
        "integrator",
        "verdict",
        "cause",
        "t_fail",
        *[f"settling_{k}" for k in ("phi", "theta", "psi", "Z", "all")],
        *[f"overshoot_{k}" for k in ("phi", "theta", "psi", "Z")],
        "max_abs_alpha",
        "max_abs_alpha_dot",
        "tilt_travel",
        "control_effort",
        "solve_ms_median",
        "solve_ms_p95",
        "solve_ms_max",
        "solve_cpu_ms_median",
        "solve_cpu_ms_p95",
    ]
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(fields)
        for r in runs:
            m = r.metrics
            sm, cpu = m.solve_ms or {}, m.solve_cpu_ms or {}
            w.writerow(
                [
                    m.start,
                    m.controller,
                    m.integrator,
                    m.verdict,
                    m.cause,
                    m.t_fail,
                    *[m.settling_time[k] for k in ("phi", "theta", "psi", "Z", "all")],
                    *[m.overshoot[k] for k in ("phi", "theta", "psi", "Z")],
                    m.max_abs_alpha,
                    m.max_abs_alpha_dot,
                    m.tilt_travel,
                    m.control_effort,
                    sm.get("median"),
                    sm.get("p95"),
                    sm.get("max"),
                    cpu.get("median"),
                    cpu.get("p95"),
                ]
            )
    js = data_dir / "fig24_27_metrics.json"
    js.write_text(json.dumps([r.metrics.to_dict() for r in runs], indent=1, default=float))
    return [npz, csv_path, js]


def run(
    out: str | Path = "out",
    quick: bool = False,
    duration: float | None = None,
    controllers: tuple[str, ...] = DEFAULT_CONTROLLERS,
) -> StageResult:
    """Fly the comparison and write Figs. 24-27, the data and the metrics table.

    Parameters
    ----------
    out : str or Path
        Output directory.
    quick : bool
        2 s flights instead of 6 s.
    duration : float, optional
        Flight time, s (default: the authors' 6 s, or 2 s with ``quick``).
    controllers : tuple of str
        Names of :data:`tiltcas.overactuated.controllers.CONTROLLERS` that fly in ``compare``.

    Returns
    -------
    StageResult
    """
    from tiltcas.flight.plots import save_figure
    from tiltcas.overactuated.plots import fig_altitude, fig_attitude, fig_speeds, fig_tilt

    t0 = time.perf_counter()
    out = Path(out)
    duration = duration if duration is not None else (2.0 if quick else AUTHORS_DURATION)
    res = StageResult("overactuated", "Section 6.3: the eight-input comparison controllers (Figs. 24-27)")
    # Round-off reruns of every configuration; --quick reruns only the authors' FL (the
    # Fig. 27 claim's runs) to keep the quick reproduction short.
    # The full run flies the 28 reruns in a worker process beside the base runs (the same
    # numbers, tested in the comparison's tests); the quick run's four too (1.5 s less).
    from tiltcas.codegen.vectorize import cpu_count

    workers = min(2, cpu_count())
    runs = Comparison().run(
        controllers, duration=duration, sensitivity=("oafl",) if quick else True, workers=workers
    )
    rk4 = [r for r in runs if r.integrator == "rk4"]
    for fig, name in (
        (fig_attitude(rk4), "fig24_attitude"),
        (fig_altitude(rk4), "fig25_altitude"),
        (fig_speeds(rk4), "fig26_speeds"),
        (fig_tilt(rk4), "fig27_tilt"),
    ):
        res.figures += save_figure(fig, out / name, ("png", "pdf"))  # beside Figs. 2-23
    res.data += _write_data(out, runs)

    g = OAGains()
    gait = Gains().loops()
    loops = [
        ("authors position", *g.position),
        ("authors attitude", *g.attitude),
        ("gait attitude", *gait["phi"]),
        ("gait altitude", *gait["Z"]),
    ]
    lines = [
        "Task: attitude-altitude regulation to zero (Section 5.3) from the paper's start and from the "
        f"perturbed attitude {PERTURBED_ATTITUDE} rad (same speeds). Metrics and definitions: "
        "`docs/overactuated.md`. Every flight is judged by the one stability criterion.",
        "",
        "Error polynomials s^3 + k1 s^2 + k2 s + k3 (Routh-Hurwitz, `tiltcas.model.gains.analyse_loop`):",
        "",
        "| loop | (k1, k2, k3) | poles | verdict |",
        "|---|---|---|---|",
    ]
    for name, k1, k2, k3 in loops:
        a = analyse_loop(name, k1, k2, k3)
        poles = ", ".join(f"{p.real:+.4g}{p.imag:+.3g}j" for p in a.poles)
        lines.append(f"| {name} | ({k1:g}, {k2:g}, {k3:g}) | {poles} | {a.verdict} |")
    lines += [
        "",
        "The authors' loops have one fast real pole near -748 rad/s (time constant 1.3 ms: the "
        "reason for their 1e-4 s step) and a slow, lightly damped dominant pair that sets the "
        "settling time of a few seconds.",
        "",
    ]
    # Stiffness of the pinv closed loop at the start (the source of the RK4/CVODES differences).
    for outputs, label in (("position_attitude", "oafl"), ("attitude_altitude", "oafl_attalt")):
        ev = FLLoop(outputs=outputs).eigenvalues(oa_start_state("perturbed"))
        lam = ev[np.argmax(np.abs(ev))]
        lines.append(
            f"- {label}: largest closed-loop eigenvalue at the perturbed start {lam.real:.3g} "
            f"1/s: RK4 with h = 1e-4 s is stable only for |h lambda| < 2.8, so the first "
            "steps of the fixed-step runs are not resolved."
        )
    lines += ["", metrics_table(runs)]
    res.claims = CLAIMS.evaluate(OAContext(runs, duration))
    res.markdown = "\n".join(lines)
    res.seconds = time.perf_counter() - t0
    return res
