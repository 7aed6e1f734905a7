"""The eight-input controllers with a time-varying reference (issue 15 item 5), and the stage."""

from __future__ import annotations

import numpy as np
import pytest

from tiltcas.overactuated.allocation import QPFLController
from tiltcas.overactuated.config import NMPCConfig
from tiltcas.overactuated.model import oa_state
from tiltcas.overactuated.nmpc import NMPC
from tiltcas.overactuated.tracking import TrackingNMPC, TrackingQPFL
from tiltcas.params import REQUIRED_SIGNS, Vehicle
from tiltcas.track_reference import circle, step


def _state(seed: int = 2) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = Vehicle()
    x = np.array(oa_state(tuple(s * v.hover_speed() * 1.02 for s in REQUIRED_SIGNS)), float)
    x[0:6] += rng.normal(size=6) * 0.1
    x[15:18] = rng.normal(size=3) * 0.2
    x[22:26] = rng.normal(size=4) * 0.05
    return x


def test_qp_reference_is_a_shift_of_the_regulator():
    """The plant is translation invariant: tracking p_r = c at x is regulating at x - c (compare's QP FL)."""
    c = np.array([0.7, -0.4, 0.3])
    x = _state()
    shifted = x.copy()
    shifted[0:3] -= c
    u_track = TrackingQPFL(step(*c)).command(0.4, x)
    u_reg = QPFLController().command(0.0, shifted)
    assert u_track.ok and u_reg.ok
    np.testing.assert_allclose(u_track.u, u_reg.u, rtol=1e-7, atol=1e-7)
    # a moving reference enters through p_r and its derivatives: v of the law changes with t
    tr = TrackingQPFL(circle(1.0, 10.0))
    d1, r1 = (np.asarray(a) for a in tr._terms_t(0.0, x))
    d2, r2 = (np.asarray(a) for a in tr._terms_t(2.5, x))
    np.testing.assert_array_equal(d1, d2)
    assert np.abs(r1 - r2).max() > 1.0


def test_nmpc_reference_over_the_horizon():
    """A constant reference is the shifted regulator (to solver tolerance); a moving one differs."""
    conf = NMPCConfig(solver="sqp", horizon=3)
    c = np.array([0.3, -0.2, 0.1])
    x = _state(4)
    shifted = x.copy()
    shifted[0:3] -= c
    u_track, st1, xs1 = TrackingNMPC(step(*c), config=conf).solve_once(x, t=1.0)
    u_reg, st2, xs2 = NMPC(config=conf).solve_once(shifted)
    assert st1 == st2 == "Solve_Succeeded"
    np.testing.assert_allclose(u_track, u_reg, rtol=1e-5, atol=1e-5 * np.abs(u_reg).max())
    np.testing.assert_allclose(xs1[:, 0:3] - c, xs2[:, 0:3], atol=1e-6)
    # a moving reference: stage k is pulled toward p_r(t + k T), so the plan depends on t
    moving = TrackingNMPC(circle(1.0, 2.0), config=conf)
    _, _, p0 = moving.solve_once(x, t=0.0)
    _, _, p1 = moving.solve_once(x, t=0.5)
    assert np.abs(p0[1:, 0:3] - p1[1:, 0:3]).max() > 1e-6


def test_tracking_nmpc_bad_solver():
    from tiltcas.errors import ParameterError

    with pytest.raises(ParameterError, match="solver"):
        TrackingNMPC(step(0, 0, 0), config=NMPCConfig(solver="rti_hpipm"))


def test_stage_rows_and_claims(reproduced_quick):
    """The quick stage in ``reproduce``: one row per controller, claims built on those rows."""
    import json

    from tiltcas.claims import Claim
    from tiltcas.experiments.dynamic_gaits import QUICK_CONTROLLERS

    rows = json.loads((reproduced_quick / "dynamic_gaits.json").read_text())
    assert [row["controller"] for row in rows] == list(QUICK_CONTROLLERS)
    gait = rows[0]
    assert gait["max_abs_alpha_dot"] <= 2.0 + 1e-9 and gait["max_abs_attitude"] < 1e-6
    claims = [Claim.from_dict(c) for c in json.loads((reproduced_quick / "claims.json").read_text())]
    wanted = ("level_translation", "eight_input_tilt_rates")
    mine = {k: c for c in claims for k in wanted if c.key.endswith(k)}
    assert set(mine) == set(wanted)
    rate = max(row["max_abs_alpha_dot"] for row in rows if row["controller"] == "oafl")
    assert f"{rate:.3g} rad/s" in mine["eight_input_tilt_rates"].ours
    assert (reproduced_quick / "dynamic_gaits_comparison.png").stat().st_size > 5_000
    # one figure per task: each controller's X-Y path against p_r and its tilts
    from tiltcas.experiments.dynamic_gaits import QUICK_TASKS, task_slug

    for task in QUICK_TASKS:
        for ext, size in (("png", 20_000), ("pdf", 5_000)):
            assert (reproduced_quick / f"dynamic_gaits_paths_{task_slug(task)}.{ext}").stat().st_size > size
