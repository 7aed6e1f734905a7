"""Geometry of Condition (19) over (alpha2, alpha4): surfaces, zero curves, region (22).

For a case of Section 5.1 (alpha1, alpha3 fixed) the left side of Condition (19) is a
trigonometric polynomial of degree one in each of alpha2 and alpha4,

    f(alpha2, alpha4) = sum_ij K_ij b_i(alpha2) b_j(alpha4),  b = (1, sin, cos),

with K obtained by substituting alpha1, alpha3 into the expansion of
:func:`tiltcas.conditions.derived.condition_19` (Figs. 2-9). Every first and second partial
derivative of a term is bounded by |K_ij|, so with S = sum |K_ij| Taylor's theorem
gives, on a square cell of half-width h centred at c,

    |f(x) - f(c)| <= (|f_2(c)| + |f_4(c)|) h + 2 S h^2.

:func:`certify_polygon` subdivides the cells meeting a convex polygon until that
bound proves f sign-definite on each (region free of zero curves), or until two
points of the polygon of opposite sign are found (a zero curve crosses it, by the
intermediate value theorem on the segment between them), Figs. 10-13. The same
bound along a segment of gaits decides the gait switching of Section 7
(:mod:`tiltcas.conditions.switching`); Remark 2's attitude dependence is
:func:`attitude_singular_set`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from tiltcas.conditions.derived import check_attitude, condition_17, condition_19
from tiltcas.conditions.families import Case
from tiltcas.errors import ParameterError
from tiltcas.model.params import Vehicle, as_gait

__all__ = [
    "Slice",
    "case_slice",
    "surface",
    "zero_curves",
    "RegionCertificate",
    "certify_polygon",
    "inside_polygon",
    "AttitudeSet",
    "attitude_singular_set",
    "WINDOW",
]

#: Plot window of Figs. 2-13 over (alpha2, alpha4), rad (the paper does not state it;
#: it contains the triangle of region (22)).
WINDOW: tuple[float, float] = (-math.pi / 2, math.pi / 2)
#: Relative floating-point allowance in every certified bound (evaluation of at most
#: 9 products of correctly rounded sines/cosines errs by far less).
FP_RTOL = 1e-13


def _basis(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return np.stack([np.ones_like(a), np.sin(a), np.cos(a)], axis=-1)


def _dbasis(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return np.stack([np.zeros_like(a), np.cos(a), -np.sin(a)], axis=-1)


@dataclass(frozen=True)
class Slice:
    """A trigonometric polynomial of degree one in two angles, f = b(x)^T K b(y).

    Attributes
    ----------
    K : ndarray (3, 3)
        Coefficients over the basis (1, sin, cos) of each angle.
    label : str
        Description (case, attitude).
    names : tuple of 2 str
        Names of the two angles (e.g. ``("alpha2", "alpha4")``).
    """

    K: np.ndarray
    label: str = ""
    names: tuple[str, str] = ("alpha2", "alpha4")

    @property
    def abs_sum(self) -> float:
        """S = sum |K_ij|: bounds |f| and every first and second partial derivative."""
        return float(np.sum(np.abs(self.K)))

    def __call__(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """f(x, y), broadcasting."""
        return np.einsum("...i,ij,...j->...", _basis(x), self.K, _basis(y))

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(df/dx, df/dy), broadcasting."""
        bx, by = _basis(x), _basis(y)
        fx = np.einsum("...i,ij,...j->...", _dbasis(x), self.K, by)
        fy = np.einsum("...i,ij,...j->...", bx, self.K, _dbasis(y))
        return fx, fy

    def roots_y(self, x: float) -> np.ndarray:
        """All y in [-pi, pi) with f(x, y) = 0 (closed form), for a fixed x.

        Returns
        -------
        ndarray
            Zero, one or two roots; empty if f(x, .) has no zero. If f(x, .) vanishes
            identically the whole line x is singular and ``nan`` is returned once.
        """
        w = _basis(np.array(x)) @ self.K
        return _roots_deg1(float(w[0]), float(w[1]), float(w[2]), self.abs_sum)


def _roots_deg1(w0: float, w1: float, w2: float, scale: float) -> np.ndarray:
    """Roots y in [-pi, pi) of w0 + w1 sin y + w2 cos y = 0."""
    r = math.hypot(w1, w2)
    tiny = FP_RTOL * max(scale, 1e-300)
    if r <= tiny:
        return np.array([np.nan]) if abs(w0) <= tiny else np.array([])
    if abs(w0) > r:
        return np.array([])
    delta = math.atan2(w2, w1)  # w1 sin y + w2 cos y = r sin(y + delta)
    a = math.asin(max(-1.0, min(1.0, -w0 / r)))
    roots = {(y + math.pi) % (2 * math.pi) - math.pi for y in (a - delta, math.pi - a - delta)}
    return np.array(sorted(roots))


