"""Invertibility conditions of the decoupling matrix, Eqs. (16)-(21), derived by CasADi.

Nothing of Eqs. (17) or (19) is transcribed here: the determinants are CasADi
expressions built from :mod:`tiltcas.model.dynamics` and :mod:`tiltcas.model.feedback`, and their
monomial expansions are extracted from those expressions by evaluation
(:mod:`tiltcas.conditions.expansion`). The printed conditions
(``tiltcas/conditions/data/printed_conditions.json``) are only *compared* with them, in
:mod:`tiltcas.conditions.printed`.

The reduction of Eq. (16). Along the controller model the decoupling matrix of
Eq. (12) factors as

    Delta = P * M(alpha, phi, theta) * Q,
    P = diag(1/Ixx, 1/Iyy, 1/Izz, Kf/m),  Q = diag(2|varpi_1|, ..., 2|varpi_4|),

where M is the matrix of Eq. (18): the rows of tau(alpha) (Eq. (5)) over the row
[0 0 1] W_R F(alpha) / Kf (Eq. (3), whose entries all carry Kf). Hence

    det(Delta) = 16 Kf |varpi_1 varpi_2 varpi_3 varpi_4| / (Ixx Iyy Izz m) * det(M),

so Delta is invertible if and only if det(M) != 0 (Condition (17)) *and* no propeller
speed is zero (the premise of Eq. (11)).

The expansion. det(M) is a trigonometric polynomial of degree at most one in each of
the six angles (alpha1..alpha4, phi, theta); :func:`tiltcas.conditions.expansion.expand` recovers
every coefficient exactly from its values on the grid {0, pi/2, pi}^6 and checks the
form at random points. :func:`coefficient_meanings` expresses each normalised
coefficient in rho = L Kf / Km.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from tiltcas.conditions.expansion import Expansion, expand, parse_monomial, term_order
from tiltcas.errors import ParameterError
from tiltcas.model.dynamics import N_CTRL, rotation_zyx, thrust_matrix, torque_matrix
from tiltcas.model.feedback import build_feedback
from tiltcas.model.params import Vehicle

__all__ = [
    "NORMALISATION_17",
    "NORMALISATION_19",
    "Conditions",
    "build_conditions",
    "reduced_matrix",
    "identity_check",
    "IdentityCheck",
    "condition_17",
    "condition_19",
    "coefficient_meanings",
    "check_attitude",
    "SYMMETRIES",
    "SymmetryCheck",
    "symmetry_check",
]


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
    column_scaling = ca.Function(
        "delta_column_scaling", [varpi], [ca.diag(2 * ca.fabs(varpi))], ["varpi"], ["Q"]
    )
    return Conditions(
        vehicle, reduced, det_reduced, det_hover, det_delta, factor, row_scaling, column_scaling
    )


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


# ----------------------------------------------------------------------------- symmetries
#: Mirror maps of the angles (alpha1..4, phi, theta) under which det(M) of Eq. (18)
#: is unchanged: (name, permutation, negated angles). Exchanging the tilts of rotors 1
#: and 3 is the mirror image of the vehicle that also reverses the roll; rotors 2 and 4
#: and the pitch likewise. At zero attitude (Condition (19)) both are pure exchanges.
SYMMETRIES: tuple[tuple[str, tuple[int, ...], tuple[int, ...]], ...] = (
    ("alpha1 <-> alpha3, phi -> -phi", (2, 1, 0, 3, 4, 5), (4,)),
    ("alpha2 <-> alpha4, theta -> -theta", (0, 3, 2, 1, 4, 5), (5,)),
)


@dataclass(frozen=True)
class SymmetryCheck:
    """How exactly one mirror map of :data:`SYMMETRIES` leaves the conditions unchanged.

    Attributes
    ----------
    name : str
        The map.
    difference_17, difference_19 : float
        Largest coefficient difference of the normalised expansions of Condition (17)
        (the map on all six angles) and Condition (19) (its tilt part), relative to
        the largest coefficient: round-off when the map is a symmetry.
    holds : bool
        Both differences are within the tolerance of :func:`symmetry_check`.
    """

    name: str
    difference_17: float
    difference_19: float
    holds: bool


def symmetry_check(vehicle: Vehicle = Vehicle(), tol: float = 1e-10) -> list[SymmetryCheck]:
    """Test the mirror maps of :data:`SYMMETRIES` on the derived Conditions (17) and (19).

    A consequence for Figs. 2-13: every surface of Condition (19) over (alpha2, alpha4)
    is symmetric about the diagonal alpha2 = alpha4, and the cases (alpha1, alpha3) and
    (alpha3, alpha1) have the same surface.

    Parameters
    ----------
    vehicle : Vehicle
    tol : float
        Largest relative coefficient difference counted as equal.

    Returns
    -------
    list of SymmetryCheck
    """
    e17, e19 = condition_17(vehicle), condition_19(vehicle)
    out = []
    for name, perm, negate in SYMMETRIES:
        d17 = e17.substituted(perm, negate).difference(e17)
        d19 = e19.substituted(perm[:4]).difference(e19)
        out.append(SymmetryCheck(name, d17, d19, d17 <= tol and d19 <= tol))
    return out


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
    exps = [
        fn(Vehicle(vehicle.m, vehicle.L, vehicle.g, vehicle.inertia, vehicle.Kf, b * t), False)
        for t in scales
    ]
    monomials = sorted(
        {t.monomial for e in exps for t in e.terms}, key=lambda m: term_order(parse_monomial(m))
    )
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


# ----------------------------------------------------------------------------- attitudes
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
