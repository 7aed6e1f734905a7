"""Issue 12: each defect found by trying bad inputs, fixed, with its regression test.

Every CLI case here must be refused *before* any work (the sweeps would otherwise run
for minutes or take the machine's memory), with exit status 2 and one line on stderr.
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np
import pytest

from tiltcas import budget
from tiltcas.cli import main
from tiltcas.errors import BudgetError, OutputError, ParameterError

SWEEP = ["--case", "0", "0", "--executor", "serial", "--no-progress"]


def refused(capsys, argv, needle):
    """Run the CLI in-process; it must exit 2 with one line naming ``needle``."""
    t0 = time.perf_counter()
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse errors
        code = exc.code
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert needle in err, err
    return err, time.perf_counter() - t0


# ------------------------------------------------------------------ tracebacks of the issue
@pytest.mark.parametrize(
    "argv, needle",
    [
        (["codegen", "--seed", "-1", "--out", "{tmp}/cg"], "seed"),
        (["compare", "--sample-time", "1e308", "--controllers", "gait1"], "--sample-time"),
        (["explore", "--resolution", "1e-300", *SWEEP, "--no-store"], "resolution"),
        (["explore", "--executor", "dask", "--dask-address", "garbage", "--case", "0", "0"], "address"),
        (["atlas", "--formats", "bogus", *SWEEP, "--no-store", "--out", "{tmp}/atlas"], "bogus"),
        # found by the long fuzz profile: a step below 1e-9 rad overflowed building the axes
        (["atlas4d", "--resolution", "5e-324", "--executor", "serial", "--out", "{tmp}/a4"], "resolution"),
        (["atlas4d", "--resolution", "1e-8", "--executor", "serial", "--out", "{tmp}/a4"], "per axis"),
    ],
)
def test_former_tracebacks_are_one_line_errors(argv, needle, capsys, tmp_path):
    refused(capsys, [a.replace("{tmp}", str(tmp_path)) for a in argv], needle)
    assert not any((tmp_path / d).exists() for d in ("atlas", "cg", "a4"))


# ------------------------------------------------------------------ runaway work
@pytest.mark.parametrize(
    "argv, needle",
    [
        (["explore", "--resolution", "1e-9", *SWEEP, "--no-store"], "resolution"),
        (["atlas", "--resolution", "1e-4", *SWEEP, "--no-store"], "--max-flights"),
        (["atlas", "--margin", "1e308", *SWEEP, "--no-store"], "--max-flights"),
        (["compare", "--horizon", "100000", "--controllers", "nmpc"], "--memory-limit"),
        (["explore", "--resolution", "1e-5", "--max-flights", "1000", *SWEEP, "--no-store"], "1000"),
        (["atlas", "--memory-limit", "1M", *SWEEP, "--no-store"], "memory"),
        (["codegen", "--tests", "1000000", "--memory-limit", "1G", "--out", "{tmp}/c"], "memory"),
    ],
)
def test_runaway_work_is_refused_before_it_starts(argv, needle, capsys, tmp_path):
    err, seconds = refused(capsys, [a.replace("{tmp}", str(tmp_path)) for a in argv], needle)
    assert "limit" in err or "at most" in err  # the message names the limit


def test_estimates_count_what_would_run():
    from tiltcas.cli.explore import explore_flights_upper_bound
    from tiltcas.conditions.families import REGION_22
    from tiltcas.sweep.atlas import atlas_points
    from tiltcas.sweep.explore import plan_direction

    # The grid bound is an upper bound of the grid actually built, and not a loose one.
    for res, margin in [(0.05, 0.1), (0.25, 0.0), (0.1, 0.5)]:
        n = len(atlas_points(res, margin))
        bound = budget.grid_points_upper_bound(res, margin, REGION_22)
        assert n <= bound <= 3 * n + 100
    # The exploration bound holds for the worst search (every point stable, then bisection).
    for method, coarse, n in [("scan", 1, 30), ("bisect", 5, 150), ("bisect", 7, 40)]:
        for first_bad in (None, 1, n // 2, n):
            known: dict[int, bool] = {}
            while True:
                plan = plan_direction(n, known, method, coarse)
                if plan.done:
                    break
                for k in plan.need:
                    known[k] = first_bad is None or k < first_bad
            assert len(known) <= explore_flights_upper_bound(n, method, coarse)
    assert budget.parse_size("4G") == 4 * 2**30 and budget.parse_size("512M") == 512 * 2**20
    for bad in ("", "-1G", "lots", "nan", "1e400"):
        with pytest.raises(BudgetError):
            budget.parse_size(bad)
    with pytest.raises(BudgetError, match="200 flights would exceed the limit of 100"):
        budget.check(budget.Estimate("x", 200, 0), max_flights=100)


# ------------------------------------------------------------------ data loss
def test_codegen_out_dot_never_replaces_the_working_directory(tmp_path, monkeypatch, capsys):
    work = tmp_path / "work"
    work.mkdir()
    (work / "mine.txt").write_text("my notes")
    monkeypatch.chdir(work)
    refused(capsys, ["codegen", "--out", "."], "not written by tiltcas")
    refused(capsys, ["codegen", "--out", ""], "empty")
    # --force adds the export beside the user's file: the folder stays, the file stays.
    inode = os.stat(".").st_ino
    assert main(["codegen", "--out", ".", "--force", "--tests", "100"]) == 0
    assert os.getcwd() == str(work) and os.stat(".").st_ino == inode
    assert (work / "mine.txt").read_text() == "my notes" and (work / "Makefile").is_file()
    manifest = json.loads((work / ".tiltcas-manifest.json").read_text())["files"]
    assert "mine.txt" not in manifest and "Makefile" in manifest


def test_exporting_again_keeps_the_users_files(tmp_path, capsys):
    out = tmp_path / "ctl"
    assert main(["codegen", "--out", str(out), "--tests", "100"]) == 0
    (out / "my_main.c").write_text("int main(void) { return 0; }\n")
    (out / "README.md").write_text("edited by me")  # a tiltcas file the user changed
    refused(capsys, ["codegen", "--out", str(out), "--tests", "100", "--seed", "3"], "changed since")
    assert main(["codegen", "--out", str(out), "--tests", "100", "--seed", "3"] + ["--force"]) == 0
    assert (out / "my_main.c").read_text() == "int main(void) { return 0; }\n"
    assert "edited by me" not in (out / "README.md").read_text()
    # A file of the user's with a name the export uses is never replaced, even with --force.
    other = tmp_path / "other"
    other.mkdir()
    (other / "Makefile").write_text("all:\n")
    refused(capsys, ["codegen", "--out", str(other), "--force"], "never replaced")
    assert (other / "Makefile").read_text() == "all:\n" and len(list(other.iterdir())) == 1


def test_outputs_module_rules(tmp_path):
    from tiltcas.outputs import MANIFEST_NAME, check_file, prepare_dir

    d = prepare_dir(tmp_path / "new")
    assert not (tmp_path / "new").exists()  # nothing created by the check
    d.write_text("a.txt", "1")
    d.finish()
    assert set(json.loads((tmp_path / "new" / MANIFEST_NAME).read_text())["files"]) == {"a.txt"}
    d = prepare_dir(tmp_path / "new")  # a folder with the manifest is ours
    d.write_text("a.txt", "2")
    d.finish()
    assert (tmp_path / "new" / "a.txt").read_text() == "2"
    (tmp_path / "mine.png").write_text("not a figure")
    with pytest.raises(OutputError, match="not written by tiltcas"):
        check_file(tmp_path / "mine.png")
    with pytest.raises(OutputError, match="relative path"):
        d.check_name("../escape.txt")


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["simulate", "--gait", "0", "0", "0", "0", "--plot", "{file}/x.png"], "is a file"),
        (["atlas", *SWEEP, "--out", "{file}/atlas"], "is a file"),
        (["explore", *SWEEP, "--store", "{file}/s.sqlite"], "store"),
        (["explore", *SWEEP, "--store", ""], "--store is empty"),
        (["explore", *SWEEP, "--store", "{notstore}"], "not a tiltcas results store"),
        (["atlas", *SWEEP, "--parquet", "--no-store", "--out", "{tmp}/a"], "--no-store"),
        # found by the long fuzz profile: "~name" of no user raised RuntimeError in expanduser
        (["reproduce", "--only", "derivation", "--out", "~no-such-user-\u00dc/x"], "no such home folder"),
        (["atlas", *SWEEP, "--out", "~no-such-user-\u00dc"], "no such home folder"),
        # query --figure replaced any file (found by the fuzz: /dev/null.png, as root)
        (["query", "{tmp}", "--slice", "0", "0", "0", "0", "--figure", "{png}"], "not written by tiltcas"),
        (["query", "{tmp}", "--projection", "--figure", "{tmp}/x"], ".png, .pdf or .svg"),
        # a store path that is a device or a FIFO (size 0) was "filled" by replacing it
        (["explore", *SWEEP, "--store", "{fifo}"], "not a regular file"),
    ],
)
def test_unwritable_outputs_fail_before_the_work_with_status_2(argv, needle, capsys, tmp_path):
    (tmp_path / "f").write_text("x")
    (tmp_path / "mine.png").write_text("my figure")
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "notes.db").write_text("SQLite format 3\0 is how my file starts, but it is mine")
    subst = {"{file}": str(tmp_path / "f"), "{tmp}": str(tmp_path), "{notstore}": str(tmp_path / "notes.db")}
    subst |= {"{png}": str(tmp_path / "mine.png"), "{fifo}": str(tmp_path / "fifo")}
    args = []
    for a in argv:
        for k, v in subst.items():
            a = a.replace(k, v)
        args.append(a)
    refused(capsys, args, needle)
    assert (tmp_path / "notes.db").read_text().endswith("but it is mine")
    assert (tmp_path / "mine.png").read_text() == "my figure" and (tmp_path / "fifo").is_fifo()


# ------------------------------------------------------------------ silently wrong
def test_negative_numbers_in_e_notation_are_values():
    from tiltcas.cli import build_parser

    args = build_parser().parse_args(
        ["trim", "--gait", "-1e-3", "-.5", "-2E+0", "0", "--attitude", "-1e-2", "0"]
    )
    assert args.gait == [-1e-3, -0.5, -2.0, 0.0] and args.attitude == [-1e-2, 0.0]


def test_dt_must_divide_duration(capsys):
    from tiltcas.model.params import SimulationConfig

    refused(capsys, ["simulate", "--gait", "0", "0", "0", "0", "--duration", "1", "--dt", "0.6"], "dividing")
    with pytest.raises(ParameterError, match="1.2 s"):
        SimulationConfig(duration=1.0, dt=0.6)
    assert SimulationConfig(duration=1.0, dt=0.1).n_steps * 0.1 == pytest.approx(1.0, abs=1e-12)


def test_routh_verdict_does_not_overflow():
    from tiltcas.model.gains import routh_verdict

    # s^3 + K s^2 + K s + 1 is Hurwitz for every K > 1 (K * K > 1): by hand.
    for k in (1e3, 1e155, 1e200, 1e300):
        assert routh_verdict(k, k, 1.0) == "hurwitz"
    # (s + a)(s^2 + b) = s^3 + a s^2 + b s + a b: marginal; doubling a b makes it unstable.
    a, b = 1e200, 1e100
    assert routh_verdict(a, b, a * b) == "marginal"
    assert routh_verdict(a, b, 2 * a * b) == "unstable"
    assert routh_verdict(1.0, 1.0, 1.0) == "marginal" and routh_verdict(1.0, 2.0, 1e-300) == "hurwitz"
    with pytest.raises(ParameterError):
        routh_verdict(math.inf, 1.0, 1.0)


def test_no_agreement_from_nothing_and_custom_cases_are_not_paper_cases():
    from tiltcas.conditions.families import Case, all_cases
    from tiltcas.sweep.atlas import AtlasCase, check_triangle, paper_expects_triangle
    from tiltcas.sweep.explore import Outcome

    custom = Case("custom", 0.3, 0.31)
    assert paper_expects_triangle(custom) is None
    assert [paper_expects_triangle(c) for c in all_cases()].count(False) == 1
    paper = all_cases()[0]
    far = np.array([[5.0, 5.0]])  # one grid point, outside the Section 6.2 triangle
    res = AtlasCase(paper, far, (Outcome(paper.gait(5.0, 5.0), True),), 1.0)
    chk = check_triangle(res)
    assert chk.n_points == 0 and not chk.contains and not chk.agrees
    assert not check_triangle(AtlasCase(custom, far, (Outcome(custom.gait(5.0, 5.0), True),), 1.0)).agrees


# ------------------------------------------------------------------ API
@pytest.mark.parametrize("bad", ["1234", {0.1, 0.2, 0.3, 0.4}, {0: 0.1, 1: 0.2, 2: 0.3, 3: 0.4}, b"1234"])
def test_a_gait_is_an_ordered_sequence_of_numbers(bad):
    from tiltcas.model.params import as_gait

    with pytest.raises(ParameterError, match="sequence of 4"):
        as_gait(bad)
    assert as_gait(np.array([0.1, 0.2, 0.3, 0.4])) == (0.1, 0.2, 0.3, 0.4)


def test_inertia_of_a_body_and_rotation_of_the_start():
    from tiltcas.flight.simulator import Simulator
    from tiltcas.flight.starts import paper_initial_state
    from tiltcas.model.params import Vehicle

    with pytest.raises(ParameterError, match="triangle inequality"):
        Vehicle(inertia=(1e-3, 1e-3, 1.0))
    Vehicle(inertia=(1e-3, 1e-3, 2e-3))  # a thin plate: the equality case is a body
    with pytest.raises(ParameterError, match="criteria"):
        Simulator(criteria="x")
    sim = Simulator()
    with pytest.raises(ParameterError, match="reference"):
        sim.run((0.0, 0.0, 0.0, 0.0), offset=(0, 0, 0))
    x0 = np.array(paper_initial_state(), float)
    x0[6:15] *= 2.0  # 2 I is not a rotation
    with pytest.raises(ParameterError, match="rotation"):
        sim.run((0.0, 0.0, 0.0, 0.0), x0=x0)
    x0[6:15] = np.diag([1.0, 1.0, -1.0]).ravel(order="F")  # orthogonal, det -1: a reflection
    with pytest.raises(ParameterError, match="rotation"):
        sim.run((0.0, 0.0, 0.0, 0.0), x0=x0)


def test_bare_tiltcas_prints_usage(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: tiltcas") and "simulate" in out and "Exit status" in out


def test_every_option_has_help_with_a_default():
    """Item 5 of issue 11: every option of every command says what it is and its default."""
    import argparse

    from tiltcas.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for name, p in sub.choices.items():
        for a in p._actions:
            if isinstance(a, argparse._HelpAction) or not a.option_strings:
                continue
            h = a.help or ""
            if not h or ("default" not in h and "required" not in h and not a.required):
                missing.append(f"{name} {a.option_strings[0]}")
    assert not missing, missing
    simulate = sub.choices["simulate"]
    assert next(a for a in simulate._actions if a.dest == "backend").default == "auto"
    assert any("--no-progress" in a.option_strings for a in sub.choices["compare"]._actions)


# ------------------------------------------------------------------ processes and stores
# Killed runs and runs sharing a store, with real processes: tests/test_hardening_processes.py.


def _open_store(path, barrier, queue):
    from tiltcas.sweep.store import ResultStore

    barrier.wait()
    try:
        with ResultStore(path) as s:
            s.count()
        queue.put("ok")
    except Exception as exc:  # noqa: BLE001 - reported to the parent
        queue.put(repr(exc))


def test_brand_new_store_opened_by_many_runs_at_once(tmp_path):
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    results = []
    for trial in range(4):
        path = str(tmp_path / f"s{trial}" / "store.sqlite")
        barrier, queue = ctx.Barrier(8), ctx.Queue()
        procs = [ctx.Process(target=_open_store, args=(path, barrier, queue)) for _ in range(8)]
        for p in procs:
            p.start()
        results += [queue.get(timeout=60) for _ in procs]
        for p in procs:
            p.join(30)
    assert results == ["ok"] * 32


def test_staging_folder_of_a_killed_process_is_removed_by_the_next_one(tmp_path):
    """A SIGKILLed run leaves its staging folder; the next staging in that folder removes it,
    but never a folder whose owner still holds its lock (another PID namespace sharing the
    host name), one of another host, or one younger than a minute."""
    import subprocess
    import sys
    from pathlib import Path

    from tiltcas.outputs import _staging_prefix, prepare_dir

    code = (
        "import os, sys, time\n"
        "from tiltcas.outputs import prepare_dir\n"
        "with prepare_dir(sys.argv[1], force=True).staging() as tmp:\n"
        "    (tmp / 'half.txt').write_text('half')\n"
        "    if len(sys.argv) > 2:  # named like a dead PID of this host, as in another container\n"
        "        fake = tmp.with_name(sys.argv[2])\n"
        "        os.rename(tmp, fake)\n"
        "        tmp = fake\n"
        "    print(tmp, flush=True)\n"
        "    time.sleep(60)\n"
    )

    def child(*extra):
        p = subprocess.Popen(
            [sys.executable, "-c", code, str(tmp_path), *extra], stdout=subprocess.PIPE, text=True
        )
        return p, Path(p.stdout.readline().strip())

    old = 1_000_000_000  # 2001: long past the grace minute
    killed, left = child()
    killed.kill()
    killed.wait()
    alive, locked = child(_staging_prefix(2**22 + 12345) + "x")  # a PID that is not running here
    other = tmp_path / ".tiltcas-partial-elsewhere-1-x"  # another host's: never touched
    huge = tmp_path / (_staging_prefix(10**20) + "x")  # a PID no kill() accepts: lock free, removed
    young = tmp_path / (_staging_prefix(2**22 + 12346) + "x")  # dead owner, but just made
    for d in (other, huge, young):
        d.mkdir()
    for d in (left, locked, other, huge):
        os.utime(d, (old, old))
    try:
        assert left.is_dir() and left.name.startswith(_staging_prefix(killed.pid))
        with prepare_dir(tmp_path, force=True).staging() as tmp:
            assert tmp.is_dir() and not left.exists() and not huge.exists()
            kept = sorted(p.name for p in tmp_path.glob(".tiltcas-partial-*"))
            assert kept == sorted(p.name for p in (tmp, locked, other, young))
    finally:
        alive.kill()
        alive.wait()


def test_json_output_stays_clean_when_a_c_library_prints_to_stdout(tmp_path):
    """A solver printing from C on descriptor 1 (qpOASES does on some failures) goes to stderr."""
    import subprocess
    import sys

    code = (
        "import ctypes, sys\n"
        "from tiltcas import cli\n"
        "from tiltcas.cli.common import print_json\n"
        "def noisy(args):\n"
        "    libc = ctypes.CDLL(None)\n"
        "    libc.printf(b'ERROR: Premature homotopy termination\\n')\n"
        "    print_json({'ok': 1})\n"
        "    libc.printf(b'more C output, still buffered\\n')\n"
        "    return 0\n"
        "parser = cli.build_parser\n"
        "def build():\n"
        "    p = parser()\n"
        "    parse = p.parse_args\n"
        "    p.parse_args = lambda argv: setattr(a := parse(argv), 'func', noisy) or a\n"
        "    return p\n"
        "cli.build_parser = build\n"
        "sys.exit(cli.main(['simulate', '--gait', '0', '0', '0', '0', '--json']))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == {"ok": 1}
    assert "Premature homotopy termination" in out.stderr and "still buffered" in out.stderr
