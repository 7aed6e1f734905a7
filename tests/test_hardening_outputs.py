"""Issue 28, item 1: the data-loss defects, each fixed at its cause, with its regression test.

Generated files are only ever written inside the folder given; a rerun replaces only the
tool's own unmodified files (per the manifest of :mod:`tiltcas.outputs`); every output is
checked before any work.
"""

from __future__ import annotations

import os

import casadi as ca
import pytest

from tiltcas.cli import main
from tiltcas.errors import OutputError, ParameterError

#: A name of no UTF-8 text (Python decodes it with surrogates, as it does argv).
NOT_UTF8 = os.fsdecode(b"bad\xff")


def run_cli(capsys, argv):
    """Run the CLI in-process; return (exit status, stderr)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse errors
        code = exc.code
    return code, capsys.readouterr().err.strip()


def listing(folder):
    """Every path under ``folder``, relative, sorted."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# ------------------------------------------------------------------ codegen: paths CasADi cannot take
@pytest.mark.parametrize("where", ["out", "cwd"])
def test_codegen_out_not_utf8_writes_nothing_in_the_working_directory(where, tmp_path, monkeypatch, capsys):
    """CasADi drops a prefix that is not UTF-8 and wrote the sources into the working directory."""
    cwd = tmp_path / (NOT_UTF8 if where == "cwd" else "work")
    cwd.mkdir()
    mine = cwd / "tiltcas_fl_control.c"
    mine.write_text("my own file\n")
    monkeypatch.chdir(cwd)
    out = NOT_UTF8 if where == "out" else "exp"
    code, err = run_cli(capsys, ["codegen", "--out", out, "--tests", "2"])
    assert code == 2 and "UTF-8" in err and "Traceback" not in err, err
    assert mine.read_text() == "my own file\n"
    assert listing(cwd) == ["tiltcas_fl_control.c"]


def test_build_dir_not_utf8_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    from tiltcas.codegen import build

    cwd = tmp_path / "work"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("TILTCAS_BUILD_DIR", str(tmp_path / NOT_UTF8))
    x = ca.SX.sym("x")
    with pytest.raises(ParameterError, match="UTF-8"):
        build([ca.Function("tiny_twice", [x], [2 * x])], "tiny_twice")
    assert listing(cwd) == [] and listing(tmp_path) == ["work"]
    with pytest.raises(OutputError, match="UTF-8"):  # a folder given directly
        build([ca.Function("tiny_twice", [x], [2 * x])], "tiny_twice", build_dir=tmp_path / NOT_UTF8)
    assert listing(cwd) == [] and listing(tmp_path) == ["work"]


@pytest.mark.parametrize("value", ["~nosuchuser-tiltcas", "{tmp}/file/cache"])
def test_bad_build_dir_leaves_no_generated_file(value, tmp_path, monkeypatch):
    """A build dir that cannot be expanded or created: an error, and no file anywhere."""
    from tiltcas.codegen import build
    from tiltcas.errors import TiltcasError

    cwd = tmp_path / "work"
    cwd.mkdir()
    (tmp_path / "file").write_text("x")
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("TILTCAS_BUILD_DIR", value.replace("{tmp}", str(tmp_path)))
    x = ca.SX.sym("x")
    try:
        build([ca.Function("tiny_thrice", [x], [3 * x])], "tiny_thrice")
    except TiltcasError:
        pass
    else:  # pragma: no cover - the defect
        pytest.fail("a bad build dir was accepted")
    assert listing(cwd) == [] and listing(tmp_path) == ["file", "work"]
