"""Condensed real-time iteration of the NMPC: states eliminated in generated C, a dense hot-started QP.

The optimal-control problem is the one of :mod:`tiltcas.overactuated.nmpc` (same model,
cost, bounds, horizon and RK4 discretisation), and the QP of one Gauss-Newton step is the
one of :mod:`tiltcas.overactuated.nmpc_hpipm`. Here the state steps are eliminated
(condensing): with ``dx_0 = x(t) - x_0`` and the linearised dynamics
``dx_{k+1} = A_k dx_k + B_k du_k + d_k`` (``d_k`` the shooting defect),
every state step is affine in the input steps ``du = [du_0 ... du_{N-1}]``::

    dx_k = G_k du + c_k,    G_{k+1} = [A_k B_k] [G_k; E_k],   c_{k+1} = A_k c_k + d_k

(``E_k`` picks ``du_k``). The Gauss-Newton cost ``1/2 ||r + J_r d||^2`` becomes
``1/2 ||r_c + J_c du||^2`` with ``J_c`` the stage residual Jacobians times ``[G_k; E_k]``,
so the condensed QP is::

    min   1/2 du^T (J_c^T J_c) du + (J_c^T r_c)^T du
    s.t.  lbw_u - u_bar <= du <= ubw_u - u_bar              (input bounds: a box)
          lbw_x - x_bar_k - c_k <= S G_k du <= ubw_x - x_bar_k - c_k   (bounded states, k >= 1)

with ``N n_u = 80`` variables at N = 10 (against 366 in the sparse QP) and ``S`` the
rows of the bounded states (propeller w and tilt angles: 8 per stage). It has the same
solution as the sparse QP (exactly, in exact arithmetic): the elimination is an identity.

Compiled (the default), the QP data is three pieces: the stage Jacobians and residuals
(CasADi's generated C, mapped over the horizon), the condensing recursion in a C kernel
on their non-zeros (:func:`condensing_kernel`; the MX recursion :func:`condensing` is
its reference and the ``compiled=False`` path), and J_c^T J_c, J_c^T r_c in a second C
kernel over the structurally non-zero columns of each row (:func:`hessian_kernel`).
The QP is solved by qpOASES through ``casadi.conic``, whose memory keeps the previous
working set and hot-starts from it (an online active-set method: a step whose active
set did not change costs one factorisation); its BLAS runs on one thread
(:func:`limit_blas_threads`). One real-time step is one evaluation of a CasADi
Function (QP data, qpOASES, expansion of the state steps ``dx = G du + c``, new
iterate and its primal residual) on NumPy arrays bound once to its work buffer
(:class:`~tiltcas.codegen.backend.BoundCall`).

The condensing costs O(N^2) and the dense factorisation O(N^3), against HPIPM's O(N)
(docs/overactuated.md has the measured horizon scaling).
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.overactuated.model import N_U, N_X
from tiltcas.overactuated.nmpc import FEASIBILITY_TOL, Plan
from tiltcas.overactuated.nmpc_hpipm import CONVERGED_STEP, StructuredRTI, residual_function, split_stages
from tiltcas.overactuated.simulate import Command

__all__ = [
    "CondensedRTI",
    "QPOASES_OPTIONS",
    "condensed_qp_function",
    "unconstrained_or_qp",
    "condensing",
    "condensing_function",
    "parameter_size",
    "stage_reference_size",
    "hessian_function",
    "hessian_kernel",
    "row_ranges",
    "limit_blas_threads",
    "residual_stage_functions",
]

#: qpOASES settings (``casadi.conic(..., "qpoases", opts)``): quiet, the ``MPC``
#: preset of qpOASES (its options for fast online solves), a working-set-recalculation
#: budget large enough for the cold first solve, and no exception on failure (the
#: status is read from the stats).
QPOASES_OPTIONS: dict = {
    "printLevel": "none",
    "CPUtime": -1.0,
    "nWSR": 2000,
    "error_on_fail": False,
}


def _loaded_casadi_openblas() -> list[ctypes.CDLL]:
    """The copies of CasADi's OpenBLAS (``libcasadi-tp-openblas*``) already loaded in this process.

    A CasADi wheel carries the library under several names as separate files (no
    symbolic links in wheels): ``.so``, ``.so.0``, ``.so.0.3``. The plugins load the one
    their ``DT_NEEDED`` names; opening another file would load a second, unused copy.
    ``RTLD_NOLOAD`` returns a handle only for a file that is already loaded, and loads
    nothing.
    """
    mode = getattr(os, "RTLD_NOLOAD", 0)
    if not mode:
        return []
    found = []
    for path in sorted(Path(ca.__file__).parent.glob("libcasadi-tp-openblas*")):
        try:
            lib = ctypes.CDLL(str(path), mode=mode | getattr(os, "RTLD_LOCAL", 0))
        except OSError:
            continue
        if hasattr(lib, "openblas_set_num_threads") and hasattr(lib, "openblas_get_num_threads"):
            found.append(lib)
    return found


def limit_blas_threads(threads: int = 1) -> int | None:
    """Set the number of threads of CasADi's OpenBLAS (process-wide); return the previous one.

    qpOASES calls ``dgemm``, ``dpotrf`` and ``dtrtrs`` of the OpenBLAS that CasADi ships,
    which starts one thread per core. On an 80 x 80 QP the threads cost more than they
    save: the calling thread spins waiting for the others, and on a loaded machine for
    a core (measured on 2 cores at load 2.8, N = 10, with ``OPENBLAS_NUM_THREADS`` unset
    and set to 1: 3.06 ms wall per condensed step against 0.94 ms of the calling
    thread's CPU time, and 0.70 ms wall and CPU). The setting is process-wide: every
    CasADi plugin calling that OpenBLAS is affected (NumPy's own BLAS is not). Only the
    copies already loaded are set (call it after the plugin is loaded, e.g. after
    ``casadi.conic(..., "qpoases", ...)``).

    Parameters
    ----------
    threads : int
        Threads from now on (>= 1).

    Returns
    -------
    int or None
        The previous number of threads (the largest over the loaded copies); None if
        no copy of CasADi's OpenBLAS is loaded.
    """
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise ParameterError("threads", threads, "an integer >= 1")
    libs = _loaded_casadi_openblas()
    if not libs:
        return None
    previous = max(int(lib.openblas_get_num_threads()) for lib in libs)
    for lib in libs:
        lib.openblas_set_num_threads(int(threads))
    return previous


def residual_stage_functions(nmpc) -> tuple[ca.Function, ca.Function]:
    """Stage residuals and their Jacobians, and the dynamics Jacobian and defect.

    Returns
    -------
    stage : casadi.Function
        ``(x, u, x_next) -> (jr, r, j, d)``: the residual Jacobian d r / d [x; u]
        (28 x 34), the residual, the dynamics Jacobian [A B] (26 x 34) and the defect
        Phi(x, u) - x_next.
    terminal : casadi.Function
        ``x -> (jr, r)``: the terminal residual (factor ``terminal_factor`` included) and
        its Jacobian.
    """
    phi = nmpc._scaled_dynamics()
    x, u, xn = ca.SX.sym("x", N_X), ca.SX.sym("u", N_U), ca.SX.sym("x_next", N_X)
    z = ca.vertcat(x, u)
    n_ref = stage_reference_size(nmpc)
    ref = ca.SX.sym("ref", n_ref)
    extra, names = ([ref], ["ref"]) if n_ref else ([], [])
    r = nmpc._stage_residual(x, u, ref) if n_ref else nmpc._residual(x, u)
    d = phi(x, u) - xn
    tag = "_ref" if n_ref else ""  # distinct C symbols for the tracking formulation
    stage = ca.Function(
        "nmpc_cond_stage" + tag,
        [x, u, xn, *extra],
        [ca.jacobian(r, z), r, ca.jacobian(d, z), d],
        ["x", "u", "x_next", *names],
        ["jr", "r", "j", "d"],
        {"cse": True},
    )
    rn = np.sqrt(nmpc.config.terminal_factor) * (
        nmpc._stage_residual(x, None, ref) if n_ref else nmpc._residual(x, None)
    )
    terminal = ca.Function(
        "nmpc_cond_terminal" + tag,
        [x, *extra],
        [ca.jacobian(rn, x), rn],
        ["x", *names],
        ["jr", "r"],
        {"cse": True},
    )
    return stage, terminal


def stage_reference_size(nmpc) -> int:
    """Reference values per stage of ``nmpc`` (its ``n_stage_reference``; 0: regulation).

    A formulation with a time-varying reference (the tracking NMPC) has
    ``n_stage_reference > 0`` and ``_stage_residual(x, u, ref)``; every Function of this
    module then takes ``p = [x0; ref_0 ... ref_N]`` where the regulation takes ``x0``.
    """
    return int(getattr(nmpc, "n_stage_reference", 0))


def parameter_size(nmpc) -> int:
    """Size of the second input ``p`` of the condensed Functions: N_X, plus the references."""
    return N_X + stage_reference_size(nmpc) * (nmpc.config.horizon + 1)


def _stage_calls(nmpc, stage_map, terminal, xs, us, p):
    """The mapped stage outputs and the terminal ones at ``w``'s stages and ``p``'s references."""
    n, n_ref = nmpc.config.horizon, stage_reference_size(nmpc)
    if not n_ref:
        return stage_map(xs[:, :n], us, xs[:, 1:]), terminal(xs[:, n])
    refs = ca.reshape(p[N_X:], n_ref, n + 1)
    return stage_map(xs[:, :n], us, xs[:, 1:], refs[:, :n]), terminal(xs[:, n], refs[:, n])


def _bounded_states(lbw: np.ndarray, ubw: np.ndarray) -> np.ndarray:
    """Indices (within one state) of the states with a finite bound at stage 1."""
    lo, hi = lbw[N_X + N_U : 2 * N_X + N_U], ubw[N_X + N_U : 2 * N_X + N_U]
    return np.flatnonzero(np.isfinite(lo) | np.isfinite(hi))


def condensing_function(nmpc, lbw: np.ndarray, ubw: np.ndarray) -> ca.Function:
    """The condensed Gauss-Newton least-squares problem at a linearisation point (module docstring).

    See :func:`condensing` (this is its Function alone).
    """
    return condensing(nmpc, lbw, ubw)[0]


def row_ranges(sparsity: ca.Sparsity) -> tuple[np.ndarray, np.ndarray]:
    """First and one-past-last structurally non-zero column of each row (0, 0 for an empty row)."""
    rows, cols = np.asarray(sparsity.get_triplet()[0]), np.asarray(sparsity.get_triplet()[1])
    lo, hi = np.zeros(sparsity.size1(), int), np.zeros(sparsity.size1(), int)
    if rows.size:
        first = np.full(sparsity.size1(), np.iinfo(int).max)
        np.minimum.at(first, rows, cols)
        last = np.full(sparsity.size1(), -1)
        np.maximum.at(last, rows, cols)
        full = last >= 0
        lo[full], hi[full] = first[full], last[full] + 1
    return lo, hi


def condensing(nmpc, lbw: np.ndarray, ubw: np.ndarray) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """The condensed Gauss-Newton least-squares problem, and where its Jacobian's rows are non-zero.

    Parameters
    ----------
    nmpc : NMPC
        The formulation (horizon, dynamics, residuals).
    lbw, ubw : ndarray
        Bounds on w = [x_0 u_0 ... x_N] (those of x_0 are not used: dx_0 is fixed).

    Returns
    -------
    casadi.Function
        ``nmpc_cond_parts(w, x0) -> (jt, rc, a, lba, uba, lbx, ubx, gx, cx)``: the
        condensed residual Jacobian transposed, J_c^T (dense, N n_u x rows), the condensed
        residual r_c, the bounded-state rows S G_k, their bounds, the input-step bounds,
        and the state steps' map ``[dx_1; ...; dx_N] = gx du + cx``. The QP's Hessian
        and gradient are ``J_c^T J_c`` and ``J_c^T r_c`` (:func:`hessian_function`).
    lo, hi : ndarray of int
        Per row of J_c, the first and one-past-last column that can be non-zero: the
        structural sparsity CasADi derives for J_c (stage k's state residuals depend on
        du_0 ... du_{k-1}, its input residuals on du_k alone), which
        :func:`hessian_kernel` skips.
    """
    n = nmpc.config.horizon
    nu = n * N_U
    nb = N_X + N_U
    stage, terminal = residual_stage_functions(nmpc)
    w, p = ca.MX.sym("w", nmpc.n_w), ca.MX.sym("x0", parameter_size(nmpc))
    x0 = p[:N_X]
    xs, us, _ = split_stages(w, n)
    (jrs, rs, js, ds), (jrn, rn) = _stage_calls(nmpc, stage.map(n), terminal, xs, us, p)
    sel = _bounded_states(lbw, ubw)
    g_k = ca.MX(N_X, nu)  # d dx_k / d du (zero at k = 0)
    c_k = x0 - w[:N_X]  # dx_0 (fixed)
    jc, rc, gx, cx, a_rows, lo, hi = [], [], [], [], [], [], []
    for k in range(n):
        e_k = ca.DM(ca.Sparsity.triplet(N_U, nu, list(range(N_U)), list(range(k * N_U, (k + 1) * N_U))), 1.0)
        z_k = ca.vertcat(g_k, e_k)
        jr_k = jrs[:, k * nb : (k + 1) * nb]
        jc.append(jr_k @ z_k)
        rc.append(rs[:, k] + jr_k[:, :N_X] @ c_k)
        j_k = js[:, k * nb : (k + 1) * nb]
        g_k = j_k @ z_k
        c_k = j_k[:, :N_X] @ c_k + ds[:, k]
        gx.append(g_k)
        cx.append(c_k)
        off = (k + 1) * nb
        xbar = w[off + sel]
        a_rows.append(g_k[sel.tolist(), :])
        lo.append(ca.DM(lbw[off + sel]) - xbar - c_k[sel.tolist()])
        hi.append(ca.DM(ubw[off + sel]) - xbar - c_k[sel.tolist()])
    jc.append(jrn @ g_k)
    rc.append(rn + jrn @ c_k)
    jc_all = ca.vertcat(*jc)
    lo_cols, hi_cols = row_ranges(jc_all.sparsity())
    jt = ca.densify(jc_all.T)
    u_idx = (np.arange(n)[:, None] * nb + N_X + np.arange(N_U)[None, :]).ravel()
    ubar = w[u_idx.tolist()]
    parts = ca.Function(
        "nmpc_cond_parts",
        [w, p],
        [
            jt,
            ca.vertcat(*rc),
            ca.vertcat(*a_rows),
            ca.vertcat(*lo),
            ca.vertcat(*hi),
            ca.DM(lbw[u_idx]) - ubar,
            ca.DM(ubw[u_idx]) - ubar,
            ca.vertcat(*gx),
            ca.vertcat(*cx),
        ],
        ["w", "x0"],
        ["jt", "rc", "a", "lba", "uba", "lbx", "ubx", "gx", "cx"],
    )
    return parts, lo_cols, hi_cols


def hessian_function(n_cols: int, n_rows: int) -> ca.Function:
    """``(jt, rc) -> (J_c^T J_c, J_c^T r_c)`` with CasADi's matrix products (the reference).

    ``jt`` is J_c^T (``n_cols`` x ``n_rows``, dense), ``rc`` the residual (``n_rows``).
    """
    jt, rc = ca.MX.sym("jt", n_cols, n_rows), ca.MX.sym("rc", n_rows)
    return ca.Function(
        "nmpc_cond_hess", [jt, rc], [ca.mtimes(jt, jt.T), ca.mtimes(jt, rc)], ["jt", "rc"], ["h", "g"]
    )


#: C of :func:`hessian_kernel` (``{nc}``, ``{nr}``, ``{nb}`` and the block tables filled
#: in): symmetric rank-k updates H += sum_r j_r j_r^T, g += sum_r j_r r_r, the rows taken
#: in blocks of up to four rows that share their non-zero columns [lo, hi) (one pass over
#: H per block instead of one per row), in a fixed order (the same numbers on every call
#: and every machine: no FMA contraction, ``-ffp-contract=off``). The instruction set is
#: chosen at load time (``target_clones``: AVX2 where the CPU has it, else the baseline);
#: neither changes a rounding.
HESSIAN_KERNEL_C = """
#define casadi_int long long int
#define casadi_real double
#define NC {nc}
#define NR {nr}
#define NB {nb}
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__) \\
    && !defined(TILTCAS_NO_CLONES)
#define TILTCAS_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define TILTCAS_CLONES
#endif
static const int b_row[NB] = {{{b_row}}};
static const int b_cnt[NB] = {{{b_cnt}}};
static const int b_lo[NB] = {{{b_lo}}};
static const int b_hi[NB] = {{{b_hi}}};
static const casadi_int sp_jt[3] = {{NC, NR, 1}}, sp_rc[3] = {{NR, 1, 1}};
static const casadi_int sp_h[3] = {{NC, NC, 1}}, sp_g[3] = {{NC, 1, 1}};
casadi_int nmpc_cond_hess_n_in(void) {{ return 2; }}
casadi_int nmpc_cond_hess_n_out(void) {{ return 2; }}
const casadi_int* nmpc_cond_hess_sparsity_in(casadi_int i) {{ return i == 0 ? sp_jt : sp_rc; }}
const casadi_int* nmpc_cond_hess_sparsity_out(casadi_int i) {{ return i == 0 ? sp_h : sp_g; }}
TILTCAS_CLONES
int nmpc_cond_hess(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  const casadi_real* jt = arg[0];
  const casadi_real* rc = arg[1];
  casadi_real* restrict h = res[0];
  casadi_real* restrict g = res[1];
  int i, j, b;
  for (i = 0; i < NC * NC; ++i) h[i] = 0.0;
  for (i = 0; i < NC; ++i) g[i] = 0.0;
  for (b = 0; b < NB; ++b) {{
    const int r = b_row[b], lo = b_lo[b], hi = b_hi[b];
    const casadi_real* restrict x0 = jt + (casadi_int)NC * r;
    if (b_cnt[b] == 4) {{
      const casadi_real* restrict x1 = x0 + NC;
      const casadi_real* restrict x2 = x1 + NC;
      const casadi_real* restrict x3 = x2 + NC;
      const casadi_real r0 = rc[r], r1 = rc[r + 1], r2 = rc[r + 2], r3 = rc[r + 3];
      for (j = lo; j < hi; ++j) {{
        const casadi_real a0 = x0[j], a1 = x1[j], a2 = x2[j], a3 = x3[j];
        casadi_real* restrict hj = h + (casadi_int)NC * j;
        for (i = j; i < hi; ++i) hj[i] += ((a0 * x0[i] + a1 * x1[i]) + a2 * x2[i]) + a3 * x3[i];
        g[j] += ((a0 * r0 + a1 * r1) + a2 * r2) + a3 * r3;
      }}
    }} else {{
      int k;
      for (k = 0; k < b_cnt[b]; ++k) {{
        const casadi_real* restrict x = x0 + (casadi_int)NC * k;
        const casadi_real rr = rc[r + k];
        for (j = lo; j < hi; ++j) {{
          const casadi_real a = x[j];
          casadi_real* restrict hj = h + (casadi_int)NC * j;
          for (i = j; i < hi; ++i) hj[i] += a * x[i];
          g[j] += a * rr;
        }}
      }}
    }}
  }}
  for (j = 0; j < NC; ++j)
    for (i = 0; i < j; ++i) h[i + (casadi_int)NC * j] = h[j + (casadi_int)NC * i];
  return 0;
}}
"""

#: Flags of :func:`hessian_kernel`'s library: the builder's defaults and no FMA
#: contraction (the same roundings in the AVX2 clone and the baseline).
HESSIAN_KERNEL_FLAGS: tuple[str, ...] = ("-O3", "-fPIC", "-shared", "-ffp-contract=off")


def _row_blocks(lo: np.ndarray, hi: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Blocks ``(first row, rows, lo, hi)`` of at most 4 consecutive non-empty rows with equal ranges."""
    blocks, r, n = [], 0, len(lo)
    while r < n:
        if hi[r] <= lo[r]:
            r += 1
            continue
        k = 1
        while k < 4 and r + k < n and lo[r + k] == lo[r] and hi[r + k] == hi[r]:
            k += 1
        blocks.append((r, k, int(lo[r]), int(hi[r])))
        r += k
    return blocks


