"""Generated C vs the SX virtual machine vs NumPy: controller calls and batched flights.

Part 1, nanoseconds per call of the gait FL controller (Eqs. (13)-(15)), on the
reference inputs of an export (random well-conditioned states):

* C loop in the exported folder (``make bench``, -O3, alpha as an input);
* Python through ``casadi.external``: one call at a time (Python overhead included)
  and amortised over a ``map`` of 1000 calls;
* CasADi's SX virtual machine (``fl_control``): the same two ways;
* the hand-written NumPy law of :mod:`tiltcas.model.numpy_oracle` (one call at a time).

Part 2, batched closed-loop simulation (RK4, dt = 0.01 s, 20 s = 2000 steps, B flights of
Gait 1 with Hurwitz gains, CasADi ``map`` over threads):

* the chunk function alone (what the simulator calls): SX VM as the simulator calls it
  (NumPy in, DM out, ``np.asarray``), SX VM through ``Function.buffer`` (no
  conversions) and the compiled backend (:func:`tiltcas.codegen.compiled_chunk`, loop in C);
* end to end, ``Simulator.run_batch`` with ``backend="sx"`` and ``"compiled"``
  (includes the Python stability monitor).

Run: ``python benchmarks/bench_codegen.py [--repeat 15] [--batch 16] [--threads 2]``.
Medians over repeats; other jobs on the machine make the numbers noisy (the ratios less
so). CPU time is process time (all threads).
"""

from __future__ import annotations

import argparse
import re
import statistics
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from tiltcas import codegen
from tiltcas.flight.simulator import Simulator, paper_initial_state
from tiltcas.model import numpy_oracle as baseline
from tiltcas.model.feedback import build_feedback
from tiltcas.model.params import GAIT_1, Gains, SimulationConfig, Vehicle

HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)


def timed(fn, repeat):
    walls, cpus = [], []
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus)


def per_call_ns(fn, inputs, repeat):
    """Median ns per call of ``fn(*row)`` over the rows of ``inputs``."""

    def loop():
        for row in inputs:
            fn(*row)

    wall, _ = timed(loop, repeat)
    return wall / len(inputs) * 1e9


def controller_part(repeat: int, out: Path) -> None:
    print("== controller call (ns per call, median) ==")
    res = codegen.export_controller(out / "export", n_tests=200)
    text = codegen.run_make(res.directory, "bench")
    c_ns = float(re.search(r"median ([0-9.]+)", text).group(1))

    law = build_feedback().control
    art = codegen.build([codegen.controller_function()], "bench_ctl")
    ext = art.load()
    d = codegen.random_controller_inputs(1000, seed=0)
    rows = [(d["x"][i], d["ref"][i], d["alpha"][i], d["gains"][i]) for i in range(200)]
    cols = (d["x"].T, d["ref"].T, d["alpha"].T, d["gains"].T)
    ext_map, sx_map = ext.map(1000), law.map(1000)
    buf_ext, buf_sx = codegen.NumpyCaller(ext_map), codegen.NumpyCaller(sx_map)

    vehicle = Vehicle()
    nrows = []
    for i in range(200):
        F, T = baseline.allocation_matrices(d["alpha"][i], vehicle)
        g = d["gains"][i]
        gains = Gains(tuple(g[0:3]), tuple(g[3:6]), tuple(g[6:9]), *g[9:12])
        nrows.append((d["x"][i], F, T, gains, vehicle))

    table = [
        ("C loop (make bench, -O3)", c_ns),
        ("casadi.external, one call from Python", per_call_ns(ext, rows, repeat)),
        ("casadi.external, map(1000) via buffer", timed(lambda: buf_ext(*cols), repeat)[0] / 1000 * 1e9),
        ("SX VM, one call from Python", per_call_ns(law, rows, repeat)),
        ("SX VM, map(1000) via buffer", timed(lambda: buf_sx(*cols), repeat)[0] / 1000 * 1e9),
        ("NumPy baseline, one call", per_call_ns(baseline.control, nrows, repeat)),
    ]
    for name, ns in table:
        print(f"  {name:42s} {ns:10.1f} ns   {ns / c_ns:8.1f} x C")
    sx_amortised, ext_amortised = table[4][1], table[2][1]
    print(
        f"  target <= 300 ns from C: {'met' if c_ns <= 300 else 'NOT met'} ({c_ns:.0f} ns); "
        f"SX VM / compiled (amortised) = {sx_amortised / ext_amortised:.1f}"
    )


