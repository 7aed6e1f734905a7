"""``tiltcas compare`` on a real vehicle: the eight-input plant options (issue 13, item 4).

The eight-input plant is checked against a model written here from the geometry (rotor i
at L times its arm direction, its axis e_z rotated by alpha_i about the arm, thrust along
the axis, drag reaction opposite the spin, spin momentum J_r varpi_i n_i(alpha_i) whose
rate has the term of the turning axis, Euler's rigid-body equation), not from
tiltcas.model.dynamics; the paper's case against the comparison made before the options existed
(tests/data/make_compare_paper.py).
"""

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from tiltcas.cli import main
from tiltcas.flight.vehicles import (
    ActuatorLimits,
    ControlTiming,
    ParameterErrors,
    PlantOptions,
    VehicleSpec,
    com_offset,
    perturbed_vehicle,
)
from tiltcas.model.params import REQUIRED_SIGNS, SimulationConfig, StabilityCriteria, Vehicle
from tiltcas.overactuated.compare import Comparison
from tiltcas.overactuated.config import AUTHORS_DT
from tiltcas.overactuated.model import build_oa_model
from tiltcas.overactuated.plant import build_oa_plant, noisy_measurement
from tiltcas.overactuated.simulate import Command, SampledLoop

DATA = Path(__file__).parent / "data"
V = Vehicle()
ARMS = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], float)  # rotors 1..4


def _rot(axis, angle):
    """Rodrigues rotation matrix about a unit axis."""
    k = np.asarray(axis, float)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def euler_rates(x, u, veh, rigid, jr, com, reaction=True):
    """x' of the eight-input layout (w = varpi |varpi| and alpha as states) from first principles.

    ``reaction=False`` leaves out h' (the rigid design model of the FL laws).
    """
    R = x[6:15].reshape(3, 3, order="F")
    omega, w, alpha = x[15:18], x[18:22], x[22:26]
    dw, dalpha = u[0:4], u[4:8]
    varpi = np.sign(w) * np.sqrt(np.abs(w))
    eps = np.array(REQUIRED_SIGNS, float)
    force, torque, h, h_dot = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
    for i in range(4):
        n = _rot(ARMS[i], alpha[i]) @ np.array([0.0, 0.0, 1.0])
        n_dot = np.cross(ARMS[i], n) * dalpha[i]  # the axis turns about the arm
        thrust = veh.Kf * eps[i] * w[i] * n
        drag = -veh.Km * abs(varpi[i]) * varpi[i] * n
        force += thrust
        torque += np.cross(veh.L * ARMS[i] - np.asarray(com), thrust) + drag
        h += jr * varpi[i] * n
        h_dot += jr * (dw[i] / (2 * abs(varpi[i])) * n + varpi[i] * n_dot)
    inertia = np.asarray(veh.inertia)
    rhs = torque - np.cross(omega, h) - (h_dot if reaction else 0.0)
    rhs = rhs - (np.cross(omega, inertia * omega) if rigid else 0.0)
    hat = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    acc = np.array([0, 0, -veh.g]) + R @ force / veh.m
    return np.concatenate([x[3:6], acc, (R @ hat).ravel(order="F"), rhs / inertia, dw, dalpha])


