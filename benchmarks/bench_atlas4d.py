"""The 4-D gait atlas: a timed sample of the 0.1 rad grid over [-1.5, 1.5]^4, projected; Dask scaling.

Three measurements in one run:

1. the full grid (923,521 gaits, 961 tiles) is too long for a benchmark, so a spread
   sample of its tiles (every k-th tile of the grid, the same cells the full run
   computes; default 8 tiles = 7,688 gaits) is run with the ``processes`` executor on
   all cores: flights per second, projected to the full grid (wall time on this
   machine), with the peak resident memory of the parent and of its workers;
2. the same sample on a Dask ``LocalCluster`` of 1 and then 2 worker processes: the
   speed-up, and flights per core-second;
3. the wall time of the full grid on a 64-core cluster, projected from (2) by
   flights per core-second (perfect scaling beyond 2 cores is an assumption, stated).

Run: ``python benchmarks/bench_atlas4d.py [--tiles 8] [--skip-dask]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

from tiltcas.sweep.atlas4d import Grid4D, run_atlas4d
from tiltcas.sweep.explore import SweepConfig


def sample(grid: Grid4D, n: int) -> list[tuple[int, int]]:
    tiles = grid.tiles()
    step = max(1, len(tiles) // n)
    return tiles[step // 2 :: step][:n]


def timed_run(tiles, grid, config, executor, workers=None, address=None):
    d = Path(tempfile.mkdtemp(prefix="bench-atlas4d-"))
    try:
        t0 = time.perf_counter()
        res = run_atlas4d(d / "a", grid, config, executor, workers, address, progress=False, tiles=tiles)
        return time.perf_counter() - t0, res
    finally:
        shutil.rmtree(d, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiles", type=int, default=8, help="tiles of the sample (961 in the grid)")
    ap.add_argument("--skip-dask", action="store_true")
    args = ap.parse_args()
    grid = Grid4D(0.1, (-1.5, 1.5) * 4)
    config = SweepConfig(batch=64)
    tiles = sample(grid, args.tiles)
    n = len(tiles) * grid.shape[2] * grid.shape[3]
    cores = len(os.sched_getaffinity(0))
    print(f"grid {grid.shape} = {grid.size} gaits; sample {len(tiles)} tiles = {n} gaits; {cores} cores")
    # Warm the compiled libraries (one build per formulation, shared cache) with a whole tile:
    # a tile's batch takes the vectorised chunk, whose first build is a minute of compiler
    # time that must not be timed as flights (a smaller warm-up builds only the scalar one).
    timed_run(tiles[:1], grid, config, "serial")

    ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall, res = timed_run(tiles, grid, config, "processes", cores)
    ch1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # the pool has exited: its CPU time is here
    cpu_children = (ch1.ru_utime + ch1.ru_stime) - (ch0.ru_utime + ch0.ru_stime)
    fps = res.flights / wall
    peak_parent = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    peak_child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    stable = res.n_stable / max(1, res.flights)
    full = grid.size / fps
    print(
        f"processes x{cores}: {res.flights} flights in {wall:.1f} s = {fps:.0f} flights/s "
        f"({stable:.1%} stable); projected full grid {full / 60:.1f} min on this machine "
        f"(target <= 30 min: {'met' if full <= 1800 else 'NOT met'})"
    )
    per_cpu = res.flights / cpu_children
    full_cpu = grid.size / per_cpu / cores
    print(
        f"workers' CPU {cpu_children:.1f} s = {cpu_children / res.flights * 1e3:.2f} ms per flight "
        f"({per_cpu:.0f} flights per CPU-second); full grid from CPU time on {cores} idle cores: "
        f"{full_cpu / 60:.1f} min (target <= 30 min: {'met' if full_cpu <= 1800 else 'NOT met'})"
    )
    print(
        f"peak RSS: parent {peak_parent:.0f} MiB, largest worker {peak_child:.0f} MiB "
        f"(target < 2 GiB total: {'met' if peak_parent + cores * peak_child < 2048 else 'NOT met'})"
    )
    if args.skip_dask:
        return
    from dask.distributed import Client, LocalCluster

    walls, cpus = {}, {}
    for w in (1, 2):
        with (
            LocalCluster(
                n_workers=w, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
            ) as cluster,
            Client(cluster.scheduler_address) as client,
        ):
            timed_run(tiles[:1], grid, config, "dask", address=cluster.scheduler_address)  # warm workers
            c0 = sum(client.run(time.process_time).values())
            walls[w], r = timed_run(tiles, grid, config, "dask", address=cluster.scheduler_address)
            cpus[w] = sum(client.run(time.process_time).values()) - c0
        print(
            f"dask LocalCluster {w} worker(s): wall {walls[w]:.1f} s, workers' CPU {cpus[w]:.1f} s; "
            f"{r.flights / walls[w] / w:.0f} flights per core-second (wall), "
            f"{r.flights / cpus[w]:.0f} per CPU-second"
        )
    speedup = walls[1] / walls[2]
    per_core = n / walls[2] / 2
    per_cpu = n / cpus[2]
    print(
        f"dask 1 -> 2 workers: {speedup:.2f}x wall "
        f"(target >= 1.8x: {'met' if speedup >= 1.8 else 'NOT met'}); "
        f"{per_core:.0f} flights per core-second (wall), {per_cpu:.0f} per worker CPU-second; projected "
        f"full grid on 64 cores (perfect scaling assumed): {grid.size / per_core / 64 / 60:.1f} min from "
        f"wall, {grid.size / per_cpu / 64 / 60:.1f} min from CPU time"
    )


if __name__ == "__main__":
    main()
