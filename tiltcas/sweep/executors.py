"""Executors of the sweeps: serial, local processes or a Dask cluster, and the runner.

The science (:mod:`tiltcas.sweep.explore`) asks for the outcomes of a list of gaits; a
:class:`Runner` answers from the results store (:mod:`tiltcas.sweep.store`) what it can and
sends the rest, in chunks, to an executor:

* ``serial``: in this process (optionally with the simulator's CasADi ``map`` threads);
* ``processes``: a pool of local worker processes (default: all cores), one thread each;
* ``dask``: a ``dask.distributed`` client, connected to the scheduler at a given address
  or to a ``LocalCluster`` started for the run: the path for sweeps too big for one
  machine (see ``docs/sweeps.md``).

Every chunk is simulated by :func:`tiltcas.sweep.explore.simulate_gaits`, and each flight is
independent of the others and of the batching, so the three executors give identical
outcomes. The runner writes each chunk to the store as soon as it is back, and keeps a
tqdm progress bar. A flight whose simulation raised (cause ``simulation_error``, see
:data:`tiltcas.sweep.explore.TRANSIENT_CAUSES`) is an error, not a verdict: it is neither stored
nor remembered, so the next call or run simulates it again, and once every flight of the
call has been tried (and every verdict stored) the runner raises
:class:`tiltcas.sweep.explore.FlightError` with their count and the first message.
"""

from __future__ import annotations

import functools
import math
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool

from tiltcas.errors import ParameterError, TiltcasError
from tiltcas.processes import ignoring_sigint, process_pool
from tiltcas.sweep.explore import Outcome, SweepConfig, check_outcomes, gait_key, is_transient, simulate_gaits
from tiltcas.sweep.store import ResultStore

__all__ = [
    "EXECUTORS",
    "SerialExecutor",
    "ProcessExecutor",
    "DaskExecutor",
    "make_executor",
    "connect_dask",
    "close_dask",
    "Runner",
    "simulate_chunk",
]

#: Names accepted by :func:`make_executor` (and ``--executor``).
EXECUTORS: tuple[str, ...] = ("serial", "processes", "dask")

Chunk = list[tuple[float, float, float, float]]


@functools.lru_cache(maxsize=1 << 17)
def _float_gait_key(gait: tuple[float, float, float, float]) -> str:
    return gait_key(gait)


def _key(gait: Sequence[float]) -> str:
    """:func:`~tiltcas.sweep.explore.gait_key`, remembered for gaits of four plain floats.

    A robust atlas asks every variant's runner for the same 26,741 gaits: their keys are
    made once. Anything else (a list, NumPy numbers, a bool, a bad value) is keyed, and
    checked, afresh each time.
    """
    if type(gait) is tuple and len(gait) == 4 and all(type(a) is float for a in gait):
        return _float_gait_key(gait)
    return gait_key(gait)


def simulate_chunk(gaits: Chunk, config: SweepConfig) -> list[Outcome]:
    """The task every executor runs: one chunk of gaits, one thread (module level: picklable)."""
    return simulate_gaits(gaits, config, threads=1)


#: Seconds to wait for an external Dask scheduler before the run fails with a clear error.
DASK_TIMEOUT = 30.0


