"""HPIPM real-time iteration, round-off reruns, RK4 stiffness along a run, compare --json."""

from __future__ import annotations

import json
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from tiltcas.cli import main
from tiltcas.cli.compare import _run_row
from tiltcas.errors import BudgetError, ParameterError
from tiltcas.model.params import SimulationConfig, StabilityCriteria
from tiltcas.overactuated.compare import Comparison, oa_start_state
from tiltcas.overactuated.config import AllocationLimits, NMPCConfig
from tiltcas.overactuated.nmpc import NMPC
from tiltcas.overactuated.nmpc_condensed import CondensedRTI
from tiltcas.overactuated.nmpc_hpipm import StructuredRTI
from tiltcas.overactuated.sensitivity import (
    RK4_REAL_BOUND,
    metric_shift,
    perturb_start,
    rk4_amplification,
    rk4_boundary_radius,
    stiffness_along,
)
from tiltcas.overactuated.simulate import FLLoop, SampledLoop

#: Named tolerances of this file.
TOL = {
    # first input, relative to its largest entry: HPIPM (1e-8 residuals) vs sqpmethod+OSQP at 1e-7
    "hpipm_vs_sqp_u": 1e-4,
    # rad, attitude of the two RTI closed loops (same QP, HPIPM vs OSQP at 1e-4) over 0.2 s
    "hpipm_vs_osqp_attitude": 1e-6,
    # rad, the condensed QP (qpOASES, exact active set) against HPIPM (1e-8 residuals) over 0.2 s
    "condensed_vs_hpipm_attitude": 1e-7,
    # rad, Ipopt (tol 1e-8) vs Gauss-Newton sqpmethod (OSQP 1e-7, tol_pr 1e-6), converged each sample
    "converged_attitude": 1e-6,
    # rad, RTI (one Gauss-Newton step per sample from the shifted plan) against the converged
    # loops over 0.2 s from a 0.2 rad start: the per-sample SQP error accumulates to ~1e-4
    "rti_vs_converged_attitude": 5e-4,
}

SMALL = NMPCConfig(horizon=6, sample_time=0.02, max_iter=60)


def whole(duration: float) -> StabilityCriteria:
    """Criteria judging a short test flight over all of it (the 2 s window would refuse it)."""
    return StabilityCriteria(settle_window=duration)


@pytest.fixture(scope="module")
def x0():
    return oa_start_state("perturbed")


def test_rk4_stability_boundary_closed_forms():
    # real axis: the real root of 1 + z + z^2/2 + z^3/6 + z^4/24 = -1 ... i.e. |R| = 1 at z = -2.7853
    assert RK4_REAL_BOUND == pytest.approx(2.785293563405282, rel=1e-12)
    assert rk4_amplification(-RK4_REAL_BOUND) == pytest.approx(1.0, abs=1e-12)
    # imaginary axis: |R(iy)|^2 = 1 - y^6/72 + y^8/576 = 1 at y = 2 sqrt(2)
    assert rk4_boundary_radius(np.pi / 2 + 1e-15) == pytest.approx(2 * np.sqrt(2), rel=1e-9)
    for theta in (0.6 * np.pi, 0.75 * np.pi, 0.9 * np.pi):
        rho = rk4_boundary_radius(theta)
        e = np.exp(1j * theta)
        assert rk4_amplification(rho * e) == pytest.approx(1.0, abs=1e-10)
        assert rk4_amplification(0.99 * rho * e) < 1.0 < rk4_amplification(1.01 * rho * e)


def test_stiffness_along_flags_a_step_outside_the_region():
    h = 1e-3
    t = np.array([0.0, 1.0])
    inside = np.array([np.diag([-2000.0, -1.0, 5.0]), np.diag([-100.0, -1.0, 5.0])])
    rep = stiffness_along(inside, t, h)
    assert rep.fixed_step_trusted and rep.max_abs_h_lambda == pytest.approx(2.0)
    assert rep.t_max_abs_h_lambda == 0.0 and rep.rk4_bound == pytest.approx(RK4_REAL_BOUND)
    assert rep.max_abs_h_lambda_growing == pytest.approx(5e-3)  # the growing mode is not judged
    outside = inside.copy()
    outside[1, 0, 0] = -3000.0  # later in the run, not at t = 0
    rep = stiffness_along(outside, t, h)
    assert not rep.fixed_step_trusted and rep.t_max_amplification == 1.0
    assert rep.max_amplification == pytest.approx(rk4_amplification(-3.0))