def _random_state(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    varpi = np.array(REQUIRED_SIGNS) * rng.uniform(150, 500, 4)
    return np.concatenate(
        [rng.normal(size=6), q.ravel(order="F"), rng.normal(scale=2.0, size=3), varpi * np.abs(varpi)]
        + [rng.uniform(-1.2, 1.2, 4)]
    )


def _cli_json(args):
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(args) == 0
    return json.loads(buf.getvalue())


@pytest.mark.parametrize("model,jr", [("paper", 4.0e-5), ("rigid", 0.0), ("rigid", 4.0e-5)])
def test_oa_plant_matches_euler_equation_at_random_states(model, jr):
    rng = np.random.default_rng(63)
    errors = ParameterErrors.of(
        m=0.07, Iyy=-0.04, Izz=0.03, Kf=0.05, Km=-0.08, L=0.02, com_y=0.03, com_z=-0.04
    )
    plant = PlantOptions(model, jr, errors=errors)
    fn = build_oa_plant(V, plant)
    pv, com = perturbed_vehicle(V, errors), com_offset(V, errors)
    for _ in range(6):
        x = _random_state(rng)
        u = np.r_[rng.normal(scale=3e4, size=4), rng.normal(scale=5.0, size=4)]
        got = np.asarray(fn(x, u)).ravel()
        want = euler_rates(x, u, pv, model == "rigid", jr, com)
        np.testing.assert_allclose(
            got[15:18], want[15:18], rtol=1e-11, atol=1e-11 * np.abs(want[15:18]).max()
        )
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11 * np.abs(want).max())


@pytest.mark.parametrize("jr", [0.0, 4.0e-5])
def test_rigid_design_models_have_the_plants_rigid_body_terms(jr):
    """--design rigid: the eight-input design models against Euler's equation from the geometry.

    The FL laws' model (both layouts) has omega x I omega and the gyroscopic torque
    omega x h but not h'; the NMPC's prediction model has h' too, as the plant has.
    """
    from tiltcas.overactuated.nmpc import prediction_plant

    rng = np.random.default_rng(64)
    model = build_oa_model(V, "rigid", jr)
    pred = prediction_plant(V, "rigid", jr)
    assert prediction_plant(V) is build_oa_model(V).plant
    for _ in range(6):
        x = _random_state(rng)
        u = np.r_[rng.normal(scale=3e4, size=4), rng.normal(scale=5.0, size=4)]
        for fn, reaction in ((model.plant, False), (pred, True)):
            got = np.asarray(fn(x, u)).ravel()
            want = euler_rates(x, u, V, True, jr, (0.0, 0.0, 0.0), reaction)
            np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11 * np.abs(want).max())
        # the Euler-angle layout (Eq. (8)) has the same body acceleration
        xe = np.asarray(model.to_euler(x)).ravel()
        np.testing.assert_allclose(
            np.asarray(model.euler_model(xe, u)).ravel()[9:12],
            np.asarray(model.plant(x, u)).ravel()[15:18],
            rtol=1e-12,
            atol=1e-12,
        )


def _designed_response(y0, y1, y2, gains, t):
    """y(t) of the designed error ODE (y''' + k1 y'' + k2 y' + k3 y = 0) per output, by expm.

    ``t`` is a uniform grid from 0: the state is propagated by expm(A dt) step by step.
    """
    from scipy.linalg import expm

    dt = t[1] - t[0]
    np.testing.assert_allclose(np.diff(t), dt, rtol=1e-9)
    out = np.empty((len(t), len(gains)))
    for i, (k1, k2, k3) in enumerate(gains):
        step = expm(np.array([[0, 1, 0], [0, 0, 1], [-k3, -k2, -k1]]) * dt)
        z = np.array([y0[i], y1[i], y2[i]])
        for k in range(len(t)):
            out[k, i] = z[0]
            z = step @ z
    return out


def _body_rate_start(speed=330.0, attitude=(0.05, -0.04, 0.03)):
    from tiltcas.overactuated.model import oa_state

    return oa_state(
        tuple(s * speed for s in REQUIRED_SIGNS),
        alpha=(0.1, -0.1, 0.05, 0.0),
        attitude=attitude,
        omega=(1.5, -1.5, 2.0),
    )


