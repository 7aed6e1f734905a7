import shutil

import casadi as ca
import numpy as np
import pytest

from tiltcas.errors import ParameterError
from tiltcas.flight.simulator import Simulator, paper_initial_state, simulate
from tiltcas.model import numpy_oracle as baseline
from tiltcas.model.params import GAIT_1, GAIT_2, Gains, SimulationConfig, Vehicle
from tiltcas.model.reference import Reference

HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)


@pytest.fixture(scope="module")
def sim():
    return Simulator()


def test_paper_initial_state():
    x0 = paper_initial_state()
    np.testing.assert_array_equal(x0[18:22], [-300, 300, -300, 300])
    np.testing.assert_array_equal(x0[6:15], np.eye(3).ravel())
    assert not np.any(x0[[0, 1, 2, 3, 4, 5, 15, 16, 17]])


@pytest.mark.slow
def test_rk4_matches_cvodes_on_gait1_over_20s(tol, sim):
    r = sim.run(GAIT_1)
    ref = sim.run(GAIT_1, config=SimulationConfig(integrator="cvodes", rtol=1e-11, atol=1e-11))
    assert len(r.t) == len(ref.t) == 2001
    d = np.abs(r.x - ref.x)
    assert d[:, 18:22].max() < tol["rk4_vs_cvodes_varpi"]
    assert d[:, 6:15].max() < tol["rk4_vs_cvodes_rot"]
    assert d[:, 2].max() < tol["rk4_vs_cvodes_z"]
    assert r.verdict == ref.verdict  # same cause, same detail


def test_rk4_matches_the_scipy_baseline(sim):
    """A second, independent implementation (hand-derived law, solve_ivp)."""
    cfg = SimulationConfig(duration=5.0)
    r = sim.run(GAIT_1, HURWITZ, config=cfg)
    sol = baseline.simulate_scipy(
        GAIT_1, paper_initial_state(), 5.0, HURWITZ, rtol=1e-10, atol=1e-10, t_eval=r.t
    )
    np.testing.assert_allclose(r.x, sol.y.T, atol=2e-4)
    np.testing.assert_allclose(r.x[:, 6:15], sol.y.T[:, 6:15], atol=1e-7)


def test_rotation_stays_orthonormal(sim):
    r = sim.run(GAIT_1, config=SimulationConfig(duration=10.0))
    R = r.x[:, 6:15].reshape(-1, 3, 3)
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max()
    assert err < 1e-8


def test_hurwitz_gains_stabilise_gaits_1_and_2(sim):
    for g in (GAIT_1, GAIT_2):
        r = sim.run(g, HURWITZ)
        assert r.stable, r.verdict
        assert abs(r.z[-1]) < 0.01 and np.abs(r.attitude[-1]).max() < 1e-3
        assert r.min_abs_varpi.min() > 250.0 and not r.sign_change


def test_paper_gains_gait2_fails_and_stops_at_the_event(sim):
    r = sim.run(GAIT_2)
    assert not r.stable and r.verdict.cause in ("attitude_limit", "sign_change", "propeller_zero")
    assert 4.0 < r.verdict.t_fail < 5.0
    assert r.t[-1] == pytest.approx(r.verdict.t_fail)  # series truncated at the event


def test_batch_equals_single_runs_and_is_thread_count_independent(sim):
    gaits = [GAIT_1, GAIT_2, (0.0, 0.0, 0.0, 0.0), (0.1, -0.3, 0.2, 0.3)]
    cfg = SimulationConfig(duration=6.0)
    b1 = sim.run_batch(gaits, config=cfg, threads=1)
    b2 = sim.run_batch(gaits, config=cfg, threads=2)
    singles = [sim.run(g, config=cfg) for g in gaits]
    for a, b, c in zip(b1, b2, singles, strict=True):
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.x, c.x)
        assert a.verdict == b.verdict == c.verdict


