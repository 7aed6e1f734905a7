"""Two runs on one ``--out``: the second is refused before its work, naming the first.

Before, two ``atlas`` runs on one new folder both flew everything; the loser then found
the winner's ``atlas.csv`` and exited 2 saying it "was not written by tiltcas" (false).
Now ``atlas`` claims its folder (a lock file created with ``O_EXCL``,
:meth:`tiltcas.outputs.OutputDir.claim`) before the first flight.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from tiltcas.cli import main
from tiltcas.errors import OutputError
from tiltcas.outputs import LOCK_NAME, MANIFEST_NAME, prepare_dir, read_lock

ATLAS = ["atlas", "--case", "0", "0", "--resolution", "1.2", "--margin", "0", "--duration", "0.5"]
ATLAS += [
    "--settle-window",
    "0.5",
    "--backend",
    "sx",
    "--executor",
    "serial",
    "--no-progress",
    "--no-figures",
]

HOLD = """
import sys, time
from tiltcas.outputs import prepare_dir
out = prepare_dir(sys.argv[1], claim="tiltcas atlas")
print("held", flush=True)
time.sleep(600)
"""


def _holder(folder):
    """A process that claims ``folder`` and sleeps; returns it once it holds the lock."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    p = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, env=env, text=True
    )
    assert p.stdout.readline().strip() == "held"
    return p


def test_second_run_is_refused_before_any_flight_naming_the_first(tmp_path, capsys, monkeypatch):
    out = tmp_path / "new"
    p = _holder(out)
    try:
        import tiltcas.sweep.atlas as atlas_module

        def no_flight(*a, **k):
            raise AssertionError("the refused run flew")

        monkeypatch.setattr(atlas_module, "atlas", no_flight)
        code = main([*ATLAS, "--store", str(tmp_path / "s.sqlite"), "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2, err
        assert f"in use by another tiltcas run: pid {p.pid} (tiltcas atlas)" in err, err
        assert "was not written by tiltcas" not in err
        assert sorted(q.name for q in out.iterdir()) == [LOCK_NAME]  # the refused run wrote nothing
        info = read_lock(out)
        assert info["pid"] == p.pid and info["command"] == "tiltcas atlas"
    finally:
        p.kill()
        p.wait()


def test_a_killed_runs_lock_is_taken_over_and_a_finished_run_leaves_none(tmp_path, capsys):
    out = tmp_path / "atlas"
    p = _holder(out)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert (out / LOCK_NAME).is_file() and read_lock(out) is None  # left behind, recognised as dead
    code = main([*ATLAS, "--store", str(tmp_path / "s.sqlite"), "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    names = sorted(q.name for q in out.iterdir())
    assert LOCK_NAME not in names and MANIFEST_NAME in names and "atlas.csv" in names
    manifest = json.loads((out / MANIFEST_NAME).read_text())["files"]
    assert LOCK_NAME not in manifest
    # the same folder again, in the same process: the first run released it
    assert main([*ATLAS, "--store", str(tmp_path / "s.sqlite"), "--out", str(out)]) == 0


def test_a_failed_claimed_run_releases_the_folder_and_removes_it_if_empty(tmp_path):
    out = tmp_path / "fresh"
    d = prepare_dir(out, claim="test")
    assert (out / LOCK_NAME).is_file() and read_lock(out)["pid"] == os.getpid()
    with pytest.raises(OutputError, match=f"pid {os.getpid()} \\(test\\)"):
        prepare_dir(out, claim="again")  # held by this very run
    del d  # a command that raised drops its OutputDir
    assert not out.exists()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SIGSTOP")
def test_two_real_atlas_runs_on_one_new_folder(tmp_path):
    """End to end: the first is held (SIGSTOP) once it has the folder; the second exits 2 at once.

    The first then continues and completes: its lock outlived the pause, nothing of it was lost.
    """
    out, store = tmp_path / "both", tmp_path / "s.sqlite"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    argv = [sys.executable, "-m", "tiltcas", *ATLAS, "--store", str(store), "--out", str(out)]
    first = subprocess.Popen(argv, env=env, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while read_lock(out) is None:
            assert first.poll() is None and time.monotonic() < deadline, first.stderr.read()
            time.sleep(0.01)
        os.kill(first.pid, signal.SIGSTOP)
        second = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
        assert second.returncode == 2, second.stderr
        assert f"pid {first.pid} (tiltcas atlas)" in second.stderr and "Traceback" not in second.stderr
        assert not (out / "atlas.csv").exists()  # the second wrote nothing either
        os.kill(first.pid, signal.SIGCONT)
        assert first.wait(timeout=600) == 0, first.stderr.read()
        assert (out / "atlas.csv").is_file() and not (out / LOCK_NAME).exists()
    finally:
        if first.poll() is None:
            os.kill(first.pid, signal.SIGCONT)
            first.kill()
            first.wait()