def test_rigid_design_follows_the_designed_dynamics_on_the_rigid_plant_where_the_paper_law_does_not():
    """Rigid plant (J_r = 0), the same start with large body rates, both designs of one law.

    The position-attitude law with the exact chain (its outputs p and a = 1/2 vee(R - R^T)
    have exact Lie derivatives, so the designed error ODE holds in closed loop on the
    design model) is flown with RK4 for 0.3 s; the outputs, read from the states, are
    compared with the designed linear response (expm) from the same initial chain. With
    the rigid design the plant is the design model: the attitude follows the design to the
    integration error (the position rows, the same in both designs, show its size); the
    paper's law does not. Measured (dt 1e-4 s): attitude deviation 4.0e-5, 9.5e-6, 8.2e-5
    rad (rigid) against 4.5e-2, 7.8e-2, 1.9e-2 rad (paper); position 1e-5 .. 3e-4 m (both).
    """
    from tiltcas.overactuated.config import OAGains
    from tiltcas.overactuated.simulate import FLLoop

    x0 = _body_rate_start()
    gains = OAGains()
    plant = build_oa_plant(V, PlantOptions("rigid"))
    dev = {}
    for design in ("paper", "rigid"):
        loop = FLLoop(V, "position_attitude", "exact", plant=plant, design=design)
        f = loop.run(x0, gains, SimulationConfig(duration=0.3, dt=1e-4, chunk=0.1))
        assert f.t[-1] == pytest.approx(0.3)  # flown to the end (no stability event cut it)
        R = f.states[:, 6:15].reshape(-1, 3, 3, order="F")
        a = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
        y0, y1, y2 = (np.asarray(v).ravel() for v in loop.law.outputs(x0))
        want = _designed_response(y0, y1, y2, [gains.position] * 3 + [gains.attitude] * 3, f.t)
        dev[design] = np.abs(np.c_[f.states[:, 0:3], a] - want).max(axis=0)
    # the position chain is the same in both designs (no omega' in it)
    np.testing.assert_allclose(dev["rigid"][:3], dev["paper"][:3], rtol=0.2)
    assert np.all(dev["rigid"][3:] < dev["paper"][3:]), dev
    # the rigid law's attitude is as close to the design as the position (integration error)
    assert dev["rigid"][3:].max() < 10 * dev["rigid"][:3].max() < dev["paper"][3:].min(), dev


def test_qp_allocation_of_the_rigid_design_cancels_the_rigid_plant():
    """oafl_qp --design rigid: with no bound active its command makes the rigid plant's y''' = v.

    At a state with body rates, the QP's command of each design is applied to the rigid
    plant (J_r = 0). The plant's true y'' (acceleration and omega' of Euler's equation,
    :func:`euler_rates` from the geometry) is differentiated along the plant's flow
    (central differences): the rigid design achieves its v, the paper design misses its v.
    """
    from tiltcas.overactuated.allocation import QPFLController
    from tiltcas.overactuated.config import AllocationLimits, OAGains
    from tiltcas.overactuated.fl import build_oa_feedback

    plant = build_oa_plant(V, PlantOptions("rigid"))
    x = _body_rate_start(350.0, (0.01, -0.01, 0.01))

    def y2_true(z):  # (p'', omega'): the authors' chain on the plant; no u in them at J_r = 0
        r = euler_rates(z, np.zeros(8), V, True, 0.0, (0.0, 0.0, 0.0))
        return np.r_[r[3:6], r[15:18]]

    miss = {}
    for design in ("paper", "rigid"):
        qp = QPFLController(V, limits=AllocationLimits.none(), design=design)
        cmd = qp.command(0.0, x)
        assert cmd.ok and cmd.status == "solved"
        law = build_oa_feedback(V, "position_attitude", "authors", design)
        v = np.asarray(law.control(x, np.zeros(24), OAGains().as_vector(), np.ones(8))[3]).ravel()
        xd = np.asarray(plant(x, cmd.u)).ravel()
        h = 1e-7
        y3 = (y2_true(x + h * xd) - y2_true(x - h * xd)) / (2 * h)
        miss[design] = np.abs(y3 - v)[3:].max() / np.abs(v[3:]).max()
    # OSQP's eps 1e-7 (balanced units) bounds the rigid design's miss; the paper's misses
    # by the omega x I omega it leaves out
    assert miss["rigid"] < 1e-5 < miss["paper"], miss


