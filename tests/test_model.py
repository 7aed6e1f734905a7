import casadi as ca
import numpy as np
import pytest

from tiltcas.model.dynamics import build_model, euler_zyx, plant_state, rotation_zyx
from tiltcas.model.params import Vehicle

RNG = np.random.default_rng(1)


def test_thrust_and_torque_at_zero_tilt_are_the_quadrotor_matrices():
    v = Vehicle()
    m = build_model(v)
    F = np.asarray(m.F([0, 0, 0, 0]))
    T = np.asarray(m.tau([0, 0, 0, 0]))
    lk, kf, km = v.L * v.Kf, v.Kf, v.Km
    np.testing.assert_allclose(F, [[0, 0, 0, 0], [0, 0, 0, 0], [-kf, kf, -kf, kf]], rtol=0, atol=0)
    np.testing.assert_allclose(
        T, [[0, lk, 0, -lk], [lk, 0, -lk, 0], [-km, -km, -km, -km]], rtol=0, atol=1e-30
    )


def test_rotation_matrix_is_rz_ry_rx_and_euler_inverts_it():
    for _ in range(20):
        phi, theta, psi = RNG.uniform(-1.4, 1.4, 3)
        R = np.asarray(ca.evalf(rotation_zyx(phi, theta, psi)))
        rx = np.array([[1, 0, 0], [0, np.cos(phi), -np.sin(phi)], [0, np.sin(phi), np.cos(phi)]])
        ry = np.array([[np.cos(theta), 0, np.sin(theta)], [0, 1, 0], [-np.sin(theta), 0, np.cos(theta)]])
        rz = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
        np.testing.assert_allclose(R, rz @ ry @ rx, atol=1e-15)
        np.testing.assert_allclose(
            np.asarray(ca.evalf(euler_zyx(ca.DM(R)))).ravel(), [phi, theta, psi], atol=1e-12
        )


def test_plant_rotation_kinematics_and_translational_dynamics():
    v = Vehicle()
    m = build_model(v)
    alpha = RNG.uniform(-0.5, 0.5, 4)
    varpi = np.array([-320.0, 310.0, -290.0, 305.0])
    omega = np.array([0.1, -0.2, 0.3])
    x = np.array(plant_state(tuple(varpi), attitude=(0.1, -0.2, 0.3), omega=tuple(omega)))
    u = RNG.normal(size=4)
    xdot = np.asarray(m.plant(x, u, alpha)).ravel()
    R = x[6:15].reshape(3, 3, order="F")
    w = varpi * np.abs(varpi)
    F = np.asarray(m.F(alpha))
    T = np.asarray(m.tau(alpha))
    hat = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    np.testing.assert_allclose(xdot[3:6], [0, 0, -v.g] + R @ F @ w / v.m, rtol=1e-13)
    np.testing.assert_allclose(xdot[6:15], (R @ hat).ravel(order="F"), rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(xdot[15:18], (T @ w) / np.array(v.inertia), rtol=1e-13)
    np.testing.assert_allclose(xdot[18:22], u, rtol=0)


def test_controller_model_uses_euler_rates_equal_to_body_rates():
    m = build_model()
    x = RNG.normal(size=16)
    xdot = np.asarray(m.controller_model(x, np.zeros(4), np.zeros(4))).ravel()
    np.testing.assert_array_equal(xdot[0:3], x[9:12])  # Eq. (8)
    np.testing.assert_array_equal(xdot[3:6], x[6:9])


def test_models_are_cached_per_vehicle():
    assert build_model(Vehicle()) is build_model(Vehicle())
    assert build_model(Vehicle(m=1.0)) is not build_model(Vehicle())


@pytest.mark.parametrize("attitude", [(0.0, 0.0, 0.0), (0.3, -0.2, 1.0)])
def test_measure_reads_euler_angles_of_the_plant(attitude):
    m = build_model()
    x = plant_state((-300.0, 300.0, -300.0, 300.0), attitude=attitude)
    xc = np.asarray(m.measure(x)).ravel()
    np.testing.assert_allclose(xc[0:3], attitude, atol=1e-14)


def test_plant_state_rotation_equals_casadi_bit_for_bit():
    """plant_state's numeric W_R is the CasADi expression of Eq. (2), evaluated: same bits."""
    rng = np.random.default_rng(7)
    eta = ca.SX.sym("eta", 3)
    rot = ca.Function("rot", [eta], [ca.vec(rotation_zyx(eta[0], eta[1], eta[2]))])
    for attitude in [(0.0, 0.0, 0.0), *rng.uniform(-3.0, 3.0, (200, 3))]:
        x = plant_state((-300.0, 300.0, -300.0, 300.0), attitude=tuple(attitude))
        expected = np.asarray(rot(attitude)).ravel()
        assert np.array_equal(np.array(x[6:15]), expected), attitude
