"""``tiltcas reproduce --quick``: every stage writes its figures, data and claims; the report shows them."""

import json

import pytest

from tiltcas.experiments import STAGES
from tiltcas.report import VERDICTS
from tiltcas.report.claims import Claim


@pytest.fixture(scope="module")
def reproduced(reproduced_quick):
    return reproduced_quick


def _claims(out) -> list[Claim]:
    return [Claim.from_dict(c) for c in json.loads((out / "claims.json").read_text())]


def test_report_and_claims_exist(reproduced):
    md = (reproduced / "report.md").read_text()
    html = (reproduced / "report.html").read_text()
    claims = _claims(reproduced)
    assert md.startswith("# tiltcas reproduction report") and "<table" in html
    assert claims and all(c.verdict in VERDICTS for c in claims)
    assert all(c.reason for c in claims if c.verdict == "differs")
    assert all(k.reason for c in claims for k in c.configurations if k.verdict == "differs")
    assert len({c.key for c in claims}) == len(claims)  # stable, unique keys
    rows = [
        line
        for line in md.split("## Claims of the paper")[1].split("\n## ")[0].splitlines()
        if line.startswith("| ") and not line.startswith("| #")
    ]
    assert len(rows) == len(claims)  # one headline row per claim, in order
    for i, (row, c) in enumerate(zip(rows, claims, strict=True), 1):
        assert row.startswith(f"| {i} | ") and f"**{c.verdict}**" in row
    n_diff = sum(c.verdict == "differs" for c in claims)
    assert f"{len(claims)} claims</strong>: {len(claims) - n_diff} reproduced, {n_diff} differ" in html


REQUIRED_CLAIMS = {  # issue 7: the claims the table must cover (by their source)
    "Eq. (17)": 1,
    "Eq. (19)": 1,
    "Eq. (22)": 1,
    "Section 6.1": 4,
    "Section 6.2": 1,
    "Section 6.3": 2,
}


def test_required_claims_have_rows(reproduced):
    claims = _claims(reproduced)
    for source, n in REQUIRED_CLAIMS.items():
        found = [c for c in claims if source in c.source]
        assert len(found) >= n, (source, [c.source for c in claims])
    gait_rows = [c.claim for c in claims if "Section 6.1" in c.source]
    assert any("Gait 1" in g for g in gait_rows) and any("Gait 2" in g for g in gait_rows)


def test_one_claim_per_statement_with_configurations_as_sub_rows(reproduced):
    """Issue 11: the Section 6.2 and Fig. 27 claims appear once, configurations are sub-rows."""
    claims = _claims(reproduced)
    tri = [c for c in claims if c.claim.startswith("All 20 cases but")]
    tilt = [c for c in claims if "Fig. 27" in c.source]
    assert len(tri) == 1 and len(tilt) == 1
    for c in (*tri, *tilt):
        assert len(c.configurations) >= 2 and len({k.name for k in c.configurations}) == len(c.configurations)
        # The documented rule: the claim's verdict is the paper configuration's (the first).
        assert c.configurations[0].name.startswith("paper") and c.verdict == c.configurations[0].verdict
    names = [k.name for k in tri[0].configurations]
    assert names == ["paper", "paper-hurwitz", "paper-hurwitz-40s", "trim", "trim-hurwitz"]


def test_every_figure_and_data_file_is_non_empty(reproduced):
    html = (reproduced / "report.html").read_text()
    for stage in STAGES:
        assert f"Details of stage <code>{stage}</code>" in html
    for number in range(2, 28):  # Figs. 2-27 of the paper, each as PNG and PDF
        pngs = sorted(reproduced.glob(f"fig{number:02d}_*.png"))
        assert pngs, f"Fig. {number} missing"
        for png in pngs:
            assert png.stat().st_size > 5_000, png
            assert png.with_suffix(".pdf").stat().st_size > 1_000, png
            # a thumbnail linking to the full-size PNG and to the PDF
            assert f'<a href="{png.name}"><img src="{png.name}"' in html, png
            assert f'<a href="{png.with_suffix(".pdf").name}">PDF</a>' in html, png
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
    claims = _claims(reproduced)
    assert page.startswith("# Reproduction report")
    for i, c in enumerate(claims, 1):
        assert f"\n| {i} | " in page and f"### {i}. " in page and f"**{c.verdict}**" in page
    assert "ClaimRegistry" in page  # the API for new claims is documented on the page


def test_report_module_cli(reproduced, tmp_path, capsys):
    from tiltcas.report import docs_page, main

    assert main([str(reproduced)]) == 0
    assert capsys.readouterr().out == docs_page(reproduced)
    with pytest.raises(SystemExit) as info:  # not a reproduce directory: usage error, no traceback
        main([str(tmp_path)])
    assert info.value.code == 2 and "no claims.json" in capsys.readouterr().err


def test_reproduce_help_describes_outputs(capsys):
    from tiltcas.cli import main

    with pytest.raises(SystemExit) as info:
        main(["reproduce", "--help"])
    out = capsys.readouterr().out
    assert info.value.code == 0
    for word in ("claims.json", "report.md/.html", "--no-progress", "--quick", "offline"):
        assert word in out, word


def test_quick_report_in_a_real_browser(reproduced, tmp_path, browser_check):
    """The report of the quick run, in headless Chromium: no console error, not blank."""
    errors, spread = browser_check(reproduced / "report.html", tmp_path)
    assert errors == [] and spread > 0.05


def test_report_links_resolve(reproduced):
    """Every image and link of report.html is a file of the run (no network, nothing missing)."""
    import re

    html = (reproduced / "report.html").read_text()
    targets = set(re.findall(r'(?:src|href)="([^"#]+)"', html))
    assert targets and not [t for t in targets if "//" in t]
    assert [t for t in targets if not (reproduced / t).is_file()] == []
