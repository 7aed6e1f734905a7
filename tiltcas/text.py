"""Numbers in text output, formatted for people.

``format(-0.0, ".4g")`` is ``"-0"`` and ``format(-1e-9, ".2f")`` is ``"-0.00"``: a sign on
a value that reads as zero says something the number does not. :func:`number` formats as
:func:`format` does and drops the sign of a result that is zero in every digit shown;
:func:`unsigned_zero` gives ``0.0`` for ``-0.0`` (for data, such as JSON, where the value
itself is printed).
"""

from __future__ import annotations

import math

__all__ = ["number", "unsigned_zero"]


def number(value: float, spec: str = "g") -> str:
    """``format(value, spec)`` without the sign of a zero.

    Parameters
    ----------
    value : float
        Any real number (NaN and infinities are formatted as :func:`format` does).
    spec : str
        A format specification (``".4g"``, ``"+.2f"``, ``"8.3e"`` ...).

    Returns
    -------
    str
        ``"0"`` for ``-0.0`` with ``".4g"``, ``"0.00"`` for ``-1e-9`` with ``".2f"``; a ``+``
        asked for by ``spec`` stays (``"+0.00"``).
    """
    text = format(value, spec)
    if "-" in text:
        mantissa = text.strip().split("e")[0].split("E")[0]
        if "0" in mantissa and not mantissa.strip("-+0.,_%"):
            return format(abs(value), spec)
    return text


def unsigned_zero(value: float) -> float:
    """``value`` with ``-0.0`` replaced by ``0.0`` (every other value, NaN included, unchanged)."""
    v = float(value)
    return 0.0 if v == 0.0 and math.copysign(1.0, v) < 0 else v
