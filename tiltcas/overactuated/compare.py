"""The comparison of Section 6.3: the same task flown by every controller, two integrators.

Task: regulate attitude and altitude to zero (Section 5.3) from

* ``paper``: the start of Section 5.3 (level, at rest, |varpi_i| = 300 rad/s with the
  required signs, untilted rotors for the eight-input controllers);
* ``perturbed``: the same with the initial attitude :data:`PERTURBED_ATTITUDE`; the
  paper's start is symmetric (equal speeds, zero tilt) and never excites the tilt
  channels of the eight-input controllers, this one does.

Controllers (those of :data:`tiltcas.overactuated.controllers.CONTROLLERS` that fly in
``compare``): the gait FL of :mod:`tiltcas.flight.simulator` with the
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
from tiltcas.flight.stability import check_judgeable, wrap_angle
from tiltcas.flight.vehicles import VehicleSpec, check_spec
from tiltcas.model.dynamics import plant_state
from tiltcas.model.laws import ControlLaw, default_gains
from tiltcas.model.params import (
    PAPER_INITIAL_SPEED,
    REQUIRED_SIGNS,
    Gains,
    SimulationConfig,
    StabilityCriteria,
    Vehicle,
)
from tiltcas.overactuated.config import AUTHORS_DT, AllocationLimits, NMPCConfig
from tiltcas.overactuated.controllers import BuildContext, Controller
from tiltcas.overactuated.controllers import controller as controller_entry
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
    "DEFAULT_CONTROLLERS",
    "STARTS",
    "PERTURBED_ATTITUDE",
    "Run",
    "Comparison",
    "GAIT_DT",
    "validate_plan",
]

#: Initial attitude (phi, theta, psi) of the perturbed start, rad.
PERTURBED_ATTITUDE: tuple[float, float, float] = (0.2, -0.15, 0.1)
#: Names of the initial conditions.
STARTS: tuple[str, ...] = ("paper", "perturbed")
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
    spec : VehicleSpec
        The vehicle, whole (:mod:`tiltcas.flight.vehicles`; default: the paper's case): its
        plant flies every controller, its design model is every controller's, its timing
        samples the controllers (see :mod:`~.vehicle_compare`). Its nominal vehicle is
        read back as ``vehicle``.
    criteria : StabilityCriteria
    nmpc_config : NMPCConfig, optional
        Formulation of the NMPC (its ``solver`` is overridden by the controller name).
    limits : AllocationLimits, optional
        Bounds of the QP allocation (default :class:`AllocationLimits`).
    compiled : bool
        Compile the NMPC derivatives (see :class:`~.nmpc.NMPC`).
    law : ControlLaw
        The law of the four-input gait rows (``gait1``, ``gait2``): the paper's (default),
        ``integral`` or ``indi`` (:mod:`tiltcas.model.laws`). The eight-input controllers keep
        their own laws.
    gait_gains : Gains, optional
        Gains of the gait rows (default: the paper's for the paper law, the pole placement
        of :func:`tiltcas.model.laws.default_gains` for the others).
    """

    def __init__(
        self,
        spec: VehicleSpec = VehicleSpec(),
        criteria: StabilityCriteria = StabilityCriteria(),
        nmpc_config: NMPCConfig | None = None,
        limits: AllocationLimits | None = None,
        compiled: bool = False,
        law: ControlLaw = ControlLaw(),
        gait_gains: Gains | None = None,
    ) -> None:
        if not isinstance(law, ControlLaw):
            raise ParameterError("law", law, "a tiltcas.model.laws.ControlLaw")
        self.law = law
        self.gait_gains = default_gains(law.name)[0] if gait_gains is None else gait_gains
        self.spec = check_spec(spec)
        self.criteria, self.compiled = criteria, compiled
        self.nmpc_config = NMPCConfig() if nmpc_config is None else nmpc_config
        self.limits = AllocationLimits() if limits is None else limits
        self._cache: dict[str, object] = {}

    @property
    def vehicle(self) -> Vehicle:
        """The spec's nominal vehicle."""
        return self.spec.vehicle

    def __getstate__(self) -> dict:
        """Pickled without the built controllers (a worker process builds its own)."""
        state = dict(self.__dict__)
        state["_cache"] = {}
        return state

    def _get(self, key: str, factory):
        if key not in self._cache:
            self._cache[key] = factory()
        return self._cache[key]

    def context(self) -> BuildContext:
        """What the registry's factories build a controller with: the spec and these settings."""
        return BuildContext(
            self.spec, self.criteria, self.nmpc_config, self.limits, self.compiled, law=self.law
        )

    def built(self, entry: Controller) -> object:
        """The controller of ``entry``, built once (:meth:`Controller.build`; alike ones shared)."""
        return self._get(entry.cache_key, lambda: entry.build("compare", self.context()))

    def build_all(self, controllers: Sequence[str]) -> None:
        """Build the controllers of ``controllers`` now (each once; :meth:`built`)."""
        for c in controllers:
            self.built(controller_entry(c, "compare"))

    def _sampled_loop(self):
        from tiltcas.overactuated.simulate import SampledLoop

        plant = self.context().oa_plant()
        timing = self.spec.timing if self.spec.timing.discrete else None
        return self._get("sampled", lambda: SampledLoop(self.vehicle, self.criteria, plant, timing))

    def start_state(self, controller: str, start: str) -> np.ndarray:
        """The initial state of a flight (22 plant states for the gait FL, else 26)."""
        gait = controller_entry(controller, "compare").family == "gait"
        return _gait_x0(start) if gait else oa_start_state(start)

    def fly(
        self, controller: str, start: str, integrator: str, duration: float, x0: np.ndarray | None = None
    ) -> OAFlight:
        """One flight.

        Parameters
        ----------
        controller : str
            A controller of ``compare`` in :data:`tiltcas.overactuated.controllers.CONTROLLERS`.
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

        Raises
        ------
        ParameterError
            A ``duration`` shorter than the criteria's settling window (no verdict without one,
            :func:`~tiltcas.flight.stability.check_judgeable`).
        """
        check_judgeable(self.criteria, duration)
        entry = controller_entry(controller, "compare")
        if start not in STARTS:
            raise ParameterError("start", start, "one of " + ", ".join(STARTS))
        x0 = self.start_state(controller, start) if x0 is None else np.asarray(x0, float)
        if entry.family == "gait":
            sim = self.built(entry)
            cfg = SimulationConfig(duration=duration, dt=GAIT_DT, integrator=integrator)
            return OAFlight.from_gait(controller, sim.run(entry.gait, self.gait_gains, x0, cfg))
        cfg = SimulationConfig(duration=duration, dt=AUTHORS_DT, integrator=integrator, chunk=0.5)
        if entry.family == "fl":
            loop = self.built(entry)
            gains = entry.oa_gains()
            if self.spec.timing.discrete:  # the law sampled at the control rate, U held
                from tiltcas.overactuated.simulate import SampledFL

                ctrl = SampledFL(loop, loop.parameters(gains), 1.0 / self.spec.timing.rate)
                return self._sampled_loop().run(ctrl, x0, cfg, name=controller)
            return loop.run(x0, gains, cfg, name=controller)
        loop = self._sampled_loop()
        ctrl = self.built(entry)  # the QP allocation's FL or the NMPC, sampled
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
        entry = controller_entry(controller, "compare")
        if entry.family == "gait":
            sim = self.built(entry)
            if sim.closed_loop is None:  # a real vehicle: the extended loop's Jacobian
                from tiltcas.overactuated.vehicle_compare import gait_jacobians

                return gait_jacobians(sim, controller, flight, idx)

            def factory():
                xs = ca.SX.sym("x", sim.closed_loop.size1_in(1))
                a, gv = ca.SX.sym("alpha", 4), ca.SX.sym("gains", 12)
                xdot = sim.closed_loop(0.0, xs, a, gv, ca.DM.zeros(4))[0]
                return ca.Function("gait_cl_jac", [xs, a, gv], [ca.jacobian(xdot, xs)])

            fn = self._get("jac_gait", factory)
            gait = np.asarray(entry.gait, float)
            args = (x.T, gait, self.gait_gains.as_vector())
        elif entry.family == "fl" and not self.spec.timing.discrete:
            loop = self.built(entry)

            def factory():
                xs, ps = ca.SX.sym("x", N_X), ca.SX.sym("p", loop.n_p)
                return ca.Function("oa_fl_jac", [xs, ps], [ca.jacobian(loop.closed_loop(xs, ps)[0], xs)])

            fn = self._get(f"jac_{entry.outputs}", factory)
            args = (x.T, loop.parameters(entry.oa_gains()))
        else:

            def factory():
                from tiltcas.overactuated.plant import build_oa_plant

                plant = build_oa_plant(self.vehicle, self.spec.plant)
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
        own_states = controller_entry(c, "compare").family == "gait" and self.law.name != "paper"
        # A gait row under the integral or INDI law: the law's own states (integrators,
        # filters) are not in the flight's samples, so the Jacobian of the ODE the
        # integrator steps is not formed here; the perturbed rerun is still flown.
        if integ == "rk4" and not own_states:
            f = base.flight
            idx = sample_indices(len(f.t))
            gait = controller_entry(c, "compare").family == "gait"
            h = GAIT_DT if gait else AUTHORS_DT
            if gait and self.spec.timing.discrete:  # the RK4 substep of a period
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
        check_judgeable(self.criteria, duration)  # before any flight, as simulate and the sweeps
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
        pool = _rerun_pool(self, n_pool, controllers) if n_pool > 0 else None
        runs, pending = [], []
        try:
            if pool is not None:
                # Build here while the workers start and build theirs, and fly only once they
                # are ready: a worker's start (imports, builds) beside the first flights took
                # the CPU they were timed on (docs/overactuated.md, "start-dependent time").
                ready = [pool.submit(_worker_ready) for _ in range(n_pool)]
                self.build_all(controllers)
                for r in ready:
                    r.result()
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


