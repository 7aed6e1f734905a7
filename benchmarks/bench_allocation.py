"""Benchmark of the cbf-qp allocation: per-solve times of each path, C, and flights.

Usage: ``python benchmarks/bench_allocation.py [--instances N] [--batch B] [--duration T] [--repeat R]``

* Python paths on the same random instances (stage 2, the QP itself): the cvxpy
  reference (Clarabel), OSQP directly (warm-started), DAQP through ``casadi.conic``,
  the SX enumeration and PDAS (:mod:`tiltcas.allocation.pdas`) in CasADi's virtual
  machines; median time per call (Python call overhead included).
* C: the two-stage allocation generated and compiled (:func:`tiltcas.codegen.build`),
  mapped over the N instances that need the QP, with the flat enumeration (baseline),
  the tiered one (:mod:`tiltcas.allocation.tiered`, the previous default) and PDAS with
  the enumeration as its fallback (what the compiled flights and ``codegen --allocation
  cbf-qp`` use), interleaved: ns per solve (target: <= 5 us) and the ratios to the flat
  enumeration. The C call is timed through preset buffers (``Function.buffer``); the
  NumPy-to-DM conversion of an ordinary call, which costs more than the solve, is
  printed apart.
* Flights (compiled backend, same batch of gaits): exact FL (vectorised C, what a batch
  of 16 gets) and cbf-qp with the tiered enumeration and with PDAS, interleaved; the
  ratio to the exact FL (target: <= 3x), the ratio to the exact FL in scalar C, the
  extra time per control step and flight, amortised over the batch (target: <= 20 us
  per solve), and whether the two cbf-qp paths fly the same flights.

Timings on a shared machine are noisy: medians over repeats are printed.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from tiltcas.allocation.cbf_qp import (
    CasadiAllocator,
    CbfLimits,
    CvxpyReference,
    OsqpAllocator,
    box_qp_function,
    cbf_bounds_function,
    cbf_qp_function,
)
from tiltcas.allocation.export import TEST_LIMITS, random_instances
from tiltcas.model.params import SimulationConfig


def bench_paths(inst, n_max_cvxpy=100):
    lim = TEST_LIMITS
    n = len(inst["rhs"])
    paths = {
        "cvxpy+clarabel": CvxpyReference(lim),
        "osqp (direct, warm)": OsqpAllocator(lim),
        "daqp (casadi.conic)": CasadiAllocator(lim, "daqp"),
        "enumeration (SX VM)": CasadiAllocator(lim),
        "pdas (MX VM)": CasadiAllocator(lim, "pdas"),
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


#: The C paths timed side by side: the flat enumeration (baseline), tiered, PDAS (exported).
C_SOLVERS = ("enum", "tiered", "pdas")


def bench_c(inst, qp, repeat):
    """The two-stage allocation in C, mapped over the QP instances: each of :data:`C_SOLVERS`.

    Returns the PDAS path's CPU time per solve (what ``codegen --allocation cbf-qp`` exports).
    """
    from tiltcas.allocation.pdas import box_qp_pdas_function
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
    for solver in C_SOLVERS:
        fn = cbf_qp_function(solver).map(n)
        exts[solver] = build([fn], f"bench_cbf_qp_{solver}_map").load(fn.name())
    outs = {k: [np.asarray(o) for o in e(*args)] for k, e in exts.items()}
    calls = {k: _buffered(e, args) for k, e in exts.items()}  # the C alone: preset buffers, no conversion
    wall = {k: [] for k in exts}
    cpu = {k: [] for k in exts}
    conv = []
    for _ in range(repeat):
        for k, evaluate in calls.items():  # interleaved: the same load for all
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(20):
                evaluate()
            wall[k].append((time.perf_counter() - t0) / (20 * n))
            cpu[k].append((time.process_time() - c0) / (20 * n))
        c0 = time.process_time()
        for _ in range(20):
            exts["enum"](*args)
        conv.append((time.process_time() - c0) / (20 * n) - cpu["enum"][-1])
    flat = float(np.median(cpu["enum"]))
    lo, hi = (np.asarray(a) for a in cbf_bounds_function().map(n)(args[3], args[4])[0:2])
    scale = 1.0 + np.maximum(np.abs(lo), np.abs(hi))
    for k in exts:
        t, c = float(np.median(wall[k])), float(np.median(cpu[k]))
        u, flags = outs[k]
        ok = np.array_equal(flags, outs["enum"][1])
        diff = np.nanmax(np.abs(u - outs["enum"][0]) / scale)
        print(
            f"C allocation, {k:6s} (compiled, mapped over {n} QP instances): {1e9 * t:.0f} ns wall, "
            f"{1e9 * c:.0f} ns CPU per solve (target <= 5000: ratio {c / 5e-6:.2f}); / enum {c / flat:.2f}; "
            f"vs enum: same flags {ok}, max |du| / box scale {diff:.1e}"
        )
    print(
        f"  (a call with NumPy arguments converted to DM adds {1e9 * float(np.median(conv)):.0f} ns per "
        "instance, the same for every path: not included above)"
    )
    print(
        f"  SX instructions: QP Function {cbf_qp_function().n_instructions()}, of which the enumeration "
        f"{box_qp_function().n_instructions()}; one PDAS run {box_qp_pdas_function().n_instructions()}"
    )
    return float(np.median(cpu["pdas"]))


def _buffered(fn, args):
    """``evaluate`` of ``fn`` on ``args`` through preset buffers (``Function.buffer``): the C call alone."""
    buf, evaluate = fn.buffer()
    keep = [buf]  # the buffer and its arrays must outlive every call
    for i, a in enumerate(args):
        a = np.asarray(a, dtype=float)
        n1, n2 = fn.size_in(i)
        a = a.reshape((n1, n2), order="F") if a.size == n1 * n2 else np.tile(a.reshape(n1, 1), (1, n2))
        a = np.asfortranarray(a)
        keep.append(a)
        buf.set_arg(i, memoryview(a.reshape(-1, order="F")))
    for i in range(fn.n_out()):
        r = np.empty(fn.nnz_out(i))
        keep.append(r)
        buf.set_res(i, memoryview(r))

    def run():
        evaluate()
        return keep

    return run


#: The cbf-qp flight paths timed side by side (compiled backend): the tiered enumeration
#: (the previous default) and PDAS with the enumeration as its fallback (the default).
FLIGHT_SOLVERS = ("tiered", "pdas")


def bench_flights(batch, duration, repeat):
    import os

    from tiltcas.allocation.flight import CbfSimulator
    from tiltcas.flight.simulator import Simulator

    sim = Simulator(backend="compiled")
    cbf = {k: CbfSimulator(sim, solver=k) for k in FLIGHT_SOLVERS}
    scalar = Simulator(backend="compiled")  # the exact FL in CasADi's scalar C (no vectorisation)
    rng = np.random.default_rng(0)
    gaits = [tuple(g) for g in rng.uniform(-0.3, 0.3, (batch, 4))]
    cfg = SimulationConfig(duration=duration)
    lim = CbfLimits()
    sim.run_batch(gaits, config=cfg)  # compile and warm up all
    for cs in cbf.values():
        cs.run_batch(gaits, lim, config=cfg)
    old = os.environ.get("TILTCAS_VECTORIZE")
    os.environ["TILTCAS_VECTORIZE"] = "off"  # read when the scalar chunks are built (now)
    try:
        scalar.run_batch(gaits, config=cfg)
    finally:
        os.environ.pop("TILTCAS_VECTORIZE") if old is None else os.environ.update(TILTCAS_VECTORIZE=old)
    te, ce, cs_cpu = [], [], []
    tc = {k: [] for k in cbf}
    cc = {k: [] for k in cbf}
    flights = {}
    for _ in range(repeat):  # interleaved: the same load for all paths
        t0, c0 = time.perf_counter(), time.process_time()
        exact = sim.run_batch(gaits, config=cfg)
        te.append(time.perf_counter() - t0)
        ce.append(time.process_time() - c0)
        for k, cs in cbf.items():
            t0, c0 = time.perf_counter(), time.process_time()
            flights[k] = cs.run_batch(gaits, lim, config=cfg)
            tc[k].append(time.perf_counter() - t0)
            cc[k].append(time.process_time() - c0)
        c0 = time.process_time()
        scalar.run_batch(gaits, config=cfg)
        cs_cpu.append(time.process_time() - c0)
    steps_e = sum(len(r.t) for r in exact)  # the flights end at different times: compare per step
    e, ecpu = float(np.median(te)) / steps_e, float(np.median(ce)) / steps_e
    scpu = float(np.median(cs_cpu)) / steps_e
    print(
        f"flights (compiled, batch {batch}, {duration:g} s), per control step and flight: exact FL "
        f"{1e6 * e:.2f} us wall, {1e6 * ecpu:.2f} us CPU (in scalar C {1e6 * scpu:.2f} us CPU)"
    )
    out = {}
    for k in cbf:
        qp_steps = sum(f.allocation.qp_steps for f in flights[k])
        steps_c = sum(f.allocation.steps for f in flights[k])
        c, ccpu = float(np.median(tc[k])) / steps_c, float(np.median(cc[k])) / steps_c
        out[k] = ccpu / ecpu
        print(
            f"  cbf-qp, {k:6s}: {1e6 * c:.2f} us wall (ratio {c / e:.2f}), {1e6 * ccpu:.2f} us CPU "
            f"(ratio {ccpu / ecpu:.2f}; target <= 3; / scalar exact {ccpu / scpu:.2f}); QP at {qp_steps} of "
            f"{steps_c} steps; extra per step over the exact FL {1e6 * (ccpu - ecpu):.2f} us CPU "
            "(4 allocations; target <= 20 us per solve)"
        )
    a, b = FLIGHT_SOLVERS[0], FLIGHT_SOLVERS[-1]
    print(f"  cbf-qp CPU per step, {b} / {a}: {out[b] / out[a]:.2f}")
    ref, new = flights[a], flights[b]
    dx = max(
        float(np.max(np.abs(a.result.x - b.result.x))) if a.result.x.shape == b.result.x.shape else np.inf
        for a, b in zip(ref, new, strict=True)
    )
    same_v = all(a.result.verdict == b.result.verdict for a, b in zip(ref, new, strict=True))
    print(f"  {FLIGHT_SOLVERS[-1]} against {FLIGHT_SOLVERS[0]}: same verdicts {same_v}, max |dx| {dx:.1e}")
    n_exact = sim.step.n_instructions()
    print(
        f"  SX instructions: exact step {n_exact} (4 RK4 stages); one QP call: flat enumeration "
        f"{cbf_qp_function().n_instructions()}"
    )
    return out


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
