"""The comparison of Section 6.3: the same task flown by every controller, two integrators.

Task: regulate attitude and altitude to zero (Section 5.3) from

* ``paper``: the start of Section 5.3 (level, at rest, |varpi_i| = 300 rad/s with the
  required signs, untilted rotors for the eight-input controllers);
* ``perturbed``: the same with the initial attitude :data:`PERTURBED_ATTITUDE`; the
  paper's start is symmetric (equal speeds, zero tilt) and never excites the tilt
  channels of the eight-input controllers, this one does.

Controllers (:data:`CONTROLLERS`): the gait FL of :mod:`tiltcas.flight.simulator` with the
paper's gains (Gaits 1 and 2), the authors' over-actuated FL (position-attitude,
Moore-Penrose pseudo-inverse), the eight-input FL on the attitude-altitude outputs
(with the authors' gains, and with the paper's gait gains), the FL with the bounded
QP allocation, and the NMPC. Each flight is made with the fixed-step integrator of its
configuration (``rk4``) and with CVODES (``cvodes``), both judged by the one criterion.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.flight.stability import wrap_angle
from tiltcas.model.dynamics import plant_state
from tiltcas.model.params import (
    GAIT_1,
    GAIT_2,
    PAPER_INITIAL_SPEED,
    REQUIRED_SIGNS,
    Gains,
    SimulationConfig,
    StabilityCriteria,
    Vehicle,
)
from tiltcas.overactuated.config import AUTHORS_DT, AllocationLimits, NMPCConfig, OAGains
from tiltcas.overactuated.flight import OAFlight
from tiltcas.overactuated.metrics import FlightMetrics, flight_metrics
from tiltcas.overactuated.model import N_X, oa_state
from tiltcas.overactuated.sensitivity import (
    PERTURBATION,
    StiffnessReport,
    metric_shift,
    perturb_start,
    sample_indices,
    stiffness_along,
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
    "NMPC_CONTROLLERS",
    "validate_plan",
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
    "nmpc_hpipm": "NMPC, RTI with HPIPM (Riccati interior point) and generated C, 20 ms sample",
    "nmpc_condensed": "NMPC, RTI on the condensed QP (states eliminated in generated C), qpOASES hot start",
}
#: NMPC solver of each NMPC controller name.
NMPC_CONTROLLERS: dict[str, str] = {
    "nmpc": "rti",
    "nmpc_sqp": "sqp",
    "nmpc_ipopt": "ipopt",
    "nmpc_hpipm": "rti_hpipm",
    "nmpc_condensed": "rti_condensed",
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
    """One flight of the comparison and its metrics.

    Attributes
    ----------
    controller, start, integrator : str
    flight : OAFlight
    metrics : FlightMetrics
    sensitivity : dict or None
        The round-off rerun (:meth:`Comparison.run` with ``sensitivity=True``):
        ``perturbation``, ``seed``, ``shift`` (:func:`~.sensitivity.metric_shift`),
        ``max_attitude_deviation`` (rad, largest |difference| of the attitude over the
        common samples) and the rerun's ``verdict`` and ``cause``.
    stiffness : StiffnessReport or None
        For the fixed-step (``rk4``) runs with ``sensitivity=True``:
        :func:`~.sensitivity.stiffness_along` the flown states.
    """

    controller: str
    start: str
    integrator: str
    flight: OAFlight
    metrics: FlightMetrics
    sensitivity: dict | None = None
    stiffness: StiffnessReport | None = None


def _gait_x0(start: str) -> np.ndarray:
    att = PERTURBED_ATTITUDE if start == "perturbed" else (0.0, 0.0, 0.0)
    return np.array(plant_state(tuple(s * PAPER_INITIAL_SPEED for s in REQUIRED_SIGNS), attitude=att))


def oa_start_state(start: str) -> np.ndarray:
    """The eight-input state of a comparison's start: ``"paper"`` (level) or ``"perturbed"``."""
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
    spec : VehicleSpec, optional
        A real vehicle (:mod:`tiltcas.flight.vehicles`): its plant flies every controller, its
        design model is every controller's, its timing samples the controllers (see
        :mod:`~.vehicle_compare`). Default: the paper's vehicle (``vehicle`` above).
    """

    def __init__(
        self,
        vehicle: Vehicle = Vehicle(),
        criteria: StabilityCriteria = StabilityCriteria(),
        nmpc_config: NMPCConfig | None = None,
        limits: AllocationLimits | None = None,
        compiled: bool = False,
        spec=None,
    ) -> None:
        from tiltcas.overactuated.vehicle_compare import resolve_spec

        self.spec = resolve_spec(spec, vehicle)
        vehicle = self.spec.vehicle
        self.vehicle, self.criteria, self.compiled = vehicle, criteria, compiled
        self.nmpc_config = NMPCConfig() if nmpc_config is None else nmpc_config
        self.limits = AllocationLimits() if limits is None else limits
        self._cache: dict[str, object] = {}

    def __getstate__(self) -> dict:
        """Pickled without the built controllers (a worker process builds its own)."""
        state = dict(self.__dict__)
        state["_cache"] = {}
        return state

    def _get(self, key: str, factory):
        if key not in self._cache:
            self._cache[key] = factory()
        return self._cache[key]

    def _gait_options(self) -> dict:
        """The real-vehicle options of the gait FL's :class:`~tiltcas.flight.simulator.Simulator`."""
        s = self.spec
        return {"plant": s.plant, "design": s.design, "timing": s.timing}

    def _oa_design(self) -> dict:
        """The design model of the eight-input controllers: the spec's (rigid: with its J_r)."""
        s = self.spec
        return {"design": s.design, "rotor_inertia": s.plant.rotor_inertia if s.design == "rigid" else 0.0}

    def _oa_plant(self) -> ca.Function:
        """The eight-input plant that flies (:func:`~.plant.build_oa_plant`)."""
        from tiltcas.overactuated.plant import build_oa_plant

        return build_oa_plant(self.vehicle, self.spec.plant)

    def _fl_loop(self, controller: str):
        from tiltcas.overactuated.simulate import FLLoop

        outputs = "position_attitude" if controller == "oafl" else "attitude_altitude"
        plant = None if self.spec.plant.is_paper else self._oa_plant()
        return self._get(
            f"fl_{outputs}",
            lambda: FLLoop(self.vehicle, outputs, "authors", self.criteria, plant=plant, **self._oa_design()),
        )

    def _sampled_loop(self):
        from tiltcas.overactuated.simulate import SampledLoop

        plant = None if self.spec.plant.is_paper else self._oa_plant()
        timing = self.spec.timing if self.spec.timing.discrete else None
        return self._get("sampled", lambda: SampledLoop(self.vehicle, self.criteria, plant, timing))

    def start_state(self, controller: str, start: str) -> np.ndarray:
        """The initial state of a flight (22 plant states for the gait FL, else 26)."""
        return _gait_x0(start) if controller in ("gait1", "gait2") else oa_start_state(start)

    def fly(
        self, controller: str, start: str, integrator: str, duration: float, x0: np.ndarray | None = None
    ) -> OAFlight:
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
        x0 : ndarray, optional
            Initial state instead of the start's (:meth:`start_state`; the round-off rerun).

        Returns
        -------
        OAFlight
        """
        if controller not in CONTROLLERS:
            raise ParameterError("controller", controller, "one of " + ", ".join(CONTROLLERS))
        if start not in STARTS:
            raise ParameterError("start", start, "one of " + ", ".join(STARTS))
        x0 = self.start_state(controller, start) if x0 is None else np.asarray(x0, float)
        if controller in ("gait1", "gait2"):
            from tiltcas.flight.simulator import Simulator

            sim = self._get(
                "gait", lambda: Simulator(self.vehicle, None, self.criteria, **self._gait_options())
            )
            cfg = SimulationConfig(duration=duration, dt=GAIT_DT, integrator=integrator)
            gait = GAIT_1 if controller == "gait1" else GAIT_2
            return OAFlight.from_gait(controller, sim.run(gait, Gains(), x0, cfg))
        cfg = SimulationConfig(duration=duration, dt=AUTHORS_DT, integrator=integrator, chunk=0.5)
        if controller.startswith("oafl") and controller != "oafl_qp":
            loop = self._fl_loop(controller)
            gains = OAGains.from_gait_gains(Gains()) if controller.endswith("gait_gains") else OAGains()
            if self.spec.timing.discrete:  # the law sampled at the control rate, U held
                from tiltcas.overactuated.simulate import SampledFL

                ctrl = SampledFL(loop, loop.parameters(gains), 1.0 / self.spec.timing.rate)
                return self._sampled_loop().run(ctrl, x0, cfg, name=controller)
            return loop.run(x0, gains, cfg, name=controller)
        loop = self._sampled_loop()
        if controller == "oafl_qp":
            from tiltcas.overactuated.allocation import QPFLController

            ts = QP_SAMPLE_TIME if not self.spec.timing.discrete else 1.0 / self.spec.timing.rate
            ctrl = self._get(
                "qp",
                lambda: QPFLController(self.vehicle, limits=self.limits, sample_time=ts, **self._oa_design()),
            )
        else:
            from tiltcas.overactuated.nmpc import NMPC

            solver = NMPC_CONTROLLERS[controller]
            conf = replace(self.nmpc_config, solver=solver)
            if solver == "rti_hpipm":
                from tiltcas.overactuated.nmpc_hpipm import StructuredRTI

                ctrl = self._get(controller, lambda: StructuredRTI(self.vehicle, conf, **self._oa_design()))
            elif solver == "rti_condensed":
                from tiltcas.overactuated.nmpc_condensed import CondensedRTI

                ctrl = self._get(controller, lambda: CondensedRTI(self.vehicle, conf, **self._oa_design()))
            else:
                compiled = self.compiled and solver != "ipopt"
                ctrl = self._get(controller, lambda: NMPC(self.vehicle, conf, compiled, **self._oa_design()))
        return loop.run(ctrl, x0, cfg, name=controller)

    def jacobians(self, controller: str, flight: OAFlight, idx: np.ndarray) -> np.ndarray:
        """Closed-loop Jacobians d xdot / d x of the ODE the integrator steps, at samples.

        The gait FL and the eight-input FL laws are evaluated inside the ODE, so this is
        the Jacobian of the plant under the law. The sampled controllers (QP allocation,
        NMPC) hold their command between samples: the integrator steps the plant with the
        held input, whose Jacobian this is.

        Parameters
        ----------
        controller : str
        flight : OAFlight
            With ``states`` and ``inputs``.
        idx : ndarray of int
            Sample indices.

        Returns
        -------
        ndarray (len(idx), n, n)
        """
        x = flight.states[idx]
        if controller in ("gait1", "gait2"):
            from tiltcas.flight.simulator import Simulator

            sim = self._get(
                "gait", lambda: Simulator(self.vehicle, None, self.criteria, **self._gait_options())
            )
            if sim.closed_loop is None:  # a real vehicle: the extended loop's Jacobian
                from tiltcas.overactuated.vehicle_compare import gait_jacobians

                return gait_jacobians(sim, controller, flight, idx)

            def factory():
                xs = ca.SX.sym("x", sim.closed_loop.size1_in(1))
                a, gv = ca.SX.sym("alpha", 4), ca.SX.sym("gains", 12)
                xdot = sim.closed_loop(0.0, xs, a, gv, ca.DM.zeros(4))[0]
                return ca.Function("gait_cl_jac", [xs, a, gv], [ca.jacobian(xdot, xs)])

            fn = self._get("jac_gait", factory)
            gait = np.asarray(GAIT_1 if controller == "gait1" else GAIT_2, float)
            args = (x.T, gait, Gains().as_vector())
        elif controller.startswith("oafl") and controller != "oafl_qp" and not self.spec.timing.discrete:
            outputs = "position_attitude" if controller == "oafl" else "attitude_altitude"
            loop = self._fl_loop(controller)

            def factory():
                xs, ps = ca.SX.sym("x", N_X), ca.SX.sym("p", loop.n_p)
                return ca.Function("oa_fl_jac", [xs, ps], [ca.jacobian(loop.closed_loop(xs, ps)[0], xs)])

            fn = self._get(f"jac_{outputs}", factory)
            gains = OAGains.from_gait_gains(Gains()) if controller.endswith("gait_gains") else OAGains()
            args = (x.T, loop.parameters(gains))
        else:

            def factory():
                plant = self._oa_plant()
                xs, us = ca.SX.sym("x", N_X), ca.SX.sym("u", 8)
                return ca.Function("oa_plant_jac", [xs, us], [ca.jacobian(plant(xs, us), xs)])

            fn = self._get("jac_plant", factory)
            u = np.nan_to_num(flight.inputs[idx], nan=0.0)
            args = (x.T, u.T)
        n = x.shape[1]
        jac = np.asarray(fn.map(len(idx))(*args))  # (n, n * len(idx)), blocks side by side
        return jac.reshape(n, len(idx), n).transpose(1, 0, 2)

    def _perturbed(self, c: str, start: str, seed: int) -> tuple[int, np.ndarray]:
        """The seed and the perturbed start of a configuration's round-off rerun."""
        s = (zlib.crc32(f"{c}/{start}".encode()) + seed) % 2**32
        return int(s), perturb_start(self.start_state(c, start), s)

    def _rerun(
        self, c: str, start: str, integ: str, duration: float, base: Run, seed: int, flown=None
    ) -> Run:
        """The round-off rerun of one flight, and the stiffness along the fixed-step one.

        ``flown``: the perturbed flight if it was flown elsewhere (a worker process).
        """
        s, x0p = self._perturbed(c, start, seed)
        fp = self.fly(c, start, integ, duration, x0=x0p) if flown is None else flown
        mp = flight_metrics(fp, start, self.criteria)
        n = min(len(base.flight.t), len(fp.t))
        dev = np.abs(wrap_angle(fp.attitude[:n] - base.flight.attitude[:n]))
        sens = {
            "perturbation": PERTURBATION,
            "seed": int(s),
            "shift": metric_shift(base.metrics, mp),
            "max_attitude_deviation": float(np.nanmax(dev)) if n else float("nan"),
            "verdict": mp.verdict,
            "cause": mp.cause,
        }
        stiff = None
        if integ == "rk4":
            f = base.flight
            idx = sample_indices(len(f.t))
            h = GAIT_DT if c in ("gait1", "gait2") else AUTHORS_DT
            if c in ("gait1", "gait2") and self.spec.timing.discrete:  # the RK4 substep of a period
                from tiltcas.flight.timing import substeps

                period = 1.0 / self.spec.timing.rate
                h = period / substeps(self.spec.timing, GAIT_DT)
            stiff = stiffness_along(self.jacobians(c, f, idx), f.t[idx], h)
        return replace(base, sensitivity=sens, stiffness=stiff)

    def run(
        self,
        controllers: Sequence[str] = DEFAULT_CONTROLLERS,
        starts: Sequence[str] = STARTS,
        integrators: Sequence[str] = ("rk4", "cvodes"),
        duration: float = 6.0,
        progress=None,
        sensitivity: bool | Sequence[str] = False,
        seed: int = 0,
        workers: int = 1,
    ) -> list[Run]:
        """Fly every combination; return the runs with their metrics.

        Parameters
        ----------
        controllers, starts, integrators : sequences of str
        duration : float
            s.
        progress : callable, optional
            Called with a short label before each flight.
        sensitivity : bool or sequence of str
            Also fly every configuration from its start perturbed at the round-off level
            (:mod:`~.sensitivity`) and check the fixed step along the ``rk4`` runs
            (:attr:`Run.sensitivity`, :attr:`Run.stiffness`); a sequence of controller
            names restricts this to their configurations.
        seed : int
            Added to each configuration's seed (crc32 of ``controller/start``), so that
            both integrators of a configuration get the same perturbed start.
        workers : int
            With 2 or more, the perturbed reruns are flown in ``workers - 1`` worker
            processes (``spawn``; each builds its own controllers) while this process flies
            the base runs; the results are the same as serial ones (tested).

        Returns
        -------
        list of Run
        """
        validate_plan(controllers, starts, integrators, duration, self.nmpc_config)
        from tiltcas.overactuated.vehicle_compare import check_plan

        check_plan(self.spec, controllers, integrators, duration, self.nmpc_config, GAIT_DT)
        if int(workers) != workers or workers < 1:
            raise ParameterError("workers", workers, "an integer >= 1")
        n_reruns = (
            len(starts)
            * len(integrators)
            * sum(
                1
                for c in controllers
                if sensitivity is True or (not isinstance(sensitivity, bool) and c in sensitivity)
            )
        )
        n_pool = min(int(workers) - 1, n_reruns)
        pool = _rerun_pool(self, n_pool) if n_pool > 0 else None
        runs, pending = [], []
        try:
            for start in starts:
                for c in controllers:
                    for integ in integrators:
                        if progress is not None:
                            progress(f"{c}/{start}/{integ}")
                        rerun = sensitivity is True or (
                            not isinstance(sensitivity, bool) and c in sensitivity
                        )
                        future = None
                        if rerun and pool is not None:
                            x0p = self._perturbed(c, start, seed)[1]
                            future = pool.submit(_fly_in_worker, c, start, integ, duration, x0p)
                        f = self.fly(c, start, integ, duration)
                        run = Run(c, start, integ, f, flight_metrics(f, start, self.criteria))
                        if rerun and pool is None:
                            if progress is not None:
                                progress(f"{c}/{start}/{integ} perturbed")
                            run = self._rerun(c, start, integ, duration, run, seed)
                        elif rerun:
                            pending.append((len(runs), future))
                        runs.append(run)
            for i, future in pending:
                r = runs[i]
                if progress is not None:
                    progress(f"{r.controller}/{r.start}/{r.integrator} perturbed")
                runs[i] = self._rerun(
                    r.controller, r.start, r.integrator, duration, r, seed, flown=future.result()
                )
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
        return runs


