"""The C export of the sampled integral and INDI laws (issue 24, item 4).

References, each independent of the code under test:

- the exported folder's own ``make test``: the generated C against the SX Functions
  ``law_command`` / ``law_update`` of the simulator's sampled controller
  (``ExtendedLoop.law_step_functions``) on random measurements *and random law states*;
- the exported SX Functions against ``law_step_functions`` fed with a measurement computed
  another way (NumPy sin/cos of the Euler angles instead of the algebraic reading off W_R,
  the specific force rotated by NumPy);
- ``Simulator`` with a sampled controller (250 Hz) on the rigid plant with parameter
  errors: the C law (through its plain-array interface, ctypes) in a loop with tiltcas's
  rigid plant (CasADi RK4, one step per period, U held) must fly the same flight and get
  the same verdict.
"""

from __future__ import annotations

import json
import shutil

import casadi as ca
import numpy as np
import pytest

from tiltcas.errors import ParameterError
from tiltcas.model.laws import ControlLaw, default_gains
from tiltcas.model.params import GAIT_1, SimulationConfig, Vehicle

V = Vehicle()
HAVE_CC = shutil.which("cc") is not None or shutil.which("gcc") is not None
needs_cc = [pytest.mark.compiler, pytest.mark.skipif(not HAVE_CC, reason="no C compiler")]
LAWS = ("integral", "indi")


def _trig(x: np.ndarray) -> np.ndarray:
    return np.column_stack([f(x[:, k]) for k in range(3) for f in (np.sin, np.cos)])


@pytest.mark.parametrize("name", LAWS)
@pytest.mark.parametrize("gait", [None, GAIT_1], ids=["alpha-input", "gait-baked"])
def test_the_exported_functions_are_law_step_functions_on_the_measurement(name, gait):
    from tiltcas.codegen.export import random_law_inputs
    from tiltcas.codegen.functions import law_functions
    from tiltcas.flight.law_export import sampled_law_functions
    from tiltcas.model.dynamics import build_model

    law = ControlLaw(name)
    command, update = sampled_law_functions(law, V)
    cmd, upd, init = law_functions(command, update, name, V, gait)
    assert cmd.name() == f"tiltcas_{name}_command"
    assert ("f_b" in cmd.name_in()) == (name == "indi")
    assert ("alpha" in cmd.name_in()) == (gait is None)
    n = 40
    d = random_law_inputs(n, 3, name, law.n_states, V, gait)
    model = build_model(V)
    for i in range(n):
        x = d["x"][i]
        R = np.asarray(model.W_R(*x[0:3]))
        acc = (R @ d["f_b"][i])[2] - V.g
        a = d["alpha"][i]
        F, tau = model.F(a), model.tau(a)
        law_in = [x, _trig(x[None])[0], acc, d["s"][i], d["ref"][i], F, tau, d["gains"][i], d["p"][i]]
        want_u = [np.asarray(o).ravel() for o in command(*law_in)]
        ups = [d["u_held"][i], d["u_applied"][i], d["dt"][i]]
        want_s = np.asarray(update(*law_in, *ups)).ravel()
        ins = [d["xp"][i]] + ([d["f_b"][i]] if name == "indi" else []) + [d["s"][i], d["ref"][i]]
        ins += ([a] if gait is None else []) + [d["gains"][i], d["p"][i]]
        got_u = [np.asarray(o).ravel() for o in cmd(*ins)]
        got_s = np.asarray(upd(*ins, *ups)).ravel()
        if want_u[2][0] > 1e5:
            continue
        scale = max(1.0, np.abs(want_u[0]).max())
        np.testing.assert_allclose(got_u[0], want_u[0], rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(got_u[1], want_u[1], rtol=1e-9)
        np.testing.assert_allclose(got_s, want_s, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(want_s).max()))
        # the initial state: integrators 0; INDI at rest on the first measurement
        s0 = np.asarray(init(*ins[: 2 if name == "indi" else 1])).ravel()
        if name == "integral":
            assert np.all(s0 == 0.0)
        else:
            np.testing.assert_allclose(s0[6], acc, atol=1e-12)
            assert np.all(s0[[3, 4, 5, 7]] == 0) and np.all(s0[8:] == 0)
    # the clamping of the integral law: where held and applied differ, the integrators stop
    if name == "integral":
        i = 1  # odd vectors have one rotor off
        assert not np.array_equal(d["u_held"][i], d["u_applied"][i])


