"""The result of one comparison flight, common to every controller of Section 6.3.

A gait-FL flight (:class:`tiltcas.flight.simulator.FlightResult`, four inputs, fixed tilt
angles) is converted to the same form, so metrics and figures treat all controllers
alike.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tiltcas.flight.simulator import FlightResult
from tiltcas.flight.stability import Verdict
from tiltcas.overactuated.model import varpi_of_w

__all__ = ["OAFlight", "euler_from_oa_states"]


def euler_from_oa_states(x: np.ndarray) -> np.ndarray:
    """(phi, theta, psi) from 26-entry states (N, 26), as :func:`tiltcas.model.dynamics.euler_zyx`."""
    r11, r21, r31, r32, r33 = x[:, 6], x[:, 7], x[:, 8], x[:, 11], x[:, 14]
    phi = np.arctan2(r32, r33)
    theta = np.arctan2(-r31, np.sqrt(r32**2 + r33**2))
    psi = np.arctan2(r21, r11)
    return np.column_stack([phi, theta, psi])


@dataclass(frozen=True)
class OAFlight:
    """Time series and verdict of one closed-loop flight of a comparison controller.

    The series stop at the sample of the first stability event (included).

    Attributes
    ----------
    controller : str
        Name of the controller (e.g. ``oafl``, ``nmpc_rti``, ``gait1``).
    integrator : str
        ``"rk4"`` (the fixed-step configuration) or ``"cvodes"`` (the reference).
    t : ndarray (N,)
        Sample times, s.
    position : ndarray (N, 3)
        X, Y, Z, m.
    attitude : ndarray (N, 3)
        (phi, theta, psi) from W_R, rad.
    omega : ndarray (N, 3)
        Body rates, rad/s.
    varpi : ndarray (N, 4)
        Propeller speeds, rad/s.
    alpha : ndarray (N, 4)
        Tilt angles, rad.
    varpi_dot, alpha_dot : ndarray (N, 4)
        Propeller accelerations (rad/s^2) and tilt rates (rad/s) commanded at the samples.
    verdict : Verdict
        The one stability criterion of :mod:`tiltcas.flight.stability` (plus the
        ``solver_failure`` event of :mod:`tiltcas.overactuated.simulate`).
    cond : ndarray (N,)
        Condition number of the inverted matrix (1 where nothing is inverted).
    sample_time : float
        Controller sample time (0 for a continuous-time law evaluated in the ODE), s.
    solve_ms : ndarray
        Wall time of each controller solve, ms (empty for the FL laws).
    solve_cpu_ms : ndarray
        The calling thread's CPU time of each solve, ms (``time.thread_time``: without
        the time the thread waited for a core; empty for the FL laws).
    faults : list of dict
        Solver faults: step, time, status, action taken.
    states : ndarray (N, n) or None
        The full states (26 for the eight-input loops; the 22 plant states and the
        continuous yaw for the gait FL), for the stiffness check along the run.
    inputs : ndarray (N, m) or None
        The inputs held at the samples (8, or the gait FL's 4).
    """

    controller: str
    integrator: str
    t: np.ndarray
    position: np.ndarray
    attitude: np.ndarray
    omega: np.ndarray
    varpi: np.ndarray
    alpha: np.ndarray
    varpi_dot: np.ndarray
    alpha_dot: np.ndarray
    verdict: Verdict
    cond: np.ndarray
    sample_time: float = 0.0
    solve_ms: np.ndarray = field(default_factory=lambda: np.empty(0))
    solve_cpu_ms: np.ndarray = field(default_factory=lambda: np.empty(0))
    faults: list = field(default_factory=list)
    states: np.ndarray | None = None
    inputs: np.ndarray | None = None

    @property
    def z(self) -> np.ndarray:
        """Altitude Z, m."""
        return self.position[:, 2]

    @classmethod
    def from_states(
        cls,
        controller: str,
        integrator: str,
        t: np.ndarray,
        x: np.ndarray,
        u: np.ndarray,
        cond: np.ndarray,
        verdict: Verdict,
        **kw,
    ) -> OAFlight:
        """Build from 26-entry states (N, 26) and 8-entry commands (N, 8)."""
        varpi = varpi_of_w(x[:, 18:22])
        with np.errstate(divide="ignore", invalid="ignore"):
            varpi_dot = u[:, 0:4] / (2.0 * np.abs(varpi))  # d w/dt = 2 |varpi| d varpi/dt
        return cls(
            controller,
            integrator,
            t,
            x[:, 0:3],
            euler_from_oa_states(x),
            x[:, 15:18],
            varpi,
            x[:, 22:26],
            varpi_dot,
            u[:, 4:8],
            verdict,
            cond,
            **{"states": x, "inputs": u, **kw},
        )

    @classmethod
    def from_gait(cls, controller: str, r: FlightResult) -> OAFlight:
        """Convert a gait-FL flight (fixed tilt angles, inputs d varpi/dt)."""
        n = len(r.t)
        return cls(
            controller,
            r.config.integrator,
            r.t,
            r.x[:, 0:3],
            r.attitude,
            r.x[:, 15:18],
            r.varpi,
            np.tile(np.asarray(r.gait, float), (n, 1)),
            r.u,
            np.zeros((n, 4)),
            r.verdict,
            r.cond_delta,
            states=np.column_stack([r.x, r.attitude[:, 2]]),
            inputs=r.u,
        )
