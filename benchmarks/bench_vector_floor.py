"""Where the batch-vectorised flight spends its time: the shared atan2, libm's, the monitor.

The speed target is at most 0.7 ms of CPU per 20 s flight (2000 RK4 steps) in batch. This
benchmark runs the raw chunk (one C call of 2000 steps for a batch of flights of Gait 1
with Hurwitz gains, the paper's plant) in four builds of the *same* instruction list,
interleaved:

* ``shared``: :func:`tiltcas.codegen.vectorize.vector_chunk`, what the simulator runs:
  every ``atan2`` is tiltcas's own (:data:`tiltcas.codegen.builder.ATAN2_C`), inlined
  and vectorised;
* ``judged``: the same library with the stability monitor in C
  (:meth:`~tiltcas.codegen.vectorize.VectorChunk.judged`), as ``Simulator.run_batch``
  calls it;
* ``libm``: the same source with one call of the C library's scalar ``atan2`` per lane
  (what the vectorised C once did, to have the SX virtual machine's bits);
* ``division``: every ``atan2(y, x)`` replaced by ``y / x``: its numbers are wrong, it
  exists only to time the rest;
* ``other lanes``: ``shared`` with blocks of the other count of flights than
  :func:`~tiltcas.codegen.vectorize.preferred_lanes` chose for this CPU (8 if it chose 4,
  else 4; the same bits: each lane is a flight), to keep that choice measured;

and the libm ``atan2`` calls alone: the same arguments (taken from a flight) in a C loop.

Run: ``python benchmarks/bench_vector_floor.py [--batch 64] [--repeat 7]``. CPU time is
process time; the machine's load is printed with the numbers.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import time
from unittest import mock

import casadi as ca
import numpy as np

from tiltcas.codegen import vectorize
from tiltcas.codegen.builder import CompilerOptions, build_source
from tiltcas.codegen.functions import with_cse
from tiltcas.flight.simulator import Simulator, closed_loop_state, paper_initial_state
from tiltcas.flight.stability import BatchMonitor
from tiltcas.model.params import GAIT_1, Gains, StabilityCriteria

HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)
N_STEPS = 2000
DT = 0.01

_ATAN2_LOOP = r"""
#include <math.h>
double tiltcas_atan2_loop(const double* y, const double* x, int n, int repeat) {
  volatile double s = 0.;
  for (int r = 0; r < repeat; ++r)
    for (int i = 0; i < n; ++i) s += atan2(y[i], x[i]);
  return s;
}
"""


def chunk_inputs(sim: Simulator, batch: int):
    rng = np.random.default_rng(0)
    gaits = np.array(GAIT_1) + rng.uniform(-0.02, 0.02, (batch, 4))
    x0 = np.tile(paper_initial_state(), (batch, 1))
    z = np.vstack([np.zeros((1, batch)), closed_loop_state(x0).T])
    alloc = sim._allocations([tuple(g) for g in gaits])  # noqa: SLF001 - the simulator's own inputs
    gmat = np.tile(HURWITZ.as_vector().reshape(-1, 1), (1, batch))
    offs = np.zeros((4, batch))
    return z, alloc, gmat, offs


def cpu_of(fn, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        c0 = time.process_time()
        fn()
        out.append(time.process_time() - c0)
    return out


def atan2_arguments(step: ca.Function, z, alloc, gmat, offs) -> tuple[np.ndarray, np.ndarray]:
    """The (y, x) of every atan2 of one flight's first 200 steps (SX VM, instruction by instruction)."""
    # Rebuild the step's expression graph instruction by instruction and keep the operands
    # of each atan2 as outputs of a second Function, evaluated along the flight.
    sx_in = step.sx_in()
    exprs = []
    alg = step
    w = [None] * alg.sz_w()
    vals = []
    for k in range(alg.n_instructions()):
        op = alg.instruction_id(k)
        if op == ca.OP_INPUT:
            o = alg.instruction_output(k)[0]
            i, nz = alg.instruction_input(k)
            w[o] = sx_in[i].nz[nz]
        elif op == ca.OP_OUTPUT:
            continue
        elif op == ca.OP_CONST:
            w[alg.instruction_output(k)[0]] = ca.SX(alg.instruction_constant(k))
        else:
            ins = [w[a] for a in alg.instruction_input(k)]
            o = alg.instruction_output(k)[0]
            if op == ca.OP_ATAN2:
                exprs.append((ins[0], ins[1]))
            w[o] = ca.SX.binary(op, ins[0], ins[1]) if len(ins) == 2 else ca.SX.unary(op, ins[0])
    pairs = ca.Function("atan2_args", sx_in, [ca.vertcat(*[ca.vertcat(a, b) for a, b in exprs])])
    zz = z[:, :1].copy()
    for _ in range(200):
        vals.append(np.asarray(pairs(zz, alloc[:, :1], gmat[:, :1], offs[:, :1], DT)).ravel())
        zz = np.asarray(step(zz, alloc[:, :1], gmat[:, :1], offs[:, :1], DT)[0])
    v = np.concatenate(vals)
    ys, xs = v[0::2].copy(), v[1::2].copy()
    return ys, xs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    sim = Simulator(backend="compiled")
    step = with_cse(sim.step, "tiltcas_rk4_step")
    n_atan2 = sum(step.instruction_id(k) == ca.OP_ATAN2 for k in range(step.n_instructions()))
    exact = vectorize.vector_chunk(step, N_STEPS)
    variants = {"shared": exact}
    for label, expr in (("libm", "atan2({x},{y})"), ("division", "({x}/{y})")):
        table = dict(vectorize._BINARY)  # noqa: SLF001 - a timing variant, never a result
        table["OP_ATAN2"] = expr
        with mock.patch.object(vectorize, "_BINARY", table):
            variants[label] = vectorize.vector_chunk(step, N_STEPS)
    other = vectorize.AVX512_LANES if exact.lanes != vectorize.AVX512_LANES else vectorize.DEFAULT_LANES
    variants["other lanes"] = vectorize.vector_chunk(step, N_STEPS, lanes=other)
    z, alloc, gmat, offs = chunk_inputs(sim, args.batch)
    mon = BatchMonitor(StabilityCriteria(), N_STEPS * DT, args.batch)
    t = np.arange(N_STEPS) * DT
    judge_args = {"t": t, "reference": np.zeros((N_STEPS, 4)), **mon.c_arguments(np.arange(args.batch))}
    calls = {name: (lambda fn=fn: fn(z, alloc, gmat, offs, DT)) for name, fn in variants.items()}
    calls["judged"] = lambda: exact.judged(z, alloc, gmat, offs, DT, **judge_args)
    for fn in calls.values():
        fn()
    cpu = {name: [] for name in calls}
    for _ in range(args.repeat):  # interleaved
        for name, fn in calls.items():
            cpu[name] += cpu_of(fn, 1)
    per = {name: statistics.median(v) / args.batch for name, v in cpu.items()}

    ys, xs = atan2_arguments(step, z, alloc, gmat, offs)
    art = build_source(_ATAN2_LOOP, "tiltcas_atan2_loop", CompilerOptions(flags=("-O2", "-fPIC", "-shared")))
    lib = ctypes.CDLL(str(art.library))
    lib.tiltcas_atan2_loop.restype = ctypes.c_double
    lib.tiltcas_atan2_loop.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
    reps = 20
    ca_ = cpu_of(lambda: lib.tiltcas_atan2_loop(ys.ctypes.data, xs.ctypes.data, ys.size, reps), args.repeat)
    ns_atan2 = statistics.median(ca_) / (ys.size * reps) * 1e9
    floor = n_atan2 * N_STEPS * ns_atan2 * 1e-9

    load = os.getloadavg()[0]
    print(
        f"load average {load:.2f}; batch {args.batch}, {N_STEPS} steps, lanes {exact.lanes} "
        f"(this CPU {'has' if vectorize.cpu_has_avx512() else 'has no'} AVX-512F)"
    )
    print(f"step: {step.n_instructions()} instructions, {n_atan2} atan2 per step")
    for name, label in (
        ("shared", "shared atan2 (what flies)   "),
        ("judged", "shared atan2 + monitor in C "),
        ("libm", "libm atan2, one call a lane "),
        ("division", "atan2 -> division (timing) "),
        ("other lanes", f"shared atan2, {other} lanes       "),
    ):
        if name not in per:
            continue
        print(f"vectorised chunk, {label}: {per[name] * 1e3:.3f} ms CPU per 20 s flight (raw C)")
    print(
        f"  atan2's share: shared {(per['shared'] - per['division']) * 1e3:.3f} ms, "
        f"libm {(per['libm'] - per['division']) * 1e3:.3f} ms per flight; "
        f"the monitor in C: {(per['judged'] - per['shared']) * 1e3:.3f} ms"
    )
    print(
        f"libm atan2 alone on the flight's own arguments: {ns_atan2:.1f} ns per call; "
        f"{n_atan2} x {N_STEPS} calls = {floor * 1e3:.3f} ms per flight"
    )
    print(
        f"target <= 0.7 ms per flight by the judged raw chunk: "
        f"{'met' if per['judged'] <= 7e-4 else 'NOT met'}"
    )


if __name__ == "__main__":
    main()
