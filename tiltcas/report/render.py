r"""Rendering of the reproduction report: Markdown to HTML with offline mathematics.

The text of claims and stage sections is Markdown (CommonMark with tables, parsed by
markdown-it-py). Formulas become MathML (latex2mathml), so the HTML report shows them as
mathematics in any current browser without network access:

* LaTeX between single dollars, ``$c_\theta$`` (mdit-py-plugins' dollarmath);
* the plain-text names the code prints are turned into LaTeX first, outside code spans
  and link targets: trigonometric monomials of Eqs. (17)-(19) (``c1*c2*s4*stheta`` ->
  :math:`c_1 c_2 s_4 s_\theta`), Greek names (``alpha2M``, ``varpi_1,3``, ``Delta``) and
  ``pi``.

The templates (Jinja2) are package data in ``tiltcas/report/templates``.
"""

from __future__ import annotations

import functools
import re

from jinja2 import Environment, PackageLoader, StrictUndefined, select_autoescape
from latex2mathml.converter import convert as _latex_to_mathml
from markdown_it import MarkdownIt
from markupsafe import Markup
from mdit_py_plugins.dollarmath import dollarmath_plugin

__all__ = ["to_latex", "code_monomials", "markdown_html", "inline_html", "environment", "mathml"]

_FACTOR = r"[cs](?:_?(?:phi|theta|psi)|_?[1-4])"
_MONOMIAL = re.compile(rf"(?<![\w$\\]){_FACTOR}(?:\s?\*\s?{_FACTOR})*(?![\w'])")
_GREEK = re.compile(
    r"(?<![\w$\\])(alpha|varpi|omega|phi|theta|psi|rho|Delta|lambda|pi)"
    r"(?:([0-9][0-9A-Za-z]*)|_([A-Za-z0-9]+(?:,[0-9]+)*))?(?![\w(])"
)
#: Spans left alone: code, existing math, link targets, HTML tags.
_PROTECTED = re.compile(r"(`+[^`]*`+|\$[^$\n]+\$|\]\([^)]*\)|</?[A-Za-z][^<>\n]*>)")


def _factor(f: str) -> str:
    f = f.replace("_", "")
    base, idx = f[0], f[1:]
    return f"{base}_{{\\{idx}}}" if idx in ("phi", "theta", "psi") else f"{base}_{idx}"


def _monomial(m: re.Match) -> str:
    factors = re.split(r"\s?\*\s?", m.group(0))
    return "$" + " ".join(_factor(f) for f in factors) + "$"


def _greek(m: re.Match) -> str:
    name, digits, sub = m.group(1), m.group(2), m.group(3)
    s = digits or sub
    return "$\\" + name + ("" if not s else f"_{{{s}}}" if len(s) > 1 else f"_{s}") + "$"


def to_latex(text: str) -> str:
    """Turn the plain-text formulas of ``text`` into ``$...$`` LaTeX (outside protected spans).

    Parameters
    ----------
    text : str
        Markdown.

    Returns
    -------
    str
        The same Markdown with monomials, Greek names and ``pi`` as inline LaTeX.
    """
    parts = _PROTECTED.split(text)
    for i in range(0, len(parts), 2):
        parts[i] = _GREEK.sub(_greek, _MONOMIAL.sub(_monomial, parts[i]))
    return "".join(parts)


@functools.lru_cache(maxsize=4096)
def mathml(latex: str, display: bool = False) -> str:
    """MathML of a LaTeX formula (latex2mathml), inline or as a display block."""
    return _latex_to_mathml(latex, display="block" if display else "inline")


def _render_math(content: str, options: dict) -> str:
    return mathml(content, bool(options.get("display_mode")))


def _latex_rule(state) -> None:
    """markdown-it core rule (before ``inline``): plain-text formulas to ``$...$``."""
    for token in state.tokens:
        if token.type == "inline":
            token.content = to_latex(token.content)


@functools.lru_cache(maxsize=1)
def _parser() -> MarkdownIt:
    md = MarkdownIt("commonmark", {"html": False}).enable("table")
    md.use(dollarmath_plugin, allow_space=True, allow_digits=True, double_inline=True, renderer=_render_math)
    md.core.ruler.before("inline", "tiltcas_latex", _latex_rule)
    return md


def markdown_html(text: str) -> Markup:
    """Block Markdown to HTML (tables, nested lists, mathematics)."""
    return Markup(_parser().render(text))


def inline_html(text: str) -> Markup:
    """One line of Markdown to inline HTML (no enclosing paragraph)."""
    return Markup(_parser().renderInline(text))


def code_monomials(text: str) -> str:
    """Markdown output: monomials as code spans (their ``*`` would otherwise become italics)."""
    parts = _PROTECTED.split(str(text))
    for i in range(0, len(parts), 2):
        parts[i] = _MONOMIAL.sub(lambda m: f"`{m.group(0)}`", parts[i])
    return "".join(parts)


def _md_cell(text: str) -> str:
    """Text for a Markdown table cell: one line, pipes escaped, monomials as code."""
    return code_monomials(" ".join(str(text).split()).replace("|", "\\|"))


@functools.lru_cache(maxsize=1)
def environment() -> Environment:
    """The Jinja2 environment of the report templates (HTML autoescaped)."""
    env = Environment(
        loader=PackageLoader("tiltcas.report", "templates"),
        autoescape=select_autoescape(["html", "html.j2"]),
        undefined=StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )
    env.filters["md"] = markdown_html
    env.filters["md_inline"] = inline_html
    env.filters["md_cell"] = _md_cell
    env.filters["md_text"] = code_monomials
    return env
