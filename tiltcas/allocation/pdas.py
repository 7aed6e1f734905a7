"""A primal-dual active-set (PDAS) solver of the ``cbf-qp`` box QP, with an exact fallback.

The stage-2 QP of :mod:`tiltcas.allocation.cbf_qp` is min 1/2 x^T H x + g^T x subject to
lo <= x <= hi in four variables (H symmetric positive definite). The enumeration of
:mod:`tiltcas.allocation.enumeration` solves all 81 active sets; this module finds the one
that holds with a few Newton steps instead, and keeps the enumeration as the fallback:

1. **Warm start from the exact FL.** Stage 2 runs only when U_fl = Delta^-1 (v - Ma)
   left the box, and U_fl is the unconstrained minimiser of the eps = 0 problem, so the
   bounds it violates are the first guess of the active set: x_i at lo_i where
   U_fl,i < lo_i, at hi_i where U_fl,i > hi_i, free elsewhere (a NaN U_fl: all free).
2. **PDAS steps** (Hintermueller, Ito and Kunisch, SIAM J. Optim. 13 (2002), the
   semismooth Newton method of box QPs). Each step solves the equality-constrained QP of
   the current active set, one 4 x 4 LDL^T of H with the fixed rows and columns replaced
   by the identity (so the fixed entries come out exactly at their bounds), and then
   updates the set from t_i = x_i - (H x + g)_i / H_ii: at lo where t_i < lo_i, at hi
   where t_i > hi_i, free otherwise. A set that the update leaves unchanged is the KKT
   point: free entries inside the box, gradient >= 0 at a lower and <= 0 at an upper
   bound. :data:`PDAS_SOLVES` steps are taken, branch-free (SX).
3. **Check and fallback.** The result's KKT violation is computed exactly as the
   enumeration scores its candidates (:func:`tiltcas.allocation.enumeration.box_qp_level`). If
   it is not <= :data:`PDAS_TOL` (PDAS may cycle when H is far from an M-matrix, or need
   more steps), the tiered enumeration of :mod:`tiltcas.allocation.tiered` solves the QP
   instead: an MX ``if_else`` that short-circuits, a branch in the generated C, so the
   enumeration costs nothing where PDAS succeeded.

Same result: a strictly convex QP has one KKT point, and an accepted PDAS result is it
(the same active set as the enumeration's, the same linear system solved another way;
they agree to round-off, tested). Every fallback returns the enumeration's own result.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

from tiltcas.allocation.enumeration import box_scales
from tiltcas.allocation.stages import N_LIMITS, qp_back, qp_front
from tiltcas.errors import ParameterError

__all__ = ["PDAS_SOLVES", "PDAS_TOL", "box_qp_pdas_function", "box_qp_pdas_fallback_function"]

#: Active-set solves of one PDAS run: three settle 92 % of the tests' random QPs (2.2 active
#: bounds on average; five settle all), and 2, 3, 4 or 6 gave the same flight times within noise.
PDAS_SOLVES = 3
#: Scaled KKT violation at which the PDAS result is accepted (as the tiered early exit).
PDAS_TOL = 1e-12


def _masked_solve(h, g, lo, hi, at_lo, at_hi):
    """Solve the QP of one active set: x_i = lo_i / hi_i where fixed, H_FF x_F = -g_F - H_FB x_B.

    One LDL^T of H with the fixed rows and columns replaced by the identity (unrolled:
    4 x 4, scalar SX expressions). ``at_lo``, ``at_hi`` are 0/1 SX scalars, never both 1.
    """
    n = 4
    fixed = [at_lo[i] + at_hi[i] for i in range(n)]
    free = [1 - fixed[i] for i in range(n)]
    xb = [ca.if_else(at_lo[i], lo[i], ca.if_else(at_hi[i], hi[i], 0)) for i in range(n)]
    m = [[None] * n for _ in range(n)]
    for i in range(n):
        m[i][i] = ca.if_else(fixed[i], 1, h[i, i])
        for j in range(i):
            m[i][j] = m[j][i] = free[i] * free[j] * h[i, j]
    r = [
        ca.if_else(fixed[i], xb[i], -g[i] - sum(h[i, j] * xb[j] for j in range(n) if j != i))
        for i in range(n)
    ]
    # LDL^T: a[i][k] = L_ik d_k, computed once and reused.
    d, lower, a = [None] * n, [[None] * n for _ in range(n)], [[None] * n for _ in range(n)]
    inv = [None] * n  # 1 / d_j: one division per pivot, multiplications after
    for j in range(n):
        d[j] = m[j][j] - sum(lower[j][k] * a[j][k] for k in range(j))
        inv[j] = 1.0 / d[j]
        for i in range(j + 1, n):
            a[i][j] = m[i][j] - sum(lower[i][k] * a[j][k] for k in range(j))
            lower[i][j] = a[i][j] * inv[j]
    y = [None] * n
    for i in range(n):
        y[i] = r[i] - sum(lower[i][k] * y[k] for k in range(i))
    x = [None] * n
    for i in range(n - 1, -1, -1):
        x[i] = y[i] * inv[i] - sum(lower[k][i] * x[k] for k in range(i + 1, n))
    return ca.vertcat(*x)


def _update(h, g, lo, hi, x, inv_diag):
    """The PDAS set update from t = x - (H x + g) / diag(H): (at_lo, at_hi) as 0/1 lists."""
    grad = ca.mtimes(h, x) + g
    t = [x[i] - grad[i] * inv_diag[i] for i in range(4)]
    return [t[i] < lo[i] for i in range(4)], [t[i] > hi[i] for i in range(4)]


def _violation(h, g, lo, hi, x, at_lo, at_hi):
    """The enumeration's KKT score of x for its active set, NaN if any term is NaN."""
    inv_x, inv_g = box_scales(h, g, lo, hi)
    grad = ca.mtimes(h, x) + g
    terms = []
    for i in range(4):
        fixed = at_lo[i] + at_hi[i]
        box = ca.if_else((lo[i] - x[i]) > (x[i] - hi[i]), lo[i] - x[i], x[i] - hi[i]) * inv_x[i]
        sign = ca.if_else(at_lo[i], -grad[i], grad[i]) * inv_g[i]
        terms.append(ca.if_else(fixed, sign, box))
    worst = ca.SX(0)
    for term in terms:  # comparisons, not fmax: a NaN term makes the score NaN below
        worst = ca.if_else(term > worst, term, worst)
    ok = sum(term <= worst for term in terms) == 4  # false as soon as one term is NaN
    return ca.if_else(ok, worst, ca.SX.nan())


