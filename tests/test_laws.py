"""The gait laws beside the paper's: integral action and incremental NDI (tiltcas.model.laws).

References: the closed-form linear error dynamics (matrix exponential) on the design
model, numpy's polynomial roots for the quartic Routh-Hurwitz verdict, the paper law as
the limit of INDI for a fast filter (with the rate of convergence), the filter's DC gain
and its continuous limit, and flights on perturbed vehicles judged by the unchanged
stability criterion.
"""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from tiltcas.cli import main
from tiltcas.errors import ParameterError
from tiltcas.flight.simulator import Simulator, initial_state
from tiltcas.flight.vehicles import ActuatorLimits, ControlTiming, ParameterErrors, PlantOptions, VehicleSpec
from tiltcas.model.dynamics import build_model
from tiltcas.model.feedback import build_feedback
from tiltcas.model.gains_file import gains_file_dict, gains_file_text, gains_from_dict, load_gains
from tiltcas.model.laws import (
    ControlLaw,
    analyse_law,
    default_gains,
    filter_rates,
    filter_step,
    hurwitz_verdict,
    integral_command,
    pole_placement,
)
from tiltcas.model.params import GAIT_1, GAIT_2, REQUIRED_SIGNS, Gains, SimulationConfig, Vehicle

V = Vehicle()
PD_331 = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3, 10.0, 5.0, 10.0)


# ----------------------------------------------------------------------------- design
def test_pole_placement_gives_the_binomial_coefficients_and_hurwitz_loops():
    assert pole_placement(4, 1.0) == pytest.approx((4.0, 6.0, 4.0, 1.0), abs=1e-12)
    assert pole_placement(3, 2.0) == pytest.approx((6.0, 12.0, 8.0), abs=1e-12)
    for name, order in (("integral", 4), ("indi", 3)):
        gains, ki = default_gains(name)
        law = ControlLaw(name, ki=ki)
        for a in analyse_law(law, gains).values():
            assert a.verdict == "hurwitz"
            assert len(a.polynomial) == order + 1
            np.testing.assert_allclose([p.real for p in a.poles], -1.0, atol=2e-3)  # a multiple root
    assert default_gains("paper") == (Gains(), None)


@pytest.mark.parametrize("seed", range(4))
def test_quartic_verdict_agrees_with_the_roots_off_the_boundary(seed):
    rng = np.random.default_rng(seed)
    checked = 0
    for _ in range(400):
        c = rng.uniform(-1.0, 6.0, 4)
        roots = np.roots([1.0, *c])
        if abs(roots.real.max()) < 1e-6:
            continue
        want = "hurwitz" if roots.real.max() < 0 else "unstable"
        assert hurwitz_verdict(c) == want, c
        checked += 1
    assert checked > 300
    assert hurwitz_verdict([0.0, 2.0, 0.0, 1.0]) == "marginal"  # (s^2 + 1)^2 ... has a double root
    assert hurwitz_verdict([1.0, 1.0, 1.0, 0.0]) == "marginal"  # s (s^3 + s^2 + s + 1)


def test_control_law_refuses_bad_values():
    for bad in (
        dict(name="pid"),
        dict(name="integral", ki=(1, 1, 1)),
        dict(name="integral", ki=(1, -1, 1, 1)),
    ):
        with pytest.raises(ParameterError):
            ControlLaw(**bad)
    for v in (float("nan"), float("inf"), 0.0, -1.0):
        with pytest.raises(ParameterError):
            ControlLaw("indi", cutoff=v)
    with pytest.raises(ParameterError, match="half the control rate"):
        ControlLaw("indi", cutoff=60.0).check_rate(100.0)
    ControlLaw("indi", cutoff=49.0).check_rate(100.0)


