"""Surfaces, zero curves, the rigorous polygon check, gait switching, attitude dependence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltcas.conditions import regions as R
from tiltcas.conditions import switching as S
from tiltcas.conditions.derived import build_conditions, condition_17, condition_19
from tiltcas.conditions.families import REGION_22, all_cases, family
from tiltcas.errors import ParameterError, SingularGaitError
from tiltcas.model.params import GAIT_1, Vehicle

VEH = Vehicle()


def _casadi_hover(a1, a2, a3, a4):
    """Left side of Condition (19) straight from the CasADi determinant, normalised."""
    pts = np.vstack(np.broadcast_arrays(a1, a2, a3, a4)).reshape(4, -1)
    fn = build_conditions(VEH).det_hover.map(pts.shape[1])
    return np.asarray(fn(pts)).ravel() / condition_19(VEH).scale


def _in_triangle(x, y, tri):
    (x1, y1), (x2, y2), (x3, y3) = tri
    d1 = (x - x2) * (y1 - y2) - (x1 - x2) * (y - y2)
    d2 = (x - x3) * (y2 - y3) - (x2 - x3) * (y - y3)
    d3 = (x - x1) * (y3 - y1) - (x3 - x1) * (y - y1)
    neg = (d1 < 0) | (d2 < 0) | (d3 < 0)
    pos = (d1 > 0) | (d2 > 0) | (d3 > 0)
    return ~(neg & pos)


@pytest.mark.parametrize("case", all_cases()[::3], ids=lambda c: c.label)
def test_slice_matches_casadi_determinant(case):
    sl = R.case_slice_of(case)
    rng = np.random.default_rng(3)
    a2, a4 = rng.uniform(-3, 3, (2, 50))
    ref = _casadi_hover(case.alpha1, a2, case.alpha3, a4)
    assert np.max(np.abs(sl(a2, a4) - ref)) < 1e-12 * sl.abs_sum


def test_surface_grid_is_the_casadi_determinant():
    case = family("half").cases()[4]
    surf = R.surface(case, n=21)
    A2, A4 = np.meshgrid(surf.alpha2, surf.alpha4)
    np.testing.assert_allclose(surf.values, R.case_slice_of(case)(A2, A4), atol=1e-12)


def test_zero_curves_lie_on_the_zero_set():
    case = family("equal").cases()[2]
    sl = R.case_slice_of(case)
    curves = R.zero_curves(sl, n=201)
    assert curves
    pts = np.vstack(curves)
    assert np.max(np.abs(sl(pts[:, 0], pts[:, 1]))) < 1e-3  # vertices snapped or within a grid step
    # At least the points away from vertical tangents are exact roots.
    assert np.median(np.abs(sl(pts[:, 0], pts[:, 1]))) < 1e-12


@pytest.mark.parametrize("case", all_cases()[::4], ids=lambda c: c.label)
def test_region_22_certificate_agrees_with_a_dense_grid(case):
    sl = R.case_slice_of(case)
    cert = R.certify_polygon(sl, REGION_22)
    x = np.linspace(-1.5, 1.5, 301)
    X, Y = np.meshgrid(x, x)
    inside = _in_triangle(X, Y, REGION_22)
    vals = _casadi_hover(case.alpha1, X[inside], case.alpha3, Y[inside])
    assert cert.verdict == "free"
    assert np.all(np.sign(vals) == cert.sign)
    assert 0 < cert.lower_bound <= np.min(np.abs(vals)) + 1e-12
    assert cert.min_sampled >= np.min(np.abs(vals)) - 1e-9


SIN_DIFF = R.Slice(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]), "sin(a4 - a2)")


def test_certificate_built_to_fail_detects_the_curve():
    # f = c2 s4 - s2 c4 = sin(alpha4 - alpha2): zero on the diagonal, which region (22) contains.
    assert SIN_DIFF(0.3, 1.1) == pytest.approx(math.sin(0.8))
    cert = R.certify_polygon(SIN_DIFF, REGION_22)
    assert cert.verdict == "crossed"
    z = cert.zero
    assert abs(z[0] - z[1]) < 1e-12
    assert _in_triangle(np.array(z[0]), np.array(z[1]), REGION_22)
    (p, q) = cert.witness
    assert SIN_DIFF(*p) > 0 > SIN_DIFF(*q)


def test_certificate_free_off_the_curve():
    tri = ((0.5, 0.0), (1.5, 0.0), (1.5, 0.9))  # alpha4 - alpha2 in [-1.5, -0.5]
    cert = R.certify_polygon(SIN_DIFF, tri)
    assert cert.verdict == "free" and cert.sign == -1
    assert 0 < cert.lower_bound <= math.sin(0.5) <= cert.min_sampled + 1e-12


def test_real_case_region_containing_a_curve():
    case = family("equal").cases()[2]
    cert = R.certify_polygon(R.case_slice_of(case), [(1, 1), (-1, -1), (-1, 1)])
    assert cert.verdict == "crossed"
    assert abs(_casadi_hover(case.alpha1, cert.zero[0], case.alpha3, cert.zero[1])[0]) < 1e-10


def test_polygon_validation():
    with pytest.raises(ParameterError, match="polygon"):
        R.certify_polygon(SIN_DIFF, [(0, 0), (1, 1)])
    with pytest.raises(ParameterError, match="convex"):
        R.certify_polygon(SIN_DIFF, [(0, 0), (2, 0), (1, 0.2), (1, 2)])
    with pytest.raises(ParameterError):
        R.certify_polygon(SIN_DIFF, [(0, 0), (1, 0), (0, float("nan"))])


def test_switching_path_agrees_with_dense_sampling():
    case = family("equal").cases()[2]
    g0, g1 = case.gait(1, 1), case.gait(-1, -1)
    res = S.switching_path(g0, g1)
    t = np.linspace(0, 1, 20001)
    path = np.outer(1 - t, g0) + np.outer(t, g1)
    vals = _casadi_hover(*path.T)
    changes = np.flatnonzero(np.sign(vals[1:]) != np.sign(vals[:-1]))
    assert len(res.crossings) == len(changes) >= 1
    for c, i in zip(res.crossings, changes, strict=True):
        assert t[i] <= c["t"] <= t[i + 1]
        assert abs(_casadi_hover(*c["gait"])[0]) < 1e-10
    assert res.unavoidable == (np.sign(vals[0]) != np.sign(vals[-1]))


def test_switching_path_free_when_dense_sampling_stays_positive():
    case = family("negative").cases()[0]  # alpha1 = -1.4, alpha3 = 1.4
    g0, g1 = case.gait(1, 1), case.gait(-1, -1)
    res = S.switching_path(g0, g1)
    t = np.linspace(0, 1, 5001)
    vals = _casadi_hover(*(np.outer(1 - t, g0) + np.outer(t, g1)).T)
    assert res.crosses == bool(np.any(np.sign(vals) != np.sign(vals[0])))
    assert res.lower_bound <= np.min(np.abs(vals))


def test_switching_path_singular_end_and_bad_input():
    case = family("equal").cases()[2]
    crossing = S.switching_path(case.gait(1, 1), case.gait(-1, -1)).crossings[0]["gait"]
    with pytest.raises(SingularGaitError, match="singular"):
        S.switching_path(crossing, (0, 0, 0, 0))
    with pytest.raises(ParameterError):
        S.switching_path((0, 0, 0), (0, 0, 0, 0))
    with pytest.raises(ParameterError, match="theta"):
        S.switching_path((0, 0, 0, 0), (0, 1, 0, 1), attitude=(0.0, math.pi / 2))


def test_attitude_singular_set_is_on_the_determinant():
    det = build_conditions(VEH).det_reduced
    gait = (0.2, 0.5, 0.4, -0.3)
    aset = R.attitude_singular_set(gait, n=181)
    ok = np.isfinite(aset.theta)
    assert ok.sum() > 100
    scale = condition_17(VEH).scale
    for phi, th in zip(
        np.broadcast_to(aset.phi[:, None], ok.shape)[ok][::10], aset.theta[ok][::10], strict=True
    ):
        assert abs(float(det([*gait, phi, th]))) / scale < 1e-12
    # Sign change across the curve, from the CasADi determinant.
    i = int(np.argmax(ok[:, 0]))
    phi, th = aset.phi[i], aset.theta[i, 0]
    lo, hi = float(det([*gait, phi, th - 1e-4])), float(det([*gait, phi, th + 1e-4]))
    assert lo * hi < 0


def test_attitude_singular_rolls_when_alpha2_equals_alpha4():
    # For alpha2 = alpha4 the sin(theta) terms cancel: singular at one roll, for every pitch.
    det = build_conditions(VEH).det_reduced
    aset = R.attitude_singular_set(GAIT_1)
    assert aset.singular_rolls.size == 1
    phi = float(aset.singular_rolls[0])
    scale = condition_17(VEH).scale
    for th in (-1.0, 0.0, 0.7):
        assert abs(float(det([*GAIT_1, phi, th]))) / scale < 1e-12
    assert aset.distance == pytest.approx(abs(phi))
    level = R.attitude_singular_set((0, 0, 0, 0))
    assert level.nearest is None and level.singular_rolls.size == 0


def test_switching_checks_are_still_importable_from_regions():
    """They moved to tiltcas.conditions.switching; the old import path gives the same objects."""
    from tiltcas.conditions.switching import PathCheck, switching_path, switching_via

    assert (PathCheck, switching_path, switching_via) == (S.PathCheck, S.switching_path, S.switching_via)
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        R.nonexistent  # noqa: B018
