"""Generated C: compiled vs symbolic, the exported folder's own test, cache and failures."""

from __future__ import annotations

import json
import shutil

import casadi as ca
import numpy as np
import pytest

from tiltcas import codegen
from tiltcas.cli import main
from tiltcas.errors import CodegenError, ParameterError
from tiltcas.flight.simulator import Simulator
from tiltcas.model.dynamics import plant_state
from tiltcas.model.feedback import build_feedback
from tiltcas.model.params import GAIT_1, GAIT_2, Gains, SimulationConfig, Vehicle

#: Tolerances of this file (relative error |a - b| / max(1, |b|) unless stated).
TOL = {
    "compiled_vs_sx": 1e-12,  # one controller call, 200 random states
    "backend_states": 1e-10,  # compiled vs SX RK4, 2 s of flight, every state entry
}

HAVE_CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
HAVE_MAKE = shutil.which("make")
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler on PATH")
needs_make = pytest.mark.skipif(not (HAVE_CC and HAVE_MAKE), reason="no C compiler or make on PATH")
HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)


def rel_err(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))


def sx_reference(n: int, seed: int, gait=None) -> dict:
    """Foundation SX fl_control on random inputs: the independent reference."""
    d = codegen.random_controller_inputs(n, seed, gait)
    u, det, cond, _ = build_feedback().control.map(n)(d["x"].T, d["ref"].T, d["alpha"].T, d["gains"].T)
    return d | {"u": np.asarray(u), "det": np.asarray(det), "cond": np.asarray(cond)}


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("codegen-build")


@pytest.fixture(scope="module")
def controller_artifact(build_dir):
    if not HAVE_CC:
        pytest.skip("no C compiler on PATH")
    return codegen.build([codegen.controller_function()], "ctl", build_dir=build_dir)


