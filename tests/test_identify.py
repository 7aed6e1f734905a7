"""System identification (issue 27): logs, the estimator on known vehicles, refusals, the vehicle file.

References: the plant vector against tiltcas.flight.plant.plant_parameters (another code path),
a noise-free log against the true parameters (exact recovery), noisy logs against the truth with
the reported intervals, the ULog reader against the log it was written from.
"""

from __future__ import annotations

import math
import struct
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from tiltcas.errors import ParameterError
from tiltcas.flight.plant import plant_parameters
from tiltcas.flight.vehicles import ParameterErrors, PlantOptions, VehicleSpec, load_vehicle
from tiltcas.identify.estimate import Settings, UnidentifiableError, identify
from tiltcas.identify.excite import LogNoise, fly_plan, multisine, plan_reference, read_plan, write_plan
from tiltcas.identify.logs import FlightLog, MotorMap, prepare_log, read_csv_log, read_ulog, write_csv_log
from tiltcas.identify.model import PARAMETERS, plant_vector
from tiltcas.identify.vehicle_file import (
    read_uncertainty,
    spread_from_uncertainty,
    variants_from_uncertainty,
    vehicle_file_text,
)
from tiltcas.model.params import GAIT_1, GAIT_2, Vehicle

V0 = Vehicle()
#: The true vehicle: 7-12 % off the paper's.
TRUE = Vehicle(
    m=V0.m * 1.1,
    L=V0.L * 0.93,
    inertia=(V0.inertia[0] * 1.12, V0.inertia[1] * 0.9, V0.inertia[2] * 1.07),
    Kf=V0.Kf * 1.08,
    Km=V0.Km * 0.88,
)
TRUTH = {
    "m": TRUE.m,
    "Kf": TRUE.Kf,
    "Km": TRUE.Km,
    "L": TRUE.L,
    "Ixx": TRUE.inertia[0],
    "Iyy": TRUE.inertia[1],
    "Izz": TRUE.inertia[2],
    "com_x": 0.0,
    "com_y": 0.0,
    "com_z": 0.0,
    "Jr": 0.0,
}
DURATION = 30.0


@pytest.fixture(scope="module")
def reference():
    return multisine(DURATION)[1]


@pytest.fixture(scope="module")
def noisy_log(reference):
    spec = VehicleSpec(TRUE, PlantOptions("rigid"), "rigid")
    return fly_plan(reference, spec, GAIT_1, duration=DURATION, seed=3)[0]


@pytest.fixture(scope="module")
def noisy_ident(noisy_log):
    return identify(noisy_log, GAIT_1, {"m": TRUE.m, "L": TRUE.L, "com_z": 0.0})


def test_plant_vector_is_the_plants():
    errors = ParameterErrors.of(Kf=0.1, L=-0.05, Ixx=0.1, com_x=0.03, com_z=-0.02)
    plant = PlantOptions("rigid", rotor_inertia=3e-5, errors=errors)
    ref = plant_parameters(V0, plant, [GAIT_2])[:, 0]
    from tiltcas.flight.vehicles import com_offset, perturbed_vehicle

    pv, c = perturbed_vehicle(V0, errors), com_offset(V0, errors)
    theta = [pv.m, pv.Kf, pv.Km, pv.L, *pv.inertia, *c, 3e-5]
    th, a = ca.SX.sym("t", len(PARAMETERS)), ca.SX.sym("a", 4)
    got = np.asarray(ca.Function("f", [th, a], [plant_vector(th, a)])(theta, GAIT_2)).ravel()
    np.testing.assert_allclose(got, ref, rtol=1e-14, atol=0)


def test_noise_free_log_gives_the_truth(reference):
    spec = VehicleSpec(TRUE, PlantOptions("rigid"), "rigid")
    log, _ = fly_plan(reference, spec, GAIT_1, duration=12.0, noise=LogNoise(0, 0, 0, 0))
    r = identify(log, GAIT_1, {"m": TRUE.m, "L": TRUE.L}, settings=Settings(max_std=10.0))
    for k in r.free:
        scale = TRUTH[k] or TRUE.L
        assert abs(r.values[k] - TRUTH[k]) / scale < 2e-4, k