@pytest.mark.parametrize("name", LAWS)
def test_make_test_passes_and_the_folder_says_what_it_is(tmp_path, name):
    if not HAVE_CC or shutil.which("make") is None:
        pytest.skip("no C compiler or make")
    from tiltcas.codegen import run_make
    from tiltcas.flight.law_export import export_law_controller

    law = ControlLaw(name, ki=(0.5, 0.5, 0.5, 0.8)) if name == "integral" else ControlLaw(name, cutoff=4.0)
    res = export_law_controller(tmp_path / "ex", law, V, n_tests=120, seed=5, control_rate=100.0)
    out = run_make(res.directory, "test")
    assert out.strip().splitlines()[-1] == "PASS"
    line = next(ln for ln in out.splitlines() if "reference vectors: max relative error" in ln)
    errs = [float(w.rstrip(",)")) for w in line.split() if w[0].isdigit() and "e" in w][:5]
    assert len(errs) == 5 and max(errs) <= 1e-12, line  # u, det, cond, s_next, s0
    manifest = json.loads((res.directory / "tiltcas_export.json").read_text())
    assert manifest["law"] == law.to_dict() and manifest["n_states"] == law.n_states
    assert manifest["measurement"] == "rotation" and manifest["control_rate"] == 100.0
    header = (res.directory / "tiltcas_controller.h").read_text()
    assert f"#define TILTCAS_N_STATES {law.n_states}" in header
    assert "{" + ", ".join(repr(float(v)) for v in law.params()) + "}" in header
    assert "static" not in (res.directory / "tiltcas_controller.c").read_text()  # no global state
    # the example runs the calling sequence (init, then command and in-place update)
    run_make(res.directory, "all")
    import subprocess

    ex = subprocess.run([str(res.directory / "example")], capture_output=True, text=True, timeout=60)
    assert ex.returncode == 0 and ex.stdout.count("U = [") == 5, ex.stdout + ex.stderr


