"""Allocation of the gait FL command: exact inversion, or a QP safety filter (``cbf-qp``).

The law of Eq. (13) asks for the third output derivative v; the *allocation* turns it
into the command U = d varpi / dt. Two implementations share one interface:

* ``exact``: U = Delta^-1 (v - Ma), Eq. (13), as :mod:`tiltcas.model.feedback` computes it;
* ``cbf-qp``: the quadratic program::

      min_U  ||Delta U - (v - Ma)||_W^2 + eps ||U||^2
      s.t.   |U_i| <= U_max,
             h_lo' + gamma h_lo >= 0,  h_lo = s_i varpi_i - varpi_min,
             h_hi' + gamma h_hi >= 0,  h_hi = varpi_max - s_i varpi_i,

  with s_i the required sign of propeller i (Eq. (1): s = (-1, 1, -1, 1)). Since
  varpi_i' = U_i, h' = +-s_i U_i and every constraint is a bound on one U_i: the
  feasible set is a box lo <= U <= hi (:func:`cbf_bounds`), empty only when some
  propeller is already far outside its band (s_i varpi_i < varpi_min - U_max / gamma or
  > varpi_max + U_max / gamma).

**Exactness (two stages).** With eps > 0 the unconstrained minimiser is the ridge
solution (Delta^T W Delta + eps I)^-1 Delta^T W (v - Ma), not the exact FL. The filter
therefore works lexicographically: stage 1 takes the exact U_fl = Delta^-1 (v - Ma) of
the law; if it lies in the box, it *is* the minimiser of the eps = 0 problem (cost 0)
and is returned unchanged, bit for bit. Only otherwise does stage 2 solve the QP above,
where eps > 0 keeps it strictly convex when Delta is (nearly) singular. The price is a
jump of O(eps / sigma_min(Delta)^2) relative at the moment a bound becomes active,
negligible for the default eps = 1e-9 (Delta's singular values are O(0.1-1) here).

**Solvers.** The QP is stated once in cvxpy (DPP, parameters Delta, v - Ma and varpi:
:class:`CvxpyReference`, solved by Clarabel, the reference). OSQP solves it directly,
warm-started (:class:`OsqpAllocator`); DAQP, a dense dual active-set solver, through
CasADi's conic interface (:class:`CasadiAllocator` with ``solver="daqp"``); an exact
active-set enumeration written as an SX Function (:func:`box_qp_function`, the default
of :func:`cbf_qp_function`) runs inside the SX flight's RK4 step; and a few
primal-dual active-set steps warm-started from U_fl, with the enumeration as the
fallback where they fail the KKT check (``solver="pdas"``,
:mod:`tiltcas.allocation.pdas`), run inside the compiled flights
(:mod:`tiltcas.allocation.flight`) and are the exported C
(:mod:`tiltcas.allocation.export`). ``benchmarks/bench_allocation.py`` times them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from tiltcas.allocation.enumeration import box_qp_function, box_qp_level
from tiltcas.allocation.stages import KKT_TOL, N_LIMITS, cbf_bounds_function, qp_back, qp_front
from tiltcas.errors import ParameterError
from tiltcas.model.params import REQUIRED_SIGNS

__all__ = [
    "ALLOCATIONS",
    "CbfLimits",
    "AllocationSolution",
    "N_LIMITS",
    "cbf_bounds_function",
    "cbf_bounds",
    "cbf_inside_function",
    "cbf_qp_function",
    "box_qp_function",
    "box_qp_level",
    "KKT_TOL",
    "STATUS_NAMES",
    "CasadiAllocator",
    "OsqpAllocator",
    "CvxpyReference",
    "qp_matrices",
]

#: The allocation stages a flight can use.
ALLOCATIONS: tuple[str, ...] = ("exact", "cbf-qp")


@dataclass(frozen=True)
class CbfLimits:
    """Bounds and weights of the ``cbf-qp`` allocation.

    Attributes
    ----------
    varpi_min : float
        Lower bound of s_i varpi_i, rad/s (> 0: every propeller stays on its side of zero).
    varpi_max : float
        Upper bound of s_i varpi_i, rad/s (> varpi_min).
    u_max : float
        Bound of |U_i| = |d varpi_i / dt|, rad/s^2 (> 0).
    gamma : float
        Rate of the control-barrier conditions h' + gamma h >= 0, 1/s (> 0).
    weights : tuple of 4 float
        Diagonal of W, the weights of the (phi, theta, psi, Z) tracking residual (> 0).
    eps : float
        Regularisation eps of ||U||^2 in the stage-2 QP, >= 0 (units of W per (rad/s^2)^2).
    """

    varpi_min: float = 30.0
    varpi_max: float = 1000.0
    u_max: float = 2.0e4
    gamma: float = 10.0
    weights: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    eps: float = 1.0e-9

    def __post_init__(self) -> None:
        def finite(name: str, value: object) -> float:
            try:
                x = float(value)  # type: ignore[arg-type]
            except (TypeError, ValueError):
                raise ParameterError(name, value, "a finite number") from None
            if not math.isfinite(x):
                raise ParameterError(name, value, "a finite number")
            return x

        vmin, vmax = finite("varpi_min", self.varpi_min), finite("varpi_max", self.varpi_max)
        if vmin <= 0:
            raise ParameterError("varpi_min", self.varpi_min, "a speed > 0 rad/s")
        if vmax <= vmin:
            raise ParameterError("varpi_max", self.varpi_max, f"a speed > varpi_min = {vmin:g} rad/s")
        if finite("u_max", self.u_max) <= 0:
            raise ParameterError("u_max", self.u_max, "a bound > 0 rad/s^2")
        if finite("gamma", self.gamma) <= 0:
            raise ParameterError("gamma", self.gamma, "a rate > 0 1/s")
        if finite("eps", self.eps) < 0:
            raise ParameterError("eps", self.eps, "a number >= 0")
        try:
            w = tuple(finite(f"weights[{i}]", v) for i, v in enumerate(self.weights))
        except TypeError:
            raise ParameterError("weights", self.weights, "4 positive numbers") from None
        if len(w) != 4 or min(w) <= 0:
            raise ParameterError("weights", self.weights, "4 positive numbers")
        for name, value in (("varpi_min", vmin), ("varpi_max", vmax), ("gamma", float(self.gamma))):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "u_max", float(self.u_max))
        object.__setattr__(self, "eps", float(self.eps))
        object.__setattr__(self, "weights", w)

    def vector(self) -> np.ndarray:
        """[varpi_min, varpi_max, u_max, gamma, eps, w1..w4]: the ``limits`` input of the Functions."""
        return np.array([self.varpi_min, self.varpi_max, self.u_max, self.gamma, self.eps, *self.weights])

    def check_start(self, varpi: np.ndarray) -> None:
        """Raise if a start has some s_i varpi_i outside [varpi_min, varpi_max].

        Parameters
        ----------
        varpi : array (..., 4)
            Initial propeller speeds, rad/s.

        Raises
        ------
        ParameterError
            Naming the first propeller outside the band.
        """
        w = np.asarray(varpi, dtype=float).reshape(-1, 4) * np.asarray(REQUIRED_SIGNS)
        for row in w:
            for i, wi in enumerate(row):
                if not self.varpi_min <= wi <= self.varpi_max:
                    raise ParameterError(
                        f"start varpi{i + 1}",
                        float(wi * REQUIRED_SIGNS[i]),
                        f"s_{i + 1} varpi_{i + 1} in [{self.varpi_min:g}, {self.varpi_max:g}] rad/s "
                        f"(s = {REQUIRED_SIGNS}; the cbf-qp bounds)",
                    )

    def to_dict(self) -> dict:
        """JSON-ready copy."""
        return {
            "varpi_min": self.varpi_min,
            "varpi_max": self.varpi_max,
            "u_max": self.u_max,
            "gamma": self.gamma,
            "weights": list(self.weights),
            "eps": self.eps,
        }


@lru_cache(maxsize=1)
def cbf_inside_function() -> ca.Function:
    """``cbf_inside(u_fl[4], varpi[4], limits[9]) -> inside``: stage 1's test, 1 if U_fl is in the box.

    A NaN U_fl (singular Delta) and an empty box are not inside.
    """
    u, varpi, lim = ca.SX.sym("u_fl", 4), ca.SX.sym("varpi", 4), ca.SX.sym("limits", N_LIMITS)
    lo, hi, _, _ = cbf_bounds_function()(varpi, lim)
    inside = ca.sum1(u >= lo) + ca.sum1(u <= hi) == 8
    return ca.Function("cbf_inside", [u, varpi, lim], [inside], ["u_fl", "varpi", "limits"], ["inside"])


def cbf_bounds(varpi: np.ndarray, limits: CbfLimits) -> tuple[np.ndarray, np.ndarray]:
    """The box lo <= U <= hi of the ``cbf-qp`` constraints at the speeds ``varpi`` (rad/s)."""
    lo, hi, _, _ = cbf_bounds_function()(np.asarray(varpi, float), limits.vector())
    return np.asarray(lo).ravel(), np.asarray(hi).ravel()


def qp_matrices(delta: np.ndarray, rhs: np.ndarray, limits: CbfLimits) -> tuple[np.ndarray, np.ndarray]:
    """Hessian and gradient of the stage-2 objective, 1/2 U^T H U + g^T U (+ const).

    H = 2 (Delta^T W Delta + eps I), g = -2 Delta^T W (v - Ma).
    """
    d = np.asarray(delta, float)
    w = np.asarray(limits.weights)
    h = 2.0 * (d.T @ (w[:, None] * d) + limits.eps * np.eye(4))
    g = -2.0 * d.T @ (w * np.asarray(rhs, float))
    return h, g


@dataclass(frozen=True)
class AllocationSolution:
    """One allocation.

    Attributes
    ----------
    u : ndarray (4,)
        The command U, rad/s^2 (NaN when ``status`` is not a success).
    status : str
        ``"exact"`` (stage 1: U_fl inside the box), ``"solved"`` (stage 2), or a failure:
        ``"infeasible"`` (empty box) or the solver's status.
    active_lo, active_hi : ndarray (4,) of bool
        Which bounds hold with equality (stage 2 only).
    """

    u: np.ndarray
    status: str
    active_lo: np.ndarray
    active_hi: np.ndarray

    @property
    def ok(self) -> bool:
        """Whether a command was found."""
        return self.status in ("exact", "solved")


def _active(
    u: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float = 1e-7
) -> tuple[np.ndarray, np.ndarray]:
    scale = 1.0 + np.maximum(np.abs(lo), np.abs(hi))
    return np.abs(u - lo) <= tol * scale, np.abs(u - hi) <= tol * scale


class _TwoStage:
    """Stage 1 (exact FL inside the box) and the infeasibility check, shared by the solvers."""

    def __init__(self, limits: CbfLimits) -> None:
        self.limits = limits
        self._bounds = cbf_bounds_function()
        self._lim = limits.vector()

    def allocate(
        self, delta: np.ndarray, rhs: np.ndarray, varpi: np.ndarray, u_exact: np.ndarray | None = None
    ) -> AllocationSolution:
        """Two-stage allocation: U_fl if it satisfies every bound, else the QP.

        Parameters
        ----------
        delta : ndarray (4, 4)
            Decoupling matrix of Eq. (12).
        rhs : ndarray (4,)
            v - Ma.
        varpi : ndarray (4,)
            Propeller speeds, rad/s.
        u_exact : ndarray (4,), optional
            Delta^-1 (v - Ma) as the law computed it (default: solved here).

        Returns
        -------
        AllocationSolution
        """
        self._varpi = np.asarray(varpi, float)
        lo, hi, _, _ = (np.asarray(a).ravel() for a in self._bounds(self._varpi, self._lim))
        no = np.zeros(4, dtype=bool)
        if np.any(lo > hi):
            return AllocationSolution(np.full(4, np.nan), "infeasible", no, no)
        if u_exact is None:
            try:
                u_exact = np.linalg.solve(np.asarray(delta, float), np.asarray(rhs, float))
            except np.linalg.LinAlgError:
                u_exact = np.full(4, np.nan)
        u_exact = np.asarray(u_exact, float).ravel()
        if np.all(lo <= u_exact) and np.all(u_exact <= hi):
            return AllocationSolution(u_exact, "exact", no, no)
        return self.solve_qp(delta, rhs, lo, hi)

    def solve_qp(self, delta, rhs, lo, hi) -> AllocationSolution:  # pragma: no cover - abstract
        raise NotImplementedError


class OsqpAllocator(_TwoStage):
    """The stage-2 QP solved by OSQP directly, warm-started from the previous solve.

    Parameters
    ----------
    limits : CbfLimits
    eps_abs, eps_rel : float
        OSQP tolerances (solution polishing is on, so an identified active set gives
        the exact solution of its equality-constrained problem).
    """

    def __init__(self, limits: CbfLimits, eps_abs: float = 1e-9, eps_rel: float = 1e-9) -> None:
        super().__init__(limits)
        import osqp
        import scipy.sparse as sp

        self._triu = np.triu_indices(4)
        # Column-major upper triangle: the order of a CSC matrix's nonzeros.
        rows, cols = self._triu
        order = np.lexsort((rows, cols))
        self._rows, self._cols = rows[order], cols[order]
        p = sp.csc_matrix((np.ones(10), (self._rows, self._cols)), shape=(4, 4))
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=p,
            q=np.zeros(4),
            A=sp.identity(4, format="csc"),
            l=-np.ones(4),
            u=np.ones(4),
            eps_abs=eps_abs,
            eps_rel=eps_rel,
            max_iter=20000,
            polishing=True,
            verbose=False,
            warm_starting=True,
        )

    def solve_qp(self, delta, rhs, lo, hi) -> AllocationSolution:
        """Solve stage 2 on the box [lo, hi]."""
        h, g = qp_matrices(delta, rhs, self.limits)
        self._solver.update(Px=h[self._rows, self._cols], q=g, l=lo, u=hi)
        res = self._solver.solve(raise_error=False)
        status = str(res.info.status)
        if status != "solved" or not np.all(np.isfinite(res.x)):
            no = np.zeros(4, dtype=bool)
            return AllocationSolution(np.full(4, np.nan), status, no, no)
        u = np.clip(np.asarray(res.x, float), lo, hi)
        return AllocationSolution(u, "solved", *_active(u, lo, hi))


@lru_cache(maxsize=8)
def cbf_qp_function(solver: str = "enum") -> ca.Function:
    """The two-stage ``cbf-qp`` allocation as one CasADi Function.

    Parameters
    ----------
    solver : str
        ``"enum"`` (default): the exact active-set enumeration :func:`box_qp_function`,
        an SX Function (maps, generates C, branch-free); ``"tiered"``: the same
        enumeration level by level with an early exit (:mod:`tiltcas.allocation.tiered`,
        an MX Function whose generated C skips the levels it does not need); ``"pdas"``:
        a few primal-dual active-set steps warm-started from U_fl, with the tiered
        enumeration as the fallback where their result fails its KKT check
        (:mod:`tiltcas.allocation.pdas`, MX; the compiled flights' and the exported C's
        solver); or a CasADi conic plugin (``"daqp"``, ``"qrqp"``, ``"osqp"``), an MX
        Function around it.

    Returns
    -------
    casadi.Function
        ``cbf_qp_allocation(u_fl[4], delta[4x4], rhs[4], varpi[4], limits[9]) ->
        (u[4], flags[13])``. ``u`` is U_fl when it satisfies the bounds, else the QP's
        solution; NaN when the box is empty or the result fails the KKT check.
        ``flags``: active lower bounds (4), active upper bounds (4), the kind of each
        active bound (4: 0 CBF, 1 U_max), then a status code: 0 exact, 1 QP solved,
        2 infeasible, 3 solver failure (:data:`STATUS_NAMES`).
    """
    if solver == "pdas":
        from tiltcas.allocation.pdas import cbf_qp_pdas_function

        return cbf_qp_pdas_function()
    sym = ca.SX.sym if solver == "enum" else ca.MX.sym
    u_fl, delta = sym("u_fl", 4), sym("delta", 4, 4)
    rhs, varpi, lim = sym("rhs", 4), sym("varpi", 4), sym("limits", N_LIMITS)
    h, g, lo_s, hi_s, mid, lo, hi, kind_lo, kind_hi, infeasible, inside = qp_front(
        u_fl, delta, rhs, varpi, lim
    )
    if solver == "enum":
        u_qp, _ = box_qp_function()(h, g, lo_s, hi_s)
    elif solver == "tiered":
        from tiltcas.allocation.tiered import box_qp_tiered_function

        # Stage 2 only when needed (short-circuit): U_fl inside the box, or an empty box,
        # decide the status below whatever u_qp is.
        skip = ca.logic_or(infeasible, inside)
        u_qp = ca.if_else(skip, mid, box_qp_tiered_function()(h, g, lo_s, hi_s)[0], True)
    else:
        opts: dict = {"error_on_fail": False}
        if solver == "qrqp":
            opts.update({"print_iter": False, "print_header": False, "max_iter": 100})
        elif solver == "osqp":
            opts.update({"osqp": {"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10, "polish": True}})
        qp = ca.conic(
            f"cbf_qp_{solver}", solver, {"h": ca.Sparsity.dense(4, 4), "a": ca.Sparsity(0, 4)}, opts
        )
        u_qp = qp(h=h, g=g, lbx=lo_s, ubx=hi_s)["x"]
    u, flags = qp_back(u_fl, u_qp, h, g, lo, hi, kind_lo, kind_hi, infeasible, inside)
    return ca.Function(
        "cbf_qp_allocation",
        [u_fl, delta, rhs, varpi, lim],
        [u, flags],
        ["u_fl", "delta", "rhs", "varpi", "limits"],
        ["u", "flags"],
    )


#: Status names of the codes in the ``flags`` output of :func:`cbf_qp_function`.
STATUS_NAMES: tuple[str, ...] = ("exact", "solved", "infeasible", "solver_failure")


class CasadiAllocator(_TwoStage):
    """The stage-2 QP solved by a CasADi conic plugin (the in-graph and C path).

    Parameters
    ----------
    limits : CbfLimits
    solver : str
        ``"enum"`` (default, :func:`box_qp_function`) or a conic plugin (``"daqp"``, ...).
    """

    def __init__(self, limits: CbfLimits, solver: str = "enum") -> None:
        super().__init__(limits)
        self._fn = cbf_qp_function(solver)

    def allocate(self, delta, rhs, varpi, u_exact=None) -> AllocationSolution:
        """The whole two-stage allocation in the CasADi Function (see :class:`_TwoStage`)."""
        if u_exact is None:
            try:
                u_exact = np.linalg.solve(np.asarray(delta, float), np.asarray(rhs, float))
            except np.linalg.LinAlgError:
                u_exact = np.full(4, np.nan)
        u, flags = self._fn(u_exact, np.asarray(delta, float), np.asarray(rhs, float), varpi, self._lim)
        return self._solution(u, flags)

    @staticmethod
    def _solution(u, flags) -> AllocationSolution:
        f = np.asarray(flags).ravel()
        status = STATUS_NAMES[int(f[12])]
        return AllocationSolution(np.asarray(u).ravel(), status, f[0:4] > 0.5, f[4:8] > 0.5)


#: Clarabel's tolerances for the reference: the objective is O(1e6) at the bounds, so
#: its default relative gap (1e-8) leaves U a few 1e-4 rad/s^2 off an active bound.
CLARABEL_TOLERANCES = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "max_iter": 200}


class CvxpyReference(_TwoStage):
    """The stage-2 QP written once in cvxpy (DPP), the reference formulation.

    The problem has parameters Delta, v - Ma and varpi; the bounds are written as the
    constraints of the issue (|U_i| <= U_max and the two CBF conditions per propeller),
    not as the precomputed box, and infeasibility is left to the solver to detect.

    Parameters
    ----------
    limits : CbfLimits
    solver : str
        cvxpy solver name (default ``"CLARABEL"``, an interior-point method, independent
        of the other paths), run at tight tolerances.
    """

    def __init__(self, limits: CbfLimits, solver: str = "CLARABEL") -> None:
        super().__init__(limits)
        import cvxpy as cp

        self.solver = solver
        self.u = cp.Variable(4, name="U")
        self.delta = cp.Parameter((4, 4), name="Delta")
        self.rhs = cp.Parameter(4, name="v_minus_Ma")
        self.varpi = cp.Parameter(4, name="varpi")
        s = np.asarray(REQUIRED_SIGNS, float)
        sw = np.sqrt(np.asarray(limits.weights))
        lim = limits
        objective = cp.sum_squares(cp.multiply(sw, self.delta @ self.u - self.rhs))
        if lim.eps > 0:
            objective = objective + lim.eps * cp.sum_squares(self.u)
        h_lo = cp.multiply(s, self.varpi) - lim.varpi_min  # h = s varpi - varpi_min
        h_hi = lim.varpi_max - cp.multiply(s, self.varpi)  # h = varpi_max - s varpi
        self.constraints = [
            cp.abs(self.u) <= lim.u_max,
            cp.multiply(s, self.u) + lim.gamma * h_lo >= 0,  # h' = s U
            -cp.multiply(s, self.u) + lim.gamma * h_hi >= 0,  # h' = -s U
        ]
        self.problem = cp.Problem(cp.Minimize(objective), self.constraints)

    def solve_qp(self, delta, rhs, lo=None, hi=None) -> AllocationSolution:
        """Solve stage 2 with cvxpy (``lo``, ``hi`` unused: the constraints are its own)."""
        import cvxpy as cp

        self.delta.value = np.asarray(delta, float)
        self.rhs.value = np.asarray(rhs, float)
        self.varpi.value = np.asarray(self._varpi, float)
        no = np.zeros(4, dtype=bool)
        try:
            opts = CLARABEL_TOLERANCES if self.solver == "CLARABEL" else {}
            self.problem.solve(solver=self.solver, **opts)
        except cp.error.SolverError as exc:
            return AllocationSolution(np.full(4, np.nan), f"solver_error: {exc}", no, no)
        status = self.problem.status
        if status in ("infeasible", "infeasible_inaccurate"):
            return AllocationSolution(np.full(4, np.nan), "infeasible", no, no)
        if status != "optimal":
            return AllocationSolution(np.full(4, np.nan), status, no, no)
        u = np.asarray(self.u.value, float)
        lo_b, hi_b = cbf_bounds(self._varpi, self.limits)
        return AllocationSolution(u, "solved", *_active(u, lo_b, hi_b, 1e-6))

    def allocate(self, delta, rhs, varpi, u_exact=None) -> AllocationSolution:
        """Two-stage allocation; the empty box is detected by the solver, not beforehand."""
        self._varpi = np.asarray(varpi, float)
        lo, hi = cbf_bounds(varpi, self.limits)
        if u_exact is None:
            try:
                u_exact = np.linalg.solve(np.asarray(delta, float), np.asarray(rhs, float))
            except np.linalg.LinAlgError:
                u_exact = np.full(4, np.nan)
        if np.all(lo <= u_exact) and np.all(u_exact <= hi):
            no = np.zeros(4, dtype=bool)
            return AllocationSolution(np.asarray(u_exact, float), "exact", no, no)
        return self.solve_qp(delta, rhs)
