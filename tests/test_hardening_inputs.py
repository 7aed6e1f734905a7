"""Issue 28, item 3: input files and values that gave a traceback, each fixed at its cause.

Every input file (vehicle, printed conditions, reference CSV, 4-D atlas tiles and
manifests) is read with a size limit, as a regular file, with a type check per field;
a bad file or value is a :class:`tiltcas.errors.ParameterError` (exit 2, one line)
naming the file, the field and the value.
"""

from __future__ import annotations

import json
import os

import pytest

from tiltcas.cli import main
from tiltcas.errors import ParameterError, TiltcasError
from tiltcas.flight.vehicles import load_vehicle
from tiltcas.inputs import MAX_INPUT_BYTES


def run_cli(capsys, argv):
    """Run the CLI in-process; return (exit status, stderr)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse errors
        code = exc.code
    return code, capsys.readouterr().err.strip()


# ----------------------------------------------------------------------------- vehicle files
VEHICLE_BYTES = [
    ("binary.toml", b"\x00\x01\x02[vehicle]\nm = 1\n", "NUL byte"),
    ("latin1.toml", "[vehicle]\n# masse \xe9\nm = 1\n".encode("latin-1"), "UTF-8"),
    ("nested.json", b"[" * 100_000 + b"]" * 100_000, "nested"),
    ("nested.toml", b"a = " + b"[" * 100_000 + b"]" * 100_000 + b"\n", "nested"),
    ("deep.json", json.dumps({"vehicle": {"m": json.loads("[" * 40 + "1" + "]" * 40)}}).encode(), "nesting"),
    ("huge.json", b" " * (MAX_INPUT_BYTES + 1) + b"{}", "at most"),
]


@pytest.mark.parametrize("name, content, match", VEHICLE_BYTES, ids=[v[0] for v in VEHICLE_BYTES])
def test_vehicle_file_that_is_not_a_small_text_file_is_refused(tmp_path, name, content, match):
    f = tmp_path / name
    f.write_bytes(content)
    with pytest.raises(ParameterError, match=match) as info:
        load_vehicle(f)
    assert str(f) in str(info.value)


TIMING_VALUES = [
    ('{"timing": {"delay_steps": "2"}}', "delay_steps"),
    ('{"timing": {"delay_steps": null}}', "delay_steps"),
    ('{"timing": {"delay_steps": NaN}}', "delay_steps"),
    ('{"timing": {"delay_steps": Infinity}}', "delay_steps"),
    ('{"timing": {"seed": "x"}}', "seed"),
    ('{"timing": {"seed": null}}', "seed"),
    ('{"timing": {"seed": NaN}}', "seed"),
    ('{"timing": {"seed": -Infinity}}', "seed"),
    ('{"timing": {"noise": null}}', "noise"),
    ('{"timing": {"rate": "fast"}}', "control_rate"),
    ('{"vehicle": {"m": 1' + "0" * 400 + "}}", "vehicle.m"),
    ('{"plant": {"motor_limits": false}}', "motor_limits"),
]


@pytest.mark.parametrize("text, field", TIMING_VALUES)
def test_vehicle_file_field_of_a_wrong_type_is_named_with_the_file(tmp_path, text, field):
    f = tmp_path / "v.json"
    f.write_text(text)
    with pytest.raises(ParameterError, match=field) as info:
        load_vehicle(f)
    assert info.value.field.startswith(f"{f}: ")


def test_vehicle_toml_integer_beyond_float_range_is_refused(tmp_path):
    f = tmp_path / "v.toml"
    f.write_text("[vehicle]\nm = 1" + "0" * 400 + "\n")
    with pytest.raises(ParameterError, match="vehicle.m"):
        load_vehicle(f)


def test_vehicle_fifo_does_not_hang_and_dev_zero_is_not_read(tmp_path, capsys):
    fifo = tmp_path / "v.toml"
    os.mkfifo(fifo)
    code, err = run_cli(capsys, ["vehicle", "--show", "--vehicle", fifo])
    assert code == 2 and "regular file" in err and str(fifo) in err, err
    link = tmp_path / "zero.json"
    link.symlink_to("/dev/zero")
    code, err = run_cli(capsys, ["vehicle", "--show", "--vehicle", link])
    assert code == 2 and "regular file" in err, err


def test_valid_vehicle_file_still_loads(tmp_path):
    f = tmp_path / "v.toml"
    f.write_text("[vehicle]\nm = 0.5\n[timing]\nrate = 200.0\ndelay_steps = 1\nseed = 3\n")
    spec = load_vehicle(f)
    assert spec.vehicle.m == 0.5 and spec.timing.delay_steps == 1 and spec.timing.seed == 3
    g = tmp_path / "v.json"
    g.write_text('{"timing": {"rate": 100, "delay_steps": 2.0}}')
    assert load_vehicle(g).timing.delay_steps == 2


def test_vehicle_bad_file_on_the_cli_is_one_line(tmp_path, capsys):
    f = tmp_path / "v.json"
    f.write_text('{"timing": {"seed": NaN}}')
    code, err = run_cli(capsys, ["vehicle", "--show", "--vehicle", f])
    assert code == 2 and "seed" in err and str(f) in err and "Traceback" not in err, err
    assert len(err.splitlines()) == 1
    assert isinstance(ParameterError("a", 1, "b"), TiltcasError)


# ----------------------------------------------------------------------------- printed conditions
GOOD_GROUP = {"coefficient": "+1.000", "terms": ["+s1"]}
PRINTED_FILES = [
    ("binary", b"\x00\xff\x00", "NUL byte"),
    ("nested", b"[" * 100_000, "nested"),
    ("list", b"[1, 2]", "a JSON object"),
    (
        "groups-not-a-list",
        json.dumps({"eq17": {"groups": 5}, "eq19": {"groups": []}}).encode(),
        "eq17.groups",
    ),
    ("eq-not-an-object", json.dumps({"eq17": [], "eq19": {"groups": []}}).encode(), "eq17.groups"),
    (
        "group-not-an-object",
        json.dumps({"eq17": {"groups": [[]]}, "eq19": {"groups": []}}).encode(),
        r"eq17.groups\[0\]",
    ),
    (
        "term-not-a-string",
        json.dumps(
            {"eq17": {"groups": [{"coefficient": "1", "terms": [3]}]}, "eq19": {"groups": []}}
        ).encode(),
        r"terms\[0\] = 3",
    ),
    (
        "terms-not-a-list",
        json.dumps(
            {"eq17": {"groups": [{"coefficient": "1", "terms": "s1"}]}, "eq19": {"groups": []}}
        ).encode(),
        r"groups\[0\].terms",
    ),
    (
        "coefficient-nan",
        json.dumps(
            {"eq17": {"groups": [{"coefficient": "nan", "terms": ["s1"]}]}, "eq19": {"groups": []}}
        ).encode(),
        "finite",
    ),
    (
        "bad-monomial",
        json.dumps(
            {"eq17": {"groups": [GOOD_GROUP]}, "eq19": {"groups": [{"coefficient": 1, "terms": ["x*y"]}]}}
        ).encode(),
        r"eq19.groups\[0\].terms\[0\] = 'x\*y'",
    ),
]


@pytest.mark.parametrize("name, content, match", PRINTED_FILES, ids=[p[0] for p in PRINTED_FILES])
def test_printed_conditions_file_errors_name_the_file(tmp_path, name, content, match):
    from tiltcas.conditions.printed import load_printed

    f = tmp_path / f"{name}.json"
    f.write_bytes(content)
    with pytest.raises(ParameterError, match=match) as info:
        load_printed(f)
    assert f.name in str(info.value)


def test_printed_conditions_cli_bad_file_and_fifo_exit_2(tmp_path, capsys):
    f = tmp_path / "p.json"
    f.write_bytes(b"[" * 100_000)
    code, err = run_cli(capsys, ["conditions", "--printed", f])
    assert code == 2 and str(f) in err and "Traceback" not in err, err
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    code, err = run_cli(capsys, ["conditions", "--printed", fifo])
    assert code == 2 and "regular file" in err, err


def test_printed_conditions_shipped_file_unchanged():
    from tiltcas.conditions.printed import load_printed

    printed = load_printed()
    assert set(printed) == {"17", "19"} and all(p.terms for p in printed.values())


# ----------------------------------------------------------------------------- 4-D atlas query
def tiny_atlas(d):
    """A 3 x 2 x 3 x 3 atlas written by hand (every gait stable), in the layout of atlas4d."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    from tiltcas.sweep.atlas4d import FORMAT, Grid4D

    g = Grid4D(0.7, (-0.7, 0.7, 0.0, 0.7, -0.7, 0.7, -0.7, 0.7))
    (d / "data").mkdir(parents=True)
    (d / "atlas4d.json").write_text(json.dumps({"format": FORMAT, "grid": g.to_dict()}))
    for i1, i2 in g.tiles():
        gaits, ij = g.tile_gaits(i1, i2)
        n = len(gaits)
        cols = {"i2": np.full(n, i2), "i3": ij[:, 0], "i4": ij[:, 1], "stable": np.ones(n, bool)}
        cols |= {"cause": pa.array([""] * n, pa.string()), "singular": np.zeros(n, bool)}
        cols |= {f"trim_varpi{k}": np.full(n, 300.0) for k in range(1, 5)}
        (d / "data" / f"i1={i1}").mkdir(exist_ok=True)
        pq.write_table(pa.table(cols), tile(d, i1, i2))
    return d


