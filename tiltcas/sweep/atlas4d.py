"""The four-dimensional gait atlas: every gait (alpha1..alpha4) of a grid, streamed to Parquet.

The paper explores one-parameter families of (alpha1, alpha3) (Section 5.1) and, per
case, the (alpha2, alpha4) plane (Figs. 20-23, :mod:`tiltcas.sweep.atlas`). This module
judges every gait of a regular grid over a box of the whole gait space, with the one
stability criterion of :mod:`tiltcas.flight.stability` (early exit: a flight stops at its first
event), and records the hover trim of Eqs. (18)-(21) of each gait (propeller speeds,
Hadamard ratio of the trim matrix, whether Condition (19) holds).

Layout of an atlas directory (:func:`run_atlas4d`)::

    DIR/atlas4d.json              what was computed: grid, configuration, columns
    DIR/data/i1=<k>/i2-<j>.parquet   one tile: alpha1 = a1[k], alpha2 = a2[j], all (alpha3, alpha4)

``DIR/data`` is a hive-partitioned Parquet dataset: ``pandas.read_parquet``,
``pyarrow.dataset.dataset`` and ``dask.dataframe.read_parquet`` open it directly. A tile
is written to a hidden temporary file and renamed into place, so it is complete or
absent; a run killed at any moment (or whose workers die) is resumed by running the
same command again: only the missing tiles are simulated. A flight that raises (an
error, not a verdict: :class:`tiltcas.sweep.explore.FlightError`) keeps its tile from being
written, so the next run computes it again; a tile holding such a row (written by an older
version) or that cannot be read counts as missing. Tiles are submitted in a
bounded window and written as they return, so memory does not grow with the grid.

The tile task (:func:`run_tile`) is a module-level function of small arguments (the
grid, two indices, the configuration): workers build the gaits themselves, and build (or
find in the shared cache, :mod:`tiltcas.codegen.builder`) the compiled simulator once
per process.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tiltcas.errors import ParameterError, TiltcasError
from tiltcas.inputs import parse_json, read_text
from tiltcas.sweep.explore import (
    GAIT_COLUMNS,
    GAIT_DECIMALS,
    MAX_DIRECTION_STEPS,
    OUTCOME_COLUMNS,
    TRANSIENT_CAUSES,
    FlightError,
    SweepConfig,
    simulate_gaits,
)

__all__ = [
    "FORMAT",
    "COLUMNS",
    "Grid4D",
    "AtlasDirectoryError",
    "hover_trim_batch",
    "run_tile",
    "Atlas4DResult",
    "run_atlas4d",
    "read_manifest",
    "DEFAULT_MAX_FLIGHTS",
]

#: Format name and version written to ``atlas4d.json``.
FORMAT = "tiltcas-atlas4d/1"
#: Default largest number of flights of one run (``--max-flights``).
DEFAULT_MAX_FLIGHTS = 2_000_000
#: Every open box bound lies in (-pi/2, pi/2): a tilt of +-pi/2 turns a rotor's thrust
#: into the body plane and the paper's gaits never reach it.
HALF_PI = math.pi / 2

#: Columns of every tile, in order (the hive partition adds ``i1``).
COLUMNS: tuple[str, ...] = (
    *GAIT_COLUMNS,
    "i2",
    "i3",
    "i4",
    *OUTCOME_COLUMNS,
    "trim_varpi1",
    "trim_varpi2",
    "trim_varpi3",
    "trim_varpi4",
    "trim_feasible",
    "hadamard",
    "singular",
)


class AtlasDirectoryError(TiltcasError):
    """An atlas directory cannot be used: it holds another atlas, or is not an atlas."""


def _axis(lo: float, hi: float, step: float) -> np.ndarray:
    k0 = math.ceil(lo / step - 1e-9)
    k1 = math.floor(hi / step + 1e-9)
    return np.round(np.arange(k0, k1 + 1) * step, GAIT_DECIMALS) + 0.0


@dataclass(frozen=True)
class Grid4D:
    """A regular grid over a box of (alpha1..alpha4): the multiples of ``resolution`` in it.

    Attributes
    ----------
    resolution : float
        Grid step, rad (> 0).
    box : tuple of 8 float
        (a1min, a1max, a2min, a2max, a3min, a3max, a4min, a4max), rad, every bound
        in the open interval (-pi/2, pi/2), min <= max.
    """

    resolution: float = 0.1
    box: tuple[float, ...] = (-1.5, 1.5) * 4

    def __post_init__(self) -> None:
        r = self.resolution
        if not (isinstance(r, (int, float)) and math.isfinite(r) and r > 0):
            raise ParameterError("resolution", r, "a finite number of rad > 0")
        try:
            box = tuple(float(b) for b in self.box)
        except (TypeError, ValueError):
            raise ParameterError("box", self.box, "8 numbers A1MIN A1MAX ... A4MIN A4MAX, rad") from None
        if len(box) != 8:
            raise ParameterError("box", self.box, "8 numbers A1MIN A1MAX ... A4MIN A4MAX, rad")
        for i, b in enumerate(box):
            if not (math.isfinite(b) and -HALF_PI < b < HALF_PI):
                raise ParameterError(f"box[{i}]", b, "a bound inside the open interval (-pi/2, pi/2) rad")
        for a in range(4):
            if box[2 * a] > box[2 * a + 1]:
                raise ParameterError(
                    f"box alpha{a + 1}", box[2 * a : 2 * a + 2], "min <= max (A{a}MIN A{a}MAX)"
                )
        if r < 10.0**-GAIT_DECIMALS:  # grid values are rounded to GAIT_DECIMALS: finer steps merge
            raise ParameterError("resolution", r, f"a step of at least 1e-{GAIT_DECIMALS} rad")
        widest = max(box[2 * a + 1] - box[2 * a] for a in range(4)) / r
        if not widest <= MAX_DIRECTION_STEPS:  # checked before any axis is built
            raise ParameterError(
                "resolution",
                r,
                f"a step giving at most {MAX_DIRECTION_STEPS} points per axis (this gives {widest:.3g})",
            )
        object.__setattr__(self, "resolution", float(r))
        object.__setattr__(self, "box", box)
        if any(len(ax) == 0 for ax in self.axes):
            raise ParameterError("box", box, f"every axis to contain a multiple of the resolution {r:g}")

    @property
    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The grid values of each angle, rad."""
        return tuple(_axis(self.box[2 * a], self.box[2 * a + 1], self.resolution) for a in range(4))  # type: ignore[return-value]

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """Points per axis."""
        return tuple(len(a) for a in self.axes)  # type: ignore[return-value]

    @property
    def size(self) -> int:
        """Number of gaits."""
        return int(np.prod(self.shape, dtype=np.int64))

    def tiles(self) -> list[tuple[int, int]]:
        """The (i1, i2) index pairs of the tiles, in order."""
        n1, n2 = self.shape[:2]
        return [(i, j) for i in range(n1) for j in range(n2)]

    def tile_gaits(self, i1: int, i2: int) -> tuple[np.ndarray, np.ndarray]:
        """Gaits (n3 n4, 4) of tile (i1, i2), alpha3 major, and their (i3, i4) indices."""
        a1, a2, a3, a4 = self.axes
        i3, i4 = np.meshgrid(np.arange(len(a3)), np.arange(len(a4)), indexing="ij")
        i3, i4 = i3.ravel(), i4.ravel()
        g = np.column_stack([np.full(i3.size, a1[i1]), np.full(i3.size, a2[i2]), a3[i3], a4[i4]])
        return g, np.column_stack([i3, i4])

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {"resolution": self.resolution, "box": list(self.box), "shape": list(self.shape)}