def test_noisy_log_within_two_percent_and_intervals(noisy_ident):
    r = noisy_ident
    assert set(r.free) == {"Kf", "Km", "Ixx", "Iyy", "Izz", "com_x", "com_y"}
    for k in ("Kf", "Km", "Ixx", "Iyy", "Izz"):
        assert abs(r.values[k] / TRUTH[k] - 1) < 0.02, (k, r.values[k], TRUTH[k])
    for k in r.free:  # one log: each truth within 4 sigma (the 20-seed coverage is in benchmarks/)
        assert abs(r.values[k] - TRUTH[k]) < 4 * r.std[k], k
    assert r.stages["cpu_seconds"] < 30


def test_heldout_prediction_beside_noise(noisy_ident):
    v = noisy_ident.validation
    assert set(v) == {"p", "q", "r", "fx", "fy", "fz"}
    for k, e in v.items():
        assert e["ratio"] <= 2.0, (k, e)
    # The noise estimate from the log is the simulated noise (0.005 rad/s, 0.05 m/s^2) within 5 %.
    for k, s in (("p", 0.005), ("r", 0.005), ("fz", 0.05)):
        assert abs(v[k]["noise"] / s - 1) < 0.05


def test_scale_direction_refused(noisy_log):
    with pytest.raises(UnidentifiableError) as exc:
        identify(noisy_log, GAIT_1, {"m": TRUE.m}, settings=Settings(refine=False, holdout=0.0))
    msg = str(exc.value)
    for k in ("Ixx", "Iyy", "Izz", "L", "Km"):
        assert k in msg
    assert "--known" in msg
    with pytest.raises(UnidentifiableError) as exc:
        identify(noisy_log, GAIT_1, {"L": TRUE.L}, settings=Settings(refine=False, holdout=0.0))
    assert "m" in str(exc.value) and "Kf" in str(exc.value)


def test_paper_plant_and_inertia_given(reference):
    spec = VehicleSpec(TRUE, PlantOptions("paper"), "paper")
    log, _ = fly_plan(reference, spec, GAIT_1, duration=DURATION, seed=5)
    known = {"m": TRUE.m, "Ixx": TRUE.inertia[0], "com_z": 0.0}
    r = identify(log, GAIT_1, known, settings=Settings(plant="paper"))
    for k in ("Kf", "Km", "L", "Iyy", "Izz"):  # L from the moment scale that Ixx fixes
        assert abs(r.values[k] / TRUTH[k] - 1) < 0.02, k
        lo, hi = r.interval(k)
        assert lo <= TRUTH[k] <= hi, k


def test_rotor_inertia_estimated(reference):
    spec = VehicleSpec(TRUE, PlantOptions("rigid", rotor_inertia=2e-5), "rigid")
    log, _ = fly_plan(reference, spec, GAIT_1, duration=15.0, seed=7, noise=LogNoise(0.002, 0.02, 0.5))
    r = identify(log, GAIT_1, {"m": TRUE.m, "L": TRUE.L, "com_z": 0.0}, settings=Settings(rotor=True))
    assert abs(r.values["Jr"] - 2e-5) < max(4 * r.std["Jr"], 0.01 * 2e-5)
    assert abs(r.values["Izz"] / TRUTH["Izz"] - 1) < 0.02


# --------------------------------------------------------------------------- centre-of-mass offset
#: Seeds of the offset logs (30 s each, flown with INDI on the paper's design; about 7 s a seed).
OFFSET_SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def offset_logs():
    """Logs of a vehicle with a (3, -2, 4) mm centre-of-mass offset and 7-12 % parameter errors.

    The paper's law cannot fly it (the offset's moment is not cancelled); INDI designed on the
    paper's vehicle does (tiltcas.experiments.identification.offset_vehicle, log_law).
    """
    from tiltcas.experiments.identification import log_law, offset_vehicle

    spec, truth = offset_vehicle()
    law, gains = log_law()
    ref = multisine(DURATION)[1]
    logs = [fly_plan(ref, spec, GAIT_1, DURATION, gains, seed=s, law=law)[0] for s in OFFSET_SEEDS]
    return logs, truth


@pytest.fixture(scope="module")
def offset_idents(offset_logs):
    logs, truth = offset_logs
    return [identify(log, GAIT_1, {k: truth[k] for k in ("m", "L", "com_z")}) for log in logs]


