"""A real vehicle: plant options, motor limits, parameter error, discrete control, spreads.

The paper's idealised vehicle (Eq. (4) without omega x I omega, massless rotors, ideal
motors, a continuous-time controller that knows the vehicle exactly) is the default of
every class here, so nothing changes unless an option is set. The *plant* (what flies)
and the *design model* (what the FL law of Eqs. (9)-(15) is derived on) are chosen
independently.

Every class is a frozen dataclass validated on construction: a vehicle that cannot exist
raises :class:`tiltcas.errors.ParameterError` naming the value, before any computation.
:func:`load_vehicle` reads the same parameters from a TOML or JSON file.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from tiltcas.errors import ParameterError
from tiltcas.inputs import parse_json, parse_toml, read_text
from tiltcas.model.params import Vehicle

__all__ = [
    "PLANT_MODELS",
    "DESIGN_MODELS",
    "ERROR_KEYS",
    "ActuatorLimits",
    "ParameterErrors",
    "PlantOptions",
    "ControlTiming",
    "Spread",
    "VehicleSpec",
    "SpecParts",
    "check_spec",
    "check_inertia",
    "perturbed_vehicle",
    "com_offset",
    "parse_key_values",
    "load_vehicle",
]

#: Plant models: the paper's Eq. (4), or Euler's rigid-body equation with omega x I omega.
PLANT_MODELS: tuple[str, ...] = ("paper", "rigid")
#: Design models of the FL law (the controller model of Eqs. (1)-(6), (8)).
DESIGN_MODELS: tuple[str, ...] = ("paper", "rigid")
#: Plant parameters that may differ from the nominal ones (relative error, ``KEY=REL``).
#: ``I`` scales all three moments; ``com_x`` .. ``com_z`` are a centre-of-mass offset
#: in units of the arm length L (absolute: the nominal offset is zero).
ERROR_KEYS: tuple[str, ...] = ("m", "I", "Ixx", "Iyy", "Izz", "Kf", "Km", "L", "com_x", "com_y", "com_z")


def _number(name: str, value: object) -> float:
    if isinstance(value, bool):
        raise ParameterError(name, value, "a finite real number")
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        raise ParameterError(name, value, "a finite real number") from None
    if not math.isfinite(x):
        raise ParameterError(name, value, "a finite real number")
    return x


def _is_integer(value: object) -> bool:
    """Whether ``value`` is an integral number (not a bool, string, None, NaN or infinity)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return False
    return math.isfinite(value) and int(value) == value


def check_inertia(inertia: Iterable[float], name: str = "inertia") -> tuple[float, float, float]:
    """Validate principal moments of inertia of a rigid body.

    Parameters
    ----------
    inertia : sequence of 3 float
        (Ixx, Iyy, Izz), kg m^2.
    name : str
        Name used in the error message.

    Returns
    -------
    tuple of 3 float

    Raises
    ------
    ParameterError
        If a moment is not positive, or one exceeds the sum of the other two (the
        triangle inequality every rigid body satisfies).
    """
    vals = tuple(_number(f"{name}[{i}]", v) for i, v in enumerate(inertia))
    if len(vals) != 3:
        raise ParameterError(name, vals, "three principal moments of inertia")
    for i, v in enumerate(vals):
        if v <= 0:
            raise ParameterError(f"{name}[{i}]", v, "a moment of inertia > 0")
    for i in range(3):
        others = sum(vals) - vals[i]
        if vals[i] > others * (1 + 1e-12):
            raise ParameterError(
                f"{name}[{i}]",
                vals[i],
                f"at most the sum of the other two moments ({others:g}; triangle inequality of a rigid body)",
            )
    return vals  # type: ignore[return-value]


