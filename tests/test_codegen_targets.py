"""The exported controllers on a flight controller: Cortex-M builds, QEMU runs, single precision.

``tiltcas codegen --target cortex-m7|cortex-m4f [--precision double|single]`` (issue 26,
:mod:`tiltcas.codegen.targets`). Without the cross toolchain the tests of the parsers,
the source rewrites, bad input and the single-precision host build still run; those that
cross-compile or run QEMU skip, naming what is missing (Debian/Ubuntu:
``apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm``).

References are independent of the code under test: the C on the board model against the
CasADi SX law evaluated by the virtual machine at export time; the static stack analysis
(``-fcallgraph-info``) against a painted stack measured under QEMU; the instruction count
against a calibration loop of a known instruction count; the single-precision flight
against the double-precision flight of the same C and against :class:`Simulator`.
"""

from __future__ import annotations

import ctypes
import json
import re
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from tiltcas import codegen
from tiltcas.cli import main
from tiltcas.codegen import targets as tg
from tiltcas.errors import CompilerNotFoundError, ParameterError
from tiltcas.model.params import GAIT_1, GAIT_2, Gains, SimulationConfig

HAVE_CC = shutil.which("cc") or shutil.which("gcc")
needs_cc = pytest.mark.skipif(
    not (HAVE_CC and shutil.which("make")), reason="needs a host C compiler (cc or gcc) and make"
)
_MISSING = tg.missing_tools()
needs_cross = pytest.mark.skipif(bool(_MISSING), reason=f"needs {', '.join(_MISSING)} ({tg.APT_LINE})")
HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)
#: Targets of issue 26.
FL_M7_TEXT_MAX = 8 * 1024  # B, the FL law's objects on the Cortex-M7 in double precision
FL_M7_STACK_MAX = 1280  # B (1.25 KiB), worst-case stack of tiltcas_controller
CBF_M7_STACK_MAX = 4 * 1024  # B, worst-case stack of the cbf-qp entry point


def _errors(line: str) -> dict[str, float]:
    """``... u 1e-14, det_delta ..., cond_delta ...`` (errors, or error / tolerance) as numbers."""
    m = re.search(r"u ([0-9.e+-]+), det_delta ([0-9.e+-]+), cond_delta ([0-9.e+-]+)", line)
    assert m, line
    return {"u": float(m.group(1)), "det": float(m.group(2)), "cond": float(m.group(3))}


# ------------------------------------------------------------------ no toolchain needed
def test_float_math_rewrites_libm_calls_and_nothing_else():
    src = "a=sin(x); b=casadi_fabs(y); c=atan2(p, q); d=fmax (u,v); e=my_sqrt(z); f=x.cos(1);"
    out = tg.float_math(src)
    assert out == "a=sinf(x); b=casadi_fabs(y); c=atan2f(p, q); d=fmaxf(u,v); e=my_sqrt(z); f=x.cos(1);"


def test_unused_parameters_are_marked_once_per_definition():
    src = (
        "static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw, "
        "casadi_real* w, int mem) {\n  return 0;\n}\n"
        "CASADI_SYMBOL_EXPORT int f_checkout(void) {\n  return 0;\n}\n"
        "int x = g(a, b);\n"
    )
    out = tg.quiet_unused_parameters(src)
    assert "(void)arg; (void)res; (void)iw; (void)w; (void)mem;" in out
    assert len(re.findall(r"\(void\)\w+;", out)) == 5  # none for f(void), none for a call


@needs_cc
def test_generated_c_compiles_warning_free_on_the_host(tmp_path):
    """-Wall -Wextra -Werror (-Wdouble-promotion in single) on the exported law: what the
    cross build asks of arm-none-eabi-gcc, checked with the host compiler too."""
    for precision in ("double", "single"):
        res = codegen.export_controller(tmp_path / precision, n_tests=5, precision=precision)
        flags = ["-std=c99", "-O2", *tg.TARGETS["cortex-m4f"].warnings(precision)]
        for src in ("tiltcas_fl_control.c", "tiltcas_controller.c", "test_controller.c"):
            run = subprocess.run(
                [HAVE_CC, *flags, "-c", src, "-o", "/dev/null"],
                cwd=res.directory,
                capture_output=True,
                text=True,
            )
            assert run.returncode == 0, run.stderr


