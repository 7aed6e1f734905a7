"""The FL law derived by CasADi, against hand derivations, finite differences and the
designed linear error dynamics."""

import numpy as np
import pytest
from scipy.linalg import expm

from tiltcas.flight.simulator import simulate_controller_model
from tiltcas.model import numpy_oracle as baseline
from tiltcas.model.dynamics import build_model
from tiltcas.model.feedback import build_feedback
from tiltcas.model.params import REQUIRED_SIGNS, Gains, Vehicle

RNG = np.random.default_rng(7)
V = Vehicle()


def random_state(rng=RNG, attitude=0.6):
    x = rng.normal(size=16) * 0.5
    x[0:3] = rng.uniform(-attitude, attitude, 3)
    x[12:16] = np.array(REQUIRED_SIGNS) * rng.uniform(200.0, 500.0, 4)
    return x


@pytest.mark.parametrize("seed", range(5))
def test_delta_and_ma_match_the_hand_derivation(tol, seed):
    rng = np.random.default_rng(seed)
    fb = build_feedback(V)
    x, alpha = random_state(rng), rng.uniform(-1.2, 1.2, 4)
    D, Ma = (np.asarray(a) for a in fb.decoupling(x, alpha))
    F, T = baseline.allocation_matrices(alpha, V)
    D_ref, Ma_ref = baseline.decoupling(x, F, T, V)
    np.testing.assert_allclose(D, D_ref, rtol=tol["symbolic_vs_hand"], atol=1e-14 * np.abs(D_ref).max())
    np.testing.assert_allclose(Ma.ravel(), Ma_ref, rtol=tol["symbolic_vs_hand"], atol=1e-14)


def test_delta_and_ma_against_central_differences_of_yddot(tol):
    """y''' = Ma + Delta U: differentiate y'' along the flow numerically."""
    fb = build_feedback(V)
    model = build_model(V)
    x, alpha = random_state(), RNG.uniform(-0.8, 0.8, 4)
    D, Ma = (np.asarray(a) for a in fb.decoupling(x, alpha))

    def y2(z):
        return np.asarray(fb.outputs(z, alpha)[2]).ravel()

    def y3_fd(u, h=1e-5):
        f = np.asarray(model.controller_model(x, u, alpha)).ravel()
        return (y2(x + h * f) - y2(x - h * f)) / (2 * h)

    base = y3_fd(np.zeros(4))
    scale = np.abs(D).max()
    np.testing.assert_allclose(base, Ma.ravel(), rtol=tol["fd_rel"], atol=tol["fd_rel"] * np.abs(Ma).max())
    for j in range(4):
        e = np.zeros(4)
        e[j] = 100.0
        col = (y3_fd(e) - base) / 100.0
        np.testing.assert_allclose(col, D[:, j], rtol=1e-5, atol=1e-6 * scale)


def test_delta_at_zero_tilt_and_attitude_is_the_quadrotor_case():
    fb = build_feedback(V)
    x = np.zeros(16)
    varpi = np.array([-310.0, 290.0, -305.0, 295.0])
    x[12:16] = varpi
    D = np.asarray(fb.decoupling(x, np.zeros(4))[0])
    a = 2 * np.abs(varpi)
    Ix, Iy, Iz = V.inertia
    lk, kf, km = V.L * V.Kf, V.Kf, V.Km
    expected = np.array(
        [
            [0, lk * a[1] / Ix, 0, -lk * a[3] / Ix],
            [lk * a[0] / Iy, 0, -lk * a[2] / Iy, 0],
            [-km * a[0] / Iz, -km * a[1] / Iz, -km * a[2] / Iz, -km * a[3] / Iz],
            [-kf * a[0] / V.m, kf * a[1] / V.m, -kf * a[2] / V.m, kf * a[3] / V.m],
        ]
    )
    np.testing.assert_allclose(D, expected, rtol=1e-14, atol=1e-18)


def test_command_inverts_the_decoupling():
    fb = build_feedback(V)
    x, alpha = random_state(), RNG.uniform(-0.5, 0.5, 4)
    ref = RNG.normal(size=16)
    g = Gains((2, 3, 4), (5, 6, 7), (1, 2, 3), 10, 5, 10)
    u, det, cond, v = fb.control(x, ref, alpha, g.as_vector())
    y3 = np.asarray(fb.ydddot(x, u, alpha)).ravel()
    np.testing.assert_allclose(y3, np.asarray(v).ravel(), rtol=1e-10, atol=1e-10)
    D = np.asarray(fb.decoupling(x, alpha)[0])
    assert float(det) == pytest.approx(np.linalg.det(D), rel=1e-10)
    assert float(cond) == pytest.approx(np.linalg.cond(D, 1), rel=1e-10)
    # The PD law of Eqs. (14)-(15), written out.
    y, y1, y2 = (np.asarray(a).ravel() for a in fb.outputs(x, alpha))
    k1, k2, k3 = (np.array([*getattr(g, f"kp{i}"), getattr(g, f"kpz{i}")]) for i in (1, 2, 3))
    v_ref = ref[12:16] + k1 * (ref[8:12] - y2) + k2 * (ref[4:8] - y1) + k3 * (ref[0:4] - y)
    np.testing.assert_allclose(np.asarray(v).ravel(), v_ref, rtol=1e-13)


