"""Fly tiltcas's exported C controller on the RotorPy plant (``tiltcas rotorpy``).

The controller is not the Python law: :func:`law_controller` exports the gait FL law of
Eqs. (13)-(15) with :func:`tiltcas.codegen.export.export_controller` (the ``rotation``
measurement, alpha an input), compiles the exported sources into a shared library and
loads it with :mod:`ctypes` (:class:`CController`); the integral and INDI laws are the
sampled laws exported with their state (:func:`tiltcas.codegen.export.export_law`), loaded
as a :class:`CLawController` that keeps the state in its own array. :func:`fly_rotorpy` calls it once per
control period on the state of RotorPy's integrator
(:func:`tiltcas.flight.rotorpy_plant.tilted_multirotor_class`, ``Multirotor.step``) and
judges the flight with tiltcas's one stability criterion
(:class:`tiltcas.flight.stability.Monitor`), unchanged.

**The dynamic extension.** The paper's law commands U = varpi', the rotors' acceleration
(Eq. (6): the speeds are states of the controller model, which makes the decoupling
matrix of Eq. (12) invertible). RotorPy's motors take a *speed* command and follow it with
a first-order lag, w' = (w_cmd - w) / tau_m. The controller therefore carries the
extension's integrator itself: its speed command omega_c starts at the measured speeds and
integrates U over each period, omega_c <- omega_c + U T, and omega_c (end of the period:
the speed the rotor should have reached at the next sample) is sent to RotorPy, which
holds it over the period. With ideal motors (tau_m = 0) the rotor speed is a staircase
that leads the ramp the law assumed by U T / 2 on average, an error of order T that
vanishes with the control period; with RotorPy's motor the rotor lags the command by
about tau_m, a delay the law does not know of (it measures the lagging speeds). The
integrator is not reset to the measured speeds: a reset would discard the part of the
command the motor has not yet followed, and the rotor's acceleration would fall short of
U at every period.
"""

from __future__ import annotations

import ctypes
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from tiltcas.errors import BudgetError, CompileError, ParameterError
from tiltcas.flight.results import FlightResult
from tiltcas.flight.stability import Monitor
from tiltcas.flight.vehicles import ControlTiming, PlantOptions, VehicleSpec, com_offset, perturbed_vehicle
from tiltcas.model.params import (
    REQUIRED_SIGNS,
    Gains,
    SimulationConfig,
    StabilityCriteria,
    Vehicle,
    as_gait,
    as_vector,
    check_finite,
    check_positive,
)

__all__ = [
    "LAWS",
    "CController",
    "CLawController",
    "RotorpyOptions",
    "RotorpyFlight",
    "law_controller",
    "fly_rotorpy",
]

#: Integration methods of ``scipy.integrate.solve_ivp`` that RotorPy's ``step`` may use.
METHODS: tuple[str, ...] = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")