def connect_dask(address: str | None, workers: int | None, timeout: float = DASK_TIMEOUT):
    """A ``dask.distributed`` client of the scheduler at ``address``, or of a new LocalCluster.

    Shared by :class:`DaskExecutor` and the 4-D atlas (:mod:`tiltcas.sweep.atlas4d`).

    Parameters
    ----------
    address : str, optional
        Scheduler address (e.g. ``tcp://10.0.0.1:8786``). Without one a ``LocalCluster`` of
        ``workers`` single-threaded worker processes is started (closed with the client).
    workers : int, optional
        Workers of the local cluster (default: all cores).
    timeout : float
        Seconds to wait for the scheduler.

    Returns
    -------
    tuple
        ``(client, cluster)``; ``cluster`` is None for an external scheduler (never stopped).

    Raises
    ------
    TiltcasError
        If ``dask.distributed`` is not installed or the scheduler cannot be reached.
    """
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise TiltcasError(
            "the dask executor needs dask.distributed: pip install 'tiltcas[sweeps]'"
        ) from None
    cluster = scratch = None
    try:
        if address:
            return Client(address, timeout=f"{timeout:g}s"), None
        # The cluster's scratch folder (worker folders and their lock files) is tiltcas's own,
        # removed by close_dask; its worker processes ignore the terminal's Ctrl-C (which
        # reaches the whole process group): this process closes them in order instead.
        import dask

        scratch = tempfile.mkdtemp(prefix="tiltcas-dask-")
        with ignoring_sigint(), dask.config.set({"temporary-directory": scratch}):
            cluster = LocalCluster(
                n_workers=int(workers or os.cpu_count() or 1),
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=40,
                local_directory=scratch,
            )
        cluster.tiltcas_scratch = scratch
        return Client(cluster), cluster
    except Exception as exc:  # noqa: BLE001 - dask raises OSError, ValueError, TimeoutError...
        if cluster is not None:
            cluster.close()
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise TiltcasError(
            f"cannot connect to the Dask scheduler {address!r} within {timeout:g} s: {first}"
        ) from None


def close_dask(client, cluster) -> None:
    """Close a client of :func:`connect_dask`, and the LocalCluster it started with its scratch folder.

    An external cluster (``cluster`` None) is never stopped. Closing after Ctrl-C is quiet:
    the workers ignored it, and the nanny's log of workers leaving is silenced for the close.
    """
    import logging

    quiet = [logging.getLogger(n) for n in ("distributed.nanny", "distributed.worker", "distributed.core")]
    levels = [lg.level for lg in quiet]
    for lg in quiet:
        lg.setLevel(logging.CRITICAL)
    try:
        client.close()
        if cluster is not None:
            cluster.close()
    finally:
        for lg, level in zip(quiet, levels, strict=True):
            lg.setLevel(level)
        scratch = getattr(cluster, "tiltcas_scratch", None)
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)


class SerialExecutor:
    """Simulate the chunks one after the other in this process.

    Parameters
    ----------
    threads : int
        Threads of the simulator's CasADi ``map`` over a batch (1: fully serial).
    """

    name = "serial"

    def __init__(self, threads: int = 1) -> None:
        if threads < 1:
            raise ParameterError("threads", threads, "an integer >= 1")
        self.threads = int(threads)
        self.workers = 1

    def run(self, chunks: Sequence[Chunk], config: SweepConfig) -> Iterator[tuple[int, list[Outcome]]]:
        """Yield ``(chunk index, outcomes)`` for each chunk."""
        for i, c in enumerate(chunks):
            yield i, simulate_gaits(c, config, threads=self.threads)

    def close(self) -> None:
        """Nothing to release."""

    def describe(self) -> dict:
        """JSON-ready description."""
        return {"executor": self.name, "workers": 1, "threads": self.threads}


class ProcessExecutor:
    """A pool of local worker processes (started with ``spawn``: no CasADi state is forked).

    Parameters
    ----------
    workers : int, optional
        Number of processes (default: all cores).
    """

    name = "processes"

    def __init__(self, workers: int | None = None) -> None:
        n = workers or os.cpu_count() or 1
        if n < 1:
            raise ParameterError("workers", workers, "an integer >= 1")
        self.workers = int(n)
        self._pool = self._new_pool()

    def run(self, chunks: Sequence[Chunk], config: SweepConfig) -> Iterator[tuple[int, list[Outcome]]]:
        """Yield ``(chunk index, outcomes)`` as chunks complete.

        A chunk whose worker failed (e.g. the process died) is simulated again here.
        """
        futures = self._submit(chunks, config)
        try:
            for f in as_completed(futures):
                i = futures[f]
                try:
                    yield i, f.result()
                except Exception:  # noqa: BLE001 - lost worker: compute the chunk here
                    yield i, simulate_chunk(chunks[i], config)
        finally:
            for f in futures:
                f.cancel()

    def _submit(self, chunks: Sequence[Chunk], config: SweepConfig) -> dict[Future, int]:
        for _ in range(2):
            try:
                return {self._pool.submit(simulate_chunk, c, config): i for i, c in enumerate(chunks)}
            except BrokenProcessPool:
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = self._new_pool()
        raise TiltcasError(
            "the worker processes cannot start; a script that runs a sweep with the processes "
            "executor must guard its entry point with: if __name__ == '__main__':"
        )

    def _new_pool(self) -> ProcessPoolExecutor:
        return process_pool(self.workers)  # spawn; the workers die with this process

    def worker_pids(self) -> list[int]:
        """Process ids of the pool's live workers (for monitoring and tests)."""
        return sorted(getattr(self._pool, "_processes", None) or {})

    def close(self) -> None:
        """Shut the pool down."""
        self._pool.shutdown(wait=True, cancel_futures=True)

    def describe(self) -> dict:
        """JSON-ready description."""
        return {"executor": self.name, "workers": self.workers}


