"""``tiltcas compare``: the Section 6.3 comparison of the gait FL and the eight-input controllers."""

from __future__ import annotations

import argparse
import dataclasses
import sys

from tiltcas.cli.common import (
    add_criteria_options,
    add_law_options,
    criteria_from_args,
    law_from_args,
    positive_float,
    print_json,
)
from tiltcas.overactuated.controllers import controller, names

__all__ = ["register", "AUTO_RERUN_SECONDS", "rerun_workers"]

#: ``--rerun-workers auto`` takes a worker only when the base flights add up to at least this
#: much flight time: a worker's start and its own controller build cost a few seconds, which
#: short comparisons (tests, smoke runs) would only lose.
AUTO_RERUN_SECONDS = 10.0


def _rerun_workers(text: str) -> int | str:
    """``--rerun-workers``: ``auto`` or an integer (range checked with the other options)."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer or auto") from None


def rerun_workers(value: int | str, n_reruns: int, flight_seconds: float, cores: int | None = None) -> int:
    """Worker processes of the round-off reruns: ``value``, or what ``auto`` means here.

    ``auto``: one worker, beside the base runs in this process, when there is a rerun, the
    machine has 2 or more cores and the base flights add up to :data:`AUTO_RERUN_SECONDS`
    of flight time or more; else none. The numbers do not depend on it (tested).

    Parameters
    ----------
    value : int or "auto"
    n_reruns : int
        Round-off reruns planned.
    flight_seconds : float
        Flight time of all base runs together, s.
    cores : int, optional
        Cores of this process (default: its CPU affinity).

    Returns
    -------
    int
    """
    if value != "auto":
        return int(value)
    if cores is None:
        from tiltcas.codegen.vectorize import cpu_count

        cores = cpu_count()
    return 1 if n_reruns > 0 and cores >= 2 and flight_seconds >= AUTO_RERUN_SECONDS else 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``compare`` command."""
    from tiltcas.overactuated.compare import DEFAULT_CONTROLLERS, STARTS
    from tiltcas.overactuated.config import AUTHORS_DURATION, NMPCConfig
    from tiltcas.overactuated.controllers import CONTROLLERS

    n = NMPCConfig()
    p = sub.add_parser(
        "compare",
        help="fly the gait FL and the eight-input controllers on the same task (Section 6.3)",
        description="Attitude-altitude regulation from the start of Section 5.3 and a perturbed "
        "attitude; every flight with RK4 and CVODES, judged by the one stability criterion. "
        "Controllers: " + "; ".join(f"{k}: {CONTROLLERS[k].description}" for k in names("compare")),
    )
    p.add_argument(
        "--controllers",
        nargs="+",
        choices=list(names("compare")),
        default=None,
        metavar="NAME",
        help="controllers to fly (default: " + " ".join(DEFAULT_CONTROLLERS) + "; with --allocation "
        "cbf-qp: gait1 gait2 oafl_qp)",
    )
    p.add_argument(
        "--starts", nargs="+", choices=STARTS, default=list(STARTS), help="initial conditions (default: both)"
    )
    p.add_argument(
        "--integrators",
        nargs="+",
        choices=("rk4", "cvodes"),
        default=None,
        help="integrators (default: both; with --allocation cbf-qp: rk4)",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        default=AUTHORS_DURATION,
        metavar="T",
        help=f"flight time, s (default: {AUTHORS_DURATION:g}, the authors')",
    )
    p.add_argument(
        "--horizon",
        type=int,
        default=n.horizon,
        metavar="N",
        help=f"NMPC shooting intervals, 1..100000 (memory checked against --memory-limit) "
        f"(default: {n.horizon})",
    )
    p.add_argument(
        "--sample-time",
        type=positive_float,
        default=n.sample_time,
        metavar="TS",
        help=f"NMPC sample time, s, at most --duration (default: {n.sample_time:g})",
    )
    p.add_argument(
        "--compiled",
        action="store_true",
        help="compile the NMPC derivatives to C (needs a compiler; cached) (default: off)",
    )
    p.add_argument(
        "--no-sensitivity",
        action="store_true",
        help="skip the round-off reruns (every configuration again from its start perturbed at "
        "1e-12, and the RK4 stability check along the fixed-step runs) (default: off, the reruns run)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed offset of the round-off perturbations, and seed of the measurement noise with "
        "--noise (default: 0)",
    )
    p.add_argument(
        "--rerun-workers",
        type=_rerun_workers,
        default="auto",
        metavar="N|auto",
        help="worker processes that fly the round-off reruns beside the base runs (same results; "
        "each builds its own controllers; 0: in this process) (default: auto, one worker when "
        f"this machine has 2 or more cores and the flights add up to at least {AUTO_RERUN_SECONDS:g} "
        "s of flight time, else 0)",
    )
    if not any("--no-progress" in a.option_strings for a in p._actions):
        p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr (default: off)")
    from tiltcas.budget import add_budget_options

    add_budget_options(p)
    add_law_options(p)  # the gait rows' law; the eight-input controllers keep theirs
    add_criteria_options(p)
    from tiltcas.cli.allocation_options import add_allocation_options

    add_allocation_options(p)  # docs/allocation.md: what they mean for each controller
    from tiltcas.cli.common import add_plant_options

    add_plant_options(p, seed=False)  # docs/vehicle.md: what they mean for each controller
    p.add_argument("--json", action="store_true", help="print the metrics as JSON (default: text)")
    p.set_defaults(func=run)


