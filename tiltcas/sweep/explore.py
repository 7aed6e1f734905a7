"""Gait exploration along the directions (23)-(25) to alpha2M of Eq. (26) (Section 5.2.2).

For each (alpha1, alpha3) case of Section 5.1 (:mod:`tiltcas.conditions.families`) the paper walks
three *directions of exploration* in the (alpha2, alpha4) plane outwards from
|alpha2| = 0,

* Eq. (23): alpha4 = -alpha2, alpha2 in [-3/2, 0];
* Eq. (24): alpha4 = -alpha2, alpha2 in [0, 3/2];
* Eq. (25): alpha4 = alpha2,  alpha2 in [0, 1];

and stops at the critical alpha2M of Eq. (26): the largest |alpha2| such that every gait
with a smaller or equal |alpha2| on that direction is stable. Section 6.2 then reports
that for 19 of the 20 cases the admissible set contains the triangle (-1.3, 1.3),
(1.3, -1.3), (1, 1) (:data:`tiltcas.conditions.families.TRIANGLE_62`), the exception being
(alpha1, alpha3) = (0.2, 0.4); the grid over region (22) and that check are
:mod:`tiltcas.sweep.atlas`, built on the configuration and outcomes defined here.

This module is the science and stays serial: the searches are pure functions of the
outcomes known so far (:func:`plan_direction`), and every sweep takes an ``evaluate``
callable that turns gaits into :class:`Outcome` s. Running the simulations in parallel
and keeping them in a results store is the business of :mod:`tiltcas.sweep.executors` and
:mod:`tiltcas.sweep.store`, which build such a callable. :func:`simulate_gaits` is the
serial evaluator (one process, one :class:`~tiltcas.flight.simulator.Simulator`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from tiltcas.allocation.cbf_qp import ALLOCATIONS, CbfLimits
from tiltcas.conditions.families import Case
from tiltcas.errors import ParameterError, SingularGaitError, TiltcasError
from tiltcas.flight.stability import CAUSES
from tiltcas.flight.vehicles import ParameterErrors, SpecParts, VehicleSpec, check_spec
from tiltcas.model.laws import ControlLaw
from tiltcas.model.params import Gains, SimulationConfig, StabilityCriteria, as_gait

__all__ = [
    "Direction",
    "DIRECTIONS",
    "direction",
    "SweepConfig",
    "Outcome",
    "SWEEP_CAUSES",
    "TRANSIENT_CAUSES",
    "is_transient",
    "FlightError",
    "check_outcomes",
    "START_VERDICTS",
    "gait_key",
    "simulate_gaits",
    "DirectionPlan",
    "plan_direction",
    "Exploration",
    "explore",
    "propeller_of",
    "GAIT_DECIMALS",
    "GAIT_COLUMNS",
    "OUTCOME_COLUMNS",
]

Gait = tuple[float, float, float, float]

#: Column names of a gait's four tilt angles in the results store and the 4-D atlas.
GAIT_COLUMNS: tuple[str, ...] = ("alpha1", "alpha2", "alpha3", "alpha4")
#: Column names of an :class:`Outcome`'s verdict and summary, flattened (the results store
#: and the 4-D atlas keep them in this order).
OUTCOME_COLUMNS: tuple[str, ...] = (
    "stable",
    "cause",
    "t_fail",
    "detail",
    "max_phi",
    "max_theta",
    "max_psi",
    "min_varpi1",
    "min_varpi2",
    "min_varpi3",
    "min_varpi4",
    "sign_change",
)
Evaluate = Callable[[Sequence[Gait]], Sequence["Outcome"]]

#: Causes a sweep can record: those of the criterion and two for a flight that could
#: not be simulated (the start could not be built, or the simulator raised).
SWEEP_CAUSES: tuple[str, ...] = (*CAUSES, "start_failed", "simulation_error")

#: Causes that say nothing about the gait, only that this attempt to simulate it failed
#: (the simulator raised: a compile, disk or memory error, ...). An outcome with such a
#: cause is reported by the sweep that met it but never stored nor reused
#: (:mod:`tiltcas.sweep.store`, :class:`tiltcas.sweep.executors.Runner`): a rerun simulates the gait again.
TRANSIENT_CAUSES: tuple[str, ...] = ("simulation_error",)


def is_transient(outcome: Outcome) -> bool:
    """Whether an outcome records a failed attempt (:data:`TRANSIENT_CAUSES`), not a verdict."""
    return outcome.cause in TRANSIENT_CAUSES


class FlightError(TiltcasError):
    """Flights of a sweep raised an error instead of giving a verdict (a bug or the environment).

    Raised by the sweeps once every flight of the call has been tried and every verdict
    stored, so a rerun computes only the failed flights (docs/stability.md).

    Attributes
    ----------
    count : int
        Flights that raised.
    total : int
        Flights tried.
    first : str
        The first error, ``"Type: message"``.
    """

    def __init__(self, count: int, total: int, first: str, kept: str = "") -> None:
        self.count, self.total, self.first = int(count), int(total), " ".join(str(first).split())
        super().__init__(
            f"{self.count} of {self.total} flights raised an error instead of giving a verdict "
            f"(not stored: a rerun simulates them again{'; ' + kept if kept else ''}); "
            f"the first: {self.first}"
        )


def check_outcomes(outcomes: Sequence[Outcome], kept: str = "") -> None:
    """Raise :class:`FlightError` if some outcome records an error (:func:`is_transient`).

    Parameters
    ----------
    outcomes : sequence of Outcome
    kept : str
        What the caller kept of the others, said in the message.
    """
    errors = [o for o in outcomes if is_transient(o)]
    if errors:
        raise FlightError(len(errors), len(outcomes), errors[0].detail, kept)


#: Gaits are rounded to this many decimals (1e-9 rad), so grid values compare exactly.
GAIT_DECIMALS = 9


def _round(x: float) -> float:
    return round(float(x), GAIT_DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0


def gait_key(gait: Sequence[float]) -> str:
    """Canonical text key of a gait (rounded to 1e-9 rad), used by the results store."""
    # A tuple of four finite floats (what results carry) skips the general validation: the
    # store keys every gait it reads and writes (234,000 keys in the vehicle stage), and
    # as_gait's per-entry checks were most of a key's 7.5 us.
    if not (
        type(gait) is tuple and len(gait) == 4 and all(type(a) is float and math.isfinite(a) for a in gait)
    ):
        gait = as_gait(gait)
    a1, a2, a3, a4 = (round(a, GAIT_DECIMALS) + 0.0 for a in gait)
    return f"{a1:.9f},{a2:.9f},{a3:.9f},{a4:.9f}"


# --------------------------------------------------------------------------- directions
#: Most resolution steps of one direction (a finer step is refused before any list is built).
MAX_DIRECTION_STEPS: int = 10_000_000


@dataclass(frozen=True)
class Direction:
    """One direction of exploration, Eqs. (23)-(25).

    Attributes
    ----------
    name : str
        ``"23"``, ``"24"`` or ``"25"`` (the equation number).
    sign : int
        Sign of alpha2 along the direction.
    ratio : float
        alpha4 = ratio * alpha2.
    length : float
        Largest |alpha2| of the direction, rad.
    """

    name: str
    sign: int
    ratio: float
    length: float

    @property
    def equation(self) -> str:
        """e.g. ``"Eq. (23)"``."""
        return f"Eq. ({self.name})"

    def n_steps(self, resolution: float) -> int:
        """Number of resolution steps from |alpha2| = 0 to the end of the direction.

        Raises
        ------
        ParameterError
            If the resolution is not positive or does not divide the length (to 1e-9).
        """
        if not (math.isfinite(resolution) and resolution > 0):
            raise ParameterError("resolution", resolution, "a finite number > 0")
        steps = self.length / resolution
        if not steps <= MAX_DIRECTION_STEPS:
            raise ParameterError(
                "resolution",
                resolution,
                f"a step giving at most {MAX_DIRECTION_STEPS} points on {self.equation} "
                f"(this one gives {steps:.3g})",
            )
        n = round(steps)
        if n < 1 or abs(n * resolution - self.length) > 1e-9:
            raise ParameterError(
                "resolution", resolution, f"a step dividing the length {self.length:g} of {self.equation}"
            )
        return int(n)

    def alpha2(self, k: int, resolution: float) -> float:
        """alpha2 of the k-th point (|alpha2| = k * resolution)."""
        return _round(self.sign * k * resolution)

    def gait(self, case: Case, k: int, resolution: float) -> Gait:
        """The gait of the k-th point of this direction for a case."""
        a2 = self.alpha2(k, resolution)
        return as_gait((case.alpha1, a2, case.alpha3, _round(self.ratio * a2)))


#: The three directions of exploration, Eqs. (23), (24), (25).
DIRECTIONS: tuple[Direction, ...] = (
    Direction("23", -1, -1.0, 1.5),
    Direction("24", +1, -1.0, 1.5),
    Direction("25", +1, +1.0, 1.0),
)


def direction(name: str) -> Direction:
    """Look up a direction by its equation number (``"23"``, ``"24"``, ``"25"``).

    Raises
    ------
    ParameterError
        If the name is unknown.
    """
    for d in DIRECTIONS:
        if d.name == str(name):
            return d
    raise ParameterError("direction", name, "one of " + ", ".join(d.name for d in DIRECTIONS))


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class SweepConfig(SpecParts):
    """Everything a flight's verdict depends on apart from the gait.

    Recorded with every result and hashed into the key of the results store (together
    with the simulator's formulation revision, see :meth:`to_dict`), so results of
    different configurations never mix.

    Attributes
    ----------
    start : str
        Initial condition, a name of :data:`tiltcas.flight.simulator.START_KINDS` (``"paper"``:
        Section 5.3, |varpi| = 300 rad/s; ``"trim"``: hover trim of the gait).
    gains : Gains
        Controller gains (default: the paper's, Section 3.2).
    simulation : SimulationConfig
        Duration, step and integrator.
    criteria : StabilityCriteria
        Thresholds of the one stability criterion.
    spec : VehicleSpec
        The vehicle, whole (default: the paper's case): nominal parameters, the plant that
        flies (:mod:`tiltcas.flight.vehicles`), the design model of the law and the control
        timing; read back as the properties ``vehicle``, ``plant``, ``design``, ``timing``.
    backend : str
        Simulator backend: ``"sx"`` (CasADi virtual machine), ``"compiled"`` (generated C,
        :mod:`tiltcas.codegen`) or ``"auto"`` (compiled if a C compiler is found),
        resolved on construction, so the key records the backend actually used.
    batch : int
        Gaits simulated at once by one ``Simulator.verdicts`` call (CasADi ``map``);
        does not change any result, so it is not part of the key.
    allocation : str
        ``"exact"`` (default, U = Delta^-1 (v - Ma), Eq. (13)) or ``"cbf-qp"``, the QP
        safety filter of :mod:`tiltcas.allocation.cbf_qp` (RK4, the paper's plant and design).
    limits : CbfLimits, optional
        Bounds of ``cbf-qp`` (default :class:`~tiltcas.allocation.cbf_qp.CbfLimits`); must be
        None with ``exact``.
    law : ControlLaw
        The gait law (default the paper's; :mod:`tiltcas.model.laws`). Enters the key only
        when it is not the paper's.

    Notes
    -----
    The spec's ``plant``, ``design``, ``timing`` and the allocation enter :meth:`to_dict` (and so
    the key) only when they differ from the paper's case, so the paper's results keep
    their keys, and a ``cbf-qp`` sweep never reuses exact-FL flights (nor one of other
    bounds).
    """

    start: str = "paper"
    gains: Gains = field(default_factory=Gains)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    criteria: StabilityCriteria = field(default_factory=StabilityCriteria)
    spec: VehicleSpec = field(default_factory=VehicleSpec)
    backend: str = "auto"
    batch: int = 64
    allocation: str = "exact"
    limits: CbfLimits | None = None
    law: ControlLaw = field(default_factory=ControlLaw)

    def __post_init__(self) -> None:
        from tiltcas.flight.simulator import START_KINDS
        from tiltcas.flight.stability import check_judgeable

        check_spec(self.spec)
        if not isinstance(self.law, ControlLaw):
            raise ParameterError("law", self.law, "a tiltcas.model.laws.ControlLaw")
        self.law.check_rate(self.timing.rate)
        self._check_allocation()
        self.timing.check_flight(self.simulation.duration, self.simulation.dt)
        check_judgeable(self.criteria, self.simulation.duration)  # no verdict without a settling window

        if self.start not in START_KINDS:
            raise ParameterError("start", self.start, "one of " + ", ".join(START_KINDS))
        if self.backend == "auto":
            from tiltcas.codegen.backend import auto_backend

            object.__setattr__(self, "backend", auto_backend())
        if self.backend not in ("sx", "compiled"):
            raise ParameterError("backend", self.backend, "'auto', 'sx' or 'compiled'")
        if self.backend == "compiled":  # a bad $TILTCAS_VECTORIZE or lanes fail here, not in every flight
            from tiltcas.codegen.backend import vectorize_policy
            from tiltcas.codegen.vectorize import preferred_lanes

            vectorize_policy()
            preferred_lanes()
        if not isinstance(self.batch, int) or self.batch < 1:
            raise ParameterError("batch", self.batch, "an integer >= 1")

    def with_spec(self, **changes: object) -> SweepConfig:
        """A copy with the spec's fields changed (``plant=``, ``design=``, ...)."""
        return dataclasses.replace(self, spec=dataclasses.replace(self.spec, **changes))

    def _check_allocation(self) -> None:
        """Refuse a ``cbf-qp`` configuration the cbf-qp flight cannot fly (before any flight)."""
        if self.allocation not in ALLOCATIONS:
            raise ParameterError("allocation", self.allocation, "one of " + ", ".join(ALLOCATIONS))
        if self.allocation == "exact":
            if self.limits is not None:
                raise ParameterError("limits", self.limits, "None with allocation 'exact'")
            return
        if self.law.name != "paper":
            raise ParameterError("law", self.law.name, "'paper' with the cbf-qp allocation")
        if self.limits is None:
            object.__setattr__(self, "limits", CbfLimits())
        if not isinstance(self.limits, CbfLimits):
            raise ParameterError("limits", self.limits, "a CbfLimits")
        if self.simulation.integrator != "rk4":
            raise ParameterError(
                "integrator",
                self.simulation.integrator,
                "'rk4' (the cbf-qp allocation runs in the fixed-step loop)",
            )
        if not self.plant.is_paper or self.design != "paper" or self.timing.discrete:
            raise ParameterError(
                "allocation",
                "cbf-qp",
                "the paper's plant, design and continuous law (the cbf-qp flight "
                "does not take the plant options)",
            )
        if self.start == "paper":  # the same start for every gait: check it once, here
            from tiltcas.flight.starts import paper_initial_state

            self.limits.check_start(paper_initial_state()[18:22])

    def to_dict(self) -> dict:
        """JSON-ready description (every field except ``batch``).

        It also records :data:`tiltcas.flight.simulator.SIMULATOR_REVISION`, the revision of the
        closed-loop formulation, so results of an older formulation get another key.
        """
        from tiltcas.flight import simulator as simulate

        d = {
            "simulator_revision": int(simulate.SIMULATOR_REVISION),
            "start": self.start,
            "gains": dataclasses.asdict(self.gains),
            "simulation": dataclasses.asdict(self.simulation),
            "criteria": dataclasses.asdict(self.criteria),
            "vehicle": dataclasses.asdict(self.vehicle),
            "backend": self.backend,
        }
        if not self.plant.is_paper:
            d["plant"] = self.plant.to_dict()
        if self.design != "paper":
            d["design"] = self.design
        if self.timing.discrete:
            d["timing"] = self.timing.to_dict()
        if self.allocation != "exact":
            d["allocation"] = {"allocation": self.allocation, "limits": self.limits.to_dict()}
        if self.law.name != "paper":
            d["law"] = self.law.to_dict()
        return json.loads(json.dumps(d))  # tuples -> lists

    def key(self) -> str:
        """Content hash of :meth:`to_dict` (16 hex digits), the store's configuration key."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def label(self) -> str:
        """Short description, e.g. ``start=paper kp=(1,1,1) T=20s``."""
        g = self.gains
        extra = ""
        if not self.plant.is_paper or self.design != "paper" or self.timing.discrete:
            extra = f" plant={self.plant.model} design={self.design}"
            if self.timing.discrete:
                extra += f" rate={self.timing.rate:g}Hz"
        if self.law.name != "paper":
            extra += f" law={self.law.name}"
        if self.allocation != "exact":
            lim = self.limits
            extra += (
                f" allocation=cbf-qp varpi=[{lim.varpi_min:g},{lim.varpi_max:g}]"
                f" u_max={lim.u_max:g} gamma={lim.gamma:g}"
            )
        return (
            f"start={self.start} kp=({g.kp1[0]:g},{g.kp2[0]:g},{g.kp3[0]:g}) T={self.simulation.duration:g}s"
            + extra
        )


# --------------------------------------------------------------------------- outcomes
@dataclass(frozen=True)
class Outcome:
    """Summary of one gait's flight, what the results store keeps.

    Attributes
    ----------
    gait : tuple of 4 float
        Tilt angles, rad.
    stable : bool
        Verdict of the criterion.
    cause : str or None
        One of :data:`SWEEP_CAUSES`, None when stable.
    t_fail : float or None
        Time of the first event, s.
    detail : str
        Which propeller or output failed, with its value.
    max_abs_attitude : tuple of 3 float
        Largest |phi|, |theta|, |psi| up to the event, rad (NaN if not simulated).
    min_abs_varpi : tuple of 4 float
        Smallest |varpi_i| up to the event, rad/s (NaN if not simulated).
    sign_change : bool
        Whether a propeller speed left the required sign pattern.
    """

    gait: Gait
    stable: bool
    cause: str | None = None
    t_fail: float | None = None
    detail: str = ""
    max_abs_attitude: tuple[float, float, float] = (math.nan,) * 3
    min_abs_varpi: tuple[float, float, float, float] = (math.nan,) * 4
    sign_change: bool = False

    @property
    def propeller(self) -> int | None:
        """The propeller (1-4) named by the verdict's detail, if any."""
        return propeller_of(self.detail)

    @property
    def reason(self) -> str:
        """``"stable"`` or e.g. ``"sign_change (varpi3)"``."""
        if self.stable:
            return "stable"
        p = self.propeller
        return f"{self.cause}" + (f" (varpi{p})" if p else "")


def propeller_of(detail: str) -> int | None:
    """The propeller number in a verdict detail such as ``"varpi3 = -12 rad/s"``."""
    m = re.search(r"varpi(\d)", detail or "")
    return int(m.group(1)) if m else None


_SIMULATORS: dict[tuple, object] = {}
#: The key of the simulators shared by plant variants (any active errors: see ``_simulator``).
_ANY_ERRORS = ParameterErrors((("m", 1e-300),))


def _simulator(config: SweepConfig):
    """A cached :class:`~tiltcas.flight.simulator.Simulator` for the configuration (one per process)."""
    from tiltcas.flight.simulator import Simulator

    key = (config.spec, config.criteria, config.backend, config.law)
    if key not in _SIMULATORS:
        # Plant variants (a robust sweep) differ only in run-time numbers: one built loop
        # serves them all (Simulator.with_plant_errors), built for the first variant seen.
        shared = None
        if config.plant.errors.active:
            plant = dataclasses.replace(config.plant, errors=_ANY_ERRORS)
            shared = (
                dataclasses.replace(config.spec, plant=plant),
                config.criteria,
                config.backend,
                config.law,
            )
        if shared is not None and shared in _SIMULATORS:
            _SIMULATORS[key] = _SIMULATORS[shared].with_plant_errors(config.plant.errors)
        else:
            _SIMULATORS[key] = Simulator(
                config.spec, None, config.criteria, backend=config.backend, law=config.law
            )
            if shared is not None:
                _SIMULATORS[shared] = _SIMULATORS[key]
    if config.allocation == "cbf-qp":
        from tiltcas.allocation.flight import CbfSimulator

        ckey = (*key, "cbf-qp")
        if ckey not in _SIMULATORS:
            _SIMULATORS[ckey] = CbfSimulator(_SIMULATORS[key])
        return _SIMULATORS[ckey]
    return _SIMULATORS[key]


def _run_batch(sim, config: SweepConfig, gaits, x0s, threads: int, record_every: int):
    """The flights of the configuration's allocation: results (cbf-qp) or summaries.

    Both have ``verdict``, ``max_abs_attitude``, ``min_abs_varpi`` and ``sign_change``.
    """
    if config.allocation == "cbf-qp":
        flights = sim.run_batch(
            gaits,
            config.limits,
            config.gains,
            x0s,
            config.simulation,
            threads=threads,
            record_every=record_every,
        )
        return [f.result for f in flights]
    if hasattr(sim, "verdicts"):  # only the verdicts and summaries: no series, no FlightResult
        return sim.verdicts(gaits, config.gains, x0s, config.simulation, threads=threads)
    return sim.run_batch(
        gaits, config.gains, x0s, config.simulation, threads=threads, record_every=record_every
    )


def _failed(gait: Gait, cause: str, exc: BaseException) -> Outcome:
    return Outcome(gait, False, cause, None, f"{type(exc).__name__}: {exc}"[:500])


#: Exceptions of a start that are a verdict on the gait (``start_failed``): the start is
#: refused (no hover trim with the required signs, a start outside the cbf-qp bounds) or
#: its trim matrix is singular. Any other exception of a start is an error (a bug or the
#: environment), recorded as ``simulation_error`` like one raised by the simulator.
START_VERDICTS: tuple[type[BaseException], ...] = (ParameterError, SingularGaitError, np.linalg.LinAlgError)


def simulate_gaits(gaits: Sequence[Sequence[float]], config: SweepConfig, threads: int = 1) -> list[Outcome]:
    """Simulate gaits serially (in batches of ``config.batch``) and summarise each flight.

    A gait whose start cannot be built (e.g. no hover trim) is recorded with cause
    ``start_failed`` (a verdict, :data:`START_VERDICTS`), one whose simulation (or start)
    raises any other exception with ``simulation_error``; neither stops the others.
    ``simulation_error`` is an error, not a verdict (:data:`TRANSIENT_CAUSES`): it is
    returned, so the sweep reports it (:func:`check_outcomes`), but never stored.

    Parameters
    ----------
    gaits : sequence of gaits
        Tilt angles (alpha1..alpha4), rad.
    config : SweepConfig
        Start, gains, duration, thresholds.
    threads : int
        Threads of the simulator's ``map`` (1 inside worker processes).

    Returns
    -------
    list of Outcome
        One per gait, in order.
    """
    from tiltcas.flight.starts import initial_states

    sim = _simulator(config)
    todo: list[tuple[int, Gait, np.ndarray]] = []
    out: list[Outcome | None] = [None] * len(gaits)
    checked = [as_gait(g) for g in gaits]
    try:  # every start in one batch (the trims solved together), each as initial_state gives it
        starts: list = initial_states(config.start, checked, config.vehicle)
    except Exception as exc:  # noqa: BLE001 - e.g. an unknown start: each gait records it, as before
        starts = [exc] * len(checked)
    for i, (gait, x0) in enumerate(zip(checked, starts, strict=True)):
        try:
            if isinstance(x0, BaseException):
                raise x0
            x0 = np.asarray(x0, float)
            if config.limits is not None:  # cbf-qp: a start outside the bounds cannot be flown
                config.limits.check_start(x0[18:22])
            todo.append((i, gait, x0))
        except START_VERDICTS as exc:  # the gait has no start: a verdict
            out[i] = _failed(gait, "start_failed", exc)
        except Exception as exc:  # noqa: BLE001 - an error, reported by the sweep, never stored
            out[i] = _failed(gait, "simulation_error", exc)
    # The whole simulation length is one chunk of samples kept: only the summaries are needed.
    keep = config.simulation.n_steps + 1
    for j in range(0, len(todo), config.batch):
        part = todo[j : j + config.batch]
        try:
            results = _run_batch(sim, config, [p[1] for p in part], [p[2] for p in part], threads, keep)
        except Exception:  # noqa: BLE001 - retry one by one to isolate the failing gait
            results = None
        for n, (i, gait, x0) in enumerate(part):
            try:
                r = results[n] if results is not None else _run_batch(sim, config, [gait], [x0], 1, keep)[0]
            except Exception as exc:  # noqa: BLE001 - recorded, the sweep goes on
                out[i] = _failed(gait, "simulation_error", exc)
                continue
            v = r.verdict
            out[i] = Outcome(
                gait,
                bool(v.stable),
                v.cause,
                None if v.t_fail is None else float(v.t_fail),
                v.detail,
                tuple(float(a) for a in r.max_abs_attitude),
                tuple(float(a) for a in r.min_abs_varpi),
                bool(r.sign_change),
            )
    return [o for o in out if o is not None]


# --------------------------------------------------------------------------- Eq. (26)
@dataclass(frozen=True)
class DirectionPlan:
    """State of the search along one direction, given the outcomes known so far.

    Attributes
    ----------
    done : bool
        Whether alpha2M is determined.
    last_stable : int or None
        Index k (|alpha2| = k * resolution) of alpha2M; None if alpha2 = 0 is unstable.
    first_unstable : int or None
        Index of the unstable gait that ends the search; None if the whole direction is stable.
    need : tuple of int
        Indices to evaluate next (empty when done).
    """

    done: bool
    last_stable: int | None
    first_unstable: int | None
    need: tuple[int, ...] = ()


def plan_direction(
    n: int, known: Mapping[int, bool], method: str = "bisect", coarse: int = 5, lookahead: int = 1
) -> DirectionPlan:
    """Next step of the search for alpha2M on one direction (Eq. (26)); a pure function.

    ``method="scan"`` evaluates k = 0, 1, 2, ... until the first unstable gait, exactly
    as Eq. (26) reads. ``method="bisect"`` scans every ``coarse``-th index (and the last)
    and bisects between the last stable and the first unstable coarse point. It assumes
    no unstable gait hides between two stable coarse points; where that holds it gives
    the scan's answer with fewer flights (``tests/test_gait.py`` checks it does).

    Parameters
    ----------
    n : int
        Last index of the direction (its length / resolution).
    known : mapping of int to bool
        Stability of the indices evaluated so far (others are ignored).
    method : str
        ``"scan"`` or ``"bisect"``.
    coarse : int
        Stride of the coarse pass, in resolution steps (bisect only).
    lookahead : int
        Points requested at a time by the scans (more: fewer rounds, maybe wasted flights).

    Returns
    -------
    DirectionPlan
    """
    if method not in ("scan", "bisect"):
        raise ParameterError("method", method, "'scan' or 'bisect'")
    if coarse < 1 or lookahead < 1:
        raise ParameterError("coarse/lookahead", (coarse, lookahead), "integers >= 1")
    stride = 1 if method == "scan" else coarse
    points = list(range(0, n + 1, stride))
    if points[-1] != n:
        points.append(n)
    for pos, k in enumerate(points):
        if k not in known:
            return DirectionPlan(False, None, None, tuple(points[pos : pos + lookahead]))
        if not known[k]:
            break
    else:
        return DirectionPlan(True, n, None)
    if pos == 0:
        return DirectionPlan(True, None, 0)
    lo, hi = points[pos - 1], k
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if mid not in known:
            return DirectionPlan(False, None, None, (mid,))
        lo, hi = (mid, hi) if known[mid] else (lo, mid)
    return DirectionPlan(True, lo, hi)


@dataclass(frozen=True)
class Exploration:
    """Result of the search along one direction for one case (Eq. (26)).

    Attributes
    ----------
    case : Case
    direction : Direction
    resolution : float
        Step of |alpha2|, rad.
    method : str
        ``"scan"`` or ``"bisect"``.
    alpha2M : float or None
        The critical alpha2 of Eq. (26) (signed); None if alpha2 = 0 is already unstable.
    first_unstable : Outcome or None
        The unstable gait that ends the search (its cause says why); None if the whole
        direction is stable.
    n_evaluated : int
        Distinct gaits the search looked at.
    """

    case: Case
    direction: Direction
    resolution: float
    method: str
    alpha2M: float | None
    first_unstable: Outcome | None
    n_evaluated: int

    @property
    def alpha4M(self) -> float | None:
        """alpha4 at alpha2M."""
        return None if self.alpha2M is None else _round(self.direction.ratio * self.alpha2M)

    @property
    def reached_end(self) -> bool:
        """True if every gait of the direction is stable."""
        return self.first_unstable is None

    def to_dict(self) -> dict:
        """JSON-ready summary (the contract of ``tiltcas explore --json``)."""
        u = self.first_unstable
        return {
            "direction": self.direction.name,
            "equation": self.direction.equation,
            "alpha2M": self.alpha2M,
            "alpha4M": self.alpha4M,
            "reached_end": self.reached_end,
            "first_unstable_alpha2": None if u is None else u.gait[1],
            "cause": None if u is None else u.cause,
            "propeller": None if u is None else u.propeller,
            "t_fail": None if u is None else u.t_fail,
            "detail": "" if u is None else u.detail,
            "n_evaluated": self.n_evaluated,
        }


def explore(
    cases: Sequence[Case],
    evaluate: Evaluate,
    resolution: float = 0.01,
    directions: Sequence[Direction] = DIRECTIONS,
    method: str = "bisect",
    coarse: int = 5,
    lookahead: int = 1,
) -> list[Exploration]:
    """alpha2M of Eq. (26) for every case and direction, searched in rounds.

    Each round asks every unfinished search for its next gaits (:func:`plan_direction`),
    evaluates all of them with one call of ``evaluate`` (so an executor can run them in
    parallel), and feeds the outcomes back.

    Parameters
    ----------
    cases : sequence of Case
        (alpha1, alpha3) cases, e.g. :func:`tiltcas.conditions.families.all_cases`.
    evaluate : callable
        Gaits to outcomes (e.g. ``lambda g: simulate_gaits(g, config)`` or a
        :class:`tiltcas.sweep.executors.Runner`).
    resolution : float
        Step of |alpha2|, rad (default 0.01).
    directions : sequence of Direction
        Default: Eqs. (23)-(25).
    method, coarse, lookahead :
        See :func:`plan_direction`.

    Returns
    -------
    list of Exploration
        Case by case, direction by direction.

    Raises
    ------
    FlightError
        If a flight raised instead of giving a verdict (no alpha2M is built on it).
    """
    searches = [(c, d, d.n_steps(resolution)) for c in cases for d in directions]
    known: list[dict[int, Outcome]] = [{} for _ in searches]
    while True:
        plans = [
            plan_direction(n, {k: o.stable for k, o in kn.items()}, method, coarse, lookahead)
            for (_, _, n), kn in zip(searches, known, strict=True)
        ]
        asks = [
            (i, k, searches[i][1].gait(searches[i][0], k, resolution))
            for i, p in enumerate(plans)
            for k in p.need
        ]
        if not asks:
            break
        outcomes = list(evaluate([g for _, _, g in asks]))
        if len(outcomes) != len(asks):
            raise TiltcasError(f"evaluate returned {len(outcomes)} outcomes for {len(asks)} gaits")
        check_outcomes(outcomes)  # no alpha2M is built on an error
        for (i, k, _), o in zip(asks, outcomes, strict=True):
            known[i][k] = o
    results = []
    for (case, d, _), kn, p in zip(searches, known, plans, strict=True):
        results.append(
            Exploration(
                case,
                d,
                float(resolution),
                method,
                None if p.last_stable is None else d.alpha2(p.last_stable, resolution),
                None if p.first_unstable is None else kn[p.first_unstable],
                len(kn),
            )
        )
    return results
