"""Benchmark: derivation and exact expansion of Conditions (17)/(19), certified region checks.

Prints medians of repeated runs:

* cold start in a fresh interpreter: import, derive det(M18) with CasADi, expand
  Conditions (17) and (19) (the import of casadi/numpy alone is timed separately and
  subtracted for the "derivation + expansion" figure);
* the same in-process with every cache cleared;
* the certified check of region (22) for all 20 cases of Section 5.1, and the 20
  certified gait-switching paths (1, 1) -> (-1, -1).

Targets (issue 3): expansion under 2 s, 20 region checks under 10 s on 2 cores.
Usage: ``python benchmarks/bench_conditions.py [--repeat N]``.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

COLD = (
    "import time; t0 = time.perf_counter(); import casadi, numpy, scipy; t1 = time.perf_counter();"
    "from tiltcas.conditions.derived import condition_17, condition_19;"
    "condition_17(); condition_19(); t2 = time.perf_counter(); print(t1 - t0, t2 - t1)"
)


def cold(repeat: int) -> tuple[float, float]:
    imp, work = [], []
    for _ in range(repeat):
        out = subprocess.run([sys.executable, "-c", COLD], capture_output=True, text=True, check=True)
        a, b = map(float, out.stdout.split())
        imp.append(a)
        work.append(b)
    return statistics.median(imp), statistics.median(work)


def warm_derivation(repeat: int) -> float:
    from tiltcas.conditions import derived as C
    from tiltcas.model.dynamics import build_model
    from tiltcas.model.feedback import build_feedback

    times = []
    for _ in range(repeat):
        for f in (C.build_conditions, C.condition_17, C.condition_19, build_feedback, build_model):
            f.cache_clear()
        t = time.perf_counter()
        C.condition_17()
        C.condition_19()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def regions(repeat: int) -> tuple[float, float, int]:
    from tiltcas.conditions.families import REGION_22, all_cases
    from tiltcas.conditions.regions import case_slice_of, certify_polygon
    from tiltcas.conditions.switching import switching_path

    cases = all_cases()
    t_reg, t_path = [], []
    for _ in range(repeat):
        t = time.perf_counter()
        free = sum(certify_polygon(case_slice_of(c), REGION_22).verdict == "free" for c in cases)
        t_reg.append(time.perf_counter() - t)
        t = time.perf_counter()
        for c in cases:
            switching_path(c.gait(1, 1), c.gait(-1, -1))
        t_path.append(time.perf_counter() - t)
    return statistics.median(t_reg), statistics.median(t_path), free


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=5)
    args = p.parse_args()
    imp, work = cold(args.repeat)
    print(
        f"cold start (fresh interpreter, median of {args.repeat}): import casadi/numpy/scipy {imp:.3f} s; "
        f"tiltcas import + derivation + expansion of (17) and (19) {work:.3f} s (target < 2 s: "
        f"{'met' if work < 2 else 'MISSED'})"
    )
    warm = warm_derivation(args.repeat)
    print(f"in-process, caches cleared: derivation + expansion {warm:.3f} s")
    t_reg, t_path, free = regions(args.repeat)
    print(
        f"certified region (22) check, 20 cases: {t_reg:.3f} s ({free}/20 free; target < 10 s: "
        f"{'met' if t_reg < 10 else 'MISSED'}, ratio to target {t_reg / 10:.4f})"
    )
    print(f"certified switching paths (1,1) -> (-1,-1), 20 cases: {t_path:.3f} s")


if __name__ == "__main__":
    main()
