"""Hover trim of a gait: propeller speeds that hold the attitude and the altitude.

At a given attitude (phi, theta) with zero body rates, Eqs. (1) and (4) give zero
angular acceleration and zero vertical acceleration if and only if

    tau(alpha) w = 0,    [0 0 1] W_R F(alpha) w = m g,

four linear equations in w = varpi |varpi| whose matrix is the matrix of Eq. (18)
with its last row scaled by Kf. The trim exists (and is unique) exactly where
Condition (17) holds; varpi_i = sign(w_i) sqrt(|w_i|). It is *feasible* if the signs
follow the pattern the paper requires (varpi_1,3 < 0, varpi_2,4 > 0, Eq. (1)); the
margin is min_i s_i varpi_i (s = :data:`tiltcas.model.params.REQUIRED_SIGNS`), in rad/s:
positive if feasible, the distance of the worst propeller from a sign change.
The horizontal force of a tilted gait is not held: it is reported.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tiltcas.conditions.derived import build_conditions, check_attitude
from tiltcas.conditions.families import Case
from tiltcas.errors import ParameterError, SingularGaitError
from tiltcas.model.dynamics import build_model, plant_state
from tiltcas.model.params import REQUIRED_SIGNS, Vehicle, as_gait

__all__ = [
    "Trim",
    "hover_trim",
    "trim_state",
    "TrimBatch",
    "hover_trims",
    "hover_trim_feasible",
    "TrimRegion",
    "trim_region",
    "SINGULAR_RTOL",
]

#: A trim matrix whose |det| / prod(row norms) (Hadamard ratio, in [0, 1]) is below this
#: is treated as singular: the gait lies on a singular curve of Condition (17).
SINGULAR_RTOL = 1e-12


@dataclass(frozen=True)
class Trim:
    """Hover trim of one gait at one attitude.

    Attributes
    ----------
    gait : tuple of 4 float
        Tilt angles, rad.
    attitude : tuple of 2 float
        (phi, theta), rad.
    varpi : ndarray (4,)
        Propeller speeds, rad/s.
    w : ndarray (4,)
        varpi |varpi|, rad^2/s^2.
    feasible : bool
        Signs follow varpi_1,3 < 0, varpi_2,4 > 0.
    margin : float
        min_i s_i varpi_i, rad/s (> 0 iff feasible).
    signs_ok : tuple of 4 bool
        Per propeller.
    hadamard : float
        |det| / prod(row norms) of the trim matrix (1: orthogonal rows, 0: singular).
    residual : float
        Largest |acceleration| of the held quantities (p', q', r', vZ') with these
        speeds, from the model itself (rad/s^2, m/s^2).
    horizontal_acceleration : ndarray (2,)
        (vX', vY') at the trim, m/s^2 (not held).
    """

    gait: tuple[float, float, float, float]
    attitude: tuple[float, float]
    varpi: np.ndarray
    w: np.ndarray
    feasible: bool
    margin: float
    signs_ok: tuple[bool, bool, bool, bool]
    hadamard: float
    residual: float
    horizontal_acceleration: np.ndarray

    def to_dict(self) -> dict:
        """The contract of ``tiltcas trim --json``: ``varpi``, ``feasible``, ``margin`` and more."""
        return {
            "gait": list(self.gait),
            "attitude": list(self.attitude),
            "varpi": [float(v) for v in self.varpi],
            "feasible": bool(self.feasible),
            "margin": float(self.margin),
            "required_signs": list(REQUIRED_SIGNS),
            "signs_ok": [bool(s) for s in self.signs_ok],
            "w": [float(v) for v in self.w],
            "hadamard_ratio": float(self.hadamard),
            "residual": float(self.residual),
            "horizontal_acceleration": [float(v) for v in self.horizontal_acceleration],
        }


def _trim_matrix(gait: Sequence[float], phi: float, theta: float, vehicle: Vehicle) -> np.ndarray:
    M = np.asarray(build_conditions(vehicle).reduced(gait, phi, theta), dtype=float)
    M[3, :] *= vehicle.Kf
    return M


def _hadamard(M: np.ndarray) -> np.ndarray:
    """|det M| / prod of row norms, batched over leading axes."""
    norms = np.prod(np.linalg.norm(M, axis=-1), axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norms > 0, np.abs(np.linalg.det(M)) / np.where(norms > 0, norms, 1.0), 0.0)


def _attitude(attitude: Sequence[float]) -> tuple[float, float]:
    """(phi, theta) of a trim's attitude, checked in (-pi/2, pi/2) rad."""
    try:
        att = tuple(attitude)
    except TypeError:
        raise ParameterError("attitude", attitude, "(phi, theta) in (-pi/2, pi/2) rad") from None
    if len(att) != 2:
        raise ParameterError("attitude", attitude, "two angles (phi, theta) in (-pi/2, pi/2) rad")
    return check_attitude(*att)


