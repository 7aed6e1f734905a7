"""Position references p_r(t) = (X_r, Y_r, Z_r) for tracking through the gait.

A :class:`PositionReference` is a CasADi function ``pref(t) -> (p, p', p'', p''')``
(3 each): the outer loop of :mod:`tiltcas.track.position_loop` needs the first three
derivatives for its third-order PD, the altitude loop of the FL (Eq. (15)) takes
(Z_r, Z_r', Z_r'', Z_r'''). Every reference starts at the origin (where the vehicle
hovers at t = 0), except a step, which jumps at t = 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.model.params import check_finite, check_positive

__all__ = ["PositionReference", "REFERENCE_KINDS", "position_reference"]

#: Reference kinds of ``tiltcas track --reference``.
REFERENCE_KINDS: tuple[str, ...] = ("hover", "step", "circle", "figure8")


@dataclass(frozen=True, eq=False)
class PositionReference:
    """A position reference and its derivatives.

    Attributes
    ----------
    name : str
        Description recorded with results.
    function : casadi.Function
        ``pref(t) -> (p, p1, p2, p3)``, m, m/s, m/s^2, m/s^3.
    """

    name: str
    function: ca.Function

    @classmethod
    def from_expression(cls, f: Callable[[ca.SX], list], name: str) -> PositionReference:
        """p_r(t) = f(t) (three CasADi expressions of ``t``); CasADi derives the rest."""
        t = ca.SX.sym("t")
        p = ca.vertcat(*[ca.SX(v) for v in f(t)]) + 0 * t
        p1 = ca.jacobian(p, t)
        p2 = ca.jacobian(p1, t)
        p3 = ca.jacobian(p2, t)
        return cls(name, ca.Function("pref", [t], [p, p1, p2, p3], ["t"], ["p", "p1", "p2", "p3"]))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """p_r at sample times, shape (N, 3)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        maps = self.__dict__.setdefault("_maps", {})
        if t.size not in maps:
            maps[t.size] = self.function.map(t.size)
        return np.asarray(maps[t.size](t.reshape(1, -1))[0]).T


def hover() -> PositionReference:
    """Hold the origin."""
    return PositionReference.from_expression(lambda t: [0, 0, 0], "hover")


def step(x: float, y: float, z: float) -> PositionReference:
    """A step to (x, y, z) at t = 0, m."""
    v = [check_finite(n, a) for n, a in (("X", x), ("Y", y), ("Z", z))]
    return PositionReference.from_expression(lambda t: v, f"step {v[0]:g} {v[1]:g} {v[2]:g}")


def circle(radius: float, period: float) -> PositionReference:
    """X = R sin(w t), Y = R (1 - cos(w t)), Z = 0, w = 2 pi / period: a circle through the origin."""
    r, w = check_positive("R", radius), 2 * math.pi / check_positive("PERIOD", period)
    return PositionReference.from_expression(
        lambda t: [r * ca.sin(w * t), r * (1 - ca.cos(w * t)), 0], f"circle {r:g} {period:g}"
    )


def figure8(radius: float, period: float) -> PositionReference:
    """X = R sin(w t), Y = (R / 2) sin(2 w t), Z = 0: a figure-eight through the origin."""
    r, w = check_positive("R", radius), 2 * math.pi / check_positive("PERIOD", period)
    return PositionReference.from_expression(
        lambda t: [r * ca.sin(w * t), r / 2 * ca.sin(2 * w * t), 0], f"figure8 {r:g} {period:g}"
    )


def from_csv(path: str | Path) -> PositionReference:
    """Knots ``t,X,Y,Z`` from a CSV file, joined by PCHIP (C^1, no overshoot), held outside.

    Raises
    ------
    ParameterError
        Missing file, rows without 4 finite numbers, fewer than 2 rows, times not
        strictly increasing.
    """
    from scipy.interpolate import PchipInterpolator

    from tiltcas.track.schedule import check_knots, pchip_expressions, read_csv_rows

    rows = read_csv_rows(path, 4, "t,X,Y,Z")
    tk, pk = rows[:, 0], rows[:, 1:]
    if tk.size < 2:
        raise ParameterError("reference file", str(path), "at least 2 rows t,X,Y,Z")
    bad = np.flatnonzero(np.diff(tk) <= 0)
    if bad.size:
        k = int(bad[0])
        raise ParameterError(
            "reference file times", f"t = {tk[k]:g} then {tk[k + 1]:g}", "strictly increasing times"
        )
    check_knots(f"reference file {Path(path).name}", tk, pk, np.zeros_like(pk))  # PCHIP fails on overflow
    slopes = PchipInterpolator(tk, pk, axis=0).derivative()(tk)
    check_knots(f"reference file {Path(path).name}", tk, pk, slopes)
    t = ca.SX.sym("t")
    p, p1, p2 = pchip_expressions(t, tk, pk, slopes)
    # The third derivative of a cubic segment is piecewise constant; the PCHIP is C^1 only,
    # so p''' is taken as zero (the outer loop's feedforward uses p, p', p'').
    return PositionReference(
        f"file {Path(path).name}",
        ca.Function("pref", [t], [p, p1, p2, ca.SX.zeros(3) + 0 * t], ["t"], ["p", "p1", "p2", "p3"]),
    )


def position_reference(spec: list[str]) -> PositionReference:
    """A reference from the words of ``--reference``.

    hover | step X Y Z | circle R PERIOD | figure8 R PERIOD | FILE (CSV t,X,Y,Z).

    Raises
    ------
    ParameterError
        On an unknown kind, a wrong number of values, or values that are not finite.
    """
    if not spec:
        raise ParameterError(
            "reference", spec, "hover | step X Y Z | circle R PERIOD | figure8 R PERIOD | FILE"
        )
    kind, rest = spec[0], spec[1:]
    arity = {"hover": 0, "step": 3, "circle": 2, "figure8": 2}
    if kind not in arity:
        if rest:
            raise ParameterError("reference", spec, "a CSV file name alone")
        return from_csv(kind)
    if len(rest) != arity[kind]:
        raise ParameterError("reference", " ".join(spec), f"{kind} with {arity[kind]} numbers")
    vals = []
    for v in rest:
        try:
            x = float(v)
        except ValueError:
            raise ParameterError("reference", v, "a finite number") from None
        if not math.isfinite(x):
            raise ParameterError("reference", v, "a finite number")
        vals.append(x)
    return {"hover": hover, "step": step, "circle": circle, "figure8": figure8}[kind](*vals)
