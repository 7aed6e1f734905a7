"""The real-vehicle plant, the rigid design law and the sampled controller (issue 13).

The rigid plant is checked against a model written here from the geometry (rotor i at
L times its arm direction, its axis e_z rotated by alpha_i about the arm, thrust along
the axis, drag reaction opposite the spin, Euler's rigid-body equation with spinning
rotors), not from tiltcas.model.dynamics.
"""

import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm
from scipy.stats import kstest

from tiltcas.errors import ParameterError
from tiltcas.flight.actuators import gaussian_noise
from tiltcas.flight.plant import build_plant, plant_parameters
from tiltcas.flight.simulator import Simulator, simulate_controller_model
from tiltcas.flight.vehicles import ActuatorLimits, ControlTiming, ParameterErrors, PlantOptions, VehicleSpec
from tiltcas.model.dynamics import build_model, trig_from_rotation
from tiltcas.model.feedback import build_feedback
from tiltcas.model.params import GAIT_1, REQUIRED_SIGNS, Gains, SimulationConfig, Vehicle

HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)
DATA = Path(__file__).parent / "data"
V = Vehicle()


# --------------------------------------------------------------------------- independent model
def _rot(axis, angle):
    """Rodrigues rotation matrix about a unit axis."""
    k = np.asarray(axis, float)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


ARMS = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], float)  # rotors 1..4


def geometric_rates(x, u, alpha, veh, rigid, jr=0.0, com=(0.0, 0.0, 0.0)):
    """x' of the plant layout from first principles (numpy)."""
    R = x[6:15].reshape(3, 3, order="F")
    omega, varpi = x[15:18], x[18:22]
    eps = np.array(REQUIRED_SIGNS, float)  # designed spin sense of each rotor about its axis
    force = np.zeros(3)
    torque = np.zeros(3)
    h = np.zeros(3)
    h_dot = np.zeros(3)
    for i in range(4):
        n = _rot(ARMS[i], alpha[i]) @ np.array([0.0, 0.0, 1.0])  # the tilted axis
        thrust = veh.Kf * eps[i] * varpi[i] * abs(varpi[i]) * n  # along the axis when spun the right way
        spin = varpi[i] * n  # the propeller's angular velocity relative to the body
        drag = -veh.Km * abs(varpi[i]) * spin  # reaction opposite the spin
        arm = veh.L * ARMS[i] - np.asarray(com)
        force += thrust
        torque += np.cross(arm, thrust) + drag
        h += jr * spin
        h_dot += jr * u[i] * n
    inertia = np.asarray(veh.inertia)
    rhs = torque - np.cross(omega, h) - h_dot
    if rigid:
        rhs = rhs - np.cross(omega, inertia * omega)
    omega_dot = rhs / inertia
    acc = np.array([0, 0, -veh.g]) + R @ force / veh.m
    hat = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    return np.concatenate([x[3:6], acc, (R @ hat).ravel(order="F"), omega_dot, u])


