"""Structure-exploiting real-time iteration of the NMPC: HPIPM through CasADi's conic interface.

The optimal-control problem is the one of :mod:`tiltcas.overactuated.nmpc` (same
model, cost, bounds, horizon and RK4 discretisation: :meth:`NMPC._formulate` builds
it). What changes is how one Gauss-Newton SQP step is computed. At the linearisation
point ``w_bar = [x_0 u_0 ... x_N]`` (the shifted previous solution: warm start and
shift) the QP in the step ``d = [dx_0 du_0 ... dx_N]`` is::

    min   1/2 d^T J_r^T J_r d + (J_r^T r)^T d
    s.t.  A_k dx_k + B_k du_k - dx_{k+1} = -(Phi(x_k, u_k) - x_{k+1}),   k < N
          dx_0 = x(t) - x_0                                  (box with equal bounds)
          lbw - w_bar <= d <= ubw - w_bar

with A_k, B_k the Jacobians of the RK4 map Phi. Its matrices have the block structure
of an optimal-control problem (stage-wise Hessian blocks Q_k, S_k, R_k, dynamics
blocks [A_k B_k -I]) and HPIPM solves it by a Riccati recursion inside an interior
point method, in O(N (n_x + n_u)^3) work instead of a general sparse factorisation.
This is the same QP that ``sqpmethod`` hands to OSQP in the ``rti`` solver, except
that the initial-state equality is a box here (the form HPIPM takes).

Every derivative (the QP data) and the primal residual check are generated C
(:mod:`tiltcas.codegen`, cached by content hash); one real-time step is one call of a
CasADi Function (:func:`step_function`) that evaluates the compiled QP data, calls
HPIPM, adds the step and checks the residual.
The first sample iterates the step to convergence (full Gauss-Newton SQP, at most
``config.max_iter`` steps), the later samples take one step each.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.model.params import Vehicle
from tiltcas.overactuated.config import NMPCConfig
from tiltcas.overactuated.model import N_U, N_X
from tiltcas.overactuated.nmpc import FEASIBILITY_TOL, NMPC, Plan
from tiltcas.overactuated.simulate import Command

__all__ = ["StructuredRTI", "HPIPM_OPTIONS", "CONVERGED_STEP", "step_function"]

#: HPIPM settings (``casadi.conic(..., "hpipm", {"hpipm": ...})``): the ``balance`` mode
#: with absolute residual tolerances well below the RTI feasibility bound. The
#: complementarity tolerance is 1e-7: from the cold start at N = 20 and 40 HPIPM reaches
#: the QP solution (to 1e-12 against OSQP polished at 1e-9) but its complementarity
#: residual stalls above 1e-8 and it stops at ``iter_max`` with status 1; at 1e-7 it
#: converges in 6 to 8 iterations, within 2e-9 of that solution.
HPIPM_OPTIONS: dict = {
    "mode": "balance",
    "iter_max": 50,
    "res_g_max": 1e-7,
    "res_b_max": 1e-8,
    "res_d_max": 1e-8,
    "res_m_max": 1e-7,
}
#: The first sample stops iterating when the largest step entry (scaled units) is below this.
CONVERGED_STEP: float = 1e-8


def stage_functions(nmpc: NMPC) -> tuple[ca.Function, ca.Function, ca.Function]:
    """Stage-wise pieces of the Gauss-Newton QP (small Functions, mapped over the horizon).

    Parameters
    ----------
    nmpc : NMPC
        Supplies the RK4 map Phi and the residuals of the formulation.

    Returns
    -------
    stage : casadi.Function
        ``(x, u, x_next) -> (h, g, j, d)``: the stage block J^T J of the Hessian
        (34 x 34, variables [x; u]), the gradient J^T r, the dynamics Jacobian
        [A B] (26 x 34) and the defect Phi(x, u) - x_next.
    terminal : casadi.Function
        ``x -> (h, g)``: the terminal blocks (factor ``terminal_factor`` included).
    defect : casadi.Function
        ``(x, u, x_next) -> d`` (for the residual check).
    """
    phi = nmpc._scaled_dynamics()
    x, u, xn = ca.SX.sym("x", N_X), ca.SX.sym("u", N_U), ca.SX.sym("x_next", N_X)
    z = ca.vertcat(x, u)
    r = nmpc._residual(x, u)
    jr = ca.jacobian(r, z)
    d = phi(x, u) - xn
    stage = ca.Function(
        "nmpc_hpipm_stage",
        [x, u, xn],
        [jr.T @ jr, jr.T @ r, ca.jacobian(d, z), d],
        ["x", "u", "x_next"],
        ["h", "g", "j", "d"],
        {"cse": True},
    )
    rn = np.sqrt(nmpc.config.terminal_factor) * nmpc._residual(x, None)
    jn = ca.jacobian(rn, x)
    terminal = ca.Function(
        "nmpc_hpipm_terminal", [x], [jn.T @ jn, jn.T @ rn], ["x"], ["h", "g"], {"cse": True}
    )
    defect = ca.Function("nmpc_hpipm_defect", [x, u, xn], [d], ["x", "u", "x_next"], ["d"], {"cse": True})
    return stage, terminal, defect


def split_stages(w: ca.MX, n: int) -> tuple[ca.MX, ca.MX, ca.MX]:
    """States (26 x N+1) and inputs (8 x N) of w = [x_0 u_0 ... x_N] as matrices."""
    nb = N_X + N_U
    body = ca.reshape(w[: n * nb], nb, n)
    xs = ca.horzcat(body[:N_X, :], w[n * nb :])
    return xs, body[N_X:, :], body


def qp_data_function(nmpc: NMPC, lbw: np.ndarray, ubw: np.ndarray) -> ca.Function:
    """The Gauss-Newton QP at a linearisation point, assembled from the mapped stage blocks.

    Parameters
    ----------
    nmpc : NMPC
        The formulation (horizon, dynamics, residuals).
    lbw, ubw : ndarray
        Bounds on w (the initial state's are replaced by ``x(t) - x_0``).

    Returns
    -------
    casadi.Function
        ``nmpc_hpipm_qp_data(w, x0) -> (h, g, a, b, lbx, ubx)``: Hessian J_r^T J_r,
        gradient J_r^T r, dynamics Jacobian [A_k B_k -I] (rows of the defects, in stage
        order), right-hand side -defects and the step bounds.
    """
    n = nmpc.config.horizon
    stage, terminal, _ = stage_functions(nmpc)
    w, x0 = ca.MX.sym("w", nmpc.n_w), ca.MX.sym("x0", N_X)
    xs, us, _ = split_stages(w, n)
    hs, gs, js, ds = stage.map(n)(xs[:, :n], us, xs[:, 1:])
    hn, gn = terminal(xs[:, n])
    nb = N_X + N_U
    h = ca.diagcat(*ca.horzsplit(hs, nb), hn)
    grad = ca.vertcat(ca.vec(gs), gn)
    jac = ca.horzcat(ca.diagcat(*ca.horzsplit(js, nb)), ca.MX(n * N_X, N_X))
    rows = np.arange(n * N_X)
    cols = nb * (rows // N_X + 1) + rows % N_X
    shift = ca.DM(ca.Sparsity.triplet(n * N_X, nmpc.n_w, rows.tolist(), cols.tolist()), -1.0)
    a = jac + shift
    lo, hi = ca.DM(lbw) - w, ca.DM(ubw) - w
    fix = x0 - w[:N_X]
    return ca.Function(
        "nmpc_hpipm_qp_data",
        [w, x0],
        [h, grad, a, -ca.vec(ds), ca.vertcat(fix, lo[N_X:]), ca.vertcat(fix, hi[N_X:])],
        ["w", "x0"],
        ["h", "g", "a", "b", "lbx", "ubx"],
    )


def residual_function(nmpc: NMPC, lbw: np.ndarray, ubw: np.ndarray) -> ca.Function:
    """Largest shooting defect or bound violation of a point (as :meth:`NMPC.primal_residual`).

    Returns
    -------
    casadi.Function
        ``nmpc_hpipm_residual(w, x0) -> res``.
    """
    n = nmpc.config.horizon
    _, _, defect = stage_functions(nmpc)
    w, x0 = ca.MX.sym("w", nmpc.n_w), ca.MX.sym("x0", N_X)
    xs, us, _ = split_stages(w, n)
    parts = [ca.vec(ca.fabs(defect.map(n)(xs[:, :n], us, xs[:, 1:]))), ca.fabs(w[:N_X] - x0)]
    fin_lo, fin_hi = np.flatnonzero(np.isfinite(lbw)), np.flatnonzero(np.isfinite(ubw))
    if fin_lo.size:
        parts.append(ca.DM(lbw[fin_lo]) - w[fin_lo.tolist()])
    if fin_hi.size:
        parts.append(w[fin_hi.tolist()] - ca.DM(ubw[fin_hi]))
    res = ca.fmax(ca.mmax(ca.vertcat(*parts)), 0.0)
    return ca.Function("nmpc_hpipm_residual", [w, x0], [res], ["w", "x0"], ["res"])


def step_function(data: ca.Function, resid: ca.Function, qp: ca.Function) -> ca.Function:
    """One real-time iteration as one CasADi Function: QP data, HPIPM, step, residual check.

    Parameters
    ----------
    data, resid : casadi.Function
        :func:`qp_data_function` and :func:`residual_function` (compiled or not).
    qp : casadi.Function
        The HPIPM conic (``error_on_fail=False``). This Function has no status output:
        HPIPM's status of a call is in ``qp.stats(mem)`` of the memory this Function
        checked out (:class:`StructuredRTI` reads it after every step).

    Returns
    -------
    casadi.Function
        ``nmpc_hpipm_rti_step(w, x0) -> (w_next, step, res, ...)``: the new iterate, the
        largest |entry| of the step and the primal residual of the new iterate.

    Notes
    -----
    Every output of the conic is an output of this Function. CasADi 3.8's HPIPM
    interface writes all its outputs without checking whether the caller asked for
    them; inside an MX Function an unused output is a NULL pointer, and the write
    segfaults (found here: the same graph with only ``x`` used crashes, with all four
    outputs used it returns the same numbers as the separate calls).
    """
    w, x0 = ca.MX.sym("w", data.size1_in(0)), ca.MX.sym("x0", data.size1_in(1))
    h, g, a, b, lo, hi = data(w, x0)
    sol = qp(h=h, g=g, a=a, lba=b, uba=b, lbx=lo, ubx=hi)
    w_next = w + sol["x"]
    return ca.Function(
        "nmpc_hpipm_rti_step",
        [w, x0],
        [w_next, ca.mmax(ca.fabs(sol["x"])), resid(w_next, x0), sol["cost"], sol["lam_a"], sol["lam_x"]],
        ["w", "x0"],
        ["w_next", "step", "res", "qp_cost", "qp_lam_a", "qp_lam_x"],
    )


class StructuredRTI(NMPC):
    """The NMPC of :class:`~.nmpc.NMPC` by real-time iterations with HPIPM (built once).

    Parameters
    ----------
    vehicle : Vehicle
    config : NMPCConfig, optional
        The formulation (its ``solver`` field is ignored: this class is the ``rti_hpipm``
        solver). ``max_iter`` bounds the iterations of the first sample.
    compiled : bool
        Generate C for the QP data and the residual check (default; needs a C compiler
        or a cached build). False runs the same Functions in CasADi's virtual machine.
    design, rotor_inertia : str, float
        Design model of the prediction (see :class:`~.nmpc.NMPC`).

    Raises
    ------
    ParameterError
        If this CasADi build has no HPIPM plugin.
    """

    solver_name = "rti_hpipm"
    #: CasADi conic plugin the QP is solved with, and its name in messages.
    conic_plugin, conic_label = "hpipm", "HPIPM"

    def __init__(
        self,
        vehicle: Vehicle = Vehicle(),
        config: NMPCConfig | None = None,
        compiled: bool = True,
        design: str = "paper",
        rotor_inertia: float = 0.0,
    ) -> None:
        if not ca.has_conic(self.conic_plugin):
            raise ParameterError(
                "solver", self.solver_name, f"a CasADi build with the {self.conic_label} plugin"
            )
        super().__init__(vehicle, config, compiled, design, rotor_inertia)

    def _build(self) -> None:
        c = self.config
        n = c.horizon
        self._formulate()  # bounds, sizes and the reference NLP's constraint function
        data = qp_data_function(self, self.lbw, self.ubw)
        resid = residual_function(self, self.lbw, self.ubw)
        if self.compiled:
            from tiltcas import codegen

            art = codegen.build([data, resid], f"tiltcas_nmpc_hpipm_n{n}")
            data, resid = art.load("nmpc_hpipm_qp_data"), art.load("nmpc_hpipm_residual")
        self._qp_data, self._resid = data, resid
        h_sp, a_sp = data.sparsity_out("h"), data.sparsity_out("a")
        opts = {
            "N": n,
            "nx": [N_X] * (n + 1),
            "nu": [N_U] * n + [0],
            "ng": [0] * (n + 1),
            "hpipm": dict(HPIPM_OPTIONS),
            "error_on_fail": False,
        }
        self.qp = ca.conic("nmpc_hpipm", "hpipm", {"h": h_sp, "a": a_sp}, opts)
        self.solver = self.qp
        # The one-call step has its own HPIPM instance; the step Function checks out one
        # memory of it, whose stats then describe each call (HPIPM's status per step).
        self._step_qp = ca.conic("nmpc_hpipm_in_step", "hpipm", {"h": h_sp, "a": a_sp}, opts)
        self._step_mem = self._step_qp.checkout()
        self._step_qp.release(self._step_mem)
        self._step = step_function(data, resid, self._step_qp)

    def rti_step(self, w: np.ndarray, xs: np.ndarray) -> tuple[np.ndarray, float, str]:
        """One Gauss-Newton step from ``w`` at the scaled measured state ``xs``.

        Returns
        -------
        w_next : ndarray
        step : float
            Largest |entry| of the step (scaled units).
        status : str
            HPIPM's status (``Solve_Succeeded``, else ``failed: <status>``).
        """
        h, g, a, b, lo, hi = self._qp_data(w, xs)
        sol = self.qp(h=h, g=g, a=a, lba=b, uba=b, lbx=lo, ubx=hi)
        d = np.asarray(sol["x"]).ravel()
        return w + d, float(np.max(np.abs(d))), self._qp_status()

    def _qp_status(self, st: dict | None = None) -> str:
        st = self.qp.stats() if st is None else st
        if st.get("success", False):
            return "Solve_Succeeded"
        return f"failed: HPIPM status {st.get('return_status', '?')} ({st.get('unified_return_status', '?')})"

    def command(self, t: float, x: np.ndarray) -> Command:
        """One real-time iteration at the measured state (see :meth:`NMPC.command`)."""
        xs = np.asarray(x, float) / self.x_scale
        first = self._plan is None
        w0 = self._guess(xs) if first else self._shifted_plan_w(self._plan)
        t0 = time.perf_counter()
        status, ok, wv = "unknown", False, w0
        residual = np.inf
        try:
            for _it in range(self.config.max_iter if first else 1):
                out = self._step(wv, xs)
                wv, step, residual = np.asarray(out[0]).ravel(), float(out[1]), float(out[2])
                status = self._qp_status(self._step_qp.stats(self._step_mem))
                if status.startswith("failed") or step < CONVERGED_STEP:
                    break
            ok = (
                not status.startswith("failed")
                and np.all(np.isfinite(wv))
                and np.isfinite(residual)
                and residual <= FEASIBILITY_TOL["rti"]
            )
            if not status.startswith("failed") and not ok:
                status = f"{status} (primal residual {residual:.3g})"
        except RuntimeError as exc:  # a plugin raising despite error_on_fail=False
            status = f"exception: {str(exc).strip().splitlines()[-1][-120:]}"
        ms = 1e3 * (time.perf_counter() - t0)
        if ok:
            self._plan = Plan(wv, np.zeros(self.n_w), np.zeros(self.n_g), used=1)
            return Command(wv[self._idx_u0] * self.u_scale, True, status, ms)
        return Command(self._fallback(), False, status, ms)

    def _shifted_plan_w(self, plan: Plan) -> np.ndarray:
        nb = N_X + N_U
        tail = slice(-(N_U + N_X), -N_X)
        return np.concatenate([plan.w[nb:], plan.w[tail], plan.w[-N_X:]])
