"""The eight-input controllers with a time-varying reference (issue 15 item 5), and the stage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltcas.model.params import REQUIRED_SIGNS, Vehicle
from tiltcas.overactuated.allocation import QPFLController
from tiltcas.overactuated.config import NMPCConfig
from tiltcas.overactuated.model import oa_state
from tiltcas.overactuated.nmpc import NMPC
from tiltcas.overactuated.tracking import TrackingCondensedRTI, TrackingNMPC, TrackingQPFL
from tiltcas.track.reference import circle, step


def _state(seed: int = 2) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = Vehicle()
    x = np.array(oa_state(tuple(s * v.hover_speed() * 1.02 for s in REQUIRED_SIGNS)), float)
    x[0:6] += rng.normal(size=6) * 0.1
    x[15:18] = rng.normal(size=3) * 0.2
    x[22:26] = rng.normal(size=4) * 0.05
    return x


def test_qp_reference_is_a_shift_of_the_regulator():
    """The plant is translation invariant: tracking p_r = c at x is regulating at x - c (compare's QP FL)."""
    c = np.array([0.7, -0.4, 0.3])
    x = _state()
    shifted = x.copy()
    shifted[0:3] -= c
    u_track = TrackingQPFL(step(*c)).command(0.4, x)
    u_reg = QPFLController().command(0.0, shifted)
    assert u_track.ok and u_reg.ok
    np.testing.assert_allclose(u_track.u, u_reg.u, rtol=1e-7, atol=1e-7)
    # a moving reference enters through p_r and its derivatives: v of the law changes with t
    tr = TrackingQPFL(circle(1.0, 10.0))
    d1, r1 = (np.asarray(a) for a in tr._terms_t(0.0, x))
    d2, r2 = (np.asarray(a) for a in tr._terms_t(2.5, x))
    np.testing.assert_array_equal(d1, d2)
    assert np.abs(r1 - r2).max() > 1.0


def test_nmpc_reference_over_the_horizon():
    """A constant reference is the shifted regulator (to solver tolerance); a moving one differs."""
    conf = NMPCConfig(solver="sqp", horizon=3)
    c = np.array([0.3, -0.2, 0.1])
    x = _state(4)
    shifted = x.copy()
    shifted[0:3] -= c
    u_track, st1, xs1 = TrackingNMPC(step(*c), config=conf).solve_once(x, t=1.0)
    u_reg, st2, xs2 = NMPC(config=conf).solve_once(shifted)
    assert st1 == st2 == "Solve_Succeeded"
    np.testing.assert_allclose(u_track, u_reg, rtol=1e-5, atol=1e-5 * np.abs(u_reg).max())
    np.testing.assert_allclose(xs1[:, 0:3] - c, xs2[:, 0:3], atol=1e-6)
    # a moving reference: stage k is pulled toward p_r(t + k T), so the plan depends on t
    moving = TrackingNMPC(circle(1.0, 2.0), config=conf)
    _, _, p0 = moving.solve_once(x, t=0.0)
    _, _, p1 = moving.solve_once(x, t=0.5)
    assert np.abs(p0[1:, 0:3] - p1[1:, 0:3]).max() > 1e-6


def test_tracking_condensed_rti_solves_the_tracking_ocp():
    """``nmpc`` of the tracking comparison (the condensed RTI, references as a parameter of its
    compiled Functions): its converged first sample is Ipopt's solution of TrackingNMPC's NLP
    (exact Hessian, another method) on a moving reference at two times; a constant reference
    is the condensed regulator at the shifted state; compiled and VM Functions agree."""
    from tiltcas.overactuated.nmpc_condensed import CondensedRTI

    conf = NMPCConfig(horizon=6)
    x = _state(4)
    ref = circle(1.0, 2.0)
    fast = TrackingCondensedRTI(ref, config=conf)
    ipopt = TrackingNMPC(ref, config=NMPCConfig(horizon=6, solver="ipopt"))
    plans = []
    for t in (0.0, 0.5):
        u, st, plan = fast.solve_once(x, t=t)
        u_ip, st_ip, plan_ip = ipopt.solve_once(x, t=t)
        assert st == st_ip == "Solve_Succeeded"
        # both at the NLP's KKT point: Ipopt's tol 1e-8 against the RTI's converged Gauss-Newton steps
        np.testing.assert_allclose(u, u_ip, rtol=1e-5, atol=1e-6 * np.abs(u_ip).max())
        np.testing.assert_allclose(plan[:, 0:6], plan_ip[:, 0:6], atol=1e-6)
        plans.append(plan)
    assert np.abs(plans[0][1:, 0:3] - plans[1][1:, 0:3]).max() > 1e-3  # the reference moved the plan
    c = np.array([0.3, -0.2, 0.1])
    shifted = x.copy()
    shifted[0:3] -= c
    u_c, _, p_c = TrackingCondensedRTI(step(*c), config=conf).solve_once(x, t=1.0)
    u_r, _, p_r = CondensedRTI(config=conf).solve_once(shifted)
    np.testing.assert_allclose(u_c, u_r, rtol=1e-9, atol=1e-9 * np.abs(u_r).max())
    np.testing.assert_allclose(p_c[:, 0:3] - c, p_r[:, 0:3], atol=1e-9)
    u_vm, _, _ = TrackingCondensedRTI(ref, config=conf, compiled=False).solve_once(x, t=0.5)
    u_cc, _, _ = fast.solve_once(x, t=0.5)
    np.testing.assert_allclose(u_cc, u_vm, rtol=1e-9, atol=1e-9 * np.abs(u_vm).max())


def test_tracking_nmpc_bad_solver():
    from tiltcas.errors import ParameterError

    with pytest.raises(ParameterError, match="solver"):
        TrackingNMPC(step(0, 0, 0), config=NMPCConfig(solver="rti_hpipm"))


def test_stage_rows_and_claims(reproduced_quick):
    """The quick stage in ``reproduce``: one row per controller, claims built on those rows."""
    import json

    from tiltcas.experiments.dynamic_gaits import QUICK_CONTROLLERS
    from tiltcas.report.claims import Claim

    rows = json.loads((reproduced_quick / "dynamic_gaits.json").read_text())
    assert [row["controller"] for row in rows] == list(QUICK_CONTROLLERS)
    gait = rows[0]
    assert gait["max_abs_alpha_dot"] <= 2.0 + 1e-9 and gait["max_abs_attitude"] < 1e-6
    claims = [Claim.from_dict(c) for c in json.loads((reproduced_quick / "claims.json").read_text())]
    wanted = ("level_translation", "eight_input_tilt_rates")
    mine = {k: c for c in claims for k in wanted if c.key.endswith(k)}
    assert set(mine) == set(wanted)
    rate = max(row["max_abs_alpha_dot"] for row in rows if row["controller"] == "oafl")
    assert f"{rate:.3g} rad/s" in mine["eight_input_tilt_rates"].ours
    assert (reproduced_quick / "dynamic_gaits_comparison.png").stat().st_size > 5_000
    # one figure per task: each controller's X-Y path against p_r and its tilts
    from tiltcas.experiments.dynamic_gaits import QUICK_TASKS
    from tiltcas.overactuated.track_compare import task_slug

    for task in QUICK_TASKS:
        for ext, size in (("png", 20_000), ("pdf", 5_000)):
            assert (reproduced_quick / f"dynamic_gaits_paths_{task_slug(task)}.{ext}").stat().st_size > size


# --design rigid: the eight-input controllers of the comparison on the spec's design model

JR = 3e-6


def _rigid_spec(jr: float = JR, design: str = "rigid"):
    from tiltcas.flight.vehicles import PlantOptions, VehicleSpec

    return VehicleSpec(plant=PlantOptions("rigid", jr), design=design)


def test_rigid_design_builds_the_track_controllers_on_the_rigid_model():
    """--plant rigid --design rigid: the QP FL, the NMPC and the pinv FL of the comparison are the rigid ones.

    The QP FL's (Delta, rhs) are compare's rigid QP controller's at the shifted state (and
    not the paper's); the NMPC predicts with the rigid plant of ``build_oa_plant`` (h'
    included); the pinv FL flies as compare's rigid FL loop on the rigid plant.
    """
    from tiltcas.model.params import SimulationConfig
    from tiltcas.overactuated.compare import oa_start_state
    from tiltcas.overactuated.config import AUTHORS_DT
    from tiltcas.overactuated.plant import build_oa_plant
    from tiltcas.overactuated.simulate import FLLoop
    from tiltcas.overactuated.track_compare import fly_oafl
    from tiltcas.track.reference import hover

    spec = _rigid_spec()
    v = Vehicle()
    c = np.array([0.7, -0.4, 0.3])
    x = _state()
    shifted = x.copy()
    shifted[0:3] -= c
    rigid = TrackingQPFL(step(*c), design="rigid", rotor_inertia=JR)
    assert (rigid.design, rigid.rotor_inertia) == ("rigid", JR)
    got = [np.asarray(a) for a in rigid._terms_t(0.4, x)]
    want = [np.asarray(a) for a in QPFLController(v, design="rigid", rotor_inertia=JR)._terms(shifted)]
    paper = [np.asarray(a) for a in TrackingQPFL(step(*c))._terms_t(0.4, x)]
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12 * np.abs(w).max())
    assert np.abs(got[1] - paper[1]).max() > 1e-6 * np.abs(paper[1]).max()  # omega x I omega at these rates

    plant = build_oa_plant(v, spec.plant)
    nmpc = TrackingNMPC(
        step(*c), config=NMPCConfig(solver="sqp", horizon=3), design="rigid", rotor_inertia=JR
    )
    assert (nmpc.design, nmpc.rotor_inertia) == ("rigid", JR)
    rng = np.random.default_rng(7)
    for _ in range(4):
        u = np.r_[rng.normal(scale=3e4, size=4), rng.normal(scale=5.0, size=4)]
        xx = _state(int(rng.integers(100)))
        want = np.asarray(plant(xx, u)).ravel()
        np.testing.assert_allclose(
            np.asarray(nmpc._prediction(xx, u)).ravel(), want, rtol=1e-12, atol=1e-12 * np.abs(want).max()
        )

    x0 = oa_start_state("perturbed")
    mine = fly_oafl(hover(), 0.02, x0=x0, series=True, spec=spec)
    ref = FLLoop(v, plant=plant, design="rigid", rotor_inertia=JR).run(
        x0, config=SimulationConfig(duration=0.02, dt=AUTHORS_DT)
    )
    k = np.searchsorted(ref.t, mine["t"] - 1e-12)
    np.testing.assert_allclose(mine["position"], ref.position[k], atol=1e-12)
    on_paper = fly_oafl(hover(), 0.02, x0=x0, series=True, spec=_rigid_spec(JR, "paper"))
    assert not np.allclose(on_paper["position"], mine["position"], rtol=0.0, atol=1e-12)


