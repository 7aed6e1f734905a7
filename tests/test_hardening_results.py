"""Hardening, round 3 (issue 28, item 2): an error inside a flight is an error, not a verdict.

A flight that raises (a bug or the environment: ``TILTCAS_VECTORIZE=bogus``, an overflow,
out of memory) ends the sweep command with exit 1, its count and the first message on
stderr; no store (SQLite, nor the 4-D atlas' Parquet tiles) keeps it as a result; the
verdicts computed beside it are kept; and a rerun computes only what failed. Tiny
settings: one case, resolution 1.3, 1 s flights, the ``sx`` backend, the serial executor.
"""

from __future__ import annotations

import json

import pytest

from tiltcas.cli import main
from tiltcas.errors import ParameterError
from tiltcas.flight.simulator import Simulator
from tiltcas.model.params import SimulationConfig, StabilityCriteria
from tiltcas.sweep.explore import SweepConfig, direction, explore, simulate_gaits

BAD = (0.0, 0.0, 0.0, 0.0)  # the gait whose flight raises
FAST = ["--duration", "1", "--settle-window", "1", "--backend", "sx", "--executor", "serial", "--no-progress"]
ONE_SECOND = SweepConfig(
    simulation=SimulationConfig(duration=1.0), criteria=StabilityCriteria(settle_window=1.0), backend="sx"
)


@pytest.fixture
def broken(monkeypatch):
    """Make every batch that holds ``BAD`` raise, as a bug or a broken environment does
    (whether it is flown for its results or, as sweeps fly, for its verdicts)."""
    state = {"on": True, "flown": []}

    def faulty(original):
        def fly(self, gaits, *a, **k):
            if state["on"] and any(tuple(map(float, g)) == BAD for g in gaits):
                raise RuntimeError("injected fault\nsecond line")
            state["flown"] += [tuple(map(float, g)) for g in gaits]
            return original(self, gaits, *a, **k)

        return fly

    monkeypatch.setattr(Simulator, "run_batch", faulty(Simulator.run_batch))
    monkeypatch.setattr(Simulator, "verdicts", faulty(Simulator.verdicts))
    return state


def run_cli(capsys, argv):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_an_error_in_an_atlas_exits_1_stores_the_verdicts_and_the_rerun_computes_it(tmp_path, capsys, broken):
    store = str(tmp_path / "s.sqlite")
    argv = ["atlas", "--case", "0", "0", "--resolution", "1.3", "--no-figures", "--store", store, *FAST]
    code, out, err = run_cli(capsys, [*argv, "--out", str(tmp_path / "a")])
    assert code == 1, err
    assert "tiltcas atlas: error: 1 of 5 flights raised an error" in err
    assert "the first: RuntimeError: injected fault second line" in err and "\n" not in err.strip()
    assert out == "" and not (tmp_path / "a" / "atlas.json").exists()  # no verdict built on it
    from tiltcas.sweep.store import ResultStore

    with ResultStore(store) as st:
        assert st.count() == 4 and all(r[7] != "simulation_error" for r in st.rows())
    broken["on"], broken["flown"] = False, []  # the environment is fixed
    code, out, err = run_cli(capsys, [*argv, "--out", str(tmp_path / "b"), "--json"])
    assert code == 0, err
    summary = json.loads(out)
    assert summary["simulations"]["computed"] == 1 and summary["simulations"]["from_store"] == 4
    assert broken["flown"] == [BAD]
    assert "simulation_error" not in (tmp_path / "b" / "atlas.csv").read_text()


def test_an_error_in_atlas4d_leaves_its_tile_unwritten_and_the_resume_computes_it(tmp_path, capsys, broken):
    import pyarrow.parquet as pq

    from tiltcas.sweep.atlas4d import Grid4D, _tile_path, done_tiles

    d = tmp_path / "a4"
    box = ["0", "0", "0", "1.3", "0", "0", "0", "0"]  # two tiles of one gait: alpha2 = 0, 1.3
    argv = ["atlas4d", "--resolution", "1.3", "--box", *box, "--out", str(d), *FAST]
    code, out, err = run_cli(capsys, argv)
    assert code == 1, err
    assert "tiltcas atlas4d: error: 1 of 2 flights raised an error" in err
    assert "1 tiles holding them not written, 1 tiles written" in err and "RuntimeError: injected" in err
    grid = Grid4D(1.3, (0, 0, 0, 1.3, 0, 0, 0, 0))
    assert done_tiles(d, grid) == {(0, 1)} and not _tile_path(d, 0, 0).exists()
    broken["on"], broken["flown"] = False, []
    code, out, err = run_cli(capsys, [*argv, "--json"])
    assert code == 0, err
    res = json.loads(out)
    assert (res["tiles_done_before"], res["tiles_computed"], res["flights"]) == (1, 1, 1)
    assert broken["flown"] == [BAD]
    causes = {
        c for i, j in grid.tiles() for c in pq.read_table(_tile_path(d, i, j)).column("cause").to_pylist()
    }
    assert "simulation_error" not in causes
    # A tile holding an error row (written by an older version) or unreadable is not done.
    table = pq.read_table(_tile_path(d, 0, 1))
    cause = table.column("cause").to_pylist()
    pq.write_table(
        table.set_column(table.column_names.index("cause"), "cause", [["simulation_error"] * len(cause)]),
        _tile_path(d, 0, 1),
    )
    _tile_path(d, 0, 0).write_bytes(b"not parquet")
    assert done_tiles(d, grid) == set()
    code, out, err = run_cli(capsys, [*argv, "--json"])
    assert code == 0 and json.loads(out)["tiles_computed"] == 2, err