def case_slice(
    alpha1: float, alpha3: float, attitude: tuple[float, float] = (0.0, 0.0), vehicle: Vehicle = Vehicle()
) -> Slice:
    """Condition (19) (or (17) at an attitude) as a function of (alpha2, alpha4).

    Parameters
    ----------
    alpha1, alpha3 : float
        The fixed tilt angles of a case, rad.
    attitude : (phi, theta)
        Roll and pitch, rad, in (-pi/2, pi/2); (0, 0) is Condition (19).
    vehicle : Vehicle

    Returns
    -------
    Slice
        Normalised as Eq. (19) (coefficient of c1 c2 c3 c4 is 4).
    """
    a1, _, a3, _ = as_gait((alpha1, 0.0, alpha3, 0.0))
    phi, theta = check_attitude(*attitude)
    if phi == 0.0 and theta == 0.0:
        exp = condition_19(vehicle).restrict({0: a1, 2: a3})
    else:
        # Same normalisation as Eq. (19): Eq. (17) and (19) share the scale 2 (L Kf)^2 Km.
        exp = condition_17(vehicle).restrict({0: a1, 2: a3, 4: phi, 5: theta})
    K = np.zeros((3, 3))
    for k, c in zip(exp.kinds, exp.coefficients, strict=True):
        K[k[1], k[3]] += c
    label = f"alpha1 = {a1:g}, alpha3 = {a3:g}" + (
        f", phi = {phi:g}, theta = {theta:g}" if (phi, theta) != (0.0, 0.0) else ""
    )
    return Slice(K, label)


def case_slice_of(case: Case, vehicle: Vehicle = Vehicle()) -> Slice:
    """:func:`case_slice` of a :class:`tiltcas.conditions.families.Case` at zero attitude."""
    s = case_slice(case.alpha1, case.alpha3, (0.0, 0.0), vehicle)
    return Slice(s.K, case.label)


@dataclass(frozen=True)
class Surface:
    """Condition (19) on a grid over (alpha2, alpha4) (Figs. 2, 4, 6, 8).

    Attributes
    ----------
    alpha2, alpha4 : ndarray (n,)
        Grid axes, rad.
    values : ndarray (n, n)
        values[i, j] = f(alpha2[j], alpha4[i]) (matplotlib's meshgrid layout),
        normalised as Eq. (19), evaluated from the CasADi determinant.
    label : str
    """

    alpha2: np.ndarray
    alpha4: np.ndarray
    values: np.ndarray
    label: str = ""


def surface(
    case: Case, n: int = 121, window: tuple[float, float] = WINDOW, vehicle: Vehicle = Vehicle()
) -> Surface:
    """Evaluate the left side of Condition (19) on an n x n grid (CasADi determinant).

    Parameters
    ----------
    case : Case
    n : int
        Points per axis (>= 2).
    window : (lo, hi)
        Range of both angles, rad.
    vehicle : Vehicle

    Returns
    -------
    Surface
    """
    from tiltcas.conditions.derived import build_conditions

    if int(n) < 2:
        raise ParameterError("n", n, "an integer >= 2")
    ax = np.linspace(window[0], window[1], int(n))
    A2, A4 = np.meshgrid(ax, ax)
    pts = np.vstack([np.full(A2.size, case.alpha1), A2.ravel(), np.full(A2.size, case.alpha3), A4.ravel()])
    fn = build_conditions(vehicle).det_hover.map(A2.size)
    scale = condition_19(vehicle).scale
    vals = np.asarray(fn(pts)).reshape(A2.shape) / scale
    return Surface(ax, ax, vals, case.label)