def tile(d, i1=1, i2=1):
    return d / "data" / f"i1={i1}" / f"i2-{i2:04d}.parquet"


def _rewrite(d, column, values):
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = pq.read_table(tile(d), partitioning=None)
    pq.write_table(t.set_column(t.column_names.index(column), column, pa.array(values)), tile(d))


def _other_table(d):
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"x": [1]}), tile(d))


def _manifest(d, text):
    (d / "atlas4d.json").write_text(text)


ATLAS_DEFECTS = [
    ("garbage-tile", lambda d: tile(d).write_bytes(b"garbage" * 10), "i2-0001.parquet is not a tile"),
    ("garbage-first-tile", lambda d: tile(d, 0, 0).write_bytes(b"garbage"), "i2-0000.parquet is not a tile"),
    ("column-less-tile", lambda d: _other_table(d), "i2-0001.parquet is not a tile"),
    ("index-too-large", lambda d: _rewrite(d, "i4", [99] * 9), "i4 = 99 outside the grid"),
    ("index-negative", lambda d: _rewrite(d, "i3", [-1] * 9), "i3 = -1 outside the grid"),
    ("stable-as-text", lambda d: _rewrite(d, "stable", ["x"] * 9), "column stable is of type string"),
    ("manifest-list", lambda d: _manifest(d, "[1]"), "atlas4d.json holds a JSON list"),
    ("manifest-no-grid", lambda d: _manifest(d, '{"format": "tiltcas-atlas4d/1"}'), "grid = None"),
    (
        "manifest-bad-resolution",
        lambda d: _manifest(d, '{"format": "tiltcas-atlas4d/1", "grid": {"resolution": "x", "box": [0]}}'),
        "grid.resolution",
    ),
    (
        "manifest-binary",
        lambda d: (d / "atlas4d.json").write_bytes(b"\0\xff"),
        "atlas4d.json: expected a text",
    ),
]


