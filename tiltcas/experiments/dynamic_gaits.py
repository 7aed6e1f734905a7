"""Dynamic gaits against the eight-input FL on the same tracking tasks (issue 15, item 5).

Two ways to translate a level tilt-rotor:

* ``gait_position``: the four-input FL with a moving gait (:mod:`tiltcas.track`), the
  tilts chosen by the outer position loop within a tilt-rate bound (default 2 rad/s);
* ``oafl``: the authors' over-actuated FL (:mod:`tiltcas.overactuated`: position-attitude
  outputs, Moore-Penrose pseudo-inverse, gains 750/1875/1562 and 750/1500/2577.3, the
  tilt rates are inputs, unbounded), given the same time-varying position reference
  [p_r, p_r', p_r'', p_r'''] with a level attitude reference, flown with the authors'
  1e-4 s RK4 step.

Both start from the level hover at the untilted gait (equal propeller speeds, the trim of
(0, 0, 0, 0)) and fly the tasks of :data:`TASKS`; the table reports tracking error
against tilt rate and tilt travel (sum over the rotors of the integral of |alpha_i'|).
The QP allocation and the NMPC of ``compare`` regulate to a constant reference only (their
interfaces take no trajectory), so they are not in this table.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import casadi as ca
import numpy as np

from tiltcas.overactuated.config import AUTHORS_DT, OAGains
from tiltcas.overactuated.model import N_X, oa_state
from tiltcas.params import REQUIRED_SIGNS, SimulationConfig, Vehicle
from tiltcas.report import Claim, StageResult
from tiltcas.rk4 import rk4_chunk
from tiltcas.track import Tracker
from tiltcas.track_reference import PositionReference, position_reference

__all__ = ["TASKS", "fly_oafl", "fly_gait", "compare", "run", "table_markdown"]

#: The tracking tasks: name -> ``--reference`` words.
TASKS: dict[str, list[str]] = {
    "step 1 1 0": ["step", "1", "1", "0"],
    "circle 1 10": ["circle", "1", "10"],
    "figure8 1 20": ["figure8", "1", "20"],
}
#: Samples of the eight-input flight are kept every this many RK4 steps (0.01 s).
OA_DECIMATION = 100


def _oa_macro_step(vehicle: Vehicle, reference: PositionReference, dt: float) -> ca.Function:
    """``OA_DECIMATION`` RK4 steps of the eight-input FL loop with a time-varying reference."""
    from tiltcas.overactuated.simulate import FLLoop

    loop = FLLoop(vehicle, "position_attitude", "authors")
    n_y = loop.law.n_y
    z = ca.SX.sym("z", 1 + N_X)
    pw = ca.SX.sym("pw", 6 + 8)  # gains, allocation weights
    t, x = z[0], z[1:]

    def params(tt: ca.SX) -> ca.SX:
        pr = reference.function(tt)
        ref = ca.vertcat(*[ca.vertcat(pr[k], ca.SX.zeros(n_y - 3)) for k in range(4)])
        return ca.vertcat(ref, pw)

    def f(tt: ca.SX, xx: ca.SX) -> tuple[ca.SX, ca.SX]:
        return loop.closed_loop(xx, params(tt))

    k1, out = f(t, x)
    k2, _ = f(t + dt / 2, x + dt / 2 * k1)
    k3, _ = f(t + dt / 2, x + dt / 2 * k2)
    k4, _ = f(t + dt, x + dt * k3)
    rate = out[4:8]
    inner = ca.Function(
        "oa_track_step",
        [z, pw],
        [
            ca.vertcat(t + dt, x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)),
            ca.vertcat(ca.sum1(ca.fabs(rate)) * dt, ca.mmax(ca.fabs(rate))),
        ],
        ["z", "pw"],
        ["z_next", "rate"],
    )
    acc = inner.mapaccum("oa_track_acc", OA_DECIMATION)
    zs, pws = ca.MX.sym("z", 1 + N_X), ca.MX.sym("pw", 14)
    z_all, rates = acc(zs, pws)
    sample = ca.vertcat(zs, ca.sum2(rates[0, :]), ca.mmax(rates[1, :]))
    return ca.Function(
        "oa_track_macro", [zs, pws], [z_all[:, OA_DECIMATION - 1], sample], ["z", "pw"], ["z_next", "sample"]
    )


def fly_oafl(
    reference: PositionReference,
    duration: float,
    vehicle: Vehicle = Vehicle(),
    gains: OAGains | None = None,
    x0: np.ndarray | None = None,
    series: bool = False,
) -> dict:
    """Fly the eight-input FL on a position reference; metrics as :meth:`TrackResult.metrics`.

    Returns
    -------
    dict
        ``rms_position_error``, ``max_position_error``, ``final_position_error`` (m),
        ``max_abs_attitude`` (rad, from W_R), ``max_abs_alpha`` (rad), ``max_abs_alpha_dot``
        (rad/s, over every RK4 step), ``tilt_travel`` (rad), ``finite``, ``seconds``; with
        ``series``, also ``t`` and ``position`` every :data:`OA_DECIMATION` steps.
        ``x0`` (26 states, :func:`~tiltcas.overactuated.model.oa_state`) defaults to the
        level hover at the untilted gait.
    """
    t0 = time.perf_counter()
    macro = _oa_macro_step(vehicle, reference, AUTHORS_DT)
    n = int(round(duration / (AUTHORS_DT * OA_DECIMATION)))
    chunk = rk4_chunk(macro, min(n, 100), "oa_track_chunk")
    if x0 is None:
        x0 = oa_state(tuple(s * vehicle.hover_speed() for s in REQUIRED_SIGNS))
    z = np.concatenate([[0.0], np.asarray(x0, float)])
    pw = np.concatenate([(gains or OAGains()).as_vector(), np.ones(8)])
    rows = []
    done = 0
    while done < n:
        m = min(100, n - done)
        fn = chunk if m == 100 or n < 100 else rk4_chunk(macro, m, "oa_track_chunk")
        z_end, S = fn(z, pw)
        S = np.asarray(S)
        rows.append(S)
        z = np.asarray(z_end).ravel()
        done += m
        if not np.all(np.isfinite(z)):
            break
    S = np.vstack(rows)
    t = S[:, 0]
    pos = S[:, 1:4]
    R = S[:, 7:16].reshape(-1, 3, 3).transpose(0, 2, 1)  # column-major W_R
    ok = np.all(np.isfinite(S), axis=1)
    e = np.linalg.norm(pos - reference.evaluate(t), axis=1)[ok]
    phi = np.arctan2(R[:, 2, 1], R[:, 2, 2])[ok]
    theta = np.arcsin(np.clip(-R[:, 2, 0], -1, 1))[ok]
    extra = {"t": t, "position": pos} if series else {}
    return {
        **extra,
        "rms_position_error": float(np.sqrt(np.mean(e**2))),
        "max_position_error": float(np.max(e)),
        "final_position_error": float(e[-1]),
        "max_abs_attitude": float(max(np.max(np.abs(phi)), np.max(np.abs(theta)))),
        "max_abs_alpha": float(np.max(np.abs(S[ok, 23:27]))),
        "max_abs_alpha_dot": float(np.max(S[ok, -1])),
        "tilt_travel": float(np.sum(S[ok, -2])),
        "finite": bool(np.all(ok)),
        "seconds": time.perf_counter() - t0,
    }


def fly_gait(reference: PositionReference, duration: float, rate_max: float = 2.0) -> dict:
    """Fly the position gait law (:class:`tiltcas.track.Tracker`); its metrics."""
    from tiltcas.gait_position import PositionGains

    t0 = time.perf_counter()
    r = Tracker(reference, "position", pgains=PositionGains(rate_max=rate_max)).run(
        config=SimulationConfig(duration=duration)
    )
    d = r.metrics()
    d["finite"] = bool(np.all(np.isfinite(r.position)))
    d["seconds"] = time.perf_counter() - t0
    return d


def compare(duration: float = 20.0, tasks: dict[str, list[str]] | None = None) -> list[dict]:
    """One row per task and controller: ``task``, ``controller`` and the metrics."""
    rows = []
    for name, spec in (tasks or TASKS).items():
        ref = position_reference(spec)
        for ctrl, fly in (
            ("gait_position (r = 2 rad/s)", lambda rr: fly_gait(rr, duration)),
            ("oafl", lambda rr: fly_oafl(rr, duration)),
        ):
            rows.append({"task": name, "controller": ctrl, **fly(ref)})
    return rows


def table_markdown(rows: list[dict]) -> str:
    """Tracking error against tilt rate and tilt travel, one row per flight."""
    head = (
        "| task | controller | rms error [m] | final error [m] | max abs attitude [rad] | "
        "max abs alpha [rad] | max abs alpha-dot [rad/s] | tilt travel [rad] |\n"
        "|---|---|---|---|---|---|---|---|\n"
    )

    def f(v: float) -> str:
        return f"{v:.3g}" if isinstance(v, float) and math.isfinite(v) else str(v)

    return head + "".join(
        f"| {r['task']} | {r['controller']} | {f(r['rms_position_error'])} | "
        f"{f(r['final_position_error'])} | {f(r['max_abs_attitude'])} | {f(r['max_abs_alpha'])} | "
        f"{f(r['max_abs_alpha_dot'])} | {f(r['tilt_travel'])} |\n"
        for r in rows
    )


def fig_comparison(rows: list[dict]):  # noqa: ANN201 - matplotlib Figure
    """Tracking error against the largest tilt rate and the tilt travel (log axes)."""
    from tiltcas.plots import plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    markers = {"step 1 1 0": "s", "circle 1 10": "o", "figure8 1 20": "^"}
    for r in rows:
        c = "C0" if r["controller"].startswith("gait") else "C3"
        m = markers.get(r["task"], "x")
        ax[0].loglog(r["max_abs_alpha_dot"], r["rms_position_error"], m, color=c, ms=8)
        ax[1].loglog(r["tilt_travel"], r["rms_position_error"], m, color=c, ms=8)
    ax[0].set(xlabel="max |alpha'| (rad/s)", ylabel="rms position error (m)", title="error vs tilt rate")
    ax[1].set(xlabel="tilt travel (rad)", ylabel="rms position error (m)", title="error vs tilt travel")
    handles = [
        plt.Line2D([], [], color="C0", marker="o", ls=""),
        plt.Line2D([], [], color="C3", marker="o", ls=""),
    ]
    ax[0].legend(handles, ["gait position law", "eight-input FL (oafl)"], fontsize=8)
    fig.tight_layout()
    return fig


def run(out: str | Path = "out/dynamic_gaits", quick: bool = False) -> StageResult:
    """The comparison stage: table, figure, claims.

    Parameters
    ----------
    out : path
        Output directory.
    quick : bool
        2 s flights instead of 20 s.

    Returns
    -------
    StageResult
    """
    from tiltcas.plots import save_figure

    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    duration = 2.0 if quick else 20.0
    rows = compare(duration)
    data = out / "dynamic_gaits.json"
    data.write_text(json.dumps(rows, indent=2))
    figs = save_figure(fig_comparison(rows), out / "dynamic_gaits_comparison", ("png", "pdf"))
    gait = [r for r in rows if r["controller"].startswith("gait")]
    oa = [r for r in rows if r["controller"] == "oafl"]
    slow = all(r["max_abs_alpha_dot"] <= 2.0 + 1e-9 for r in gait)
    level = max(r["max_abs_attitude"] for r in gait)
    claims = [
        Claim(
            "A moving gait translates the vehicle with a level body (the dynamic gait the paper's "
            "last sentence announces), with tilt rates within a servo's bound",
            "Section 7 (last sentence: a periodical gait to track a more complicated reference)",
            f"position law, {duration:g} s: max |alpha'| "
            f"{max(r['max_abs_alpha_dot'] for r in gait):.3g} rad/s "
            f"(bound 2), max |phi|, |theta| {level:.2g} rad, rms error "
            + ", ".join(f"{r['task']} {r['rms_position_error']:.3g} m" for r in gait),
            "tiltcas track --gait-law position, defaults",
            "reproduced" if slow and level < 1e-6 else "differs",
            "" if slow and level < 1e-6 else "the rate bound or the level attitude was not kept",
        ),
        Claim(
            "The eight-input controller moves the tilts over-rapidly and intensively",
            "Section 6.3",
            "oafl on the same tasks: max |alpha'| "
            + ", ".join(f"{r['task']} {r['max_abs_alpha_dot']:.3g} rad/s" for r in oa)
            + "; tilt travel "
            + ", ".join(f"{r['tilt_travel']:.3g}" for r in oa)
            + " rad (position law: "
            + ", ".join(f"{r['tilt_travel']:.3g}" for r in gait)
            + " rad)",
            "authors' gains, pinv, 1e-4 s RK4, time-varying position reference",
            "reproduced" if all(o["max_abs_alpha_dot"] > 2.0 for o in oa) else "differs",
            ""
            if all(o["max_abs_alpha_dot"] > 2.0 for o in oa)
            else "the eight-input FL stayed within 2 rad/s here",
        ),
    ]
    md = "## Dynamic gaits against the eight-input FL\n\n" + table_markdown(rows)
    return StageResult("dynamic_gaits", "Dynamic gaits", figs, [data], claims, md, time.perf_counter() - t0)
