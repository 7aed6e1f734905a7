"""Helpers shared by the command modules: argument types, gains, JSON output."""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import fields
from typing import Any

import numpy as np

from tiltcas.model.params import Gains, SimulationConfig, StabilityCriteria

__all__ = [
    "finite_float",
    "positive_float",
    "nonnegative_float",
    "seed_int",
    "int_in",
    "positive_int",
    "add_gait_option",
    "add_reference_option",
    "add_gain_options",
    "gains_from_args",
    "add_law_options",
    "law_from_args",
    "add_criteria_options",
    "criteria_from_args",
    "add_simulation_options",
    "config_from_args",
    "print_json",
    "add_plant_options",
    "add_start_option",
    "add_execution_options",
    "dask_address",
    "vehicle_spec_from_args",
]


def finite_float(text: str) -> float:
    """Argparse type: a finite real number."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return x


def positive_int(text: str) -> int:
    """Argparse type: an integer >= 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    return n


def positive_float(text: str) -> float:
    """Argparse type: a finite number > 0."""
    x = finite_float(text)
    if x <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return x


def nonnegative_float(text: str) -> float:
    """Argparse type: a finite number >= 0."""
    x = finite_float(text)
    if x < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return x


def int_in(lo: int, hi: int):
    """Argparse type factory: an integer in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not lo <= n <= hi:
            raise argparse.ArgumentTypeError(f"{text!r} must be an integer in [{lo}, {hi}]")
        return n

    parse.__name__ = f"integer in [{lo}, {hi}]"
    return parse


def seed_int(text: str) -> int:
    """Argparse type: a random seed, an integer in [0, 2**63)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= n < 2**63:
        raise argparse.ArgumentTypeError(f"{text!r}: a seed is an integer in [0, 2**63)")
    return n


def add_gait_option(parser: argparse.ArgumentParser, required: bool = True, help: str | None = None) -> None:
    """``--gait A1 A2 A3 A4``: the four tilt angles, rad (finite)."""
    parser.add_argument(
        "--gait",
        nargs=4,
        type=finite_float,
        required=required,
        metavar=("A1", "A2", "A3", "A4"),
        help=help or "tilt angles alpha1..alpha4, rad (required)",
    )


def add_reference_option(parser: argparse.ArgumentParser) -> None:
    """``--reference PHI THETA PSI Z``: the constant reference y_r (default zero, Section 5.3)."""
    parser.add_argument(
        "--reference",
        nargs=4,
        type=finite_float,
        default=[0.0, 0.0, 0.0, 0.0],
        metavar=("PHI", "THETA", "PSI", "Z"),
        help="constant reference y_r, rad and m (default: 0 0 0 0, Section 5.3)",
    )


def add_gain_options(parser: argparse.ArgumentParser) -> None:
    """``--kp K1 K2 K3`` (attitude, all axes) and ``--kpz K1 K2 K3`` (altitude)."""
    g = Gains()
    parser.add_argument(
        "--kp",
        nargs=3,
        type=finite_float,
        metavar=("KP1", "KP2", "KP3"),
        default=None,
        help="attitude gains K_P1 K_P2 K_P3 of Eq. (14), same on every axis "
        f"(default: {g.kp1[0]:g} {g.kp2[0]:g} {g.kp3[0]:g}, Section 3.2; with --law integral or indi "
        "the pole placement of docs/laws.md)",
    )
    parser.add_argument(
        "--kpz",
        nargs=3,
        type=finite_float,
        metavar=("KPZ1", "KPZ2", "KPZ3"),
        default=None,
        help=f"altitude gains of Eq. (15) (default: {g.kpz1:g} {g.kpz2:g} {g.kpz3:g}; with --law "
        "integral or indi the pole placement of docs/laws.md)",
    )


def gains_from_args(args: argparse.Namespace) -> Gains:
    """The :class:`Gains` given by :func:`add_gain_options` (and :func:`add_law_options`).

    Without ``--kp``/``--kpz`` the gains are the gains file's (``--gains``), else the
    law's defaults: the paper's for the paper law, the pole placement's for the others.
    """
    return law_from_args(args)[1]