def test_singular_gait_is_reported_not_raised(sim):
    """All tilts at pi/2: F has a zero third row, Delta is singular from t = 0.

    det(Delta) is exactly 0 there (its cofactors cancel), so the command adj(Delta) rhs / det
    is infinite and the first cause in the criterion's order is ``not_finite``; the detail
    names the singular Delta.
    """
    r = sim.run((np.pi / 2,) * 4, config=SimulationConfig(duration=1.0))
    assert not r.stable and r.verdict.cause == "not_finite" and r.verdict.t_fail == 0.0
    assert r.verdict.detail == "command not finite: det(Delta) = 0 (Delta singular)"
    r2 = sim.run((np.pi / 2,) * 4, config=SimulationConfig(duration=1.0, integrator="cvodes"))
    assert not r2.stable and r2.verdict.t_fail == 0.0


def test_record_every_keeps_the_full_resolution_verdict(sim):
    full = sim.run(GAIT_2)
    thin = sim.run(GAIT_2, record_every=10)
    assert thin.verdict == full.verdict
    assert len(thin.t) < len(full.t) / 9
    np.testing.assert_array_equal(thin.min_abs_varpi, full.min_abs_varpi)
    idx = np.r_[np.arange(0, len(full.t), 10), len(full.t) - 1]
    idx = np.unique(idx)
    np.testing.assert_array_equal(thin.t, full.t[idx])
    np.testing.assert_array_equal(thin.x, full.x[idx])
    np.testing.assert_array_equal(thin.u, full.u[idx])
    np.testing.assert_array_equal(thin.reference, full.reference[idx])
    # the same in a batch whose flights end at different times
    both = sim.run_batch([GAIT_2, GAIT_1], record_every=7)
    for r in both:
        ref = sim.run(r.gait)
        k = np.unique(np.r_[np.arange(0, len(ref.t), 7), len(ref.t) - 1])
        np.testing.assert_array_equal(r.t, ref.t[k])
        np.testing.assert_array_equal(r.x, ref.x[k])
        assert r.verdict == ref.verdict


def test_time_varying_reference_is_tracked():
    ref = Reference.from_expression(lambda t: [0.05 * ca.sin(t), 0, 0, 0.2 * (1 - ca.cos(t))], "sine")
    sim = Simulator(reference=ref)
    fast = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3, 6.0, 12.0, 8.0)  # (s + 1)^3, (s + 2)^3
    r = sim.run((0.0, 0.0, 0.0, 0.0), fast, config=SimulationConfig(duration=15.0))
    tail = r.t > 10.0
    np.testing.assert_allclose(r.attitude[tail, 0], 0.05 * np.sin(r.t[tail]), atol=2e-3)
    np.testing.assert_allclose(r.z[tail], 0.2 * (1 - np.cos(r.t[tail])), atol=2e-3)
    # derivatives derived by CasADi
    vals = ref.evaluate(np.array([0.3]))[0]
    np.testing.assert_allclose(
        vals[[0, 4, 8, 12]],
        0.05 * np.array([np.sin(0.3), np.cos(0.3), -np.sin(0.3), -np.cos(0.3)]),
        rtol=1e-14,
    )


def test_bad_inputs_raise_parameter_errors(sim):
    with pytest.raises(ParameterError, match="gaits"):
        sim.run((0.0, 0.0, 0.0))
    with pytest.raises(ParameterError, match="x0s"):
        sim.run(GAIT_1, x0=np.zeros(5))
    with pytest.raises(ParameterError, match="x0s"):
        sim.run(GAIT_1, x0=np.full(22, np.nan))


def test_simulate_wrapper_and_json(sim):
    r = simulate(GAIT_1, config=SimulationConfig(duration=2.0), vehicle=Vehicle())
    d = r.to_dict()
    for key in (
        "gait",
        "verdict",
        "cause",
        "t_fail",
        "final",
        "max_abs_attitude",
        "min_abs_varpi",
        "sign_change",
        "gain_analysis",
    ):
        assert key in d
    assert set(d["final"]) == {"phi", "theta", "psi", "Z"}
    assert d["gain_analysis"]["phi"]["verdict"] == "marginal"