@dataclass(frozen=True)
class ActuatorLimits:
    """Motor limits of the plant, applied as saturation of the commanded U.

    Attributes
    ----------
    speed : tuple of 2 float or None
        (varpi_min, varpi_max): bounds of each |varpi_i|, rad/s, with the spin sign fixed
        (Eq. (1): varpi_1,3 < 0, varpi_2,4 > 0). At a bound, the part of U that would
        leave it is cut to zero. None: no speed bound.
    accel_max : float or None
        |varpi_i'| <= accel_max, rad/s^2 (U clipped). None: no bound.
    """

    speed: tuple[float, float] | None = None
    accel_max: float | None = None

    def __post_init__(self) -> None:
        if self.speed is not None:
            try:
                lo, hi = self.speed
            except (TypeError, ValueError):
                raise ParameterError("motor_limits", self.speed, "two numbers VMIN VMAX, rad/s") from None
            lo, hi = _number("varpi_min", lo), _number("varpi_max", hi)
            if lo < 0:
                raise ParameterError("varpi_min", lo, "a speed magnitude >= 0, rad/s")
            if lo >= hi:
                raise ParameterError("varpi_min", lo, f"a speed below varpi_max = {hi:g} rad/s")
            object.__setattr__(self, "speed", (lo, hi))
        if self.accel_max is not None:
            a = _number("motor_accel_max", self.accel_max)
            if a <= 0:
                raise ParameterError("motor_accel_max", a, "an acceleration bound > 0, rad/s^2")
            object.__setattr__(self, "accel_max", a)

    @property
    def active(self) -> bool:
        """Whether any bound is set."""
        return self.speed is not None or self.accel_max is not None

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {
            "varpi_min": None if self.speed is None else self.speed[0],
            "varpi_max": None if self.speed is None else self.speed[1],
            "accel_max": self.accel_max,
        }


@dataclass(frozen=True)
class ParameterErrors:
    """How the plant's parameters differ from the controller's nominal ones.

    Attributes
    ----------
    values : tuple of (str, float)
        ``(key, rel)`` pairs, keys from :data:`ERROR_KEYS`, sorted. For m, I, Ixx, Iyy,
        Izz, Kf, Km, L the plant value is nominal * (1 + rel), |rel| < 1; for com_x,
        com_y, com_z the centre of mass sits rel * L from the geometric centre (body axes).
    """

    values: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        items = dict(self.values) if not isinstance(self.values, Mapping) else dict(self.values)
        out = {}
        for k, v in items.items():
            if k not in ERROR_KEYS:
                raise ParameterError("param_error", k, "one of " + ", ".join(ERROR_KEYS))
            rel = _number(f"param_error[{k}]", v)
            if not k.startswith("com") and abs(rel) >= 1:
                raise ParameterError(f"param_error[{k}]", rel, "a relative error with |REL| < 1 (100 %)")
            if rel != 0.0:
                out[k] = rel
        object.__setattr__(self, "values", tuple(sorted(out.items())))

    @classmethod
    def of(cls, **rel: float) -> ParameterErrors:
        """Build from keyword arguments, e.g. ``ParameterErrors.of(m=0.1, Kf=-0.05)``."""
        return cls(tuple(rel.items()))

    def get(self, key: str) -> float:
        """The relative error of one key (0 if not set)."""
        return dict(self.values).get(key, 0.0)

    @property
    def active(self) -> bool:
        """Whether any parameter differs."""
        return bool(self.values)


def perturbed_vehicle(vehicle: Vehicle, errors: ParameterErrors) -> Vehicle:
    """The plant's physical parameters: the nominal ones with the relative errors applied.

    Parameters
    ----------
    vehicle : Vehicle
        Nominal parameters (what the controller knows).
    errors : ParameterErrors

    Returns
    -------
    Vehicle
        The plant's m, L, inertia, Kf, Km (g unchanged). Raises ParameterError if the
        perturbed inertia violates the triangle inequality.
    """
    if not errors.active:
        return vehicle
    e = errors.get
    scale = 1 + e("I")
    inertia = tuple(vehicle.inertia[i] * scale * (1 + e(k)) for i, k in enumerate(("Ixx", "Iyy", "Izz")))
    check_inertia(inertia, "plant inertia")
    return replace(
        vehicle,
        m=vehicle.m * (1 + e("m")),
        L=vehicle.L * (1 + e("L")),
        inertia=inertia,
        Kf=vehicle.Kf * (1 + e("Kf")),
        Km=vehicle.Km * (1 + e("Km")),
    )