def test_integral_law_gives_fourth_order_error_dynamics_on_the_design_model(tol):
    """On the controller model y''' = v exactly, so with xi' = e the error obeys
    e'''' + k1 e''' + k2 e'' + k3 e' + ki e = 0: compare with the matrix exponential."""
    fb, model = build_feedback(V), build_model(V)
    alpha = np.array([-0.1, 0.1, -0.2, 0.1])
    F, T = model.F(alpha), model.tau(alpha)
    g = Gains((4.0, 5.0, 6.0), (6.0, 9.0, 12.0), (4.0, 6.0, 8.0), 8.0, 24.0, 32.0)
    ki = np.array([1.0, 1.5, 2.0, 16.0])
    assert all(a.verdict == "hurwitz" for a in analyse_law(ControlLaw("integral", ki=tuple(ki)), g).values())
    x, xi = ca.SX.sym("x", 16), ca.SX.sym("xi", 4)
    trig = ca.vertcat(*[f(x[k]) for k in range(3) for f in (ca.sin, ca.cos)])
    y, y1, y2, delta, ma = fb.parts_trig(x, trig, ca.SX(F), ca.SX(T))
    u, _, _, _, e = integral_command(y, y1, y2, delta, ma, ca.DM.zeros(16), g.as_vector(), ki, xi)
    ode = ca.vertcat(model.controller_model_ft(x, u, ca.SX(F), ca.SX(T)), e)
    grid = np.linspace(0.1, 3.0, 30)
    integ = ca.integrator(
        "cl", "cvodes", {"x": ca.vertcat(x, xi), "ode": ode}, 0.0, grid, {"abstol": 1e-12, "reltol": 1e-12}
    )
    x0 = np.zeros(16)
    x0[0:3] = [0.05, -0.04, 0.03]
    x0[9:12] = [0.01, 0.02, -0.01]
    x0[12:16] = np.array(REQUIRED_SIGNS) * 360.0
    traj = np.asarray(integ(x0=np.concatenate([x0, np.zeros(4)]))["xf"])
    y0, y10, y20 = (np.asarray(a).ravel() for a in fb.outputs(x0, alpha))
    for i, (k1, k2, k3) in enumerate(g.loops().values()):
        A = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [-ki[i], -k3, -k2, -k1]])
        # state (integral of e, e, e', e''): xi(0) = 0
        s0 = np.array([0.0, -y0[i], -y10[i], -y20[i]])
        want = np.array([(expm(A * t) @ s0)[1] for t in grid])
        np.testing.assert_allclose(-traj[[0, 1, 2, 5][i], :], want, atol=tol["error_dynamics"])


def test_integral_law_without_integral_gain_is_the_paper_law():
    """ki = 0: the integral law's flight equals the paper law's (same plant, to round-off)."""
    spec = VehicleSpec(plant=PlantOptions(model="rigid", errors=ParameterErrors({"m": 0.05})))
    cfg = SimulationConfig(duration=4.0)
    a = Simulator(spec).run(GAIT_1, PD_331, config=cfg)
    b = Simulator(spec, law=ControlLaw("integral", ki=(0.0, 0.0, 0.0, 0.0))).run(GAIT_1, PD_331, config=cfg)
    np.testing.assert_allclose(b.x, a.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(b.u, a.u, rtol=1e-8, atol=1e-7)


def test_indi_follows_the_linear_error_dynamics_as_its_filter_gets_fast():
    """INDI measures y''' and the drift, so on the plant (not only the design model) the
    outputs follow e''' + k1 e'' + k2 e' + k3 e = 0 up to the filter's lag: the distance to
    the closed-form response halves when the cut-off doubles. The paper law keeps the
    distance of its design model's Euler-rate approximation (Eq. (8))."""
    spec = VehicleSpec(plant=PlantOptions(model="rigid"), design="rigid")
    cfg = SimulationConfig(duration=3.0, dt=0.002)
    gains = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3, 3.0, 3.0, 1.0)
    off = np.array([0.05, -0.05, 0.1, 0.2])  # a step of the reference from the hover trim
    x0 = initial_state("trim", GAIT_1, V)
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, -3.0, -3.0]])
    t = np.arange(0.0, 3.0 + 1e-9, 0.002)
    e = np.array([[(expm(A * tt) @ np.array([o, 0.0, 0.0]))[0] for tt in t] for o in off]).T
    want = off - e

    def distance(law):
        r = Simulator(spec, law=law).run(GAIT_1, gains, x0, config=cfg, offset=off)
        return np.abs(np.c_[r.attitude, r.z] - want).max(axis=0)

    d = [distance(ControlLaw("indi", cutoff=hz)) for hz in (10.0, 20.0, 40.0)]
    for d0, d1 in zip(d, d[1:], strict=False):
        np.testing.assert_allclose(d0 / d1, 2.0, rtol=0.05)  # first order in the lag 1/wc
    assert d[-1].max() < 2e-4
    paper = distance(ControlLaw())
    assert paper[0:3].min() > 3 * d[-1][0:3].max()  # the attitude error of Eq. (8)'s approximation


