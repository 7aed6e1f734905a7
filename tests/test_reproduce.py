"""``tiltcas reproduce --quick``: every stage writes its figures, data and claims."""

import json

import pytest

from tiltcas.cli import main
from tiltcas.experiments import STAGES
from tiltcas.report import VERDICTS


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "--quick", "--out", str(out)]) == 0
    return out


def test_report_and_claims_exist(reproduced):
    md = (reproduced / "report.md").read_text()
    html = (reproduced / "report.html").read_text()
    claims = json.loads((reproduced / "claims.json").read_text())
    assert md.startswith("# tiltcas reproduction report") and "<table>" in html
    assert claims and all(c["verdict"] in VERDICTS for c in claims)
    assert all(c["reason"] for c in claims if c["verdict"] == "differs")
    for c in claims:  # every claim is a row of the report's table
        assert c["source"] in md


def test_every_figure_and_data_file_is_non_empty(reproduced):
    md = (reproduced / "report.md").read_text()
    for stage in STAGES:
        assert f"Stage `{stage}`" in md
    figures = sorted(reproduced.glob("fig*.png"))
    assert figures
    for png in figures:
        assert png.stat().st_size > 5_000, png
        assert png.with_suffix(".pdf").stat().st_size > 1_000, png
    for data in (reproduced / "data").iterdir():
        assert data.stat().st_size > 0


def test_section_61_figures(reproduced):
    for n, kind in ((14, "attitude"), (15, "altitude"), (16, "speeds"), (17, "attitude"),
                    (18, "altitude"), (19, "speeds")):  # fmt: skip
        assert (reproduced / f"fig{n:02d}_{kind}.png").exists()


def test_docs_page_lists_every_claim(reproduced):
    from tiltcas.report import docs_page

    page = docs_page(reproduced)
    claims = json.loads((reproduced / "claims.json").read_text())
    assert page.startswith("# Reproduction report")
    assert page.count("\n| ") >= len(claims)
