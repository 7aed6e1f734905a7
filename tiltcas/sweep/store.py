"""Results store of the sweeps: one SQLite file, keyed by configuration and gait.

Why SQLite: it is in the standard library, a single file, and crash-safe. Every batch of
outcomes is written in one transaction (write-ahead log), so a sweep killed at any
moment, even with SIGKILL, leaves every batch it committed intact and nothing half
written; the next run finds them and computes only what is missing. Parquet (through
``pyarrow``, optional) is offered for export, for analysis in other tools.

Layout
------
``configs(config_key TEXT PRIMARY KEY, json TEXT)``
    The configuration of each key (:meth:`tiltcas.sweep.explore.SweepConfig.to_dict`).
``flights(config_key, gait_key, ...)``
    One :class:`tiltcas.sweep.explore.Outcome` per gait and configuration, primary key
    ``(config_key, gait_key)``; the other columns are ``alpha1..alpha4, stable, cause,
    t_fail, detail, max_phi, max_theta, max_psi, min_varpi1..4, sign_change``.
``writes(config_key, gait_key, run, pid, host, at)``
    Provenance: one row per flight each time a run writes it (never replaced), with the
    run's id (:attr:`ResultStore.run`), process id, host and time. :meth:`ResultStore.writes_by_run`
    and :meth:`ResultStore.written_twice` read it: how many flights each run computed, and
    whether any flight was computed more than once. Added to older stores on opening.

Outcomes with a transient cause (:data:`tiltcas.sweep.explore.TRANSIENT_CAUSES`: the simulator
raised, which says nothing about the gait) are never written, and rows with such a
cause written by an older version are ignored on lookup, so a rerun simulates them again.

Concurrency
-----------
Within one run only one process writes (the one running the sweep; workers return their
outcomes to it). Several runs may share one store:

* creating a brand-new store is atomic: the schema is written to a temporary file in the
  same folder, which is then hard-linked into place (the first run wins, the others open
  its file), and every connection waits up to :data:`BUSY_TIMEOUT` s for a lock;
* a run of a configuration holds an exclusive lock on that configuration
  (:meth:`ResultStore.lock_config`, a POSIX record lock on ``<store>.lock``): a second run of
  the same configuration on the same store waits until the first ends, then finds its
  flights stored and computes only what is missing. The kernel drops the lock of a
  killed run, so unfinished work is taken over, never duplicated or lost. Runs of other
  configurations do not wait.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import socket
import sqlite3
import sys
import tempfile
import time
import uuid
from collections.abc import Iterable, Sequence
from pathlib import Path

from tiltcas.errors import TiltcasError
from tiltcas.sweep.explore import (
    GAIT_COLUMNS,
    OUTCOME_COLUMNS,
    TRANSIENT_CAUSES,
    Outcome,
    SweepConfig,
    gait_key,
    is_transient,
)

__all__ = ["ResultStore", "StoreError", "COLUMNS", "BUSY_TIMEOUT"]

#: Seconds a connection waits for another run's lock on the store before failing.
BUSY_TIMEOUT: float = 120.0

#: Columns of the ``flights`` table, in order.
COLUMNS: tuple[str, ...] = ("config_key", "gait_key", *GAIT_COLUMNS, *OUTCOME_COLUMNS)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS configs (config_key TEXT PRIMARY KEY, json TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS flights (
    config_key TEXT NOT NULL, gait_key TEXT NOT NULL,
    alpha1 REAL, alpha2 REAL, alpha3 REAL, alpha4 REAL,
    stable INTEGER NOT NULL, cause TEXT, t_fail REAL, detail TEXT,
    max_phi REAL, max_theta REAL, max_psi REAL,
    min_varpi1 REAL, min_varpi2 REAL, min_varpi3 REAL, min_varpi4 REAL,
    sign_change INTEGER,
    PRIMARY KEY (config_key, gait_key)
);
CREATE TABLE IF NOT EXISTS writes (
    config_key TEXT NOT NULL, gait_key TEXT NOT NULL, run TEXT NOT NULL, pid INTEGER, host TEXT, at REAL
);
"""

_WRITES = """CREATE TABLE IF NOT EXISTS writes (
    config_key TEXT NOT NULL, gait_key TEXT NOT NULL, run TEXT NOT NULL, pid INTEGER, host TEXT, at REAL
)"""


_INSERT = f"INSERT OR REPLACE INTO flights VALUES ({','.join('?' * len(COLUMNS))})"


class StoreError(TiltcasError, OSError):
    """The results store cannot be opened or read."""


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def _row(key: str, o: Outcome) -> tuple:
    return (
        key,
        gait_key(o.gait),
        *o.gait,
        int(o.stable),
        o.cause,
        _num(o.t_fail),
        o.detail,
        *(_num(a) for a in o.max_abs_attitude),
        *(_num(v) for v in o.min_abs_varpi),
        int(o.sign_change),
    )


def _outcome(r: Sequence) -> Outcome:
    return Outcome(
        (r[2], r[3], r[4], r[5]),
        bool(r[6]),
        r[7],
        r[8],
        r[9] or "",
        tuple(_nan(v) for v in r[10:13]),
        tuple(_nan(v) for v in r[13:17]),
        bool(r[17]),
    )


