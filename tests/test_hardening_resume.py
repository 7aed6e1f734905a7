"""``reproduce`` resumes in a folder where its own first stage was interrupted.

Before, the manifest was written only after the first stage: a run stopped (Ctrl-C or
SIGKILL) inside it left ``DIR/store`` and no manifest, and the next run refused the
folder as "not written by tiltcas" unless ``--force``. The manifest is now written first,
and the stores of an interrupted stage are entered in it.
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
from tiltcas.outputs import MANIFEST_NAME

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX signals")

#: A stage that flies (sweeps with a results store) for longer than a moment.
SLOW = [sys.executable, "-m", "tiltcas", "reproduce", "--quick", "--only", "admissible", "--no-progress"]


def _default_sigint() -> None:
    """In the child before exec: SIGINT as a terminal's shell leaves it (a test runner started in
    the background inherits it ignored, and a program started with SIGINT ignored keeps it so)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _interrupt_in_first_stage(out, sig):
    """Start reproduce, wait until its first stage has created its store, send ``sig``; exit status."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    p = subprocess.Popen(
        [*SLOW, "--out", str(out)], env=env, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint
    )
    try:
        deadline = time.monotonic() + 300
        while not any((out / "store").glob("*.sqlite")):
            assert p.poll() is None and time.monotonic() < deadline, p.stderr.read()
            time.sleep(0.02)
        os.kill(p.pid, sig)
        return p.wait(timeout=120), p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["ctrl-c", "sigkill"])
def test_a_run_interrupted_in_its_first_stage_is_resumed_without_force(tmp_path, capsys, sig):
    out = tmp_path / "repro"
    code, err = _interrupt_in_first_stage(out, sig)
    # Ctrl-C: exit status 130, or the end by SIGINT itself, which a shell reports as 128 + 2 = 130
    # too (Python ends that way when the interrupt lands while the interpreter shuts down, after
    # the one-line message); the message must be there and be one line.
    if sig == signal.SIGINT:
        assert code in (130, -signal.SIGINT), err
        assert err.strip().splitlines()[-1] == "tiltcas reproduce: interrupted", err
        assert "Traceback" not in err, err
    else:
        assert code == -signal.SIGKILL, err
    assert (out / MANIFEST_NAME).is_file()  # written before the first stage
    if sig == signal.SIGINT:  # the interrupted stage's store is tiltcas's, in the manifest
        files = json.loads((out / MANIFEST_NAME).read_text())["files"]
        assert "store/admissible.sqlite" in files
    code = main(["reproduce", "--quick", "--only", "derivation", "--no-progress", "--out", str(out)])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    assert "not written by tiltcas" not in cap.err and (out / "report.md").is_file()
