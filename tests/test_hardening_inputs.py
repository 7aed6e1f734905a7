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