def hessian_kernel(n_cols: int, lo: np.ndarray, hi: np.ndarray) -> ca.Function:
    """:func:`hessian_function` as a small C kernel over each row's non-zero columns.

    Parameters
    ----------
    n_cols : int
        Columns of J_c (the QP's variables, N n_u).
    lo, hi : ndarray of int
        Per row of J_c, the first and one-past-last column that can be non-zero
        (:func:`condensing`). Entries outside are taken as zero.

    Returns
    -------
    casadi.Function
        ``nmpc_cond_hess(jt, rc) -> (h, g)``, loaded with :func:`casadi.external`.

    Notes
    -----
    CasADi's generated matrix product walks sparse index arrays: at N = 10 the product
    J_c^T J_c took 1.1 ms of the 1.3 ms of the QP data (at a load of 7). The kernel runs
    the multiply-adds in plain loops, skips the columns that are structurally zero, and
    takes four rows per pass over H (compiled with :data:`HESSIAN_KERNEL_FLAGS`, cached
    by :mod:`tiltcas.codegen`).
    """
    lo, hi = np.asarray(lo, int), np.asarray(hi, int)
    if lo.shape != hi.shape or lo.ndim != 1:
        raise ParameterError("lo, hi", (lo.shape, hi.shape), "two 1-D arrays of the same length")
    bad = np.flatnonzero((lo < 0) | (hi > n_cols) | (lo > hi))
    if bad.size:
        i = int(bad[0])
        raise ParameterError(
            f"(lo, hi)[{i}]", (int(lo[i]), int(hi[i])), f"a column range 0 <= lo <= hi <= {n_cols}"
        )
    blocks = _row_blocks(lo, hi) or [(0, 0, 0, 0)]

    def table(i: int) -> str:
        return ", ".join(str(b[i]) for b in blocks)

    src = HESSIAN_KERNEL_C.format(
        nc=n_cols, nr=lo.size, nb=len(blocks), b_row=table(0), b_cnt=table(1), b_lo=table(2), b_hi=table(3)
    )
    art = _build_kernel(src, f"tiltcas_nmpc_cond_hess_n{n_cols}")
    return ca.external("nmpc_cond_hess", str(art.library))


