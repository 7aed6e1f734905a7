"""Parameters of the vehicle, the controller, the simulation and the stability criterion.

All numbers that the paper fixes are stated here once, as the defaults of frozen
dataclasses that validate themselves on construction. Nothing else in the package
holds a default for these numbers: the CLI takes its defaults and help texts from
these classes.

References
----------
Z. Shen and T. Tsuchiya, "Gait Analysis for a Tiltrotor: The Dynamic Invertible
Gait", Section 2 (vehicle), Section 3.2 (gains), Section 5.3 (initial condition).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import astuple, dataclass, fields

import numpy as np

from tiltcas.errors import ParameterError

__all__ = [
    "Vehicle",
    "Gains",
    "StabilityCriteria",
    "SimulationConfig",
    "GAIT_1",
    "GAIT_2",
    "PAPER_INITIAL_SPEED",
    "REQUIRED_SIGNS",
    "as_gait",
    "as_vector",
    "check_finite",
    "check_positive",
    "check_vector",
]

#: Gait 1 of Section 6.1, (alpha1, alpha2, alpha3, alpha4) in rad.
GAIT_1: tuple[float, float, float, float] = (-0.1, 0.1, -0.2, 0.1)
#: Gait 2 of Section 6.1, (alpha1, alpha2, alpha3, alpha4) in rad.
GAIT_2: tuple[float, float, float, float] = (-0.15, -0.1, 0.3, -0.1)
#: Magnitude of each initial propeller speed in Section 5.3, rad/s.
PAPER_INITIAL_SPEED: float = 300.0
#: Required sign pattern of the propeller speeds (Eq. (1): varpi_1,3 < 0, varpi_2,4 > 0).
REQUIRED_SIGNS: tuple[int, int, int, int] = (-1, 1, -1, 1)


def check_finite(name: str, value: float) -> float:
    """``value`` as a finite float, or a :class:`ParameterError` naming ``name`` and the value."""
    if isinstance(value, (str, bytes, bool)):
        raise ParameterError(name, value, "a finite real number")
    try:
        x = float(value)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an int beyond float range
        raise ParameterError(name, value, "a finite real number") from None
    if not math.isfinite(x):
        raise ParameterError(name, value, "a finite real number")
    return x


def check_positive(name: str, value: float) -> float:
    """``value`` as a finite float > 0, or a :class:`ParameterError` naming ``name`` and the value."""
    x = check_finite(name, value)
    if x <= 0.0:
        raise ParameterError(name, value, "a finite number > 0")
    return x


def _nonnegative(name: str, value: float) -> float:
    x = check_finite(name, value)
    if x < 0.0:
        raise ParameterError(name, value, "a finite number >= 0")
    return x


def check_vector(name: str, value: Sequence[float], n: int) -> tuple[float, ...]:
    """``value`` as a tuple of ``n`` finite floats (an ordered sequence), or a :class:`ParameterError`."""
    # An ordered sequence only: a string ("1234"), a set or a mapping has no order of
    # entries the caller could have meant.
    if isinstance(value, (str, bytes, set, frozenset, dict)) or hasattr(value, "keys"):
        raise ParameterError(name, value, f"a sequence of {n} finite numbers")
    try:
        items = tuple(value)
    except TypeError:
        raise ParameterError(name, value, f"a sequence of {n} finite numbers") from None
    if len(items) != n:
        raise ParameterError(name, value, f"a sequence of {n} finite numbers")
    # Python floats, all finite: already the answer (a sweep checks every gait of a batch).
    if all(type(v) is float for v in items) and all(map(math.isfinite, items)):
        return items
    return tuple(check_finite(f"{name}[{i}]", v) for i, v in enumerate(items))


def as_vector(value: Sequence[float], n: int, name: str = "value") -> tuple[float, ...]:
    """Validate an ordered sequence of ``n`` finite numbers and return it as a tuple.

    Raises
    ------
    ParameterError
        If ``value`` is not a sequence (a string, set or mapping is not), has another
        length, or holds a non-finite or non-numeric entry.
    """
    return check_vector(name, value, n)


def as_gait(value: Sequence[float], name: str = "gait") -> tuple[float, float, float, float]:
    """Validate a gait (four tilt angles in rad) and return it as a tuple of floats.

    Parameters
    ----------
    value : sequence of float
        The tilt angles (alpha1, alpha2, alpha3, alpha4), rad.
    name : str
        Name used in the error message.

    Returns
    -------
    tuple of 4 float

    Raises
    ------
    ParameterError
        If the gait does not have four finite entries.
    """
    g = check_vector(name, value, 4)
    return (g[0], g[1], g[2], g[3])


@dataclass(frozen=True)
class Vehicle:
    """Physical parameters of the tilt-rotor (Section 2 of the paper).

    Attributes
    ----------
    m : float
        Total mass, kg.
    L : float
        Arm length (centre to rotor), m.
    g : float
        Gravitational acceleration, m/s^2 (the paper writes N/kg).
    inertia : tuple of 3 float
        Principal moments of inertia (Ixx, Iyy, Izz) of the diagonal I_B, kg m^2.
    Kf : float
        Thrust coefficient, N s^2 (thrust = Kf * varpi * |varpi|).
    Km : float
        Drag-torque coefficient, N m s^2.
    """

    m: float = 0.429
    L: float = 0.1785
    g: float = 9.8
    inertia: tuple[float, float, float] = (2.24e-3, 2.99e-3, 4.80e-3)
    Kf: float = 8.048e-6
    Km: float = 2.423e-7

    def __post_init__(self) -> None:
        object.__setattr__(self, "m", check_positive("m", self.m))
        object.__setattr__(self, "L", check_positive("L", self.L))
        object.__setattr__(self, "g", _nonnegative("g", self.g))
        inertia = check_vector("inertia", self.inertia, 3)
        for i, v in enumerate(inertia):
            if v <= 0.0:
                raise ParameterError(
                    f"inertia[{i}]", v, "a positive moment of inertia (I_B positive definite)"
                )
        for i in range(3):  # principal moments of a rigid body: each at most the sum of the others
            others = inertia[(i + 1) % 3] + inertia[(i + 2) % 3]
            if inertia[i] > others * (1 + 1e-12):
                raise ParameterError(
                    "inertia",
                    inertia,
                    "principal moments a body can have (triangle inequality: each at most the sum "
                    f"of the other two; inertia[{i}] = {inertia[i]:g} > {others:g})",
                )
        object.__setattr__(self, "inertia", inertia)
        object.__setattr__(self, "Kf", check_positive("Kf", self.Kf))
        object.__setattr__(self, "Km", check_positive("Km", self.Km))

    @property
    def inertia_matrix(self) -> np.ndarray:
        """I_B as a 3x3 array, kg m^2."""
        return np.diag(self.inertia)

    def hover_speed(self) -> float:
        """Propeller speed magnitude that holds the untilted vehicle, rad/s.

        Returns
        -------
        float
            sqrt(m g / (4 Kf)).
        """
        return math.sqrt(self.m * self.g / (4.0 * self.Kf))


@dataclass(frozen=True)
class Gains:
    """Third-order PD gains of Eqs. (14) and (15) (Section 3.2).

    The attitude error e = y_r - y of each axis obeys
    e''' + kp1 e'' + kp2 e' + kp3 e = 0, the altitude error
    e''' + kpz1 e'' + kpz2 e' + kpz3 e = 0 (Eq. (15) as intended, see errata).

    Attributes
    ----------
    kp1, kp2, kp3 : tuple of 3 float
        Diagonals of K_P1 (on the second-derivative error, 1/s),
        K_P2 (first derivative, 1/s^2) and K_P3 (error, 1/s^3) for (phi, theta, psi).
    kpz1, kpz2, kpz3 : float
        The same three gains of the altitude loop.
    """

    kp1: tuple[float, float, float] = (1.0, 1.0, 1.0)
    kp2: tuple[float, float, float] = (1.0, 1.0, 1.0)
    kp3: tuple[float, float, float] = (1.0, 1.0, 1.0)
    kpz1: float = 10.0
    kpz2: float = 5.0
    kpz3: float = 10.0

    def __post_init__(self) -> None:
        for name in ("kp1", "kp2", "kp3"):
            object.__setattr__(self, name, check_vector(name, getattr(self, name), 3))
        for name in ("kpz1", "kpz2", "kpz3"):
            object.__setattr__(self, name, check_finite(name, getattr(self, name)))

    def as_vector(self) -> np.ndarray:
        """Gains packed as the 12-vector the CasADi functions take.

        Returns
        -------
        numpy.ndarray
            [kp1(3), kp2(3), kp3(3), kpz1, kpz2, kpz3].
        """
        return np.array([*self.kp1, *self.kp2, *self.kp3, self.kpz1, self.kpz2, self.kpz3])

    def loops(self) -> dict[str, tuple[float, float, float]]:
        """Gains of each of the four loops as (k1, k2, k3).

        Returns
        -------
        dict
            Keys ``phi``, ``theta``, ``psi``, ``Z``.
        """
        return {
            "phi": (self.kp1[0], self.kp2[0], self.kp3[0]),
            "theta": (self.kp1[1], self.kp2[1], self.kp3[1]),
            "psi": (self.kp1[2], self.kp2[2], self.kp3[2]),
            "Z": (self.kpz1, self.kpz2, self.kpz3),
        }


@dataclass(frozen=True)
class StabilityCriteria:
    """Thresholds of the one stability criterion (see ``docs/stability.md``).

    A flight is *unstable* at the first time any of the events below happens, checked
    in this order at every output sample; it is *stable* if none happens and, over the
    last ``settle_window`` seconds, every output stays within its settling tolerance.

    Attributes
    ----------
    varpi_min : float
        A propeller speed with magnitude at or below this has "touched zero", rad/s.
    cond_max : float
        Largest admissible 1-norm condition number of the decoupling matrix Delta.
    attitude_max : float
        Largest admissible |phi| or |theta|, rad (the Euler parametrisation of the
        controller model is singular at pi/2).
    varpi_max : float
        A propeller speed magnitude above this is divergence, rad/s.
    omega_max : float
        A body rate magnitude above this is divergence, rad/s.
    z_max : float
        An altitude error magnitude above this is divergence, m.
    settle_window : float
        Length of the final window over which settling is checked, s.
    attitude_tol : float
        Settling tolerance of |phi - phi_r|, |theta - theta_r|, |psi - psi_r|, rad.
    z_tol : float
        Settling tolerance of |Z - Z_r|, m.
    """

    varpi_min: float = 1.0
    cond_max: float = 1.0e8
    attitude_max: float = math.pi / 2
    varpi_max: float = 1.0e4
    omega_max: float = 100.0
    z_max: float = 100.0
    settle_window: float = 2.0
    attitude_tol: float = 0.02
    z_tol: float = 0.02

    def __post_init__(self) -> None:
        object.__setattr__(self, "varpi_min", _nonnegative("varpi_min", self.varpi_min))
        for f in fields(self):
            if f.name != "varpi_min":
                object.__setattr__(self, f.name, check_positive(f.name, getattr(self, f.name)))
        if self.varpi_max <= self.varpi_min:
            raise ParameterError("varpi_max", self.varpi_max, f"a number > varpi_min = {self.varpi_min}")
        if self.attitude_max > math.pi / 2:
            raise ParameterError("attitude_max", self.attitude_max, "a number in (0, pi/2]")
        if self.omega_max > self.OMEGA_MAX_LIMIT:  # |omega|^2 is compared with omega_max^2
            raise ParameterError(
                "omega_max",
                self.omega_max,
                f"a number in (0, {self.OMEGA_MAX_LIMIT:g}] rad/s (its square must be a finite float)",
            )

    #: Largest ``omega_max``, rad/s: the criterion compares |omega|^2 with omega_max^2.
    OMEGA_MAX_LIMIT = 1e150

    def as_tuple(self) -> tuple[float, ...]:
        """All thresholds in field order (used as part of a results key)."""
        return astuple(self)


@dataclass(frozen=True)
class SimulationConfig:
    """Settings of one closed-loop simulation.

    Attributes
    ----------
    duration : float
        Simulated flight time, s.
    dt : float
        Step of the fixed-step integrator and sample time of the output, s.
    integrator : str
        ``"rk4"`` (fixed-step, compiled into one CasADi Function) or ``"cvodes"``
        (adaptive BDF through ``casadi.integrator``, the accuracy reference).
    rtol, atol : float
        Tolerances of CVODES.
    chunk : float
        The fixed-step integrator runs in chunks of this length, checking the stability
        events after each, so a failing flight stops early, s.
    """

    duration: float = 20.0
    dt: float = 1.0e-2
    integrator: str = "rk4"
    rtol: float = 1.0e-10
    atol: float = 1.0e-10
    chunk: float = 2.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "duration", check_positive("duration", self.duration))
        object.__setattr__(self, "dt", check_positive("dt", self.dt))
        if self.dt > self.duration:
            raise ParameterError("dt", self.dt, f"a step no longer than duration = {self.duration}")
        if self.integrator not in ("rk4", "cvodes"):
            raise ParameterError("integrator", self.integrator, "'rk4' or 'cvodes'")
        object.__setattr__(self, "rtol", check_positive("rtol", self.rtol))
        object.__setattr__(self, "atol", check_positive("atol", self.atol))
        object.__setattr__(self, "chunk", check_positive("chunk", self.chunk))
        if self.duration / self.dt > self.MAX_STEPS:
            raise ParameterError(
                "dt",
                self.dt,
                f"a step giving at most {self.MAX_STEPS} steps over duration = "
                f"{self.duration:g} s (got {self.duration / self.dt:.3g})",
            )
        n = round(self.duration / self.dt)
        if abs(n * self.dt - self.duration) > 1e-9 * max(1.0, self.duration):
            raise ParameterError(
                "dt",
                self.dt,
                f"a step dividing duration = {self.duration:g} s (the flight would last "
                f"{n * self.dt:g} s); e.g. dt = {self.duration / max(n, 1):g}",
            )

    #: Largest number of fixed steps of one flight (about 2 GB of stored samples).
    MAX_STEPS = 10_000_000

    @property
    def n_steps(self) -> int:
        """Number of fixed steps, round(duration / dt)."""
        return int(round(self.duration / self.dt))
