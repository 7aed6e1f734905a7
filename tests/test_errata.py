from pathlib import Path

import pytest

from tiltcas.conditions.errata import model_errata

DOC = Path(__file__).resolve().parents[1] / "docs" / "errata.md"


@pytest.fixture(scope="module")
def errata():
    return model_errata()


def test_every_erratum_is_listed_in_the_docs(errata):
    text = DOC.read_text()
    for e in errata:
        assert e.equation.split(",")[0].split(" (")[0] in text, e.equation


def test_printed_kf_factor_is_exactly_kf(errata):
    e = next(e for e in errata if e.equation.startswith("Eq. (10)"))
    assert "8.0480e-06 times" in e.evidence


def test_printed_drift_differs_off_level_and_agrees_level(errata):
    e = next(e for e in errata if e.equation.startswith("Eq. (12)"))
    # "... by up to X% ... and by Y at phi = theta = 0"
    pct = float(e.evidence.split("by up to ")[1].split("%")[0])
    level = float(e.evidence.split("and by ")[1].split(" at phi")[0])
    assert pct > 1.0 and level < 1e-12