class CController:
    """The exported gait FL law (``tiltcas_controller`` of the export folder) called through ctypes.

    ``ctl(xp, ref, alpha, gains) -> (u, det_delta, cond_delta)``: the plant state (22, W_R
    column-major), the reference [y_r, y_r', y_r'', y_r'''] (16), the gait (4) and the gains
    (12, :meth:`tiltcas.model.params.Gains.as_vector`); U in rad/s^2.

    Parameters
    ----------
    library : path
        The shared library.
    law : str
        Name of the law it implements.
    digest : str
        The export's formulation digest.
    keep : object, optional
        Kept alive with the controller (the temporary build folder).
    """

    def __init__(self, library: Path | str, law: str, digest: str, keep: object = None) -> None:
        self.library = Path(library)
        self.law = law
        self.digest = digest
        self._keep = keep
        self._lib = ctypes.CDLL(str(self.library))
        fn = self._lib.tiltcas_controller
        vec = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
        fn.argtypes = [
            vec,
            vec,
            vec,
            vec,
            vec,
            ctypes.POINTER(ctypes.c_double),
            ctypes.POINTER(ctypes.c_double),
        ]
        fn.restype = ctypes.c_int
        self._fn = fn
        self._u = np.zeros(4)
        self._det = ctypes.c_double()
        self._cond = ctypes.c_double()

    #: The paper's law reads no accelerometer.
    needs_accelerometer = False

    def __call__(
        self, xp: np.ndarray, ref: np.ndarray, alpha: np.ndarray, gains: np.ndarray, f_b=None
    ) -> tuple[np.ndarray, float, float]:
        """U (4), det(Delta), cond_1(Delta); NaN if the C function reports a failure."""
        args = [np.ascontiguousarray(a, dtype=np.float64) for a in (xp, ref, alpha, gains)]
        status = self._fn(*args, self._u, ctypes.byref(self._det), ctypes.byref(self._cond))
        if status != 0:
            return np.full(4, np.nan), float("nan"), float("nan")
        return self._u.copy(), float(self._det.value), float(self._cond.value)

    def start(self, xp: np.ndarray, f_b=None) -> None:
        """The paper's law has no state: nothing to start."""

    def advance(self, u_held: np.ndarray, u_applied: np.ndarray, dt: float) -> None:
        """The paper's law has no state: nothing to update."""


class CLawController:
    """A sampled law with state exported by :func:`tiltcas.codegen.export.export_law`, through ctypes.

    The law's state ``s`` is this object's array (the C functions own none):
    :meth:`start` fills it (``tiltcas_law_init``), a call returns the command
    (``tiltcas_law_command``) and :meth:`advance` updates it in place over one period
    (``tiltcas_law_update``) with the inputs of the last call.

    Parameters
    ----------
    library : path
        The shared library (the generated law and ``tiltcas_controller.c``).
    law : ControlLaw
        The law it implements; its run-time numbers (:meth:`~tiltcas.model.laws.ControlLaw.params`)
        are passed at every call.
    digest : str
    keep : object, optional
    precision : {"double", "single"}
        The export's precision (every array ``double`` or ``float``); results are returned
        as float64.
    """

    def __init__(
        self, library: Path | str, law, digest: str, keep: object = None, precision: str = "double"
    ) -> None:
        if precision not in ("double", "single"):
            raise ParameterError("precision", precision, "double or single")
        self.library = Path(library)
        self.control_law = law
        self.law = law.name
        self.digest = digest
        self._keep = keep
        self.needs_accelerometer = law.name == "indi"
        self._lib = ctypes.CDLL(str(self.library))
        self._dtype = np.float64 if precision == "double" else np.float32
        vec = np.ctypeslib.ndpointer(dtype=self._dtype, flags="C_CONTIGUOUS")
        dbl = ctypes.c_double if precision == "double" else ctypes.c_float
        pdbl = ctypes.POINTER(dbl)
        n_meas = 2 if self.needs_accelerometer else 1  # xp (, f_b)
        common = [vec] * n_meas + [vec] * 5  # s, ref, alpha, gains, p
        self._init = self._lib.tiltcas_law_init
        self._init.argtypes = [vec] * n_meas + [vec]
        self._cmd = self._lib.tiltcas_law_command
        self._cmd.argtypes = [*common, vec, pdbl, pdbl]
        self._upd = self._lib.tiltcas_law_update
        self._upd.argtypes = [*common, vec, vec, dbl, vec]
        for f in (self._init, self._cmd, self._upd):
            f.restype = ctypes.c_int
        self.p = np.ascontiguousarray(law.params(), dtype=self._dtype)
        self.s = np.zeros(law.n_states, dtype=self._dtype)
        self._u = np.zeros(4, dtype=self._dtype)
        self._det, self._cond = dbl(), dbl()
        self._real = dbl
        self._last: list[np.ndarray] | None = None

    def _meas(self, xp: np.ndarray, f_b) -> list[np.ndarray]:
        out = [np.ascontiguousarray(xp, dtype=self._dtype)]
        if self.needs_accelerometer:
            if f_b is None:
                raise ParameterError("f_b", None, "the accelerometer's specific force (3) for the indi law")
            out.append(np.ascontiguousarray(f_b, dtype=self._dtype))
        return out

    def start(self, xp: np.ndarray, f_b=None) -> None:
        """The law's state at the first sample (``tiltcas_law_init``)."""
        self.s = np.zeros(self.control_law.n_states, dtype=self._dtype)
        if self._init(*self._meas(xp, f_b), self.s) != 0:
            self.s[:] = np.nan

    def __call__(
        self, xp: np.ndarray, ref: np.ndarray, alpha: np.ndarray, gains: np.ndarray, f_b=None
    ) -> tuple[np.ndarray, float, float]:
        """U (4), det(Delta), cond_1(Delta) at this sample; NaN if the C function reports a failure."""
        rest = [np.ascontiguousarray(a, dtype=self._dtype) for a in (ref, alpha, gains)]
        self._last = [*self._meas(xp, f_b), self.s, *rest, self.p]
        status = self._cmd(*self._last, self._u, ctypes.byref(self._det), ctypes.byref(self._cond))
        if status != 0:
            return np.full(4, np.nan), float("nan"), float("nan")
        return self._u.astype(np.float64), float(self._det.value), float(self._cond.value)

    def advance(self, u_held: np.ndarray, u_applied: np.ndarray, dt: float) -> None:
        """Update the state in place over one period ``dt`` (inputs of the last call)."""
        if self._last is None:
            raise ParameterError("advance", "before a command", "a command at this sample first")
        uh = np.ascontiguousarray(u_held, dtype=self._dtype)
        ua = np.ascontiguousarray(u_applied, dtype=self._dtype)
        if self._upd(*self._last, uh, ua, self._real(dt), self.s) != 0:
            self.s[:] = np.nan