@lru_cache(maxsize=4)
def box_qp_pdas_function(solves: int = PDAS_SOLVES) -> ca.Function:
    """PDAS on the 4-variable box QP, warm-started from a guess, branch-free (SX).

    Parameters
    ----------
    solves : int
        Active-set solves (>= 1): the first on the guess's set, each further one on the
        set updated from the previous solution.

    Returns
    -------
    casadi.Function
        ``box_qp_pdas(H[4x4], g[4], lo[4], hi[4], x0[4]) -> (x[4], violation)``: the
        last solve and its scaled KKT violation (the enumeration's score; 0 at the
        optimum, round-off aside; NaN when a solve broke down, e.g. H_FF singular).
        Requires lo <= hi.
    """
    if not isinstance(solves, int) or solves < 1:
        raise ParameterError("solves", solves, "an integer >= 1")
    h, g = ca.SX.sym("H", 4, 4), ca.SX.sym("g", 4)
    lo, hi, x0 = ca.SX.sym("lo", 4), ca.SX.sym("hi", 4), ca.SX.sym("x0", 4)
    at_lo = [x0[i] < lo[i] for i in range(4)]  # NaN guess: both false, all free
    at_hi = [x0[i] > hi[i] for i in range(4)]
    x, inv_diag = None, [1.0 / h[i, i] for i in range(4)]
    for k in range(solves):
        if k:
            at_lo, at_hi = _update(h, g, lo, hi, x, inv_diag)
        x = _masked_solve(h, g, lo, hi, at_lo, at_hi)
    v = _violation(h, g, lo, hi, x, at_lo, at_hi)
    return ca.Function(
        "box_qp_pdas",
        [h, g, lo, hi, x0],
        [x, v],
        ["H", "g", "lo", "hi", "x0"],
        ["x", "violation"],
        {"cse": True},
    )


