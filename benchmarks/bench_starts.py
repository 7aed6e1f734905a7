"""Trim starts of a sweep: every gait's hover trim solved in one batch, against one gait at a time.

1. Starts: :func:`tiltcas.flight.starts.initial_states` (``"trim"``, the trims of all gaits
   in one batch) against :func:`tiltcas.flight.starts.initial_state` called gait by gait
   (the baseline, what a sweep did before), on the same random gaits; the states are
   checked to be the same bits.
2. A sweep from trim starts (:func:`tiltcas.sweep.explore.simulate_gaits`, the default
   configuration with ``start="trim"``, 20 s flights, most of them stable): as it runs,
   against the same sweep with its starts built gait by gait (``initial_states`` replaced
   by the one-at-a-time loop); the outcomes are checked to be equal.

Baseline and candidate are interleaved in one process; medians of the per-pair ratios.
Run: ``python benchmarks/bench_starts.py [--repeat 5] [--gaits 3000] [--flights 256]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from dataclasses import replace

import numpy as np

from tiltcas.flight import starts
from tiltcas.model.params import GAIT_1, Vehicle
from tiltcas.sweep.explore import SweepConfig, simulate_gaits


def one_by_one(kind, gaits, vehicle=Vehicle()):
    """The baseline: initial_state gait by gait, each error kept as initial_states keeps it."""
    out = []
    for g in gaits:
        try:
            out.append(starts.initial_state(kind, g, vehicle))
        except Exception as exc:  # noqa: BLE001 - as initial_states
            out.append(exc)
    return out


def cpu(fn):
    c = time.process_time()
    out = fn()
    return time.process_time() - c, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--gaits", type=int, default=3000)
    ap.add_argument("--flights", type=int, default=256)
    a = ap.parse_args()
    rng = np.random.default_rng(1)
    gaits = [tuple(g) for g in rng.uniform(-1.5, 1.5, (a.gaits, 4))]
    base, cand = [], []
    for _ in range(a.repeat):
        tb, sb = cpu(lambda: one_by_one("trim", gaits))
        tc, sc = cpu(lambda: starts.initial_states("trim", gaits))
        base.append(tb)
        cand.append(tc)
    same = all(
        (isinstance(x, np.ndarray) and x.tobytes() == y.tobytes()) or (str(x) == str(y))
        for x, y in zip(sb, sc, strict=True)
    )
    ratio = statistics.median(b / c for b, c in zip(base, cand, strict=True))
    print(
        f"trim starts of {a.gaits} gaits: one by one {statistics.median(base) * 1e3:.0f} ms, "
        f"batched {statistics.median(cand) * 1e3:.0f} ms of CPU: {ratio:.1f}x; same states and errors: {same}"
    )

    cfg = replace(SweepConfig(), start="trim")
    sweep = [tuple(g) for g in np.array(GAIT_1) + rng.uniform(-0.6, 0.6, (a.flights, 4))]
    batched = starts.initial_states
    simulate_gaits(sweep, cfg)  # build and load the chunk

    def old():
        starts.initial_states = one_by_one
        try:
            return simulate_gaits(sweep, cfg)
        finally:
            starts.initial_states = batched

    base, cand = [], []
    for _ in range(a.repeat):
        tb, ob = cpu(old)
        tc, oc = cpu(lambda: simulate_gaits(sweep, cfg))
        base.append(tb)
        cand.append(tc)
    ratio = statistics.median(b / c for b, c in zip(base, cand, strict=True))
    n_stable = sum(o.stable for o in oc)
    print(
        f"sweep of {a.flights} gaits from trim starts ({n_stable} stable): starts one by one "
        f"{statistics.median(base) / a.flights * 1e3:.3f} ms, batched "
        f"{statistics.median(cand) / a.flights * 1e3:.3f} ms of CPU per flight: {ratio:.2f}x; "
        f"same outcomes: {repr(ob) == repr(oc)}"
    )
    print(f"load average (1, 5, 15 min): {', '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