@pytest.mark.parametrize("controller", ["oafl", "oafl_attalt", "oafl_qp", "nmpc", "nmpc_hpipm"])
def test_compare_flies_each_eight_input_controller_on_the_rigid_design(controller):
    """compare --plant rigid --rotor-inertia J --design rigid: the controller is the rigid one.

    The first command of the comparison's flight is the rigid-design controller's (built
    here directly) and differs from the paper-design comparison's; the run's design block
    names the model and its rotor terms.
    """
    from tiltcas.overactuated.compare import oa_start_state
    from tiltcas.overactuated.vehicle_compare import rotor_terms_of, vehicle_blocks_of

    jr = 3e-6
    spec = VehicleSpec(plant=PlantOptions("rigid", jr), design="rigid")
    duration = 0.04 if controller.startswith("nmpc") else 0.01
    whole = StabilityCriteria(settle_window=duration)  # a short flight, judged whole
    comp = Comparison(spec=spec, criteria=whole)
    paper = Comparison(spec=VehicleSpec(plant=PlantOptions("rigid", jr)), criteria=whole)
    f = comp.fly(controller, "perturbed", "rk4", duration)
    g = paper.fly(controller, "perturbed", "rk4", duration)
    x0 = oa_start_state("perturbed")
    if controller.startswith("oafl") and controller != "oafl_qp":
        from tiltcas.overactuated.config import OAGains
        from tiltcas.overactuated.fl import build_oa_feedback

        outputs = "position_attitude" if controller == "oafl" else "attitude_altitude"
        law = build_oa_feedback(V, outputs, "authors", "rigid", jr)
        ref = np.zeros(4 * law.n_y)
        u0 = np.asarray(law.control(x0, ref, OAGains().as_vector(), np.ones(8))[0]).ravel()
    elif controller == "oafl_qp":
        from tiltcas.overactuated.allocation import QPFLController

        u0 = QPFLController(V, design="rigid", rotor_inertia=jr).command(0.0, x0).u
    else:
        from tiltcas.overactuated.nmpc_condensed import CondensedRTI
        from tiltcas.overactuated.nmpc_hpipm import StructuredRTI

        cls = CondensedRTI if controller == "nmpc" else StructuredRTI  # nmpc: the condensed RTI at N = 10
        ctrl = cls(V, comp.nmpc_config, design="rigid", rotor_inertia=jr)
        ctrl.reset()
        u0 = ctrl.command(0.0, x0).u
    np.testing.assert_allclose(f.inputs[0], u0, rtol=1e-9, atol=1e-9 * np.abs(u0).max())
    n = min(len(f.t), len(g.t))
    assert not np.allclose(f.inputs[:n], g.inputs[:n], rtol=1e-9, atol=0.0)  # the designs fly apart
    run = comp.run([controller], ["perturbed"], ["rk4"], duration)[0]
    design = vehicle_blocks_of(spec, run, 1e-2)["design"]
    assert design["model"] == "rigid" and design["rotor_inertia"] == jr
    want = ["gyroscopic", "reaction"] if controller.startswith("nmpc") else ["gyroscopic"]
    assert design["rotor_terms"] == want == rotor_terms_of(spec, controller)


