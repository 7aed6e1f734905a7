"""One 20 s closed-loop flight of Gait 1: compiled fixed-step simulator vs a SciPy baseline.

Baseline: what a user would write without CasADi, ``scipy.integrate.solve_ivp`` (RK45)
with the hand-derived NumPy right-hand side of :mod:`tiltcas.baseline`, at *matched
accuracy*: the loosest tolerance whose largest state error against a tight CVODES
reference (rtol = atol = 1e-12) is no worse than the RK4 simulator's.
Candidate: :class:`tiltcas.simulate.Simulator` (RK4, dt = 0.01 s), one flight, and a
batch of many gaits at once (CasADi ``map`` over threads), with each available backend.

Run: ``python benchmarks/bench_simulate.py [--repeat 5] [--batch 64]``. Prints medians
and ratios; CPU time is process time (all threads), wall time is elapsed time.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from tiltcas.baseline import simulate_scipy
from tiltcas.params import GAIT_1, SimulationConfig
from tiltcas.simulate import Simulator, paper_initial_state


def timed(fn, repeat):
    walls, cpus = [], []
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus), out


def backends():
    yield "sx", Simulator()
    try:
        yield "compiled", Simulator(backend="compiled")
    except TypeError:  # backend not available in this version
        return
    except Exception as exc:  # noqa: BLE001 - report and go on (e.g. no C compiler)
        print(f"compiled backend unavailable: {exc}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--batch", type=int, default=64)
    args = ap.parse_args()

    cfg = SimulationConfig(duration=20.0, dt=0.01)
    sim = Simulator()
    x0 = paper_initial_state()
    ref = sim.run(GAIT_1, config=SimulationConfig(duration=20.0, integrator="cvodes", rtol=1e-12, atol=1e-12))
    rk4 = sim.run(GAIT_1, config=cfg)
    err_rk4 = float(np.abs(rk4.x - ref.x).max())

    chosen = None
    for tol in 10.0 ** -np.arange(5.0, 10.01, 0.25):  # four tolerances per decade
        sol = simulate_scipy(GAIT_1, x0, 20.0, rtol=tol, atol=tol, t_eval=ref.t)
        err = float(np.abs(sol.y.T - ref.x).max())
        if err <= err_rk4:
            chosen = (tol, err)
            break
    if chosen is None:
        raise SystemExit("no SciPy tolerance matched the RK4 accuracy")
    tol, err_sp = chosen
    w_sp, c_sp, _ = timed(lambda: simulate_scipy(GAIT_1, x0, 20.0, rtol=tol, atol=tol, t_eval=ref.t),
                          max(3, args.repeat // 2))  # fmt: skip
    print(f"accuracy vs CVODES (1e-12), max abs state error: RK4 dt=0.01 {err_rk4:.2e}, "
          f"SciPy RK45 rtol=atol={tol:.3g} {err_sp:.2e}")
    print(f"baseline  scipy solve_ivp, one flight: median wall {w_sp * 1e3:8.2f} ms, "
          f"cpu {c_sp * 1e3:8.2f} ms")

    gaits = [GAIT_1] * args.batch
    for name, s in backends():
        s.run(GAIT_1, config=cfg)
        s.run_batch(gaits, config=cfg)  # build and warm the batch functions
        w1, c1, _ = timed(lambda s=s: s.run(GAIT_1, config=cfg), args.repeat)
        wb, cb, res = timed(lambda s=s: s.run_batch(gaits, config=cfg), args.repeat)
        wb, cb = wb / args.batch, cb / args.batch
        same = np.array_equal(res[0].x, s.run(GAIT_1, config=cfg).x)
        print(f"{name:9s} one flight:            median wall {w1 * 1e3:8.2f} ms, cpu {c1 * 1e3:8.2f} ms"
              f"   speed-up over baseline (wall) {w_sp / w1:6.1f}x")
        print(f"{name:9s} batch of {args.batch}, per flight: median wall {wb * 1e3:8.2f} ms, "
              f"cpu {cb * 1e3:8.2f} ms   speed-up (wall) {w_sp / wb:6.1f}x, (cpu) {c_sp / cb:6.1f}x"
              f"   batch == single: {same}")  # fmt: skip


if __name__ == "__main__":
    main()
