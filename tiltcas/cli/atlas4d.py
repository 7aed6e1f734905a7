"""``tiltcas atlas4d``: the verdict of every gait (alpha1..alpha4) of a grid, streamed to Parquet."""

from __future__ import annotations

import argparse
import sys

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
    law_from_args,
    positive_float,
    positive_int,
    print_json,
    vehicle_spec_from_args,
)
from tiltcas.cli.explore import flight_errors_exit_1

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``atlas4d`` command."""
    from tiltcas.sweep.atlas4d import DEFAULT_MAX_FLIGHTS

    p = sub.add_parser(
        "atlas4d",
        help="4-D gait atlas over (alpha1..alpha4), partitioned Parquet, resumable",
        description="Simulate every gait of a grid over a box of (alpha1, alpha2, alpha3, alpha4) "
        "with early-exit verdicts and the hover trim of each gait, streamed to a hive-partitioned "
        "Parquet dataset (DIR/data) that pandas, pyarrow and dask.dataframe open directly. Run the "
        "same command again to resume after any interruption. See docs/atlas4d.md.",
    )
    p.add_argument(
        "--resolution", type=positive_float, default=0.1, metavar="R", help="grid step, rad (default: 0.1)"
    )
    p.add_argument(
        "--box",
        nargs=8,
        type=finite_float,
        default=[-1.5, 1.5] * 4,
        metavar=("A1MIN", "A1MAX", "A2MIN", "A2MAX", "A3MIN", "A3MAX", "A4MIN", "A4MAX"),
        help="box of the grid, rad, inside (-pi/2, pi/2) (default: [-1.5, 1.5]^4)",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="atlas directory (created, or resumed)")
    c = p.add_argument_group("configuration (recorded in DIR/atlas4d.json)")
    add_start_option(
        c, "initial condition: paper (Section 5.3) or trim (hover trim of the gait) (default: paper)"
    )
    add_simulation_options(c)
    add_gain_options(c)
    add_law_options(p)
    add_criteria_options(p)
    add_plant_options(p)
    e = p.add_argument_group("execution (no effect on results)")
    add_execution_options(e, batch_default=64, batch_help="gaits per simulator batch")
    e.add_argument(
        "--max-flights",
        type=positive_int,
        default=DEFAULT_MAX_FLIGHTS,
        metavar="N",
        help=f"refuse a grid of more gaits (default: {DEFAULT_MAX_FLIGHTS})",
    )
    e.add_argument(
        "--max-tiles",
        type=positive_int,
        metavar="N",
        help="stop after N new tiles, a timed partial run (default: all tiles)",
    )
    e.add_argument("--no-progress", action="store_true", help="no progress bar on stderr (default: off)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON (default: text)")
    p.set_defaults(func=run)


@flight_errors_exit_1
def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas atlas4d``."""
    from tiltcas.sweep.atlas4d import Grid4D, run_atlas4d
    from tiltcas.sweep.explore import SweepConfig

    grid = Grid4D(args.resolution, tuple(args.box))
    spec = vehicle_spec_from_args(args)  # a bad vehicle fails before any flight
    law, gains = law_from_args(args)
    config = SweepConfig(
        start=args.start,
        gains=gains,
        law=law,
        simulation=config_from_args(args),
        criteria=criteria_from_args(args),
        backend=args.backend,
        batch=args.batch,
        spec=spec,
    )
    res = run_atlas4d(
        args.out,
        grid,
        config,
        executor=args.executor,
        workers=args.workers,
        address=args.dask_address,
        max_flights=args.max_flights,
        progress=not args.no_progress,
        max_tiles=args.max_tiles,
    )
    summary = res.to_dict()
    if args.json:
        print_json(summary)
        return 0
    left = res.n_tiles - res.tiles_done_before - res.tiles_computed
    print(
        f"{res.n_gaits} gaits ({' x '.join(map(str, grid.shape))}), {res.n_tiles} tiles: "
        f"{res.tiles_done_before} found, {res.tiles_computed} computed ({res.flights} flights, "
        f"{res.n_stable} stable, {res.seconds:.1f} s), {left} left; data in {res.directory}/data"
    )
    if left:
        print("run the same command again to continue", file=sys.stderr)
    return 0
