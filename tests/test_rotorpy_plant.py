"""The tilted-rotor RotorPy plant and the exported C law flown on it (issue 24, part 3).

References, each independent of the code under test:

- tiltcas's rigid plant (:func:`tiltcas.flight.plant.build_plant`, CasADi) for the state
  derivative of the subclass with RotorPy's extras off, states mapped explicitly between
  the conventions (quaternion <-> W_R by a closed form written here, signed <-> positive
  rotor speeds, U <-> RotorPy's motor command);
- RotorPy's stock ``Multirotor`` at alpha = 0, with its aerodynamics and wind on;
- a rotor-frame evaluation of RotorPy's aerodynamic formulas (explicit rotation of each
  rotor about its arm) for the tilted wrench with aerodynamics;
- the SX law for the ctypes-loaded C library;
- tiltcas's own Simulator (CasADi RK4, Python law) for a closed-loop flight of Gait 1,
  whose difference from the RotorPy flight must shrink in proportion to the control period.
"""

from __future__ import annotations

import numpy as np
import pytest

from tiltcas.errors import ParameterError
from tiltcas.flight.plant import build_plant, plant_parameters
from tiltcas.flight.vehicles import ParameterErrors, PlantOptions, perturbed_vehicle
from tiltcas.model.params import GAIT_1, REQUIRED_SIGNS, Gains, Vehicle

rotorpy_mr = pytest.importorskip("rotorpy.vehicles.multirotor")

from tiltcas.flight import rotorpy_plant as rp  # noqa: E402

V = Vehicle()
S = np.array(REQUIRED_SIGNS, float)
HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)


def _have_cc() -> bool:
    from tiltcas.codegen import find_compiler
    from tiltcas.errors import TiltcasError

    try:
        find_compiler()
    except TiltcasError:
        return False
    return True


def _random_state(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    return np.concatenate(
        [rng.normal(size=6), q.ravel(order="F"), rng.normal(scale=2.0, size=3), S * rng.uniform(150, 500, 4)]
    )


def _quat_matrix(q):
    """W_R of a unit quaternion [x, y, z, w] (closed form; quadratic in q)."""
    v, w = np.asarray(q[0:3]), q[3]
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return (w * w - v @ v) * np.eye(3) + 2 * np.outer(v, v) + 2 * w * K


def _rotation_rate(q, qdot):
    """d W_R / dt for q' = qdot: central difference, exact for the quadratic closed form."""
    h = 1e-3
    return (_quat_matrix(q + h * qdot) - _quat_matrix(q - h * qdot)) / (2 * h)


# --------------------------------------------------------------------------- (a) equals the rigid plant
@pytest.mark.parametrize(
    "errors",
    [
        ParameterErrors(),
        ParameterErrors.of(m=0.07, Ixx=0.05, Izz=-0.03, Kf=0.04, Km=-0.1, L=0.03, com_x=0.02),
    ],
    ids=["nominal", "perturbed"],
)
@pytest.mark.parametrize("aero", [False, True], ids=["aero-off", "aero-zero"])
def test_extras_off_the_subclass_is_tiltcas_rigid_plant(errors, aero):
    """Motor lag inverted, drag coefficients 0, no wind: RotorPy's s' equals build_plant's x' to 1e-9."""
    rng = np.random.default_rng(24)
    plant = PlantOptions("rigid", errors=errors)
    pv = perturbed_vehicle(V, errors)
    tau = 0.02  # any: the command below makes RotorPy's rotor acceleration s_i U_i
    qp = rp.quad_params_of(V, plant, tau, aero={})
    fn = build_plant("rigid", False, V.g)
    cls = rp.tilted_multirotor_class()
    for _ in range(6):
        alpha = rng.uniform(-1.2, 1.2, 4)
        x, u = _random_state(rng), rng.normal(scale=80, size=4)
        quad = cls(qp, alpha, pv, aero=aero)
        state = rp.rotorpy_state(x)
        # the conventions, explicitly: W_R of RotorPy's quaternion is tiltcas's W_R
        np.testing.assert_allclose(_quat_matrix(state["q"]), x[6:15].reshape(3, 3, order="F"), atol=1e-14)
        np.testing.assert_allclose(state["rotor_speeds"], np.abs(x[18:22]), rtol=0)
        cmd = state["rotor_speeds"] + tau * S * u
        sdot = quad._s_dot_fn(0.0, rotorpy_mr.Multirotor._pack_state(state), cmd)
        want = np.asarray(fn(x, u, plant_parameters(V, plant, [alpha])[:, 0])).ravel()
        got = np.concatenate(
            [
                sdot[0:3],
                sdot[3:6],
                _rotation_rate(state["q"], sdot[6:10]).ravel(order="F"),
                sdot[10:13],
                S * sdot[16:20],  # varpi' = s_i w_i'
            ]
        )
        scale = np.abs(want).max()
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * scale)
        # statedot (RotorPy's public path) gives the same v' and omega'
        d = quad.statedot(state, {"cmd_motor_speeds": cmd}, 0.01)
        np.testing.assert_allclose(d["vdot"], want[3:6], rtol=1e-9, atol=1e-9 * scale)
        np.testing.assert_allclose(d["wdot"], want[15:18], rtol=1e-9, atol=1e-9 * scale)
    # the round trip of the state conventions
    np.testing.assert_allclose(rp.plant_state_of(rp.rotorpy_state(x)), x, atol=1e-14)