def _c_flight(ctl, sim, law, gait, gains, spec, x0: np.ndarray, n: int, T: float):
    """The C law in a loop with tiltcas's rigid plant: RK4 over each period, U held."""
    from tiltcas.flight.plant import build_plant, plant_parameters
    from tiltcas.model.dynamics import N_PLANT

    fn = build_plant("rigid", False, spec.vehicle.g)
    p = plant_parameters(spec.vehicle, spec.plant, [gait])[:, 0]
    xs, u = ca.SX.sym("x", N_PLANT), ca.SX.sym("u", 4)
    k1 = fn(xs, u, p)
    k2 = fn(xs + T / 2 * k1, u, p)
    k3 = fn(xs + T / 2 * k2, u, p)
    k4 = fn(xs + T * k3, u, p)
    step = ca.Function("step", [xs, u], [xs + T / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    accel = ca.Function("accel", [xs], [fn(xs, ca.DM.zeros(4), p)[3:6]])
    ref = np.zeros(16)
    x = np.empty((n, N_PLANT))
    us = np.empty((n, 4))
    dc = np.empty((n, 2))
    x[0] = x0
    alpha, gv = np.asarray(gait, float), gains.as_vector()
    for k in range(n):
        R = x[k, 6:15].reshape(3, 3, order="F")
        # the accelerometer: specific force W_R^T (v' - g_vec), v' of the plant
        f_b = R.T @ (np.asarray(accel(x[k])).ravel() + np.array([0.0, 0.0, spec.vehicle.g]))
        if k == 0:
            ctl.start(x[k], f_b)
        us[k], dc[k, 0], dc[k, 1] = ctl(x[k], ref, alpha, gv, f_b)
        ctl.advance(us[k], us[k], T)
        if k + 1 < n:
            x[k + 1] = np.asarray(step(x[k], us[k])).ravel()
    return x, us, dc


@pytest.mark.parametrize("name", LAWS)
def test_a_closed_loop_flight_of_the_c_law_matches_the_sampled_simulator(tmp_path, name):
    """Gait 1, 20 s at 250 Hz, rigid plant with +10 % mass and -10 % K_f, the law's gains.

    Measured: the integral law's C flight is the simulator's bit for bit (0 over the 5001
    samples); INDI's differs by at most 2.6e-10 of a state's range (U: 3.4e-11 of its
    range): its accelerometer is the plant's Z'' rotated to the body frame and back by
    the C (W_R^T, then W_R), a round-off the closed loop carries over 20 s. Both flights
    are stable, by the same criterion.
    """
    if not HAVE_CC:
        pytest.skip("no C compiler")
    from tiltcas.flight.rotorpy_flight import law_controller
    from tiltcas.flight.simulator import Simulator
    from tiltcas.flight.stability import Monitor
    from tiltcas.flight.vehicles import ControlTiming, ParameterErrors, PlantOptions, VehicleSpec

    law = ControlLaw(name)
    gains = default_gains(name)[0]
    rate, duration = 250.0, 20.0
    spec = VehicleSpec(
        plant=PlantOptions("rigid", errors=ParameterErrors.of(m=0.1, Kf=-0.1)), timing=ControlTiming(rate)
    )
    sim = Simulator(spec, law=law)
    res = sim.run(GAIT_1, gains, config=SimulationConfig(duration=duration, dt=1.0 / rate))
    n = len(res.t)
    assert n == int(duration * rate) + 1
    ctl = law_controller(law, V)
    x, u, dc = _c_flight(ctl, sim, law, GAIT_1, gains, spec, res.x[0], n, 1.0 / rate)
    scale = np.maximum(np.abs(res.x).max(axis=0), 1.0)
    err = (np.abs(x - res.x) / scale).max()
    err_u = np.abs(u[:-1] - res.u[:-1]).max() / np.abs(res.u).max()
    print(f"{name}: C flight vs Simulator over {duration:g} s: states {err:.2e}, U {err_u:.2e}")
    assert err < 2e-9, err
    assert err_u < 1e-9, err_u
    # the same verdict, by the unchanged criterion on the C flight's samples
    R = x[:, 6:15].reshape(n, 3, 3, order="F")
    att = np.column_stack(
        [
            np.arctan2(R[:, 2, 1], R[:, 2, 2]),
            np.arctan2(-R[:, 2, 0], np.hypot(R[:, 2, 1], R[:, 2, 2])),
            np.arctan2(R[:, 1, 0], R[:, 0, 0]),  # psi stays far from +-pi here
        ]
    )
    assert np.abs(res.attitude[:, 2]).max() < 3.0
    np.testing.assert_allclose(att, res.attitude, atol=1e-9)
    mon = Monitor(sim.criteria, duration)
    mon.update(
        res.t,
        attitude=att,
        z=x[:, 2],
        varpi=x[:, 18:22],
        omega=x[:, 15:18],
        det=dc[:, 0],
        cond=dc[:, 1],
        finite=np.all(np.isfinite(x), axis=1),
        reference=np.zeros((n, 4)),
    )
    got, want = mon.verdict(), res.verdict
    assert (got.stable, got.cause, got.index) == (want.stable, want.cause, want.index), (got, want)
    print(f"{name}: verdict stable={want.stable} ({want.cause})")
    assert np.ptp(res.varpi, axis=0).min() > 5.0  # a real flight: the rotors move


@pytest.mark.parametrize("name", LAWS)
def test_the_single_precision_law_flies_like_the_double_one(tmp_path, name):
    """The float export (built for the host) in the loop of the test above, against the
    double one: Gait 1, 20 s at 250 Hz, +10 % mass, -10 % K_f.

    Measured (gcc 12.2, with the QR solve of Delta before the cofactors), largest differences
    over the 5001 samples (integral / INDI):
    attitude 1.5e-6 / 9.4e-7 rad, Z 2.6e-6 / 1.7e-6 m, U 5.6e-4 / 7.4e-4 rad/s^2. Bounds:
    attitude 1e-4 rad (issue 26's bound for the FL law), Z 1e-5 m, U 5e-3 rad/s^2 (those of
    the FL law's single-precision flight).
    """
    if not HAVE_CC:
        pytest.skip("no C compiler")
    import subprocess

    from tiltcas.codegen.builder import find_compiler
    from tiltcas.flight.law_export import export_law_controller
    from tiltcas.flight.rotorpy_flight import CLawController, law_controller
    from tiltcas.flight.simulator import Simulator
    from tiltcas.flight.vehicles import ControlTiming, ParameterErrors, PlantOptions, VehicleSpec

    law, gains = ControlLaw(name), default_gains(name)[0]
    rate, duration = 250.0, 20.0
    spec = VehicleSpec(
        plant=PlantOptions("rigid", errors=ParameterErrors.of(m=0.1, Kf=-0.1)), timing=ControlTiming(rate)
    )
    sim = Simulator(spec, law=law)
    res = sim.run(GAIT_1, gains, config=SimulationConfig(duration=duration, dt=1.0 / rate))
    n = len(res.t)
    ex = export_law_controller(tmp_path / "f", law, V, n_tests=4, precision="single")
    lib = tmp_path / "libf.so"
    src = [str(ex.directory / f"tiltcas_{name}.c"), str(ex.directory / "tiltcas_controller.c")]
    cmd = [
        find_compiler(),
        "-O2",
        "-std=c99",
        "-fPIC",
        "-shared",
        "-ffp-contract=off",
        *src,
        "-o",
        str(lib),
        "-lm",
    ]
    subprocess.run(cmd, check=True)
    single = CLawController(lib, law, ex.digest, precision="single")
    xs, us, _ = _c_flight(single, sim, law, GAIT_1, gains, spec, res.x[0], n, 1.0 / rate)
    xd, ud, _ = _c_flight(law_controller(law, V), sim, law, GAIT_1, gains, spec, res.x[0], n, 1.0 / rate)
    R = xs[:, 6:15].reshape(n, 3, 3, order="F")
    att_s = np.column_stack(
        [np.arctan2(R[:, 2, 1], R[:, 2, 2]), -np.arcsin(R[:, 2, 0]), np.arctan2(R[:, 1, 0], R[:, 0, 0])]
    )
    R = xd[:, 6:15].reshape(n, 3, 3, order="F")
    att_d = np.column_stack(
        [np.arctan2(R[:, 2, 1], R[:, 2, 2]), -np.arcsin(R[:, 2, 0]), np.arctan2(R[:, 1, 0], R[:, 0, 0])]
    )
    d_att, d_z, d_u = np.abs(att_s - att_d).max(), np.abs(xs[:, 2] - xd[:, 2]).max(), np.abs(us - ud).max()
    print(f"{name}: single vs double over 20 s: attitude {d_att:.2e} rad, Z {d_z:.2e} m, U {d_u:.2e} rad/s^2")
    assert d_att <= 1e-4 and d_z <= 1e-5 and d_u <= 5e-3
    assert d_u > 1e-6  # not vacuous: the float law differs, at float's scale
    # both settle: the last 2 s within the criterion's tolerances (0.02 rad, 0.02 m)
    assert np.abs(att_s[-500:]).max() < 0.02 and np.abs(xs[-500:, 2]).max() < 0.02


# --------------------------------------------------------------------------- bad input
def _bad_gains_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('[law]\nname = "integral"\nki = [1.0, 1.0]\n')
    return str(f)


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--law", "bogus"], "--law"),
        (["--law", "indi", "--indi-cutoff", "200"], "indi_cutoff"),  # half of 250 Hz is 125
        (["--law", "indi", "--indi-cutoff", "60", "--control-rate", "100"], "indi_cutoff"),
        (["--law", "indi", "--control-rate", "0"], "control_rate"),
        (["--law", "integral", "--measurement", "euler"], "measurement"),
        (["--law", "integral", "--precision", "half"], "--precision"),
        (["--law", "integral", "--allocation", "cbf-qp"], "allocation"),
        (["--control-rate", "100"], "control_rate"),  # the paper law has no period
        (["--ki", "1", "1"], "ki"),  # the paper law has no integrator
        (["--law", "integral", "--indi-cutoff", "3"], "indi_cutoff"),
        (["--gains", "BAD"], "ki"),
        (["--gains", "/proc/nonexistent.toml"], "nonexistent"),
    ],
)
def test_codegen_bad_law_input_exits_2_before_any_work(tmp_path, monkeypatch, capsys, extra, needle):
    from tiltcas.cli import main
    from tiltcas.codegen import export as export_module
    from tiltcas.flight import law_export

    def boom(*a, **k):
        raise AssertionError("work started")

    monkeypatch.setattr(export_module, "export_law", boom)
    monkeypatch.setattr(export_module, "export_controller", boom)
    monkeypatch.setattr(law_export, "sampled_law_functions", boom)
    extra = [_bad_gains_file(tmp_path) if a == "BAD" else a for a in extra]
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(["codegen", "--out", str(out), *extra]))
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "Traceback" not in err, err
    assert not out.exists()