def _random_state(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    return np.concatenate(
        [
            rng.normal(size=6),
            q.ravel(order="F"),
            rng.normal(scale=2.0, size=3),
            np.array(REQUIRED_SIGNS) * rng.uniform(150, 500, 4),
        ]
    )


@pytest.mark.parametrize("model", ["paper", "rigid"])
@pytest.mark.parametrize("jr", [0.0, 4.0e-5])
def test_plant_matches_the_geometric_model(model, jr):
    rng = np.random.default_rng(13)
    errors = ParameterErrors.of(m=0.07, Ixx=0.05, Izz=0.02, Kf=0.04, Km=-0.1, L=0.03, com_x=0.02, com_z=-0.05)
    plant = PlantOptions(model, jr, errors=errors)
    fn = build_plant(model, jr > 0, V.g)
    from tiltcas.flight.vehicles import com_offset, perturbed_vehicle

    pv, com = perturbed_vehicle(V, errors), com_offset(V, errors)
    for _ in range(5):
        alpha = rng.uniform(-1.2, 1.2, 4)
        x, u = _random_state(rng), rng.normal(scale=50, size=4)
        p = plant_parameters(V, plant, [alpha])[:, 0]
        got = np.asarray(fn(x, u, p)).ravel()
        want = geometric_rates(x, u, alpha, pv, model == "rigid", jr, com)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_paper_structure_is_the_paper_plant():
    """build_plant('paper') with the nominal vector equals Eqs. (1)-(7) of tiltcas.model.dynamics."""
    rng = np.random.default_rng(3)
    m = build_model(V)
    fn = build_plant("paper", False, V.g)
    for _ in range(3):
        alpha, x, u = rng.uniform(-1, 1, 4), _random_state(rng), rng.normal(size=4)
        p = plant_parameters(V, PlantOptions(), [alpha])[:, 0]
        np.testing.assert_allclose(
            np.asarray(fn(x, u, p)).ravel(), np.asarray(m.plant(x, u, alpha)).ravel(), rtol=1e-13, atol=1e-12
        )


def test_rigid_plant_differs_from_the_paper_by_the_gyroscopic_term():
    rng = np.random.default_rng(5)
    alpha, x, u = rng.uniform(-1, 1, 4), _random_state(rng), np.zeros(4)
    p = plant_parameters(V, PlantOptions(), [alpha])[:, 0]
    d = np.asarray(
        build_plant("rigid", False, V.g)(x, u, p) - build_plant("paper", False, V.g)(x, u, p)
    ).ravel()
    w, inertia = x[15:18], np.asarray(V.inertia)
    np.testing.assert_allclose(d[15:18], -np.cross(w, inertia * w) / inertia, rtol=1e-12)
    assert not np.any(d[:15]) and not np.any(d[18:])


# --------------------------------------------------------------------------- paper case unchanged
def test_paper_case_is_the_flight_of_before():
    """Gait 1 of the paper's case: the vehicle options' paper plant and design give the same
    bits as the default simulator, and the flight of the code before the vehicle options
    existed (tests/data/make_paper_flight.py, commit bc9ee64) within 1e-9.

    That flight solved Delta by a symbolic QR; the law now solves it from its cofactors
    (:func:`tiltcas.model.feedback.adjugate_solve`), which changes the last bits (largest
    difference 2.2e-11 in the states, up to 4e2, and 1.9e-12 in U, up to 8e2): the stored
    flight is a second solve of the same law, no longer a bit pattern to match.
    """
    ref = json.loads((DATA / "paper_gait1_flight.json").read_text())
    runs = [
        sim.run(GAIT_1, HURWITZ)
        for sim in (
            Simulator(),
            Simulator(VehicleSpec(plant=PlantOptions(), design="paper", timing=ControlTiming())),
        )
    ]
    np.testing.assert_array_equal(runs[0].x, runs[1].x)
    np.testing.assert_array_equal(runs[0].u, runs[1].u)
    r = runs[0]
    keep = np.arange(0, len(r.t), 100)
    np.testing.assert_array_equal(r.t[keep], np.array(ref["t"]))
    np.testing.assert_allclose(r.x[keep], np.array(ref["x"]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.u[keep], np.array(ref["u"]), rtol=1e-9, atol=1e-9)
    assert r.verdict.label == runs[1].verdict.label == ref["verdict"]


# --------------------------------------------------------------------------- rigid design
@pytest.mark.parametrize("jr", [0.0, 3.0e-5])
def test_rigid_design_follows_the_designed_error_dynamics_on_its_model(jr, tol):
    g = Gains((3, 4, 5), (3, 6, 8), (1, 2, 3), 10, 5, 10)
    alpha = np.array([-0.1, 0.1, -0.2, 0.1])
    x0 = np.zeros(16)
    x0[0:3] = [0.05, -0.04, 0.03]
    x0[9:12] = [0.3, 0.5, -0.4]  # large body rates: omega x I omega matters
    x0[12:16] = np.array(REQUIRED_SIGNS) * 360.0
    fb = build_feedback(V, "derived", "rigid", jr)
    grid, traj = simulate_controller_model(alpha, g, x0, 3.0, 0.1, V, design="rigid", rotor_inertia=jr)
    y0, y1, y2 = (np.asarray(a).ravel() for a in fb.outputs(x0, alpha))
    for i, (k1, k2, k3) in enumerate(g.loops().values()):
        A = np.array([[0, 1, 0], [0, 0, 1], [-k3, -k2, -k1]])
        e = np.array([(expm(A * t) @ -np.array([y0[i], y1[i], y2[i]]))[0] for t in grid])
        np.testing.assert_allclose(-traj[:, [0, 1, 2, 5][i]], e, atol=tol["error_dynamics"])
    # ...and the paper's law on the same start does not follow them (the terms matter).
    _, traj_paper = simulate_controller_model(alpha, g, x0, 3.0, 0.1, V)
    assert np.abs(traj_paper - traj).max() > 1e-2


def test_rigid_design_cancels_the_rigid_plant_better():
    """Rigid plant at large body rates: the rigid design keeps the outputs closer to the linear design."""
    cfg = SimulationConfig(duration=4.0)
    x0 = Simulator().model  # noqa: F841 - built once
    from tiltcas.model.dynamics import plant_state

    start = plant_state((-300, 300, -300, 300), omega=(1.5, -1.5, 2.0))
    errs = {}
    for design in ("paper", "rigid"):
        r = Simulator(VehicleSpec(plant=PlantOptions("rigid"), design=design)).run(
            GAIT_1, HURWITZ, start, cfg
        )
        errs[design] = np.abs(r.attitude[:, 0:2]).max()
    paper_plant = Simulator().run(GAIT_1, HURWITZ, start, cfg)
    # On the paper plant the paper law's peak attitude is the benchmark of the linear design.
    bench = np.abs(paper_plant.attitude[:, 0:2]).max()
    assert abs(errs["rigid"] - bench) < abs(errs["paper"] - bench)


# --------------------------------------------------------------------------- motor limits
def test_motor_limits_hold_and_their_active_time_is_recorded():
    lim = ActuatorLimits((280.0, 320.0), 400.0)
    sim = Simulator(VehicleSpec(plant=PlantOptions("rigid", limits=lim), design="rigid"))
    r = sim.run(GAIT_1, HURWITZ, config=SimulationConfig(duration=5.0, dt=0.005))
    mag = np.array(REQUIRED_SIGNS) * r.varpi
    # RK4 may step past a bound by at most one step's worth of acceleration.
    assert mag.min() > 280.0 - 400.0 * 0.005 - 1e-9 and mag.max() < 320.0 + 400.0 * 0.005 + 1e-9
    rates = np.diff(r.varpi, axis=0) / np.diff(r.t)[:, None]
    assert np.abs(rates).max() <= 400.0 * (1 + 1e-9)
    bt = r.to_dict()["plant"]["bound_time"]
    assert set(bt) == {"varpi_min", "varpi_max", "accel_max"}
    assert max(bt["accel_max"]) > 0.0 and all(0.0 <= s <= 5.0 for v in bt.values() for s in v)
    # Without limits the same flight needs more than 400 rad/s^2 (so the bound did act).
    free = Simulator(VehicleSpec(plant=PlantOptions("rigid"), design="rigid")).run(
        GAIT_1, HURWITZ, config=SimulationConfig(duration=5.0, dt=0.005)
    )
    assert np.abs(free.u).max() > 400.0


# --------------------------------------------------------------------------- sampled controller
def test_delay_line_applies_the_command_of_the_previous_sample():
    tm = ControlTiming(rate=100.0, delay_steps=1)
    sim = Simulator(VehicleSpec(plant=PlantOptions("rigid"), design="rigid", timing=tm))
    r = sim.run(GAIT_1, HURWITZ, config=SimulationConfig(duration=1.0, dt=0.01))
    assert len(r.t) == 101 and np.allclose(np.diff(r.t), 0.01)
    np.testing.assert_array_equal(r.u[0], np.zeros(4))  # nothing commanded before the first sample
    # The law on each sampled state (the controller's view): applied one sample later.
    law = sim.law
    model = sim.model
    nz = sim.allocation(GAIT_1)
    Fm = ca.DM(model.F.sparsity_out(0), nz[0:8])
    Tm = ca.DM(model.tau.sparsity_out(0), nz[8:16])
    for k in (1, 5, 40, 100):
        x = r.x[k - 1]
        xc = np.asarray(model.measure(x)).ravel()
        trig = ca.evalf(trig_from_rotation(ca.DM(x[6:15].reshape(3, 3, order="F"))))
        u = np.asarray(law.control_trig(xc, trig, np.zeros(16), Fm, Tm, HURWITZ.as_vector())[0]).ravel()
        np.testing.assert_array_equal(r.u[k], u)
        assert np.abs(r.u[k] - r.u[k - 1]).max() > 1e-3  # not the command of the same sample


def test_fast_sampling_approaches_the_continuous_law():
    cfg = SimulationConfig(duration=3.0, dt=0.001)
    cont = Simulator(VehicleSpec(plant=PlantOptions("rigid"), design="rigid")).run(
        GAIT_1, HURWITZ, config=cfg
    )
    errs = []
    for rate in (250.0, 1000.0):
        sim = Simulator(VehicleSpec(plant=PlantOptions("rigid"), design="rigid", timing=ControlTiming(rate)))
        r = sim.run(GAIT_1, HURWITZ, config=cfg)
        k = np.searchsorted(cont.t, r.t[-1])
        step = int(round(1000.0 / rate))
        errs.append(np.abs(r.x[:, 18:22] - cont.x[: k + 1 : step, 18:22]).max())
    assert errs[1] < errs[0]  # ZOH error shrinks with the period (first order)
    assert 2.0 < errs[0] / errs[1] < 8.0


def test_noise_is_seeded_and_gaussian():
    tm = ControlTiming(500.0, 0, 1e-3, 7)
    cfg = SimulationConfig(duration=1.0)
    a = Simulator(VehicleSpec(timing=tm)).run(GAIT_1, HURWITZ, config=cfg)
    b = Simulator(VehicleSpec(timing=tm)).run(GAIT_1, HURWITZ, config=cfg)
    c = Simulator(VehicleSpec(timing=ControlTiming(500.0, 0, 1e-3, 8))).run(GAIT_1, HURWITZ, config=cfg)
    np.testing.assert_array_equal(a.x, b.x)
    assert np.abs(a.u - c.u).max() > 0
    s = ca.SX.sym("s")
    nz, s2 = gaussian_noise(s, 2)
    gen = ca.Function("g", [s], [s2, nz]).mapaccum(5000)
    draws = np.asarray(gen(12345.0)[1]).ravel()
    assert abs(draws.mean()) < 0.05 and abs(draws.std() - 1) < 0.03
    assert kstest(draws, "norm").pvalue > 1e-3


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "build",
    [
        lambda: ActuatorLimits((500.0, 400.0)),
        lambda: ActuatorLimits((-1.0, 400.0)),
        lambda: ActuatorLimits(None, 0.0),
        lambda: PlantOptions("flexible"),
        lambda: PlantOptions("rigid", -1e-5),
        lambda: ParameterErrors.of(m=-1.0),
        lambda: ParameterErrors(((("mass"), 0.1),)),
        lambda: ControlTiming(0.0),
        lambda: ControlTiming(-5.0),
        lambda: ControlTiming(None, 1),
        lambda: ControlTiming(100.0, -1),
        lambda: ControlTiming(100.0, 0, -0.1),
        lambda: Simulator(VehicleSpec(design="exact")),
    ],
)
def test_bad_vehicle_options_raise(build):
    with pytest.raises(ParameterError):
        build()


def test_timing_must_fit_the_flight():
    cfg = SimulationConfig(duration=2.0)
    with pytest.raises(ParameterError, match="control_rate"):
        Simulator(VehicleSpec(timing=ControlTiming(0.2))).run(GAIT_1, config=cfg)
    with pytest.raises(ParameterError, match="delay_steps"):
        Simulator(VehicleSpec(timing=ControlTiming(10.0, 20))).run(GAIT_1, config=cfg)
    with pytest.raises(ParameterError, match="integrator"):
        Simulator(VehicleSpec(timing=ControlTiming(10.0))).run(
            GAIT_1, config=SimulationConfig(duration=2.0, integrator="cvodes")
        )


# --------------------------------------------------------------------------- an established simulator
def test_rigid_plant_matches_rotorpy_at_zero_tilt():
    """rotorpy's Multirotor (aerodynamics off) against our rigid plant at alpha = 0.

    rotorpy has no rotor inertia, takes positive rotor speeds with a yaw direction per
    rotor and a first-order motor model: our speeds varpi = s |varpi| map to its rotor
    speeds |varpi|, our drag reaction to rotor_directions (+1, -1, +1, -1), and our U to
    the command |varpi| + tau_m s U (so its rotor acceleration is our U).
    """
    rotorpy = pytest.importorskip("rotorpy.vehicles.multirotor")
    from scipy.spatial.transform import Rotation

    veh = Vehicle(g=9.81)  # rotorpy's gravity
    L = veh.L
    params = {
        "mass": veh.m,
        "Ixx": veh.inertia[0],
        "Iyy": veh.inertia[1],
        "Izz": veh.inertia[2],
        "Ixy": 0.0,
        "Ixz": 0.0,
        "Iyz": 0.0,
        "num_rotors": 4,
        "rotor_pos": {f"r{i + 1}": L * ARMS[i] for i in range(4)},
        "rotor_directions": np.array([1, -1, 1, -1]),
        "rotor_speed_min": 0.0,
        "rotor_speed_max": 1.0e4,
        "k_eta": veh.Kf,
        "k_m": veh.Km,
        "tau_m": 0.05,
    }
    quad = rotorpy.Multirotor(params, aero=False)
    fn = build_plant("rigid", False, veh.g)
    p = plant_parameters(veh, PlantOptions("rigid"), [(0.0, 0.0, 0.0, 0.0)])[:, 0]
    rng = np.random.default_rng(11)
    s = np.array(REQUIRED_SIGNS, float)
    for _ in range(5):
        x, u = _random_state(rng), rng.normal(scale=50, size=4)
        R = x[6:15].reshape(3, 3, order="F")
        speeds = np.abs(x[18:22])
        state = {
            "x": x[0:3],
            "v": x[3:6],
            "q": Rotation.from_matrix(R).as_quat(),
            "w": x[15:18],
            "wind": np.zeros(3),
            "rotor_speeds": speeds,
        }
        d = quad.statedot(state, {"cmd_motor_speeds": speeds + params["tau_m"] * s * u}, 0.01)
        ours = np.asarray(fn(x, u, p)).ravel()
        np.testing.assert_allclose(ours[3:6], d["vdot"], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(ours[15:18], d["wdot"], rtol=1e-10, atol=1e-9)
        # ...and the paper plant differs from it by omega x I omega (what the issue found).
        paper = np.asarray(build_plant("paper", False, veh.g)(x, u, p)).ravel()
        assert np.abs(paper[15:18] - d["wdot"]).max() > 1e-3


# --------------------------------------------------------------------------- compiled backend
def _have_cc() -> bool:
    from tiltcas.codegen import find_compiler
    from tiltcas.errors import TiltcasError

    try:
        find_compiler()
    except TiltcasError:
        return False
    return True


@pytest.mark.compiler
@pytest.mark.slow
@pytest.mark.skipif(not _have_cc(), reason="no C compiler on PATH")
def test_compiled_backend_flies_the_real_vehicle_like_sx():
    """Sampled controller, rigid plant with rotors, motor limits and noise: generated C = SX VM."""
    plant = PlantOptions("rigid", 2e-5, ActuatorLimits((250.0, 350.0), 300.0), ParameterErrors.of(m=0.02))
    kw = dict(plant=plant, design="rigid", timing=ControlTiming(200.0, 1, 1e-3, 5))
    cfg = SimulationConfig(duration=2.0, chunk=1.0)
    gaits = [GAIT_1, (-0.15, -0.1, 0.3, -0.1)]
    sx = Simulator(VehicleSpec(**kw)).run_batch(gaits, HURWITZ, config=cfg)
    cc = Simulator(VehicleSpec(**kw), backend="compiled").run_batch(gaits, HURWITZ, config=cfg)
    for a, b in zip(sx, cc, strict=True):
        np.testing.assert_allclose(b.x, a.x, rtol=1e-9, atol=1e-9)
        assert a.verdict == b.verdict
        assert a.vehicle_info["plant"]["bound_time"] == b.vehicle_info["plant"]["bound_time"]
