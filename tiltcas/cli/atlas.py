"""``tiltcas atlas``: verdict of every gait of a grid over region (22), figures and data."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from tiltcas.cli.allocation_options import sweep_allocation_block
from tiltcas.cli.common import nonnegative_float, positive_float, print_json
from tiltcas.cli.explore import add_sweep_options, cases_from_args, flight_errors_exit_1, open_sweep

__all__ = ["register", "FIGURE_FORMATS", "ATLAS_BATCH", "ATLAS_CHUNK"]

#: Figure formats ``--formats`` accepts (written by matplotlib).
FIGURE_FORMATS: tuple[str, ...] = ("png", "pdf", "svg", "eps", "ps")

#: Defaults of ``atlas --batch`` and ``--chunk``: an atlas asks for thousands of gaits at once,
#: so a task of 64 gaits flies as one batch, which takes the batch-vectorised C of the
#: compiled backend (:data:`tiltcas.codegen.backend.VECTOR_MIN_BATCH`) and shares the
#: Python work of each chunk among 64 flights: 1.5x fewer CPU seconds per flight than
#: ``explore``'s 8 and 16 (``benchmarks/bench_vehicle.py``), the same outcomes bit for bit.
ATLAS_BATCH = 64
ATLAS_CHUNK = 64


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``atlas`` command."""
    p = sub.add_parser(
        "atlas",
        help="admissible (alpha2, alpha4) of each case on a grid (Figs. 20-23)",
        description="Simulate every gait of a grid over the triangle of region (22) and a margin "
        "beyond it, record each verdict and cause, check the Section 6.2 triangle claim, and draw "
        "the atlas with the singular curves and the trim boundary.",
    )
    p.add_argument(
        "--resolution", type=positive_float, default=0.05, metavar="R", help="grid step, rad (default: 0.05)"
    )
    p.add_argument(
        "--margin",
        type=nonnegative_float,
        default=0.1,
        metavar="M",
        help="how far the grid reaches beyond region (22), rad, >= 0 (default: 0.1)",
    )
    p.add_argument(
        "--out",
        default="out/atlas",
        metavar="DIR",
        help="directory of the grid (CSV), summary (JSON) and figures; must be new, empty or "
        "written by tiltcas before (default: out/atlas)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="write into a non-empty folder tiltcas did not write (new files only; nothing of "
        "yours is replaced or deleted) (default: off)",
    )
    p.add_argument(
        "--formats",
        nargs="+",
        default=["png", "pdf"],
        choices=FIGURE_FORMATS,
        metavar="FMT",
        help="figure formats: " + ", ".join(FIGURE_FORMATS) + " (default: png pdf)",
    )
    p.add_argument("--no-figures", action="store_true", help="write the data only (default: off)")
    p.add_argument(
        "--parquet",
        action="store_true",
        help="also export this configuration's stored flights to Parquet (needs pyarrow and "
        "the store, so not with --no-store) (default: off)",
    )
    add_sweep_options(p, batch_default=ATLAS_BATCH, chunk_default=ATLAS_CHUNK)
    r = p.add_argument_group("robust atlas (docs/vehicle.md)")
    r.add_argument(
        "--robust",
        type=int,
        metavar="N",
        help="fly N quasi-random plant variants per gait, and the nominal configuration, and record the "
        "fraction stable and the judged fraction (docs/vehicle.md) (needs --spread) (default: off)",
    )
    r.add_argument(
        "--spread",
        nargs="+",
        metavar="KEY=REL",
        help="relative spread of plant parameters, e.g. m=0.1 I=0.1 Kf=0.05 (keys as --param-error), or "
        "from-file: Gaussian variants of the --vehicle file's identified uncertainty (tiltcas identify) "
        "(default: none)",
    )
    r.add_argument(
        "--robust-seed", type=int, default=0, metavar="S", help="seed of the variants (default: 0)"
    )
    p.set_defaults(func=run)


def _figure_names(cases) -> list[tuple[str, list, str]]:
    """(family, its cases, file stem) of each figure, in a fixed order."""
    from tiltcas.conditions.families import FAMILIES

    out = []
    for fam in dict.fromkeys(c.family for c in cases):
        num = FAMILIES[fam].figures[3] if fam in FAMILIES else None
        out.append((fam, num, f"fig{num}_admissible_{fam}" if num else f"atlas_{fam}"))
    return out


@flight_errors_exit_1
def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas atlas``."""
    from tiltcas.budget import grid_points_upper_bound
    from tiltcas.cli.explore import check_sweep_budget, sweep_config_from_args
    from tiltcas.conditions.families import REGION_22
    from tiltcas.errors import OutputError, ParameterError
    from tiltcas.outputs import prepare_dir
    from tiltcas.sweep.atlas import atlas, atlas_points, check_triangle
    from tiltcas.sweep.atlas_plots import atlas_figure, write_atlas_csv

    if args.robust is not None or args.spread:
        return run_robust(args)
    cases = cases_from_args(args)
    sweep_config_from_args(args)  # validates every option before any work
    if args.parquet and args.no_store:
        raise OutputError("--parquet exports the store's flights: it needs the store (drop --no-store)")
    # Work and outputs are checked before anything is computed or written.
    bound = grid_points_upper_bound(args.resolution, args.margin, REGION_22) * len(cases)
    what = f"atlas of {len(cases)} cases at {args.resolution:g} rad, margin {args.margin:g} rad"
    check_sweep_budget(args, what, bound)
    n_points = len(atlas_points(args.resolution, args.margin))
    check_sweep_budget(args, what, n_points * len(cases))
    if n_points < 2:
        raise ParameterError(
            "--resolution",
            args.resolution,
            f"a step giving a grid of 2 or more points (this gives {n_points})",
        )
    out = prepare_dir(args.out, force=args.force, option="--out", claim="tiltcas atlas")
    figures = [] if args.no_figures else _figure_names(cases)
    names = ["atlas.csv", "atlas.json"] + (["flights.parquet"] if args.parquet else [])
    names += [f"{stem}.{fmt}" for _, _, stem in figures for fmt in args.formats]
    for name in names:
        out.check_name(name)
    t0 = time.perf_counter()
    runner, close = open_sweep(args, "atlas")
    files = []
    try:
        grid = atlas(cases, runner, args.resolution, args.margin)
        if args.parquet and runner.store is not None:
            out.path.mkdir(parents=True, exist_ok=True)
            with out.writing("flights.parquet") as tmp:
                runner.store.export_parquet(tmp, runner.key)
            files.append(out.path / "flights.parquet")
    finally:
        close()
    seconds = time.perf_counter() - t0
    out.path.mkdir(parents=True, exist_ok=True)
    with out.writing("atlas.csv") as tmp:
        write_atlas_csv(tmp, grid)
    files.insert(0, out.path / "atlas.csv")
    for fam, num, stem in figures:
        part = [g for g in grid if g.case.family == fam]
        title = (
            f"{'Fig. ' + str(num) + ': ' if num else ''}admissible (alpha2, alpha4), {fam} - "
            f"{runner.config.label}"
        )
        written = atlas_figure(part, out.path / stem, title, formats=args.formats)
        for f in written:
            out.adopt(Path(f).name)
        files += written
    checks = [check_triangle(g) for g in grid]
    summary = {
        "config": runner.config.to_dict(),
        "config_key": runner.key,
        "resolution": args.resolution,
        "margin": args.margin,
        "simulations": runner.describe(),
        "seconds": seconds,
        "agree": sum(c.agrees for c in checks),
        "n_cases": len(checks),
        "n_paper_cases": sum(c.expected is not None for c in checks),
        "cases": [
            {
                "family": c.case.family,
                "alpha1": c.case.alpha1,
                "alpha3": c.case.alpha3,
                "label": c.case.label,
                "n_grid": len(g.points),
                "n_grid_stable": int(g.stable.sum()),
                "triangle_62": c.to_dict(),
            }
            for c, g in zip(checks, grid, strict=True)
        ],
        "files": [str(f) for f in files],
        **sweep_allocation_block(runner),
    }
    out.write_text("atlas.json", json.dumps(summary, indent=1))
    out.finish()
    if args.json:
        print_json(summary)
        return 0
    for c, g in zip(checks, grid, strict=True):
        paper = (
            "not a paper case"
            if c.expected is None
            else f"paper: {'contains' if c.expected else 'does not'}; "
            + ("agrees" if c.agrees else ("no grid point in it" if c.n_points == 0 else "DIFFERS"))
        )
        print(
            f"{c.case.label:<26} grid {int(g.stable.sum())}/{len(g.points)} stable; 6.2 triangle "
            f"{c.n_stable}/{c.n_points} ({paper})"
            + (f"; {', '.join(f'{k} x{v}' for k, v in list(c.causes.items())[:3])}" if c.causes else "")
        )
    s = runner.describe()
    print(
        f"{s['computed']} flights simulated, {s['from_store']} from the store, {seconds:.1f} s; "
        f"files in {out.path}",
        file=sys.stderr,
    )
    return 0


def _variants_from_file(args: argparse.Namespace, base):
    """``--spread from-file``: N variants drawn from the ``--vehicle`` file's uncertainty section.

    The draws are Gaussian with the file's correlations
    (:func:`tiltcas.identify.vehicle_file.variants_from_uncertainty`, seeded by
    ``--robust-seed``); the returned Spread (95 % half-widths) is what the summary reports.
    """
    from dataclasses import replace

    from tiltcas.errors import ParameterError
    from tiltcas.flight.vehicles import perturbed_vehicle
    from tiltcas.identify.vehicle_file import spread_from_uncertainty, variants_from_uncertainty

    if not getattr(args, "vehicle", None):
        raise ParameterError(
            "spread", "from-file", "--vehicle FILE with an uncertainty section (tiltcas identify)"
        )
    spread, _ = spread_from_uncertainty(args.vehicle)
    configs = []
    for i, errors in enumerate(variants_from_uncertainty(args.vehicle, args.robust, args.robust_seed)):
        try:
            perturbed_vehicle(base.vehicle, errors)
        except ParameterError as exc:
            raise ParameterError(
                "spread", "from-file", f"variants that can exist (variant {i}: {exc})"
            ) from None
        configs.append(base.with_spec(plant=replace(base.plant, errors=errors)))
    return spread, configs


def _judged_text(c: dict) -> str:
    """The judged fraction in words: ideal-stable, judged, robust among judged, no trim."""
    frac = "-" if c["fraction_judged"] is None else f"{100 * c['fraction_judged']:.1f} %"
    return (
        f"nominal: {c['ideal_stable']} stable, {c['judged']} of them with a trim on every variant, "
        f"{c['robust_judged']} of those stable on all ({frac}); {c['no_trim']} without a nominal trim"
    )


def run_robust(args: argparse.Namespace) -> int:
    """``tiltcas atlas --robust N --spread KEY=REL ...``: fraction of stable plant variants per gait."""
    from tiltcas.cli.explore import sweep_config_from_args
    from tiltcas.errors import ParameterError
    from tiltcas.flight.vehicles import Spread, parse_key_values
    from tiltcas.outputs import prepare_dir
    from tiltcas.sweep.atlas_plots import robust_figure
    from tiltcas.sweep.executors import Runner, make_executor
    from tiltcas.sweep.robust import judged_counts, robust_atlas, variant_configs
    from tiltcas.sweep.store import ResultStore

    if args.robust is None or not args.spread:
        raise ParameterError("robust", args.robust, "--robust N together with --spread KEY=REL ...")
    from tiltcas.cli.explore import check_sweep_budget
    from tiltcas.sweep.atlas import atlas_points

    base = sweep_config_from_args(args)
    cases = cases_from_args(args)
    n_points = len(atlas_points(args.resolution, args.margin))
    what = f"robust atlas of {len(cases)} cases, {args.robust} variants, at {args.resolution:g} rad"
    if args.spread == ["from-file"]:  # the vehicle file's identified uncertainty (tiltcas identify)
        spread, configs = _variants_from_file(args, base)
    else:
        spread = Spread(parse_key_values(args.spread, "spread"))
        configs = variant_configs(base, spread, args.robust, args.robust_seed)  # validated before any flight
    # The nominal configuration (the variants' centre, without the spread's draws) flies too.
    check_sweep_budget(args, what, n_points * len(cases) * (len(configs) + 1))
    # The outputs are checked before the first flight, as for the plain atlas.
    out_dir = prepare_dir(args.out, force=args.force, option="--out", claim="tiltcas atlas --robust")
    families = [] if args.no_figures else list(dict.fromkeys(c.family for c in cases))
    names = ["robust.csv", "robust.json"]
    names += [f"robust_{fam}.{fmt}" for fam in families for fmt in args.formats]
    for name in names:
        out_dir.check_name(name)
    out = Path(args.out)  # as given, in the summary and the messages
    t0 = time.perf_counter()
    store = None if args.no_store else ResultStore(args.store)
    executor = make_executor(args.executor, args.workers, args.dask_address, args.threads)
    runners: list[Runner] = []

    def evaluate_for(config):
        runner = Runner(config, executor, store, args.chunk, progress=not args.no_progress, desc="robust")
        runners.append(runner)
        return runner

    try:
        grid = robust_atlas(cases, evaluate_for, configs, args.resolution, args.margin, nominal=base)
    finally:
        for runner in runners:
            runner.close()
        executor.close()
        if store is not None:
            store.close()
    seconds = time.perf_counter() - t0
    files = []
    out_dir.path.mkdir(parents=True, exist_ok=True)
    with out_dir.writing("robust.csv") as tmp, tmp.open("w") as fh:
        # New columns go at the end, so readers of the first seven keep working.
        fh.write(
            "family,alpha1,alpha3,alpha2,alpha4,fraction_stable,top_cause,nominal_stable,trim_on_every_variant\n"
        )
        for g in grid:
            rows = zip(g.points, g.fraction, g.top_cause, g.nominal_stable, g.trim_every, strict=True)
            for (a2, a4), f, c, ns, te in rows:
                case = f"{g.case.family},{g.case.alpha1},{g.case.alpha3}"
                fh.write(f"{case},{a2},{a4},{f},{c or ''},{int(ns)},{int(te)}\n")
    files.append(out / "robust.csv")
    for fam in families:
        part = [g for g in grid if g.case.family == fam]
        title = f"robust atlas, {fam}: fraction of {args.robust} variants stable ({dict(spread.values)})"
        for f in robust_figure(part, out_dir.path / f"robust_{fam}", title, formats=args.formats):
            out_dir.adopt(Path(f).name)
            files.append(out / Path(f).name)
    computed = sum(r.computed for r in runners)
    reused = sum(r.reused for r in runners)
    summary = {
        "config": base.to_dict(),
        "robust": args.robust,
        "spread": dict(spread.values),
        "robust_seed": args.robust_seed,
        "variant_keys": [c.key() for c in configs],
        "nominal_key": base.key(),
        "resolution": args.resolution,
        "margin": args.margin,
        "seconds": seconds,
        "computed": computed,
        "from_store": reused,
        **judged_counts(grid),
        "cases": [g.to_dict() for g in grid],
        "files": [str(f) for f in files],
    }
    out_dir.write_text("robust.json", json.dumps(summary, indent=1))
    out_dir.finish()
    if args.json:
        print_json(summary)
        return 0
    for g in grid:
        print(
            f"{g.case.label:<26} {int((g.fraction == 1).sum())}/{len(g.points)} gaits stable on all "
            f"{g.n_variants} variants; mean fraction {g.fraction.mean():.3f}; {_judged_text(g.counts())}"
        )
    print(f"{'all cases':<26} {_judged_text(judged_counts(grid))}")
    print(
        f"{computed} flights simulated, {reused} from the store, {seconds:.1f} s; files in {out}",
        file=sys.stderr,
    )
    return 0
