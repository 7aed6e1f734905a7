"""Issue 12 (item 3) and issue 11: ``tiltcas reproduce --out`` follows the output rules of
:mod:`tiltcas.outputs` like every other writer.

A folder is written if it is absent, empty or tiltcas's (manifest); any other needs
``--force``, which adds files and never replaces or deletes one tiltcas did not write; a
bad ``--out`` is refused before any stage runs, with exit status 2. The stages here are the
instant ``derivation`` stage or a stand-in stage (``_run_stage`` replaced) that writes a
figure, a data file and a results store the way the real stages do.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import tiltcas.cli.reproduce as reproduce_cli
from tiltcas.cli import main
from tiltcas.outputs import MANIFEST_NAME
from tiltcas.report.claims import StageResult
from tiltcas.sweep.store import ResultStore

QUICK = ["reproduce", "--quick", "--only", "derivation", "--no-progress"]


def _manifest(out: Path) -> dict:
    return json.loads((out / MANIFEST_NAME).read_text())["files"]


def _run(capsys, argv):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err.strip()


@pytest.fixture
def no_work(monkeypatch):
    """Any stage that starts fails the test: the checks must come before the work."""

    def forbidden(*args, **kwargs):
        raise AssertionError("a stage ran although --out had to be refused first")

    monkeypatch.setattr(reproduce_cli, "_run_stage", forbidden)


def _fake_stage(calls: list):
    """A stage that writes what real stages write: a figure, a data file, a results store."""

    def run_stage(name, out, quick, progress):
        out = Path(out)
        (out / "data").mkdir(parents=True, exist_ok=True)
        (out / "data" / "numbers.csv").write_text("a,b\n1,2\n")
        (out / "fig99_fake.png").write_bytes(b"\x89PNG fake")
        with ResultStore(out / "store" / "fake.sqlite") as st:
            calls.append(st.path)  # the path a stage reports with its results
            st.put_many("k", [])
            st._db.execute("INSERT INTO configs VALUES (?, ?)", (f"run{len(calls)}", "{}"))
            st._db.commit()
        return StageResult(name, "fake", [out / "fig99_fake.png"], [out / "data" / "numbers.csv"])

    return run_stage


def test_foreign_folder_needs_force_and_nothing_of_the_users_is_touched(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes")
    code, _, err = _run(capsys, [*QUICK, "--out", str(out)])
    assert code == 2 and len(err.splitlines()) == 1 and "not written by tiltcas" in err, err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]  # nothing written
    code, _, err = _run(capsys, [*QUICK, "--out", str(out), "--force"])
    assert code == 0, err
    assert (out / "notes.txt").read_text() == "my notes"
    files = _manifest(out)
    assert "notes.txt" not in files
    assert {"report.md", "report.html", "claims.json", "data/errata_model.json"} <= set(files)
    assert not list(out.glob(".tiltcas-partial-*"))  # the staging folder is gone


def test_a_users_file_with_a_name_reproduce_writes_is_never_replaced(tmp_path, capsys, no_work):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "report.md").write_text("my report")
    code, _, err = _run(capsys, [*QUICK, "--out", str(out), "--force"])
    assert code == 2 and "never replaced" in err and str(out / "report.md") in err, err
    assert (out / "report.md").read_text() == "my report" and len(list(out.iterdir())) == 1


def test_a_name_known_only_after_the_work_is_kept_and_reported(tmp_path, capsys):
    """A stage's data file that collides with the user's: kept, named, exit status 1."""
    out = tmp_path / "mine"
    (out / "data").mkdir(parents=True)
    (out / "data" / "errata_model.json").write_text("mine")
    code, _, err = _run(capsys, [*QUICK, "--out", str(out), "--force"])
    assert code == 1 and len(err.splitlines()) == 1, err
    assert "data/errata_model.json" in err and "1 files not written" in err, err
    assert (out / "data" / "errata_model.json").read_text() == "mine"
    files = _manifest(out)
    assert "data/errata_model.json" not in files and "claims.json" in files
    assert not list(out.glob(".tiltcas-partial-*"))


def test_rerun_into_its_own_folder_and_a_changed_file(tmp_path, capsys):
    out = tmp_path / "rep"
    assert _run(capsys, [*QUICK, "--out", str(out)])[0] == 0  # a new folder
    (out / "notes.txt").write_text("added by me")
    assert _run(capsys, [*QUICK, "--out", str(out)])[0] == 0  # ours: no --force needed
    (out / "report.md").write_text("edited by me")
    code, _, err = _run(capsys, [*QUICK, "--out", str(out)])
    assert code == 2 and "changed since tiltcas wrote it" in err and "--force" in err, err
    assert (out / "report.md").read_text() == "edited by me"
    assert _run(capsys, [*QUICK, "--out", str(out), "--force"])[0] == 0
    assert (out / "report.md").read_text().startswith("# tiltcas reproduction report")
    assert (out / "notes.txt").read_text() == "added by me" and "notes.txt" not in _manifest(out)


def _bad_out(tmp: Path, kind: str) -> str:
    (tmp / "f").write_text("x")
    if kind == "file":
        return str(tmp / "f")
    if kind == "under a file":
        return str(tmp / "f" / "rep")
    if kind == "empty":
        return ""
    out = tmp / "rep"  # a tiltcas folder whose ``store`` is a file: no stores can be kept
    out.mkdir()
    (out / MANIFEST_NAME).write_text(json.dumps({"tool": "tiltcas", "files": {}}))
    (out / "store").write_text("not a folder")
    return str(out)


@pytest.mark.parametrize(
    "kind, needle",
    [("file", "is a file"), ("under a file", "is a file"), ("empty", "empty"), ("store", "store")],
)
def test_unwritable_out_is_refused_before_any_stage_with_status_2(tmp_path, capsys, no_work, kind, needle):
    code, _, err = _run(capsys, ["reproduce", "--quick", "--no-progress", "--out", _bad_out(tmp_path, kind)])
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err and needle in err, err


def test_stores_stay_in_the_folder_and_are_reused(tmp_path, capsys, monkeypatch):
    calls: list[int] = []
    monkeypatch.setattr(reproduce_cli, "_run_stage", _fake_stage(calls))
    out = tmp_path / "rep"
    argv = ["reproduce", "--quick", "--no-progress", "--only", "derivation", "--out", str(out)]
    assert _run(capsys, argv)[0] == 0
    store = out / "store" / "fake.sqlite"
    assert store.is_file() and not store.is_symlink()
    files = _manifest(out)
    assert files["store/fake.sqlite"] is None  # changed in place by design: no digest
    assert {"fig99_fake.png", "data/numbers.csv", "report.md"} <= set(files)
    (out / "store" / "mine.db").write_text("a user's file beside the stores")
    assert _run(capsys, argv)[0] == 0
    with ResultStore(store) as st:
        assert set(st.configs()) == {"run1", "run2"}  # the second run opened the first's store
    assert calls == [str(store.resolve())] * 2  # the real folder, not the staging link
    assert "store/mine.db" not in _manifest(out)
    assert (out / "store" / "mine.db").read_text() == "a user's file beside the stores"
    assert not list(out.glob(".tiltcas-partial-*"))


def test_the_quick_run_is_all_in_its_manifest(reproduced_quick):
    """The shared quick run of every stage: each file it wrote is in the manifest, no staging is left."""
    files = _manifest(reproduced_quick)
    on_disk = {
        p.relative_to(reproduced_quick).as_posix()
        for p in reproduced_quick.rglob("*")
        if p.is_file() and p.name != MANIFEST_NAME
    }
    assert on_disk and on_disk == set(files)
    assert not list(reproduced_quick.glob(".tiltcas-partial-*"))
    stores = {n for n in files if n.startswith("store/") and n.endswith(".sqlite")}
    assert stores and all(files[n] is None for n in stores)
    texts = [n for n in on_disk if n.rsplit(".", 1)[-1] in ("json", "md", "html", "csv")]
    leaked = [n for n in texts if ".tiltcas-partial-" in (reproduced_quick / n).read_text(errors="replace")]
    assert texts and not leaked  # no path into the (removed) staging folder is reported
