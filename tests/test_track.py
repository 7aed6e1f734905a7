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
from tiltcas.gait_position import GaitRegion, PositionGains, box_qp_2, build_gait_acceleration
from tiltcas.params import SimulationConfig
from tiltcas.schedule import Transition
from tiltcas.track import JSON_KEYS, Tracker
from tiltcas.track_reference import position_reference, step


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


def test_gait_acceleration_is_trim_and_jacobian():
    from tiltcas.gait_position import gait_of
    from tiltcas.trim import hover_trim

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
    from tiltcas.experiments.dynamic_gaits import OA_DECIMATION, fly_oafl
    from tiltcas.overactuated.compare import _oa_x0
    from tiltcas.overactuated.config import AUTHORS_DT
    from tiltcas.overactuated.simulate import FLLoop
    from tiltcas.track_reference import hover

    x0 = _oa_x0("perturbed")
    mine = fly_oafl(hover(), 0.02, x0=x0, series=True)
    ref = FLLoop().run(x0, config=SimulationConfig(duration=0.02, dt=AUTHORS_DT))
    k = np.searchsorted(ref.t, mine["t"] - 1e-12)
    np.testing.assert_allclose(mine["position"], ref.position[k], atol=1e-12)
    assert mine["max_abs_alpha_dot"] == pytest.approx(
        np.max(np.abs(ref.alpha_dot[: 2 * OA_DECIMATION])), rel=1e-9
    )