def _init_rerun_worker(parent: int, comparison: Comparison, controllers: tuple[str, ...] = ()) -> None:
    from tiltcas.processes import die_with_parent

    global _WORKER_COMPARISON
    die_with_parent(parent)
    _WORKER_COMPARISON = comparison
    comparison.build_all(controllers)  # before the first task: the parent waits for it


def _worker_ready() -> bool:
    """A task that returns once the worker has started and built its controllers."""
    return _WORKER_COMPARISON is not None


def _fly_in_worker(c: str, start: str, integ: str, duration: float, x0: np.ndarray) -> OAFlight:
    assert _WORKER_COMPARISON is not None
    return _WORKER_COMPARISON.fly(c, start, integ, duration, x0=x0)


def _rerun_pool(comparison: Comparison, n: int, controllers: Sequence[str] = ()):
    """Worker processes for the perturbed reruns (``spawn``: no CasADi state is forked).

    Each worker builds ``controllers`` in its initializer, before its first task.
    """
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(
        n,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_rerun_worker,
        initargs=(os.getpid(), comparison, tuple(controllers)),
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
    entries = [controller_entry(c, "compare") for c in controllers]
    for s in starts:
        if s not in STARTS:
            raise ParameterError("start", s, "one of " + ", ".join(STARTS))
    for i in integrators:
        if i not in ("rk4", "cvodes"):
            raise ParameterError("integrator", i, "'rk4' or 'cvodes'")
    if not (isinstance(duration, (int, float)) and np.isfinite(duration) and duration > 0):
        raise ParameterError("duration", duration, "a finite flight time > 0 s")
    if any(e.family == "nmpc" for e in entries):
        ts = nmpc_config.sample_time
        if ts > duration:
            raise ParameterError("sample_time", ts, f"at most the flight time {duration:g} s")
        m = round(ts / AUTHORS_DT)
        if m < 1 or abs(m * AUTHORS_DT - ts) > 1e-9 * ts:
            raise ParameterError("sample_time", ts, f"a multiple of the plant step {AUTHORS_DT:g} s")