def test_offset_truth():
    """The offset vehicle is what it says: a few mm of offset, every other parameter 5-15 % off."""
    from tiltcas.experiments.identification import offset_vehicle

    _, truth = offset_vehicle()
    assert (truth["com_x"], truth["com_y"], truth["com_z"]) == pytest.approx(
        (0.003, -0.002, 0.004), abs=1e-15
    )
    v0 = {"m": V0.m, "Kf": V0.Kf, "Km": V0.Km, "L": V0.L, "Ixx": V0.inertia[0], "Iyy": V0.inertia[1]}
    for k, v in v0.items():
        assert 0.05 <= abs(truth[k] / v - 1) <= 0.15, k


def test_centre_of_mass_offset_recovered(offset_logs, offset_idents):
    """With m, L and com_z given: com_x, com_y within 0.05 mm and inside their 95 % intervals
    (3 logs); K_f, K_m and each inertia within 2 % and within 4 sigma."""
    _, truth = offset_logs
    for seed, r in zip(OFFSET_SEEDS, offset_idents, strict=True):
        assert set(r.free) == {"Kf", "Km", "Ixx", "Iyy", "Izz", "com_x", "com_y"}
        for k in ("com_x", "com_y"):
            assert abs(r.values[k] - truth[k]) < 5e-5, (seed, k, r.values[k])
            lo, hi = r.interval(k)
            assert lo <= truth[k] <= hi, (seed, k, lo, hi)
            assert r.std[k] < 5e-5, (seed, k)
        for k in ("Kf", "Km", "Ixx", "Iyy", "Izz"):
            assert abs(r.values[k] / truth[k] - 1) < 0.02, (seed, k)
            assert abs(r.values[k] - truth[k]) < 4 * r.std[k], (seed, k)
        for e in r.validation.values():
            assert e["ratio"] <= 2.0


def test_offset_along_the_thrust_line_refused(offset_logs):
    """Without com_z the offset along the mean specific force (the thrust line) is refused,
    named, with its angle to the log's own mean accelerometer reading under 1 degree."""
    logs, truth = offset_logs
    log = logs[0]
    with pytest.raises(UnidentifiableError) as exc:
        identify(log, GAIT_1, {"m": truth["m"], "L": truth["L"]})
    e = exc.value
    assert e.stage == "centre of mass" and len(e.directions) == 1
    d = e.directions[0]
    assert d["give"] == ["com_z"] and d["direction"]["com_z"] == 1.0
    assert 1e-3 < d["std"] < 0.01  # a few mm: an offset the log does not pin down
    v = np.array([d["direction"].get(k, 0.0) for k in ("com_x", "com_y", "com_z")])
    f = np.mean(log.force, axis=0)  # independent of the estimator: the accelerometer's mean
    angle = math.degrees(math.acos(abs(v @ f) / np.linalg.norm(v) / np.linalg.norm(f)))
    assert angle < 1.0 and d["angle_deg"] < 1.0  # (the direction reported is rounded to 3 digits)
    assert "com_z" in str(e) and "--known" in str(e) and "thrust" in str(e)
    # A looser limit accepts it, and then the truth is inside the (wide) interval.
    r = identify(log, GAIT_1, {"m": truth["m"], "L": truth["L"]}, settings=Settings(max_com_std=0.01))
    lo, hi = r.interval("com_z")
    assert lo <= truth["com_z"] <= hi and r.std["com_z"] > 1e-3


def test_wrong_com_z_moves_the_offset_along_the_thrust_line(offset_logs, offset_idents):
    """Given com_z = 0 where it is 4 mm: com_y moves by -dz f_y / f_z (the moment -m c x f is
    unchanged), f from the log's mean accelerometer reading, within 5 %."""
    logs, truth = offset_logs
    r0 = identify(logs[0], GAIT_1, {"m": truth["m"], "L": truth["L"], "com_z": 0.0})
    f = np.mean(logs[0].force, axis=0)
    dz = 0.0 - truth["com_z"]
    expect = dz * f[1] / f[2]
    got = r0.values["com_y"] - offset_idents[0].values["com_y"]
    assert abs(expect) > 5e-5  # a shift the test can see beside the noise
    assert got == pytest.approx(expect, rel=0.05)
    for k in ("Kf", "Km", "Ixx", "Iyy", "Izz"):  # the rest hardly moves (0.2 % at most)
        assert abs(r0.values[k] / offset_idents[0].values[k] - 1) < 2e-3, k


