"""Benchmark of the cbf-qp allocation: per-solve times of each path, C, and flights.

Usage: ``python benchmarks/bench_allocation.py [--instances N] [--batch B] [--duration T] [--repeat R]``

* Python paths on the same random instances (stage 2, the QP itself): the cvxpy
  reference (Clarabel), OSQP directly (warm-started), DAQP through ``casadi.conic`` and
  the SX enumeration in CasADi's virtual machine; median time per call.
* C: the SX enumeration generated and compiled (:func:`tiltcas.codegen.build`), called
  on N instances in one mapped call: ns per solve (target: <= 5 us).
* Flights (compiled backend, same batch of gaits): exact FL and cbf-qp; the ratio
  (target: <= 3x) and the extra time per control step and flight, amortised over the
  batch (target: <= 20 us per solve).

Timings on a shared machine are noisy: medians over repeats are printed.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from tiltcas.allocation import (
    CasadiAllocator,
    CbfLimits,
    CvxpyReference,
    OsqpAllocator,
    box_qp_function,
    cbf_qp_function,
)
from tiltcas.allocation_codegen import TEST_LIMITS, random_instances
from tiltcas.params import SimulationConfig


def bench_paths(inst, n_max_cvxpy=100):
    lim = TEST_LIMITS
    n = len(inst["rhs"])
    paths = {
        "cvxpy+clarabel": CvxpyReference(lim),
        "osqp (direct, warm)": OsqpAllocator(lim),
        "daqp (casadi.conic)": CasadiAllocator(lim, "daqp"),
        "enumeration (SX VM)": CasadiAllocator(lim),
    }
    # Only the instances that need the QP (stage 2), as each path sees them.
    qp = [i for i in range(n) if paths["osqp (direct, warm)"].allocate(*_args(inst, i)).status == "solved"]
    out = {}
    for name, path in paths.items():
        idx = qp[:n_max_cvxpy] if name.startswith("cvxpy") else qp
        path.allocate(*_args(inst, idx[0]))  # warm-up (cvxpy compiles the problem)
        times = []
        for i in idx:
            t0 = time.perf_counter()
            path.allocate(*_args(inst, i))
            times.append(time.perf_counter() - t0)
        out[name] = np.median(times)
        print(f"{name:22s}: median {1e6 * out[name]:9.1f} us per solve ({len(idx)} QP instances)")
    return qp, out


def _args(inst, i):
    return inst["delta"][i], inst["rhs"][i], inst["varpi"][i], inst["u_fl"][i]


def bench_c(inst, qp, repeat):
    from tiltcas.codegen import build

    n = len(qp)
    fn = cbf_qp_function().map(n)
    art = build([fn], "bench_cbf_qp_map")
    ext = art.load(fn.name())
    args = (
        inst["u_fl"][qp].T,
        np.hstack([inst["delta"][i] for i in qp]),
        inst["rhs"][qp].T,
        inst["varpi"][qp].T,
        TEST_LIMITS.vector(),
    )
    ext(*args)
    times, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(20):
            ext(*args)
        times.append((time.perf_counter() - t0) / (20 * n))
        cpu.append((time.process_time() - c0) / (20 * n))
    t, c = float(np.median(times)), float(np.median(cpu))
    print(
        f"C enumeration (compiled, mapped over {n} QP instances): {1e9 * t:.0f} ns wall, "
        f"{1e9 * c:.0f} ns CPU per solve (target <= 5000; ratio to target {c / 5e-6:.2f} CPU)"
    )
    print(
        f"  SX instructions: QP Function {cbf_qp_function().n_instructions()}, of which the enumeration "
        f"{box_qp_function().n_instructions()}"
    )
    return c


def bench_flights(batch, duration, repeat):
    from tiltcas.allocation_flight import CbfSimulator
    from tiltcas.simulate import Simulator

    sim = Simulator(backend="compiled")
    cs = CbfSimulator(sim)
    rng = np.random.default_rng(0)
    gaits = [tuple(g) for g in rng.uniform(-0.3, 0.3, (batch, 4))]
    cfg = SimulationConfig(duration=duration)
    lim = CbfLimits()
    sim.run_batch(gaits, config=cfg)  # compile and warm up both
    cs.run_batch(gaits, lim, config=cfg)
    te, tc, ce, cc = [], [], [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        exact = sim.run_batch(gaits, config=cfg)
        te.append(time.perf_counter() - t0)
        ce.append(time.process_time() - c0)
        t0, c0 = time.perf_counter(), time.process_time()
        flights = cs.run_batch(gaits, lim, config=cfg)
        tc.append(time.perf_counter() - t0)
        cc.append(time.process_time() - c0)
    qp_steps = sum(f.allocation.qp_steps for f in flights)
    steps_c = sum(f.allocation.steps for f in flights)
    steps_e = sum(len(r.t) for r in exact)  # the flights end at different times: compare per step
    e, c = float(np.median(te)) / steps_e, float(np.median(tc)) / steps_c
    ecpu, ccpu = float(np.median(ce)) / steps_e, float(np.median(cc)) / steps_c
    print(
        f"flights (compiled, batch {batch}, {duration:g} s): per control step and flight, exact "
        f"{1e6 * e:.2f} us, cbf-qp {1e6 * c:.2f} us wall (ratio {c / e:.2f}); CPU {1e6 * ecpu:.2f} vs "
        f"{1e6 * ccpu:.2f} us (ratio {ccpu / ecpu:.2f}; target <= 3); QP at {qp_steps} of {steps_c} steps"
    )
    n_exact = sim.step.n_instructions()
    n_qp = cbf_qp_function().n_instructions()
    share = qp_steps / max(steps_c, 1)
    print(
        f"  instruction count: exact step {n_exact} (4 RK4 stages); cbf-qp adds {n_qp} per QP call, 4 calls "
        f"per QP step at {100 * share:.0f} % of steps: a floor of {1 + 4 * share * n_qp / n_exact:.2f}x "
        "from the QP alone"
    )
    print(
        f"  extra per control step (4 allocations, QP only where U_fl leaves the box): "
        f"{1e6 * (c - e):.2f} us wall, {1e6 * (ccpu - ecpu):.2f} us CPU (target <= 20 us per solve)"
    )
    return e, c


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--instances", type=int, default=300)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--repeat", type=int, default=3)
    a = p.parse_args()
    inst = random_instances(a.instances, 11)
    qp, _ = bench_paths(inst)
    bench_c(inst, qp, a.repeat)
    bench_flights(a.batch, a.duration, a.repeat)


if __name__ == "__main__":
    main()
