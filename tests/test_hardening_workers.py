"""Worker processes and the Dask cluster of the 4-D atlas: killed, interrupted and closed cleanly.

* After SIGKILL of ``atlas4d --executor processes`` its workers and the multiprocessing
  resource tracker lived on (62 s later, 3 of 3 tries): its pool did not tie its workers
  to the parent. Every pool is now :func:`tiltcas.processes.process_pool`.
* Ctrl-C under ``--executor dask`` printed the nanny's traceback of each worker: the
  LocalCluster's workers now ignore the terminal's SIGINT and are closed in order.
* The LocalCluster left ``global.lock``, ``purge.lock`` and ``*.dirlock`` in
  ``$TMPDIR/dask-scratch-space``: its scratch folder is now tiltcas's own, removed at close.

Every wait polls against a generous deadline (the machine may be loaded) and returns as
soon as its condition holds; processes a test started are killed by their pid at its end.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

START_DEADLINE = 300.0
#: Seconds the kernel's PR_SET_PDEATHSIG (and the tracker's EOF) may take at a high load.
GONE_DEADLINE = 30.0
ATLAS4D = ["atlas4d", "--resolution", "0.1", "--duration", "5", "--workers", "2", "--backend", "sx"]
ATLAS4D += ["--no-progress"]


def _descendants(pid: int) -> dict[int, int]:
    """{pid: start time} of every descendant of ``pid`` (from /proc)."""
    parent, start = {}, {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            parent[int(d)], start[int(d)] = int(fields[1]), int(fields[19])
    out, todo = {}, [pid]
    while todo:
        p = todo.pop()
        for c, pp in parent.items():
            if pp == p and c not in out:
                out[c] = start[c]
                todo.append(c)
    return out


def _alive(procs: dict[int, int]) -> list[str]:
    """Command lines of the processes of ``procs`` still running (same pid and start time, no zombie)."""
    alive = []
    for pid, t0 in procs.items():
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            if int(fields[19]) == t0 and fields[0] != "Z":
                alive.append(Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " "))
        except OSError:
            continue
    return alive


def _ignores_sigint(pid: int) -> bool:
    """Whether the process ignores SIGINT (its SigIgn mask in /proc)."""
    with open(f"/proc/{pid}/status") as f:
        mask = next(int(ln.split()[1], 16) for ln in f if ln.startswith("SigIgn:"))
    return bool(mask & (1 << (signal.SIGINT - 1)))


def _kill(procs: dict[int, int]) -> None:
    for pid, t0 in procs.items():
        if _alive({pid: t0}):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def _default_sigint() -> None:
    """In the child before exec: SIGINT as a terminal's shell leaves it (a test runner started in
    the background inherits it ignored, and a program started with SIGINT ignored keeps it so)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(argv, tmp_path, **kw):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), "TMPDIR": str(tmp_path / "tmp")}
    (tmp_path / "tmp").mkdir(exist_ok=True)
    cmd = [sys.executable, "-m", "tiltcas", *argv, "--out", str(tmp_path / "atlas")]
    return subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint, **kw)


def _wait_workers(p, n: int, match: str) -> dict[int, int]:
    """Wait until ``p`` has ``n`` descendants whose command line contains ``match``; all its descendants."""
    end = time.monotonic() + START_DEADLINE
    while True:
        procs = _descendants(p.pid)
        if len([c for c in _alive(procs) if match in c]) >= n:
            return procs
        assert p.poll() is None, p.stderr.read()
        assert time.monotonic() < end, "the workers did not start"
        time.sleep(0.05)


def test_sigkilled_atlas4d_processes_leaves_no_worker_nor_resource_tracker(tmp_path):
    p = _start([*ATLAS4D, "--executor", "processes"], tmp_path)
    procs: dict[int, int] = {}
    try:
        procs = _wait_workers(p, 2, "spawn_main")
        time.sleep(1.0)  # the workers are at work (their initializer has run)
        procs = _descendants(p.pid)
        assert any("resource_tracker" in c for c in _alive(procs)), _alive(procs)
    finally:
        p.kill()
        p.wait()
    end = time.monotonic() + GONE_DEADLINE
    while (alive := _alive(procs)) and time.monotonic() < end:
        time.sleep(0.05)
    try:
        assert not alive, alive
    finally:
        _kill(procs)


@pytest.mark.slow
def test_ctrl_c_under_dask_is_one_line_exit_130_and_leaves_no_scratch(tmp_path):
    pytest.importorskip("dask.distributed")
    p = _start([*ATLAS4D, "--executor", "dask"], tmp_path, start_new_session=True)
    procs: dict[int, int] = {}
    try:
        procs = _wait_workers(p, 2, "spawn_main")  # the LocalCluster's worker processes
        end = time.monotonic() + START_DEADLINE
        while not list((tmp_path / "atlas").glob("data/*/*.parquet")):  # the workers are at work
            assert p.poll() is None and time.monotonic() < end, p.stderr.read()
            time.sleep(0.05)
        workers = [
            pid for pid, t0 in _descendants(p.pid).items() if "spawn_main" in " ".join(_alive({pid: t0}))
        ]
        # the cause, whatever the timing of the traceback: the workers never see the Ctrl-C
        assert len(workers) >= 2 and all(_ignores_sigint(pid) for pid in workers), workers
        os.killpg(p.pid, signal.SIGINT)  # the terminal's Ctrl-C: the whole process group
        code = p.wait(timeout=120)
        err = p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        _kill(procs)
    lines = [ln for ln in err.splitlines() if not ln.startswith("Dask dashboard")]
    assert code == 130 and lines == ["tiltcas atlas4d: interrupted"], err
    assert sorted(os.listdir(tmp_path / "tmp")) == []  # no scratch folder, no lock file left


def test_closing_a_local_cluster_removes_its_scratch_folder(tmp_path, monkeypatch):
    pytest.importorskip("dask.distributed")
    import tempfile

    from tiltcas.model.params import SimulationConfig, StabilityCriteria
    from tiltcas.sweep.executors import DaskExecutor
    from tiltcas.sweep.explore import SweepConfig

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    ex = DaskExecutor(workers=1)
    try:
        scratch = Path(ex._cluster.tiltcas_scratch)
        cfg = SweepConfig(
            simulation=SimulationConfig(duration=0.5),
            criteria=StabilityCriteria(settle_window=0.5),
            backend="sx",
        )
        ((_, (out,)),) = list(ex.run([[(0.0, 0.0, 0.0, 0.0)]], cfg))
        assert out.gait == (0.0, 0.0, 0.0, 0.0)
        locks = [f.name for f in scratch.rglob("*.lock")] + [f.name for f in scratch.rglob("*.dirlock")]
        assert "global.lock" in locks and any(n.startswith("worker-") for n in locks), locks
    finally:
        ex.close()
    assert list(tmp_path.iterdir()) == []
