import numpy as np
import pytest

from tiltcas.errors import ParameterError
from tiltcas.flight.stability import CAUSES, Monitor, assess, wrap_angle
from tiltcas.model.params import StabilityCriteria

CRIT = StabilityCriteria()


def flight(n=501, t_end=5.0):
    t = np.linspace(0.0, t_end, n)
    return {
        "t": t,
        "attitude": np.zeros((n, 3)),
        "z": np.zeros(n),
        "varpi": np.tile([-300.0, 300.0, -300.0, 300.0], (n, 1)),
        "omega": np.zeros((n, 3)),
        "det": np.ones(n),
        "cond": np.full(n, 10.0),
        "finite": np.ones(n, bool),
        "reference": np.zeros((n, 4)),
    }


def judge(f, **kw):
    t = f.pop("t")
    return assess(t, criteria=kw.get("criteria", CRIT), **f)


def test_quiet_flight_is_stable():
    v = judge(flight())
    assert v.stable and v.cause is None and v.label == "stable"


def test_propeller_touching_zero_is_reported_with_time_and_propeller():
    f = flight()
    f["varpi"][200:, 2] = -0.5  # |varpi3| below varpi_min = 1
    f["cond"][200:] = 1e12  # Delta also singular then: the propeller is the named cause
    v = judge(f)
    assert not v.stable and v.cause == "propeller_zero"
    assert v.t_fail == pytest.approx(2.0) and v.index == 200 and "varpi3" in v.detail


def test_sign_change_between_samples():
    f = flight()
    f["varpi"][300:, 1] = -50.0
    v = judge(f)
    assert v.cause == "sign_change" and v.t_fail == pytest.approx(3.0) and "varpi2" in v.detail


@pytest.mark.parametrize(
    "mutate, cause, k",
    [
        (lambda f: f["cond"].__setitem__(slice(100, None), 1e9), "delta_ill_conditioned", 100),
        (lambda f: f["attitude"].__setitem__((slice(50, None), 1), 1.6), "attitude_limit", 50),
        (lambda f: f["omega"].__setitem__((slice(70, None), 0), 150.0), "diverged", 70),
        (lambda f: f["z"].__setitem__(slice(80, None), -120.0), "diverged", 80),
        (lambda f: f["finite"].__setitem__(slice(10, None), False), "not_finite", 10),
    ],
)
def test_each_event(mutate, cause, k):
    f = flight()
    mutate(f)
    v = judge(f)
    assert v.cause == cause and v.index == k


def test_earliest_event_wins_then_precedence():
    f = flight()
    f["attitude"][100:, 0] = 1.6
    f["cond"][50:] = 1e9
    assert judge(f).cause == "delta_ill_conditioned"
    g = flight()
    g["attitude"][100:, 0] = 1.6
    g["cond"][100:] = 1e9
    assert judge(g).cause == "delta_ill_conditioned"  # same sample: precedence order
    assert CAUSES.index("delta_ill_conditioned") < CAUSES.index("attitude_limit")


def test_not_settled_uses_the_final_window_only():
    f = flight()
    t = f["t"]
    f["attitude"][:, 2] = 0.5 * np.exp(-3.0 * t)  # 0.5 * exp(-9) ~ 6e-5 in the final 2 s
    assert judge(f).stable
    g = flight()
    g["attitude"][:, 0] = 0.03 * np.sin(t)  # 0.03 > attitude_tol = 0.02 in the window
    v = judge(g)
    assert v.cause == "not_settled" and "phi" in v.detail
    loose = StabilityCriteria(attitude_tol=0.05)
    assert judge(flight() | {"attitude": g["attitude"]}, criteria=loose).stable


def test_monitor_chunked_equals_whole():
    f = flight()
    f["varpi"][333:, 0] = 0.2
    whole = judge(dict(f))
    mon = Monitor(CRIT, 5.0)
    t = f.pop("t")
    for a in range(0, len(t), 97):
        sl = slice(a, a + 97)
        mon.update(t[sl], **{k: v[sl] for k, v in f.items()})
    assert mon.verdict() == whole
    assert mon.min_abs_varpi[0] == pytest.approx(0.2)