def test_inertia_given_recovers_arm_length(offset_logs):
    """The other scale: m, Ixx and com_z given, L within 2 % and inside its 95 % interval."""
    logs, truth = offset_logs
    r = identify(logs[1], GAIT_1, {k: truth[k] for k in ("m", "Ixx", "com_z")})
    assert abs(r.values["L"] / truth["L"] - 1) < 0.02
    lo, hi = r.interval("L")
    assert lo <= truth["L"] <= hi
    for k in ("Kf", "Km", "Iyy", "Izz"):
        assert abs(r.values[k] / truth[k] - 1) < 0.02, k


def test_untilted_rotors_make_com_z_singular():
    """With every tilt zero, the specific force stays on e_z, so c x f has no com_z term."""
    spec = VehicleSpec(TRUE, PlantOptions("rigid"), "rigid")
    log, _ = fly_plan(multisine(12.0)[1], spec, (0.0, 0.0, 0.0, 0.0), duration=12.0, seed=2)
    with pytest.raises(UnidentifiableError) as exc:
        identify(log, (0.0, 0.0, 0.0, 0.0), {"m": TRUE.m, "L": TRUE.L}, settings=Settings(holdout=0.0))
    e = exc.value
    assert e.stage == "equation error"
    assert e.directions == [
        {"std": math.inf, "singular": True, "direction": {"com_z": 1.0}, "give": ["com_z"]}
    ]
    assert "no moment" in str(e)


# --------------------------------------------------------------------------- logs and bad input
def test_csv_round_trip_and_bad_input(tmp_path, noisy_log):
    p = tmp_path / "log.csv"
    write_csv_log(noisy_log, p)
    back = read_csv_log(p)
    np.testing.assert_allclose(back.varpi, noisy_log.varpi, rtol=1e-9)
    np.testing.assert_allclose(back.force, noisy_log.force, rtol=1e-9, atol=1e-12)
    lines = p.read_text().splitlines()
    head = lines[0].split(",")
    # A missing column is named.
    bad = tmp_path / "missing.csv"
    j = head.index("fy")
    bad.write_text("\n".join(",".join(c for i, c in enumerate(ln.split(",")) if i != j) for ln in lines[:50]))
    with pytest.raises(ParameterError, match="fy"):
        read_csv_log(bad)
    # A duplicated time stamp is named with its index.
    dup = tmp_path / "dup.csv"
    dup.write_text("\n".join([lines[0], *lines[1:20], lines[20], *lines[20:3000]]))
    with pytest.raises(ParameterError, match=r"t\[20\].*duplicated"):
        read_csv_log(dup)
    back_t = tmp_path / "back.csv"
    back_t.write_text("\n".join([lines[0], *lines[1:20], lines[25], *lines[21:3000]]))
    with pytest.raises(ParameterError, match="goes back"):
        read_csv_log(back_t)


def test_nan_share(noisy_log):
    log = noisy_log
    omega = log.omega.copy()
    omega[100:120:2, 1] = np.nan  # 10 samples: dropped, counted
    got = prepare_log(log.t, log.varpi, omega, log.force)
    assert any("dropped 10 of" in n for n in got.notes)
    assert got.n == log.n and np.all(np.isfinite(got.omega))
    omega[::10, 0] = np.nan  # 10 %: refused
    with pytest.raises(ParameterError, match="non-finite"):
        prepare_log(log.t, log.varpi, omega, log.force)
    with pytest.raises(ParameterError, match="at least 5 s"):
        prepare_log(log.t[:1000], log.varpi[:1000], log.omega[:1000], log.force[:1000])


def test_rpm_detected_and_quiet_log_refused(noisy_log):
    rpm = FlightLog(
        noisy_log.t,
        noisy_log.varpi * 60 / (2 * math.pi),
        noisy_log.omega,
        noisy_log.force,
        alpha=noisy_log.alpha,
        source="rpm.csv",
    )
    with pytest.raises(ParameterError, match="rpm"):
        identify(rpm, GAIT_1, {"m": TRUE.m, "L": TRUE.L})
    spec = VehicleSpec(TRUE, PlantOptions("rigid"), "rigid")
    from tiltcas.model.reference import Reference

    quiet, _ = fly_plan(Reference.constant(), spec, GAIT_1, duration=10.0, seed=1)
    with pytest.raises(ParameterError, match="too quiet"):
        identify(quiet, GAIT_1, {"m": TRUE.m, "L": TRUE.L})


