"""Command-line interface: ``tiltcas <command> ...``.

A thin layer: each command module parses its options, calls the library and prints
(JSON with ``--json``). Defaults and help texts come from :mod:`tiltcas.model.params`.
Bad input exits with status 2 and one line on stderr, never a traceback.

To add a command, write a module in this package with ``register(subparsers)`` that
adds a sub-parser and sets ``func`` to a callable ``(args) -> int``, and list the
module's name in :data:`COMMANDS`.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import re
import sys
from collections.abc import Iterator, Sequence

from tiltcas.errors import TiltcasError
from tiltcas.progress import shown as progress_shown

__all__ = ["COMMANDS", "EXIT_STATUS", "build_parser", "main", "use_file_backend"]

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
    "vehicle",
    "atlas4d",
    "query",
    "track",
    "tune",
    "rotorpy",
    "excite",
    "identify",
)


#: Exit statuses of every command (docs/cli.md).
EXIT_STATUS: dict[int, str] = {
    0: "success",
    1: "the task failed after it started (e.g. a build or an output write failed, out of memory)",
    2: "bad input, refused before any work: a bad value, an unwritable or foreign output path, "
    "or work beyond --max-flights / --memory-limit",
    130: "interrupted (Ctrl-C)",
}

# A negative number in any float spelling (-1, -.5, -1e-3, -1E+2, -inf, -nan) is a value,
# not an option: argparse's own pattern misses e-notation ("expected 4 arguments").
_NEGATIVE_NUMBER = re.compile(r"^-(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|inf|infinity|nan)$", re.IGNORECASE)


class OneLineParser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line on stderr and exit status 2.

    Negative numbers in e-notation (``-1e-3``) are read as values, not options.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str) -> None:  # noqa: D102
        message = " ".join(message.split())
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
        epilog="Exit status: "
        + "; ".join(f"{k} {v}" for k, v in EXIT_STATUS.items())
        + ". `tiltcas COMMAND --help` lists a command's options.",
    )
    from tiltcas.version import __version__

    parser.add_argument("--version", action="version", version=f"tiltcas {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"tiltcas.cli.{name}").register(sub)
    return parser


def use_file_backend() -> None:
    """Draw with matplotlib's non-interactive Agg backend: the commands only write files.

    The library chooses no backend (a notebook keeps its own); the command chooses one for
    itself, before any figure is made.
    """
    import matplotlib

    matplotlib.use("Agg")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status, one of :data:`EXIT_STATUS`: 0 success, 1 failure of the task,
        2 bad input (refused before any work), 130 interrupted.
    """
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:  # bare `tiltcas`: the usage and the command list, not an error
        parser.print_help(sys.stdout)
        return 0
    args = parser.parse_args(argv)
    use_file_backend()
    try:
        with (
            native_stdout_to_stderr(bool(getattr(args, "json", False))),
            progress_shown(
                not getattr(args, "no_progress", False)  # --no-progress: also a first compile's notice
            ),
        ):
            return int(args.func(args) or 0)
    except TiltcasError as exc:
        print(f"tiltcas {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except MemoryError:
        print(
            f"tiltcas {args.command}: error: out of memory; lower the problem size or --memory-limit",
            file=sys.stderr,
        )
        return 1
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


@contextlib.contextmanager
def native_stdout_to_stderr(active: bool = True) -> Iterator[None]:
    """Keep what C libraries print off standard output while the JSON is written there.

    qpOASES, IPOPT and other solvers print to file descriptor 1 from C (qpOASES despite
    ``printLevel none`` on some failures), which would corrupt ``--json`` output read
    by a program. Inside this context, descriptor 1 is standard error, while Python's
    ``sys.stdout`` writes to the original standard output. Nothing changes when
    ``sys.stdout`` is not descriptor 1 (e.g. captured by a test) or ``active`` is false.
    """
    try:
        usable = active and sys.stdout.fileno() == 1
    except (AttributeError, OSError, ValueError):  # a replaced stream without a descriptor
        usable = False
    if not usable:
        yield
        return
    import ctypes
    import io

    original = sys.stdout
    original.flush()
    saved = os.dup(1)
    sys.stdout = io.TextIOWrapper(
        os.fdopen(saved, "wb", closefd=False),
        encoding=original.encoding,
        errors=original.errors,
        line_buffering=True,
    )
    os.dup2(2, 1)
    try:
        yield
    finally:
        try:
            sys.stdout.flush()
        finally:
            try:
                ctypes.CDLL(None).fflush(None)  # what C buffered goes to stderr, before the switch back
            except (OSError, AttributeError):  # pragma: no cover - no C library to ask
                pass
            os.dup2(saved, 1)
            os.close(saved)
            sys.stdout = original


def _one_line(exc: BaseException) -> str:
    """The first line of an error message (multi-line details belong to --json or logs)."""
    text = str(exc).strip() or type(exc).__name__
    lines = text.splitlines()
    return lines[0] + (f" ({len(lines) - 1} more lines)" if len(lines) > 1 else "")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
