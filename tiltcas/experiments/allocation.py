"""Saturation-aware allocation: Gaits 1 and 2 and the Section 6.2 triangle with cbf-qp.

Not a claim of the paper: the paper names saturation (the non-negative thrust and the
motor's upper bound) as the first risk of feedback linearization, and its Gait 2 fails
when a propeller speed crosses zero. This stage asks what the QP safety filter of
:mod:`tiltcas.allocation.cbf_qp` does there, with its default bounds
(:class:`~tiltcas.allocation.cbf_qp.CbfLimits`), from the paper's start:

* Gaits 1 and 2, paper gains and the Hurwitz diagnostic set (3, 3, 1): verdict, cause,
  settling time and peak errors, exact FL beside cbf-qp, and how often the filter acted;
* the Section 6.2 triangle: a grid of (alpha2, alpha4) inside it for the cases of
  Section 5.1, stable counts with each allocation (does the filter widen the
  admissible region?);
* the Section 6.3 task (paper and perturbed starts) flown by the gait FL of Gaits 1
  and 2 with each allocation and by the eight-input QP allocation ``oafl_qp`` with the
  same speed band (:mod:`tiltcas.overactuated.cbf_compare`): settling time, peak errors and
  how often each sat at a speed bound.

The claims are :data:`tiltcas.experiments.allocation_claims.CLAIMS`, built from these
numbers: "reproduced" only where the exact-FL rows agree with the paper's statement
about them; the cbf-qp rows are our findings, never tuned.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from tiltcas.allocation.cbf_qp import CbfLimits
from tiltcas.experiments.allocation_claims import CLAIMS, AllocationContext
from tiltcas.flight.stability import wrap_angle
from tiltcas.model.params import GAIT_1, GAIT_2, REQUIRED_SIGNS, Gains, SimulationConfig, StabilityCriteria
from tiltcas.report import StageResult

__all__ = ["run", "tracking_metrics", "comparison_rows"]

#: Diagnostic attitude gains (not the paper's): (s + 1)^3 on each axis (as the admissible stage).
HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)


def tracking_metrics(result) -> dict:
    """Settling time and peak errors of a flight (settled: every error within the criterion's tolerances).

    Returns
    -------
    dict
        ``settling_time`` (s, None if the errors never stay within tolerance up to the
        end), ``peak_attitude_error`` (rad, largest of |phi|, |theta|, |psi| errors),
        ``peak_z_error`` (m).
    """
    crit = result.criteria
    err_att = np.abs(wrap_angle(result.attitude - result.reference[:, 0:3])).max(axis=1)
    err_z = np.abs(result.z - result.reference[:, 3])
    ok = (err_att <= crit.attitude_tol) & (err_z <= crit.z_tol)
    settled = None
    if result.stable or (ok.size and ok[-1]):
        bad = np.flatnonzero(~ok)
        settled = float(result.t[bad[-1] + 1]) if bad.size else 0.0
    return {
        "settling_time": settled,
        "peak_attitude_error": float(err_att.max()),
        "peak_z_error": float(err_z.max()),
    }


def _row(name, gait, gains_name, alloc, result, report=None) -> dict:
    d = {
        "gait": name,
        "alpha": list(gait),
        "gains": gains_name,
        "allocation": alloc,
        "verdict": result.verdict.label,
        "cause": result.verdict.cause,
        "t_fail": result.verdict.t_fail,
        "min_s_varpi": float((result.varpi * np.asarray(REQUIRED_SIGNS)).min()),
        **tracking_metrics(result),
    }
    if report is not None:
        d["qp_steps"], d["steps"] = report.qp_steps, report.steps
        d["active"] = {k: v for k, v in report.active_steps.items() if v}
        d["failures"] = report.failures
    return d


def _triangle_grid(step: float) -> np.ndarray:
    from tiltcas.conditions.families import TRIANGLE_62
    from tiltcas.sweep.atlas import in_triangle

    tri = np.asarray(TRIANGLE_62, dtype=float)
    lo, hi = tri.min(axis=0), tri.max(axis=0)
    a2, a4 = np.meshgrid(np.arange(lo[0], hi[0] + 1e-9, step), np.arange(lo[1], hi[1] + 1e-9, step))
    pts = np.column_stack([a2.ravel(), a4.ravel()])
    return pts[in_triangle(pts, tri)]


def run(out: str | Path = "out", quick: bool = False, duration: float = 20.0) -> StageResult:
    """Fly the comparisons and write ``allocation.json`` with the claims rows.

    Parameters
    ----------
    out : str or Path
        Output directory.
    quick : bool
        Coarse triangle grid and two cases (CI); the full run uses every case.
    duration : float
        Flight time, s.

    Returns
    -------
    StageResult
    """
    from tiltcas.allocation.flight import CbfSimulator
    from tiltcas.codegen.backend import auto_backend
    from tiltcas.conditions.families import all_cases
    from tiltcas.flight.simulator import Simulator

    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res = StageResult("allocation", "Saturation-aware allocation: the cbf-qp safety filter")
    # The full run flies in compiled C where a compiler is found: the filter is then PDAS
    # warm-started from U_fl (the same optimum as the SX enumeration, to round-off), some
    # 20x less CPU a flight than the SX virtual machine; the quick run (CI) stays on the
    # virtual machine, with no compilation of the filter's step.
    sim = Simulator(backend="sx" if quick else auto_backend())
    cs = CbfSimulator(sim)
    lim = CbfLimits()
    cfg = SimulationConfig(duration=duration)
    rows, gait2 = [], {}
    for gname, gains in (("paper", Gains()), ("hurwitz", HURWITZ)):
        gaits = [("Gait 1", GAIT_1), ("Gait 2", GAIT_2)]
        exact = sim.run_batch([g for _, g in gaits], gains, config=cfg)
        filt = cs.run_batch([g for _, g in gaits], lim, gains, config=cfg)
        for (name, g), e, f in zip(gaits, exact, filt, strict=True):
            rows.append(_row(name, g, gname, "exact", e))
            rows.append(_row(name, g, gname, "cbf-qp", f.result, f.allocation))
        gait2[gname] = (exact[1], filt[1].result)
    res.figures.extend(_figure(gait2["paper"], lim, out))
    # Section 6.2 triangle, the Hurwitz gains (the paper's are marginal: nothing settles).
    step = 0.65 if quick else 0.26
    cases = all_cases()[:1] if quick else all_cases()
    pts = _triangle_grid(step)
    tri_rows = []
    for case in cases:
        gaits = [case.gait(a2, a4) for a2, a4 in pts]
        ex = sim.run_batch(gaits, HURWITZ, config=cfg, record_every=50)
        fl = cs.run_batch(gaits, lim, HURWITZ, config=cfg, record_every=50)
        tri_rows.append(
            {
                "case": case.label,
                "points": len(gaits),
                "stable_exact": sum(r.stable for r in ex),
                "stable_cbf_qp": sum(f.result.stable for f in fl),
                "gained": sum((not r.stable) and f.result.stable for r, f in zip(ex, fl, strict=True)),
                "lost": sum(r.stable and not f.result.stable for r, f in zip(ex, fl, strict=True)),
                "causes_exact": _count(r.verdict.cause for r in ex),
                "causes_cbf_qp": _count(f.result.verdict.cause for f in fl),
            }
        )
    # Section 6.3: the same task for the gait FL (both allocations) and the eight-input QP.
    from tiltcas.overactuated.config import AUTHORS_DURATION

    cmp_duration = 0.5 if quick else AUTHORS_DURATION
    starts = ("paper",) if quick else ("paper", "perturbed")
    # quick: flights shorter than the default 2 s settling window, judged over the whole flight
    crit = StabilityCriteria(settle_window=cmp_duration) if quick else StabilityCriteria()
    cmp_rows, cmp_flights = comparison_rows(lim, starts, cmp_duration, crit)
    res.figures.extend(_comparison_figure(cmp_flights, lim, out))
    data = {
        "limits": lim.to_dict(),
        "duration": duration,
        "flights": rows,
        "triangle": tri_rows,
        "comparison_63": {"duration": cmp_duration, "runs": cmp_rows},
    }
    path = out / "allocation.json"
    path.write_text(json.dumps(data, indent=2) + "\n")
    res.data.append(path)
    ctx = AllocationContext(rows, tri_rows, lim, quick, cmp_rows, cmp_duration)
    res.claims.extend(CLAIMS.evaluate(ctx))
    res.markdown = _markdown(rows, tri_rows, lim, step, duration) + _comparison_markdown(
        cmp_rows, lim, cmp_duration
    )
    res.seconds = time.perf_counter() - t0
    return res


def _figure(pair, lim, out: Path) -> list[Path]:
    """s_i varpi_i of Gait 2 (paper gains) under each allocation, with the bounds."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), sharey=True)
    for ax, r, title in zip(axes, pair, ("exact FL", "cbf-qp"), strict=True):
        w = r.varpi * np.asarray(REQUIRED_SIGNS)
        for i in range(4):
            ax.plot(r.t, w[:, i], label=f"s{i + 1} varpi{i + 1}")
        for b in (lim.varpi_min, lim.varpi_max):
            ax.axhline(b, color="k", lw=0.8, ls="--")
        ax.set_title(f"Gait 2, {title}: {r.verdict.cause or 'stable'}")
        ax.set_xlabel("t [s]")
    axes[0].set_ylabel("s_i varpi_i [rad/s]")
    axes[0].set_ylim(-200, 1100)
    axes[1].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    paths = [out / "allocation_gait2.png", out / "allocation_gait2.pdf"]
    for p in paths:
        fig.savefig(p, dpi=120)
    plt.close(fig)
    return paths


def comparison_rows(
    limits: CbfLimits,
    starts=("paper", "perturbed"),
    duration: float = 6.0,
    criteria: StabilityCriteria = StabilityCriteria(),
):
    """The Section 6.3 task flown by the gait FL (exact and cbf-qp) and the eight-input QP allocation.

    Parameters
    ----------
    limits : CbfLimits
        The filter's bounds; their speed band is also ``oafl_qp``'s
        (:func:`tiltcas.overactuated.cbf_compare.oa_limits`).
    starts : sequence of str
        Initial conditions of :data:`tiltcas.overactuated.compare.STARTS`.
    duration : float
        Flight time, s (RK4; the gait FL at 0.01 s, ``oafl_qp`` at its 1 ms sample): at
        least the settling window of ``criteria``.
    criteria : StabilityCriteria
        Judges every flight.

    Returns
    -------
    rows : list of dict
        Per start and controller: ``controller``, ``allocation`` (``exact``, ``cbf-qp``
        or ``qp``), ``start``, ``verdict``, ``cause``, ``t_fail``, ``settling_time`` (s,
        5 % band of the peak error, all outputs; None if not settled),
        ``settling_time_abs`` (the criterion's tolerances), ``peak_error`` (per output),
        ``peak_attitude_error`` (rad), ``peak_z_error`` (m), ``bound_activity``
        (:func:`tiltcas.overactuated.cbf_compare.bound_activity`) and, for cbf-qp,
        ``qp_steps`` and ``active``.
    flights : dict
        The flights, keyed ``(start, controller, allocation)``.
    """
    from tiltcas.overactuated.cbf_compare import CbfComparison, bound_activity
    from tiltcas.overactuated.compare import Comparison
    from tiltcas.overactuated.metrics import flight_metrics

    plain, cbf = Comparison(criteria=criteria), CbfComparison(limits, criteria=criteria)
    rows, flights = [], {}
    for start in starts:
        for controller, alloc, comp in (
            ("gait1", "exact", plain),
            ("gait1", "cbf-qp", cbf),
            ("gait2", "exact", plain),
            ("gait2", "cbf-qp", cbf),
            ("oafl_qp", "qp", cbf),
        ):
            f = comp.fly(controller, start, "rk4", duration)
            m = flight_metrics(f, start, comp.criteria)
            row = {
                "controller": controller,
                "allocation": alloc,
                "start": start,
                "verdict": m.verdict,
                "cause": m.cause,
                "t_fail": m.t_fail,
                "settling_time": m.settling_time["all"],
                "settling_time_abs": m.settling_time_abs["all"],
                "peak_error": dict(m.peak_error),
                "peak_attitude_error": float(max(m.peak_error[k] for k in ("phi", "theta", "psi"))),
                "peak_z_error": float(m.peak_error["Z"]),
                "bound_activity": bound_activity(f, limits.varpi_min, limits.varpi_max),
            }
            if alloc == "cbf-qp":
                rep = cbf.reports[(controller, start)]
                row["qp_steps"], row["active"] = (
                    rep.qp_steps,
                    {k: v for k, v in rep.active_steps.items() if v},
                )
            rows.append(row)
            flights[(start, controller, alloc)] = f
    return rows, flights


_LABELS = {
    ("gait1", "exact"): "Gait 1, exact FL",
    ("gait1", "cbf-qp"): "Gait 1, cbf-qp",
    ("gait2", "exact"): "Gait 2, exact FL",
    ("gait2", "cbf-qp"): "Gait 2, cbf-qp",
    ("oafl_qp", "qp"): "eight-input QP (oafl_qp)",
}


def _comparison_figure(flights: dict, lim: CbfLimits, out: Path) -> list[Path]:
    """Per start: largest attitude error and the extreme s_i varpi_i over time, each controller."""
    import matplotlib.pyplot as plt

    starts = list(dict.fromkeys(k[0] for k in flights))
    fig, axes = plt.subplots(len(starts), 2, figsize=(10, 3.3 * len(starts)), squeeze=False)
    styles = {"exact": "--", "cbf-qp": "-", "qp": "-"}
    for row, start in zip(axes, starts, strict=True):
        for (s, c, a), f in flights.items():
            if s != start:
                continue
            err = np.abs(wrap_angle(f.attitude)).max(axis=1)
            w = f.varpi * np.asarray(REQUIRED_SIGNS)
            kw = {"ls": styles[a], "lw": 1.0, "label": _LABELS[(c, a)]}
            row[0].semilogy(f.t, np.maximum(err, 1e-12), **kw)
            line = row[1].plot(f.t, w.min(axis=1), **kw)[0]
            row[1].plot(f.t, w.max(axis=1), ls=styles[a], lw=0.6, color=line.get_color())
        for b in (lim.varpi_min, lim.varpi_max):
            row[1].axhline(b, color="k", lw=0.8, ls=":")
        row[0].set_title(f"{start} start: largest |attitude error| (floor 1e-12)")
        row[1].set_title(f"{start} start: min and max of s_i varpi_i (band dotted)")
        row[0].set_ylabel("error [rad]")
        row[1].set_ylabel("s_i varpi_i [rad/s]")
        for ax in row:
            ax.set_xlabel("t [s]")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=len(labels), frameon=False)
    fig.tight_layout(rect=(0, 0.07 / len(starts), 1, 1))
    paths = [out / "allocation_compare63.png", out / "allocation_compare63.pdf"]
    for p in paths:
        fig.savefig(p, dpi=120)
    plt.close(fig)
    return paths