# --------------------------------------------------------------------------- ULog
def _ulog_bytes(topics: dict[str, tuple[list[tuple[str, str]], np.ndarray, np.ndarray]]) -> bytes:
    """A minimal ULog (docs.px4.io "ULog File Format"): header, flag bits, formats, subscriptions, data."""
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))

    def msg(kind: str, payload: bytes) -> None:
        out.extend(struct.pack("<HB", len(payload), ord(kind)) + payload)

    msg("B", bytes(16) + struct.pack("<QQQ", 0, 0, 0))
    codes = {"float": "f", "uint64_t": "Q", "int32_t": "i"}
    for name, (fields, _, _) in topics.items():
        msg("F", f"{name}:uint64_t timestamp;".encode() + "".join(f"{t} {f};" for t, f in fields).encode())
    for mid, name in enumerate(topics):
        msg("A", struct.pack("<BH", 0, mid) + name.encode())
    rows = []
    for mid, (fields, ts, values) in enumerate(topics.values()):
        fmt = "<Q" + "".join(
            codes[t.split("[")[0]] * (int(t.split("[")[1][:-1]) if "[" in t else 1) for t, _ in fields
        )
        for t, row in zip(ts, values, strict=True):
            vals = [int(v) if fmt[-1] in "iQ" and not isinstance(v, float) else v for v in row]
            rows.append((int(t), mid, struct.pack(fmt, int(t), *vals)))
    for _, mid, data in sorted(rows, key=lambda r: (r[0], r[1])):
        msg("D", struct.pack("<H", mid) + data)
    return bytes(out)


def test_ulog_reader_converts_px4_frames(tmp_path, noisy_log):
    pytest.importorskip("pyulog")
    log = noisy_log.slice(0, 2500)
    ts = np.round(log.t * 1e6).astype(np.int64) + 1_000_000
    flip = np.array([1.0, -1.0, -1.0])
    rpm = np.abs(log.varpi) * 60 / (2 * math.pi)
    esc_fields = []
    for i in range(4):
        esc_fields.append(("int32_t", f"esc[{i}].esc_rpm"))
    topics = {
        "vehicle_angular_velocity": ([("float[3]", "xyz")], ts, log.omega * flip),
        "vehicle_acceleration": ([("float[3]", "xyz")], ts, log.force * flip),
        "esc_status": (esc_fields, ts, np.round(rpm).astype(np.int64).tolist()),
    }
    p = tmp_path / "log.ulg"
    p.write_bytes(_ulog_bytes(topics))
    got = read_ulog(p)
    assert got.n == log.n
    np.testing.assert_allclose(got.omega, log.omega, atol=2e-6)  # float32 in the file
    np.testing.assert_allclose(got.force, log.force, atol=1e-5)
    np.testing.assert_allclose(got.varpi, log.varpi, atol=0.5 * 2 * math.pi / 60 + 1e-9)  # integer rpm
    assert np.all(np.sign(got.varpi) == np.array([-1, 1, -1, 1]))
    # Only actuator outputs: refused without a motor map, mapped with one.
    pwm = 1000 + np.abs(log.varpi) / 1100 * 1000
    topics2 = {k: v for k, v in topics.items() if k != "esc_status"}
    topics2["actuator_outputs"] = ([("float[16]", "output")], ts, np.hstack([pwm, np.zeros((log.n, 12))]))
    p2 = tmp_path / "out.ulg"
    p2.write_bytes(_ulog_bytes(topics2))
    with pytest.raises(ParameterError, match="motor-map"):
        read_ulog(p2)
    got2 = read_ulog(p2, MotorMap.parse("1000,2000,0,1100"))
    np.testing.assert_allclose(got2.varpi, log.varpi, atol=1e-3)
    # A topic missing is named.
    p3 = tmp_path / "none.ulg"
    p3.write_bytes(_ulog_bytes({k: v for k, v in topics.items() if k != "vehicle_acceleration"}))
    with pytest.raises(ParameterError, match="specific force"):
        read_ulog(p3)


