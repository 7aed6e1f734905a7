"""Sphinx extension: render math as MathML at build time (no network, no JavaScript).

Registers the HTML math renderer ``mathml``: every inline (``$...$``) and display
(``$$...$$``) formula is converted from LaTeX by :mod:`latex2mathml`, which browsers
display natively (MathML Core). A formula it cannot convert fails the build.
"""

from __future__ import annotations

from docutils import nodes
from latex2mathml.converter import convert
from sphinx.application import Sphinx
from sphinx.errors import ExtensionError


def _mathml(latex: str, display: str) -> str:
    try:
        return convert(latex.strip(), display=display)
    except Exception as exc:  # latex2mathml raises several types
        raise ExtensionError(f"cannot convert the formula {latex!r} to MathML: {exc}") from exc


def _inline(self, node: nodes.math) -> None:
    self.body.append(f'<span class="math">{_mathml(node.astext(), "inline")}</span>')
    raise nodes.SkipNode


def _block(self, node: nodes.math_block) -> None:
    parts = [p for p in node.astext().split("\n\n") if p.strip()]
    html = "".join(_mathml(p, "block") for p in parts)
    self.body.append(f'<div class="math">{html}</div>')
    raise nodes.SkipNode


def setup(app: Sphinx) -> dict:
    """Register the renderer (select it with ``html_math_renderer = "mathml"``)."""
    app.add_html_math_renderer("mathml", (_inline, None), (_block, None))
    return {"parallel_read_safe": True, "parallel_write_safe": True}
