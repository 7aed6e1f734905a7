"""Peer benchmark: the NMPC of Section 6.3 written in do-mpc, against tiltcas's solvers.

Usage: ``python benchmarks/bench_overactuated_peer.py [--duration T] [--horizon N] [--compiled]``
(needs ``pip install 'tiltcas[peers]'``, which installs do-mpc).

The identical optimal-control problem is stated through do-mpc's API: a *discrete-time*
do-mpc model whose update is tiltcas's RK4 map Phi (the same scaled variables), stage
cost ``lterm = 1/2 ||r(x, u)||^2`` and terminal cost ``mterm = 1/2 c_N ||r_N(x)||^2`` of
:mod:`tiltcas.overactuated.nmpc` (do-mpc's objective is sum_{k<N} lterm + mterm, no
r-term), the same bounds on the states and inputs, the same horizon and sample time.
do-mpc solves it with its default solver (Ipopt, MUMPS, warm-started from its previous
solution); tiltcas with Ipopt, sqpmethod+OSQP, RTI+OSQP, RTI+HPIPM and the condensed
RTI (qpOASES, the fastest variant). Every
controller flies the same closed loop (:class:`~tiltcas.overactuated.simulate.SampledLoop`,
RK4 plant steps of 1 ms, perturbed start of the comparison) in this one process.

Printed per controller: median, p95 and max of the wall time per step (after the first)
and of the thread CPU time, the ratio do-mpc / controller, and the largest difference
of the closed-loop attitude and tilt angles from do-mpc's. Tolerance stated: the
converged solvers (tiltcas Ipopt, SQP) fly do-mpc's closed loop to
:data:`AGREE_CONVERGED` rad, the one-iteration RTI variants to :data:`AGREE_RTI` rad.
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import replace

import casadi as ca
import numpy as np

from tiltcas.model.params import SimulationConfig
from tiltcas.overactuated.compare import oa_start_state
from tiltcas.overactuated.config import NMPCConfig
from tiltcas.overactuated.model import N_U, N_X
from tiltcas.overactuated.nmpc import NMPC
from tiltcas.overactuated.simulate import Command, SampledLoop

#: Largest closed-loop attitude/tilt difference (rad) from do-mpc of a converged tiltcas solver.
AGREE_CONVERGED = 1e-5
#: The same for the RTI variants (one Gauss-Newton step per sample).
AGREE_RTI = 1e-3


class DoMPCController:
    """The tiltcas NMPC's OCP in do-mpc, as a sampled controller of :class:`SampledLoop`."""

    def __init__(self, config: NMPCConfig):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # do-mpc's optional-feature import warnings
            import do_mpc
        ref = NMPC(config=replace(config, solver="ipopt"))  # the formulation's pieces
        self.x_scale, self.u_scale = ref.x_scale, ref.u_scale
        self.sample_time = config.sample_time
        phi = ref._scaled_dynamics()
        model = do_mpc.model.Model("discrete", "SX")
        x = model.set_variable("_x", "x", shape=(N_X, 1))
        u = model.set_variable("_u", "u", shape=(N_U, 1))
        model.set_rhs("x", phi(x, u))
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = config.horizon
        mpc.settings.t_step = config.sample_time
        mpc.settings.store_full_solution = False
        mpc.settings.supress_ipopt_output()
        lterm = 0.5 * ca.sumsqr(ref._residual(x, u))
        mterm = 0.5 * config.terminal_factor * ca.sumsqr(ref._residual(x, None))
        mpc.set_objective(lterm=lterm, mterm=mterm)
        nb = N_X + N_U  # w = [x_0 u_0 x_1 ...]: u_0's bounds, and x_1's (x_0's are free in tiltcas)
        ub_lo, ub_hi = ref.lbw[N_X:nb], ref.ubw[N_X:nb]
        xb_lo, xb_hi = ref.lbw[nb : nb + N_X], ref.ubw[nb : nb + N_X]
        mpc.bounds["lower", "_x", "x"] = xb_lo
        mpc.bounds["upper", "_x", "x"] = xb_hi
        mpc.bounds["lower", "_u", "u"] = ub_lo
        mpc.bounds["upper", "_u", "u"] = ub_hi
        mpc.setup()
        self.mpc = mpc

    def reset(self):
        self.mpc.reset_history()
        self.first = True

    def command(self, t, x):
        xs = (np.asarray(x, float) / self.x_scale).reshape(-1, 1)
        t0 = time.perf_counter()
        if self.first:
            self.mpc.x0 = xs
            self.mpc.set_initial_guess()
            self.first = False
        us = np.asarray(self.mpc.make_step(xs)).ravel()
        ms = 1e3 * (time.perf_counter() - t0)
        status = str(self.mpc.solver_stats.get("return_status", "unknown"))
        ok = bool(self.mpc.solver_stats.get("success", False))
        return Command(us * self.u_scale, ok, status, ms)