def test_wrap_angle():
    np.testing.assert_allclose(
        wrap_angle([0.0, 2 * np.pi + 0.1, -np.pi - 0.1, np.pi]), [0.0, 0.1, np.pi - 0.1, np.pi], atol=1e-12
    )


# ------------------------------------------------------------------ the monitor in C
def _needs_cc():
    import shutil

    if not (shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")):
        pytest.skip("no C compiler on PATH")


def _ramp_chunk(n_steps, lanes, tmp_path):
    """A step whose sample is its state (32 entries) and whose state moves by dt * p."""
    import casadi as ca

    from tiltcas.codegen.vectorize import vector_chunk

    z, p, h = ca.SX.sym("z", 32), ca.SX.sym("p", 32), ca.SX.sym("dt")
    step = ca.Function("ramp", [z, p, h], [z + h * p, z], ["z", "p", "dt"], ["z_next", "sample"])
    return vector_chunk(step, n_steps, lanes=lanes, build_dir=tmp_path)


def _spinning_start(batch):
    """Ramp states (32 x batch) at rest but for propeller speeds of the required signs, det 1, cond 10."""
    from tiltcas.flight.samples import COND, DET, VARPI

    z0 = np.zeros((32, batch))
    z0[VARPI] = np.array([-300.0, 300.0, -300.0, 300.0])[:, None]
    z0[DET], z0[COND] = 1.0, 10.0
    return z0


def _numpy_judged(mon, t, idx, samples, ref):
    """BatchMonitor.update on (b, 32, n) samples, as the simulator feeds it."""
    return mon.update_samples(t, idx, samples, ref)


def test_monitor_in_c_judges_like_the_numpy_monitor(tmp_path):
    """Ramps through every threshold (ties of causes, NaN, infinities, the settling window)."""
    from tiltcas.flight.samples import ATTITUDE, COND, DET, OMEGA, VARPI, Z
    from tiltcas.flight.stability import BatchMonitor

    _needs_cc()
    rng = np.random.default_rng(17)
    batch, n, dt, chunks = 61, 40, 0.05, 3
    crit = StabilityCriteria(settle_window=2.5)
    t_end = (chunks * n - 1) * dt  # the last sample
    z0 = np.zeros((32, batch))
    z0[VARPI] = np.array([-300.0, 300.0, -300.0, 300.0])[:, None] * rng.uniform(0.1, 1.2, (1, batch))
    z0[DET], z0[COND] = 1.0, 10.0
    z0[ATTITUDE] = rng.normal(0, 0.01, (3, batch))
    p = rng.normal(0, 1, (32, batch)) * 0.01
    # each flight drifts towards one threshold, or none, at its own rate
    target = rng.integers(0, 8, batch)
    for j, kind in enumerate(target):
        rate = rng.uniform(0.5, 3.0)
        if kind == 0:
            p[VARPI, j] = 0.0
            p[VARPI.start + 1, j] = -300.0 * rate / 3  # varpi2 through zero (or below varpi_min)
        elif kind == 1:
            p[COND, j] = 1e8 * rate / 3
        elif kind == 2:
            p[ATTITUDE.start + rng.integers(2), j] = 1.6 * rate / 3 * rng.choice([-1, 1])
        elif kind == 3:
            p[OMEGA.start + rng.integers(3), j] = 100.0 * rate / 3
        elif kind == 4:
            p[Z, j] = -100.0 * rate / 3
        elif kind == 5:
            z0[rng.integers(32), j] = rng.choice([np.nan, np.inf, -np.inf])
        elif kind == 6:
            p[DET, j] = -1.0 / (rng.integers(1, 100) * dt)  # det through 0, maybe exactly
        # 7: small drift, judged by the settling window (stable or not_settled)
    quiet = target == 7
    p[ATTITUDE, quiet] = 0.0
    p[Z, quiet] = 0.0
    p[ATTITUDE.start + 2, quiet] = rng.normal(0, 0.005, quiet.sum())  # some settle, some do not
    z0[ATTITUDE, quiet] = 0.0
    vc = _ramp_chunk(n, 4, tmp_path)
    c_mon, py_mon = BatchMonitor(crit, t_end, batch), BatchMonitor(crit, t_end, batch)
    z_c = z_py = z0
    done = 0
    for _ in range(chunks):
        t = (done + np.arange(n)) * dt
        ref = np.column_stack([rng.normal(0, 0.004, (n, 3)), np.full(n, 0.0)])
        alive = np.flatnonzero(~c_mon.done)
        assert np.array_equal(alive, np.flatnonzero(~py_mon.done))
        if alive.size == 0:
            break
        z_end, S, k_event, cause, state = vc.judged(
            z_c[:, alive], p[:, alive], dt, t=t, reference=ref, **c_mon.c_arguments(alive)
        )
        samples = S.T.reshape(alive.size, 32, n)
        keep_c = c_mon.absorb(t, alive, k_event, cause, state, samples, ref)
        z_p, S_p = vc(z_py[:, alive], p[:, alive], dt)  # the same samples, unjudged
        samples_p = S_p.T.reshape(alive.size, 32, n)
        for j, k in enumerate(keep_c):
            np.testing.assert_array_equal(samples[j, :, :k], samples_p[j, :, :k])
            assert not samples[j, :, k:].any()  # not stepped after the event
        keep_py = _numpy_judged(py_mon, t, alive, samples_p, ref)
        np.testing.assert_array_equal(keep_c, keep_py)
        z_c, z_py = z_c.copy(), z_py.copy()
        z_c[:, alive], z_py[:, alive] = z_end, z_p
        done += n
    causes = set()
    for i in range(batch):
        assert c_mon.verdict(i) == py_mon.verdict(i), i
        causes.add(py_mon.verdict(i).cause)
        for name in ("max_abs_attitude", "min_abs_varpi", "sign_change"):
            np.testing.assert_array_equal(getattr(c_mon, name)[i], getattr(py_mon, name)[i])
    assert causes >= {
        None,
        "not_finite",
        "sign_change",
        "delta_ill_conditioned",
        "attitude_limit",
        "diverged",
    }


def test_judged_chunk_writes_into_a_longer_buffer_the_same_samples(tmp_path):
    """``out=``: the samples land in a caller's (b, 32, n) view of a longer buffer, same bits.

    Flights end at different steps (their later samples zero, as in a block of its own);
    the slots outside the view are not touched; two threads write their column ranges.
    A buffer of another shape, dtype or layout is refused before anything is written.
    """
    from tiltcas.codegen.vectorize import VectorChunk
    from tiltcas.flight.samples import VARPI
    from tiltcas.flight.stability import BatchMonitor

    _needs_cc()
    rng = np.random.default_rng(5)
    batch, n, dt = 21, 30, 0.05
    z0 = _spinning_start(batch)
    p = rng.normal(0, 1, (32, batch)) * 0.01
    p[VARPI.start + 1] = -rng.uniform(0.0, 400.0, batch)  # varpi2 through zero at its own time
    lone = _ramp_chunk(n, 4, tmp_path)
    vc = VectorChunk(lone.library, "tiltcas_vec", 32, [32], 32, n, threads=2)
    t = np.arange(n) * dt
    ref = np.zeros((n, 4))
    mon = BatchMonitor(StabilityCriteria(), 10.0, batch)
    z_a, S_a, k_a, c_a, st_a = vc.judged(z0, p, dt, t=t, reference=ref, **mon.c_arguments(np.arange(batch)))
    buf = np.full((batch + 2, 32, n + 9), 7.0)
    view = buf[1 : batch + 1, :, 4 : 4 + n]
    z_b, S_b, k_b, c_b, st_b = vc.judged(
        z0, p, dt, t=t, reference=ref, **mon.c_arguments(np.arange(batch)), out=view
    )
    assert S_b is view and 0 < k_a.min() < n and k_a.max() == n  # some flights end, some not
    np.testing.assert_array_equal(view, S_a.T.reshape(batch, 32, n))
    for x, y in ((z_a, z_b), (k_a, k_b), (c_a, c_b), (st_a, st_b)):
        np.testing.assert_array_equal(x, y)
    outside = np.ones(buf.shape, dtype=bool)
    outside[1 : batch + 1, :, 4 : 4 + n] = False
    assert np.all(buf[outside] == 7.0)
    args = mon.c_arguments(np.arange(batch))
    for bad in (
        np.zeros((batch, 32, n + 1)),  # shape
        np.zeros((batch, 32, n), dtype=np.float32),  # dtype
        np.zeros((batch, 32, 2 * n))[:, :, ::2],  # last axis not contiguous
        np.zeros((32, batch, n)).transpose(1, 0, 2),  # flights not ns * ld apart
    ):
        with pytest.raises(ParameterError, match="out"):
            vc.judged(z0, p, dt, t=t, reference=ref, **args, out=bad)


def test_a_decimated_judged_chunk_writes_only_the_samples_a_decimated_series_keeps(tmp_path):
    """``k0, every``: the samples of steps k0 + j that are multiples of ``every``, the chunk's
    last and each event's, the same bits as a chunk that writes all; the others 0; the
    judgement (end states, events, summaries) unchanged. Bad values are refused."""
    from tiltcas.codegen.vectorize import VectorChunk
    from tiltcas.flight.samples import VARPI
    from tiltcas.flight.stability import BatchMonitor

    _needs_cc()
    rng = np.random.default_rng(8)
    batch, n, dt = 19, 37, 0.05
    z0 = _spinning_start(batch)
    p = rng.normal(0, 1, (32, batch)) * 0.01
    p[VARPI.start + 1] = -300.0 / (dt * rng.integers(1, 3 * n, batch))  # events at mixed steps
    lone = _ramp_chunk(n, 4, tmp_path)
    vc = VectorChunk(lone.library, "tiltcas_vec", 32, [32], 32, n, threads=2)
    t, ref = np.arange(n) * dt, np.zeros((n, 4))
    mon = BatchMonitor(StabilityCriteria(), 10.0, batch)
    args = mon.c_arguments(np.arange(batch))
    full = vc.judged(z0, p, dt, t=t, reference=ref, **args)
    k_event = full[2]
    assert 0 < k_event.min() and (k_event < n).sum() > 3 and (k_event == n).sum() > 3
    S_full = full[1].T.reshape(batch, 32, n)
    for k0, every in ((0, 1), (3, 5), (10, 4), (0, 100)):
        part = vc.judged(z0, p, dt, t=t, reference=ref, **args, k0=k0, every=every)
        for a, b in zip(full[0:1] + full[2:], part[0:1] + part[2:], strict=True):
            np.testing.assert_array_equal(a, b)
        S = part[1].T.reshape(batch, 32, n)
        for i in range(batch):
            kept = {j for j in range(n) if (k0 + j) % every == 0} | {n - 1}
            if k_event[i] < n:
                kept.add(int(k_event[i]))
            kept = sorted(kept)
            np.testing.assert_array_equal(S[i][:, kept], S_full[i][:, kept])
            assert not np.any(np.delete(S[i], kept, axis=1)), (i, k0, every)
    for k0, every in ((-1, 2), (0, 0), (0, 2.0), (True, 2)):
        with pytest.raises(ParameterError, match="k0|every"):
            vc.judged(z0, p, dt, t=t, reference=ref, **args, k0=k0, every=every)


def test_a_lane_whose_flight_ended_takes_the_next_flight_with_the_same_bits(tmp_path):
    """Lanes are slots that flights pass through: a flight's judged samples, event, summaries
    and end state are those of the same flight judged alone, whatever ended beside it,
    for 1 and 2 threads; the end state of a flight that ended is its state after its event."""
    from tiltcas.codegen.vectorize import VectorChunk
    from tiltcas.flight.samples import COND, DET, VARPI
    from tiltcas.flight.stability import BatchMonitor

    _needs_cc()
    rng = np.random.default_rng(23)
    batch, n, dt = 23, 40, 0.05
    z0 = _spinning_start(batch)
    others = np.setdiff1d(np.arange(32), np.r_[np.arange(32)[VARPI], DET, COND])
    z0[others] = rng.normal(0, 1, (others.size, batch)) * 0.001
    p = rng.normal(0, 1, (32, batch)) * 0.01
    # varpi2 reaches zero at steps from 1 to never: ends early, late, and not at all, mixed
    p[VARPI.start + 1] = -300.0 / (dt * rng.integers(1, 3 * n, batch))
    lone = _ramp_chunk(n, 4, tmp_path)
    t, ref = np.arange(n) * dt, np.zeros((n, 4))
    mon = BatchMonitor(StabilityCriteria(), 10.0, batch)
    one = VectorChunk(lone.library, "tiltcas_vec", 32, [32], 32, n, threads=1)
    alone = [
        one.judged(
            z0[:, i : i + 1], p[:, i : i + 1], dt, t=t, reference=ref, **mon.c_arguments(np.array([i]))
        )
        for i in range(batch)
    ]
    k_alone = np.array([a[2][0] for a in alone])
    assert (
        k_alone.min() < 10
        and 6 <= (k_alone < n).sum() <= batch - 3
        and len(set(k_alone[k_alone < n] % 4)) > 1
    )
    for threads in (1, 2):
        vc = VectorChunk(lone.library, "tiltcas_vec", 32, [32], 32, n, threads=threads)
        z_end, S, k_event, cause, state = vc.judged(
            z0, p, dt, t=t, reference=ref, **mon.c_arguments(np.arange(batch))
        )
        S = S.T.reshape(batch, 32, n)
        for i, (z_1, S_1, k_1, c_1, st_1) in enumerate(alone):
            np.testing.assert_array_equal(S[i], S_1.T.reshape(32, n))
            np.testing.assert_array_equal(z_end[:, i], z_1[:, 0])
            assert (k_event[i], cause[i]) == (k_1[0], c_1[0])
            np.testing.assert_array_equal(state[i], st_1[0])
    for i in np.flatnonzero(k_alone < n)[:4]:  # the state after the event step, unjudged
        upto = VectorChunk(lone.library, "tiltcas_vec", 32, [32], 32, int(k_alone[i]) + 1, threads=1)
        np.testing.assert_array_equal(alone[i][0][:, 0], upto(z0[:, i : i + 1], p[:, i : i + 1], dt)[0][:, 0])


def test_flights_judged_in_c_have_the_verdicts_of_the_numpy_monitor(monkeypatch):
    """A corpus of judged flights (paper and Hurwitz gains, every cause), C vs NumPy monitor."""
    from collections import Counter

    import tiltcas.flight.simulator as simulator
    from tiltcas.model.params import GAIT_1, GAIT_2, Gains, SimulationConfig

    _needs_cc()
    monkeypatch.setenv("TILTCAS_VECTORIZE", "on")
    rng = np.random.default_rng(23)
    gaits = [tuple(g) for g in rng.uniform(-1.5, 1.5, size=(40, 4))]
    gaits += [tuple(g) for g in rng.uniform(-0.4, 0.4, size=(40, 4))] + [GAIT_1, GAIT_2]
    config = SimulationConfig(duration=20.0, chunk=0.7)
    sim = simulator.Simulator(backend="compiled")
    causes = Counter()
    for gains in (Gains(), Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)):
        monkeypatch.setattr(simulator, "C_MONITOR", True)
        in_c = sim.run_batch(gaits, gains, config=config)
        monkeypatch.setattr(simulator, "C_MONITOR", False)
        in_numpy = sim.run_batch(gaits, gains, config=config)
        for a, b in zip(in_c, in_numpy, strict=True):
            assert a.verdict == b.verdict
            for f in ("t", "x", "u", "max_abs_attitude", "min_abs_varpi"):
                np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
            assert a.sign_change == b.sign_change
            causes[b.verdict.cause] += 1
    assert len(causes) >= 5 and causes[None] >= 5