def test_ideal_motors_hold_the_commanded_speed():
    rng = np.random.default_rng(3)
    qp = rp.quad_params_of(V, PlantOptions("rigid"), 0.0, aero={})
    quad = rp.tilted_multirotor_class()(qp, GAIT_1, V, aero=False)
    x = _random_state(rng)
    cmd = np.array([310.0, 290.0, 305.0, 295.0])
    nxt = quad.step(rp.rotorpy_state(x), {"cmd_motor_speeds": cmd}, 0.01)
    np.testing.assert_array_equal(nxt["rotor_speeds"], cmd)


# --------------------------------------------------------------------------- (b) alpha = 0 is RotorPy
def test_zero_tilt_is_rotorpys_stock_vehicle_with_aero_and_wind():
    """At alpha = 0 every term (motor lag, drag, inflow, lift, flapping, wind) is RotorPy's."""
    rng = np.random.default_rng(7)
    veh = Vehicle(g=9.81)  # RotorPy's stock vehicle has g = 9.81 fixed
    plant = PlantOptions("rigid", errors=ParameterErrors.of(com_y=0.03, m=0.05))
    aero = {**{k: v for k, v in rp.rotorpy_defaults().items() if k != "tau_m"}, "k_flap": 2e-5}
    qp = rp.quad_params_of(veh, plant, None, aero=aero)
    assert qp["k_d"] > 0 and qp["k_h"] > 0 and qp["c_Dx"] > 0 and qp["tau_m"] == 0.005
    stock = rotorpy_mr.Multirotor(qp, aero=True)
    tilted = rp.tilted_multirotor_class()(qp, (0.0,) * 4, perturbed_vehicle(veh, plant.errors), aero=True)
    for _ in range(5):
        x = _random_state(rng)
        state = rp.rotorpy_state(x, wind=rng.normal(scale=3.0, size=3))
        s = rotorpy_mr.Multirotor._pack_state(state)
        cmd = rng.uniform(200, 600, 4)
        a, b = tilted._s_dot_fn(0.0, s, cmd), stock._s_dot_fn(0.0, s, cmd)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())
    # one step of RotorPy's integrator, too
    a = tilted.step(state, {"cmd_motor_speeds": cmd}, 0.01)
    b = stock.step(state, {"cmd_motor_speeds": cmd}, 0.01)
    for k in ("x", "v", "q", "w", "rotor_speeds"):
        np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=1e-12)


