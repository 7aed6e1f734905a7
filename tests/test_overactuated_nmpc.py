"""NMPC (ipopt vs sqpmethod+OSQP vs RTI), sampled loop faults, comparison runs and the CLI."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from tiltcas.cli import main
from tiltcas.model.params import SimulationConfig, StabilityCriteria
from tiltcas.overactuated.compare import Comparison, oa_start_state
from tiltcas.overactuated.config import AllocationLimits, NMPCConfig
from tiltcas.overactuated.model import N_X, build_oa_model
from tiltcas.overactuated.nmpc import NMPC
from tiltcas.overactuated.simulate import MAX_FALLBACKS, SOLVER_FAILURE, Command, SampledLoop

#: Named tolerances of this file.
TOL = {
    "ipopt_vs_sqp_u": 2e-3,  # first input, relative to its largest entry (Ipopt tol 1e-8, OSQP 1e-4)
    "dynamics": 1e-6,  # multiple-shooting defects of the returned trajectory (scaled units)
    # rad, authors' FL, 0.3 s: RK4 does not resolve the stiff first steps (|lambda| ~ 1e12)
    "rk4_vs_cvodes_attitude": 1e-4,
}

SMALL = NMPCConfig(horizon=6, sample_time=0.02, max_iter=60)


@pytest.fixture(scope="module")
def x0():
    return oa_start_state("perturbed")


def test_ipopt_and_gauss_newton_sqp_agree(x0):
    """Two solvers of the same NLP: exact-Hessian Ipopt and Gauss-Newton SQP with OSQP."""
    u_ip, st_ip, traj_ip = NMPC(config=replace(SMALL, solver="ipopt")).solve_once(x0)
    u_sq, st_sq, traj_sq = NMPC(config=replace(SMALL, solver="sqp", qp_tol=1e-7)).solve_once(x0)
    assert st_ip == "Solve_Succeeded" and st_sq == "Solve_Succeeded"
    scale = np.r_[np.full(4, np.abs(u_ip[:4]).max()), np.full(4, np.abs(u_ip[4:]).max())]
    np.testing.assert_allclose(u_sq / scale, u_ip / scale, atol=TOL["ipopt_vs_sqp_u"])
    # the predicted trajectory satisfies the RK4 shooting equations and the bounds
    mpc = NMPC(config=replace(SMALL, solver="ipopt"))
    phi = mpc._scaled_dynamics()
    nb = N_X + 8
    mpc.solve_once(x0)
    w = mpc._plan.w
    for k in range(SMALL.horizon):
        xk, uk = w[k * nb : k * nb + N_X], w[k * nb + N_X : (k + 1) * nb]
        defect = np.asarray(phi(xk, uk)).ravel() - w[(k + 1) * nb : (k + 1) * nb + N_X]
        assert np.abs(defect).max() < TOL["dynamics"]
    lim = SMALL.limits
    assert np.all(np.abs(traj_ip[1:, 22:26]) <= lim.alpha_max + 1e-6)
    signs = np.array([-1, 1, -1, 1])
    assert np.all(signs * traj_ip[1:, 18:22] >= lim.varpi_min**2 * (1 - 1e-6))
    np.testing.assert_allclose(traj_ip[0], x0, rtol=1e-9, atol=1e-9)


def test_rti_iterations_converge_to_the_sqp_solution(x0):
    """Repeated RTI steps at a fixed state are SQP iterations: they reach the converged solution."""
    conf = replace(SMALL, qp_tol=1e-7)
    u_sq, _, _ = NMPC(config=replace(conf, solver="sqp")).solve_once(x0)
    rti = NMPC(config=replace(conf, solver="rti", max_iter=1))  # first solve: one iteration too
    rti.reset()
    first = rti.command(0.0, x0).u
    for _ in range(15):
        plan = rti._plan  # warm start from the unshifted plan: same state, no shift
        sol = rti.solver(
            x0=plan.w,
            lam_x0=plan.lam_x,
            lam_g0=plan.lam_g,
            p=x0 / rti.x_scale,
            lbx=rti.lbw,
            ubx=rti.ubw,
            lbg=0,
            ubg=0,
        )
        plan.w, plan.lam_x, plan.lam_g = (np.asarray(sol[k]).ravel() for k in ("x", "lam_x", "lam_g"))
    u_rti = plan.w[N_X : N_X + 8] * rti.u_scale
    scale = np.r_[np.full(4, np.abs(u_sq[:4]).max()), np.full(4, np.abs(u_sq[4:]).max())]
    np.testing.assert_allclose(u_rti / scale, u_sq / scale, atol=1e-3)
    assert np.abs((first - u_sq) / scale).max() > 1e-3  # one iteration alone is not converged


class _NaNController:
    sample_time = 0.01

    def reset(self):
        self.k = 0

    def command(self, t, x):
        self.k += 1
        if self.k == 1:
            return Command(np.zeros(8), True, "ok", 0.0)
        return Command(np.zeros(8), False, "nan in solve", 0.0)  # fallback given


def test_sampled_loop_bridges_then_stops_on_solver_failure(x0):
    f = SampledLoop().run(_NaNController(), x0, SimulationConfig(duration=0.2, dt=1e-3), name="stub")
    assert f.verdict.cause == SOLVER_FAILURE
    assert [x["action"] for x in f.faults] == ["fallback"] * MAX_FALLBACKS + ["stop"]
    assert f.faults[0]["step"] == 1 and f.faults[0]["status"] == "nan in solve"
    assert f.verdict.t_fail == pytest.approx((MAX_FALLBACKS + 1) * 0.01)


def test_infeasible_nmpc_reports_status_and_stops(x0):
    """A propeller-speed bound out of reach in one sample: the first QP is infeasible."""
    lim = AllocationLimits(varpi_min=340.0, w_rate_max=1e4)  # w must jump from 9e4 to 1.16e5
    mpc = NMPC(config=replace(SMALL, solver="rti", limits=lim))
    f = SampledLoop().run(mpc, x0, SimulationConfig(duration=0.1, dt=1e-3), name="nmpc")
    assert f.verdict.cause == SOLVER_FAILURE
    assert f.faults[0]["step"] == 0 and f.faults[0]["action"] == "stop"
    assert "Solve_Succeeded" not in f.faults[0]["status"]
    assert len(f.t) == 1  # nothing was flown on garbage


def test_nmpc_closed_loop_keeps_its_bounds(x0):
    conf = replace(SMALL, solver="rti")
    f = SampledLoop().run(NMPC(config=conf), x0, SimulationConfig(duration=0.4, dt=1e-3), name="nmpc")
    lim = conf.limits
    assert f.verdict.cause in (None, "not_settled")
    assert np.abs(f.alpha_dot).max() <= lim.alpha_rate_max * (1 + 1e-3)
    assert np.abs(f.alpha).max() <= lim.alpha_max + 1e-3
    assert np.abs(f.attitude[-1]).max() < np.abs(f.attitude[0]).max()  # regulating
    assert f.solve_ms.size == 20 and not f.faults


@pytest.mark.slow
def test_authors_fl_rk4_and_cvodes_agree_on_the_outputs(x0):
    cmp = Comparison(criteria=StabilityCriteria(settle_window=0.3))  # a short flight, judged whole
    rk = cmp.fly("oafl", "perturbed", "rk4", 0.3)
    cv = cmp.fly("oafl", "perturbed", "cvodes", 0.3)
    n = min(len(rk.t), len(cv.t))
    np.testing.assert_allclose(rk.attitude[:n], cv.attitude[:n], atol=TOL["rk4_vs_cvodes_attitude"])
    # the tilt angles agree to the stiff transient's resolution only (see docs/overactuated.md)
    assert np.abs(rk.alpha[-1] - cv.alpha[-1]).max() < 2e-2


def test_paper_start_never_tilts_the_authors_fl():
    """Symmetric start: the pinv commands no tilt rate (exactly, in exact-symmetry arithmetic)."""
    f = Comparison(criteria=StabilityCriteria(settle_window=0.05)).fly("oafl", "paper", "rk4", 0.05)
    assert np.abs(f.alpha).max() < 1e-12 and np.abs(f.alpha_dot).max() < 1e-9
    # and the model used is the eight-input one
    assert build_oa_model().plant.size1_in(0) == N_X


def test_cli_compare_json(capsys):
    rc = main(
        [
            "compare",
            "--controllers",
            "gait1",
            "oafl",
            "--starts",
            "perturbed",
            "--integrators",
            "rk4",
            "--duration",
            "2",  # at least the 2 s settling window: compare judges its flights (no --settle-window)
            "--json",
        ]
    )
    assert rc == 0
    data = json.loads(capsys.readouterr().out)
    assert [r["controller"] for r in data["runs"]] == ["gait1", "oafl"]
    for r in data["runs"]:
        keys = ("settling_time", "overshoot", "max_abs_alpha", "max_abs_alpha_dot", "tilt_travel", "verdict")
        assert all(k in r for k in keys)
    assert data["runs"][0]["max_abs_alpha_dot"] == 0.0  # a gait does not tilt


def test_cli_compare_bad_input(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["compare", "--duration", "0"])
    assert exc.value.code == 2
    assert main(["compare", "--horizon", "0", "--controllers", "oafl", "--duration", "0.1"]) == 2


@pytest.mark.parametrize("solver", ["rti_hpipm", "rti_condensed"])
def test_nmpc_refuses_the_rti_classes_solvers_before_building(solver, monkeypatch):
    """NMPC builds ipopt/sqp/rti only: an RTI class's solver is refused, not replaced by sqpmethod."""
    import casadi as ca

    from tiltcas.errors import ParameterError

    def no_nlpsol(*args, **kwargs):
        raise AssertionError("an NLP solver was built")

    monkeypatch.setattr(ca, "nlpsol", no_nlpsol)
    cls = "StructuredRTI" if solver == "rti_hpipm" else "CondensedRTI"
    with pytest.raises(ParameterError, match=rf"solver = '{solver}'.*{cls}"):
        NMPC(config=NMPCConfig(solver=solver))


