"""The comparison of Section 6.3: the same task flown by every controller, two integrators.

Task: regulate attitude and altitude to zero (Section 5.3) from

* ``paper``: the start of Section 5.3 (level, at rest, |varpi_i| = 300 rad/s with the
  required signs, untilted rotors for the eight-input controllers);
* ``perturbed``: the same with the initial attitude :data:`PERTURBED_ATTITUDE`; the
  paper's start is symmetric (equal speeds, zero tilt) and never excites the tilt
  channels of the eight-input controllers, this one does.

Controllers (:data:`CONTROLLERS`): the gait FL of :mod:`tiltcas.simulate` with the
paper's gains (Gaits 1 and 2), the authors' over-actuated FL (position-attitude,
Moore-Penrose pseudo-inverse), the eight-input FL on the attitude-altitude outputs
(with the authors' gains, and with the paper's gait gains), the FL with the bounded
QP allocation, and the NMPC. Each flight is made with the fixed-step integrator of its
configuration (``rk4``) and with CVODES (``cvodes``), both judged by the one criterion.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.model import plant_state
from tiltcas.overactuated.config import AUTHORS_DT, AllocationLimits, NMPCConfig, OAGains
from tiltcas.overactuated.flight import OAFlight
from tiltcas.overactuated.metrics import FlightMetrics, flight_metrics
from tiltcas.overactuated.model import oa_state
from tiltcas.params import (
    GAIT_1,
    GAIT_2,
    PAPER_INITIAL_SPEED,
    REQUIRED_SIGNS,
    Gains,
    SimulationConfig,
    StabilityCriteria,
    Vehicle,
)

__all__ = [
    "CONTROLLERS",
    "DEFAULT_CONTROLLERS",
    "STARTS",
    "PERTURBED_ATTITUDE",
    "Run",
    "Comparison",
    "GAIT_DT",
    "QP_SAMPLE_TIME",
]

#: Initial attitude (phi, theta, psi) of the perturbed start, rad.
PERTURBED_ATTITUDE: tuple[float, float, float] = (0.2, -0.15, 0.1)
#: Names of the initial conditions.
STARTS: tuple[str, ...] = ("paper", "perturbed")
#: Every controller the comparison knows, with a one-line description.
CONTROLLERS: dict[str, str] = {
    "gait1": "gait FL, Gait 1 (-0.1, 0.1, -0.2, 0.1), paper gains (4 inputs)",
    "gait2": "gait FL, Gait 2 (-0.15, -0.1, 0.3, -0.1), paper gains (4 inputs)",
    "oafl": "authors' over-actuated FL: position-attitude, pinv, gains 750/1875/1562 and 750/1500/2577.3",
    "oafl_attalt": "eight-input FL on (phi, theta, psi, Z), pinv, authors' gains",
    "oafl_attalt_gait_gains": "eight-input FL on (phi, theta, psi, Z), pinv, the paper's gait gains",
    "oafl_qp": "authors' FL outputs and gains, bounded QP allocation (OSQP), 1 ms sample",
    "nmpc": "NMPC, RTI (sqpmethod + OSQP, Gauss-Newton), 20 ms sample",
    "nmpc_sqp": "NMPC, sqpmethod + OSQP to convergence",
    "nmpc_ipopt": "NMPC, Ipopt to convergence",
}
#: Controllers of ``tiltcas compare`` and of the reproduce stage by default.
DEFAULT_CONTROLLERS: tuple[str, ...] = (
    "gait1",
    "gait2",
    "oafl",
    "oafl_attalt",
    "oafl_attalt_gait_gains",
    "oafl_qp",
    "nmpc",
)
#: Fixed step of the gait-FL runs (the configuration of the gait experiments), s.
GAIT_DT: float = 1.0e-2
#: Sample time of the QP-allocation FL, s.
QP_SAMPLE_TIME: float = 1.0e-3


@dataclass(frozen=True)
class Run:
    """One flight of the comparison and its metrics."""

    controller: str
    start: str
    integrator: str
    flight: OAFlight
    metrics: FlightMetrics


def _gait_x0(start: str) -> np.ndarray:
    att = PERTURBED_ATTITUDE if start == "perturbed" else (0.0, 0.0, 0.0)
    return np.array(plant_state(tuple(s * PAPER_INITIAL_SPEED for s in REQUIRED_SIGNS), attitude=att))


def _oa_x0(start: str) -> np.ndarray:
    att = PERTURBED_ATTITUDE if start == "perturbed" else (0.0, 0.0, 0.0)
    return oa_state(tuple(s * PAPER_INITIAL_SPEED for s in REQUIRED_SIGNS), attitude=att)


class Comparison:
    """Builds the controllers once and flies them.

    Parameters
    ----------
    vehicle : Vehicle
    criteria : StabilityCriteria
    nmpc_config : NMPCConfig, optional
        Formulation of the NMPC (its ``solver`` is overridden by the controller name).
    limits : AllocationLimits, optional
        Bounds of the QP allocation (default :class:`AllocationLimits`).
    compiled : bool
        Compile the NMPC derivatives (see :class:`~.nmpc.NMPC`).
    """

    def __init__(
        self,
        vehicle: Vehicle = Vehicle(),
        criteria: StabilityCriteria = StabilityCriteria(),
        nmpc_config: NMPCConfig | None = None,
        limits: AllocationLimits | None = None,
        compiled: bool = False,
    ) -> None:
        self.vehicle, self.criteria, self.compiled = vehicle, criteria, compiled
        self.nmpc_config = NMPCConfig() if nmpc_config is None else nmpc_config
        self.limits = AllocationLimits() if limits is None else limits
        self._cache: dict[str, object] = {}

    def _get(self, key: str, factory):
        if key not in self._cache:
            self._cache[key] = factory()
        return self._cache[key]

    def fly(self, controller: str, start: str, integrator: str, duration: float) -> OAFlight:
        """One flight.

        Parameters
        ----------
        controller : str
            A key of :data:`CONTROLLERS`.
        start : str
            One of :data:`STARTS`.
        integrator : str
            ``rk4`` or ``cvodes``.
        duration : float
            s.

        Returns
        -------
        OAFlight
        """
        if controller not in CONTROLLERS:
            raise ParameterError("controller", controller, "one of " + ", ".join(CONTROLLERS))
        if start not in STARTS:
            raise ParameterError("start", start, "one of " + ", ".join(STARTS))
        if controller in ("gait1", "gait2"):
            from tiltcas.simulate import Simulator

            sim = self._get("gait", lambda: Simulator(self.vehicle, None, self.criteria))
            cfg = SimulationConfig(duration=duration, dt=GAIT_DT, integrator=integrator)
            gait = GAIT_1 if controller == "gait1" else GAIT_2
            return OAFlight.from_gait(controller, sim.run(gait, Gains(), _gait_x0(start), cfg))
        cfg = SimulationConfig(duration=duration, dt=AUTHORS_DT, integrator=integrator, chunk=0.5)
        x0 = _oa_x0(start)
        if controller.startswith("oafl") and controller != "oafl_qp":
            from tiltcas.overactuated.simulate import FLLoop

            outputs = "position_attitude" if controller == "oafl" else "attitude_altitude"
            loop = self._get(f"fl_{outputs}", lambda: FLLoop(self.vehicle, outputs, "authors", self.criteria))
            gains = OAGains.from_gait_gains(Gains()) if controller.endswith("gait_gains") else OAGains()
            return loop.run(x0, gains, cfg, name=controller)
        from tiltcas.overactuated.simulate import SampledLoop

        loop = self._get("sampled", lambda: SampledLoop(self.vehicle, self.criteria))
        if controller == "oafl_qp":
            from tiltcas.overactuated.allocation import QPFLController

            ctrl = self._get(
                "qp", lambda: QPFLController(self.vehicle, limits=self.limits, sample_time=QP_SAMPLE_TIME)
            )
        else:
            from tiltcas.overactuated.nmpc import NMPC

            solver = {"nmpc": "rti", "nmpc_sqp": "sqp", "nmpc_ipopt": "ipopt"}[controller]
            conf = replace(self.nmpc_config, solver=solver)
            compiled = self.compiled and solver != "ipopt"
            ctrl = self._get(controller, lambda: NMPC(self.vehicle, conf, compiled))
        return loop.run(ctrl, x0, cfg, name=controller)

    def run(
        self,
        controllers: Sequence[str] = DEFAULT_CONTROLLERS,
        starts: Sequence[str] = STARTS,
        integrators: Sequence[str] = ("rk4", "cvodes"),
        duration: float = 6.0,
        progress=None,
    ) -> list[Run]:
        """Fly every combination; return the runs with their metrics.

        Parameters
        ----------
        controllers, starts, integrators : sequences of str
        duration : float
            s.
        progress : callable, optional
            Called with a short label before each flight.

        Returns
        -------
        list of Run
        """
        runs = []
        for start in starts:
            for c in controllers:
                for integ in integrators:
                    if progress is not None:
                        progress(f"{c}/{start}/{integ}")
                    f = self.fly(c, start, integ, duration)
                    runs.append(Run(c, start, integ, f, flight_metrics(f, start, self.criteria)))
        return runs
