"""Property-based fuzzing of every command's parser and entry point (issue 12, item 5).

Hypothesis draws, for a command, some of its options (read from the parser itself, so a
new option is fuzzed without editing this file) and values for them: numbers of every
magnitude and sign (0, -0, 5e-324, 1e308, negative e-notation, huge integers), NaN, inf,
empty strings, text, and paths (absent, a file, a folder, unwritable, "."). Each
invocation runs in a forked child of a fuzz server (a clean process with tiltcas loaded)
under an address-space limit and a time limit; the property:

* no traceback, the child is not killed (time or memory limit);
* the exit status is one of :data:`tiltcas.cli.EXIT_STATUS` (0, 1, 2);
* a failure says so in exactly one line on stderr.

Valid inputs do run: each command gets cheap base options (one case, the serial executor,
small ``--max-flights`` / ``--memory-limit``) that the fuzzed options may override, so the
work limits are part of what is tested.

The input surfaces get invocations of their own (:data:`SURFACES`, a third of the draws):
vehicle files (binary, not UTF-8, nested, over the size limit, fields of wrong types, a FIFO,
a valid one), reference CSV files of ``track`` (values of 1e308, an over-long field, binary,
empty, header only, NaN), printed-conditions files, 4-D atlas folders for ``query`` and
``atlas4d --out`` (a garbage tile, a column-less tile, a manifest that is a list, has no grid,
is not JSON, a valid atlas), and ``codegen --out`` folders holding user files, one with a
tiltcas manifest and one whose ``cbf_qp`` is a symbolic link to the user's folder. The
property also checks that every user file of those folders is left as it was.

Profiles: ``ci`` (default, under a minute) and ``long`` (``TILTCAS_FUZZ=long``, 5,000
invocations); ``TILTCAS_FUZZ_EXAMPLES=N`` sets the count directly.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import pytest

pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from tiltcas.cli import EXIT_STATUS, build_parser  # noqa: E402

PROFILE = os.environ.get("TILTCAS_FUZZ", "ci")
EXAMPLES = int(os.environ.get("TILTCAS_FUZZ_EXAMPLES", 5000 if PROFILE == "long" else 80))
#: Per-invocation limits: seconds, and address space beyond the server's own (bytes).
TIME_LIMIT = 60 if PROFILE == "long" else 30
#: Record every failing invocation and fail once at the end (the long profile's default: it
#: counts all the defects of one run) instead of stopping and shrinking at the first.
COLLECT = os.environ.get("TILTCAS_FUZZ_COLLECT", "1" if PROFILE == "long" else "0") == "1"
MEMORY_HEADROOM = 3 * 2**30

SERVER = r"""
import json, os, resource, signal, sys, tempfile, traceback
import matplotlib
matplotlib.use("Agg")
from tiltcas.cli import build_parser, main
import tiltcas.flight.simulator, tiltcas.sweep.explore, tiltcas.sweep.store  # warm
import tiltcas.sweep.executors, tiltcas.codegen  # warm
build_parser()
out = os.fdopen(os.dup(1), "w")
os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
time_limit, headroom = int(sys.argv[1]), int(sys.argv[2])
def vm_bytes():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
out.write("ready\n"); out.flush()
for line in sys.stdin:
    req = json.loads(line)
    err = tempfile.TemporaryFile()
    pid = os.fork()
    if pid == 0:
        try:
            os.chdir(req["cwd"])
            os.dup2(err.fileno(), 2)
            os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
            limit = vm_bytes() + headroom
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
            signal.alarm(time_limit)
            try:
                code = main(req["argv"])
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
            except BaseException:
                traceback.print_exc()
                code = 99
            sys.stderr.flush()
        finally:
            os._exit(code if isinstance(code, int) and 0 <= code < 256 else 98)
    _, status, usage = os.wait4(pid, 0)
    err.seek(0)
    text = err.read().decode("utf-8", "replace")
    err.close()
    res = {
        "code": os.WEXITSTATUS(status) if os.WIFEXITED(status) else None,
        "signal": os.WTERMSIG(status) if os.WIFSIGNALED(status) else None,
        "stderr": text[-4000:],
        "maxrss_kb": usage.ru_maxrss,
    }
    out.write(json.dumps(res) + "\n"); out.flush()