def _build_library(export_dir: Path, name: str, generated: str | None = None) -> Path:
    """Compile the exported sources (generated law + plain-array wrapper) into a shared library."""
    from tiltcas.codegen.builder import find_compiler
    from tiltcas.codegen.functions import CONTROLLER_NAME

    generated = generated or CONTROLLER_NAME
    cc = find_compiler()
    lib = export_dir / f"lib{name}.so"
    command = [
        cc,
        "-O2",
        "-std=c99",
        "-fPIC",
        "-shared",
        "-ffp-contract=off",  # the rounding of CasADi's virtual machine (docs/codegen.md)
        str(export_dir / f"{generated}.c"),
        str(export_dir / "tiltcas_controller.c"),
        "-o",
        str(lib),
        "-lm",
    ]
    run = subprocess.run(command, capture_output=True, text=True, timeout=600)
    if run.returncode != 0:
        raise CompileError(command, run.returncode, run.stderr + run.stdout)
    return lib


def _paper_law(vehicle: Vehicle, build: Path) -> CController:
    """The paper's law (Eqs. (13)-(15)), exported by ``tiltcas.codegen.export``."""
    from tiltcas.codegen.export import export_controller

    res = export_controller(build / "paper", vehicle, gait=None, n_tests=16, measurement="rotation")
    return CController(_build_library(res.directory, "tiltcas_rotorpy_paper"), "paper", res.digest)


def _sampled_law(name: str) -> Callable:
    """The factory of a sampled law with state, exported by :func:`tiltcas.codegen.export.export_law`."""

    def factory(vehicle: Vehicle, build: Path, law=None) -> CLawController:
        from tiltcas.codegen.functions import law_symbol
        from tiltcas.flight.law_export import export_law_controller
        from tiltcas.model.laws import ControlLaw

        law = law if law is not None else ControlLaw(name)
        res = export_law_controller(build / name, law, vehicle, n_tests=16)
        lib = _build_library(res.directory, f"tiltcas_rotorpy_{name}", law_symbol(name))
        return CLawController(lib, law, res.digest)

    factory.__doc__ = f"The {name} law, sampled, exported with its state as caller-owned arrays."
    return factory


