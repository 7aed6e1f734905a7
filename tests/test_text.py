"""Numbers in text output: no ``-0`` (``theta=-0`` was printed for a level body's exact zero)."""

from __future__ import annotations

import math
import re

import pytest

from tiltcas.cli import main
from tiltcas.text import number, unsigned_zero

#: A printed number that is a signed zero in every notation ``format`` produces.
SIGNED_ZERO = re.compile(r"(?<![\w.])-0(?:\.0*)?(?:e[+-]\d+)?(?![\d.])")


@pytest.mark.parametrize(
    ("value", "spec", "expected"),
    [
        (-0.0, ".4g", "0"),
        (-0.0, "g", "0"),
        (-0.0, "", "0.0"),
        (-1e-9, ".2f", "0.00"),
        (-1e-9, "+.2f", "+0.00"),
        (-0.0, ".3e", "0.000e+00"),
        (-0.0, "8.3f", "   0.000"),
        (-0.0, "<8.3f", "0.000   "),
        (-1e-4, ".1%", "0.0%"),
    ],
)
def test_a_zero_prints_without_sign(value, spec, expected):
    assert format(value, spec).lstrip().startswith("-")  # what format alone gives
    assert number(value, spec) == expected


@pytest.mark.parametrize(
    ("value", "spec"),
    [
        (-0.5, ".1f"),
        (-10.0, ".0f"),
        (-1e-9, ".3g"),
        (-1e-300, ".3e"),
        (-100.0, ".0e"),
        (-0.05, ".2f"),
        (-101.0, "g"),
        (-math.inf, "g"),
        (math.nan, "g"),
        (2.5, "+.1f"),
        (0.0, ".4g"),
    ],
)
def test_every_other_number_prints_as_format_does(value, spec):
    assert number(value, spec) == format(value, spec)


def test_unsigned_zero():
    assert math.copysign(1.0, unsigned_zero(-0.0)) == 1.0
    assert unsigned_zero(-1e-300) == -1e-300 and math.isnan(unsigned_zero(math.nan))
    assert unsigned_zero(3.0) == 3.0


def test_a_level_flight_reports_final_zeros_unsigned():
    """The untilted gait holds theta at an exact zero that the integrator keeps as -0.0."""
    from tiltcas.flight.simulator import Simulator
    from tiltcas.model.params import SimulationConfig

    r = Simulator().run((0.0, 0.0, 0.0, 0.0), config=SimulationConfig(duration=0.5))
    assert float(r.attitude[-1, 1]) == 0.0  # the flight's value: an exact zero
    final = r.to_dict()["final"]
    for k in ("phi", "theta", "psi"):
        assert final[k] == 0.0 and math.copysign(1.0, final[k]) == 1.0, k
    line = f"final phi={final['phi']:.4g} theta={final['theta']:.4g} psi={final['psi']:.4g} rad"
    assert not SIGNED_ZERO.search(line), line


def test_trim_text_prints_no_signed_zero(capsys):
    assert main(["trim", "--gait", "0", "-0", "0", "0", "--attitude", "0", "-0"]) == 0
    out = capsys.readouterr().out
    assert "theta = 0 rad" in out and not SIGNED_ZERO.search(out), out
