"""Closed-loop flights with the ``cbf-qp`` allocation (:mod:`tiltcas.allocation.cbf_qp`).

The closed loop is the one of :class:`tiltcas.flight.simulator.Simulator` (plant Eqs. (1)-(7),
law Eqs. (9)-(15), measured attitude, continuous yaw) with the allocation stage
swapped: the law's v and Delta go through the two-stage QP filter instead of
U = Delta^-1 (v - Ma). The filter is evaluated wherever the law is, at each of the four
RK4 stages, so with no bound active a ``cbf-qp`` flight *is* the exact-FL flight (to
round-off: the law is the same Function). The QP solver runs inside the step Function,
so whole chunks of steps still run without a Python loop over steps: the exact SX
enumeration of :func:`tiltcas.allocation.cbf_qp.box_qp_function` in the SX virtual machine,
and in generated and compiled C (``backend="compiled"``) PDAS warm-started from U_fl
with the enumeration as its fallback (:mod:`tiltcas.allocation.pdas`, the same
optimum).

Every step also reports, at its first stage, which bounds were active and the QP status;
a step in which any stage's QP failed (empty box, or a result failing the KKT check)
ends the flight with the verdict cause ``allocation_failure``: the samples before that
step are kept (a failure in the first step keeps the start sample), the failed step is
not applied.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from tiltcas.allocation.cbf_qp import N_LIMITS, STATUS_NAMES, CbfLimits, cbf_inside_function, cbf_qp_function
from tiltcas.errors import ParameterError
from tiltcas.flight.closed_loop import unwrap_near
from tiltcas.flight.results import FlightResult
from tiltcas.flight.samples import N_CL, N_SAMPLE, VARPI, SeriesRecorder
from tiltcas.flight.simulator import (
    Simulator,
    SingleMonitor,
    batch_inputs,
    check_batch_memory,
    closed_loop_state,
)
from tiltcas.flight.stability import BatchMonitor
from tiltcas.model.dynamics import N_PLANT, euler_rates, euler_yaw_rate, trig_from_rotation
from tiltcas.model.laws import filter_rates, indi_command, integral_command
from tiltcas.model.params import REQUIRED_SIGNS, Gains, SimulationConfig
from tiltcas.model.rk4 import rk4_chunk

__all__ = ["ALLOCATION_FAILURE", "AllocationReport", "CbfFlight", "CbfSimulator", "N_FLAGS"]

#: Verdict cause of a flight whose QP failed (one of :data:`tiltcas.flight.stability.CAUSES`).
ALLOCATION_FAILURE = "allocation_failure"
#: Extra rows of a cbf-qp sample: the 13 flags of the first stage, then "some stage failed".
N_FLAGS = 14
_STATUS_ROW = N_SAMPLE + 12
_FAIL_ROW = N_SAMPLE + 13
#: Names of the constraints counted in :attr:`AllocationReport.active_steps`.
CONSTRAINTS: tuple[str, ...] = tuple(
    f"{name}{i}" for name in ("cbf_min_", "cbf_max_", "u_max_") for i in range(1, 5)
)


@dataclass(frozen=True)
class AllocationReport:
    """What the allocation did during one flight (the JSON ``allocation`` block).

    Attributes
    ----------
    allocation : str
        ``"cbf-qp"``.
    limits : CbfLimits
    steps : int
        Control steps judged (samples before the end or the failure).
    qp_steps : int
        Steps at which stage 2 (the QP) gave the command (U_fl violated a bound).
    active_steps : dict
        Per constraint (``cbf_min_i``: h = s_i varpi_i - varpi_min; ``cbf_max_i``:
        h = varpi_max - s_i varpi_i; ``u_max_i``: |U_i| <= U_max), the number of steps at
        which it was active.
    max_varpi_violation : float
        Largest amount by which some s_i varpi_i left [varpi_min, varpi_max] at a sample,
        rad/s (0 when never).
    max_u_violation : float
        Largest |U_i| - U_max at a sample, rad/s^2 (0 when never).
    solve_time : dict
        Wall time per control step and flight, amortised over each chunk call:
        ``median``, ``p95``, ``max`` (s) and ``per``. The QP runs inside the generated
        step (at its four RK4 stages, with the law and the plant), so a lone QP solve is
        not timed in a flight; ``benchmarks/bench_allocation.py`` times that.
    failures : list of dict
        QP failures: ``step``, ``t``, ``status`` (at most one: a failure ends the flight).
    """

    allocation: str
    limits: CbfLimits
    steps: int
    qp_steps: int
    active_steps: dict
    max_varpi_violation: float
    max_u_violation: float
    solve_time: dict
    failures: list = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {
            "allocation": self.allocation,
            "limits": self.limits.to_dict(),
            "steps": self.steps,
            "qp_steps": self.qp_steps,
            "active_steps": dict(self.active_steps),
            "max_varpi_violation": self.max_varpi_violation,
            "max_u_violation": self.max_u_violation,
            "solve_time": dict(self.solve_time),
            "failures": list(self.failures),
        }


@dataclass(frozen=True)
class CbfFlight:
    """A flight with the ``cbf-qp`` allocation: the usual result and the allocation report."""

    result: FlightResult
    allocation: AllocationReport

    def to_dict(self) -> dict:
        """``result.to_dict()`` with the ``allocation`` block."""
        out = self.result.to_dict()
        out["allocation"] = self.allocation.to_dict()
        return out


class _Stats:
    """Running allocation statistics of a batch."""

    def __init__(self, n: int, limits: CbfLimits) -> None:
        self.limits = limits
        self.steps = np.zeros(n, dtype=int)
        self.qp_steps = np.zeros(n, dtype=int)
        self.active = np.zeros((n, 12), dtype=int)
        self.vio_w = np.zeros(n)
        self.vio_u = np.zeros(n)
        self.times: list[float] = []
        self.failures: list[list[dict]] = [[] for _ in range(n)]

    def add(self, i: int, s: np.ndarray) -> None:
        """Samples (k, N_SAMPLE + N_FLAGS) of flight ``i`` that were applied."""
        if s.shape[0] == 0:
            return
        flags = s[:, N_SAMPLE : N_SAMPLE + 13]
        lim = self.limits
        self.steps[i] += s.shape[0]
        self.qp_steps[i] += int(np.sum(flags[:, 12] == 1))
        act_lo, act_hi, kind = flags[:, 0:4] > 0.5, flags[:, 4:8] > 0.5, flags[:, 8:12] > 0.5
        # Which constraint an active bound is: lower bound of U_i is h_lo for s_i = +1.
        pos = np.asarray(REQUIRED_SIGNS) > 0
        cbf_min = np.where(pos, act_lo, act_hi) & ~kind
        cbf_max = np.where(pos, act_hi, act_lo) & ~kind
        u_max = (act_lo | act_hi) & kind
        self.active[i] += np.concatenate([cbf_min.sum(0), cbf_max.sum(0), u_max.sum(0)])
        w = s[:, VARPI] * np.asarray(REQUIRED_SIGNS)
        u = s[:, N_CL : N_CL + 4]
        with np.errstate(invalid="ignore"):
            vw = np.nanmax(np.maximum(lim.varpi_min - w, w - lim.varpi_max))
            vu = np.nanmax(np.abs(u) - lim.u_max)
        self.vio_w[i] = max(self.vio_w[i], float(vw) if np.isfinite(vw) else 0.0, 0.0)
        self.vio_u[i] = max(self.vio_u[i], float(vu) if np.isfinite(vu) else 0.0, 0.0)

    def add_many(self, flights: np.ndarray, part: np.ndarray, keep: np.ndarray) -> None:
        """:meth:`add` for many flights: ``part`` (b, width, k), the first ``keep[j]`` samples of row j.

        The same statistics as calling :meth:`add` per flight (tested), without a Python
        loop over the flights.
        """
        keep = np.asarray(keep, dtype=int)
        b, _, k = part.shape
        if b == 0 or k == 0:
            return
        mask = np.arange(k)[None, :] < keep[:, None]  # (b, k): samples that were applied
        flags = part[:, N_SAMPLE : N_SAMPLE + 13, :]
        lim = self.limits
        np.add.at(self.steps, flights, keep)
        np.add.at(self.qp_steps, flights, np.sum((flags[:, 12, :] == 1) & mask, axis=1))
        act_lo, act_hi, kind = flags[:, 0:4, :] > 0.5, flags[:, 4:8, :] > 0.5, flags[:, 8:12, :] > 0.5
        pos = (np.asarray(REQUIRED_SIGNS) > 0)[None, :, None]
        m = mask[:, None, :]
        cbf_min = (np.where(pos, act_lo, act_hi) & ~kind & m).sum(axis=2)
        cbf_max = (np.where(pos, act_hi, act_lo) & ~kind & m).sum(axis=2)
        u_max = ((act_lo | act_hi) & kind & m).sum(axis=2)
        np.add.at(self.active, flights, np.concatenate([cbf_min, cbf_max, u_max], axis=1))
        w = part[:, VARPI, :] * np.asarray(REQUIRED_SIGNS)[None, :, None]
        u = part[:, N_CL : N_CL + 4, :]
        with np.errstate(invalid="ignore"):
            vw = np.where(m, np.maximum(lim.varpi_min - w, w - lim.varpi_max), -np.inf)
            vu = np.where(m, np.abs(u) - lim.u_max, -np.inf)
            vw = np.nanmax(np.where(np.isnan(vw), -np.inf, vw), axis=(1, 2))
            vu = np.nanmax(np.where(np.isnan(vu), -np.inf, vu), axis=(1, 2))
        vw = np.where(np.isfinite(vw), vw, 0.0)
        vu = np.where(np.isfinite(vu), vu, 0.0)
        for j, i in enumerate(flights):  # a flight appears once per call: plain maxima
            self.vio_w[i] = max(self.vio_w[i], float(vw[j]), 0.0)
            self.vio_u[i] = max(self.vio_u[i], float(vu[j]), 0.0)

    def report(self, i: int) -> AllocationReport:
        t = np.asarray(self.times) if self.times else np.full(1, np.nan)
        return AllocationReport(
            "cbf-qp",
            self.limits,
            int(self.steps[i]),
            int(self.qp_steps[i]),
            {name: int(c) for name, c in zip(CONSTRAINTS, self.active[i], strict=True)},
            float(self.vio_w[i]),
            float(self.vio_u[i]),
            {
                "per": "control step of one flight (QP at 4 RK4 stages, law, plant), chunk-amortised",
                "median": float(np.median(t)),
                "p95": float(np.percentile(t, 95)),
                "max": float(t.max()),
            },
            self.failures[i],
        )


class CbfSimulator:
    """Closed-loop flights under the ``cbf-qp`` allocation, built on a :class:`Simulator`.

    Parameters
    ----------
    simulator : Simulator, optional
        Supplies the vehicle, the gait law (``Simulator(law=)``: the paper's, ``integral`` or
        ``indi``), the reference and the criterion (default: a new ``Simulator()``); its
        ``backend`` (``"sx"`` or ``"compiled"``) is used too. The flights fly the idealised
        plant of the simulator's vehicle. With the integral law the integrators stop on
        every loop while the filter changes the command (conditional integration); INDI's
        actuator filter reads the filtered command.
    solver : str
        Stage-2 solver of :func:`tiltcas.allocation.cbf_qp.cbf_qp_function` (default ``"enum"``:
        the exact SX enumeration in the SX backend, and in the compiled backend PDAS
        warm-started from U_fl with the enumeration as its fallback, ``"pdas"``; the
        tiered enumeration ``"tiered"`` or a conic plugin such as ``"daqp"`` (SX backend
        only) for comparison).
    """

    def __init__(self, simulator: Simulator | None = None, solver: str = "enum") -> None:
        self.sim = simulator if simulator is not None else Simulator()
        self.solver = solver
        #: The gait law the flights fly (the simulator's), and its own states after the 23.
        self.control_law = self.sim.control_law
        self.n_law = self.control_law.n_states
        # Compiled: a few PDAS steps warm-started from U_fl, the enumeration only where
        # they fail the KKT check; its C branches (tiltcas.allocation.pdas; the same
        # optimum, see there).
        pdas = solver == "enum" and self.sim.backend == "compiled"
        self.allocation = cbf_qp_function("pdas" if pdas else solver)
        self.closed_loop = self._build_closed_loop()
        self.step = self._build_step()
        self._chunks: dict[tuple[int, int, int], object] = {}

    # ------------------------------------------------------------------ building
    def _law_terms(self, t: ca.SX, x: ca.SX, alpha: ca.SX, gains: ca.SX, offset: ca.SX) -> dict:
        """The gait law's pieces on the closed-loop state ``x`` (23 + the law's own states).

        ``u_fl`` the law's command by exact inversion; ``v`` and ``off`` with
        Delta U_fl = v - off, what stage 2 matches: ``off`` is Ma for the paper and
        integral laws, and y3_f - Delta U_f for INDI (its increment gives
        Delta U = v - y3_f + Delta U_f, y3_f the filtered third output derivative);
        ``sd`` what the rates of the law's states need besides the applied U.
        """
        sim, model, law = self.sim, self.sim.model, self.sim.law
        name = self.control_law.name
        xp, psi_c, s = x[0:N_PLANT], x[N_PLANT], x[N_CL:]
        xc = model.measure(xp)
        psi = unwrap_near(xc[2], psi_c)  # the continuous yaw, as in the Simulator
        xc = ca.vertcat(xc[0:2], psi, xc[3:])
        ref = sim.reference.function(t, offset)
        # The law exactly as the Simulator evaluates it (trig read off W_R), so that
        # stage 1 reproduces the exact-FL flight; Delta and Ma for stage 2.
        trig = trig_from_rotation(ca.reshape(xp[6:15], 3, 3))
        Fm, Tm = model.F(alpha), model.tau(alpha)
        out = {"xp": xp, "trig": trig, "xc": xc, "psi": psi}
        if name == "paper":
            u_fl, det, cond, v = law.control_trig(xc, trig, ref, Fm, Tm, gains)
            return {**out, "u_fl": u_fl, "det": det, "cond": cond, "v": v, "sd": ca.SX(0, 1)}
        p_law = ca.DM(self.control_law.params())
        y, y1, y2, delta, ma = law.parts_trig(xc, trig, Fm, Tm)
        if name == "integral":
            u_fl, det, cond, v, e = integral_command(y, y1, y2, delta, ma, ref, gains, p_law, s)
            return {**out, "u_fl": u_fl, "det": det, "cond": cond, "v": v, "delta": delta, "off": ma, "sd": e}
        wc, zeta = p_law[0], p_law[1]
        s_f, s_d, a_f, a_d, u_f = s[0:3], s[3:6], s[6], s[7], s[8:12]
        sig = euler_rates(trig, xc[9:12])  # the gyro's rates through the exact kinematics
        y1m = ca.vertcat(sig, xc[8])
        acc = model.plant_ft(xp, ca.DM.zeros(4), Fm, Tm)[5]  # Z'', the accelerometer's (U-free)
        s_f1, s_d1 = filter_rates(s_f, s_d, sig, wc, zeta)
        a_f1, a_d1 = filter_rates(a_f, a_d, acc, wc, zeta)
        y3m = ca.vertcat(s_d1, a_d)
        u_fl, det, cond, v = indi_command(y, y1m, ca.vertcat(s_d, a_f), y3m, delta, u_f, ref, gains)
        off = y3m - ca.mtimes(delta, u_f)
        sd = ca.vertcat(s_f1, s_d1, a_f1, a_d1)
        return {**out, "u_fl": u_fl, "det": det, "cond": cond, "v": v, "delta": delta, "off": off, "sd": sd}

    def _law_rates(self, x: ca.SX, u: ca.SX, u_fl: ca.SX, sd: ca.SX) -> ca.SX:
        """Rates of the law's own states under the applied U (the allocation's output).

        The integral law integrates conditionally: every loop stops while the filter
        changes the command (U != U_fl), as under motor limits, so the integrators do
        not wind up against a bound the QP holds. INDI's actuator filter reads the
        applied U: its increment is taken on what the motors were given.
        """
        name = self.control_law.name
        if name == "paper":
            return ca.SX(0, 1)
        if name == "integral":
            return ca.if_else(ca.mmax(ca.fabs(u - u_fl)) > 0, ca.DM.zeros(4), sd)
        p = self.control_law.params()
        s = x[N_CL:]
        return ca.vertcat(sd, *filter_rates(s[8:12], s[12:16], u, float(p[0]), float(p[1])))

    def law_start(self, x_cl: np.ndarray, gaits: Sequence[Sequence[float]]) -> np.ndarray:
        """The law's states at the start of flights: (n_law, n) for the 23-row states ``x_cl``.

        As the Simulator's: integrators at zero; INDI's filters at rest on the first
        measurement (Euler rates, Z''), U_f = 0 (the motors hold their speed).
        """
        n = x_cl.shape[1]
        if self.control_law.name != "indi":
            return np.zeros((self.n_law, n))
        x, alpha = ca.SX.sym("x", N_CL), ca.SX.sym("alpha", 4)
        xp = x[0:N_PLANT]
        trig = trig_from_rotation(ca.reshape(xp[6:15], 3, 3))
        model = self.sim.model
        sig = euler_rates(trig, model.measure(xp)[9:12])
        acc = model.plant_ft(xp, ca.DM.zeros(4), model.F(alpha), model.tau(alpha))[5]
        s0 = ca.vertcat(sig, ca.SX.zeros(3), acc, ca.SX.zeros(9))
        fn = ca.Function("cbf_law_init", [x, alpha], [s0]).map(n)
        return np.asarray(fn(x_cl, np.asarray(gaits, dtype=float).T)).reshape(self.n_law, n)

    def _build_closed_loop(self) -> ca.Function:
        n_x = N_CL + self.n_law
        t, x = ca.SX.sym("t"), ca.SX.sym("x", n_x)
        alpha, gains, offset = ca.SX.sym("alpha", 4), ca.SX.sym("gains", 12), ca.SX.sym("offset", 4)
        lt = self._law_terms(t, x, alpha, gains, offset)
        xp, trig, xc, psi, sd = lt["xp"], lt["trig"], lt["xc"], lt["psi"], lt["sd"]
        # Two Functions: the law (always needed) and Delta, v - Ma (only by stage 2, so the
        # compiled backend's short-circuit skips their evaluation too).
        pre = ca.Function(
            "cbf_pre",
            [t, x, alpha, gains, offset],
            [lt["u_fl"], lt["v"], xp[18:22], ca.vertcat(lt["det"], lt["cond"], xc[0], xc[1], psi), sd],
            ["t", "x", "alpha", "gains", "offset"],
            ["u_fl", "v", "varpi", "out", "sd"],
        )
        if self.control_law.name == "paper":
            delta, ma = self.sim.law.decoupling(xc, alpha)
        else:  # the reference and the gains do not enter Delta or the offset term
            delta, ma = lt["delta"], lt["off"]
        dec = ca.Function("cbf_decoupling", [x, alpha], [delta, ma], ["x", "alpha"], ["delta", "ma"])
        u, u_law, sd_in = ca.SX.sym("u", 4), ca.SX.sym("u_fl", 4), ca.SX.sym("sd", sd.shape[0])
        model = self.sim.model
        xdot = ca.vertcat(
            model.plant_ft(xp, u, model.F(alpha), model.tau(alpha)),
            euler_yaw_rate(trig, xp[15:18]),
            self._law_rates(x, u, u_law, sd_in),
        )
        post = ca.Function(
            "cbf_post", [x, alpha, u, u_law, sd_in], [xdot], ["x", "alpha", "u", "u_fl", "sd"], ["xdot"]
        )
        self._pre, self._post = pre, post
        # "sx": one SX graph, the QP evaluated at every stage (branch-free). "compiled": an
        # MX graph whose QP branch is skipped when stage 1 holds (a short-circuit switch
        # in the generated C), the common case.
        short = self.sim.backend == "compiled" or not self.allocation.is_a("SXFunction")
        sym = ca.MX.sym if short else ca.SX.sym
        tm, xm = sym("t"), sym("x", n_x)
        am, gm, om, lm = sym("alpha", 4), sym("gains", 12), sym("offset", 4), sym("limits", N_LIMITS)
        u_fl_m, v_m, varpi_m, out_m, sd_m = pre(tm, xm, am, gm, om)
        if short:
            # Function.if_else hands the law's outputs to the chosen case: the QP case
            # gets U_fl, v and varpi as arguments and evaluates only Delta, Ma and the QP
            # (ca.if_else(..., True) would lift the law into the case and evaluate it twice).
            inside = cbf_inside_function()(u_fl_m, varpi_m, lm)
            cx, cal, cu = ca.MX.sym("x", n_x), ca.MX.sym("alpha", 4), ca.MX.sym("u_fl", 4)
            cv, cw, cl = ca.MX.sym("v", 4), ca.MX.sym("varpi", 4), ca.MX.sym("limits", N_LIMITS)
            case_in = [cx, cal, cu, cv, cw, cl]
            keep = ca.Function("cbf_alloc_keep", case_in, [ca.vertcat(cu, ca.DM.zeros(13))])
            d_c, ma_c = dec(cx, cal)
            qp_case = ca.Function(
                "cbf_alloc_qp", case_in, [ca.vertcat(*self.allocation(cu, d_c, cv - ma_c, cw, cl))]
            )
            switch = ca.Function.if_else("cbf_alloc_switch", keep, qp_case)
            both = switch(inside, xm, am, u_fl_m, v_m, varpi_m, lm)
            u_m, flags_m = both[0:4], both[4:17]
        else:
            delta_m, ma_m = dec(xm, am)
            u_m, flags_m = self.allocation(u_fl_m, delta_m, v_m - ma_m, varpi_m, lm)
        return ca.Function(
            "cbf_closed_loop",
            [tm, xm, am, gm, om, lm],
            [post(xm, am, u_m, u_fl_m, sd_m), ca.vertcat(u_m, out_m), flags_m],
            ["t", "x", "alpha", "gains", "offset", "limits"],
            ["xdot", "out", "flags"],
        )

    def _build_step(self) -> ca.Function:
        full = self._build_rk4_step()
        if full.is_a("SXFunction"):
            return full
        # MX (compiled): try the step with U = U_fl first, one fused SX Function; only if
        # some RK4 stage's U_fl leaves the box is the step taken again with the filter.
        # Where every stage is inside, the filter returns U_fl at each of them, so the two
        # give the same numbers (the same operations on the same values).
        fast = self._build_fast_step()
        names = ["z", "alpha", "gains", "offset", "limits", "dt"]
        args = [ca.MX.sym(n, *fast.size_in(i)) for i, n in enumerate(names)]
        zf, sf = ca.MX.sym("z_fast", *fast.size_out(0)), ca.MX.sym("sample_fast", *fast.size_out(1))
        keep = ca.Function("cbf_rk4_keep", [*args, zf, sf], [ca.vertcat(zf, sf)])
        redo = ca.Function("cbf_rk4_redo", [*args, zf, sf], [ca.vertcat(*full(*args))])
        switch = ca.Function.if_else("cbf_rk4_switch", keep, redo)
        z_fast, s_fast, ok = fast(*args)
        out = switch(ok, *args, z_fast, s_fast)
        nz = fast.size1_out(0)
        return ca.Function("cbf_rk4_step", args, [out[0:nz], out[nz:]], names, ["z_next", "sample"])

    def _build_fast_step(self) -> ca.Function:
        """The RK4 step with U = U_fl at every stage, and whether U_fl was inside the box at all four (SX)."""
        z = ca.SX.sym("z", 1 + N_CL + self.n_law)
        alpha, gains, offset = ca.SX.sym("alpha", 4), ca.SX.sym("gains", 12), ca.SX.sym("offset", 4)
        lim, h = ca.SX.sym("limits", N_LIMITS), ca.SX.sym("dt")
        t, x = z[0], z[1:]
        inside_fn = cbf_inside_function()

        def f(tt, xx):
            u_fl, _, varpi, out, sd = self._pre(tt, xx, alpha, gains, offset)
            xdot = self._post(xx, alpha, u_fl, u_fl, sd)
            return xdot, ca.vertcat(u_fl, out), inside_fn(u_fl, varpi, lim)

        k1, out, i1 = f(t, x)
        k2, _, i2 = f(t + h / 2, x + h / 2 * k1)
        k3, _, i3 = f(t + h / 2, x + h / 2 * k2)
        k4, _, i4 = f(t + h, x + h * k3)
        ok = ca.logic_and(ca.logic_and(i1, i2), ca.logic_and(i3, i4))
        x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function(
            "cbf_rk4_fast",
            [z, alpha, gains, offset, lim, h],
            [ca.vertcat(t + h, x_next), ca.vertcat(x[0:N_CL], out, ca.DM.zeros(13), 0), ok],
            ["z", "alpha", "gains", "offset", "limits", "dt"],
            ["z_next", "sample", "inside"],
            {"cse": True},
        )

    def _build_rk4_step(self) -> ca.Function:
        sym = ca.SX.sym if self.closed_loop.is_a("SXFunction") else ca.MX.sym
        z = sym("z", 1 + N_CL + self.n_law)
        alpha, gains, offset = sym("alpha", 4), sym("gains", 12), sym("offset", 4)
        lim, h = sym("limits", N_LIMITS), sym("dt")
        t, x = z[0], z[1:]

        def f(tt, xx):
            return self.closed_loop(tt, xx, alpha, gains, offset, lim)

        k1, out, flags = f(t, x)
        k2, _, fl2 = f(t + h / 2, x + h / 2 * k1)
        k3, _, fl3 = f(t + h / 2, x + h / 2 * k2)
        k4, _, fl4 = f(t + h, x + h * k3)
        failed = ca.fmax(ca.fmax(flags[12], fl2[12]), ca.fmax(fl3[12], fl4[12])) >= 2
        x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function(
            "cbf_rk4_step",
            [z, alpha, gains, offset, lim, h],
            [ca.vertcat(t + h, x_next), ca.vertcat(x[0:N_CL], out, flags, failed)],
            ["z", "alpha", "gains", "offset", "limits", "dt"],
            ["z_next", "sample"],
        )

    def chunk_function(self, n_steps: int, batch: int, threads: int = 1):
        """``n_steps`` steps for ``batch`` flights: ``(z, alpha, gains, offset, limits, dt) -> (z_end, S)``.

        ``S`` is (n, (32 + 14) B): per flight the samples of :mod:`tiltcas.flight.samples`, then
        the first stage's 13 allocation flags and whether any stage's QP failed.
        """
        key = (n_steps, batch, threads)
        if key not in self._chunks:
            fn = rk4_chunk(self.step, n_steps, "cbf_rk4_chunk")
            if self.sim.backend == "compiled":
                from tiltcas.codegen import NumpyCaller, build

                ext = build([fn], fn.name()).load(fn.name())
                fn = (
                    ext.map(batch, "thread", threads) if threads > 1 else ext.map(batch) if batch > 1 else ext
                )
                self._chunks[key] = NumpyCaller(fn)
            else:
                if batch > 1:
                    fn = fn.map(batch, "thread", threads) if threads > 1 else fn.map(batch)
                self._chunks[key] = fn
        return self._chunks[key]

    # ------------------------------------------------------------------ running
    def run(
        self,
        gait: Sequence[float],
        limits: CbfLimits = CbfLimits(),
        gains: Gains = Gains(),
        x0: Sequence[float] | None = None,
        config: SimulationConfig = SimulationConfig(),
        offset: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
        record_every: int = 1,
    ) -> CbfFlight:
        """One flight (see :meth:`run_batch`)."""
        return self.run_batch(
            [gait], limits, gains, None if x0 is None else [x0], config, offset, record_every=record_every
        )[0]

    def run_batch(
        self,
        gaits: Sequence[Sequence[float]],
        limits: CbfLimits = CbfLimits(),
        gains: Gains | Sequence[Gains] = Gains(),
        x0s: Sequence[Sequence[float]] | None = None,
        config: SimulationConfig = SimulationConfig(),
        offset: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
        threads: int | None = None,
        record_every: int = 1,
    ) -> list[CbfFlight]:
        """Fly many gaits under the ``cbf-qp`` allocation (fixed-step RK4 only).

        Parameters
        ----------
        gaits : sequence of gaits
            Tilt angles (rad), one gait per flight.
        limits : CbfLimits
            Bounds of the allocation (the same for all flights).
        gains : Gains or sequence of Gains
        x0s : sequence of 22-entry plant states, optional
            Default: the start of Section 5.3. Every s_i varpi_i must lie in the bounds.
        config : SimulationConfig
            ``integrator`` must be ``"rk4"``.
        offset : sequence of 4 float
            Constant part of the reference.
        threads : int, optional
            Threads of the batch ``map`` (results do not depend on it).
        record_every : int
            Keep every k-th sample (the verdict and the statistics use all).

        Returns
        -------
        list of CbfFlight

        Raises
        ------
        ParameterError
            On a CVODES config, bad shapes, or a start outside the bounds (before any flight).
        """
        if not isinstance(limits, CbfLimits):
            raise ParameterError("limits", limits, "a CbfLimits")
        if config.integrator != "rk4":
            raise ParameterError(
                "integrator", config.integrator, "'rk4' (the cbf-qp allocation runs in the fixed-step loop)"
            )
        gaits_t, gain_list, x0_arr, offset_v = batch_inputs(gaits, gains, x0s, offset, record_every)
        if not gaits_t:
            return []
        limits.check_start(x0_arr[:, VARPI])
        check_batch_memory(len(gaits_t), config.n_steps + 1, int(record_every), N_SAMPLE + N_FLAGS)
        rec, mon, stats = self._run(
            gaits_t, gain_list, x0_arr, config, offset_v, limits, threads, int(record_every)
        )
        return [
            CbfFlight(self.sim._result(g, k, config, rec.series(i), SingleMonitor(mon, i)), stats.report(i))
            for i, (g, k) in enumerate(zip(gaits_t, gain_list, strict=True))
        ]

    def _run(self, gaits, gain_list, x0_arr, config, offset, limits, threads, record_every):
        sim = self.sim
        n, dt, n_total = len(gaits), config.dt, config.n_steps
        n_chunk = max(1, min(int(round(config.chunk / dt)), n_total))
        threads = threads or os.cpu_count() or 1
        x_cl = closed_loop_state(x0_arr).T
        z = np.vstack([np.zeros((1, n)), x_cl, self.law_start(x_cl, gaits)])
        alpha = np.asarray(gaits, dtype=float).T
        gmat = np.array([k.as_vector() for k in gain_list]).T
        offs = np.tile(offset.reshape(4, 1), (1, n))
        lim = np.tile(limits.vector().reshape(-1, 1), (1, n))
        mon = BatchMonitor(sim.criteria, n_total * dt, n)
        rec = SeriesRecorder(n, n_total + 1, record_every)
        stats = _Stats(n, limits)
        width = N_SAMPLE + N_FLAGS
        done_steps = 0
        while done_steps < n_total:
            alive = np.flatnonzero(~mon.done)
            if alive.size == 0:
                break
            m = min(n_chunk, n_total - done_steps)
            b = alive.size
            fn = self.chunk_function(m, b, min(threads, b))
            start = time.perf_counter()
            z_end, samples = fn(
                z[:, alive], alpha[:, alive], gmat[:, alive], offs[:, alive], lim[:, alive], dt
            )
            stats.times.append((time.perf_counter() - start) / (m * b))
            samples = np.ascontiguousarray(np.asarray(samples).T).reshape(b, width, m)
            t = done_steps * dt + dt * np.arange(m)
            failed = samples[:, _FAIL_ROW, :] > 0.5
            k_fail = np.where(failed.any(axis=1), failed.argmax(axis=1), m)
            ok = k_fail == m
            groups = [(alive[ok], np.flatnonzero(ok), m)] if ok.any() else []
            groups += [(alive[[j]], np.array([j]), int(k_fail[j])) for j in np.flatnonzero(~ok)]
            for flights, rows, k in groups:
                # A QP failing in the very first step still leaves the start sample (t = 0,
                # its command not applied, as the final sample of a full flight): every
                # flight's history holds at least one sample, so its result is well formed.
                kept = 1 if k == 0 and done_steps == 0 else k
                if kept > 0:
                    part = samples[rows, :, :kept]
                    keep = sim._feed_batch(mon, flights, t[:kept], part[:, :N_SAMPLE], offset)
                    rec.add(done_steps, flights, t[:kept], part[:, :N_SAMPLE], *keep)
                    if k > 0:  # the failed step's flags are no step of the flight
                        stats.add_many(flights, part, keep[1])
                if k < m:  # the QP failed during step k: end the flight before applying it
                    i, r = int(flights[0]), int(rows[0])
                    if kept > k:  # the start sample's command is the failed QP's (not finite):
                        mon.events[i] = None  # the flight ends on the QP, not on a state
                        mon.n_seen[i] = k  # the event is at sample 0 (as a later failure's index is k)
                    code = int(samples[r, _STATUS_ROW, k])
                    status = STATUS_NAMES[code] if code >= 2 else "failure at a later RK4 stage"
                    if not mon.done[i]:
                        stats.failures[i].append({"step": done_steps + k, "t": float(t[k]), "status": status})
                        mon.fail(
                            i,
                            ALLOCATION_FAILURE,
                            float(t[k]),
                            f"cbf-qp allocation {status} in step {done_steps + k}",
                        )
            z[:, alive] = np.asarray(z_end)
            done_steps += m
        alive = np.flatnonzero(~mon.done)
        if alive.size:  # the final sample, t = duration (its command, not applied)
            t_end = np.array([float(n_total * dt)])
            fin = self.closed_loop.map(alive.size)
            _, outs, flags = fin(
                t_end[0], z[1:, alive], alpha[:, alive], gmat[:, alive], offs[:, alive], lim[:, alive]
            )
            samples = np.concatenate(
                [z[1 : 1 + N_CL, alive].T, np.asarray(outs).T, np.asarray(flags).T], axis=1
            )[:, :, None]
            keep = sim._feed_batch(mon, alive, t_end, samples[:, :N_SAMPLE], offset)
            rec.add(n_total, alive, t_end, samples[:, :N_SAMPLE], *keep)
        return rec, mon, stats
