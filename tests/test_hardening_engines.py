"""The library engines refuse a flight shorter than the settling window, as simulate does.

Settling is judged over the last ``settle_window`` seconds of a flight; a shorter flight
has no such stretch and was judged whole (``compare --duration 0.5``: stable). The
comparison of Section 6.3 and the tracker now refuse it before any flight
(:func:`tiltcas.flight.stability.check_judgeable`).
"""

from __future__ import annotations

import pytest

from tiltcas.cli import main
from tiltcas.errors import ParameterError
from tiltcas.model.params import SimulationConfig, StabilityCriteria
from tiltcas.overactuated.compare import Comparison
from tiltcas.track.reference import hover
from tiltcas.track.tracker import Tracker

MESSAGE = "settling window settle_window = 2 s"


def _no_flight(*args, **kwargs):
    raise AssertionError("a flight started")


def test_comparison_refuses_a_flight_shorter_than_the_window_before_any_flight(monkeypatch):
    comp = Comparison()
    with pytest.raises(ParameterError, match=MESSAGE):
        comp.fly("gait1", "paper", "rk4", 0.5)
    monkeypatch.setattr(Comparison, "fly", _no_flight)
    with pytest.raises(ParameterError, match=MESSAGE):
        comp.run(["gait1"], ["paper"], ["rk4"], 1.99)


def test_cbf_comparison_refuses_it_too():
    from tiltcas.overactuated.cbf_compare import CbfComparison

    with pytest.raises(ParameterError, match=MESSAGE):
        CbfComparison().fly("gait1", "paper", "rk4", 0.5)


def test_comparison_judges_with_its_criteria():
    """A window the flight covers is accepted: the same flight with settle_window = 0.5 flies."""
    f = Comparison(criteria=StabilityCriteria(settle_window=0.5)).fly("gait1", "paper", "rk4", 0.5)
    assert f.controller == "gait1" and f.t[0] == 0.0 and f.t.size > 1
    (run,) = Comparison().run(["gait1"], ["paper"], ["rk4"], 2.0)  # exactly the window: accepted
    assert run.controller == "gait1" and run.metrics.verdict in ("stable", "unstable")


def test_tracker_refuses_a_flight_shorter_than_the_window(monkeypatch):
    tr = Tracker(hover(), "position")
    monkeypatch.setattr(Tracker, "chunk", _no_flight)
    with pytest.raises(ParameterError, match=MESSAGE):
        tr.run(config=SimulationConfig(duration=0.5))


def test_tracker_refuses_off_grid_duration_first():
    """A duration off the control grid keeps its own message (the window check comes after)."""
    from tiltcas.flight.vehicles import ControlTiming, VehicleSpec

    tr = Tracker(hover(), "position", spec=VehicleSpec(timing=ControlTiming(rate=100.0)))
    with pytest.raises(ParameterError, match="duration") as exc:
        tr.run(config=SimulationConfig(duration=2.105))
    assert "settle_window" not in str(exc.value)


def test_tracking_comparison_refuses_before_any_flight(monkeypatch):
    from tiltcas.overactuated import track_compare

    monkeypatch.setattr(track_compare, "fly_gait", _no_flight)
    monkeypatch.setattr(track_compare, "fly_oafl", _no_flight)
    with pytest.raises(ParameterError, match=MESSAGE):
        track_compare.compare(0.5, {"circle 1 10": ["circle", "1", "10"]}, ("oafl", "gait_position"))


@pytest.mark.parametrize(
    "argv",
    [
        [
            "compare",
            "--controllers",
            "gait1",
            "--starts",
            "paper",
            "--integrators",
            "rk4",
            "--duration",
            "0.5",
        ],
        ["track", "--duration", "0.5"],
    ],
    ids=["compare", "track"],
)
def test_cli_short_flight_exits_2_naming_the_window(argv, capsys):
    assert main([*argv, "--no-progress"] if argv[0] == "compare" else argv) == 2
    err = capsys.readouterr().err
    assert MESSAGE in err and "Traceback" not in err, err
