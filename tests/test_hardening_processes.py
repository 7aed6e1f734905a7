"""Issue 12, item 6: killed runs leave no live workers; runs sharing a store never duplicate work.

Each test starts real ``tiltcas`` processes and kills them with SIGKILL. Every wait is a
poll against a generous deadline (the machine may be loaded) that returns as soon as the
condition holds (so the tests stay quick on a quiet machine), and every assertion is about
a state, not a duration. Processes that a test started and that outlive it are killed by
their process id at the end of the test.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from tiltcas.sweep.atlas import atlas_points
from tiltcas.sweep.store import ResultStore

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc, SIGSTOP")

#: Generous deadlines (s): a spawn, an import of tiltcas or a Dask cluster start at load 15-30.
START_DEADLINE = 300.0
EXIT_DEADLINE = 120.0


def _stat(pid: int) -> tuple[int, str] | None:
    """(start time, state) of a process, None if there is none with that id."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return int(fields[19]), fields[0]


def _children(pid: int) -> list[int]:
    """Every descendant of a process (from /proc)."""
    parents: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            parents.setdefault(ppid, []).append(int(d))
    out, todo = [], [pid]
    while todo:
        for c in parents.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


class Tracked:
    """Processes identified by (pid, start time), so a reused pid never counts as alive."""

    def __init__(self, pids) -> None:
        self.ids = {p: s[0] for p in pids if (s := _stat(p)) is not None}

    def alive(self) -> list[int]:
        out = []
        for pid, start in self.ids.items():
            s = _stat(pid)
            if s is not None and s[0] == start and s[1] != "Z":  # a zombie has ended
                out.append(pid)
        return out

    def wait_gone(self, deadline: float) -> list[int]:
        end = time.monotonic() + deadline
        while (alive := self.alive()) and time.monotonic() < end:
            time.sleep(0.02)
        return alive

    def kill(self) -> None:
        for pid in self.alive():
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def _readline(stream, timeout: float) -> str:
    """One line of a child's output, or TimeoutError (the reader thread ends when the child does)."""
    pool = ThreadPoolExecutor(1)
    try:
        return pool.submit(stream.readline).result(timeout)
    finally:
        pool.shutdown(wait=False)


# ------------------------------------------------------------------ killed runs: no live workers
_HOLD = r"""
import os, sys, time
from pathlib import Path


def hold(directory):
    Path(directory, str(os.getpid())).write_text("")  # this worker is up and running a task
    time.sleep(600)


def wait_for(directory, n, deadline=300.0):
    end = time.monotonic() + deadline
    while len(os.listdir(directory)) < n and time.monotonic() < end:
        time.sleep(0.02)
"""

PROCESSES_SCRIPT = (
    _HOLD
    + r"""
if __name__ == "__main__":
    from tiltcas.sweep.executors import ProcessExecutor

    ex = ProcessExecutor(2)
    futures = [ex._pool.submit(hold, sys.argv[1]) for _ in range(2)]  # one task per worker
    wait_for(sys.argv[1], 2)
    print(*ex.worker_pids(), flush=True)
    time.sleep(600)
"""
)

DASK_SCRIPT = (
    _HOLD
    + r"""
if __name__ == "__main__":
    from tiltcas.sweep.executors import DaskExecutor

    ex = DaskExecutor(workers=2)  # a LocalCluster that tiltcas starts itself
    ex._client.wait_for_workers(2)
    workers = sorted(ex._client.scheduler_info()["workers"])
    futures = [ex._client.submit(hold, sys.argv[1], pure=False, workers=[w]) for w in workers]
    wait_for(sys.argv[1], 2)
    print(*sorted(ex._client.run(os.getpid).values()), flush=True)
    time.sleep(600)
"""
)


def _kill_run_and_watch(tmp_path: Path, script: str) -> None:
    (tmp_path / "up").mkdir()
    (tmp_path / "run.py").write_text(script)
    parent = subprocess.Popen(
        [sys.executable, str(tmp_path / "run.py"), str(tmp_path / "up")], stdout=subprocess.PIPE, text=True
    )
    tracked = Tracked([])
    try:
        workers = [int(p) for p in _readline(parent.stdout, START_DEADLINE).split()]
        busy = sorted(int(p) for p in os.listdir(tmp_path / "up"))
        tracked = Tracked(_children(parent.pid))  # the workers and any helper (resource tracker)
        assert len(workers) == 2 and sorted(workers) == busy, (workers, busy)
        assert set(workers) <= set(tracked.alive())
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait(EXIT_DEADLINE)
    try:
        alive = tracked.wait_gone(EXIT_DEADLINE)
        assert not alive, [Path(f"/proc/{p}/cmdline").read_text().replace("\0", " ") for p in alive]
    finally:
        tracked.kill()


def test_killed_processes_run_leaves_no_live_workers(tmp_path):
    _kill_run_and_watch(tmp_path, PROCESSES_SCRIPT)


@pytest.mark.slow
def test_killed_dask_run_leaves_no_live_workers(tmp_path):
    """LocalCluster workers exit when the pipe from their parent closes (distributed.process)."""
    pytest.importorskip("dask.distributed")
    _kill_run_and_watch(tmp_path, DASK_SCRIPT)


# ------------------------------------------------------------------ runs sharing one store
def _atlas(store: Path, out: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "tiltcas",
        "atlas",
        "--case",
        "0",
        "0",
        "--resolution",
        "0.25",
        "--margin",
        "0",
        "--duration",
        "2",
        "--backend",
        "sx",
        "--executor",
        "serial",
        "--batch",
        "1",
        "--chunk",
        "1",
        "--store",
        str(store),
        "--out",
        str(out),
        "--no-figures",
        "--no-progress",
        "--json",
    ]


