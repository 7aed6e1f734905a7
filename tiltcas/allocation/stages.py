"""The two stages of the ``cbf-qp`` allocation as symbolic pieces shared by every solver.

The box of the constraints on U (:func:`cbf_bounds_function`), stage 2's data from the
allocation's inputs (:func:`qp_front`: H, g and the box) and the command and flags from
stage 2's result with the solver-independent KKT check (:func:`qp_back`). Used by
:func:`tiltcas.allocation.cbf_qp.cbf_qp_function` (enumeration, tiered, conic plugins) and by
:mod:`tiltcas.allocation.pdas`; re-exported by :mod:`tiltcas.allocation.cbf_qp`.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

from tiltcas.model.params import REQUIRED_SIGNS

__all__ = ["N_LIMITS", "KKT_TOL", "cbf_bounds_function"]

#: Length of :meth:`tiltcas.allocation.cbf_qp.CbfLimits.vector`.
N_LIMITS = 9


@lru_cache(maxsize=1)
def cbf_bounds_function() -> ca.Function:
    """The box of the ``cbf-qp`` constraints on U as an SX Function.

    Returns
    -------
    casadi.Function
        ``cbf_bounds(varpi[4], limits[9]) -> (lo[4], hi[4], kind_lo[4], kind_hi[4])``:
        lo <= U <= hi; ``kind`` says which constraint gives each bound, 0 for the CBF
        (h' + gamma h >= 0) and 1 for |U_i| <= U_max. The box is empty (lo > hi) exactly
        when the QP is infeasible.
    """
    varpi, lim = ca.SX.sym("varpi", 4), ca.SX.sym("limits", N_LIMITS)
    vmin, vmax, umax, gamma = lim[0], lim[1], lim[2], lim[3]
    s = ca.DM(REQUIRED_SIGNS)
    w = s * varpi  # s_i varpi_i > 0 on the required side
    # Bounds on q_i = s_i U_i: h_lo' = q_i, h_hi' = -q_i.
    q_lo_cbf, q_hi_cbf = -gamma * (w - vmin), gamma * (vmax - w)
    q_lo, q_hi = ca.fmax(q_lo_cbf, -umax), ca.fmin(q_hi_cbf, umax)
    k_lo, k_hi = q_lo_cbf < -umax, q_hi_cbf > umax  # 1 where U_max is the tighter
    pos = s > 0
    lo = ca.if_else(pos, q_lo, -q_hi)
    hi = ca.if_else(pos, q_hi, -q_lo)
    kind_lo = ca.if_else(pos, k_lo, k_hi)
    kind_hi = ca.if_else(pos, k_hi, k_lo)
    return ca.Function(
        "cbf_bounds",
        [varpi, lim],
        [lo, hi, kind_lo, kind_hi],
        ["varpi", "limits"],
        ["lo", "hi", "kind_lo", "kind_hi"],
    )


#: KKT violation (scaled) above which the stage-2 result counts as a solver failure.
KKT_TOL = 1e-8


def qp_front(u_fl, delta, rhs, varpi, lim):
    """Stage 2's data from the allocation's inputs (SX or MX): box, H, g, and what decides the status.

    Returns ``(h, g, lo_s, hi_s, mid, lo, hi, kind_lo, kind_hi, infeasible, inside)``:
    ``lo_s``, ``hi_s`` is the box handed to the solver (an empty box is replaced by a
    feasible one; the infeasibility is reported through the status).
    """
    lo, hi, kind_lo, kind_hi = cbf_bounds_function()(varpi, lim)
    wd = ca.diag(lim[5:9]) @ delta
    h = 2.0 * (ca.mtimes(delta.T, wd) + lim[4] * ca.DM.eye(4))
    g = -2.0 * ca.mtimes(wd.T, rhs)
    infeasible = ca.mmax(lo - hi) > 0
    mid = (lo + hi) / 2
    lo_s, hi_s = ca.if_else(infeasible, ca.fmin(lo, mid), lo), ca.if_else(infeasible, ca.fmax(hi, mid), hi)
    # Elementwise comparisons: a NaN U_fl (singular Delta) is not inside the box.
    inside = ca.sum1(u_fl >= lo) + ca.sum1(u_fl <= hi) == 8
    return h, g, lo_s, hi_s, mid, lo, hi, kind_lo, kind_hi, infeasible, inside


def qp_back(u_fl, u_qp, h, g, lo, hi, kind_lo, kind_hi, infeasible, inside):
    """The command and the 13 flags from stage 2's result ``u_qp`` (SX or MX), with the KKT check.

    The check is independent of the solver: inside the box, and the gradient's sign
    right at each bound and ~0 where free (scaled as in :func:`box_qp_function`).
    """
    xscale = 1.0 + ca.fmax(ca.fabs(lo), ca.fabs(hi))
    gscale = 1.0 + ca.mtimes(ca.fabs(h), xscale) + ca.fabs(g)
    grad = (ca.mtimes(h, u_qp) + g) / gscale
    at_lo = ca.fabs(u_qp - lo) <= 1e-7 * xscale
    at_hi = ca.fabs(u_qp - hi) <= 1e-7 * xscale
    outside = ca.fmax((lo - u_qp) / xscale, (u_qp - hi) / xscale)
    dual = ca.if_else(at_lo, -grad, ca.if_else(at_hi, grad, ca.fabs(grad)))
    violation = ca.fmax(ca.mmax(outside), ca.mmax(dual))
    failed = ca.logic_not(violation <= KKT_TOL)  # NaN fails too
    exact = ca.logic_and(ca.logic_not(infeasible), inside)
    status = ca.if_else(exact, 0, ca.if_else(infeasible, 2, ca.if_else(failed, 3, 1)))
    nan = ca.DM.nan(4)
    u = ca.if_else(exact, u_fl, ca.if_else(status == 1, u_qp, nan))
    act_lo = ca.logic_and(status == 1, at_lo)
    act_hi = ca.logic_and(status == 1, ca.logic_and(at_hi, ca.logic_not(at_lo)))
    kind = ca.if_else(act_lo, kind_lo, ca.if_else(act_hi, kind_hi, 0))
    return u, ca.vertcat(act_lo, act_hi, kind, status)
