"""The exact active-set enumeration of the ``cbf-qp`` allocation's box QP (SX).

The stage-2 QP of :mod:`tiltcas.allocation.cbf_qp` has four variables and box constraints, so
its one KKT point is among 3^4 = 81 candidate active sets. :func:`box_qp_level` builds
the candidates with a given number of free variables; :func:`box_qp_function` chains
the five levels branch-free (the flights' SX step, the vectorisable and exported form);
:mod:`tiltcas.allocation.tiered` chains them with early exits for generated C, the
fallback of the PDAS solver (:mod:`tiltcas.allocation.pdas`).
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

__all__ = ["box_qp_function", "box_qp_level"]


def box_scales(h, g, lo, hi):
    """Reciprocal scales of the KKT check: of x (1 + the box size) and of the gradient."""
    inv_x = 1.0 / (1.0 + ca.fmax(ca.fabs(lo), ca.fabs(hi)))
    inv_g = 1.0 / (1.0 + ca.mtimes(ca.fabs(h), 1.0 / inv_x) + ca.fabs(g))
    return inv_x, inv_g


def box_qp_level(h, g, lo, hi, n_free: int, best_x, best_v, scales=None):
    """The candidates of :func:`box_qp_function` with ``n_free`` free variables, merged into the best.

    Parameters
    ----------
    h, g, lo, hi : casadi.SX
        The box QP (4 x 4, 4, 4, 4).
    n_free : int
        0..4: the active sets with this many free variables (C(4, n) free sets, each with
        2^(4 - n) bound choices).
    best_x, best_v : casadi.SX
        The best candidate so far and its violation (NaN and inf to start).
    scales : tuple, optional
        ``(inv_x, inv_g)`` of :func:`box_scales` (computed here by default).

    Returns
    -------
    best_x, best_v : casadi.SX
        The candidate of smallest KKT violation among ``best`` and these (the first one
        on ties; a NaN violation is never better).
    """
    import itertools

    inv_x, inv_g = box_scales(h, g, lo, hi) if scales is None else scales
    for free in itertools.combinations(range(4), n_free):
        fixed = [i for i in range(4) if i not in free]
        choices = list(itertools.product((0, 1), repeat=len(fixed)))  # 0: at lo, 1: at hi
        xb = [
            ca.vertcat(*[lo[i] if c == 0 else hi[i] for i, c in zip(fixed, ch, strict=True)])
            for ch in choices
        ]
        if free:
            hff = h[list(free), list(free)]
            rhs = ca.horzcat(
                *[-g[list(free)] - (ca.mtimes(h[list(free), fixed], b) if fixed else 0) for b in xb]
            )
            sol = ca.solve(hff, rhs)
        for k, ch in enumerate(choices):
            parts = {}
            for j, i in enumerate(free):
                parts[i] = sol[j, k]
            for j, i in enumerate(fixed):
                parts[i] = xb[k][j]
            x = ca.vertcat(*[parts[i] for i in range(4)])
            terms = []
            for i in free:  # the free gradient is 0 by construction: check the box
                terms += [(lo[i] - x[i]) * inv_x[i], (x[i] - hi[i]) * inv_x[i]]
            for i, c in zip(fixed, ch, strict=True):  # and the multipliers' signs
                grad_i = ca.dot(h[i, :].T, x) + g[i]
                terms.append((-grad_i if c == 0 else grad_i) * inv_g[i])
            v = ca.fmax(ca.mmax(ca.vertcat(*terms)), 0)
            better = v < best_v  # NaN (singular H_FF) is never better
            best_x = ca.if_else(better, x, best_x)
            best_v = ca.if_else(better, v, best_v)
    return best_x, best_v


@lru_cache(maxsize=1)
def box_qp_function() -> ca.Function:
    """An exact solver of the 4-variable box QP min 1/2 x^T H x + g^T x, lo <= x <= hi (SX).

    Every strictly convex box QP has one KKT point, and with four variables there are only
    3^4 = 81 candidate active sets (each variable free, at its lower or at its upper
    bound). For each subset F of free variables one linear solve with H_FF gives the
    candidates of all 2^(4 - |F|) bound choices at once; the candidate that violates the
    KKT conditions least (free entries inside the box, the gradient >= 0 at a lower and
    <= 0 at an upper bound, scaled) is returned with its violation. Branch-free: the same
    arithmetic for every input, so it maps, generates C and vectorises like the law.

    Why not a library: CasADi's code-generating active-set solver ``qrqp`` returns
    "success" with bound-violating points on about 2 % of the random instances of the
    tests (cond(H) ~ 1e3), and the ``daqp`` plugin's generated C needs DAQP's headers.

    Returns
    -------
    casadi.Function
        ``box_qp(H[4x4], g[4], lo[4], hi[4]) -> (x[4], violation)``; ``violation`` is
        0 at the exact optimum (round-off aside) and NaN when H_FF is singular everywhere.
    """
    h, g = ca.SX.sym("H", 4, 4), ca.SX.sym("g", 4)
    lo, hi = ca.SX.sym("lo", 4), ca.SX.sym("hi", 4)
    # Reciprocal scales, computed once: the 81 candidates then multiply instead of divide.
    scales = box_scales(h, g, lo, hi)
    best_x, best_v = ca.SX.nan(4), ca.SX(ca.inf)
    for n_free in range(4, -1, -1):
        best_x, best_v = box_qp_level(h, g, lo, hi, n_free, best_x, best_v, scales)
    return ca.Function("box_qp", [h, g, lo, hi], [best_x, best_v], ["H", "g", "lo", "hi"], ["x", "violation"])