def test_stiffness_time_of_a_near_tie_is_the_first_sample_within_round_off():
    """Amplifications that differ by less than 1e-9 (round-off of |R|) are a tie: the time
    reported is the first such sample, not the one that happens to round highest."""
    t = np.array([0.0, 0.01, 0.02])
    h = 0.01
    # slow real modes well above the round-off floor (1e3 eps ||J|| ~ 1e-12): |R| = 1 - 2e-10,
    # 1 - 1e-10, 1 - 1.5e-10 at the three samples; a plain argmax would say t = 0.01
    jac = np.array([np.diag([-5.0, e]) for e in (-2e-8, -1e-8, -1.5e-8)])
    amp = [float(rk4_amplification(h * e)) for e in (-2e-8, -1e-8, -1.5e-8)]
    assert int(np.argmax(amp)) == 1 and max(amp) - amp[0] < 1e-9  # the case this test is about
    rep = stiffness_along(jac, t, h)
    assert rep.max_amplification == pytest.approx(max(amp), abs=1e-15)
    assert rep.t_max_amplification == 0.0 and rep.fixed_step_trusted
    far = jac.copy()
    far[2, 0, 0] = -2.8e2  # h lambda = -2.8, just outside RK4's region: |R| = 1.022 at t = 0.02
    rep = stiffness_along(far, t, h)
    assert rep.t_max_amplification == 0.02 and not rep.fixed_step_trusted  # a real maximum wins
    assert rep.max_amplification == pytest.approx(float(rk4_amplification(-2.8)), rel=1e-12)


def test_marginal_modes_are_judged_the_same_whatever_sign_rounding_gives_them():
    """An oscillation whose real part is +-1e-18 (rounding) is marginal: judged by RK4's bound on
    the imaginary axis, 2 sqrt(2), whichever sign LAPACK returns on this CPU."""
    assert rk4_boundary_radius(np.pi / 2) == pytest.approx(2.0 * np.sqrt(2.0), rel=1e-12)
    assert rk4_boundary_radius(-np.pi / 2) == pytest.approx(2.0 * np.sqrt(2.0), rel=1e-12)
    t, h, w = np.array([0.0]), 0.01, 50.0
    reports = []
    for re in (1e-18, -1e-18, 0.0):
        jac = np.array([[[re, w, 0.0], [-w, re, 0.0], [0.0, 0.0, -3.0]]])
        reports.append(stiffness_along(jac, t, h).to_dict())
    assert reports[0] == reports[1] == reports[2]
    r = reports[0]
    assert tuple(r["lambda_max"]) == (0.0, pytest.approx(w, rel=1e-12))
    assert r["max_abs_h_lambda_growing"] == 0.0
    assert r["rk4_bound"] == pytest.approx(2.0 * np.sqrt(2.0), rel=1e-12)
    assert r["max_abs_h_lambda"] == pytest.approx(h * w, rel=1e-12)
    assert r["max_amplification"] == pytest.approx(float(rk4_amplification(1j * h * w)), rel=1e-12)


def test_perturbed_start_is_seeded_and_relative(x0):
    a, b = perturb_start(x0, 7), perturb_start(x0, 7)
    np.testing.assert_array_equal(a, b)
    d = np.abs(a - x0) / np.maximum(np.abs(x0), 1.0)
    assert 0 < d.max() < 1e-11 and np.count_nonzero(d) == x0.size  # every state moved
    assert not np.array_equal(perturb_start(x0, 8), a)


def test_hpipm_first_solve_is_the_converged_sqp_solution(x0):
    u_sq, st, _ = NMPC(config=replace(SMALL, solver="sqp", qp_tol=1e-7)).solve_once(x0)
    u_hp, st_hp, traj = StructuredRTI(config=SMALL, compiled=False).solve_once(x0)
    assert st == "Solve_Succeeded" and st_hp == "Solve_Succeeded"
    scale = np.r_[np.full(4, np.abs(u_sq[:4]).max()), np.full(4, np.abs(u_sq[4:]).max())]
    np.testing.assert_allclose(u_hp / scale, u_sq / scale, atol=TOL["hpipm_vs_sqp_u"])
    np.testing.assert_allclose(traj[0], x0, rtol=1e-9, atol=1e-9)