def simulation_part(repeat: int, batch: int, threads: int) -> None:
    print(f"== batched closed loop: {batch} flights x 2000 RK4 steps, {threads} threads ==")
    n = 2000
    sx_sim, cc_sim = Simulator(), Simulator(backend="compiled")
    alloc = sx_sim.allocation(GAIT_1)
    x0 = paper_initial_state()
    z0 = np.r_[0.0, x0, np.arctan2(x0[7], x0[6])]  # [t; plant state; controller's continuous yaw]
    args = (
        np.tile(z0[:, None], (1, batch)),
        np.tile(alloc[:, None], (1, batch)),
        np.tile(HURWITZ.as_vector()[:, None], (1, batch)),
        np.zeros((4, batch)),
        0.01,
    )
    sx_fn = sx_sim.chunk_function(n, batch, threads)
    cc_fn = cc_sim.chunk_function(n, batch, threads)  # compiles once (cached on disk)
    sx_buf = codegen.NumpyCaller(sx_fn)

    def sx_as_simulator():
        zs, outs = sx_fn(*args)
        return np.asarray(zs), np.asarray(outs)

    z_sx = sx_as_simulator()[0]
    z_cc = cc_fn(*args)[0]
    err = float(np.max(np.abs(z_cc - z_sx) / np.maximum(1.0, np.abs(z_sx))))
    rows = [
        ("SX VM chunk, as the simulator calls it", timed(sx_as_simulator, repeat)),
        ("SX VM chunk via Function.buffer", timed(lambda: sx_buf(*args), repeat)),
        ("compiled chunk (loop in C)", timed(lambda: cc_fn(*args), repeat)),
    ]
    cfg = SimulationConfig(duration=20.0)
    gaits = [GAIT_1] * batch
    rows += [
        (
            "Simulator.run_batch, backend sx",
            timed(lambda: sx_sim.run_batch(gaits, HURWITZ, config=cfg, threads=threads), repeat),
        ),
        (
            "Simulator.run_batch, backend compiled",
            timed(lambda: cc_sim.run_batch(gaits, HURWITZ, config=cfg, threads=threads), repeat),
        ),
    ]
    for name, (wall, cpu) in rows:
        print(
            f"  {name:40s} wall {wall / batch * 1e3:7.3f} ms/flight   CPU {cpu / batch * 1e3:7.3f} ms/flight"
        )
    chunk_ratio = rows[0][1][1] / rows[2][1][1]
    compute_ratio = rows[1][1][1] / rows[2][1][1]
    e2e_ratio = rows[3][1][1] / rows[4][1][1]
    print(
        f"  CPU ratio SX/compiled: chunk as called {chunk_ratio:.1f}, compute only {compute_ratio:.1f}, "
        f"end to end {e2e_ratio:.1f} (target >= 4 for the batched simulation)"
    )
    print(f"  compiled vs SX states after 20 s: max |a-b|/max(1,|b|) = {err:.1e}")
    print(f"  <= 5 ms CPU per flight (compiled, end to end): {rows[4][1][1] / batch * 1e3:.2f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--skip-controller", action="store_true")
    ap.add_argument("--skip-simulation", action="store_true")
    args = ap.parse_args()
    flags, sim_flags = " ".join(codegen.DEFAULT_FLAGS), " ".join(codegen.SIMULATOR_FLAGS)
    print(
        f"casadi {ca.__version__}; compiler {codegen.find_compiler()}; flags {flags} "
        f"(simulator libraries: {sim_flags})"
    )
    with tempfile.TemporaryDirectory(prefix="tiltcas-bench-") as tmp:
        if not args.skip_controller:
            controller_part(args.repeat, Path(tmp))
        if not args.skip_simulation:
            simulation_part(args.repeat, args.batch, args.threads)


if __name__ == "__main__":
    main()
