"""Figs. 14-19: attitude, altitude and propeller-speed histories of Gaits 1 and 2 (Section 6.1).

The paper reports both gaits stable with no propeller speed touching zero. We fly them
with the paper's gains and start, judge them with the one criterion of
:mod:`tiltcas.flight.stability`, cross-check each flight with CVODES, and explain what we see
from the gain analysis: with K_P1 = K_P2 = K_P3 = 1 every attitude error obeys
e''' + e'' + e' + e = (s + 1)(s^2 + 1) e = 0, so the angular acceleration that the
tilted rotors produce at the start (equal |varpi|, unequal lever arms) leaves an
undamped 1 rad/s oscillation of amplitude |y''(0)| / sqrt(2).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from tiltcas.experiments.flight_history_claims import CLAIMS, FlightContext, GaitFlight, summary
from tiltcas.flight.plots import flight_figures
from tiltcas.flight.simulator import Simulator, paper_initial_state, simulate_controller_model
from tiltcas.model.feedback import build_feedback
from tiltcas.model.gains import analyse_gains
from tiltcas.model.params import GAIT_1, GAIT_2, Gains, SimulationConfig
from tiltcas.report import StageResult

__all__ = ["run", "HURWITZ_DIAGNOSTIC_GAINS"]

#: Diagnostic gains (not the paper's): a triple pole at -1, (s + 1)^3, on each attitude axis.
HURWITZ_DIAGNOSTIC_GAINS = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)


def initial_output_acceleration(gait) -> np.ndarray:
    """y''(0) of (phi, theta, psi, Z) at the start of Section 5.3 (controller model)."""
    x = np.zeros(16)
    x[12:16] = paper_initial_state()[18:22]
    return np.asarray(build_feedback().outputs(x, gait)[2]).ravel()


def run(out: str | Path = "out", quick: bool = False, duration: float = 20.0) -> StageResult:
    """Fly Gaits 1 and 2 and write Figs. 14-19 with the data behind them.

    Parameters
    ----------
    out : str or Path
        Output directory.
    quick : bool
        Accepted for a uniform interface; this stage is already fast.
    duration : float
        Flight time, s (the paper does not state it; 20 s shows the steady behaviour).

    Returns
    -------
    StageResult
    """
    t0 = time.perf_counter()
    out = Path(out)
    res = StageResult("flight_history", "Section 6.1: flight histories of Gaits 1 and 2 (Figs. 14-19)")
    sim = Simulator()
    sim_printed = Simulator(drift="printed")  # sensitivity to the errata of Eq. (12)
    cfg = SimulationConfig(duration=duration)
    cfg_ref = SimulationConfig(duration=duration, integrator="cvodes")
    paper = Gains()
    loops = analyse_gains(paper)
    lines = [
        "Paper gains (Section 3.2): K_P1 = K_P2 = K_P3 = I, K_PZ = (10, 5, 10). "
        "Characteristic polynomials of the error loops (Eqs. (14), (15)):",
        "",
        "| loop | polynomial | poles | verdict |",
        "|---|---|---|---|",
    ]
    for name, a in loops.items():
        poles = ", ".join(f"{p.real:+.4f}{p.imag:+.4f}j" for p in a.poles)
        lines.append(
            f"| {name} | s^3 + {a.gains[0]:g} s^2 + {a.gains[1]:g} s + {a.gains[2]:g} "
            f"| {poles} | {a.verdict} |"
        )
    lines.append("")
    flights: list[GaitFlight] = []
    arrays: dict[str, np.ndarray] = {}
    gaits = (("Gait 1", GAIT_1, (14, 15, 16)), ("Gait 2", GAIT_2, (17, 18, 19)))
    for name, gait, numbers in gaits:
        r = sim.run(gait, paper, None, cfg)
        ref = sim.run(gait, paper, None, cfg_ref)
        # Compare the two integrators away from a failure (its last 0.1 s is violent).
        t_cmp = min(r.t[-1], ref.t[-1]) - (0.0 if (r.stable or r.verdict.cause == "not_settled") else 0.1)
        n = int(np.searchsorted(r.t, t_cmp, side="right"))
        dev = float(np.max(np.abs(r.x[:n] - ref.x[:n]) / (1.0 + np.abs(ref.x[:n]))))
        early = r.t <= t_cmp
        min_varpi_before = float(np.abs(r.varpi[early]).min())
        diag = sim.run(gait, HURWITZ_DIAGNOSTIC_GAINS, None, cfg)
        printed = sim_printed.run(gait, paper, None, cfg)  # Eq. (12)'s drift as printed
        acc = initial_output_acceleration(gait)
        res.figures += flight_figures(r, numbers, out, name)
        key = name.replace(" ", "").lower()
        for label, flight in (("paper", r), ("cvodes", ref), ("hurwitz", diag)):
            arrays[f"{key}_{label}_t"] = flight.t
            arrays[f"{key}_{label}_attitude"] = flight.attitude
            arrays[f"{key}_{label}_z"] = flight.z
            arrays[f"{key}_{label}_varpi"] = flight.varpi
        amp = np.abs(acc[:3]) / np.sqrt(2.0)
        tc, xc = simulate_controller_model(gait, paper, duration=duration)
        cm_late = np.abs(xc[tc > duration / 2, 0:3]).max(axis=0)
        arrays[f"{key}_controller_model_t"] = tc
        arrays[f"{key}_controller_model_attitude"] = xc[:, 0:3]
        lines += [
            f"### {name} {gait}",
            "",
            f"- RK4 (dt = {cfg.dt:g} s): **{summary(r)}**; CVODES (rtol = atol = "
            f"{cfg_ref.rtol:g}): {summary(ref)}; largest relative state deviation between "
            f"the two up to t = {t_cmp:.2f} s: {dev:.2e}.",
            f"- Largest |phi|, |theta|, |psi|: {', '.join(f'{v:.3f}' for v in r.max_abs_attitude)} rad; "
            f"smallest |varpi_i|: {', '.join(f'{v:.1f}' for v in r.min_abs_varpi)} rad/s.",
            f"- Initial angular acceleration y''(0) = ({acc[0]:.3f}, {acc[1]:.3f}, {acc[2]:.3f}) rad/s^2: "
            f"the marginal loops predict a sustained oscillation of amplitude "
            f"({amp[0]:.3f}, {amp[1]:.3f}, {amp[2]:.3f}) rad in phi, theta, psi.",
            f"- The same law on its own design model (Eq. (8) in place of Eq. (7), CVODES 1e-12): "
            f"no event, and over the second half of the flight |phi|, |theta|, |psi| reach "
            f"({cm_late[0]:.3f}, {cm_late[1]:.3f}, {cm_late[2]:.3f}) rad, the predicted amplitudes: "
            "the exact decoupling leaves a pure marginal oscillation, which the plant's kinematics "
            "then distort.",
            f"- Sensitivity to our choice of drift (Eq. (12), see errata): with the drift as "
            f"printed (Eq. (7) kinematics) the same flight is {summary(printed)}.",
            f"- Diagnostic, not the paper's gains: with attitude gains (3, 3, 1), poles (s + 1)^3, "
            f"the same flight is **{summary(diag)}**.",
            "",
        ]
        flights.append(
            GaitFlight(
                name,
                tuple(gait),
                r,
                ref,
                dev,
                t_cmp,
                min_varpi_before,
                diag,
                HURWITZ_DIAGNOSTIC_GAINS.loops()["phi"],
                printed,
                acc,
                amp,
                cm_late,
            )
        )
    data = out / "data" / "fig14_19_flight_history.npz"
    data.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(data, **arrays)
    res.data.append(data)
    res.claims = CLAIMS.evaluate(FlightContext(loops, tuple(flights), cfg, sim.criteria.varpi_min))
    res.markdown = "\n".join(lines)
    res.seconds = time.perf_counter() - t0
    return res
