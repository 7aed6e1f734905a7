"""Tracking through the gait: the outer-loop QP, the position law, the CLI contract."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from scipy.linalg import expm

from tiltcas.cli import main
from tiltcas.errors import ParameterError
from tiltcas.model.params import SimulationConfig, StabilityCriteria
from tiltcas.track.position_loop import GaitRegion, PositionGains, box_qp_2, build_gait_acceleration
from tiltcas.track.reference import position_reference, step
from tiltcas.track.schedule import Transition
from tiltcas.track.tracker import JSON_KEYS, Tracker


def test_box_qp_matches_osqp():
    H, g, lo, hi = ca.SX.sym("H", 2, 2), ca.SX.sym("g", 2), ca.SX.sym("lo", 2), ca.SX.sym("hi", 2)
    f = ca.Function("qp", [H, g, lo, hi], [box_qp_2(H, g, lo, hi)])
    rng = np.random.default_rng(7)
    for _ in range(40):
        M = rng.normal(size=(2, 2))
        Hn = M @ M.T + 0.1 * np.eye(2)
        gn = rng.normal(size=2) * 3
        lon = -rng.uniform(0.1, 1.5, 2)
        hin = rng.uniform(0.1, 1.5, 2)
        x = np.asarray(f(Hn, gn, lon, hin)).ravel()
        prob = osqp.OSQP()
        prob.setup(
            sp.csc_matrix(Hn),
            gn,
            sp.identity(2, format="csc"),
            lon,
            hin,
            verbose=False,
            eps_abs=1e-10,
            eps_rel=1e-10,
            polishing=True,
        )
        ref = prob.solve().x
        np.testing.assert_allclose(x, ref, atol=1e-6)


def test_box_qp_satisfies_kkt():
    """The closed form meets the KKT conditions (sufficient: the QP is convex) on random boxes.

    Boxes off the origin and inside or around the unconstrained minimiser, H up to
    cond 1e4: feasible, and each gradient component is zero off the bounds, >= 0 at a
    lower and <= 0 at an upper bound, to 1e-12 of |H x| + |g|.
    """
    H, g, lo, hi = ca.SX.sym("H", 2, 2), ca.SX.sym("g", 2), ca.SX.sym("lo", 2), ca.SX.sym("hi", 2)
    n = 5000
    f = ca.Function("qp", [H, g, lo, hi], [box_qp_2(H, g, lo, hi)]).map(n)
    rng = np.random.default_rng(8)
    Q = np.linalg.qr(rng.normal(size=(n, 2, 2)))[0]
    Hn = Q @ (10.0 ** rng.uniform(-2, 2, (n, 2))[:, :, None] * Q.transpose(0, 2, 1))
    gn = rng.normal(size=(n, 2)) * 3
    lon = rng.normal(size=(n, 2))
    hin = lon + rng.uniform(0.01, 2.0, (n, 2))
    x = np.asarray(f(np.hstack(list(Hn)), gn.T, lon.T, hin.T)).T
    grad = np.einsum("nij,nj->ni", Hn, x) + gn
    scale = np.abs(np.einsum("nij,nj->ni", Hn, x)) + np.abs(gn)
    assert np.all(x >= lon) and np.all(x <= hin)
    at_lo, at_hi = x == lon, x == hin
    free = ~(at_lo | at_hi)
    assert np.all(np.abs(grad[free]) <= 1e-12 * scale[free])
    assert np.all(grad[at_lo] >= -1e-12 * scale[at_lo]) and np.all(grad[at_hi] <= 1e-12 * scale[at_hi])
    assert at_lo.any() and at_hi.any() and np.any((at_lo | at_hi).all(axis=1))  # corners too


def test_gait_acceleration_is_trim_and_jacobian():
    from tiltcas.conditions.trim import hover_trim
    from tiltcas.track.position_loop import gait_of

    fn = build_gait_acceleration()
    th = np.array([0.12, -0.07])
    a, J, w = (np.asarray(v) for v in fn(th, np.zeros(4)))
    tr = hover_trim(tuple(gait_of(th, np.zeros(4))))
    np.testing.assert_allclose(w.ravel(), tr.w, rtol=1e-10)
    np.testing.assert_allclose(a.ravel(), tr.horizontal_acceleration, rtol=1e-10)
    h = 1e-6
    fd = np.column_stack(
        [
            (np.asarray(fn(th + h * e, np.zeros(4))[0]) - np.asarray(fn(th - h * e, np.zeros(4))[0])).ravel()
            / (2 * h)
            for e in np.eye(2)
        ]
    )
    np.testing.assert_allclose(J, fd, rtol=1e-6)


def _linear_response(A: np.ndarray, e0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """First component of expm(A t) e0 on a uniform grid (powers of one exact step)."""
    phi = expm(A * (t[1] - t[0]))
    out, e = np.empty(t.size), e0.copy()
    for k in range(t.size):
        out[k] = e[0]
        e = phi @ e
    return out


@pytest.fixture(scope="module")
def small_step():
    return Tracker(step(0.05, -0.03, 0.0), "position").run(config=SimulationConfig(duration=6.0))


def test_position_error_follows_designed_dynamics(small_step):
    """Unconstrained, p''' = J theta' exactly at the level trim: e''' + k1 e'' + k2 e' + k3 e ~ 0."""
    r = small_step
    k1, k2, k3 = PositionGains().k
    A = np.array([[0, 1, 0], [0, 0, 1], [-k3, -k2, -k1]])
    for j, target in enumerate((0.05, -0.03)):
        e = _linear_response(A, np.array([target, 0.0, 0.0]), r.t)
        np.testing.assert_allclose(target - r.position[:, j], e, atol=2e-4 * abs(target))
    assert r.verdict.stable and r.metrics()["max_abs_attitude"] < 1e-8