def test_callgraph_parser_and_worst_stack():
    ci = (
        'graph: { title: "a.c"\n'
        'node: { title: "entry" label: "entry\\na.c:1:1\\n100 bytes (static)" }\n'
        'node: { title: "a.c:helper" label: "helper\\na.c:5:1\\n40 bytes (static)" }\n'
        'node: { title: "leaf" label: "leaf\\na.c:9:1\\n16 bytes (static)" }\n'
        'node: { title: "sinf" label: "sinf\\nmath.h:1:1" shape : ellipse }\n'
        'edge: { sourcename: "entry" targetname: "a.c:helper" label: "a.c:2:3" }\n'
        'edge: { sourcename: "entry" targetname: "leaf" label: "a.c:3:3" }\n'
        'edge: { sourcename: "a.c:helper" targetname: "leaf" label: "a.c:6:3" }\n'
        'edge: { sourcename: "leaf" targetname: "sinf" label: "a.c:10:3" }\n'
        "}\n"
    )
    frames, calls = tg.parse_callgraph([ci])
    assert frames["entry"] == (100, "static") and frames["sinf"] == (None, "external")
    total, path, external = tg.worst_stack("entry", frames, calls)
    assert total == 100 + 40 + 16 and path == ["entry", "a.c:helper", "leaf", "sinf"]
    assert external == ["sinf"] and tg.find_recursion(calls) == []
    cyclic = ci.replace("}\n", 'edge: { sourcename: "leaf" targetname: "entry" label: "x" }\n}\n')
    frames, calls = tg.parse_callgraph([cyclic])
    assert tg.find_recursion(calls)[0] == tg.find_recursion(calls)[-1]
    with pytest.raises(ParameterError, match="recursion"):
        tg.worst_stack("entry", frames, calls)


def test_size_map_and_probe_parsers():
    size = (
        "   text\t   data\t    bss\t    dec\t    hex\tfilename\n"
        "   5426\t      0\t      0\t   5426\t   1532\tarm/tiltcas_fl_control.o\n"
        "     52\t      4\t      8\t     64\t     40\tarm/tiltcas_controller.o\n"
    )
    got = tg.parse_size(size)
    assert got["tiltcas_fl_control.o"] == {"text": 5426, "data": 0, "bss": 0}
    assert got["tiltcas_controller.o"] == {"text": 52, "data": 4, "bss": 8}
    assert tg.map_heap_symbols("lib_a-sinf.o\n 0x100 sinf\n") == []
    assert tg.map_heap_symbols("libc.a(lib_a-mallocr.o)\n 0x10 _malloc_r\n") == ["_malloc_r"]
    line = "tiltcas-probe calls=600 ticks=19308 empty_ticks=121 cal_insns=500000 cal_ticks=12500 stack=1200"
    probe = tg.parse_probe("noise\n" + line + "\n")
    assert probe["insns_per_tick"] == 40.0
    assert probe["insns_per_call"] == pytest.approx((19308 - 121) * 40.0 / 600)
    with pytest.raises(ParameterError, match="tiltcas-probe"):
        tg.parse_probe("QEMU said nothing useful")


