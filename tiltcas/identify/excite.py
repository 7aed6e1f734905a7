"""Excitation plans and synthetic logs: what to fly for an identifiable log, and flying it.

A *plan* is a reference y_r(t) = (phi_r, theta_r, psi_r, Z_r) for the FL law of
Eqs. (9)-(15). :func:`multisine` makes one: on each output a sum of sines on its own
frequencies (interleaved between the outputs, so each sine excites one output; Schroeder
phases keep the peak low), faded in and out over ``fade`` seconds with a raised cosine so
the reference starts and ends at rest. Its derivatives up to y_r''' are CasADi's, exact.

The plan file (:func:`write_plan`, :func:`read_plan`) is a CSV with the columns
``t, phi_r, theta_r, psi_r, Z_r`` (s, rad, m) and, optionally, their first three time
derivatives ``d1_phi_r .. d3_Z_r``; without them the derivatives come from a cubic
spline of the samples. :func:`plan_reference` turns it into a
:class:`tiltcas.model.reference.Reference` (linear interpolation of the 16 columns).

:func:`fly_plan` flies a plan on tiltcas's :class:`~tiltcas.flight.simulator.Simulator`
(any plant option of the spec) and returns the log a vehicle would write
(:class:`~tiltcas.identify.logs.FlightLog`): motor speeds, body rates, attitude, and the
specific force at the centre of mass (W_R^T (v' + g e_z), from the plant's own right-hand
side), each with Gaussian noise of the given standard deviation.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.identify.logs import FlightLog
from tiltcas.inputs import read_text
from tiltcas.model.params import StabilityCriteria
from tiltcas.model.reference import Reference

__all__ = [
    "Plan",
    "LogNoise",
    "PLAN_COLUMNS",
    "DEFAULT_AMPLITUDES",
    "multisine",
    "write_plan",
    "read_plan",
    "plan_reference",
    "fly_plan",
    "log_from_result",
]

_OUT = ("phi_r", "theta_r", "psi_r", "Z_r")
#: Columns of a plan file: t, y_r, and optionally d1_*, d2_*, d3_* of each output.
PLAN_COLUMNS: tuple[str, ...] = ("t", *_OUT, *(f"d{k}_{n}" for k in (1, 2, 3) for n in _OUT))
#: Default peak amplitudes of a multisine: phi, theta, psi (rad), Z (m).
DEFAULT_AMPLITUDES: tuple[float, float, float, float] = (0.1, 0.1, 0.1, 0.03)


@dataclass(frozen=True)
class Plan:
    """A reference sampled on a grid: ``y`` (N, 16) = [y_r, y_r', y_r'', y_r'''] at ``t`` (N,)."""

    t: np.ndarray
    y: np.ndarray
    name: str = "plan"

    @property
    def duration(self) -> float:
        """Length, s."""
        return float(self.t[-1] - self.t[0])


@dataclass(frozen=True)
class LogNoise:
    """Standard deviations of the logged signals' Gaussian noise.

    Attributes
    ----------
    gyro : float
        Body rates, rad/s.
    accel : float
        Specific force, m/s^2.
    motor : float
        Motor speeds, rad/s.
    attitude : float
        Euler angles, rad.
    """

    gyro: float = 0.005
    accel: float = 0.05
    motor: float = 2.0
    attitude: float = 0.0

    def __post_init__(self) -> None:
        for k in ("gyro", "accel", "motor", "attitude"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"noise[{k}]", v, "a standard deviation >= 0")

    @classmethod
    def parse(cls, items: Sequence[str] | None) -> LogNoise:
        """From ``KEY=SIGMA`` strings (keys gyro, accel, motor, attitude); missing keys keep the defaults."""
        out = {}
        for text in items or ():
            k, sep, v = str(text).partition("=")
            k = k.strip()
            if not sep or k not in ("gyro", "accel", "motor", "attitude"):
                raise ParameterError("noise", text, "KEY=SIGMA with KEY one of gyro, accel, motor, attitude")
            if k in out:
                raise ParameterError("noise", text, f"each KEY once ({k} is given twice)")
            try:
                out[k] = float(v)
            except ValueError:
                raise ParameterError("noise", text, "KEY=SIGMA with SIGMA a number") from None
        return cls(**out)


def _check_amplitudes(amplitudes: Sequence[float], criteria: StabilityCriteria) -> tuple[float, ...]:
    amps = tuple(float(a) for a in amplitudes)
    if len(amps) != 4 or not all(math.isfinite(a) and a >= 0 for a in amps):
        raise ParameterError(
            "amplitudes", amplitudes, "four peak amplitudes >= 0: phi, theta, psi (rad), Z (m)"
        )
    lim = criteria.attitude_max / 4
    for i, name in enumerate(("phi", "theta")):
        if amps[i] > lim:
            raise ParameterError(
                f"amplitude[{name}]",
                amps[i],
                f"a peak of at most attitude_max / 4 = {lim:.3g} rad (the stability criterion's limit "
                f"{criteria.attitude_max:.3g} rad with room for the tracking error)",
            )
    if amps[3] > criteria.z_max / 10:
        raise ParameterError(
            "amplitude[Z]", amps[3], f"a peak of at most z_max / 10 = {criteria.z_max / 10:g} m"
        )
    if not any(amps):
        raise ParameterError("amplitudes", amps, "at least one amplitude > 0 (a plan that excites something)")
    return amps


def multisine(
    duration: float,
    amplitudes: Sequence[float] = DEFAULT_AMPLITUDES,
    f_min: float = 0.1,
    f_max: float = 2.0,
    sines: int = 5,
    fade: float = 2.0,
    rate: float = 250.0,
    criteria: StabilityCriteria = StabilityCriteria(),
) -> tuple[Plan, Reference]:
    """A multisine plan (the module docstring) and its exact Reference.

    Parameters
    ----------
    duration : float
        Length, s (>= 4 fade).
    amplitudes : sequence of 4 float
        Peak amplitude of each output's multisine: phi, theta, psi (rad), Z (m); phi and
        theta at most a quarter of the criterion's attitude limit.
    f_min, f_max : float
        Frequency band, Hz.
    sines : int
        Sines per output.
    fade : float
        Raised-cosine fade in and out, s.
    rate : float
        Sample rate of the plan's grid, Hz.

    Returns
    -------
    (Plan, Reference)
    """
    amps = _check_amplitudes(amplitudes, criteria)
    if not (math.isfinite(duration) and duration >= max(4 * fade, 1.0)):
        raise ParameterError(
            "duration", duration, f"a duration >= max(4 x fade, 1 s) = {max(4 * fade, 1.0):g} s"
        )
    if not (0 < f_min < f_max) or not math.isfinite(f_max):
        raise ParameterError("f_max", f_max, f"a band 0 < f_min ({f_min:g}) < f_max")
    if not (isinstance(sines, int) and 1 <= sines <= 50):
        raise ParameterError("sines", sines, "an integer in [1, 50]")
    if not (math.isfinite(rate) and rate > 2 * f_max):
        raise ParameterError("rate", rate, f"a sample rate above 2 f_max = {2 * f_max:g} Hz")
    n_f = 4 * sines
    freqs = np.linspace(f_min, f_max, n_f)
    t = ca.SX.sym("t")
    window = _fade(t, duration, fade)
    comps = []
    for j in range(4):
        fj = freqs[j::4]
        k = np.arange(1, sines + 1)
        phase = -np.pi * k * (k - 1) / sines  # Schroeder
        s = sum(ca.sin(2 * np.pi * f * t + ph) for f, ph in zip(fj, phase, strict=True))
        tt = np.linspace(0, duration, 4001)
        peak = np.max(np.abs(sum(np.sin(2 * np.pi * f * tt + ph) for f, ph in zip(fj, phase, strict=True))))
        comps.append(amps[j] / peak * window * s)
    name = f"multisine {f_min:g}-{f_max:g} Hz, {sines} sines per output, peaks {list(amps)}"
    # from_expression calls f with its own symbol: substitute ours.
    ref = Reference.from_expression(lambda s: [ca.substitute(c, t, s) for c in comps], name)
    grid = np.arange(int(round(duration * rate)) + 1) / rate
    return Plan(grid, ref.evaluate(grid), name), ref


def _fade(t: ca.SX, duration: float, fade: float) -> ca.SX:
    """A ramp 0 -> 1 over [0, fade] and 1 -> 0 over [duration - fade, duration].

    The polynomial s^4 (35 - 84 s + 70 s^2 - 20 s^3): its first three derivatives vanish at
    both ends, so the third derivative of the faded multisine is continuous.
    """

    def ramp(s):  # s in [0, 1]: 0 -> 1 with zero first three derivatives at the ends
        s = ca.fmin(ca.fmax(s, 0), 1)
        return s**4 * (35 - 84 * s + 70 * s**2 - 20 * s**3)

    return ramp(t / fade) * ramp((duration - t) / fade)


def write_plan(plan: Plan, path: str | Path) -> Path:
    """Write a plan file (every column of :data:`PLAN_COLUMNS`)."""
    buf = io.StringIO()
    buf.write(f"# tiltcas excitation plan: {plan.name}\n")
    np.savetxt(
        buf,
        np.column_stack([plan.t, plan.y]),
        delimiter=",",
        fmt="%.12g",
        header=",".join(PLAN_COLUMNS),
        comments="",
    )
    Path(path).write_text(buf.getvalue())
    return Path(path)


def read_plan(path: str | Path) -> Plan:
    """Read a plan file; without derivative columns they come from a cubic spline of y_r.

    Raises
    ------
    ParameterError
        A missing column, a non-number, non-increasing time, or |phi_r|, |theta_r| >= pi/2.
    """
    from scipy.interpolate import CubicSpline

    name = str(path)
    text = read_text(path, "plan", limit=256 * 2**20, kind="CSV")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ParameterError("plan", name, "a CSV file with a header row")
    header = [h.strip() for h in lines[0].split(",")]
    missing = [c for c in PLAN_COLUMNS[:5] if c not in header]
    if missing:
        raise ParameterError(
            f"{name}: columns", ", ".join(missing), "the columns " + ", ".join(PLAN_COLUMNS[:5])
        )
    try:
        data = np.loadtxt(io.StringIO("\n".join(lines[1:])), delimiter=",", ndmin=2)
    except ValueError as exc:
        raise ParameterError(
            f"{name}: values", str(exc).splitlines()[0][:160], "numbers in every column"
        ) from None
    if data.shape[0] < 4 or not np.all(np.isfinite(data)):
        raise ParameterError(f"{name}: rows", data.shape[0], "at least 4 rows of finite numbers")
    t = data[:, header.index("t")]
    if np.any(np.diff(t) <= 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise ParameterError(f"{name}: t[{i}]", float(t[i]), "strictly increasing time stamps")
    y0 = data[:, [header.index(c) for c in _OUT]]
    if np.any(np.abs(y0[:, 0:2]) >= np.pi / 2):
        raise ParameterError(
            f"{name}: phi_r, theta_r", float(np.abs(y0[:, 0:2]).max()), "|phi_r|, |theta_r| < pi/2"
        )
    if all(c in header for c in PLAN_COLUMNS):
        y = data[:, [header.index(c) for c in PLAN_COLUMNS[1:]]]
    else:
        cs = CubicSpline(t, y0, axis=0)
        y = np.hstack([y0, cs(t, 1), cs(t, 2), cs(t, 3)])
    return Plan(t, y, f"plan file {Path(name).name}")


def plan_reference(plan: Plan) -> Reference:
    """The plan as a Reference: each of the 16 columns linear in time between samples (held at the ends)."""
    t = ca.SX.sym("t")
    tt = ca.fmin(ca.fmax(t, float(plan.t[0])), float(plan.t[-1]))
    interp = ca.interpolant("plan", "linear", [plan.t.tolist()], plan.y.T.ravel(order="F").tolist())
    cols = interp(tt)
    parts = [[cols[4 * k + j] for j in range(4)] for k in range(4)]
    return Reference.from_derivatives(
        lambda s: [[ca.substitute(c, t, s) for c in p] for p in parts], plan.name
    )


def fly_plan(
    plan: Plan | Reference,
    spec,
    gait: Sequence[float],
    duration: float | None = None,
    gains=None,
    noise: LogNoise = LogNoise(),
    rate: float = 250.0,
    seed: int = 0,
    start: str = "trim",
    law=None,
) -> tuple[FlightLog, object]:
    """Fly a plan on the Simulator and log it as a vehicle would (module docstring).

    Parameters
    ----------
    plan : Plan or Reference
    spec : VehicleSpec
        What flies (plant options, parameter errors) and what the law is designed with.
    gait : sequence of 4 float
        Tilt angles, rad.
    duration : float, optional
        Flight time, s (default the plan's).
    gains : Gains, optional
        Default the Hurwitz gains (3, 3, 1) of the admissible stage.
    noise : LogNoise
    rate : float
        Log rate, Hz (the simulation step is 1 / rate).
    seed : int
        Seed of the noise.
    start : str
        ``"trim"`` (level hover trim of the gait, the default) or ``"paper"``.
    law : ControlLaw, optional
        The gait law that flies (default the paper's; :mod:`tiltcas.model.laws`). A
        vehicle whose centre of mass is off the arms' centre needs ``integral`` or ``indi``:
        the paper's law leaves the offset's torque uncancelled.

    Returns
    -------
    (FlightLog, FlightResult)
        The noisy log (with the gait as alpha columns) and the flight.

    Raises
    ------
    ParameterError
        If the flight fails the stability criterion before its end (the event named).
    """
    from tiltcas.flight.simulator import Simulator
    from tiltcas.flight.starts import initial_state
    from tiltcas.model.params import Gains, SimulationConfig, as_gait

    gait = as_gait(gait)
    ref = plan if isinstance(plan, Reference) else plan_reference(plan)
    if duration is None:
        if isinstance(plan, Reference):
            raise ParameterError("duration", None, "a duration for a Reference plan")
        duration = plan.duration
    dt = 1.0 / rate
    n = int(round(duration * rate))
    gains = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3) if gains is None else gains
    sim = Simulator(spec, ref) if law is None else Simulator(spec, ref, law=law)
    res = sim.run(
        gait, gains, initial_state(start, gait, spec.vehicle), SimulationConfig(duration=n * dt, dt=dt)
    )
    if not res.verdict.stable and res.verdict.cause != "not_settled":
        raise ParameterError(
            "plan",
            ref.name,
            f"a plan the vehicle flies: the flight failed at t = {res.verdict.t_fail:.3g} s "
            f"({res.verdict.cause}: {res.verdict.detail}); lower the amplitudes or use other gains, "
            "or, for a vehicle the law's design does not match (e.g. a centre-of-mass offset), a robust law "
            "(law=ControlLaw('indi'), --law indi)",
        )
    return log_from_result(res, spec, noise, seed, ref.name), res


def log_from_result(result, spec, noise: LogNoise = LogNoise(), seed: int = 0, name: str = "") -> FlightLog:
    """The log a vehicle would write of a flown :class:`~tiltcas.flight.results.FlightResult`.

    Motor speeds, body rates, attitude and the specific force at the centre of mass,
    W_R^T (v' + g e_z) with v' from the plant's own right-hand side
    (:func:`tiltcas.flight.plant.build_plant` with the spec's plant vector), each with
    Gaussian noise (seeded), and the flight's gait as alpha columns. The samples are the
    result's (every ``record_every``-th step).
    """
    from tiltcas.flight.plant import build_plant, plant_parameters

    plant = build_plant(spec.plant.model, spec.plant.rotor_inertia > 0, spec.vehicle.g)
    p = plant_parameters(spec.vehicle, spec.plant, [result.gait])[:, 0]
    xdot = np.asarray(plant.map(result.t.size)(result.x.T, result.u.T, p)).T
    R = result.x[:, 6:15].reshape(-1, 3, 3).transpose(0, 2, 1)  # column-major vec -> R
    acc = xdot[:, 3:6] + np.array([0.0, 0.0, spec.vehicle.g])
    force = np.einsum("nji,nj->ni", R, acc)  # W_R^T (v' + g e_z)
    rng = np.random.default_rng(seed)

    def noisy(a, s):
        return a + s * rng.standard_normal(a.shape) if s > 0 else a.copy()

    return FlightLog(
        t=result.t.copy(),
        varpi=noisy(result.varpi, noise.motor),
        omega=noisy(result.x[:, 15:18], noise.gyro),
        force=noisy(force, noise.accel),
        attitude=noisy(np.unwrap(result.attitude, axis=0), noise.attitude),
        alpha=np.tile(np.asarray(result.gait, float), (result.t.size, 1)),
        source=f"synthetic: {name or result.reference_name}",
    )