def add_law_options(parser: argparse.ArgumentParser) -> None:
    """``--law``, ``--ki``, ``--indi-cutoff``, ``--gains FILE`` (docs/laws.md)."""
    from tiltcas.model.laws import DEFAULT_CUTOFF_HZ, LAW_NAMES

    g = parser.add_argument_group(
        "gait law (docs/laws.md)",
        "The paper's feedback linearization (default), the same with integral action, or "
        "its incremental form (INDI) on measured output derivatives.",
    )
    g.add_argument(
        "--law",
        choices=LAW_NAMES,
        default=None,
        help="gait control law (default: paper, or the --gains file's)",
    )
    g.add_argument(
        "--ki",
        nargs=2,
        type=nonnegative_float,
        metavar=("KI", "KIZ"),
        default=None,
        help="integral gains of --law integral: attitude (every axis) and altitude, 1/s^4 "
        "(default: the pole placement's, 1 1)",
    )
    g.add_argument(
        "--indi-cutoff",
        type=positive_float,
        metavar="HZ",
        default=None,
        help=f"cut-off of the INDI filters, Hz; below half the control rate (default: {DEFAULT_CUTOFF_HZ:g})",
    )
    g.add_argument(
        "--gains",
        metavar="FILE",
        default=None,
        dest="gains_file",
        help="a gains file (.toml or .json, as tiltcas tune writes): the law and its gains; "
        "--law, --kp, --kpz, --ki, --indi-cutoff given beside it override it (default: none)",
    )


def law_from_args(args: argparse.Namespace):
    """The :class:`~tiltcas.model.laws.ControlLaw` and :class:`Gains` of the command line.

    Raises
    ------
    tiltcas.errors.ParameterError
        A bad gains file, or an option that does not apply to the law (``--ki`` without
        ``--law integral``, ``--indi-cutoff`` without ``--law indi``).
    """
    from dataclasses import replace

    from tiltcas.errors import ParameterError
    from tiltcas.model.laws import ControlLaw, default_gains

    law, gains = ControlLaw(), None
    if getattr(args, "gains_file", None):
        from tiltcas.model.gains_file import load_gains

        law, gains = load_gains(args.gains_file)
    name = getattr(args, "law", None)
    if name is not None and name != law.name:
        law, gains = ControlLaw(name), None  # another law: the file's gains do not apply
    defaults, ki_default = default_gains(law.name)
    if gains is None:
        gains = defaults
        if law.name == "integral" and law.ki is None:
            law = replace(law, ki=ki_default)
    if getattr(args, "ki", None) is not None:
        if law.name != "integral":
            raise ParameterError("ki", list(args.ki), "--law integral (the other laws have no integrator)")
        ki, kiz = args.ki
        law = replace(law, ki=(ki, ki, ki, kiz))
    if getattr(args, "indi_cutoff", None) is not None:
        if law.name != "indi":
            raise ParameterError("indi_cutoff", args.indi_cutoff, "--law indi (only INDI has a filter)")
        law = replace(law, cutoff=args.indi_cutoff)
    if getattr(args, "kp", None) is not None:
        k1, k2, k3 = args.kp
        gains = replace(gains, kp1=(k1,) * 3, kp2=(k2,) * 3, kp3=(k3,) * 3)
    if getattr(args, "kpz", None) is not None:
        gains = replace(gains, kpz1=args.kpz[0], kpz2=args.kpz[1], kpz3=args.kpz[2])
    return law, gains


#: Meaning and unit of each :class:`StabilityCriteria` field, for the option help.
CRITERIA_HELP: dict[str, tuple[str, str]] = {
    "varpi_min": ("unstable once a propeller speed |varpi_i| falls to or below this", "rad/s"),
    "cond_max": ("unstable once the condition number of the decoupling matrix exceeds this", "-"),
    "attitude_max": ("unstable once |phi| or |theta| exceeds this (at most pi/2)", "rad"),
    "varpi_max": ("diverged once a propeller speed |varpi_i| exceeds this", "rad/s"),
    "omega_max": ("diverged once a body rate exceeds this", "rad/s"),
    "z_max": ("diverged once the altitude error |Z - Z_r| exceeds this", "m"),
    "settle_window": ("stable only if settled over the last this-many seconds", "s"),
    "attitude_tol": ("settling tolerance of each attitude error", "rad"),
    "z_tol": ("settling tolerance of the altitude error", "m"),
}


def add_criteria_options(parser: argparse.ArgumentParser) -> None:
    """One option per :class:`StabilityCriteria` field, ``--varpi-min`` etc."""
    group = parser.add_argument_group(
        "stability criterion (docs/stability.md)",
        "A flight is unstable at the first sample where a propeller speed touches zero, the "
        "decoupling matrix is ill-conditioned or the attitude leaves its range, diverged where a "
        "speed, rate or altitude error grows past its bound, and stable if none happens and "
        "every output settles within its tolerance over the final window.",
    )
    for f in fields(StabilityCriteria):
        text, unit = CRITERIA_HELP.get(f.name, (f.name.replace("_", " "), ""))
        group.add_argument(
            "--" + f.name.replace("_", "-"),
            type=finite_float,
            default=f.default,
            dest=f"crit_{f.name}",
            metavar="X",
            help=f"{text}, {unit} (default: {f.default:g})"
            if unit != "-"
            else f"{text} (default: {f.default:g})",
        )


