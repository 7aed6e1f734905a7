"""The eight-input controllers of ``compare`` with a *time-varying* position reference.

``compare`` regulates to a constant reference (Section 5.3). The tracking tasks of
:mod:`tiltcas.experiments.dynamic_gaits` give every controller the same reference
p_r(t) (:mod:`tiltcas.track.reference`) with a level attitude reference:

* :class:`TrackingQPFL`: the authors' FL outputs (position, attitude) and gains, with
  the bounded QP allocation of :class:`~tiltcas.overactuated.allocation.QPAllocator`;
  the command v of the law takes [p_r, p_r', p_r'', p_r'''] at the sample time
  (Eq. (14)-form PD on each output, as the pseudo-inverse FL of the table).
* :class:`TrackingNMPC`: the NMPC of :class:`~tiltcas.overactuated.nmpc.NMPC` with the
  reference over the horizon as NLP parameters: stage k penalises
  p(t_k) - p_r(t + k T) and v(t_k) - p_r'(t + k T) (T the sample time), the other
  terms unchanged (level attitude, no rates, hover thrust, untilted rotors, input
  effort).
* :class:`TrackingCondensedRTI`: the same OCP by the condensed real-time iteration of
  :class:`~tiltcas.overactuated.nmpc_condensed.CondensedRTI` (generated C, qpOASES hot
  start), the references as a parameter of its compiled Functions: ``nmpc`` of the
  tracking comparison.

Both plug into :class:`~tiltcas.overactuated.simulate.SampledLoop` (``sample_time``,
``reset()``, ``command(t, x)``). Nothing in the existing controllers is changed: the QP
controller only rebuilds its law terms with a reference input; the NMPC adds the
parameters to its NLP and passes them at each solve.

Both take the design model of ``compare`` (``design``, ``rotor_inertia``): the paper's
Eq. (4) by default, or Euler's equation with the rotors' gyroscopic torque (``"rigid"``;
the FL law's (Delta, b) of :func:`~tiltcas.overactuated.fl.build_oa_feedback`, the NMPC's
prediction :func:`~tiltcas.overactuated.nmpc.prediction_plant`, which also has h').
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from tiltcas.model.params import Vehicle
from tiltcas.overactuated.allocation import AllocationLimits, QPAllocator, QPFLController
from tiltcas.overactuated.config import NMPCConfig, OAGains
from tiltcas.overactuated.fl import build_oa_feedback
from tiltcas.overactuated.model import N_U
from tiltcas.overactuated.nmpc import NMPC
from tiltcas.overactuated.nmpc_condensed import CondensedRTI
from tiltcas.track.reference import PositionReference

__all__ = ["TrackingQPFL", "TrackingNMPC", "TrackingCondensedRTI", "reference_stack"]


def reference_stack(reference: PositionReference, n_y: int) -> ca.Function:
    """``oa_reference(t) -> ref[4 n_y]``: [y_r, y_r', y_r'', y_r'''] with y_r = (p_r(t), level attitude)."""
    t = ca.SX.sym("t")
    pr = reference.function(t)
    ref = ca.vertcat(*[ca.vertcat(pr[k], ca.SX.zeros(n_y - 3)) for k in range(4)])
    return ca.Function("oa_reference", [t], [ref], ["t"], ["ref"])


class TrackingQPFL(QPFLController):
    """The QP-allocation FL of ``compare`` (``oafl_qp``) tracking a position reference.

    Parameters
    ----------
    reference : PositionReference
    vehicle, gains, limits, weights, sample_time, design, rotor_inertia :
        As :class:`~tiltcas.overactuated.allocation.QPFLController` (position-attitude outputs).
    """

    def __init__(
        self,
        reference: PositionReference,
        vehicle: Vehicle = Vehicle(),
        gains: OAGains | None = None,
        limits: AllocationLimits | None = None,
        weights: Sequence[float] | None = None,
        sample_time: float = 1e-3,
        design: str = "paper",
        rotor_inertia: float = 0.0,
    ) -> None:
        self.sample_time = float(sample_time)
        law = build_oa_feedback(vehicle, "position_attitude", "authors", design, rotor_inertia)
        self.design, self.rotor_inertia = law.design, law.rotor_inertia
        gains = OAGains() if gains is None else gains
        x = ca.SX.sym("x", 26)
        t = ca.SX.sym("t")
        ref = reference_stack(reference, law.n_y)(t)
        _, _, _, v = law.control(x, ref, gains.as_vector(), ca.DM.ones(N_U))
        delta, b = law.decoupling(x)
        self._terms_t = ca.Function("oa_qp_track_terms", [t, x], [delta, v - b], ["t", "x"], ["Delta", "rhs"])
        limits = AllocationLimits() if limits is None else limits
        self.allocator = QPAllocator(law.n_y, vehicle, limits, weights, sample_time)
        self._last = None
        self._t = 0.0
        self._terms = lambda xx: self._terms_t(self._t, xx)

    def command(self, t: float, x: np.ndarray):  # noqa: ANN201 - Command
        """Allocate at the measured state x with the reference at t."""
        self._t = float(t)
        return super().command(t, x)


class _WithReference:
    """A CasADi solver (or Function of (w, p)) called with the reference appended to p."""

    def __init__(self, inner, owner: TrackingNMPC) -> None:
        self.inner, self.owner = inner, owner

    def __call__(self, *args, **kw):
        if "p" in kw:
            kw["p"] = np.concatenate([np.asarray(kw["p"], float).ravel(), self.owner._ref_now])
            return self.inner(*args, **kw)
        w, p = args
        return self.inner(w, np.concatenate([np.asarray(p, float).ravel(), self.owner._ref_now]))

    def stats(self) -> dict:
        return self.inner.stats()


class TrackingNMPC(NMPC):
    """The NMPC of ``compare`` with the position reference over the horizon as parameters.

    Parameters
    ----------
    reference : PositionReference
    vehicle, config, compiled, design, rotor_inertia :
        As :class:`~tiltcas.overactuated.nmpc.NMPC` (``rti``, ``sqp`` or ``ipopt``).
    """

    def __init__(
        self,
        reference: PositionReference,
        vehicle: Vehicle = Vehicle(),
        config: NMPCConfig | None = None,
        compiled: bool = False,
        design: str = "paper",
        rotor_inertia: float = 0.0,
    ) -> None:
        config = NMPCConfig() if config is None else config
        if config.solver not in ("rti", "sqp", "ipopt"):
            from tiltcas.errors import ParameterError

            raise ParameterError("solver", config.solver, "'rti', 'sqp' or 'ipopt' for the tracking NMPC")
        self.reference = reference
        t = ca.SX.sym("t")
        pr = reference.function(t)
        n = config.horizon
        ks = ca.DM(np.arange(n + 1) * config.sample_time)
        stage = ca.Function("ref_stage", [t], [ca.vertcat(pr[0], pr[1])])
        self._ref_fn = ca.Function("nmpc_reference", [t], [ca.vec(stage.map(n + 1)(t + ks.T))])
        self._ref_now = np.asarray(self._ref_fn(0.0)).ravel()
        self._solve_t: float | None = None
        super().__init__(vehicle, config, compiled, design, rotor_inertia)
        self.solver = _WithReference(self.solver, self)
        if hasattr(self, "_first"):
            self._first = _WithReference(self._first, self)
        self._g = _WithReference(self._g, self)

    def _formulate(self):  # noqa: ANN202 - as NMPC._formulate
        """The NLP of :class:`NMPC` with p = [x0; (p_r, p_r') at t + k T, k = 0..N]."""
        c = self.config
        n = c.horizon
        refs = ca.SX.sym("ref", 6 * (n + 1))
        self._stage_ref = [refs[6 * k : 6 * k + 6] for k in range(n + 1)]
        self._k = 0  # NMPC._formulate calls _residual for stages 0..N in order
        w, x0, f, g, r = NMPC._formulate(self)
        p = ca.vertcat(x0, refs)
        self._g = ca.Function("nmpc_track_g", [w, p], [g])
        return w, p, f, g, r

    def _residual(self, x: ca.SX, u: ca.SX | None) -> ca.SX:
        ref = self._stage_ref[self._k]
        self._k += 1
        shifted = ca.vertcat(x[0:3] - ref[0:3], x[3:6] - ref[3:6], x[6:])
        return super()._residual(shifted, u)

    def command(self, t: float, x: np.ndarray):  # noqa: ANN201 - Command
        """Solve at the measured state with the reference from t over the horizon."""
        t = float(t) if self._solve_t is None else self._solve_t
        self._ref_now = np.asarray(self._ref_fn(t)).ravel()
        return super().command(t, x)

    def solve_once(self, x: np.ndarray, t: float = 0.0):  # noqa: ANN201
        """As :meth:`NMPC.solve_once`, with the reference from ``t``."""
        self._solve_t = float(t)  # NMPC.solve_once calls command(0.0, x)
        try:
            return super().solve_once(x)
        finally:
            self._solve_t = None


def _reference_over_horizon(reference: PositionReference, config: NMPCConfig) -> ca.Function:
    """``nmpc_reference(t) -> [p_r, p_r'](t + k T), k = 0..N`` stacked stage by stage."""
    t = ca.SX.sym("t")
    pr = reference.function(t)
    n = config.horizon
    ks = ca.DM(np.arange(n + 1) * config.sample_time)
    stage = ca.Function("ref_stage", [t], [ca.vertcat(pr[0], pr[1])])
    return ca.Function("nmpc_reference", [t], [ca.vec(stage.map(n + 1)(t + ks.T))])


class TrackingCondensedRTI(CondensedRTI):
    """The tracking OCP of :class:`TrackingNMPC` by the condensed real-time iteration.

    Stage k's residual is :class:`TrackingNMPC`'s (p - p_r(t + k T), v - p_r'(t + k T),
    the other terms unchanged); the references enter the compiled condensed Functions as
    the tail of their parameter ``p = [x0; ref_0 ... ref_N]``
    (:func:`~.nmpc_condensed.stage_reference_size`), so one sample is still one call.

    Parameters
    ----------
    reference : PositionReference
    vehicle, config, compiled, design, rotor_inertia :
        As :class:`~tiltcas.overactuated.nmpc_condensed.CondensedRTI`.
    """

    #: (p_r, p_r') per stage.
    n_stage_reference = 6

    def __init__(
        self,
        reference: PositionReference,
        vehicle: Vehicle = Vehicle(),
        config: NMPCConfig | None = None,
        compiled: bool = True,
        design: str = "paper",
        rotor_inertia: float = 0.0,
    ) -> None:
        config = NMPCConfig() if config is None else config
        self.reference = reference
        self._ref_fn = _reference_over_horizon(reference, config)
        self._solve_t: float | None = None
        super().__init__(vehicle, config, compiled, design, rotor_inertia)

    def _stage_residual(self, x: ca.SX, u: ca.SX | None, ref: ca.SX) -> ca.SX:
        shifted = ca.vertcat(x[0:3] - ref[0:3], x[3:6] - ref[3:6], x[6:])
        return self._residual(shifted, u)

    def _stage_references(self, t: float) -> np.ndarray:
        t = float(t) if self._solve_t is None else self._solve_t
        return np.asarray(self._ref_fn(t)).ravel()

    def solve_once(self, x: np.ndarray, t: float = 0.0):  # noqa: ANN201
        """As :meth:`CondensedRTI.solve_once`, with the reference from ``t``."""
        self._solve_t = float(t)
        try:
            return super().solve_once(x)
        finally:
            self._solve_t = None
