"""Invertibility along a moving gait: Condition (17) certified along alpha(t) and along a flight.

The left side of Condition (17), f(alpha, phi, theta) (normalised as Eq. (17)), is a
trigonometric polynomial of degree one in each of its six angles
(:func:`tiltcas.conditions.derived.condition_17`); with S the sum of its |coefficients| every
partial derivative is bounded by S, so |f(a) - f(b)| <= S |a - b|_1 (the bound
:mod:`tiltcas.conditions.regions` and :mod:`tiltcas.conditions.switching` build on). Three checks use it:

* :func:`certify_schedule`: along alpha(t), t in [0, T], at a held attitude (level by
  default), with |d f / dt| <= S sum_i |alpha_i'| <= S R (R = :meth:`Schedule.rate_bound`);
  intervals are halved until each is proved zero-free, and sign changes of f are located
  (a crossing of the singular set, by the intermediate value theorem);
* :func:`certify_region`: over the admissible box {c + B theta} of the position law
  (:mod:`tiltcas.track.position_loop`), with the second-order Taylor bound over squares;
* :func:`certify_flown`: along the samples actually flown (tilts *and* the attitude
  measured), between consecutive samples along the straight segment joining them.

A result is a :class:`PathCertificate`: the smallest |f| found and where, a proved lower
bound off the reported crossings, and whether the whole path is proved zero-free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.optimize import brentq

from tiltcas.conditions.derived import check_attitude, condition_17
from tiltcas.conditions.expansion import Expansion
from tiltcas.conditions.regions import FP_RTOL
from tiltcas.model.params import Vehicle
from tiltcas.track.position_loop import TILT_PATTERN, GaitRegion, gait_of
from tiltcas.track.schedule import Schedule

__all__ = ["PathCertificate", "certify_schedule", "certify_region", "certify_flown", "condition_17_cached"]


@lru_cache(maxsize=8)
def condition_17_cached(vehicle: Vehicle = Vehicle()) -> Expansion:
    """:func:`tiltcas.conditions.derived.condition_17`, computed once per vehicle."""
    return condition_17(vehicle)


@lru_cache(maxsize=16)
def _abs_sum_cached(vehicle: Vehicle) -> float:
    """S, the sum of |coefficients| of Condition (17) (f's Lipschitz constant in |.|_1), once per vehicle."""
    return condition_17_cached(vehicle).abs_sum()


@dataclass(frozen=True)
class PathCertificate:
    """Condition (17) along a path of gaits (and attitudes).

    Attributes
    ----------
    what : str
        ``"schedule"``, ``"region"`` or ``"flown"``.
    certified : bool
        True if f is proved nonzero on the whole path (no crossing, no unresolved piece).
    lower_bound : float
        Proved lower bound of |f| where it was proved (normalised as Eq. (17)).
    min_abs : float
        Smallest |f| at an evaluated point.
    min_at : dict
        Where: ``t`` (or ``theta``), ``gait``, ``attitude``.
    crossings : list of dict
        Sign changes of f (singular gaits met), with ``t`` (or ``theta``) and ``gait``.
    unresolved : int
        Pieces that could be proved neither zero-free nor crossing (tangencies).
    """

    what: str
    certified: bool
    lower_bound: float
    min_abs: float
    min_at: dict
    crossings: list[dict] = field(default_factory=list)
    unresolved: int = 0

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "what": self.what,
            "certified": self.certified,
            "lower_bound": self.lower_bound,
            "min_abs": self.min_abs,
            "min_at": self.min_at,
            "crossings": self.crossings,
            "unresolved": self.unresolved,
        }


def _angles(alpha: np.ndarray, attitude: tuple[float, float]) -> np.ndarray:
    a = np.atleast_2d(alpha)
    return np.hstack([a, np.tile(np.asarray(attitude, float), (a.shape[0], 1))])