def _writers(store: Path) -> dict[int, int]:
    """Flights written per process id, read from the store's provenance table."""
    import sqlite3

    try:
        with sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=1) as db:
            return dict(db.execute("SELECT pid, COUNT(*) FROM writes GROUP BY pid").fetchall())
    except sqlite3.Error:
        return {}


def _wait_for(condition, deadline: float = START_DEADLINE):
    end = time.monotonic() + deadline
    while not (value := condition()):
        assert time.monotonic() < end, "timed out"
        time.sleep(0.02)
    return value


@pytest.mark.slow
def test_three_runs_of_one_configuration_on_one_store_compute_each_flight_once(tmp_path):
    """Three runs of one configuration start at once on one brand-new store. The one that gets
    the configuration's lock computes part of the grid and is killed; of the two that were
    waiting, one takes over the rest and the other waits for it and computes nothing. Read
    from the store's provenance: flights per run, their total, no flight computed twice."""
    store = tmp_path / "s.sqlite"
    n = len(atlas_points(0.25, 0.0))
    procs = [
        subprocess.Popen(
            _atlas(store, tmp_path / f"out{i}"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for i in range(3)
    ]
    try:
        first_pid = _wait_for(lambda: next((p for p, k in _writers(store).items() if k >= 3), None))
        first = next(p for p in procs if p.pid == first_pid)
        os.kill(first.pid, signal.SIGSTOP)  # mid-way, holding the configuration's lock
        _wait_for(lambda: (_stat(first.pid) or (0, "T"))[1] == "T")
        n_first = _writers(store)[first.pid]
        assert 3 <= n_first < n
        others = [p for p in procs if p is not first]
        for p in others:  # the one line each prints while it waits for the first run
            line = _readline(p.stderr, START_DEADLINE)
            assert "waiting for it" in line, line
        os.kill(first.pid, signal.SIGKILL)  # the kernel drops its lock: one of the others takes over
        first.wait(EXIT_DEADLINE)
        results = [p.communicate(timeout=START_DEADLINE) for p in others]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(EXIT_DEADLINE)
    assert [p.returncode for p in others] == [0, 0], [err for _, err in results]
    sims = sorted((json.loads(out)["simulations"] for out, _ in results), key=lambda d: d["computed"])
    with ResultStore(store) as st:
        key = sims[0]["config_key"]
        by_run = st.writes_by_run(key)
        assert st.written_twice(key) == [] and st.count(key) == n
    waited, took_over = sims
    by_pid = {w["pid"]: w["flights"] for w in by_run.values()}
    assert len(by_pid) == 2 and by_pid[first.pid] == n_first  # two runs wrote, the first and one other
    assert by_run[took_over["run"]]["flights"] == took_over["computed"] == n - n_first
    assert took_over["from_store"] == n_first and sum(by_pid.values()) == n
    assert waited["computed"] == 0 and waited["from_store"] == n and waited["run"] not in by_run


_SCHEDULER = r"""
import time
from dask.distributed import LocalCluster

if __name__ == "__main__":
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None, silence_logs=40)
    print(cluster.scheduler_address, flush=True)
    time.sleep(600)
"""

_CLIENT = r"""
import sys, time
from tiltcas.sweep.executors import DaskExecutor

if __name__ == "__main__":
    ex = DaskExecutor(address=sys.argv[1])  # the user's cluster
    futures = ex._client.map(time.sleep, [5.0] * 20, pure=False)
    while sum(f.status == "finished" for f in futures) < 1:
        time.sleep(0.05)
    print("running", flush=True)
    time.sleep(600)
"""


@pytest.mark.skipif(
    os.environ.get("TILTCAS_DASK_EXTERNAL") != "1", reason="about 30 s; TILTCAS_DASK_EXTERNAL=1 runs it"
)
def test_a_killed_client_of_an_external_cluster_leaves_the_cluster_and_drops_its_tasks(tmp_path):
    """What docs/cli.md says of --dask-address, checked: the cluster lives on, the tasks go."""
    pytest.importorskip("dask.distributed")
    from dask.distributed import Client

    (tmp_path / "scheduler.py").write_text(_SCHEDULER)
    (tmp_path / "client.py").write_text(_CLIENT)
    cluster = subprocess.Popen(
        [sys.executable, str(tmp_path / "scheduler.py")], stdout=subprocess.PIPE, text=True
    )
    tracked = Tracked([])
    try:
        address = _readline(cluster.stdout, START_DEADLINE).strip()
        run = subprocess.Popen(
            [sys.executable, str(tmp_path / "client.py"), address], stdout=subprocess.PIPE, text=True
        )
        assert _readline(run.stdout, START_DEADLINE).strip() == "running"
        tracked = Tracked([cluster.pid, *_children(cluster.pid)])
        with Client(address, timeout="60s") as observer:

            def tasks(dask_scheduler):
                return len(dask_scheduler.tasks)

            assert observer.run_on_scheduler(tasks) >= 19
            run.kill()
            run.wait(EXIT_DEADLINE)
            _wait_for(lambda: observer.run_on_scheduler(tasks) == 0, EXIT_DEADLINE)
            assert set(tracked.alive()) == set(tracked.ids)  # the scheduler and its worker live on
    finally:
        cluster.kill()
        cluster.wait(EXIT_DEADLINE)
        tracked.wait_gone(EXIT_DEADLINE)
        tracked.kill()