def _build_kernel(src: str, name: str):
    """Build a kernel with :data:`HESSIAN_KERNEL_FLAGS`; without ``target_clones`` if that fails.

    ``target_clones`` needs gcc and a C library with ifuncs (glibc): on another (musl, an
    old gcc) the kernel is built for the baseline instruction set alone, which rounds the
    same (no FMA contraction either way).
    """
    from tiltcas.codegen.builder import CompileError, CompilerOptions, build_source

    try:
        return build_source(src, name, CompilerOptions(flags=HESSIAN_KERNEL_FLAGS))
    except CompileError:
        return build_source(src, name, CompilerOptions(flags=(*HESSIAN_KERNEL_FLAGS, "-DTILTCAS_NO_CLONES")))


#: C of :func:`condensing_kernel` (the tables and sizes filled in). The recursion of the
#: module docstring on the non-zeros of the stage Jacobians (their CasADi sparsity, fixed
#: for the formulation): with G_k kept row-major (row i holds d dx_k,i / d du over the
#: columns 0 .. k n_u that can be non-zero), every product is an axpy over a contiguous
#: row, which the compiler vectorises (AVX2 clone where the CPU has it, chosen at load
#: time; no FMA contraction, so both clones round alike).
CONDENSING_KERNEL_C = """
#define casadi_int long long int
#define casadi_real double
#define N {n}
#define NX {nx}
#define NU {nu}
#define NZ (NX + NU)
#define NC (N * NU)
#define NRS {nrs}
#define NRT {nrt}
#define NR (N * NRS + NRT)
#define NS {ns}
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__) \\
    && !defined(TILTCAS_NO_CLONES)
#define TILTCAS_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define TILTCAS_CLONES
#endif
static const casadi_int sp_jr[] = {{{sp_jr}}};
static const casadi_int sp_r[3] = {{NRS, N, 1}};
static const casadi_int sp_j[] = {{{sp_j}}};
static const casadi_int sp_d[3] = {{NX, N, 1}};
static const casadi_int sp_jrn[] = {{{sp_jrn}}};
static const casadi_int sp_rn[3] = {{NRT, 1, 1}};
static const casadi_int sp_dx0[3] = {{NX, 1, 1}};
static const casadi_int sp_jt[3] = {{NC, NR, 1}};
static const casadi_int sp_rc[3] = {{NR, 1, 1}};
static const casadi_int sp_a[3] = {{N * NS, NC, 1}};
static const casadi_int sp_gx[3] = {{N * NX, NC, 1}};
static const casadi_int sp_cx[3] = {{N * NX, 1, 1}};
static const int sel[NS > 0 ? NS : 1] = {{{sel}}};
static const casadi_int* sp_ins[7] = {{sp_jr, sp_r, sp_j, sp_d, sp_jrn, sp_rn, sp_dx0}};
static const casadi_int* sp_outs[5] = {{sp_jt, sp_rc, sp_a, sp_gx, sp_cx}};
casadi_int nmpc_cond_kernel_n_in(void) {{ return 7; }}
casadi_int nmpc_cond_kernel_n_out(void) {{ return 5; }}
const casadi_int* nmpc_cond_kernel_sparsity_in(casadi_int i) {{ return sp_ins[i]; }}
const casadi_int* nmpc_cond_kernel_sparsity_out(casadi_int i) {{ return sp_outs[i]; }}
int nmpc_cond_kernel_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w) {{
  *sz_arg = 7; *sz_res = 5; *sz_iw = 0; *sz_w = 2 * NX * NC + 2 * NX;
  return 0;
}}

/* J_c rows of one residual block: jc[r, :] = sum_j jr[r, j] z[j, :], z = [G (ncol columns); E_k]. */
static void residual_rows(const casadi_int* sp, casadi_int col0, const casadi_real* v, int nzc,
                          const casadi_real* g, int ncol, int k, const casadi_real* c, const casadi_real* r,
                          casadi_real* jt, casadi_real* rc) {{
  const casadi_int nrow = sp[0];
  const casadi_int* colind = sp + 2;
  const casadi_int* row = colind + sp[1] + 1;
  casadi_int j, p;
  int i;
  for (i = 0; i < nrow; ++i) rc[i] = r[i];
  for (j = 0; j < nzc; ++j) {{
    for (p = colind[col0 + j]; p < colind[col0 + j + 1]; ++p) {{
      const casadi_real a = v[p - colind[col0]];
      casadi_real* restrict out = jt + (casadi_int)NC * row[p];
      if (j < NX) {{
        const casadi_real* restrict gj = g + (casadi_int)NC * j;
        for (i = 0; i < ncol; ++i) out[i] += a * gj[i];
        rc[row[p]] += a * c[j];
      }} else {{
        out[k * NU + (j - NX)] += a;
      }}
    }}
  }}
}}

TILTCAS_CLONES
int nmpc_cond_kernel(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  const casadi_real* jr = arg[0];
  const casadi_real* r = arg[1];
  const casadi_real* jd = arg[2];
  const casadi_real* d = arg[3];
  const casadi_real* jrn = arg[4];
  const casadi_real* rn = arg[5];
  const casadi_real* dx0 = arg[6];
  casadi_real* jt = res[0];
  casadi_real* rc = res[1];
  casadi_real* a = res[2];
  casadi_real* gx = res[3];
  casadi_real* cx = res[4];
  casadi_real* g = w;              /* G_k, row-major NX x NC */
  casadi_real* gn = w + NX * NC;   /* G_{{k+1}} */
  casadi_real* c = w + 2 * NX * NC;
  casadi_real* cn = c + NX;
  const casadi_int* jd_colind = sp_j + 2;
  const casadi_int* jd_row = jd_colind + sp_j[1] + 1;
  casadi_int i, q, p;
  int k, m;
  for (i = 0; i < (casadi_int)NC * NR; ++i) jt[i] = 0.0;
  for (i = 0; i < (casadi_int)N * NS * NC; ++i) a[i] = 0.0;
  for (i = 0; i < (casadi_int)N * NX * NC; ++i) gx[i] = 0.0;
  for (i = 0; i < NX * NC; ++i) g[i] = 0.0;
  for (i = 0; i < NX; ++i) c[i] = dx0[i];
  for (k = 0; k < N; ++k) {{
    const int ncol = k * NU;  /* columns of G_k that can be non-zero */
    casadi_real* tmp;
    residual_rows(sp_jr, (casadi_int)k * NZ, jr + sp_jr[2 + k * NZ], NZ, g, ncol, k, c, r + NRS * k,
                  jt + (casadi_int)NC * NRS * k, rc + NRS * k);
    /* G_{{k+1}} = A_k G_k + B_k E_k,  c_{{k+1}} = A_k c_k + d_k */
    for (i = 0; i < NX * NC; ++i) gn[i] = 0.0;
    for (i = 0; i < NX; ++i) cn[i] = d[NX * k + i];
    for (q = 0; q < NZ; ++q) {{
      const casadi_int col = (casadi_int)k * NZ + q;
      for (p = jd_colind[col]; p < jd_colind[col + 1]; ++p) {{
        const casadi_real v = jd[p];
        const casadi_int row = jd_row[p];
        if (q < NX) {{
          casadi_real* restrict out = gn + (casadi_int)NC * row;
          const casadi_real* restrict gq = g + (casadi_int)NC * q;
          for (m = 0; m < ncol; ++m) out[m] += v * gq[m];
          cn[row] += v * c[q];
        }} else {{
          gn[(casadi_int)NC * row + ncol + (q - NX)] += v;
        }}
      }}
    }}
    tmp = g; g = gn; gn = tmp;
    tmp = c; c = cn; cn = tmp;
    /* outputs of stage k + 1: gx, cx (column-major) and the bounded rows */
    for (i = 0; i < NX; ++i) {{
      const casadi_real* gi = g + (casadi_int)NC * i;
      for (m = 0; m < ncol + NU; ++m) gx[(casadi_int)NX * k + i + (casadi_int)N * NX * m] = gi[m];
      cx[NX * k + i] = c[i];
    }}
    for (i = 0; i < NS; ++i) {{
      const casadi_real* gi = g + (casadi_int)NC * sel[i];
      for (m = 0; m < ncol + NU; ++m) a[(casadi_int)NS * k + i + (casadi_int)N * NS * m] = gi[m];
    }}
  }}
  residual_rows(sp_jrn, 0, jrn, NX, g, NC, N, c, rn, jt + (casadi_int)NC * NRS * N, rc + NRS * N);
  return 0;
}}
"""