def test_yaw_is_continuous_across_pi_for_the_controller():
    """A yaw ramp through +-pi: atan2 of W_R jumps by 2 pi there, the controller's yaw must not
    (else U would jump by 2 pi K_P3); RK4 and CVODES agree through the crossing."""
    ref = Reference.from_expression(lambda t: [0, 0, 0.4 * t, 0], "yaw ramp")
    sim = Simulator(reference=ref)
    fast = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3, 6.0, 12.0, 8.0)
    cfg = SimulationConfig(duration=12.0)
    r = sim.run((0.0, 0.0, 0.0, 0.0), fast, config=cfg)
    assert r.attitude[-1, 2] > 1.3 * np.pi  # went through +pi, continuing past it
    assert np.abs(np.diff(r.attitude[:, 2])).max() < 0.1  # no 2 pi jump in the reported yaw
    # The command decays smoothly through the crossing of +pi (t ~ 7.85 s): no step there.
    du = np.abs(np.diff(r.u, axis=0)).max(axis=1)
    window = (r.t[1:] > 7.5) & (r.t[1:] < 8.2)
    assert r.attitude[np.flatnonzero(window)[0], 2] < np.pi < r.attitude[np.flatnonzero(window)[-1], 2]
    assert du[window].max() <= 1.01 * du[window][0]
    tail = r.t > 10.0
    np.testing.assert_allclose(r.attitude[tail, 2], 0.4 * r.t[tail], atol=2e-3)
    c = sim.run((0.0, 0.0, 0.0, 0.0), fast, config=SimulationConfig(duration=12.0, integrator="cvodes"))
    np.testing.assert_allclose(c.attitude[:, 2], r.attitude[:, 2], atol=1e-6)


def test_chunk_samples_are_the_steps_states_and_outputs(sim):
    """The chunk's sample block, read as the simulator reads it, against one step at a time."""
    from tiltcas.flight.samples import N_SAMPLE
    from tiltcas.flight.simulator import closed_loop_state
    from tiltcas.model.dynamics import euler_zyx

    n, b, dt = 7, 3, 0.01
    x0 = np.array([paper_initial_state()] * b)
    x0[1, 15:18] = (0.3, -0.2, 0.1)  # different flights, different samples
    x0[2, 18:22] *= 1.1
    z = np.vstack([np.zeros((1, b)), closed_loop_state(x0).T])
    alloc = sim._allocations([GAIT_1, GAIT_2, GAIT_1])
    gains = np.column_stack([HURWITZ.as_vector()] * b)
    z_end, samples = sim.chunk_function(n, b)(z, alloc, gains, np.zeros((4, b)), dt)
    block = np.ascontiguousarray(np.asarray(samples).T).reshape(b, N_SAMPLE, n)
    for i in range(b):
        g = [GAIT_1, GAIT_2, GAIT_1][i]  # the mapped allocation against F(alpha), tau(alpha) themselves
        np.testing.assert_array_equal(
            alloc[:, i],
            np.concatenate([np.asarray(sim.model.F(g).nonzeros()), np.asarray(sim.model.tau(g).nonzeros())]),
        )
        zi = z[:, i]
        for j in range(n):
            z_next, out = (np.asarray(v).ravel() for v in sim.step(zi, alloc[:, i], gains[:, i], 0.0, dt))
            np.testing.assert_array_equal(block[i, :, j], out)  # sample j: state and outputs at t_j
            assert out[0:23] == pytest.approx(zi[1:], abs=0)
            att = np.asarray(euler_zyx(ca.DM(zi[7:16].reshape(3, 3, order="F")))).ravel()
            assert np.allclose(out[29:31], att[0:2], atol=1e-15)  # phi, theta as measured
            assert abs(np.cos(out[31] - att[2]) - 1) < 1e-15  # psi on the continuous branch
            zi = z_next
        np.testing.assert_array_equal(np.asarray(z_end)[:, i], zi)


#: Gaits of the atlas's equal family that end at different times under the paper's gains
#: (sign change, attitude limit or divergence between about 0.3 and 5.6 s).
EARLY = [
    (-0.15, -1.6, -0.15, 1.5),
    (-0.15, -1.5, -0.15, 1.4),
    (-0.15, 0.1, -0.15, 0.3),
    (-0.15, -0.6, -0.15, 0.5),
    (-0.15, -0.3, -0.15, 0.3),
    (-0.15, -0.5, -0.15, 0.4),
    (0.075, 0.0, 0.075, 0.3),
    (-0.15, -0.3, -0.15, 0.2),
]
SERIES = ("t", "x", "attitude", "z", "varpi", "u", "det_delta", "cond_delta", "reference")


