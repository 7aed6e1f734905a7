"""``tiltcas reproduce``: every figure and claim of the paper, and the report."""

from __future__ import annotations

import argparse
import importlib
import inspect
import sys
import time
from pathlib import Path

from tiltcas.figures import figures_in_background, wait_for_figures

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
  .tiltcas-manifest.json  the files tiltcas wrote there: DIR must be new, empty or
                     tiltcas's; --force adds to another folder, and nothing of yours is
                     ever replaced or deleted (docs/cli.md, "Outputs")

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
        "--force",
        action="store_true",
        help="write into a non-empty folder tiltcas did not write, or replace report files you "
        "changed (new files only in a foreign folder; nothing of yours is replaced or deleted) "
        "(default: off)",
    )
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bars on stderr (default: shown)",
    )
    p.set_defaults(func=run)


#: Results stores the stages keep in ``DIR/store`` (reused by a rerun, changed in place).
STORE_DIR = "store"
#: Files :func:`tiltcas.report.write_report` writes after every stage.
REPORT_FILES = ("report.md", "report.html", "claims.json")


def _prepare_out(args: argparse.Namespace):
    """Check ``--out`` before any work (:mod:`tiltcas.outputs`); return it and the foreign store files.

    The folder must be absent, empty or tiltcas's (its manifest), else ``--force``; files of
    an earlier run that the user changed since need ``--force``; ``DIR/store`` must be a
    folder whose files not written by tiltcas are results stores or are left alone.
    """
    from tiltcas.errors import OutputError
    from tiltcas.outputs import prepare_dir

    out = prepare_dir(args.out, force=args.force, option="--out")
    for name in REPORT_FILES:
        out.check_name(name)
    changed = out.changed_files()
    if changed and not args.force:
        raise OutputError(
            f"{out.path / changed[0]} was changed since tiltcas wrote it"
            + (f" (and {len(changed) - 1} more)" if len(changed) > 1 else "")
            + "; use --force to replace it or choose another --out"
        )
    store = out.path / STORE_DIR
    if store.exists() and not store.is_dir():
        raise OutputError(f"{store} is a file; reproduce keeps its results stores in that folder")
    foreign = set()
    if store.is_dir():
        foreign = {f.name for f in store.iterdir() if not out.owns(f"{STORE_DIR}/{f.name}")}
    return out, foreign


def _record_stores(out, foreign: set[str]) -> None:
    """Enter the stores the stages created in ``DIR/store`` in the manifest (never the user's files)."""
    store = out.path / STORE_DIR
    if store.is_dir():
        for f in store.iterdir():
            if f.name not in foreign and f.is_file() and not f.is_symlink():
                out.record(f"{STORE_DIR}/{f.name}")


def _run_stage(name: str, out: Path, quick: bool, progress: bool):
    """Call a stage's ``run``, passing ``progress`` to the stages that take it."""
    module = importlib.import_module(f"tiltcas.experiments.{name}")
    kwargs = {"out": out, "quick": quick}
    if "progress" in inspect.signature(module.run).parameters:
        kwargs["progress"] = progress
    result = module.run(**kwargs)
    # The stage's figures are written by worker processes (figures_in_background) while it
    # goes on; the report embeds them, so wait here, and count the wait as the stage's time.
    t0 = time.perf_counter()
    wait_for_figures()
    result.seconds += time.perf_counter() - t0
    return result


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas reproduce``."""
    from tqdm import tqdm

    from tiltcas.experiments import STAGES
    from tiltcas.report import write_report
    from tiltcas.report.claims import count_verdicts

    out, foreign = _prepare_out(args)  # before any work: exit 2 if --out may not be written
    stages = args.only or list(STAGES)
    progress = not getattr(args, "no_progress", False)
    t0 = time.perf_counter()
    results = []
    refused: list[str] = []
    # The stages write into a private staging folder inside DIR, and their files are then
    # moved into DIR one by one (never over a file tiltcas did not write); the stores stay
    # in DIR/store (linked into the staging folder), so a rerun reuses their flights.
    store_dir = out.path / STORE_DIR
    new_store_dir = not store_dir.exists()
    # The manifest first, before anything else is written: a run interrupted (or killed) in its
    # first stage leaves a folder that the next run recognises as its own and resumes in.
    out.finish()
    with out.staging() as staging:
        store_dir.mkdir(exist_ok=True)
        (staging / STORE_DIR).symlink_to(out.path / STORE_DIR, target_is_directory=True)
        bar = tqdm(stages, desc="reproduce", unit="stage", file=sys.stderr, disable=not progress)
        try:
            with figures_in_background():
                for name in bar:
                    bar.set_postfix_str(name)
                    results.append(_run_stage(name, staging, args.quick, progress))
                    # Rewrite the report after each stage: an interrupted run keeps what it finished.
                    write_report(staging, results, time.perf_counter() - t0)
                    refused += out.publish(staging, skip=(STORE_DIR,))
                    _record_stores(out, foreign)
                    out.finish()
        finally:  # interrupted in a stage: its stores are tiltcas's too (the resume reuses them)
            _record_stores(out, foreign)
            out.finish()
        total = time.perf_counter() - t0
        write_report(staging, results, total)
        refused += out.publish(staging, skip=(STORE_DIR,))
        out.finish()
    if new_store_dir and not any(store_dir.iterdir()):
        store_dir.rmdir()  # made by this run for stages that kept no store
    paths = [out.path / name for name in REPORT_FILES]
    counts = count_verdicts(c for r in results for c in r.claims)
    n_fig = sum(len(r.figures) for r in results)
    print(
        f"wrote {n_fig} figure files, {counts['claims']} claims ({counts['reproduced']} reproduced, "
        f"{counts['differs']} differ), report: {paths[0]} and {paths[1]}"
    )
    print(f"total time: {total:.1f} s (" + ", ".join(f"{r.name} {r.seconds:.0f} s" for r in results) + ")")
    refused = sorted(set(refused))
    if refused:
        print(
            f"tiltcas reproduce: error: {len(refused)} files not written, to keep files that tiltcas "
            f"did not write (or that you changed; --force replaces those): {', '.join(refused[:5])}"
            + (" ..." if len(refused) > 5 else ""),
            file=sys.stderr,
        )
        return 1
    return 0