def com_offset(vehicle: Vehicle, errors: ParameterErrors) -> tuple[float, float, float]:
    """Centre-of-mass offset of the plant in body axes, m (rel * nominal L)."""
    return tuple(errors.get(k) * vehicle.L for k in ("com_x", "com_y", "com_z"))  # type: ignore[return-value]


@dataclass(frozen=True)
class PlantOptions:
    """What flies: the plant model and its departures from the paper's idealisation.

    Attributes
    ----------
    model : str
        ``"paper"``: Eq. (4), I_B omega' = tau(alpha) w. ``"rigid"``: Euler's equation,
        I_B omega' = tau(alpha) w - omega x (I_B omega) (- rotor terms).
    rotor_inertia : float
        J_r of each propeller about its spin axis, kg m^2 (0: massless rotors). The
        spin vector of rotor i is varpi_i n_i, n_i its axis tilted by alpha_i about the
        arm; the plant gets the gyroscopic torque -omega x sum J_r varpi_i n_i and the
        reaction torque -sum J_r U_i n_i.
    limits : ActuatorLimits
        Motor speed and acceleration bounds.
    errors : ParameterErrors
        Plant parameters that differ from the nominal vehicle.
    """

    model: str = "paper"
    rotor_inertia: float = 0.0
    limits: ActuatorLimits = field(default_factory=ActuatorLimits)
    errors: ParameterErrors = field(default_factory=ParameterErrors)

    def __post_init__(self) -> None:
        if self.model not in PLANT_MODELS:
            raise ParameterError("plant", self.model, "one of " + ", ".join(PLANT_MODELS))
        j = _number("rotor_inertia", self.rotor_inertia)
        if j < 0:
            raise ParameterError("rotor_inertia", j, "a rotor inertia >= 0, kg m^2")
        object.__setattr__(self, "rotor_inertia", j)

    @property
    def is_paper(self) -> bool:
        """The paper's plant exactly (Eqs. (1)-(7), no limits, no error)."""
        return (
            self.model == "paper"
            and self.rotor_inertia == 0.0
            and not self.limits.active
            and not self.errors.active
        )

    def structure(self) -> tuple:
        """What the formulation (generated code) depends on: not the parameter values."""
        return (self.model, self.rotor_inertia > 0.0, self.limits)

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {
            "model": self.model,
            "rotor_inertia": self.rotor_inertia,
            "motor_limits": self.limits.to_dict(),
            "param_error": dict(self.errors.values),
        }


