"""The admissible-gait atlas over region (22) and the Section 6.2 triangle check (Figs. 20-23).

Where :mod:`tiltcas.sweep.explore` walks the directions (23)-(25) to the critical alpha2M of
Eq. (26), the atlas judges every gait of a grid over (alpha2, alpha4) within a margin of
the triangle of region (22) (:data:`tiltcas.conditions.families.REGION_22`), case by case, with one
call of an ``evaluate`` callable (:func:`tiltcas.sweep.explore.simulate_gaits` or a
:class:`tiltcas.sweep.executors.Runner`). Section 6.2 then claims that for 19 of the 20 cases
the admissible set contains the triangle (-1.3, 1.3), (1.3, -1.3), (1, 1)
(:data:`tiltcas.conditions.families.TRIANGLE_62`), the exception being (alpha1, alpha3) = (0.2, 0.4):
:func:`check_triangle` checks it on an atlas, :func:`exploration_covers_triangle` on the
three explorations of a case.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tiltcas.conditions.families import REGION_22, TRIANGLE_62, Case, all_cases
from tiltcas.errors import ParameterError, TiltcasError
from tiltcas.sweep.explore import GAIT_DECIMALS, Evaluate, Exploration, Outcome, check_outcomes

__all__ = [
    "in_triangle",
    "atlas_points",
    "AtlasCase",
    "atlas",
    "paper_expects_triangle",
    "TriangleCheck",
    "check_triangle",
    "exploration_covers_triangle",
]


# --------------------------------------------------------------------------- atlas
def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def _triangle_distance(p: np.ndarray, tri: Sequence[np.ndarray]) -> np.ndarray:
    a, b, c = tri
    d = [_segment_distance(p, a, b), _segment_distance(p, b, c), _segment_distance(p, c, a)]
    return np.min(d, axis=0)


def in_triangle(points: np.ndarray, triangle: Sequence[Sequence[float]], tol: float = 1e-9) -> np.ndarray:
    """Which points (N, 2) lie within or on a triangle (edges included to ``tol``)."""
    p = np.atleast_2d(np.asarray(points, float))
    a, b, c = (np.asarray(v, float) for v in triangle)
    m = np.column_stack([b - a, c - a])
    lam = np.linalg.solve(m, (p - a).T).T
    l1, l2 = lam[:, 0], lam[:, 1]
    inside = (l1 >= -tol) & (l2 >= -tol) & (l1 + l2 <= 1 + tol)
    return inside | (_triangle_distance(p, (a, b, c)) <= tol)


#: Largest grid :func:`atlas_points` builds (its bounding box; about 2 GB of arrays).
MAX_GRID_POINTS: float = 5e7


def atlas_points(
    resolution: float = 0.05, margin: float = 0.1, triangle: Sequence[Sequence[float]] = REGION_22
) -> np.ndarray:
    """Grid points (alpha2, alpha4) within ``margin`` of the triangle of region (22).

    The grid is the multiples of ``resolution`` (so it contains (0, 0) and, at 0.05 rad,
    every vertex of region (22) and of the Section 6.2 triangle).

    Parameters
    ----------
    resolution : float
        Grid step, rad (default 0.05).
    margin : float
        How far beyond the triangle the grid reaches, rad (0: the triangle only).
    triangle : sequence of 3 points
        Default region (22), U(-1.5, 1.5), V(1.5, -1.5), M(1, 1).

    Returns
    -------
    ndarray (N, 2)
        Sorted by alpha2, then alpha4.
    """
    if not (math.isfinite(resolution) and resolution > 0):
        raise ParameterError("resolution", resolution, "a finite number > 0")
    if not (math.isfinite(margin) and margin >= 0):
        raise ParameterError("margin", margin, "a finite number >= 0")
    tri = np.asarray(triangle, float)
    from tiltcas.budget import grid_points_upper_bound

    n_box = grid_points_upper_bound(resolution, margin, tri.tolist())
    if not n_box <= MAX_GRID_POINTS:
        raise ParameterError(
            "resolution, margin",
            (resolution, margin),
            f"a grid of at most {MAX_GRID_POINTS:.0e} points (this one would have {n_box:.3g})",
        )
    lo = np.floor((tri.min(axis=0) - margin) / resolution - 1e-9).astype(int)
    hi = np.ceil((tri.max(axis=0) + margin) / resolution + 1e-9).astype(int)
    a2, a4 = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
    pts = np.round(np.column_stack([a2.ravel(), a4.ravel()]) * resolution, GAIT_DECIMALS) + 0.0
    return pts[in_triangle(pts, tri) | (_triangle_distance(pts, tri) <= margin + 1e-9)]


@dataclass(frozen=True)
class AtlasCase:
    """The admissible (alpha2, alpha4) set of one case on a grid (Figs. 20-23).

    Attributes
    ----------
    case : Case
    points : ndarray (N, 2)
        (alpha2, alpha4) of the grid, rad.
    outcomes : tuple of Outcome
        One per point.
    resolution : float
        Grid step, rad.
    """

    case: Case
    points: np.ndarray
    outcomes: tuple[Outcome, ...]
    resolution: float

    @property
    def stable(self) -> np.ndarray:
        """Boolean array, one per point."""
        return np.array([o.stable for o in self.outcomes], dtype=bool)

    @property
    def causes(self) -> list[str]:
        """``"stable"`` or the cause of each point."""
        return ["stable" if o.stable else str(o.cause) for o in self.outcomes]


def atlas(
    cases: Sequence[Case], evaluate: Evaluate, resolution: float = 0.05, margin: float = 0.1
) -> list[AtlasCase]:
    """The verdict of every grid gait of every case (one call of ``evaluate``).

    Parameters
    ----------
    cases : sequence of Case
    evaluate : callable
        Gaits to outcomes.
    resolution, margin : float
        See :func:`atlas_points`.

    Returns
    -------
    list of AtlasCase

    Raises
    ------
    FlightError
        If a flight raised instead of giving a verdict (no grid is built on it).
    """
    pts = atlas_points(resolution, margin)
    gaits = [c.gait(a2, a4) for c in cases for a2, a4 in pts]
    outcomes = list(evaluate(gaits))
    if len(outcomes) != len(gaits):
        raise TiltcasError(f"evaluate returned {len(outcomes)} outcomes for {len(gaits)} gaits")
    check_outcomes(outcomes)  # no grid (nor claim) is built on an error
    n = len(pts)
    return [
        AtlasCase(c, pts, tuple(outcomes[i * n : (i + 1) * n]), float(resolution))
        for i, c in enumerate(cases)
    ]


# --------------------------------------------------------------------------- Section 6.2
def paper_expects_triangle(case: Case) -> bool | None:
    """Section 6.2: every case but (alpha1, alpha3) = (0.2, 0.4) is stable on the triangle.

    Returns
    -------
    bool or None
        None for a case that is not one of the paper's 20 (the paper says nothing of it).
    """
    if not any(
        abs(c.alpha1 - case.alpha1) < 1e-9 and abs(c.alpha3 - case.alpha3) < 1e-9 for c in all_cases()
    ):
        return None
    return not (abs(case.alpha1 - 0.2) < 1e-9 and abs(case.alpha3 - 0.4) < 1e-9)


def exploration_covers_triangle(explorations: Sequence[Exploration]) -> bool:
    """Whether the three alpha2M of a case reach the vertices of the Section 6.2 triangle.

    (23) must reach alpha2 <= -1.3, (24) alpha2 >= 1.3 and (25) alpha2 >= 1.0.
    """
    need = {"23": TRIANGLE_62[0][0], "24": TRIANGLE_62[1][0], "25": TRIANGLE_62[2][0]}
    got = {e.direction.name: e.alpha2M for e in explorations}
    for name, target in need.items():
        a = got.get(name)
        if a is None or abs(a) < abs(target) - 1e-9:
            return False
    return True


@dataclass(frozen=True)
class TriangleCheck:
    """Our atlas against the Section 6.2 claim, for one case.

    Attributes
    ----------
    case : Case
    n_points, n_stable : int
        Grid points within or on the triangle (-1.3, 1.3), (1.3, -1.3), (1, 1), and how
        many of them are stable.
    contains : bool
        All of them stable (False if no grid point falls in the triangle).
    expected : bool or None
        What the paper says (:func:`paper_expects_triangle`); None for a case not in the paper.
    causes : dict of str to int
        Reasons (cause and propeller) of the unstable points in the triangle.
    nearest_failure : Outcome or None
        The unstable point of the triangle nearest to (0, 0).
    """

    case: Case
    n_points: int
    n_stable: int
    contains: bool
    expected: bool | None
    causes: dict[str, int]
    nearest_failure: Outcome | None

    @property
    def agrees(self) -> bool:
        """Whether our verdict on the triangle equals the paper's.

        False when there is nothing to compare: no grid point in the triangle (0/0 is not
        agreement) or a case the paper does not state.
        """
        return self.expected is not None and self.n_points > 0 and self.contains == self.expected

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        f = self.nearest_failure
        return {
            "n_points": self.n_points,
            "n_stable": self.n_stable,
            "contains": self.contains,
            "paper": self.expected,
            "agrees": self.agrees,
            "causes": dict(self.causes),
            "nearest_failure": None
            if f is None
            else {
                "alpha2": f.gait[1],
                "alpha4": f.gait[3],
                "cause": f.cause,
                "propeller": f.propeller,
                "t_fail": f.t_fail,
                "detail": f.detail,
            },
        }


def check_triangle(result: AtlasCase, triangle: Sequence[Sequence[float]] = TRIANGLE_62) -> TriangleCheck:
    """Check the Section 6.2 claim on one case's atlas."""
    mask = in_triangle(result.points, triangle)
    inside = [o for o, m in zip(result.outcomes, mask, strict=True) if m]
    bad = [o for o in inside if not o.stable]
    nearest = min(bad, key=lambda o: (math.hypot(o.gait[1], o.gait[3]), o.gait[1], o.gait[3]), default=None)
    causes = dict(sorted(Counter(o.reason for o in bad).items(), key=lambda kv: (-kv[1], kv[0])))
    return TriangleCheck(
        result.case,
        len(inside),
        len(inside) - len(bad),
        bool(inside) and not bad,
        paper_expects_triangle(result.case),
        causes,
        nearest,
    )