def test_rate_bound_and_box_respected():
    pg = PositionGains(rate_max=0.3)
    region = GaitRegion(tilt_max=0.08)
    r = Tracker(step(2.0, 1.0, 0.0), "position", region=region, pgains=pg).run(
        config=SimulationConfig(duration=8.0)
    )
    m = r.metrics()
    assert m["max_abs_alpha_dot"] <= 0.3 + 1e-9
    assert m["max_abs_alpha"] <= 0.08 + 1e-9
    assert m["max_abs_alpha_dot"] > 0.29  # the bound is active
    assert m["max_abs_attitude"] < 1e-6


def test_singular_schedule_reported_and_ends_with_verdict():
    tr = Tracker(None, "transition", Transition((0.0,) * 4, (0.5, 0.0, 0.5, 0.0), 2.0, 0.5))
    pre = tr.preflight(4.0)
    assert not pre.certified and pre.crossings
    r = tr.run(config=SimulationConfig(duration=4.0))
    assert not r.verdict.stable and r.verdict.t_fail < pre.crossings[0]["t"] + 0.1


def test_bad_input():
    with pytest.raises(ParameterError, match="tilt_rate_max"):
        PositionGains(rate_max=0.0)
    with pytest.raises(ParameterError, match="reference"):
        position_reference(["step", "1", "nan", "0"])
    with pytest.raises(ParameterError, match="reference"):
        position_reference(["circle", "1"])
    with pytest.raises(ParameterError, match="R"):
        position_reference(["figure8", "-1", "10"])


def test_cli_json_contract(capsys, tmp_path):
    rc = main(
        [
            "track",
            "--reference",
            "circle",
            "0.5",
            "10",
            "--gait-law",
            "position",
            "--duration",
            "2",
            "--json",
            "--plot",
            str(tmp_path / "t.png"),
        ]
    )
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    for k in JSON_KEYS:
        assert k in d
    assert d["verdict"] == "stable" and d["max_abs_alpha_dot"] <= 2.0 + 1e-9
    assert (tmp_path / "t.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    "argv",
    [
        ["--tilt-rate-max", "0"],
        ["--tilt-rate-max", "-1"],
        ["--reference", "step", "1", "inf", "0"],
        ["--reference", "no_such_file.csv"],
        ["--gait-law", "transition", "--gait-end", "0", "1.6", "0", "0"],
    ],
)
def test_cli_bad_input_exit_2(argv, capsys):
    assert main(["track", "--duration", "0.1", *argv]) == 2
    assert "error" in capsys.readouterr().err


def test_oafl_tracking_loop_matches_compare_loop():
    """The eight-input FL with a trajectory reference, at a constant one, is the loop of ``compare``."""
    from tiltcas.overactuated.compare import oa_start_state
    from tiltcas.overactuated.config import AUTHORS_DT
    from tiltcas.overactuated.simulate import FLLoop
    from tiltcas.overactuated.track_compare import OA_DECIMATION, fly_oafl
    from tiltcas.track.reference import hover

    x0 = oa_start_state("perturbed")
    mine = fly_oafl(hover(), 0.02, x0=x0, series=True)
    ref = FLLoop().run(x0, config=SimulationConfig(duration=0.02, dt=AUTHORS_DT))
    k = np.searchsorted(ref.t, mine["t"] - 1e-12)
    np.testing.assert_allclose(mine["position"], ref.position[k], atol=1e-12)
    assert mine["max_abs_alpha_dot"] == pytest.approx(
        np.max(np.abs(ref.alpha_dot[: 2 * OA_DECIMATION])), rel=1e-9
    )


