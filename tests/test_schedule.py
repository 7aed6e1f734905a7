"""Schedules, the dynamic-gait FL law and Condition (17) along a moving gait."""

from __future__ import annotations

import math
from fractions import Fraction

import casadi as ca
import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator
from scipy.linalg import expm

from tiltcas.conditions.trim import hover_trim
from tiltcas.errors import ParameterError
from tiltcas.model.dynamics import build_model
from tiltcas.model.feedback import adjugate_solve, build_feedback
from tiltcas.model.params import GAIT_1, GAIT_2, Gains
from tiltcas.track.dynamic_feedback import build_dynamic_feedback
from tiltcas.track.schedule import Constant, Periodic, Piecewise, Transition, from_csv
from tiltcas.track.schedule_check import certify_flown, certify_schedule, condition_17_cached

SCHEDULES = {
    "transition": Transition((0.0, 0.0, 0.0, 0.0), GAIT_1, 1.5, 0.5),
    "periodic": Periodic((0.0, 0.05, 0.0, -0.05), 2.0, ((0.1, 0.1, -0.1, 0.05),), ((0.0, 0.05, 0.0, 0.1),)),
    "piecewise": Piecewise(
        (0.0, 1.0, 2.5, 4.0), ((0,) * 4, (0.1, 0.2, 0, 0), (0, 0, 0.3, -0.1), (0.05,) * 4)
    ),
}


@pytest.mark.parametrize("name", sorted(SCHEDULES))
def test_schedule_rates_are_derivatives(name, tol):
    s = SCHEDULES[name]
    t = np.array([0.3, 0.77, 1.31, 1.9, 2.2, 3.3])  # off the knots and the switch ends
    h = 1e-6
    a, a1, a2 = s.evaluate(t)
    ap, a1p, _ = s.evaluate(t + h)
    am, a1m, _ = s.evaluate(t - h)
    np.testing.assert_allclose((ap - am) / (2 * h), a1, atol=1e-8)
    np.testing.assert_allclose((a1p - a1m) / (2 * h), a2, atol=1e-7)