def test_hpipm_one_call_step_is_the_separate_calls_and_reads_the_status(x0):
    rti = StructuredRTI(config=SMALL, compiled=False)
    xs = x0 / rti.x_scale
    w = rti._guess(xs)
    out = rti._step(w, xs)
    w_sep, step_sep, status = rti.rti_step(w, xs)  # QP data, HPIPM and residual called one by one
    np.testing.assert_allclose(np.asarray(out[0]).ravel(), w_sep, rtol=0, atol=1e-13)
    assert float(out[1]) == pytest.approx(step_sep, rel=1e-12)
    assert float(out[2]) == pytest.approx(float(rti._resid(w_sep, xs)), rel=1e-12, abs=1e-15)
    assert rti._qp_status(rti._step_qp.stats(rti._step_mem)) == status == "Solve_Succeeded"
    # an infeasible first QP: HPIPM's failure is read from the one-call step's memory
    lim = AllocationLimits(varpi_min=340.0, w_rate_max=1e4)
    bad = StructuredRTI(config=replace(SMALL, limits=lim), compiled=False)
    cmd = bad.command(0.0, x0)
    assert not cmd.ok and cmd.u is None and cmd.status.startswith("failed: HPIPM status")


@pytest.fixture(scope="module")
def four_loops(x0):
    """The same OCP flown 0.2 s (10 samples) by the five NMPC solvers, one build each."""
    cfg = SimulationConfig(duration=0.2, dt=1e-3)
    ctrls = {
        "ipopt": NMPC(config=replace(SMALL, solver="ipopt")),
        "sqp": NMPC(config=replace(SMALL, solver="sqp", qp_tol=1e-7)),
        "rti": NMPC(config=replace(SMALL, solver="rti")),
        "rti_hpipm": StructuredRTI(config=SMALL, compiled=False),
        "rti_condensed": CondensedRTI(config=SMALL, compiled=False),
    }
    return {name: SampledLoop().run(c, x0, cfg, name=name) for name, c in ctrls.items()}


def test_ipopt_sqp_rti_and_hpipm_fly_the_same_closed_loop(four_loops):
    """Every variant of the NMPC flies the same closed loop, to the accuracy of its solver."""
    f = four_loops
    for flight in f.values():
        assert not flight.faults and len(flight.t) == len(f["ipopt"].t)

    def dev(a, b):
        return float(np.abs(f[a].attitude - f[b].attitude).max())

    assert dev("ipopt", "sqp") < TOL["converged_attitude"]  # two solvers of one NLP
    assert dev("rti_hpipm", "rti") < TOL["hpipm_vs_osqp_attitude"]  # one QP, two QP solvers
    assert dev("rti_condensed", "rti_hpipm") < TOL["condensed_vs_hpipm_attitude"]  # one QP, condensed
    assert dev("rti", "sqp") < TOL["rti_vs_converged_attitude"]
    assert dev("rti_hpipm", "ipopt") < TOL["rti_vs_converged_attitude"]
    # the RTI loops are one Gauss-Newton step per sample, not the converged solution
    assert dev("rti", "sqp") > 10 * TOL["converged_attitude"]
    assert np.abs(f["ipopt"].attitude[-1]).max() < np.abs(f["ipopt"].attitude[0]).max()  # regulating


def test_compare_json_sensitivity_stiffness_and_progress(capsys):
    # at least the 2 s settling window: compare judges its flights (and has no --settle-window)
    args = ["compare", "--controllers", "gait1", "oafl", "--starts", "perturbed", "--duration", "2"]
    assert main([*args, "--json"]) == 0
    out = capsys.readouterr()
    data = json.loads(out.out)
    assert "compare" in out.err  # the tqdm bar is on stderr
    runs = {(r["controller"], r["integrator"]): r for r in data["runs"]}
    for r in runs.values():
        assert r["faults"] == [] and r["sensitivity"]["perturbation"] == 1e-12
        assert set(r["sensitivity"]["shift"]) >= {"max_abs_alpha_dot", "overshoot", "verdict_changed"}
    assert "stiffness" not in runs[("oafl", "cvodes")]
    # the gait FL at 1e-2 s is inside RK4's region; the pinv loop at 1e-4 s is not (|lambda| ~ 1e12)
    assert runs[("gait1", "rk4")]["fixed_step_trusted"] is True
    st = runs[("oafl", "rk4")]["stiffness"]
    assert runs[("oafl", "rk4")]["fixed_step_trusted"] is False
    ev = FLLoop().eigenvalues(oa_start_state("perturbed"))  # independent evaluation at t = 0
    assert st["max_abs_h_lambda"] >= 1e-4 * np.abs(ev[ev.real < 0]).max() * (1 - 1e-9)
    assert main([*args, "--no-sensitivity", "--no-progress", "--json"]) == 0
    out = capsys.readouterr()
    assert out.err == "" and all("sensitivity" not in r for r in json.loads(out.out)["runs"])


