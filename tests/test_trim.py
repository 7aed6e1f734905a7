"""Hover trim against a direct solve of the equilibrium equations of the plant."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import fsolve

from tiltcas.cli import main as cli_main
from tiltcas.conditions import trim as T
from tiltcas.conditions.families import family
from tiltcas.conditions.switching import switching_path
from tiltcas.errors import ParameterError, SingularGaitError
from tiltcas.flight.simulator import initial_state
from tiltcas.model.dynamics import build_model, plant_state
from tiltcas.model.params import GAIT_1, GAIT_2, REQUIRED_SIGNS, Vehicle

VEH = Vehicle()
HELD = [5, 15, 16, 17]  # vZ', p', q', r' in the plant layout


def _direct_trim(gait, attitude=(0.0, 0.0)):
    """Solve plant(x(varpi), 0, gait)[held] = 0 for varpi with a nonlinear solver."""
    plant = build_model(VEH).plant

    def eqs(v):
        x = plant_state(tuple(v), attitude=(*attitude, 0.0))
        r = np.asarray(plant(x, np.zeros(4), gait)).ravel()[HELD]
        return r / np.array([1.0, 100.0, 100.0, 100.0])

    guess = np.array(REQUIRED_SIGNS, dtype=float) * VEH.hover_speed()
    sol, info, ier, msg = fsolve(eqs, guess, full_output=True, xtol=1e-13)
    assert ier == 1, msg
    return sol


@pytest.mark.parametrize(
    "gait,attitude",
    [
        ((0.0, 0.0, 0.0, 0.0), (0.0, 0.0)),
        (GAIT_1, (0.0, 0.0)),
        (GAIT_2, (0.0, 0.0)),
        (GAIT_2, (0.1, -0.2)),
        ((0.3, -0.4, -0.2, 0.5), (-0.3, 0.25)),
    ],
)
def test_trim_matches_direct_solve(gait, attitude):
    t = T.hover_trim(gait, attitude)
    np.testing.assert_allclose(t.varpi, _direct_trim(gait, attitude), rtol=1e-9)
    assert t.residual < 1e-9


def test_untilted_trim_is_the_quadrotor_hover_speed():
    t = T.hover_trim((0.0, 0.0, 0.0, 0.0))
    hover = math.sqrt(VEH.m * VEH.g / (4 * VEH.Kf))
    np.testing.assert_allclose(t.varpi, np.array(REQUIRED_SIGNS) * hover, rtol=1e-12)
    assert t.feasible and t.margin == pytest.approx(hover)
    # Section 5.3: 300 rad/s does not compensate gravity even for (0, 0, 0, 0).
    assert t.margin > 300.0


def test_infeasible_trim_sign_pattern_and_margin():
    t = T.hover_trim((0.2, 0.5, 0.4, -0.3))
    s = np.array(REQUIRED_SIGNS)
    assert t.margin == pytest.approx(np.min(s * t.varpi))
    assert t.feasible == bool(np.all(s * t.varpi > 0))
    assert t.signs_ok == tuple(bool(v) for v in s * t.varpi > 0)
    assert not t.feasible and t.margin < 0


def test_singular_gait_is_reported():
    case = family("equal").cases()[2]
    on_curve = switching_path(case.gait(1, 1), case.gait(-1, -1)).crossings[0]["gait"]
    with pytest.raises(SingularGaitError, match="Condition"):
        T.hover_trim(on_curve)


@pytest.mark.parametrize(
    "gait,attitude,match",
    [
        ((0, 0, 0), (0, 0), "gait"),
        ((0, 0, float("nan"), 0), (0, 0), r"gait\[2\]"),
        ((0, 0, 0, 0), (math.pi / 2, 0), "phi"),
        ((0, 0, 0, 0), (0, -2.0), "theta"),
        ((0, 0, 0, 0), (0,), "attitude"),
    ],
)
def test_bad_input(gait, attitude, match):
    with pytest.raises(ParameterError, match=match):
        T.hover_trim(gait, attitude)


def test_trim_region_agrees_with_pointwise_trim():
    case = family("half").cases()[4]
    reg = T.trim_region(case, n=9)
    for i, j in [(0, 0), (4, 4), (2, 7), (8, 1)]:
        t = T.hover_trim(case.gait(reg.alpha2[j], reg.alpha4[i]))
        np.testing.assert_allclose(reg.varpi[i, j], t.varpi, rtol=1e-9)
        assert reg.feasible[i, j] == t.feasible


def test_trim_start_holds_the_hover():
    x0 = initial_state("trim", GAIT_1, VEH)
    xdot = np.asarray(build_model(VEH).plant(x0, np.zeros(4), GAIT_1)).ravel()
    assert np.max(np.abs(xdot[HELD])) < 1e-9
    with pytest.raises(ParameterError, match="sign pattern"):
        initial_state("trim", (0.2, 0.5, 0.4, -0.3), VEH)


def test_cli_trim(capsys):
    assert cli_main(["trim", "--gait", *map(str, GAIT_1), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"varpi", "feasible", "margin"} <= set(out)
    np.testing.assert_allclose(out["varpi"], T.hover_trim(GAIT_1).varpi, rtol=1e-12)
    assert cli_main(["trim", "--gait", "0", "0", "0", "0", "--attitude", "2", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "phi" in err


# ---------------------------------------------------------------- batched trims


def _pointwise(gaits, attitude, vehicle, limits=None):
    """hover_trim gait by gait: (singular, feasible within limits, varpi) - the reference."""
    sing, ok, varpi = [], [], []
    for g in gaits:
        try:
            t = T.hover_trim(g, attitude, vehicle)
        except SingularGaitError:
            sing.append(True), ok.append(False), varpi.append(np.full(4, np.nan))
            continue
        inside = limits is None or bool(np.all((np.abs(t.varpi) > limits[0]) & (np.abs(t.varpi) < limits[1])))
        sing.append(False), ok.append(bool(t.feasible) and inside), varpi.append(t.varpi)
    return np.array(sing), np.array(ok), np.array(varpi)


def _variants():
    from tiltcas.flight.vehicles import ParameterErrors, perturbed_vehicle

    return [
        VEH,
        perturbed_vehicle(VEH, ParameterErrors.of(m=0.1, Kf=-0.08, L=0.05, I=0.07, Km=-0.1)),
        perturbed_vehicle(VEH, ParameterErrors.of(m=-0.06, Kf=0.1, Ixx=0.03, Km=0.2)),
    ]


@pytest.mark.parametrize("k", [0, 1, 2])
def test_batched_trim_equals_hover_trim_on_random_gaits(k):
    vehicle = _variants()[k]
    rng = np.random.default_rng(10 + k)
    gaits = rng.uniform(-math.pi / 2, math.pi / 2, (1200, 4))
    attitude = (0.0, 0.0) if k < 2 else (0.2, -0.15)
    b = T.hover_trims(gaits, attitude, vehicle)
    sing, ok, varpi = _pointwise(gaits, attitude, vehicle)
    np.testing.assert_array_equal(b.singular, sing)
    np.testing.assert_array_equal(b.feasible, ok)
    np.testing.assert_allclose(b.varpi, varpi, rtol=1e-12, atol=0.0)  # nan where singular
    s = np.array(REQUIRED_SIGNS)
    np.testing.assert_allclose(b.margin[~sing], np.min(s * varpi[~sing], axis=1), rtol=1e-12)
    # Both verdicts occur: the comparison is not of a constant.
    assert 200 < ok.sum() < 1000
    np.testing.assert_array_equal(T.hover_trim_feasible(gaits, attitude, vehicle), ok)


def test_batched_trim_equals_hover_trim_near_singular_gaits():
    """Gaits within 1e-17..1e-6 rad of a singular curve: the singular flags agree on both sides."""
    from scipy.optimize import brentq

    rng = np.random.default_rng(5)
    for vehicle in _variants()[:2]:
        gaits = []
        while len(gaits) < 300:
            g = rng.uniform(-1.4, 1.4, 4)
            ax = np.linspace(-1.5, 1.5, 61)

            def det(a4, g=g, vehicle=vehicle):
                return float(np.linalg.det(T._trim_matrix((g[0], g[1], g[2], a4), 0.0, 0.0, vehicle)))

            d = np.array([det(a) for a in ax])
            for i in np.flatnonzero(np.sign(d[:-1]) != np.sign(d[1:]))[:2]:
                root = brentq(det, ax[i], ax[i + 1], xtol=1e-16, rtol=1e-15)
                for e in 10.0 ** -np.arange(6, 18):
                    gaits += [(g[0], g[1], g[2], root + e), (g[0], g[1], g[2], root - e)]
        gaits = np.array(gaits)
        b = T.hover_trims(gaits, (0.0, 0.0), vehicle)
        sing, ok, varpi = _pointwise(gaits, (0.0, 0.0), vehicle)
        np.testing.assert_array_equal(b.singular, sing)
        np.testing.assert_array_equal(b.feasible, ok)
        np.testing.assert_allclose(b.varpi, varpi, rtol=1e-12, atol=0.0)
        # Both sides of the threshold are represented (Hadamard ratio about e * slope).
        assert sing.sum() > 20 and (~sing).sum() > 100
        assert np.all(b.hadamard[~sing] >= T.SINGULAR_RTOL) and np.all(b.hadamard[sing] < T.SINGULAR_RTOL)


def test_batched_trim_speed_limits():
    vehicle = _variants()[1]
    gaits = np.random.default_rng(3).uniform(-1.2, 1.2, (600, 4))
    limits = (120.0, 520.0)
    _, ok, varpi = _pointwise(gaits, (0.0, 0.0), vehicle, limits)
    got = T.hover_trim_feasible(gaits, (0.0, 0.0), vehicle, limits)
    np.testing.assert_array_equal(got, ok)
    # The bound removes some feasible trims and keeps others.
    plain = T.hover_trim_feasible(gaits, (0.0, 0.0), vehicle)
    assert 0 < got.sum() < plain.sum()
    # An empty batch is a batch.
    assert T.hover_trim_feasible(np.zeros((0, 4))).shape == (0,)


@pytest.mark.parametrize(
    "gaits,kwargs,match",
    [
        ([(0, 0, 0)], {}, "gaits"),
        ([(0, 0, 0, 0), (0, float("nan"), 0, 0)], {}, r"gaits\[1\]"),
        ("abc", {}, "gaits"),
        ([(0, 0, 0, 0)], {"attitude": (2.0, 0.0)}, "phi"),
        ([(0, 0, 0, 0)], {"attitude": (0.0,)}, "attitude"),
        ([(0, 0, 0, 0)], {"speed_limits": (500.0, 100.0)}, "speed_limits"),
        ([(0, 0, 0, 0)], {"speed_limits": (float("nan"), 100.0)}, "speed_limits"),
        ([(0, 0, 0, 0)], {"speed_limits": 100.0}, "speed_limits"),
    ],
)
def test_batched_trim_bad_input(gaits, kwargs, match):
    with pytest.raises(ParameterError, match=match):
        T.hover_trim_feasible(gaits, **kwargs)


@pytest.mark.parametrize("k", [0, 1])
def test_batched_starts_are_the_single_starts_bit_for_bit_with_their_errors(k):
    """initial_states: per gait the state initial_state returns (same bits) or the error it raises."""
    from tiltcas.flight.starts import initial_states

    vehicle = _variants()[k]
    rng = np.random.default_rng(40 + k)
    gaits = [tuple(g) for g in rng.uniform(-1.5, 1.5, (400, 4))]
    case = family("equal").cases()[2]
    path = switching_path(case.gait(1, 1), case.gait(-1, -1), vehicle=vehicle)
    gaits.append(tuple(path.crossings[0]["gait"]))  # a singular gait of this vehicle
    batch = initial_states("trim", gaits, vehicle)
    kinds = {"state": 0, "ParameterError": 0, "SingularGaitError": 0}
    for g, got in zip(gaits, batch, strict=True):
        try:
            want = initial_state("trim", g, vehicle)
        except (ParameterError, SingularGaitError) as exc:
            assert type(got) is type(exc) and str(got) == str(exc), g
            kinds[type(exc).__name__] += 1
            continue
        assert isinstance(got, np.ndarray) and got.tobytes() == want.tobytes(), g
        kinds["state"] += 1
    assert kinds["state"] > 100 and kinds["ParameterError"] > 100 and kinds["SingularGaitError"] == 1
    paper = initial_states("paper", gaits[:3], vehicle)
    want = initial_state("paper", gaits[0], vehicle).tobytes()
    assert all(p.tobytes() == want for p in paper)
    paper[0][0] = 1.0  # each state is an array of its own
    assert paper[1][0] == 0.0
    with pytest.raises(ParameterError, match="start"):
        initial_states("hover", gaits[:1], vehicle)
    assert initial_states("trim", [], vehicle) == []