class _FailsFrom:
    """A controller that gives no command from sample ``k`` on (a stop at that sample)."""

    def __init__(self, inner, k: int) -> None:
        self.inner, self.k, self.sample_time, self.n = inner, k, inner.sample_time, 0

    def reset(self) -> None:
        self.inner.reset()
        self.n = 0

    def command(self, t, x):
        self.n += 1
        if self.n > self.k:
            return Command(None, False, "gone", 0.0)
        return self.inner.command(t, x)


@pytest.mark.parametrize("case", ["settled", "event", "stop"])
def test_batched_monitor_feed_flies_the_sample_by_sample_flight(x0, case):
    """SampledLoop feeds the monitor every FEED_INTERVAL s: the same flight, verdict, solve
    count and faults as feeding it every sample, for a flight that runs to the end, one that
    ends at an event inside a batch (|omega| bound, at a time no batch edge is aimed at) and a
    solver stop with samples pending."""
    from tiltcas.overactuated.allocation import QPFLController
    from tiltcas.overactuated.simulate import FEED_INTERVAL

    crit = {
        "settled": StabilityCriteria(settle_window=0.3),
        "event": StabilityCriteria(settle_window=0.3, omega_max=0.0737),  # |omega| reaches it near 0.12 s
        "stop": StabilityCriteria(settle_window=0.3),
    }[case]
    cfg = SimulationConfig(duration=0.3, dt=1e-4)
    flights = []
    for interval in (0.0, FEED_INTERVAL):
        loop = SampledLoop(criteria=crit)
        loop.feed_interval = interval
        ctrl = QPFLController()
        ctrl = _FailsFrom(ctrl, 77) if case == "stop" else ctrl
        flights.append(loop.run(ctrl, x0, cfg, name="oafl_qp"))
    a, b = flights
    assert FEED_INTERVAL / 1e-3 >= 10  # batches of many samples
    for name in ("t", "attitude", "position", "alpha", "alpha_dot", "varpi_dot", "cond", "states", "inputs"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert (a.verdict.cause, a.verdict.t_fail, a.verdict.stable) == (
        b.verdict.cause,
        b.verdict.t_fail,
        b.verdict.stable,
    )
    assert a.solve_ms.size == b.solve_ms.size == a.solve_cpu_ms.size and a.faults == b.faults
    if case == "event":
        assert a.verdict.cause == "diverged" and 0.0 < a.verdict.t_fail < 0.29
        assert round(a.verdict.t_fail / 1e-3) % 50 not in (0, 49)  # inside a batch
        assert a.solve_ms.size == int(np.floor(a.verdict.t_fail / 1e-3 + 1e-9)) + 1
    elif case == "stop":
        assert a.verdict.cause == SOLVER_FAILURE and a.faults[-1]["step"] == 77
    else:
        assert a.verdict.t_fail is None or a.verdict.cause == "not_settled"
        assert a.solve_ms.size == 300
