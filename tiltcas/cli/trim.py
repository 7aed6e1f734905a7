"""``tiltcas trim``: hover trim of a gait, its sign pattern and margin."""

from __future__ import annotations

import argparse

from tiltcas.cli.common import finite_float, print_json
from tiltcas.model.params import REQUIRED_SIGNS

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``trim`` command."""
    p = sub.add_parser(
        "trim",
        help="propeller speeds that hold zero angular and vertical acceleration for a gait",
        description="Solve tau(alpha) w = 0, [0 0 1] W_R F(alpha) w = m g for w = varpi |varpi| "
        f"and check the signs against the required pattern {REQUIRED_SIGNS} (Eq. (1)).",
    )
    p.add_argument(
        "--gait",
        nargs=4,
        type=finite_float,
        required=True,
        metavar=("A1", "A2", "A3", "A4"),
        help="tilt angles alpha1..alpha4, rad",
    )
    p.add_argument(
        "--attitude",
        nargs=2,
        type=finite_float,
        default=[0.0, 0.0],
        metavar=("PHI", "THETA"),
        help="roll and pitch in (-pi/2, pi/2), rad (default: 0 0)",
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON (default: text)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas trim``."""
    from tiltcas.conditions.trim import hover_trim
    from tiltcas.model.params import as_gait
    from tiltcas.text import number

    t = hover_trim(as_gait(args.gait), tuple(args.attitude))
    if args.json:
        print_json(t.to_dict())
        return 0
    gait = "(" + ", ".join(number(a, "") for a in t.gait) + ")"
    print(f"gait {gait} at phi = {number(t.attitude[0])}, theta = {number(t.attitude[1])} rad:")
    print("  varpi = (" + ", ".join(number(v, ".2f") for v in t.varpi) + ") rad/s")
    print(
        f"  feasible: {t.feasible} (required signs {REQUIRED_SIGNS}), margin {number(t.margin, '.2f')} rad/s"
    )
    ax, ay = t.horizontal_acceleration
    print(f"  horizontal acceleration not held: ({number(ax, '.4g')}, {number(ay, '.4g')}) m/s^2")
    return 0
