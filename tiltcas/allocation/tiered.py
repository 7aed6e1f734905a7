"""The box-QP enumeration of the ``cbf-qp`` allocation, level by level with an early exit.

:func:`tiltcas.allocation.cbf_qp.box_qp_function` evaluates all 81 active sets of the
4-variable box QP, branch-free (one SX graph: it maps, vectorises and runs in the SX
virtual machine). In generated C most of that work is wasted: the flights' QPs have one
or two active bounds, so the optimum is among the first candidates. This module orders
the same candidates by the number of free variables (4, 3, 2, 1, 0: 1, 8, 24, 32 and 16
candidates, :func:`tiltcas.allocation.cbf_qp.box_qp_level`) and stops after the first level
whose best candidate satisfies the KKT conditions to :data:`EARLY_EXIT` (scaled, as in
the enumeration). The levels are SX Functions; the chain is an MX Function whose
``if_else`` short-circuits (a ``switch`` in the generated C), so a level that is not
needed is not evaluated.

Same result: every level merges its candidates into the best so far with the rule of
the enumeration (smallest violation, first on ties), and when no level exits early the
chain has seen all 81 candidates, so it returns what the enumeration returns, bit for
bit. An early exit returns a candidate with violation <= :data:`EARLY_EXIT`: the
optimum of a strictly convex QP is its only KKT point, so that candidate is the
enumeration's own unless two candidates describe the same point (a bound active with a
zero multiplier), where the two agree to round-off. ``tests/test_allocation_tiered.py``
checks both on random instances.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

from tiltcas.allocation.enumeration import box_qp_level, box_scales

__all__ = ["EARLY_EXIT", "box_qp_tiered_function"]

#: Scaled KKT violation at which a level's best candidate is taken as the optimum.
EARLY_EXIT = 1e-12


@lru_cache(maxsize=2)
def box_qp_tiered_function(tol: float = EARLY_EXIT) -> ca.Function:
    """The enumeration of :func:`tiltcas.allocation.cbf_qp.box_qp_function` with early exits (MX).

    Parameters
    ----------
    tol : float
        Exit after the first level whose best violation is <= ``tol``.

    Returns
    -------
    casadi.Function
        ``box_qp_tiered(H[4x4], g[4], lo[4], hi[4]) -> (x[4], violation)``, the signature
        of ``box_qp``.
    """
    hs, gs = ca.SX.sym("H", 4, 4), ca.SX.sym("g", 4)
    los, his = ca.SX.sym("lo", 4), ca.SX.sym("hi", 4)
    inv_x, inv_g = ca.SX.sym("inv_x", 4), ca.SX.sym("inv_g", 4)
    bx, bv = ca.SX.sym("best_x", 4), ca.SX.sym("best_v")
    scales = ca.Function("box_qp_scales", [hs, gs, los, his], list(box_scales(hs, gs, los, his)))
    levels = []
    for n_free in range(4, -1, -1):
        x_out, v_out = box_qp_level(hs, gs, los, his, n_free, bx, bv, (inv_x, inv_g))
        levels.append(  # cse: each repeated subexpression once (the same operations, the same values)
            ca.Function(
                f"box_qp_free{n_free}",
                [hs, gs, los, his, inv_x, inv_g, bx, bv],
                [x_out, v_out],
                {"cse": True},
            )
        )
    # The chain from the last level back: tail_k runs level k, then either stops or
    # hands its best candidate to tail_{k+1}. Function.if_else passes the arguments to
    # the chosen Function only, so nothing before the switch is evaluated twice.
    names = ["H", "g", "lo", "hi", "inv_x", "inv_g", "best_x", "best_v"]
    args = [hs, gs, los, his, inv_x, inv_g, bx, bv]
    done = ca.Function("box_qp_done", args, [ca.vertcat(bx, bv)], names, ["out"])
    tail = None
    for k in range(len(levels) - 1, -1, -1):
        m = [ca.MX.sym(n, *a.shape) for n, a in zip(names, args, strict=True)]
        x_k, v_k = levels[k](*m)
        if tail is None:
            out = ca.vertcat(x_k, v_k)
        else:
            switch = ca.Function.if_else(f"box_qp_exit{k}", done, tail)
            out = switch(v_k <= tol, *m[0:6], x_k, v_k)
        tail = ca.Function(f"box_qp_from{k}", m, [out], names, ["out"])
    h, g = ca.MX.sym("H", 4, 4), ca.MX.sym("g", 4)
    lo, hi = ca.MX.sym("lo", 4), ca.MX.sym("hi", 4)
    sx, sg = scales(h, g, lo, hi)
    out = tail(h, g, lo, hi, sx, sg, ca.MX.nan(4), ca.MX(ca.inf))
    return ca.Function(
        "box_qp_tiered", [h, g, lo, hi], [out[0:4], out[4]], ["H", "g", "lo", "hi"], ["x", "violation"]
    )
