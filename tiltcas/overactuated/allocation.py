"""Control allocation of the over-actuated FL law: y''' = Delta u + b must equal v.

Three allocations of the eight inputs u = [d w/dt (4), d alpha/dt (4)]:

* **minimum norm** :func:`min_norm`: u = W^-1/2 pinv(Delta W^-1/2) (v - b); with W = I
  the Moore-Penrose pseudo-inverse of the authors (Section 6.3);
* **weighted**: the same with a diagonal W > 0;
* **bounded** :class:`QPAllocator`: the quadratic program, solved with OSQP,

      min_u  1/2 u~^T W~ u~      s.t.  Delta D u~ = v - b,   l <= u~ <= h,

  in the balanced variables u~ = D^-1 u, D = diag(w_hover I_4, I_4) (W~ = D W D), with
  the box l, h the intersection of the rate limits and of the state limits reached
  after one sample (tilt range |alpha + T u_alpha| <= alpha_max, propeller signs and
  speeds w_lo <= w + T u_w <= w_hi, see :class:`~.config.AllocationLimits`).

Faults: if OSQP does not report ``solved`` for the equality QP (e.g. the box makes
v - b unreachable: primal infeasible), the allocator solves the always-feasible soft
problem min 1/2 u~^T W~ u~ + rho/2 ||Delta D u~ - (v - b)||^2 on the same box and
reports status ``soft:<status>``; if that fails too (or returns NaN) the command is
None with the status, and the sampled loop applies its fallback
(:data:`~.simulate.MAX_FALLBACKS`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp

from tiltcas.errors import ParameterError
from tiltcas.model.params import Vehicle
from tiltcas.overactuated.config import AllocationLimits, OAGains
from tiltcas.overactuated.fl import build_oa_feedback
from tiltcas.overactuated.model import N_U
from tiltcas.overactuated.simulate import Command

__all__ = ["min_norm", "input_scale", "QPAllocator", "QPFLController", "SOFT_PENALTY"]

#: Penalty rho of the soft fallback problem (on balanced units).
SOFT_PENALTY: float = 1.0e6


def input_scale(vehicle: Vehicle) -> np.ndarray:
    """D: the balancing scale of the inputs, [w_hover (4), 1 (4)]."""
    w_hover = vehicle.m * vehicle.g / (4.0 * vehicle.Kf)
    return np.r_[np.full(4, w_hover), np.ones(4)]


def min_norm(delta: np.ndarray, rhs: np.ndarray, weights: Sequence[float] | None = None) -> np.ndarray:
    """Weighted minimum-norm solution of Delta u = rhs.

    Parameters
    ----------
    delta : ndarray (n_y, 8)
        Decoupling matrix, full row rank.
    rhs : ndarray (n_y,)
        v - b.
    weights : sequence of 8 float, optional
        Diagonal of W > 0 (default 1: the Moore-Penrose pseudo-inverse).

    Returns
    -------
    ndarray (8,)
        argmin u^T W u subject to Delta u = rhs.
    """
    w = np.ones(delta.shape[1]) if weights is None else np.asarray(weights, float)
    if w.shape != (delta.shape[1],) or np.any(~np.isfinite(w)) or np.any(w <= 0):
        raise ParameterError("weights", w.tolist(), f"{delta.shape[1]} finite positive weights")
    s = 1.0 / np.sqrt(w)
    return s * np.linalg.lstsq(delta * s, rhs, rcond=None)[0]


def _dense_csc(n_rows: int, n_cols: int, diag_block: bool = False) -> sp.csc_matrix:
    """A CSC matrix whose pattern holds every entry of a dense block (zeros kept)."""
    indices = np.tile(np.arange(n_rows), n_cols)
    indptr = np.arange(0, n_rows * n_cols + 1, n_rows)
    return sp.csc_matrix((np.ones(n_rows * n_cols), indices, indptr), shape=(n_rows, n_cols))


class QPAllocator:
    """Bounded allocation by OSQP (set up once, matrices updated per call).

    Parameters
    ----------
    n_y : int
        Number of outputs (rows of Delta).
    vehicle : Vehicle
    limits : AllocationLimits, optional
        Default :class:`AllocationLimits`.
    weights : sequence of 8 float, optional
        Diagonal of W~ on the balanced inputs u~ = D^-1 u (default 1: each input
        measured in 1/s, the d w/dt per w_hover and d alpha/dt in rad/s).
    sample_time : float
        T, over which the state limits are projected onto the rates, s.
    tol : float
        OSQP absolute and relative tolerance.
    """

    def __init__(
        self,
        n_y: int,
        vehicle: Vehicle = Vehicle(),
        limits: AllocationLimits | None = None,
        weights: Sequence[float] | None = None,
        sample_time: float = 1e-3,
        tol: float = 1e-7,
    ) -> None:
        limits = AllocationLimits() if limits is None else limits
        self.n_y, self.limits, self.T = int(n_y), limits, float(sample_time)
        self.D = input_scale(vehicle)
        w = np.ones(N_U) if weights is None else np.asarray(weights, float)
        if w.shape != (N_U,) or np.any(~np.isfinite(w)) or np.any(w <= 0):
            raise ParameterError("weights", w.tolist(), "8 finite positive weights")
        self.W = w
        self._settings = {
            "verbose": False,
            "eps_abs": tol,
            "eps_rel": tol,
            "polishing": True,
            "max_iter": 20000,
        }
        n = N_U
        self._a_pattern = sp.vstack([_dense_csc(self.n_y, n), sp.eye(n)], format="csc")
        self._p_pattern = sp.triu(_dense_csc(n, n), format="csc")
        self.reset()
        self._triu = np.triu_indices(n)
        self._w_bounds = limits.w_bounds()  # the limits are frozen: once
        self._ones = np.ones((1, n))

    def reset(self) -> None:
        """Set both OSQP solvers up afresh: each flight starts from the same solver state.

        OSQP keeps its last iterate (warm start) and its adapted step size rho between
        solves, so without this a flight's commands depended on the flights the same
        allocator had solved before (within the tolerance, but enough to move a metric such
        as the tilt travel of a flight from another start).
        """
        n, settings = N_U, self._settings
        # Copies of the patterns: OSQP's setup may scale the arrays it is given in place, and
        # its scaling (fixed at setup, from these values) must be the same at every reset.
        self._hard = osqp.OSQP()
        self._hard.setup(
            sp.diags(self.W, format="csc"),
            np.zeros(n),
            self._a_pattern.copy(),
            -np.ones(self.n_y + n),
            np.ones(self.n_y + n),
            **settings,
        )
        self._soft = osqp.OSQP()
        self._soft.setup(
            self._p_pattern.copy(), np.zeros(n), sp.eye(n, format="csc"), -np.ones(n), np.ones(n), **settings
        )

    def box(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on u~ at state x: rate limits intersected with the one-sample state limits."""
        lim, T, D = self.limits, self.T, self.D
        w, alpha = x[18:22], x[22:26]
        w_lo, w_hi = self._w_bounds
        lo, hi = np.empty(N_U), np.empty(N_U)
        with np.errstate(invalid="ignore"):
            np.maximum(-lim.w_rate_max, (w_lo - w) / T, out=lo[:4])
            np.maximum(-lim.alpha_rate_max, (-lim.alpha_max - alpha) / T, out=lo[4:])
            np.minimum(lim.w_rate_max, (w_hi - w) / T, out=hi[:4])
            np.minimum(lim.alpha_rate_max, (lim.alpha_max - alpha) / T, out=hi[4:])
        lo, hi = lo / D, hi / D
        # A state already beyond a limit: allow only the move back towards the range.
        lo = np.minimum(lo, np.where(hi < lo, hi, lo))
        return lo, np.maximum(hi, lo)

    def solve(self, delta: np.ndarray, rhs: np.ndarray, x: np.ndarray) -> tuple[np.ndarray | None, str]:
        """Allocate: the input u (physical units) and the status.

        Parameters
        ----------
        delta : ndarray (n_y, 8)
        rhs : ndarray (n_y,)
            v - b.
        x : ndarray (26,)
            State (for the state limits).

        Returns
        -------
        u : ndarray (8,) or None
            None when neither the hard nor the soft problem was solved.
        status : str
            ``solved``, ``soft:<hard status>`` or ``failed:<hard>/<soft>``.
        """
        delta_s = np.asarray(delta, float) * self.D
        rhs = np.asarray(rhs, float).ravel()
        lo, hi = self.box(x)
        if not (np.all(np.isfinite(delta_s)) and np.all(np.isfinite(rhs))):
            return None, "failed:non-finite Delta or v - b"
        ax = np.vstack([delta_s, self._ones]).ravel(order="F")  # column j: Delta_j, then 1
        self._hard.update(Ax=ax, l=np.concatenate((rhs, lo)), u=np.concatenate((rhs, hi)))
        res = self._hard.solve(raise_error=False)
        hard = str(res.info.status)
        if hard == "solved" and np.all(np.isfinite(res.x)):
            return res.x * self.D, "solved"
        p = np.diag(self.W) + SOFT_PENALTY * delta_s.T @ delta_s
        self._soft.update(
            Px=p[self._triu[0], self._triu[1]][np.lexsort(self._triu)],
            q=-SOFT_PENALTY * delta_s.T @ rhs,
            l=lo,
            u=hi,
        )
        res = self._soft.solve(raise_error=False)
        soft = str(res.info.status)
        if soft == "solved" and np.all(np.isfinite(res.x)):
            return res.x * self.D, f"soft:{hard}"
        return None, f"failed:{hard}/{soft}"