def hover_trim(
    gait: Sequence[float], attitude: Sequence[float] = (0.0, 0.0), vehicle: Vehicle = Vehicle()
) -> Trim:
    """Propeller speeds that hold zero angular and vertical acceleration.

    Parameters
    ----------
    gait : sequence of 4 float
        Tilt angles, rad.
    attitude : (phi, theta)
        Roll and pitch, rad, in (-pi/2, pi/2) (yaw does not matter).
    vehicle : Vehicle

    Returns
    -------
    Trim

    Raises
    ------
    ParameterError
        Bad gait (length, non-finite) or attitude outside (-pi/2, pi/2).
    SingularGaitError
        If the gait violates Condition (17) at this attitude (no trim, or not unique).
    """
    g = as_gait(gait)
    phi, theta = _attitude(attitude)
    M = _trim_matrix(g, phi, theta, vehicle)
    had = float(_hadamard(M))
    if had < SINGULAR_RTOL:
        raise SingularGaitError(
            f"gait {g} violates Condition (17) at phi = {phi:g}, theta = {theta:g} "
            f"(Hadamard ratio of the trim matrix {had:.2e} < {SINGULAR_RTOL:g}): no unique hover trim"
        )
    b = np.array([0.0, 0.0, 0.0, vehicle.m * vehicle.g])
    w = np.linalg.solve(M, b)
    varpi = np.sign(w) * np.sqrt(np.abs(w))
    s = np.array(REQUIRED_SIGNS, dtype=float)
    margin = float(np.min(s * varpi))
    ok = tuple(bool(x) for x in (s * varpi > 0))
    x = plant_state(tuple(varpi), attitude=(phi, theta, 0.0))
    xdot = np.asarray(build_model(vehicle).plant(x, np.zeros(4), g)).ravel()
    residual = float(np.max(np.abs(xdot[[5, 15, 16, 17]])))
    return Trim(g, (phi, theta), varpi, w, margin > 0, margin, ok, had, residual, xdot[3:5].copy())  # type: ignore[arg-type]


def trim_state(gait: Sequence[float], vehicle: Vehicle = Vehicle()) -> np.ndarray:
    """Plant state at the level hover trim: the ``trim`` start of the simulator.

    Zero attitude, rates, position and velocity; propeller speeds of :func:`hover_trim`.

    Raises
    ------
    SingularGaitError
        If the gait violates Condition (19).
    ParameterError
        If the trim does not follow the required sign pattern (no feasible trim).
    """
    t = hover_trim(gait, (0.0, 0.0), vehicle)
    if not t.feasible:
        raise infeasible_trim_error(t.gait, t.varpi, t.margin)
    return np.array(plant_state(tuple(t.varpi)))


def infeasible_trim_error(gait: tuple, varpi: Sequence[float], margin: float) -> ParameterError:
    """The error of :func:`trim_state` for a gait whose level trim breaks the sign pattern.

    Parameters
    ----------
    gait : tuple of 4 float
        The checked gait (:func:`~tiltcas.model.params.as_gait`).
    varpi : sequence of 4 float
        Its trim speeds, rad/s.
    margin : float
        min_i s_i varpi_i, rad/s (<= 0).
    """
    return ParameterError(
        "start",
        "trim",
        f"a gait with a feasible hover trim: gait {gait} needs varpi = "
        f"({', '.join(f'{v:.1f}' for v in varpi)}) rad/s, which breaks the sign pattern "
        f"{REQUIRED_SIGNS} (margin {margin:.1f} rad/s)",
    )