def certify_schedule(
    schedule: Schedule,
    t_end: float,
    attitude: tuple[float, float] = (0.0, 0.0),
    vehicle: Vehicle = Vehicle(),
    tol: float = 1e-9,
) -> PathCertificate:
    """Certify Condition (17) along alpha(t), 0 <= t <= t_end, at a held attitude.

    Parameters
    ----------
    schedule : Schedule
    t_end : float
        End of the flight, s.
    attitude : (phi, theta)
        Held attitude, rad (the FL holds level by default).
    vehicle : Vehicle
    tol : float
        Interval length below which an unproved piece is reported, s.

    Returns
    -------
    PathCertificate
    """
    att = check_attitude(*attitude)
    exp = condition_17_cached(vehicle)
    S = exp.abs_sum()
    L = S * max(schedule.rate_bound(), 0.0)
    fp = FP_RTOL * S

    def f(t: np.ndarray) -> np.ndarray:
        return exp.evaluate(_angles(schedule.evaluate(t)[0], att))

    # Coarse grid for the minimum and sign changes, then bisection for the proof.
    grid = np.linspace(0.0, float(t_end), 2001)
    vals = f(grid)
    k = int(np.argmin(np.abs(vals)))
    crossings = []
    for i in np.flatnonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0):
        tc = brentq(lambda s: float(f(np.array([s]))[0]), grid[i], grid[i + 1], xtol=1e-12)
        crossings.append({"t": float(tc), "gait": schedule.evaluate(np.array([tc]))[0][0].tolist()})
    lower, unresolved = math.inf, 0
    if L == 0.0:
        lower = float(abs(vals[0])) - fp
        unresolved = int(lower <= 0)
    else:
        lo, hi = grid[:-1], grid[1:]
        while lo.size:
            c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
            fc = np.abs(f(c))
            ok = fc > L * h + fp
            if np.any(ok):
                lower = min(lower, float(np.min(fc[ok] - L * h[ok] - fp)))
            lo, hi, c = lo[~ok], hi[~ok], c[~ok]
            if lo.size and h[0] < tol:
                unresolved = int(lo.size)
                break
            if lo.size > 200000:  # a crossing or a tangency: stop refining there
                unresolved = int(lo.size)
                break
            lo, hi = np.concatenate([lo, c]), np.concatenate([c, hi])
    a_min = schedule.evaluate(grid[k : k + 1])[0][0]
    return PathCertificate(
        "schedule",
        not crossings and unresolved == 0,
        lower if math.isfinite(lower) else 0.0,
        float(abs(vals[k])),
        {"t": float(grid[k]), "gait": a_min.tolist(), "attitude": list(att)},
        crossings,
        0 if crossings else unresolved,
    )


