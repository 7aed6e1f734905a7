"""Command-line interface: ``tiltcas <command> ...``.

A thin layer: each command module parses its options, calls the library and prints
(JSON with ``--json``). Defaults and help texts come from :mod:`tiltcas.params`.
Bad input exits with status 2 and one line on stderr, never a traceback.

To add a command, write a module in this package with ``register(subparsers)`` that
adds a sub-parser and sets ``func`` to a callable ``(args) -> int``, and list the
module's name in :data:`COMMANDS`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from tiltcas.errors import TiltcasError

__all__ = ["COMMANDS", "build_parser", "main"]

#: Command modules, in the order of ``tiltcas --help``.
COMMANDS: tuple[str, ...] = (
    "simulate",
    "reproduce",
    "codegen",
    "conditions",
    "trim",
    "explore",
    "atlas",
    "compare",
    "track",
)


class OneLineParser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str) -> None:  # noqa: D102
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """Build the full parser with every command registered.

    Returns
    -------
    argparse.ArgumentParser
    """
    parser = OneLineParser(
        prog="tiltcas",
        description="Tilt-rotor gait analysis and control with CasADi.",
    )
    from tiltcas import __version__

    parser.add_argument("--version", action="version", version=f"tiltcas {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"tiltcas.cli.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 success, 1 failure of the task, 2 bad input.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except TiltcasError as exc:
        print(f"tiltcas {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into a reader that stopped early (e.g. head)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # e.g. an output file that cannot be written
        print(
            f"tiltcas {args.command}: error: {exc.strerror or exc}"
            + (f": {exc.filename}" if exc.filename else ""),
            file=sys.stderr,
        )
        return 1
    except KeyboardInterrupt:
        print(f"tiltcas {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