@dataclass(frozen=True)
class TrimBatch:
    """Hover trims of P gaits at one attitude (:func:`hover_trims`).

    Attributes
    ----------
    gaits : ndarray (P, 4)
        Tilt angles, rad.
    attitude : tuple of 2 float
        (phi, theta), rad.
    varpi : ndarray (P, 4)
        Propeller speeds, rad/s; ``nan`` where ``singular``.
    margin : ndarray (P,)
        min_i s_i varpi_i, rad/s; ``nan`` where ``singular``.
    singular : ndarray (P,) of bool
        Hadamard ratio of the trim matrix below :data:`SINGULAR_RTOL`: :func:`hover_trim`
        raises :class:`~tiltcas.errors.SingularGaitError` there.
    hadamard : ndarray (P,)
        |det| / prod(row norms) of each trim matrix.
    """

    gaits: np.ndarray
    attitude: tuple[float, float]
    varpi: np.ndarray
    margin: np.ndarray
    singular: np.ndarray
    hadamard: np.ndarray

    @property
    def feasible(self) -> np.ndarray:
        """(P,) bool: :attr:`Trim.feasible` of each gait (False where singular)."""
        with np.errstate(invalid="ignore"):
            return ~self.singular & (self.margin > 0)

    def within(self, speed_limits: Sequence[float] | None) -> np.ndarray:
        """(P,) bool: feasible and every |varpi_i| strictly inside (lo, hi) rad/s (None: no bound)."""
        ok = self.feasible
        if speed_limits is None:
            return ok
        lo, hi = _speed_limits(speed_limits)
        mag = np.abs(self.varpi)
        with np.errstate(invalid="ignore"):
            return ok & np.all((mag > lo) & (mag < hi), axis=1)


def _speed_limits(speed_limits: Sequence[float]) -> tuple[float, float]:
    what = "(lo, hi) with 0 <= lo < hi, rad/s, or None"
    try:
        lo, hi = (float(v) for v in speed_limits)
    except (TypeError, ValueError):
        raise ParameterError("speed_limits", speed_limits, what) from None
    if math.isnan(lo) or math.isnan(hi) or not 0 <= lo < hi:
        raise ParameterError("speed_limits", speed_limits, what)
    return lo, hi