def _retry(action, seconds: float = BUSY_TIMEOUT):
    """Run ``action`` again while SQLite says the database is locked or busy."""
    deadline = time.monotonic() + seconds
    delay = 0.01
    while True:
        try:
            return action()
        except sqlite3.OperationalError as exc:
            if ("locked" not in str(exc) and "busy" not in str(exc)) or time.monotonic() > deadline:
                raise
            time.sleep(delay)
            delay = min(0.5, delay * 2)


def _create_atomically(path: Path, replace_empty: bool = False) -> None:
    """Write a new store (schema, WAL mode) to a temporary file and link it into place.

    If another run created the store meanwhile, its file is kept and ours discarded.
    """
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".new", dir=path.parent)
    os.close(fd)
    try:
        db = sqlite3.connect(tmp)
        try:
            db.executescript(_SCHEMA)
            db.execute("PRAGMA journal_mode=WAL")
            db.commit()
        finally:
            db.close()
        if replace_empty:  # an empty file (e.g. made by touch) is an empty store: fill it
            with contextlib.suppress(OSError):
                if path.is_file() and not path.is_symlink() and path.stat().st_size == 0:
                    os.replace(tmp, path)
                    return
        with contextlib.suppress(FileExistsError):
            os.link(tmp, path)  # atomic, and never replaces an existing file
    finally:
        for f in (tmp, tmp + "-wal", tmp + "-shm"):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(f)


def _check_is_store(path: Path) -> None:
    """An existing file is opened only if it is a tiltcas store (never someone else's database)."""
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError as exc:
        raise StoreError(f"cannot read results store {str(path)!r}: {exc.strerror}") from None
    if head != b"SQLite format 3\x00":
        raise StoreError(
            f"{str(path)!r} exists and is not a tiltcas results store (not SQLite); choose another --store"
        )
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=BUSY_TIMEOUT)
        try:
            rows = _retry(lambda: db.execute("SELECT name FROM sqlite_master WHERE type='table'").fetchall())
        finally:
            db.close()
    except sqlite3.DatabaseError as exc:
        raise StoreError(
            f"{str(path)!r} exists and is not a tiltcas results store ({exc}); choose another --store"
        ) from None
    tables = {r[0] for r in rows}
    if not {"configs", "flights"} <= tables:
        raise StoreError(
            f"{str(path)!r} is an SQLite file but not a tiltcas results store; choose another --store"
        )


