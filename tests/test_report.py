"""The report's rendering: Markdown with markdown-it-py, offline MathML, templates, a real browser."""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET

import matplotlib.pyplot as plt
import numpy as np

from tiltcas.report import write_report
from tiltcas.report.claims import Claim, Configuration, StageResult
from tiltcas.report.render import code_monomials, inline_html, markdown_html, to_latex


def test_monomials_and_greek_become_latex_outside_code():
    assert to_latex("term +5.592 * c1*c2*s4*stheta here") == r"term +5.592 * $c_1 c_2 s_4 s_{\theta}$ here"
    assert to_latex("missing s2; s_theta vs c_theta") == r"missing $s_2$; $s_{\theta}$ vs $c_{\theta}$"
    assert to_latex("alpha2M and varpi_1,3 < 0, |varpi| = 300, pi/2") == (
        r"$\alpha_{2M}$ and $\varpi_{1,3}$ < 0, |$\varpi$| = 300, $\pi$/2"
    )
    # Code spans, existing math, link targets and words that merely contain the names stay.
    for text in ("`c1*c2`", "$c_1$", "[x](fig_phi.png)", "philosophy, alphabet, cos1", "alpha2M(x)"):
        assert to_latex(text).count("$") == text.count("$") or text == "alpha2M(x)"
    assert to_latex("varpi_i' = 1, varpi_1,3 < 0, varpi_2,4 > 0") == (
        r"$\varpi_i$' = 1, $\varpi_{1,3}$ < 0, $\varpi_{2,4}$ > 0"
    )
    assert code_monomials("a c1*c2*cphi b `c3*c4`") == "a `c1*c2*cphi` b `c3*c4`"


def _mathml_ok(html: str) -> int:
    n = 0
    start = 0
    while (i := html.find("<math", start)) >= 0:
        j = html.index("</math>", i) + len("</math>")
        ET.fromstring(html[i:j])  # well-formed MathML
        n += 1
        start = j
    return n


def test_markdown_renders_tables_nested_lists_and_math():
    md = (
        "- outer c1*c2*c3*c4*cphi*ctheta\n  - inner item\n- second\n\n"
        "| a | b |\n|---|---|\n| s1 | **bold** \\| pipe |\n\n$\\frac{1}{\\rho}$ = 0.1687\n"
    )
    html = str(markdown_html(md))
    assert html.count("<ul>") == 2 and "<li>inner item</li>" in html  # nested list, not raw text
    assert "<table>" in html and "<strong>bold</strong> | pipe" in html
    assert "<em>" not in html  # the asterisks of the monomial are not italics
    assert _mathml_ok(html) >= 3 and "<mfrac>" in html
    one = str(inline_html("Eq. (19): c1*c2*c3*c4 and **x**"))
    assert not one.startswith("<p>") and "<strong>x</strong>" in one and "<math" in one


def _stages(tmp_path) -> list[StageResult]:
    fig, ax = plt.subplots(figsize=(4, 3))
    t = np.linspace(0, 6, 200)
    ax.plot(t, np.sin(t), label=r"$\phi$")
    ax.set_xlabel("t [s]")
    ax.legend()
    png, pdf = tmp_path / "fig99_demo.png", tmp_path / "fig99_demo.pdf"
    fig.savefig(png, dpi=80)
    fig.savefig(pdf)
    rows = [
        Configuration("paper", "3/20 stable", "paper start", "differs", "marginal loops (s + 1)(s^2 + 1)"),
        Configuration("hurwitz", "19/20 stable", "gains (3, 3, 1)", "reproduced"),
    ]
    claims = [
        Claim("Condition (19) as printed", "Eq. (19)", "15 of 15 agree: c1*c2*c3*c4", "exact", "reproduced"),
        Claim.from_configurations("All 20 cases but (0.2, 0.4) are stable", "Section 6.2", rows, key="tri"),
    ]
    body = "- a list\n  - nested, with s1*s3\n\n| case | alpha2M |\n|---|---|\n| equal (0.2, 0.2) | +1.30 |\n"
    return [StageResult("demo", "Demo stage (Fig. 99)", [png, pdf], [], claims, body, 1.5)]


def test_write_report_structure(tmp_path):
    md_path, html_path, js_path = write_report(tmp_path, _stages(tmp_path), 2.0)
    html = html_path.read_text()
    head = html.split('<h2 id="details">')[0]
    assert "2 claims</strong>: 1 reproduced, 1 differ" in head
    assert head.count("<tr>") == 3  # header + one row per claim, the configurations are not rows here
    assert html.count("<details") == 3  # two claims and one stage
    assert 'href="fig99_demo.png"' in html and 'href="fig99_demo.pdf"' in html
    assert 'src="fig99_demo.png"' in html and "(decides the verdict)" in html
    assert not re.search(r"""(src|href|url)\s*[=(]\s*["']?(https?:)?//""", html)  # offline: nothing to fetch
    assert _mathml_ok(html) >= 3  # c1*c2*c3*c4, s1*s3, alpha2M
    md = md_path.read_text()
    assert md.startswith("# tiltcas reproduction report")
    assert "| 2 | All 20 cases but (0.2, 0.4) are stable | Section 6.2 | **differs** |" in md
    assert "`c1*c2*c3*c4`" in md and "[PDF](fig99_demo.pdf)" in md
    keys = [c["key"] for c in json.loads(js_path.read_text())]
    assert keys == ["demo-1", "tri"]  # a claim built outside a registry is keyed by its stage


def test_browser_check_sees_console_errors_and_blank_pages(tmp_path, browser_check):
    """Control: the checks can fail (a logged error is caught, a blank page is blank)."""
    bad = tmp_path / "bad.html"
    bad.write_text("<!doctype html><html><body><script>console.error('boom')</script></body></html>")
    errors, spread = browser_check(bad, tmp_path)
    assert any("boom" in line for line in errors) and spread < 1e-3


def test_report_in_a_real_browser(tmp_path, browser_check):
    _, html_path, _ = write_report(tmp_path, _stages(tmp_path), 2.0)
    errors, spread = browser_check(html_path, tmp_path)
    assert errors == [] and spread > 0.05