def _comparison_markdown(rows, lim, duration) -> str:
    lines = [
        "",
        f"Section 6.3 task, RK4, {duration:g} s: the gait FL (paper gains) with each allocation and the "
        f"eight-input QP allocation `oafl_qp` with the same speed band [{lim.varpi_min:g}, "
        f"{lim.varpi_max:g}] rad/s (`tiltcas compare --allocation cbf-qp`):",
        "",
        "| start | controller | allocation | verdict | cause | t_fail | settling time | peak att. err. | "
        "peak Z err. | samples at a speed bound | min s varpi | QP steps |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ba = r["bound_activity"]
        lines.append(
            f"| {r['start']} | {r['controller']} | {r['allocation']} | {r['verdict']} | "
            f"{r['cause'] or '-'} | "
            f"{_fmt(r['t_fail'])} | {_fmt(r['settling_time'])} | {_fmt(r['peak_attitude_error'])} | "
            f"{_fmt(r['peak_z_error'])} | {100 * ba['fraction']:.1f} % | {ba['min_s_varpi']:.1f} | "
            f"{r.get('qp_steps', '-')} |"
        )
    lines += [
        "",
        "![Section 6.3 task: gait FL with each allocation and the eight-input QP](allocation_compare63.png)",
    ]
    return "\n".join(lines) + "\n"


def _count(items) -> dict:
    out: dict = {}
    for c in items:
        key = c or "stable"
        out[key] = out.get(key, 0) + 1
    return out


def _fmt(v, spec=".3g"):
    return "-" if v is None else format(v, spec)


def _markdown(rows, tri_rows, lim, step, duration) -> str:
    lines = [
        f"Bounds: s_i varpi_i in [{lim.varpi_min:g}, {lim.varpi_max:g}] rad/s, "
        f"|U_i| <= {lim.u_max:g} rad/s^2, "
        f"gamma = {lim.gamma:g} 1/s; paper start, {duration:g} s flights, RK4 dt = 0.01 s.",
        "",
        "| gait | gains | allocation | verdict | cause | t_fail | settling time | peak att. err. | "
        "peak Z err. | min s varpi | QP steps |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['gait']} | {r['gains']} | {r['allocation']} | {r['verdict']} | {r['cause'] or '-'} | "
            f"{_fmt(r['t_fail'])} | {_fmt(r['settling_time'])} | {_fmt(r['peak_attitude_error'])} | "
            f"{_fmt(r['peak_z_error'])} | {r['min_s_varpi']:.1f} | {r.get('qp_steps', '-')} |"
        )
    lines += [
        "",
        f"Section 6.2 triangle, grid step {step:g} rad, Hurwitz gains:",
        "",
        "| case | gaits | stable (exact) | stable (cbf-qp) | gained | lost | causes (exact) "
        "| causes (cbf-qp) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for t in tri_rows:
        lines.append(
            f"| {t['case']} | {t['points']} | {t['stable_exact']} | {t['stable_cbf_qp']} | {t['gained']} | "
            f"{t['lost']} | {json.dumps(t['causes_exact'])} | {json.dumps(t['causes_cbf_qp'])} |"
        )
    lines += [
        "",
        "![Gait 2 propeller speeds, exact FL and cbf-qp](allocation_gait2.png)",
        "",
        "The eight-input QP allocation of Section 6.3 (stage `overactuated`) is a different "
        "problem: it has the tilt rates as four more inputs, so it can meet v exactly while "
        "respecting bounds; the four-input filter here can only trade tracking for the bounds.",
    ]
    return "\n".join(lines) + "\n"
