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
