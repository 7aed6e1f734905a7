"""Exception hierarchy of tiltcas.

Every error raised on bad user input derives from :class:`TiltcasError`, so a
caller (the CLI in particular) can catch one class and print one line.
"""

from __future__ import annotations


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