# --------------------------------------------------------------------------- vehicle file, spread
def test_vehicle_file_with_uncertainty(tmp_path, noisy_ident):
    r = noisy_ident
    p = tmp_path / "v.toml"
    p.write_text(vehicle_file_text(r, p))
    spec = load_vehicle(p)
    assert spec.vehicle.Kf == pytest.approx(r.values["Kf"], rel=1e-15)
    assert spec.vehicle.inertia[1] == pytest.approx(r.values["Iyy"], rel=1e-15)
    assert spec.plant.model == "rigid"
    u = read_uncertainty(p)
    assert u["names"] == list(r.free)
    spread, skipped = spread_from_uncertainty(p)
    d = dict(spread.values)
    assert d["Kf"] == pytest.approx(1.959963984540054 * r.std["Kf"] / r.values["Kf"], rel=1e-12)
    assert d["com_y"] == pytest.approx(1.959963984540054 * r.std["com_y"] / r.values["L"], rel=1e-12)
    assert "com_z" not in d  # given, so not spread
    assert skipped == []
    var = variants_from_uncertainty(p, 4000, seed=1)
    ixx = np.array([dict(v.values).get("Ixx", 0.0) for v in var])
    assert np.std(ixx) == pytest.approx(r.std["Ixx"] / r.values["Ixx"], rel=0.05)
    pj = tmp_path / "v.json"
    pj.write_text(vehicle_file_text(r, pj))
    assert load_vehicle(pj) == spec


def test_plan_file_round_trip(tmp_path):
    plan, ref = multisine(12.0, fade=2.0)
    p = tmp_path / "plan.csv"
    write_plan(plan, p)
    back = read_plan(p)
    rr = plan_reference(back)
    t = np.linspace(0.3, 11.7, 37)
    err = np.abs(rr.evaluate(t) - ref.evaluate(t))  # linear between samples of 4 ms
    assert np.all(err <= 5e-4 * np.abs(plan.y).max(axis=0)), err.max(axis=0)
    with pytest.raises(ParameterError, match="attitude_max"):
        multisine(12.0, amplitudes=(0.5, 0.1, 0.1, 0.03))


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "tiltcas", *args], capture_output=True, text=True, cwd=cwd)


def _main(args, monkeypatch, cwd, capsys):
    from tiltcas.cli import main

    monkeypatch.chdir(cwd)
    code = main(list(args))
    return code, capsys.readouterr().err


def test_cli_identify_refusals(tmp_path, noisy_log, monkeypatch, capsys):
    write_csv_log(noisy_log.slice(0, 100), tmp_path / "short.csv")
    gait = [str(a) for a in GAIT_1]
    code, err = _main(
        ["identify", "--log", "short.csv", "--gait", *gait, "--out", "v.toml"], monkeypatch, tmp_path, capsys
    )
    assert code == 2 and "at least 5 s" in err
    (tmp_path / "v.toml").write_text("# mine\n")
    code, err = _main(
        ["identify", "--log", "short.csv", "--gait", *gait, "--out", "v.toml"], monkeypatch, tmp_path, capsys
    )
    assert code == 2 and "exists" in err
    assert (tmp_path / "v.toml").read_text() == "# mine\n"
    args = ["identify", "--log", "short.csv", "--known", "m=1", "--known", "m=2", "--out", "w.toml"]
    code, err = _main(args, monkeypatch, tmp_path, capsys)
    assert code == 2 and "twice" in err


def test_cli_json_names_the_scale_direction(tmp_path, noisy_log, monkeypatch, capsys):
    """Nothing fixes the moment scale (only m given): exit 2, and --json names the direction."""
    import json

    from tiltcas.cli import main

    write_csv_log(noisy_log, tmp_path / "log.csv")
    monkeypatch.chdir(tmp_path)
    args = ["identify", "--log", "log.csv", "--gait", *[str(a) for a in GAIT_1], "--known", f"m={TRUE.m}"]
    assert main([*args, "--out", "v.toml", "--json"]) == 2
    cap = capsys.readouterr()
    d = json.loads(cap.out)
    assert d["refused"] == "unidentifiable" and d["stage"] == "equation error"
    (scale,) = [x for x in d["directions"] if x["singular"]]
    assert set(scale["direction"]) == {"Ixx", "Iyy", "Izz", "L", "Km"}
    assert all(c == pytest.approx(1.0, abs=2e-3) for c in scale["direction"].values())
    assert "unidentifiable" in cap.err and not (tmp_path / "v.toml").exists()


