"""Benchmark of the eight-input controllers: NMPC solve time per step, FL time per step.

Usage: ``python benchmarks/bench_overactuated.py [--duration T] [--repeat R] [--compiled]
[--horizons 10 20 40] [--hpipm-only] [--crossover N ...] [--compare-nmpc R]``

* ``--crossover N ...``: the condensed RTI against HPIPM per horizon (where ``nmpc``
  switches, :data:`tiltcas.overactuated.controllers.CONDENSED_MAX_HORIZON`).
* ``--compare-nmpc R``: the NMPC's solve time inside ``compare``, R rounds, ``nmpc``
  against the former ``nmpc`` (``nmpc_rti_osqp``) in the same process.

* RTI step of the NMPC on the condensed QP (:mod:`tiltcas.overactuated.nmpc_condensed`:
  states eliminated in generated C, qpOASES hot-started) against HPIPM, the pieces of
  its step (QP data with condensing, qpOASES, residual check, Python), agreement.
* RTI step of the NMPC with HPIPM (:mod:`tiltcas.overactuated.nmpc_hpipm`, generated C)
  against the RTI with OSQP, N = 10, 20, 40: median, p95 and max of the thread CPU
  time and of the wall time per step (after the first), the ratio, and how far the
  two closed loops differ (target: median <= 0.5 ms at N = 10, Ts = 0.02 s).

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

from tiltcas.model.params import SimulationConfig
from tiltcas.overactuated.compare import oa_start_state
from tiltcas.overactuated.config import NMPCConfig, OAGains
from tiltcas.overactuated.fl import build_oa_feedback
from tiltcas.overactuated.nmpc import NMPC
from tiltcas.overactuated.simulate import FLLoop, SampledLoop


def bench_nmpc(solvers, duration, compiled):
    x0 = oa_start_state("perturbed")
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


class _Timed:
    """A sampled controller that records the wall and the thread CPU time of each step."""

    def __init__(self, ctrl):
        self.ctrl, self.sample_time = ctrl, ctrl.sample_time
        self.wall, self.cpu = [], []

    def reset(self):
        self.ctrl.reset()
        self.wall, self.cpu = [], []

    def command(self, t, x):
        c0, w0 = time.thread_time(), time.perf_counter()
        cmd = self.ctrl.command(t, x)
        self.wall.append(1e3 * (time.perf_counter() - w0))
        self.cpu.append(1e3 * (time.thread_time() - c0))
        return cmd


def _stats(ms):
    ms = np.asarray(ms[1:])  # the first sample is iterated to convergence
    return {"median": float(np.median(ms)), "p95": float(np.percentile(ms, 95)), "max": float(ms.max())}


def bench_hpipm(horizons, duration, compiled_osqp):
    """RTI step time: HPIPM (structure-exploiting, generated C) against OSQP, N = 10, 20, 40."""
    from tiltcas.overactuated.nmpc_hpipm import StructuredRTI

    x0 = oa_start_state("perturbed")
    cfg = SimulationConfig(duration=duration, dt=1e-3)
    out = {}
    for n in horizons:
        conf = NMPCConfig(horizon=n)
        bench_condensed(conf, x0, cfg)
        t0 = time.perf_counter()
        hp = _Timed(StructuredRTI(config=conf))
        b_hp = time.perf_counter() - t0
        t0 = time.perf_counter()
        os_ = _Timed(NMPC(config=replace(conf, solver="rti"), compiled=compiled_osqp))
        b_os = time.perf_counter() - t0
        f_hp = SampledLoop().run(hp, x0, cfg, name="rti_hpipm")
        f_os = SampledLoop().run(os_, x0, cfg, name="rti")
        k = min(len(f_hp.t), len(f_os.t))
        dev = float(np.abs(f_hp.attitude[:k] - f_os.attitude[:k]).max())
        row = {
            "hpipm_wall": _stats(hp.wall),
            "hpipm_cpu": _stats(hp.cpu),
            "osqp_wall": _stats(os_.wall),
            "osqp_cpu": _stats(os_.cpu),
            "max_attitude_difference": dev,
            "build_s": (b_hp, b_os),
            "faults": (len(f_hp.faults), len(f_os.faults)),
        }
        out[n] = row
        for kind in ("cpu", "wall"):
            a, b = row[f"hpipm_{kind}"], row[f"osqp_{kind}"]
            print(
                f"RTI N={n:2d} Ts={conf.sample_time:g}s {kind:4s}: HPIPM median {a['median']:.3f} ms, "
                f"p95 {a['p95']:.3f}, max {a['max']:.3f} | OSQP median {b['median']:.3f} ms, "
                f"p95 {b['p95']:.3f}, max {b['max']:.3f} | ratio OSQP/HPIPM {b['median'] / a['median']:.2f}"
            )
        print(
            f"  closed loops agree to {dev:.2e} rad (attitude), faults HPIPM/OSQP {row['faults']}, "
            f"build {b_hp:.1f} s / {b_os:.1f} s"
        )
    return out


def bench_condensed(conf, x0, cfg):
    """The condensed RTI (qpOASES) against HPIPM on the same OCP: per-step CPU/wall, pieces, agreement."""
    from tiltcas.overactuated.nmpc_condensed import CondensedRTI
    from tiltcas.overactuated.nmpc_hpipm import StructuredRTI

    t0 = time.perf_counter()
    cond = CondensedRTI(config=conf)
    build = time.perf_counter() - t0
    tc, th = _Timed(cond), _Timed(StructuredRTI(config=conf))
    f_c = SampledLoop().run(tc, x0, cfg, name="rti_condensed")
    f_h = SampledLoop().run(th, x0, cfg, name="rti_hpipm")
    k = min(len(f_c.t), len(f_h.t))
    dev = float(np.abs(f_c.attitude[:k] - f_h.attitude[:k]).max())
    for kind in ("cpu", "wall"):
        a, b = _stats(getattr(tc, kind)), _stats(getattr(th, kind))
        print(
            f"RTI N={conf.horizon:2d} {kind:4s}: condensed+qpOASES median {a['median']:.3f} ms, p95 "
            f"{a['p95']:.3f}, max {a['max']:.3f} | HPIPM median {b['median']:.3f} ms | ratio "
            f"HPIPM/condensed {b['median'] / a['median']:.2f} (target: median <= 0.5 ms at N = 10)"
        )
    # the pieces at the last iterate (minimum of 20 calls each, thread CPU time)
    w, xs = cond._plan.w, x0 / cond.x_scale
    wd, xd = ca.DM(w), ca.DM(xs)
    t_step, _ = _cpu_ms(lambda: cond._step.call([wd, xd]), 20)
    cond._call.inputs[0][:], cond._call.inputs[1][:] = w, xs
    t_bound, _ = _cpu_ms(cond._call, 20)
    t_data, qp_in = _cpu_ms(lambda: cond._qp_data.call([wd, xd]), 20)
    h, g, a, lba, uba, lbx, ubx, _, _ = qp_in
    qp_args = {"h": h, "g": g, "a": a, "lba": lba, "uba": uba, "lbx": lbx, "ubx": ubx}
    t_qp, _ = _cpu_ms(lambda: cond.qp.call(qp_args), 20)
    t_res, _ = _cpu_ms(lambda: cond._resid.call([wd, xd]), 20)
    step_med = _stats(tc.cpu)["median"]
    print(
        f"  pieces (C calls, CasADi DM in/out): QP data with condensing {t_data:.3f} ms + qpOASES "
        f"(hot start, unchanged data) {t_qp:.3f} + residual {t_res:.3f} = {t_data + t_qp + t_res:.3f}; "
        f"one-call step {t_step:.3f} (DM in/out), {t_bound:.3f} (bound arrays, as in the loop); the "
        f"loop's median exceeds the latter by {step_med - t_bound:.3f} (Python, caches cold after the "
        "plant steps)"
    )
    print(f"  closed loops agree to {dev:.2e} rad (attitude), faults {len(f_c.faults)}, build {build:.1f} s")
    return {"condensed_cpu": _stats(tc.cpu), "hpipm_cpu": _stats(th.cpu), "dev": dev}


class _Clock:
    """Wraps a callable and records its arguments and the thread CPU time of each call, ms."""

    def __init__(self, fn):
        self.fn, self.ms, self.args = fn, [], []

    def __call__(self, *args):
        c0 = time.thread_time()
        out = self.fn(*args)
        self.ms.append(1e3 * (time.thread_time() - c0))
        self.args.append(tuple(np.array(a, float) for a in args))
        return out


def _cpu_ms(fn, repeat=5):
    """Smallest thread CPU time of ``repeat`` calls, ms, and the last output."""
    best = np.inf
    for _ in range(repeat):
        c0 = time.thread_time()
        out = fn()
        best = min(best, 1e3 * (time.thread_time() - c0))
    return best, out


def blasfeo_in_use():
    """Path of the BLASFEO library HPIPM runs on, and whether it has SIMD (AVX2) kernels.

    CasADi's wheel ships a BLASFEO built for the GENERIC target (plain C, no SIMD
    kernels). Its libhpipm finds BLASFEO through RUNPATH $ORIGIN, which
    ``LD_LIBRARY_PATH`` precedes: a BLASFEO built for this CPU (same version,
    ``TARGET=X64_INTEL_HASWELL``, ``LA=HIGH_PERFORMANCE``) on that path replaces it.
    """
    import ctypes

    path = "?"
    with open("/proc/self/maps") as fh:
        for line in fh:
            if "libblasfeo" in line:
                path = line.split()[-1]
                break
    simd = False
    if path != "?":
        lib = ctypes.CDLL(path)
        simd = hasattr(lib, "kernel_dgemm_nt_8x4_lib4")  # absent from the GENERIC target
    return path, simd


def _step_in_pieces(rti, w, xs):
    """CPU ms of the QP data, HPIPM and residual calls of one step, and HPIPM's iterations."""
    t_d, (h, g, a, b, lo, hi) = _cpu_ms(lambda: rti._qp_data(w, xs))
    t_q, sol = _cpu_ms(lambda: rti.qp(h=h, g=g, a=a, lba=b, uba=b, lbx=lo, ubx=hi))
    iterations = rti.qp.stats()["iter_count"]
    wn = w + np.asarray(sol["x"]).ravel()
    t_r, _ = _cpu_ms(lambda: rti._resid(wn, xs))
    return {"qp_data": t_d, "hpipm": t_q, "residual": t_r, "iterations": iterations}