def test_unknown_target_or_precision_is_refused_before_any_work(tmp_path, capsys):
    with pytest.raises(ParameterError, match="target"):
        codegen.export_controller(tmp_path / "a", target="cortex-m9")
    with pytest.raises(ParameterError, match="precision"):
        codegen.export_controller(tmp_path / "a", precision="half")
    from tiltcas.allocation.export import export_allocation

    with pytest.raises(ParameterError, match="double"):
        export_allocation(tmp_path / "a", precision="single")
    assert list(tmp_path.iterdir()) == []
    for bad in (["--target", "cortex-m9"], ["--precision", "half"]):
        with pytest.raises(SystemExit) as info:  # argparse's choices: exit status 2
            main(["codegen", "--out", str(tmp_path / "b"), *bad])
        assert info.value.code == 2 and "invalid choice" in capsys.readouterr().err
    # The M4F's default precision is single, which the cbf-qp filter refuses: before any work.
    argv = ["codegen", "--out", str(tmp_path / "c"), "--target", "cortex-m4f", "--allocation", "cbf-qp"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "double" in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_missing_cross_toolchain_is_exit_2_before_any_work(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PATH", str(tmp_path / "empty-bin"))  # no arm-none-eabi-gcc, qemu, make
    assert set(tg.missing_tools()) >= {"arm-none-eabi-gcc", "qemu-system-arm"}
    with pytest.raises(CompilerNotFoundError, match="gcc-arm-none-eabi libnewlib-arm-none-eabi"):
        codegen.export_controller(tmp_path / "x", target="cortex-m7", build=True)
    out = tmp_path / "ctl"
    assert main(["codegen", "--out", str(out), "--target", "cortex-m7", "--check"]) == 2
    err = capsys.readouterr().err
    assert "arm-none-eabi-gcc" in err and tg.APT_LINE in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and not (tmp_path / "x").exists()
    # Without --check the folder is exported and says what was not measured.
    res = codegen.export_controller(out, target="cortex-m7", n_tests=5)
    assert res.target_build is None and (out / "startup.c").is_file() and (out / "mps2.ld").is_file()
    assert "Not measured at export" in (out / "README.md").read_text()
    assert "qemu-test:" in (out / "Makefile").read_text()


def test_a_folder_that_is_not_an_export_is_refused_and_kept(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me\n")
    assert main(["codegen", "--out", str(mine), "--target", "cortex-m7"]) == 2
    assert "not empty" in capsys.readouterr().err
    assert [p.name for p in mine.iterdir()] == ["notes.txt"] and (
        mine / "notes.txt"
    ).read_text() == "keep me\n"


@needs_cc
@pytest.mark.compiler
def test_single_precision_host_export_meets_its_error_bound(tmp_path):
    """The float law against the double SX law at the same (float32) inputs: within
    c cond_1(Delta) 2^-24 per vector, and not vacuously (the errors are float-sized)."""
    res = codegen.export_controller(tmp_path / "f", n_tests=200, seed=3, precision="single")
    header = (res.directory / "tiltcas_controller.h").read_text()
    assert "const float x[16]" in header and "#define TILTCAS_PRECISION_SINGLE 1" in header
    src = (res.directory / "tiltcas_fl_control.c").read_text()
    assert "#define casadi_real float" in src and "sinf(" in src and re.search(r"[^\w]sin\(", src) is None
    out = codegen.run_make(res.directory, "test").strip().splitlines()
    assert out[-1] == "PASS"
    err = _errors(out[-3])
    assert max(_errors(out[-2]).values()) < 1.0  # largest error / tolerance
    assert 1e-7 < err["u"] < 1e-2 and 1e-8 < err["det"] < 1e-3  # single-precision sized
    manifest = json.loads((res.directory / codegen.EXPORT_MANIFEST).read_text())
    assert manifest["precision"] == "single" and manifest["single_tolerance"]["u"] == 256.0


# ------------------------------------------------------------------ cross toolchain and QEMU
@pytest.fixture(scope="module")
def m7_double(tmp_path_factory):
    if _MISSING:
        pytest.skip(f"needs {', '.join(_MISSING)} ({tg.APT_LINE})")
    return codegen.export_controller(
        tmp_path_factory.mktemp("m7") / "ctl", target="cortex-m7", n_tests=200, seed=1, build=True
    )


@needs_cross
@pytest.mark.compiler
def test_fl_law_on_the_cortex_m7_in_double_precision(m7_double):
    rec = m7_double.target_build
    assert rec["target"] == "cortex-m7" and rec["machine"] == "mps2-an500"
    assert rec["qemu_test"][-1] == "PASS"
    err = _errors(rec["qemu_test"][0])
    assert max(err.values()) <= 1e-12  # host-equal (the SX virtual machine's numbers)
    # Memory: the targets, no mutable globals, no recursion, no heap.
    assert rec["law_text"] <= FL_M7_TEXT_MAX
    stack = rec["stack"]["tiltcas_controller"]
    assert stack["bytes"] <= FL_M7_STACK_MAX and stack["path"][:2] == [
        "tiltcas_controller",
        "tiltcas_fl_control",
    ]
    assert rec["law_data_bss"] == 0 and rec["recursion"] == [] and rec["heap_symbols_in_probe_map"] == []
    # The painted stack includes libm and the probe's own frame; the static one neither.
    probe = rec["qemu_probe"]
    assert stack["bytes"] <= probe["measured_stack_bytes"] <= stack["bytes"] + 512
    assert probe["measured_stack_bytes"] <= FL_M7_STACK_MAX
    # The calibration loop (2 instructions per iteration) gives the 40 instructions per
    # tick of a 25 MHz SysTick at one instruction per ns: the count is an instruction count.
    assert probe["insns_per_tick"] == pytest.approx(40.0, rel=1e-3)
    assert 300 < probe["insns_per_call"] < 20000
    readme = (m7_double.directory / "README.md").read_text()
    assert "instructions per call under QEMU (an estimate" in readme and "mps2-an500" in readme


@needs_cross
@pytest.mark.compiler
def test_exported_makefile_runs_the_board_test_and_catches_a_wrong_reference(m7_double):
    """``make qemu-test`` itself (exit status from semihosting), and not vacuously."""
    d = m7_double.directory
    out = tg._make(d, "qemu-test")
    assert out.strip().endswith("PASS") and "200 reference vectors" in out
    path = d / "reference_data.h"
    text = path.read_text()
    marker = "REF_U[TILTCAS_N_TESTS][4] = {\n  {"
    head, tail = text.split(marker, 1)
    first, rest = tail.split(",", 1)
    path.write_text(head + marker + repr(float(first) * (1 + 1e-10)) + "," + rest)
    try:
        with pytest.raises(codegen.CompileError, match="FAIL"):
            tg._make(d, "qemu-test")
    finally:
        path.write_text(text)
        tg._make(d, "cross-clean")


@needs_cross
@pytest.mark.compiler
def test_fl_law_on_the_cortex_m4f_in_single_precision(tmp_path):
    res = codegen.export_controller(
        tmp_path / "ctl", target="cortex-m4f", measurement="rotation", n_tests=200, seed=2, build=True
    )
    rec = res.target_build
    assert res.precision == "single" and rec["machine"] == "mps2-an386"
    assert rec["qemu_test"][-1] == "PASS"
    assert max(_errors(rec["qemu_test"][1]).values()) < 1.0  # within c cond 2^-24 on the board too
    # No double precision left in the law: no soft-float double helper, only float libm.
    libm = set(tg.LIBM_FUNCTIONS)
    for sym in rec["external_calls"]:
        assert not sym.startswith("__aeabi_d"), sym
        assert sym not in libm, sym  # sin, cos, sqrt, ... would be the double versions
    assert any(sym in ("sinf", "cosf", "atan2f", "sqrtf") for sym in rec["external_calls"])
    assert rec["law_data_bss"] == 0 and rec["recursion"] == [] and rec["heap_symbols_in_probe_map"] == []
    stack = rec["stack"]["tiltcas_controller"]["bytes"]
    assert stack <= rec["qemu_probe"]["measured_stack_bytes"] <= stack + 512


@needs_cross
@pytest.mark.compiler
def test_cbf_qp_allocation_on_the_cortex_m7(tmp_path):
    from tiltcas.allocation.export import export_allocation

    res = export_allocation(tmp_path / "cbf_qp", n_tests=200, target="cortex-m7", build=True)
    rec = res.target_build
    assert rec["qemu_test"][-1] == "PASSED" and "200 instances" in rec["qemu_test"][-2]
    stack = rec["stack"]["tiltcas_cbf_qp"]["bytes"]
    assert stack <= CBF_M7_STACK_MAX
    assert stack <= rec["qemu_probe"]["measured_stack_bytes"] <= stack + 512
    assert rec["law_data_bss"] == 0 and rec["recursion"] == [] and rec["heap_symbols_in_probe_map"] == []
    assert rec["caller_work_bytes"] > 0  # the CasADi-level w, iw, arg, res: the caller's
    manifest = json.loads((res.directory / "tiltcas_cbf_qp.json").read_text())
    assert manifest["target"] == "cortex-m7" and manifest["target_build"]["stack"] == rec["stack"]


# ------------------------------------------------------------------ the single-precision flight
def _controller_lib(tmp_path, precision: str):
    """The exported rotation law (the simulator's formulation) built for the host, via ctypes."""
    res = codegen.export_controller(
        tmp_path / precision, measurement="rotation", n_tests=5, precision=precision
    )
    lib_path = tmp_path / f"libfl_{precision}.so"
    sources = [str(res.directory / f) for f in ("tiltcas_fl_control.c", "tiltcas_controller.c")]
    subprocess.run(
        [HAVE_CC, "-O2", "-fPIC", "-shared", "-ffp-contract=off", *sources, "-o", str(lib_path), "-lm"],
        check=True,
    )
    lib = ctypes.CDLL(str(lib_path))
    real = np.float32 if precision == "single" else np.float64
    ptr = ctypes.POINTER(ctypes.c_float if precision == "single" else ctypes.c_double)
    lib.tiltcas_controller.argtypes = [ptr] * 7
    bufs = [np.zeros(n, real) for n in (22, 16, 4, 12, 4, 1, 1)]
    ptrs = [b.ctypes.data_as(ptr) for b in bufs]

    def control(xp, ref, alpha, gains):
        for b, v in zip(bufs[:4], (xp, ref, alpha, gains), strict=True):
            b[:] = v  # rounded to float32 in single precision: what the flight computer gets
        assert lib.tiltcas_controller(*ptrs) == 0
        return bufs[4].astype(float), float(bufs[5][0]), float(bufs[6][0])

    return control


def _fly(control, sim, gait, gains, x0, n, dt):
    """RK4 on the double-precision plant (Eqs. (1)-(7)), the C law called at every stage."""
    xp, u, t = ca.MX.sym("xp", 22), ca.MX.sym("u", 4), ca.MX.sym("t")
    alpha = np.asarray(gait, float)
    f = ca.Function("f", [xp, u], [sim.model.plant_ft(xp, u, sim.model.F(alpha), sim.model.tau(alpha))])
    ref_fn = ca.Function("r", [t], [sim.reference.function(t, np.zeros(4))])
    att_fn = ca.Function("att", [xp], [sim.model.measure(xp)[0:3]])
    g = gains.as_vector()
    x = np.empty((n, 22))
    us, det, cond, ref = np.empty((n, 4)), np.empty(n), np.empty(n), np.empty((n, 4))
    x[0] = x0

    def rhs(tk, xk):
        uk = control(xk, np.asarray(ref_fn(tk)).ravel(), alpha, g)[0]
        return np.asarray(f(xk, uk)).ravel()

    for k in range(n):
        tk = k * dt
        r = np.asarray(ref_fn(tk)).ravel()
        us[k], det[k], cond[k] = control(x[k], r, alpha, g)
        ref[k] = r[0:4]
        if k == n - 1:
            break
        k1 = np.asarray(f(x[k], us[k])).ravel()
        k2 = rhs(tk + dt / 2, x[k] + dt / 2 * k1)
        k3 = rhs(tk + dt / 2, x[k] + dt / 2 * k2)
        k4 = rhs(tk + dt, x[k] + dt * k3)
        x[k + 1] = x[k] + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    att = np.asarray(att_fn.map(n)(x.T)).T
    return x, us, att, (det, cond, ref)


@needs_cc
@pytest.mark.compiler
@pytest.mark.parametrize("gait", [GAIT_1, GAIT_2], ids=["gait1", "gait2"])
def test_the_single_precision_law_flies_like_the_double_one(tmp_path, gait):
    """Gaits 1 and 2, Hurwitz gains, 20 s at 0.01 s: the float law (the exported source,
    built for the host) on the double plant against the double law in the same loop.

    Same verdicts (and both the simulator's). Largest differences over the 2001 samples,
    measured with gcc 12.2 and the QR solve of Delta before the cofactors (Gait 1 / Gait 2):
    attitude 4.5e-6 / 1.2e-5 rad; Z 1.5e-6 / 1.7e-6 m; body rates 1.7e-6 / 3.4e-6 rad/s;
    propeller speeds 1.4e-4 / 6.3e-4 rad/s; U 4.6e-4 / 7.4e-4 rad/s^2; X, Y 6.1e-3 / 1.7e-2 m
    of 195 / 286 m travelled (not controlled: see below); velocity 7.1e-4 / 1.9e-3 m/s.
    Bounds: attitude 1e-4 rad (the issue's), the others about 3-8 times their measurement.
    """
    from tiltcas.flight.simulator import Simulator
    from tiltcas.flight.stability import assess

    sim = Simulator(backend="sx")
    dt, duration = 0.01, 20.0
    result = sim.run(gait, HURWITZ, config=SimulationConfig(duration=duration, dt=dt))
    n = result.x.shape[0]
    assert n == 2001
    flights = {}
    for precision in ("double", "single"):
        control = _controller_lib(tmp_path, precision)
        x, u, att, (det, cond, ref) = _fly(control, sim, gait, HURWITZ, result.x[0], n, dt)
        verdict = assess(
            result.t,
            attitude=att,
            z=x[:, 2],
            varpi=x[:, 18:22],
            omega=x[:, 15:18],
            det=det,
            cond=cond,
            finite=np.isfinite(x).all(axis=1) & np.isfinite(u).all(axis=1),
            reference=ref,
            criteria=result.criteria,
            t_end=duration,
        )
        flights[precision] = (x, u, att, verdict)
    xd, ud, attd, vd = flights["double"]
    xs, us, atts, vs = flights["single"]
    # The double C in this loop is the simulator's flight (same formulation, to round-off).
    assert np.abs(xd - result.x).max() <= 1e-9 * max(1.0, np.abs(result.x).max())
    assert (vd.stable, vd.cause) == (vs.stable, vs.cause) == (result.verdict.stable, result.verdict.cause)
    diff = {
        "attitude [rad]": np.abs(atts - attd).max(),
        "X, Y [m]": np.abs(xs[:, 0:2] - xd[:, 0:2]).max(),
        "Z [m]": np.abs(xs[:, 2] - xd[:, 2]).max(),
        "velocity [m/s]": np.abs(xs[:, 3:6] - xd[:, 3:6]).max(),
        "body rates [rad/s]": np.abs(xs[:, 15:18] - xd[:, 15:18]).max(),
        "propeller speed [rad/s]": np.abs(xs[:, 18:22] - xd[:, 18:22]).max(),
        "U [rad/s^2]": np.abs(us - ud).max(),
    }
    print(f"{gait}: single vs double over 20 s, largest differences: {diff}, verdict {vs.label} ({vs.cause})")
    assert diff["attitude [rad]"] <= 1e-4  # the bound
    assert diff["Z [m]"] <= 1e-5
    assert diff["body rates [rad/s]"] <= 2e-5
    assert diff["propeller speed [rad/s]"] <= 5e-3
    assert diff["U [rad/s^2]"] <= 5e-3
    # X and Y are not outputs of the attitude-altitude law: the vehicle drifts 150-290 m
    # in 20 s, and an attitude difference of 1e-5 rad integrates twice into millimetres.
    travelled = np.ptp(xd[:, 0:2], axis=0).max()
    assert travelled > 100.0 and diff["X, Y [m]"] <= 2e-4 * travelled
    assert diff["velocity [m/s]"] <= 1e-2
    # Not vacuous: the float law does differ from the double one, at float's scale.
    assert diff["U [rad/s^2]"] > 1e-5 and diff["attitude [rad]"] > 1e-8