@pytest.mark.parametrize("name, spoil, match", ATLAS_DEFECTS, ids=[a[0] for a in ATLAS_DEFECTS])
def test_query_on_a_spoilt_atlas_names_the_file(tmp_path, capsys, name, spoil, match):
    d = tiny_atlas(tmp_path / "atlas")
    spoil(d)
    code, err = run_cli(capsys, ["query", d, "--limit", "1"])
    assert code == 2 and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert match in err, err


def test_query_on_a_sound_atlas_is_unchanged(tmp_path):
    from tiltcas.sweep.query import query

    res = query(tiny_atlas(tmp_path / "atlas"), limit=3)
    assert res.complete and res.n_cells == 54 and res.n_admissible == 54 and len(res.gaits) == 3


def test_query_refuses_a_grid_too_large_for_memory(tmp_path):
    from tiltcas.errors import BudgetError
    from tiltcas.sweep.query import load_atlas

    d = tiny_atlas(tmp_path / "atlas")
    with pytest.raises(BudgetError, match="54 cells"):
        load_atlas(d, memory_limit=2**20)


# ----------------------------------------------------------------------------- track
TRACK = ["track", "--duration", "0.1", "--dt", "0.01"]


def _csv(tmp_path, name, text):
    f = tmp_path / name
    f.write_text(text)
    return f