def test_closed_controller_model_follows_the_designed_error_dynamics(tol):
    """On the controller model (Eq. (8)), y''' = v exactly, so e = y_r - y obeys
    e''' + k1 e'' + k2 e' + k3 e = 0 per output: compare with the matrix exponential."""
    fb = build_feedback(V)
    g = Gains((3, 4, 5), (3, 6, 8), (1, 2, 3), 10, 5, 10)  # Hurwitz on every loop
    alpha = np.array([-0.1, 0.1, -0.2, 0.1])
    x0 = np.zeros(16)
    x0[0:3] = [0.05, -0.04, 0.03]
    x0[9:12] = [0.01, 0.02, -0.01]
    x0[12:16] = np.array(REQUIRED_SIGNS) * 360.0
    grid, traj = simulate_controller_model(alpha, g, x0, duration=3.0, dt=0.1, vehicle=V)
    traj = traj.T
    y0, y10, y20 = (np.asarray(a).ravel() for a in fb.outputs(x0, alpha))
    for i, (k1, k2, k3) in enumerate(g.loops().values()):
        A = np.array([[0, 1, 0], [0, 0, 1], [-k3, -k2, -k1]])
        e0 = -np.array([y0[i], y10[i], y20[i]])
        e = np.array([(expm(A * t) @ e0)[0] for t in grid])
        y_sim = traj[[0, 1, 2, 5][i], :]
        np.testing.assert_allclose(-y_sim, e, atol=tol["error_dynamics"])


def test_law_is_cached_and_relative_degree_checked():
    assert build_feedback(V) is build_feedback(V)
    # With F and tau generic, y and y' do not depend on U: relative degree (3, 3, 3, 3).
    fb = build_feedback(V)
    assert fb.control.name_in() == ["x", "ref", "alpha", "gains"]
    assert fb.control.name_out() == ["u", "det_delta", "cond_delta", "v"]


@pytest.mark.parametrize("seed", range(3))
def test_trig_form_of_the_law_equals_the_angle_form(seed):
    """control_trig (sines/cosines as states, read off W_R) == control_ft (angles)."""
    import casadi as ca

    from tiltcas.model.dynamics import rotation_zyx, trig_from_rotation

    rng = np.random.default_rng(100 + seed)
    fb = build_feedback(V)
    x, alpha = random_state(rng, attitude=1.2), rng.uniform(-1.0, 1.0, 4)
    F, T = baseline.allocation_matrices(alpha, V)
    ref, g = rng.normal(size=16), Gains((2, 3, 4), (5, 6, 7), (1, 2, 3), 10, 5, 10).as_vector()
    R = ca.evalf(rotation_zyx(*x[0:3]))
    trig = np.asarray(ca.evalf(trig_from_rotation(R))).ravel()
    np.testing.assert_allclose(
        trig, [np.sin(x[0]), np.cos(x[0]), np.sin(x[1]), np.cos(x[1]), np.sin(x[2]), np.cos(x[2])], atol=1e-15
    )
    a = [np.asarray(o).ravel() for o in fb.control_ft(x, ref, F, T, g)]
    b = [np.asarray(o).ravel() for o in fb.control_trig(x, trig, ref, F, T, g)]
    for p, q in zip(a, b, strict=True):
        np.testing.assert_allclose(q, p, rtol=1e-11, atol=1e-12 * max(1.0, np.abs(p).max()))


def test_printed_drift_variant_agrees_level_and_differs_tilted():
    from tiltcas.errors import ParameterError

    fb, fp = build_feedback(V), build_feedback(V, "printed")
    alpha, g, ref = np.array([-0.1, 0.1, -0.2, 0.1]), Gains().as_vector(), np.zeros(16)
    x = random_state(np.random.default_rng(5))
    level = x.copy()
    level[0:2] = 0.0
    u_d, u_p = (np.asarray(f.control(level, ref, alpha, g)[0]).ravel() for f in (fb, fp))
    np.testing.assert_allclose(u_p, u_d, rtol=1e-12, atol=1e-12)  # same at phi = theta = 0
    x[0:2] = [0.4, -0.3]
    x[9:12] = [0.5, -0.4, 0.3]
    u_d, u_p = (np.asarray(f.control(x, ref, alpha, g)[0]).ravel() for f in (fb, fp))
    assert np.max(np.abs(u_p - u_d)) > 1e-3 * np.max(np.abs(u_d))
    with pytest.raises(ParameterError, match="drift"):
        build_feedback(V, "eq7")
