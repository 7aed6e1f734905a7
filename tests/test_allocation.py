"""The cbf-qp allocation: exactness, solver agreement with a KKT check, bad input, flights."""

import json

import numpy as np
import pytest

from tiltcas.allocation.cbf_qp import (
    CasadiAllocator,
    CbfLimits,
    CvxpyReference,
    OsqpAllocator,
    cbf_bounds,
    cbf_qp_function,
    qp_matrices,
)
from tiltcas.allocation.export import random_instances
from tiltcas.errors import ParameterError
from tiltcas.model.params import GAIT_1, GAIT_2, REQUIRED_SIGNS, SimulationConfig

#: Tolerances: solver agreement (relative to the box scale) and the KKT check.
TOL = {"agree": 1e-5, "kkt_grad": 1e-5, "kkt_bound": 1e-7, "exact": 1e-9}
#: Bounds of the random instances: infeasible when s varpi < 70 or > 530 rad/s.
LIMITS = CbfLimits(varpi_min=100.0, varpi_max=500.0, u_max=300.0, gamma=10.0)


@pytest.fixture(scope="module")
def cbf_simulator():
    from tiltcas.allocation.flight import CbfSimulator

    return CbfSimulator()


def _instances(n: int, seed: int):
    d = random_instances(n, seed)
    return d["delta"], d["rhs"], d["u_fl"], d["varpi"]


def _kkt(u, delta, rhs, lo, hi, limits):
    """Check the KKT conditions of the stage-2 QP at u (a box QP: bounds and signs of the gradient)."""
    h, g = qp_matrices(delta, rhs, limits)
    grad = h @ u + g
    scale = 1.0 + np.maximum(np.abs(lo), np.abs(hi))
    gscale = 1.0 + np.abs(h).sum(axis=1) * np.abs(u).max() + np.abs(g)
    assert np.all(u >= lo - TOL["kkt_bound"] * scale) and np.all(u <= hi + TOL["kkt_bound"] * scale)
    at_lo = np.abs(u - lo) <= 1e-6 * scale
    at_hi = np.abs(u - hi) <= 1e-6 * scale
    free = ~at_lo & ~at_hi
    r = grad / gscale
    # Stationarity with multipliers of the right sign: free components have zero gradient,
    # at a lower bound the gradient points inwards (>= 0), at an upper bound (<= 0).
    assert np.all(np.abs(r[free]) <= TOL["kkt_grad"]), r
    assert np.all(r[at_lo & ~at_hi] >= -TOL["kkt_grad"]), r
    assert np.all(r[at_hi & ~at_lo] <= TOL["kkt_grad"]), r


def test_exact_fl_when_no_bound_is_active():
    """Wide bounds: the allocation returns today's law to 1e-9 (bit for bit when U_fl is passed)."""
    delta, rhs, u_law, varpi = _instances(200, 3)
    wide = CbfLimits(varpi_min=1.0, varpi_max=1e5, u_max=1e9, gamma=1e4)
    fns = (cbf_qp_function(), cbf_qp_function("pdas"))  # the SX flights', the compiled flights' and C's
    osqp_alloc = OsqpAllocator(wide)
    for i in range(200):
        for fn in fns:
            u, flags = fn(u_law[i], delta[i], rhs[i], np.abs(varpi[i]) * REQUIRED_SIGNS, wide.vector())
            assert np.array_equal(np.asarray(u).ravel(), u_law[i])
            assert int(np.asarray(flags)[12, 0]) == 0  # status "exact"
        sol = osqp_alloc.allocate(delta[i], rhs[i], np.abs(varpi[i]) * REQUIRED_SIGNS)
        assert sol.status == "exact"
        np.testing.assert_allclose(sol.u, u_law[i], rtol=TOL["exact"], atol=TOL["exact"])


def test_eps_would_bias_a_one_stage_filter():
    """Why two stages: the ridge minimiser with eps > 0 is not the exact FL (the bias is real)."""
    delta, rhs, u_law, _ = _instances(20, 4)
    lim = CbfLimits(eps=1e-2)
    h, g = qp_matrices(delta[0], rhs[0], lim)
    ridge = np.linalg.solve(h, -g)
    assert np.max(np.abs(ridge - u_law[0])) > 1e-6 * np.max(np.abs(u_law[0]))


