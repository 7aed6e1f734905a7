"""Results store of the sweeps: one SQLite file, keyed by configuration and gait.

Why SQLite: it is in the standard library, a single file, and crash-safe. Every batch of
outcomes is written in one transaction (write-ahead log), so a sweep killed at any
moment, even with SIGKILL, leaves every batch it committed intact and nothing half
written; the next run finds them and computes only what is missing. Parquet (through
``pyarrow``, optional) is offered for export, for analysis in other tools.

Layout
------
``configs(config_key TEXT PRIMARY KEY, json TEXT)``
    The configuration of each key (:meth:`tiltcas.gait.SweepConfig.to_dict`).
``flights(config_key, gait_key, alpha1..alpha4, stable, cause, t_fail, detail, max_phi, max_theta, max_psi, min_varpi1..4, sign_change)``
    One :class:`tiltcas.gait.Outcome` per gait and configuration; primary key
    ``(config_key, gait_key)``.

Outcomes with a transient cause (:data:`tiltcas.gait.TRANSIENT_CAUSES`: the simulator
raised, which says nothing about the gait) are never written, and rows with such a
cause written by an older version are ignored on lookup, so a rerun simulates them again.

Only one process writes (the one running the sweep; workers return their outcomes to
it), so no locking between writers is needed.
"""

from __future__ import annotations

import json
import math
import sqlite3
from collections.abc import Iterable, Sequence
from pathlib import Path

from tiltcas.errors import TiltcasError
from tiltcas.gait import TRANSIENT_CAUSES, Outcome, SweepConfig, gait_key, is_transient

__all__ = ["ResultStore", "StoreError", "COLUMNS"]

#: Columns of the ``flights`` table, in order.
COLUMNS: tuple[str, ...] = (
    "config_key",
    "gait_key",
    "alpha1",
    "alpha2",
    "alpha3",
    "alpha4",
    "stable",
    "cause",
    "t_fail",
    "detail",
    "max_phi",
    "max_theta",
    "max_psi",
    "min_varpi1",
    "min_varpi2",
    "min_varpi3",
    "min_varpi4",
    "sign_change",
)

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
"""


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
        self.path = str(path)
        try:
            if self.path != ":memory:":
                Path(self.path).parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(self.path, timeout=60.0)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(_SCHEMA)
        except (sqlite3.Error, OSError) as exc:
            raise StoreError(f"cannot open results store {self.path!r}: {exc}") from None

    def close(self) -> None:
        """Close the file."""
        self._db.close()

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

        Rows with a transient cause (:data:`tiltcas.gait.TRANSIENT_CAUSES`) are ignored.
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

        Outcomes with a transient cause (:func:`tiltcas.gait.is_transient`) are skipped and
        not counted.
        """
        rows = [_row(config_key, o) for o in outcomes if not is_transient(o)]
        with self._db:
            self._db.executemany(_INSERT, rows)
        return len(rows)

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