class DaskExecutor:
    """Chunks as tasks of a ``dask.distributed`` cluster.

    Parameters
    ----------
    address : str, optional
        Scheduler address (e.g. ``tcp://10.0.0.1:8786``). Without one a
        ``LocalCluster`` of ``workers`` single-threaded processes is started for the run.
    workers : int, optional
        Workers of the local cluster (default: all cores).

    Raises
    ------
    TiltcasError
        If ``dask.distributed`` is not installed or the scheduler cannot be reached.
    """

    name = "dask"

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        self.address = address
        self._client, self._cluster = connect_dask(address, workers, DASK_TIMEOUT)
        info = self._client.scheduler_info()
        self.workers = max(1, len(info.get("workers", {})))

    def run(self, chunks: Sequence[Chunk], config: SweepConfig) -> Iterator[tuple[int, list[Outcome]]]:
        """Yield ``(chunk index, outcomes)`` as tasks complete."""
        from dask.distributed import as_completed as dask_completed

        futures = self._client.map(simulate_chunk, list(chunks), config=config, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for f in dask_completed(futures):
                i = index[f.key]
                try:
                    yield i, f.result()
                except Exception:  # noqa: BLE001 - lost worker: compute the chunk here
                    yield i, simulate_chunk(chunks[i], config)
        finally:
            self._client.cancel(futures)

    def close(self) -> None:
        """Close the client (and the local cluster and its scratch folder, if this executor started one)."""
        close_dask(self._client, self._cluster)

    def describe(self) -> dict:
        """JSON-ready description."""
        return {"executor": self.name, "workers": self.workers, "address": self.address or "LocalCluster"}


def make_executor(name: str, workers: int | None = None, address: str | None = None, threads: int = 1):
    """Build an executor by name (one of :data:`EXECUTORS`).

    Parameters
    ----------
    name : str
        ``serial``, ``processes`` or ``dask``.
    workers : int, optional
        Processes (``processes``) or local Dask workers (default: all cores).
    address : str, optional
        Dask scheduler address (``dask`` only; default: a LocalCluster).
    threads : int
        CasADi ``map`` threads of the ``serial`` executor.

    Raises
    ------
    ParameterError
        If the name is unknown.
    """
    if name == "serial":
        return SerialExecutor(threads)
    if name == "processes":
        return ProcessExecutor(workers)
    if name == "dask":
        return DaskExecutor(address, workers)
    raise ParameterError("executor", name, "one of " + ", ".join(EXECUTORS))


def chunk_bounds(n: int, chunk: int, workers: int) -> list[tuple[int, int]]:
    """Split ``n`` gaits into tasks: ``[(start, stop), ...]``, in order, covering ``0..n``.

    About four tasks per worker (so a worker that drew short flights takes another), each
    at most ``chunk`` gaits but, where ``n`` allows, at least
    :data:`tiltcas.codegen.backend.VECTOR_MIN_BATCH`: a smaller task would fly on the scalar
    path instead of the batch-vectorised C (about twice the CPU per flight). Sizes differ
    by at most one. Results never depend on the split.

    Parameters
    ----------
    n : int
        Gaits to fly.
    chunk : int
        Largest task.
    workers : int
        Workers of the executor.

    Returns
    -------
    list of (int, int)
    """
    from tiltcas.codegen.backend import VECTOR_MIN_BATCH

    if n <= 0:
        return []
    size = max(1, min(chunk, max(VECTOR_MIN_BATCH, math.ceil(n / (4 * max(1, workers))))))
    tasks = max(1, n // size, math.ceil(n / max(1, chunk)))  # each >= size where n allows, <= chunk
    edges = [i * n // tasks for i in range(tasks + 1)]
    return list(zip(edges[:-1], edges[1:], strict=True))


class Runner:
    """The ``evaluate`` callable of the sweeps: store first, executor for the rest.

    Parameters
    ----------
    config : SweepConfig
        Configuration of every flight.
    executor : SerialExecutor, ProcessExecutor or DaskExecutor
        Where missing flights are simulated.
    store : ResultStore, optional
        Where outcomes are looked up and written (None: kept in memory only).
    chunk : int
        Largest number of gaits per task.
    progress : bool
        Show a tqdm progress bar on stderr.
    desc : str
        Label of the progress bar.

    Attributes
    ----------
    computed : int
        Flights simulated by this runner.
    reused : int
        Flights found in the store (or memory) instead.
    """

    def __init__(
        self,
        config: SweepConfig,
        executor,
        store: ResultStore | None = None,
        chunk: int = 64,
        progress: bool = True,
        desc: str = "flights",
    ) -> None:
        if chunk < 1:
            raise ParameterError("chunk", chunk, "an integer >= 1")
        self.config = config
        self.executor = executor
        self.store = store
        self.chunk = int(chunk)
        self.key = config.key()
        if store is not None:
            # A second run of this configuration waits here, then reuses our flights. The lock
            # comes first: waiting needs no SQLite lock that a stopped first run might hold.
            store.lock_config(self.key, notify=lambda m: print(f"tiltcas: {m}", file=sys.stderr))
            store.register(config)
        self.computed = 0
        self.reused = 0
        self._memory: dict[str, Outcome] = {}
        self._bar = None
        self._progress = progress
        self._desc = desc

    def _progress_bar(self):
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(
                total=0,
                desc=self._desc,
                unit="flight",
                file=sys.stderr,
                disable=not self._progress,
                dynamic_ncols=True,
            )
        return self._bar

    def __call__(self, gaits: Sequence[Sequence[float]]) -> list[Outcome]:
        """Outcomes of the gaits, in order (duplicates simulated once).

        Raises
        ------
        FlightError
            If some flight raised instead of giving a verdict (after the others are stored).
        """
        keys = [_key(g) for g in gaits]
        unique = dict(zip(keys, gaits, strict=True))
        known = {k: self._memory[k] for k in unique if k in self._memory}
        rest = [g for k, g in unique.items() if k not in known]
        if self.store is not None and rest:
            known.update(self.store.get_many(self.key, rest))
        missing = [g for k, g in unique.items() if k not in known]
        self.reused += len(unique) - len(missing)
        bar = self._progress_bar()
        if missing:
            bar.total += len(missing)
            bar.refresh()
            bounds = chunk_bounds(len(missing), self.chunk, self.executor.workers)
            chunks = [list(missing[a:b]) for a, b in bounds]
            missing_keys = [k for k in unique if k not in known]  # the keys of `missing`, in order
            for i, outs in self.executor.run(chunks, self.config):
                if self.store is not None:
                    self.store.put_many(self.key, [o for o in outs if not is_transient(o)])
                # One outcome per gait, in order (simulate_gaits): the chunk's keys are theirs.
                ks = missing_keys[bounds[i][0] : bounds[i][1]]
                if len(outs) != len(ks):  # pragma: no cover - defensive: key each outcome itself
                    ks = [gait_key(o.gait) for o in outs]
                known.update(zip(ks, outs, strict=True))
                self.computed += len(outs)
                bar.update(len(outs))
                bar.set_postfix(stored=self.reused, refresh=False)
        self._memory.update({k: o for k, o in known.items() if not is_transient(o)})
        # Every flight was tried and every verdict stored: now an error ends the sweep.
        check_outcomes([known[k] for k in unique], "the verdicts are stored" if self.store else "")
        return [known[k] for k in keys]

    def close(self) -> None:
        """Close the progress bar (the executor and store belong to the caller)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def describe(self) -> dict:
        """JSON-ready summary of what this runner did."""
        return {
            **self.executor.describe(),
            "computed": self.computed,
            "from_store": self.reused,
            "config_key": self.key,
            "store": None if self.store is None else self.store.path,
            "run": None if self.store is None else self.store.run,
        }
