"""Exception hierarchy of tiltcas.

Every error raised on bad user input derives from :class:`TiltcasError`, so a
caller (the CLI in particular) can catch one class and print one line.
"""

from __future__ import annotations

import shlex
from collections.abc import Sequence


class TiltcasError(Exception):
    """Base class of all tiltcas errors."""


class ParameterError(TiltcasError, ValueError):
    """A parameter value is not allowed.

    The message names the field, the value received and what is allowed.
    """

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field} = {value!r} is not allowed: expected {allowed}")


class SingularGaitError(TiltcasError, ArithmeticError):
    """The decoupling matrix is singular (or numerically so) where it must be inverted."""


class CodegenError(TiltcasError):
    """Code generation, compilation or loading failed (message says what to do)."""


class CompilerNotFoundError(CodegenError):
    """No C compiler was found."""


class CompileError(CodegenError):
    """The C compiler (or ``make``) returned an error.

    Attributes
    ----------
    command : list of str
        The argument list that was run.
    returncode : int
    stderr : str
        The full standard error of the command.
    """

    def __init__(self, command: Sequence[str], returncode: int, stderr: str, hint: str = "") -> None:
        self.command = list(command)
        self.returncode = returncode
        self.stderr = stderr
        lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
        excerpt = "\n".join(lines[:12]) + ("\n  ..." if len(lines) > 12 else "")
        super().__init__(
            f"command failed with exit status {returncode}: {shlex.join(self.command)}\n"
            f"{excerpt or '(no output on stderr)'}\n"
            + (hint or "check the compiler flags (CompilerOptions.flags) and the compiler installation")
        )


class OutputError(TiltcasError):
    """An output path (``--out``, ``--plot``, ``--store``) cannot or may not be written.

    Raised before any computation: the path is unwritable, is a file where a folder is
    expected, or holds files tiltcas did not write (see :mod:`tiltcas.outputs`).
    """


class BudgetError(TiltcasError):
    """The work or memory a command is about to spend exceeds its limit.

    The message names the estimate, the limit and the option that raises the limit
    (see :mod:`tiltcas.budget`).
    """


class ExportError(CodegenError, OutputError):
    """The export folder cannot be written (or would overwrite something else)."""


class ArtifactMismatchError(CodegenError):
    """A loaded library does not carry the digest of the formulation it should implement."""