class ResultStore:
    """Outcomes of flights in an SQLite file (created if missing).

    Parameters
    ----------
    path : str or Path
        File of the store; ``":memory:"`` for a store that lives in memory only.

    Raises
    ------
    StoreError
        If the file cannot be opened as a store.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = os.fspath(path)
        if not self.path.strip():
            raise StoreError("the results store path is empty: expected a file path (or ':memory:')")
        if self.path != ":memory:" and Path(self.path).parent.is_symlink():
            # Reached through a link to its folder (e.g. reproduce's staging folder): name the
            # store by its real folder, so the path reported with the results stays valid.
            self.path = os.fspath(Path(self.path).parent.resolve() / Path(self.path).name)
        self._lock_fd: int | None = None
        #: Id of this store object's writes in the ``writes`` table (one per run).
        self.run = uuid.uuid4().hex
        try:
            if self.path != ":memory:":
                p = Path(self.path)
                if p.is_dir():
                    raise StoreError(f"results store {self.path!r} is a folder, expected a file")
                if p.exists() and not p.is_file():  # a device (/dev/null), a FIFO, a socket
                    raise StoreError(f"results store {self.path!r} is not a regular file, expected a file")
                p.parent.mkdir(parents=True, exist_ok=True)
                if not p.exists() or p.stat().st_size == 0:
                    _create_atomically(p, replace_empty=p.exists())
                _check_is_store(p)
            self._db = _retry(lambda: sqlite3.connect(self.path, timeout=BUSY_TIMEOUT))
            self._db.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT * 1000)}")
            if self.path == ":memory:":
                self._db.executescript(_SCHEMA)
            else:
                _retry(lambda: self._db.execute("PRAGMA journal_mode=WAL"))
                q = "SELECT 1 FROM sqlite_master WHERE type='table' AND name='writes'"
                if self._db.execute(q).fetchone() is None:  # a store of an older version
                    _retry(lambda: self._db.execute(_WRITES))
                    self._db.commit()
            self._db.execute("PRAGMA synchronous=NORMAL")
        except (sqlite3.Error, OSError) as exc:
            raise StoreError(f"cannot open results store {self.path!r}: {exc}") from None

    def lock_config(self, config_key: str, wait: bool = True, notify=None) -> bool:
        """Take the exclusive lock of one configuration in this store (held until :meth:`close`).

        Parameters
        ----------
        config_key : str
            The configuration.
        wait : bool
            Wait for another run holding it (True) or return False at once.
        notify : callable, optional
            Called with a one-line message once if the lock is held by another run.

        Returns
        -------
        bool
            True if the lock is held now (always True with ``wait``; True without any lock
            on platforms without POSIX record locks, and for ``:memory:``).
        """
        if self.path == ":memory:" or sys.platform == "win32":
            return True
        import fcntl

        if self._lock_fd is None:
            self._lock_fd = os.open(self.path + ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        offset = int.from_bytes(hashlib.sha256(config_key.encode()).digest()[:4], "big")
        try:
            fcntl.lockf(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB, 1, offset)
            return True
        except OSError:
            if not wait:
                return False
        if notify is not None:
            notify(
                f"another run of configuration {config_key} is using {self.path}; waiting for it "
                "(its flights will be reused)"
            )
        fcntl.lockf(self._lock_fd, fcntl.LOCK_EX, 1, offset)
        return True

    def close(self) -> None:
        """Close the file (and release the configuration locks of this store object)."""
        self._db.close()
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the descriptor drops its record locks
            self._lock_fd = None

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- configurations
    def register(self, config: SweepConfig) -> str:
        """Record a configuration and return its key."""
        key = config.key()
        with self._db:
            self._db.execute(
                "INSERT OR IGNORE INTO configs VALUES (?, ?)",
                (key, json.dumps(config.to_dict(), sort_keys=True)),
            )
        return key

    def configs(self) -> dict[str, dict]:
        """Every configuration in the store, by key."""
        return {k: json.loads(j) for k, j in self._db.execute("SELECT config_key, json FROM configs")}

    # ----------------------------------------------------------------- flights
    def get_many(self, config_key: str, gaits: Iterable[Sequence[float]]) -> dict[str, Outcome]:
        """Stored outcomes of those gaits that are in the store, by gait key.

        Rows with a transient cause (:data:`tiltcas.sweep.explore.TRANSIENT_CAUSES`) are ignored.
        """
        keys = list(dict.fromkeys(gait_key(g) for g in gaits))
        found: dict[str, Outcome] = {}
        for i in range(0, len(keys), 500):
            part = keys[i : i + 500]
            q = f"SELECT * FROM flights WHERE config_key = ? AND gait_key IN ({','.join('?' * len(part))})"
            for r in self._db.execute(q, (config_key, *part)):
                if r[7] not in TRANSIENT_CAUSES:
                    found[r[1]] = _outcome(r)
        return found

    def put_many(self, config_key: str, outcomes: Iterable[Outcome]) -> int:
        """Write outcomes in one transaction (replacing those of the same gait); return how many.

        Outcomes with a transient cause (:func:`tiltcas.sweep.explore.is_transient`) are skipped and
        not counted.
        """
        rows = [_row(config_key, o) for o in outcomes if not is_transient(o)]
        at, host = time.time(), socket.gethostname()
        with self._db:
            self._db.executemany(_INSERT, rows)
            self._db.executemany(
                "INSERT INTO writes VALUES (?, ?, ?, ?, ?, ?)",
                [(config_key, r[1], self.run, os.getpid(), host, at) for r in rows],
            )
        return len(rows)

    def writes_by_run(self, config_key: str) -> dict[str, dict]:
        """Flights of one configuration written by each run: ``{run: {"pid", "host", "flights"}}``.

        A flight written twice (by two runs, or twice by one) counts twice.
        """
        q = "SELECT run, pid, host, COUNT(*) FROM writes WHERE config_key = ? GROUP BY run, pid, host"
        return {
            r: {"pid": pid, "host": host, "flights": n}
            for r, pid, host, n in self._db.execute(q, (config_key,))
        }

    def written_twice(self, config_key: str) -> list[str]:
        """Gait keys of one configuration that were written more than once (computed twice)."""
        q = "SELECT gait_key FROM writes WHERE config_key = ? GROUP BY gait_key HAVING COUNT(*) > 1"
        return sorted(r[0] for r in self._db.execute(q, (config_key,)))

    def count(self, config_key: str | None = None) -> int:
        """Number of stored flights (of one configuration, or all)."""
        if config_key is None:
            return int(self._db.execute("SELECT COUNT(*) FROM flights").fetchone()[0])
        q = "SELECT COUNT(*) FROM flights WHERE config_key = ?"
        return int(self._db.execute(q, (config_key,)).fetchone()[0])

    def rows(self, config_key: str | None = None) -> list[tuple]:
        """All rows (of one configuration, or all), sorted by configuration and gait key."""
        if config_key is None:
            return list(self._db.execute("SELECT * FROM flights ORDER BY config_key, gait_key"))
        q = "SELECT * FROM flights WHERE config_key = ? ORDER BY gait_key"
        return list(self._db.execute(q, (config_key,)))

    def export_parquet(self, path: str | Path, config_key: str | None = None) -> Path:
        """Write the flights (of one configuration, or all) to a Parquet file.

        Raises
        ------
        StoreError
            If ``pyarrow`` is not installed.
        """
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise StoreError("Parquet export needs pyarrow: pip install 'tiltcas[sweeps]'") from None
        rows = self.rows(config_key)
        table = pa.table({c: [r[i] for r in rows] for i, c in enumerate(COLUMNS)})
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)
        return path
