"""MkDocs hook: fill ``cli.md`` with the help of every command, taken from the CLI itself."""

from __future__ import annotations

import argparse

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


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ARG001 - MkDocs API
    """Replace the marker with the generated reference."""
    if MARKER in markdown:
        return markdown.replace(MARKER, _help_text())
    return markdown