def bench_rti_profile(horizons, duration):
    """Where the HPIPM RTI step spends its time: QP data (C), HPIPM, residual check, glue, Python.

    The closed loop runs with the one-call step (:func:`~.nmpc_hpipm.step_function`);
    at each recorded iterate the same step is then taken in pieces (QP data, HPIPM,
    residual; minimum of 5 calls each) and HPIPM's interior-point iterations are read
    from its stats.
    """
    from tiltcas.overactuated.nmpc_hpipm import StructuredRTI

    x0 = oa_start_state("perturbed")
    cfg = SimulationConfig(duration=duration, dt=1e-3)
    out = {}
    for n in horizons:
        rti = StructuredRTI(config=NMPCConfig(horizon=n))
        step = _Clock(rti._step)
        rti._step = step
        timed = _Timed(rti)
        SampledLoop().run(timed, x0, cfg, name="rti_hpipm")
        k = len(timed.cpu) - 1  # samples after the first (which iterates to convergence)
        calls = np.asarray(step.ms[-k:])
        rows = [_step_in_pieces(rti, w, xs) for w, xs in step.args[-k:]]
        pc = {key: np.asarray([r[key] for r in rows], float) for key in rows[0]}
        total = np.asarray(timed.cpu[1:])
        row = {key: float(np.median(v)) for key, v in pc.items()}
        row.update(
            step=float(np.median(total)),
            p95=float(np.percentile(total, 95)),
            max=float(total.max()),
            one_call=float(np.median(calls)),
            glue=float(np.median(calls - pc["qp_data"] - pc["hpipm"] - pc["residual"])),
            python=float(np.median(total - calls)),
            hpipm_ms_per_iteration=float(np.median(pc["hpipm"] / pc["iterations"])),
        )
        out[n] = row
        print(
            f"RTI+HPIPM N={n:2d} CPU per step: median {row['step']:.3f} ms (p95 {row['p95']:.3f}, max "
            f"{row['max']:.3f}) = one-call step {row['one_call']:.3f} + Python {row['python']:.3f}; the step "
            f"in pieces: QP data (C) {row['qp_data']:.3f} + HPIPM {row['hpipm']:.3f} "
            f"({row['iterations']:.0f} iterations, {row['hpipm_ms_per_iteration']:.3f} ms each) "
            f"+ residual (C) {row['residual']:.3f} + glue {row['glue']:.3f}"
        )
    base = out[horizons[0]]
    for n in horizons[1:]:
        r = out[n]
        print(
            f"  N={n} / N={horizons[0]}: step {r['step'] / base['step']:.2f}x, HPIPM per iteration "
            f"{r['hpipm_ms_per_iteration'] / base['hpipm_ms_per_iteration']:.2f}x, QP data "
            f"{r['qp_data'] / base['qp_data']:.2f}x (horizon {n / horizons[0]:.0f}x)"
        )
    return out


