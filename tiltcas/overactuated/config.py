"""Parameters of the eight-input comparison controllers (Section 6.3).

Frozen, validated dataclasses; every default of the over-actuated feedback
linearization, the allocation limits and the NMPC is stated here once.

The defaults of :class:`OAGains` are the gains of the authors' public Simulink
simulator of this vehicle (the over-actuated reference configuration of Section 6.3):
position ``p''' = -kp1 p'' - kp2 p' - kp3 p`` with (750, 1875, 1562) and attitude
(750, 1500, 2577.3) = (100 * 7.5, 80 * 18.75, 165 * 15.62).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.model.params import Vehicle, check_finite, check_positive, check_vector

__all__ = [
    "OAGains",
    "AllocationLimits",
    "NMPCConfig",
    "AUTHORS_DT",
    "AUTHORS_DURATION",
    "QP_SAMPLE_TIME",
    "NMPC_SOLVERS",
]

#: Fixed step of the authors' over-actuated simulation, s.
AUTHORS_DT: float = 1.0e-4
#: Flight time of the authors' over-actuated simulation, s.
AUTHORS_DURATION: float = 6.0
#: Sample time of the QP-allocation FL (``oafl_qp``), s.
QP_SAMPLE_TIME: float = 1.0e-3
#: NMPC solvers (:attr:`NMPCConfig.solver`).
NMPC_SOLVERS: tuple[str, ...] = ("ipopt", "sqp", "rti", "rti_hpipm", "rti_condensed")


def _positive_or_inf(name: str, value: float) -> float:
    """A number > 0 where +inf means "no bound" (:func:`tiltcas.model.params.check_positive` otherwise)."""
    try:
        if float(value) == math.inf:
            return math.inf
    except (TypeError, ValueError):
        pass  # check_positive raises the ParameterError
    return check_positive(name, value)


@dataclass(frozen=True)
class OAGains:
    """Third-order gains of the over-actuated FL law.

    Each output error e = y_r - y obeys e''' + k1 e'' + k2 e' + k3 e = 0 (the same
    convention as :class:`tiltcas.model.params.Gains`: k1 on the second derivative).

    Attributes
    ----------
    position : tuple of 3 float
        (kp1, kp2, kp3) of X, Y, Z (also the altitude gains of the attitude-altitude
        output choice), 1/s, 1/s^2, 1/s^3.
    attitude : tuple of 3 float
        (kw1, kw2, kw3) of the three attitude outputs.
    """

    position: tuple[float, float, float] = (750.0, 1875.0, 1562.0)
    attitude: tuple[float, float, float] = (750.0, 1500.0, 2577.3)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", check_vector("position", self.position, 3))
        object.__setattr__(self, "attitude", check_vector("attitude", self.attitude, 3))

    @classmethod
    def from_gait_gains(cls, gains) -> OAGains:
        """The gait FL gains of Section 3.2 (attitude K_P, altitude K_PZ) in this form.

        Parameters
        ----------
        gains : tiltcas.model.params.Gains
            Gait gains; only axis 0 of the attitude gains is used (they are equal in
            the paper).

        Returns
        -------
        OAGains
        """
        return cls((gains.kpz1, gains.kpz2, gains.kpz3), (gains.kp1[0], gains.kp2[0], gains.kp3[0]))

    def as_vector(self) -> np.ndarray:
        """[position (3), attitude (3)] as the 6-vector the CasADi functions take."""
        return np.array([*self.position, *self.attitude])


@dataclass(frozen=True)
class AllocationLimits:
    """Bounds of the QP allocation and of the NMPC (all optional: inf disables one).

    Attributes
    ----------
    alpha_max : float
        Tilt-angle range |alpha_i| <= alpha_max, rad.
    alpha_rate_max : float
        Tilt-rate limit |d alpha_i / dt| <= alpha_rate_max, rad/s.
    varpi_min : float
        Smallest propeller speed magnitude, with the required signs
        (varpi_1,3 <= -varpi_min, varpi_2,4 >= varpi_min), rad/s.
    varpi_max : float
        Largest propeller speed magnitude, rad/s.
    w_rate_max : float
        Limit on |d w_i / dt| (w = varpi |varpi|), rad^2/s^3.
    """

    alpha_max: float = 0.6
    alpha_rate_max: float = 5.0
    varpi_min: float = 50.0
    varpi_max: float = 800.0
    w_rate_max: float = 4.0e6

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "varpi_min":
                x = check_finite(f.name, self.varpi_min)
                if x < 0:
                    raise ParameterError(f.name, x, "a number >= 0")
                object.__setattr__(self, f.name, x)
            else:
                object.__setattr__(self, f.name, _positive_or_inf(f.name, getattr(self, f.name)))
        if self.varpi_max <= self.varpi_min:
            raise ParameterError("varpi_max", self.varpi_max, f"a number > varpi_min = {self.varpi_min}")

    @classmethod
    def none(cls) -> AllocationLimits:
        """No bound at all (the authors' configuration: no tilt-rate limit)."""
        inf = math.inf
        return cls(inf, inf, 0.0, inf, inf)

    def w_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on w = varpi |varpi| from the sign pattern and the speed limits.

        Returns
        -------
        (lower, upper) : tuple of ndarray (4,)
        """
        from tiltcas.model.params import REQUIRED_SIGNS

        lo, hi = self.varpi_min**2, self.varpi_max**2
        signs = np.asarray(REQUIRED_SIGNS, float)
        lower = np.where(signs > 0, lo, -hi)
        upper = np.where(signs > 0, hi, -lo)
        return lower, upper


@dataclass(frozen=True)
class NMPCConfig:
    """Nonlinear MPC formulation and solver settings.

    The NMPC regulates position and attitude (the outputs of the authors'
    over-actuated FL); a zero ``q_position`` weight on X and Y turns it into the
    attitude-altitude task of the gait experiments.

    Attributes
    ----------
    horizon : int
        Number of shooting intervals N.
    sample_time : float
        Length of one interval and the closed-loop sample time (zero-order hold), s.
    substeps : int
        RK4 steps per interval in the prediction model.
    solver : str
        ``"ipopt"`` (exact Hessian, interior point), ``"sqp"`` (sqpmethod with OSQP,
        Gauss-Newton Hessian, iterated to convergence), ``"rti"`` (the same, one SQP
        iteration per sample: real-time iteration) or ``"rti_hpipm"`` (the same
        real-time iteration with the structure-exploiting QP solver HPIPM and generated
        C for every derivative: :mod:`tiltcas.overactuated.nmpc_hpipm`) or
        ``"rti_condensed"`` (the same real-time iteration on the condensed QP, states
        eliminated in generated C, solved by hot-started qpOASES:
        :mod:`tiltcas.overactuated.nmpc_condensed`).
    max_iter : int
        Iteration limit of ``ipopt`` and ``sqp``.
    qp_tol : float
        Absolute and relative tolerance of OSQP in ``sqp`` and ``rti``.
    q_position, q_velocity, q_attitude, q_rate : tuple of 3 float
        Least-squares weights on p (m), v (m/s), the attitude error e_R (-) and the body
        rates (rad/s).
    q_thrust : float
        Weight on (w_i - w_hover) / w_hover.
    q_alpha : float
        Weight on the tilt angles, 1/rad.
    r_w_rate, r_alpha_rate : float
        Weights on the scaled inputs (d w/dt) / w_rate_max and on d alpha / dt (s/rad).
    terminal_factor : float
        The terminal state residual is the stage one times this factor.
    limits : AllocationLimits
        Bounds on propeller speeds and signs, tilt angles and tilt rates.
    """

    horizon: int = 10
    sample_time: float = 0.02
    substeps: int = 1
    solver: str = "rti"
    max_iter: int = 50
    qp_tol: float = 1.0e-4
    q_position: tuple[float, float, float] = (10.0, 10.0, 20.0)
    q_velocity: tuple[float, float, float] = (2.0, 2.0, 4.0)
    q_attitude: tuple[float, float, float] = (20.0, 20.0, 20.0)
    q_rate: tuple[float, float, float] = (1.0, 1.0, 1.0)
    q_thrust: float = 1.0
    q_alpha: float = 2.0
    r_w_rate: float = 0.1
    r_alpha_rate: float = 0.2
    terminal_factor: float = 3.0
    limits: AllocationLimits = AllocationLimits()

    def __post_init__(self) -> None:
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ParameterError("horizon", self.horizon, "an integer >= 1")
        object.__setattr__(self, "horizon", int(self.horizon))
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise ParameterError("substeps", self.substeps, "an integer >= 1")
        object.__setattr__(self, "substeps", int(self.substeps))
        if int(self.max_iter) != self.max_iter or self.max_iter < 1:
            raise ParameterError("max_iter", self.max_iter, "an integer >= 1")
        object.__setattr__(self, "max_iter", int(self.max_iter))
        object.__setattr__(self, "sample_time", check_positive("sample_time", self.sample_time))
        object.__setattr__(self, "qp_tol", check_positive("qp_tol", self.qp_tol))
        if self.solver not in NMPC_SOLVERS:
            raise ParameterError("solver", self.solver, "one of " + ", ".join(repr(s) for s in NMPC_SOLVERS))
        for name in ("q_position", "q_velocity", "q_attitude", "q_rate"):
            v = check_vector(name, getattr(self, name), 3)
            if min(v) < 0:
                raise ParameterError(name, v, "non-negative weights")
            object.__setattr__(self, name, v)
        for name in ("q_thrust", "q_alpha", "r_w_rate", "r_alpha_rate", "terminal_factor"):
            v = check_finite(name, getattr(self, name))
            if v < 0:
                raise ParameterError(name, v, "a non-negative weight")
            object.__setattr__(self, name, v)
        if not isinstance(self.limits, AllocationLimits):
            raise ParameterError("limits", self.limits, "an AllocationLimits")
        if not math.isfinite(self.limits.w_rate_max):
            raise ParameterError(
                "limits.w_rate_max", self.limits.w_rate_max, "a finite rate limit (it scales the NMPC inputs)"
            )

    def hover_w(self, vehicle: Vehicle) -> float:
        """|w| of each rotor of the untilted hover, m g / (4 Kf)."""
        return vehicle.m * vehicle.g / (4.0 * vehicle.Kf)