def test_solvers_agree_and_pass_kkt_on_random_instances():
    """cvxpy (Clarabel), OSQP, DAQP, the enumeration and PDAS on 240 instances, infeasible ones included."""
    n = 240
    delta, rhs, u_law, varpi = _instances(n, 11)
    ref, paths = CvxpyReference(LIMITS), (OsqpAllocator(LIMITS), CasadiAllocator(LIMITS, "daqp"))
    paths += (CasadiAllocator(LIMITS),)  # the SX enumeration, the SX flight's path
    paths += (CasadiAllocator(LIMITS, "pdas"),)  # PDAS + enumeration fallback: the compiled flights and C
    assert ref.problem.is_dpp()
    counts = {"exact": 0, "solved": 0, "infeasible": 0}
    for i in range(n):
        sols = [s.allocate(delta[i], rhs[i], varpi[i], u_law[i]) for s in (ref, *paths)]
        statuses = {s.status for s in sols}
        assert len(statuses) == 1, (i, [s.status for s in sols])
        status = sols[0].status
        counts[status] += 1
        lo, hi = cbf_bounds(varpi[i], LIMITS)
        if status == "infeasible":
            assert np.any(lo > hi)
            assert all(np.all(np.isnan(s.u)) for s in sols)
            continue
        scale = 1.0 + np.maximum(np.abs(lo), np.abs(hi))
        for s in sols[1:]:
            assert np.all(np.abs(s.u - sols[0].u) <= TOL["agree"] * scale), (i, s.u, sols[0].u)
        for s in sols:
            if status == "exact":
                np.testing.assert_allclose(delta[i] @ s.u, rhs[i], rtol=1e-9, atol=1e-9)
            else:
                _kkt(s.u, delta[i], rhs[i], lo, hi, LIMITS)
    # The instance set exercises every branch.
    assert counts["infeasible"] >= 20 and counts["solved"] >= 50 and counts["exact"] >= 20, counts


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"varpi_min": 500.0, "varpi_max": 400.0}, "varpi_max"),
        ({"varpi_min": 400.0, "varpi_max": 400.0}, "varpi_max"),
        ({"varpi_min": 0.0}, "varpi_min"),
        ({"u_max": 0.0}, "u_max"),
        ({"u_max": -5.0}, "u_max"),
        ({"gamma": 0.0}, "gamma"),
        ({"gamma": float("nan")}, "gamma"),
        ({"eps": -1.0}, "eps"),
        ({"weights": (1.0, 1.0, 0.0, 1.0)}, "weights"),
    ],
)
def test_bad_limits_name_the_field(kwargs, field):
    with pytest.raises(ParameterError) as exc:
        CbfLimits(**kwargs)
    assert exc.value.field == field


def test_start_outside_the_bounds_is_refused_before_the_flight():
    from tiltcas.allocation.flight import CbfSimulator

    cs = CbfSimulator()
    with pytest.raises(ParameterError, match="start varpi1"):
        cs.run(GAIT_1, CbfLimits(varpi_min=350.0, varpi_max=1000.0))  # the paper starts at 300 rad/s
    with pytest.raises(ParameterError, match="rk4"):
        cs.run(GAIT_1, CbfLimits(), config=SimulationConfig(duration=1.0, integrator="cvodes"))