def zero_curves(sl: Slice, window: tuple[float, float] = WINDOW, n: int = 401) -> list[np.ndarray]:
    """Zero-level curves of a slice inside a square window (Figs. 3, 5, 7, 9).

    Traced by ``contourpy`` on an n x n grid, then each vertex is moved onto the exact
    zero set: alpha4 is replaced by the closest closed-form root of f(alpha2, .) = 0
    (:meth:`Slice.roots_y`) when that root is within two grid steps.

    Parameters
    ----------
    sl : Slice
    window : (lo, hi)
    n : int

    Returns
    -------
    list of ndarray (k, 2)
        Polylines of (alpha2, alpha4), rad.
    """
    import contourpy

    ax = np.linspace(window[0], window[1], int(n))
    X, Y = np.meshgrid(ax, ax)
    Z = sl(X, Y)
    gen = contourpy.contour_generator(ax, ax, Z)
    step = ax[1] - ax[0]
    curves = []
    for line in gen.lines(0.0):
        pts = np.array(line, dtype=float)
        for p in pts:
            roots = sl.roots_y(p[0])
            roots = roots[np.isfinite(roots)]
            if roots.size:
                r = roots[np.argmin(np.abs(roots - p[1]))]
                if abs(r - p[1]) < 2 * step:
                    p[1] = r
        curves.append(pts)
    return curves


