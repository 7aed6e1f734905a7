"""The SQLite results store: round trip, keys, persistence, crash safety, Parquet export."""

from __future__ import annotations

import math
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from tiltcas.model.params import Gains
from tiltcas.sweep.explore import Outcome, SweepConfig, gait_key
from tiltcas.sweep.store import COLUMNS, ResultStore


def _plain(o: Outcome) -> tuple:
    """Outcome as a tuple with NaN replaced by None (NaN != NaN)."""

    def f(v):
        return None if isinstance(v, float) and math.isnan(v) else v

    return (
        o.gait,
        o.stable,
        o.cause,
        o.t_fail,
        o.detail,
        tuple(map(f, o.max_abs_attitude)),
        tuple(map(f, o.min_abs_varpi)),
        o.sign_change,
    )


OUTCOMES = [
    Outcome((0.0, 0.0, 0.0, 0.0), True, None, None, "", (0.0, 0.0, 0.0), (300.0, 300.0, 300.0, 300.0)),
    Outcome(
        (-0.1, 0.1, -0.2, 0.1),
        False,
        "not_settled",
        20.0,
        "|phi error| up to 0.5 rad",
        (0.5, 0.4, 2.6),
        (120.5, 250.0, 99.25, 310.0),
        False,
    ),
    Outcome((0.2, -1.5, 0.4, 1.5), False, "start_failed", None, "ParameterError: no trim"),
    Outcome(
        (-0.15, -0.1, 0.3, -0.1),
        False,
        "sign_change",
        4.65,
        "varpi4 = -1.2 rad/s",
        (0.9, 1.1, 0.3),
        (10.0, 20.0, 30.0, -1.2),
        True,
    ),
]


def test_round_trip_keeps_every_field(tmp_path):
    cfg = SweepConfig(backend="sx")
    with ResultStore(tmp_path / "s.sqlite") as st:
        key = st.register(cfg)
        assert key == cfg.key()
        assert st.put_many(key, OUTCOMES) == 4
        got = st.get_many(key, [o.gait for o in OUTCOMES])
    assert len(got) == 4
    for o in OUTCOMES:
        assert _plain(got[gait_key(o.gait)]) == _plain(o)


def test_lookup_is_by_configuration_and_canonical_gait(tmp_path):
    a = SweepConfig(backend="sx")
    b = SweepConfig(gains=Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3), backend="sx")
    with ResultStore(tmp_path / "s.sqlite") as st:
        ka, kb = st.register(a), st.register(b)
        st.put_many(ka, OUTCOMES[:2])
        assert st.get_many(kb, [o.gait for o in OUTCOMES]) == {}
        found = st.get_many(ka, [(0.0, -0.0, 1e-13, 0.0), (1.0, 1.0, 1.0, 1.0)])
        assert list(found) == [gait_key((0.0, 0.0, 0.0, 0.0))]
        st.put_many(ka, [Outcome((0.0, 0.0, 0.0, 0.0), False, "diverged", 1.0, "x")])  # replaces
        assert st.count(ka) == 2 and st.count(kb) == 0 and st.count() == 2
        assert st.get_many(ka, [(0, 0, 0, 0)])[gait_key((0, 0, 0, 0))].cause == "diverged"
        assert st.configs()[ka] == a.to_dict()


def test_transient_outcomes_are_never_stored_nor_reused(tmp_path):
    error = Outcome((0.3, 0.3, 0.3, 0.3), False, "simulation_error", None, "MemoryError: ")
    with ResultStore(tmp_path / "s.sqlite") as st:
        assert st.put_many("k", [*OUTCOMES, error]) == 4  # start_failed is a verdict, kept
        assert st.count("k") == 4 and gait_key(error.gait) not in st.get_many("k", [error.gait])
        with st._db:  # a row written by an older version that did store it
            st._db.execute(
                f"INSERT INTO flights VALUES ({','.join('?' * len(COLUMNS))})",
                ("k", gait_key(error.gait), *error.gait, 0, error.cause, None, error.detail, *(None,) * 7, 0),
            )
        assert st.count("k") == 5
        found = st.get_many("k", [error.gait, OUTCOMES[2].gait])
        assert list(found) == [gait_key(OUTCOMES[2].gait)]  # the old error row is ignored


def test_store_persists_across_reopening(tmp_path):
    path = tmp_path / "deep" / "dir" / "s.sqlite"
    with ResultStore(path) as st:
        st.put_many("k", OUTCOMES)
    with ResultStore(path) as st:
        assert st.count("k") == 4
        assert [r[1] for r in st.rows("k")] == sorted(gait_key(o.gait) for o in OUTCOMES)


def test_parquet_export_has_the_rows_of_the_store(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    with ResultStore(tmp_path / "s.sqlite") as st:
        st.put_many("k", OUTCOMES)
        rows = st.rows("k")
        path = st.export_parquet(tmp_path / "f.parquet", "k")
    table = pq.read_table(path)
    assert table.column_names == list(COLUMNS)
    assert [tuple(r.values()) for r in table.to_pylist()] == rows


_WRITER = """
import sys
from tiltcas.sweep.explore import Outcome
from tiltcas.sweep.store import ResultStore
st = ResultStore(sys.argv[1])
i = 0
while True:
    st.put_many("k", [Outcome((float(i), float(j), 0.0, 0.0), True) for j in range(50)])
    i += 1
"""


def test_sigkill_leaves_only_whole_batches(tmp_path):
    """Each batch is one transaction: a writer killed at any moment leaves no partial batch."""
    path = tmp_path / "s.sqlite"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            time.sleep(0.05)
            if path.exists():
                try:
                    n = sqlite3.connect(path).execute("SELECT COUNT(*) FROM flights").fetchone()[0]
                except sqlite3.Error:
                    continue
                if n >= 500:
                    break
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    with ResultStore(path) as st:
        n = st.count("k")
        assert n >= 500 and n % 50 == 0
        assert st._db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_provenance_counts_each_runs_writes_and_older_stores_get_it(tmp_path):
    path = tmp_path / "s.sqlite"
    with ResultStore(path) as a:
        a.put_many("k", OUTCOMES[:2])
        a.put_many("other", OUTCOMES[:1])
    with ResultStore(path) as b:
        b.put_many("k", OUTCOMES[1:3])  # OUTCOMES[1] a second time
        runs = b.writes_by_run("k")
        assert {r: w["flights"] for r, w in runs.items()} == {a.run: 2, b.run: 2} and a.run != b.run
        assert all(w["pid"] == os.getpid() for w in runs.values())
        assert b.written_twice("k") == [gait_key(OUTCOMES[1].gait)] and b.written_twice("other") == []
        assert b.count("k") == 3  # the flights table holds each gait once
        with b._db:
            b._db.execute("DROP TABLE writes")  # as a store of an older version
    with ResultStore(path) as c:  # the table is added on opening, the flights are kept
        assert c.count("k") == 3 and c.writes_by_run("k") == {}
        c.put_many("k", OUTCOMES[3:])
        assert {r: w["flights"] for r, w in c.writes_by_run("k").items()} == {c.run: 1}