def certify_region(
    region: GaitRegion,
    attitude: tuple[float, float] = (0.0, 0.0),
    vehicle: Vehicle = Vehicle(),
    max_depth: int = 16,
) -> PathCertificate:
    """Certify Condition (17) on the admissible box {c + B theta : |theta_j| <= tilt_max}.

    On a square of half-width h around theta_c, with d = theta - theta_c,
    |f - f(theta_c) - grad f . d| <= 1/2 sum_jk |d^2 f / dtheta_j dtheta_k| |d_j| |d_k|
    <= 1/2 (4 S) (2 h)^2, since every column of B has two entries of magnitude one.
    Squares are split until the bound proves f sign-definite on each, or a sign change
    between two evaluated points is found (the box meets a singular gait).

    Returns
    -------
    PathCertificate
    """
    att = check_attitude(*attitude)
    exp = condition_17_cached(vehicle)
    S = exp.abs_sum()
    fp = FP_RTOL * S
    B = TILT_PATTERN
    c = np.array(region.center)

    def f(th: np.ndarray) -> np.ndarray:
        return exp.evaluate(_angles(gait_of(th, c), att))

    def grad(th: np.ndarray) -> np.ndarray:
        A = _angles(gait_of(th, c), att)
        return np.stack([exp.derivative(A, np.concatenate([B[:, j], [0.0, 0.0]])) for j in range(2)], axis=-1)

    h = region.tilt_max
    centres = np.zeros((1, 2))
    lower, seen_pos, seen_neg = math.inf, None, None
    best = (math.inf, np.zeros(2))
    unresolved = 0
    for depth in range(max_depth + 1):
        fc = f(centres)
        k = int(np.argmin(np.abs(fc)))
        if abs(fc[k]) < best[0]:
            best = (float(abs(fc[k])), centres[k].copy())
        if seen_pos is None and np.any(fc > 0):
            seen_pos = centres[int(np.argmax(fc))].copy()
        if seen_neg is None and np.any(fc < 0):
            seen_neg = centres[int(np.argmin(fc))].copy()
        bound = np.abs(grad(centres)).sum(axis=1) * h + 8.0 * S * h * h + fp
        ok = np.abs(fc) > bound
        if np.any(ok):
            lower = min(lower, float(np.min(np.abs(fc[ok]) - bound[ok])))
        rest = centres[~ok]
        if rest.size == 0 or (seen_pos is not None and seen_neg is not None):
            unresolved = int(rest.shape[0]) if seen_pos is None or seen_neg is None else 0
            break
        if depth == max_depth:
            unresolved = int(rest.shape[0])
            break
        h /= 2
        offs = np.array([[-h, -h], [-h, h], [h, -h], [h, h]])
        centres = (rest[:, None, :] + offs[None]).reshape(-1, 2)
    crossings = []
    if seen_pos is not None and seen_neg is not None:
        s = brentq(lambda u: float(f((seen_pos + u * (seen_neg - seen_pos))[None])[0]), 0.0, 1.0, xtol=1e-14)
        th = seen_pos + s * (seen_neg - seen_pos)
        crossings.append({"theta": th.tolist(), "gait": gait_of(th, c).tolist()})
    return PathCertificate(
        "region",
        not crossings and unresolved == 0,
        lower if math.isfinite(lower) else 0.0,
        best[0],
        {"theta": best[1].tolist(), "gait": gait_of(best[1], c).tolist(), "attitude": list(att)},
        crossings,
        unresolved,
    )


def certify_flown(
    t: np.ndarray,
    alpha: np.ndarray,
    attitude: np.ndarray,
    vehicle: Vehicle = Vehicle(),
    values: np.ndarray | None = None,
) -> PathCertificate:
    """Condition (17) at the tilts and the attitude flown, and between samples.

    Between two samples a, b (six angles each) every point x of the straight segment has
    |f(x)| >= (|f(a)| + |f(b)| - S |a - b|_1) / 2.

    Parameters
    ----------
    t : ndarray (N,)
    alpha : ndarray (N, 4)
    attitude : ndarray (N, 2)
        (phi, theta) measured, rad.
    vehicle : Vehicle
    values : ndarray (N,), optional
        f at the samples if already known (the flight computes it in the loop);
        default evaluated from the expansion.

    Returns
    -------
    PathCertificate
    """
    exp = condition_17_cached(vehicle)
    S = _abs_sum_cached(vehicle)
    # One row per angle (the samples along a row): the per-sample reductions run over
    # six rows, not over a short last axis.
    A = np.vstack([np.asarray(alpha, float).T, np.asarray(attitude, float).T])  # (6, N)
    t = np.asarray(t)
    ok = np.isfinite(A).all(axis=0)
    if values is not None:
        values = np.asarray(values, float)
        ok &= np.isfinite(values)
    if not ok.all():  # (a flight that ended finite, the common case, is not copied)
        A, t = A[:, ok], t[ok]
        values = values[ok] if values is not None else None
    if A.shape[1] == 0:
        return PathCertificate("flown", False, 0.0, math.nan, {})
    vals = exp.evaluate(A.T) if values is None else values
    k = int(np.argmin(np.abs(vals)))
    where = {"t": float(t[k]), "gait": A[0:4, k].tolist(), "attitude": A[4:6, k].tolist()}
    crossings = [
        {"t": float(t[i]), "gait": A[0:4, i].tolist()}
        for i in np.flatnonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0)
    ]
    if A.shape[1] > 1:
        seg = 0.5 * (np.abs(vals[:-1]) + np.abs(vals[1:]) - S * np.abs(np.diff(A, axis=1)).sum(axis=0))
        lower = float(np.min(seg))
    else:
        lower = float(abs(vals[0]))
    return PathCertificate(
        "flown", not crossings and lower > 0, max(lower, 0.0), float(abs(vals[k])), where, crossings
    )