def test_rigid_design_rows_name_their_model():
    """Each row's ``design`` block has compare's keys; the table names a non-paper design."""
    from tiltcas.overactuated.track_compare import compare, design_block, table_markdown
    from tiltcas.overactuated.vehicle_compare import rotor_terms_of

    spec = _rigid_spec()
    tasks = {"circle 1 10": ["circle", "1", "10"]}
    from tiltcas.model.params import StabilityCriteria

    whole = StabilityCriteria(settle_window=0.05)  # a short flight, judged whole
    rows = compare(0.05, tasks, ("gait_position", "oafl", "oafl_qp"), spec=spec, criteria=whole)
    for r in rows:
        assert r["design"] == design_block(spec, r["controller"])
        assert r["design"]["model"] == "rigid" and r["design"]["rotor_inertia"] == JR
    assert [r["design"]["rotor_terms"] for r in rows] == [
        rotor_terms_of(spec, c) for c in ("gait1", "oafl", "oafl_qp")
    ]
    assert rows[0]["design"]["rotor_terms"] == ["gyroscopic"]
    assert "| design |" in table_markdown(rows) and "| rigid (gyroscopic) |" in table_markdown(rows)
    paper = {**rows[1], "design": design_block(_rigid_spec(0.0, "paper"), "oafl")}
    assert paper["design"] == {"model": "paper", "rotor_inertia": 0.0, "rotor_terms": []}
    assert "| design |" not in table_markdown([paper])


