"""``tiltcas explore``: alpha2M of Eq. (26) along the directions (23)-(25), per case.

Also home of the options every sweep command shares (cases, configuration, executor,
results store), which ``tiltcas atlas`` reuses.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from collections.abc import Callable

from tiltcas.cli.allocation_options import sweep_allocation_block
from tiltcas.cli.common import (
    add_criteria_options,
    add_execution_options,
    add_gain_options,
    add_law_options,
    add_plant_options,
    add_simulation_options,
    add_start_option,
    config_from_args,
    criteria_from_args,
    finite_float,
    int_in,
    law_from_args,
    positive_float,
    print_json,
    vehicle_spec_from_args,
)

__all__ = [
    "register",
    "add_sweep_options",
    "cases_from_args",
    "sweep_config_from_args",
    "open_sweep",
    "check_sweep_budget",
    "explore_flights_upper_bound",
    "flight_errors_exit_1",
]

DEFAULT_STORE = "out/store/sweeps.sqlite"


def flight_errors_exit_1(run: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Wrap a sweep command so that flights that raised end it with exit 1.

    A :class:`tiltcas.sweep.explore.FlightError` (the task failed after it started) gives one
    line on stderr with the count and the first message; the verdicts of the other
    flights are stored already.
    """

    @functools.wraps(run)
    def wrapped(args: argparse.Namespace) -> int:
        from tiltcas.sweep.explore import FlightError

        try:
            return run(args)
        except FlightError as exc:
            print(f"tiltcas {args.command}: error: {exc}", file=sys.stderr)
            return 1

    return wrapped


def add_sweep_options(p: argparse.ArgumentParser, batch_default: int = 64, chunk_default: int = 64) -> None:
    """Cases, configuration, executor and store options shared by the sweep commands.

    ``batch_default`` and ``chunk_default`` are the command's defaults of ``--batch`` and
    ``--chunk`` (neither changes a result): 64 for both commands, so a task flies as one
    batch on the batch-vectorised C (:data:`tiltcas.cli.atlas.ATLAS_BATCH`); the runner
    keeps tasks at 16 gaits or more where a round asks for that many
    (:func:`tiltcas.sweep.executors.chunk_bounds`).
    """
    from tiltcas.conditions.families import FAMILIES

    g = p.add_argument_group("cases (Section 5.1; default: all 20)")
    g.add_argument(
        "--family",
        nargs="+",
        choices=list(FAMILIES),
        metavar="NAME",
        help="families: " + ", ".join(FAMILIES) + " (default: all, unless --case is given)",
    )
    g.add_argument(
        "--case",
        nargs=2,
        type=finite_float,
        action="append",
        metavar=("A1", "A3"),
        help="one (alpha1, alpha3) case, rad (repeatable; a pair not among the paper's 20 is a "
        "custom case, with no paper claim to compare) (default: none)",
    )
    c = p.add_argument_group("configuration (recorded with the results)")
    add_start_option(
        c, "initial condition: paper (Section 5.3, |varpi| = 300 rad/s) or trim (default: paper)"
    )
    add_simulation_options(c)
    add_gain_options(c)
    add_law_options(p)
    add_criteria_options(p)
    add_plant_options(p)
    from tiltcas.cli.allocation_options import add_allocation_options

    add_allocation_options(p)
    e = p.add_argument_group("execution and results store (docs/sweeps.md)")
    add_execution_options(
        e, batch_default=batch_default, batch_help="gaits per Simulator.verdicts call", threads=True
    )
    e.add_argument(
        "--chunk",
        type=int_in(1, 100_000),
        default=chunk_default,
        metavar="N",
        help=f"largest number of gaits per task (default: {chunk_default}; no effect on results)",
    )
    e.add_argument(
        "--store",
        default=DEFAULT_STORE,
        metavar="PATH",
        help="SQLite results store; finished flights are reused, and a second run of the same "
        f"configuration on it waits for the first (default: {DEFAULT_STORE})",
    )
    e.add_argument("--no-store", action="store_true", help="keep results in memory only (default: off)")
    e.add_argument("--no-progress", action="store_true", help="no progress bar on stderr (default: off)")
    from tiltcas.budget import add_budget_options

    add_budget_options(p)
    p.add_argument("--json", action="store_true", help="print the result as JSON (default: text)")


def explore_flights_upper_bound(n_steps: int, method: str, coarse: int) -> int:
    """Most flights the search of one direction of ``n_steps`` steps can take (Eq. (26))."""
    if method == "scan":
        return n_steps + 1
    return n_steps // coarse + 2 + max(1, coarse).bit_length()


def check_sweep_budget(args: argparse.Namespace, what: str, flights: float):
    """Refuse a sweep beyond ``--max-flights`` / ``--memory-limit`` (before any work).

    Also checks the store option: ``--store`` must not be empty.

    Returns
    -------
    tiltcas.budget.Estimate
    """
    import os

    from tiltcas.budget import check, sweep_estimate
    from tiltcas.errors import OutputError

    if not args.no_store and not str(args.store).strip():
        raise OutputError("--store is empty: expected a path (or --no-store)")
    workers = 1 if args.executor == "serial" else (args.workers or os.cpu_count() or 1)
    est = sweep_estimate(what, flights, args.duration, args.dt, batch=args.batch, workers=workers)
    return check(est, max_flights=args.max_flights, memory_limit=args.memory_limit)


def cases_from_args(args: argparse.Namespace):
    """The cases selected by ``--family`` and ``--case`` (default: all 20)."""
    from tiltcas.conditions.families import Case, all_cases, family

    if not args.family and not args.case:
        return all_cases()
    cases = [c for name in (args.family or []) for c in family(name).cases()]
    for a1, a3 in args.case or []:
        match = [c for c in all_cases() if abs(c.alpha1 - a1) < 1e-9 and abs(c.alpha3 - a3) < 1e-9]
        cases.append(match[0] if match else Case("custom", a1, a3))
    return list(dict.fromkeys(cases))


