"""The gait rows of ``compare`` under the integral and INDI laws."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tiltcas.flight.simulator import Simulator
from tiltcas.flight.vehicles import ParameterErrors, PlantOptions, VehicleSpec
from tiltcas.model.laws import ControlLaw, default_gains
from tiltcas.model.params import GAIT_1, SimulationConfig
from tiltcas.overactuated.compare import GAIT_DT, Comparison

HEAVY = VehicleSpec(plant=PlantOptions("rigid", errors=ParameterErrors({"m": 0.1, "Kf": -0.1})))


def test_gait_row_is_the_simulator_s_flight_of_the_law():
    """compare's gait1 row under INDI is Simulator(law=indi)'s flight with the law's default gains."""
    law = ControlLaw("indi")
    cmp = Comparison(HEAVY, law=law)
    row = cmp.fly("gait1", "paper", "rk4", 6.0)
    ref = Simulator(HEAVY, law=law).run(
        GAIT_1,
        default_gains("indi")[0],
        cmp.start_state("gait1", "paper"),
        SimulationConfig(duration=6.0, dt=GAIT_DT),
    )
    np.testing.assert_array_equal(row.attitude, ref.attitude)
    np.testing.assert_array_equal(row.varpi, ref.varpi)
    assert row.verdict == ref.verdict


def test_robust_laws_hold_the_gait_rows_on_a_heavier_vehicle():
    """+10 % m, -10 % K_f, from the start of Section 5.3: the paper law's rows fail, the new laws' settle."""
    paper = Comparison(HEAVY).run(["gait1", "gait2"], ["paper"], ["rk4"], 20.0)
    assert not any(r.metrics.verdict == "stable" for r in paper)
    for name in ("integral", "indi"):
        runs = Comparison(HEAVY, law=ControlLaw(name)).run(
            ["gait1", "gait2"], ["paper"], ["rk4"], 20.0, sensitivity=True
        )
        assert [r.metrics.verdict for r in runs] == ["stable", "stable"], name
        for r in runs:  # the perturbed rerun is flown; the stiffness needs the law's states: not formed
            assert r.sensitivity is not None and not r.sensitivity["shift"]["verdict_changed"]
            assert r.stiffness is None


def test_cli_compare_law_json_and_refusals(capsys):
    from tiltcas.cli import main

    base = ["compare", "--controllers", "gait1", "--starts", "paper", "--integrators", "rk4"]
    base += ["--duration", "6", "--no-sensitivity", "--no-progress", "--json"]
    assert main([*base, "--law", "integral", "--ki", "2", "1"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["gait_law"]["law"] == {"name": "integral", "ki": [2.0, 2.0, 2.0, 1.0]}
    assert d["gait_law"]["gains"]["kp1"] == pytest.approx([4.0, 4.0, 4.0])  # (s + 1)^4
    for extra in (["--law", "indi", "--allocation", "cbf-qp"], ["--ki", "1", "1"]):
        assert main([*base, *extra]) == 2, extra
        err = capsys.readouterr().err
        assert "error" in err and "Traceback" not in err