"""

#: Cheap base options per command; the fuzzed options come after and may override them.
BASE: dict[str, list[str]] = {
    "simulate": ["--gait", "-0.1", "0.1", "-0.2", "0.1", "--duration", "0.2", "--backend", "sx"],
    # (the 0.2 s flights get a settling window of 0.2 s below: a longer window is refused)
    "reproduce": ["--quick", "--only", "derivation", "--out", "{tmp}/reproduce"],
    "codegen": ["--out", "{tmp}/export", "--tests", "100"],
    "conditions": ["--no-meanings", "--hover"],
    "trim": ["--gait", "-0.1", "0.1", "-0.2", "0.1"],
    "explore": ["--case", "0", "0", "--direction", "23", "--resolution", "0.5", "--duration", "0.2"],
    "atlas": ["--case", "0", "0", "--resolution", "0.75", "--margin", "0", "--duration", "0.2"],
    # compare judges its flights over the 2 s settling window (it has no --settle-window)
    "compare": ["--controllers", "gait1", "--starts", "paper", "--integrators", "rk4", "--duration", "2"],
}
SWEEP_BASE = ["--executor", "serial", "--no-progress", "--store", "{tmp}/store.sqlite", "--backend", "sx"]
LIMITS = ["--max-flights", "20", "--memory-limit", "700M"]
for _name in ("explore", "atlas"):
    BASE[_name] += (
        SWEEP_BASE + LIMITS + (["--no-figures", "--out", "{tmp}/atlas"] if _name == "atlas" else [])
    )
BASE["compare"] += LIMITS
for _name in ("simulate", "explore", "atlas"):
    BASE[_name] += ["--settle-window", "0.2"]
# atlas4d: 2 x 2 x 1 x 1 gaits of 0.2 s in a fresh directory; query: that directory.
BASE["atlas4d"] = ["--resolution", "0.75", "--box", "-0.75", "0", "-0.75", "0", "0", "0", "0", "0"]
BASE["atlas4d"] += ["--duration", "0.2", "--settle-window", "0.2", "--executor", "serial", "--backend", "sx"]
BASE["atlas4d"] += ["--no-progress"]
BASE["atlas4d"] += ["--max-flights", "20", "--out", "{tmp}/atlas4d"]
BASE["query"] = ["{tmp}/atlas4d"]
BASE["simulate"] += ["--memory-limit", "400M"]
BASE["track"] = ["--duration", "0.2", "--settle-window", "0.2", "--memory-limit", "400M"]
BASE["rotorpy"] = ["--gait", "-0.1", "0.1", "-0.2", "0.1", "--duration", "0.2", "--settle-window", "0.2"]
BASE["rotorpy"] += ["--control-rate", "100", "--max-steps", "2000"]


def _options() -> dict[str, list[argparse.Action]]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {
        name: [a for a in p._actions if a.option_strings and not isinstance(a, argparse._HelpAction)]
        for name, p in sub.choices.items()
    }


OPTIONS = _options()
SPECIAL_NUMBERS = [
    "0",
    "-0",
    "-0.0",
    "1",
    "-1",
    "5e-324",
    "-5e-324",
    "1e-300",
    "1e308",
    "-1e308",
    "1e309",
    "2e-9",
    "-1e-3",
    "1e3",
    "1e6",
    "99999999999999999999999",
    "-99999999999999999999999",
    "nan",
    "-nan",
    "inf",
    "-inf",
    "NaN",
    "Infinity",
    "0x10",
    "1_000",
    "1e",
    "--",
    "-",
    "0.5",
    "3",
    "-7",
]
# Every path stays harmless when the tests run as root (as in a CI container): a folder
# nobody can write into stands for "/", "~" is a fresh home folder inside the fuzz folder.
PATHS = [
    "",
    ".",
    "..",
    "/proc",
    "/proc/version",
    "/dev/null",
    "/proc/nonexistent/dir/x",
    "{tmp}/file",
    "{tmp}/file/x",
    "{tmp}/dir",
    "{tmp}/new/deep/x",
    "{tmp}/ro/x",
    "{tmp}/x.png",
    "{tmp}/x.xyz",
    "~",
    "a\nb",
]


# ------------------------------------------------------------------ the input surfaces
_NESTED = b"[" * 100_000 + b"]" * 100_000
#: Vehicle files (``--vehicle``): name -> content (None: a FIFO, made by _prepare).
VEHICLE_FILES: dict[str, bytes | None] = {
    "veh_ok.toml": b'design = "rigid"\n[vehicle]\nm = 0.5\n[plant]\nmodel = "rigid"\nrotor_inertia = 2e-5\n'
    b"[timing]\nrate = 500\ndelay_steps = 1\n",
    "veh_binary.toml": b"\x00\x01\x02[vehicle]\nm = 1\n",
    "veh_latin1.toml": "[vehicle]\n# masse \xe9\nm = 1\n".encode("latin-1"),
    "veh_nested.json": _NESTED,
    "veh_nested.toml": b"a = " + _NESTED + b"\n",
    "veh_huge.json": b" " * (2**20 + 1) + b"{}",
    "veh_types1.json": b'{"timing": {"delay_steps": "2"}}',
    "veh_types2.json": b'{"timing": {"seed": NaN, "noise": null}}',
    "veh_types3.json": b'{"timing": {"rate": Infinity}}',
    "veh_types4.json": b'{"vehicle": {"m": [1, 2]}, "plant": {"motor_limits": false}}',
    "veh_types5.json": b'{"vehicle": {"m": 1' + b"0" * 400 + b"}}",
    "veh_list.json": b"[1, 2, 3]",
    "veh_empty.toml": b"",
    "veh_fifo.toml": None,
}
#: Reference CSV files of ``track --reference FILE``.
CSV_FILES: dict[str, bytes] = {
    "ref_ok.csv": b"t,X,Y,Z\n0,0,0,0\n1,0.1,0,0\n2,0,0.1,0\n",
    "ref_1e308.csv": b"t,X,Y,Z\n0,0,0,0\n1,1e308,0,0\n2,0,0,0\n",
    "ref_close.csv": b"t,X,Y,Z\n0,0,0,0\n1e-300,1,0,0\n2,0,0,0\n",
    "ref_field.csv": b"t,X,Y,Z\n0,0,0,0\n1," + b"1" * 140_000 + b",0,0\n",
    "ref_binary.csv": b"\x00\xff\xfe,t\n\x01,\x02\n",
    "ref_empty.csv": b"",
    "ref_header.csv": b"t,X,Y,Z\n",
    "ref_nan.csv": b"t,X,Y,Z\n0,nan,0,0\n1,inf,0,0\n",
    "ref_backwards.csv": b"t,X,Y,Z\n2,0,0,0\n1,0,0,0\n0,0,0,0\n",
    "ref_columns.csv": b"a,b\n1,2\n",
}
#: Printed-conditions files of ``conditions --printed FILE``.
PRINTED_FILES: dict[str, bytes] = {
    "printed_binary.json": b"\x00\xff{",
    "printed_nested.json": _NESTED,
    "printed_list.json": b"[1, 2]",
    "printed_types.json": b'{"17": 3, "19": [null]}',
}
#: 4-D atlas folders (``query DIR``, ``atlas4d --out DIR``), made by _prepare from one real atlas.
ATLAS_DIRS = ("a4_ok", "a4_tile", "a4_colless", "a4_list", "a4_nogrid", "a4_notjson", "a4_outside")
#: ``codegen --out`` folders with the user's files (and a symbolic link out of the folder).
CODEGEN_DIRS = ("cg_user", "cg_owned", "cg_link", "cg_filelink")
#: (option, files, commands that take it): a third of the draws exercise one of these.
SURFACES: list[tuple[str, tuple[str, ...], tuple[str, ...]]] = [
    (
        "--vehicle",
        tuple(VEHICLE_FILES),
        ("simulate", "track", "compare", "vehicle", "atlas4d", "explore", "atlas"),
    ),
    ("--reference", tuple(CSV_FILES), ("track",)),
    ("--printed", tuple(PRINTED_FILES), ("conditions",)),
    ("DIR", ATLAS_DIRS, ("query",)),
    ("--out", ATLAS_DIRS, ("atlas4d",)),
    ("--out", CODEGEN_DIRS, ("codegen",)),
]
#: User files in the surfaces' folders: (path under the fuzz folder, content), checked after every call.
USER_FILES: dict[str, str] = {
    "cg_user/notes.txt": "the user's notes",
    "cg_user/cbf_qp/user.c": "/* the user's */",
    "cg_owned/notes.txt": "the user's notes",
    "cg_owned/cbf_qp/user.c": "/* the user's */",
    "cg_owned/cbf_qp/sub/more.txt": "the user's",
    "cg_link/notes.txt": "the user's notes",
    "cg_filelink/notes.txt": "the user's notes",
    "linked/target.txt": "the user's, behind a link",
}


def _token() -> st.SearchStrategy[str]:
    floats = st.floats(allow_nan=True, allow_infinity=True).map(repr)
    ints = st.integers(min_value=-(10**30), max_value=10**30).map(str)
    text = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=12)
    return st.one_of(
        st.sampled_from(SPECIAL_NUMBERS),
        floats,
        ints,
        st.sampled_from(PATHS),
        text.filter(lambda t: "\0" not in t),
    )


@st.composite
def _fuzzed_options(draw, name: str, argv: list[str], min_size: int = 1) -> list[str]:
    actions = draw(st.lists(st.sampled_from(OPTIONS[name]), min_size=min_size, max_size=3, unique_by=id))
    return _with_values(draw, name, argv, actions)


@st.composite
def invocation(draw) -> list[str]:
    """One command line: a command, its base options, then fuzzed options (or an input surface)."""
    if draw(st.integers(0, 2)) == 0:
        option, files, commands = draw(st.sampled_from(SURFACES))
        name = draw(st.sampled_from(commands))
        path = "{tmp}/" + draw(st.sampled_from(files))
        base = BASE.get(name, [])
        argv = [name, path, *base[1:]] if option == "DIR" else [name, *base, option, path]
        return draw(_fuzzed_options(name, argv, min_size=0))
    name = draw(st.sampled_from(sorted(OPTIONS)))
    argv = [name] + BASE.get(name, [])
    if draw(st.integers(0, 9)) == 0:  # sometimes anything at all, for the parser
        return argv + draw(st.lists(_token(), max_size=6))
    actions = draw(st.lists(st.sampled_from(OPTIONS[name]), min_size=1, max_size=3, unique_by=id))
    return _with_values(draw, name, argv, actions)


def _with_values(draw, name: str, argv: list[str], actions) -> list[str]:
    """``argv`` and each of ``actions`` with drawn values."""
    for a in actions:
        argv.append(draw(st.sampled_from(a.option_strings)))
        if a.nargs == 0:
            continue
        # Valid stages of reproduce other than the base's quick one run for minutes: legitimate
        # work, not what this test is about, so its choices are fuzzed with bad values only.
        if a.choices is not None and name != "reproduce" and draw(st.integers(0, 2)) > 0:
            pool = st.sampled_from([str(c) for c in a.choices])
        else:
            pool = _token()
        n = (
            a.nargs
            if isinstance(a.nargs, int)
            else (1 if a.nargs in (None, "?") else draw(st.integers(0, 3)))
        )
        if draw(st.integers(0, 7)) == 0:
            n = max(0, n + draw(st.sampled_from([-1, 1])))  # a wrong count now and then
        argv += [draw(pool) for _ in range(n)]
    return argv


def _server_env(home) -> dict[str, str]:
    """The environment of the fuzz server: a fresh HOME, the same compiled-code and font caches."""
    import matplotlib

    from tiltcas.codegen.builder import BUILD_DIR_ENV, default_build_dir

    env = {**os.environ, "HOME": str(home), "MPLCONFIGDIR": matplotlib.get_cachedir()}
    env[BUILD_DIR_ENV] = str(default_build_dir())
    return env


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuzz")
    (tmp / "home").mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVER, str(TIME_LIMIT), str(MEMORY_HEADROOM)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=_server_env(tmp / "home"),
    )
    assert proc.stdout.readline().strip() == "ready"
    yield proc, tmp
    proc.stdin.close()
    proc.wait(30)


def _prepare(tmp) -> None:
    (tmp / "file").write_text("a file")
    (tmp / "dir").mkdir(exist_ok=True)
    (tmp / "dir" / "mine.txt").write_text("the user's")
    ro = tmp / "ro"
    ro.mkdir(exist_ok=True)
    ro.chmod(0o555)
    _prepare_surfaces(tmp)


def _prepare_surfaces(tmp) -> None:
    """The files and folders of :data:`SURFACES` (made once per run, from real tiltcas outputs)."""
    import shutil

    from tiltcas.cli import main

    if (tmp / "surfaces-ready").exists():
        return
    for files in (VEHICLE_FILES, CSV_FILES, PRINTED_FILES):
        for name, content in files.items():
            if content is None:
                os.mkfifo(tmp / name)
            else:
                (tmp / name).write_bytes(content)
    # 4-D atlas folders: one real (small) atlas, then each copy damaged in one way
    a4 = [a.replace("{tmp}/atlas4d", str(tmp / "a4_ok")) for a in BASE["atlas4d"]]
    assert main(["atlas4d", *a4]) == 0
    tiles = sorted((tmp / "a4_ok" / "data").rglob("*.parquet"))
    for name in ATLAS_DIRS[1:]:
        shutil.copytree(tmp / "a4_ok", tmp / name)
    first = tiles[0].relative_to(tmp / "a4_ok")
    (tmp / "a4_tile" / first).write_bytes(b"garbage" * 10)
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"x": [1]}), tmp / "a4_colless" / first)
    (tmp / "a4_list" / "atlas4d.json").write_text("[1, 2]")
    manifest = json.loads((tmp / "a4_ok" / "atlas4d.json").read_text())
    (tmp / "a4_nogrid" / "atlas4d.json").write_text(
        json.dumps({k: v for k, v in manifest.items() if k != "grid"})
    )
    (tmp / "a4_notjson" / "atlas4d.json").write_bytes(b"\xff{not json")
    (tmp / "a4_outside" / "user.txt").write_text("the user's")
    # codegen folders: the user's files beside a real export, and links out of the folder
    (tmp / "linked").mkdir()
    (tmp / "linked" / "target.txt").write_text(USER_FILES["linked/target.txt"])
    (tmp / "cg_user" / "cbf_qp").mkdir(parents=True)
    assert main(["codegen", "--out", str(tmp / "cg_owned"), "--tests", "100", "--allocation", "cbf-qp"]) == 0
    shutil.copytree(tmp / "cg_owned", tmp / "cg_link", symlinks=True)
    shutil.rmtree(tmp / "cg_link" / "cbf_qp")
    (tmp / "cg_link" / "cbf_qp").symlink_to(tmp / "linked", target_is_directory=True)
    shutil.copytree(tmp / "cg_owned", tmp / "cg_filelink", symlinks=True)
    (tmp / "cg_filelink" / "main.c").unlink()
    (tmp / "cg_filelink" / "main.c").symlink_to(tmp / "linked" / "target.txt")
    for rel, text in USER_FILES.items():
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp / rel).write_text(text)
    (tmp / "surfaces-ready").write_text("")


STATS = {"invocations": 0, "max_rss_kb": 0, "codes": {}, "seconds": 0.0}
FAILURES: dict[str, str] = {}  # with COLLECT: one example per distinct failure


def _failure_key(err: str, code) -> str:
    """A failure's identity: the last line of its traceback (or its status and message)."""
    lines = [ln.strip() for ln in err.splitlines() if ln.strip()]
    where = [ln for ln in lines if ln.startswith('File "')]
    return f"{code}: {where[-1] if where else ''} {lines[-1] if lines else ''}"


