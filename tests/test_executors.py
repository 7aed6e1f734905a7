"""Executors and runner: identical results everywhere, store reuse, resuming after SIGKILL, CLI."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections import Counter

import pytest

from tiltcas.cli import main
from tiltcas.conditions.families import family
from tiltcas.errors import ParameterError
from tiltcas.model.params import Gains, SimulationConfig, StabilityCriteria
from tiltcas.sweep import explore as gait_mod
from tiltcas.sweep.atlas import atlas, atlas_points
from tiltcas.sweep.executors import EXECUTORS, Runner, SerialExecutor, make_executor
from tiltcas.sweep.explore import FlightError, SweepConfig, explore, simulate_gaits
from tiltcas.sweep.store import ResultStore

HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)
CASES = [*family("half").cases()[:2], family("negative").cases()[4]]
CONFIG = SweepConfig(gains=HURWITZ)


def _atlas_rows(path, executor):
    with ResultStore(path) as st:
        runner = Runner(CONFIG, executor, st, chunk=4, progress=False)
        try:
            grid = atlas(CASES, runner, 0.5, 0.0)
        finally:
            executor.close()
        return st.rows(runner.key), grid, runner


@pytest.mark.slow
def test_serial_processes_and_dask_store_identical_results(tmp_path):
    pytest.importorskip("dask.distributed")
    n = len(CASES) * len(atlas_points(0.5, 0.0))
    ref_rows, ref_grid, r0 = _atlas_rows(tmp_path / "serial.sqlite", SerialExecutor())
    assert r0.computed == n and len(ref_rows) == n
    assert 0 < sum(o.stable for g in ref_grid for o in g.outcomes) < n  # both verdicts occur
    for name in ("processes", "dask"):
        rows, grid, runner = _atlas_rows(tmp_path / f"{name}.sqlite", make_executor(name, workers=2))
        assert runner.computed == n
        assert rows == ref_rows, name  # every stored column, bit for bit
        assert [g.causes for g in grid] == [g.causes for g in ref_grid]


def test_compiled_rows_are_the_same_bits_for_any_batch_executor_and_worker_count(tmp_path):
    """The vectorised C (batch >= VECTOR_MIN_BATCH) and CasADi's scalar C (small batches),
    one process or two workers: every stored column the same (one atan2 for every path)."""
    import shutil

    import numpy as np

    from tiltcas.codegen.backend import VECTOR_MIN_BATCH
    from tiltcas.sweep.executors import ProcessExecutor

    if not (shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")):
        pytest.skip("no C compiler on PATH")
    rng = np.random.default_rng(4)
    gaits = [tuple(float(a) for a in g) for g in rng.uniform(-1.0, 1.0, size=(36, 4))]
    sim = SimulationConfig(duration=2.0)
    crit = StabilityCriteria(settle_window=1.0)
    runs = [
        (
            "serial, one batch of 36",
            SweepConfig(gains=HURWITZ, simulation=sim, criteria=crit, backend="compiled", batch=36),
            36,
        ),
        (
            "serial, batches of 5",
            SweepConfig(gains=HURWITZ, simulation=sim, criteria=crit, backend="compiled", batch=5),
            36,
        ),
        (
            "2 workers, batches of 18",
            SweepConfig(gains=HURWITZ, simulation=sim, criteria=crit, backend="compiled", batch=18),
            18,
        ),
    ]
    assert runs[0][1].batch >= VECTOR_MIN_BATCH > runs[1][1].batch
    found = []
    for i, (name, config, chunk) in enumerate(runs):
        executor = ProcessExecutor(2) if "workers" in name else SerialExecutor()
        with ResultStore(tmp_path / f"{i}.sqlite") as st:
            runner = Runner(config, executor, st, chunk=chunk, progress=False)
            try:
                outcomes = runner(gaits)
            finally:
                executor.close()
            found.append((name, st.rows(runner.key), outcomes))
    ends = [2.0 if o.t_fail is None else o.t_fail for o in found[0][2]]
    assert sum(t < 1.5 for t in ends) >= 5 and sum(t >= 2.0 - 1e-9 for t in ends) >= 5  # both kinds
    for name, rows, _ in found[1:]:
        assert rows == found[0][1], name


def test_runner_reuses_the_store_and_simulates_duplicates_once(tmp_path):
    config = SweepConfig(simulation=SimulationConfig(duration=2.0))
    gaits = [(0.0, 0.0, 0.0, 0.0), (0.0, 0.1, 0.0, -0.1), (0.0, -0.0, 0.0, 0.0), (0.1, 0.0, 0.2, 0.0)]
    with ResultStore(tmp_path / "s.sqlite") as st:
        r1 = Runner(config, SerialExecutor(), st, progress=False)
        first = r1(gaits)
        assert r1.computed == 3 and r1.reused == 0 and st.count(r1.key) == 3
        assert first[0] == first[2]
        r2 = Runner(config, SerialExecutor(), st, progress=False)
        again = r2(gaits[::-1])
        assert r2.computed == 0 and r2.reused == 3
        assert [o.gait for o in again] == [o.gait for o in first[::-1]]
        direct = simulate_gaits(gaits[:2], config)
        summary = [(o.cause, o.t_fail, o.detail) for o in direct]
        assert summary == [(o.cause, o.t_fail, o.detail) for o in first[:2]]


class _Reversed(SerialExecutor):
    """Yields the chunks last first, as a pool that finishes them out of order."""

    def run(self, chunks, config):
        yield from reversed(list(super().run(chunks, config)))


def test_runner_gives_each_gait_its_own_outcome_whatever_order_the_chunks_come_back(tmp_path):
    config = SweepConfig(
        simulation=SimulationConfig(duration=1.0), criteria=StabilityCriteria(settle_window=0.5), backend="sx"
    )
    gaits = [(0.0, 0.1 * k, 0.0, -0.05 * k) for k in range(7)] + [
        (0.0, 0.1, 0.0, -0.05),
        (0.0, 0.6, 0.0, -0.3),
    ]
    direct = {gait_mod.gait_key(o.gait): o for o in simulate_gaits(gaits, config)}
    assert len({(o.cause, o.t_fail) for o in direct.values()}) >= 3  # outcomes that tell gaits apart
    with ResultStore(tmp_path / "s.sqlite") as st:
        st.put_many(
            Runner(config, SerialExecutor(), st, progress=False).key, [direct[gait_mod.gait_key(gaits[2])]]
        )
        r = Runner(config, _Reversed(), st, chunk=2, progress=False)
        out = r(gaits)
        assert r.computed == 6 and r.reused == 1  # 7 distinct gaits, one of them stored
    assert [gait_mod.gait_key(o.gait) for o in out] == [gait_mod.gait_key(g) for g in gaits]
    assert out == [direct[gait_mod.gait_key(g)] for g in gaits]


def test_remembered_gait_keys_are_gait_key_and_bad_gaits_still_raise():
    import numpy as np

    from tiltcas.sweep.executors import _key

    for g in [(0.1, -0.0, 0.3, 1.25), (0.1, 0.0, 0.3, 1.25), (1e-10, -2e-10, 0.5, -0.5)]:
        assert _key(g) == _key(g) == gait_mod.gait_key(g) == gait_mod.gait_key(list(g))
    assert _key(tuple(np.float64(a) for a in (0.1, 0.2, 0.3, 0.4))) == gait_mod.gait_key((0.1, 0.2, 0.3, 0.4))
    for bad in [(True, 0.0, 0.0, 0.0), (float("nan"), 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), "0.1,0.2,0.3,0.4"]:
        for _ in range(2):  # an error is never remembered as a key
            with pytest.raises(ParameterError):
                _key(bad)


def test_a_simulation_error_is_reported_not_stored_and_the_rerun_recomputes_it(tmp_path, monkeypatch):
    short = StabilityCriteria(settle_window=1.0)  # judged over the whole 1 s flight
    config = SweepConfig(simulation=SimulationConfig(duration=1.0), criteria=short, backend="sx")
    gaits = [(0.0, 0.0, 0.0, 0.0), (0.0, 0.1, 0.0, 0.1), (0.1, 0.0, 0.2, 0.0)]
    bad = gaits[1]
    sim = gait_mod._simulator(config)
    original = sim.verdicts  # what a sweep flies its batches with
    simulated: Counter = Counter()
    broken = {"on": True}

    def flaky(batch, *a, **k):
        if broken["on"] and any(tuple(g) == bad for g in batch):
            raise MemoryError("transient")
        out = original(batch, *a, **k)
        simulated.update(tuple(g) for g in batch)
        return out

    monkeypatch.setattr(sim, "verdicts", flaky)
    with ResultStore(tmp_path / "s.sqlite") as st:
        r1 = Runner(config, SerialExecutor(), st, progress=False)
        with pytest.raises(FlightError, match=r"1 of 3 flights .* MemoryError: transient"):
            r1(gaits)  # an error, reported once every flight was tried
        assert r1.computed == 3 and st.count(r1.key) == 2  # reported, not stored
        assert simulated == Counter({gaits[0]: 1, gaits[2]: 1})
        stored = st.get_many(r1.key, gaits)
        first = [stored.get(gait_mod.gait_key(g)) for g in gaits]
        assert (
            first[1] is None and first[0].cause != "simulation_error" and first[2].cause != "simulation_error"
        )
        broken["on"] = False  # the error was transient
        r2 = Runner(config, SerialExecutor(), st, progress=False)
        again = r2(gaits)
        assert r2.computed == 1 and r2.reused == 2 and st.count(r2.key) == 3
        assert simulated == Counter({gaits[0]: 1, gaits[1]: 1, gaits[2]: 1})
        assert again[1].cause != "simulation_error" and again[1].gait == bad
        assert again[0] == first[0] and again[2] == first[2]


def test_exploration_through_the_runner_counts_each_gait_once(tmp_path):
    config = SweepConfig(simulation=SimulationConfig(duration=2.0))
    cases = family("equal").cases()[2:3]
    with ResultStore(tmp_path / "s.sqlite") as st:
        r = Runner(config, SerialExecutor(), st, progress=False)
        res = explore(cases, r, 0.5)
        assert r.computed == st.count(r.key) == len({o.gait for o in r._memory.values()})
        assert all(e.n_evaluated >= 1 for e in res)


def test_unknown_executor_is_a_parameter_error():
    assert EXECUTORS == ("serial", "processes", "dask")
    with pytest.raises(ParameterError):
        make_executor("threads")


def test_cli_explore_json_contract(capsys):
    code = main(
        [
            "explore",
            "--case",
            "0",
            "0",
            "--resolution",
            "0.5",
            "--duration",
            "2",
            "--executor",
            "serial",
            "--no-store",
            "--no-progress",
            "--json",
        ]
    )
    assert code == 0
    d = json.loads(capsys.readouterr().out)
    assert {"config", "config_key", "resolution", "method", "simulations", "seconds", "cases"} <= set(d)
    (case,) = d["cases"]
    assert case["label"] == "equal (0, 0)"
    assert [x["direction"] for x in case["directions"]] == ["23", "24", "25"]
    for x in case["directions"]:
        assert {"alpha2M", "cause", "propeller", "t_fail", "detail", "reached_end", "n_evaluated"} <= set(x)
    assert d["config"]["start"] == "paper" and d["config"]["simulation"]["duration"] == 2.0


def test_cli_bad_resolution_exits_2_with_one_line(capsys):
    code = main(["explore", "--case", "0", "0", "--resolution", "0.07", "--executor", "serial", "--no-store"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "resolution" in err


def _atlas_cmd(store, out):
    return [
        "atlas",
        "--family",
        "half",
        "--resolution",
        "0.25",
        "--start",
        "trim",
        "--kp",
        "3",
        "3",
        "1",
        "--executor",
        "serial",
        "--batch",
        "1",
        "--chunk",
        "2",
        "--store",
        str(store),
        "--out",
        str(out),
        "--no-figures",
        "--no-progress",
        "--json",
    ]


@pytest.mark.slow
def test_sweep_killed_with_sigkill_resumes_and_recomputes_nothing(tmp_path, capsys):
    store, out = tmp_path / "s.sqlite", tmp_path / "atlas"
    total = 5 * len(atlas_points(0.25, 0.1))
    proc = subprocess.Popen(
        [sys.executable, "-m", "tiltcas", *_atlas_cmd(store, out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    n_killed = 0
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
            try:
                n_killed = sqlite3.connect(store).execute("SELECT COUNT(*) FROM flights").fetchone()[0]
            except sqlite3.Error:
                continue
            if n_killed >= 40:
                break
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    with ResultStore(store) as st:
        n_before = st.count()
    assert 40 <= n_before < total, "the sweep must be killed mid-way"
    assert main(_atlas_cmd(store, out)) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["simulations"]["from_store"] == n_before
    assert d["simulations"]["computed"] == total - n_before
    with ResultStore(store) as st:
        assert st.count() == total
    assert main(_atlas_cmd(store, out)) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["simulations"]["computed"] == 0 and d["simulations"]["from_store"] == total
    # Regression snapshot (the code's own output). Independent check of its reason, (0.2, 0.4) has
    # no feasible hover trim in the triangle: tests/test_claims_verdicts.py, trim typed from Eqs. (1)-(5).
    assert d["agree"] == 5  # trim start: (0.2, 0.4) has no feasible trim, the others hold the triangle


@pytest.mark.parametrize("n", [1, 10, 15, 16, 17, 33, 60, 96, 130, 1000, 4097])
@pytest.mark.parametrize("workers", [1, 2, 8])
def test_chunk_bounds_cover_in_order_at_most_chunk_and_vector_wide(n, workers):
    from tiltcas.codegen.backend import VECTOR_MIN_BATCH
    from tiltcas.sweep.executors import chunk_bounds

    bounds = chunk_bounds(n, 64, workers)
    assert bounds[0][0] == 0 and bounds[-1][1] == n
    assert all(a[1] == b[0] for a, b in zip(bounds[:-1], bounds[1:], strict=True))  # contiguous, in order
    sizes = [b - a for a, b in bounds]
    assert max(sizes) <= 64 and max(sizes) - min(sizes) <= 1
    # As wide as the vectorised C needs wherever n allows it, and about four tasks a worker.
    assert min(sizes) >= min(n, VECTOR_MIN_BATCH)
    if n >= 4 * workers * 64:
        assert len(bounds) >= 4 * workers


def test_chunk_bounds_small_user_chunk():
    from tiltcas.sweep.executors import chunk_bounds

    assert [b - a for a, b in chunk_bounds(5, 3, 1)] == [2, 3]
    assert chunk_bounds(0, 64, 2) == []
