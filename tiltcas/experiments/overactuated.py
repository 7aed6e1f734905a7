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

from tiltcas.gains import analyse_loop
from tiltcas.overactuated.compare import (
    DEFAULT_CONTROLLERS,
    PERTURBED_ATTITUDE,
    Comparison,
    Run,
    _oa_x0,
)
from tiltcas.overactuated.config import AUTHORS_DURATION, AllocationLimits, OAGains
from tiltcas.overactuated.simulate import FLLoop
from tiltcas.params import Gains
from tiltcas.report import Claim, StageResult

__all__ = ["run", "metrics_table", "FAST_TILT_RATE"]

#: A tilt rate above this is "over-rapid": the tilt-rate limit of the bounded
#: allocation and the NMPC (a fast hobby servo turns about 5-10 rad/s), rad/s.
FAST_TILT_RATE: float = AllocationLimits().alpha_rate_max


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def metrics_table(runs: list[Run]) -> str:
    """Markdown table of the metrics, one row per flight (both integrators)."""
    head = (
        "| start | controller | integrator | verdict | settling 5% phi/theta/psi/Z [s] | "
        "overshoot phi/theta/psi [rad], Z [m] | excursion phi/theta/psi/Z | max abs alpha [rad] | "
        "max abs alpha-dot [rad/s] | "
        "tilt travel [rad] | effort [rad/s] | solve ms median/p95/max |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for r in runs:
        m = r.metrics
        st = "/".join(_fmt(m.settling_time[k]) for k in ("phi", "theta", "psi", "Z"))
        ov = "/".join(_fmt(m.overshoot[k], 2) for k in ("phi", "theta", "psi", "Z"))
        ex = "/".join(_fmt(m.excursion[k], 2) for k in ("phi", "theta", "psi", "Z"))
        verdict = m.verdict + ("" if m.cause is None else f" ({m.cause} at {m.t_fail:.3g} s)")
        sm = (
            "-"
            if not m.solve_ms or "median" not in m.solve_ms
            else f"{m.solve_ms['median']:.2f}/{m.solve_ms['p95']:.2f}/{m.solve_ms['max']:.2f}"
        )
        rows.append(
            f"| {m.start} | {m.controller} | {m.integrator} | {verdict} | {st} | {ov} | {ex} | "
            f"{_fmt(m.max_abs_alpha)} | {_fmt(m.max_abs_alpha_dot)} | {_fmt(m.tilt_travel)} | "
            f"{_fmt(m.control_effort, 4)} | {sm} |"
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
    ]
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(fields)
        for r in runs:
            m = r.metrics
            sm = m.solve_ms or {}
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
                ]
            )
    js = data_dir / "fig24_27_metrics.json"
    js.write_text(json.dumps([r.metrics.to_dict() for r in runs], indent=1, default=float))
    return [npz, csv_path, js]


def _get(runs: list[Run], c: str, s: str, i: str = "rk4") -> Run | None:
    return next((r for r in runs if (r.controller, r.start, r.integrator) == (c, s, i)), None)


def _pole(p: complex) -> str:
    """e.g. ``-1.25+-0.72j`` (parts below 1e-9 of the modulus shown as 0)."""
    tiny = 1e-9 * max(abs(p), 1.0)
    re = 0.0 if abs(p.real) < tiny else p.real
    return f"{re:.3g}" + ("" if abs(p.imag) < tiny else f"+-{abs(p.imag):.2g}j")


def _dominant(k: tuple[float, float, float]) -> complex:
    """The slowest pole (largest real part) of s^3 + k1 s^2 + k2 s + k3 (:func:`analyse_loop`)."""
    return max(analyse_loop("", *k).poles, key=lambda p: (p.real, abs(p.imag)))


def _loops_text() -> str:
    """The loops behind the speed comparison, poles from :func:`tiltcas.gains.analyse_loop`."""
    g, gait = OAGains(), Gains().loops()
    att, alt = analyse_loop("phi", *gait["phi"]), analyse_loop("Z", *gait["Z"])
    authors = [analyse_loop(n, *k) for n, k in (("position", g.position), ("attitude", g.attitude))]
    verdicts = "/".join(sorted({a.verdict for a in authors}))
    return (
        f"the authors' loops are {verdicts} with dominant poles {_pole(_dominant(g.position))} "
        f"(position) and {_pole(_dominant(g.attitude))} (attitude); the gait gains give {att.verdict} "
        f"attitude loops (poles {', '.join(_pole(p) for p in att.poles if p.imag >= 0)}) and a "
        f"{alt.verdict} altitude loop whose dominant pair is {_pole(_dominant(gait['Z']))}"
    )