class QPFLController:
    """Sampled over-actuated FL with the bounded QP allocation (for :class:`~.simulate.SampledLoop`).

    At each sample: v and (Delta, b) of the FL law at the measured state, then the QP
    of :class:`QPAllocator`; the command is held over the sample. Fallback on a failed
    allocation: the last command (``Command.ok = False``).

    Parameters
    ----------
    vehicle : Vehicle
    outputs : str
        Output choice of :func:`~.fl.build_oa_feedback`.
    gains : OAGains, optional
    limits : AllocationLimits, optional
        Default :class:`AllocationLimits`.
    weights : sequence of 8 float, optional
        Weights on the balanced inputs (see :class:`QPAllocator`).
    sample_time : float
        s.
    design : str
        Design model of the FL law whose (Delta, b) the QP allocates
        (:func:`~.fl.build_oa_feedback`): ``"paper"`` or ``"rigid"``.
    rotor_inertia : float
        J_r of the rigid design model, kg m^2.
    """

    def __init__(
        self,
        vehicle: Vehicle = Vehicle(),
        outputs: str = "position_attitude",
        gains: OAGains | None = None,
        limits: AllocationLimits | None = None,
        weights: Sequence[float] | None = None,
        sample_time: float = 1e-3,
        design: str = "paper",
        rotor_inertia: float = 0.0,
    ) -> None:
        self.sample_time = float(sample_time)
        law = build_oa_feedback(vehicle, outputs, "authors", design, rotor_inertia)
        self.design, self.rotor_inertia = law.design, law.rotor_inertia
        gains = OAGains() if gains is None else gains
        x = ca.SX.sym("x", 26)
        _, _, _, v = law.control(x, ca.DM.zeros(4 * law.n_y), gains.as_vector(), ca.DM.ones(N_U))
        delta, b = law.decoupling(x)
        self._terms = ca.Function("oa_qp_terms", [x], [delta, v - b], ["x"], ["Delta", "rhs"])
        limits = AllocationLimits() if limits is None else limits
        self.allocator = QPAllocator(law.n_y, vehicle, limits, weights, sample_time)
        self._last: np.ndarray | None = None
        self._bound = None

    def reset(self) -> None:
        """Forget the last command and the solvers' state (a new flight)."""
        self._last = None
        self.allocator.reset()

    def _evaluate_terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Delta, v - b) at x: the terms Function on arrays bound once to its buffer.

        The same evaluation as ``self._terms(x)`` (the same Function), without the DM
        conversions of a Python call; a ``_terms`` that is not a Function (the tracking
        controller's, of (t, x)) is called.
        """
        if not isinstance(self._terms, ca.Function):
            delta, rhs = self._terms(x)
            return np.asarray(delta), np.asarray(rhs).ravel()
        if self._bound is None:
            from tiltcas.codegen.backend import BoundCall

            sp_d, sp_r = self._terms.sparsity_out(0), self._terms.sparsity_out(1)
            call = BoundCall(self._terms)
            self._bound = (call, sp_d.get_triplet(), sp_d.shape, sp_r.get_triplet(), sp_r.numel())
        call, (dr, dc), d_shape, (rr, _), n_r = self._bound
        call.inputs[0][:] = x
        call()
        delta = np.zeros(d_shape)
        delta[dr, dc] = call.outputs[0]
        rhs = np.zeros(n_r)
        rhs[rr] = call.outputs[1]
        return delta, rhs

    def command(self, t: float, x: np.ndarray) -> Command:
        """Allocate at the measured state x; see :class:`QPAllocator` for the statuses."""
        t0 = time.perf_counter()
        delta, rhs = self._evaluate_terms(np.asarray(x, float))
        u, status = self.allocator.solve(delta, rhs, x)
        ms = 1e3 * (time.perf_counter() - t0)
        if u is None:
            return Command(self._last, False, status, ms)
        self._last = u
        return Command(u, True, status, ms)
