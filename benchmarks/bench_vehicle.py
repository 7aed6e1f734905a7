"""Real-vehicle targets of issue 13: full plant vs paper plant, and the robust atlas time.

1. Per flight in batch, compiled backend: the full plant (rigid body + rotor inertia +
   motor limits, rigid design) against the paper plant (paper design), the same 64
   gaits of 20 s, RK4 dt = 0.01 s. Target: at most 1.5x. Interleaved pairs (one paper
   batch, one full batch), the median of the per-pair ratios, so drifts of the machine's
   speed cancel; the first call of each (compilation or cache load) is not timed.
2. The robust atlas at the default resolution (0.05 rad, margin 0.1) with N = 16
   variants (10 % spread on m, I, Kf, Km, L), compiled backend, local processes, an empty
   store: measured on ``--cases`` cases (default 1) and extrapolated linearly to the
   20 cases of the paper. Target: at most 5 minutes on 2 cores for all 20.

Run: ``python benchmarks/bench_vehicle.py [--repeat 5] [--batch 64] [--cases 1] [--skip-atlas]``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from tiltcas.params import GAIT_1, GAIT_2, Gains, SimulationConfig
from tiltcas.simulate import Simulator
from tiltcas.vehicles import ActuatorLimits, PlantOptions, Spread

HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)
FULL = PlantOptions("rigid", 2.0e-5, ActuatorLimits((100.0, 1000.0), 1.0e4))


def flights(batch: int) -> list[tuple[float, ...]]:
    rng = np.random.default_rng(0)
    base = np.array([GAIT_1, GAIT_2] * (batch // 2 + 1))[:batch]
    return [tuple(g) for g in base + rng.uniform(-0.05, 0.05, base.shape)]


def bench_plant(repeat: int, batch: int) -> None:
    cfg = SimulationConfig(duration=20.0, dt=0.01)
    gaits = flights(batch)
    paper = Simulator(backend="compiled")
    full = Simulator(backend="compiled", plant=FULL, design="rigid")
    for sim in (paper, full):  # compile (or load from the cache) outside the timing
        sim.run_batch(gaits, HURWITZ, config=cfg, record_every=cfg.n_steps + 1)
    ratios, tp, tf = [], [], []
    for _ in range(repeat):
        w0 = time.perf_counter()
        rp = paper.run_batch(gaits, HURWITZ, config=cfg, threads=2, record_every=cfg.n_steps + 1)
        w1 = time.perf_counter()
        rf = full.run_batch(gaits, HURWITZ, config=cfg, threads=2, record_every=cfg.n_steps + 1)
        w2 = time.perf_counter()
        tp.append(w1 - w0)
        tf.append(w2 - w1)
        ratios.append((w2 - w1) / (w1 - w0))
    steps_p = sum(len(r.t) for r in rp)  # flights stop at their first event: compare per step too
    steps_f = sum(len(r.t) for r in rf)
    print(f"paper plant, {batch} flights: median {statistics.median(tp) * 1e3:.1f} ms ({steps_p} samples)")
    print(f"full plant,  {batch} flights: median {statistics.median(tf) * 1e3:.1f} ms ({steps_f} samples)")
    r = statistics.median(ratios)
    per_step = r * steps_p / steps_f
    print(f"ratio full / paper per batch (median of {repeat} interleaved pairs): {r:.2f}x (target <= 1.5x)")
    print(f"ratio per simulated sample: {per_step:.2f}x")


def bench_robust(n_cases: int) -> None:
    from tiltcas.executors import Runner, make_executor
    from tiltcas.families import all_cases
    from tiltcas.gait import SweepConfig
    from tiltcas.robust import robust_atlas, variant_configs
    from tiltcas.store import ResultStore

    spread = Spread((("m", 0.1), ("I", 0.1), ("Kf", 0.1), ("Km", 0.1), ("L", 0.1)))
    base = SweepConfig(gains=HURWITZ, backend="compiled")
    configs = variant_configs(base, spread, 16, 0)
    cases = all_cases()[:n_cases]
    with tempfile.TemporaryDirectory() as tmp:
        store = ResultStore(Path(tmp) / "s.sqlite")
        ex = make_executor("processes", 2)

        def evaluate_for(config):
            return Runner(config, ex, store, progress=False)

        try:
            t0 = time.perf_counter()
            grid = robust_atlas(cases, evaluate_for, configs)
            secs = time.perf_counter() - t0
        finally:
            ex.close()
            store.close()
    n = sum(len(g.points) for g in grid) * 16
    print(f"robust atlas N = 16, {n_cases} case(s), {n} flights: {secs:.1f} s ({n / secs:.0f} flights/s)")
    print(f"extrapolated to 20 cases: {secs * 20 / n_cases / 60:.1f} min (target <= 5 min on 2 cores)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--cases", type=int, default=1)
    ap.add_argument("--skip-atlas", action="store_true")
    args = ap.parse_args()
    bench_plant(args.repeat, args.batch)
    if not args.skip_atlas:
        bench_robust(args.cases)


if __name__ == "__main__":
    main()