def _check_result(res: dict, err: str, where: str, tmp) -> None:
    """The property of one invocation (see the module docstring)."""
    assert res["signal"] is None, f"killed by signal {res['signal']} (time or memory limit): {where}"
    assert "Traceback" not in err, where
    assert res["code"] in EXIT_STATUS and res["code"] != 130, where
    if res["code"] != 0:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1, where
    assert (tmp / "dir" / "mine.txt").read_text() == "the user's", where  # never removed or replaced
    for rel, text in USER_FILES.items():  # the user's files of the surfaces' folders, too
        f = tmp / rel
        assert f.is_file() and not f.is_symlink() and f.read_text() == text, f"{rel} changed: {where}"
    assert (tmp / "cg_link" / "cbf_qp").is_symlink() and (tmp / "a4_outside" / "user.txt").is_file(), where


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork, /proc and RLIMIT_AS")
def test_every_command_survives_fuzzed_arguments(fuzz_server, capsys):
    proc, tmp = fuzz_server
    _prepare(tmp)
    t0 = time.perf_counter()

    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        database=None,
        derandomize=PROFILE != "long",
        suppress_health_check=list(HealthCheck),
    )
    @given(invocation())
    def check(argv):
        argv = [a.replace("{tmp}", str(tmp)) for a in argv]
        proc.stdin.write(json.dumps({"argv": argv, "cwd": str(tmp / "dir")}) + "\n")
        proc.stdin.flush()
        t = time.perf_counter()
        res = json.loads(proc.stdout.readline())
        STATS["slowest"] = max(STATS.get("slowest", (0.0, [])), (time.perf_counter() - t, argv))
        STATS["invocations"] += 1
        STATS["max_rss_kb"] = max(STATS["max_rss_kb"], res["maxrss_kb"])
        STATS["codes"][str(res["code"])] = STATS["codes"].get(str(res["code"]), 0) + 1
        err = res["stderr"]
        where = f"tiltcas {' '.join(map(repr, argv))}\n{err}"
        if COLLECT:
            try:
                _check_result(res, err, where, tmp)
            except AssertionError as exc:
                FAILURES.setdefault(_failure_key(err, res["code"]), str(exc))
            return
        _check_result(res, err, where, tmp)

    try:
        check()
        assert not FAILURES, f"{len(FAILURES)} distinct failures:\n" + "\n\n".join(FAILURES.values())
    finally:
        (tmp / "ro").chmod(0o755)
        STATS["seconds"] = time.perf_counter() - t0
        with capsys.disabled():
            print(
                f"\nfuzz ({PROFILE}): {STATS['invocations']} invocations in {STATS['seconds']:.1f} s, "
                f"exit statuses {dict(sorted(STATS['codes'].items()))}, largest peak memory of a call "
                f"{STATS['max_rss_kb'] / 1024:.0f} MiB; slowest {STATS.get('slowest')}; "
                f"distinct failures {len(FAILURES)}"
            )
