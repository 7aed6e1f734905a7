"""``tiltcas tune``: robust gains of a gait law over plant variants, written as a gains file."""

from __future__ import annotations

import argparse
import sys

from tiltcas.cli.common import (
    add_criteria_options,
    add_gait_option,
    add_plant_options,
    add_simulation_options,
    add_start_option,
    config_from_args,
    criteria_from_args,
    positive_float,
    print_json,
    vehicle_spec_from_args,
)

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``tune`` command."""
    from tiltcas.sweep.tune import CUTOFF_BOX, POLE_BOX

    p = sub.add_parser(
        "tune",
        help="choose a law's gains to maximise the worst case over plant variants",
        description="Robust gains of the integral or INDI law for one gait: the poles of the pole "
        "placement (and the INDI filter cut-off) that maximise the worst-case decay rate of the "
        "closed loop's linearisation at the equilibria of N plant variants (docs/laws.md). Every "
        "variant is also flown before and after, judged by the unchanged stability criterion.",
    )
    add_gait_option(p)
    p.add_argument("--law", choices=("integral", "indi"), required=True, help="the law to tune (required)")
    p.add_argument(
        "--robust",
        type=int,
        default=16,
        metavar="N",
        help="number of quasi-random plant variants (default: 16)",
    )
    p.add_argument(
        "--spread",
        nargs="+",
        required=True,
        metavar="KEY=REL",
        help="relative spread of plant parameters, e.g. m=0.1 I=0.1 Kf=0.1 Km=0.1 L=0.1 (required)",
    )
    p.add_argument(
        "--robust-seed", type=int, default=0, metavar="S", help="seed of the variants (default: 0)"
    )
    p.add_argument(
        "--pole-box",
        nargs=2,
        type=positive_float,
        default=list(POLE_BOX),
        metavar=("LO", "HI"),
        help=f"box of the tuned poles, rad/s (default: {POLE_BOX[0]:g} {POLE_BOX[1]:g})",
    )
    p.add_argument(
        "--cutoff-box",
        nargs=2,
        type=positive_float,
        default=list(CUTOFF_BOX),
        metavar=("LO", "HI"),
        help=f"box of the INDI cut-off, Hz (default: {CUTOFF_BOX[0]:g} {CUTOFF_BOX[1]:g})",
    )
    add_start_option(p, "initial condition of the flown check (default: trim)")
    p.set_defaults(start="trim")
    add_simulation_options(p)
    add_criteria_options(p)
    add_plant_options(p)
    p.add_argument(
        "--out",
        metavar="FILE",
        help="write the gains file (.toml or .json; a new file or one tiltcas wrote) that simulate, "
        "explore and atlas read with --gains (default: none)",
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON (default: text)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas tune``."""
    from pathlib import Path

    from tiltcas.errors import ParameterError
    from tiltcas.flight.stability import check_judgeable
    from tiltcas.flight.vehicles import Spread, parse_key_values
    from tiltcas.model.params import as_gait
    from tiltcas.sweep.tune import tune

    gait = as_gait(args.gait)
    spread = Spread(parse_key_values(args.spread, "spread"))
    spec = vehicle_spec_from_args(args)
    config = config_from_args(args)
    criteria = criteria_from_args(args)
    spec.timing.check_flight(config.duration, config.dt)
    check_judgeable(criteria, config.duration)
    out = None
    if args.out:
        if Path(args.out).suffix.lower() not in (".toml", ".json"):
            raise ParameterError("out", args.out, "a gains file ending in .toml or .json")
        from tiltcas.outputs import check_file

        out = check_file(args.out, option="--out")  # before the work
    print(f"tiltcas tune: {args.law} for gait {tuple(gait)} over {args.robust} variants...", file=sys.stderr)
    r = tune(
        gait,
        args.law,
        spread,
        args.robust,
        args.robust_seed,
        spec,
        criteria,
        args.start,
        config,
        tuple(args.pole_box),
        tuple(args.cutoff_box),
    )
    d = r.to_dict()
    if out is not None:
        from tiltcas.model.gains_file import gains_file_dict, gains_file_text

        folder, name = out
        tune_info = {
            "criterion": "worst-case decay rate, 1/s",
            "gait": list(gait),
            "spread": dict(spread.values),
            "robust": args.robust,
            "robust_seed": args.robust_seed,
            "before": d["before"]["worst_decay"],
            "after": d["after"]["worst_decay"],
        }
        text = gains_file_text(gains_file_dict(r.law, r.gains, tune_info), Path(name).suffix)
        folder.write_text(name, text)
        folder.finish()
        d["file"] = str(folder.path / name)
    if args.json:
        print_json(d)
        return 0
    b, a = d["before"], d["after"]
    print(f"gait {tuple(gait)}, law {args.law}, {args.robust} variants ({dict(spread.values)})")
    print(f"worst-case decay rate: before {b['worst_decay']:.4g} 1/s, after {a['worst_decay']:.4g} 1/s")
    print(f"flown stable: before {b['flown_stable']:.0%}, after {a['flown_stable']:.0%} of the variants")
    params = ", ".join(f"{k}={v:.4g}" for k, v in d["params"].items() if isinstance(v, float))
    bound = ", ".join(d["params"]["at_bound"]) or "none"
    print(f"tuned: {params} (on a bound of its box: {bound})")
    print(f"{d['evaluations']} evaluations, {d['seconds']:.1f} s")
    if out is not None:
        print(f"wrote {d['file']}")
    return 0