#: Laws :func:`law_controller` can export, build and load: name -> ``(vehicle, build folder[,
#: law]) -> controller``. A new law with a C export is one entry here.
LAWS: dict[str, Callable[..., CController | CLawController]] = {
    "paper": _paper_law,
    "integral": _sampled_law("integral"),
    "indi": _sampled_law("indi"),
}


@lru_cache(maxsize=8)
def law_controller(law="paper", vehicle: Vehicle = Vehicle()) -> CController | CLawController:
    """The exported C controller of ``law`` for ``vehicle``, built and loaded (cached per process).

    The export and the library live in a temporary folder removed with the controller.

    Parameters
    ----------
    law : str or ControlLaw
        One of :data:`LAWS`, or a :class:`~tiltcas.model.laws.ControlLaw` (its ki or filter
        are the run-time numbers of the stateful laws).
    vehicle : Vehicle
        The nominal parameters baked into the law.

    Returns
    -------
    CController or CLawController

    Raises
    ------
    ParameterError
        For an unknown law.
    tiltcas.errors.CodegenError
        If no C compiler is found or the build fails.
    """
    from tiltcas.model.laws import ControlLaw

    name = law.name if isinstance(law, ControlLaw) else law
    if name not in LAWS:
        raise ParameterError("law", name, "one of " + ", ".join(LAWS))
    from tiltcas.codegen.builder import find_compiler

    find_compiler()  # say that a compiler is missing before exporting
    tmp = tempfile.TemporaryDirectory(prefix="tiltcas-rotorpy-")
    try:
        if isinstance(law, ControlLaw) and name != "paper":
            ctl = LAWS[name](vehicle, Path(tmp.name), law)
        else:
            ctl = LAWS[name](vehicle, Path(tmp.name))
    except BaseException:
        tmp.cleanup()
        raise
    ctl._keep = tmp
    return ctl


@dataclass(frozen=True)
class RotorpyOptions:
    """What RotorPy adds to the rigid body, and how its integrator runs.

    Attributes
    ----------
    motor_time_constant : float or None
        tau_m of RotorPy's first-order motors, s; 0: ideal motors (speed = command);
        None: RotorPy's default (:func:`tiltcas.flight.rotorpy_plant.rotorpy_defaults`).
    aero : bool
        RotorPy's aerodynamics (parasitic drag, rotor drag, inflow, translational lift,
        flapping) with its default coefficients, on tilted rotors.
    wind : tuple of 3 float
        Constant wind velocity, world frame, m/s (RotorPy's ``ConstantWind``).
    coefficients : tuple of (str, float)
        Aerodynamic coefficients that replace RotorPy's defaults (keys
        :data:`tiltcas.flight.rotorpy_plant.AERO_KEYS`, values >= 0), with ``aero`` on.
    method : str
        ``solve_ivp`` method of RotorPy's ``step`` (RotorPy's default RK45).
    rtol, atol : float
        Its tolerances (RotorPy's default is SciPy's 1e-3, 1e-6; tiltcas uses 1e-9).
    """

    motor_time_constant: float | None = None
    aero: bool = True
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    coefficients: tuple[tuple[str, float], ...] = ()
    method: str = "RK45"
    rtol: float = 1e-9
    atol: float = 1e-9

    def __post_init__(self) -> None:
        if self.motor_time_constant is not None:
            tau = check_finite("motor_time_constant", self.motor_time_constant)
            if tau < 0:
                raise ParameterError(
                    "motor_time_constant",
                    self.motor_time_constant,
                    "a time constant >= 0, s (0: ideal)",
                )
            object.__setattr__(self, "motor_time_constant", tau)
        if not isinstance(self.aero, bool):
            raise ParameterError("aero", self.aero, "True or False")
        object.__setattr__(self, "wind", as_vector(self.wind, 3, "wind"))
        from tiltcas.flight.rotorpy_plant import AERO_KEYS

        coeffs = dict(self.coefficients)
        for k, v in coeffs.items():
            if k not in AERO_KEYS:
                raise ParameterError("aero_coefficient", k, "one of " + ", ".join(AERO_KEYS))
            x = check_finite(f"aero_coefficient[{k}]", v)
            if x < 0:
                raise ParameterError(f"aero_coefficient[{k}]", v, "a coefficient >= 0")
            coeffs[k] = x
        if coeffs and not self.aero:
            raise ParameterError("aero_coefficient", coeffs, "no coefficient when the aerodynamics are off")
        object.__setattr__(self, "coefficients", tuple(sorted(coeffs.items())))
        if self.method not in METHODS:
            raise ParameterError("method", self.method, "one of " + ", ".join(METHODS))
        object.__setattr__(self, "rtol", check_positive("rtol", self.rtol))
        object.__setattr__(self, "atol", check_positive("atol", self.atol))

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {**asdict(self), "wind": list(self.wind), "coefficients": dict(self.coefficients)}