def test_transition_closed_form():
    s = Transition(GAIT_1, GAIT_2, 2.0, 1.0)
    a, a1, a2 = s.evaluate(np.array([0.0, 1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_allclose(a[[0, 1]], [GAIT_1, GAIT_1], atol=1e-15)
    np.testing.assert_allclose(a[[3, 4]], [GAIT_2, GAIT_2], atol=1e-15)
    np.testing.assert_allclose(a[2], 0.5 * (np.array(GAIT_1) + np.array(GAIT_2)), atol=1e-15)
    # peak rate 15/8 |d| / T at the middle; zero rate and acceleration at both ends
    np.testing.assert_allclose(a1[2], 15 / 8 * (np.array(GAIT_2) - np.array(GAIT_1)) / 2.0, rtol=1e-14)
    assert np.all(a1[[0, 1, 3, 4]] == 0) and np.all(np.abs(a2[[1, 3]]) < 1e-12)


def test_piecewise_is_scipy_pchip_and_stays_in_range(tmp_path):
    s = SCHEDULES["piecewise"]
    t = np.linspace(0, 4, 401)
    ref = PchipInterpolator(np.array(s.times), np.array(s.gaits), axis=0)(t)
    np.testing.assert_allclose(s.evaluate(t)[0], ref, atol=1e-14)
    g = np.array(s.gaits)
    a = s.evaluate(t)[0]
    assert np.all(a <= g.max(axis=0) + 1e-15) and np.all(a >= g.min(axis=0) - 1e-15)
    f = tmp_path / "s.csv"
    f.write_text(
        "t,a1,a2,a3,a4\n"
        + "\n".join(",".join(map(str, [tk, *gk])) for tk, gk in zip(s.times, s.gaits, strict=True))
    )
    np.testing.assert_allclose(from_csv(f).evaluate(t)[0], a, atol=1e-15)


def test_periodic_is_periodic():
    s = SCHEDULES["periodic"]
    t = np.linspace(0, 2, 17)
    for x, y in zip(s.evaluate(t), s.evaluate(t + 2.0), strict=True):
        np.testing.assert_allclose(x, y, atol=1e-12)


def test_bad_schedules_rejected(tmp_path):
    with pytest.raises(ParameterError, match="pi/2"):
        Constant((0.0, 1.6, 0.0, 0.0))
    with pytest.raises(ParameterError, match="pi/2"):
        Transition((0.0,) * 4, (0.0, 0.0, -1.58, 0.0), 1.0)
    with pytest.raises(ParameterError, match="periodic"):
        Periodic((1.0, 0, 0, 0), 1.0, ((0.6, 0, 0, 0),))
    with pytest.raises(ParameterError, match="duration"):
        Transition((0.0,) * 4, GAIT_1, 0.0)
    with pytest.raises(ParameterError, match="strictly increasing"):
        Piecewise((0.0, 1.0, 1.0), ((0,) * 4,) * 3)
    f = tmp_path / "bad.csv"
    f.write_text("t,a1,a2,a3,a4\n0,0,0,0,0\n,0.1,0,0,0\n")
    with pytest.raises(ParameterError, match="row 3"):
        from_csv(f)
    f.write_text("0,0,0,0,0\n2,0.1,0,0,0\n1,0,0,0,0\n")
    with pytest.raises(ParameterError, match="strictly increasing"):
        from_csv(f)
    with pytest.raises(ParameterError, match="existing CSV"):
        from_csv(tmp_path / "missing.csv")


def test_dynamic_law_structure(tol):
    """Delta is the fixed-gait decoupling matrix; Gamma alpha' is the alpha-part of y'''."""
    dyn, fix = build_dynamic_feedback(), build_feedback()
    rng = np.random.default_rng(3)
    x = rng.normal(size=16) * 0.2
    x[12:16] = [-300, 310, -290, 305]
    a, ad, u = rng.normal(size=4) * 0.2, rng.normal(size=4), rng.normal(size=4) * 50
    y, y1, y2, D, Ma, G = (np.asarray(v) for v in dyn.derivatives(x, a, ad))
    D0, Ma0 = (np.asarray(v) for v in fix.decoupling(x, a))
    np.testing.assert_allclose(D, D0, rtol=tol["symbolic_vs_hand"], atol=0)
    np.testing.assert_allclose(Ma, Ma0, rtol=tol["symbolic_vs_hand"], atol=1e-9)
    # y''' by central differences of y'' along (x', alpha')
    xd = np.asarray(build_model().controller_model(x, u, a)).ravel()
    h = 1e-6
    y2p = np.asarray(dyn.derivatives(x + h * xd, a + h * ad, ad)[2]).ravel()
    y2m = np.asarray(dyn.derivatives(x - h * xd, a - h * ad, ad)[2]).ravel()
    y3 = np.asarray(dyn.ydddot(x, u, a, ad)).ravel()
    np.testing.assert_allclose((y2p - y2m) / (2 * h), y3, rtol=1e-6, atol=1e-6 * np.abs(y3).max())
    np.testing.assert_allclose(y3, (D @ u).ravel() + Ma.ravel() + (G @ ad).ravel(), rtol=1e-12, atol=1e-9)
    assert np.abs(G @ ad).max() > 1e-3 * np.abs(Ma).max()  # the alpha' terms are not negligible


def _exact_solve(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """A^-1 b and det A of a float matrix in exact rational arithmetic (Gauss-Jordan)."""
    n = A.shape[0]
    M = [[Fraction(float(v)) for v in row] + [Fraction(float(bi))] for row, bi in zip(A, b, strict=True)]
    det = Fraction(1)
    for k in range(n):
        p = next(i for i in range(k, n) if M[i][k] != 0)
        if p != k:
            M[k], M[p] = M[p], M[k]
            det = -det
        det *= M[k][k]
        for i in range(n):
            if i != k and M[i][k] != 0:
                f = M[i][k] / M[k][k]
                M[i] = [a - f * c for a, c in zip(M[i], M[k], strict=True)]
    return np.array([float(M[i][n] / M[i][i]) for i in range(n)]), float(det)


def _rel_1(got, ref) -> float:
    """Relative error in the entrywise 1-norm."""
    got, ref = np.asarray(got, float), np.asarray(ref, float)
    return float(np.abs(got - ref).sum() / np.abs(ref).sum())


def test_adjugate_solve_accuracy():
    """Delta^-1 rhs from the cofactors is within cond_1(Delta) eps of the exact solution.

    On decoupling matrices of the law at random states and gaits, and on the same
    matrices made near singular (the smallest singular value shrunk, cond_1 up to 1e8,
    as at a gait on the singular set) and then badly scaled: the relative error
    (entrywise 1-norm) of the solution and of the inverse stays below cond_1 eps
    (eps = 2.2e-16, cond_1 of the unscaled matrix), as NumPy's pivoted LU; det below
    4 cond_1 eps relative. The symbolic QR the law used before (``casadi.solve``) fails
    it (5e4 cond_1 eps on the scaled matrices: it is not scale-invariant). The
    exact reference is rational arithmetic on the same floats.
    """
    D, b = ca.SX.sym("D", 4, 4), ca.SX.sym("b", 4)
    solve = ca.Function("adjugate_solve", [D, b], list(adjugate_solve(D, b)))
    dyn = build_dynamic_feedback()
    rng = np.random.default_rng(11)
    eps = np.finfo(float).eps
    worst = {"x": 0.0, "inv": 0.0, "det": 0.0, "lu": 0.0, "lu_scaled": 0.0}
    conds = []
    for k in range(240):
        x = np.zeros(16)
        x[0:3], x[9:12] = rng.uniform(-1.2, 1.2, 3), rng.normal(size=3)
        x[12:16] = np.array([-1.0, 1.0, -1.0, 1.0]) * rng.uniform(50.0, 800.0, 4)
        A = np.asarray(dyn.derivatives(x, rng.uniform(-1.5, 1.5, 4), np.zeros(4))[3])
        if k % 3:  # shrink the smallest singular value: cond_1 up to ~1e8
            U, s, Vt = np.linalg.svd(A)
            s[3] = s[0] * 10.0 ** -rng.uniform(2.0, 8.0)
            A = U @ np.diag(s) @ Vt
        c1 = np.linalg.cond(A, 1)  # the bound: cond_1 before the scaling below
        if k % 3 == 2:  # rows and columns in other units
            A = np.diag(10.0 ** rng.uniform(-3, 3, 4)) @ A @ np.diag(10.0 ** rng.uniform(-2, 2, 4))
        rhs = rng.normal(size=4) * np.abs(A).max() * 300.0
        x_ref, det_ref = _exact_solve(A, rhs)
        inv_ref = np.column_stack([_exact_solve(A, e)[0] for e in np.eye(4)])
        xs, det, inv = (np.asarray(v) for v in solve(A, rhs))
        conds.append(c1)
        for key, got, ref in (("x", xs.ravel(), x_ref), ("inv", inv, inv_ref), ("det", det.item(), det_ref)):
            worst[key] = max(worst[key], _rel_1(got, ref) / (c1 * eps))
        key = "lu" if k % 3 < 2 else "lu_scaled"
        worst[key] = max(worst[key], _rel_1(np.linalg.solve(A, rhs), x_ref) / (c1 * eps))
    assert max(conds) > 1e7 and min(conds) < 1e3  # the range claimed
    assert worst["x"] < 1.0 and worst["inv"] < 1.0 and worst["det"] < 4.0, worst
    # NumPy's pivoted LU is within the same bound (0.03 and, scaled, 0.14; the adjugate 0.07)
    assert worst["lu"] < 1.0 and worst["lu_scaled"] < 1.0


def _fly_design_model(schedule, law: str, gains: Gains, duration: float = 4.0, dt: float = 0.05):
    model, dyn, fix = build_model(), build_dynamic_feedback(), build_feedback()
    t, x = ca.SX.sym("t"), ca.SX.sym("x", 16)
    a, ad, _ = schedule.expressions(t)
    if law == "dynamic":
        u = dyn.control(x, ca.DM.zeros(16), a, ad, gains.as_vector())[0]
    else:  # the fixed-gait law, blind to alpha'
        u = fix.control(x, ca.DM.zeros(16), a, gains.as_vector())[0]
    grid = list(np.arange(1, int(round(duration / dt)) + 1) * dt)
    integ = ca.integrator(
        "dm",
        "cvodes",
        {"t": t, "x": x, "ode": model.controller_model(x, u, a)},
        0.0,
        grid,
        {"abstol": 1e-12, "reltol": 1e-12},
    )
    a0 = schedule.evaluate(np.array([0.0]))[0][0]
    x0 = np.zeros(16)
    x0[0:3], x0[5], x0[9:12] = (0.05, -0.04, 0.03), 0.1, (0.02, -0.01, 0.03)
    x0[12:16] = hover_trim(tuple(a0)).varpi
    xs = np.vstack([x0, np.asarray(integ(x0=x0)["xf"]).T])
    ts = np.concatenate([[0.0], grid])
    return ts, xs, a0, x0


@pytest.mark.parametrize("name", ["transition", "periodic"])
def test_error_dynamics_exact_on_design_model(name, tol):
    """With alpha(t) moving, each output error obeys e''' + k1 e'' + k2 e' + k3 e = 0 exactly."""
    s = SCHEDULES[name]
    gains = Gains((6.0,) * 3, (12.0,) * 3, (8.0,) * 3, 10.0, 5.0, 10.0)
    ts, xs, a0, x0 = _fly_design_model(s, "dynamic", gains)
    dyn = build_dynamic_feedback()
    _, ad0, _ = s.evaluate(np.array([0.0]))
    y, y1, y2, *_ = (np.asarray(v).ravel() for v in dyn.derivatives(x0, a0, ad0[0]))
    idx = [0, 1, 2, 5]
    for j, (k1, k2, k3) in enumerate(gains.loops().values()):
        A = np.array([[0, 1, 0], [0, 0, 1], [-k3, -k2, -k1]])
        E0 = -np.array([y[j], y1[j], y2[j]])
        e_closed = np.array([(expm(A * tk) @ E0)[0] for tk in ts])
        np.testing.assert_allclose(-xs[:, idx[j]], e_closed, atol=tol["error_dynamics"])
    # the fixed-gait law, which ignores alpha', does not follow them (by far more than the tolerance)
    _, xs_fix, _, _ = _fly_design_model(s, "fixed", gains)
    worst = 0.0
    for j, (k1, k2, k3) in enumerate(gains.loops().values()):
        A = np.array([[0, 1, 0], [0, 0, 1], [-k3, -k2, -k1]])
        e_closed = np.array([(expm(A * tk) @ -np.array([y[j], y1[j], y2[j]]))[0] for tk in ts])
        worst = max(worst, float(np.max(np.abs(-xs_fix[:, idx[j]] - e_closed))))
    assert worst > 100 * tol["error_dynamics"]


def test_certify_schedule_matches_straight_switch():
    """A minimum-jerk transition runs along the straight segment of Section 7: same minimum."""
    s = Transition(GAIT_1, GAIT_2, 2.0, 0.0)
    cert = certify_schedule(s, 2.0)
    assert cert.certified and not cert.crossings
    exp = condition_17_cached()
    u = np.linspace(0, 1, 20001)[:, None]
    seg = np.array(GAIT_1) + u * (np.array(GAIT_2) - np.array(GAIT_1))
    f = exp.evaluate(np.hstack([seg, np.zeros((u.size, 2))]))
    assert cert.min_abs == pytest.approx(np.min(np.abs(f)), rel=1e-6)
    assert 0 < cert.lower_bound <= np.min(np.abs(f))


def test_certify_schedule_finds_crossing():
    s = Transition((0.0,) * 4, (0.5, 0.0, 0.5, 0.0), 2.0, 0.0)
    cert = certify_schedule(s, 2.0)
    assert not cert.certified and len(cert.crossings) == 1
    g = cert.crossings[0]["gait"]
    assert abs(condition_17_cached().evaluate(np.array([[*g, 0.0, 0.0]]))[0]) < 1e-9
    # the crossing, where s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 reaches the zero of f(0.5 u, 0, 0.5 u, 0)
    assert 0 < cert.crossings[0]["t"] < 2.0


def test_certify_flown_segment_bound():
    t = np.linspace(0, 1, 11)
    alpha = np.outer(t, [0.1, -0.1, 0.1, 0.05])
    att = np.zeros((11, 2))
    c = certify_flown(t, alpha, att)
    exp = condition_17_cached()
    dense = exp.evaluate(
        np.hstack([np.outer(np.linspace(0, 1, 5001), [0.1, -0.1, 0.1, 0.05]), np.zeros((5001, 2))])
    )
    assert c.certified and c.lower_bound <= np.min(np.abs(dense)) and math.isclose(c.min_at["t"], 1.0)
