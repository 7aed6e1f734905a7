"""Sphinx extension: fill ``cli.md`` with the help of every command, taken from the CLI."""

from __future__ import annotations

import argparse

from sphinx.application import Sphinx

MARKER = "<!-- cli-reference -->"


def _help_text() -> str:
    from tiltcas.cli import build_parser

    parser = build_parser()
    parts = ["## tiltcas", "", "```text", parser.format_help().rstrip(), "```", ""]
    for action in parser._actions:  # noqa: SLF001 - argparse keeps sub-parsers here
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            for name, sub in action.choices.items():
                parts += [f"## tiltcas {name}", "", "```text", sub.format_help().rstrip(), "```", ""]
    return "\n".join(parts)


def _fill(app: Sphinx, docname: str, source: list[str]) -> None:
    if MARKER in source[0]:
        source[0] = source[0].replace(MARKER, _help_text())


def setup(app: Sphinx) -> dict:
    """Connect the replacement to ``source-read``."""
    app.connect("source-read", _fill)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