def test_event_details_are_the_numpy_formulas_text():
    """_describe on Python floats gives the text of the NumPy formulas it replaced:
    first index of the smallest / largest |varpi| (ties included), |omega| summed in NumPy's
    order, the same formatting, for arrays and lists alike."""
    from tiltcas.flight.stability import _describe
    from tiltcas.model.params import REQUIRED_SIGNS

    crit = StabilityCriteria()

    def numpy_text(cause, varpi, att, omega, z_err, det, cond):
        varpi, omega = np.asarray(varpi), np.asarray(omega)
        if cause == "propeller_zero":
            i = int(np.argmin(np.abs(varpi)))
            return f"varpi{i + 1} = {varpi[i]:.6g} rad/s"
        if cause == "sign_change":
            bad = np.flatnonzero(varpi * np.asarray(REQUIRED_SIGNS) < 0)
            i = int(bad[0]) if bad.size else int(np.argmin(np.abs(varpi)))
            return f"varpi{i + 1} = {varpi[i]:.6g} rad/s"
        if cause == "diverged":
            i = int(np.argmax(np.abs(varpi)))
            if abs(varpi[i]) > crit.varpi_max:
                return f"varpi{i + 1} = {varpi[i]:.6g} rad/s (limit {crit.varpi_max:g})"
            w = float(np.sqrt(np.sum(omega**2)))
            if w > crit.omega_max:
                return f"|omega| = {w:.6g} rad/s (limit {crit.omega_max:g})"
            return f"|Z - Z_r| = {abs(z_err):.6g} m (limit {crit.z_max:g})"
        if cause == "delta_ill_conditioned":
            return f"det = {det:.3e}, cond_1 = {cond:.3e} > {crit.cond_max:g}"
        if cause == "attitude_limit":
            return f"phi = {att[0]:.4f}, theta = {att[1]:.4f} rad (limit {crit.attitude_max:.4f})"
        if det == 0.0:
            return "command not finite: det(Delta) = 0 (Delta singular)"
        return "state or command not finite"

    rng = np.random.default_rng(17)
    causes = (
        "propeller_zero",
        "sign_change",
        "diverged",
        "delta_ill_conditioned",
        "attitude_limit",
        "not_finite",
    )
    seen = set()
    for k in range(3000):
        scale = [1.0, 50.0, 1e3, 3e4][k % 4]
        varpi = rng.normal(0, scale, 4)
        if k % 7 == 0:  # ties of |varpi|: the first index wins
            varpi[2] = -varpi[0]
        omega = rng.normal(0, [1.0, 30.0, 300.0][k % 3], 3)
        args = (
            varpi,
            rng.normal(0, 1, 3),
            omega,
            float(rng.normal(0, 20)),
            float(rng.normal()) if k % 11 else 0.0,  # det = 0 now and then
            10 ** rng.uniform(0, 12),
        )
        for cause in causes:
            want = numpy_text(cause, *args)
            assert _describe(cause, *args, crit) == want
            assert (
                _describe(cause, args[0].tolist(), args[1].tolist(), args[2].tolist(), *args[3:], crit)
                == want
            )
            seen.add(want.split(" = ")[0].split(" ")[0])
    assert {"varpi1", "varpi3", "|omega|", "|Z", "det", "phi"} <= seen  # every branch was taken
