"""``tiltcas simulate``: one closed-loop flight of a gait, with its verdict."""

from __future__ import annotations

import argparse
import sys

from tiltcas.cli.common import (
    add_criteria_options,
    add_gain_options,
    add_gait_option,
    add_law_options,
    add_plant_options,
    add_reference_option,
    add_simulation_options,
    add_start_option,
    config_from_args,
    criteria_from_args,
    law_from_args,
    print_json,
    vehicle_spec_from_args,
)
from tiltcas.model.params import as_gait

__all__ = ["register"]

PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def plot_file(text: str) -> str:
    """Argparse type: a figure path with a suffix matplotlib writes."""
    from pathlib import Path

    if Path(text).suffix.lower() not in PLOT_SUFFIXES:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a file ending in " + ", ".join(PLOT_SUFFIXES))
    return text


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` command."""
    p = sub.add_parser(
        "simulate",
        help="simulate one gait under the FL controller and judge its stability",
        description="Closed-loop flight from the initial condition of Section 5.3 "
        "(or another start) to the zero attitude-altitude reference.",
    )
    add_gait_option(p)

    add_start_option(p, "initial condition (default: paper, Section 5.3)")
    add_reference_option(p)
    p.add_argument(
        "--reference-file",
        metavar="PLAN.csv",
        help="a time-varying reference (y_r and its first three derivatives per output), e.g. the plan of "
        "tiltcas excite; --reference is added to it, and it is held at its ends (default: none)",
    )
    p.add_argument(
        "--log-out",
        metavar="LOG.csv",
        help="write the flight as a vehicle's log (motor speeds, body rates, attitude, specific force, "
        "with --log-noise; the CSV tiltcas identify reads): a new file or one tiltcas wrote (default: none)",
    )
    p.add_argument(
        "--log-noise",
        action="append",
        metavar="KEY=SIGMA",
        help="noise of the --log-out signals: gyro (rad/s), accel (m/s^2), motor (rad/s), attitude (rad); "
        "default gyro=0.005 accel=0.05 motor=2 attitude=0",
    )
    add_simulation_options(p)
    add_gain_options(p)
    add_law_options(p)
    add_criteria_options(p)
    add_plant_options(p)
    from tiltcas.cli.allocation_options import add_allocation_options

    add_allocation_options(p)
    p.add_argument(
        "--backend",
        choices=("auto", "sx", "compiled"),
        default="auto",
        help="RK4 in CasADi's SX virtual machine (sx) or in generated, compiled C (compiled: "
        "needs a C compiler; cached, see docs/codegen.md); auto: compiled if a compiler is "
        "found, as explore and atlas (default: auto)",
    )
    p.add_argument(
        "--plot",
        metavar="FILE",
        type=plot_file,
        help="write the attitude/altitude/speed histories (.png, .pdf or .svg); a new file or "
        "one tiltcas wrote (default: no figure)",
    )
    from tiltcas.budget import add_budget_options

    add_budget_options(p, flights=False)
    p.add_argument("--no-progress", action="store_true", help="no progress on stderr (default: off)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (default: text)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas simulate``."""
    from tiltcas.cli.allocation_options import limits_from_args
    from tiltcas.flight.simulator import Simulator, initial_state

    gait = as_gait(args.gait)
    limits = limits_from_args(args) if args.allocation == "cbf-qp" else None  # validated first
    config = config_from_args(args)
    law, gains = law_from_args(args)
    criteria = criteria_from_args(args)
    spec = vehicle_spec_from_args(args)  # a bad vehicle fails before any computation
    spec.timing.check_flight(config.duration, config.dt)
    law.check_rate(spec.timing.rate)
    if limits is not None and not spec.is_paper:
        from tiltcas.errors import ParameterError

        raise ParameterError(
            "allocation", "cbf-qp", "the paper's vehicle (the cbf-qp flight does not take the plant options)"
        )
    from tiltcas.budget import check, flights_estimate

    what = f"flight of {config.duration:g} s at dt = {config.dt:g} s ({config.n_steps} steps)"
    check(flights_estimate(what, 1, config.duration, config.dt), memory_limit=args.memory_limit)
    plot = None
    if args.plot:  # checked before the flight: a bad path fails at once
        from tiltcas.outputs import check_file

        plot = check_file(args.plot, option="--plot")
    reference, log_out, log_noise = None, None, None
    if args.reference_file:
        from tiltcas.identify.excite import plan_reference, read_plan

        reference = plan_reference(read_plan(args.reference_file))
    if args.log_noise and not args.log_out:
        from tiltcas.errors import ParameterError

        raise ParameterError("--log-noise", args.log_noise, "--log-out LOG.csv with it")
    if args.log_out:
        from tiltcas.identify.excite import LogNoise
        from tiltcas.outputs import check_file

        log_noise = LogNoise.parse(args.log_noise)
        log_out = check_file(args.log_out, option="--log-out")
    from tiltcas.flight.stability import check_judgeable

    check_judgeable(criteria, config.duration)  # a flight shorter than the settling window is refused
    backend = args.backend
    if backend == "auto":  # as the sweeps do: compiled C if a compiler is found
        from tiltcas.codegen.backend import auto_backend

        backend = auto_backend()
    sim = Simulator(spec, reference, criteria=criteria, backend=backend, law=law)
    x0 = initial_state(args.start, gait, sim.vehicle)
    flight = None
    from tiltcas.progress import flight_bar

    with flight_bar(config.duration, "simulate"):
        if limits is not None:
            from tiltcas.allocation.flight import CbfSimulator

            flight = CbfSimulator(sim).run(gait, limits, gains, x0, config, offset=args.reference)
            result = flight.result
        else:
            result = sim.run(gait, gains, x0, config, offset=args.reference)
    if log_out is not None:
        from tiltcas.identify.excite import log_from_result
        from tiltcas.identify.logs import write_csv_log

        folder, name = log_out
        with folder.writing(name) as tmp:
            write_csv_log(log_from_result(result, spec, log_noise, args.seed or 0, sim.reference.name), tmp)
        folder.finish()
        print(f"tiltcas simulate: wrote the log to {folder.path / name}", file=sys.stderr)
    if plot is not None:
        from tiltcas.flight.plots import save_flight

        out, name = plot
        with out.writing(name) as tmp:
            save_flight(result, tmp)
        out.finish()
        print(f"tiltcas simulate: wrote the plot to {out.path / name}", file=sys.stderr)
    if args.json:
        out = result.to_dict()
        out["start"] = args.start
        out["reference"] = list(args.reference)
        if flight is not None:
            out["allocation"] = flight.allocation.to_dict()
        print_json(out)
    else:
        d = result.to_dict()
        print(
            f"gait {tuple(gait)}: {d['verdict']}"
            + (f" ({d['cause']} at t = {d['t_fail']:.3f} s: {d['detail']})" if d["cause"] else "")
        )
        f = d["final"]
        if law.name != "paper":
            print("law: " + " ".join(f"{k}={v}" for k, v in law.to_dict().items()))
        from tiltcas.text import number

        print(
            f"final phi={number(f['phi'], '.4g')} theta={number(f['theta'], '.4g')} "
            f"psi={number(f['psi'], '.4g')} rad, Z={number(f['Z'], '.4g')} m"
        )
        print("min |varpi|: " + " ".join(f"{v:.1f}" for v in d["min_abs_varpi"]) + " rad/s")
        for loop, a in d["gain_analysis"].items():
            print(f"loop {loop}: {a['verdict']}")
        if flight is not None:
            a = flight.allocation
            active = ", ".join(f"{k} {n}" for k, n in a.active_steps.items() if n) or "none"
            n_fail = len(a.failures)
            print(f"cbf-qp: QP in {a.qp_steps} of {a.steps} steps; active: {active}; failures: {n_fail}")
    return 0