def _row(m) -> dict:
    out = {
        "controller": m.controller,
        "start": m.start,
        "integrator": m.integrator,
        "settling_time": m.settling_time,
        "settling_time_abs": m.settling_time_abs,
        "overshoot": m.overshoot,
        "peak_error": m.peak_error,
        "excursion": m.excursion,
        "max_abs_alpha": m.max_abs_alpha,
        "max_abs_alpha_dot": m.max_abs_alpha_dot,
        "tilt_travel": m.tilt_travel,
        "control_effort": m.control_effort,
        "verdict": m.verdict,
        "cause": m.cause,
        "t_fail": m.t_fail,
        "t_end": m.t_end,
        "n_faults": m.n_faults,
    }
    if m.solve_ms is not None:
        out["solve_ms"] = m.solve_ms
    if m.solve_cpu_ms is not None:
        out["solve_cpu_ms"] = m.solve_cpu_ms
    return out


def _run_row(r, horizon: int | None = None) -> dict:
    """A run's JSON row; ``horizon``: the NMPC's (default: :class:`NMPCConfig`'s)."""
    out = _row(r.metrics)
    entry = controller(r.controller)
    if entry.family == "nmpc":  # what flew: ``nmpc`` is the fastest RTI for the horizon
        from tiltcas.overactuated.config import NMPCConfig

        out["nmpc_solver"] = entry.nmpc_solver(NMPCConfig().horizon if horizon is None else horizon)
    out["faults"] = [
        {"step": int(f["step"]), "t": float(f["t"]), "status": str(f["status"]), "action": f["action"]}
        for f in r.flight.faults
    ]
    if r.sensitivity is not None:
        out["sensitivity"] = r.sensitivity
    if r.stiffness is not None:
        out["stiffness"] = r.stiffness.to_dict()
        out["fixed_step_trusted"] = r.stiffness.fixed_step_trusted
    return out


def _add_allocation(rows: list, runs: list, comparison, limits) -> None:
    """The ``allocation`` block of each run under ``--allocation cbf-qp`` (docs/allocation.md)."""
    from tiltcas.overactuated.cbf_compare import bound_activity

    for row, r in zip(rows, runs, strict=True):
        block = {"bound_activity": bound_activity(r.flight, limits.varpi_min, limits.varpi_max)}
        if controller(r.controller).family == "gait":  # the cbf-qp filter's report
            block.update(comparison.reports[(r.controller, r.start)].to_dict())
        else:  # oafl_qp: its own QP allocation, with the same speed band
            block["allocation"] = "eight-input QP (OSQP)"
            block["limits"] = dataclasses.asdict(comparison.limits)
        row["allocation"] = block


#: Size of the NMPC's prediction model for the estimate: states (plant and tilt
#: angles) and inputs (propeller accelerations and tilt rates), an upper bound.
NMPC_STATES, NMPC_INPUTS = 26, 8
#: Smallest control period of the controllers flown (the QP allocation's 1 ms), s.
SMALLEST_PERIOD = 1.0e-3


