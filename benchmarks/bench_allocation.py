"""Benchmark of the cbf-qp allocation: per-solve times of each path, C, and flights.

Usage: ``python benchmarks/bench_allocation.py [--instances N] [--batch B] [--duration T] [--repeat R]``

* Python paths on the same random instances (stage 2, the QP itself): the cvxpy
  reference (Clarabel), OSQP directly (warm-started), DAQP through ``casadi.conic`` and
  the SX enumeration in CasADi's virtual machine; median time per call.
* C: the two-stage allocation generated and compiled (:func:`tiltcas.codegen.build`),
  called on N instances in one mapped call, with the flat enumeration (baseline) and
  the tiered one (:mod:`tiltcas.allocation_tiered`, what the compiled flights use),
  interleaved: ns per solve (target: <= 5 us) and their ratio.
* Flights (compiled backend, same batch of gaits): exact FL (vectorised C, what a batch
  of 16 gets) and cbf-qp; the ratio (target: <= 3x), the ratio to the exact FL in
  scalar C, and the extra time per control step and flight, amortised over the batch
  (target: <= 20 us per solve).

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
    """The two-stage allocation in C, mapped over the QP instances: flat and tiered enumeration."""
    from tiltcas.codegen import build

    n = len(qp)
    args = (
        inst["u_fl"][qp].T,
        np.hstack([inst["delta"][i] for i in qp]),
        inst["rhs"][qp].T,
        inst["varpi"][qp].T,
        TEST_LIMITS.vector(),
    )
    exts = {}
    for solver in ("enum", "tiered"):
        fn = cbf_qp_function(solver).map(n)
        exts[solver] = build([fn], f"bench_cbf_qp_{solver}_map").load(fn.name())
        exts[solver](*args)
    same = np.array_equal(*(np.asarray(e(*args)[0]) for e in exts.values()), equal_nan=True)
    wall = {k: [] for k in exts}
    cpu = {k: [] for k in exts}
    for _ in range(repeat):
        for k, ext in exts.items():  # interleaved: the same load for both
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(20):
                ext(*args)
            wall[k].append((time.perf_counter() - t0) / (20 * n))
            cpu[k].append((time.process_time() - c0) / (20 * n))
    for k in exts:
        t, c = float(np.median(wall[k])), float(np.median(cpu[k]))
        print(
            f"C allocation, {k:6s} enumeration (compiled, mapped over {n} QP instances): "
            f"{1e9 * t:.0f} ns wall, "
            f"{1e9 * c:.0f} ns CPU per solve (target <= 5000: ratio {c / 5e-6:.2f})"
        )
    flat, tiered = float(np.median(cpu["enum"])), float(np.median(cpu["tiered"]))
    print(f"  tiered / flat CPU: {tiered / flat:.2f} (same commands bit for bit on these instances: {same})")
    print(
        f"  SX instructions: QP Function {cbf_qp_function().n_instructions()}, of which the enumeration "
        f"{box_qp_function().n_instructions()}"
    )
    return tiered


def bench_flights(batch, duration, repeat):
    import os

    from tiltcas.allocation_flight import CbfSimulator
    from tiltcas.simulate import Simulator

    sim = Simulator(backend="compiled")
    cs = CbfSimulator(sim)
    scalar = Simulator(backend="compiled")  # the exact FL in CasADi's scalar C (no vectorisation)
    rng = np.random.default_rng(0)
    gaits = [tuple(g) for g in rng.uniform(-0.3, 0.3, (batch, 4))]
    cfg = SimulationConfig(duration=duration)
    lim = CbfLimits()
    sim.run_batch(gaits, config=cfg)  # compile and warm up all three
    cs.run_batch(gaits, lim, config=cfg)
    old = os.environ.get("TILTCAS_VECTORIZE")
    os.environ["TILTCAS_VECTORIZE"] = "off"  # read when the scalar chunks are built (now)
    try:
        scalar.run_batch(gaits, config=cfg)
    finally:
        os.environ.pop("TILTCAS_VECTORIZE") if old is None else os.environ.update(TILTCAS_VECTORIZE=old)
    te, tc, ce, cc, cs_cpu = [], [], [], [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        exact = sim.run_batch(gaits, config=cfg)
        te.append(time.perf_counter() - t0)
        ce.append(time.process_time() - c0)
        t0, c0 = time.perf_counter(), time.process_time()
        flights = cs.run_batch(gaits, lim, config=cfg)
        tc.append(time.perf_counter() - t0)
        cc.append(time.process_time() - c0)
        c0 = time.process_time()
        scalar.run_batch(gaits, config=cfg)
        cs_cpu.append(time.process_time() - c0)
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
    scpu = float(np.median(cs_cpu)) / steps_e
    print(
        f"  exact FL in scalar C (what the cbf-qp step is built from): {1e6 * scpu:.2f} us CPU per step; "
        f"cbf-qp / scalar exact {ccpu / scpu:.2f}, vectorised / scalar exact {ecpu / scpu:.2f}"
    )
    n_exact = sim.step.n_instructions()
    n_qp = cbf_qp_function().n_instructions()
    share = qp_steps / max(steps_c, 1)
    print(
        f"  instruction count: exact step {n_exact} (4 RK4 stages); cbf-qp adds {n_qp} per QP call, 4 calls "
        f"per QP step at {100 * share:.0f} % of steps: a floor of {1 + 4 * share * n_qp / n_exact:.2f}x "
        "from the flat enumeration alone (the tiered one stops early)"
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
