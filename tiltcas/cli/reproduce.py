"""``tiltcas reproduce``: every figure and claim of the paper, and the report."""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``reproduce`` command."""
    from tiltcas.experiments import STAGES

    p = sub.add_parser(
        "reproduce",
        help="reproduce the paper's figures and claims and write report.md/report.html",
    )
    p.add_argument(
        "--out", default="out/reproduce", metavar="DIR", help="output directory (default: out/reproduce)"
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="reduced resolution, for CI (default: off, the paper's resolution)",
    )
    p.add_argument(
        "--only",
        nargs="+",
        choices=STAGES,
        metavar="STAGE",
        help="run only these stages: " + ", ".join(STAGES) + " (default: all)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas reproduce``."""
    from tqdm import tqdm

    from tiltcas.experiments import STAGES
    from tiltcas.report import write_report

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stages = args.only or list(STAGES)
    t0 = time.perf_counter()
    results = []
    bar = tqdm(stages, desc="reproduce", unit="stage", file=sys.stderr)
    for name in bar:
        bar.set_postfix_str(name)
        module = importlib.import_module(f"tiltcas.experiments.{name}")
        results.append(module.run(out=out, quick=args.quick))
        # Rewrite the report after each stage: an interrupted run keeps what it finished.
        write_report(out, results, time.perf_counter() - t0)
    total = time.perf_counter() - t0
    paths = write_report(out, results, total)
    n_claims = sum(len(r.claims) for r in results)
    n_fig = sum(len(r.figures) for r in results)
    print(f"wrote {n_fig} figure files, {n_claims} claims, report: {paths[0]} and {paths[1]}")
    print(f"total time: {total:.1f} s")
    return 0