def test_export_law_refuses_what_it_cannot_export(tmp_path):
    from tiltcas.codegen.export import export_controller, export_law

    with pytest.raises(ParameterError, match="law_functions"):
        export_controller(tmp_path / "a", law=ControlLaw("indi"))
    with pytest.raises(ParameterError, match="law_functions"):
        export_controller(tmp_path / "a", law_functions=(None, None))
    from tiltcas.flight.law_export import sampled_law_functions

    fns = sampled_law_functions(ControlLaw("integral"), V)
    with pytest.raises(ParameterError, match="indi law"):
        export_law(tmp_path / "a", ControlLaw("indi"), fns)  # the integral law's Functions
    with pytest.raises(ParameterError, match="indi_cutoff"):
        export_law(
            tmp_path / "a",
            ControlLaw("indi", cutoff=30.0),
            sampled_law_functions(ControlLaw("indi")),
            control_rate=50.0,
        )
    with pytest.raises(ParameterError):
        sampled_law_functions(ControlLaw("paper"))
    assert not (tmp_path / "a").exists()


# --------------------------------------------------------------------------- C quality, Cortex-M
@pytest.mark.compiler
def test_the_law_sources_compile_warning_free_and_the_test_is_not_vacuous(tmp_path):
    """-Wall -Wextra -Werror (what the cross build asks) on the host; a reference state off
    by 1e-10 makes ``make test`` fail."""
    if not HAVE_CC or shutil.which("make") is None:
        pytest.skip("no C compiler or make")
    import subprocess

    from tiltcas.codegen import CompileError, run_make
    from tiltcas.codegen import targets as tg
    from tiltcas.codegen.builder import find_compiler
    from tiltcas.flight.law_export import export_law_controller

    res = export_law_controller(tmp_path / "w", ControlLaw("indi"), V, n_tests=20, gait=GAIT_1)
    flags = ["-std=c99", "-O2", *tg.TARGETS["cortex-m7"].warnings("double")]
    for src in (
        "tiltcas_indi.c",
        "tiltcas_controller.c",
        "test_controller.c",
        "main.c",
        "bench_controller.c",
    ):
        run = subprocess.run(
            [find_compiler(), *flags, "-c", "-o", str(tmp_path / "x.o"), str(res.directory / src)],
            capture_output=True,
            text=True,
        )
        assert run.returncode == 0, src + run.stderr
    path = res.directory / "reference_data.h"
    text = path.read_text()
    marker = "REF_S_NEXT[TILTCAS_N_TESTS][16] = {\n  {"
    head, tail = text.split(marker, 1)
    first, rest = tail.split(",", 1)
    path.write_text(head + marker + repr(float(first) * (1 + 1e-10) + 1e-10) + "," + rest)
    with pytest.raises(CompileError, match="FAIL"):
        run_make(res.directory, "test")


