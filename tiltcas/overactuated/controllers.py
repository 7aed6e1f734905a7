"""The one registry of controllers: name -> factory, description, where it flies, which options apply.

``tiltcas compare`` (:class:`~tiltcas.overactuated.compare.Comparison`), ``tiltcas track
--compare`` (:mod:`tiltcas.overactuated.track_compare`) and the reproduce stages find a
controller here by its name; nothing else tests names. An entry says

* what the controller is (``family``: the gait FL with a fixed gait, the position gait law
  with a moving gait, the eight-input FL with the pseudo-inverse, the eight-input FL with
  the bounded QP allocation, or the NMPC) and its settings (gait, outputs, gains, solver);
* which commands fly it (:data:`COMMANDS`) and, per command, which options apply to it
  (:data:`OPTIONS`);
* how it is built: :meth:`Controller.build` calls the family's factory for the command,
  with a :class:`BuildContext` (the vehicle spec and the comparison's settings).

Adding a controller
-------------------
Add one :class:`Controller` to :data:`CONTROLLERS`. A new member of an existing family
needs nothing else: ``Comparison.fly`` and the tracking comparison fly it by its family.
A new family needs a factory per command in :data:`FACTORIES` and a branch that flies
it in those two places.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from tiltcas.errors import ParameterError
from tiltcas.flight.vehicles import VehicleSpec
from tiltcas.model.laws import ControlLaw
from tiltcas.model.params import GAIT_1, GAIT_2, Gains, StabilityCriteria
from tiltcas.overactuated.config import QP_SAMPLE_TIME, AllocationLimits, NMPCConfig, OAGains
from tiltcas.track.reference import PositionReference

__all__ = [
    "COMMANDS",
    "CONDENSED_MAX_HORIZON",
    "FASTEST_RTI",
    "FAMILIES",
    "OPTIONS",
    "BuildContext",
    "Controller",
    "CONTROLLERS",
    "FACTORIES",
    "controller",
    "names",
]

#: The commands that fly controllers of the registry.
COMMANDS: tuple[str, ...] = ("compare", "track")
#: What a controller is. ``gait``: the four-input gait FL (Eqs. (9)-(15)) with a fixed gait;
#: ``gait_position``: the position gait law with a moving gait (tracking only); ``fl``: the
#: eight-input FL with the Moore-Penrose pseudo-inverse; ``qp``: the eight-input FL with the
#: bounded QP allocation; ``nmpc``: the nonlinear MPC.
FAMILIES: tuple[str, ...] = ("gait", "gait_position", "fl", "qp", "nmpc")
#: Options a controller may take in a command. ``timing``: a sampled control timing
#: (``--control-rate``) flies it; ``nmpc``: the NMPC settings (``--horizon``, ``--sample-time``,
#: ...); ``limits``: the bounds of the QP allocation; ``cbf-qp``: the cbf-qp safety filter
#: (``compare --allocation cbf-qp``); ``compiled``: compiled NMPC derivatives.
OPTIONS: tuple[str, ...] = ("timing", "nmpc", "limits", "cbf-qp", "compiled")
#: The ``solver`` of a registry entry that means "the fastest verified real-time iteration
#: for the horizon" (:func:`fastest_rti`): the entry ``nmpc``.
FASTEST_RTI: str = "rti_fastest"
#: The longest horizon at which the condensed RTI (``rti_condensed``: qpOASES on the
#: condensed QP) takes less time per step than HPIPM's (``rti_hpipm``); beyond it HPIPM's
#: O(N) Riccati recursion wins over the O(N^2) condensing and O(N^3) dense factorisation.
#: Measured by ``benchmarks/bench_overactuated.py --crossover`` (docs/overactuated.md,
#: "Which variant for which horizon").
CONDENSED_MAX_HORIZON: int = 24


def fastest_rti(horizon: int) -> str:
    """The fastest verified RTI solver for ``horizon``.

    ``rti_condensed`` up to :data:`CONDENSED_MAX_HORIZON`, ``rti_hpipm`` beyond.
    """
    return "rti_condensed" if int(horizon) <= CONDENSED_MAX_HORIZON else "rti_hpipm"


@dataclass(frozen=True)
class BuildContext:
    """What a factory needs: the vehicle and the settings of the comparison.

    Attributes
    ----------
    spec : VehicleSpec
        The vehicle: its plant flies, its design model is the controller's.
    criteria : StabilityCriteria
    nmpc_config : NMPCConfig
        The NMPC's formulation (its ``solver`` is the entry's).
    limits : AllocationLimits
        Bounds of the QP allocation.
    compiled : bool
        Compile the NMPC derivatives.
    reference : PositionReference, optional
        The time-varying position reference of the tracking comparison.
    tilt_rate_max : float
        The position gait law's tilt-rate bound in the tracking comparison, rad/s.
    law : ControlLaw
        The law of the four-input gait rows (family ``gait``; default the paper's).
    """

    spec: VehicleSpec = field(default_factory=VehicleSpec)
    criteria: StabilityCriteria = field(default_factory=StabilityCriteria)
    nmpc_config: NMPCConfig = field(default_factory=NMPCConfig)
    limits: AllocationLimits = field(default_factory=AllocationLimits)
    compiled: bool = False
    reference: PositionReference | None = None
    tilt_rate_max: float = 2.0
    law: ControlLaw = field(default_factory=ControlLaw)

    def oa_design(self) -> dict:
        """The design keywords of the eight-input controllers: the spec's model (rigid: with its J_r)."""
        s = self.spec
        return {"design": s.design, "rotor_inertia": s.plant.rotor_inertia if s.design == "rigid" else 0.0}

    def oa_plant(self) -> object:
        """The eight-input plant that flies: None (the paper's, the loops' default) or the spec's."""
        from tiltcas.overactuated.plant import build_oa_plant

        s = self.spec
        return None if s.plant.is_paper else build_oa_plant(s.vehicle, s.plant)

    def sample_time(self) -> float:
        """The QP allocation's sample time: 1 ms, or the period of a sampled control timing."""
        tm = self.spec.timing
        return QP_SAMPLE_TIME if not tm.discrete else 1.0 / float(tm.rate)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Controller:
    """One controller of the registry.

    Attributes
    ----------
    name : str
        The name users type (``--controllers``, ``--compare``) and the JSON keeps.
    description : str
        One line, shown by ``tiltcas compare --help``.
    family : str
        One of :data:`FAMILIES`.
    options : mapping
        Per command of :data:`COMMANDS` that flies it, the options of :data:`OPTIONS` that
        apply to it there.
    gait : tuple of 4 float, optional
        The fixed gait (family ``gait``).
    outputs : str, optional
        FL outputs, ``"position_attitude"`` or ``"attitude_altitude"`` (families ``fl``, ``qp``).
    gains : str
        ``"authors"`` (the authors' eight-input gains) or ``"gait"`` (the paper's gait gains
        mapped, :meth:`OAGains.from_gait_gains`), family ``fl``.
    solver : str, optional
        The NMPC solver (family ``nmpc``), a :attr:`NMPCConfig.solver`, or
        :data:`FASTEST_RTI`: the fastest verified real-time iteration for the horizon
        (:meth:`nmpc_solver`).
    """

    name: str
    description: str
    family: str
    options: Mapping[str, tuple[str, ...]]
    gait: tuple[float, float, float, float] | None = None
    outputs: str | None = None
    gains: str = "authors"
    solver: str | None = None

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ParameterError("family", self.family, "one of " + ", ".join(FAMILIES))
        for c, opts in self.options.items():
            if c not in COMMANDS:
                raise ParameterError("options", c, "commands of " + ", ".join(COMMANDS))
            for o in opts:
                if o not in OPTIONS:
                    raise ParameterError("options", o, "of " + ", ".join(OPTIONS))

    @property
    def commands(self) -> tuple[str, ...]:
        """The commands that fly it."""
        return tuple(self.options)

    @property
    def eight_input(self) -> bool:
        """Whether it moves the tilts as inputs (families ``fl``, ``qp``, ``nmpc``)."""
        return self.family in ("fl", "qp", "nmpc")

    def takes(self, option: str, command: str) -> bool:
        """Whether ``option`` (of :data:`OPTIONS`) applies to it in ``command``."""
        return option in self.options.get(command, ())

    @property
    def cache_key(self) -> str:
        """Controllers built alike share one built object (a comparison builds each once)."""
        if self.family == "gait":
            return "gait"  # one simulator flies every gait
        if self.family == "fl":
            return f"fl_{self.outputs}"  # the gains are a parameter of the loop
        return self.name

    def nmpc_solver(self, horizon: int) -> str | None:
        """The :attr:`NMPCConfig.solver` that flies at ``horizon``.

        :func:`fastest_rti` for :data:`FASTEST_RTI`; None outside the family ``nmpc``.
        """
        return fastest_rti(horizon) if self.solver == FASTEST_RTI else self.solver

    def oa_gains(self) -> OAGains:
        """The eight-input FL gains of a ``fl`` entry."""
        return OAGains.from_gait_gains(Gains()) if self.gains == "gait" else OAGains()

    def rotor_terms(self, spec: VehicleSpec) -> list[str]:
        """The rotor torques in its design model on ``spec`` (the ``design.rotor_terms`` of a run).

        ``[]`` for the paper's design or J_r = 0; ``["gyroscopic"]`` (omega x h) for the FL
        laws (the gait FL, the eight-input FL and the QP allocation's FL): the reaction h'
        depends on the input and would lower their relative degree;
        ``["gyroscopic", "reaction"]`` for the NMPC, whose prediction model has h' (motor
        accelerations and turning spin axes).
        """
        if spec.design != "rigid" or spec.plant.rotor_inertia == 0.0:
            return []
        return ["gyroscopic", "reaction"] if self.family == "nmpc" else ["gyroscopic"]

    def build(self, command: str, ctx: BuildContext) -> object:
        """The controller, built for ``command`` by its family's factory (:data:`FACTORIES`).

        Raises
        ------
        ParameterError
            If the controller does not fly in ``command``.
        """
        if command not in self.commands:
            raise ParameterError(
                "controller", self.name, "a controller of " + command + ": " + ", ".join(names(command))
            )
        return FACTORIES[self.family][command](self, ctx)


# --------------------------------------------------------------------------- factories
def _gait_compare(entry: Controller, ctx: BuildContext) -> object:
    from tiltcas.flight.simulator import Simulator

    return Simulator(ctx.spec, None, ctx.criteria, law=ctx.law)


def _fl_compare(entry: Controller, ctx: BuildContext) -> object:
    from tiltcas.overactuated.simulate import FLLoop

    v = ctx.spec.vehicle
    return FLLoop(v, entry.outputs, "authors", ctx.criteria, plant=ctx.oa_plant(), **ctx.oa_design())


def _fl_track(entry: Controller, ctx: BuildContext) -> object:
    from tiltcas.overactuated.simulate import FLLoop

    return FLLoop(ctx.spec.vehicle, entry.outputs, "authors", plant=ctx.oa_plant(), **ctx.oa_design())


def _qp_compare(entry: Controller, ctx: BuildContext) -> object:
    from tiltcas.overactuated.allocation import QPFLController

    v = ctx.spec.vehicle
    return QPFLController(v, limits=ctx.limits, sample_time=ctx.sample_time(), **ctx.oa_design())


def _qp_track(entry: Controller, ctx: BuildContext) -> object:
    from tiltcas.overactuated.tracking import TrackingQPFL

    return TrackingQPFL(ctx.reference, ctx.spec.vehicle, sample_time=QP_SAMPLE_TIME, **ctx.oa_design())


def _nmpc_config(entry: Controller, ctx: BuildContext) -> NMPCConfig:
    from dataclasses import replace

    return replace(ctx.nmpc_config, solver=entry.nmpc_solver(ctx.nmpc_config.horizon))


def _nmpc_compare(entry: Controller, ctx: BuildContext) -> object:
    conf, v, design = _nmpc_config(entry, ctx), ctx.spec.vehicle, ctx.oa_design()
    if conf.solver in ("rti_hpipm", "rti_condensed"):
        from tiltcas import codegen
        from tiltcas.overactuated.nmpc_condensed import CondensedRTI
        from tiltcas.overactuated.nmpc_hpipm import StructuredRTI

        cls = StructuredRTI if conf.solver == "rti_hpipm" else CondensedRTI
        if entry.solver != FASTEST_RTI:
            return cls(v, conf, **design)
        try:  # the default controller flies without a C compiler too: the same Functions in the VM
            return cls(v, conf, compiled=True, **design)
        except codegen.CompileError as exc:
            _no_compiler(entry, conf.solver, exc)
            return cls(v, conf, compiled=False, **design)
    from tiltcas.overactuated.nmpc import NMPC

    return NMPC(v, conf, ctx.compiled and conf.solver != "ipopt", **design)


def _nmpc_track(entry: Controller, ctx: BuildContext) -> object:
    from tiltcas.overactuated.tracking import TrackingCondensedRTI, TrackingNMPC

    v, design = ctx.spec.vehicle, ctx.oa_design()
    if entry.solver != FASTEST_RTI:
        return TrackingNMPC(ctx.reference, v, _nmpc_config(entry, ctx), **design)
    # The tracking comparison flies the default horizon (N = 10): the condensed RTI, the
    # fastest there (a tracking HPIPM variant for N > CONDENSED_MAX_HORIZON is not built).
    from tiltcas import codegen

    conf = ctx.nmpc_config
    try:
        return TrackingCondensedRTI(ctx.reference, v, conf, compiled=True, **design)
    except codegen.CompileError as exc:
        _no_compiler(entry, "rti_condensed", exc)
        return TrackingCondensedRTI(ctx.reference, v, conf, compiled=False, **design)


def _no_compiler(entry: Controller, solver: str, exc: Exception) -> None:
    import sys

    print(
        f"tiltcas: {entry.name}: no compiled {solver} ({exc}); "
        "flying it in CasADi's virtual machine (slower)",
        file=sys.stderr,
    )


def _gait_position_track(entry: Controller, ctx: BuildContext) -> object:
    from tiltcas.track.position_loop import PositionGains
    from tiltcas.track.tracker import Tracker

    return Tracker(
        ctx.reference,
        "position",
        pgains=PositionGains(rate_max=ctx.tilt_rate_max),
        spec=ctx.spec,
        criteria=ctx.criteria,
    )


#: Per family and command, the function that builds a controller: ``factory(entry, ctx)``.
FACTORIES: Mapping[str, Mapping[str, Callable[[Controller, BuildContext], object]]] = {
    "gait": {"compare": _gait_compare},
    "gait_position": {"track": _gait_position_track},
    "fl": {"compare": _fl_compare, "track": _fl_track},
    "qp": {"compare": _qp_compare, "track": _qp_track},
    "nmpc": {"compare": _nmpc_compare, "track": _nmpc_track},
}

#: Every controller, by name, in the order ``compare --help`` lists them.
CONTROLLERS: dict[str, Controller] = {
    c.name: c
    for c in (
        Controller(
            "gait1",
            "gait FL, Gait 1 (-0.1, 0.1, -0.2, 0.1), paper gains (4 inputs)",
            "gait",
            {"compare": ("timing", "cbf-qp")},
            gait=GAIT_1,
        ),
        Controller(
            "gait2",
            "gait FL, Gait 2 (-0.15, -0.1, 0.3, -0.1), paper gains (4 inputs)",
            "gait",
            {"compare": ("timing", "cbf-qp")},
            gait=GAIT_2,
        ),
        Controller(
            "gait_position",
            "gait position law: the tilts move to track X-Y, level body, |alpha'| <= 2 rad/s (4 inputs)",
            "gait_position",
            {"track": ("timing",)},
        ),
        Controller(
            "oafl",
            "authors' over-actuated FL: position-attitude, pinv, gains 750/1875/1562 and 750/1500/2577.3",
            "fl",
            {"compare": ("timing",), "track": ()},
            outputs="position_attitude",
        ),
        Controller(
            "oafl_attalt",
            "eight-input FL on (phi, theta, psi, Z), pinv, authors' gains",
            "fl",
            {"compare": ("timing",)},
            outputs="attitude_altitude",
        ),
        Controller(
            "oafl_attalt_gait_gains",
            "eight-input FL on (phi, theta, psi, Z), pinv, the paper's gait gains",
            "fl",
            {"compare": ("timing",)},
            outputs="attitude_altitude",
            gains="gait",
        ),
        Controller(
            "oafl_qp",
            "authors' FL outputs and gains, bounded QP allocation (OSQP), 1 ms sample",
            "qp",
            {"compare": ("timing", "limits", "cbf-qp"), "track": ()},
            outputs="position_attitude",
        ),
        Controller(
            "nmpc",
            f"NMPC, RTI, the fastest verified for the horizon: nmpc_condensed up to N = "
            f"{CONDENSED_MAX_HORIZON}, nmpc_hpipm beyond (generated C), 20 ms sample",
            "nmpc",
            {"compare": ("timing", "nmpc"), "track": ()},
            solver=FASTEST_RTI,
        ),
        Controller(
            "nmpc_rti_osqp",
            "NMPC, RTI (sqpmethod + OSQP, Gauss-Newton), 20 ms sample (the former nmpc)",
            "nmpc",
            {"compare": ("timing", "nmpc", "compiled")},
            solver="rti",
        ),
        Controller(
            "nmpc_sqp",
            "NMPC, sqpmethod + OSQP to convergence",
            "nmpc",
            {"compare": ("timing", "nmpc", "compiled")},
            solver="sqp",
        ),
        Controller(
            "nmpc_ipopt",
            "NMPC, Ipopt to convergence",
            "nmpc",
            {"compare": ("timing", "nmpc")},
            solver="ipopt",
        ),
        Controller(
            "nmpc_hpipm",
            "NMPC, RTI with HPIPM (Riccati interior point) and generated C, 20 ms sample",
            "nmpc",
            {"compare": ("timing", "nmpc")},
            solver="rti_hpipm",
        ),
        Controller(
            "nmpc_condensed",
            "NMPC, RTI on the condensed QP (states eliminated in generated C), qpOASES hot start",
            "nmpc",
            {"compare": ("timing", "nmpc")},
            solver="rti_condensed",
        ),
    )
}


def names(command: str | None = None, option: str | None = None) -> tuple[str, ...]:
    """The controller names of the registry, of one command and taking one option if given."""
    if command is not None and command not in COMMANDS:
        raise ParameterError("command", command, "one of " + ", ".join(COMMANDS))
    if option is not None and option not in OPTIONS:
        raise ParameterError("option", option, "one of " + ", ".join(OPTIONS))
    return tuple(
        n
        for n, c in CONTROLLERS.items()
        if (command is None or command in c.options)
        and (option is None or any(option in o for k, o in c.options.items() if command in (None, k)))
    )


def controller(name: str, command: str | None = None) -> Controller:
    """The entry of ``name``, or a :class:`ParameterError` listing the names (of ``command``)."""
    entry = CONTROLLERS.get(name) if isinstance(name, str) else None
    if entry is None or (command is not None and command not in entry.commands):
        raise ParameterError("controller", name, "one of " + ", ".join(names(command)))
    return entry