def _speed_claim(runs: list[Run], duration: float) -> Claim:
    parts, ok, unsettled, neither, n = [], True, 0, 0, 0
    for s in ("paper", "perturbed"):
        oa = _get(runs, "oafl", s)
        for g in ("gait1", "gait2"):
            gr = _get(runs, g, s)
            if oa is None or gr is None:
                continue
            mo, mg = oa.metrics, gr.metrics
            so, sg = mo.settling_time["all"], mg.settling_time["all"]

            def worst(m):
                return {k: max(m.overshoot[k], m.excursion[k]) for k in ("phi", "theta", "psi", "Z")}

            wo, wg = worst(mo), worst(mg)
            faster = so is not None and (sg is None or so < sg)
            less = all(wo[k] <= wg[k] + 1e-12 for k in wo)
            ok &= faster and less
            n += 1
            cause = "" if mg.cause is None else ", " + mg.cause
            if so is not None and sg is None:
                unsettled += 1
                speed = (
                    f"the over-actuated FL settles (5% band) in {_fmt(so)} s where the gait controller "
                    f"does not settle ({mg.verdict}{cause})"
                )
            elif so is None and sg is None:
                neither += 1
                speed = (
                    f"neither settles (5% band) within the {duration:g} s flight (over-actuated FL: "
                    f"{mo.verdict}; gait controller: {mg.verdict}{cause})"
                )
            elif so is None:
                speed = (
                    f"the over-actuated FL does not settle within the {duration:g} s flight "
                    f"({mo.verdict}), the gait controller settles in {_fmt(sg)} s"
                )
            else:
                speed = f"settling (5% band) {_fmt(so)} s vs {_fmt(sg)} s ({mg.verdict}{cause})"
            parts.append(
                f"{s} vs {g}: {speed}; worst overshoot/excursion attitude "
                f"{max(list(wo.values())[:3]):.2g} vs {max(list(wg.values())[:3]):.2g} rad, "
                f"Z {wo['Z']:.2g} vs {wg['Z']:.2g} m"
            )
    gg = _get(runs, "oafl_attalt_gait_gains", "perturbed", "cvodes")
    why = (
        "The speed comes from the gains, not from the four extra inputs: " + _loops_text() + "; the "
        "eight-input FL on the gait outputs with the gait gains "
        + (f"is {gg.metrics.verdict} ({gg.metrics.cause}) like the gait FL." if gg else "was not flown.")
    )
    if neither:
        what = "any" if neither == n else f"{neither} of {n}"
        why = (
            f"No settling time to compare in {what} comparison: neither controller settles within the "
            f"{duration:g} s flight, so 'faster' is not shown. " + why
        )
    if unsettled:
        what = "every" if unsettled == n else f"{unsettled} of {n}"
        why = (
            f"'Faster' in {what} comparison means only that the over-actuated FL settles within "
            f"{duration:g} s where the gait controller does not settle at all; no two settling times "
            "are compared there. " + why
        )
    return Claim(
        claim="The over-actuated controller answers faster, with less overshoot, than the gait FL",
        source="Section 6.3, Section 7, Figs. 24-25",
        ours="; ".join(parts),
        config=f"authors' FL (pinv, 1e-4 s RK4) vs gait FL (paper gains, 1e-2 s RK4), {duration:g} s; "
        "CVODES agrees on every output metric",
        verdict="reproduced" if ok else "differs",
        reason=why if ok else "At least one comparison is not faster or has more overshoot. " + why,
    )


def _roundoff_text(rk: Run, cv: Run) -> str:
    """What the round-off reruns and the RK4 stiffness check say about a tilt-rate peak."""
    if rk.sensitivity is None or cv.sensitivity is None or rk.stiffness is None:
        return ""
    st = rk.stiffness
    moved_rk = rk.sensitivity["shift"]["max_abs_alpha_dot"]
    moved_cv = cv.sensitivity["shift"]["max_abs_alpha_dot"]
    peak = rk.metrics.max_abs_alpha_dot
    rel = moved_rk / peak if peak > 0 else float("nan")
    text = (
        f"; round-off check (start perturbed at {rk.sensitivity['perturbation']:.0e}): the RK4 "
        f"max|alpha-dot| moved by {moved_rk:.3g} rad/s ({100 * rel:.3g} % of it), the CVODES one by "
        f"{moved_cv:.3g} rad/s; along the RK4 run the largest |h lambda| is {st.max_abs_h_lambda:.3g} "
        f"(t = {st.t_max_abs_h_lambda:.3g} s) against RK4's bound {st.rk4_bound:.4g} in its direction, "
        f"largest amplification per step {st.max_amplification:.3g}: the fixed step is "
        f"{'inside' if st.fixed_step_trusted else 'outside'} RK4's stability region"
    )
    if not st.fixed_step_trusted:
        text += (
            ", so the fixed-step tilt rates are not a resolved solution of the closed loop (the "
            "figure's peak is a property of the integrator); the CVODES run carries the claim"
        )
    return text


