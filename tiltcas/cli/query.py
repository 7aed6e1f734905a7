"""``tiltcas query``: admissible gaits of a 4-D atlas, margins, trim speeds, neighbours, figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from tiltcas.cli.common import finite_float, positive_int, print_json

__all__ = ["register"]

_G = ("A1", "A2", "A3", "A4")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``query`` command."""
    p = sub.add_parser(
        "query",
        help="admissible gaits of a 4-D atlas (margins, trim speeds, neighbour causes), slices",
        description="Read an atlas directory of 'tiltcas atlas4d' and list its admissible gaits "
        "(stable flight, hover trim not singular) with their margin (distance to the nearest "
        "unstable or singular cell, rad), hover trim propeller speeds and the verdicts of their "
        "neighbours. Optionally draw a 2-D slice through a point or a projection.",
    )
    p.add_argument("directory", metavar="DIR", help="atlas directory")
    p.add_argument(
        "--contains",
        nargs=4,
        type=finite_float,
        metavar=_G,
        help="report the cell of this gait (default: none)",
    )
    p.add_argument(
        "--min-margin", type=finite_float, metavar="M", help="only gaits of margin >= M rad (default: all)"
    )
    p.add_argument(
        "--near",
        nargs=4,
        type=finite_float,
        metavar=_G,
        help="sort by distance to this gait (default: by margin)",
    )
    p.add_argument("--limit", type=int, default=20, metavar="N", help="gaits listed (default: 20)")
    f = p.add_argument_group("figures")
    f.add_argument(
        "--slice",
        nargs=4,
        type=finite_float,
        metavar=_G,
        help="draw the 2-D slice through this gait (default: no slice)",
    )
    f.add_argument(
        "--projection",
        action="store_true",
        help="draw the fraction of admissible gaits over the other axes (default: off)",
    )
    f.add_argument(
        "--axes",
        nargs=2,
        type=positive_int,
        default=[2, 4],
        metavar=("I", "J"),
        help="the two angles of the figure, 1-4 (default: 2 4)",
    )
    f.add_argument(
        "--figure", metavar="PATH", help="figure file (default: DIR/slice.png or DIR/projection.png)"
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON (default: text)")
    p.set_defaults(func=run)


def _figure_targets(args: argparse.Namespace) -> dict:
    """The figures to write, each checked by :func:`tiltcas.outputs.check_file` (exit 2 if not)."""
    from tiltcas.errors import ParameterError
    from tiltcas.outputs import check_file

    paths = {}
    if args.slice is not None:
        paths["slice"] = Path(args.figure or Path(args.directory) / "slice.png")
    if args.projection:
        path = Path(args.figure or Path(args.directory) / "projection.png")
        if args.slice is not None and args.figure:
            path = path.with_name(path.stem + "_projection" + path.suffix)
        paths["projection"] = path
    for path in paths.values():
        if path.suffix.lower() not in (".png", ".pdf", ".svg"):
            raise ParameterError("--figure", str(path), "a file ending in .png, .pdf or .svg")
    return {kind: check_file(path, option="--figure") for kind, path in paths.items()}


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas query``."""
    from tiltcas.sweep.atlas4d_plots import projection_figure, slice_figure
    from tiltcas.sweep.query import query

    targets = _figure_targets(args)  # before any work: a figure never replaces a file of yours
    res = query(args.directory, args.contains, args.min_margin, args.near, args.limit)
    out = res.to_dict()
    files = []
    for kind, (folder, name) in targets.items():
        with folder.writing(name) as tmp:
            if kind == "slice":
                slice_figure(args.directory, args.slice, tuple(args.axes), tmp)
            else:
                projection_figure(args.directory, tuple(args.axes), tmp)
        folder.finish()
        files.append(str(folder.path / name))
    out["files"] = files
    if args.json:
        print_json(out)
        return 0
    print(
        f"{res.n_admissible} admissible of {res.n_known} computed cells ({res.n_cells} in the grid"
        f"{'' if res.complete else ', incomplete'}); {res.n_matching} match"
    )
    if res.contains is not None:
        c = res.contains
        print(
            f"cell {c['alpha']}: {c['verdict']}, margin {c['margin']:.3g} rad; neighbours {c['neighbours']}"
        )
    for g in res.gaits:
        print(
            f"  {g['alpha']}  margin {g['margin']:.3g} rad ({g['margin_bound']})  trim varpi "
            f"{[round(v, 1) for v in g['trim_varpi']]}  neighbours {g['neighbours']}"
        )
    for f_ in files:
        print(f"figure: {f_}")
    return 0
