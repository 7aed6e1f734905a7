"""Tracking flights (moving gaits) under the integral and INDI laws."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tiltcas.flight.vehicles import ControlTiming, ParameterErrors, PlantOptions, VehicleSpec
from tiltcas.model.laws import ControlLaw
from tiltcas.model.params import SimulationConfig
from tiltcas.track.reference import position_reference
from tiltcas.track.tracker import HURWITZ_GAINS, Tracker, track_default_gains

HEAVY = PlantOptions("rigid", errors=ParameterErrors({"m": 0.1, "Kf": -0.1}))
CIRCLE = position_reference(["circle", "1", "10"])


def test_integral_law_with_zero_ki_is_the_paper_law():
    """ki = 0: the integral law's command is the paper law's, on the moving gait's own parts."""
    cfg = SimulationConfig(duration=4.0)
    a = Tracker(CIRCLE, "position").run(HURWITZ_GAINS, config=cfg)
    b = Tracker(CIRCLE, "position", control_law=ControlLaw("integral", ki=(0, 0, 0, 0))).run(
        HURWITZ_GAINS, config=cfg
    )
    np.testing.assert_allclose(b.position, a.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-6)
    assert b.to_dict()["control_law"] == {"name": "integral", "ki": [0.0, 0.0, 0.0, 0.0]}


@pytest.mark.parametrize(
    "timing", [ControlTiming(), ControlTiming(250.0, 1, 0.002, 0)], ids=["continuous", "sampled"]
)
def test_robust_laws_track_a_circle_on_a_heavier_vehicle(timing):
    """+10 % mass, -10 % K_f: the paper law leaves metres of altitude error; the new laws settle."""
    spec = VehicleSpec(plant=HEAVY, timing=timing)
    cfg = SimulationConfig(duration=20.0)
    paper = Tracker(CIRCLE, "position", spec=spec).run(HURWITZ_GAINS, config=cfg)
    assert not paper.verdict.stable and abs(paper.position[-1, 2]) > 1.0
    for name in ("integral", "indi"):
        gains, ki = track_default_gains(name)
        law = ControlLaw(name, ki=ki) if name == "integral" else ControlLaw(name)
        r = Tracker(CIRCLE, "position", spec=spec, control_law=law).run(gains, config=cfg)
        assert r.verdict.stable, (name, r.verdict)
        assert abs(r.position[-1, 2]) < 0.02  # Z settled to the criterion's tolerance
        assert r.metrics()["rms_position_error"] < 0.2  # the 1 m circle, as on the nominal vehicle


def test_track_default_gains_are_the_stated_pole_placement():
    g, ki = track_default_gains("integral")
    assert g.kp1[0] == pytest.approx(16) and g.kp2[0] == pytest.approx(96) and g.kp3[0] == pytest.approx(256)
    assert ki[0] == pytest.approx(256) and ki[3] == pytest.approx(256)  # (s + 4)^4
    g, ki = track_default_gains("indi")
    assert (g.kp1[0], g.kp2[0], g.kp3[0]) == pytest.approx((12, 48, 64)) and ki is None  # (s + 4)^3
    assert track_default_gains("paper") == (HURWITZ_GAINS, None)


def test_cli_track_law_json_and_bad_input(capsys):
    from tiltcas.cli import main

    base = ["track", "--reference", "circle", "1", "10", "--duration", "6", "--json"]
    assert main([*base, "--law", "indi", "--indi-cutoff", "4"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["control_law"] == {"name": "indi", "cutoff_hz": 4.0, "damping": pytest.approx(2**-0.5)}
    assert d["gait_law"] == "position"
    for extra in (["--ki", "1", "1"], ["--law", "indi", "--indi-cutoff", "200", "--control-rate", "250"]):
        assert main([*base, *extra]) == 2, extra
        err = capsys.readouterr().err
        assert "error" in err and "Traceback" not in err