def test_paper_options_give_the_paper_plant_and_the_old_numbers(monkeypatch):
    assert build_oa_plant(V, PlantOptions()) is build_oa_model(V).plant
    ref = json.loads((DATA / "compare_paper.json").read_text())
    # The reference flights (0.03 s) are shorter than the 2 s settling window, which compare now
    # refuses; ``compare`` has no --settle-window, so its comparison judges them whole here, as
    # when the file was made (the numbers are the point of this test, not the verdict rule).
    init = Comparison.__init__

    def judged_whole(self, *args, **kwargs):
        init(self, *args, **{**kwargs, "criteria": StabilityCriteria(settle_window=0.03)})

    monkeypatch.setattr(Comparison, "__init__", judged_whole)
    got = _cli_json(ref["args"])
    assert got["vehicle"] == VehicleSpec().to_dict()
    for old, new in zip(ref["runs"], got["runs"], strict=True):
        assert new["plant"]["bound_time"] is None and new["design"]["model"] == "paper"
        for k, v in old.items():
            # Equal to round-off (measured bit for bit on the machine that made the file; a
            # change of the plant moves these metrics by far more). The round-off shifts of
            # the perturbed reruns are themselves round-off, and so are the eigenvalues that
            # are zero but for rounding in the RK4 check (LAPACK on another CPU gives -3e-18
            # for -1e-18): both equal to 1e-9 in absolute terms.
            atol = 1e-9 if k in ("sensitivity", "stiffness") else 0.0
            _assert_close(new[k], v, atol, (old["controller"], k))


def _assert_close(new, old, atol: float, where) -> None:
    """``new == old`` in structure, with floats equal to rel 1e-9 (plus ``atol``)."""
    if isinstance(old, dict):
        assert isinstance(new, dict) and new.keys() == old.keys(), where
        for k in old:
            _assert_close(new[k], old[k], atol, (*where, k))
    elif isinstance(old, list):
        assert isinstance(new, list) and len(new) == len(old), where
        for a, b in zip(new, old, strict=True):
            _assert_close(a, b, atol, where)
    elif isinstance(old, float) and not isinstance(old, bool):
        assert new == pytest.approx(old, rel=1e-9, abs=atol + 1e-300), where
    else:
        assert new == old, where


def test_motor_limits_hold_on_the_eight_input_plant_and_their_time_is_recorded():
    a_max = 2.0e4
    spec = VehicleSpec(plant=PlantOptions("rigid", limits=ActuatorLimits((100.0, 1000.0), a_max)))
    comp = Comparison(spec=spec, criteria=StabilityCriteria(settle_window=0.01))  # short, judged whole
    f = comp.fly("oafl", "perturbed", "rk4", 0.01)
    # the applied speed rate, from the states, never exceeds the bound the command does
    applied = np.abs(np.diff(f.varpi, axis=0)) / AUTHORS_DT
    assert applied.max() <= a_max * (1 + 1e-6)
    assert np.abs(f.varpi_dot).max() > 2 * a_max  # the law asked for more
    gait_run, run = comp.run(["gait1", "oafl"], ["perturbed"], ["rk4"], 0.01, sensitivity=True)
    for r in (gait_run, run):  # the stiffness check along the runs uses the real plant's Jacobian
        assert r.stiffness is not None and np.isfinite(r.stiffness.max_abs_h_lambda)
    from tiltcas.overactuated.vehicle_compare import vehicle_blocks_of

    bt = vehicle_blocks_of(spec, run, 1e-2)["plant"]["bound_time"]
    asked = (np.abs(f.varpi_dot) > a_max).sum(axis=0) * AUTHORS_DT
    np.testing.assert_allclose(bt["accel_max"], asked, rtol=0, atol=1e-15)
    assert max(bt["accel_max"]) > 0 and max(bt["varpi_max"]) == 0


class _Ramp:
    """A controller whose k-th command is k * 1e-3 on every input; records what it sees."""

    sample_time = 2e-3

    def reset(self):
        self.k, self.seen = 0, []

    def command(self, t, x):
        self.seen.append(np.array(x))
        self.k += 1
        return Command(np.full(8, (self.k - 1) * 1e-3), True, "solved", 0.0)