def _c_list(values) -> str:
    return ", ".join(str(int(v)) for v in values)


def condensing_kernel(nmpc, lbw: np.ndarray, ubw: np.ndarray) -> ca.Function:
    """The condensing recursion of :func:`condensing` as a C kernel on the stage Jacobians' non-zeros.

    Parameters
    ----------
    nmpc : NMPC
        The formulation (its stage Functions give the sparsity the kernel is built for).
    lbw, ubw : ndarray
        Bounds on w (which states are bounded: the rows of ``a``).

    Returns
    -------
    casadi.Function
        ``nmpc_cond_kernel(jr, r, j, d, jrn, rn, dx0) -> (jt, rc, a, gx, cx)``: the mapped
        stage outputs of :func:`residual_stage_functions` (``jr``, ``r``, ``j``, ``d`` of all
        stages side by side; their sparsity), the terminal ``jr`` and ``r`` and
        dx_0 = x(t) - x_0, to the outputs of the same names of :func:`condensing` (dense).
    """
    n = nmpc.config.horizon
    stage, terminal = residual_stage_functions(nmpc)
    mapped = stage.map(n)
    sp_jr, sp_j = mapped.sparsity_out("jr"), mapped.sparsity_out("j")
    sp_jrn = terminal.sparsity_out("jr")
    sel = _bounded_states(lbw, ubw)
    src = CONDENSING_KERNEL_C.format(
        n=n,
        nx=N_X,
        nu=N_U,
        nrs=sp_jr.size1(),
        nrt=sp_jrn.size1(),
        ns=sel.size,
        sp_jr=_c_list(sp_jr.compress()),
        sp_j=_c_list(sp_j.compress()),
        sp_jrn=_c_list(sp_jrn.compress()),
        sel=_c_list(sel) if sel.size else "0",
    )
    art = _build_kernel(src, f"tiltcas_nmpc_cond_kernel_n{n}")
    return ca.external("nmpc_cond_kernel", str(art.library))