def assert_same_flight(a, b, idx=slice(None)):
    """Two results of one flight agree bit for bit (``a``'s series taken at ``idx``)."""
    for name in SERIES:
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name)[idx], err_msg=name)
    np.testing.assert_array_equal(b.max_abs_attitude, a.max_abs_attitude)
    np.testing.assert_array_equal(b.min_abs_varpi, a.min_abs_varpi)
    assert b.verdict == a.verdict and b.sign_change == a.sign_change
    if isinstance(idx, slice):
        assert b.to_dict() == a.to_dict()


def test_recorded_series_of_a_batch_are_the_full_series_decimated(sim):
    """Flights that end in different chunks (so the batch shrinks to non-contiguous survivors),
    on and off the recording grid: every k-th sample of the full record plus each flight's last."""
    cfg = SimulationConfig(duration=6.0, chunk=1.0)
    gaits = [GAIT_1, *EARLY, GAIT_2]
    full = sim.run_batch(gaits, config=cfg)
    ends = [r.t[-1] for r in full]
    assert len(set(ends)) >= 8 and min(ends) < 1.0 and ends[0] == 6.0  # events in many chunks
    for every in (2, 7, 100, cfg.n_steps + 1):
        thin = sim.run_batch(gaits, config=cfg, record_every=every)
        for a, b in zip(full, thin, strict=True):
            n = len(a.t)
            idx = np.unique(np.r_[np.arange(0, n, every), n - 1])
            assert_same_flight(a, b, idx)
            # The JSON reads the last sample and the verdict, and det/cond over the samples kept.
            da, db = a.to_dict(), b.to_dict()
            assert db.pop("max_cond_delta") == a.cond_delta[idx].max()
            assert db.pop("min_abs_det_delta") == np.abs(a.det_delta[idx]).min()
            assert db == {k: v for k, v in da.items() if k not in ("max_cond_delta", "min_abs_det_delta")}