@pytest.mark.parametrize(
    "text, match",
    [
        ("t,X,Y,Z\n0,0,0,0\n1,1e308,0,0\n2,0,0,0\n", "knots t = 0 and 1"),
        ("t,X,Y,Z\n0,0,0,0\n1e-300,1,0,0\n2,0,0,0\n", "knots t = 0 and 1e-300"),
        ("t,X,Y,Z\n0,0,0,0\n1," + "1" * 140_000 + ",0,0\n", "line 3"),
    ],
    ids=["value-1e308", "times-1e-300-apart", "field-over-131072"],
)
def test_track_reference_csv_overflow_and_long_field_exit_2(tmp_path, capsys, text, match):
    f = _csv(tmp_path, "ref.csv", text)
    code, err = run_cli(capsys, [*TRACK, "--reference", f])
    assert code == 2 and match in err and "ref.csv" in err and "Traceback" not in err, err
    assert len(err) < 1000  # the long field is not echoed whole


def test_track_reference_csv_size_and_rows_are_limited_before_reading(tmp_path):
    from tiltcas.track.reference import from_csv
    from tiltcas.track.schedule import MAX_CSV_BYTES, MAX_CSV_ROWS

    huge = tmp_path / "huge.csv"
    with open(huge, "wb") as fh:  # sparse: 10^7 rows' worth of size, nothing to read
        fh.truncate(MAX_CSV_BYTES + 1)
    with pytest.raises(ParameterError, match=f"at most {MAX_CSV_BYTES} bytes"):
        from_csv(huge)
    many = _csv(tmp_path, "many.csv", "".join(f"{k},0,0,0\n" for k in range(MAX_CSV_ROWS + 2)))
    with pytest.raises(ParameterError, match=f"at most {MAX_CSV_ROWS} rows"):
        from_csv(many)
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    with pytest.raises(ParameterError, match="existing CSV file"):  # and it does not hang
        from_csv(fifo)


def test_schedule_csv_knots_too_close_is_refused(tmp_path):
    from tiltcas.track.schedule import Piecewise, from_csv

    f = _csv(tmp_path, "s.csv", "0,0,0,0,0\n1e-310,0.1,0,0,0\n")
    with pytest.raises(ParameterError, match="times"):
        from_csv(f)
    assert Piecewise((0.0, 1.0), ((0.0,) * 4, (0.1, 0, 0, 0))).rate_bound() > 0


def test_track_periodic_period_that_overflows_exit_2(capsys):
    code, err = run_cli(capsys, [*TRACK, "--gait-law", "periodic", "--period", "1e-300"])
    assert code == 2 and "period = 1e-300" in err and "Traceback" not in err, err


def test_track_valid_reference_csv_still_reads(tmp_path):
    from tiltcas.track.reference import from_csv
    from tiltcas.track.schedule import Periodic

    ref = from_csv(_csv(tmp_path, "ok.csv", "t,X,Y,Z\r\n0,0,0,0\r\n\r\n1,0.5,0,0\r\n2,1,0,0\r\n"))
    import numpy as np

    assert np.allclose(ref.evaluate(np.array([0.0, 1.0, 2.0]))[:, 0], [0.0, 0.5, 1.0])
    assert Periodic((0.0,) * 4, 1e-3, ((0.0, 0.1, 0.0, -0.1),)).period == 1e-3


# ----------------------------------------------------------------------------- cbf-qp, infeasible
CBF_FLIGHT = ["--allocation", "cbf-qp", "--u-max", "1e-8", "--duration", "0.1"]