def condensing_with_kernel(
    nmpc, lbw: np.ndarray, ubw: np.ndarray, stage_map: ca.Function, terminal: ca.Function, kernel: ca.Function
) -> ca.Function:
    """:func:`condensing_function` from the (compiled) stage Functions and :func:`condensing_kernel`."""
    n = nmpc.config.horizon
    nb = N_X + N_U
    w, p = ca.MX.sym("w", nmpc.n_w), ca.MX.sym("x0", parameter_size(nmpc))
    xs, us, _ = split_stages(w, n)
    (jrs, rs, js, ds), (jrn, rn) = _stage_calls(nmpc, stage_map, terminal, xs, us, p)
    jt, rc, a, gx, cx = kernel(jrs, rs, js, ds, jrn, rn, p[:N_X] - w[:N_X])
    sel = _bounded_states(lbw, ubw)
    idx = (np.arange(1, n + 1)[:, None] * nb + sel[None, :]).ravel()
    c_sel = cx[(np.arange(n)[:, None] * N_X + sel[None, :]).ravel().tolist()]
    xbar = w[idx.tolist()]
    u_idx = (np.arange(n)[:, None] * nb + N_X + np.arange(N_U)[None, :]).ravel()
    ubar = w[u_idx.tolist()]
    return ca.Function(
        "nmpc_cond_parts",
        [w, p],
        [
            jt,
            rc,
            a,
            ca.DM(lbw[idx]) - xbar - c_sel,
            ca.DM(ubw[idx]) - xbar - c_sel,
            ca.DM(lbw[u_idx]) - ubar,
            ca.DM(ubw[u_idx]) - ubar,
            gx,
            cx,
        ],
        ["w", "x0"],
        ["jt", "rc", "a", "lba", "uba", "lbx", "ubx", "gx", "cx"],
    )