def test_sampled_loop_delay_and_seeded_noise():
    from tiltcas.overactuated.compare import oa_start_state

    x0 = oa_start_state("perturbed")
    cfg = SimulationConfig(duration=0.02, dt=AUTHORS_DT)
    runs = {}
    for key, tm in {
        "plain": None,
        "delay": ControlTiming(rate=500.0, delay_steps=2),
        "noise": ControlTiming(rate=500.0, noise=1e-2, seed=4),
        "noise_again": ControlTiming(rate=500.0, noise=1e-2, seed=4),
        "noise_other": ControlTiming(rate=500.0, noise=1e-2, seed=5),
    }.items():
        c = _Ramp()
        runs[key] = (SampledLoop(V, timing=tm).run(c, x0, cfg), c)
    held = lambda f: f.inputs[:-1:20, 0]  # noqa: E731  (one sample of 2 ms = 20 plant steps)
    np.testing.assert_array_equal(held(runs["plain"][0]), np.arange(10) * 1e-3)
    np.testing.assert_array_equal(held(runs["delay"][0]), np.r_[0.0, 0.0, np.arange(8) * 1e-3])
    # noise: what the controller saw differs from the state by N(0, sigma) on p, q, r and Z
    f, c = runs["noise"]
    seen, true = np.array(c.seen), f.states[:-1:20]
    d = np.r_[(seen - true)[:, 15:18].ravel(), (seen - true)[:, 2]]
    assert 0.4e-2 < d.std() < 1.8e-2 and np.abs(d).max() < 6e-2
    np.testing.assert_array_equal(seen[:, 22:26], true[:, 22:26])  # tilts and w are not perturbed
    np.testing.assert_array_equal(seen, np.array(runs["noise_again"][1].seen))
    assert not np.array_equal(seen, np.array(runs["noise_other"][1].seen))
    # the measured attitude is still a rotation
    R = seen[3, 6:15].reshape(3, 3, order="F")
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert noisy_measurement().name() == "oa_noisy_measurement"


def test_discrete_compare_flies_the_sampled_laws_and_echoes_the_vehicle():
    # at least the 2 s settling window: compare judges its flights (and has no --settle-window)
    args = ["compare", "--controllers", "gait1", "oafl", "--starts", "perturbed", "--duration", "2"]
    args += ["--no-progress", "--json", "--plant", "rigid", "--control-rate", "500"]
    args += ["--delay-steps", "1", "--noise", "1e-3", "--seed", "7", "--rotor-inertia", "3e-6"]
    got = _cli_json(args)
    assert [r["integrator"] for r in got["runs"]] == ["rk4", "rk4"]  # sampled: RK4 only
    for r in got["runs"]:
        assert r["plant"]["model"] == "rigid" and r["plant"]["rotor_inertia"] == 3e-6
        assert r["design"]["timing"] == {"rate": 500.0, "delay_steps": 1, "noise": 1e-3, "seed": 7}
        assert r["design"]["sample_time"] == pytest.approx(2e-3, rel=1e-12)
        assert r["fixed_step_trusted"] in (True, False) and r["sensitivity"]["seed"] >= 0
    assert got["vehicle"]["plant"]["model"] == "rigid"


@pytest.mark.parametrize(
    "extra, names",
    [
        (["--delay-steps", "1"], "control_rate"),
        (["--control-rate", "0"], "control_rate"),
        (["--control-rate", "0.5"], "control_rate"),
        (["--control-rate", "5e-324"], "control_rate"),  # slower than one sample per 1 s flight
        (["--control-rate", "300"], "control_rate"),  # 1/300 s is not a whole number of 1e-4 s
        (["--control-rate", "500", "--delay-steps", "500"], "delay_steps"),
        (["--control-rate", "500", "--integrators", "cvodes"], "integrator"),
        (["--control-rate", "500", "--controllers", "nmpc"], "control_rate"),
        (["--plant", "rigid", "--allocation", "cbf-qp"], "allocation"),
        (["--param-error", "m=1.5"], "param_error"),
        (["--motor-limits", "900", "100"], "varpi_min"),
        (["--rotor-inertia", "-1"], "rotor_inertia"),
    ],
)
def test_bad_vehicle_options_exit_2_before_any_flight(extra, names, capsys):
    base = ["compare", "--controllers", "gait1", "oafl", "--duration", "1", "--no-progress"]
    assert main(base + extra) == 2
    err = capsys.readouterr().err
    assert names in err
