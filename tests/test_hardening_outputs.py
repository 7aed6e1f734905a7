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
@pytest.mark.parametrize("extra", [[], ["--allocation", "cbf-qp"]])
@pytest.mark.parametrize("where", ["out", "cwd"])
def test_codegen_out_not_utf8_writes_nothing_in_the_working_directory(
    where, extra, tmp_path, monkeypatch, capsys
):
    """CasADi drops a prefix that is not UTF-8 and wrote the sources into the working directory."""
    cwd = tmp_path / (NOT_UTF8 if where == "cwd" else "work")
    cwd.mkdir()
    mine = cwd / "tiltcas_fl_control.c"
    mine.write_text("my own file\n")
    monkeypatch.chdir(cwd)
    out = NOT_UTF8 if where == "out" else "exp"
    code, err = run_cli(capsys, ["codegen", "--out", out, "--tests", "2", *extra])
    assert code == 2 and "UTF-8" in err and "Traceback" not in err, err
    assert "cbf_qp" not in err  # the folder given is named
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


# ------------------------------------------------------------------ codegen --allocation cbf-qp
def cbf_export(capsys, out, *extra):
    return run_cli(capsys, ["codegen", "--out", out, "--tests", "2", "--allocation", "cbf-qp", *extra])


def test_cbf_qp_rerun_keeps_the_users_files_and_lists_every_file_in_its_manifest(tmp_path, capsys):
    from tiltcas.outputs import MANIFEST_NAME, read_manifest

    exp = tmp_path / "exp"
    code, err = cbf_export(capsys, exp)
    assert code == 0, err
    alloc = exp / "cbf_qp"
    written = listing(alloc)
    assert sorted(read_manifest(alloc)) == [n for n in written if n != MANIFEST_NAME]
    before = {n: (alloc / n).read_bytes() for n in written if n != MANIFEST_NAME}
    (alloc / "notes.txt").write_text("mine\n")
    (alloc / "mine").mkdir()
    (alloc / "mine" / "data.c").write_text("int x;\n")
    code, err = cbf_export(capsys, exp)
    assert code == 0, err
    assert (alloc / "notes.txt").read_text() == "mine\n"
    assert (alloc / "mine" / "data.c").read_text() == "int x;\n"
    assert listing(alloc) == sorted([*written, "notes.txt", "mine", "mine/data.c"])
    assert {n: (alloc / n).read_bytes() for n in before} == before  # the same export again


def test_cbf_qp_rerun_refuses_to_overwrite_an_edited_file(tmp_path, capsys):
    exp = tmp_path / "exp"
    assert cbf_export(capsys, exp)[0] == 0
    readme = exp / "cbf_qp" / "README.md"
    readme.write_text(readme.read_text() + "my notes\n")
    fl_inode = (exp / "tiltcas_fl_control.c").stat().st_ino
    code, err = cbf_export(capsys, exp)
    assert code == 2 and "README.md" in err and "Traceback" not in err, err
    assert readme.read_text().endswith("my notes\n")
    assert (exp / "tiltcas_fl_control.c").stat().st_ino == fl_inode  # refused before the FL export too
    code, err = cbf_export(capsys, exp, "--force")  # --force replaces it, as for the FL export
    assert code == 0, err
    assert not readme.read_text().endswith("my notes\n")


def test_cbf_qp_folder_that_is_a_symlink_is_refused_not_emptied(tmp_path, capsys):
    exp = tmp_path / "exp"
    assert cbf_export(capsys, exp)[0] == 0
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "precious.txt").write_text("keep\n")
    for name in [p.name for p in (exp / "cbf_qp").iterdir()]:
        (exp / "cbf_qp" / name).unlink()
    (exp / "cbf_qp").rmdir()
    (exp / "cbf_qp").symlink_to(elsewhere, target_is_directory=True)
    code, err = cbf_export(capsys, exp)
    assert code == 2 and "symbolic link" in err, err
    assert listing(elsewhere) == ["precious.txt"] and (elsewhere / "precious.txt").read_text() == "keep\n"


def test_cbf_qp_export_of_before_the_manifest_is_updated_without_loss(tmp_path, capsys):
    """An export with only tiltcas_cbf_qp.json (no digests): its own names replaced, nothing else."""
    from tiltcas.allocation.export import export_allocation
    from tiltcas.outputs import MANIFEST_NAME

    alloc = tmp_path / "cbf_qp"
    export_allocation(alloc, n_tests=20)
    (alloc / MANIFEST_NAME).unlink()
    (alloc / "notes.txt").write_text("mine\n")
    result = export_allocation(alloc, n_tests=20)
    assert (alloc / "notes.txt").read_text() == "mine\n"
    assert MANIFEST_NAME in result.files and (alloc / MANIFEST_NAME).is_file()
    (alloc / "other").mkdir()
    (alloc / "other" / "x").write_text("x")
    with pytest.raises(OutputError, match="not empty"):  # a foreign folder stays refused
        export_allocation(alloc / "other", n_tests=20)