def hover_trim_batch(gaits: np.ndarray, vehicle=None) -> dict[str, np.ndarray]:
    """Level hover trim of many gaits at once (Eqs. (18)-(21)), as :func:`tiltcas.conditions.trim.hover_trim`.

    Parameters
    ----------
    gaits : ndarray (N, 4)
    vehicle : Vehicle, optional

    Returns
    -------
    dict
        ``varpi`` (N, 4) rad/s (NaN where singular), ``feasible`` (N,) bool (the
        required signs), ``hadamard`` (N,) (|det| / prod of row norms of the trim
        matrix), ``singular`` (N,) bool (Hadamard ratio below
        :data:`tiltcas.conditions.trim.SINGULAR_RTOL`: Condition (19) fails).
    """
    import casadi as ca

    from tiltcas.conditions.derived import build_conditions
    from tiltcas.conditions.trim import SINGULAR_RTOL
    from tiltcas.model.params import REQUIRED_SIGNS, Vehicle

    vehicle = vehicle or Vehicle()
    g = np.asarray(gaits, dtype=float).reshape(-1, 4)
    n = g.shape[0]
    red = build_conditions(vehicle).reduced
    alpha = ca.SX.sym("alpha", 4)
    fn = ca.Function("trim_matrix", [alpha], [ca.vec(red(alpha, 0.0, 0.0))]).map(n)
    M = np.asarray(fn(g.T)).T.reshape(n, 4, 4, order="F").copy()  # column-major vec per gait
    M[:, 3, :] *= vehicle.Kf
    norms = np.prod(np.linalg.norm(M, axis=-1), axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        had = np.where(norms > 0, np.abs(np.linalg.det(M)) / np.where(norms > 0, norms, 1.0), 0.0)
    singular = had < SINGULAR_RTOL
    b = np.array([0.0, 0.0, 0.0, vehicle.m * vehicle.g])
    varpi = np.full((n, 4), np.nan)
    ok = ~singular
    if ok.any():
        w = np.linalg.solve(M[ok], np.broadcast_to(b, (int(ok.sum()), 4))[..., None])[..., 0]
        varpi[ok] = np.sign(w) * np.sqrt(np.abs(w))
    s = np.asarray(REQUIRED_SIGNS, dtype=float)
    with np.errstate(invalid="ignore"):
        feasible = ok & np.all(s * varpi > 0, axis=1)
    return {"varpi": varpi, "feasible": feasible, "hadamard": had, "singular": singular}


def run_tile(grid: Grid4D, i1: int, i2: int, config: SweepConfig) -> dict[str, np.ndarray]:
    """Simulate and summarise one tile: the task every executor runs (module level, picklable).

    Parameters
    ----------
    grid : Grid4D
    i1, i2 : int
        Indices of alpha1 and alpha2.
    config : SweepConfig

    Returns
    -------
    dict of ndarray
        One array per column of :data:`COLUMNS`.
    """
    gaits, idx = grid.tile_gaits(i1, i2)
    outs = simulate_gaits([tuple(r) for r in gaits], config, threads=1)
    trim = hover_trim_batch(gaits, config.vehicle)
    n = len(outs)
    cols: dict[str, np.ndarray] = {f"alpha{a + 1}": gaits[:, a].copy() for a in range(4)}
    cols["i2"] = np.full(n, i2, dtype=np.int16)
    cols["i3"] = idx[:, 0].astype(np.int16)
    cols["i4"] = idx[:, 1].astype(np.int16)
    cols["stable"] = np.array([o.stable for o in outs], dtype=bool)
    cols["cause"] = np.array([o.cause or "" for o in outs], dtype=object)
    cols["t_fail"] = np.array([math.nan if o.t_fail is None else o.t_fail for o in outs], dtype=float)
    cols["detail"] = np.array([o.detail for o in outs], dtype=object)
    for k, name in enumerate(("max_phi", "max_theta", "max_psi")):
        cols[name] = np.array([o.max_abs_attitude[k] for o in outs], dtype=float)
    for k in range(4):
        cols[f"min_varpi{k + 1}"] = np.array([o.min_abs_varpi[k] for o in outs], dtype=float)
    cols["sign_change"] = np.array([o.sign_change for o in outs], dtype=bool)
    for k in range(4):
        cols[f"trim_varpi{k + 1}"] = trim["varpi"][:, k]
    cols["trim_feasible"] = trim["feasible"]
    cols["hadamard"] = trim["hadamard"]
    cols["singular"] = trim["singular"]
    return cols


# --------------------------------------------------------------------------- directory
def _manifest(grid: Grid4D, config: SweepConfig) -> dict:
    return {
        "format": FORMAT,
        "grid": grid.to_dict(),
        "config": config.to_dict(),
        "config_key": config.key(),
        "columns": list(COLUMNS),
        "partitioning": "hive: data/i1=<alpha1 index>/i2-<alpha2 index>.parquet",
    }


def read_manifest(directory: str | Path) -> dict:
    """The ``atlas4d.json`` of an atlas directory.

    Raises
    ------
    AtlasDirectoryError
        If the directory holds no atlas (or an unreadable manifest).
    """
    path = Path(directory) / "atlas4d.json"
    if not os.path.lexists(path):
        raise AtlasDirectoryError(f"{directory} holds no 4-D atlas (no atlas4d.json)")
    # A regular UTF-8 JSON file of at most 1 MiB (a manifest is about 2 kB).
    try:
        info = parse_json(read_text(path, "atlas manifest", kind="JSON"), "atlas manifest", str(path))
    except ParameterError as exc:
        raise AtlasDirectoryError(f"cannot read {path}: expected {exc.allowed}") from None
    if not isinstance(info, dict):
        raise AtlasDirectoryError(f"{path} holds a JSON {type(info).__name__}, expected an object")
    if info.get("format") != FORMAT:
        raise AtlasDirectoryError(f"{path} has format {info.get('format')!r}, expected {FORMAT!r}")
    return info


def _tile_path(directory: Path, i1: int, i2: int) -> Path:
    return directory / "data" / f"i1={i1}" / f"i2-{i2:04d}.parquet"


def _open_directory(directory: Path, grid: Grid4D, config: SweepConfig) -> None:
    """Create the directory with its manifest, or check that it holds this very atlas."""
    want = _manifest(grid, config)
    path = directory / "atlas4d.json"
    if path.exists():
        have = read_manifest(directory)
        for field in ("grid", "config_key"):
            if have.get(field) != want[field]:
                raise AtlasDirectoryError(
                    f"{directory} holds another atlas ({field} {have.get(field)} != {want[field]}); "
                    "choose another --out or delete it"
                )
        return
    if directory.exists() and any(directory.iterdir()):
        raise AtlasDirectoryError(f"{directory} is not empty and holds no 4-D atlas; choose another --out")
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / ".atlas4d.json.tmp"
    tmp.write_text(json.dumps(want, indent=1) + "\n")
    os.replace(tmp, path)


def _write_tile(directory: Path, i1: int, i2: int, cols: dict[str, np.ndarray]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = _tile_path(directory, i1, i2)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for name in COLUMNS:
        v = cols[name]
        arrays[name] = pa.array(list(v), type=pa.string()) if v.dtype == object else pa.array(v)
    tmp = path.parent / f".{path.name}.{os.getpid()}.tmp"
    pq.write_table(pa.table(arrays), tmp)
    os.replace(tmp, path)


def _tile_done(path: Path) -> bool:
    """Whether a tile file holds verdicts only.

    A tile with an error row (``simulation_error``, written by an older version) or that
    cannot be read counts as missing: it is computed again.
    """
    if not path.is_file():
        return False
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    try:
        cause = pq.read_table(path, columns=["cause"]).column("cause")
        errors = pc.is_in(cause, value_set=pa.array(list(TRANSIENT_CAUSES), type=pa.string()))
        return not pc.any(errors).as_py()
    except Exception:  # noqa: BLE001 - pyarrow raises OSError, ArrowInvalid, KeyError...
        return False


def done_tiles(directory: str | Path, grid: Grid4D) -> set[tuple[int, int]]:
    """The tiles already written (complete files of verdicts only, see :func:`_tile_done`)."""
    d = Path(directory)
    return {(i, j) for i, j in grid.tiles() if _tile_done(_tile_path(d, i, j))}


# --------------------------------------------------------------------------- executors
class _Done:
    """A finished task of the serial executor (hashable by identity, like a future)."""

    def __init__(self, value: object, error: Exception | None = None) -> None:
        self.value = value
        self.error = error


class _Serial:
    workers = 1

    def submit(self, fn: Callable, *args):
        try:
            return _Done(fn(*args))
        except Exception as exc:  # noqa: BLE001 - raised by result(), as a future does
            return _Done(None, exc)

    def wait_any(self, futures: list) -> tuple[list, list]:
        return list(futures), []

    @staticmethod
    def result(f):
        if f.error is not None:
            raise f.error
        return f.value

    def close(self) -> None:
        pass

    def describe(self) -> dict:
        return {"executor": "serial", "workers": 1}


class _Processes:
    """A spawned process pool; a pool broken by a killed worker is replaced, its tiles resubmitted."""

    def __init__(self, workers: int | None) -> None:
        self.workers = int(workers or os.cpu_count() or 1)
        self._pool = self._new()

    def _new(self):
        from tiltcas.processes import process_pool

        return process_pool(self.workers)  # its workers die with this process (SIGKILL included)

    def submit(self, fn: Callable, *args):
        from concurrent.futures.process import BrokenProcessPool

        try:
            return self._pool.submit(fn, *args)
        except BrokenProcessPool:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new()
            return self._pool.submit(fn, *args)

    def wait_any(self, futures: list) -> tuple[list, list]:
        from concurrent.futures import FIRST_COMPLETED, wait

        done, rest = wait(futures, return_when=FIRST_COMPLETED)
        return list(done), list(rest)

    @staticmethod
    def result(f):
        return f.result()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def describe(self) -> dict:
        return {"executor": "processes", "workers": self.workers}


class _Dask:
    """A ``dask.distributed`` client: of the scheduler at ``address``, or of a LocalCluster."""

    def __init__(self, address: str | None, workers: int | None, timeout: float = 10.0) -> None:
        from tiltcas.sweep.executors import connect_dask

        self.address = address
        self._client, self._cluster = connect_dask(address, workers, timeout)
        info = self._client.scheduler_info()
        self.workers = max(1, len(info.get("workers", {})))
        has_dashboard = "dashboard" in info.get("services", {})
        self.dashboard = getattr(self._client, "dashboard_link", None) if has_dashboard else None

    def submit(self, fn: Callable, *args):
        return self._client.submit(fn, *args, pure=False, retries=3)

    def wait_any(self, futures: list) -> tuple[list, list]:
        from dask.distributed import wait

        res = wait(futures, return_when="FIRST_COMPLETED")
        return list(res.done), list(res.not_done)

    @staticmethod
    def result(f):
        return f.result()

    def close(self) -> None:
        from tiltcas.sweep.executors import close_dask

        close_dask(self._client, self._cluster)

    def describe(self) -> dict:
        return {"executor": "dask", "workers": self.workers, "address": self.address or "LocalCluster"}


def _executor(name: str, workers: int | None, address: str | None):
    if name == "serial":
        return _Serial()
    if name == "processes":
        return _Processes(workers)
    if name == "dask":
        return _Dask(address, workers)
    raise ParameterError("executor", name, "one of serial, processes, dask")


#: Times a tile is submitted when its task raises (a lost worker, a killed pool, or an
#: error of the task itself); then the exception is its result.
_TILE_ATTEMPTS = 3


def _stream(ex, tasks: Sequence[tuple[int, int]], submit: Callable, window: int) -> Iterator[tuple]:
    """Yield ``(task, result)`` with at most ``window`` tasks in flight.

    A task that raises is submitted again, :data:`_TILE_ATTEMPTS` times in all; then its
    result is the exception (a bug or the environment, not a lost worker).
    """
    pending: dict = {}
    attempts: dict = {}
    it = iter(tasks)
    exhausted = False
    while True:
        while not exhausted and len(pending) < window:
            t = next(it, None)
            if t is None:
                exhausted = True
                break
            pending[submit(t)] = t
        if not pending:
            return
        done, _ = ex.wait_any(list(pending))
        for f in done:
            t = pending.pop(f)
            try:
                r = ex.result(f)
            except Exception as exc:  # noqa: BLE001 - lost worker (killed, broken pool): submit again
                attempts[t] = attempts.get(t, 1) + 1
                if attempts[t] <= _TILE_ATTEMPTS:
                    pending[submit(t)] = t
                    continue
                r = exc
            yield t, r


# --------------------------------------------------------------------------- run
@dataclass(frozen=True)
class Atlas4DResult:
    """What one :func:`run_atlas4d` call did.

    Attributes
    ----------
    directory : pathlib.Path
    grid : Grid4D
    config_key : str
    n_gaits : int
        Gaits of the grid.
    n_tiles, tiles_done_before, tiles_computed : int
        Tiles of the grid, found complete on entry, simulated by this call.
    flights : int
        Flights simulated by this call.
    n_stable : int
        Stable gaits among those simulated by this call.
    seconds : float
        Wall time of this call.
    executor : dict
    """

    directory: Path
    grid: Grid4D
    config_key: str
    n_gaits: int
    n_tiles: int
    tiles_done_before: int
    tiles_computed: int
    flights: int
    n_stable: int
    seconds: float
    executor: dict

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        d = dataclasses.asdict(self)
        d["directory"] = str(self.directory)
        d["grid"] = self.grid.to_dict()
        d["flights_per_second"] = self.flights / self.seconds if self.seconds > 0 else None
        return d


def run_atlas4d(
    directory: str | Path,
    grid: Grid4D,
    config: SweepConfig,
    executor: str = "processes",
    workers: int | None = None,
    address: str | None = None,
    max_flights: int = DEFAULT_MAX_FLIGHTS,
    progress: bool = True,
    max_tiles: int | None = None,
    tiles: Sequence[tuple[int, int]] | None = None,
) -> Atlas4DResult:
    """Judge every gait of ``grid`` and stream the results to a Parquet dataset in ``directory``.

    Every bad input is reported before any flight: the grid (box, resolution), more
    gaits than ``max_flights``, a directory holding another atlas, an unreachable
    scheduler.

    Parameters
    ----------
    directory : path
        The atlas directory (created; resumed if it holds this atlas).
    grid : Grid4D
    config : SweepConfig
        Start, gains, simulation, criteria, vehicle, backend (recorded and hashed).
    executor : str
        ``serial``, ``processes`` or ``dask``.
    workers : int, optional
        Processes or local Dask workers (default: all cores).
    address : str, optional
        Dask scheduler address (``dask`` only; default: a LocalCluster).
    max_flights : int
        Refuse a grid of more gaits.
    progress : bool
        tqdm progress bar (tiles and flights) on stderr.
    max_tiles : int, optional
        Stop after this many new tiles (a timed sub-run; the directory stays resumable).
    tiles : sequence of (i1, i2), optional
        Only these tiles (e.g. a spread sample of the grid for a timing projection).

    Returns
    -------
    Atlas4DResult

    Raises
    ------
    FlightError
        If some flight raised instead of giving a verdict: every tile is tried, those
        of verdicts only are written, the others are left for the next run.
    """
    import sys

    from tqdm import tqdm

    from tiltcas import budget

    if int(max_flights) < 1:
        raise ParameterError("max_flights", max_flights, "an integer >= 1")
    # Streamed: memory is one window of tiles, not the grid (tiltcas.budget's per-flight
    # and per-sample constants, for 2 x workers + 1 tiles and their batches' chunks).
    per_tile = grid.shape[2] * grid.shape[3]
    window = 2 * int(workers or os.cpu_count() or 1) + 1
    chunk_steps = max(1.0, config.simulation.chunk / config.simulation.dt)
    held = (
        window * per_tile * budget.FLIGHT_RECORD_BYTES
        + window * config.batch * chunk_steps * budget.SAMPLE_BYTES
    )
    what = (
        f"atlas4d at {grid.resolution:g} rad over the box: {' x '.join(map(str, grid.shape))} = "
        f"{grid.size} gaits (--max-flights {int(max_flights)})"
    )
    budget.check(
        budget.Estimate(what, grid.size, int(budget.BASE_BYTES + held)), max_flights=int(max_flights)
    )
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        raise TiltcasError(
            "the 4-D atlas writes Parquet and needs pyarrow: pip install 'tiltcas[sweeps]'"
        ) from None
    d = Path(directory)
    _open_directory(d, grid, config)
    before = done_tiles(d, grid)
    todo = [t for t in grid.tiles() if t not in before]
    if tiles is not None:
        wanted = {(int(i), int(j)) for i, j in tiles}
        unknown = wanted - set(grid.tiles())
        if unknown:
            raise ParameterError(
                "tiles", sorted(unknown)[:3], f"(i1, i2) indices of the {grid.shape[:2]} tiles"
            )
        todo = [t for t in todo if t in wanted]
    if max_tiles is not None:
        todo = todo[: max(0, int(max_tiles))]
    t0 = time.perf_counter()
    ex = _executor(executor, workers, address)
    flights = n_stable = computed = 0
    bar = tqdm(
        total=len(todo) * per_tile,
        desc="atlas4d",
        unit="flight",
        file=sys.stderr,
        disable=not progress,
        dynamic_ncols=True,
    )
    if getattr(ex, "dashboard", None):
        bar.write(f"Dask dashboard: {ex.dashboard}", file=sys.stderr)
    n_errors = n_tried = bad_tiles = 0
    first_error = ""
    try:
        submit = lambda t: ex.submit(run_tile, grid, t[0], t[1], config)  # noqa: E731
        for (i1, i2), cols in _stream(ex, todo, submit, window=2 * ex.workers + 1):
            if isinstance(cols, Exception):  # the tile's task itself raised, every time
                bar.update(per_tile)
                n_tried += per_tile
                n_errors += per_tile
                bad_tiles += 1
                first_error = first_error or f"{type(cols).__name__}: {cols}"[:500]
                continue
            bar.update(len(cols["stable"]))
            n_tried += len(cols["stable"])
            errors = np.isin(cols["cause"].astype(str), TRANSIENT_CAUSES)
            if errors.any():  # an error is not a verdict: the tile is not written, a rerun computes it
                n_errors += int(errors.sum())
                bad_tiles += 1
                first_error = first_error or str(cols["detail"][np.flatnonzero(errors)[0]])
                continue
            _write_tile(d, i1, i2, cols)
            computed += 1
            flights += len(cols["stable"])
            n_stable += int(cols["stable"].sum())
            bar.set_postfix(tiles=f"{len(before) + computed}/{len(grid.tiles())}", refresh=False)
    finally:
        bar.close()
        desc = ex.describe()
        ex.close()
    if n_errors:
        raise FlightError(
            n_errors,
            n_tried,
            first_error,
            f"{bad_tiles} tiles holding them not written, {computed} tiles written",
        )
    return Atlas4DResult(
        d,
        grid,
        config.key(),
        grid.size,
        len(grid.tiles()),
        len(before),
        computed,
        flights,
        n_stable,
        time.perf_counter() - t0,
        desc,
    )