@dataclass(frozen=True)
class ControlTiming:
    """When the controller acts: continuous (the paper) or sampled with ZOH.

    Attributes
    ----------
    rate : float or None
        Control rate, Hz (None: the continuous-time law of the paper). The law samples
        the (noisy) measurement every 1/rate s and U is held between samples.
    delay_steps : int
        The command computed at sample k is applied from sample k + delay_steps on.
    noise : float
        Standard deviation of the Gaussian measurement noise (rad on phi, theta, psi;
        rad/s on p, q, r; m on Z; m/s on vZ), 0: none.
    seed : int
        Seed of the noise (each flight's stream also depends on its gait).
    """

    rate: float | None = None
    delay_steps: int = 0
    noise: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.rate is not None:
            r = _number("control_rate", self.rate)
            if r <= 0:
                raise ParameterError("control_rate", r, "a control rate > 0, Hz")
            object.__setattr__(self, "rate", r)
        if not _is_integer(self.delay_steps) or self.delay_steps < 0:
            raise ParameterError("delay_steps", self.delay_steps, "an integer >= 0")
        object.__setattr__(self, "delay_steps", int(self.delay_steps))
        s = _number("noise", self.noise)
        if s < 0:
            raise ParameterError("noise", s, "a standard deviation >= 0")
        object.__setattr__(self, "noise", s)
        if not _is_integer(self.seed) or not 0 <= self.seed < 2**31:
            raise ParameterError("seed", self.seed, "an integer in [0, 2**31)")
        object.__setattr__(self, "seed", int(self.seed))
        if self.rate is None and (self.delay_steps or self.noise):
            raise ParameterError(
                "control_rate", None, "a control rate when --delay-steps or --noise is given"
            )

    @property
    def discrete(self) -> bool:
        """Whether the controller is sampled."""
        return self.rate is not None

    #: Largest number of control samples of one flight (as SimulationConfig.MAX_STEPS).
    MAX_SAMPLES = 10_000_000

    #: Largest number of RK4 steps per control period (they are unrolled in the step).
    MAX_SUBSTEPS = 200

    def check_flight(self, duration: float, dt: float | None = None) -> None:
        """Raise ParameterError if the timing does not fit a flight of ``duration`` s (step ``dt``)."""
        if self.rate is None:
            return
        if dt is not None and 1.0 / self.rate / dt > self.MAX_SUBSTEPS + 1e-9:  # no underflow of rate * dt
            raise ParameterError(
                "control_rate",
                self.rate,
                f"a control period of at most {self.MAX_SUBSTEPS} integration steps of dt = {dt:g} s "
                f"(a rate >= {1 / (self.MAX_SUBSTEPS * dt):g} Hz, or a larger dt)",
            )
        if self.rate * duration > self.MAX_SAMPLES:
            raise ParameterError(
                "control_rate",
                self.rate,
                f"at most {self.MAX_SAMPLES} samples per flight of {duration:g} s "
                f"(a rate <= {self.MAX_SAMPLES / duration:g} Hz)",
            )
        if self.rate * duration < 1:
            raise ParameterError(
                "control_rate", self.rate, f"at least one sample per flight ({1 / duration:g} Hz)"
            )
        if self.delay_steps / self.rate >= duration:
            raise ParameterError(
                "delay_steps",
                self.delay_steps,
                f"a delay shorter than the flight ({duration:g} s = {int(duration * self.rate)} samples)",
            )

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return asdict(self)


@dataclass(frozen=True)
class Spread:
    """Relative spread of plant parameters for the robust atlas.

    Attributes
    ----------
    values : tuple of (str, float)
        ``(key, rel)`` pairs: each variant draws the key's relative error uniformly in
        [-rel, rel] (quasi-random, scrambled Sobol), keys from :data:`ERROR_KEYS`,
        0 < rel < 1 (com keys: offset in units of L, 0 < rel).
    """

    values: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        out = {}
        for k, v in dict(self.values).items():
            if k not in ERROR_KEYS:
                raise ParameterError("spread", k, "one of " + ", ".join(ERROR_KEYS))
            rel = _number(f"spread[{k}]", v)
            if rel <= 0 or (not k.startswith("com") and rel >= 1):
                raise ParameterError(f"spread[{k}]", rel, "a spread 0 < REL < 1 (below 100 %)")
            out[k] = rel
        object.__setattr__(self, "values", tuple(sorted(out.items())))

    @property
    def keys(self) -> tuple[str, ...]:
        """The spread keys, sorted."""
        return tuple(k for k, _ in self.values)


def parse_key_values(items: Iterable[str] | None, name: str) -> tuple[tuple[str, float], ...]:
    """Parse ``KEY=REL`` strings (e.g. ``m=0.1``; ``REL`` may end in ``%``).

    Raises
    ------
    ParameterError
        On a malformed item, an unknown key, or a key given twice (which value was meant
        is not known, so neither is kept silently).
    """
    out: dict[str, float] = {}
    for text in items or ():
        key, sep, val = str(text).partition("=")
        key = key.strip()
        if not sep or key not in ERROR_KEYS:
            raise ParameterError(name, text, "KEY=REL with KEY one of " + ", ".join(ERROR_KEYS))
        if key in out:
            raise ParameterError(name, text, f"each KEY once ({key} is given twice)")
        val = val.strip()
        scale = 0.01 if val.endswith("%") else 1.0
        try:
            out[key] = float(val.rstrip("%")) * scale
        except ValueError:
            raise ParameterError(name, text, "KEY=REL with REL a number, e.g. m=0.1 or m=10%") from None
    return tuple(out.items())