@pytest.mark.skipif(
    not (shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")), reason="no C compiler"
)
def test_survivors_of_a_compiled_batch_take_the_vectorised_chunk_with_the_same_bits(monkeypatch):
    """Once a batch of 16 or more has loaded the vectorised C, its survivors (down to one
    flight) fly on it too (monitor in C); against CasADi's scalar C and the NumPy monitor,
    bit for bit."""
    from tiltcas.codegen.backend import VECTOR_MIN_BATCH, VECTORIZE_ENV
    from tiltcas.flight.simulator import VECTOR_SMALL_BATCH

    cfg = SimulationConfig(duration=6.0, chunk=1.0)
    gaits = [*EARLY, *EARLY, GAIT_1, GAIT_1, (0.0, 0.0, 0.0, 0.0), GAIT_1]  # 20, shrinking
    monkeypatch.setenv(VECTORIZE_ENV, "auto")
    fast = Simulator(backend="compiled")
    got = fast.run_batch(gaits, config=cfg, threads=1)
    small = {k: f for k, f in fast._chunks.items() if k[1] < VECTOR_MIN_BATCH}
    assert any(VECTOR_SMALL_BATCH <= k[1] for k in small)
    assert all(hasattr(f, "judged") == (k[1] >= VECTOR_SMALL_BATCH) for k, f in small.items())
    assert len({id(f) for f in fast._chunks.values() if hasattr(f, "judged")}) == len(
        {(k[0], k[2]) for k, f in fast._chunks.items() if hasattr(f, "judged")}
    )  # one loaded chunk per length and thread count, whatever the batch
    monkeypatch.setenv(VECTORIZE_ENV, "off")
    ref = Simulator(backend="compiled").run_batch(gaits, config=cfg, threads=1)
    assert sum(r.t[-1] == 6.0 for r in ref) >= VECTOR_SMALL_BATCH and len({r.t[-1] for r in ref}) >= 8
    for a, b in zip(ref, got, strict=True):
        assert_same_flight(a, b)


@pytest.mark.skipif(
    not (shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")), reason="no C compiler"
)
def test_chunks_judged_in_c_grow_while_no_flight_ends_with_the_same_bits(monkeypatch):
    """Chunks judged in C double from the configured length on, events or not (a lane whose
    flight ended takes the next one); the flights (late events included) match fixed chunks
    in CasADi's scalar C with the NumPy monitor, bit for bit, series and verdicts."""
    from tiltcas.codegen.backend import VECTORIZE_ENV

    cfg = SimulationConfig(duration=12.0, chunk=1.0)
    late = [(0.075, 0.0, 0.075, 0.3), (-0.15, -0.3, -0.15, 0.2), (0.075, 0.4, 0.075, 0.6)]
    gaits = [GAIT_1] * 9 + late + [GAIT_1] * 6
    monkeypatch.setenv(VECTORIZE_ENV, "on")
    fast = Simulator(backend="compiled")
    got = fast.run_batch(gaits, config=cfg, threads=1, record_every=3)
    lengths = sorted({k[0] for k in fast._chunks})
    assert lengths[0] == 100 and max(lengths) >= 400  # grew from the configured 100 steps
    ends = sorted({float(r.t[-1]) for r in got})
    assert len(ends) == 4 and 4.0 < ends[0] < ends[2] < 12.0 == ends[3]  # events after growth
    monkeypatch.setenv(VECTORIZE_ENV, "off")
    slow = Simulator(backend="compiled")
    ref = slow.run_batch(gaits, config=cfg, threads=1, record_every=3)
    assert {k[0] for k in slow._chunks} == {100, 1}  # fixed chunks, and one step for the last sample
    for a, b in zip(ref, got, strict=True):
        assert_same_flight(a, b)


def test_block_copier_gives_independent_deep_copies_of_the_same_blocks():
    from tiltcas.flight.results import block_copier, copy_blocks

    blocks = ({"a": [1.5, -0.0, None], "b": (True, "x", {"c": 8.048e-06})}, {"d": [], "e": 3})
    new = block_copier(blocks)
    one, two = new(), new()
    assert one == blocks == copy_blocks(blocks) and one is not blocks
    assert type(one) is tuple and type(one[0]["b"]) is tuple and type(one[0]["a"]) is list
    assert np.signbit(one[0]["a"][1]) and list(one[0]) == ["a", "b"]
    one[0]["a"].append(1)
    one[0]["b"][2]["c"] = 0
    assert two == blocks and new() == blocks  # each call a copy of its own
    odd = {"k": np.float64(0.5)}  # a NumPy scalar: not marshallable, copied by copy_blocks
    c = block_copier(odd)()
    assert c == odd and c is not odd and type(c["k"]) is np.float64


@pytest.mark.parametrize("backend", ["sx", "compiled"])
def test_verdicts_are_the_results_summaries_without_the_series(backend):
    """``Simulator.verdicts``: per flight, the verdict, summaries and bound times of the
    ``run_batch`` result of the same flight (early ends, survivors, a plant with motor
    limits), in order."""
    if backend == "compiled" and not (shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")):
        pytest.skip("no C compiler")
    from tiltcas.flight.results import FlightSummary
    from tiltcas.flight.vehicles import ActuatorLimits, PlantOptions, VehicleSpec

    cfg = SimulationConfig(duration=6.0, chunk=1.0)
    gaits = [*EARLY, GAIT_1, GAIT_2, (0.0, 0.0, 0.0, 0.0)]
    limited = VehicleSpec(plant=PlantOptions("rigid", limits=ActuatorLimits((250.0, 1000.0), 2.0e3)))
    causes = set()
    for sim, gains in ((Simulator(backend=backend), Gains()), (Simulator(limited, backend=backend), HURWITZ)):
        full = sim.run_batch(gaits, gains, config=cfg)
        short = sim.verdicts(gaits, gains, config=cfg)
        assert all(isinstance(s, FlightSummary) for s in short) and len(short) == len(gaits)
        causes |= {r.verdict.cause for r in full}
        for r, s in zip(full, short, strict=True):
            assert s.gait == r.gait and s.verdict == r.verdict and s.sign_change == r.sign_change
            np.testing.assert_array_equal(s.max_abs_attitude, r.max_abs_attitude)
            np.testing.assert_array_equal(s.min_abs_varpi, r.min_abs_varpi)
            assert s.bound_time == r.vehicle_info["plant"]["bound_time"]
    assert len(causes) >= 3 and sim.verdicts([], gains, config=cfg) == []  # early ends and others
    assert any(max(v) > 0 for f in short for v in f.bound_time.values())  # a bound was met