def condensed_qp_function(parts: ca.Function, hess: ca.Function) -> ca.Function:
    """The condensed QP data: ``nmpc_cond_qp_data(w, x0) -> (h, g, a, lba, uba, lbx, ubx, gx, cx)``."""
    w, x0 = ca.MX.sym("w", parts.size1_in(0)), ca.MX.sym("x0", parts.size1_in(1))
    jt, rc, *rest = parts(w, x0)
    h, g = hess(jt, rc)
    return ca.Function(
        "nmpc_cond_qp_data",
        [w, x0],
        [h, g, *rest],
        ["w", "x0"],
        ["h", "g", "a", "lba", "uba", "lbx", "ubx", "gx", "cx"],
    )


def _expansion(n: int) -> np.ndarray:
    """Permutation taking [dx_0; du; dx_1 ... dx_N] to d = [dx_0 du_0 dx_1 ... dx_N]."""
    order = [np.arange(N_X)]
    for k in range(n):
        order.append(N_X + k * N_U + np.arange(N_U))
        order.append(N_X + n * N_U + k * N_X + np.arange(N_X))
    return np.concatenate(order)


def unconstrained_or_qp(data: ca.Function, qp: ca.Function) -> ca.Function:
    """The condensed QP's solution: the unconstrained minimizer when it is feasible, else qpOASES.

    The QP is convex (H = J_c^T J_c, positive definite with the input weights). If the
    minimizer of the cost alone, du = -H^-1 g (CasADi's LDL^T), satisfies every bound and
    row, it is the QP's solution, with all multipliers zero; only otherwise is qpOASES
    called (a ``Switch``: the other branch is not evaluated). In the comparison no bound
    is ever active (docs/overactuated.md), so qpOASES's 0.15 ms per step are replaced by
    the factorisation's 0.02-0.06 ms; the two solutions agree to 1e-15 (measured) and a
    non-finite or infeasible minimizer always goes to qpOASES.

    Returns
    -------
    casadi.Function
        ``(h, g, a, lba, uba, lbx, ubx) -> (x, cost, lam_a, lam_x, qp_used)`` (the conic's
        outputs of the same names; ``qp_used`` 1 where qpOASES solved, 0 where the
        unconstrained minimizer was feasible).
    """
    names = ["h", "g", "a", "lba", "uba", "lbx", "ubx"]
    ins = [ca.MX.sym(k, data.sparsity_out(k)) for k in names]
    h, g, a, lba, uba, lbx, ubx = ins
    du = ca.MX.sym("du", g.sparsity())
    sol = qp(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    via_qp = ca.Function(
        "nmpc_cond_via_qp", [*ins, du], [sol["x"], sol["cost"], sol["lam_a"], sol["lam_x"], ca.DM(1.0)]
    )
    cost = 0.5 * ca.dot(du, ca.mtimes(h, du)) + ca.dot(g, du)
    free = ca.Function(
        "nmpc_cond_free",
        [*ins, du],
        [du, cost, ca.DM.zeros(a.size1()), ca.DM.zeros(g.size1()), ca.DM(0.0)],
    )
    pick = ca.Function.conditional("nmpc_cond_pick", [via_qp], free)
    d_free = -ca.solve(h, g, "ldl")
    margin = ca.mmin(
        ca.vertcat(d_free - lbx, ubx - d_free, ca.mtimes(a, d_free) - lba, uba - ca.mtimes(a, d_free))
    )
    # margin >= 0: feasible (NaN compares false: qpOASES); branch 0 is qpOASES
    out = pick(margin >= 0, *ins, d_free)
    return ca.Function("nmpc_cond_solve", ins, out, names, ["x", "cost", "lam_a", "lam_x", "qp_used"])


def condensed_step_function(
    data: ca.Function, resid: ca.Function, qp: ca.Function, n: int, shortcut: bool = True
) -> ca.Function:
    """One real-time iteration as one CasADi Function: condensed QP data, QP, expansion, residual.

    ``shortcut``: solve the QP by :func:`unconstrained_or_qp` (default), else always by
    qpOASES.

    Returns
    -------
    casadi.Function
        ``nmpc_cond_rti_step(w, x0) -> (w_next, step, res, qp_cost, qp_lam_a, qp_lam_x,
        qp_used)`` (the outputs of :func:`~.nmpc_hpipm.step_function`, and whether
        qpOASES solved this step: 1, or the unconstrained minimizer was feasible: 0).
    """
    w, x0 = ca.MX.sym("w", data.size1_in(0)), ca.MX.sym("x0", data.size1_in(1))
    h, g, a, lba, uba, lbx, ubx, gx, cx = data(w, x0)
    if shortcut:
        du, cost, lam_a, lam_x, used = unconstrained_or_qp(data, qp)(h, g, a, lba, uba, lbx, ubx)
    else:
        sol = qp(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
        du, cost, lam_a, lam_x, used = sol["x"], sol["cost"], sol["lam_a"], sol["lam_x"], ca.DM(1.0)
    dx0 = x0[:N_X] - w[:N_X]
    full = ca.vertcat(dx0, du, ca.mtimes(gx, du) + cx)
    d = full[_expansion(n).tolist()]
    w_next = w + d
    return ca.Function(
        "nmpc_cond_rti_step",
        [w, x0],
        [w_next, ca.mmax(ca.fabs(d)), resid(w_next, x0[:N_X]), cost, lam_a, lam_x, used],
        ["w", "x0"],
        ["w_next", "step", "res", "qp_cost", "qp_lam_a", "qp_lam_x", "qp_used"],
    )


def _shift_index(n: int) -> np.ndarray:
    """Indices of the shifted plan in the previous one: [x_1 u_1 ... x_N] + [u_{N-1}] + [x_N]."""
    nb = N_X + N_U
    n_w = n * nb + N_X
    idx = np.arange(n_w)
    return np.concatenate([idx[nb:], idx[-(N_U + N_X) : -N_X], idx[-N_X:]])


@contextlib.contextmanager
def _quiet_stdout():
    """Send file descriptor 1 to /dev/null (qpOASES prints its banner there on every new memory).

    The C library's stdout buffer is flushed before the descriptor is restored, or the
    banner would reach the real stdout later (``--json`` output must stay JSON); Python's
    ``sys.stdout`` is redirected too (CasADi may route the plugin's printing through it).
    """
    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    libc.fflush(None)
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null, contextlib.redirect_stdout(io.StringIO()):
            os.dup2(null.fileno(), 1)
            yield
    finally:
        libc.fflush(None)
        os.dup2(saved, 1)
        os.close(saved)


class CondensedRTI(StructuredRTI):
    """The NMPC of :class:`~.nmpc.NMPC` by real-time iterations on the condensed QP (qpOASES).

    Parameters
    ----------
    vehicle : Vehicle
    config : NMPCConfig, optional
        The formulation (its ``solver`` field is ignored: this class is the ``rti_condensed``
        solver). ``max_iter`` bounds the iterations of the first sample.
    compiled : bool
        Generate C for the condensed QP data and the residual check (default; needs a C
        compiler or a cached build). False runs the same Functions in CasADi's virtual
        machine.
    design, rotor_inertia : str, float
        Design model of the prediction (see :class:`~.nmpc.NMPC`).

    Raises
    ------
    ParameterError
        If this CasADi build has no qpOASES plugin.

    Notes
    -----
    One sample is one evaluation of a step Function on NumPy arrays bound once to its
    work buffer (:class:`~tiltcas.codegen.backend.BoundCall`): no DM, no conversion, no
    allocation per sample. The iterate stays in the bound input between samples and the
    shift is part of the step Function. qpOASES hot-starts from the working set of its previous call;
    :meth:`reset` (called before every flight) builds a fresh QP instance, so a flight's
    numbers do not depend on the flights flown before it with the same object.
    Building one sets CasADi's OpenBLAS (qpOASES's BLAS) to one thread, process-wide
    (:func:`limit_blas_threads`).
    """

    solver_name = "rti_condensed"
    conic_plugin, conic_label = "qpoases", "qpOASES"
    #: Solve a step's QP by its unconstrained minimizer when that is feasible
    #: (:func:`unconstrained_or_qp`); False: always by qpOASES.
    shortcut: bool = True

    def _build(self) -> None:
        n = self.config.horizon
        self._formulate()
        parts, lo, hi = condensing(self, self.lbw, self.ubw)
        resid = residual_function(self, self.lbw, self.ubw)
        n_cols, n_rows = parts.size1_out("jt"), parts.size2_out("jt")
        hess = hessian_function(n_cols, n_rows)
        if self.compiled:
            from tiltcas import codegen
            from tiltcas.codegen.backend import SIMULATOR_FLAGS

            stage, terminal = residual_stage_functions(self)
            pieces = [stage.map(n), terminal, resid]
            name = f"tiltcas_nmpc_cond{'_ref' if stage_reference_size(self) else ''}_n{n}"
            try:  # -fno-semantic-interposition: CasADi's helpers inlined (codegen.backend)
                art = codegen.build(pieces, name, codegen.CompilerOptions(flags=SIMULATOR_FLAGS))
            except codegen.CompileError:
                art = codegen.build(pieces, name)
            stage_map, terminal, resid = (art.load(f.name()) for f in pieces)
            kernel = condensing_kernel(self, self.lbw, self.ubw)
            parts = condensing_with_kernel(self, self.lbw, self.ubw, stage_map, terminal, kernel)
            hess = hessian_kernel(n_cols, lo, hi)
        data = condensed_qp_function(parts, hess)
        self._parts, self._hess = parts, hess
        self._qp_data, self._resid = data, resid
        self._qp_sparsity = {"h": data.sparsity_out("h"), "a": data.sparsity_out("a")}
        with _quiet_stdout():
            self.qp = ca.conic("nmpc_cond", "qpoases", self._qp_sparsity, dict(QPOASES_OPTIONS))
            self.qp.release(self.qp.checkout())
        limit_blas_threads(1)  # qpOASES's BLAS (loaded with the plugin): one thread
        self.solver = self.qp
        self._new_step()

    def _new_step(self) -> None:
        """A fresh qpOASES instance (cold first solve) and the one-call steps around it."""
        from tiltcas.codegen.backend import BoundCall

        with _quiet_stdout():
            self._step_qp = ca.conic("nmpc_cond_in_step", "qpoases", self._qp_sparsity, dict(QPOASES_OPTIONS))
            self._step_mem = self._step_qp.checkout()
        self._step_qp.release(self._step_mem)
        n = self.config.horizon
        step = condensed_step_function(self._qp_data, self._resid, self._step_qp, n, self.shortcut)
        w, x0 = ca.MX.sym("w", self.n_w), ca.MX.sym("x0", parameter_size(self))
        u_scale = ca.DM(self.u_scale)
        for name, w_in in (
            ("nmpc_cond_rti_first", w),
            ("nmpc_cond_rti_shifted", w[_shift_index(n).tolist()]),
        ):
            out = step(w_in, x0)
            fn = ca.Function(
                name,
                [w, x0],
                [out[0], out[0][self._idx_u0.tolist()] * u_scale, *out[1:]],
                ["w", "x0"],
                ["w_next", "u0", "step", "res", "qp_cost", "qp_lam_a", "qp_lam_x", "qp_used"],
            )
            if name.endswith("first"):
                self._step_first = fn
            else:
                self._step = fn
        # Each step Function evaluated on arrays bound once to one work buffer: the
        # accepted iterate stays in the shifted call's input ``w`` between samples.
        self._call_first, self._call = BoundCall(self._step_first), BoundCall(self._step)

    def reset(self) -> None:
        """Forget the last plan and qpOASES's working set (call before a new flight)."""
        super().reset()
        self._new_step()

    def rti_step(self, w: np.ndarray, xs: np.ndarray) -> tuple[np.ndarray, float, str]:
        """One Gauss-Newton step from ``w``, the Functions called one by one (see the HPIPM class)."""
        h, g, a, lba, uba, lbx, ubx, gx, cx = self._qp_data(w, xs)
        sol = self.qp(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
        du = np.asarray(sol["x"]).ravel()
        full = np.concatenate([xs[:N_X] - w[:N_X], du, np.asarray(gx @ du + cx).ravel()])
        d = full[_expansion(self.config.horizon)]
        return w + d, float(np.max(np.abs(d))), self._qp_status()

    def _qp_status(self, st: dict | None = None) -> str:
        st = self.qp.stats() if st is None else st
        if st.get("success", False):
            return "Solve_Succeeded"
        return (
            f"failed: qpOASES status {st.get('return_status', '?')} ({st.get('unified_return_status', '?')})"
        )

    def command(self, t: float, x: np.ndarray) -> Command:
        """One real-time iteration at the measured state (see :meth:`NMPC.command`).

        The first sample iterates the unshifted step from the initial guess (at most
        ``max_iter`` steps, until the step is below :data:`CONVERGED_STEP`); the later
        ones take one step of the shifted previous plan. Both run in place on the bound
        arrays of their :class:`~tiltcas.codegen.backend.BoundCall`.
        """
        t0 = time.perf_counter()
        first = self._plan is None
        call = self._call_first if first else self._call
        w_in, x_in = call.inputs
        w_next, u0, step_out, res_out = call.outputs[:4]
        qp_used = call.outputs[7]
        x = np.asarray(x, float)
        if x.shape != (N_X,):
            raise ParameterError("x", x.shape, f"a plant state of shape ({N_X},)")
        np.divide(x, self.x_scale, out=x_in[:N_X])
        if x_in.size > N_X:  # the references over the horizon (the tracking NMPC)
            x_in[N_X:] = self._stage_references(t)
        if first:
            w_in[:] = self._guess(x_in[:N_X])
        status, ok, step, residual = "unknown", False, np.inf, np.inf
        try:
            for it in range(self.config.max_iter if first else 1):
                if it:
                    np.copyto(w_in, w_next)
                ret = call()
                # qpOASES's stats describe its last solve; a step without it (the feasible
                # unconstrained minimizer) solved the QP exactly. A failed evaluation has not
                # written ``qp_used``: its stats tell.
                if ret != 0 or qp_used[0]:
                    status = self._qp_status(self._step_qp.stats(self._step_mem))
                else:
                    status = "Solve_Succeeded"
                if ret != 0 and not status.startswith("failed"):
                    status = f"failed: step evaluation returned {ret}"
                step, residual = float(step_out[0]), float(res_out[0])
                if status.startswith("failed") or step < CONVERGED_STEP:
                    break
            ok = (
                not status.startswith("failed")
                and np.isfinite(step)
                and np.all(np.isfinite(u0))
                and np.isfinite(residual)
                and residual <= FEASIBILITY_TOL["rti"]
            )
            if not status.startswith("failed") and not ok:
                status = f"{status} (primal residual {residual:.3g})"
        except RuntimeError as exc:
            # A failed qpOASES solve may fail the evaluation (the flag propagates despite
            # error_on_fail=False): its status is in the memory's stats.
            status = self._qp_status(self._step_qp.stats(self._step_mem))
            if not status.startswith("failed"):
                status = f"exception: {str(exc).strip().splitlines()[-1][-120:]}"
        if ok:
            np.copyto(self._call.inputs[0], w_next)  # the plan the next sample shifts
            self._plan = Plan(w_next.copy(), None, None, used=1)
            u = u0.copy()
            return Command(u, True, status, 1e3 * (time.perf_counter() - t0))
        return Command(self._fallback(), False, status, 1e3 * (time.perf_counter() - t0))

    def _stage_references(self, t: float) -> np.ndarray:
        """``[ref_0 ... ref_N]`` at the sample time t (a formulation with references defines it)."""
        raise NotImplementedError("a formulation with n_stage_reference > 0 defines _stage_references")

    def solve_once(self, x: np.ndarray) -> tuple[np.ndarray, str, np.ndarray]:
        """Solve from a cold start at ``x`` (see :meth:`NMPC.solve_once`)."""
        self.reset()
        cmd = self.command(0.0, x)
        nb = N_X + N_U
        wv = self._plan.w if self._plan is not None else np.full(self.n_w, np.nan)
        states = np.array([wv[k * nb : k * nb + N_X] * self.x_scale for k in range(self.config.horizon + 1)])
        return cmd.u, cmd.status, states
