"""``tiltcas rotorpy``: one flight of the exported C law on RotorPy's tilted multirotor."""

from __future__ import annotations

import argparse

from tiltcas.cli.common import (
    add_criteria_options,
    add_gain_options,
    add_gait_option,
    add_law_options,
    add_reference_option,
    add_start_option,
    criteria_from_args,
    finite_float,
    law_from_args,
    print_json,
)
from tiltcas.model.params import as_gait

__all__ = ["register"]

#: Default control rate of the RotorPy flight, Hz.
DEFAULT_RATE = 500.0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``rotorpy`` command."""
    p = sub.add_parser(
        "rotorpy",
        help="fly a gait's exported C controller on RotorPy's multirotor with tilted rotors",
        description="Exports the gait law (--law: the paper's FL law, or the integral or INDI law with "
        "its state) as C (tiltcas codegen), builds it as a shared library, "
        "and flies it at a control rate on RotorPy's Multirotor whose rotors are tilted by the "
        "gait (RotorPy's motor lag, rotor drag and wind kept); the flight is judged by tiltcas's "
        "stability criterion. Needs rotorpy and a C compiler. See docs/rotorpy.md.",
    )
    add_gait_option(p)
    add_law_options(p)  # --law paper|integral|indi, --ki, --indi-cutoff, --gains FILE: exported as C

    add_start_option(p, "initial condition (default: paper)")
    add_reference_option(p)
    p.add_argument(
        "--duration", type=finite_float, default=20.0, metavar="T", help="simulated time, s (default: 20)"
    )
    p.add_argument(
        "--control-rate",
        type=finite_float,
        default=DEFAULT_RATE,
        metavar="HZ",
        help=f"rate of the C controller and of RotorPy's steps, Hz (default: {DEFAULT_RATE:g})",
    )
    r = p.add_argument_group("RotorPy plant (default: RotorPy's own motor time constant and aerodynamics)")
    r.add_argument(
        "--motor-time-constant",
        type=finite_float,
        metavar="S",
        help="RotorPy's first-order motor time constant tau_m, s; 0: ideal motors "
        "(default: RotorPy's, 0.005)",
    )
    r.add_argument(
        "--no-aero",
        action="store_true",
        help="switch off RotorPy's parasitic drag, rotor drag, inflow, lift and flapping (default: on)",
    )
    r.add_argument(
        "--aero-coefficient",
        nargs="+",
        metavar="KEY=VALUE",
        help="replace RotorPy's default aerodynamic coefficients, KEY one of c_Dx c_Dy c_Dz k_d k_z "
        "k_h k_flap (RotorPy's units, e.g. k_d=0 k_h=0) (default: RotorPy's)",
    )
    r.add_argument(
        "--wind",
        nargs=3,
        type=finite_float,
        default=[0.0, 0.0, 0.0],
        metavar=("X", "Y", "Z"),
        help="constant wind velocity, world frame, m/s (default: 0 0 0)",
    )
    r.add_argument(
        "--vehicle",
        metavar="FILE",
        help="vehicle file (TOML or JSON): its nominal vehicle and parameter errors (default: the paper's)",
    )
    r.add_argument(
        "--param-error",
        nargs="+",
        metavar="KEY=REL",
        help="plant parameter errors, as in simulate (e.g. m=0.1 Kf=-5%%) (default: none)",
    )
    add_gain_options(p)
    add_criteria_options(p)
    from tiltcas.cli.common import positive_int

    p.add_argument(
        "--max-steps",
        type=positive_int,
        default=200_000,
        metavar="N",
        help="refuse a flight of more than N control periods (each one solve_ivp call in Python, "
        "3-10 ms) (default: 200000)",
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON (default: text)")
    p.set_defaults(func=run)


def _spec(args: argparse.Namespace):
    """The vehicle spec flown: the file's (or the paper's) vehicle and errors on the rigid plant."""
    from dataclasses import replace

    from tiltcas.flight.vehicles import (
        ParameterErrors,
        VehicleSpec,
        load_vehicle,
        parse_key_values,
    )

    spec = load_vehicle(args.vehicle) if args.vehicle else VehicleSpec()
    plant = spec.plant
    if args.param_error:
        plant = replace(plant, errors=ParameterErrors(parse_key_values(args.param_error, "param_error")))
    # RotorPy's Multirotor is the rigid body; the file's other plant options must be off
    # (checked by quad_params_of / fly_rotorpy with the option's name).
    return VehicleSpec(spec.vehicle, replace(plant, model="rigid"), spec.design, spec.timing)


def _coefficients(items: list[str] | None) -> tuple[tuple[str, float], ...]:
    """``KEY=VALUE`` pairs of ``--aero-coefficient`` (each key once)."""
    from tiltcas.errors import ParameterError

    out: dict[str, float] = {}
    for text in items or ():
        key, sep, val = text.partition("=")
        key = key.strip()
        if not sep:
            raise ParameterError("aero_coefficient", text, "KEY=VALUE, e.g. k_d=0")
        if key in out:
            raise ParameterError("aero_coefficient", text, f"each KEY once ({key} is given twice)")
        try:
            out[key] = float(val)
        except ValueError:
            raise ParameterError("aero_coefficient", text, "KEY=VALUE with VALUE a number") from None
    return tuple(out.items())


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas rotorpy``."""
    from tiltcas.flight.rotorpy_flight import RotorpyOptions, fly_rotorpy
    from tiltcas.flight.rotorpy_plant import require_rotorpy
    from tiltcas.flight.simulator import initial_state

    gait = as_gait(args.gait)
    law, gains = law_from_args(args)
    criteria = criteria_from_args(args)
    options = RotorpyOptions(
        args.motor_time_constant, not args.no_aero, tuple(args.wind), _coefficients(args.aero_coefficient)
    )
    spec = _spec(args)
    if args.control_rate > 0:  # an INDI cut-off below half the rate (fly_rotorpy checks both too)
        law.check_rate(args.control_rate)
    require_rotorpy()  # before the trim start, which takes a moment
    x0 = initial_state(args.start, gait, spec.vehicle)
    kwargs = dict(
        law=law,
        spec=spec,
        options=options,
        duration=args.duration,
        control_rate=args.control_rate,
        x0=x0,
        offset=args.reference,
        criteria=criteria,
        max_steps=args.max_steps,
    )
    # fly_rotorpy checks every value (rotorpy present, the plant, duration, rate, start)
    # before it exports and builds the controller: bad input exits 2 before any work.
    flight = fly_rotorpy(gait, gains, **kwargs)
    d = flight.to_dict()
    if args.json:
        d["start"] = args.start
        d["reference"] = list(args.reference)
        print_json(d)
        return 0
    print(
        f"gait {tuple(gait)} on RotorPy ({law.name} law, exported C): {d['verdict']}"
        + (f" ({d['cause']} at t = {d['t_fail']:.3f} s: {d['detail']})" if d["cause"] else "")
    )
    f = d["final"]
    print(f"final phi={f['phi']:.4g} theta={f['theta']:.4g} psi={f['psi']:.4g} rad, Z={f['Z']:.4g} m")
    print("min |varpi|: " + " ".join(f"{v:.1f}" for v in d["min_abs_varpi"]) + " rad/s")
    rp = d["rotorpy"]
    print(
        f"RotorPy {rp['version']}: tau_m = {rp['tau_m']:g} s, aero {'on' if rp['aero'] else 'off'}, "
        f"wind {rp['wind']} m/s, {rp['control_rate']:g} Hz"
    )
    return 0
