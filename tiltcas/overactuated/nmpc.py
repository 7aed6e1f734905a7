"""Nonlinear MPC of the eight-input tilt-rotor: multiple shooting with CasADi.

Formulation (scaled variables, ``w~ = w / w_hover``, ``u~_w = (d w/dt) / w_rate_max``)::

    min   1/2 sum_k ||r(x_k, u_k)||^2 + 1/2 c_N ||r_N(x_N)||^2
    s.t.  x_0 = x(t)                                  (measured state)
          x_{k+1} = Phi(x_k, u_k)                     (RK4, ``substeps`` per interval)
          w_i sign pattern and speed limits, |alpha_i| <= alpha_max,
          |d alpha_i/dt| <= alpha_rate_max, |d w_i/dt| <= w_rate_max

with the residual r = [sqrt(q) * (p, v, e_R, omega, s_i w~_i - 1, alpha), sqrt(r_u) * u~]
(e_R = 1/2 vee(R^T - R), R_d = I; s_i the required signs) and r_N its state part.
The prediction model Phi integrates :func:`prediction_plant` (26 states, 8 inputs): the
paper's eight-input model of :mod:`tiltcas.overactuated.model` by default; with
``design="rigid"`` the eight-input plant of :func:`tiltcas.overactuated.plant.build_oa_plant`
on the nominal vehicle with Euler's equation and, for J_r > 0, the rotors' gyroscopic and
reaction torques about their tilted axes (the NMPC needs no relative degree, so h' stays
in: the prediction has every term the rigid plant has, without its limits and errors).

Solvers (:attr:`NMPCConfig.solver`):

``ipopt``
    interior point with the exact Hessian, to convergence (the reference solution);
``sqp``
    ``sqpmethod`` with OSQP as QP solver and the Gauss-Newton Hessian
    ``lam_f J_r^T J_r`` (given through ``hess_lag``), to convergence;
``rti``
    the same SQP, one iteration per sample (real-time iteration), warm-started from
    the shifted previous solution; the first sample is solved to convergence.

Faults: a solve whose status is not accepted, whose primal residual exceeds
:data:`FEASIBILITY_TOL` (an infeasible QP inside ``sqpmethod`` only shows there), or whose
solution is not finite, is reported (``Command.ok = False`` with the status) and the command falls back to
the next input of the last accepted plan (shifted); :class:`~.simulate.SampledLoop`
stops the flight with ``solver_failure`` after ``MAX_FALLBACKS`` failures in a row.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.model.params import REQUIRED_SIGNS, Vehicle
from tiltcas.overactuated.config import NMPCConfig
from tiltcas.overactuated.fl import attitude_error
from tiltcas.overactuated.model import N_U, N_X, build_oa_model
from tiltcas.overactuated.simulate import Command

__all__ = ["NMPC", "ACCEPTED_STATUS", "FEASIBILITY_TOL", "NLP_SOLVERS", "prediction_plant"]

#: The solvers :class:`NMPC` itself builds (through ``casadi.nlpsol``). The real-time
#: iterations ``rti_hpipm`` and ``rti_condensed`` are their own classes:
#: :class:`~.nmpc_hpipm.StructuredRTI` and :class:`~.nmpc_condensed.CondensedRTI`.
NLP_SOLVERS: tuple[str, ...] = ("ipopt", "sqp", "rti")

#: Solver statuses accepted as a usable solution, per solver setting.
ACCEPTED_STATUS: dict[str, tuple[str, ...]] = {
    "ipopt": ("Solve_Succeeded", "Solved_To_Acceptable_Level"),
    "sqp": ("Solve_Succeeded",),
    "rti": ("Solve_Succeeded", "Maximum_Iterations_Exceeded"),
    "rti_hpipm": ("Solve_Succeeded",),
    "rti_condensed": ("Solve_Succeeded",),
}

#: Largest primal residual (shooting defects and bound violations, scaled units) of an
#: accepted solution. The solver status alone does not reveal an infeasible QP inside
#: ``sqpmethod`` (it then reports the iteration limit); RTI returns a one-step iterate whose
#: defects are of second order in the step, hence its looser bound.
FEASIBILITY_TOL: dict[str, float] = {
    "ipopt": 1e-6,
    "sqp": 1e-5,
    "rti": 1e-2,
    "rti_hpipm": 1e-2,
    "rti_condensed": 1e-2,
}


def prediction_plant(vehicle: Vehicle, design: str = "paper", rotor_inertia: float = 0.0) -> ca.Function:
    """The NMPC's prediction model ``(x[26], u[8]) -> xdot``, on a design model.

    Parameters
    ----------
    vehicle : Vehicle
        Nominal parameters.
    design : str
        ``"paper"``: :func:`~.model.build_oa_model`'s plant (Eq. (4)). ``"rigid"``:
        :func:`~.plant.build_oa_plant` of ``PlantOptions("rigid", rotor_inertia)``
        (Euler's equation, the rotors' gyroscopic torque omega x h and the rate h').
    rotor_inertia : float
        J_r of each rotor, kg m^2 (rigid design only).

    Returns
    -------
    casadi.Function

    Raises
    ------
    ParameterError
        As :func:`~.model.build_oa_model` (unknown design, bad rotor inertia).
    """
    model = build_oa_model(vehicle, design, rotor_inertia)  # validates the design
    if design == "paper":
        return model.plant
    from tiltcas.flight.vehicles import PlantOptions
    from tiltcas.overactuated.plant import build_oa_plant

    return build_oa_plant(vehicle, PlantOptions("rigid", model.rotor_inertia))


def _check_memory(horizon: int) -> None:
    """Refuse a horizon whose problem would not fit in memory, before building it."""
    from tiltcas.budget import check, nmpc_estimate

    check(nmpc_estimate(horizon, N_X, N_U, 1.0, 1.0))


@dataclass
class Plan:
    """The last accepted primal-dual solution (for warm start and fallback)."""

    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    used: int = 0  # how many of its inputs have been applied since it was computed
    extra: dict = field(default_factory=dict)


class NMPC:
    """Multiple-shooting NMPC, built once for one vehicle and configuration.

    Parameters
    ----------
    vehicle : Vehicle
    config : NMPCConfig, optional
        Default :class:`NMPCConfig`.
    compiled : bool
        For the ``sqp`` and ``rti`` solvers: generate C for the constraint Jacobian and
        the Gauss-Newton Hessian and load them through :mod:`tiltcas.codegen` (cached
        in its build directory; needs a C compiler). Ipopt always runs the CasADi VM.
    design : str
        Design model of the prediction (:func:`prediction_plant`): ``"paper"`` or ``"rigid"``.
    rotor_inertia : float
        J_r of the rigid design model, kg m^2.

    Attributes
    ----------
    sample_time : float
        Closed-loop sample time (= ``config.sample_time``), s.
    solver : casadi.Function
        The NLP solver.

    Raises
    ------
    BudgetError
        Before anything is built, if the horizon would not fit in memory
        (:func:`tiltcas.budget.nmpc_estimate` against the default memory limit).
    ParameterError
        Before anything is built, if ``config.solver`` is not one of
        :data:`NLP_SOLVERS` (``rti_hpipm`` and ``rti_condensed`` are built by their own
        classes: this one would otherwise build another solver than the one asked for).
    """

    def __init__(
        self,
        vehicle: Vehicle = Vehicle(),
        config: NMPCConfig | None = None,
        compiled: bool = False,
        design: str = "paper",
        rotor_inertia: float = 0.0,
    ) -> None:
        config = NMPCConfig() if config is None else config
        if not isinstance(config, NMPCConfig):
            raise ParameterError("config", type(config).__name__, "an NMPCConfig")
        _check_memory(config.horizon)
        self._prediction = prediction_plant(vehicle, design, rotor_inertia)
        self.design, self.rotor_inertia = design, float(rotor_inertia)
        self.vehicle, self.config, self.compiled = vehicle, config, bool(compiled)
        self.sample_time = config.sample_time
        lim = config.limits
        self.w_hover = config.hover_w(vehicle)
        self.x_scale = np.ones(N_X)
        self.x_scale[18:22] = self.w_hover
        self.u_scale = np.r_[np.full(4, lim.w_rate_max), np.ones(4)]
        self._build()
        self._plan: Plan | None = None

    # ------------------------------------------------------------------ building
    def _scaled_dynamics(self) -> ca.Function:
        xs, us = ca.SX.sym("x", N_X), ca.SX.sym("u", N_U)
        sx, su = ca.DM(self.x_scale), ca.DM(self.u_scale)
        f = self._prediction(xs * sx, us * su) / sx
        fc = ca.Function("nmpc_ode", [xs, us], [f])
        h = self.config.sample_time / self.config.substeps
        x = xs
        for _ in range(self.config.substeps):
            k1 = fc(x, us)
            k2 = fc(x + h / 2 * k1, us)
            k3 = fc(x + h / 2 * k2, us)
            k4 = fc(x + h * k3, us)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function("nmpc_phi", [xs, us], [x], ["x", "u"], ["x_next"])

    def _residual(self, x: ca.SX, u: ca.SX | None) -> ca.SX:
        c = self.config
        R = ca.reshape(x[6:15], 3, 3)
        signs = ca.DM(REQUIRED_SIGNS)
        parts = [
            ca.sqrt(ca.DM(c.q_position)) * x[0:3],
            ca.sqrt(ca.DM(c.q_velocity)) * x[3:6],
            ca.sqrt(ca.DM(c.q_attitude)) * attitude_error(R),
            ca.sqrt(ca.DM(c.q_rate)) * x[15:18],
            np.sqrt(c.q_thrust) * (signs * x[18:22] - 1.0),
            np.sqrt(c.q_alpha) * x[22:26],
        ]
        if u is not None:
            parts += [np.sqrt(c.r_w_rate) * u[0:4], np.sqrt(c.r_alpha_rate) * u[4:8]]
        return ca.vertcat(*parts)

    def _formulate(self) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
        """The NLP of the module docstring; sets the bounds and sizes.

        Returns
        -------
        w, x0, f, g, r : casadi.SX
            Decision variables ``[X0 U0 X1 ... X_N]``, measured state (parameter), cost,
            constraints ``[X0 - x0, Phi(X_k, U_k) - X_{k+1} ...]`` and the stacked
            least-squares residual (``f = 1/2 ||r||^2``).
        """
        c, lim = self.config, self.config.limits
        n = c.horizon
        phi = self._scaled_dynamics()
        X = [ca.SX.sym(f"x{k}", N_X) for k in range(n + 1)]
        U = [ca.SX.sym(f"u{k}", N_U) for k in range(n)]
        x0 = ca.SX.sym("x0", N_X)
        w_parts, g_parts, res = [], [X[0] - x0], []
        for k in range(n):
            w_parts += [X[k], U[k]]
            g_parts.append(phi(X[k], U[k]) - X[k + 1])
            res.append(self._residual(X[k], U[k]))
        w_parts.append(X[n])
        res.append(np.sqrt(c.terminal_factor) * self._residual(X[n], None))
        w = ca.vertcat(*w_parts)
        g = ca.vertcat(*g_parts)
        r = ca.vertcat(*res)
        f = 0.5 * ca.sumsqr(r)
        self.n_w, self.n_g = w.numel(), g.numel()
        # Bounds (scaled variables).
        w_lo, w_hi = lim.w_bounds()
        x_lb, x_ub = np.full(N_X, -np.inf), np.full(N_X, np.inf)
        x_lb[18:22], x_ub[18:22] = w_lo / self.w_hover, w_hi / self.w_hover
        x_lb[22:26], x_ub[22:26] = -lim.alpha_max, lim.alpha_max
        u_lb = np.r_[np.full(4, -1.0), np.full(4, -lim.alpha_rate_max)]
        u_ub = -u_lb
        lbw, ubw = [], []
        for _k in range(n):
            lbw += [x_lb, u_lb]
            ubw += [x_ub, u_ub]
        lbw.append(x_lb)
        ubw.append(x_ub)
        self.lbw, self.ubw = np.concatenate(lbw), np.concatenate(ubw)
        # The initial state is fixed by the equality X0 = x0; do not let its bounds make
        # the QP infeasible when the measured state is (slightly) outside them.
        self.lbw[:N_X], self.ubw[:N_X] = -np.inf, np.inf
        self._idx_u0 = np.arange(N_X, N_X + N_U)
        self._lbg = np.zeros(self.n_g)
        self._g = ca.Function("nmpc_g", [w, x0], [g])
        return w, x0, f, g, r

    def _build(self) -> None:
        c = self.config
        if c.solver not in NLP_SOLVERS:
            raise ParameterError(
                "solver",
                c.solver,
                f"one of {', '.join(NLP_SOLVERS)} for NMPC; build 'rti_hpipm' with StructuredRTI "
                "(tiltcas.overactuated.nmpc_hpipm) and 'rti_condensed' with CondensedRTI "
                "(tiltcas.overactuated.nmpc_condensed)",
            )
        n = c.horizon
        w, x0, f, g, r = self._formulate()
        nlp = {"x": w, "p": x0, "f": f, "g": g}
        if c.solver == "ipopt":
            opts = {
                "ipopt": {
                    "print_level": 0,
                    "max_iter": c.max_iter,
                    "tol": 1e-8,
                    "warm_start_init_point": "yes",
                    "mu_init": 1e-3,
                    "sb": "yes",
                },
                "print_time": False,
                "error_on_fail": False,
            }
            self.solver = ca.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)
        else:
            lam_f = ca.SX.sym("lam_f")
            lam_g = ca.SX.sym("lam_g", self.n_g)
            jr = ca.jacobian(r, w)
            hess = ca.Function(
                "nmpc_gn_hess",
                [w, x0, lam_f, lam_g],
                [lam_f * (jr.T @ jr)],
                ["x", "p", "lam_f", "lam_g"],
                ["hess"],
                {"cse": True},
            )
            jac_fg = ca.Function(
                "nmpc_jac_fg",
                [w, x0],
                [f, ca.gradient(f, w), g, ca.jacobian(g, w)],
                ["x", "p"],
                ["f", "grad_f_x", "g", "jac_g_x"],
                {"cse": True},
            )
            extra = {"hess_lag": hess}
            if self.compiled:
                from tiltcas import codegen

                opts_cc = codegen.CompilerOptions(flags=("-O1", "-fPIC", "-shared"))
                art = codegen.build([jac_fg, hess], f"tiltcas_nmpc_n{n}", opts_cc)
                extra = {"hess_lag": art.load("nmpc_gn_hess"), "jac_fg": art.load("nmpc_jac_fg")}
            osqp_opts = {
                "verbose": False,
                "eps_abs": c.qp_tol,
                "eps_rel": c.qp_tol,
                "max_iter": 4000,
                "polish": False,
            }
            opts = {
                **extra,
                "qpsol": "osqp",
                "max_iter": 1 if c.solver == "rti" else c.max_iter,
                "qpsol_options": {"osqp": osqp_opts, "error_on_fail": False},
                "print_header": False,
                "print_iteration": False,
                "print_status": False,
                "print_time": False,
                "error_on_fail": False,
                "max_iter_ls": 0,
                "tol_pr": 1e-6,
                "tol_du": 1e-6,
            }
            self.solver = ca.nlpsol(f"nmpc_{c.solver}", "sqpmethod", nlp, opts)
            if c.solver == "rti":
                opts_full = dict(opts, max_iter=c.max_iter)
                self._first = ca.nlpsol("nmpc_rti_init", "sqpmethod", nlp, opts_full)

    # ------------------------------------------------------------------ running
    def reset(self) -> None:
        """Forget the last plan (call before a new flight)."""
        self._plan = None

    def _guess(self, xs: np.ndarray) -> np.ndarray:
        n = self.config.horizon
        blocks = []
        for _ in range(n):
            blocks += [xs, np.zeros(N_U)]
        blocks.append(xs)
        return np.concatenate(blocks)

    def _shifted_plan(self, plan: Plan) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nb = N_X + N_U
        # [X1 U1 ... X_N] + [U_{N-1}] + [X_N]: drop the first stage, repeat the last.
        tail = slice(-(N_U + N_X), -N_X)
        w = np.concatenate([plan.w[nb:], plan.w[tail], plan.w[-N_X:]])
        lam_x = np.concatenate([plan.lam_x[nb:], plan.lam_x[tail], plan.lam_x[-N_X:]])
        lam_g = np.concatenate([plan.lam_g[:N_X], plan.lam_g[2 * N_X :], plan.lam_g[-N_X:]])
        return w, lam_x, lam_g

    def _fallback(self) -> np.ndarray | None:
        """The next input of the last accepted plan, in physical units (None if exhausted)."""
        plan = self._plan
        if plan is None or plan.used >= self.config.horizon:
            return None
        k = plan.used
        nb = N_X + N_U
        u = plan.w[k * nb + N_X : k * nb + nb] * self.u_scale
        plan.used += 1
        return u

    def command(self, t: float, x: np.ndarray) -> Command:
        """Solve the NLP at the measured state and return the first input.

        Parameters
        ----------
        t : float
            Time, s (unused by this time-invariant problem; kept for the loop interface).
        x : ndarray (26,)
            Measured plant state.

        Returns
        -------
        Command
        """
        xs = np.asarray(x, float) / self.x_scale
        first = self._plan is None
        if first:
            w0, lam_x0, lam_g0 = self._guess(xs), np.zeros(self.n_w), np.zeros(self.n_g)
        else:
            w0, lam_x0, lam_g0 = self._shifted_plan(self._plan)
        solver = self._first if (first and self.config.solver == "rti") else self.solver
        t0 = time.perf_counter()
        try:
            sol = solver(
                x0=w0,
                lam_x0=lam_x0,
                lam_g0=lam_g0,
                p=xs,
                lbx=self.lbw,
                ubx=self.ubw,
                lbg=self._lbg,
                ubg=self._lbg,
            )
            status = str(solver.stats().get("return_status", "unknown"))
        except RuntimeError as exc:  # a plugin raising despite error_on_fail=False
            sol, status = None, f"exception: {str(exc).strip().splitlines()[-1][-120:]}"
        ms = 1e3 * (time.perf_counter() - t0)
        accepted = ACCEPTED_STATUS[
            self.config.solver
            if not first
            else ("sqp" if self.config.solver == "rti" else self.config.solver)
        ]
        if first and self.config.solver == "rti":
            accepted = ACCEPTED_STATUS["rti"]  # converged or iteration-limited init is usable
        if sol is not None:
            wv = np.asarray(sol["x"]).ravel()
            u = wv[self._idx_u0] * self.u_scale
            residual = self.primal_residual(wv, xs)
            ok = (
                status in accepted
                and np.isfinite(residual)
                and residual <= FEASIBILITY_TOL[self.config.solver]
            )
            if status in accepted and not ok:
                status = f"{status} (primal residual {residual:.3g})"
        else:
            ok, u = False, None
        if ok:
            self._plan = Plan(wv, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel(), used=1)
            return Command(u, True, status, ms)
        return Command(self._fallback(), False, status, ms)

    def primal_residual(self, wv: np.ndarray, xs: np.ndarray) -> float:
        """Largest shooting defect or bound violation of a solution (scaled units)."""
        with np.errstate(invalid="ignore"):
            g = np.abs(np.asarray(self._g(wv, xs)).ravel())
            bound = np.maximum(self.lbw - wv, wv - self.ubw)
            return float(max(np.max(g), np.max(bound), 0.0)) if np.all(np.isfinite(wv)) else np.inf

    def solve_once(self, x: np.ndarray) -> tuple[np.ndarray, str, np.ndarray]:
        """Solve from a cold start at ``x`` (for tests): (first input, status, trajectory).

        Returns
        -------
        u0 : ndarray (8,)
            First input, physical units.
        status : str
        states : ndarray (N + 1, 26)
            Predicted states, physical units.
        """
        self.reset()
        cmd = self.command(0.0, x)
        nb = N_X + N_U
        wv = self._plan.w if self._plan is not None else np.full(self.n_w, np.nan)
        states = np.array([wv[k * nb : k * nb + N_X] * self.x_scale for k in range(self.config.horizon + 1)])
        return cmd.u, cmd.status, states
