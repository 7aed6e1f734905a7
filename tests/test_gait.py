"""Exploration (Eqs. 23-26) of tiltcas.sweep.explore; atlas grid, Section 6.2 check of tiltcas.sweep.atlas."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from tiltcas.conditions.families import REGION_22, TRIANGLE_62, Case, all_cases, family
from tiltcas.errors import ParameterError
from tiltcas.flight.simulator import Simulator, initial_state
from tiltcas.model.params import GAIT_2, Gains, SimulationConfig, StabilityCriteria
from tiltcas.sweep import explore as gait_mod
from tiltcas.sweep.atlas import (
    atlas,
    atlas_points,
    check_triangle,
    exploration_covers_triangle,
    in_triangle,
    paper_expects_triangle,
)
from tiltcas.sweep.explore import (
    DIRECTIONS,
    Outcome,
    SweepConfig,
    direction,
    explore,
    gait_key,
    plan_direction,
    simulate_gaits,
)

HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)


def synthetic(stable):
    """An evaluator from a predicate on gaits (no simulation)."""
    calls = []

    def evaluate(gaits):
        calls.append(len(gaits))
        return [Outcome(tuple(g), bool(stable(g)), None if stable(g) else "diverged") for g in gaits]

    evaluate.calls = calls
    return evaluate


def run_plan(n, stable_idx, method, coarse=5):
    known = {}
    while True:
        p = plan_direction(n, known, method, coarse)
        if p.done:
            return p, len(known)
        for k in p.need:
            known[k] = stable_idx(k)


# ------------------------------------------------------------------ directions
def test_directions_follow_eqs_23_to_25():
    case = Case("custom", 0.1, -0.2)
    expect = {"23": (-1, -1.0, 1.5, 150), "24": (1, -1.0, 1.5, 150), "25": (1, 1.0, 1.0, 100)}
    for d in DIRECTIONS:
        sign, ratio, length, n = expect[d.name]
        assert d.n_steps(0.01) == n
        g = d.gait(case, n, 0.01)
        assert g[0] == 0.1 and g[2] == -0.2
        assert g[1] == pytest.approx(sign * length, abs=1e-12)
        assert g[3] == pytest.approx(ratio * g[1], abs=1e-12)
        assert d.gait(case, 0, 0.01)[1] == 0.0
    assert direction("24") is DIRECTIONS[1]
    with pytest.raises(ParameterError):
        direction("26")
    with pytest.raises(ParameterError):
        DIRECTIONS[0].n_steps(0.07)  # does not divide 1.5


def test_gait_key_is_canonical():
    assert gait_key((0.0, -0.0, 1e-12, 0.1)) == gait_key((0.0, 0.0, 0.0, 0.1 + 1e-13))
    assert gait_key((0.0, 0.0, 0.0, 0.1)) != gait_key((0.0, 0.0, 0.0, 0.100000002))


# ------------------------------------------------------------------ Eq. (26) search plans
@pytest.mark.parametrize("method", ["scan", "bisect"])
def test_plan_finds_the_boundary_of_every_monotone_direction(method):
    n = 30
    for t in range(0, n + 2):  # stable iff k < t
        p, _ = run_plan(n, lambda k, t=t: k < t, method)
        assert p.last_stable == (None if t == 0 else min(t, n + 1) - 1)
        assert p.first_unstable == (t if t <= n else None)


def test_bisect_needs_fewer_flights_than_scan():
    _, n_scan = run_plan(150, lambda k: k < 120, "scan")
    _, n_bis = run_plan(150, lambda k: k < 120, "bisect")
    assert n_scan == 121 and n_bis < 40


def test_bisect_misses_an_unstable_island_the_scan_finds():
    """The assumption of the coarse pass, stated as a test: an island between coarse points."""
    stable = lambda k: k != 2 and k < 20  # noqa: E731
    assert run_plan(30, stable, "scan")[0].last_stable == 1
    assert run_plan(30, stable, "bisect")[0].last_stable == 19


def test_explore_alpha2M_is_eq26_on_a_synthetic_stability_set():
    # stable iff |alpha2| <= 0.37 + alpha1 (alpha1 shifts the boundary per case)
    cases = [Case("custom", 0.0, 0.0), Case("custom", 0.2, 0.4), Case("custom", -0.5, 0.0)]
    ev = synthetic(lambda g: abs(g[1]) <= 0.37 + g[0] + 1e-12)
    for method in ("scan", "bisect"):
        res = explore(cases, ev, 0.01, method=method)
        for e in res:
            lim = 0.37 + e.case.alpha1
            if lim < 0:
                assert e.alpha2M is None and e.first_unstable.gait[1] == 0.0
                continue
            want = min(math.floor(lim * 100 + 1e-9) / 100, e.direction.length)
            assert abs(e.alpha2M) == pytest.approx(want)
            assert np.sign(e.alpha2M or 1) == e.direction.sign or e.alpha2M == 0
            if e.reached_end:
                assert abs(e.alpha2M) == e.direction.length
            else:
                assert abs(e.first_unstable.gait[1]) == pytest.approx(abs(e.alpha2M) + 0.01)
    covering = explore([Case("custom", 2.0, 0.0)], ev, 0.05)
    assert exploration_covers_triangle(covering)
    assert not exploration_covers_triangle(explore(cases[:1], ev, 0.05))


@pytest.mark.slow
def test_exploration_bisection_equals_plain_scan_on_simulated_flights():
    """alpha2M of the coarse pass + bisection equals that of a plain serial scan of Eq. (26).

    The reference scan calls Simulator.run gait by gait with its own loop; nothing of the
    search code is shared. Hurwitz gains, so the boundaries are away from alpha2 = 0.
    """
    config = SweepConfig(gains=HURWITZ, backend="sx")
    cases = [family("equal").cases()[2], family("half").cases()[0], family("negative-half").cases()[3]]
    res = explore(cases, lambda g: simulate_gaits(g, config), 0.02, method="bisect", coarse=5)
    sim = Simulator(backend="sx")
    for e in res:
        n = e.direction.n_steps(0.02)
        last = None
        for k in range(n + 1):
            g = e.direction.gait(e.case, k, 0.02)
            r = sim.run(g, HURWITZ, initial_state("paper", g), config.simulation, record_every=10**6)
            if not r.stable:
                assert e.first_unstable.cause == r.verdict.cause
                break
            last = k
        expected = None if last is None else e.direction.alpha2(last, 0.02)
        assert e.alpha2M == expected, (e.case.label, e.direction.name)
    assert any(e.alpha2M not in (None, 0.0) for e in res)  # a non-trivial boundary was tested


# ------------------------------------------------------------------ atlas
def test_atlas_points_on_region_22_at_half_a_radian():
    pts = {tuple(p) for p in atlas_points(0.5, 0.0)}
    expected = {
        (-1.5, 1.5),
        (-1.0, 1.0),
        (-0.5, 0.5),
        (-0.5, 1.0),
        (0.0, 0.0),
        (0.0, 0.5),
        (0.0, 1.0),
        (0.5, -0.5),
        (0.5, 0.0),
        (0.5, 0.5),
        (0.5, 1.0),
        (1.0, -1.0),
        (1.0, -0.5),
        (1.0, 0.0),
        (1.0, 0.5),
        (1.0, 1.0),
        (1.5, -1.5),
    }
    assert pts == expected


def test_atlas_points_with_margin_match_a_brute_force_reference():
    res, margin = 0.05, 0.12
    pts = {tuple(p) for p in atlas_points(res, margin)}
    ax = np.round(np.arange(-34, 35) * res, 9)
    grid = np.array([(a, b) for a in ax for b in ax])
    tri = np.array(REGION_22)
    inside = MplPath(np.vstack([tri, tri[0]])).contains_points(grid, radius=1e-9) | MplPath(
        np.vstack([tri, tri[0]])
    ).contains_points(grid, radius=-1e-9)
    s = np.linspace(0, 1, 2001)[:, None]
    edge_pts = np.vstack([tri[i] + s * (tri[(i + 1) % 3] - tri[i]) for i in range(3)])
    dist = np.concatenate(
        [
            np.min(np.linalg.norm(part[:, None, :] - edge_pts[None], axis=2), axis=1)
            for part in np.array_split(grid, 20)
        ]
    )
    expected = {tuple(p) for p in grid[inside | (dist <= margin)]}
    assert pts == expected
    for v in (*REGION_22, *TRIANGLE_62, (0.0, 0.0)):
        assert tuple(v) in pts


def test_in_triangle_includes_edges_and_vertices():
    p = np.array([[-1.3, 1.3], [0.0, 0.0], [1.0, 1.0], [1.15, -0.15], [1.3, -1.29], [0.0, 1.2]])
    assert in_triangle(p, TRIANGLE_62).tolist() == [True, True, True, True, False, False]


def test_check_triangle_on_a_synthetic_atlas():
    cases = family("half").cases()
    ev = synthetic(lambda g: g[1] < 1.0 or g[0] < 0)
    grid = atlas(cases, ev, 0.25, 0.0)
    assert ev.calls == [len(cases) * len(atlas_points(0.25, 0.0))]
    checks = [check_triangle(g) for g in grid]
    for c in checks:
        n = int(np.sum(in_triangle(atlas_points(0.25, 0.0), TRIANGLE_62)))
        assert c.n_points == n
        if c.case.alpha1 < 0:
            assert c.contains and c.causes == {}
        else:
            assert not c.contains and c.causes == {"diverged": c.n_points - c.n_stable}
            assert c.nearest_failure.gait[1] == 1.0 and c.nearest_failure.gait[3] == 0.0
    assert [c.agrees for c in checks] == [True, True, False, False, True]  # (0.2, 0.4) agrees


def test_paper_expects_the_triangle_for_19_of_20_cases():
    flags = {c.label: paper_expects_triangle(c) for c in all_cases()}
    assert sum(flags.values()) == 19 and flags["half (0.2, 0.4)"] is False


# ------------------------------------------------------------------ configuration and flights
def test_sweep_config_key_includes_the_simulator_revision(monkeypatch):
    import tiltcas.flight.simulator

    base = SweepConfig(backend="sx")
    assert base.to_dict()["simulator_revision"] == tiltcas.flight.simulator.SIMULATOR_REVISION
    before = base.key()
    monkeypatch.setattr(
        tiltcas.flight.simulator, "SIMULATOR_REVISION", tiltcas.flight.simulator.SIMULATOR_REVISION + 1
    )
    assert base.to_dict()["simulator_revision"] == tiltcas.flight.simulator.SIMULATOR_REVISION
    assert base.key() != before
    monkeypatch.undo()
    assert base.key() == before


def test_sweep_config_key_changes_with_everything_that_changes_a_verdict():
    base = SweepConfig(backend="sx")
    assert base.key() == SweepConfig(backend="sx").key() == SweepConfig(backend="sx", batch=1).key()
    others = [
        SweepConfig(start="trim", backend="sx"),
        SweepConfig(gains=HURWITZ, backend="sx"),
        SweepConfig(simulation=SimulationConfig(duration=10.0), backend="sx"),
        SweepConfig(criteria=StabilityCriteria(attitude_tol=0.05), backend="sx"),
        SweepConfig(backend="compiled"),
    ]
    keys = {c.key() for c in others}
    assert base.key() not in keys and len(keys) == len(others)
    with pytest.raises(ParameterError):
        SweepConfig(start="sideways")
    with pytest.raises(ParameterError):
        SweepConfig(batch=0)


def test_simulate_gaits_matches_the_simulator_and_the_known_gait_2_failure():
    config = SweepConfig(backend="sx")
    out = simulate_gaits([GAIT_2, (0.0, 0.0, 0.0, 0.0)], config)
    assert not out[0].stable
    # Regression snapshot: 4.65 s is the code's own output (RK4, dt = 0.01 s, paper start), not a
    # printed value. The independent check beside it: a second integrator, test below.
    assert out[0].t_fail == pytest.approx(4.65, abs=0.011)  # Gait 2 fails at 4.65 s (paper start)
    assert out[1].stable and out[1].cause is None
    r = Simulator(backend="sx").run(GAIT_2, Gains(), None, config.simulation)
    v = r.verdict
    assert (out[0].cause, out[0].t_fail, out[0].detail) == (v.cause, v.t_fail, v.detail)
    np.testing.assert_allclose(out[0].min_abs_varpi, r.min_abs_varpi, rtol=0, atol=0)


def test_gait_2_failure_time_agrees_with_a_second_integrator():
    """Independent check of the snapshot above: adaptive CVODES fails within 0.05 s of RK4."""
    rk4 = Simulator(backend="sx").run(GAIT_2, Gains(), None, SimulationConfig(duration=6.0))
    cv = Simulator(backend="sx").run(
        GAIT_2, Gains(), None, SimulationConfig(duration=6.0, integrator="cvodes")
    )
    assert not rk4.stable and not cv.stable
    assert abs(cv.t[-1] - rk4.verdict.t_fail) < 0.05, (cv.verdict, rk4.verdict)


def test_failed_starts_and_simulations_are_recorded_not_raised(monkeypatch):
    short = StabilityCriteria(settle_window=1.0)  # judged over the whole 1 s flight
    config = SweepConfig(
        start="trim", simulation=SimulationConfig(duration=1.0), criteria=short, backend="sx"
    )
    no_trim = (-0.075, -1.5, -0.075, 1.5)  # its trim breaks the sign pattern (tiltcas.conditions.trim)
    bad = (0.0, 0.1, 0.0, 0.1)
    sim = gait_mod._simulator(config)
    original = sim.verdicts  # what a sweep flies its batches with

    def flaky(gaits, *a, **k):
        if any(tuple(g) == bad for g in gaits):
            raise RuntimeError("boom")
        return original(gaits, *a, **k)

    monkeypatch.setattr(sim, "verdicts", flaky)
    out = simulate_gaits([(0.0, 0.0, 0.0, 0.0), no_trim, bad, (0.0, 0.2, 0.0, 0.2)], config)
    assert [o.gait for o in out][1] == no_trim
    assert out[0].stable and out[3].stable
    assert out[1].cause == "start_failed" and "trim" in out[1].detail
    assert out[2].cause == "simulation_error" and "boom" in out[2].detail


def test_gait_key_of_a_float_tuple_is_the_key_of_the_validated_gait():
    """The tuple fast path gives the general path's key (rounding ties, signed zeros, tiny values)."""
    import random

    from tiltcas.model.params import as_gait
    from tiltcas.sweep.explore import GAIT_DECIMALS, gait_key

    def general(g):
        return ",".join(f"{round(float(a), GAIT_DECIMALS) + 0.0:.9f}" for a in as_gait(g))

    rng = random.Random(1)
    values = [-0.0, 0.0, 1e-10, -1e-10, 5e-10, -4.9999999e-10, 1.5e-9, 2.0000000005, -1.2345678905]
    for _ in range(20000):
        g = tuple(rng.choice([rng.uniform(-2, 2), round(rng.uniform(-2, 2), 3), *values]) for _ in range(4))
        assert gait_key(g) == general(g) == gait_key(list(g)) == gait_key(np.array(g))
    assert gait_key((-0.0, 0.0, -4e-10, 0.1)) == "0.000000000,0.000000000,0.000000000,0.100000000"