def bench_crossover(horizons, duration, rounds=3):
    """Condensed RTI against HPIPM per horizon: thread CPU median per step, rounds interleaved.

    Each round flies both controllers from the perturbed start at every horizon, one after
    the other (condensed, then HPIPM), so load changes hit both alike; the medians over the
    rounds of the per-flight medians are compared. The crossover is the first horizon at
    which HPIPM is faster; :data:`tiltcas.overactuated.controllers.CONDENSED_MAX_HORIZON`
    is the last horizon at which the condensed step is faster.
    """
    from tiltcas.overactuated.nmpc_condensed import CondensedRTI
    from tiltcas.overactuated.nmpc_hpipm import StructuredRTI

    x0 = oa_start_state("perturbed")
    cfg = SimulationConfig(duration=duration, dt=1e-3)
    ctrls = {}
    for n in horizons:
        conf = NMPCConfig(horizon=n)
        ctrls[n] = (_Timed(CondensedRTI(config=conf)), _Timed(StructuredRTI(config=conf)))
    per = {n: ([], []) for n in horizons}
    for _ in range(rounds):
        for n in horizons:
            for i, c in enumerate(ctrls[n]):
                SampledLoop().run(c, x0, cfg, name=str(i))
                per[n][i].append(_stats(c.cpu)["median"])
    out, last = {}, None
    for n in horizons:
        c, h = float(np.median(per[n][0])), float(np.median(per[n][1]))
        out[n] = (c, h)
        if c < h:
            last = n
        print(
            f"crossover N={n:3d}: condensed CPU median {c:.3f} ms, HPIPM {h:.3f} ms, "
            f"HPIPM/condensed {h / c:.2f} ({'condensed' if c < h else 'HPIPM'} faster; "
            f"rounds {' '.join(f'{a:.3f}/{b:.3f}' for a, b in zip(*per[n], strict=True))})"
        )
    print(f"  last horizon with the condensed step faster: {last}")
    return out