def test_explore_raises_a_flight_error_instead_of_a_search_built_on_it(broken):
    from tiltcas.conditions.families import Case
    from tiltcas.sweep.explore import FlightError

    evaluate = lambda g: simulate_gaits(g, ONE_SECOND)  # noqa: E731 - the serial evaluator
    with pytest.raises(FlightError, match=r"1 of 1 flights .* RuntimeError: injected") as info:
        explore([Case("equal", 0.0, 0.0)], evaluate, 0.5, [direction("25")])
    assert info.value.count == 1 and info.value.total == 1
    assert broken["flown"] == []


def test_a_start_fails_as_a_verdict_only_when_the_gait_has_no_start(monkeypatch):
    from tiltcas.flight import starts as starts_mod

    def handing_back(exc):  # the batch of starts hands each gait's error back
        return lambda kind, gaits, vehicle: [exc for _ in gaits]

    def raising(exc):  # the batch itself fails
        def initial_states(*a, **k):
            raise exc

        return initial_states

    monkeypatch.setattr(starts_mod, "initial_states", handing_back(ParameterError("start", "trim", "a trim")))
    assert simulate_gaits([BAD], ONE_SECOND)[0].cause == "start_failed"
    monkeypatch.setattr(starts_mod, "initial_states", handing_back(MemoryError("no memory")))
    (out,) = simulate_gaits([BAD], ONE_SECOND)
    assert out.cause == "simulation_error" and out.detail == "MemoryError: no memory"
    monkeypatch.setattr(starts_mod, "initial_states", raising(MemoryError("no memory")))
    outs = simulate_gaits([BAD, BAD], ONE_SECOND)
    assert [o.cause for o in outs] == ["simulation_error"] * 2 and outs[1].detail == "MemoryError: no memory"


def test_a_flight_shorter_than_the_settling_window_is_refused_before_it_flies(capsys, monkeypatch):
    flown = []
    monkeypatch.setattr(Simulator, "run", lambda self, *a, **k: flown.append(a))
    monkeypatch.setattr(Simulator, "run_batch", lambda self, *a, **k: flown.append(a))
    monkeypatch.setattr(Simulator, "verdicts", lambda self, *a, **k: flown.append(a))
    code, out, err = run_cli(capsys, ["simulate", "--gait", "0", "0", "0", "0", "--duration", "0.05"])
    assert code == 2 and out == "" and flown == []
    assert "duration = 0.05 is not allowed" in err and "settle_window = 2 s" in err
    code, out, err = run_cli(
        capsys, ["atlas", "--case", "0", "0", "--resolution", "1.3", "--no-store", *FAST[:2]]
    )
    assert (
        code == 2 and "duration = 1.0 is not allowed" in err and "settle_window = 2 s" in err and flown == []
    )
    with pytest.raises(ParameterError, match=r"duration = 0\.5 .*settle_window = 2 s"):
        SweepConfig(simulation=SimulationConfig(duration=0.5))
    # A flight as long as its window is judged; so is a short one with a window to match.
    SweepConfig(simulation=SimulationConfig(duration=2.0))
    monkeypatch.undo()
    assert (
        main(["simulate", "--gait", "0", "0", "0", "0", "--duration", "0.05", "--settle-window", "0.05"]) == 0
    )


def test_a_tile_task_that_raises_is_retried_then_reported_not_resubmitted_forever(
    tmp_path, capsys, monkeypatch
):
    from tiltcas.sweep import atlas4d

    calls = []

    def broken_trim(*a, **k):
        calls.append(a)
        raise RuntimeError("trim broke")

    monkeypatch.setattr(atlas4d, "hover_trim_batch", broken_trim)
    box = ["0", "0", "0", "0", "0", "0", "0", "0"]  # one tile of one gait
    argv = ["atlas4d", "--resolution", "1.3", "--box", *box, "--out", str(tmp_path / "a4"), *FAST]
    code, out, err = run_cli(capsys, argv)
    assert code == 1 and "1 of 1 flights raised an error" in err and "RuntimeError: trim broke" in err
    assert len(calls) == 3 and "Traceback" not in err  # three attempts, then an error
    monkeypatch.undo()
    code, out, err = run_cli(capsys, [*argv, "--json"])
    assert code == 0 and json.loads(out)["tiles_computed"] == 1, err


def test_a_bad_tiltcas_vectorize_or_lanes_is_refused_before_any_flight_of_a_compiled_sweep(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.setenv("TILTCAS_VECTORIZE", "bogus")
    with pytest.raises(ParameterError, match="TILTCAS_VECTORIZE = 'bogus'"):
        SweepConfig(backend="compiled")
    SweepConfig(backend="sx")  # the sx backend does not read it
    d = tmp_path / "a4"
    argv = [
        "atlas4d",
        "--resolution",
        "1.3",
        "--box",
        *["0"] * 8,
        "--out",
        str(d),
        *FAST,
        "--backend",
        "compiled",
    ]
    code, out, err = run_cli(capsys, argv)
    assert code == 2 and "TILTCAS_VECTORIZE = 'bogus' is not allowed" in err and not d.exists()
    monkeypatch.delenv("TILTCAS_VECTORIZE")
    monkeypatch.setenv("TILTCAS_VECTOR_LANES", "0")  # flights per block of the vectorised C
    with pytest.raises(ParameterError, match="TILTCAS_VECTOR_LANES = '0'.*1 to 64"):
        SweepConfig(backend="compiled")
    code, out, err = run_cli(capsys, argv)
    assert code == 2 and "TILTCAS_VECTOR_LANES = '0' is not allowed" in err and not d.exists()
