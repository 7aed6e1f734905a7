"""Tracking through the gait: a 20 s figure-eight with the position law, and the outer-loop solve.

Targets (issue 15): the 20 s figure-eight (R = 1 m, period 20 s, dt = 0.01 s) flown with
the position gait law costs at most 10 ms of CPU with the compiled backend; the outer
loop's solve (the two-variable box QP of :mod:`tiltcas.track.position_loop`, with its Jacobian
of the trim acceleration) at most 100 us median.

Baselines in the same process, ratios printed:

* flight: the same track with the SX virtual machine (``backend="sx"``), and, as the
  fixed-gait reference, the compiled 20 s flight of Gait 1 of ``tiltcas simulate``;
* solve: the same QP solved by OSQP (warm, the data updated in place), the solver a
  short-horizon MPC would call, against the closed-form solve as one compiled call.

The eight-input FL's tracking flight (:func:`tiltcas.overactuated.track_compare.fly_oafl`, a 4 s
circle) with its RK4 step compiled to C against the virtual machine, interleaved pairs, the
same bits checked.

Run: ``python benchmarks/bench_track.py [--repeat 9]``. Prints medians (CPU = process time).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def timed(fn, repeat):
    walls, cpus = [], []
    out = None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus), out


def bench_flight(repeat: int) -> None:
    from tiltcas.codegen.functions import with_cse
    from tiltcas.flight.simulator import Simulator, paper_initial_state
    from tiltcas.model.params import GAIT_1, SimulationConfig
    from tiltcas.track.reference import figure8
    from tiltcas.track.tracker import HURWITZ_GAINS, Tracker

    cfg = SimulationConfig(duration=20.0, dt=0.01)
    rows = []
    for backend in ("sx", "compiled"):
        tr = Tracker(figure8(1.0, 20.0), "position", backend=backend)
        tr.run(config=cfg)  # build / compile / load once
        w, c, r = timed(lambda tr=tr: tr.run(config=cfg), repeat)
        rows.append((backend, w, c, r.metrics()))
    # the compiled chunk alone (the whole flight in one call, no judging or certificates)
    tr = Tracker(figure8(1.0, 20.0), "position", backend="compiled")
    chunk = tr.chunk(cfg.n_steps + 1, cfg)
    z0 = np.concatenate([[0.0], tr.trim_start(), [0.0], tr.start_gait()])
    P = np.concatenate(
        [HURWITZ_GAINS.as_vector(), tr.pgains.as_vector(), np.array(tr.region.center), [tr.region.tilt_max]]
    )
    chunk(z0, P, cfg.dt)
    wc, cc, _ = timed(lambda: chunk(z0, P, cfg.dt), repeat)
    n_sx, n_cse = tr.step.n_instructions(), with_cse(tr.step).n_instructions()
    sim = Simulator(backend="compiled")
    sim.run(GAIT_1, x0=paper_initial_state(), config=cfg)
    wg, cg, _ = timed(lambda: sim.run(GAIT_1, x0=paper_initial_state(), config=cfg), repeat)
    # the ratio to the fixed-gait flight, the two flown in turn (robust to a changing load)
    track_c, gait_c = [], []
    for _ in range(repeat):
        track_c.append(timed(lambda: tr.run(config=cfg), 1)[1])
        gait_c.append(timed(lambda: sim.run(GAIT_1, x0=paper_initial_state(), config=cfg), 1)[1])
    ratio = statistics.median(track_c) / statistics.median(gait_c)
    print("20 s figure-eight (R = 1 m, period 20 s), position gait law, dt = 0.01 s")
    for backend, w, c, m in rows:
        print(
            f"  {backend:9s} wall {w * 1e3:8.2f} ms  CPU {c * 1e3:8.2f} ms  "
            f"(rms error {m['rms_position_error']:.4f} m, verdict {m['verdict']})"
        )
    print(
        f"  the compiled chunk alone ({cfg.n_steps + 1} RK4 steps, one call): CPU {cc * 1e3:.2f} ms; "
        f"{n_sx} SX instructions per step ({n_cse} with CSE)"
    )
    print(
        f"  fixed-gait compiled flight of Gait 1 (tiltcas simulate): "
        f"CPU {cg * 1e3:.2f} ms, wall {wg * 1e3:.2f} ms"
    )
    print(
        f"  flown in turn: figure-eight {statistics.median(track_c) * 1e3:.2f} ms, Gait 1 "
        f"{statistics.median(gait_c) * 1e3:.2f} ms CPU; ratio {ratio:.2f} "
        "(times a quiet machine's Gait 1 flight estimates the figure-eight there)"
    )
    print(
        f"  ratio sx / compiled (CPU): {rows[0][2] / rows[1][2]:.1f}x; target compiled CPU <= 10 ms: "
        f"{'met' if rows[1][2] <= 0.010 else 'NOT met'} ({rows[1][2] * 1e3:.2f} ms)"
    )


def bench_solve(repeat: int) -> None:
    import casadi as ca
    import osqp
    import scipy.sparse as sp

    from tiltcas.codegen.backend import NumpyCaller
    from tiltcas.codegen.builder import CompilerOptions, build
    from tiltcas.model.params import Vehicle
    from tiltcas.track.position_loop import PositionGains, build_gait_acceleration, outer_law

    # One packed input: p, v, acc, theta (2 each), psi, the reference and its derivatives
    # (8), center (4), tilt_max, gains (6).
    z = ca.SX.sym("z", 28)
    p, v, acc, th, psi = z[0:2], z[2:4], z[4:6], z[6:8], z[8]
    pref = tuple(z[9 + 2 * i : 11 + 2 * i] for i in range(4))
    center, tmax, pg = z[17:21], z[21], z[22:28]
    thd, _ = outer_law(Vehicle(), p, v, acc, psi, th, pref, center, tmax, pg)
    law = ca.Function("bench_outer_law", [z], [thd], {"cse": True})
    rng = np.random.default_rng(0)
    n = 2000
    Z = np.zeros((28, n))
    Z[0:2] = rng.normal(size=(2, n)) * 0.5
    Z[2:4] = rng.normal(size=(2, n)) * 0.3
    Z[4:6] = rng.normal(size=(2, n)) * 0.3
    Z[6:8] = rng.normal(size=(2, n)) * 0.05
    Z[21] = 0.3
    Z[22:28] = PositionGains().as_vector()[:, None]
    mapped = law.map(n)
    try:
        lib = build([law, mapped], "bench_outer_law", CompilerOptions())
        one, many, label = NumpyCaller(lib.load(law.name())), NumpyCaller(lib.load(mapped.name())), "compiled"
    except Exception as exc:  # noqa: BLE001 - no compiler: the SX virtual machine
        print(f"  (no compiled build: {exc}; SX virtual machine)")
        one, many, label = NumpyCaller(law), NumpyCaller(mapped), "SX VM"
    times = []
    for k in range(n):
        col = Z[:, k].copy()
        t0 = time.perf_counter()
        one(col)
        times.append(time.perf_counter() - t0)
    single = statistics.median(times)
    w, _, _ = timed(lambda: many(Z), repeat)
    per_solve = w / n
    # OSQP on the same QP data (H, g, box) of each instance.
    acc_fn = build_gait_acceleration()
    k1, k2, k3, r, kb, eps = PositionGains().as_vector()
    datas = []
    for k in range(n):
        J = np.asarray(acc_fn(Z[6:8, k], Z[17:21, k])[1])
        nu = -k1 * Z[4:6, k] - k2 * Z[2:4, k] - k3 * Z[0:2, k]
        datas.append(
            (
                J.T @ J + eps * np.eye(2),
                -J.T @ nu,
                np.maximum(-r, kb * (-Z[21, k] - Z[6:8, k])),
                np.minimum(r, kb * (Z[21, k] - Z[6:8, k])),
            )
        )
    prob = osqp.OSQP()
    prob.setup(
        sp.csc_matrix(np.triu(np.ones((2, 2)))),
        datas[0][1],
        sp.identity(2, format="csc"),
        datas[0][2],
        datas[0][3],
        verbose=False,
        eps_abs=1e-8,
        eps_rel=1e-8,
        warm_starting=True,
    )
    times_o = []
    for H, g, lo, hi in datas:
        t0 = time.perf_counter()
        prob.update(Px=np.array([H[0, 0], H[0, 1], H[1, 1]]), q=g, l=lo, u=hi)
        prob.solve()
        times_o.append(time.perf_counter() - t0)
    os_med = statistics.median(times_o)
    print(f"outer-loop solve ({label}; J of the trim acceleration + the box QP), {n} random states:")
    print(f"  one call from Python (median):                      {single * 1e6:8.2f} us")
    print(f"  per solve inside one compiled call (as in flight):  {per_solve * 1e6:8.3f} us")
    print(f"  OSQP on the same QP, update + solve (median):       {os_med * 1e6:8.2f} us")
    verdict = "met" if single <= 1e-4 else "NOT met"
    print(f"  ratio OSQP / one call: {os_med / single:.1f}x; target <= 100 us: {verdict}")


def bench_eight_input(repeat: int) -> None:
    """The eight-input FL's tracking flight (a 4 s circle): its step in C against the virtual machine."""
    from tiltcas.overactuated.track_compare import fly_oafl
    from tiltcas.track.reference import circle

    ref = circle(1.0, 10.0)
    for compiled in (False, True):
        fly_oafl(ref, 0.05, compiled=compiled)  # build / compile / load once
    pairs = []
    for _ in range(max(3, repeat // 3)):
        c0 = time.process_time()
        vm = fly_oafl(ref, 4.0, series=True, compiled=False)
        c1 = time.process_time()
        cc = fly_oafl(ref, 4.0, series=True, compiled=True)
        c2 = time.process_time()
        pairs.append((c1 - c0, c2 - c1))
    same = all(np.asarray(vm[k]).tobytes() == np.asarray(cc[k]).tobytes() for k in vm if k != "seconds")
    vm_cpu = statistics.median(p[0] for p in pairs)
    c_cpu = statistics.median(p[1] for p in pairs)
    ratio = statistics.median(p[0] / p[1] for p in pairs)
    print("eight-input FL tracking flight, 4 s circle (R = 1 m, period 10 s), interleaved pairs:")
    print(f"  virtual machine: {vm_cpu * 1e3:8.1f} ms of CPU; compiled step: {c_cpu * 1e3:8.1f} ms")
    print(f"  ratio {ratio:.1f}x; same bits: {same}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=9)
    a = ap.parse_args()
    bench_solve(a.repeat)
    bench_flight(a.repeat)
    bench_eight_input(a.repeat)


if __name__ == "__main__":
    main()