def sweep_config_from_args(args: argparse.Namespace):
    """The :class:`tiltcas.sweep.explore.SweepConfig` of the options."""
    from tiltcas.cli.allocation_options import limits_from_args
    from tiltcas.sweep.explore import SweepConfig

    spec = vehicle_spec_from_args(args)
    limits = limits_from_args(args) if args.allocation == "cbf-qp" else None  # validated first
    law, gains = law_from_args(args)
    return SweepConfig(
        allocation=args.allocation,
        limits=limits,
        start=args.start,
        gains=gains,
        law=law,
        simulation=config_from_args(args),
        criteria=criteria_from_args(args),
        backend=args.backend,
        batch=args.batch,
        spec=spec,
    )


def open_sweep(args: argparse.Namespace, desc: str):
    """Store, executor and runner of the options; close them with ``close()`` of the triple.

    Returns
    -------
    tuple
        ``(runner, close)``.
    """
    from tiltcas.sweep.executors import Runner, make_executor
    from tiltcas.sweep.store import ResultStore

    config = sweep_config_from_args(args)
    store = None if args.no_store else ResultStore(args.store)
    executor = make_executor(args.executor, args.workers, args.dask_address, args.threads)
    runner = Runner(config, executor, store, args.chunk, progress=not args.no_progress, desc=desc)

    def close() -> None:
        runner.close()
        executor.close()
        if store is not None:
            store.close()

    return runner, close


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``explore`` command."""
    p = sub.add_parser(
        "explore",
        help="critical alpha2M (Eq. 26) along the directions (23)-(25) of each case",
        description="From |alpha2| = 0 outwards along Eqs. (23)-(25), the largest |alpha2| up to "
        "which every gait is stable (Eq. (26)), and why the next gait fails.",
    )
    p.add_argument(
        "--direction",
        nargs="+",
        choices=("23", "24", "25"),
        metavar="EQ",
        help="directions by equation number (default: 23 24 25)",
    )
    p.add_argument(
        "--resolution",
        type=positive_float,
        default=0.01,
        metavar="R",
        help="step of |alpha2|, rad (default: 0.01)",
    )
    p.add_argument(
        "--method",
        choices=("bisect", "scan"),
        default="bisect",
        help="bisect: coarse pass + bisection; scan: every step (default: bisect)",
    )
    p.add_argument(
        "--coarse",
        type=int_in(1, 1_000_000),
        default=5,
        metavar="N",
        help="stride of the coarse pass, in resolution steps (default: 5)",
    )
    add_sweep_options(p)
    p.set_defaults(func=run)


@flight_errors_exit_1
def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas explore``."""
    from tiltcas.sweep.atlas import exploration_covers_triangle as covers
    from tiltcas.sweep.atlas import paper_expects_triangle as expects
    from tiltcas.sweep.explore import DIRECTIONS, direction, explore

    dirs = [direction(d) for d in args.direction] if args.direction else list(DIRECTIONS)
    steps = [d.n_steps(args.resolution) for d in dirs]  # validate before starting workers
    cases = cases_from_args(args)
    config = sweep_config_from_args(args)  # validates every option before any work
    bound = sum(explore_flights_upper_bound(n, args.method, args.coarse) for n in steps) * len(cases)
    check_sweep_budget(
        args, f"explore of {len(cases)} cases x {len(dirs)} directions at {args.resolution:g} rad", bound
    )
    del config
    t0 = time.perf_counter()
    runner, close = open_sweep(args, "explore")
    try:
        results = explore(cases, runner, args.resolution, dirs, args.method, args.coarse)
    finally:
        close()
    seconds = time.perf_counter() - t0
    per_case = []
    for i, case in enumerate(cases):
        rows = results[i * len(dirs) : (i + 1) * len(dirs)]
        per_case.append(
            {
                "family": case.family,
                "alpha1": case.alpha1,
                "alpha3": case.alpha3,
                "label": case.label,
                "covers_triangle_62": covers(rows) if len(dirs) == 3 else None,
                "paper_expects_triangle": expects(case),
                "directions": [r.to_dict() for r in rows],
            }
        )
    if args.json:
        print_json(
            {
                "config": runner.config.to_dict(),
                "config_key": runner.key,
                "resolution": args.resolution,
                "method": args.method,
                "coarse": args.coarse,
                "simulations": runner.describe(),
                "seconds": seconds,
                "cases": per_case,
                **sweep_allocation_block(runner),
            }
        )
        return 0
    print(
        f"configuration {runner.key}: {runner.config.label}; resolution {args.resolution:g} rad, "
        f"{args.method}"
    )
    for c in per_case:
        for d in c["directions"]:
            a = "none (alpha2 = 0 unstable)" if d["alpha2M"] is None else f"{d['alpha2M']:+.3f}"
            why = (
                "whole direction stable"
                if d["reached_end"]
                else (
                    f"first unstable alpha2 = {d['first_unstable_alpha2']:+.3f}: {d['cause']}"
                    + ("" if d["t_fail"] is None else f" at t = {d['t_fail']:.2f} s")
                    + f" ({d['detail']})"
                )
            )
            print(f"{c['label']:<24} {d['equation']}: alpha2M = {a:<8} {why}")
    s = runner.describe()
    print(
        f"{s['computed']} flights simulated, {s['from_store']} from the store, {seconds:.1f} s",
        file=sys.stderr,
    )
    return 0
