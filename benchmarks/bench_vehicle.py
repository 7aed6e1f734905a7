"""Real-vehicle targets of issue 13: full plant vs paper plant, and the robust atlas time.

1. Per flight in batch, compiled backend: the full plant (rigid body + rotor inertia +
   motor limits) against the paper plant, the same 64 gaits of 20 s, RK4 dt = 0.01 s,
   under the paper's design (the target: the plant's cost) and under the rigid design
   (whose law also cancels omega x I omega and the rotors' gyroscopic torque). Target:
   at most 1.5x. Interleaved pairs (one paper
   batch, one full batch), the median of the per-pair ratios, so drifts of the machine's
   speed cancel; the first call of each (compilation or cache load) is not timed.
2. The robust atlas at the default resolution (0.05 rad, margin 0.1) with N = 16
   variants (10 % spread on m, I, Kf, Km, L), compiled backend, local processes, an empty
   store: measured on ``--cases`` cases (default 1) and extrapolated linearly to the
   20 cases of the paper. Target: at most 5 minutes on 2 cores for all 20.

   The atlas runs with the ``tiltcas atlas`` defaults of ``--batch`` and ``--chunk`` (64 and
   64); ``--baseline`` also runs it with ``explore``'s (8 and 16), prints the ratio and checks
   that both give the same fractions and causes.

Run: ``python benchmarks/bench_vehicle.py [--repeat 5] [--batch 64] [--cases 1] [--skip-atlas]
[--skip-plant] [--baseline]``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from tiltcas.flight.simulator import Simulator
from tiltcas.flight.vehicles import ActuatorLimits, PlantOptions, Spread, VehicleSpec
from tiltcas.model.params import GAIT_1, GAIT_2, Gains, SimulationConfig

HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)
FULL = PlantOptions("rigid", 2.0e-5, ActuatorLimits((100.0, 1000.0), 1.0e4))


def flights(batch: int) -> list[tuple[float, ...]]:
    rng = np.random.default_rng(0)
    base = np.array([GAIT_1, GAIT_2] * (batch // 2 + 1))[:batch]
    return [tuple(g) for g in base + rng.uniform(-0.05, 0.05, base.shape)]


def _pairs(a: Simulator, b: Simulator, gaits, cfg, repeat: int) -> tuple[float, float, float]:
    """Median times of a and b and the median of the interleaved per-pair ratios b / a."""
    ta, tb, ratios = [], [], []
    for _ in range(repeat):
        w0 = time.perf_counter()
        a.run_batch(gaits, HURWITZ, config=cfg, threads=2, record_every=cfg.n_steps + 1)
        w1 = time.perf_counter()
        b.run_batch(gaits, HURWITZ, config=cfg, threads=2, record_every=cfg.n_steps + 1)
        w2 = time.perf_counter()
        ta.append(w1 - w0)
        tb.append(w2 - w1)
        ratios.append((w2 - w1) / (w1 - w0))
    return statistics.median(ta), statistics.median(tb), statistics.median(ratios)


def bench_plant(repeat: int, batch: int) -> None:
    cfg = SimulationConfig(duration=20.0, dt=0.01)
    gaits = flights(batch)
    paper = Simulator(backend="compiled")
    full = Simulator(VehicleSpec(plant=FULL), backend="compiled")  # the plant alone: same (paper) design
    full_rigid = Simulator(
        VehicleSpec(plant=FULL, design="rigid"), backend="compiled"
    )  # and the law that cancels it
    for sim in (paper, full, full_rigid):  # compile (or load from the cache) outside the timing
        r = sim.run_batch(gaits, HURWITZ, config=cfg, record_every=cfg.n_steps + 1)
        n_full = sum(x.verdict.t_fail is None or x.verdict.t_fail >= cfg.duration for x in r)
        print(f"{sim.plant.model:6s} plant, {sim.design} design: {n_full}/{batch} flights run the full 20 s")
    for name, sim in (("full plant, paper design", full), ("full plant, rigid design", full_rigid)):
        tp, tf, r = _pairs(paper, sim, gaits, cfg, repeat)
        print(
            f"{name}: {batch} flights {tf * 1e3:.0f} ms vs paper plant {tp * 1e3:.0f} ms; "
            f"ratio (median of {repeat} interleaved pairs) {r:.2f}x (target <= 1.5x)"
        )


def bench_robust(n_cases: int, batch: int | None = None, chunk: int | None = None):
    from tiltcas.cli.atlas import ATLAS_BATCH, ATLAS_CHUNK
    from tiltcas.conditions.families import all_cases
    from tiltcas.sweep.executors import Runner, make_executor
    from tiltcas.sweep.explore import SweepConfig
    from tiltcas.sweep.robust import robust_atlas, variant_configs
    from tiltcas.sweep.store import ResultStore

    batch = ATLAS_BATCH if batch is None else batch
    chunk = ATLAS_CHUNK if chunk is None else chunk
    spread = Spread((("m", 0.1), ("I", 0.1), ("Kf", 0.1), ("Km", 0.1), ("L", 0.1)))
    base = SweepConfig(gains=HURWITZ, backend="compiled", batch=batch)
    configs = variant_configs(base, spread, 16, 0)
    cases = all_cases()[:n_cases]
    with tempfile.TemporaryDirectory() as tmp:
        store = ResultStore(Path(tmp) / "s.sqlite")
        ex = make_executor("processes", 2)

        def evaluate_for(config):
            return Runner(config, ex, store, chunk, progress=False)

        try:
            t0 = time.perf_counter()
            grid = robust_atlas(cases, evaluate_for, configs)
            secs = time.perf_counter() - t0
        finally:
            ex.close()
            store.close()
    n = sum(len(g.points) for g in grid) * 16
    print(
        f"robust atlas N = 16, {n_cases} case(s), batch {batch}, chunk {chunk}, {n} flights: "
        f"{secs:.1f} s ({n / secs:.0f} flights/s)"
    )
    print(f"extrapolated to 20 cases: {secs * 20 / n_cases / 60:.1f} min (target <= 5 min on 2 cores)")
    return secs, grid


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--cases", type=int, default=1)
    ap.add_argument("--skip-atlas", action="store_true")
    ap.add_argument("--skip-plant", action="store_true", help="time the robust atlas only")
    ap.add_argument("--baseline", action="store_true", help="also time the atlas with batch 8 / chunk 16")
    args = ap.parse_args()
    if not args.skip_plant:
        bench_plant(args.repeat, args.batch)
    if not args.skip_atlas:
        secs, grid = bench_robust(args.cases)  # the atlas command's batch and chunk
        if args.baseline:  # the former explore defaults (batch 8, chunk 16): the same numbers, slower
            base_secs, base_grid = bench_robust(args.cases, 8, 16)
            same = all(
                np.array_equal(a.fraction, b.fraction) and a.top_cause == b.top_cause
                for a, b in zip(grid, base_grid, strict=True)
            )
            ratio = base_secs / secs
            print(f"batch 8 / chunk 16 over the atlas defaults: {ratio:.2f}x; identical results: {same}")


if __name__ == "__main__":
    main()