def criteria_from_args(args: argparse.Namespace) -> StabilityCriteria:
    """The :class:`StabilityCriteria` given by :func:`add_criteria_options`."""
    return StabilityCriteria(**{f.name: getattr(args, f"crit_{f.name}") for f in fields(StabilityCriteria)})


def add_simulation_options(parser: argparse.ArgumentParser) -> None:
    """``--duration``, ``--dt``, ``--integrator``."""
    c = SimulationConfig()
    parser.add_argument(
        "--duration",
        type=finite_float,
        default=c.duration,
        metavar="T",
        help=f"simulated time, s (default: {c.duration:g})",
    )
    parser.add_argument(
        "--dt",
        type=finite_float,
        default=c.dt,
        metavar="DT",
        help=f"fixed step and output sample time, s; must divide --duration (default: {c.dt:g})",
    )
    parser.add_argument(
        "--integrator",
        choices=("rk4", "cvodes"),
        default=c.integrator,
        help=f"integrator: rk4 (fixed step) or cvodes (adaptive, the reference) (default: {c.integrator})",
    )


def config_from_args(args: argparse.Namespace) -> SimulationConfig:
    """The :class:`SimulationConfig` given by :func:`add_simulation_options`."""
    return SimulationConfig(duration=args.duration, dt=args.dt, integrator=args.integrator)


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def print_json(obj: Any) -> None:
    """Print an object as indented JSON (NaN and infinities as null)."""

    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    json.dump(clean(json.loads(json.dumps(obj, default=_default))), sys.stdout, indent=2)
    sys.stdout.write("\n")


def dask_address(text: str) -> str:
    """Argparse type: a Dask scheduler address, ``[scheme://]host:port``."""
    import re

    if not re.fullmatch(r"(?:[a-z][a-z0-9+.-]*://)?[A-Za-z0-9_.\-\[\]:]*[A-Za-z0-9\]]:\d{1,5}", text):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a scheduler address like tcp://host:8786")
    port = int(text.rsplit(":", 1)[1])
    if not 0 < port < 65536:
        raise argparse.ArgumentTypeError(f"{text!r}: port {port} is not in 1..65535")
    return text


def add_start_option(group: argparse._ArgumentGroup | argparse.ArgumentParser, help: str) -> None:
    """``--start`` (an initial condition of :data:`tiltcas.flight.simulator.START_KINDS`, default paper)."""
    from tiltcas.flight.simulator import START_KINDS

    group.add_argument("--start", choices=START_KINDS, default="paper", help=help)


def add_execution_options(
    group: argparse._ArgumentGroup | argparse.ArgumentParser,
    *,
    batch_default: int,
    batch_help: str,
    threads: bool = False,
) -> None:
    """Where flights run: ``--executor --workers --dask-address [--threads] --backend --batch``.

    Shared by the sweep commands (``explore``, ``atlas``, ``atlas4d``); none of these
    options changes a result (docs/sweeps.md).
    """
    from tiltcas.sweep.executors import EXECUTORS

    group.add_argument(
        "--executor",
        choices=EXECUTORS,
        default="processes",
        help="serial, processes (local pool) or dask (default: processes)",
    )
    group.add_argument(
        "--workers",
        type=int_in(1, 512),
        metavar="N",
        help="processes or local Dask workers, 1..512 (default: all cores)",
    )
    group.add_argument(
        "--dask-address",
        metavar="ADDR",
        type=dask_address,
        help="Dask scheduler, e.g. tcp://host:8786 (default: start a LocalCluster)",
    )
    if threads:
        group.add_argument(
            "--threads",
            type=int_in(1, 256),
            default=1,
            metavar="N",
            help="CasADi map threads of the serial executor (default: 1)",
        )
    group.add_argument(
        "--backend",
        choices=("auto", "sx", "compiled"),
        default="auto",
        help="simulator: auto (compiled C if a compiler is found), sx or compiled (default: auto)",
    )
    group.add_argument(
        "--batch",
        type=int_in(1, 4096),
        default=batch_default,
        metavar="N",
        help=f"{batch_help} (default: {batch_default}; no effect on results)",
    )