def test_filter_step_keeps_the_dc_gain_and_tends_to_the_continuous_filter():
    q, wc, zeta = 0.7, 2 * np.pi * 5.0, 0.7
    # the fixed point of a constant input is (q, 0) at every sample time
    for T in (1e-3, 0.05, 1.0):
        f, d = filter_step(q, 0.0, q, wc, zeta, T)
        assert float(f) == pytest.approx(q, abs=1e-13) and float(d) == pytest.approx(0.0, abs=1e-12)
    # step response at t = 0.2 s: the continuous one (matrix exponential) as T -> 0
    A = np.array([[0.0, 1.0], [-wc * wc, -2 * zeta * wc]])
    want = (np.eye(2) - expm(A * 0.2)) @ np.array([1.0, 0.0])
    errs = []
    for n in (100, 200, 400):
        s = np.zeros(2)
        for _ in range(n):
            s = np.array([float(v) for v in filter_step(s[0], s[1], 1.0, wc, zeta, 0.2 / n)])
        errs.append(np.abs(s - want).max())
    assert errs[-1] < 5e-3 and errs[0] / errs[1] > 1.8 and errs[1] / errs[2] > 1.8
    # and the continuous rates are those of H(s) = wc^2 / (s^2 + 2 zeta wc s + wc^2)
    r = [float(v) for v in filter_rates(0.1, 0.2, 0.7, wc, zeta)]
    assert r == pytest.approx([0.2, wc * wc * 0.6 - 2 * zeta * wc * 0.2], rel=1e-14)


def test_integrators_stop_while_a_motor_limit_changes_the_command():
    """Conditional integration: the integral states' rates are e, and 0 where a bound binds."""
    lim = ActuatorLimits(accel_max=1.0)
    sim = Simulator(VehicleSpec(plant=PlantOptions(model="rigid", limits=lim)), law=ControlLaw("integral"))
    free = Simulator(VehicleSpec(plant=PlantOptions(model="rigid")), law=ControlLaw("integral"))
    gains, _ = default_gains("integral")
    x = np.concatenate([initial_state("paper", GAIT_1), [0.0], np.zeros(4)])
    x[[6, 7]] = [np.cos(0.1), np.sin(0.1)]  # yaw 0.1 rad: W_R's first column, then the rest of R_z
    x[[9, 10]] = [-np.sin(0.1), np.cos(0.1)]
    x[2] = 0.3  # Z = 0.3 m: every loop has an error
    for s, bound in ((sim, True), (free, False)):
        alloc = s.extended_loop.flight_parameters(s.allocation(GAIT_1)[:, None], [GAIT_1])[:, 0]
        xdot, out = s.closed_loop_ft(0.0, x, alloc, gains.as_vector(), np.zeros(4))
        rates = np.asarray(xdot).ravel()[23:27]
        if bound:
            assert np.abs(np.asarray(out).ravel()[0:4]).max() > 1.0  # the law asks for more
            np.testing.assert_array_equal(rates, 0.0)
        else:
            np.testing.assert_allclose(rates, [0.0, 0.0, -0.1, -0.3], atol=1e-12)  # e = y_r - y