# ----------------------------------------------------------------------------- polygons
def _check_polygon(polygon: Sequence[Sequence[float]]) -> np.ndarray:
    try:
        P = np.asarray(polygon, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError("polygon", polygon, "a sequence of (x, y) vertices") from None
    if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 3 or not np.all(np.isfinite(P)):
        raise ParameterError("polygon", polygon, "at least 3 finite (x, y) vertices")
    e = np.roll(P, -1, axis=0) - P
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    if np.all(cross <= 0):
        P, cross = P[::-1].copy(), -cross[::-1]
    if not np.all(cross >= 0) or np.sum(cross) <= 0:
        raise ParameterError("polygon", polygon, "the vertices of a convex polygon of positive area")
    return P


def _edges(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals and offsets: inside <=> n . x <= d for every edge."""
    e = np.roll(P, -1, axis=0) - P
    n = np.column_stack([e[:, 1], -e[:, 0]])  # counter-clockwise polygon: outward
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n, np.einsum("ij,ij->i", n, P)


def _inside(pts: np.ndarray, n: np.ndarray, d: np.ndarray, tol: float = 0.0) -> np.ndarray:
    return np.all(pts @ n.T <= d + tol, axis=1)


def inside_polygon(points: np.ndarray, polygon: Sequence[Sequence[float]]) -> np.ndarray:
    """Which points lie in the closed convex polygon.

    Parameters
    ----------
    points : array_like (N, 2)
    polygon : sequence of (x, y)
        Vertices of a convex polygon.

    Returns
    -------
    ndarray (N,) of bool
    """
    n, d = _edges(_check_polygon(polygon))
    return _inside(np.asarray(points, dtype=float).reshape(-1, 2), n, d, 1e-12)


def _meets(centres: np.ndarray, h: float, P: np.ndarray, n: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Squares (centre, half-width h) that meet the closed polygon (separating axes)."""
    tol = 1e-12 * (1.0 + np.max(np.abs(P)))
    lo, hi = P.min(axis=0), P.max(axis=0)
    ok = np.all((centres + h >= lo - tol) & (centres - h <= hi + tol), axis=1)
    reach = h * (np.abs(n[:, 0]) + np.abs(n[:, 1]))
    ok &= np.all(centres @ n.T - reach <= d + tol, axis=1)
    return ok


def _clip_point(centre: np.ndarray, h: float, P: np.ndarray) -> np.ndarray:
    """A point of (square cell) intersected with (polygon): centroid of the clipped polygon."""
    poly = [tuple(p) for p in P]
    for axis, bound, keep_le in (
        (0, centre[0] + h, True),
        (0, centre[0] - h, False),
        (1, centre[1] + h, True),
        (1, centre[1] - h, False),
    ):
        out = []
        for i in range(len(poly)):
            a, b = np.array(poly[i]), np.array(poly[(i + 1) % len(poly)])
            ina = a[axis] <= bound if keep_le else a[axis] >= bound
            inb = b[axis] <= bound if keep_le else b[axis] >= bound
            if ina:
                out.append(tuple(a))
            if ina != inb and b[axis] != a[axis]:
                t = (bound - a[axis]) / (b[axis] - a[axis])
                out.append(tuple(a + t * (b - a)))
        poly = out
        if not poly:
            return centre.copy()
    return np.mean(np.array(poly), axis=0)


@dataclass(frozen=True)
class RegionCertificate:
    """Outcome of :func:`certify_polygon`.

    Attributes
    ----------
    verdict : str
        ``"free"`` (proved: no zero of f in the closed polygon), ``"crossed"`` (proved:
        f has a zero in it) or ``"undecided"`` (the depth limit was reached first).
    sign : int
        Sign of f on the polygon when free (0 otherwise).
    lower_bound : float
        When free: a proved lower bound of |f| on the polygon (> 0).
    min_sampled : float
        Smallest |f| seen at sample points inside the polygon (an upper bound of min |f|).
    witness : tuple of two points or None
        When crossed: points of the polygon where f > 0 and f < 0.
    zero : tuple of float or None
        When crossed: a zero of f on the segment between the witnesses.
    cells : int
        Cells evaluated.
    depth : int
        Subdivision levels used.
    label : str
    """

    verdict: str
    sign: int
    lower_bound: float
    min_sampled: float
    witness: tuple[tuple[float, float], tuple[float, float]] | None
    zero: tuple[float, float] | None
    cells: int
    depth: int
    label: str = ""

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "verdict": self.verdict,
            "sign": self.sign,
            "lower_bound": self.lower_bound,
            "min_sampled": self.min_sampled,
            "witness": self.witness,
            "zero": self.zero,
            "cells": self.cells,
            "depth": self.depth,
            "label": self.label,
        }


def _bisect_zero(sl: Slice, p: np.ndarray, q: np.ndarray) -> tuple[float, float]:
    g = lambda t: float(sl(p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))  # noqa: E731
    t = brentq(g, 0.0, 1.0, xtol=1e-14)
    z = p + t * (q - p)
    return (float(z[0]), float(z[1]))


def certify_polygon(sl: Slice, polygon: Sequence[Sequence[float]], max_depth: int = 22) -> RegionCertificate:
    """Prove that a convex polygon is free of zeros of f, or that a zero curve enters it.

    Parameters
    ----------
    sl : Slice
        The function (e.g. :func:`case_slice`).
    polygon : sequence of (x, y)
        Vertices of a convex polygon (closed: its edges belong to it), e.g.
        :data:`tiltcas.conditions.families.REGION_22`.
    max_depth : int
        Largest number of subdivision levels (cell width halves at each).

    Returns
    -------
    RegionCertificate
    """
    P = _check_polygon(polygon)
    n, d = _edges(P)
    S = sl.abs_sum
    fp = FP_RTOL * S
    lo, hi = P.min(axis=0), P.max(axis=0)
    h = float(np.max(hi - lo)) / 2.0
    cells = ((lo + hi) / 2.0)[None, :]
    samples = [(p, float(sl(p[0], p[1]))) for p in P]
    cert_sign: dict[int, tuple[np.ndarray, float]] = {}
    lower = math.inf
    n_cells = 0
    depth = 0
    for depth in range(int(max_depth) + 1):  # noqa: B007
        cells = cells[_meets(cells, h, P, n, d)]
        if cells.size == 0:
            break
        n_cells += len(cells)
        f = sl(cells[:, 0], cells[:, 1])
        fx, fy = sl.gradient(cells[:, 0], cells[:, 1])
        bound = (np.abs(fx) + np.abs(fy) + 2 * fp) * h + 2.0 * S * h * h + fp
        ok = np.abs(f) > bound
        for s in (1, -1):
            idx = np.flatnonzero(ok & (np.sign(f) == s))
            if idx.size and s not in cert_sign:
                cert_sign[s] = (cells[idx[0]].copy(), h)
        if np.any(ok):
            lower = min(lower, float(np.min(np.abs(f[ok]) - bound[ok])))
        inside = _inside(cells, n, d)
        samples += [(c, float(v)) for c, v in zip(cells[inside], f[inside], strict=True) if abs(v) > fp][
            :2000
        ]
        pos = next((c for c, v in samples if v > fp), None)
        neg = next((c for c, v in samples if v < -fp), None)
        if pos is None and 1 in cert_sign:
            c, hh = cert_sign[1]
            pos = _clip_point(c, hh, P)
        if neg is None and -1 in cert_sign:
            c, hh = cert_sign[-1]
            neg = _clip_point(c, hh, P)
        if pos is not None and neg is not None and sl(pos[0], pos[1]) > fp and sl(neg[0], neg[1]) < -fp:
            zero = _bisect_zero(sl, np.asarray(pos), np.asarray(neg))
            return RegionCertificate(
                "crossed",
                0,
                0.0,
                min(abs(v) for _, v in samples),
                (tuple(map(float, pos)), tuple(map(float, neg))),
                zero,
                n_cells,
                depth,
                sl.label,
            )
        rest = cells[~ok]
        if rest.size == 0:
            sign = next(iter(cert_sign))
            return RegionCertificate(
                "free", sign, lower, min(abs(v) for _, v in samples), None, None, n_cells, depth, sl.label
            )
        h /= 2.0
        cells = np.concatenate([rest + np.array([sx, sy]) * h for sx in (-1, 1) for sy in (-1, 1)])
    return RegionCertificate(
        "undecided", 0, 0.0, min(abs(v) for _, v in samples), None, None, n_cells, depth, sl.label
    )


# ----------------------------------------------------------------------------- attitude
@dataclass(frozen=True)
class AttitudeSet:
    """Attitudes (phi, theta) in (-pi/2, pi/2)^2 that violate Condition (17) for a gait.

    Attributes
    ----------
    gait : tuple of 4 float
    slice : Slice
        det(M) as a function of (phi, theta), normalised as Eq. (17).
    phi : ndarray (n,)
        Roll samples, rad.
    theta : ndarray (n, k)
        Singular pitch at each roll (nan where there is none; k roots at most).
    singular_rolls : ndarray
        Rolls at which every pitch is singular (f(phi, .) vanishes identically).
    nearest : tuple of float
        The singular attitude closest to level (Euclidean in (phi, theta)).
    distance : float
        Its distance from (0, 0), rad.
    """

    gait: tuple[float, float, float, float]
    slice: Slice
    phi: np.ndarray
    theta: np.ndarray
    singular_rolls: np.ndarray
    nearest: tuple[float, float] | None
    distance: float


def _identically_zero_rolls(K: np.ndarray, half: float) -> np.ndarray:
    """Rolls phi in (-half, half) where f(phi, theta) = 0 for every theta.

    f(phi, .) = sum_k w_k(phi) b_k(theta) vanishes identically iff every
    w_k(phi) = K[0, k] + K[1, k] sin(phi) + K[2, k] cos(phi) does: the common roots.
    """
    scale = float(np.sum(np.abs(K)))
    cols = [k for k in range(3) if np.any(np.abs(K[:, k]) > FP_RTOL * scale)]
    if not cols:
        return np.array([])
    cand = _roots_deg1(K[0, cols[0]], K[1, cols[0]], K[2, cols[0]], scale)
    cand = cand[np.isfinite(cand) & (np.abs(cand) < half)]
    keep = [
        p
        for p in cand
        if all(abs(float(_basis(np.array(p)) @ K[:, k])) <= 1e3 * FP_RTOL * scale for k in cols)
    ]
    return np.array(keep)


def attitude_singular_set(gait: Sequence[float], n: int = 721, vehicle: Vehicle = Vehicle()) -> AttitudeSet:
    """The set of attitudes violating Condition (17) for one gait (Remark 2).

    Only the last row of Eq. (18) depends on the attitude, through sin(theta),
    sin(phi) cos(theta) and cos(phi) cos(theta); for each roll the singular pitch
    solves w0 + w1 sin(theta) + w2 cos(theta) = 0 in closed form.

    Parameters
    ----------
    gait : sequence of 4 float
    n : int
        Roll samples in (-pi/2, pi/2).
    vehicle : Vehicle

    Returns
    -------
    AttitudeSet
    """
    g = as_gait(gait)
    exp = condition_17(vehicle).restrict({0: g[0], 1: g[1], 2: g[2], 3: g[3]})
    K = np.zeros((3, 3))
    for k, c in zip(exp.kinds, exp.coefficients, strict=True):
        K[k[4], k[5]] += c
    sl = Slice(K, f"gait {g}", ("phi", "theta"))
    half = math.pi / 2
    phis = np.linspace(-half, half, int(n) + 2)[1:-1]
    theta = np.full((phis.size, 2), np.nan)
    for i, p in enumerate(phis):
        r = sl.roots_y(p)
        r = r[np.isfinite(r) & (np.abs(r) < half)]
        theta[i, : r.size] = r
    lines = _identically_zero_rolls(K, half)
    nearest, dist = None, math.inf
    ok = np.isfinite(theta)
    if np.any(ok):
        P = np.broadcast_to(phis[:, None], theta.shape)[ok]
        T = theta[ok]
        j = int(np.argmin(P**2 + T**2))
        nearest, dist = (float(P[j]), float(T[j])), float(math.hypot(P[j], T[j]))
    for p in lines:
        if abs(p) < dist:
            nearest, dist = (float(p), 0.0), abs(float(p))
    return AttitudeSet(g, sl, phis, theta, lines, nearest, dist)