@pytest.mark.compiler
@pytest.mark.parametrize("name", LAWS)
def test_single_precision_host_export_meets_its_error_bound(tmp_path, name):
    """float arithmetic against the double law at the rounded inputs: U within 256 cond 2^-24
    (normwise), each state within 16 2^-24 (|J| |z|)_k. Measured on 3000 vectors per law and
    seeds 0-3: at most 0.53 (U) and 0.23 (states) of the bound."""
    if not HAVE_CC or shutil.which("make") is None:
        pytest.skip("no C compiler or make")
    from tiltcas.codegen import run_make
    from tiltcas.flight.law_export import export_law_controller

    res = export_law_controller(tmp_path / "f", ControlLaw(name), V, n_tests=400, precision="single")
    assert res.precision == "single"
    out = run_make(res.directory, "test")
    assert out.strip().splitlines()[-1] == "PASS", out
    ratios = next(ln for ln in out.splitlines() if ln.startswith("largest error / tolerance"))
    worst = max(float(w.rstrip(",")) for w in ratios.split()[5::2])
    assert 0 < worst < 1  # errors are there (float) and inside the bound
    header = (res.directory / "tiltcas_controller.h").read_text()
    assert "#define TILTCAS_PRECISION_SINGLE 1" in header and "const float xp[22]" in header
    manifest = json.loads((res.directory / "tiltcas_export.json").read_text())
    assert manifest["precision"] == "single" and manifest["single_tolerance"]["state"] == 16.0


