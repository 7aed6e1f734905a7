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
    rows = [
        line
        for line in md.split("## Claims of the paper")[1].split("\n## ")[0].splitlines()
        if line.startswith("| ") and not line.startswith("| Claim")
    ]
    assert len(rows) == len(claims)  # one table row per claim, in order
    for row, c in zip(rows, claims, strict=True):
        assert row.startswith("| " + c["claim"].replace("|", "\\|")[:40])


REQUIRED_CLAIMS = {  # issue 7: the claims the table must cover (by their source)
    "Eq. (17)": 1,
    "Eq. (19)": 1,
    "Eq. (22)": 1,
    "Section 6.1": 4,
    "Section 6.2": 1,
    "Section 6.3": 2,
}


def test_required_claims_have_rows(reproduced):
    claims = json.loads((reproduced / "claims.json").read_text())
    for source, n in REQUIRED_CLAIMS.items():
        found = [c for c in claims if source in c["source"]]
        assert len(found) >= n, (source, [c["source"] for c in claims])
    gait_rows = [c["claim"] for c in claims if "Section 6.1" in c["source"]]
    assert any("Gait 1" in g for g in gait_rows) and any("Gait 2" in g for g in gait_rows)


def test_every_figure_and_data_file_is_non_empty(reproduced):
    md = (reproduced / "report.md").read_text()
    for stage in STAGES:
        assert f"Stage `{stage}`" in md
    for number in range(2, 28):  # Figs. 2-27 of the paper, each as PNG and PDF
        pngs = sorted(reproduced.glob(f"fig{number:02d}_*.png"))
        assert pngs, f"Fig. {number} missing"
        for png in pngs:
            assert png.stat().st_size > 5_000, png
            assert png.with_suffix(".pdf").stat().st_size > 1_000, png
    for data in (reproduced / "data").iterdir():
        assert data.stat().st_size > 0


def test_section_61_figures(reproduced):
    for n, kind in (
        (14, "attitude"),
        (15, "altitude"),
        (16, "speeds"),
        (17, "attitude"),
        (18, "altitude"),
        (19, "speeds"),
    ):
        assert (reproduced / f"fig{n:02d}_{kind}.png").exists()


def test_docs_page_lists_every_claim(reproduced):
    from tiltcas.report import docs_page

    page = docs_page(reproduced)
    claims = json.loads((reproduced / "claims.json").read_text())
    assert page.startswith("# Reproduction report")
    assert page.count("\n| ") >= len(claims)


def test_report_module_cli(reproduced, tmp_path, capsys):
    from tiltcas.report import docs_page, main

    assert main([str(reproduced)]) == 0
    assert capsys.readouterr().out == docs_page(reproduced)
    with pytest.raises(SystemExit) as info:  # not a reproduce directory: usage error, no traceback
        main([str(tmp_path)])
    assert info.value.code == 2 and "no claims.json" in capsys.readouterr().err
