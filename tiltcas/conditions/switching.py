"""Gait switching (Section 7): whether the straight switch between two gaits meets a singular gait.

Along the segment g(t) = start + t (end - start) the left side of Condition (19) (or of
Condition (17) at a held attitude) is a trigonometric polynomial in t whose first and
second derivatives are bounded through the sum S of its |coefficients|, the Taylor
bound of :mod:`tiltcas.conditions.regions` on a line: :func:`switching_path` halves the
intervals of t until each is proved zero-free or is shorter than a tolerance, and
reports every sign change (a crossing of a singular curve) and every unproved touch.
:func:`switching_via` checks the paper's remedy of switching through an intermediate
gait such as (0, 0, 0, 0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from tiltcas.conditions.derived import check_attitude, condition_17, condition_19
from tiltcas.conditions.expansion import Expansion
from tiltcas.conditions.regions import FP_RTOL
from tiltcas.errors import SingularGaitError
from tiltcas.model.params import Vehicle, as_gait

__all__ = ["PathCheck", "switching_path", "switching_via"]


@dataclass(frozen=True)
class PathCheck:
    """Whether the straight path between two gaits crosses a singular curve (Section 7).

    Attributes
    ----------
    start, end : tuple of 4 float
        The gaits, rad.
    attitude : (phi, theta)
        The attitude held during the switch, rad.
    crossings : list of dict
        ``{"t": t, "gait": [...]}`` where the determinant changes sign (t in [0, 1]).
    touches : list of dict
        ``{"t", "gait", "value"}``: intervals shorter than the tolerance where the
        determinant could not be proved nonzero but does not change sign (tangency or
        a pair of close zeros). Every other part of the path is proved zero-free.
    lower_bound : float
        Proved lower bound of |det| (normalised as Eq. (19)) off the reported points.
    unavoidable : bool
        det has opposite signs at the two gaits: by the intermediate value theorem
        *every* continuous switch between them (straight or not, through any
        intermediate gait such as (0, 0, 0, 0)) meets a singular gait.
    """

    start: tuple[float, float, float, float]
    end: tuple[float, float, float, float]
    attitude: tuple[float, float]
    crossings: list[dict] = field(default_factory=list)
    touches: list[dict] = field(default_factory=list)
    lower_bound: float = math.inf
    unavoidable: bool = False

    @property
    def crosses(self) -> bool:
        """True if the path meets a singular gait (a crossing or a touch)."""
        return bool(self.crossings or self.touches)

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "start": list(self.start),
            "end": list(self.end),
            "attitude": list(self.attitude),
            "crosses": self.crosses,
            "crossings": self.crossings,
            "touches": self.touches,
            "lower_bound": self.lower_bound,
            "unavoidable": self.unavoidable,
        }


def _condition_at(attitude: tuple[float, float], vehicle: Vehicle) -> Expansion:
    phi, theta = attitude
    if phi == 0.0 and theta == 0.0:
        return condition_19(vehicle)
    return condition_17(vehicle).restrict({4: phi, 5: theta})


def switching_path(
    start: Sequence[float],
    end: Sequence[float],
    attitude: tuple[float, float] = (0.0, 0.0),
    vehicle: Vehicle = Vehicle(),
    tol: float = 1e-10,
) -> PathCheck:
    """Whether the straight switch from one gait to another crosses a singular gait.

    Along g(t) = start + t (end - start) every monomial of the condition has
    |d/dt| <= D and |d^2/dt^2| <= D^2 with D = sum |end_i - start_i|, so on an interval
    of half-width h around t_c the determinant differs from
    det(t_c) + det'(t_c) (t - t_c) by at most S D^2 h^2 / 2 (S = sum of |coefficients|).
    Intervals are halved until each is proved zero-free or is shorter than ``tol``.

    Parameters
    ----------
    start, end : sequence of 4 float
        Gaits, rad.
    attitude : (phi, theta)
        Held attitude, rad (default level: Condition (19)).
    vehicle : Vehicle
    tol : float
        Length below which an unproved interval is reported.

    Returns
    -------
    PathCheck

    Raises
    ------
    SingularGaitError
        If the start or the end gait itself is singular.
    """
    g0, g1 = np.array(as_gait(start, "start")), np.array(as_gait(end, "end"))
    att = check_attitude(*attitude)
    exp = _condition_at(att, vehicle)
    S = exp.abs_sum()
    fp = FP_RTOL * S
    delta = g1 - g0
    D = float(np.sum(np.abs(delta)))

    def at(t: np.ndarray) -> np.ndarray:
        return g0[None, :] + np.asarray(t)[:, None] * delta[None, :]

    ends = exp.evaluate(np.vstack([g0, g1]))
    for name, g, v in (("start", g0, ends[0]), ("end", g1, ends[1])):
        if abs(float(v)) <= 1e3 * fp:
            raise SingularGaitError(
                f"{name} gait {tuple(g)} is on a singular curve of Condition (19) at attitude {att}"
            )
    h = 0.5
    centres = np.array([0.5])
    lower = math.inf
    unresolved: list[float] = []
    while centres.size:
        pts = at(centres)
        f = exp.evaluate(pts)
        df = exp.derivative(pts, delta)
        bound = (np.abs(df) + fp) * h + 0.5 * S * D * D * h * h + fp
        ok = np.abs(f) > bound
        if np.any(ok):
            lower = min(lower, float(np.min(np.abs(f[ok]) - bound[ok])))
        rest = centres[~ok]
        if h < tol / 2:
            unresolved += list(rest)
            break
        h /= 2.0
        centres = np.concatenate([rest - h, rest + h])
    crossings, touches = [], []
    for cluster in _clusters(sorted(unresolved), 2.5 * h * 2):
        a, b = max(0.0, cluster[0] - h * 2), min(1.0, cluster[-1] + h * 2)
        fa, fb = exp.evaluate(at(np.array([a, b])))
        if np.sign(fa) != np.sign(fb):
            t = brentq(lambda s: float(exp.evaluate(at(np.array([s])))[0]), a, b, xtol=1e-15)
            crossings.append({"t": float(t), "gait": at(np.array([t]))[0].tolist()})
        else:
            tm = 0.5 * (a + b)
            touches.append(
                {
                    "t": tm,
                    "gait": at(np.array([tm]))[0].tolist(),
                    "value": float(exp.evaluate(at(np.array([tm])))[0]),
                }
            )
    return PathCheck(
        as_gait(g0), as_gait(g1), att, crossings, touches, lower, bool(np.sign(ends[0]) != np.sign(ends[1]))
    )


def _clusters(ts: list[float], gap: float) -> list[list[float]]:
    out: list[list[float]] = []
    for t in ts:
        if out and t - out[-1][-1] <= gap:
            out[-1].append(t)
        else:
            out.append([t])
    return out


def switching_via(
    start: Sequence[float],
    end: Sequence[float],
    via: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
    attitude: tuple[float, float] = (0.0, 0.0),
    vehicle: Vehicle = Vehicle(),
) -> list[PathCheck]:
    """Two straight switches through an intermediate gait (Section 7: via (0, 0, 0, 0)).

    Returns
    -------
    list of 2 PathCheck
    """
    return [switching_path(start, via, attitude, vehicle), switching_path(via, end, attitude, vehicle)]
