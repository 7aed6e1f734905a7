"""``tiltcas excite``: an excitation plan for an identifiable log, and (``--fly``) a synthetic log of it."""

from __future__ import annotations

import argparse
import sys

from tiltcas.cli.common import (
    add_gain_options,
    add_law_options,
    add_plant_options,
    finite_float,
    law_from_args,
    positive_float,
    print_json,
    vehicle_spec_from_args,
)

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``excite`` command."""
    from tiltcas.identify.excite import DEFAULT_AMPLITUDES

    p = sub.add_parser(
        "excite",
        help="write a multisine reference plan for identification, and optionally fly and log it",
        description="A multisine on the attitude and altitude references (interleaved frequencies, Schroeder "
        "phases, faded in and out), amplitudes checked against the stability criterion. With --fly the plan "
        "is flown on the simulator (any plant option) and logged as a vehicle would, with noise "
        "(docs/identification.md).",
    )
    p.add_argument(
        "--gait",
        nargs=4,
        type=finite_float,
        required=True,
        metavar=("A1", "A2", "A3", "A4"),
        help="tilt angles, rad",
    )
    p.add_argument("--duration", type=positive_float, default=60.0, help="plan length, s (default 60)")
    p.add_argument(
        "--amplitudes",
        nargs=4,
        type=finite_float,
        default=list(DEFAULT_AMPLITUDES),
        metavar=("PHI", "THETA", "PSI", "Z"),
        help="peak amplitudes, rad and m (default " + " ".join(f"{a:g}" for a in DEFAULT_AMPLITUDES) + ")",
    )
    p.add_argument("--f-min", type=positive_float, default=0.1, help="lowest frequency, Hz (default 0.1)")
    p.add_argument("--f-max", type=positive_float, default=2.0, help="highest frequency, Hz (default 2)")
    p.add_argument("--rate", type=positive_float, default=250.0, help="plan and log rate, Hz (default 250)")
    p.add_argument("--out", required=True, metavar="PLAN.csv", help="plan file to write")
    p.add_argument(
        "--fly", action="store_true", help="fly the plan on the simulator and write --log-out (default: off)"
    )
    p.add_argument("--log-out", metavar="LOG.csv", help="log of the flight (with --fly) (default: none)")
    p.add_argument(
        "--log-noise",
        action="append",
        metavar="KEY=SIGMA",
        help="log noise: gyro (rad/s), accel (m/s^2), motor (rad/s), attitude (rad); "
        "default gyro=0.005 accel=0.05 motor=2 attitude=0",
    )
    p.add_argument(
        "--force", action="store_true", help="replace existing outputs that tiltcas wrote (default: off)"
    )
    add_gain_options(p)
    p.set_defaults(kp=[3.0, 3.0, 1.0])
    add_law_options(p)
    add_plant_options(p)
    p.add_argument("--json", action="store_true", help="print a summary as JSON (default: text)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas excite``."""
    from tiltcas.cli.identify import check_out_file
    from tiltcas.errors import ParameterError
    from tiltcas.identify.excite import LogNoise, fly_plan, multisine, write_plan
    from tiltcas.identify.logs import write_csv_log
    from tiltcas.model.params import as_gait

    gait = as_gait(args.gait)
    if args.fly and not args.log_out:
        raise ParameterError("--log-out", None, "a log file for --fly")
    if args.log_out and not args.fly:
        raise ParameterError("--log-out", args.log_out, "--fly with it")
    noise = LogNoise.parse(args.log_noise)
    spec = vehicle_spec_from_args(args) if args.fly else None
    law, gains = law_from_args(args)
    if args.fly:
        law.check_rate(spec.timing.rate)
    plan_out = check_out_file(args.out, args.force, "--out")
    log_out = check_out_file(args.log_out, args.force, "--log-out") if args.fly else None
    plan, ref = multisine(args.duration, args.amplitudes, args.f_min, args.f_max, rate=args.rate)
    d, name = plan_out
    with d.writing(name) as tmp:
        write_plan(plan, tmp)
    d.finish()
    summary = {
        "plan": str(args.out),
        "name": plan.name,
        "samples": int(plan.t.size),
        "duration": plan.duration,
    }
    if args.fly:
        log, res = fly_plan(ref, spec, gait, args.duration, gains, noise, args.rate, args.seed or 0, law=law)
        ld, lname = log_out
        with ld.writing(lname) as tmp:
            write_csv_log(log, tmp)
        ld.finish()
        summary["log"] = {
            "file": str(args.log_out),
            "samples": log.n,
            "noise": noise.__dict__,
            "verdict": res.verdict.cause or "stable",
            "max_abs_attitude": [float(a) for a in res.max_abs_attitude],
            "plant": spec.to_dict(),
            "law": law.to_dict(),
        }
    if args.json:
        print_json(summary)
        return 0
    print(f"wrote the plan {args.out}: {plan.name}, {plan.duration:g} s")
    if args.fly:
        print(f"wrote the log {args.log_out}: {summary['log']['samples']} samples", file=sys.stderr)
    return 0