def _vehicle_spec(args: argparse.Namespace):
    """The vehicle of ``--vehicle`` and the plant options (``--seed`` seeds the noise with ``--noise``)."""
    from tiltcas.cli.common import vehicle_spec_from_args

    ns = argparse.Namespace(**vars(args))
    ns.seed = args.seed if args.noise is not None else None
    return vehicle_spec_from_args(ns)


def _check_budget(args: argparse.Namespace) -> None:
    """Refuse, before any work, flights or NMPC problems beyond the limits."""
    from tiltcas.budget import check, flights_estimate, nmpc_estimate

    n = len(args.controllers) * len(args.starts) * len(args.integrators)
    what = f"comparison of {n} flights of {args.duration:g} s"
    check(
        flights_estimate(what, n, args.duration, SMALLEST_PERIOD),
        max_flights=args.max_flights,
        memory_limit=args.memory_limit,
    )
    if any(controller(c).family == "nmpc" for c in args.controllers):
        est = nmpc_estimate(args.horizon, NMPC_STATES, NMPC_INPUTS, args.duration, args.sample_time)
        check(est, memory_limit=args.memory_limit)


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas compare``."""
    from dataclasses import replace

    from tqdm import tqdm

    from tiltcas.cli.allocation_options import limits_from_args
    from tiltcas.errors import ParameterError
    from tiltcas.overactuated.compare import DEFAULT_CONTROLLERS, GAIT_DT, Comparison, validate_plan
    from tiltcas.overactuated.config import NMPCConfig
    from tiltcas.overactuated.vehicle_compare import check_plan

    cbf = args.allocation == "cbf-qp"
    limits = limits_from_args(args) if cbf else None  # validated before any work
    law, gait_gains = law_from_args(args)
    if cbf and law.name != "paper":
        raise ParameterError("law", law.name, "'paper' with compare --allocation cbf-qp")
    spec = _vehicle_spec(args)  # a bad vehicle fails before any computation
    if cbf and not spec.is_paper:
        raise ParameterError(
            "allocation", "cbf-qp", "the paper's vehicle (the cbf-qp flight does not take the plant options)"
        )
    if args.controllers is None:
        args.controllers = list(names("compare", "cbf-qp")) if cbf else list(DEFAULT_CONTROLLERS)
    if args.integrators is None:
        args.integrators = ["rk4"] if cbf or spec.timing.discrete else ["rk4", "cvodes"]
    if not 1 <= args.horizon <= 100_000:
        raise ParameterError("horizon", args.horizon, "an integer in [1, 100000]")
    if args.sample_time > args.duration:
        raise ParameterError("--sample-time", args.sample_time, f"at most --duration = {args.duration:g} s")
    if args.rerun_workers != "auto" and not 0 <= args.rerun_workers <= 64:
        raise ParameterError("--rerun-workers", args.rerun_workers, "an integer in [0, 64] or auto")
    conf = replace(NMPCConfig(), horizon=args.horizon, sample_time=args.sample_time)
    _check_budget(args)
    validate_plan(args.controllers, args.starts, args.integrators, args.duration, conf)
    check_plan(spec, args.controllers, args.integrators, args.duration, conf, GAIT_DT)
    if cbf:
        from tiltcas.overactuated.cbf_compare import CbfComparison, check_cbf_plan

        check_cbf_plan(args.controllers, args.integrators)
        comparison = CbfComparison(
            limits, nmpc_config=conf, compiled=args.compiled, criteria=criteria_from_args(args)
        )
    else:
        comparison = Comparison(
            nmpc_config=conf,
            compiled=args.compiled,
            spec=spec,
            criteria=criteria_from_args(args),
            law=law,
            gait_gains=gait_gains,
        )
    sens = not args.no_sensitivity
    # cbf-qp: the round-off reruns of the gait-FL runs would need the Jacobian through the QP's
    # active-set switch; they are made for the eight-input runs only (docs/allocation.md).
    sens_for = [c for c in args.controllers if controller(c).family != "gait"] if cbf and sens else sens
    n_runs = len(args.controllers) * len(args.starts) * len(args.integrators)
    n_sens = (
        len(sens_for) * len(args.starts) * len(args.integrators) if isinstance(sens_for, list) else n_runs
    )
    n_flights = n_runs + (n_sens if sens else 0)
    bar = tqdm(total=n_flights, desc="compare", unit="flight", file=sys.stderr, disable=args.no_progress)

    started = []

    def progress(label: str) -> None:  # called before each flight: count the previous one
        if started:
            bar.update(1)
        started.append(label)
        bar.set_postfix_str(label)

    n_workers = rerun_workers(args.rerun_workers, n_sens if sens else 0, n_runs * args.duration)
    try:
        runs = comparison.run(
            args.controllers,
            args.starts,
            args.integrators,
            args.duration,
            progress=progress,
            sensitivity=sens_for,
            seed=args.seed,
            workers=1 + n_workers,
        )
        bar.update(1 if started else 0)
    finally:
        bar.close()
    rows = [_run_row(r, args.horizon) for r in runs]
    if cbf:
        _add_allocation(rows, runs, comparison, limits)
    from tiltcas.overactuated.vehicle_compare import vehicle_blocks_of

    blocks = [vehicle_blocks_of(spec, r, GAIT_DT) for r in runs]
    for row, b in zip(rows, blocks, strict=True):
        row.update(b)
    if args.json:
        gait_law = {"law": law.to_dict(), "gains": dataclasses.asdict(gait_gains)}
        print_json(
            {
                "duration": args.duration,
                "vehicle": spec.to_dict(),
                "gait_law": gait_law,
                "rerun_workers": n_workers,
                "runs": rows,
            }
        )
        return 0
    if not spec.is_paper:
        pl, tm = spec.plant, spec.timing
        clock = (
            "continuous" if not tm.discrete else f"{tm.rate:g} Hz, delay {tm.delay_steps}, noise {tm.noise:g}"
        )
        print(
            f"vehicle: plant {pl.model}, J_r {pl.rotor_inertia:g}, limits {pl.limits.to_dict()}, "
            f"errors {dict(pl.errors.values)}; design {spec.design} (every controller); controller {clock}"
        )
    for m in (r.metrics for r in runs):
        st = m.settling_time["all"]
        extra = (
            ""
            if not m.solve_ms or "median" not in m.solve_ms
            else f", solve {m.solve_ms['median']:.2f} ms median / {m.solve_ms['max']:.2f} max"
        )
        print(
            f"{m.start:9s} {m.controller:24s} {m.integrator:6s} {m.verdict:8s}"
            f"{'' if m.cause is None else ' (' + m.cause + ')'}: settling "
            f"{'-' if st is None else f'{st:.3g} s'}, max|alpha| {m.max_abs_alpha:.3g} rad, "
            f"max|alpha-dot| {m.max_abs_alpha_dot:.3g} rad/s, travel {m.tilt_travel:.3g} rad{extra}"
        )
    for r in runs:
        if r.sensitivity is None:
            continue
        sh = r.sensitivity["shift"]
        line = (
            f"  round-off {r.start}/{r.controller}/{r.integrator}: max|alpha-dot| moved "
            f"{sh['max_abs_alpha_dot']:.3g} rad/s, attitude {r.sensitivity['max_attitude_deviation']:.3g} rad"
            f"{', VERDICT CHANGED' if sh['verdict_changed'] else ''}"
        )
        if r.stiffness is not None:
            st = r.stiffness
            line += (
                f"; max|h lambda| {st.max_abs_h_lambda:.3g} at t = {st.t_max_abs_h_lambda:.3g} s "
                f"(RK4 bound {st.rk4_bound:.3g}), fixed step "
                f"{'trusted' if st.fixed_step_trusted else 'NOT trusted'}"
            )
        print(line)
    for r, b in zip(runs, blocks, strict=True):
        bt = b["plant"]["bound_time"]
        if bt is not None:
            text = ", ".join(f"{k} {max(v):.3g} s" for k, v in bt.items())
            print(f"  motor bounds {r.start}/{r.controller}/{r.integrator} (longest rotor): {text}")
    return 0