#: The comparison of a rerun worker process (set by its initializer).
_WORKER_COMPARISON: Comparison | None = None


def _init_rerun_worker(parent: int, comparison: Comparison) -> None:
    from tiltcas.processes import die_with_parent

    global _WORKER_COMPARISON
    die_with_parent(parent)
    _WORKER_COMPARISON = comparison


def _fly_in_worker(c: str, start: str, integ: str, duration: float, x0: np.ndarray) -> OAFlight:
    assert _WORKER_COMPARISON is not None
    return _WORKER_COMPARISON.fly(c, start, integ, duration, x0=x0)


def _rerun_pool(comparison: Comparison, n: int):
    """Worker processes for the perturbed reruns (``spawn``: no CasADi state is forked)."""
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(
        n,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_rerun_worker,
        initargs=(os.getpid(), comparison),
    )


def validate_plan(
    controllers: Sequence[str],
    starts: Sequence[str],
    integrators: Sequence[str],
    duration: float,
    nmpc_config: NMPCConfig,
) -> None:
    """Check a comparison before anything is built (names, duration, NMPC sample time).

    Raises
    ------
    ParameterError
        Naming the bad value: an unknown controller, start or integrator, a duration
        that is not a positive number, an NMPC sample time longer than the flight or
        not a multiple of the plant step :data:`~.config.AUTHORS_DT`.
    """
    for c in controllers:
        if c not in CONTROLLERS:
            raise ParameterError("controller", c, "one of " + ", ".join(CONTROLLERS))
    for s in starts:
        if s not in STARTS:
            raise ParameterError("start", s, "one of " + ", ".join(STARTS))
    for i in integrators:
        if i not in ("rk4", "cvodes"):
            raise ParameterError("integrator", i, "'rk4' or 'cvodes'")
    if not (isinstance(duration, (int, float)) and np.isfinite(duration) and duration > 0):
        raise ParameterError("duration", duration, "a finite flight time > 0 s")
    if any(c in NMPC_CONTROLLERS for c in controllers):
        ts = nmpc_config.sample_time
        if ts > duration:
            raise ParameterError("sample_time", ts, f"at most the flight time {duration:g} s")
        m = round(ts / AUTHORS_DT)
        if m < 1 or abs(m * AUTHORS_DT - ts) > 1e-9 * ts:
            raise ParameterError("sample_time", ts, f"a multiple of the plant step {AUTHORS_DT:g} s")
