"""Invertibility conditions of the decoupling matrix, Eqs. (16)-(21), derived by CasADi.

Nothing of Eqs. (17) or (19) is transcribed here: the determinants are CasADi
expressions built from :mod:`tiltcas.model` and :mod:`tiltcas.feedback`, and their
monomial expansions are extracted from those expressions by evaluation. The printed
conditions (``tiltcas/data/printed_conditions.json``) are only *compared* with them.

The reduction of Eq. (16). Along the controller model the decoupling matrix of
Eq. (12) factors as

    Delta = P * M(alpha, phi, theta) * Q,
    P = diag(1/Ixx, 1/Iyy, 1/Izz, Kf/m),  Q = diag(2|varpi_1|, ..., 2|varpi_4|),

where M is the matrix of Eq. (18): the rows of tau(alpha) (Eq. (5)) over the row
[0 0 1] W_R F(alpha) / Kf (Eq. (3), whose entries all carry Kf). Hence

    det(Delta) = 16 Kf |varpi_1 varpi_2 varpi_3 varpi_4| / (Ixx Iyy Izz m) * det(M),

so Delta is invertible if and only if det(M) != 0 (Condition (17)) *and* no propeller
speed is zero (the premise of Eq. (11)).

The expansion. Each column of M depends on one tilt angle and each of its entries is
a combination of s_i, c_i; only the last row depends on the attitude. det(M) is
therefore a trigonometric polynomial of degree at most one in each of the six angles
(alpha1..alpha4, phi, theta): a linear combination of products of one factor in
{1, s, c} per angle. Evaluating it on the 3^6 grid {0, pi/2, pi}^6 and solving the
3x3 Vandermonde-like system of {1, sin, cos} at those nodes along each axis gives
every coefficient; a check at random points confirms the form (any term outside the
span would show as a residual).
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.feedback import build_feedback
from tiltcas.model import N_CTRL, rotation_zyx, thrust_matrix, torque_matrix
from tiltcas.params import Vehicle

__all__ = [
    "ANGLES",
    "FACTOR_NAMES",
    "Term",
    "Expansion",
    "Conditions",
    "build_conditions",
    "reduced_matrix",
    "expand",
    "identity_check",
    "IdentityCheck",
    "condition_17",
    "condition_19",
    "coefficient_meanings",
    "PrintedTerm",
    "PrintedCondition",
    "load_printed",
    "Discrepancy",
    "compare",
    "check_attitude",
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
#: Monomials whose coefficients normalise the printed conditions (Eq. (17), Eq. (19)).
NORMALISATION_17: tuple[str, float] = ("c1*c2*c3*s4*stheta", 1.0)
NORMALISATION_19: tuple[str, float] = ("c1*c2*c3*c4", 4.0)


# ----------------------------------------------------------------------------- symbols
def reduced_matrix(alpha: ca.SX, phi: ca.SX, theta: ca.SX, vehicle: Vehicle) -> ca.SX:
    """Matrix of Eq. (18): the second matrix of Eq. (16) expanded.

    Parameters
    ----------
    alpha : casadi.SX
        Tilt angles (4), rad.
    phi, theta : casadi.SX
        Roll and pitch, rad (the last row does not depend on yaw).
    vehicle : Vehicle
        Physical parameters.

    Returns
    -------
    casadi.SX
        4x4 matrix [tau(alpha); [0 0 1] W_R F(alpha) / Kf] (Eqs. (2), (3), (5)).
    """
    R = rotation_zyx(phi, theta, 0.0)
    last = (R[2, :] @ thrust_matrix(alpha, vehicle)) / vehicle.Kf
    return ca.vertcat(torque_matrix(alpha, vehicle), last)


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
        return Expansion(self.kinds, self.coefficients / factor, self.n_angles, self.residual,
                         self.scale * factor)  # fmt: skip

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
        return _from_dict(merged, self.n_angles, self.residual, self.scale)

    def to_dicts(self) -> list[dict]:
        """Terms as ``[{"monomial": ..., "coefficient": ...}, ...]``."""
        return [t.to_dict() for t in self.terms]


def _from_dict(d: dict[tuple[int, ...], float], n: int, residual: float, scale: float) -> Expansion:
    items = sorted(d.items(), key=lambda kv: _sort_key(kv[0]))
    big = max((abs(v) for _, v in items), default=0.0)
    items = [(k, v) for k, v in items if abs(v) > ZERO_RTOL * big]
    kinds = np.array([k for k, _ in items], dtype=int).reshape(len(items), n)
    coeffs = np.array([v for _, v in items], dtype=float)
    return Expansion(kinds, coeffs, n, residual, scale)


def _sort_key(kinds: Sequence[int]) -> tuple:
    """Order terms as the paper does: by attitude factor, then by the alpha factors."""
    att = tuple(kinds[4:])
    att_rank = {(0, 1): 0, (1, 2): 1, (2, 2): 2}.get(att, 3) if len(kinds) == 6 else 0
    return (att_rank, tuple(kinds[4:]), tuple(2 - k if k else 3 for k in kinds[:4]))


def expand(fn: Callable[[np.ndarray], np.ndarray], n_angles: int, seed: int = 0,
           n_check: int = 64) -> Expansion:  # fmt: skip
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
    exp = _from_dict(d, n_angles, 0.0, 1.0)
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-math.pi, math.pi, size=(n_check, n_angles))
    ref = np.asarray(fn(pts.T), dtype=float).ravel()
    big = float(np.max(np.abs(exp.coefficients))) if exp.coefficients.size else 1.0
    residual = float(np.max(np.abs(exp.evaluate(pts) - ref))) / big
    if residual > CHECK_RTOL:
        raise RuntimeError(f"expansion residual {residual:.2e} > {CHECK_RTOL:g}: the function is not "
                           "of degree <= 1 in each angle")  # fmt: skip
    return Expansion(exp.kinds, exp.coefficients, n_angles, residual, 1.0)


# ----------------------------------------------------------------------------- functions
@dataclass(frozen=True)
class Conditions:
    """CasADi functions of the invertibility conditions for one vehicle.

    Attributes
    ----------
    vehicle : Vehicle
    reduced : casadi.Function
        ``reduced_matrix(alpha, phi, theta) -> M`` (4x4), Eq. (18).
    det_reduced : casadi.Function
        ``det_reduced(angles) -> det`` with angles = (alpha1..4, phi, theta): the left
        side of Condition (17) before normalisation.
    det_hover : casadi.Function
        ``det_hover(alpha) -> det``: the same at phi = theta = 0 (Eqs. (20), (21)),
        the left side of Condition (19) before normalisation.
    det_delta : casadi.Function
        ``det_delta(x, alpha) -> det``: det of Delta of Eq. (12) at a controller state.
    factor : casadi.Function
        ``delta_factor(varpi) -> k`` with det(Delta) = k det(M):
        16 Kf |varpi_1 varpi_2 varpi_3 varpi_4| / (Ixx Iyy Izz m).
    row_scaling, column_scaling : casadi.Function
        ``P()`` = diag(1/Ixx, 1/Iyy, 1/Izz, Kf/m) and ``Q(varpi)`` = diag(2|varpi|),
        with Delta = P M Q.
    """

    vehicle: Vehicle
    reduced: ca.Function
    det_reduced: ca.Function
    det_hover: ca.Function
    det_delta: ca.Function
    factor: ca.Function
    row_scaling: ca.Function
    column_scaling: ca.Function


@lru_cache(maxsize=16)
def build_conditions(vehicle: Vehicle = Vehicle()) -> Conditions:
    """Build the named CasADi functions of Eqs. (16)-(21) for one vehicle.

    Parameters
    ----------
    vehicle : Vehicle
        Physical parameters (cached per vehicle).

    Returns
    -------
    Conditions
    """
    alpha = ca.SX.sym("alpha", 4)
    phi, theta = ca.SX.sym("phi"), ca.SX.sym("theta")
    ang = ca.SX.sym("angles", 6)
    M = reduced_matrix(alpha, phi, theta, vehicle)
    reduced = ca.Function("reduced_matrix", [alpha, phi, theta], [M], ["alpha", "phi", "theta"], ["M"])
    det_m = ca.det(reduced_matrix(ang[0:4], ang[4], ang[5], vehicle))
    det_reduced = ca.Function("det_reduced", [ang], [det_m], ["angles"], ["det"])
    det_hover = ca.Function(
        "det_hover", [alpha], [ca.det(reduced_matrix(alpha, 0.0, 0.0, vehicle))], ["alpha"], ["det"]
    )
    x = ca.SX.sym("x", N_CTRL)
    delta, _ = build_feedback(vehicle).decoupling(x, alpha)
    det_delta = ca.Function("det_delta", [x, alpha], [ca.det(delta)], ["x", "alpha"], ["det"])
    varpi = ca.SX.sym("varpi", 4)
    ix, iy, iz = vehicle.inertia
    k = 16.0 * vehicle.Kf * ca.fabs(varpi[0] * varpi[1] * varpi[2] * varpi[3]) / (ix * iy * iz * vehicle.m)
    factor = ca.Function("delta_factor", [varpi], [k], ["varpi"], ["k"])
    P = ca.diag(ca.DM([1.0 / ix, 1.0 / iy, 1.0 / iz, vehicle.Kf / vehicle.m]))
    row_scaling = ca.Function("delta_row_scaling", [], [P], [], ["P"])
    column_scaling = ca.Function("delta_column_scaling", [varpi], [ca.diag(2 * ca.fabs(varpi))],
                                 ["varpi"], ["Q"])  # fmt: skip
    return Conditions(vehicle, reduced, det_reduced, det_hover, det_delta, factor, row_scaling,
                      column_scaling)  # fmt: skip


def _mapped(fn: ca.Function) -> Callable[[np.ndarray], np.ndarray]:
    cache: dict[int, ca.Function] = {}

    def call(points: np.ndarray) -> np.ndarray:
        n = points.shape[1]
        if n not in cache:
            cache[n] = fn.map(n)
        return np.asarray(cache[n](points)).ravel()

    return call


@lru_cache(maxsize=16)
def condition_17(vehicle: Vehicle = Vehicle(), normalise: bool = True) -> Expansion:
    """Expansion of det(M) of Eq. (18) in the six angles: Condition (17).

    Parameters
    ----------
    vehicle : Vehicle
    normalise : bool
        Scale as the paper prints Eq. (17): coefficient of ``c1*c2*c3*s4*stheta`` = 1.

    Returns
    -------
    Expansion
    """
    exp = expand(_mapped(build_conditions(vehicle).det_reduced), 6)
    return exp.normalised(*NORMALISATION_17) if normalise else exp


@lru_cache(maxsize=16)
def condition_19(vehicle: Vehicle = Vehicle(), normalise: bool = True) -> Expansion:
    """Expansion of det(M) at phi = theta = 0 in the four tilt angles: Condition (19).

    Derived from the CasADi expression with Eqs. (20), (21) substituted (not from
    the expansion of Condition (17)); :func:`condition_17` restricted to zero attitude
    must agree with it.

    Parameters
    ----------
    vehicle : Vehicle
    normalise : bool
        Scale as the paper prints Eq. (19): coefficient of ``c1*c2*c3*c4`` = 4.

    Returns
    -------
    Expansion
    """
    exp = expand(_mapped(build_conditions(vehicle).det_hover), 4)
    return exp.normalised(*NORMALISATION_19) if normalise else exp


# ----------------------------------------------------------------------------- the factor
@dataclass(frozen=True)
class IdentityCheck:
    """Numerical evidence for det(Delta) = factor(varpi) det(M) (Eqs. (12), (16), (18)).

    Attributes
    ----------
    n_points : int
        Random controller states and gaits tried.
    max_rel_error_det : float
        max |det(Delta) - k det(M)| / |det(Delta)|.
    max_rel_error_matrix : float
        max ||Delta - P M Q||_max / ||Delta||_max (the factorisation itself).
    max_coefficient_difference : float
        Largest difference between the normalised expansions of det(Delta) (at a fixed
        varpi) and of det(M): both normalise to the same Condition (17).
    factor_expression : str
        The factor in words.
    """

    n_points: int
    max_rel_error_det: float
    max_rel_error_matrix: float
    max_coefficient_difference: float
    factor_expression: str = "16*Kf*|varpi1*varpi2*varpi3*varpi4|/(Ixx*Iyy*Izz*m)"

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "factor": self.factor_expression,
            "n_points": self.n_points,
            "max_rel_error_det": self.max_rel_error_det,
            "max_rel_error_matrix": self.max_rel_error_matrix,
            "max_coefficient_difference": self.max_coefficient_difference,
        }


def identity_check(vehicle: Vehicle = Vehicle(), n_points: int = 50, seed: int = 1) -> IdentityCheck:
    """Check Delta = P M Q and det(Delta) = k(varpi) det(M) at random points.

    The controller states are random in every entry (position, velocity, body rates
    too), attitudes in (-1.2, 1.2) rad, gaits in (-pi, pi), propeller speeds of random
    sign and magnitude in (50, 800) rad/s.

    Parameters
    ----------
    vehicle : Vehicle
    n_points : int
    seed : int

    Returns
    -------
    IdentityCheck
    """
    cond = build_conditions(vehicle)
    law = build_feedback(vehicle)
    rng = np.random.default_rng(seed)
    P = np.asarray(cond.row_scaling()["P"])
    err_det = err_mat = 0.0
    for _ in range(n_points):
        x = rng.normal(size=N_CTRL)
        x[0:2] = rng.uniform(-1.2, 1.2, 2)
        x[12:16] = rng.choice([-1.0, 1.0], 4) * rng.uniform(50.0, 800.0, 4)
        alpha = rng.uniform(-math.pi, math.pi, 4)
        delta = np.asarray(law.decoupling(x, alpha)[0])
        M = np.asarray(cond.reduced(alpha, x[0], x[1]))
        Q = np.asarray(cond.column_scaling(x[12:16]))
        err_mat = max(err_mat, float(np.max(np.abs(delta - P @ M @ Q)) / np.max(np.abs(delta))))
        d = float(np.linalg.det(delta))
        k = float(cond.factor(x[12:16]))
        err_det = max(err_det, abs(d - k * float(np.linalg.det(M))) / abs(d))
    # Expansion of det(Delta) itself at the paper's start speeds (|varpi| = 300).
    xs = ca.SX.sym("angles", 6)
    x_c = ca.vertcat(xs[4], xs[5], ca.DM.zeros(10), ca.DM([-300.0, 300.0, -300.0, 300.0]))
    fn = ca.Function("det_delta_angles", [xs], [cond.det_delta(x_c, xs[0:4])])
    exp_delta = expand(_mapped(fn), 6).normalised(*NORMALISATION_17)
    exp_m = condition_17(vehicle)
    diff = max(abs(exp_delta.coefficient(t.monomial) - t.coefficient) for t in exp_m.terms)
    diff = max(diff, max(abs(exp_m.coefficient(t.monomial) - t.coefficient) for t in exp_delta.terms))
    return IdentityCheck(n_points, err_det, err_mat, diff)


# ----------------------------------------------------------------------------- meanings
def coefficient_meanings(vehicle: Vehicle = Vehicle(), hover: bool = False) -> dict[str, str]:
    """Symbolic meaning of every normalised coefficient in terms of L, Kf, Km.

    Rows 1-3 of M are linear in (a, b) = (L Kf, Km), the last row free of them, so each
    coefficient of det(M) is a homogeneous cubic k0 a^3 + k1 a^2 b + k2 a b^2 + k3 b^3.
    The integers k are recovered by expanding det(M) for four vehicles that differ only
    in Km and solving the 4x4 Vandermonde system; with rho = L Kf / Km and the
    normaliser n a^2 b the normalised coefficient is sum_j (k_j / n) rho^(1 - j).

    Parameters
    ----------
    vehicle : Vehicle
    hover : bool
        Condition (19) instead of Condition (17).

    Returns
    -------
    dict
        Monomial -> expression in ``rho = L*Kf/Km`` (e.g. ``rho - 2/rho``), and the key
        ``"_normaliser"`` -> the raw normalising coefficient (e.g. ``2*(L*Kf)^2*Km``).

    Raises
    ------
    RuntimeError
        If a fitted k is not an integer (the cubic structure fails).
    """
    scales = np.array([0.5, 1.0, 2.0, 4.0])
    a, b = vehicle.L * vehicle.Kf, vehicle.Km
    fn = condition_19 if hover else condition_17
    exps = [fn(Vehicle(vehicle.m, vehicle.L, vehicle.g, vehicle.inertia, vehicle.Kf, b * t), False)
            for t in scales]  # fmt: skip
    monomials = sorted({t.monomial for e in exps for t in e.terms},
                       key=lambda m: _sort_key(parse_monomial(m)))  # fmt: skip
    vander = np.array([[a ** (3 - j) * (b * t) ** j for j in range(4)] for t in scales])
    ints: dict[str, np.ndarray] = {}
    for mono in monomials:
        vals = np.array([e.coefficient(mono) for e in exps])
        k = np.linalg.solve(vander, vals)
        kr = np.round(k)
        if np.max(np.abs(k - kr)) > 1e-6 * max(1.0, float(np.max(np.abs(k)))):
            raise RuntimeError(f"coefficient of {mono} is not an integer cubic in (L Kf, Km): {k}")
        ints[mono] = kr.astype(int)
    norm_mono = (NORMALISATION_19 if hover else NORMALISATION_17)[0]
    norm_val = (NORMALISATION_19 if hover else NORMALISATION_17)[1]
    kn = ints[norm_mono]
    if np.count_nonzero(kn) != 1:
        raise RuntimeError(f"normalising coefficient {kn} is not a single power product")
    jn = int(np.flatnonzero(kn)[0])
    n = kn[jn] / norm_val
    out = {"_normaliser": _cubic_text(kn), "_divided_by": _cubic_text(kn / norm_val)}
    for mono, k in ints.items():
        out[mono] = _rho_text({1 - j + (jn - 1): k[j] / n for j in range(4) if k[j]})
    return out


def _cubic_text(k: np.ndarray) -> str:
    names = ("(L*Kf)^3", "(L*Kf)^2*Km", "(L*Kf)*Km^2", "Km^3")
    parts = [f"{c:g}*{names[j]}" for j, c in enumerate(k) if c]
    return " + ".join(parts).replace("+ -", "- ")


def _rho_text(powers: dict[int, float]) -> str:
    parts = []
    for p in sorted(powers, reverse=True):
        c = powers[p]
        mag = abs(c)
        cs = "" if mag == 1 and p != 0 else f"{mag:g}"
        if p == 0:
            body = f"{mag:g}"
        elif p > 0:
            body = (cs + "*" if cs else "") + ("rho" if p == 1 else f"rho^{p}")
        else:
            body = f"{mag:g}/" + ("rho" if p == -1 else f"rho^{-p}")
        parts.append(("-" if c < 0 else "+") + " " + body)
    text = " ".join(parts)
    return text[2:] if text.startswith("+ ") else "-" + text[2:]


# ----------------------------------------------------------------------------- the print
@dataclass(frozen=True)
class PrintedTerm:
    """One term of a printed condition, as typed from the paper.

    Attributes
    ----------
    monomial : str
        Canonical monomial string (factor order of :data:`ANGLES`).
    coefficient : float
        Signed coefficient.
    text : str
        The coefficient as printed (e.g. ``"0.9716"``), for its rounding.
    printed_order : str
        The factors in the order of the print.
    """

    monomial: str
    coefficient: float
    text: str
    printed_order: str

    @property
    def tolerance(self) -> float:
        """Half a unit of the last printed digit (plus a hair for binary rounding)."""
        digits = self.text.split(".")[1] if "." in self.text else ""
        return 0.5 * 10.0 ** (-len(digits)) * (1.0 + 1e-9)


@dataclass(frozen=True)
class PrintedCondition:
    """A printed condition (Eq. (17) or (19)) expanded into signed terms.

    Attributes
    ----------
    equation : str
        ``"17"`` or ``"19"``.
    terms : tuple of PrintedTerm
    duplicates : tuple of str
        Monomials printed more than once.
    source : str
    """

    equation: str
    terms: tuple[PrintedTerm, ...]
    duplicates: tuple[str, ...] = ()
    source: str = ""


def _canonical(text: str) -> str:
    return monomial_name(parse_monomial(text))


def _printed_from_dict(equation: str, data: dict) -> PrintedCondition:
    terms: list[PrintedTerm] = []
    seen: set[str] = set()
    dups: list[str] = []
    for gi, group in enumerate(data["groups"]):
        ctext = str(group["coefficient"]).strip()
        try:
            coeff = float(ctext)
        except ValueError:
            raise ParameterError(f"eq{equation}.groups[{gi}].coefficient", ctext, "a number") from None
        for mono in group["terms"]:
            m = str(mono).strip()
            sign = -1.0 if m.startswith("-") else 1.0
            body = m.lstrip("+-").strip()
            canon = _canonical(body)
            if canon in seen:
                dups.append(canon)
                continue
            seen.add(canon)
            mag = ctext.lstrip("+-")
            terms.append(PrintedTerm(canon, sign * coeff, mag, body))
    return PrintedCondition(equation, tuple(terms), tuple(dups), str(data.get("source", "")))


def load_printed(path: str | Path | None = None) -> dict[str, PrintedCondition]:
    """Load the transcription of Eqs. (17) and (19).

    Parameters
    ----------
    path : str or Path, optional
        A JSON file of the format of ``tiltcas/data/printed_conditions.json``
        (default: that file).

    Returns
    -------
    dict
        ``{"17": PrintedCondition, "19": PrintedCondition}``.

    Raises
    ------
    ParameterError
        If the file is missing, not JSON, or a term is malformed.
    """
    try:
        if path is None:
            text = (Path(__file__).parent / "data" / "printed_conditions.json").read_text()
        else:
            text = Path(path).read_text()
        raw = json.loads(text)
    except (OSError, json.JSONDecodeError) as exc:
        raise ParameterError("printed conditions file", str(path), f"a readable JSON file ({exc})") from None
    out = {}
    for eq in ("17", "19"):
        key = f"eq{eq}"
        if key not in raw or "groups" not in raw[key]:
            raise ParameterError("printed conditions file", str(path), f"an object with {key}.groups")
        out[eq] = _printed_from_dict(eq, raw[key])
    return out


@dataclass(frozen=True)
class Discrepancy:
    """One printed term that differs from the derivation.

    Attributes
    ----------
    kind : str
        ``coefficient`` (same monomial, coefficient off by more than the print's
        rounding), ``sign`` (coefficient of the opposite sign), ``wrong_factor`` (one
        factor replaced by another), ``missing_factor`` (the print lacks a factor),
        ``extra_factor`` (the print has a factor too many), ``missing_term`` (a derived
        term absent from the print), ``extra_term`` (a printed term the derivation does
        not have), ``duplicate_term`` (a monomial printed twice).
    printed : Term or None
    derived : Term or None
    """

    kind: str
    printed: Term | None
    derived: Term | None

    def to_dict(self) -> dict:
        """``{"printed": {...} | None, "derived": {...} | None, "kind": ...}``."""
        return {
            "printed": None if self.printed is None else self.printed.to_dict(),
            "derived": None if self.derived is None else self.derived.to_dict(),
            "kind": self.kind,
        }

    def describe(self) -> str:
        """One line for humans."""
        p = "-" if self.printed is None else f"{self.printed.coefficient:+.4g} * {self.printed.monomial}"
        d = "-" if self.derived is None else f"{self.derived.coefficient:+.4g} * {self.derived.monomial}"
        return f"{self.kind}: printed {p}; derived {d}"


def _relation(printed: str, derived: str) -> str | None:
    p, d = set(printed.split("*")), set(derived.split("*"))
    if p < d and len(d) == len(p) + 1:
        return "missing_factor"
    if d < p and len(p) == len(d) + 1:
        return "extra_factor"
    if len(p) == len(d) and len(p ^ d) == 2:
        return "wrong_factor"
    return None


def compare(printed: PrintedCondition, derived: Expansion) -> list[Discrepancy]:
    """Term-by-term comparison of a printed condition with the derived expansion.

    A printed term agrees if the derivation has the same monomial with a coefficient
    within half a unit of the last printed digit. Unmatched printed terms are paired
    with unmatched derived terms of the same coefficient whose monomial differs by one
    factor (wrong, missing or extra); what remains is an extra or a missing term.

    Parameters
    ----------
    printed : PrintedCondition
        The transcription (see :func:`load_printed`).
    derived : Expansion
        The normalised derived expansion (:func:`condition_17` or :func:`condition_19`).

    Returns
    -------
    list of Discrepancy
        Empty if the print agrees term by term.
    """
    d_terms = {t.monomial: t for t in derived.terms}
    used: set[str] = set()
    out: list[Discrepancy] = [
        Discrepancy("duplicate_term", Term(m, float("nan")), None) for m in printed.duplicates
    ]
    left: list[PrintedTerm] = []
    for p in printed.terms:
        d = d_terms.get(p.monomial)
        if d is None:
            left.append(p)
            continue
        used.add(p.monomial)
        if abs(p.coefficient - d.coefficient) <= p.tolerance:
            continue
        kind = "sign" if abs(p.coefficient + d.coefficient) <= p.tolerance else "coefficient"
        out.append(Discrepancy(kind, Term(p.monomial, p.coefficient), d))
    free = [d for m, d in d_terms.items() if m not in used]
    for p in left:
        best = None
        for d in free:
            rel = _relation(p.monomial, d.monomial)
            if rel is not None and abs(p.coefficient - d.coefficient) <= p.tolerance:
                best = (rel, d)
                break
        if best is None:
            out.append(Discrepancy("extra_term", Term(p.monomial, p.coefficient), None))
        else:
            free.remove(best[1])
            out.append(Discrepancy(best[0], Term(p.monomial, p.coefficient), best[1]))
    out += [Discrepancy("missing_term", None, d) for d in free]
    return out


def printed_expansion(printed: PrintedCondition) -> Expansion:
    """The printed condition as an :class:`Expansion` (to evaluate it)."""
    n = 6 if printed.equation == "17" else 4
    d = {parse_monomial(t.monomial)[:n]: t.coefficient for t in printed.terms}
    return _from_dict(d, n, 0.0, 1.0)


def check_attitude(phi: float, theta: float) -> tuple[float, float]:
    """Validate roll and pitch: finite and inside (-pi/2, pi/2).

    Raises
    ------
    ParameterError
        If either is outside the open interval or not finite.
    """
    out = []
    for name, v in (("phi", phi), ("theta", theta)):
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ParameterError(name, v, "a finite angle in (-pi/2, pi/2) rad") from None
        if not math.isfinite(x) or abs(x) >= math.pi / 2:
            raise ParameterError(name, v, "a finite angle in (-pi/2, pi/2) rad")
        out.append(x)
    return out[0], out[1]


@dataclass(frozen=True)
class ConditionReport:
    """Derived condition, its comparison with the print, and the evidence.

    Attributes
    ----------
    equation : str
    derived : Expansion
    printed : PrintedCondition
    discrepancies : list of Discrepancy
    meanings : dict
    """

    equation: str
    derived: Expansion
    printed: PrintedCondition
    discrepancies: list[Discrepancy] = field(default_factory=list)
    meanings: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The contract of ``tiltcas conditions --json``."""
        norm = NORMALISATION_19 if self.equation == "19" else NORMALISATION_17
        return {
            "equation": self.equation,
            "normalisation": {"monomial": norm[0], "coefficient": norm[1],
                              "raw_coefficient": self.meanings.get("_normaliser", ""),
                              "divided_by": self.derived.scale,
                              "divided_by_symbolic": self.meanings.get("_divided_by", "")},
            "terms": self.derived.to_dicts(),
            "meanings": {k: v for k, v in self.meanings.items() if not k.startswith("_")},
            "discrepancies": [d.to_dict() for d in self.discrepancies],
            "n_printed_terms": len(self.printed.terms),
            "expansion_residual": self.derived.residual,
        }  # fmt: skip


def report(hover: bool = False, vehicle: Vehicle = Vehicle(), printed_path: str | Path | None = None,
           meanings: bool = True) -> ConditionReport:  # fmt: skip
    """Derive Condition (17) (or (19)), compare it with the print.

    Parameters
    ----------
    hover : bool
        Condition (19) instead of (17).
    vehicle : Vehicle
    printed_path : str or Path, optional
        Another transcription file (default: the packaged one).
    meanings : bool
        Also derive the symbolic meaning of each coefficient.

    Returns
    -------
    ConditionReport
    """
    eq = "19" if hover else "17"
    derived = condition_19(vehicle) if hover else condition_17(vehicle)
    printed = load_printed(printed_path)[eq]
    mean = coefficient_meanings(vehicle, hover) if meanings else {}
    return ConditionReport(eq, derived, printed, compare(printed, derived), mean)
