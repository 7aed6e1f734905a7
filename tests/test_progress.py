"""Progress on stderr below the commands: a first compile says so, a long flight has a bar.

A first compile ran 92 s without a word and one ``track`` flight 81 s. The builder now
says ``compiling <name> (first use, cached afterwards)...`` once a compile takes more than
a moment, and the engines advance a flight bar opened by the command; ``--no-progress``
(one switch for the whole command, :func:`tiltcas.progress.shown`) silences both.
"""

from __future__ import annotations

import shutil

import casadi as ca
import pytest

from tiltcas import progress
from tiltcas.cli import main

needs_cc = pytest.mark.skipif(
    not (shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")), reason="no C compiler"
)


def _function(name: str) -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function(name, [x], [ca.sin(x) * (ca.cos(x).T @ x)])


@needs_cc
def test_a_first_compile_says_so_and_a_cached_one_does_not(tmp_path, capsys, monkeypatch):
    from tiltcas.codegen.builder import build

    monkeypatch.delenv(progress.ENV_NO_PROGRESS, raising=False)
    monkeypatch.setattr(progress, "NOTICE_AFTER", 0.0)  # every compile "takes more than a moment"
    art = build([_function("tiltcas_progress_probe")], "tiltcas_progress_probe", build_dir=tmp_path)
    err = capsys.readouterr().err.splitlines()
    assert not art.cached
    assert err[0] == "tiltcas: compiling tiltcas_progress_probe (first use, cached afterwards)..."
    assert err[1].startswith(
        "tiltcas: compiling tiltcas_progress_probe (first use, cached afterwards): done in "
    )
    again = build([_function("tiltcas_progress_probe")], "tiltcas_progress_probe", build_dir=tmp_path)
    assert again.cached and capsys.readouterr().err == ""
    with progress.shown(False):  # --no-progress
        build([_function("tiltcas_progress_quiet")], "tiltcas_progress_quiet", build_dir=tmp_path)
    assert capsys.readouterr().err == ""


def test_a_quick_step_prints_nothing(capsys, monkeypatch):
    monkeypatch.delenv(progress.ENV_NO_PROGRESS, raising=False)
    with progress.slow_step("a step", after=60.0):
        pass
    assert capsys.readouterr().err == ""


def test_no_progress_switch_covers_the_command_and_its_workers_then_is_restored(monkeypatch, capsys):
    """``--no-progress`` is set for the whole command (and the environment of its workers)."""
    import tiltcas.cli.reproduce as reproduce_cli

    monkeypatch.delenv(progress.ENV_NO_PROGRESS, raising=False)
    seen = []

    def stage(name, out, quick, progress_flag):
        import os

        seen.append((progress.enabled(), os.environ.get(progress.ENV_NO_PROGRESS)))
        raise KeyboardInterrupt

    monkeypatch.setattr(reproduce_cli, "_run_stage", stage)
    assert main(["reproduce", "--only", "derivation", "--no-progress", "--out", "/tmp/unused-x"]) == 130
    assert main(["reproduce", "--only", "derivation", "--out", "/tmp/unused-x"]) == 130
    assert seen == [(False, "1"), (True, None)]
    assert progress.enabled()  # restored after the command
    monkeypatch.setenv(progress.ENV_NO_PROGRESS, "1")  # library use / CI: off without the option
    assert not progress.enabled()
    with progress.shown(True):
        assert not progress.enabled()
    capsys.readouterr()


@pytest.mark.parametrize("engine", ["simulator", "tracker"])
def test_a_flight_bar_follows_the_simulated_time(engine, capsys, monkeypatch):
    from tiltcas.model.params import SimulationConfig, StabilityCriteria

    monkeypatch.delenv(progress.ENV_NO_PROGRESS, raising=False)
    cfg = SimulationConfig(duration=2.0, chunk=0.5)
    seen = []
    monkeypatch.setattr(progress, "_ticker", progress._ticker)  # the context variable itself
    if engine == "simulator":
        from tiltcas.flight.simulator import Simulator

        def fly():
            return Simulator().run((0.0, 0.0, 0.0, 0.0), config=cfg)
    else:
        from tiltcas.track.reference import hover
        from tiltcas.track.tracker import Tracker

        tr = Tracker(hover(), "position", criteria=StabilityCriteria(settle_window=2.0))

        def fly():
            return tr.run(config=cfg)

    token = progress._ticker.set(lambda done, total: seen.append((round(done, 9), total)))
    try:
        fly()
    finally:
        progress._ticker.reset(token)
    done = [d for d, _ in seen]
    assert done == sorted(done) and sorted(set(done)) == [0.5, 1.0, 1.5, 2.0], done  # per chunk, to the end
    assert all(t == pytest.approx(2.0) for _, t in seen)
    capsys.readouterr()
    with progress.flight_bar(2.0, "simulate"):  # not a terminal (captured): no bar
        fly()
    assert "flown" not in capsys.readouterr().err
    monkeypatch.setattr(progress, "_is_terminal", lambda stream: True)
    with progress.flight_bar(2.0, "simulate"):
        fly()
    err = capsys.readouterr().err
    assert "simulate: 100%" in err and "2.00/2.00 s flown" in err