# ------------------------------------------------------------------ atlas --robust
ROBUST = [
    "atlas", "--robust", "2", "--spread", "m=0.1", "--resolution", "1.3", "--duration", "0.5",
    "--settle-window", "0.5", "--backend", "sx", "--case", "0", "0", "--executor", "serial",
    "--no-progress", "--no-figures",
]  # fmt: skip


def robust(capsys, tmp_path, out, *extra):
    return run_cli(capsys, [*ROBUST, "--store", tmp_path / "store.db", "--out", out, *extra])


def test_robust_refuses_a_users_file_before_the_first_flight(tmp_path, capsys):
    from tiltcas.outputs import prepare_dir

    out = tmp_path / "atlas"
    tool = prepare_dir(out)  # a folder tiltcas wrote before (e.g. a plain atlas), manifest and all
    tool.write_text("atlas.json", "{}")
    tool.finish()
    (out / "robust.csv").write_text("my data\n")
    code, err = robust(capsys, tmp_path, out)
    assert code == 2 and "robust.csv" in err and "Traceback" not in err, err
    assert (out / "robust.csv").read_text() == "my data\n"
    assert not (tmp_path / "store.db").exists()  # refused before any flight
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "robust.json").write_text("my summary\n")
    assert robust(capsys, tmp_path, mine)[0] == 2  # a foreign folder, as for the plain atlas
    code, err = robust(capsys, tmp_path, mine, "--force")  # --force adds files, replaces none
    assert code == 2 and "robust.json" in err, err
    assert (mine / "robust.json").read_text() == "my summary\n" and not (mine / "robust.csv").exists()
    assert not (tmp_path / "store.db").exists()


def test_robust_out_that_cannot_be_written_is_refused_before_the_flights(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    code, err = robust(capsys, tmp_path, tmp_path / "file")
    assert code == 2 and "file" in err, err
    code, err = robust(capsys, tmp_path, tmp_path / "file" / "out")
    assert code == 2 and "not a folder" in err, err
    assert not (tmp_path / "store.db").exists()


def test_robust_rerun_replaces_its_own_files_not_edited_ones(tmp_path, capsys):
    from tiltcas.outputs import read_manifest

    out = tmp_path / "atlas"
    code, err = robust(capsys, tmp_path, out, "--formats", "svg")
    assert code == 0, err
    assert sorted(read_manifest(out)) == ["robust.csv", "robust.json"]
    code, err = run_cli(capsys, [*ROBUST[:-1], "--no-store", "--out", out, "--formats", "svg"])
    assert code == 0, err  # the figure too, now
    assert sorted(read_manifest(out)) == ["robust.csv", "robust.json", "robust_equal.svg"]
    (out / "robust.csv").write_text("edited\n")
    code, err = robust(capsys, tmp_path, out)
    assert code == 2 and "robust.csv" in err and "changed" in err, err
    assert (out / "robust.csv").read_text() == "edited\n"


# ----------------------------------------------------------------------------- unwritable --out
ATLAS_TINY = ["atlas", "--case", "0", "0", "--resolution", "1.3", "--duration", "2", "--backend", "sx"]
ATLAS_TINY += ["--no-store", "--no-progress"]


@pytest.mark.parametrize(
    "out, said",
    [
        ("/proc/tiltcas-out", "cannot write --out"),  # root may "write" by the mode bits; /proc refuses
        ("a" * 300, "has 300 bytes, more than the"),  # a name longer than the file system allows
    ],
)
def test_an_output_path_that_cannot_be_written_is_refused_before_any_flight(
    capsys, monkeypatch, tmp_path, out, said
):
    from tiltcas.flight.simulator import Simulator

    def no_flight(*args, **kwargs):
        raise AssertionError("a flight was flown before the output path was checked")

    monkeypatch.setattr(Simulator, "run_batch", no_flight)
    monkeypatch.setattr(Simulator, "verdicts", no_flight)
    monkeypatch.chdir(tmp_path)
    code, err = run_cli(capsys, [*ATLAS_TINY, "--out", out])
    assert code == 2 and said in err
    assert list(tmp_path.iterdir()) == []


def test_the_write_probe_leaves_nothing_behind(tmp_path):
    from tiltcas.outputs import prepare_dir

    prepare_dir(tmp_path / "new" / "folder")
    prepare_dir(tmp_path)
    assert list(tmp_path.iterdir()) == []
