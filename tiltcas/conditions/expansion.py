"""Monomial expansion of a trigonometric polynomial of degree <= 1 in each angle.

The method behind Conditions (17) and (19) (:mod:`tiltcas.conditions.derived`). Each column of
the matrix M of Eq. (18) depends on one tilt angle and each of its entries is a
combination of s_i, c_i; only the last row depends on the attitude. det(M) is therefore
a trigonometric polynomial of degree at most one in each of the six angles
(alpha1..alpha4, phi, theta): a linear combination of products of one factor in
{1, s, c} per angle. Evaluating it on the 3^6 grid {0, pi/2, pi}^6 and solving the
3x3 Vandermonde-like system of {1, sin, cos} at those nodes along each axis gives
every coefficient; a check at random points confirms the form (any term outside the
span would show as a residual).

Nothing here knows the vehicle or the paper's matrices: :func:`expand` takes any
callable, and :class:`Expansion` evaluates, differentiates, restricts and normalises
the result. Monomials are strings such as ``c1*c2*c3*s4*stheta`` over :data:`ANGLES`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from tiltcas.errors import ParameterError

__all__ = [
    "ANGLES",
    "FACTOR_NAMES",
    "ZERO_RTOL",
    "CHECK_RTOL",
    "monomial_name",
    "parse_monomial",
    "Term",
    "Expansion",
    "from_coefficients",
    "term_order",
    "expand",
]

#: Angle names in the order of the expansion: alpha1..alpha4, phi, theta.
ANGLES: tuple[str, ...] = ("1", "2", "3", "4", "phi", "theta")
#: Every allowed factor of a monomial string.
FACTOR_NAMES: tuple[str, ...] = tuple(f"{k}{a}" for a in ANGLES for k in ("s", "c"))
#: Nodes of the extraction grid, rad, and the basis {1, sin, cos} evaluated there.
_NODES = np.array([0.0, math.pi / 2, math.pi])
_BASIS_AT_NODES = np.column_stack([np.ones(3), np.sin(_NODES), np.cos(_NODES)])
_KIND_PREFIX = ("", "s", "c")
#: Relative size below which an extracted coefficient is rounding noise of a zero.
ZERO_RTOL = 1e-11
#: Largest admissible residual of the expansion at random points, relative to the scale.
CHECK_RTOL = 1e-10


# ----------------------------------------------------------------------------- monomials
def monomial_name(kinds: Sequence[int]) -> str:
    """Monomial string of a tuple of basis kinds (0: 1, 1: sin, 2: cos), one per angle.

    Parameters
    ----------
    kinds : sequence of int
        One entry per angle of :data:`ANGLES` (or of a prefix of it).

    Returns
    -------
    str
        Factors joined by ``*`` (e.g. ``c1*c2*c3*s4*stheta``), ``"1"`` for a constant.
    """
    parts = [_KIND_PREFIX[k] + ANGLES[i] for i, k in enumerate(kinds) if k]
    return "*".join(parts) if parts else "1"


def parse_monomial(text: str) -> tuple[int, ...]:
    """Basis kinds (one per angle of :data:`ANGLES`) of a monomial string.

    Parameters
    ----------
    text : str
        Factors joined by ``*`` in any order, each one of :data:`FACTOR_NAMES`;
        ``"1"`` for the constant monomial.

    Returns
    -------
    tuple of int
        0 (angle absent), 1 (sine) or 2 (cosine) per angle.

    Raises
    ------
    ParameterError
        If a factor is unknown or an angle appears twice.
    """
    kinds = [0] * len(ANGLES)
    if text.strip() == "1":
        return tuple(kinds)
    for factor in text.split("*"):
        f = factor.strip()
        if f not in FACTOR_NAMES:
            raise ParameterError("monomial factor", f, "one of " + ", ".join(FACTOR_NAMES))
        i = ANGLES.index(f[1:])
        if kinds[i]:
            raise ParameterError("monomial", text, "at most one factor per angle")
        kinds[i] = 1 if f[0] == "s" else 2
    return tuple(kinds)


# ----------------------------------------------------------------------------- expansion
@dataclass(frozen=True)
class Term:
    """One monomial of an expansion.

    Attributes
    ----------
    monomial : str
        Factors joined by ``*`` in the order of :data:`ANGLES` (e.g. ``c1*c2*c3*s4*stheta``).
    coefficient : float
        Its coefficient.
    """

    monomial: str
    coefficient: float

    def to_dict(self) -> dict:
        """``{"monomial": ..., "coefficient": ...}``."""
        return {"monomial": self.monomial, "coefficient": self.coefficient}


@dataclass(frozen=True)
class Expansion:
    """A trigonometric polynomial of degree <= 1 in each angle, as monomial terms.

    Attributes
    ----------
    kinds : ndarray (n_terms, n_angles) of int
        Basis kind per term and angle: 0 (factor 1), 1 (sine), 2 (cosine).
    coefficients : ndarray (n_terms,)
        Coefficients.
    n_angles : int
        Number of angles (a prefix of :data:`ANGLES` or all six).
    residual : float
        Largest |expansion - expression| at the random check points, relative to
        the largest |coefficient| (0 for expansions obtained by algebra).
    scale : float
        The factor the coefficients were divided by (1 if not normalised).
    """

    kinds: np.ndarray
    coefficients: np.ndarray
    n_angles: int
    residual: float = 0.0
    scale: float = 1.0

    @property
    def terms(self) -> list[Term]:
        """The terms, with their monomial strings."""
        return [Term(monomial_name(k), float(c)) for k, c in zip(self.kinds, self.coefficients, strict=True)]

    def coefficient(self, monomial: str) -> float:
        """Coefficient of a monomial (0 if absent).

        Parameters
        ----------
        monomial : str
            Factors joined by ``*``, in any order.
        """
        key = parse_monomial(monomial)[: self.n_angles]
        for k, c in zip(self.kinds, self.coefficients, strict=True):
            if tuple(k) == key:
                return float(c)
        return 0.0

    def normalised(self, monomial: str, value: float) -> Expansion:
        """The expansion scaled so that ``monomial`` has coefficient ``value``.

        Raises
        ------
        ParameterError
            If the monomial is absent (coefficient zero).
        """
        c = self.coefficient(monomial)
        if c == 0.0:
            raise ParameterError("normalising monomial", monomial, "a monomial present in the expansion")
        factor = c / value
        return Expansion(
            self.kinds, self.coefficients / factor, self.n_angles, self.residual, self.scale * factor
        )

    def evaluate(self, angles: np.ndarray) -> np.ndarray:
        """Value at points.

        Parameters
        ----------
        angles : array_like (..., n_angles)
            Angles, rad, in the order of :data:`ANGLES`.

        Returns
        -------
        ndarray (...)
        """
        a = np.asarray(angles, dtype=float)
        basis = np.stack([np.ones_like(a), np.sin(a), np.cos(a)], axis=-1)  # (..., n, 3)
        total = np.zeros(a.shape[:-1])
        for k, c in zip(self.kinds, self.coefficients, strict=True):
            prod = np.ones(a.shape[:-1])
            for i, kind in enumerate(k):
                if kind:
                    prod = prod * basis[..., i, kind]
            total = total + c * prod
        return total

    def derivative(self, angles: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """Directional derivative at points along ``direction`` (same layout as angles).

        Returns
        -------
        ndarray (...)
        """
        a = np.asarray(angles, dtype=float)
        d = np.broadcast_to(np.asarray(direction, dtype=float), a.shape)
        val = np.stack([np.ones_like(a), np.sin(a), np.cos(a)], axis=-1)
        der = np.stack([np.zeros_like(a), np.cos(a), -np.sin(a)], axis=-1)
        total = np.zeros(a.shape[:-1])
        for k, c in zip(self.kinds, self.coefficients, strict=True):
            for j, kj in enumerate(k):
                if not kj:
                    continue
                prod = d[..., j] * der[..., j, kj]
                for i, kind in enumerate(k):
                    if kind and i != j:
                        prod = prod * val[..., i, kind]
                total = total + c * prod
        return total

    def abs_sum(self) -> float:
        """Sum of |coefficients|: a bound of |value| and of every partial derivative."""
        return float(np.sum(np.abs(self.coefficients)))

    def restrict(self, fixed: dict[int, float]) -> Expansion:
        """Substitute fixed values for some angles and merge equal monomials.

        Parameters
        ----------
        fixed : dict
            Angle index -> value, rad. The remaining angles keep their order; the
            fixed ones are set to kind 0 (the result still has ``n_angles`` columns).

        Returns
        -------
        Expansion
        """
        merged: dict[tuple[int, ...], float] = {}
        for k, c in zip(self.kinds, self.coefficients, strict=True):
            weight = float(c)
            key = list(k)
            for i, value in fixed.items():
                if key[i] == 1:
                    weight *= math.sin(value)
                elif key[i] == 2:
                    weight *= math.cos(value)
                key[i] = 0
            merged[tuple(key)] = merged.get(tuple(key), 0.0) + weight
        return from_coefficients(merged, self.n_angles, self.residual, self.scale)

    def substituted(self, perm: Sequence[int], negate: Sequence[int] = ()) -> Expansion:
        """The expansion of g(x) = f(y) with y_i = x_perm[i], or -x_perm[i] for i in ``negate``.

        Exact on the coefficients: a factor of angle i moves to angle ``perm[i]``, and a
        sine of a negated angle changes the sign of its term (cosines are even).

        Parameters
        ----------
        perm : sequence of int
            A permutation of ``range(n_angles)``.
        negate : sequence of int
            Angles (indices of y) whose sign is flipped.

        Returns
        -------
        Expansion
        """
        perm = [int(i) for i in perm]
        if sorted(perm) != list(range(self.n_angles)):
            raise ParameterError("perm", perm, f"a permutation of 0..{self.n_angles - 1}")
        if not set(negate) <= set(range(self.n_angles)):
            raise ParameterError("negate", list(negate), f"angle indices in 0..{self.n_angles - 1}")
        kinds = np.zeros_like(self.kinds)
        kinds[:, perm] = self.kinds
        flips = np.sum(self.kinds[:, list(negate)] == 1, axis=1) if len(negate) else 0
        coefficients = self.coefficients * (-1.0) ** flips
        merged: dict[tuple[int, ...], float] = {}
        for k, c in zip(kinds, coefficients, strict=True):
            merged[tuple(int(v) for v in k)] = merged.get(tuple(int(v) for v in k), 0.0) + float(c)
        return from_coefficients(merged, self.n_angles, self.residual, self.scale)

    def difference(self, other: Expansion) -> float:
        """Largest coefficient difference over both monomial sets, relative to the largest |coefficient|."""
        mine = {tuple(k): float(c) for k, c in zip(self.kinds, self.coefficients, strict=True)}
        theirs = {tuple(k): float(c) for k, c in zip(other.kinds, other.coefficients, strict=True)}
        top = max([abs(c) for c in (*mine.values(), *theirs.values())] or [1.0])
        return max(abs(mine.get(m, 0.0) - theirs.get(m, 0.0)) for m in mine.keys() | theirs.keys()) / top

    def to_dicts(self) -> list[dict]:
        """Terms as ``[{"monomial": ..., "coefficient": ...}, ...]``."""
        return [t.to_dict() for t in self.terms]


def from_coefficients(d: dict[tuple[int, ...], float], n: int, residual: float, scale: float) -> Expansion:
    """An :class:`Expansion` from coefficients keyed by basis kinds.

    Terms are put in the paper's order (:func:`term_order`) and those below
    :data:`ZERO_RTOL` times the largest |coefficient| are dropped.

    Parameters
    ----------
    d : dict
        Basis kinds (one per angle) -> coefficient.
    n : int
        Number of angles.
    residual, scale : float
        See :class:`Expansion`.

    Returns
    -------
    Expansion
    """
    items = sorted(d.items(), key=lambda kv: term_order(kv[0]))
    big = max((abs(v) for _, v in items), default=0.0)
    items = [(k, v) for k, v in items if abs(v) > ZERO_RTOL * big]
    kinds = np.array([k for k, _ in items], dtype=int).reshape(len(items), n)
    coeffs = np.array([v for _, v in items], dtype=float)
    return Expansion(kinds, coeffs, n, residual, scale)


def term_order(kinds: Sequence[int]) -> tuple:
    """Order terms as the paper does: by attitude factor, then by the alpha factors."""
    att = tuple(kinds[4:])
    att_rank = {(0, 1): 0, (1, 2): 1, (2, 2): 2}.get(att, 3) if len(kinds) == 6 else 0
    return (att_rank, tuple(kinds[4:]), tuple(2 - k if k else 3 for k in kinds[:4]))


def expand(
    fn: Callable[[np.ndarray], np.ndarray], n_angles: int, seed: int = 0, n_check: int = 64
) -> Expansion:
    """Monomial expansion of a trigonometric polynomial of degree <= 1 per angle.

    Parameters
    ----------
    fn : callable
        Maps an array (n_angles, N) of angles to N values (e.g. a mapped
        :class:`casadi.Function`).
    n_angles : int
        Number of angles.
    seed : int
        Seed of the random check points.
    n_check : int
        Number of random check points.

    Returns
    -------
    Expansion

    Raises
    ------
    RuntimeError
        If the expansion does not reproduce ``fn`` at the check points (the
        function is not of the assumed form).
    """
    grid = np.array(list(itertools.product(_NODES, repeat=n_angles))).T  # (n, 3^n)
    values = np.asarray(fn(grid), dtype=float).reshape((3,) * n_angles)
    inv = np.linalg.inv(_BASIS_AT_NODES)
    coeffs = values
    for axis in range(n_angles):
        coeffs = np.moveaxis(np.tensordot(inv, coeffs, axes=([1], [axis])), 0, axis)
    d = {k: float(coeffs[k]) for k in itertools.product(range(3), repeat=n_angles)}
    exp = from_coefficients(d, n_angles, 0.0, 1.0)
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-math.pi, math.pi, size=(n_check, n_angles))
    ref = np.asarray(fn(pts.T), dtype=float).ravel()
    big = float(np.max(np.abs(exp.coefficients))) if exp.coefficients.size else 1.0
    residual = float(np.max(np.abs(exp.evaluate(pts) - ref))) / big
    if residual > CHECK_RTOL:
        raise RuntimeError(
            f"expansion residual {residual:.2e} > {CHECK_RTOL:g}: the function is not "
            "of degree <= 1 in each angle"
        )
    return Expansion(exp.kinds, exp.coefficients, n_angles, residual, 1.0)