@dataclass(frozen=True)
class RotorpyFlight:
    """A flight on the RotorPy plant: the :class:`FlightResult` and what flew it.

    Attributes
    ----------
    result : FlightResult
        Judged by the unchanged criterion; ``result.config`` carries the duration and the
        control period as ``dt`` (its ``integrator`` field does not apply: RotorPy's
        ``solve_ivp`` integrated, see ``options``).
    law : str
        The law's name.
    options : RotorpyOptions
    control_rate : float
        Hz.
    quad_params : dict
        The RotorPy parameters flown.
    digest : str
        The exported controller's formulation digest.
    """

    result: FlightResult
    law: str
    options: RotorpyOptions
    control_rate: float
    quad_params: dict = field(repr=False)
    digest: str = ""

    def to_dict(self) -> dict:
        """The keys of ``tiltcas simulate --json`` (integrator: ``rotorpy:<method>``), plus ``rotorpy``."""
        import rotorpy

        d = self.result.to_dict()
        d["integrator"] = f"rotorpy:{self.options.method}"
        qp = self.quad_params
        d["rotorpy"] = {
            "version": getattr(rotorpy, "__version__", None) or _dist_version("rotorpy"),
            "law": self.law,
            "controller": "exported C (tiltcas.codegen.export, measurement rotation), ctypes"
            + ("" if self.law == "paper" else "; the law's state in this runner's array"),
            "digest": self.digest,
            "control_rate": self.control_rate,
            **self.options.to_dict(),
            "tau_m": qp["tau_m"],
            "coefficients": {k: qp[k] for k in ("c_Dx", "c_Dy", "c_Dz", "k_d", "k_z", "k_h", "k_flap")},
        }
        return d


