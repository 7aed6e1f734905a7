"""The level-by-level enumeration (tiltcas.allocation.tiered) against the branch-free one."""

import numpy as np
import pytest

from tiltcas.allocation.cbf_qp import CbfLimits, box_qp_function, cbf_bounds, cbf_qp_function, qp_matrices
from tiltcas.allocation.export import random_instances
from tiltcas.allocation.tiered import box_qp_tiered_function

#: Bounds of the random instances: many active bounds (up to all four) and infeasible ones.
LIMITS = CbfLimits(varpi_min=100.0, varpi_max=500.0, u_max=300.0, gamma=10.0)


def _box_problems(n: int, seed: int):
    d = random_instances(n, seed)
    out = []
    for i in range(n):
        h, g = qp_matrices(d["delta"][i], d["rhs"][i], LIMITS)
        lo, hi = cbf_bounds(d["varpi"][i], LIMITS)
        if np.all(lo <= hi):
            out.append((h, g, lo, hi))
    return out, d


def test_without_early_exit_it_is_the_enumeration_bit_for_bit():
    """tol < 0 never exits early: every level runs, so the result is box_qp's exactly."""
    probs, _ = _box_problems(150, 21)
    flat, tiered = box_qp_function(), box_qp_tiered_function(-1.0)
    for h, g, lo, hi in probs:
        a, b = flat(h, g, lo, hi), tiered(h, g, lo, hi)
        assert np.array_equal(np.asarray(a[0]), np.asarray(b[0]))
        assert float(a[1]) == float(b[1])


def test_early_exit_gives_the_same_allocation():
    """Default early exit: the cbf-qp allocation's command and flags as with the enumeration."""
    _, d = _box_problems(300, 22)
    flat, tiered = cbf_qp_function("enum"), cbf_qp_function("tiered")
    lim = LIMITS.vector()
    same_bits = 0
    for i in range(300):
        args = (d["u_fl"][i], d["delta"][i], d["rhs"][i], d["varpi"][i], lim)
        (ua, fa), (ub, fb) = flat(*args), tiered(*args)
        ua, ub = np.asarray(ua).ravel(), np.asarray(ub).ravel()
        np.testing.assert_array_equal(np.asarray(fa), np.asarray(fb))  # status and active sets
        lo, hi = cbf_bounds(d["varpi"][i], LIMITS)
        scale = 1.0 + np.maximum(np.abs(lo), np.abs(hi))
        if np.all(np.isnan(ua)):
            assert np.all(np.isnan(ub))
            continue
        assert np.all(np.abs(ua - ub) <= 1e-12 * scale), (i, ua, ub)
        same_bits += np.array_equal(ua, ub)
    assert same_bits > 0


@pytest.mark.parametrize("solver", ["enum", "tiered"])
def test_the_compiled_flight_step_agrees_with_the_sx_step(solver):
    """The MX step of the compiled backend (default PDAS, or tiered) against the SX step where the QP acts."""
    from tiltcas.allocation.flight import CbfSimulator
    from tiltcas.flight.simulator import Simulator, closed_loop_state, paper_initial_state
    from tiltcas.model.params import GAIT_2, Gains

    sx = CbfSimulator(Simulator())
    mx = CbfSimulator(Simulator(backend="compiled"), solver)  # builds the MX step; compiles nothing here
    assert not mx.step.is_a("SXFunction") and sx.step.is_a("SXFunction")
    assert mx.allocation is cbf_qp_function("pdas" if solver == "enum" else solver)
    lim = CbfLimits(varpi_min=290.0, varpi_max=305.0, u_max=400.0, gamma=20.0)  # the QP acts at once
    z = np.r_[0.0, closed_loop_state(paper_initial_state()[None, :])[0]]
    args = (np.asarray(GAIT_2), Gains().as_vector(), np.zeros(4), lim.vector(), 0.01)
    qp_steps = 0
    for _ in range(30):
        za, sa = (np.asarray(a).ravel() for a in sx.step(z, *args))
        zb, sb = (np.asarray(a).ravel() for a in mx.step(z, *args))
        np.testing.assert_allclose(zb, za, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(sb, sa, rtol=1e-12, atol=1e-12)
        qp_steps += int(sa[-2] == 1)  # status of the first RK4 stage: the QP gave the command
        z = za
    assert qp_steps > 0


def test_the_fast_step_is_the_filtered_step_where_no_bound_is_active():
    """Compiled backend: the step tried with U = U_fl is the filtered step bit for bit when inside."""
    from tiltcas.allocation.flight import CbfSimulator
    from tiltcas.flight.simulator import Simulator, closed_loop_state, paper_initial_state
    from tiltcas.model.params import GAIT_1, Gains

    mx = CbfSimulator(Simulator(backend="compiled"))
    full, fast = mx._build_rk4_step(), mx._build_fast_step()  # the filtered step alone, the first try
    z = np.r_[0.0, closed_loop_state(paper_initial_state()[None, :])[0]]
    wide = (np.asarray(GAIT_1), Gains().as_vector(), np.zeros(4), CbfLimits().vector(), 0.01)
    for _ in range(5):
        a, b = mx.step(z, *wide), full(z, *wide)
        assert float(fast(z, *wide)[2]) == 1.0  # the first try was kept
        for p, q in zip(a, b, strict=True):
            np.testing.assert_array_equal(np.asarray(p), np.asarray(q))
        z = np.asarray(a[0]).ravel()


def test_batched_statistics_are_the_per_flight_ones():
    """_Stats.add_many (one call per chunk) against _Stats.add per flight, with NaNs and partial chunks."""
    from tiltcas.allocation.flight import N_FLAGS, _Stats
    from tiltcas.flight.samples import N_SAMPLE

    rng = np.random.default_rng(3)
    b, k = 6, 40
    part = rng.normal(0.0, 400.0, (b, N_SAMPLE + N_FLAGS, k))
    part[:, N_SAMPLE : N_SAMPLE + 12, :] = rng.random((b, 12, k)) < 0.3  # active bounds and kinds
    part[:, N_SAMPLE + 12, :] = rng.integers(0, 2, (b, k))  # status exact / solved
    part[1, 20, 5] = np.nan
    part[2, 18:22, :] = np.nan  # a flight whose speeds are all NaN
    keep = np.array([40, 0, 17, 40, 3, 25])
    flights = np.array([4, 0, 2, 5, 1, 3])
    lim = CbfLimits(varpi_min=100.0, varpi_max=500.0, u_max=300.0)
    one, many = _Stats(7, lim), _Stats(7, lim)
    for j, i in enumerate(flights):
        one.add(int(i), part[j, :, : keep[j]].T)
    many.add_many(flights, part, keep)
    for name in ("steps", "qp_steps", "active", "vio_w", "vio_u"):
        np.testing.assert_array_equal(getattr(many, name), getattr(one, name), err_msg=name)
    assert one.vio_w.max() > 0 and one.active.sum() > 0 and one.qp_steps.sum() > 0