# ------------------------------------------------------------------ no compiler needed
def test_build_dir_is_absolute(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(codegen.BUILD_DIR_ENV, "rel/cache")
    assert codegen.default_build_dir() == tmp_path.resolve() / "rel" / "cache"
    monkeypatch.delenv(codegen.BUILD_DIR_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert codegen.default_build_dir() == (tmp_path / "xdg" / "tiltcas" / "codegen").resolve()


def test_build_dir_of_an_unknown_user_is_a_clear_error(monkeypatch):
    from tiltcas.errors import ParameterError

    monkeypatch.setenv(codegen.BUILD_DIR_ENV, "~no_such_user_tiltcas/cache")
    with pytest.raises(ParameterError, match=r"TILTCAS_BUILD_DIR = '~no_such_user_tiltcas/cache'"):
        codegen.default_build_dir()


def test_options_and_backend_are_validated():
    with pytest.raises(ParameterError, match="flags"):
        codegen.CompilerOptions(flags="-O3 -fPIC")
    with pytest.raises(ParameterError, match="backend"):
        Simulator(backend="gpu")


def test_missing_compiler_is_one_clear_error(monkeypatch):
    with pytest.raises(codegen.CompilerNotFoundError, match="install a C compiler"):
        codegen.find_compiler("no-such-cc-tiltcas")
    monkeypatch.setenv("CC", "no-such-cc-tiltcas")  # a named compiler never falls back
    with pytest.raises(codegen.CompilerNotFoundError, match="no-such-cc-tiltcas"):
        codegen.find_compiler()


@pytest.mark.parametrize("gait", [None, GAIT_2])
def test_exported_function_is_the_fl_law(gait):
    """The CSE'd (and gait-folded) Function equals the foundation's fl_control."""
    fn = codegen.controller_function(gait=gait)
    ref = sx_reference(100, seed=3, gait=gait)
    args = [ref["x"].T, ref["ref"].T] + ([ref["alpha"].T] if gait is None else []) + [ref["gains"].T]
    u, det, cond = fn.map(100)(*args)
    assert fn.name() == codegen.CONTROLLER_NAME
    assert fn.name_in() == (["x", "ref", "alpha", "gains"] if gait is None else ["x", "ref", "gains"])
    assert rel_err(u, ref["u"]) <= TOL["compiled_vs_sx"]
    assert np.max(np.abs(np.asarray(det) - ref["det"]) / np.abs(ref["det"])) <= TOL["compiled_vs_sx"]
    assert rel_err(cond, ref["cond"]) <= TOL["compiled_vs_sx"]


def test_export_folder_is_complete(tmp_path):
    res = codegen.export_controller(tmp_path / "ctl", n_tests=120, seed=1)
    names = {p.name for p in res.directory.iterdir()}
    expected = {
        "tiltcas_fl_control.c",
        "tiltcas_fl_control.h",
        "tiltcas_controller.c",
        "tiltcas_controller.h",
        "README.md",
        "Makefile",
        "main.c",
        "test_controller.c",
        "reference_data.h",
        "bench_controller.c",
        codegen.EXPORT_MANIFEST,
        ".tiltcas-manifest.json",  # tiltcas.outputs: which files of the folder are tiltcas's
    }
    assert names == expected == set(res.files)
    manifest = json.loads((res.directory / codegen.EXPORT_MANIFEST).read_text())
    assert manifest["digest"] == res.digest and manifest["n_tests"] == 120 and manifest["gait"] is None
    readme = (res.directory / "README.md").read_text()
    for word in (
        "`x` | 16",
        "`ref` | 16",
        "`alpha` | 4",
        "`gains` | 12",
        "`u` | 4",
        "`det_delta`",
        "`cond_delta`",
        "make test",
        "varpi4 [rad/s]",
    ):
        assert word in readme
    data = (res.directory / "reference_data.h").read_text()
    assert "#define TILTCAS_N_TESTS 120" in data and "REF_ALPHA" in data
    assert [p.name for p in tmp_path.iterdir()] == ["ctl"]  # no partial folder left


def test_export_with_gait_bakes_alpha(tmp_path):
    res = codegen.export_controller(tmp_path / "g1", gait=GAIT_1, n_tests=100)
    header = (res.directory / "tiltcas_controller.h").read_text()
    assert "#define TILTCAS_GAIT_FIXED 1" in header and "alpha[4]" not in header
    assert "REF_ALPHA" not in (res.directory / "reference_data.h").read_text()
    assert res.gait == GAIT_1


def test_export_failures_leave_nothing_half_written(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    with pytest.raises(codegen.ExportError, match="cannot write"):
        codegen.export_controller(blocker / "out", n_tests=100)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(codegen.ExportError, match="not empty"):
        codegen.export_controller(foreign, n_tests=100)
    assert [p.name for p in foreign.iterdir()] == ["notes.txt"]
    # A crash while writing: the previous export stays complete, no partial folder appears.
    good = codegen.export_controller(tmp_path / "ctl", n_tests=100)
    before = {p.name: p.read_bytes() for p in good.directory.iterdir()}

    def broken(directory, *args, **kwargs):
        (directory / "README.md").write_text("half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(codegen.export, "_write_export", broken)  # where it is defined and called
    with pytest.raises(codegen.ExportError, match="No space left"):
        codegen.export_controller(tmp_path / "ctl", n_tests=100, seed=5)
    assert {p.name: p.read_bytes() for p in good.directory.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "ctl", "foreign"]


def test_cli_error_is_one_line(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert main(["codegen", "--out", str(tmp_path / "f" / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tiltcas codegen: error: cannot write") and len(err.splitlines()) == 1


# ------------------------------------------------------------------ compiler needed
@pytest.mark.compiler
@needs_cc
def test_compiled_controller_matches_sx(controller_artifact):
    ext = controller_artifact.load()
    ref = sx_reference(200, seed=11)
    u, det, cond = ext.map(200)(ref["x"].T, ref["ref"].T, ref["alpha"].T, ref["gains"].T)
    assert rel_err(u, ref["u"]) <= TOL["compiled_vs_sx"]
    assert np.max(np.abs(np.asarray(det) - ref["det"]) / np.abs(ref["det"])) <= TOL["compiled_vs_sx"]
    assert rel_err(cond, ref["cond"]) <= TOL["compiled_vs_sx"]


@pytest.mark.compiler
@needs_cc
def test_loaded_artifact_is_the_one_built(controller_artifact, build_dir):
    art = controller_artifact
    fn = codegen.controller_function()
    assert art.digest == codegen.formulation_digest([fn], codegen.CompilerOptions())
    assert art.embedded_digest() == art.digest  # read from the library itself
    assert art.directory.parent == build_dir and art.library.is_file()
    # Another formulation's library in this artifact's place is refused, not loaded.
    other = codegen.build([codegen.controller_function(Vehicle(m=0.5))], "ctl", build_dir=build_dir)
    assert other.digest != art.digest and other.directory != art.directory
    impostor = codegen.Artifact("ctl", other.directory, art.digest, art.functions, cached=True)
    with pytest.raises(codegen.ArtifactMismatchError):
        impostor.load()


@pytest.mark.compiler
@needs_cc
def test_cache_hit_and_invalidation(controller_artifact, build_dir):
    art = controller_artifact
    mtime = art.library.stat().st_mtime_ns
    again = codegen.build([codegen.controller_function()], "ctl", build_dir=build_dir)
    assert again.cached and again.directory == art.directory
    assert again.library.stat().st_mtime_ns == mtime  # not rebuilt
    o2 = codegen.CompilerOptions(flags=("-O2", "-fPIC", "-shared"))
    flags_changed = codegen.build([codegen.controller_function()], "ctl", o2, build_dir)
    assert not flags_changed.cached and flags_changed.digest != art.digest
    gait_changed = codegen.build([codegen.controller_function(gait=GAIT_1)], "ctl", build_dir=build_dir)
    assert not gait_changed.cached and gait_changed.digest not in (art.digest, flags_changed.digest)
    # Both builds are still correct (the loaded library matches its own formulation).
    ref = sx_reference(20, seed=2, gait=GAIT_1)
    u = gait_changed.load().map(20)(ref["x"].T, ref["ref"].T, ref["gains"].T)[0]
    assert rel_err(u, ref["u"]) <= TOL["compiled_vs_sx"]


@pytest.mark.compiler
@needs_cc
def test_compiler_error_is_reported_and_not_cached(build_dir):
    bad = codegen.CompilerOptions(flags=("-O3", "-fPIC", "-shared", "-fno-such-flag-tiltcas"))
    with pytest.raises(codegen.CompileError) as info:
        codegen.build([codegen.controller_function()], "bad", bad, build_dir)
    msg = str(info.value)
    assert "-fno-such-flag-tiltcas" in msg and "exit status" in msg and info.value.stderr
    assert not any(p.name.startswith(("bad-", ".bad-")) for p in build_dir.iterdir())


@pytest.mark.compiler
@needs_cc
def test_compiled_backend_matches_sx(monkeypatch, build_dir):
    monkeypatch.setenv(codegen.BUILD_DIR_ENV, str(build_dir))
    config = SimulationConfig(duration=2.0)
    gaits = [GAIT_1, GAIT_2, (0.0, 0.0, 0.0, 0.0)]
    sx = Simulator().run_batch(gaits, HURWITZ, config=config, threads=2)
    cc = Simulator(backend="compiled").run_batch(gaits, HURWITZ, config=config, threads=2)
    for a, b in zip(cc, sx, strict=True):
        assert a.x.shape == b.x.shape == (201, 22)
        assert rel_err(a.x, b.x) <= TOL["backend_states"]
        assert rel_err(a.u, b.u) <= TOL["backend_states"]
        assert a.verdict == b.verdict
    assert any(p.name.startswith("tiltcas_rk4_chunk_200-") for p in build_dir.iterdir())


@pytest.mark.compiler
@needs_make
@pytest.mark.parametrize("gait", [None, GAIT_1])
def test_exported_folder_make_test_passes(tmp_path, gait):
    res = codegen.export_controller(tmp_path / "ctl", gait=gait, n_tests=150, seed=7)
    out = codegen.run_make(res.directory, "test")
    assert "150 reference vectors" in out and out.strip().endswith("PASS")
    example = codegen.run_make(res.directory, "example")
    assert example == "" and (res.directory / "example").is_file()


def test_rotation_measurement_is_the_same_law_read_off_w_r():
    """``measurement="rotation"`` takes the plant state with W_R = R(phi, theta, psi)
    (Eq. (2)) and gives the Euler-angle law's U: equal in exact arithmetic, so to 1e-9
    relative in floating point (cond(Delta) < 1e6 on these states)."""
    from tiltcas.model.dynamics import build_model

    fn = codegen.controller_function(measurement="rotation")
    assert fn.name_in() == ["xp", "ref", "alpha", "gains"]
    ref = sx_reference(100, seed=5)
    model = build_model()
    x = ref["x"]
    R = np.stack([np.asarray(model.W_R(*row[0:3])) for row in x])
    xp = np.concatenate([x[:, 3:9], R.transpose(0, 2, 1).reshape(-1, 9), x[:, 9:16]], axis=1)
    u, det, _ = fn.map(100)(xp.T, ref["ref"].T, ref["alpha"].T, ref["gains"].T)
    assert rel_err(u, ref["u"]) <= 1e-9
    assert np.max(np.abs(np.asarray(det) - ref["det"]) / np.abs(ref["det"])) <= 1e-9
    with pytest.raises(ParameterError, match="measurement"):
        codegen.controller_function(measurement="quaternion")


@pytest.mark.compiler
@needs_make
def test_cli_exports_the_rotation_controller(tmp_path, capsys):
    out = tmp_path / "wr"
    argv = ["codegen", "--out", str(out), "--measurement", "rotation", "--tests", "100", "--check", "--json"]
    assert main(argv) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["measurement"] == "rotation" and got["check"][-1] == "PASS"
    assert "#define TILTCAS_MEASUREMENT_ROTATION 1" in (out / "tiltcas_controller.h").read_text()
    assert "const double xp[22]" in (out / "tiltcas_controller.h").read_text()
    assert json.loads((out / "tiltcas_export.json").read_text())["measurement"] == "rotation"


@pytest.mark.compiler
@needs_make
def test_exported_test_detects_a_wrong_reference(tmp_path):
    """The C test is not vacuous: perturb one reference value by 1e-9 and it fails."""
    res = codegen.export_controller(tmp_path / "ctl", n_tests=100)
    path = res.directory / "reference_data.h"
    text = path.read_text()
    marker = "REF_U[TILTCAS_N_TESTS][4] = {\n  {"
    head, tail = text.split(marker, 1)
    first, rest = tail.split(",", 1)
    path.write_text(head + marker + repr(float(first) * (1 + 1e-9)) + "," + rest)
    with pytest.raises(codegen.CompileError, match="FAIL"):
        codegen.run_make(res.directory, "test")


def test_numpy_caller_broadcasts_like_casadi():
    x = ca.SX.sym("x", 2, 3)
    f = ca.Function("f", [x, ca.SX.sym("s")], [x * 2], ["x", "s"], ["y"])
    call = codegen.NumpyCaller(f)
    (y,) = call(np.array([1.0, 2.0]), 0.0)
    np.testing.assert_array_equal(y, [[2, 2, 2], [4, 4, 4]])
    with pytest.raises(ParameterError):
        call(np.ones(5), 0.0)


def test_bound_call_evaluates_in_place_on_its_arrays():
    from tiltcas.codegen.backend import BoundCall

    x, y = ca.SX.sym("x", 2, 2), ca.SX.sym("y")
    diag = ca.diag(ca.vertcat(x[0, 0], x[1, 1])) * y  # a sparse output: 2 non-zeros
    f = ca.Function("f", [x, y], [x @ x, diag, ca.sum1(ca.sum2(x))], ["x", "y"], ["p", "d", "s"])
    call = BoundCall(f)
    assert [a.size for a in call.inputs] == [4, 1] and [a.size for a in call.outputs] == [4, 2, 1]
    x_in, y_in = call.inputs
    outputs = call.outputs
    rng = np.random.default_rng(0)
    for _ in range(2):  # new values written in place into the same arrays
        m, s = rng.standard_normal((2, 2)), float(rng.standard_normal())
        x_in[:] = m.ravel(order="F")
        y_in[0] = s
        assert call() == 0
        assert call.outputs is outputs
        np.testing.assert_allclose(outputs[0].reshape(2, 2, order="F"), m @ m, rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(outputs[1], np.diag(m) * s, rtol=1e-15)
        assert outputs[2][0] == pytest.approx(m.sum(), rel=1e-15, abs=1e-15)
    with pytest.raises(AttributeError):  # the buffer points into these arrays: never replaced
        call.inputs = (np.ones(4), np.ones(1))
    assert call.inputs[0] is x_in


def test_compiled_backend_without_compiler_is_one_line(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("CC", "no-such-cc-tiltcas")
    monkeypatch.setenv(codegen.BUILD_DIR_ENV, str(tmp_path))
    argv = ["simulate", "--gait", *map(str, GAIT_1), "--duration", "0.1", "--settle-window", "0.1"]
    assert main([*argv, "--backend", "compiled"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no C compiler found" in err and "apt-get install gcc" in err


@pytest.mark.compiler
@needs_cc
def test_cli_simulate_backend_compiled(monkeypatch, build_dir, capsys):
    monkeypatch.setenv(codegen.BUILD_DIR_ENV, str(build_dir))
    argv = ["simulate", "--gait", *map(str, GAIT_1), "--duration", "2", "--kp", "3", "3", "1", "--json"]
    assert main(argv) == 0
    sx = json.loads(capsys.readouterr().out)
    assert main([*argv, "--backend", "compiled"]) == 0
    compiled = json.loads(capsys.readouterr().out)
    assert compiled["final"] == pytest.approx(sx["final"], rel=1e-10, abs=1e-12)
    assert compiled["verdict"] == sx["verdict"]


@pytest.mark.compiler
@needs_cc
def test_compiled_step_matches_sx_step(build_dir):
    sim = Simulator()
    ext = codegen.compiled_step(sim.step, build_dir=build_dir)
    rng = np.random.default_rng(4)
    n = 50
    z = np.array(
        [
            [
                0.0,
                *plant_state(
                    tuple(rng.uniform(250, 400, 4) * (-1, 1, -1, 1)),
                    tuple(rng.uniform(-3, 3, 3)),
                    tuple(rng.uniform(-1, 1, 3)),
                    tuple(rng.uniform(-0.4, 0.4, 3)),
                    tuple(rng.uniform(-1, 1, 3)),
                ),
                rng.uniform(-3, 3),
            ]
            for _ in range(n)
        ]
    ).T  # [t; plant state; controller's continuous yaw]
    alloc = np.column_stack([sim.allocation(g) for g in [GAIT_1, GAIT_2] * (n // 2)])
    gains = np.tile(HURWITZ.as_vector()[:, None], (1, n))
    args = (z, alloc, gains, np.zeros((4, n)), 0.01)
    zs, outs = sim.step.map(n)(*args)
    zc, oc = ext.map(n)(*args)
    assert ext.name() == "tiltcas_rk4_step"
    assert rel_err(zc, zs) <= TOL["compiled_vs_sx"] and rel_err(oc, outs) <= TOL["compiled_vs_sx"]


@pytest.mark.compiler
@needs_cc
def test_simulator_libraries_use_their_flags_and_fall_back(monkeypatch, tmp_path):
    """The chunk is built with SIMULATOR_FLAGS; a compiler that rejects them gets the defaults."""
    import tiltcas.codegen.backend as backend

    sim = Simulator()
    args = (np.zeros((24, 1)), sim._allocations([GAIT_1]), HURWITZ.as_vector(), np.zeros(4), 0.01)
    args[0][1:, 0] = np.concatenate([plant_state((-300.0, 300.0, -300.0, 300.0)), [0.0]])
    ref = [np.asarray(v) for v in sim.chunk_function(3, 1)(*args)]

    def flags_of(directory):
        (manifest,) = directory.glob("tiltcas_rk4_chunk_3-*/manifest.json")
        return json.loads(manifest.read_text())

    ok = codegen.compiled_chunk(sim.step, 3, build_dir=tmp_path / "ok")
    assert "-fno-semantic-interposition" in json.dumps(flags_of(tmp_path / "ok"))
    monkeypatch.setattr(backend, "SIMULATOR_FLAGS", (*codegen.DEFAULT_FLAGS, "-fno-such-flag-tiltcas"))
    fallback = codegen.compiled_chunk(sim.step, 3, build_dir=tmp_path / "fallback")
    manifest = json.dumps(flags_of(tmp_path / "fallback"))
    assert "-fno-such-flag-tiltcas" not in manifest and "-fno-semantic-interposition" not in manifest
    for fn in (ok, fallback):  # same numbers either way, and as the SX chunk
        out = fn(*args)
        for a, b in zip(out, ref, strict=True):
            assert rel_err(a, b) <= TOL["compiled_vs_sx"]


@pytest.mark.compiler
@needs_cc
def test_cached_library_serves_a_machine_without_compiler(monkeypatch, tmp_path):
    """A shared cache built where gcc exists is used as it is where none does."""
    fn = codegen.controller_function()
    built = codegen.build([fn], "ctl_nocc", build_dir=tmp_path)
    manifest = json.loads((built.directory / "manifest.json").read_text())
    assert manifest["formulation_key"] == codegen.formulation_key([fn], codegen.CompilerOptions())
    monkeypatch.setenv("PATH", str(tmp_path / "empty-bin"))  # no cc, gcc or clang on PATH
    monkeypatch.delenv("CC", raising=False)
    with pytest.raises(codegen.CompilerNotFoundError):
        codegen.find_compiler()
    found = codegen.build([fn], "ctl_nocc", build_dir=tmp_path)
    assert found.cached and found.directory == built.directory and found.digest == built.digest
    d = sx_reference(20, seed=3)
    u = found.load().map(20)(d["x"].T, d["ref"].T, d["alpha"].T, d["gains"].T)[0]
    assert rel_err(u, d["u"]) <= TOL["compiled_vs_sx"]
    # Another formulation (other flags) is not in the cache: the usual one-line error, saying so.
    other = codegen.CompilerOptions(flags=("-O2", "-fPIC", "-shared"))
    with pytest.raises(codegen.CompilerNotFoundError, match="no cached ctl_nocc of this formulation"):
        codegen.build([fn], "ctl_nocc", other, build_dir=tmp_path)
    # A compiler named explicitly never falls back to another compiler's library.
    monkeypatch.setenv("CC", "no-such-cc-tiltcas")
    with pytest.raises(codegen.CompilerNotFoundError, match="no-such-cc-tiltcas"):
        codegen.build([fn], "ctl_nocc", build_dir=tmp_path)


@pytest.mark.compiler
@needs_cc
def test_compiled_backend_runs_from_a_shared_cache_without_compiler(monkeypatch, tmp_path):
    monkeypatch.setenv(codegen.BUILD_DIR_ENV, str(tmp_path))
    config = SimulationConfig(duration=2.0)
    with_cc = Simulator(backend="compiled").run(GAIT_2, HURWITZ, config=config)  # fills the cache
    monkeypatch.setenv("PATH", str(tmp_path / "empty-bin"))
    monkeypatch.delenv("CC", raising=False)
    without = Simulator(backend="compiled").run(GAIT_2, HURWITZ, config=config)
    np.testing.assert_array_equal(without.x, with_cc.x)
    assert without.verdict == with_cc.verdict


@pytest.mark.compiler
@needs_cc
def test_compiled_fmin_fmax_have_the_virtual_machines_bits_on_ties_and_nan(build_dir):
    """CasADi's generated C calls libm's fmin/fmax, which breaks a tie of signed zeros the
    other way; the builder's C agrees with the SX virtual machine (and the vectorised C)."""
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    f = ca.Function("tiltcas_test_minmax", [x, y], [ca.vertcat(ca.fmin(x, y), ca.fmax(x, y))])
    compiled = codegen.build([f], "tiltcas_test_minmax", build_dir=build_dir).load()
    nan, inf = float("nan"), float("inf")
    cases = [(0.0, -0.0), (-0.0, 0.0), (nan, 1.0), (1.0, nan), (-inf, inf), (2.0, 2.0), (-1.0, 3.0)]
    for a, b in cases:
        vm = np.asarray(f(a, b)).ravel()
        c = np.asarray(compiled(a, b)).ravel()
        assert np.array_equal(np.signbit(vm), np.signbit(c)) and np.array_equal(vm, c, equal_nan=True), (a, b)
    assert np.signbit(np.asarray(f(0.0, -0.0)).ravel()).tolist() == [False, False]  # the VM keeps x
    src = "casadi_real casadi_fmin(casadi_real x, casadi_real y) {\n  return fmin(x, y);\n}"
    assert "fmin(x, y)" not in codegen.builder.vm_min_max(src)
    with pytest.raises(CodegenError, match="casadi_fmin"):
        codegen.builder.vm_min_max("casadi_real casadi_fmin(casadi_real x, casadi_real y) { return x; }")
