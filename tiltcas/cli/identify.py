"""``tiltcas identify``: the vehicle's parameters from its own flight log, with confidence intervals."""

from __future__ import annotations

import argparse
import sys

from tiltcas.cli.common import finite_float, positive_float, print_json

__all__ = ["register", "parse_known", "check_out_file"]


def parse_known(items) -> dict[str, float]:
    """``KEY=VALUE`` (physical units) for the estimator's parameters; each key once."""
    from tiltcas.errors import ParameterError
    from tiltcas.identify.model import PARAMETERS

    out: dict[str, float] = {}
    for text in items or ():
        k, sep, v = str(text).partition("=")
        k = k.strip()
        if not sep or k not in PARAMETERS:
            raise ParameterError("known", text, "KEY=VALUE with KEY one of " + ", ".join(PARAMETERS))
        if k in out:
            raise ParameterError("known", text, f"each KEY once ({k} is given twice)")
        try:
            out[k] = finite_float(v)
        except argparse.ArgumentTypeError:
            raise ParameterError("known", text, "KEY=VALUE with VALUE a finite number (SI units)") from None
    return out


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``identify`` command."""
    from tiltcas.identify.estimate import Settings

    d = Settings()
    p = sub.add_parser(
        "identify",
        help="estimate the vehicle's parameters from a flight log and write a vehicle file",
        description="Equation error on low-passed derivatives, then output error on short segments of the "
        "rigid plant, from logged motor speeds, body rates and specific force (docs/identification.md). "
        "Every estimated parameter gets a 95 % interval; a combination the log does not determine is "
        "refused with its name. Writes a vehicle file with an [uncertainty] section.",
    )
    p.add_argument(
        "--log", required=True, metavar="FILE", help="flight log: CSV (docs/identification.md) or PX4 ULog"
    )
    p.add_argument(
        "--format", choices=("csv", "ulog"), help="log format (default: from the suffix; .ulg is ULog)"
    )
    p.add_argument(
        "--speed-unit",
        choices=("rad/s", "rpm"),
        default="rad/s",
        help="unit of the CSV motor speeds (default: rad/s)",
    )
    p.add_argument(
        "--motor-map",
        metavar="OUT_MIN,OUT_MAX,SPEED_MIN,SPEED_MAX",
        help="ULog without esc_status: actuator_outputs -> motor speed (rad/s), an affine map "
        "(default: none)",
    )
    p.add_argument(
        "--motor-order",
        default="0,1,2,3",
        metavar="I1,I2,I3,I4",
        help="PX4 motor index of rotors 1..4 (default 0,1,2,3)",
    )
    p.add_argument(
        "--gait",
        nargs=4,
        type=finite_float,
        metavar=("A1", "A2", "A3", "A4"),
        help="tilt angles alpha1..alpha4, rad (required unless the log has alpha columns)",
    )
    p.add_argument(
        "--known",
        action="append",
        metavar="KEY=VALUE",
        help="a parameter given, SI units (m, Kf, Km, L, Ixx, Iyy, Izz, com_x, com_y, com_z, Jr); "
        "repeat. Normally the mass and one length or inertia "
        "(the log fixes their scale only up to one factor) (default: none)",
    )
    p.add_argument(
        "--init", metavar="VEHICLE", help="vehicle file of the initial guess (default: the paper's vehicle)"
    )
    p.add_argument(
        "--plant", choices=("rigid", "paper"), default=d.plant, help=f"plant model (default: {d.plant})"
    )
    p.add_argument(
        "--rotor-inertia", action="store_true", help="estimate the rotor inertia J_r too (default: off)"
    )
    p.add_argument(
        "--cutoff", type=positive_float, default=d.cutoff, help=f"low-pass cut-off, Hz (default {d.cutoff:g})"
    )
    p.add_argument(
        "--horizon",
        type=positive_float,
        default=d.horizon,
        help=f"output-error segment, s (default {d.horizon:g})",
    )
    p.add_argument(
        "--validation-horizon",
        type=positive_float,
        default=d.validation_horizon,
        help=f"held-out prediction segment, s (default {d.validation_horizon:g})",
    )
    p.add_argument(
        "--holdout", type=float, default=d.holdout, help=f"held-out share at the end (default {d.holdout:g})"
    )
    p.add_argument(
        "--max-std",
        type=positive_float,
        default=d.max_std,
        help=f"largest standard deviation of a scaled parameter combination (default {d.max_std:g} = 10 %%)",
    )
    p.add_argument(
        "--max-com-std",
        type=positive_float,
        default=d.max_com_std,
        metavar="M",
        help="largest standard deviation of the centre-of-mass offset along any direction, m "
        f"(default {d.max_com_std:g}); the offset along the thrust line is the weak one "
        "(docs/identification.md)",
    )
    p.add_argument(
        "--covariance",
        choices=("robust", "gauss-newton"),
        default=d.covariance,
        help="interval estimate (default robust)",
    )
    p.add_argument(
        "--out", required=True, metavar="VEHICLE.toml", help="vehicle file to write (.toml or .json)"
    )
    p.add_argument(
        "--force", action="store_true", help="replace an existing --out that tiltcas wrote (default: off)"
    )
    p.add_argument("--plot", metavar="FIG.png", help="validation figure (png, pdf, svg) (default: none)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (default: text)")
    p.set_defaults(func=run)


def check_out_file(path: str, force: bool, option: str):
    """Check an output file before the work: an existing file needs ``force`` (and tiltcas's manifest)."""
    from pathlib import Path

    from tiltcas.errors import OutputError
    from tiltcas.outputs import check_file

    if Path(path).exists() and not force:
        raise OutputError(f"{option} {path!r} exists; choose another name, or --force to replace it")
    return check_file(path, option)


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas identify``."""
    from pathlib import Path

    from tiltcas.errors import ParameterError
    from tiltcas.identify.estimate import Settings, UnidentifiableError, identify
    from tiltcas.identify.logs import MotorMap, read_log
    from tiltcas.model.params import as_gait

    if not str(args.out).lower().endswith((".toml", ".json")):
        raise ParameterError("--out", args.out, "a .toml or .json vehicle file")
    known = parse_known(args.known)
    settings = Settings(
        plant=args.plant,
        rotor=args.rotor_inertia,
        cutoff=args.cutoff,
        horizon=args.horizon,
        validation_horizon=args.validation_horizon,
        holdout=args.holdout,
        max_std=args.max_std,
        max_com_std=args.max_com_std,
        covariance=args.covariance,
    )
    gait = None if args.gait is None else as_gait(args.gait)
    init = None
    if args.init:
        from tiltcas.flight.vehicles import load_vehicle

        init = load_vehicle(args.init)
    plot = None
    if args.plot:
        if Path(args.plot).suffix.lower() not in (".png", ".pdf", ".svg"):
            raise ParameterError("--plot", args.plot, "a file ending in .png, .pdf or .svg")
        plot = check_out_file(args.plot, args.force, "--plot")
    out = check_out_file(args.out, args.force, "--out")
    ulog = {}
    if args.motor_map:
        ulog["motor_map"] = MotorMap.parse(args.motor_map)
    try:
        ulog["motor_order"] = [int(i) for i in args.motor_order.split(",")]
    except ValueError:
        raise ParameterError("--motor-order", args.motor_order, "four integers I1,I2,I3,I4") from None
    fmt = args.format
    if fmt != "ulog" and not (fmt is None and str(args.log).lower().endswith((".ulg", ".ulog"))):
        ulog = {}
    log = read_log(args.log, fmt, args.speed_unit, **ulog)
    try:
        ident = identify(log, gait, known, init, settings)
    except UnidentifiableError as exc:
        if args.json:  # the refused directions by name, for a program; the one-line error on stderr
            print_json({**exc.to_dict(), "log": str(args.log), "known": known})
        raise
    from tiltcas.identify.vehicle_file import vehicle_file_text

    g = init.vehicle.g if init is not None else 9.8
    dirn, name = out
    dirn.write_text(name, vehicle_file_text(ident, args.out, g))
    dirn.finish()
    if plot is not None:
        from tiltcas.identify.plots import save_validation_figure

        pdir, pname = plot
        with pdir.writing(pname) as tmp:
            save_validation_figure(ident, tmp)
        pdir.finish()
    result = ident.to_dict()
    result["out"] = str(args.out)
    result["log"] = {"file": str(args.log), "samples": log.n, "dt": log.dt, "notes": list(log.notes)}
    if args.json:
        print_json(result)
        return 0
    print(f"log {args.log}: {log.n} samples at {1 / log.dt:.4g} Hz; " + "; ".join(log.notes))
    for k, e in result["parameters"].items():
        if e["status"] == "estimated":
            print(f"  {k:6s} = {e['value']:.6g} {e['unit']}  (95 %: {e['low95']:.6g} .. {e['high95']:.6g})")
        else:
            print(f"  {k:6s} = {e['value']:.6g} {e['unit']}  ({e['status']})")
    for k, v in ident.validation.items():
        print(f"  held-out {k}: rms {v['rms']:.3g} {v['unit']}, noise {v['noise']:.3g} ({v['ratio']:.2f}x)")
    print(f"wrote {args.out} ({ident.stages['cpu_seconds']:.1f} s CPU)", file=sys.stderr)
    return 0
