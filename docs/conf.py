"""Sphinx configuration of the tiltcas documentation.

The pages are Markdown (MyST), the API reference comes from the numpydoc docstrings, the
theme is pydata-sphinx-theme (the stack of NumPy and SciPy; the reasons are in
``contributing.md``). Mathematics is converted to MathML at build time
(``_ext/mathml.py``), so the site needs no network and no JavaScript to show formulas.
Build with ``sphinx-build -W --keep-going -b html docs site`` (warnings, broken links
included, fail the build; ``tests/test_docs.py`` runs it).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "_ext"))

project = "tiltcas"
author = "tiltcas developers"
copyright = "tiltcas developers"  # noqa: A001 - Sphinx's name
extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "numpydoc",
    "mathml",
    "cli_reference",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "_ext", "hooks"]
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence"]
myst_heading_anchors = 3
# Every warning fails the build (-W), a link to a missing page or anchor included.
myst_all_links_external = False
# Pages may skip a heading level. A page missing from the toctree of index.md fails the build.
suppress_warnings = ["myst.header"]

html_math_renderer = "mathml"
html_theme = "pydata_sphinx_theme"
html_title = "tiltcas"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "icon_links": [],
    "footer_start": ["copyright"],
    "footer_end": [],
}
html_show_sourcelink = False
html_static_path = ["_static"]
html_css_files = ["math.css"]

autodoc_default_options = {"members": True, "ignore-module-all": True}
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_validation_checks: set[str] = set()


def _escape_bars(app, what, name, obj, options, lines) -> None:
    """Docstrings write |x| for an absolute value; in reST that is a substitution."""
    lines[:] = [line.replace("|", "\\|") for line in lines]


def setup(app) -> None:
    """Project-local hooks."""
    app.connect("autodoc-process-docstring", _escape_bars, priority=400)