def bench_compare_nmpc(rounds, controllers=("nmpc", "nmpc_rti_osqp")):
    """The NMPC's solve time inside ``compare`` (what its JSON reports), several rounds.

    Each round is one ``Comparison().run`` of ``controllers`` (default: ``nmpc``, and the
    former ``nmpc`` as the baseline in the same process, ``nmpc_rti_osqp``), both starts and
    integrators, 6 s, with the round-off reruns in one worker process (the CLI's default).
    Per controller and start: the medians over rounds and integrators of the per-flight
    median and p95 of ``solve_ms`` (wall) and ``solve_cpu_ms`` (thread CPU), ms
    (target for ``nmpc``: median <= 0.5 ms, p95 <= 1 ms from both starts).
    """
    from tiltcas.overactuated.compare import Comparison

    rows = {}
    for _ in range(rounds):
        for r in Comparison().run(list(controllers), sensitivity=True, workers=2):
            key = (r.controller, r.start)
            for kind in ("wall", "cpu"):
                st = r.metrics.solve_ms if kind == "wall" else r.metrics.solve_cpu_ms
                rows.setdefault(key + (kind,), []).append((st["median"], st["p95"]))
    for (c, start, kind), v in sorted(rows.items()):
        med, p95 = np.median([a for a, _ in v]), np.median([b for _, b in v])
        print(f"compare {c:14s} {start:9s} {kind:4s}: median {med:.3f} ms, p95 {p95:.3f} ms ({len(v)} runs)")
    return rows


