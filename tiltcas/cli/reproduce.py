"""``tiltcas reproduce``: every figure and claim of the paper, and the report."""

from __future__ import annotations

import argparse
import importlib
import inspect
import sys
import time
from pathlib import Path

__all__ = ["register", "DESCRIPTION"]

#: The description of ``tiltcas reproduce --help``.
DESCRIPTION = """\
Reproduce Shen & Tsuchiya's paper: run every stage (derivation, conditions, flight
histories, admissible gaits, over-actuated comparison) with the paper's idealised model
and embedded defaults, on all cores, without network access, and write into DIR:

  figNN_*.png/.pdf   every figure of the paper (Figs. 2-27), numbered as in the paper
  data/              the data behind each figure (CSV, NPZ, JSON)
  claims.json        every claim of the paper beside our numbers, with its verdict
  report.md/.html    headline table (claim, verdict, one-line reason), each claim in
                     detail, one section per stage with its figures; the HTML report is
                     self-contained and offline (MathML formulas)
  store/             the results store of the sweeps (a rerun reuses finished flights)

The report is rewritten after every stage, so an interrupted run keeps what it
finished. A full run takes a few minutes on 2 cores; --quick runs the same stages at
reduced resolution (CI runs it). See docs/reproduction.md."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``reproduce`` command."""
    from tiltcas.experiments import STAGES

    p = sub.add_parser(
        "reproduce",
        help="reproduce the paper's figures and claims and write report.md/report.html",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--out", default="out/reproduce", metavar="DIR", help="output directory (default: out/reproduce)"
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="reduced resolution: coarser grids and shorter comparison flights, for CI (default: off, "
        "the paper's resolution)",
    )
    p.add_argument(
        "--only",
        nargs="+",
        choices=STAGES,
        metavar="STAGE",
        help="run only these stages: " + ", ".join(STAGES) + " (default: all, in this order)",
    )
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bars on stderr (default: shown)",
    )
    p.set_defaults(func=run)


def _run_stage(name: str, out: Path, quick: bool, progress: bool):
    """Call a stage's ``run``, passing ``progress`` to the stages that take it."""
    module = importlib.import_module(f"tiltcas.experiments.{name}")
    kwargs = {"out": out, "quick": quick}
    if "progress" in inspect.signature(module.run).parameters:
        kwargs["progress"] = progress
    return module.run(**kwargs)


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas reproduce``."""
    from tqdm import tqdm

    from tiltcas.claims import count_verdicts
    from tiltcas.experiments import STAGES
    from tiltcas.report import write_report

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stages = args.only or list(STAGES)
    progress = not getattr(args, "no_progress", False)
    t0 = time.perf_counter()
    results = []
    bar = tqdm(stages, desc="reproduce", unit="stage", file=sys.stderr, disable=not progress)
    for name in bar:
        bar.set_postfix_str(name)
        results.append(_run_stage(name, out, args.quick, progress))
        # Rewrite the report after each stage: an interrupted run keeps what it finished.
        write_report(out, results, time.perf_counter() - t0)
    total = time.perf_counter() - t0
    paths = write_report(out, results, total)
    counts = count_verdicts(c for r in results for c in r.claims)
    n_fig = sum(len(r.figures) for r in results)
    print(
        f"wrote {n_fig} figure files, {counts['claims']} claims ({counts['reproduced']} reproduced, "
        f"{counts['differs']} differ), report: {paths[0]} and {paths[1]}"
    )
    print(f"total time: {total:.1f} s")
    return 0