@pytest.mark.slow
def test_cli_excite_fly_identify_end_to_end(tmp_path):
    """The pipeline a user runs: plan, fly and log, identify, read the vehicle file back."""
    g = [str(a) for a in GAIT_1]
    r = _cli(
        "excite",
        "--gait",
        *g,
        "--duration",
        "30",
        "--out",
        "plan.csv",
        "--fly",
        "--log-out",
        "log.csv",
        "--plant",
        "rigid",
        "--design",
        "rigid",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    r = _cli(
        "identify",
        "--log",
        "log.csv",
        "--gait",
        *g,
        "--known",
        f"m={V0.m}",
        "--known",
        f"L={V0.L}",
        "--known",
        "com_z=0",
        "--out",
        "v.toml",
        "--plot",
        "fig.png",
        "--json",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    import json

    out = json.loads(r.stdout)
    assert abs(out["parameters"]["Kf"]["value"] / V0.Kf - 1) < 0.02
    assert load_vehicle(tmp_path / "v.toml").plant.model == "rigid"
    assert (tmp_path / "fig.png").stat().st_size > 10_000


def test_sampled_controller_with_motor_limits(reference):
    """The estimator needs no knowledge of the controller: a 250 Hz sampled, noisy law with motor limits."""
    from tiltcas.flight.vehicles import ActuatorLimits, ControlTiming

    spec = VehicleSpec(
        TRUE,
        PlantOptions("rigid", limits=ActuatorLimits((100.0, 1000.0), 1.0e4)),
        "rigid",
        ControlTiming(250.0, 1, 0.001, 3),
    )
    log, _ = fly_plan(reference, spec, GAIT_1, duration=20.0, seed=11)
    r = identify(log, GAIT_1, {"m": TRUE.m, "L": TRUE.L, "com_z": 0.0})
    for k in ("Kf", "Km", "Ixx", "Iyy", "Izz"):
        assert abs(r.values[k] / TRUTH[k] - 1) < 0.02, k


def test_spread_feeds_the_robust_atlas(tmp_path, noisy_ident):
    from tiltcas.sweep.robust import draw_variants

    p = tmp_path / "v.toml"
    p.write_text(vehicle_file_text(noisy_ident, p))
    spread, _ = spread_from_uncertainty(p)
    variants = draw_variants(spread, 8, seed=2)
    half = dict(spread.values)
    for v in variants:
        for k, rel in v.values:
            assert abs(rel) <= half[k] + 1e-15


def test_ulog_without_pyulog_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyulog", None)
    with pytest.raises(ParameterError, match="pip install 'tiltcas\\[ulog\\]'"):
        read_ulog(tmp_path / "x.ulg")


@pytest.mark.slow
def test_identification_stage_quick(tmp_path):
    from tiltcas.experiments.identification import run

    res = run(tmp_path, quick=True)
    keys = [c.key for c in res.claims]
    assert "parameters_within_tolerance" in keys and "scale_refused" in keys
    verdicts = {c.key: c.verdict for c in res.claims}
    for key in (
        "parameters_within_tolerance",
        "scale_refused",
        "com_offset_recovered",
        "com_thrust_line_refused",
        "arm_length_from_inertia",
        "gait_flies_on_identified_variants",
    ):
        assert verdicts[key] == "reproduced", key
    assert all(f.stat().st_size > 5_000 for f in res.figures)


def test_direction_terms_that_print_alike_keep_the_parameter_order():
    """A null direction with equal entries (+1.00 on each) is named in the order of the free
    parameters, whatever the last bits the eigensolver gives each entry; larger entries first."""
    from tiltcas.identify.estimate import _directions

    free = ["Kf", "Km", "L", "Ixx"]
    rng = np.random.default_rng(5)
    for _ in range(40):
        n = np.array([1.0, 1.0, 1.0, 1.0]) / 2.0
        q, _ = np.linalg.qr(np.column_stack([n, rng.normal(size=(4, 3))]))
        H = q @ np.diag([0.0, 1.0, 2.0, 3.0]) @ q.T
        (d,) = _directions(H, free, 10.0, np.ones(4))
        assert d["singular"] and list(d["direction"]) == free
        assert all(abs(c - 1.0) < 1e-9 for c in d["direction"].values())
    # Unequal entries: largest first.
    n = np.array([0.5, 1.0, 0.25, 0.75])
    n /= np.linalg.norm(n)
    q, _ = np.linalg.qr(np.column_stack([n, rng.normal(size=(4, 3))]))
    (d,) = _directions(q @ np.diag([0.0, 1.0, 2.0, 3.0]) @ q.T, free, 10.0, np.ones(4))
    assert list(d["direction"]) == ["Km", "Ixx", "Kf", "L"]
    assert d["direction"]["Kf"] == pytest.approx(0.5, abs=1e-3)