# ----------------------------------------------------------------------------- flights
@pytest.mark.parametrize("gait", [GAIT_1, GAIT_2], ids=["gait1", "gait2"])
@pytest.mark.parametrize("name", ["integral", "indi"])
def test_new_laws_settle_with_more_mass_and_less_thrust(gait, name):
    """+10 % mass and -10 % K_f on the rigid plant: every output settled to 0.02 rad / 0.02 m
    within 20 s (the criterion's window), where the paper law keeps a steady error."""
    spec = VehicleSpec(plant=PlantOptions(model="rigid", errors=ParameterErrors({"m": 0.1, "Kf": -0.1})))
    gains, ki = default_gains(name)
    r = Simulator(spec, law=ControlLaw(name, ki=ki)).run(gait, gains, initial_state("trim", gait, V))
    assert r.verdict.label == "stable", r.verdict
    final = np.abs(np.r_[r.attitude[-1], r.z[-1]])
    assert final.max() < 0.02
    paper = Simulator(spec).run(gait, PD_331, initial_state("trim", gait, V))
    assert not paper.stable and abs(paper.z[-1]) > 0.5  # the steady altitude error the laws remove


def test_indi_flies_a_sampled_controller_with_delay_and_noise():
    timing = ControlTiming(rate=250.0, delay_steps=1, noise=0.005, seed=3)
    spec = VehicleSpec(
        plant=PlantOptions(model="rigid", errors=ParameterErrors({"m": 0.1, "L": 0.1})), timing=timing
    )
    gains, _ = default_gains("indi")
    for gait in (GAIT_1, GAIT_2):
        r = Simulator(spec, law=ControlLaw("indi")).run(gait, gains, initial_state("paper", gait, V))
        assert r.stable, r.verdict
        d = r.to_dict()
        assert d["law"] == {"name": "indi", "cutoff_hz": 5.0, "damping": pytest.approx(0.70710678)}
        assert d["design"]["law"]["name"] == "indi"


def test_batch_and_single_flights_agree_for_the_new_laws():
    spec = VehicleSpec(plant=PlantOptions(model="rigid", errors=ParameterErrors({"I": 0.1})))
    gaits = [GAIT_1, GAIT_2, (0.0, 0.1, 0.0, -0.1)]
    cfg = SimulationConfig(duration=3.0)
    for name in ("integral", "indi"):
        sim = Simulator(spec, law=ControlLaw(name))
        gains, _ = default_gains(name)
        batch = sim.run_batch(gaits, gains, config=cfg)
        for g, b in zip(gaits, batch, strict=True):
            np.testing.assert_array_equal(sim.run(g, gains, config=cfg).x, b.x)