def test_comparison_refuses_a_sampled_timing_for_the_eight_input_controllers():
    from dataclasses import replace

    from tiltcas.errors import ParameterError
    from tiltcas.flight.vehicles import ControlTiming
    from tiltcas.overactuated.track_compare import compare

    spec = replace(_rigid_spec(), timing=ControlTiming(rate=500.0))
    with pytest.raises(ParameterError, match="control_rate.*oafl_qp"):
        compare(0.05, {"circle 1 10": ["circle", "1", "10"]}, ("gait_position", "oafl_qp"), spec=spec)


def _designed_residual(spec, x: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """y''' - v of the pinv FL at (x, t), y''' derived on the plant that flies; and the allocation's part.

    The designed output error dynamics are e''' + k1 e'' + k2 e' + k3 e = 0 (e = y - y_r,
    the gains of OAGains); here y'' and y''' are differentiated along
    ``build_oa_plant(spec.plant)`` under the command u of the comparison's loop, so the
    residual is zero where the law's design model is the plant, but for the round-off of
    the law's pseudo-inverse, Delta u + b - v on its own (Delta, b) (returned second).
    """
    import casadi as ca

    from tiltcas.overactuated.config import OAGains
    from tiltcas.overactuated.fl import attitude_error
    from tiltcas.overactuated.plant import build_oa_plant
    from tiltcas.overactuated.track_compare import oa_loop
    from tiltcas.overactuated.tracking import reference_stack
    from tiltcas.track.reference import circle

    loop = oa_loop(spec=spec)
    ref = np.asarray(reference_stack(circle(1.0, 10.0), 6)(t)).ravel()
    gains = OAGains().as_vector()
    u = np.asarray(loop.closed_loop(x, np.r_[ref, gains, np.ones(8)])[1]).ravel()[0:8]
    plant = build_oa_plant(spec.vehicle, spec.plant)
    xs, us = ca.SX.sym("x", 26), ca.SX.sym("u", 8)
    f = plant(xs, us)
    y = ca.vertcat(xs[0:3], -attitude_error(ca.reshape(xs[6:15], 3, 3)))
    y1 = ca.vertcat(xs[3:6], xs[15:18])  # the authors' chain: omega for the attitude's rate
    y2 = ca.jtimes(y1, xs, f)
    assert not ca.depends_on(y2, us)
    y3 = ca.jtimes(y2, xs, f)
    fn = ca.Function("plant_outputs", [xs, us], [y, y1, y2, y3])
    y, y1, y2, y3 = (np.asarray(a).ravel() for a in fn(x, u))
    r0, r1, r2, r3 = ref.reshape(4, 6)
    k = [gains[0:3] if j < 3 else gains[3:6] for j in range(6)]
    v = np.array(
        [
            r3[j] + k[j][0] * (r2[j] - y2[j]) + k[j][1] * (r1[j] - y1[j]) + k[j][2] * (r0[j] - y[j])
            for j in range(6)
        ]
    )
    delta, b = (np.asarray(a) for a in loop.law.decoupling(x))
    v_law = np.asarray(loop.law.control(x, ref, gains, np.ones(8))[3]).ravel()
    return y3 - v, delta @ u + b.ravel() - v_law


def test_rigid_design_tracks_as_designed_with_body_rates():
    """With body rates on the rigid plant (J_r = 0: the rigid design model is the plant),
    the rigid design's output errors follow the designed dynamics, the paper design's do not.

    Measured at states with body rates up to 1.5 rad/s: the residual y''' - v of the
    designed error dynamics, y''' differentiated along the plant. The rigid design's is
    the round-off of its pseudo-inverse (Delta u + b - v, up to 1e-3 here, cond(Delta)
    about 2e6 in raw units); the paper design's attitude rows miss omega x I omega
    (hundreds of rad/s^3); the position rows are the pseudo-inverse's round-off for both
    (their position chain is the same).
    """
    for seed in range(3):
        x = _state(seed)
        x[15:18] = np.random.default_rng(seed).uniform(-1.5, 1.5, 3)
        rigid, alloc = _designed_residual(_rigid_spec(0.0), x, 0.3 * seed)
        paper, alloc_p = _designed_residual(_rigid_spec(0.0, "paper"), x, 0.3 * seed)
        atol = 1e-12 * np.abs(paper).max()
        np.testing.assert_allclose(rigid, alloc, rtol=1e-6, atol=atol)
        np.testing.assert_allclose(paper[0:3], alloc_p[0:3], rtol=1e-6, atol=atol)
        assert np.abs(rigid[3:6]).max() <= np.abs(paper[3:6]).max()
        assert (
            np.abs(paper[3:6] - alloc_p[3:6]).max() > 100 * np.abs(alloc_p).max()
        )  # the model's, not round-off


def test_cli_track_compare_flies_the_comparison_of_the_stage(capsys):
    """``tiltcas track --compare`` adds the stage's rows for the same reference and duration, on
    the command's plant and design options, and refuses what the comparison cannot fly."""
    import json

    from tiltcas.cli import main
    from tiltcas.flight.vehicles import PlantOptions, VehicleSpec
    from tiltcas.overactuated.track_compare import compare

    words = ["circle", "1", "10"]
    base = ["track", "--reference", *words, "--duration", "0.3", "--settle-window", "0.3"]
    assert main([*base, "--plant", "rigid", "--design", "rigid", "--compare", "oafl", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rms_position_error"] > 0 and len(out["comparison"]) == 1  # the gait law's keys stay
    (row,) = out["comparison"]
    assert row["controller"] == "oafl" and row["task"] == "circle 1 10" and row["design"]["model"] == "rigid"
    spec = VehicleSpec(plant=PlantOptions("rigid"), design="rigid")
    (ref,) = compare(0.3, {"circle 1 10": words}, ("oafl",), spec)
    assert row["rms_position_error"] == pytest.approx(ref["rms_position_error"], rel=1e-12)
    assert main([*base, "--compare"]) == 0  # no name: all three, as a table after the gait law's lines
    text = capsys.readouterr().out
    assert all(f"| circle 1 10 | {c} |" in text for c in ("oafl", "oafl_qp", "nmpc"))
    assert main([*base, "--control-rate", "500", "--compare", "nmpc"]) == 2  # before any flight
    assert "control_rate" in capsys.readouterr().err


def test_compare_flights_in_worker_processes_equal_the_serial_loop():
    """Each (task, controller) flight is flown whole in one process: the same rows and series."""
    from tiltcas.model.params import StabilityCriteria
    from tiltcas.overactuated.track_compare import compare_flights

    tasks = {"circle 1 10": ["circle", "1", "10"], "step 1 1 0": ["step", "1", "1", "0"]}
    args = (0.3, tasks, ("gait_position", "oafl"))
    crit = StabilityCriteria(settle_window=0.3)
    serial, s_series = compare_flights(*args, criteria=crit)
    parallel, p_series = compare_flights(*args, criteria=crit, workers=2)
    assert [(r["task"], r["controller"]) for r in parallel] == [(r["task"], r["controller"]) for r in serial]
    for a, b in zip(serial, parallel, strict=True):
        a.pop("seconds"), b.pop("seconds")  # wall time, the one field that may differ
        assert a == b
    for task in tasks:
        for ctrl in ("gait_position", "oafl", "reference"):
            for key, value in s_series[task][ctrl].items():
                np.testing.assert_array_equal(p_series[task][ctrl][key], value)


def test_ordered_map_keeps_the_order_and_raises_the_first_failure():
    from tiltcas.processes import ordered_map

    assert ordered_map(math.sqrt, [4.0, 9.0, 16.0], workers=2) == [2.0, 3.0, 4.0]
    assert ordered_map(math.sqrt, [4.0], workers=2) == [2.0]  # one task: this process
    with pytest.raises(ValueError, match="math domain error"):
        ordered_map(math.sqrt, [1.0, -1.0, 4.0], workers=2)


@pytest.mark.parametrize("rigid", [False, True])
def test_the_compiled_eight_input_flight_has_the_virtual_machines_bits(rigid):
    """fly_oafl(compiled=True): its RK4 step in C, every output the same bits as the virtual machine's."""
    from tiltcas.codegen import CompilerNotFoundError, find_compiler
    from tiltcas.overactuated.compare import oa_start_state
    from tiltcas.overactuated.track_compare import COMPILE_FROM, fly_oafl

    try:
        find_compiler()
    except CompilerNotFoundError:
        pytest.skip("no C compiler: the compiled step falls back to the virtual machine")
    spec = _rigid_spec() if rigid else None
    kw = {} if spec is None else {"spec": spec}
    ref, x0 = circle(1.0, 4.0), oa_start_state("perturbed")
    vm = fly_oafl(ref, 0.05, x0=x0, series=True, compiled=False, **kw)
    c = fly_oafl(ref, 0.05, x0=x0, series=True, compiled=True, **kw)
    assert vm.keys() == c.keys() and np.abs(vm["position"][-1] - vm["position"][0]).max() > 1e-6
    for key in vm.keys() - {"seconds"}:
        assert np.asarray(vm[key]).tobytes() == np.asarray(c[key]).tobytes(), key
    assert COMPILE_FROM > 0.05  # the default for so short a flight: the virtual machine


def test_the_sampled_loop_steps_its_plant_in_c_with_the_virtual_machines_bits():
    """SampledLoop(compiled=True) (the default): the plant's RK4 between samples in C, same bits."""
    from tiltcas.codegen import CompilerNotFoundError, find_compiler
    from tiltcas.model.params import SimulationConfig
    from tiltcas.overactuated.compare import oa_start_state
    from tiltcas.overactuated.simulate import SampledLoop

    try:
        find_compiler()
    except CompilerNotFoundError:
        pytest.skip("no C compiler: the compiled step falls back to the virtual machine")
    x0, cfg = oa_start_state("perturbed"), SimulationConfig(duration=0.05, dt=1e-4)
    c_loop, vm_loop = SampledLoop(), SampledLoop(compiled=False)
    assert c_loop.chunk_step() is not c_loop.step and vm_loop.chunk_step() is vm_loop.step
    c = c_loop.run(QPFLController(Vehicle()), x0, cfg)
    vm = vm_loop.run(QPFLController(Vehicle()), x0, cfg)
    assert np.abs(vm.attitude[-1] - vm.attitude[0]).max() > 1e-6 and c.verdict == vm.verdict
    for name in ("t", "states", "inputs", "attitude", "varpi", "alpha"):
        assert getattr(c, name).tobytes() == getattr(vm, name).tobytes(), name
