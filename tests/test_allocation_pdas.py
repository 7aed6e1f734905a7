"""The PDAS solver of the cbf-qp box QP (tiltcas.allocation.pdas) against the exact enumeration."""

import numpy as np
import pytest

from tiltcas.allocation.cbf_qp import CbfLimits, box_qp_function, cbf_bounds, cbf_qp_function, qp_matrices
from tiltcas.allocation.export import random_instances
from tiltcas.allocation.pdas import (
    PDAS_TOL,
    box_qp_pdas_fallback_function,
    box_qp_pdas_function,
)
from tiltcas.allocation.tiered import box_qp_tiered_function

#: Bounds of the random instances: many active bounds (up to all four) and infeasible ones.
LIMITS = CbfLimits(varpi_min=100.0, varpi_max=500.0, u_max=300.0, gamma=10.0)


def _qp_problems(n: int, seed: int):
    """The stage-2 box QPs of random instances (U_fl outside a non-empty box), with U_fl."""
    d = random_instances(n, seed)
    out = []
    for i in range(n):
        h, g = qp_matrices(d["delta"][i], d["rhs"][i], LIMITS)
        lo, hi = cbf_bounds(d["varpi"][i], LIMITS)
        u = d["u_fl"][i]
        if np.all(lo <= hi) and not (np.all(lo <= u) and np.all(u <= hi)):
            out.append((h, g, lo, hi, u))
    return out


def _kkt_violation(x, h, g, lo, hi):
    """Independent KKT check of the box QP: (scaled) box excess and wrong-signed gradient."""
    scale = 1.0 + np.maximum(np.abs(lo), np.abs(hi))
    grad = (h @ x + g) / (1.0 + np.abs(h) @ scale + np.abs(g))
    box = np.maximum(lo - x, x - hi) / scale
    at_lo, at_hi = np.abs(x - lo) <= 1e-9 * scale, np.abs(x - hi) <= 1e-9 * scale
    dual = np.where(at_lo, np.maximum(-grad, 0.0), np.where(at_hi, np.maximum(grad, 0.0), np.abs(grad)))
    return max(float(box.max()), float(dual.max()))


def test_accepted_pdas_results_are_the_optimum():
    """Accepted PDAS results pass an independent KKT check and equal the enumeration's to round-off."""
    probs = _qp_problems(400, 31)
    assert len(probs) >= 200
    pdas, enum = box_qp_pdas_function(), box_qp_function()
    accepted = 0
    for h, g, lo, hi, u in probs:
        x, v = (np.asarray(a).ravel() for a in pdas(h, g, lo, hi, u))
        if not v[0] <= PDAS_TOL:
            continue
        accepted += 1
        assert _kkt_violation(x, h, g, lo, hi) <= 1e-12
        ref = np.asarray(enum(h, g, lo, hi)[0]).ravel()
        scale = 1.0 + np.maximum(np.abs(lo), np.abs(hi))
        assert np.all(np.abs(x - ref) <= 1e-12 * scale), (x, ref)
    # Three solves settle most of these (2.2 active bounds on average); the rest fall back.
    assert accepted >= 0.8 * len(probs), (accepted, len(probs))


def test_the_fallback_is_the_tiered_enumeration_bit_for_bit():
    """One PDAS solve leaves many instances unsettled: those return the enumeration's own x."""
    probs = _qp_problems(200, 32)
    fb, tiered = box_qp_pdas_fallback_function(1), box_qp_tiered_function()
    pdas = box_qp_pdas_function(1)
    n_fallback = 0
    for h, g, lo, hi, u in probs:
        x, used = fb(h, g, lo, hi, u)
        x = np.asarray(x).ravel()
        if float(used):
            n_fallback += 1
            np.testing.assert_array_equal(x, np.asarray(tiered(h, g, lo, hi)[0]).ravel())
        else:
            np.testing.assert_array_equal(x, np.asarray(pdas(h, g, lo, hi, u)[0]).ravel())
    assert 0.2 * len(probs) <= n_fallback < len(probs), n_fallback


def test_more_solves_only_settle_more_instances():
    """Each extra PDAS solve is a Newton step: an instance settled at k solves stays settled."""
    probs = _qp_problems(150, 33)
    settled = []
    for k in (1, 2, 3, 5):
        f = box_qp_pdas_function(k)
        settled.append({i for i, p in enumerate(probs) if float(f(*p)[1]) <= PDAS_TOL})
    for a, b in zip(settled[:-1], settled[1:], strict=True):
        assert a <= b
    assert len(settled[0]) < len(settled[-1])


def test_allocation_with_pdas_is_the_enumeration():
    """The whole two-stage allocation: same status and active sets, commands to 1e-12 of the box scale."""
    d = random_instances(300, 34)
    flat, fast = cbf_qp_function("enum"), cbf_qp_function("pdas")
    lim = LIMITS.vector()
    counts = np.zeros(4, dtype=int)
    for i in range(300):
        args = (d["u_fl"][i], d["delta"][i], d["rhs"][i], d["varpi"][i], lim)
        (ua, fa), (ub, fb) = flat(*args), fast(*args)
        np.testing.assert_array_equal(np.asarray(fa), np.asarray(fb))
        counts[int(np.asarray(fa)[12, 0])] += 1
        ua, ub = np.asarray(ua).ravel(), np.asarray(ub).ravel()
        lo, hi = cbf_bounds(d["varpi"][i], LIMITS)
        scale = 1.0 + np.maximum(np.abs(lo), np.abs(hi))
        assert np.array_equal(np.isnan(ua), np.isnan(ub))
        assert np.all(np.abs(np.nan_to_num(ua - ub)) <= 1e-12 * scale), (i, ua, ub)
    assert counts[0] >= 20 and counts[1] >= 100 and counts[2] >= 20, counts


@pytest.mark.parametrize("case", ["nan_guess", "singular"])
def test_breakdowns_fall_back(case):
    """A NaN guess (singular Delta) starts all free; a singular H breaks PDAS down to the enumeration."""
    h, g, lo, hi, u = _qp_problems(20, 35)[0]
    fb = box_qp_pdas_fallback_function()
    if case == "nan_guess":
        x, used = fb(h, g, lo, hi, np.full(4, np.nan))
        ref = np.asarray(box_qp_function()(h, g, lo, hi)[0]).ravel()
        scale = 1.0 + np.maximum(np.abs(lo), np.abs(hi))
        assert np.all(np.abs(np.asarray(x).ravel() - ref) <= 1e-12 * scale)
    else:
        h = np.zeros((4, 4))  # H_FF singular for every free set but the empty one
        assert np.isnan(float(box_qp_pdas_function()(h, g, lo, hi, np.zeros(4))[1]))
        x, used = fb(h, g, lo, hi, np.zeros(4))
        assert float(used) == 1.0
        np.testing.assert_array_equal(
            np.asarray(x).ravel(), np.asarray(box_qp_tiered_function()(h, g, lo, hi)[0]).ravel()
        )


@pytest.mark.parametrize("bad", [0, -1, 2.5, "3"])
def test_bad_solve_count_is_refused(bad):
    from tiltcas.errors import ParameterError

    with pytest.raises(ParameterError) as exc:
        box_qp_pdas_function(bad)
    assert exc.value.field == "solves"