def bench_compare(duration, controllers):
    """Wall and CPU time of the comparison without and with the round-off reruns (target <= 2x).

    The reruns are timed both ways in this one run: in this process after each base run,
    and in one worker process beside the base runs (``workers=2``). CPU is this process's
    plus its finished children's (the worker's).
    """
    import resource

    from tiltcas.overactuated.compare import Comparison

    def cpu():
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        return time.process_time() + kids.ru_utime + kids.ru_stime

    out = {}
    for label, sens, workers in (("none", False, 1), ("serial", True, 1), ("worker", True, 2)):
        w0, c0 = time.perf_counter(), cpu()
        runs = Comparison().run(controllers, duration=duration, sensitivity=sens, workers=workers)
        out[label] = (time.perf_counter() - w0, cpu() - c0, len(runs))
    wa, ca_, n = out["none"]
    for label in ("serial", "worker"):
        wb, cb, _ = out[label]
        print(
            f"compare {duration:g} s, {n} runs ({' '.join(controllers)}): without reruns {wa:.1f} s wall / "
            f"{ca_:.1f} s CPU, with the 1e-12 reruns ({label}) and the RK4 check {wb:.1f} s / {cb:.1f} s: "
            f"ratio {wb / wa:.2f} wall, {cb / ca_:.2f} CPU (target <= 2)"
        )
    return out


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
    x = oa_start_state("perturbed")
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
    parser.add_argument("--horizons", nargs="+", type=int, default=[10, 20, 40], help="HPIPM scaling")
    parser.add_argument("--hpipm-only", action="store_true", help="only the HPIPM/OSQP RTI scaling")
    parser.add_argument(
        "--compare-duration", type=float, default=0.0, help="also time compare with/without reruns (s)"
    )
    parser.add_argument(
        "--crossover",
        nargs="+",
        type=int,
        default=None,
        metavar="N",
        help="only the condensed-against-HPIPM crossover at these horizons",
    )
    parser.add_argument(
        "--compare-nmpc",
        type=int,
        default=0,
        metavar="R",
        help="only the NMPC's solve times inside compare, R rounds (nmpc and the former nmpc)",
    )
    parser.add_argument("--compare-only", action="store_true", help="with --compare-duration: only that")
    args = parser.parse_args()
    if args.crossover:
        bench_crossover(args.crossover, args.duration)
        return
    if args.compare_nmpc:
        bench_compare_nmpc(args.compare_nmpc)
        return
    if args.compare_duration > 0:
        from tiltcas.overactuated.compare import DEFAULT_CONTROLLERS

        bench_compare(args.compare_duration, DEFAULT_CONTROLLERS)
        if args.compare_only:
            return
    print("note: shared 2-core machine, other jobs running: numbers are noisy; medians reported")
    print("-- RTI step: HPIPM (generated C) vs OSQP, thread CPU time and wall time per step --")
    bench_hpipm(args.horizons, args.duration, args.compiled)
    print("-- RTI step with HPIPM: where the time goes --")
    bench_rti_profile(args.horizons, args.duration)
    path, simd = blasfeo_in_use()
    print(f"  BLASFEO: {path} ({'SIMD (AVX2) kernels' if simd else 'GENERIC target, no SIMD kernels'})")
    if args.hpipm_only:
        return
    bench_fl(args.repeat, args.compiled)
    bench_nmpc(args.solvers, args.duration, False)
    if args.compiled:
        print("-- NMPC with compiled constraint Jacobian and Gauss-Newton Hessian --")
        bench_nmpc([s for s in args.solvers if s != "ipopt"], args.duration, True)


if __name__ == "__main__":
    main()