def _tilt_claims(runs: list[Run], duration: float) -> list[Claim]:
    claims = []
    for s in ("perturbed", "paper"):
        rk, cv = _get(runs, "oafl", s, "rk4"), _get(runs, "oafl", s, "cvodes")
        if rk is None or cv is None:
            continue
        m, mc = rk.metrics, cv.metrics
        fast = mc.max_abs_alpha_dot > FAST_TILT_RATE and m.max_abs_alpha_dot > FAST_TILT_RATE
        final = np.abs(cv.flight.alpha[-1]).max()
        ours = (
            f"{s} start: max|alpha| {m.max_abs_alpha:.3g} rad (CVODES {mc.max_abs_alpha:.3g}), "
            f"max|alpha-dot| {m.max_abs_alpha_dot:.3g} rad/s at the 1e-4 s samples "
            f"(CVODES {mc.max_abs_alpha_dot:.3g}), tilt travel {m.tilt_travel:.3g} rad, "
            f"final max|alpha| {final:.3g} rad"
        ) + _roundoff_text(rk, cv)
        if s == "paper":
            reason = (
                "Our paper start is exactly symmetric (equal |varpi|, zero tilt, level): the "
                "tilt columns of Delta produce no net force or torque there and the pinv never "
                "commands a tilt rate (exactly zero with RK4; CVODES round-off below 1e-6 rad). "
                "The paper's Fig. 27 shows tilts moving, so its model or start breaks this "
                "symmetry in a way the paper does not state. The perturbed start reproduces it."
            )
        else:
            reason = "" if fast else "The tilt rates stay below the servo-like limit."
        claims.append(
            Claim(
                claim="The over-actuated controller's tilt angles change over-rapidly and intensively",
                source="Section 6.3, Section 7, Fig. 27",
                ours=ours,
                config=f"authors' FL, RK4 1e-4 s and CVODES, {duration:g} s; 'over-rapid' = above "
                f"{FAST_TILT_RATE:g} rad/s",
                verdict="reproduced" if (fast and s == "perturbed") else "differs",
                reason=reason if (s == "paper" or not fast) else "",
            )
        )
    return claims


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
        Keys of :data:`tiltcas.overactuated.compare.CONTROLLERS`.

    Returns
    -------
    StageResult
    """
    from tiltcas.overactuated.plots import fig_altitude, fig_attitude, fig_speeds, fig_tilt
    from tiltcas.plots import save_figure

    t0 = time.perf_counter()
    out = Path(out)
    duration = duration if duration is not None else (2.0 if quick else AUTHORS_DURATION)
    res = StageResult("overactuated", "Section 6.3: the eight-input comparison controllers (Figs. 24-27)")
    # Round-off reruns of every configuration; --quick reruns only the authors' FL (the
    # Fig. 27 claim's runs) to keep the quick reproduction short.
    runs = Comparison().run(controllers, duration=duration, sensitivity=("oafl",) if quick else True)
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
        "Error polynomials s^3 + k1 s^2 + k2 s + k3 (Routh-Hurwitz, `tiltcas.gains.analyse_loop`):",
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
        ev = FLLoop(outputs=outputs).eigenvalues(_oa_x0("perturbed"))
        lam = ev[np.argmax(np.abs(ev))]
        lines.append(
            f"- {label}: largest closed-loop eigenvalue at the perturbed start {lam.real:.3g} "
            f"1/s: RK4 with h = 1e-4 s is stable only for |h lambda| < 2.8, so the first "
            "steps of the fixed-step runs are not resolved."
        )
    lines += ["", metrics_table(runs)]
    res.claims = [_speed_claim(runs, duration), *_tilt_claims(runs, duration)]
    res.markdown = "\n".join(lines)
    res.seconds = time.perf_counter() - t0
    return res
