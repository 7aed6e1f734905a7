"""``tiltcas track``: track a position reference with a moving gait and a level body."""

from __future__ import annotations

import argparse
import sys

from tiltcas.cli.common import (
    add_criteria_options,
    add_law_options,
    add_plant_options,
    criteria_from_args,
    finite_float,
    positive_float,
    print_json,
    vehicle_spec_from_args,
)
from tiltcas.overactuated.controllers import CONTROLLERS, names

__all__ = ["register"]


#: The eight-input controllers ``--compare`` flies: those of the registry that fly in ``track``.
EIGHT_INPUT: tuple[str, ...] = tuple(n for n in names("track") if CONTROLLERS[n].eight_input)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``track`` command."""
    from tiltcas.model.params import GAIT_1, SimulationConfig
    from tiltcas.track.position_loop import GaitRegion, PositionGains
    from tiltcas.track.tracker import GAIT_LAWS, HURWITZ_GAINS

    c, r, pg = SimulationConfig(), GaitRegion(), PositionGains()
    p = sub.add_parser(
        "track",
        help="track an X-Y-Z reference by moving the tilts while the FL holds the body level",
        description="Dynamic gaits (docs/dynamic_gaits.md): the FL of Eqs. (9)-(15) with alpha(t) and "
        "alpha'(t) known, the gait given by a schedule or chosen by an outer position loop within a "
        "tilt-rate bound. Condition (17) is certified along the planned gaits before flight and along the "
        "flown ones after. Starts from the level hover trim with Hurwitz attitude gains by default.",
    )
    p.add_argument(
        "--reference",
        nargs="+",
        default=["hover"],
        metavar="SPEC",
        help="hover | step X Y Z | circle R PERIOD | figure8 R PERIOD | FILE (CSV t,X,Y,Z) (default: hover)",
    )
    p.add_argument("--gait-law", choices=GAIT_LAWS, default="position", help="gait law (default: position)")
    p.add_argument(
        "--tilt-rate-max",
        type=finite_float,
        default=pg.rate_max,
        metavar="R",
        help=f"bound of every |alpha_i'| of the position law, rad/s (default: {pg.rate_max:g})",
    )
    p.add_argument(
        "--tilt-max",
        type=finite_float,
        default=r.tilt_max,
        metavar="A",
        help=f"half-width of the admissible box of the position law, rad (default: {r.tilt_max:g})",
    )
    p.add_argument(
        "--gait",
        nargs=4,
        type=finite_float,
        default=list(r.center),
        metavar=("A1", "A2", "A3", "A4"),
        help="gait at t = 0: the box centre of the position law, the fixed gait, the start of a "
        "transition, the mean of the periodic gait, rad (default: 0 0 0 0)",
    )
    p.add_argument(
        "--gait-end",
        nargs=4,
        type=finite_float,
        default=list(GAIT_1),
        metavar=("A1", "A2", "A3", "A4"),
        help="end gait of --gait-law transition, rad (default: Gait 1)",
    )
    p.add_argument(
        "--transition-time",
        type=positive_float,
        default=2.0,
        metavar="T",
        help="length of the switch, s (default: 2)",
    )
    p.add_argument(
        "--transition-start",
        type=finite_float,
        default=1.0,
        metavar="T0",
        help="start of the switch, s (default: 1)",
    )
    p.add_argument(
        "--amplitude",
        type=finite_float,
        default=0.1,
        metavar="A",
        help="amplitude a of the periodic gait a cos(2 pi t / P) on theta_x "
        "(alpha2 = +a, alpha4 = -a), rad (default: 0.1)",
    )
    p.add_argument(
        "--period",
        type=positive_float,
        default=4.0,
        metavar="P",
        help="period of the periodic gait, s (default: 4)",
    )
    p.add_argument(
        "--schedule-file",
        metavar="FILE",
        help="CSV t,alpha1..alpha4 of --gait-law piecewise (default: none; required by piecewise)",
    )
    p.add_argument(
        "--duration",
        type=finite_float,
        default=c.duration,
        metavar="T",
        help=f"simulated time, s (default: {c.duration:g})",
    )
    p.add_argument(
        "--dt", type=finite_float, default=c.dt, metavar="DT", help=f"RK4 step, s (default: {c.dt:g})"
    )
    p.add_argument(
        "--start",
        choices=("trim", "paper"),
        default="trim",
        help="initial condition: the level hover trim of the start gait, or Section 5.3 (default: trim)",
    )
    g = HURWITZ_GAINS
    p.add_argument(
        "--kp",
        nargs=3,
        type=finite_float,
        default=None,
        metavar=("KP1", "KP2", "KP3"),
        help=f"attitude gains of Eq. (14), every axis (default: {g.kp1[0]:g} {g.kp2[0]:g} {g.kp3[0]:g}, "
        "(s + 4)^3; the paper's marginal gains are 1 1 1; with --law integral or indi the pole "
        "placement at s = -4 on every loop)",
    )
    p.add_argument(
        "--kpz",
        nargs=3,
        type=finite_float,
        default=None,
        metavar=("KPZ1", "KPZ2", "KPZ3"),
        help=f"altitude gains of Eq. (15) (default: {g.kpz1:g} {g.kpz2:g} {g.kpz3:g}; with --law "
        "integral or indi the pole placement at s = -4)",
    )
    p.add_argument(
        "--kpos",
        nargs=3,
        type=finite_float,
        default=list(pg.k),
        metavar=("K1", "K2", "K3"),
        help="gains of the outer position loop (default: "
        + " ".join(f"{k:g}" for k in pg.k)
        + ", (s + 1.5)^3)",
    )
    p.add_argument(
        "--backend",
        choices=("sx", "compiled"),
        default="sx",
        help="RK4 in CasADi's VM or compiled C (default: sx)",
    )
    add_law_options(p)
    add_criteria_options(p)
    add_plant_options(p)
    p.add_argument(
        "--plot",
        metavar="FILE",
        help="write the X-Y path, error, tilts and attitude (.png, .pdf or .svg) (default: no figure)",
    )
    p.add_argument(
        "--compare",
        nargs="*",
        choices=EIGHT_INPUT,
        metavar="CONTROLLER",
        help="also fly the same reference and duration with eight-input controllers of the tracking "
        "comparison (" + ", ".join(EIGHT_INPUT) + "; all three when none is named), on the same plant "
        "and design options, with their own gains, steps and start (docs/dynamic_gaits.md); the JSON "
        "gains a 'comparison' list, the text a table (default: off)",
    )
    from tiltcas.budget import add_budget_options

    add_budget_options(p, flights=False)
    p.add_argument("--json", action="store_true", help="print the result as JSON (default: text)")
    p.set_defaults(func=run)


def build_schedule(args: argparse.Namespace):  # noqa: ANN201
    """The schedule of ``--gait-law`` (fixed, transition, periodic, piecewise)."""
    from tiltcas.errors import ParameterError
    from tiltcas.track.schedule import Constant, Periodic, Transition, from_csv

    gait = tuple(args.gait)
    if args.gait_law == "transition":
        return Transition(gait, tuple(args.gait_end), args.transition_time, args.transition_start)
    if args.gait_law == "periodic":
        a = args.amplitude
        return Periodic(gait, args.period, ((0.0, a, 0.0, -a),))
    if args.gait_law == "piecewise":
        if not args.schedule_file:
            raise ParameterError(
                "--schedule-file", None, "a CSV file t,alpha1..alpha4 for --gait-law piecewise"
            )
        return from_csv(args.schedule_file)
    return Constant(gait)


def track_law_from_args(args: argparse.Namespace):
    """The control law and gains of ``tiltcas track``.

    Those of :func:`~tiltcas.cli.common.law_from_args`, with the tracker's defaults
    (:func:`tiltcas.track.tracker.track_default_gains`) where neither a gains file nor
    ``--kp``/``--kpz``/``--ki`` gives them.
    """
    from dataclasses import replace

    from tiltcas.cli.common import law_from_args
    from tiltcas.track.tracker import track_default_gains

    law, gains = law_from_args(args)
    if args.gains_file and (args.law is None or args.law == law.name):
        return law, gains  # the file's gains, with the options given beside it
    dg, dki = track_default_gains(law.name)
    if args.kp is None:
        gains = replace(gains, kp1=dg.kp1, kp2=dg.kp2, kp3=dg.kp3)
    if args.kpz is None:
        gains = replace(gains, kpz1=dg.kpz1, kpz2=dg.kpz2, kpz3=dg.kpz3)
    if law.name == "integral" and args.ki is None:
        law = replace(law, ki=dki)
    return law, gains


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas track``."""
    from tiltcas.errors import ParameterError
    from tiltcas.flight.starts import paper_initial_state
    from tiltcas.model.params import SimulationConfig
    from tiltcas.track.position_loop import GaitRegion, PositionGains
    from tiltcas.track.reference import position_reference
    from tiltcas.track.tracker import Tracker

    plot = None
    if args.plot:  # checked before the flight: a bad path fails at once
        from tiltcas.cli.simulate import plot_file
        from tiltcas.outputs import check_file

        try:
            plot_file(args.plot)
        except argparse.ArgumentTypeError as exc:
            raise ParameterError("--plot", args.plot, "a file ending in .png, .pdf or .svg") from exc
        plot = check_file(args.plot, option="--plot")
    config = SimulationConfig(duration=args.duration, dt=args.dt)
    from tiltcas.budget import check, flights_estimate

    what = f"track flight of {config.duration:g} s at dt = {config.dt:g} s ({config.n_steps} steps)"
    check(flights_estimate(what, 1, config.duration, config.dt), memory_limit=args.memory_limit)
    spec = vehicle_spec_from_args(args)  # a bad vehicle fails before any computation
    from tiltcas.flight.timing import control_grid

    control_grid(spec.timing, config)  # the timing must fit the flight
    reference = position_reference(args.reference)
    compared: tuple[str, ...] = ()
    if args.compare is not None:
        from tiltcas.overactuated.track_compare import check_spec

        compared = tuple(args.compare) or EIGHT_INPUT
        check_spec(spec, compared)  # e.g. a sampled timing: refused before any flight
    pgains = PositionGains(tuple(args.kpos), args.tilt_rate_max)
    region = GaitRegion(tuple(args.gait), args.tilt_max)
    law, gains = track_law_from_args(args)
    schedule = None if args.gait_law == "position" else build_schedule(args)
    tracker = Tracker(
        reference,
        args.gait_law,
        schedule,
        region,
        pgains,
        criteria=criteria_from_args(args),
        backend=args.backend,
        spec=spec,
        control_law=law,
    )
    x0 = paper_initial_state() if args.start == "paper" else tracker.trim_start()  # may refuse: before output
    pre = tracker.preflight(config.duration)
    if not pre.certified:
        where = pre.crossings[0] if pre.crossings else pre.min_at
        print(
            f"tiltcas track: warning: the planned gaits are not proved invertible (Condition (17)): "
            f"{len(pre.crossings)} crossing(s) of the singular set, first at {where}; flying anyway",
            file=sys.stderr,
        )
    from tiltcas.progress import flight_bar

    with flight_bar(config.duration, "track"):
        result = tracker.run(gains, x0, config, preflight=pre)
    if plot is not None:
        from tiltcas.track.plots import save_track

        out, name = plot
        with out.writing(name) as tmp:
            save_track(result, tmp)
        out.finish()
    d = result.to_dict()
    rows = None
    if compared:
        from tiltcas.overactuated.track_compare import compare

        rows = compare(
            config.duration,
            {" ".join(args.reference): list(args.reference)},
            compared,
            spec,
            criteria_from_args(args),
        )
    if args.json:
        d["start"] = args.start
        d["gait_law"] = args.gait_law
        d["tilt_rate_max"] = args.tilt_rate_max
        if rows is not None:
            d["comparison"] = rows
        print_json(d)
    else:
        print(
            f"{args.gait_law} / {d['reference']}: {d['verdict']}"
            + (f" ({d['cause']} at t = {d['t_fail']:.3f} s: {d['detail']})" if d["cause"] else "")
        )
        if law.name != "paper":
            print("law: " + " ".join(f"{k}={v}" for k, v in law.to_dict().items()))
        print(
            f"position error rms {d['rms_position_error']:.4g} m, max {d['max_position_error']:.4g} m, "
            f"final {d['final_position_error']:.4g} m"
        )
        print(
            f"attitude rms {d['rms_attitude']:.3g} rad, max {d['max_abs_attitude']:.3g} rad; "
            f"max |alpha| {d['max_abs_alpha']:.3g} rad, max |alpha'| {d['max_abs_alpha_dot']:.3g} rad/s, "
            f"tilt travel {d['tilt_travel']:.3g} rad"
        )
        print(
            f"Condition (17): min |f| flown {d['min_abs_det']:.4g} "
            f"at t = {d['min_abs_det_at'].get('t', float('nan')):.3f} s; "
            f"planned {'certified' if pre.certified else 'NOT certified'} (lower bound {pre.lower_bound:.3g})"
        )
        if rows is not None:
            from tiltcas.overactuated.track_compare import table_markdown

            print("\neight-input controllers on the same reference (their own gains, steps and start):")
            print(table_markdown(rows), end="")
    return 0