def add_plant_options(parser: argparse.ArgumentParser, seed: bool = True) -> None:
    """The real-vehicle options: plant, design model, motor limits, parameter error, timing.

    Every option defaults to the paper's case (or to the ``--vehicle`` file's value);
    see ``docs/vehicle.md``. ``seed=False`` leaves out ``--seed`` for a command that has
    its own (``compare``: one seed for the round-off reruns and the noise).
    """
    from tiltcas.flight.vehicles import DESIGN_MODELS, ERROR_KEYS, PLANT_MODELS

    g = parser.add_argument_group("vehicle (docs/vehicle.md; default: the paper's idealised vehicle)")
    g.add_argument(
        "--vehicle",
        metavar="FILE",
        help="vehicle file (TOML or JSON); the options below override it (default: the paper's vehicle)",
    )
    g.add_argument(
        "--plant",
        choices=PLANT_MODELS,
        help="plant that flies: paper (Eq. (4)) or rigid (Euler's equation with omega x I omega) "
        "(default: paper)",
    )
    g.add_argument(
        "--design",
        choices=DESIGN_MODELS,
        help="design model of the FL law (in compare: of every controller, the NMPC's prediction "
        "too): paper (Eq. (4)) or rigid (Euler's equation, with the rotors' gyroscopic torque "
        "when --rotor-inertia > 0) (default: paper)",
    )
    g.add_argument(
        "--rotor-inertia",
        type=finite_float,
        metavar="J",
        help="rotor inertia J_r about each tilted spin axis, kg m^2 (default: 0)",
    )
    g.add_argument(
        "--motor-limits",
        nargs=2,
        type=finite_float,
        metavar=("VMIN", "VMAX"),
        help="bounds of each |varpi_i|, rad/s, spin sign fixed (default: none)",
    )
    g.add_argument(
        "--motor-accel-max",
        type=finite_float,
        metavar="A",
        help="bound of |varpi_i'|, rad/s^2 (default: none)",
    )
    g.add_argument(
        "--param-error",
        nargs="+",
        metavar="KEY=REL",
        help="plant parameter errors, KEY one of "
        + ", ".join(ERROR_KEYS)
        + " (e.g. m=0.1 Kf=-5%%) (default: none)",
    )
    g.add_argument(
        "--control-rate",
        type=finite_float,
        metavar="HZ",
        help="sampled controller with zero-order hold at this rate, Hz (default: continuous)",
    )
    g.add_argument("--delay-steps", type=int, metavar="K", help="delay of the command, samples (default: 0)")
    g.add_argument(
        "--noise",
        type=finite_float,
        metavar="SIGMA",
        help="Gaussian measurement noise, rad, rad/s, m, m/s (default: 0)",
    )
    if seed:
        g.add_argument("--seed", type=int, metavar="S", help="seed of the noise (default: 0)")


def vehicle_spec_from_args(args: argparse.Namespace):
    """The :class:`tiltcas.flight.vehicles.VehicleSpec` of ``--vehicle`` and the plant options.

    Raises
    ------
    tiltcas.errors.ParameterError
        On a bad file or value (before any computation).
    """
    from dataclasses import replace

    from tiltcas.flight.vehicles import (
        ActuatorLimits,
        ControlTiming,
        ParameterErrors,
        VehicleSpec,
        load_vehicle,
        parse_key_values,
    )

    spec = load_vehicle(args.vehicle) if getattr(args, "vehicle", None) else VehicleSpec()
    plant, timing = spec.plant, spec.timing
    if args.plant is not None:
        plant = replace(plant, model=args.plant)
    if args.rotor_inertia is not None:
        plant = replace(plant, rotor_inertia=args.rotor_inertia)
    if args.motor_limits is not None or args.motor_accel_max is not None:
        lim = plant.limits
        speed = tuple(args.motor_limits) if args.motor_limits is not None else lim.speed
        accel = args.motor_accel_max if args.motor_accel_max is not None else lim.accel_max
        plant = replace(plant, limits=ActuatorLimits(speed, accel))
    if args.param_error:
        plant = replace(plant, errors=ParameterErrors(parse_key_values(args.param_error, "param_error")))
    t = {
        "rate": args.control_rate,
        "delay_steps": args.delay_steps,
        "noise": args.noise,
        "seed": args.seed,
    }
    t = {k: v for k, v in t.items() if v is not None}
    if t:
        timing = ControlTiming(**{**timing.to_dict(), **t})
    return VehicleSpec(spec.vehicle, plant, args.design or spec.design, timing)
