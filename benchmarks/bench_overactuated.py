"""Benchmark of the eight-input controllers: NMPC solve time per step, FL time per step.

Usage: ``python benchmarks/bench_overactuated.py [--duration T] [--repeat R] [--compiled]``

* NMPC: closed loop from the perturbed start (Section 6.3 comparison), one solve per
  sample; per solver the median, 95th percentile and maximum of the solve time after
  the first step, and the ratios between solvers.
* Over-actuated FL (authors' configuration): the law alone per call (SX virtual
  machine, and compiled to C through :mod:`tiltcas.codegen` if a compiler is found),
  and the compiled-chunk closed loop per RK4 step (four law evaluations per step).

Timings on a shared machine are noisy: medians over repeats are printed.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import casadi as ca
import numpy as np

from tiltcas.overactuated.compare import _oa_x0
from tiltcas.overactuated.config import NMPCConfig, OAGains
from tiltcas.overactuated.fl import build_oa_feedback
from tiltcas.overactuated.nmpc import NMPC
from tiltcas.overactuated.simulate import FLLoop, SampledLoop
from tiltcas.params import SimulationConfig


def bench_nmpc(solvers, duration, compiled):
    x0 = _oa_x0("perturbed")
    stats = {}
    for solver in solvers:
        conf = replace(NMPCConfig(), solver=solver)
        t0 = time.perf_counter()
        mpc = NMPC(config=conf, compiled=compiled and solver != "ipopt")
        build = time.perf_counter() - t0
        f = SampledLoop().run(mpc, x0, SimulationConfig(duration=duration, dt=1e-3), name=solver)
        ms = f.solve_ms[1:]
        stats[solver] = {
            "median": np.median(ms),
            "p95": np.percentile(ms, 95),
            "max": ms.max(),
            "first": f.solve_ms[0],
            "n": ms.size,
            "build_s": build,
            "verdict": f.verdict.label,
            "faults": len(f.faults),
        }
        s = stats[solver]
        print(
            f"NMPC {solver:6s} N={conf.horizon} Ts={conf.sample_time:g}s: median {s['median']:.3f} ms, "
            f"p95 {s['p95']:.3f} ms, max {s['max']:.3f} ms (first {s['first']:.1f} ms, {s['n']} solves, "
            f"build {build:.1f} s, {s['verdict']}, {s['faults']} faults)"
        )
    names = list(stats)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            print(f"  ratio median {a}/{b} = {stats[a]['median'] / stats[b]['median']:.2f}")
    return stats


def _time_calls(fn, args, n, repeat):
    per = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn(*args)
        per.append((time.perf_counter() - t0) / n)
    return float(np.median(per))


def bench_fl(repeat, compiled):
    law = build_oa_feedback(outputs="position_attitude")
    x = _oa_x0("perturbed")
    ref, gains, w = np.zeros(24), OAGains().as_vector(), np.ones(8)
    vm = _time_calls(law.control, (x, ref, gains, w), 2000, repeat)
    print(
        f"OA FL law, SX VM (Python call, DM conversion included): {1e6 * vm:.1f} us per call, "
        f"{law.control.n_instructions()} instructions"
    )
    # the same inside a compiled loop: many calls per Python call (mapaccum of RK4 steps)
    loop = FLLoop()
    p = loop.parameters(OAGains())
    m = 5000
    chunk = loop._chunk(m)
    chunk(x, p, 1e-4)
    per = _time_calls(chunk, (x, p, 1e-4), 1, repeat) / m
    print(f"OA FL closed loop, mapaccum VM: {1e6 * per:.2f} us per RK4 step (4 law evaluations)")
    out = {"vm_call_us": 1e6 * vm, "vm_step_us": 1e6 * per}
    if compiled:
        try:
            from tiltcas import codegen

            fn = ca.Function(
                "oa_fl_law", law.control.sx_in(), law.control.call(law.control.sx_in()), {"cse": True}
            )
            art = codegen.build([fn, loop.step], "tiltcas_oa_fl_bench")
            ext = art.load("oa_fl_law")
            c = _time_calls(ext, (x, ref, gains, w), 2000, repeat)
            step_ext = art.load("oa_fl_rk4_step").mapaccum("oa_ext_chunk", m)
            step_ext(x, p, 1e-4)
            cs = _time_calls(step_ext, (x, p, 1e-4), 1, repeat) / m
            print(
                f"OA FL law, compiled C (Python call): {1e6 * c:.1f} us per call; closed loop "
                f"compiled: {1e6 * cs:.2f} us per RK4 step; ratio VM/compiled per step {per / cs:.1f}"
            )
            out.update(compiled_call_us=1e6 * c, compiled_step_us=1e6 * cs)
        except Exception as exc:  # noqa: BLE001 - report and carry on without the compiled numbers
            print(f"compiled FL skipped: {exc}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", type=float, default=3.0, help="NMPC closed-loop flight, s")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--compiled", action="store_true", help="also compile to C (slow first build)")
    parser.add_argument("--solvers", nargs="+", default=["rti", "sqp", "ipopt"])
    args = parser.parse_args()
    print("note: shared 2-core machine, other jobs running: numbers are noisy; medians reported")
    bench_fl(args.repeat, args.compiled)
    bench_nmpc(args.solvers, args.duration, False)
    if args.compiled:
        print("-- NMPC with compiled constraint Jacobian and Gauss-Newton Hessian --")
        bench_nmpc([s for s in args.solvers if s != "ipopt"], args.duration, True)


if __name__ == "__main__":
    main()
