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

The QP data (stage Jacobians, condensing, bounds) is one CasADi Function generated as C
(:mod:`tiltcas.codegen`), with J_c^T J_c and J_c^T r_c in a small C kernel
(:func:`hessian_kernel`); the QP is solved by qpOASES through ``casadi.conic``, whose
memory keeps the previous working set and hot-starts from it (an online active-set
method: a step whose active set did not change costs one factorisation). One real-time
step is one call of a CasADi Function: QP data, qpOASES, expansion of the state steps
(``dx = G du + c``), new iterate and its primal residual.

The condensing costs O(N^2) and the dense factorisation O(N^3), against HPIPM's O(N):
this variant is the faster one at N = 10, not at N = 20 (docs/overactuated.md).
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import sys
import time

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.overactuated.config import NMPCConfig
from tiltcas.overactuated.model import N_U, N_X
from tiltcas.overactuated.nmpc import FEASIBILITY_TOL, _Plan
from tiltcas.overactuated.nmpc_hpipm import CONVERGED_STEP, StructuredRTI, _split, residual_function
from tiltcas.overactuated.simulate import Command
from tiltcas.params import Vehicle

__all__ = [
    "CondensedRTI",
    "QPOASES_OPTIONS",
    "condensed_qp_function",
    "condensing_function",
    "hessian_function",
    "hessian_kernel",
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
    r = nmpc._residual(x, u)
    d = phi(x, u) - xn
    stage = ca.Function(
        "nmpc_cond_stage",
        [x, u, xn],
        [ca.jacobian(r, z), r, ca.jacobian(d, z), d],
        ["x", "u", "x_next"],
        ["jr", "r", "j", "d"],
        {"cse": True},
    )
    rn = np.sqrt(nmpc.config.terminal_factor) * nmpc._residual(x, None)
    terminal = ca.Function(
        "nmpc_cond_terminal", [x], [ca.jacobian(rn, x), rn], ["x"], ["jr", "r"], {"cse": True}
    )
    return stage, terminal


#: Rows of one stage residual (p, v, e_R, omega: 12; w, alpha: 8; the inputs: 8) and of the
#: terminal one (the state rows).
N_R, N_R_TERMINAL = 28, 20


def _bounded_states(lbw: np.ndarray, ubw: np.ndarray) -> np.ndarray:
    """Indices (within one state) of the states with a finite bound at stage 1."""
    lo, hi = lbw[N_X + N_U : 2 * N_X + N_U], ubw[N_X + N_U : 2 * N_X + N_U]
    return np.flatnonzero(np.isfinite(lo) | np.isfinite(hi))


def condensing_function(nmpc, lbw: np.ndarray, ubw: np.ndarray) -> ca.Function:
    """The condensed Gauss-Newton least-squares problem at a linearisation point (module docstring).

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
    """
    n = nmpc.config.horizon
    nu = n * N_U
    nb = N_X + N_U
    stage, terminal = residual_stage_functions(nmpc)
    w, x0 = ca.MX.sym("w", nmpc.n_w), ca.MX.sym("x0", N_X)
    xs, us, _ = _split(w, n)
    jrs, rs, js, ds = stage.map(n)(xs[:, :n], us, xs[:, 1:])
    jrn, rn = terminal(xs[:, n])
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
    jt = ca.densify(ca.vertcat(*jc).T)
    u_idx = (np.arange(n)[:, None] * nb + N_X + np.arange(N_U)[None, :]).ravel()
    ubar = w[u_idx.tolist()]
    return ca.Function(
        "nmpc_cond_parts",
        [w, x0],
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


def _row_columns(n: int) -> np.ndarray:
    """Columns of J_c that can be non-zero in each row: stage k's rows depend on du_0..du_k."""
    per = [np.full(N_R, min((k + 1) * N_U, n * N_U)) for k in range(n)]
    return np.concatenate([*per, np.full(N_R_TERMINAL, n * N_U)])


def hessian_function(n: int) -> ca.Function:
    """``(jt, rc) -> (J_c^T J_c, J_c^T r_c)`` with CasADi's matrix products (the reference)."""
    rows = int(_row_columns(n).size)
    jt, rc = ca.MX.sym("jt", n * N_U, rows), ca.MX.sym("rc", rows)
    return ca.Function(
        "nmpc_cond_hess", [jt, rc], [ca.mtimes(jt, jt.T), ca.mtimes(jt, rc)], ["jt", "rc"], ["h", "g"]
    )


#: C of :func:`hessian_kernel` (``{nc}``, ``{nr}``, ``{ncols}`` filled in): the row-wise
#: symmetric rank-1 updates H += j_r j_r^T, g += j_r r_r over the non-zero columns of each
#: row, in a fixed order (no reassociation: the same numbers as the loops read).
HESSIAN_KERNEL_C = """
#define casadi_int long long int
#define casadi_real double
#define NC {nc}
#define NR {nr}
static const int ncols[NR] = {{{ncols}}};
static const casadi_int sp_jt[3] = {{NC, NR, 1}}, sp_rc[3] = {{NR, 1, 1}};
static const casadi_int sp_h[3] = {{NC, NC, 1}}, sp_g[3] = {{NC, 1, 1}};
casadi_int nmpc_cond_hess_n_in(void) {{ return 2; }}
casadi_int nmpc_cond_hess_n_out(void) {{ return 2; }}
const casadi_int* nmpc_cond_hess_sparsity_in(casadi_int i) {{ return i == 0 ? sp_jt : sp_rc; }}
const casadi_int* nmpc_cond_hess_sparsity_out(casadi_int i) {{ return i == 0 ? sp_h : sp_g; }}
int nmpc_cond_hess(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  const casadi_real* jt = arg[0];
  const casadi_real* rc = arg[1];
  casadi_real* h = res[0];
  casadi_real* g = res[1];
  int i, j, r;
  for (i = 0; i < NC * NC; ++i) h[i] = 0.0;
  for (i = 0; i < NC; ++i) g[i] = 0.0;
  for (r = 0; r < NR; ++r) {{
    const casadi_real* x = jt + (casadi_int)NC * r;
    const int m = ncols[r];
    const casadi_real b = rc[r];
    for (j = 0; j < m; ++j) {{
      const casadi_real a = x[j];
      casadi_real* hj = h + (casadi_int)NC * j;
      for (i = j; i < m; ++i) hj[i] += a * x[i];
      g[j] += a * b;
    }}
  }}
  for (j = 0; j < NC; ++j)
    for (i = 0; i < j; ++i) h[i + (casadi_int)NC * j] = h[j + (casadi_int)NC * i];
  return 0;
}}
"""


def hessian_kernel(n: int) -> ca.Function:
    """:func:`hessian_function` as a small C kernel (dense loops over the non-zero columns).

    CasADi's generated matrix product walks sparse index arrays: at N = 10 the product
    J_c^T J_c (about 0.5 M multiply-adds) took 1.1 ms of the 1.3 ms of the QP data. The
    kernel (compiled with the default flags, cached by :mod:`tiltcas.codegen`) runs the
    same multiply-adds in plain loops.
    """
    from tiltcas.codegen.builder import build_source

    cols = _row_columns(n)
    src = HESSIAN_KERNEL_C.format(nc=n * N_U, nr=cols.size, ncols=", ".join(str(int(c)) for c in cols))
    art = build_source(src, f"tiltcas_nmpc_cond_hess_n{n}")
    return ca.external("nmpc_cond_hess", str(art.library))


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


def condensed_step_function(data: ca.Function, resid: ca.Function, qp: ca.Function, n: int) -> ca.Function:
    """One real-time iteration as one CasADi Function: condensed QP data, qpOASES, expansion, residual.

    Returns
    -------
    casadi.Function
        ``nmpc_cond_rti_step(w, x0) -> (w_next, step, res, qp_cost, qp_lam_a, qp_lam_x)``
        (the outputs of :func:`~.nmpc_hpipm.step_function`).
    """
    w, x0 = ca.MX.sym("w", data.size1_in(0)), ca.MX.sym("x0", data.size1_in(1))
    h, g, a, lba, uba, lbx, ubx, gx, cx = data(w, x0)
    sol = qp(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    du = sol["x"]
    dx0 = x0 - w[:N_X]
    full = ca.vertcat(dx0, du, ca.mtimes(gx, du) + cx)
    d = full[_expansion(n).tolist()]
    w_next = w + d
    return ca.Function(
        "nmpc_cond_rti_step",
        [w, x0],
        [w_next, ca.mmax(ca.fabs(d)), resid(w_next, x0), sol["cost"], sol["lam_a"], sol["lam_x"]],
        ["w", "x0"],
        ["w_next", "step", "res", "qp_cost", "qp_lam_a", "qp_lam_x"],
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
    The iterate stays a ``casadi.DM`` between samples and the shift is part of the
    step Function (:meth:`command` converts only the measured state in and the first
    input out: converting the 366 entries of w between numpy and CasADi costs about
    0.1-0.2 ms each way). qpOASES hot-starts from the working set of its previous call;
    :meth:`reset` (called before every flight) builds a fresh QP instance, so a flight's
    numbers do not depend on the flights flown before it with the same object.
    """

    solver_name = "rti_condensed"

    def __init__(
        self,
        vehicle: Vehicle = Vehicle(),
        config: NMPCConfig | None = None,
        compiled: bool = True,
        design: str = "paper",
        rotor_inertia: float = 0.0,
    ) -> None:
        if not ca.has_conic("qpoases"):
            raise ParameterError("solver", "rti_condensed", "a CasADi build with the qpOASES plugin")
        super(StructuredRTI, self).__init__(vehicle, config, compiled, design, rotor_inertia)

    def _build(self) -> None:
        n = self.config.horizon
        self._formulate()
        parts = condensing_function(self, self.lbw, self.ubw)
        resid = residual_function(self, self.lbw, self.ubw)
        hess = hessian_function(n)
        if self.compiled:
            from tiltcas import codegen

            art = codegen.build([parts, resid], f"tiltcas_nmpc_cond_n{n}")
            parts, resid = art.load("nmpc_cond_parts"), art.load("nmpc_hpipm_residual")
            hess = hessian_kernel(n)
        data = condensed_qp_function(parts, hess)
        self._parts, self._hess = parts, hess
        self._qp_data, self._resid = data, resid
        self._qp_sparsity = {"h": data.sparsity_out("h"), "a": data.sparsity_out("a")}
        with _quiet_stdout():
            self.qp = ca.conic("nmpc_cond", "qpoases", self._qp_sparsity, dict(QPOASES_OPTIONS))
            self.qp.release(self.qp.checkout())
        self.solver = self.qp
        self._new_step()

    def _new_step(self) -> None:
        """A fresh qpOASES instance (cold first solve) and the one-call steps around it."""
        with _quiet_stdout():
            self._step_qp = ca.conic("nmpc_cond_in_step", "qpoases", self._qp_sparsity, dict(QPOASES_OPTIONS))
            self._step_mem = self._step_qp.checkout()
        self._step_qp.release(self._step_mem)
        n = self.config.horizon
        step = condensed_step_function(self._qp_data, self._resid, self._step_qp, n)
        w, x0 = ca.MX.sym("w", self.n_w), ca.MX.sym("x0", N_X)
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
                ["w_next", "u0", "step", "res", "qp_cost", "qp_lam_a", "qp_lam_x"],
            )
            if name.endswith("first"):
                self._step_first = fn
            else:
                self._step = fn

    def reset(self) -> None:
        """Forget the last plan and qpOASES's working set (call before a new flight)."""
        super().reset()
        self._new_step()

    def rti_step(self, w: np.ndarray, xs: np.ndarray) -> tuple[np.ndarray, float, str]:
        """One Gauss-Newton step from ``w``, the Functions called one by one (see the HPIPM class)."""
        h, g, a, lba, uba, lbx, ubx, gx, cx = self._qp_data(w, xs)
        sol = self.qp(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
        du = np.asarray(sol["x"]).ravel()
        full = np.concatenate([xs - w[:N_X], du, np.asarray(gx @ du + cx).ravel()])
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
        """One real-time iteration at the measured state (see :meth:`NMPC.command`)."""
        xs = np.asarray(x, float) / self.x_scale
        first = self._plan is None
        t0 = time.perf_counter()
        status, ok, u = "unknown", False, None
        try:
            xd = ca.DM(xs)
            if first:
                wd, fn, iters = ca.DM(self._guess(xs)), self._step_first, self.config.max_iter
            else:
                wd, fn, iters = self._plan.extra["w"], self._step, 1
            for _it in range(iters):
                out = fn.call([wd, xd])
                wd, step, residual = out[0], float(out[2]), float(out[3])
                status = self._qp_status(self._step_qp.stats(self._step_mem))
                fn = self._step_first
                if status.startswith("failed") or step < CONVERGED_STEP:
                    break
            u = np.asarray(out[1]).ravel()
            ok = (
                not status.startswith("failed")
                and np.isfinite(step)
                and np.all(np.isfinite(u))
                and np.isfinite(residual)
                and residual <= FEASIBILITY_TOL["rti"]
            )
            if not status.startswith("failed") and not ok:
                status = f"{status} (primal residual {residual:.3g})"
        except RuntimeError as exc:
            # Inside an MX Function a failed qpOASES solve fails the evaluation (the flag
            # propagates despite error_on_fail=False): its status is in the memory's stats.
            status = self._qp_status(self._step_qp.stats(self._step_mem))
            if not status.startswith("failed"):
                status = f"exception: {str(exc).strip().splitlines()[-1][-120:]}"
        ms = 1e3 * (time.perf_counter() - t0)
        if ok:
            self._plan = _Plan(None, None, None, used=1, extra={"w": wd})
            return Command(u, True, status, ms)
        return Command(self._fallback(), False, status, ms)

    def _materialise(self) -> None:
        """Give the plan its numpy iterate (for the fallback and :meth:`solve_once`)."""
        if self._plan is not None and self._plan.w is None:
            self._plan.w = np.asarray(self._plan.extra["w"]).ravel()

    def _fallback(self) -> np.ndarray | None:
        self._materialise()
        return super()._fallback()

    def solve_once(self, x: np.ndarray) -> tuple[np.ndarray, str, np.ndarray]:
        """Solve from a cold start at ``x`` (see :meth:`NMPC.solve_once`)."""
        self.reset()
        cmd = self.command(0.0, x)
        self._materialise()
        nb = N_X + N_U
        wv = self._plan.w if self._plan is not None else np.full(self.n_w, np.nan)
        states = np.array([wv[k * nb : k * nb + N_X] * self.x_scale for k in range(self.config.horizon + 1)])
        return cmd.u, cmd.status, states