def test_flight_with_inactive_bounds_is_the_exact_fl_flight(cbf_simulator):
    sim = cbf_simulator.sim
    cfg = SimulationConfig(duration=2.0)
    exact = sim.run(GAIT_1, config=cfg)
    wide = CbfLimits(varpi_min=1.0, varpi_max=1e5, u_max=1e9, gamma=1e4)
    flight = cbf_simulator.run(GAIT_1, wide, config=cfg)
    np.testing.assert_allclose(flight.result.x, exact.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(flight.result.u, exact.u, rtol=0, atol=1e-9)
    assert flight.result.verdict == exact.verdict
    assert flight.allocation.qp_steps == 0 and flight.allocation.failures == []


def test_gait2_bounds_hold_and_are_reported(cbf_simulator):
    """Gait 2's exact FL drives a propeller through zero; the filter keeps s varpi >= varpi_min."""
    cfg = SimulationConfig(duration=6.0)
    exact = cbf_simulator.sim.run(GAIT_2, config=cfg)
    assert exact.verdict.cause in ("propeller_zero", "sign_change")
    lim = CbfLimits()
    flight = cbf_simulator.run(GAIT_2, lim, config=cfg)
    w = flight.result.varpi * np.asarray(REQUIRED_SIGNS)
    # Bounds hold at every recorded sample up to the discretisation of the barrier.
    assert w.min() >= lim.varpi_min - 1.0
    rep = flight.allocation
    assert rep.qp_steps > 0 and sum(rep.active_steps.values()) > 0
    assert rep.max_varpi_violation == pytest.approx(
        max(0.0, lim.varpi_min - w.min(), w.max() - lim.varpi_max)
    )
    json.dumps(flight.to_dict())


def test_an_infeasible_qp_ends_the_flight_and_keeps_the_samples(cbf_simulator):
    """gamma dt = 20 makes the sampled barrier overshoot until the box is empty."""
    lim = CbfLimits(varpi_min=290.0, varpi_max=310.0, u_max=50.0, gamma=2000.0)
    cfg = SimulationConfig(duration=3.0)
    flight = cbf_simulator.run(GAIT_1, lim, config=cfg)
    v = flight.result.verdict
    assert v.cause == "allocation_failure"
    fail = flight.allocation.failures
    assert len(fail) == 1 and fail[0]["status"] in ("infeasible", "failure at a later RK4 stage")
    assert fail[0]["t"] == pytest.approx(v.t_fail)
    # Every step before the failure is recorded, and nothing after it.
    assert len(flight.result.t) == fail[0]["step"]
    assert flight.result.t[-1] == pytest.approx(v.t_fail - cfg.dt)
    assert np.all(np.isfinite(flight.result.x))
    # The kept samples are the flight's own: a flight of the same bounds that ends before
    # the failed step (independent run, no failure in it) has the same samples.
    step = fail[0]["step"]
    short = cbf_simulator.run(GAIT_1, lim, config=SimulationConfig(duration=(step - 1) * cfg.dt))
    np.testing.assert_array_equal(short.result.x[:step], flight.result.x)
    np.testing.assert_array_equal(short.result.u[:step], flight.result.u)


def test_cli_simulate_cbf_qp_json_and_bad_input(capsys):
    from tiltcas.cli import main

    args = ["simulate", "--gait", *map(str, GAIT_2), "--duration", "1", "--settle-window", "1"]
    args += ["--backend", "sx", "--json"]
    assert main([*args, "--allocation", "cbf-qp", "--u-max", "5000", "--cbf-gamma", "20"]) == 0
    out = json.loads(capsys.readouterr().out)
    block = out["allocation"]
    assert block["allocation"] == "cbf-qp" and block["limits"]["u_max"] == 5000.0
    assert block["limits"]["gamma"] == 20.0 and block["steps"] == 100 and block["failures"] == []
    assert set(block["solve_time"]) >= {"median", "p95", "max"}
    assert main(args) == 0 and "allocation" not in json.loads(capsys.readouterr().out)
    for bad in (["--varpi-bounds", "400", "300"], ["--u-max", "0"], ["--cbf-gamma", "-1"]):
        assert main([*args, "--allocation", "cbf-qp", *bad]) == 2
        err = capsys.readouterr().err
        assert "is not allowed" in err and "Traceback" not in err


@pytest.mark.compiler
def test_exported_c_matches_python(tmp_path):
    """`make test` of the exported allocation: C against the Python Function on 200 instances."""
    import os
    import shutil
    import subprocess

    from tiltcas.allocation.export import export_allocation

    if shutil.which("cc") is None or shutil.which("make") is None:
        pytest.skip("needs cc and make")
    exp = export_allocation(tmp_path / "cbf_qp", n_tests=200)
    assert exp.n_tests == 200 and min(exp.statuses[k] for k in ("exact", "solved", "infeasible")) >= 10
    env = dict(os.environ, CFLAGS="-O1 -std=c99")  # the Makefile's CFLAGS ?= -O3; -O1 compiles faster
    run = subprocess.run(
        ["make", "-s", "-C", str(exp.directory), "test"], capture_output=True, text=True, env=env
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "PASSED" in run.stdout and "200 instances" in run.stdout
    from tiltcas.errors import ExportError

    with pytest.raises(ExportError, match="not empty"):
        (tmp_path / "other").mkdir()
        (tmp_path / "other" / "x.txt").write_text("keep")
        export_allocation(tmp_path / "other")


@pytest.fixture(scope="module")
def law_cbf_simulators():
    from tiltcas.allocation.flight import CbfSimulator
    from tiltcas.flight.simulator import Simulator
    from tiltcas.model.laws import ControlLaw

    return {name: CbfSimulator(Simulator(law=ControlLaw(name))) for name in ("integral", "indi")}


@pytest.mark.parametrize("name", ["integral", "indi"])
def test_robust_law_with_inactive_bounds_is_the_law_s_own_flight(law_cbf_simulators, name):
    """Stage 1 is the law's own command: with no bound active the flight is the Simulator's."""
    from tiltcas.model.laws import default_gains

    cs = law_cbf_simulators[name]
    gains = default_gains(name)[0]
    cfg = SimulationConfig(duration=2.0)
    exact = cs.sim.run(GAIT_1, gains, config=cfg)
    wide = CbfLimits(varpi_min=1.0, varpi_max=1e5, u_max=1e9, gamma=1e4)
    flight = cs.run(GAIT_1, wide, gains, config=cfg)
    np.testing.assert_allclose(flight.result.x, exact.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(flight.result.u, exact.u, rtol=0, atol=1e-9)
    assert flight.allocation.qp_steps == 0
    assert flight.to_dict()["law"]["name"] == name


def test_integral_law_stops_integrating_while_the_filter_binds(law_cbf_simulators):
    """Conditional integration: the integrators' rates are e when U = U_fl, zero when the QP changed U."""
    cs = law_cbf_simulators["integral"]
    post = cs._post
    rng = np.random.default_rng(3)
    x = np.concatenate([closed_state_of(GAIT_1), rng.normal(0, 0.1, 4)])
    u_fl = rng.normal(0, 10, 4)
    e = rng.normal(0, 0.1, 4)
    free = np.asarray(post(x, GAIT_1, u_fl, u_fl, e)).ravel()
    held = np.asarray(post(x, GAIT_1, u_fl + np.array([0, 0, 1e-3, 0]), u_fl, e)).ravel()
    np.testing.assert_array_equal(free[-4:], e)
    np.testing.assert_array_equal(held[-4:], np.zeros(4))
    # The plant part is the plant's under the applied U in both.
    assert not np.array_equal(free[:-4], held[:-4])


def test_robust_laws_fly_gaits_1_and_2_under_a_binding_rate_bound(cbf_simulator, law_cbf_simulators):
    """|U_i| <= 80 rad/s^2 binds in the first seconds of both gaits; both new laws still settle.

    Under the paper law with its gains (3, 3, 1) neither gait is stable at this bound.
    """
    from tiltcas.model.laws import default_gains

    cfg = SimulationConfig(duration=20.0)
    lim = CbfLimits(u_max=80.0)
    for gait in (GAIT_1, GAIT_2):
        assert not cbf_simulator.run(gait, lim, config=cfg).result.verdict.stable
    for name, cs in law_cbf_simulators.items():
        for gait in (GAIT_1, GAIT_2):
            flight = cs.run(gait, lim, default_gains(name)[0], config=cfg)
            assert flight.result.verdict.stable, (name, gait, flight.result.verdict)
            assert flight.allocation.qp_steps > 0
            assert flight.allocation.failures == []
            assert np.abs(flight.result.u).max() <= lim.u_max * (1 + 1e-9)


def closed_state_of(gait):
    from tiltcas.flight.simulator import closed_loop_state, initial_state
    from tiltcas.model.params import Vehicle

    return closed_loop_state(np.asarray([initial_state("paper", gait, Vehicle())]))[0]