def test_compare_json_lists_each_failure():
    lim = AllocationLimits(varpi_min=340.0, w_rate_max=1e4)  # unreachable at the first sample
    runs = Comparison(criteria=whole(0.1), nmpc_config=replace(SMALL, limits=lim))
    runs = runs.run(["nmpc"], ["perturbed"], ["rk4"], 0.1)
    row = _run_row(runs[0], SMALL.horizon)
    assert row["nmpc_solver"] == "rti_condensed"  # nmpc: the fastest RTI at this horizon
    assert set(row["solve_cpu_ms"]) == set(row["solve_ms"]) == {"first"}  # one solve, then the stop
    assert row["n_faults"] == 1 and len(row["faults"]) == 1
    f = row["faults"][0]
    assert f["step"] == 0 and f["t"] == 0.0 and f["action"] == "stop" and "Solve_Succeeded" not in f["status"]


def test_metric_shift_is_zero_for_the_same_flight():
    runs = Comparison(criteria=whole(0.05)).run(["gait1"], ["perturbed"], ["rk4"], 0.05)
    sh = metric_shift(runs[0].metrics, runs[0].metrics)
    assert sh["max_abs_alpha_dot"] == 0.0 and sh["overshoot"]["phi"] == 0.0 and not sh["verdict_changed"]


WEIGHTS = {
    "q_position": (1.0, -1.0, 1.0),
    "q_velocity": (-1.0, 1.0, 1.0),
    "q_attitude": (1.0, 1.0, -0.5),
    "q_rate": (1.0, -1.0, 1.0),
    "q_thrust": -1.0,
    "q_alpha": -2.0,
    "r_w_rate": -0.1,
    "r_alpha_rate": -1e-9,
    "terminal_factor": -3.0,
}


@pytest.mark.parametrize("name", list(WEIGHTS))
def test_negative_weight_is_refused_by_name(name):
    with pytest.raises(ParameterError, match=name):
        NMPCConfig(**{name: WEIGHTS[name]})


def test_bad_horizon_sample_time_and_weights_fail_before_building(capsys, monkeypatch):
    for bad in (0, -3, 2.5):
        with pytest.raises(ParameterError, match="horizon"):
            NMPCConfig(horizon=bad)
    for bad in (0.0, -0.02, np.nan):
        with pytest.raises(ParameterError, match="sample_time"):
            NMPCConfig(sample_time=bad)

    def no_build(self):  # the refusal must come before any solver is built
        raise AssertionError("built")

    monkeypatch.setattr(NMPC, "_build", no_build)
    monkeypatch.setattr(StructuredRTI, "_build", no_build)
    with pytest.raises(BudgetError, match="horizon 100000"):
        NMPC(config=NMPCConfig(horizon=100_000))
    with pytest.raises(BudgetError, match="horizon 100000"):
        StructuredRTI(config=NMPCConfig(horizon=100_000))
    with pytest.raises(ParameterError, match="sample_time"):  # Python API: longer than the flight
        Comparison().run(["nmpc"], ["perturbed"], ["rk4"], 0.01)
    monkeypatch.undo()
    held = SimpleNamespace(sample_time=0.02, reset=lambda: None)  # never asked for a command
    with pytest.raises(ParameterError, match="at most the flight time"):
        SampledLoop().run(held, oa_start_state("perturbed"), SimulationConfig(duration=0.01, dt=1e-3))
    base = ["compare", "--controllers", "nmpc", "--duration", "0.01", "--no-progress"]
    assert main([*base, "--sample-time", "0.02"]) == 2  # longer than the flight
    assert "sample-time" in capsys.readouterr().err
    assert main([*base, "--sample-time", "0.00015"]) == 2  # not a multiple of the plant step
    assert main([*base, "--horizon", "100000"]) == 2  # the memory estimate (tiltcas.budget)