@pytest.mark.compiler
@pytest.mark.parametrize(
    "name, target", [("integral", "cortex-m7"), ("indi", "cortex-m7"), ("indi", "cortex-m4f")]
)
def test_a_law_with_state_on_the_cortex_m7(tmp_path, name, target):
    """The reference test on the board model, no mutable global, no heap, no recursion
    (cortex-m4f: single precision, no double-precision helper or libm call).

    Measured (arm-none-eabi-gcc 12.2.1, QEMU 7.2): M7 double, text 7660 B (integral) and
    7837 B (INDI), worst-case stack of the command 1424 B and 864 B, ~2155 and ~1846
    instructions per control period (command + update) under QEMU -icount; M4F single,
    INDI 8177 B, 496 B, ~1978.
    """
    from tiltcas.codegen import targets as tg
    from tiltcas.flight.law_export import export_law_controller

    missing = tg.missing_tools()
    if missing:
        pytest.skip(f"needs {', '.join(missing)} ({tg.APT_LINE})")
    res = export_law_controller(
        tmp_path / "m7", ControlLaw(name), V, n_tests=60, target="cortex-m7", build=True
    )
    rec = res.target_build
    assert rec["qemu_test"][-1] == "PASS"
    assert rec["law_data_bss"] == 0 and rec["recursion"] == [] and rec["heap_symbols_in_probe_map"] == []
    assert set(rec["stack"]) == {"tiltcas_law_command", "tiltcas_law_update", "tiltcas_law_init"}
    assert rec["stack"]["tiltcas_law_command"]["path"][:2] == [
        "tiltcas_law_command",
        f"tiltcas_{name}_command",
    ]
    assert rec["law_text"] <= 10 * 1024 and rec["stack"]["tiltcas_law_command"]["bytes"] <= 2048
    probe = rec["qemu_probe"]
    assert probe["insns_per_tick"] == pytest.approx(40.0, rel=1e-3)
    assert 500 < probe["insns_per_call"] < 20000
    assert max(v["bytes"] for v in rec["stack"].values()) <= probe["measured_stack_bytes"]


def test_float_literals_suffixes_exact_factors_only():
    from tiltcas.codegen.targets import float_literals

    src = "a=(2.*a39); b=(0.1*x); c=(1.5e+00*y); d=a2.*b; e=2.*c; f=(3.*"
    assert float_literals(src) == "a=(2.f*a39); b=(0.1*x); c=(1.5e+00f*y); d=a2.*b; e=2.*c; f=(3.f*"