@dataclass(frozen=True)
class VehicleSpec:
    """Everything a vehicle file holds: nominal vehicle, plant, design model, timing.

    Attributes
    ----------
    vehicle : Vehicle
        Nominal physical parameters (what the controller is designed with).
    plant : PlantOptions
    design : str
        Design model of the FL law, one of :data:`DESIGN_MODELS`.
    timing : ControlTiming
    """

    vehicle: Vehicle = field(default_factory=Vehicle)
    plant: PlantOptions = field(default_factory=PlantOptions)
    design: str = "paper"
    timing: ControlTiming = field(default_factory=ControlTiming)

    def __post_init__(self) -> None:
        for name, kind in (("vehicle", Vehicle), ("plant", PlantOptions), ("timing", ControlTiming)):
            value = getattr(self, name)
            if not isinstance(value, kind):
                raise ParameterError(name, type(value).__name__, f"a {kind.__module__}.{kind.__name__}")
        if self.design not in DESIGN_MODELS:
            raise ParameterError("design", self.design, "one of " + ", ".join(DESIGN_MODELS))
        check_inertia(self.vehicle.inertia, "inertia")
        perturbed_vehicle(self.vehicle, self.plant.errors)  # the plant must exist too

    @property
    def is_paper(self) -> bool:
        """The paper's case: paper plant, paper design, continuous control."""
        return self.plant.is_paper and self.design == "paper" and not self.timing.discrete

    def to_dict(self) -> dict:
        """The effective vehicle as a JSON-ready dict (the layout of a vehicle file)."""
        return {
            "vehicle": json.loads(json.dumps(asdict(self.vehicle))),
            "plant": self.plant.to_dict(),
            "design": self.design,
            "timing": self.timing.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: Mapping, source: str = "vehicle") -> VehicleSpec:
        """Build from the layout of :meth:`to_dict` (missing entries keep their defaults).

        Raises
        ------
        ParameterError
            On an unknown section or key, or a bad value.
        """
        if not isinstance(data, Mapping):
            raise ParameterError(source, type(data).__name__, "a table of sections")
        known = {"vehicle", "plant", "design", "timing", "uncertainty"}
        for k in data:
            if k not in known:
                raise ParameterError(f"{source}: section", k, "one of " + ", ".join(sorted(known)))
        # ``uncertainty``: the intervals of an identified vehicle (tiltcas.identify.vehicle_file
        # reads them); not a part of the spec.
        if "uncertainty" in data and not isinstance(data["uncertainty"], Mapping):
            raise ParameterError(f"{source}: uncertainty", data["uncertainty"], "a table")

        def table(name: str, allowed: Iterable[str]) -> dict:
            t = data.get(name, {})
            if not isinstance(t, Mapping):
                raise ParameterError(f"{source}: {name}", t, "a table")
            allowed = set(allowed)
            for k in t:
                if k not in allowed:
                    raise ParameterError(
                        f"{source}: {name}.{k}", t[k], "one of " + ", ".join(sorted(allowed))
                    )
            return dict(t)

        v = table("vehicle", [f.name for f in fields(Vehicle)])
        if "inertia" in v:
            v["inertia"] = tuple(v["inertia"]) if isinstance(v["inertia"], (list, tuple)) else v["inertia"]
        p = table("plant", ["model", "rotor_inertia", "motor_limits", "param_error"])
        t = table("timing", [f.name for f in fields(ControlTiming)])
        lim = p.pop("motor_limits", None)
        lim = {} if lim is None else lim  # JSON null: no limits
        if not isinstance(lim, Mapping):
            raise ParameterError(f"{source}: plant.motor_limits", lim, "a table")
        for k in lim:
            if k not in ("varpi_min", "varpi_max", "accel_max"):
                raise ParameterError(
                    f"{source}: plant.motor_limits.{k}", lim[k], "varpi_min, varpi_max, accel_max"
                )
        lo, hi = lim.get("varpi_min"), lim.get("varpi_max")
        if (lo is None) != (hi is None):
            raise ParameterError(
                f"{source}: plant.motor_limits", dict(lim), "both varpi_min and varpi_max, or neither"
            )
        err = p.pop("param_error", None)
        err = {} if err is None else err
        if not isinstance(err, Mapping):
            raise ParameterError(f"{source}: plant.param_error", err, "a table KEY = REL")
        # A bad value is named with the file and its section (``v.toml: timing.seed``).
        try:
            vehicle = Vehicle(**v)
        except ParameterError as exc:
            raise ParameterError(f"{source}: vehicle.{exc.field}", exc.value, exc.allowed) from None
        try:
            limits = ActuatorLimits(None if lo is None else (lo, hi), lim.get("accel_max"))
            plant = PlantOptions(limits=limits, errors=ParameterErrors(tuple(err.items())), **p)
        except ParameterError as exc:
            raise ParameterError(f"{source}: plant.{exc.field}", exc.value, exc.allowed) from None
        try:
            timing = ControlTiming(**t)
        except ParameterError as exc:
            raise ParameterError(f"{source}: timing.{exc.field}", exc.value, exc.allowed) from None
        try:
            return cls(vehicle, plant, data.get("design", "paper"), timing)
        except ParameterError as exc:
            raise ParameterError(f"{source}: {exc.field}", exc.value, exc.allowed) from None


