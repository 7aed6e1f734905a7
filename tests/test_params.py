import math

import pytest

from tiltcas.errors import ParameterError
from tiltcas.model.params import Gains, SimulationConfig, StabilityCriteria, Vehicle, as_gait


def test_defaults_are_the_papers():
    v = Vehicle()
    assert (v.m, v.L, v.g) == (0.429, 0.1785, 9.8)
    assert v.inertia == (2.24e-3, 2.99e-3, 4.80e-3)
    assert (v.Kf, v.Km) == (8.048e-6, 2.423e-7)
    g = Gains()
    assert g.kp1 == g.kp2 == g.kp3 == (1.0, 1.0, 1.0)
    assert (g.kpz1, g.kpz2, g.kpz3) == (10.0, 5.0, 10.0)


def test_hover_speed_closed_form():
    v = Vehicle()
    assert v.hover_speed() == pytest.approx(math.sqrt(0.429 * 9.8 / (4 * 8.048e-6)), rel=1e-15)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"m": -1.0}, "m"),
        ({"m": float("nan")}, "m"),
        ({"L": 0.0}, "L"),
        ({"Kf": -1e-6}, "Kf"),
        ({"Km": float("inf")}, "Km"),
        ({"inertia": (1e-3, -1e-3, 1e-3)}, "inertia[1]"),
        ({"inertia": (1e-3, 1e-3)}, "inertia"),
        ({"m": "heavy"}, "m"),
    ],
)
def test_vehicle_validation_names_field_and_value(kwargs, field):
    with pytest.raises(ParameterError) as exc:
        Vehicle(**kwargs)
    assert exc.value.field == field
    assert field in str(exc.value) and "expected" in str(exc.value)


def test_gains_vector_layout():
    g = Gains((1, 2, 3), (4, 5, 6), (7, 8, 9), 10, 11, 12)
    assert g.as_vector().tolist() == list(range(1, 13))
    assert g.loops()["theta"] == (2, 5, 8)
    assert g.loops()["Z"] == (10, 11, 12)
    with pytest.raises(ParameterError, match="kp2"):
        Gains(kp2=(1.0, float("nan"), 1.0))


def test_config_and_criteria_validation():
    with pytest.raises(ParameterError, match="duration"):
        SimulationConfig(duration=-1.0)
    with pytest.raises(ParameterError, match="dt"):
        SimulationConfig(duration=1.0, dt=2.0)
    with pytest.raises(ParameterError, match="integrator"):
        SimulationConfig(integrator="euler")
    assert SimulationConfig(duration=1.0, dt=0.01).n_steps == 100
    with pytest.raises(ParameterError, match="attitude_max"):
        StabilityCriteria(attitude_max=2.0)
    with pytest.raises(ParameterError, match="varpi_max"):
        StabilityCriteria(varpi_min=10.0, varpi_max=5.0)


def test_as_gait():
    assert as_gait([0, 1, 2, 3]) == (0.0, 1.0, 2.0, 3.0)
    with pytest.raises(ParameterError, match="gait"):
        as_gait([0, 1, 2])
    with pytest.raises(ParameterError, match=r"gait\[2\]"):
        as_gait([0, 1, float("inf"), 3])