def _dist_version(name: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return None


def _check_spec(spec: VehicleSpec) -> None:
    if not isinstance(spec, VehicleSpec):
        raise ParameterError("spec", type(spec).__name__, "a tiltcas.flight.vehicles.VehicleSpec")
    if spec.design != "paper":
        raise ParameterError("design", spec.design, "'paper' (the exported law's design model)")
    if spec.timing != ControlTiming():
        raise ParameterError(
            "timing",
            spec.timing.to_dict(),
            "the default (the rate is control_rate; no delay or noise)",
        )


def fly_rotorpy(
    gait: Sequence[float],
    gains: Gains = Gains(),
    *,
    law="paper",
    spec: VehicleSpec = VehicleSpec(plant=PlantOptions("rigid")),
    options: RotorpyOptions = RotorpyOptions(),
    duration: float = 20.0,
    control_rate: float = 500.0,
    x0: Sequence[float] | None = None,
    offset: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
    criteria: StabilityCriteria = StabilityCriteria(),
    controller: CController | None = None,
    max_steps: int = 200_000,
) -> RotorpyFlight:
    """One closed-loop flight of the exported C law on RotorPy's tilted multirotor.

    Every control period T = 1 / ``control_rate``: measure the plant state off RotorPy's
    state (:func:`tiltcas.flight.rotorpy_plant.plant_state_of`: W_R of the quaternion,
    varpi = s * rotor speeds), call the C law, feed the sample to the stability monitor,
    integrate U into the speed command (the dynamic extension, module docstring) and take
    one ``Multirotor.step`` of T with RotorPy's wind profile, as RotorPy's own ``simulate``
    loop does. The flight stops at the first event of the criterion.

    Parameters
    ----------
    gait : sequence of 4 float
        Tilt angles, rad.
    gains : Gains
    law : str or ControlLaw
        One of :data:`LAWS`, or a :class:`~tiltcas.model.laws.ControlLaw` (the integral
        law's ki, INDI's cut-off, below half ``control_rate``). A law with state
        (integral, INDI) is started at the first sample (``tiltcas_law_init``) and updated
        after each command with the U sent (no delay line, no motor limit: held = applied);
        INDI reads the specific force of RotorPy's state derivative (an ideal
        accelerometer, :func:`_specific_force`).
    spec : VehicleSpec
        Nominal vehicle (the law's) and plant errors (RotorPy's vehicle); the plant must be
        ``"rigid"``, without rotor inertia or motor limits, the design ``"paper"``, the
        timing the default.
    options : RotorpyOptions
    duration : float
        s; a whole number of control periods, at least the settling window.
    control_rate : float
        Hz.
    x0 : sequence of 22 float, optional
        Initial plant state (default Section 5.3).
    offset : sequence of 4 float
        Constant reference (phi_r, theta_r, psi_r, Z_r).
    criteria : StabilityCriteria
    controller : CController, optional
        Default :func:`law_controller` (``law``, ``spec.vehicle``).
    max_steps : int
        Refuse a flight of more control periods (each is one ``solve_ivp`` call in
        Python, 3-10 ms: the default is 10-30 minutes of work).

    Returns
    -------
    RotorpyFlight

    Raises
    ------
    ParameterError
        On a bad value or a missing rotorpy, before any flight.
    tiltcas.errors.BudgetError
        If the flight has more than ``max_steps`` control periods.
    """
    from tiltcas.flight.rotorpy_plant import (
        plant_state_of,
        quad_params_of,
        require_rotorpy,
        rotorpy_state,
        tilted_multirotor_class,
    )
    from tiltcas.flight.stability import check_judgeable
    from tiltcas.flight.vehicles import check_spec
    from tiltcas.model.reference import Reference

    alpha = np.asarray(as_gait(gait), dtype=float)
    if not isinstance(gains, Gains):
        raise ParameterError("gains", type(gains).__name__, "a tiltcas.model.params.Gains")
    from tiltcas.model.laws import ControlLaw

    control_law = law if isinstance(law, ControlLaw) else None
    if control_law is None:
        if law not in LAWS:
            raise ParameterError("law", law, "one of " + ", ".join(LAWS))
        control_law = ControlLaw(law)
    if control_law.name not in LAWS:
        raise ParameterError("law", control_law.name, "one of " + ", ".join(LAWS))
    law = control_law.name
    if not isinstance(options, RotorpyOptions):
        raise ParameterError("options", type(options).__name__, "a RotorpyOptions")
    if not isinstance(criteria, StabilityCriteria):
        raise ParameterError("criteria", criteria, "a tiltcas.model.params.StabilityCriteria")
    check_spec(spec)
    _check_spec(spec)
    duration = check_positive("duration", duration)
    rate = check_positive("control_rate", control_rate)
    n = int(round(duration * rate))
    if n < 1 or abs(n - duration * rate) > 1e-6 * max(1.0, duration * rate):
        raise ParameterError("duration", duration, f"a whole number of control periods of 1/{rate:g} s")
    ControlTiming(rate).check_flight(duration)
    control_law.check_rate(rate)
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ParameterError("max_steps", max_steps, "an integer >= 1")
    if n > max_steps:
        raise BudgetError(
            f"a RotorPy flight of {n} control periods ({duration:g} s at {rate:g} Hz) exceeds "
            f"--max-steps {max_steps} (each period is one solve_ivp call, 3-10 ms); raise --max-steps "
            "or fly shorter or slower"
        )
    check_judgeable(criteria, duration)
    from tiltcas.flight.simulator import batch_inputs

    x0s = None if x0 is None else [x0]
    _, _, x0_arr, offset_v = batch_inputs([alpha], gains, x0s, offset, 1)  # shape, rotation, reference
    x0_v = x0_arr[0]
    require_rotorpy()
    qp = quad_params_of(spec.vehicle, spec.plant, options.motor_time_constant, _aero(options))
    ctl = controller if controller is not None else law_controller(control_law, spec.vehicle)
    if getattr(ctl, "law", law) != law:
        raise ParameterError("controller", getattr(ctl, "law", None), f"a controller of the {law} law")
    accelerometer = bool(getattr(ctl, "needs_accelerometer", False))

    from rotorpy.wind.default_winds import ConstantWind

    pv = perturbed_vehicle(spec.vehicle, spec.plant.errors)
    quad = tilted_multirotor_class()(
        qp,
        alpha,
        pv,
        aero=options.aero,
        integrator_kwargs={"method": options.method, "rtol": options.rtol, "atol": options.atol},
    )
    wind = ConstantWind(*options.wind)
    period = 1.0 / rate
    signs = np.array(REQUIRED_SIGNS, dtype=float)  # varpi_i = s_i w_i (rotorpy_plant's conventions)
    gv = gains.as_vector()
    ref16 = np.asarray(Reference.constant().evaluate(np.zeros(1), offset_v), dtype=float)[0]
    mon = Monitor(criteria, duration)
    state = rotorpy_state(x0_v, wind.update(0.0, x0_v[0:3]))
    omega_c = x0_v[18:22].copy()  # the extension's integrator: the commanded speeds, signed
    rows: list[np.ndarray] = []
    psi_prev = None
    for k in range(n + 1):
        t = k * period
        with np.errstate(all="ignore"):
            try:
                xp = plant_state_of(state)
            except ValueError:  # a quaternion gone non-finite: judged not_finite below
                xp = np.full(22, np.nan)
            f_b = _specific_force(quad, state, xp) if accelerometer else None
            if k == 0:
                ctl.start(xp, f_b)
            u, det, cond = ctl(xp, ref16, alpha, gv, f_b)
            att = _euler(xp, psi_prev)
        psi_prev = att[2]
        finite = bool(np.all(np.isfinite(xp)) and np.all(np.isfinite(u)))
        rows.append(np.concatenate([[t], xp, att, u, [det, cond]]))
        mon.update(
            np.array([t]),
            attitude=att[None],
            z=xp[2:3],
            varpi=xp[None, 18:22],
            omega=xp[None, 15:18],
            det=np.array([det]),
            cond=np.array([cond]),
            finite=np.array([finite]),
            reference=ref16[None, 0:4],
        )
        if mon.done or k == n:
            break
        omega_c = omega_c + u * period
        ctl.advance(u, u, period)  # no delay line, no motor limit: held = applied = u
        state["wind"] = wind.update(t, state["x"])
        try:
            with np.errstate(all="ignore"):
                state = quad.step(state, {"cmd_motor_speeds": signs * omega_c}, period)
        except (ValueError, ArithmeticError) as exc:  # solve_ivp on a state gone non-finite
            mon.fail("integrator_failure", t, f"RotorPy's step from t = {t:g} s failed: {exc}"[:300])
            break
    s = np.array(rows)
    result = FlightResult(
        gait=tuple(float(a) for a in alpha),
        t=s[:, 0],
        x=s[:, 1:23],
        attitude=s[:, 23:26],
        z=s[:, 3],
        varpi=s[:, 19:23],
        u=s[:, 26:30],
        det_delta=s[:, 30],
        cond_delta=s[:, 31],
        reference=np.tile(offset_v, (len(s), 1)),
        verdict=mon.verdict(),
        max_abs_attitude=mon.max_abs_attitude.copy(),
        min_abs_varpi=mon.min_abs_varpi.copy(),
        sign_change=mon.sign_change,
        gains=gains,
        config=SimulationConfig(duration=duration, dt=period),
        criteria=criteria,
        reference_name="constant",
        vehicle_info=_vehicle_info(spec, qp, options, rate, control_law),
        law=control_law,
    )
    return RotorpyFlight(result, law, options, rate, qp, ctl.digest)


def _specific_force(quad, state: dict, xp: np.ndarray) -> np.ndarray:
    """What an ideal accelerometer reads: the specific force in the body frame, m/s^2.

    f_b = W_R^T (v' - g_vec), g_vec = (0, 0, -g): RotorPy's total non-gravitational force
    (thrust, rotor drag, frame drag) over the mass, with the acceleration v' of its own
    state derivative (which does not depend on the speed command: the thrust follows the
    rotor speeds, a state).
    """
    vdot = quad.statedot(state, {"cmd_motor_speeds": state["rotor_speeds"]}, 0.0)["vdot"]
    R = xp[6:15].reshape(3, 3, order="F")
    return R.T @ (np.asarray(vdot, dtype=float) + np.array([0.0, 0.0, quad.g]))


def _aero(options: RotorpyOptions) -> dict[str, float]:
    """The aerodynamic coefficients flown: RotorPy's defaults with the overrides, or none."""
    if not options.aero:
        return {}
    from tiltcas.flight.rotorpy_plant import AERO_KEYS, rotorpy_defaults

    defaults = rotorpy_defaults()
    return {**{k: defaults[k] for k in AERO_KEYS}, **dict(options.coefficients)}


def _euler(xp: np.ndarray, psi_prev: float | None) -> np.ndarray:
    """(phi, theta, psi) of W_R as tiltcas's ``measure`` (Eq. (2)), psi on the branch nearest the last."""
    R = xp[6:15].reshape(3, 3, order="F")
    phi = np.arctan2(R[2, 1], R[2, 2])
    theta = np.arctan2(-R[2, 0], np.hypot(R[2, 1], R[2, 2]))
    psi = np.arctan2(R[1, 0], R[0, 0])
    if psi_prev is not None:
        psi += 2 * np.pi * np.floor((psi_prev - psi) / (2 * np.pi) + 0.5)
    return np.array([phi, theta, psi])


def _vehicle_info(spec: VehicleSpec, qp: dict, options: RotorpyOptions, rate: float, law) -> dict:
    """The ``plant`` and ``design`` blocks of a result, as the simulator writes them."""
    plant = spec.plant.to_dict()
    plant["model"] = "rotorpy"
    plant["effective"] = {
        **asdict(perturbed_vehicle(spec.vehicle, spec.plant.errors)),
        "com_offset": list(com_offset(spec.vehicle, spec.plant.errors)),
    }
    plant["motor_time_constant"] = qp["tau_m"]
    plant["aero"] = options.aero
    plant["wind"] = list(options.wind)
    plant["bound_time"] = None
    design = {
        "nominal": asdict(spec.vehicle),
        "model": spec.design,
        "rotor_inertia": 0.0,
        "drift": "derived",
        "timing": ControlTiming(rate).to_dict(),
        "law": law.to_dict(),
    }
    return {"plant": plant, "design": design}