@lru_cache(maxsize=4)
def box_qp_pdas_fallback_function(solves: int = PDAS_SOLVES, tol: float = PDAS_TOL) -> ca.Function:
    """PDAS, and the tiered enumeration only where PDAS's result fails its KKT check (MX).

    Parameters
    ----------
    solves : int
        PDAS solves (:func:`box_qp_pdas_function`).
    tol : float
        Accept the PDAS result when its violation is <= ``tol``; otherwise (NaN too) the
        enumeration's result is returned.

    Returns
    -------
    casadi.Function
        ``box_qp_pdas_fallback(H, g, lo, hi, x0) -> (x[4], fallback)``; ``fallback`` is 1
        where the enumeration gave x.
    """
    from tiltcas.allocation.tiered import box_qp_tiered_function

    names = ["H", "g", "lo", "hi", "x0"]
    shapes = [(4, 4), (4, 1), (4, 1), (4, 1), (4, 1)]
    mx = [ca.MX.sym(n, *s) for n, s in zip(names, shapes, strict=True)]
    x_p, v_p = box_qp_pdas_function(solves)(*mx)
    accept = v_p <= tol  # NaN: not accepted
    # Function.if_else hands its arguments to the chosen case only: the PDAS result is
    # passed in, not recomputed (ca.if_else(..., True) would lift x_p's expression into
    # the case and evaluate PDAS twice).
    h, g, lo, hi, xp = (ca.MX.sym(n, *s) for n, s in zip(names, shapes, strict=True))
    keep = ca.Function("box_qp_pdas_keep", [h, g, lo, hi, xp], [xp])
    enum = ca.Function("box_qp_pdas_enum", [h, g, lo, hi, xp], [box_qp_tiered_function()(h, g, lo, hi)[0]])
    x = ca.Function.if_else("box_qp_pdas_switch", keep, enum)(accept, *mx[0:4], x_p)
    return ca.Function(
        "box_qp_pdas_fallback",
        mx,
        [x, ca.logic_not(accept)],
        names,
        ["x", "fallback"],
    )


@lru_cache(maxsize=4)
def cbf_qp_pdas_function(solves: int = PDAS_SOLVES) -> ca.Function:
    """The two-stage ``cbf-qp`` allocation with the PDAS solver: ``cbf_qp_function("pdas")``.

    Three SX Functions (CSE'd) joined by short-circuiting switches (MX): the front
    (bounds, H, g; :func:`tiltcas.allocation.stages._qp_front`), stage 2 only when U_fl left a
    non-empty box (:func:`box_qp_pdas_fallback_function`), and the back (the KKT check,
    the status and the flags; :func:`tiltcas.allocation.stages._qp_back`). The signature and
    the meaning of every output are those of :func:`tiltcas.allocation.cbf_qp.cbf_qp_function`;
    ``solves`` is that of :func:`box_qp_pdas_function`.
    """
    names = ["u_fl", "delta", "rhs", "varpi", "limits"]
    shapes = [(4, 1), (4, 4), (4, 1), (4, 1), (N_LIMITS, 1)]
    sx = [ca.SX.sym(n, *s) for n, s in zip(names, shapes, strict=True)]
    h, g, lo_s, hi_s, _, lo, hi, kind_lo, kind_hi, infeasible, inside = qp_front(*sx)
    skip = ca.logic_or(infeasible, inside)
    front = ca.Function(
        "cbf_qp_front",
        sx,
        [h, g, lo_s, hi_s, skip, lo, hi, kind_lo, kind_hi, infeasible, inside],
        {"cse": True},
    )
    u_s, h_s, g_s = ca.SX.sym("u_fl", 4), ca.SX.sym("H", 4, 4), ca.SX.sym("g", 4)
    b = [ca.SX.sym(n, 4) for n in ("lo", "hi", "kind_lo", "kind_hi")]
    flags_in = [ca.SX.sym("infeasible"), ca.SX.sym("inside")]
    u_qp = ca.SX.sym("u_qp", 4)
    back = ca.Function(
        "cbf_qp_back",
        [u_s, u_qp, h_s, g_s, *b, *flags_in],
        list(qp_back(u_s, u_qp, h_s, g_s, *b, *flags_in)),
        {"cse": True},
    )
    mx = [ca.MX.sym(n, *s) for n, s in zip(names, shapes, strict=True)]
    h, g, lo_s, hi_s, skip, lo, hi, kind_lo, kind_hi, infeasible, inside = front(*mx)
    qp_in = [ca.MX.sym(n, *s) for n, s in (("H", (4, 4)), ("g", (4, 1)), ("lo", (4, 1)), ("hi", (4, 1)))]
    qp_in.append(ca.MX.sym("x0", 4))
    solve = ca.Function("cbf_qp_stage2", qp_in, [box_qp_pdas_fallback_function(solves)(*qp_in)[0]])
    none = ca.Function("cbf_qp_skip", qp_in, [qp_in[2]])  # U_fl inside or an empty box: no QP
    x = ca.Function.if_else("cbf_qp_stage2_switch", none, solve)(skip, h, g, lo_s, hi_s, mx[0])
    u, flags = back(mx[0], x, h, g, lo, hi, kind_lo, kind_hi, infeasible, inside)
    return ca.Function("cbf_qp_allocation", mx, [u, flags], names, ["u", "flags"])
