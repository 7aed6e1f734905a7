"""Vehicle files, ``tiltcas vehicle --show`` and the plant options of the CLI (issue 13)."""

import json
import subprocess
import sys

import pytest

from tiltcas.cli import main
from tiltcas.errors import ParameterError
from tiltcas.flight.vehicles import (
    ActuatorLimits,
    ControlTiming,
    ParameterErrors,
    PlantOptions,
    Spread,
    VehicleSpec,
    load_vehicle,
    parse_key_values,
)
from tiltcas.model.params import Vehicle
from tiltcas.sweep.explore import SweepConfig

TOML = """
design = "rigid"

[vehicle]
m = 0.5
inertia = [2.5e-3, 3.0e-3, 5.0e-3]

[plant]
model = "rigid"
rotor_inertia = 2e-5
motor_limits = { varpi_min = 100, varpi_max = 700, accel_max = 3000 }
param_error = { m = 0.05, com_x = 0.01 }

[timing]
rate = 500
delay_steps = 1
"""


def test_toml_and_json_files_round_trip(tmp_path):
    f = tmp_path / "v.toml"
    f.write_text(TOML)
    spec = load_vehicle(f)
    assert spec.vehicle == Vehicle(m=0.5, inertia=(2.5e-3, 3.0e-3, 5.0e-3))
    assert spec.plant == PlantOptions(
        "rigid", 2e-5, ActuatorLimits((100.0, 700.0), 3000.0), ParameterErrors.of(m=0.05, com_x=0.01)
    )
    assert spec.design == "rigid" and spec.timing == ControlTiming(500.0, 1)
    j = tmp_path / "v.json"
    j.write_text(json.dumps(spec.to_dict()))
    assert load_vehicle(j) == spec
    assert VehicleSpec().is_paper and not spec.is_paper


@pytest.mark.parametrize(
    "text, match",
    [
        ("[vehicle]\ninertia = [1e-3, 1e-3, 5e-3]\n", "triangle inequality"),
        ("[vehicle]\nKf = 0\n", "Kf"),
        ("[vehicle]\ninertia = [1e-3, -1e-3, 1e-3]\n", "inertia"),
        ("[plant]\nmotor_limits = { varpi_min = 700, varpi_max = 100 }\n", "varpi_min"),
        ("[plant]\nmotor_limits = { varpi_min = 100 }\n", "both"),
        ("[plant]\nparam_error = { mass = 0.1 }\n", "param_error"),
        ("[timing]\nrate = -1\n", "control_rate"),
        ("[engine]\nx = 1\n", "section"),
        ("[plant]\nmodel = 'flexible'\n", "plant"),
        ("not toml at all = = =\n", "valid TOML"),
    ],
)
def test_bad_vehicle_files_name_the_value(tmp_path, text, match):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ParameterError, match=match):
        load_vehicle(f)


def test_key_value_parsing_and_spreads():
    assert dict(parse_key_values(["m=0.1", "Kf=-5%"], "param_error")) == {
        "m": 0.1,
        "Kf": pytest.approx(-0.05),
    }
    with pytest.raises(ParameterError, match="KEY=REL"):
        parse_key_values(["m"], "spread")
    with pytest.raises(ParameterError, match="100 %"):
        Spread((("m", 1.0),))
    with pytest.raises(ParameterError):
        Spread((("m", 0.0),))


def test_paper_sweep_keys_are_unchanged_by_the_new_fields():
    base = SweepConfig(backend="sx")
    assert "plant" not in base.to_dict() and "design" not in base.to_dict()
    assert (
        base.key()
        == SweepConfig(backend="sx", spec=VehicleSpec(plant=PlantOptions(), timing=ControlTiming())).key()
    )
    rigid = SweepConfig(backend="sx", spec=VehicleSpec(plant=PlantOptions("rigid")))
    assert rigid.key() != base.key() and rigid.to_dict()["plant"]["model"] == "rigid"
    with pytest.raises(ParameterError, match="delay_steps"):
        SweepConfig(backend="sx", spec=VehicleSpec(timing=ControlTiming(10.0, 500)))


def test_vehicle_show_prints_a_valid_vehicle_file(tmp_path, capsys):
    f = tmp_path / "v.toml"
    f.write_text(TOML)
    assert main(["vehicle", "--show", "--vehicle", str(f), "--noise", "0.001", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["timing"]["noise"] == 0.001 and data["plant"]["rotor_inertia"] == 2e-5
    g = tmp_path / "shown.json"
    g.write_text(json.dumps(data))
    assert load_vehicle(g).timing.noise == 0.001


def test_simulate_json_has_plant_and_design_blocks(capsys):
    args = [
        "simulate",
        "--gait",
        "-0.1",
        "0.1",
        "-0.2",
        "0.1",
        "--kp",
        "3",
        "3",
        "1",
        "--duration",
        "2",
        "--backend",
        "sx",
    ]
    assert main([*args, "--json"]) == 0
    paper = json.loads(capsys.readouterr().out)
    assert paper["plant"]["model"] == "paper" and paper["design"]["model"] == "paper"
    extra = [
        "--plant",
        "rigid",
        "--design",
        "rigid",
        "--motor-limits",
        "250",
        "350",
        "--motor-accel-max",
        "100",
    ]
    assert main([*args, *extra, "--json"]) == 0
    full = json.loads(capsys.readouterr().out)
    assert set(paper) <= set(full)
    assert full["plant"]["motor_limits"] == {"varpi_min": 250.0, "varpi_max": 350.0, "accel_max": 100.0}
    assert max(full["plant"]["bound_time"]["accel_max"]) > 0


@pytest.mark.parametrize(
    "extra",
    [
        ["--control-rate", "0"],
        ["--control-rate", "0.1"],
        ["--control-rate", "5e-324"],  # rate * dt underflows to 0: refused, no ZeroDivisionError
        ["--control-rate", "10", "--delay-steps", "100"],
        ["--motor-limits", "400", "300"],
        ["--param-error", "m=1.2"],
        ["--noise", "0.1"],
        ["--rotor-inertia", "-1"],
    ],
)
def test_cli_bad_vehicle_options_exit_2(extra, capsys):
    assert main(["simulate", "--gait", "0", "0", "0", "0", "--duration", "5", *extra]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "expected" in err


def test_cli_exit_status_2_in_a_subprocess():
    cmd = [sys.executable, "-m", "tiltcas", "simulate", "--gait", "0", "0", "0", "0", "--control-rate", "-3"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "control_rate" in p.stderr


def test_work_bounds_of_the_new_options(capsys):
    base = ["simulate", "--gait", "0", "0", "0", "0", "--duration", "1", "--backend", "sx"]
    assert main([*base, "--control-rate", "1e300"]) == 2  # too many samples
    assert main([*base, "--control-rate", "2", "--dt", "1e-4"]) == 2  # too many unrolled RK4 steps
    err = capsys.readouterr().err
    assert "samples per flight" in err and "integration steps" in err
    robust = ["atlas", "--case", "0.1", "0.2", "--spread", "m=0.1", "--no-store", "--executor", "serial"]
    assert main([*robust, "--robust", str(10**9)]) == 2
    assert "variants" in capsys.readouterr().err
