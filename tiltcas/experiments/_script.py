"""Command-line entry shared by the scripts in the repository's ``experiments/`` folder."""

from __future__ import annotations

import argparse
import importlib


def main(stage: str, argv: list[str] | None = None) -> None:
    """Run one reproduction stage from the command line.

    Parameters
    ----------
    stage : str
        Module name in :mod:`tiltcas.experiments`.
    argv : list of str, optional
        Arguments (default: ``sys.argv[1:]``): ``--out DIR`` and ``--quick``.
    """
    parser = argparse.ArgumentParser(description=f"tiltcas reproduction stage {stage!r}")
    parser.add_argument("--out", default=f"out/{stage}", help="output directory")
    parser.add_argument("--quick", action="store_true", help="reduced resolution")
    args = parser.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")  # a script that only writes files chooses its backend itself
    module = importlib.import_module(f"tiltcas.experiments.{stage}")
    result = module.run(out=args.out, quick=args.quick)
    for c in result.claims:
        print(f"[{c.verdict}] {c.source}: {c.claim} -> {c.ours}")
    print(f"{len(result.figures)} figure files in {args.out} ({result.seconds:.1f} s)")