class _Timed:
    def __init__(self, ctrl):
        self.ctrl, self.sample_time = ctrl, ctrl.sample_time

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
    ms = np.asarray(ms[1:])
    return float(np.median(ms)), float(np.percentile(ms, 95)), float(ms.max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", type=float, default=1.0, help="closed-loop flight, s")
    parser.add_argument("--horizon", type=int, default=10)
    parser.add_argument("--compiled", action="store_true", help="compile the OSQP variants' derivatives too")
    parser.add_argument(
        "--solvers",
        nargs="+",
        default=["rti_condensed", "rti_hpipm", "rti", "sqp", "ipopt"],
        help="tiltcas solvers",
    )
    args = parser.parse_args()
    conf = NMPCConfig(horizon=args.horizon)
    x0 = oa_start_state("perturbed")
    cfg = SimulationConfig(duration=args.duration, dt=1e-3)
    print("note: shared 2-core machine, other jobs running: numbers are noisy; medians reported")
    ctrls = {"do-mpc": DoMPCController(conf)}
    for s in args.solvers:
        if s == "rti_hpipm":
            from tiltcas.overactuated.nmpc_hpipm import StructuredRTI

            ctrls["tiltcas rti_hpipm"] = StructuredRTI(config=conf)
        elif s == "rti_condensed":
            from tiltcas.overactuated.nmpc_condensed import CondensedRTI

            ctrls["tiltcas rti_condensed"] = CondensedRTI(config=conf)
        else:
            ctrls[f"tiltcas {s}"] = NMPC(
                config=replace(conf, solver=s), compiled=args.compiled and s != "ipopt"
            )
    flights, timed = {}, {}
    for name, c in ctrls.items():
        timed[name] = _Timed(c)
        flights[name] = SampledLoop().run(timed[name], x0, cfg, name=name)
    ref = flights["do-mpc"]
    d_wall = _stats(timed["do-mpc"].wall)[0]
    d_cpu = _stats(timed["do-mpc"].cpu)[0]
    print(
        f"OCP: N = {conf.horizon}, Ts = {conf.sample_time:g} s, {args.duration:g} s closed loop, "
        "perturbed start"
    )
    print(
        f"{'controller':20s} {'wall med/p95/max ms':>24s} {'cpu med/p95/max ms':>24s} "
        f"{'do-mpc/x wall':>13s} {'cpu':>6s} {'max dev rad':>12s} faults"
    )
    for name, f in flights.items():
        w, c = _stats(timed[name].wall), _stats(timed[name].cpu)
        n = min(len(f.t), len(ref.t))
        dev = max(np.abs(f.attitude[:n] - ref.attitude[:n]).max(), np.abs(f.alpha[:n] - ref.alpha[:n]).max())
        tol = AGREE_RTI if "rti" in name else AGREE_CONVERGED
        ok = "" if name == "do-mpc" else (" agree" if dev <= tol else f" DIFFER (> {tol:g})")
        print(
            f"{name:20s} {w[0]:8.3f}/{w[1]:7.3f}/{w[2]:7.3f} {c[0]:8.3f}/{c[1]:7.3f}/{c[2]:7.3f} "
            f"{d_wall / w[0]:13.1f} {d_cpu / c[0]:6.1f} {dev:12.2e}{ok} {len(f.faults)}"
        )
    mine = {k: _stats(v.cpu)[0] for k, v in timed.items() if k != "do-mpc"}
    if mine:
        best = min(mine, key=mine.get)
        print(
            f"fastest tiltcas variant: {best}, do-mpc / it per step {d_cpu / mine[best]:.1f}x CPU, "
            f"{d_wall / _stats(timed[best].wall)[0]:.1f}x wall (target >= 20x)"
        )


if __name__ == "__main__":
    main()