def test_tilted_aero_is_rotorpys_formula_in_each_rotor_frame():
    """Each rotor's RotorPy wrench evaluated in its own frame (rotated about its arm by alpha_i)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(11)
    qp = rp.quad_params_of(
        V, PlantOptions("rigid"), None, aero={"k_d": 1e-4, "k_z": 2e-4, "k_h": 3e-3, "k_flap": 1e-5}
    )
    geo = rp.tilted_geometry(V)
    alpha = rng.uniform(-0.8, 0.8, 4)
    quad = rp.tilted_multirotor_class()(qp, alpha, V, aero=True)
    omega, v_air, speeds = rng.normal(size=3), rng.normal(scale=4, size=3), rng.uniform(200, 600, 4)
    F, M = quad.compute_body_wrench(omega, speeds, v_air)
    F_ref, M_ref = np.zeros(3), np.zeros(3)
    K = np.diag([qp["k_d"], qp["k_d"], qp["k_z"]])
    for i in range(4):
        r = geo["rotor_pos"][i]
        Ri = Rotation.from_rotvec(alpha[i] * r / np.linalg.norm(r)).as_matrix()  # rotor frame -> body
        np.testing.assert_allclose(Ri[:, 2], quad.rotor_axes[i], atol=1e-15)  # tiltcas's axis
        vl = Ri.T @ (v_air + np.cross(omega, r))  # local airspeed, rotor frame
        thrust = np.array([0, 0, qp["k_eta"] * speeds[i] ** 2 + qp["k_h"] * (vl[0] ** 2 + vl[1] ** 2)])
        H = -speeds[i] * K @ vl
        flap = -qp["k_flap"] * speeds[i] * np.cross(vl, [0.0, 0.0, 1.0])
        yaw = qp["rotor_directions"][i] * qp["k_m"] * speeds[i] ** 2 * np.array([0, 0, 1.0])
        f_body = Ri @ (thrust + H)
        F_ref += f_body
        M_ref += np.cross(r, f_body) + Ri @ (flap + yaw)
    F_ref += -np.linalg.norm(v_air) * np.diag([qp["c_Dx"], qp["c_Dy"], qp["c_Dz"]]) @ v_air
    np.testing.assert_allclose(F, F_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(M, M_ref, rtol=1e-12, atol=1e-15)


def test_geometry_is_read_off_tiltcas_matrices():
    """r_i x F_i(alpha) + d_i K_m n_i reproduces tau(alpha) at random tilts (not only at alpha = 0)."""
    import casadi as ca

    from tiltcas.model.dynamics import thrust_matrix, torque_matrix

    geo = rp.tilted_geometry(V)
    rng = np.random.default_rng(5)
    for _ in range(4):
        a = rng.uniform(-1.5, 1.5, 4)
        F = np.asarray(ca.evalf(thrust_matrix(ca.DM(a), V)))
        T = np.asarray(ca.evalf(torque_matrix(ca.DM(a), V)))
        n = rp.rotor_axes_of(a, V)
        for i in range(4):
            col = (
                np.cross(geo["rotor_pos"][i], F[:, i]) + S[i] * geo["rotor_directions"][i] * geo["k_m"] * n[i]
            )
            np.testing.assert_allclose(col, T[:, i], rtol=1e-13, atol=1e-19)
    np.testing.assert_array_equal(geo["rotor_directions"], -S)  # RotorPy's (1, -1, 1, -1)


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(plant=PlantOptions("paper")), "plant"),
        (dict(plant=PlantOptions("rigid", 1e-5)), "rotor_inertia"),
        (dict(tau_m=-0.01), "motor_time_constant"),
        (dict(tau_m=float("nan")), "motor_time_constant"),
        (dict(aero={"k_x": 1.0}), "aero"),
        (dict(aero={"k_d": -1.0}), "aero[k_d]"),
    ],
)
def test_bad_plant_is_refused(kwargs, field):
    with pytest.raises(ParameterError) as exc:
        rp.quad_params_of(V, **{"plant": PlantOptions("rigid"), **kwargs})
    assert exc.value.field == field


def test_missing_rotorpy_is_a_parameter_error_naming_it(monkeypatch, capsys):
    import sys

    from tiltcas.cli import main

    monkeypatch.setitem(sys.modules, "rotorpy.vehicles.multirotor", None)
    with pytest.raises(ParameterError, match="rotorpy"):
        rp.require_rotorpy()
    assert main(["rotorpy", "--gait", "-0.1", "0.1", "-0.2", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "rotorpy" in err and "pip install rotorpy" in err


def test_the_modules_import_without_rotorpy():
    """rotorpy is imported inside the functions only."""
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['rotorpy'] = None\n"
        "import tiltcas.flight.rotorpy_plant, tiltcas.flight.rotorpy_flight, tiltcas.cli.rotorpy\n"
        "from tiltcas.cli import build_parser; build_parser()\n"
        "assert 'scipy.integrate' not in sys.modules\n"
        "print('ok')"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and run.stdout.strip() == "ok", run.stderr


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--wind", "1", "nan", "0"], "--wind"),
        (["--wind", "1", "2"], "--wind"),
        (["--motor-time-constant", "-0.005"], "motor_time_constant"),
        (["--control-rate", "0"], "control_rate"),
        (["--duration", "3.0011"], "duration"),
        (["--law", "bogus"], "--law"),
        (["--law", "indi", "--indi-cutoff", "300"], "indi_cutoff"),  # half of 500 Hz is 250
        (["--law", "indi", "--indi-cutoff", "60", "--control-rate", "100"], "indi_cutoff"),
        (["--ki", "1", "1"], "ki"),  # the paper law has no integrator
        (["--gains", "/proc/nonexistent.toml"], "nonexistent"),
        (["--param-error", "m=2"], "param_error"),
        (["--aero-coefficient", "k_x=1"], "aero_coefficient"),
        (["--aero-coefficient", "k_d=-1"], "aero_coefficient[k_d]"),
        (["--no-aero", "--aero-coefficient", "k_d=0"], "aero_coefficient"),
        (["--vehicle", "/proc/nonexistent.toml"], "vehicle"),
    ],
)
def test_cli_bad_input_exits_2_before_work(extra, needle, capsys, monkeypatch):
    from tiltcas.cli import main
    from tiltcas.flight import rotorpy_flight

    def boom(*a, **k):  # the export and build must not start
        raise AssertionError("work started")

    monkeypatch.setattr(rotorpy_flight, "law_controller", boom)
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(["rotorpy", "--gait", "-0.1", "0.1", "-0.2", "0.1", *extra]))
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err


# --------------------------------------------------------------------------- the exported C, flown
@pytest.mark.compiler
@pytest.mark.skipif(not _have_cc(), reason="no C compiler on PATH")
def test_the_ctypes_library_is_the_exported_law():
    from tiltcas.codegen import controller_function
    from tiltcas.codegen.export import random_controller_inputs
    from tiltcas.flight.rotorpy_flight import law_controller
    from tiltcas.model.dynamics import build_model

    ctl = law_controller("paper", V)
    fn = controller_function(V, None, "rotation")
    data = random_controller_inputs(20, seed=4)
    model = build_model(V)
    for x, ref, a, g in zip(data["x"], data["ref"], data["alpha"], data["gains"], strict=True):
        R = np.asarray(model.W_R(*x[0:3]))
        xp = np.concatenate([x[3:9], R.ravel(order="F"), x[9:16]])
        u, det, cond = ctl(xp, ref, a, g)
        want = [np.asarray(o).ravel() for o in fn(xp, ref, a, g)]
        np.testing.assert_allclose(u, want[0], rtol=1e-12, atol=1e-12 * max(1.0, np.abs(want[0]).max()))
        assert det == pytest.approx(float(want[1][0]), rel=1e-12)
        assert cond == pytest.approx(float(want[2][0]), rel=1e-10)


@pytest.mark.slow
@pytest.mark.compiler
@pytest.mark.skipif(not _have_cc(), reason="no C compiler on PATH")
def test_gait1_on_rotorpy_converges_to_tiltcas_simulator_with_the_control_period():
    """Ideal motors, no drag, no wind: the RotorPy flight of the exported C law is tiltcas's
    sampled flight (rigid plant, U held over each period) up to the dynamic extension's
    staircase, an O(T) difference: halving T halves it.

    Measured over the first 2 s (Hurwitz gains (3, 3, 1)): max attitude difference
    5.5e-3 rad at 250 Hz and 2.7e-3 rad at 500 Hz (ratio 2.00), altitude 5.6e-3 / 2.8e-3 m.
    """
    from tiltcas.flight.rotorpy_flight import RotorpyOptions, fly_rotorpy
    from tiltcas.flight.simulator import Simulator
    from tiltcas.flight.vehicles import ControlTiming, VehicleSpec
    from tiltcas.model.params import SimulationConfig

    errs = {}
    for rate in (250.0, 500.0):
        f = fly_rotorpy(GAIT_1, HURWITZ, options=RotorpyOptions(0.0, False), duration=2.0, control_rate=rate)
        ref = Simulator(VehicleSpec(plant=PlantOptions("rigid"), timing=ControlTiming(rate))).run(
            GAIT_1, HURWITZ, config=SimulationConfig(duration=2.0, dt=1.0 / rate)
        )
        a = f.result
        assert len(a.t) == len(ref.t) == int(2.0 * rate) + 1
        np.testing.assert_allclose(a.t, ref.t, atol=1e-12)
        errs[rate] = (
            np.abs(a.attitude - ref.attitude).max(),
            np.abs(a.z - ref.z).max(),
            np.abs(a.varpi - ref.varpi).max(),
        )
        # a real flight: the attitude moves by tenths of a radian, the speeds by tens of rad/s
        assert np.abs(ref.attitude).max() > 0.3 and np.ptp(ref.varpi, axis=0).min() > 20.0
        d = f.to_dict()
        assert set(ref.to_dict()) <= set(d) and d["integrator"] == "rotorpy:RK45"
    for k in range(3):
        ratio = errs[250.0][k] / errs[500.0][k]
        assert 1.8 < ratio < 2.2, f"quantity {k}: ratio {ratio:.3f}, errors {errs}"
    att, z, _ = errs[500.0]
    assert att < 4e-3 and z < 4e-3, errs


@pytest.mark.compiler
@pytest.mark.skipif(not _have_cc(), reason="no C compiler on PATH")
@pytest.mark.parametrize("name", ["integral", "indi"])
def test_the_ctypes_library_of_a_law_with_state_is_the_exported_law(name):
    """init, command and the in-place update through ctypes equal the SX Functions (1e-12)."""
    from tiltcas.codegen.export import random_law_inputs
    from tiltcas.codegen.functions import law_functions
    from tiltcas.flight.law_export import sampled_law_functions
    from tiltcas.flight.rotorpy_flight import law_controller
    from tiltcas.model.laws import ControlLaw

    law = ControlLaw(name, ki=(0.3, 0.4, 0.5, 0.6)) if name == "integral" else ControlLaw(name, cutoff=7.0)
    ctl = law_controller(law, V)
    assert ctl.law == name and ctl.needs_accelerometer == (name == "indi")
    cmd, upd, init = law_functions(*sampled_law_functions(law, V), name, V)
    d = random_law_inputs(20, 8, name, law.n_states, V)
    p = law.params()
    for i in range(20):
        xp, f_b = d["xp"][i], d["f_b"][i]
        meas = [xp, f_b] if name == "indi" else [xp]
        ctl.start(xp, f_b)
        np.testing.assert_allclose(ctl.s, np.asarray(init(*meas)).ravel(), rtol=1e-12, atol=1e-12)
        ctl.s[:] = d["s"][i]  # any state: the C reads the runner's array
        ins = [*meas, d["s"][i], d["ref"][i], d["alpha"][i], d["gains"][i], p]
        u, det, cond = ctl(xp, d["ref"][i], d["alpha"][i], d["gains"][i], f_b)
        want = [np.asarray(o).ravel() for o in cmd(*ins)]
        np.testing.assert_allclose(u, want[0], rtol=1e-12, atol=1e-12 * max(1.0, np.abs(want[0]).max()))
        assert det == pytest.approx(float(want[1][0]), rel=1e-12)
        ctl.advance(d["u_held"][i], d["u_applied"][i], d["dt"][i])
        s_next = np.asarray(upd(*ins, d["u_held"][i], d["u_applied"][i], d["dt"][i])).ravel()
        np.testing.assert_allclose(ctl.s, s_next, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(s_next).max()))


@pytest.mark.slow
@pytest.mark.compiler
@pytest.mark.skipif(not _have_cc(), reason="no C compiler on PATH")
@pytest.mark.parametrize(
    "name, att_tol, z_tol",
    [("integral", 2.5e-3, 3e-3), ("indi", 5e-4, 4e-3)],
)
def test_gait1_with_a_law_with_state_on_rotorpy_converges_to_tiltcas_simulator(name, att_tol, z_tol):
    """The integral and INDI laws, exported as C with their state, on RotorPy with ideal
    motors and no drag or wind, against tiltcas's sampled Simulator (rigid plant, U held,
    the same law in Python): the difference is the dynamic extension's staircase, O(T).

    Measured over the first 2 s (the laws' pole-placement gains): integral, attitude
    3.5e-3 / 1.75e-3 rad and Z 4.2e-3 / 2.1e-3 m at 250 / 500 Hz (ratio 2.00); INDI,
    attitude 6.4e-4 / 3.0e-4 rad (2.11), Z 5.6e-3 / 2.8e-3 m (1.99), speeds 0.45 / 0.21 rad/s (2.15).
    """
    from tiltcas.flight.rotorpy_flight import RotorpyOptions, fly_rotorpy
    from tiltcas.flight.simulator import Simulator
    from tiltcas.flight.vehicles import ControlTiming, VehicleSpec
    from tiltcas.model.laws import ControlLaw, default_gains
    from tiltcas.model.params import SimulationConfig

    law, gains = ControlLaw(name), default_gains(name)[0]
    errs = {}
    for rate in (250.0, 500.0):
        f = fly_rotorpy(
            GAIT_1, gains, law=law, options=RotorpyOptions(0.0, False), duration=2.0, control_rate=rate
        )
        ref = Simulator(VehicleSpec(plant=PlantOptions("rigid"), timing=ControlTiming(rate)), law=law).run(
            GAIT_1, gains, config=SimulationConfig(duration=2.0, dt=1.0 / rate)
        )
        a = f.result
        assert len(a.t) == len(ref.t) == int(2.0 * rate) + 1
        errs[rate] = (
            np.abs(a.attitude - ref.attitude).max(),
            np.abs(a.z - ref.z).max(),
            np.abs(a.varpi - ref.varpi).max(),
        )
        assert np.abs(ref.attitude).max() > 0.02 and np.ptp(ref.varpi, axis=0).min() > 20.0  # a real flight
        d = f.to_dict()
        assert set(ref.to_dict()) <= set(d) and d["law"] == law.to_dict() and d["rotorpy"]["law"] == name
        assert a.verdict.cause == ref.verdict.cause
    for k in range(3):
        ratio = errs[250.0][k] / errs[500.0][k]
        assert 1.8 < ratio < 2.3, f"quantity {k}: ratio {ratio:.3f}, errors {errs}"
    att, z, _ = errs[500.0]
    assert att < att_tol and z < z_tol, errs


@pytest.mark.compiler
@pytest.mark.skipif(not _have_cc(), reason="no C compiler on PATH")
def test_cli_json_has_the_keys_of_simulate(capsys):
    import json

    from tiltcas.cli import main

    short = ["--gait", "-0.1", "0.1", "-0.2", "0.1", "--duration", "0.2", "--settle-window", "0.2", "--json"]
    assert main(["simulate", *short, "--backend", "sx"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert main(["rotorpy", *short, "--control-rate", "100", "--wind", "1", "0", "0"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert set(sim) <= set(got), set(sim) - set(got)
    assert got["dt"] == 0.01 and got["t_end"] == pytest.approx(0.2) and got["integrator"] == "rotorpy:RK45"
    assert got["rotorpy"]["tau_m"] == 0.005 and got["rotorpy"]["wind"] == [1.0, 0.0, 0.0]
    assert got["plant"]["model"] == "rotorpy" and got["design"]["timing"]["rate"] == 100.0
    assert got["verdict"] in ("stable", "unstable") and got["start"] == "paper"


@pytest.mark.compiler
@pytest.mark.skipif(not _have_cc(), reason="no C compiler on PATH")
def test_cli_with_a_law_with_state_has_the_keys_and_law_of_simulate(capsys):
    import json

    from tiltcas.cli import main

    short = ["--gait", "-0.1", "0.1", "-0.2", "0.1", "--duration", "0.2", "--settle-window", "0.2", "--json"]
    law = ["--law", "indi", "--indi-cutoff", "4", "--control-rate", "100"]
    assert main(["simulate", *short, *law, "--plant", "rigid", "--backend", "sx"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert main(["rotorpy", *short, *law, "--motor-time-constant", "0", "--no-aero"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert set(sim) <= set(got), set(sim) - set(got)
    assert (
        got["law"] == sim["law"] == {"name": "indi", "cutoff_hz": 4.0, "damping": pytest.approx(0.70710678)}
    )
    assert got["design"]["law"] == sim["design"]["law"] and got["rotorpy"]["law"] == "indi"
    assert got["gain_analysis"] == sim["gain_analysis"]
    # the same law on a plant that differs by the dynamic extension's staircase only: close
    assert got["final"]["Z"] == pytest.approx(sim["final"]["Z"], abs=5e-3)
