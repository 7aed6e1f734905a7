"""Tracking flights on the plant options of ``tiltcas simulate`` (issue 15 item 6)."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from tiltcas.cli import main
from tiltcas.errors import ParameterError
from tiltcas.flight.simulator import Simulator
from tiltcas.flight.vehicles import ActuatorLimits, ControlTiming, ParameterErrors, PlantOptions, VehicleSpec
from tiltcas.model.dynamics import controller_rates, rotation_zyx, thrust_matrix, torque_matrix
from tiltcas.model.params import GAIT_1, REQUIRED_SIGNS, Gains, SimulationConfig, StabilityCriteria, Vehicle
from tiltcas.track.dynamic_feedback import build_dynamic_feedback
from tiltcas.track.plant import moving_gait_plant
from tiltcas.track.reference import figure8, hover
from tiltcas.track.schedule import Constant, Transition
from tiltcas.track.tracker import HURWITZ_GAINS, Tracker

J_R = 2e-5  # the example vehicle file's rotor inertia (docs/vehicle.md), kg m^2


def _random_point(seed: int = 5):
    rng = np.random.default_rng(seed)
    x = np.zeros(22)
    x[0:6] = rng.normal(size=6)
    R = np.asarray(rotation_zyx(*rng.normal(size=3) * 0.4))
    x[6:15] = R.ravel(order="F")  # column-major, as ca.reshape(x[6:15], 3, 3)
    x[15:18] = rng.normal(size=3) * 2.0
    x[18:22] = np.array(REQUIRED_SIGNS) * rng.uniform(300, 420, 4)
    return x, rng.normal(size=4) * 80, rng.normal(size=4) * 0.3, rng.normal(size=4) * 1.5


def _omega_dot(plant: PlantOptions, x, u, a, ad) -> np.ndarray:
    return np.asarray(moving_gait_plant(Vehicle(), plant)(x, u, a, ad)).ravel()[15:18]


def test_rigid_and_rotor_torques_by_hand():
    """The rigid plant adds -omega x I omega; spinning rotors add -(omega x h + h'), h' by differences."""
    v = Vehicle()
    inertia = np.array(v.inertia)
    x, u, a, ad = _random_point()
    om = x[15:18]
    paper = _omega_dot(PlantOptions(), x, u, a, ad)
    rigid = _omega_dot(PlantOptions(model="rigid"), x, u, a, ad)
    np.testing.assert_allclose((rigid - paper) * inertia, -np.cross(om, inertia * om), rtol=1e-12, atol=1e-12)

    def h(alpha, varpi):  # J_r sum varpi_i n_i, n_i = s_i F[:, i] / K_f (the axes of Eq. (3))
        F = np.asarray(ca.DM(thrust_matrix(ca.DM(alpha), v)))
        return J_R * (F * np.array(REQUIRED_SIGNS)) @ varpi / v.Kf

    eps = 1e-6  # h' along (alpha', U): central differences, independent of CasADi's jtimes
    h_dot = (h(a + eps * ad, x[18:22] + eps * u) - h(a - eps * ad, x[18:22] - eps * u)) / (2 * eps)
    spin = _omega_dot(PlantOptions(model="rigid", rotor_inertia=J_R), x, u, a, ad)
    np.testing.assert_allclose(
        (spin - rigid) * inertia, -np.cross(om, h(a, x[18:22])) - h_dot, rtol=1e-7, atol=1e-10
    )
    # a fixed gait (alpha' = 0) leaves only the reaction torque of tiltcas.flight.plant
    spin0 = _omega_dot(PlantOptions(model="rigid", rotor_inertia=J_R), x, u, a, 0 * ad)
    h_dot0 = (h(a, x[18:22] + eps * u) - h(a, x[18:22] - eps * u)) / (2 * eps)
    np.testing.assert_allclose(
        (spin0 - rigid) * inertia, -np.cross(om, h(a, x[18:22])) - h_dot0, rtol=1e-7, atol=1e-10
    )


def test_motor_limits_and_parameter_error_in_the_plant():
    x, u, a, ad = _random_point(9)
    v = Vehicle()
    lim = PlantOptions(limits=ActuatorLimits(None, 30.0))
    xd = np.asarray(moving_gait_plant(v, lim)(x, u, a, ad)).ravel()
    np.testing.assert_array_equal(xd[18:22], np.clip(u, -30.0, 30.0))
    err = PlantOptions(errors=ParameterErrors.of(m=0.1))
    xd0 = np.asarray(moving_gait_plant(v, PlantOptions())(x, u, a, ad)).ravel()
    xd1 = np.asarray(moving_gait_plant(v, err)(x, u, a, ad)).ravel()
    g = np.array([0, 0, -v.g])
    np.testing.assert_allclose(xd1[3:6] - g, (xd0[3:6] - g) / 1.1, rtol=1e-12)


def test_general_plant_path_equals_paper_path():
    """A motor bound never reached takes the general pipeline: the paper's flight to round-off."""
    cfg = SimulationConfig(duration=2.0)
    ref = figure8(1.0, 10.0)
    a = Tracker(ref, "position").run(config=cfg)
    b = Tracker(ref, "position", spec=VehicleSpec(plant=PlantOptions(limits=ActuatorLimits((1.0, 1e4))))).run(
        config=cfg
    )
    np.testing.assert_allclose(b.position, a.position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.alpha, a.alpha, rtol=0, atol=1e-12)
    assert np.abs(a.alpha_dot).max() > 0.1  # the gait moves
    assert b.extra["plant"]["bound_time"] == {k: [0.0] * 4 for k in ("varpi_min", "varpi_max", "accel_max")}
    assert a.extra["plant"]["bound_time"] is None


CASES = {
    "rigid+rotor, rigid design": dict(plant=PlantOptions(model="rigid", rotor_inertia=J_R), design="rigid"),
    "limits+error": dict(
        plant=PlantOptions(limits=ActuatorLimits((200.0, 380.0), 400.0), errors=ParameterErrors.of(m=0.05))
    ),
    "sampled, delay, noise": dict(timing=ControlTiming(rate=100.0, delay_steps=1, noise=1e-3, seed=4)),
}


@pytest.mark.parametrize("name", list(CASES))
def test_fixed_schedule_equals_simulate(name):
    """A constant schedule with the plant options is ``tiltcas simulate`` with the same options."""
    kw = CASES[name]
    cfg = SimulationConfig(duration=1.5)
    crit = StabilityCriteria(settle_window=1.5)  # judged whole by both engines
    tr = Tracker(hover(), "fixed", Constant(GAIT_1), spec=VehicleSpec(**kw), criteria=crit)
    x0 = tr.trim_start()
    x0[15:18] = (0.3, -0.2, 0.1)  # a disturbed start, so the bounds and the noise matter
    r = tr.run(HURWITZ_GAINS, x0, cfg)
    s = Simulator(VehicleSpec(**kw)).run(GAIT_1, HURWITZ_GAINS, x0, cfg)
    assert r.t.size == s.t.size and np.allclose(r.t, s.t, atol=1e-12)
    np.testing.assert_allclose(r.position, s.x[:, 0:3], rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.attitude, s.attitude, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.varpi, s.varpi, rtol=0, atol=1e-7)
    assert r.verdict.stable == s.verdict.stable and r.verdict.cause == s.verdict.cause
    bt, bs = r.extra["plant"]["bound_time"], s.vehicle_info["plant"]["bound_time"]
    assert bt == bs
    if name == "limits+error":
        assert max(max(v) for v in bt.values()) > 0  # some bound was active
    assert r.extra["design"] == s.vehicle_info["design"]


def test_rigid_design_error_dynamics_exact_on_its_model(tol):
    """The dynamic-gait law derived on the rigid model (with J_r): exact error dynamics, alpha moving."""
    v = Vehicle()
    law = build_dynamic_feedback(v, "rigid", J_R)
    s = Transition((0.0,) * 4, GAIT_1, 1.5, 0.5)
    gains = Gains((6.0,) * 3, (12.0,) * 3, (8.0,) * 3, 10.0, 5.0, 10.0)
    t, x = ca.SX.sym("t"), ca.SX.sym("x", 16)
    a, ad, _ = s.expressions(t)
    u = law.control(x, ca.DM.zeros(16), a, ad, gains.as_vector())[0]

    def rigid_rates(uu):
        F, T = thrust_matrix(a, v), torque_matrix(a, v)
        return controller_rates(x, rotation_zyx(x[0], x[1], x[2]), uu, F, T, v, "rigid", J_R)

    ode = rigid_rates(u)
    grid = list(np.arange(1, 61) * 0.05)
    integ = ca.integrator(
        "rigid_dm", "cvodes", {"t": t, "x": x, "ode": ode}, 0.0, grid, {"abstol": 1e-12, "reltol": 1e-12}
    )
    from tiltcas.conditions.trim import hover_trim

    x0 = np.zeros(16)
    x0[0:3], x0[5], x0[9:12] = (0.05, -0.04, 0.03), 0.1, (0.4, -0.3, 0.5)
    x0[12:16] = hover_trim((0.0,) * 4).varpi
    xs = np.vstack([x0, np.asarray(integ(x0=x0)["xf"]).T])
    ts = np.concatenate([[0.0], grid])
    y, y1, y2, *_ = (np.asarray(q).ravel() for q in law.derivatives(x0, np.zeros(4), np.zeros(4)))
    for j, (k1, k2, k3) in enumerate(gains.loops().values()):
        A = np.array([[0, 1, 0], [0, 0, 1], [-k3, -k2, -k1]])
        e = np.array([(expm(A * tk) @ -np.array([y[j], y1[j], y2[j]]))[0] for tk in ts])
        np.testing.assert_allclose(-xs[:, [0, 1, 2, 5][j]], e, atol=tol["error_dynamics"])
    # the paper's dynamic law on the same rigid model does not follow them
    u_p = build_dynamic_feedback(v).control(x, ca.DM.zeros(16), a, ad, gains.as_vector())[0]
    ode_p = rigid_rates(u_p)
    integ_p = ca.integrator(
        "rigid_dm_p", "cvodes", {"t": t, "x": x, "ode": ode_p}, 0.0, grid, {"abstol": 1e-12, "reltol": 1e-12}
    )
    xp = np.asarray(integ_p(x0=x0)["xf"]).T
    assert np.abs(xp[:, 0:3] - xs[1:, 0:3]).max() > 100 * tol["error_dynamics"]


def test_bad_plant_input():
    with pytest.raises(ParameterError, match="design"):
        Tracker(hover(), "position", spec=VehicleSpec(design="exact"))
    with pytest.raises(ParameterError, match="plant"):
        Tracker(hover(), "position", spec=VehicleSpec(plant="rigid"))
    with pytest.raises(ParameterError, match="design"):
        build_dynamic_feedback(Vehicle(), "exact")
    tr = Tracker(hover(), "position", spec=VehicleSpec(timing=ControlTiming(rate=100.0)))
    with pytest.raises(ParameterError, match="duration"):
        tr.run(config=SimulationConfig(duration=0.105))


def test_cli_plant_options_json(capsys):
    rc = main(
        [
            "track",
            "--reference",
            "circle",
            "0.3",
            "10",
            "--duration",
            "1",
            "--settle-window",
            "1",
            "--plant",
            "rigid",
            "--design",
            "rigid",
            "--rotor-inertia",
            "1e-6",
            "--motor-limits",
            "100",
            "900",
            "--control-rate",
            "200",
            "--json",
        ]
    )
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["plant"]["model"] == "rigid" and d["plant"]["rotor_inertia"] == 1e-6
    assert d["design"]["model"] == "rigid" and d["design"]["timing"]["rate"] == 200.0
    assert set(d["plant"]["bound_time"]) == {"varpi_min", "varpi_max", "accel_max"}
    assert d["verdict"] == "stable"


@pytest.mark.parametrize(
    "argv",
    [
        ["--noise", "0.1"],  # noise without a control rate
        ["--control-rate", "100", "--duration", "0.105"],
        ["--motor-limits", "500", "100"],
        ["--rotor-inertia", "-1"],
    ],
)
def test_cli_bad_plant_input_exit_2(argv, capsys):
    assert main(["track", "--duration", "0.1", *argv]) == 2
    assert "error" in capsys.readouterr().err
