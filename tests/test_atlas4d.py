"""The 4-D gait atlas: grid, bad input before any flight, Parquet dataset, resume, queries.

References: the verdicts are checked against :meth:`Simulator.run` flown gait by gait
(a second path through the simulator, no batching, no executor, no Parquet); the hover
trim against :func:`tiltcas.conditions.trim.hover_trim` (one gait at a time, its own solve); the
margins against a brute-force nearest-failure search over all cells.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tiltcas.cli import main
from tiltcas.conditions.trim import hover_trim
from tiltcas.errors import BudgetError, ParameterError, TiltcasError
from tiltcas.flight.simulator import SimulationConfig, Simulator
from tiltcas.flight.vehicles import VehicleSpec
from tiltcas.model.params import Gains
from tiltcas.sweep import atlas4d
from tiltcas.sweep.atlas4d import AtlasDirectoryError, Grid4D, hover_trim_batch, run_atlas4d
from tiltcas.sweep.explore import SweepConfig
from tiltcas.sweep.query import query

# A small atlas: 3 x 2 x 3 x 3 = 54 gaits in 6 tiles, 20 s flights with Hurwitz gains
# (some stable, some ending early).
BOX = (-0.7, 0.7, 0.0, 0.7, -0.7, 0.7, -0.7, 0.7)
RES = 0.7
HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)
CONFIG = SweepConfig(gains=HURWITZ, batch=16)
CLI_CONFIG = ["--kp", "3", "3", "1", "--batch", "16"]


@pytest.fixture(scope="module")
def small_grid() -> Grid4D:
    return Grid4D(RES, BOX)


@pytest.fixture(scope="module")
def serial_atlas(tmp_path_factory, small_grid):
    d = tmp_path_factory.mktemp("atlas4d") / "serial"
    res = run_atlas4d(d, small_grid, CONFIG, executor="serial", progress=False)
    return d, res


def read(d):
    import pandas as pd

    df = pd.read_parquet(d / "data")
    return df.sort_values(["alpha1", "alpha2", "alpha3", "alpha4"]).reset_index(drop=True)


# ------------------------------------------------------------------ grid and bad input
def test_full_grid_is_the_issue_size():
    g = Grid4D()
    assert g.shape == (31, 31, 31, 31) and g.size == 923_521
    assert g.axes[0][0] == -1.5 and g.axes[0][-1] == 1.5 and 0.0 in g.axes[2]
    assert len(g.tiles()) == 961


@pytest.mark.parametrize(
    "box, match",
    [
        ((-1.6, 1.5) + (-1.5, 1.5) * 3, "box\\[0\\]"),
        ((-1.5, 1.5) * 3 + (-1.5, math.pi / 2), "box\\[7\\]"),
        ((0.5, 0.2) + (0, 0) * 3, "min <= max"),
        ((-1.5, 1.5) * 3, "8 numbers"),
    ],
)
def test_box_outside_half_pi_is_refused(box, match):
    with pytest.raises(ParameterError, match=match):
        Grid4D(0.1, box)


def no_flight(*args, **kwargs):
    raise AssertionError("a flight was started")


def test_bad_input_is_reported_before_any_flight(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(atlas4d, "run_tile", no_flight)
    monkeypatch.setattr(atlas4d, "simulate_gaits", no_flight)
    with pytest.raises(BudgetError, match="923521 gaits \\(--max-flights 1000\\)"):
        run_atlas4d(tmp_path / "a", Grid4D(), CONFIG, "serial", max_flights=1000, progress=False)
    assert not (tmp_path / "a").exists()
    argv = ["atlas4d", "--resolution", "0.1", "--max-flights", "1000", "--out", str(tmp_path / "b")]
    assert main(argv) == 2
    assert "923521" in capsys.readouterr().err
    assert main(["atlas4d", "--box", *map(str, [-2, 1] + [0, 0] * 3), "--out", str(tmp_path / "c")]) == 2
    assert "(-pi/2, pi/2)" in capsys.readouterr().err
    # another atlas's directory
    other = tmp_path / "other"
    other.mkdir()
    (other / "atlas4d.json").write_text(
        json.dumps({"format": atlas4d.FORMAT, "grid": {"resolution": 0.5}, "config_key": "x"})
    )
    with pytest.raises(AtlasDirectoryError, match="holds another atlas"):
        run_atlas4d(other, Grid4D(RES, BOX), CONFIG, "serial", progress=False)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("mine")
    with pytest.raises(AtlasDirectoryError, match="not empty"):
        run_atlas4d(tmp_path / "junk", Grid4D(RES, BOX), CONFIG, "serial", progress=False)


def test_unreachable_scheduler_is_a_clear_error(monkeypatch, tmp_path, capsys):
    pytest.importorskip("dask.distributed")
    monkeypatch.setattr(atlas4d, "run_tile", no_flight)
    t0 = time.perf_counter()
    argv = ["atlas4d", "--box", *map(str, BOX), "--resolution", str(RES), "--out", str(tmp_path / "d")]
    argv += ["--executor", "dask", "--dask-address", "tcp://127.0.0.1:9", "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "cannot connect to the Dask scheduler 'tcp://127.0.0.1:9'" in err
    assert time.perf_counter() - t0 < 60


# ------------------------------------------------------------------ results
def test_hover_trim_batch_matches_hover_trim():
    gaits = np.array(
        [[0.0, 0.0, 0.0, 0.0], [0.2, 0.6, -0.4, 1.0], [-1.2, 1.3, 0.7, -0.9], [0.5, -0.5, 0.5, -0.5]]
    )
    b = hover_trim_batch(gaits)
    for k, g in enumerate(gaits):
        try:
            t = hover_trim(g)
        except TiltcasError:
            assert b["singular"][k]
            continue
        assert not b["singular"][k]
        np.testing.assert_allclose(b["varpi"][k], t.varpi, rtol=1e-12)
        assert b["feasible"][k] == t.feasible
        assert b["hadamard"][k] == pytest.approx(t.hadamard, rel=1e-12)


def test_atlas_verdicts_match_single_flights_and_open_in_pandas_pyarrow_dask(serial_atlas, small_grid):
    d, res = serial_atlas
    assert res.tiles_computed == 6 and res.flights == small_grid.size == 54
    df = read(d)
    assert len(df) == 54 and set(df["i1"]) == {0, 1, 2}
    sim = Simulator(backend=CONFIG.backend)
    rows = df.to_dict("records")
    gaits = [(r["alpha1"], r["alpha2"], r["alpha3"], r["alpha4"]) for r in rows]
    flights = [sim.run(g, HURWITZ, config=CONFIG.simulation) for g in gaits]
    for r, f in zip(rows, flights, strict=True):
        assert r["stable"] == f.verdict.stable
        assert (r["cause"] or None) == f.verdict.cause
        if f.verdict.t_fail is None:
            assert math.isnan(r["t_fail"])
        else:
            assert r["t_fail"] == f.verdict.t_fail
    assert df["stable"].any() and (~df["stable"]).any()
    assert (df["t_fail"] < 10.0).any()  # early-exit verdicts are recorded
    import pyarrow.dataset as ds

    assert ds.dataset(d / "data", partitioning="hive").count_rows() == 54
    dd = pytest.importorskip("dask.dataframe")
    assert len(dd.read_parquet(d / "data").compute()) == 54


def test_resume_after_interruption_gives_the_same_atlas(tmp_path, serial_atlas, small_grid):
    d = tmp_path / "resumed"
    first = run_atlas4d(d, small_grid, CONFIG, "serial", progress=False, max_tiles=2)
    assert first.tiles_computed == 2
    (d / "data" / "i1=2").mkdir(parents=True, exist_ok=True)
    (d / "data" / "i1=2" / ".i2-0000.parquet.123.tmp").write_bytes(b"half a tile")  # a killed write
    second = run_atlas4d(d, small_grid, CONFIG, "serial", progress=False)
    assert second.tiles_done_before == 2 and second.tiles_computed == 4
    again = run_atlas4d(d, small_grid, CONFIG, "serial", progress=False)
    assert again.tiles_computed == 0 and again.flights == 0
    a, b = read(d), read(serial_atlas[0])
    assert a.drop(columns="i1").equals(b.drop(columns="i1"))


@pytest.mark.slow
def test_killed_run_resumes(tmp_path, serial_atlas):
    """SIGKILL the CLI (processes executor) once a tile is written; the rerun completes it."""
    d = tmp_path / "killed"
    argv = [sys.executable, "-m", "tiltcas", "atlas4d", "--box", *map(str, BOX), "--resolution", str(RES)]
    argv += [*CLI_CONFIG, "--executor", "processes", "--workers", "2"]
    argv += ["--out", str(d), "--no-progress"]
    proc = subprocess.Popen(
        argv, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.time() + 240
        while time.time() < deadline and not list((d / "data").glob("i1=*/*.parquet")):
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    n_before = len(list((d / "data").glob("i1=*/*.parquet")))
    assert 1 <= n_before
    assert subprocess.run(argv, capture_output=True).returncode == 0
    a, b = read(d), read(serial_atlas[0])
    assert a.drop(columns="i1").equals(b.drop(columns="i1"))


# ------------------------------------------------------------------ queries
def brute_margin(df, r):
    pts = df[["alpha1", "alpha2", "alpha3", "alpha4"]].to_numpy()
    bad = ~(df["stable"].to_numpy() & ~df["singular"].to_numpy())
    box = np.array(BOX).reshape(4, 2)
    out = []
    for p, b in zip(pts, bad, strict=True):
        if b:
            out.append(0.0)
            continue
        d_fail = np.min(np.linalg.norm(pts[bad] - p, axis=1)) if bad.any() else np.inf
        d_edge = np.min(np.minimum(p - box[:, 0], box[:, 1] - p)) + r
        out.append(min(d_fail, d_edge))
    return np.array(out)


def test_query_margins_neighbours_and_filters(serial_atlas):
    d, _ = serial_atlas
    df = read(d)
    full = query(d, limit=1000)
    assert full.complete and full.n_cells == 54
    assert full.n_admissible == int((df["stable"] & ~df["singular"]).sum()) == full.n_matching
    margin = brute_margin(df, RES)
    by_gait = {
        tuple(np.round(g, 9)): m
        for g, m in zip(df[["alpha1", "alpha2", "alpha3", "alpha4"]].to_numpy(), margin, strict=True)
    }
    for g in full.gaits:
        assert g["margin"] == pytest.approx(by_gait[tuple(np.round(g["alpha"], 9))], abs=1e-12)
        assert sum(g["neighbours"].values()) == 8
        row = df[(np.abs(df[["alpha1", "alpha2", "alpha3", "alpha4"]] - g["alpha"]).max(axis=1) < 1e-9)].iloc[
            0
        ]
        np.testing.assert_array_equal(
            g["trim_varpi"], row[[f"trim_varpi{k}" for k in range(1, 5)]].to_numpy(float)
        )
    margins = [g["margin"] for g in full.gaits]
    assert margins == sorted(margins, reverse=True)
    m = sorted(margins)[len(margins) // 2]
    assert query(d, min_margin=m, limit=1000).n_matching == sum(x >= m - 1e-12 for x in margins)
    near = query(d, near=(0.0, 0.6, 0.0, 0.0), limit=3)
    dist = [np.linalg.norm(np.subtract(g["alpha"], (0.0, 0.6, 0.0, 0.0))) for g in near.gaits]
    assert dist == sorted(dist)
    bad = df[~df["stable"]].iloc[0]
    c = query(d, contains=tuple(bad[["alpha1", "alpha2", "alpha3", "alpha4"]])).contains
    assert c["admissible"] is False and c["verdict"] == bad["cause"] and c["margin"] == 0.0
    with pytest.raises(ParameterError, match="within the atlas box"):
        query(d, contains=(1.2, 0.6, 0.0, 0.0))
    with pytest.raises(AtlasDirectoryError, match="no 4-D atlas"):
        query(d / "data")


def test_cli_query_json_and_figures(serial_atlas, capsys, tmp_path):
    d, _ = serial_atlas
    fig = tmp_path / "s.png"
    argv = [
        "query",
        str(d),
        "--min-margin",
        "0",
        "--json",
        "--slice",
        "0",
        "0.6",
        "0",
        "0",
        "--figure",
        str(fig),
    ]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_cells"] == 54 and fig.is_file() and fig.stat().st_size > 1000
    for g in out["gaits"]:
        assert {"alpha", "margin", "margin_bound", "trim_varpi", "neighbours"} <= set(g)
    assert (
        main(
            [
                "query",
                str(d),
                "--projection",
                "--axes",
                "3",
                "4",
                "--figure",
                str(tmp_path / "p.png"),
                "--json",
            ]
        )
        == 0
    )
    assert (tmp_path / "p.png").is_file()
    assert main(["query", str(tmp_path), "--json"]) == 2
    from tiltcas.sweep.atlas4d_plots import projection, slice_labels

    x, y, labels, fixed = slice_labels(d, (0.0, 0.6, 0.0, 0.0), (3, 4))  # nearest cell: alpha2 = 0.7
    df = read(d)
    part = df[(df["alpha1"].abs() < 1e-9) & ((df["alpha2"] - 0.7).abs() < 1e-9)]
    assert (labels == "stable").sum() == int((part["stable"] & ~part["singular"]).sum())
    x, y, frac = projection(d, (1, 2))
    adm = (df["stable"] & ~df["singular"]).groupby([df["alpha1"], df["alpha2"]]).mean().to_numpy()
    np.testing.assert_allclose(np.sort(frac.ravel()), np.sort(adm), rtol=0, atol=1e-12)


# ------------------------------------------------------------------ Dask
@pytest.mark.slow
def test_dask_local_cluster_two_workers_identical_to_serial(tmp_path, serial_atlas, small_grid, capfd):
    """A LocalCluster of two worker processes; the scheduler address is the only change."""
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
    ) as cluster:
        d = tmp_path / "dask"
        argv = ["atlas4d", "--box", *map(str, BOX), "--resolution", str(RES), *CLI_CONFIG]
        argv += ["--executor", "dask", "--dask-address", cluster.scheduler_address]
        argv += ["--out", str(d), "--json"]
        assert main(argv) == 0
        out = json.loads(capfd.readouterr().out)
        assert out["executor"]["workers"] == 2 and out["executor"]["address"] == cluster.scheduler_address
        assert out["tiles_computed"] == 6
    a, b = read(d), read(serial_atlas[0])
    assert a.drop(columns="i1").equals(b.drop(columns="i1"))


def test_plant_options_fly_the_plant_and_separate_the_atlas(tmp_path, capsys):
    """``atlas4d`` with plant options: each verdict is the one of ``Simulator`` flown with that plant.

    Reference: :meth:`Simulator.run` gait by gait with the same :class:`PlantOptions` (no
    batching, executor or Parquet). The manifest records the plant, so the same directory
    refuses a run of the paper's plant.
    """
    from tiltcas.flight.vehicles import ActuatorLimits, PlantOptions

    d = tmp_path / "rigid"
    box = ["0", "0", "0", "0.7", "-0.7", "0.7", "0", "0"]
    argv = ["atlas4d", "--resolution", "0.7", "--box", *box, "--out", str(d), "--duration", "3"]
    argv += ["--kp", "3", "3", "1", "--executor", "serial", "--backend", "sx", "--no-progress"]
    plant_argv = ["--plant", "rigid", "--motor-limits", "50", "1000", "--rotor-inertia", "2e-5"]
    assert main([*argv, *plant_argv, "--json"]) == 0
    capsys.readouterr()
    manifest = json.loads((d / "atlas4d.json").read_text())
    assert manifest["config"]["plant"]["model"] == "rigid"
    df = read(d)
    assert len(df) == 6
    plant = PlantOptions("rigid", 2e-5, ActuatorLimits((50.0, 1000.0), None))
    sim = Simulator(VehicleSpec(plant=plant), backend="sx")
    paper = Simulator(backend="sx")
    cfg = SimulationConfig(duration=3.0, dt=0.01)
    differ = 0
    for r in df.to_dict("records"):
        g = (r["alpha1"], r["alpha2"], r["alpha3"], r["alpha4"])
        f = sim.run(g, HURWITZ, config=cfg)
        assert r["stable"] == f.verdict.stable and (r["cause"] or None) == f.verdict.cause
        assert r["max_phi"] == pytest.approx(f.max_abs_attitude[0], rel=1e-9, abs=1e-12)
        ref = paper.run(g, HURWITZ, config=cfg).max_abs_attitude[0]
        differ += r["max_phi"] != pytest.approx(ref, rel=1e-6)
    assert differ > 0  # the rigid plant is not the paper's: some flight moved
    assert main([*argv, "--json"]) == 2
    assert "another atlas" in capsys.readouterr().err