# ----------------------------------------------------------------------------- files and CLI
def _status(argv):
    """Exit status of the CLI, whether argparse exits or the command returns."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def test_gains_file_round_trip_and_refusals(tmp_path):
    gains, ki = default_gains("integral")
    data = gains_file_dict(ControlLaw("integral", ki=ki), gains, {"criterion": "decay"})
    for suffix in (".toml", ".json"):
        p = tmp_path / f"g{suffix}"
        p.write_text(gains_file_text(data, suffix))
        law, g = load_gains(p)
        assert law == ControlLaw("integral", ki=ki) and g == gains
    bad = [
        {"law": {"name": "integral", "ki": [1, 1, 1]}},
        {"law": {"name": "integral", "ki": [1, 1, 1, -1]}},
        {"gains": {"kp1": [1, 2]}},
        {"gains": {"kpz1": float("nan")}},
        {"gains": {"kpz1": float("inf")}},
        {"gains": {"kq": 1}},
        {"laws": {}},
        {"law": {"name": "indi", "cutoff": 3}},
    ]
    for b in bad:
        with pytest.raises(ParameterError):
            gains_from_dict(b, "g.json")


def test_cli_flies_the_laws_and_refuses_bad_law_options(tmp_path, capsys):
    base = [
        "simulate",
        "--gait",
        *map(str, GAIT_1),
        "--plant",
        "rigid",
        "--param-error",
        "m=0.1",
        "--start",
        "trim",
    ]
    base += ["--duration", "6", "--backend", "sx", "--json"]
    for name in ("paper", "integral", "indi"):
        assert main([*base, "--law", name]) == 0
        d = json.loads(capsys.readouterr().out)
        assert d["law"]["name"] == name
        assert set(d["gain_analysis"]) == {"phi", "theta", "psi", "Z"}
    gf = tmp_path / "g.toml"
    gf.write_text(gains_file_text(gains_file_dict(ControlLaw("integral", ki=(2, 2, 2, 2)), PD_331), ".toml"))
    assert main([*base, "--gains", str(gf)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["law"] == {"name": "integral", "ki": [2.0, 2.0, 2.0, 2.0]}
    assert d["gain_analysis"]["phi"]["polynomial"] == [1.0, 3.0, 3.0, 1.0, 2.0]
    bad_file = tmp_path / "bad.json"
    bad_file.write_text('{"gains": {"kp1": [1, 2, "x"]}}')
    for extra in (
        ["--law", "integral", "--ki", "-1", "1"],
        ["--law", "paper", "--ki", "1", "1"],
        ["--law", "indi", "--indi-cutoff", "60", "--control-rate", "100"],
        ["--law", "integral", "--indi-cutoff", "5"],
        ["--gains", str(bad_file)],
        ["--gains", str(tmp_path / "missing.toml")],
        ["--law", "integral", "--allocation", "cbf-qp", "--u-max", "-1"],
    ):
        assert _status([*base, *extra]) == 2, extra
        err = capsys.readouterr().err
        assert "error" in err and "Traceback" not in err


def test_plant_variants_share_one_built_loop_and_fly_the_same_numbers():
    """A robust sweep's variants differ in run-time numbers only: the shared simulator's
    flight equals a freshly built one's, bit for bit, and reports the variant's plant."""
    e1, e2 = ParameterErrors({"m": 0.05, "L": -0.02}), ParameterErrors({"Kf": -0.08, "I": 0.06})
    law = ControlLaw("indi")
    gains, _ = default_gains("indi")
    cfg = SimulationConfig(duration=3.0)
    shared = Simulator(VehicleSpec(plant=PlantOptions(errors=e1)), law=law).with_plant_errors(e2)
    fresh = Simulator(VehicleSpec(plant=PlantOptions(errors=e2)), law=law)
    a, b = shared.run(GAIT_2, gains, config=cfg), fresh.run(GAIT_2, gains, config=cfg)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.to_dict()["plant"] == b.to_dict()["plant"]
    with pytest.raises(ParameterError):
        Simulator(VehicleSpec(), law=law).with_plant_errors(e2)  # no loop of a plant with errors to share


# ----------------------------------------------------------------------------- tune
def test_decay_rate_of_the_nominal_integral_loop_is_its_designed_pole():
    """At the hover trim the linearised closed loop is the designed one: (s + p)^4 on every
    loop, so the decay rate is p (a quadruple root: eigenvalues to about eps^(1/4))."""
    from tiltcas.sweep.tune import decay_rates

    nominal = [ParameterErrors({"m": 1e-12})]
    for p in (1.0, 2.0):
        gains, ki = default_gains("integral", p, p)
        (rate,) = decay_rates(GAIT_1, ControlLaw("integral", ki=ki), gains, nominal)
        assert rate == pytest.approx(p, abs=2e-3 * p)


def test_tune_cli_writes_a_gains_file_that_simulate_flies(tmp_path, capsys):
    out = tmp_path / "g.json"
    argv = ["tune", "--gait", *map(str, GAIT_1), "--law", "integral", "--robust", "2"]
    argv += ["--spread", "m=0.1", "Kf=0.1", "--duration", "6", "--out", str(out), "--json"]
    assert main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["after"]["worst_decay"] >= d["before"]["worst_decay"] > 0
    assert d["params"]["at_bound"] == ["pole", "pole_z"]  # the continuous loop: the box's upper bound
    law, gains = load_gains(out)
    assert law.name == "integral" and gains.kp1[0] == pytest.approx(4 * d["params"]["pole"])
    sim = ["simulate", "--gait", *map(str, GAIT_1), "--gains", str(out), "--duration", "6"]
    assert main([*sim, "--backend", "sx", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["law"]["name"] == "integral"
    for bad in (["--pole-box", "2", "1"], ["--robust", "0"], ["--spread", "q=0.1"], ["--law", "paper"]):
        b = list(argv)
        i = b.index(bad[0]) if bad[0] in b else None
        b = b[:i] + bad + b[i + 1 + (len(bad) - 1) :] if i is not None else b + bad
        assert _status([*b[:-3], "--json"] if "--out" in b[-3:] else b) == 2, bad
        assert "Traceback" not in capsys.readouterr().err
