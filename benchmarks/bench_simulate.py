"""One 20 s closed-loop flight of Gait 1: compiled fixed-step simulator vs a SciPy baseline.

Baseline: what a user would write without CasADi, ``scipy.integrate.solve_ivp`` (RK45)
with the hand-derived NumPy right-hand side of :mod:`tiltcas.model.numpy_oracle`, at *matched
accuracy*: the loosest tolerance whose largest state error against a tight CVODES
reference (rtol = atol = 1e-12) is no worse than the RK4 simulator's.
Candidate: :class:`tiltcas.flight.simulator.Simulator` (RK4, dt = 0.01 s), one flight, and a
batch of many gaits at once, with each available backend side by side: ``sx`` (CasADi's
virtual machine), ``compiled`` (CasADi's scalar C under a ``map`` over threads) and
``vector`` (the batch-vectorised C of :mod:`tiltcas.codegen.vectorize`, lanes of SIMD
registers, the stability monitor in C). The two compiled paths give the same bits (one
shared atan2, :data:`tiltcas.codegen.builder.ATAN2_C`); ``sx`` agrees with them within
:data:`tiltcas.codegen.backend.VM_TOLERANCE`. The headline pair uses the last one.

Run: ``python benchmarks/bench_simulate.py [--repeat 9] [--batch 64]``. Prints medians
and ratios; CPU time is process time (all threads), wall time is elapsed time. The
headline ratio comes from interleaved pairs (one baseline flight, then one batch), the
median of the per-pair ratios, so that drifts of the machine's speed cancel. Each round
also pairs the baseline with a one-thread batch on each core in turn, both pinned to it
(the cores of a shared machine need not run at one speed). The load average is printed
with the numbers (the machine is often shared).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from tiltcas.flight.simulator import Simulator, paper_initial_state
from tiltcas.model.numpy_oracle import simulate_scipy
from tiltcas.model.params import GAIT_1, SimulationConfig


def timed(fn, repeat):
    walls, cpus = [], []
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus), out


class Policy:
    """A simulator run under one ``$TILTCAS_VECTORIZE`` policy (read when a chunk is built)."""

    def __init__(self, sim: Simulator, policy: str | None) -> None:
        self.sim, self.policy = sim, policy

    def _call(self, method, *args, **kwargs):
        old = os.environ.get("TILTCAS_VECTORIZE")
        try:
            if self.policy is not None:
                os.environ["TILTCAS_VECTORIZE"] = self.policy
            return getattr(self.sim, method)(*args, **kwargs)
        finally:
            if old is None:
                os.environ.pop("TILTCAS_VECTORIZE", None)
            else:
                os.environ["TILTCAS_VECTORIZE"] = old

    def run(self, *args, **kwargs):
        return self._call("run", *args, **kwargs)

    def run_batch(self, *args, **kwargs):
        return self._call("run_batch", *args, **kwargs)


def backends():
    yield "sx", Policy(Simulator(), None)
    try:
        yield "compiled", Policy(Simulator(backend="compiled"), "off")  # CasADi's scalar C, map
        yield "vector", Policy(Simulator(backend="compiled"), "on")  # batch-vectorised C
    except TypeError:  # backend not available in this version
        return
    except Exception as exc:  # noqa: BLE001 - report and go on (e.g. no C compiler)
        print(f"compiled backend unavailable: {exc}")


def pinnable_cores() -> list[int]:
    """The cores this process may run on, if it can pin a thread to one (else ``[]``).

    A shared machine's cores need not be equally fast (on this one, a virtual machine, the
    chunk has run up to 1.75x slower on one core than on the other for tens of seconds, and
    both cores have moved between about 0.6 and 1.1 ms per flight within minutes, invisible
    to the guest's scheduler), so a batch on two threads averages two speeds. A baseline
    flight and a one-thread batch pinned to the same core compare like with like.
    """
    if not hasattr(os, "sched_setaffinity"):
        return []
    cores = sorted(os.sched_getaffinity(0))
    return cores if len(cores) >= 2 else []


def pinned(cpu: int, fn):
    """``fn()`` with this thread pinned to ``cpu`` (its affinity restored after)."""
    old = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})  # this thread only; a one-thread batch runs in it
    try:
        return fn()
    finally:
        os.sched_setaffinity(0, old)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=9)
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

    def baseline():
        return simulate_scipy(GAIT_1, x0, 20.0, rtol=tol, atol=tol, t_eval=ref.t)

    print(
        f"accuracy vs CVODES (1e-12), max abs state error: RK4 dt=0.01 {err_rk4:.2e}, "
        f"SciPy RK45 rtol=atol={tol:.3g} {err_sp:.2e}"
    )
    gaits = [GAIT_1] * args.batch
    runs = list(backends())
    for _, s in runs:  # build and warm the single and batch functions
        s.run(GAIT_1, config=cfg)
        s.run_batch(gaits, config=cfg)

    # The headline pair, interleaved: this VM's speed drifts by tens of per cent between
    # seconds, so each baseline flight is timed next to one batch and the ratio is taken
    # per pair; the median of the pair ratios is the speed-up.
    # Each round also pairs the baseline and a one-thread batch pinned to each core, so that
    # the two-thread batch and the cores alone are measured at the same moments.
    best = runs[-1]
    cores = pinnable_cores()
    pairs, core_rounds = [], {c: [] for c in cores}
    for _ in range(args.repeat):
        wb, cb, _ = timed(baseline, 1)
        wc, cc, _ = timed(lambda s=best[1]: s.run_batch(gaits, config=cfg), 1)
        pairs.append((wb, cb, wc / args.batch, cc / args.batch))
        for cpu in cores:
            _, cb1, _ = pinned(cpu, lambda: timed(baseline, 1))
            _, cc1, _ = pinned(cpu, lambda: timed(lambda: best[1].run_batch(gaits, config=cfg, threads=1), 1))
            core_rounds[cpu].append((cb1, cc1 / args.batch))
    per_core = {
        c: (
            statistics.median(p[0] for p in v),
            statistics.median(p[1] for p in v),
            statistics.median(p[0] / p[1] for p in v),
        )
        for c, v in core_rounds.items()
    }
    w_sp, c_sp = statistics.median(p[0] for p in pairs), statistics.median(p[1] for p in pairs)
    print(
        f"baseline  scipy solve_ivp, one flight: median wall {w_sp * 1e3:8.2f} ms, cpu {c_sp * 1e3:8.2f} ms"
    )

    for name, s in runs:
        w1, c1, _ = timed(lambda s=s: s.run(GAIT_1, config=cfg), args.repeat)
        wb, cb, res = timed(lambda s=s: s.run_batch(gaits, config=cfg), args.repeat)
        wb, cb = wb / args.batch, cb / args.batch
        same = np.array_equal(res[0].x, s.run(GAIT_1, config=cfg).x)
        if name != "sx":
            same = same and np.array_equal(res[0].x, runs[1][1].run(GAIT_1, config=cfg).x)
        print(
            f"{name:9s} one flight:            median wall {w1 * 1e3:8.2f} ms, cpu {c1 * 1e3:8.2f} ms"
            f"   speed-up over baseline (wall) {w_sp / w1:6.1f}x"
        )
        print(
            f"{name:9s} batch of {args.batch}, per flight: median wall {wb * 1e3:8.2f} ms, "
            f"cpu {cb * 1e3:8.2f} ms   speed-up (wall) {w_sp / wb:6.1f}x, (cpu) {c_sp / cb:6.1f}x"
            f"   batch == single{' == compiled single' if name != 'sx' else ''}: {same}"
        )

    ratio_w = statistics.median(p[0] / p[2] for p in pairs)
    ratio_c = statistics.median(p[1] / p[3] for p in pairs)
    lo, hi = min(p[0] / p[2] for p in pairs), max(p[0] / p[2] for p in pairs)
    cpu_flight = statistics.median(p[3] for p in pairs)
    print(
        f"{best[0]} batch of {args.batch} vs baseline, {args.repeat} interleaved pairs: median speed-up "
        f"{ratio_w:.1f}x wall (pairs {lo:.0f}-{hi:.0f}x), {ratio_c:.1f}x CPU; "
        f"{cpu_flight * 1e3:.2f} ms CPU per flight"
    )
    for cpu, (c_base, c_flight, ratio) in per_core.items():
        print(
            f"{best[0]} batch of {args.batch} on one thread pinned to core {cpu}, {args.repeat} pairs "
            f"with the baseline on the same core, in the same rounds: {c_flight * 1e3:.2f} ms CPU per flight "
            f"(baseline {c_base * 1e3:.0f} ms), {ratio:.1f}x CPU"
        )
    print(f"load average (1, 5, 15 min): {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(
        f"targets: >= 100x faster (wall): {'met' if ratio_w >= 100 else 'NOT met'}; "
        f"<= 5 ms CPU per flight: {'met' if cpu_flight <= 5e-3 else 'NOT met'}; "
        f"on all cores: <= 0.7 ms CPU per flight: {'met' if cpu_flight <= 0.7e-3 else 'NOT met'}, "
        f">= 300x CPU: {'met' if ratio_c >= 300 else 'NOT met'}"
    )
    if per_core:
        print(
            "one thread, per core: <= 0.7 ms CPU per flight: "
            + ", ".join(f"core {c} {'met' if v[1] <= 0.7e-3 else 'NOT met'}" for c, v in per_core.items())
            + "; >= 300x CPU: "
            + ", ".join(f"core {c} {'met' if v[2] >= 300 else 'NOT met'}" for c, v in per_core.items())
        )


if __name__ == "__main__":
    main()