def _as_gaits(gaits: object) -> np.ndarray:
    try:
        G = np.array(gaits, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError("gaits", gaits, "an array of P gaits (P, 4), rad") from None
    if G.ndim == 1 and G.size == 0:
        G = G.reshape(0, 4)
    if G.ndim != 2 or G.shape[1] != 4:
        raise ParameterError("gaits", f"an array of shape {G.shape}", "an array of P gaits (P, 4), rad")
    bad = np.flatnonzero(~np.all(np.isfinite(G), axis=1))
    if bad.size:
        raise ParameterError(f"gaits[{bad[0]}]", tuple(G[bad[0]]), "four finite angles, rad")
    return G


def hover_trims(
    gaits: object, attitude: Sequence[float] = (0.0, 0.0), vehicle: Vehicle = Vehicle()
) -> TrimBatch:
    """:func:`hover_trim` of P gaits at once, vectorised: the speeds, margins and singular points.

    The same trim matrix (the CasADi function of :func:`tiltcas.conditions.derived.build_conditions`,
    mapped over the gaits, last row scaled by Kf), the same singularity test (Hadamard ratio
    < :data:`SINGULAR_RTOL`) and one batched :func:`numpy.linalg.solve`: the speeds equal
    :func:`hover_trim`'s gait by gait, and where :func:`hover_trim` raises
    :class:`~tiltcas.errors.SingularGaitError` the batch marks the gait ``singular``. The
    residual and the horizontal acceleration of :class:`Trim` are not computed.

    Parameters
    ----------
    gaits : array (P, 4)
        Tilt angles, rad (finite).
    attitude : (phi, theta)
        Roll and pitch, rad, in (-pi/2, pi/2).
    vehicle : Vehicle

    Returns
    -------
    TrimBatch

    Raises
    ------
    ParameterError
        Gaits not of shape (P, 4) or not finite (the first bad one is named), or a bad attitude.
    """
    G = _as_gaits(gaits)
    phi, theta = _attitude(attitude)
    P = len(G)
    varpi = np.full((P, 4), np.nan)
    margin = np.full(P, np.nan)
    if P == 0:
        return TrimBatch(G, (phi, theta), varpi, margin, np.zeros(0, dtype=bool), np.zeros(0))
    fn = build_conditions(vehicle).reduced.map(P)
    Ms = np.asarray(fn(G.T, phi, theta), dtype=float).reshape(4, P, 4).transpose(1, 0, 2).copy()
    Ms[:, 3, :] *= vehicle.Kf
    had = _hadamard(Ms)
    sing = had < SINGULAR_RTOL
    ok = ~sing
    if np.any(ok):
        b = np.array([0.0, 0.0, 0.0, vehicle.m * vehicle.g])
        w = np.linalg.solve(Ms[ok], np.broadcast_to(b, (int(ok.sum()), 4))[..., None])[..., 0]
        varpi[ok] = np.sign(w) * np.sqrt(np.abs(w))
        margin[ok] = np.min(np.array(REQUIRED_SIGNS, dtype=float) * varpi[ok], axis=1)
    return TrimBatch(G, (phi, theta), varpi, margin, sing, had)


def hover_trim_feasible(
    gaits: object,
    attitude: Sequence[float] = (0.0, 0.0),
    vehicle: Vehicle = Vehicle(),
    speed_limits: Sequence[float] | None = None,
) -> np.ndarray:
    """(P,) bool: whether each gait has a feasible hover trim, vectorised.

    Feasible as :attr:`Trim.feasible` (the trim exists and follows the required sign
    pattern; False where :func:`hover_trim` raises SingularGaitError), and, with
    ``speed_limits = (lo, hi)``, every |varpi_i| strictly inside (lo, hi) rad/s (the motor
    speed bounds of :class:`tiltcas.flight.vehicles.ActuatorLimits`). About 8 us per gait in
    a batch of 30,000 (the CasADi functions of a new vehicle built once included), against
    0.9 ms per call of :func:`hover_trim`, which also computes the residual.

    Parameters
    ----------
    gaits : array (P, 4)
    attitude : (phi, theta)
    vehicle : Vehicle
    speed_limits : (lo, hi), optional

    Returns
    -------
    ndarray (P,) of bool
    """
    if speed_limits is not None:
        _speed_limits(speed_limits)  # bad input is refused before the trims
    return hover_trims(gaits, attitude, vehicle).within(speed_limits)


@dataclass(frozen=True)
class TrimRegion:
    """Trim feasibility over (alpha2, alpha4) for one case of Section 5.1.

    Attributes
    ----------
    alpha2, alpha4 : ndarray (n,)
        Grid axes, rad.
    margin : ndarray (n, n)
        margin[i, j] at (alpha2[j], alpha4[i]), rad/s; ``nan`` exactly where
        ``singular`` is True (no trim there).
    singular : ndarray (n, n) of bool
        Grid points on a singular curve (Hadamard ratio < :data:`SINGULAR_RTOL`).
    varpi : ndarray (n, n, 4)
        Trim speeds, rad/s (``nan`` where singular).
    label : str
    """

    alpha2: np.ndarray
    alpha4: np.ndarray
    margin: np.ndarray
    singular: np.ndarray
    varpi: np.ndarray
    label: str = ""

    @property
    def feasible(self) -> np.ndarray:
        """Boolean grid: a feasible trim exists."""
        with np.errstate(invalid="ignore"):
            return np.where(self.singular, False, self.margin > 0)

    @property
    def feasible_fraction(self) -> float:
        """Share of the grid points with a feasible trim."""
        return float(np.mean(self.feasible))


def trim_region(
    case: Case,
    n: int = 121,
    window: tuple[float, float] = (-math.pi / 2, math.pi / 2),
    attitude: tuple[float, float] = (0.0, 0.0),
    vehicle: Vehicle = Vehicle(),
) -> TrimRegion:
    """Hover trim on an n x n grid over (alpha2, alpha4) for one case.

    Parameters
    ----------
    case : Case
    n : int
        Points per axis.
    window : (lo, hi)
        Range of both angles, rad.
    attitude : (phi, theta)
    vehicle : Vehicle

    Returns
    -------
    TrimRegion
    """
    if int(n) < 2:
        raise ParameterError("n", n, "an integer >= 2")
    phi, theta = check_attitude(*attitude)
    ax = np.linspace(window[0], window[1], int(n))
    A2, A4 = np.meshgrid(ax, ax)
    N = A2.size
    gaits = np.vstack([np.full(N, case.alpha1), A2.ravel(), np.full(N, case.alpha3), A4.ravel()])
    fn = build_conditions(vehicle).reduced.map(N)
    Ms = np.asarray(fn(gaits, phi, theta)).reshape(4, N, 4).transpose(1, 0, 2).copy()  # (N, 4, 4)
    Ms[:, 3, :] *= vehicle.Kf
    sing = _hadamard(Ms) < SINGULAR_RTOL
    b = np.array([0.0, 0.0, 0.0, vehicle.m * vehicle.g])
    w = np.full((N, 4), np.nan)
    if np.any(~sing):
        w[~sing] = np.linalg.solve(Ms[~sing], np.broadcast_to(b, (int(np.sum(~sing)), 4))[..., None])[..., 0]
    varpi = np.sign(w) * np.sqrt(np.abs(w))
    margin = np.min(np.array(REQUIRED_SIGNS, dtype=float) * varpi, axis=1)
    return TrimRegion(
        ax, ax, margin.reshape(A2.shape), sing.reshape(A2.shape), varpi.reshape(*A2.shape, 4), case.label
    )
