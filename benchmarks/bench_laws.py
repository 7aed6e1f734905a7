"""Cost per flight of the laws beside the paper's, in batch, against the paper law.

The same 64 gaits near Gaits 1 and 2, 20 s, RK4 dt = 0.01 s, compiled backend, rigid plant
with +10 % mass, from the hover trim: the paper law (the baseline, on the same extended
closed-loop pipeline), the integral law and INDI, each with its default gains. Interleaved
triples (one batch of each law in turn), CPU time per flight, the median of the per-triple
ratios, so drifts of the machine's speed cancel; the first call of each (compilation or
cache load) is not timed. Targets: integral at most 1.3x, indi at most 1.6x the paper law.

Run: ``python benchmarks/bench_laws.py [--repeat 5] [--batch 64] [--backend compiled]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from tiltcas.flight.simulator import Simulator, initial_state
from tiltcas.flight.vehicles import ParameterErrors, PlantOptions, VehicleSpec
from tiltcas.model.laws import ControlLaw, default_gains
from tiltcas.model.params import GAIT_1, GAIT_2, Gains, SimulationConfig

TARGETS = {"integral": 1.3, "indi": 1.6}


def gaits(batch: int) -> list[tuple[float, ...]]:
    rng = np.random.default_rng(0)
    base = np.array([GAIT_1, GAIT_2] * (batch // 2 + 1))[:batch]
    return [tuple(g) for g in base + rng.uniform(-0.03, 0.03, base.shape)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--backend", choices=("sx", "compiled"), default="compiled")
    a = ap.parse_args()
    spec = VehicleSpec(plant=PlantOptions(model="rigid", errors=ParameterErrors({"m": 0.1})))
    cfg = SimulationConfig(duration=20.0)
    gs = gaits(a.batch)
    x0 = [initial_state("trim", g) for g in gs]
    runs = {}
    for name in ("paper", "integral", "indi"):
        gains = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3) if name == "paper" else default_gains(name)[0]
        sim = Simulator(spec, law=ControlLaw(name, ki=default_gains(name)[1]), backend=a.backend)
        sim.run_batch(gs, gains, x0, cfg, threads=1, record_every=cfg.n_steps + 1)  # build, compile
        runs[name] = (sim, gains)
    times = {k: [] for k in runs}
    for _ in range(a.repeat):
        for name, (sim, gains) in runs.items():
            c0 = time.process_time()
            out = sim.run_batch(gs, gains, x0, cfg, threads=1, record_every=cfg.n_steps + 1)
            times[name].append((time.process_time() - c0) / len(gs))
            stable = sum(r.stable for r in out)
        print("  round: " + ", ".join(f"{k} {v[-1] * 1e3:.2f} ms" for k, v in times.items()))
    base = times["paper"]
    print(f"CPU per flight (median of {a.repeat}, batch {a.batch}, {a.backend}):")
    print(f"  paper    {statistics.median(base) * 1e3:.3f} ms (baseline)")
    ok = True
    for name, limit in TARGETS.items():
        ratio = statistics.median([t / b for t, b in zip(times[name], base, strict=True)])
        ms = statistics.median(times[name]) * 1e3
        print(f"  {name:8s} {ms:.3f} ms, ratio {ratio:.2f} (target <= {limit})")
        ok &= ratio <= limit
    print("targets met" if ok else "a target is missed")
    del stable
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