class SpecParts:
    """The parts of ``self.spec`` as read-only properties.

    For the engines that take a :class:`VehicleSpec` whole (the simulator, the tracker,
    the sweep configuration): they hold the spec and read its parts back from it.
    """

    spec: VehicleSpec

    @property
    def vehicle(self) -> Vehicle:
        """The spec's nominal vehicle (what the law is designed with)."""
        return self.spec.vehicle

    @property
    def plant(self) -> PlantOptions:
        """The spec's plant options (what flies)."""
        return self.spec.plant

    @property
    def design(self) -> str:
        """The spec's design model of the law."""
        return self.spec.design

    @property
    def timing(self) -> ControlTiming:
        """The spec's control timing."""
        return self.spec.timing


def check_spec(spec: object, name: str = "spec") -> VehicleSpec:
    """``spec`` if it is a :class:`VehicleSpec`, else a :class:`ParameterError` saying how to make one.

    Every engine (:class:`~tiltcas.flight.simulator.Simulator`, the tracker, the sweep
    configuration, the comparison) takes the vehicle whole, as one spec.
    """
    if isinstance(spec, VehicleSpec):
        return spec
    hint = " (VehicleSpec(vehicle=...) wraps a Vehicle)" if isinstance(spec, Vehicle) else ""
    raise ParameterError(name, type(spec).__name__, "a tiltcas.flight.vehicles.VehicleSpec" + hint)


def load_vehicle(path: str | Path) -> VehicleSpec:
    """Read a vehicle file (``.toml`` or ``.json``), validated.

    Parameters
    ----------
    path : str or Path
        The file; its sections are those of :meth:`VehicleSpec.to_dict`.

    Returns
    -------
    VehicleSpec

    Raises
    ------
    ParameterError
        If the file is missing, cannot be parsed, or describes a vehicle that cannot exist.
    """
    p = Path(path)
    if p.suffix.lower() not in (".toml", ".json"):
        raise ParameterError("vehicle", str(path), "a .toml or .json file")
    text = read_text(p, "vehicle")
    if p.suffix.lower() == ".json":
        data = parse_json(text, "vehicle", str(path))
    else:
        data = parse_toml(text, "vehicle", str(path))
    return VehicleSpec.from_dict(data, source=str(path))