def test_cbf_qp_failing_in_the_first_step_is_a_verdict_with_the_start_sample():
    from tiltcas.allocation.cbf_qp import CbfLimits
    from tiltcas.allocation.flight import CbfSimulator
    from tiltcas.model.params import GAIT_1, SimulationConfig

    f = CbfSimulator().run(GAIT_1, CbfLimits(u_max=1e-8), config=SimulationConfig(duration=0.1))
    v = f.result.verdict
    assert (v.cause, v.t_fail, v.index) == ("allocation_failure", 0.0, 0)
    assert f.result.t.tolist() == [0.0] and f.result.to_dict()["final"]["Z"] == 0.0
    d = f.to_dict()["allocation"]
    assert d["steps"] == 0 and d["failures"][0]["step"] == 0, d


def test_cli_simulate_and_compare_cbf_qp_infeasible_give_the_verdict(capsys):
    # simulate judges a flight at least as long as its settling window
    code = main(
        ["simulate", "--gait", "-0.1", "0.1", "-0.2", "0.1", *CBF_FLIGHT, "--settle-window", "0.1", "--json"]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["cause"] == "allocation_failure", out
    code = main(["compare", *CBF_FLIGHT, "--duration", "2", "--controllers", "gait1", "--no-progress"])
    assert code == 0 and "allocation_failure" in capsys.readouterr().out


# ----------------------------------------------------------------------------- --omega-max
def test_omega_max_whose_square_overflows_is_refused_by_the_criteria():
    from tiltcas.model.params import StabilityCriteria

    with pytest.raises(ParameterError, match="omega_max = 1e[+]200"):
        StabilityCriteria(omega_max=1e200)
    assert StabilityCriteria(omega_max=1e150).omega_max == 1e150  # the largest accepted


@pytest.mark.parametrize("command", [["simulate", "--gait", "-0.1", "0.1", "-0.2", "0.1"], ["track"]])
def test_cli_omega_max_1e200_exit_2_before_the_flight(capsys, command):
    code, err = run_cli(capsys, [*command, "--duration", "0.1", "--omega-max", "1e200"])
    assert code == 2 and "omega_max = 1e+200" in err and "Traceback" not in err, err


# ----------------------------------------------------------------------------- --param-error
def test_a_key_given_twice_is_refused_not_silently_overwritten(capsys):
    from tiltcas.flight.vehicles import parse_key_values

    assert parse_key_values(["m=0.1", "Kf=-5%"], "param_error") == (("m", 0.1), ("Kf", -0.05))
    with pytest.raises(ParameterError, match="m is given twice") as exc:
        parse_key_values(["m=0.1", "Kf=0.02", "m=0.2"], "param_error")
    assert exc.value.field == "param_error"
    code = main(["simulate", "--gait", "0", "0", "0", "0", "--param-error", "m=0.1", "m=0.2"])
    err = capsys.readouterr().err
    assert code == 2 and "m=0.2" in err and "given twice" in err


# ----------------------------------------------------------------------------- run_batch memory
def test_a_batch_that_would_not_fit_in_memory_is_refused_before_it_flies(monkeypatch):
    from tiltcas.budget import BASE_BYTES, batch_estimate
    from tiltcas.errors import BudgetError
    from tiltcas.flight.samples import N_SAMPLE, SeriesRecorder
    from tiltcas.flight.simulator import Simulator
    from tiltcas.model.params import GAIT_1, SimulationConfig

    class Flown(Exception):
        pass

    def fly(self, *args):
        flown.append(args)
        raise Flown  # the flight itself is not what is tested

    cfg = SimulationConfig(duration=20.0)
    flown = []
    monkeypatch.setattr(Simulator, "_run_rk4", fly)
    sim = Simulator()
    with pytest.raises(BudgetError, match="8000 flights") as exc:
        sim.run_batch([GAIT_1] * 8000, config=cfg, memory_limit=2**30)  # 4.1 GB of samples
    assert flown == [] and "--memory-limit" in str(exc.value)
    # Keeping every 10th sample fits in the same limit.
    with pytest.raises(Flown):
        sim.run_batch([GAIT_1] * 8000, config=cfg, memory_limit=2**30, record_every=10)
    assert len(flown) == 1
    # The estimate covers what the recorder allocates, for every record_every.
    for every in (1, 3, 10):
        est = batch_estimate("x", 64, cfg.n_steps + 1, every, N_SAMPLE)
        assert SeriesRecorder(64, cfg.n_steps + 1, every).samples.nbytes <= est.bytes - BASE_BYTES
