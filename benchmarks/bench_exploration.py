"""Sweep throughput: simulations per second, the whole exploration and the default atlas.

1. Accuracy: a sample of 20 s flights with the sweep simulator (RK4, dt = 0.01 s, the
   configuration's backend) against CVODES (rtol = atol = 1e-10): same verdict, largest
   state deviation over the common samples.
2. Throughput on 20 s flights of a sample of gaits that stay stable for the whole flight
   (Hurwitz gains (3, 3, 1), so nothing stops early): the serial SciPy baseline
   (:func:`tiltcas.model.numpy_oracle.simulate_scipy`, RK45 at rtol = atol = 1e-8, one flight after
   the other), then our runner with the ``serial`` executor (one thread) and with the
   ``processes`` executor (all cores); flights per second and speed-ups.
3. End to end, no results store (everything simulated): the exploration of Eq. (26)
   (20 cases x 3 directions at 0.01 rad) and the default atlas (20 cases, 0.05 rad grid,
   0.1 rad margin), for the paper's configuration and the Hurwitz one.

Run: ``python benchmarks/bench_exploration.py [--repeat 3] [--flights 64] [--skip-atlas]``.
Medians over repeats. Other jobs on a shared machine make the numbers noisy.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from tiltcas.conditions.families import all_cases
from tiltcas.flight.simulator import Simulator, initial_state
from tiltcas.model.numpy_oracle import simulate_scipy
from tiltcas.model.params import Gains, SimulationConfig
from tiltcas.sweep.atlas import atlas
from tiltcas.sweep.executors import Runner, make_executor
from tiltcas.sweep.explore import SweepConfig, explore

HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)


def median_time(fn, repeat):
    walls, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t0)
    return statistics.median(walls), out


def stable_sample(n):
    """n distinct gaits along Eq. (25) (alpha4 = alpha2 in [0, 0.9]) of small-tilt cases.

    With the Hurwitz gains nearly all of them fly the whole 20 s (no early stop).
    """
    cases = [c for c in all_cases() if abs(c.alpha1) <= 0.1 and abs(c.alpha3) <= 0.2 and c.alpha1 != 0]
    per_case = -(-n // len(cases))
    gaits = [c.gait(a, a) for c in cases for a in np.round(np.linspace(0.0, 0.9, per_case), 6)]
    return gaits[:: max(1, len(gaits) // n)][:n]


def sweep(config, executor, fn):
    runner = Runner(config, executor, None, progress=False)
    out = fn(runner)
    return out, runner


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--flights", type=int, default=64)
    ap.add_argument("--baseline-flights", type=int, default=6)
    ap.add_argument("--skip-atlas", action="store_true")
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    hurwitz = SweepConfig(gains=HURWITZ)
    paper = SweepConfig()
    print(f"backend {hurwitz.backend}, {cores} cores, medians of {args.repeat} (shared machine: noisy)")

    # 1. accuracy against CVODES
    sim = Simulator(backend=hurwitz.backend)
    cv = SimulationConfig(duration=20.0, integrator="cvodes")
    sample = stable_sample(8)[::2] + [(-0.15, -0.1, 0.3, -0.1), (0.0, 0.5, 0.0, -0.5)]
    for g in sample:
        x0 = initial_state("paper", g)
        for gains in (HURWITZ, Gains()):
            a = sim.run(g, gains, x0, hurwitz.simulation)
            b = sim.run(g, gains, x0, cv)
            n = min(len(a.t), len(b.t)) - 1
            dev = float(np.max(np.abs(a.x[:n] - b.x[:n]) / (1.0 + np.abs(b.x[:n])))) if n > 0 else 0.0
            kp = "hurwitz" if gains == HURWITZ else "paper"
            print(
                f"accuracy {str(tuple(g)):28s} {kp:7s}: rk4 {a.verdict.cause or 'stable':13s} "
                f"cvodes {b.verdict.cause or 'stable':18s} same verdict {a.stable == b.stable}, "
                f"same cause {a.verdict.cause == b.verdict.cause}, max rel. deviation {dev:.1e}"
            )

    # 2. throughput on full 20 s flights
    gaits = stable_sample(args.flights)
    base = gaits[: args.baseline_flights]

    def scipy_serial():
        for g in base:
            simulate_scipy(g, initial_state("paper", g), 20.0, HURWITZ)

    w_sp, _ = median_time(scipy_serial, max(1, args.repeat - 1))
    sp_rate = len(base) / w_sp
    print(
        f"baseline  scipy solve_ivp RK45 1e-8, serial: {sp_rate:7.1f} flights/s "
        f"({w_sp / len(base) * 1e3:.0f} ms per 20 s flight)"
    )
    for name in ("serial", "processes"):
        ex = make_executor(name)
        try:
            sweep(hurwitz, ex, lambda r: r(gaits[:4]))  # start the workers, load the library
            w, (outs, _) = median_time(lambda ex=ex: sweep(hurwitz, ex, lambda r: r(gaits)), args.repeat)
        finally:
            ex.close()
        n_stable = sum(o.stable for o in outs)
        rate = len(gaits) / w
        print(
            f"ours      {name:9s} ({ex.workers} worker{'s' if ex.workers > 1 else ''}): {rate:7.1f} "
            f"flights/s, {n_stable}/{len(gaits)} flew the full 20 s stably; speed-up over the "
            f"serial scipy baseline {rate / sp_rate:6.1f}x"
        )

    # 3. end to end
    ex = make_executor("processes")
    try:
        sweep(paper, ex, lambda r: r(gaits[:4]))
        for label, cfg in (("paper", paper), ("hurwitz", hurwitz)):
            for method in ("bisect", "scan"):

                def run(cfg=cfg, m=method):
                    return sweep(cfg, ex, lambda r: explore(all_cases(), r, 0.01, method=m))

                w, (_, runner) = median_time(run, args.repeat)
                print(
                    f"exploration 20 cases x 3 directions at 0.01 rad, {label:7s} {method:6s}: "
                    f"{w:6.1f} s, {runner.computed} flights"
                )
        if not args.skip_atlas:
            for label, cfg in (("paper", paper), ("hurwitz", hurwitz)):
                t0 = time.perf_counter()
                grid, runner = sweep(cfg, ex, lambda r: atlas(all_cases(), r, 0.05, 0.1))
                w = time.perf_counter() - t0
                n = sum(len(g.points) for g in grid)
                print(
                    f"atlas 20 cases at 0.05 rad ({n} grid gaits, {runner.computed} distinct), {label}: "
                    f"{w:6.1f} s, {runner.computed / w:.0f} flights/s"
                )
    finally:
        ex.close()


if __name__ == "__main__":
    main()