def test_fig27_claim_states_the_roundoff_numbers():
    from tiltcas.experiments.overactuated_claims import CLAIMS, OAContext

    runs = Comparison(criteria=whole(0.05)).run(
        ["oafl"], ["perturbed"], ["rk4", "cvodes"], 0.05, sensitivity=True
    )
    (claim,) = CLAIMS.evaluate(OAContext(runs, 0.05), only=["tilt_over_rapid"])
    text = " ".join([claim.ours, *(c.ours for c in claim.configurations)])
    rk = runs[0]
    assert f"{rk.stiffness.max_abs_h_lambda:.3g}" in text
    assert f"{rk.sensitivity['shift']['max_abs_alpha_dot']:.3g} rad/s" in text
    # the pinv loop at 1e-4 s is outside RK4's region at the start: the claim says so
    assert not rk.stiffness.fixed_step_trusted and "outside RK4's stability region" in text


def test_reruns_in_a_worker_process_are_the_serial_reruns():
    """workers=2 flies the perturbed reruns in a spawned process: the same numbers as serially.

    On a real vehicle (rigid plant, motor limits), so the worker's pickled comparison must
    carry the vehicle: a worker flying the paper's plant would give other numbers.
    """
    from tiltcas.flight.vehicles import ActuatorLimits, PlantOptions, VehicleSpec

    spec = VehicleSpec(plant=PlantOptions("rigid", 0.0, ActuatorLimits((50.0, 2000.0), None)))
    args = (["gait1", "oafl"], ["perturbed"], ["rk4"], 0.05)
    serial = Comparison(spec=spec, criteria=whole(0.05)).run(*args, sensitivity=True)
    parallel = Comparison(spec=spec, criteria=whole(0.05)).run(*args, sensitivity=True, workers=2)
    paper = Comparison(criteria=whole(0.05)).run(["oafl"], ["perturbed"], ["rk4"], 0.05)
    assert not np.array_equal(paper[0].flight.attitude, serial[1].flight.attitude)
    assert [r.controller for r in parallel] == ["gait1", "oafl"]
    for a, b in zip(serial, parallel, strict=True):
        np.testing.assert_array_equal(a.flight.attitude, b.flight.attitude)
        assert a.sensitivity == b.sensitivity and a.sensitivity["max_attitude_deviation"] > 0
        assert a.stiffness.to_dict() == b.stiffness.to_dict()
    with pytest.raises(ParameterError):
        Comparison(criteria=whole(0.05)).run(*args, sensitivity=True, workers=0)
    assert main(["compare", "--controllers", "oafl", "--duration", "0.05", "--rerun-workers", "-1"]) == 2


def test_peak_of_samples_that_are_all_nan_is_nan_without_a_warning():
    import warnings

    from tiltcas.overactuated.metrics import _peak

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # NumPy's "All-NaN slice" would raise here
        assert np.isnan(_peak(np.full((1, 4), np.nan)))
        assert _peak(np.array([[np.nan, -3.0], [2.0, np.nan]])) == 3.0


def test_rerun_workers_auto_takes_one_worker_only_where_it_pays():
    from tiltcas.cli.compare import AUTO_RERUN_SECONDS, rerun_workers

    long = 28 * 6.0  # the default comparison: 28 runs of the authors' 6 s
    assert rerun_workers("auto", 28, long, cores=2) == 1
    assert rerun_workers("auto", 28, long, cores=1) == 0  # no second core to fly them on
    assert rerun_workers("auto", 0, long, cores=8) == 0  # --no-sensitivity: nothing to rerun
    assert rerun_workers("auto", 4, 0.9 * AUTO_RERUN_SECONDS, cores=8) == 0  # a smoke run
    assert rerun_workers(3, 28, long, cores=1) == 3  # a number is taken as given
    with pytest.raises(SystemExit):
        main(["compare", "--controllers", "oafl", "--rerun-workers", "two"])


def test_a_rerun_worker_builds_the_plan_before_its_first_task(monkeypatch):
    """The worker's initializer builds every controller of the plan (the parent waits for it
    before the first timed flight, so no build overlaps a flight: docs/overactuated.md)."""
    import tiltcas.overactuated.compare as cmp
    import tiltcas.processes

    monkeypatch.setattr(tiltcas.processes, "die_with_parent", lambda parent: None)
    monkeypatch.setattr(cmp, "_WORKER_COMPARISON", None)
    assert cmp._worker_ready() is False
    comp = Comparison(criteria=whole(0.05))
    cmp._init_rerun_worker(0, comp, ("gait1", "oafl", "oafl_attalt"))
    assert cmp._worker_ready() is True and cmp._WORKER_COMPARISON is comp
    assert set(comp._cache) == {"gait", "fl_position_attitude", "fl_attitude_altitude"}