def test_trim_solve_and_jacobian_against_pivoted_lu():
    """Cramer's rule for the trim and J = (da/dalpha) B against NumPy's LU and the implicit-function J."""
    from tiltcas.model.dynamics import thrust_matrix, torque_matrix
    from tiltcas.model.params import Vehicle
    from tiltcas.track.position_loop import TILT_PATTERN, build_trim_acceleration, gait_of

    v = Vehicle()
    alpha, w = ca.SX.sym("alpha", 4), ca.SX.sym("w", 4)
    F, T = thrust_matrix(alpha, v), torque_matrix(alpha, v)
    M = ca.vertcat(T, F[2, :])
    dM, dF = ca.jacobian(M @ w, alpha), ca.jacobian(F[0:2, :] @ w, alpha)
    parts = ca.Function("parts", [alpha, w], [M, dM, dF, F])
    trim = build_trim_acceleration(v)
    old = build_gait_acceleration(v)  # J = jacobian(a(c + B theta), theta)
    rng = np.random.default_rng(3)
    for _ in range(30):
        c, th = rng.uniform(-0.4, 0.4, 4), rng.uniform(-0.3, 0.3, 2)
        a_gait = gait_of(th, c)
        Mn = np.asarray(parts(a_gait, np.zeros(4))[0])
        wn = np.linalg.solve(Mn, [0.0, 0.0, 0.0, v.m * v.g])
        _, dM, dF, Fn = (np.asarray(q) for q in parts(a_gait, wn))
        # implicit function theorem: w' = -M^-1 M' w, so J = (F_xy' w + F_xy w') B / m
        Jn = (dF - Fn[0:2] @ np.linalg.solve(Mn, dM)) @ TILT_PATTERN / v.m
        a, J, wc = (np.asarray(q) for q in trim(a_gait))
        scale = np.linalg.cond(Mn) * 1e-15
        np.testing.assert_allclose(wc.ravel(), wn, rtol=max(scale, 1e-13))
        np.testing.assert_allclose(a.ravel(), Fn[0:2] @ wn / v.m, atol=1e-12)
        np.testing.assert_allclose(J, Jn, atol=max(scale, 1e-13) * np.abs(Jn).max())
        np.testing.assert_allclose(J, np.asarray(old(th, c)[1]), atol=1e-9 * np.abs(Jn).max())


def test_chunking_and_reference_samples():
    """The samples do not depend on how the flight is cut into calls; p_r is the reference's."""
    from tiltcas.track.reference import figure8

    tr = Tracker(figure8(0.5, 4.0), "position", criteria=StabilityCriteria(settle_window=0.6))
    one = tr.run(config=SimulationConfig(duration=0.6, chunk=10.0))
    cut = tr.run(config=SimulationConfig(duration=0.6, chunk=0.25))
    assert tr.samples_per_call(61, 0.01, SimulationConfig(duration=0.6, chunk=0.25)) == 25
    for f in ("t", "position", "alpha", "alpha_dot", "u", "det_delta", "f17", "reference"):
        np.testing.assert_array_equal(getattr(one, f), getattr(cut, f))
    assert one.t.size == 61 and one.verdict == cut.verdict
    np.testing.assert_allclose(one.reference, tr.reference.evaluate(one.t), atol=1e-12)


@pytest.mark.compiler
def test_compiled_flight_is_the_sx_flight_in_one_call(monkeypatch):
    """The compiled backend (one call per flight, thread-safe) flies the SX flight.

    Its C loop around the step (:mod:`tiltcas.codegen.vectorize` at one lane) gives
    CasADi's own C of the chunk (``$TILTCAS_VECTORIZE=off``) bit for bit.
    """
    import shutil
    import threading

    from tiltcas.codegen.vectorize import VectorChunk

    if not (shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")):
        pytest.skip("no C compiler on PATH")
    from tiltcas.track.reference import figure8

    cfg = SimulationConfig(duration=0.3)
    crit = StabilityCriteria(settle_window=0.3)  # a short flight, judged whole
    ref = Tracker(figure8(0.5, 4.0), "position", criteria=crit).run(config=cfg)
    tr = Tracker(figure8(0.5, 4.0), "position", backend="compiled", criteria=crit)
    assert tr.samples_per_call(31, 0.01, cfg) == 31
    first, again = tr.run(config=cfg), tr.run(config=cfg)
    assert isinstance(tr.chunk(31, cfg), VectorChunk)
    in_thread = []
    th = threading.Thread(target=lambda: in_thread.append(tr.run(config=cfg)))
    th.start()
    th.join()
    monkeypatch.setenv("TILTCAS_VECTORIZE", "off")
    tr_casadi = Tracker(figure8(0.5, 4.0), "position", backend="compiled", criteria=crit)
    casadi_c = tr_casadi.run(config=cfg)
    assert not isinstance(tr_casadi.chunk(31, cfg), VectorChunk)
    for f in ("position", "alpha", "u", "reference"):
        np.testing.assert_allclose(getattr(first, f), getattr(ref, f), rtol=0, atol=1e-10)
        np.testing.assert_array_equal(getattr(first, f), getattr(again, f))
        np.testing.assert_array_equal(getattr(first, f), getattr(in_thread[0], f))
    series = ("t", "position", "attitude", "alpha", "alpha_dot", "varpi", "u", "det_delta", "cond_delta")
    for f in (*series, "f17"):
        np.testing.assert_array_equal(getattr(first, f), getattr(casadi_c, f))
    assert first.verdict == ref.verdict == casadi_c.verdict
