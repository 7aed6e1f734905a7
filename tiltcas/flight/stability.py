"""The one stability criterion used by every simulation and sweep.

A flight is judged on its output samples. It is **unstable** at the first sample at
which any of the following *events* holds (if several hold at that sample, the first in
this list names the cause):

1. ``not_finite``: a state or the command is NaN or infinite;
2. ``propeller_zero``: some |varpi_i| <= ``varpi_min`` (a propeller speed touched zero,
   which makes Delta singular, Eq. (12));
3. ``sign_change``: some varpi_i has left the required sign pattern
   varpi_1,3 < 0, varpi_2,4 > 0 (it crossed zero between two samples);
4. ``delta_ill_conditioned``: det(Delta) = 0 or its 1-norm condition number exceeds
   ``cond_max``;
5. ``attitude_limit``: |phi| or |theta| >= ``attitude_max`` (the Euler angles of the
   controller model are singular at pi/2);
6. ``diverged``: |varpi_i| > ``varpi_max``, |omega| > ``omega_max`` or |Z - Z_r| > ``z_max``.

If no event occurs, the flight is **stable** when, over the final ``settle_window``
seconds, |phi - phi_r|, |theta - theta_r|, |psi - psi_r| (wrapped to (-pi, pi]) stay
below ``attitude_tol`` and |Z - Z_r| below ``z_tol``; otherwise it is unstable with cause
``not_settled`` (at the end time). A seventh cause, ``integrator_failure``, is given by
the simulator when the adaptive integrator gives up, and an eighth,
``allocation_failure``, by a ``cbf-qp`` flight (:mod:`tiltcas.allocation.flight`) whose
QP safety filter found no command (empty box or a result failing its KKT check): the
flight ends before the failed step, every sample before it is kept.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.model.params import REQUIRED_SIGNS, StabilityCriteria

__all__ = [
    "Verdict",
    "CAUSES",
    "Monitor",
    "BatchMonitor",
    "assess",
    "event_masks",
    "wrap_angle",
    "check_judgeable",
]

#: Every cause a verdict can name, in the order of precedence.
CAUSES: tuple[str, ...] = (
    "not_finite",
    "propeller_zero",
    "sign_change",
    "delta_ill_conditioned",
    "attitude_limit",
    "diverged",
    "not_settled",
    "integrator_failure",
    "allocation_failure",
)


@dataclass(frozen=True)
class Verdict:
    """Outcome of the stability criterion.

    Attributes
    ----------
    stable : bool
        True if no event occurred and the outputs settled.
    cause : str or None
        One of :data:`CAUSES`, None when stable.
    t_fail : float or None
        Time of the first event (end time for ``not_settled``), s.
    index : int or None
        Sample index of the first event.
    detail : str
        Human-readable description (which propeller, which output, the value).
    """

    stable: bool
    cause: str | None = None
    t_fail: float | None = None
    index: int | None = None
    detail: str = ""

    @property
    def label(self) -> str:
        """``"stable"`` or ``"unstable"``."""
        return "stable" if self.stable else "unstable"


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    return -((-np.asarray(a) + np.pi) % (2 * np.pi) - np.pi)


def event_masks(
    *,
    attitude: np.ndarray,
    z_error: np.ndarray,
    varpi: np.ndarray,
    omega: np.ndarray,
    det: np.ndarray,
    cond: np.ndarray,
    finite: np.ndarray,
    criteria: StabilityCriteria,
) -> dict[str, np.ndarray]:
    """Boolean event arrays (one entry per sample) of the criterion, events 1-6.

    Leading dimensions are free: ``(N, 3)`` attitude for one flight or ``(B, N, 3)``
    for a batch; the last axis of the vector quantities is reduced.

    Parameters
    ----------
    attitude : ndarray (..., 3)
        (phi, theta, psi), rad.
    z_error : ndarray (...)
        Z - Z_r, m.
    varpi : ndarray (..., 4)
        Propeller speeds, rad/s.
    omega : ndarray (..., 3)
        Body rates, rad/s.
    det, cond : ndarray (...)
        Determinant and 1-norm condition number of Delta.
    finite : ndarray (...) of bool
        Whether the state and command of each sample are finite.
    criteria : StabilityCriteria
        Thresholds.

    Returns
    -------
    dict of str to ndarray of bool
        One array of the leading shape per cause, in the order of :data:`CAUSES`.
    """
    # Written column by column: numpy's reductions over a short last axis are slow, and
    # this runs on every sample of every flight of a sweep.
    with np.errstate(invalid="ignore", over="ignore"):
        av = np.abs(varpi)
        av_min = np.minimum(np.minimum(av[..., 0], av[..., 1]), np.minimum(av[..., 2], av[..., 3]))
        av_max = np.maximum(np.maximum(av[..., 0], av[..., 1]), np.maximum(av[..., 2], av[..., 3]))
        wrong_sign = np.zeros(av_min.shape, dtype=bool)
        for i, sign in enumerate(REQUIRED_SIGNS):
            wrong_sign |= varpi[..., i] * sign < 0.0
        lim = criteria.attitude_max
        omega2 = omega[..., 0] ** 2 + omega[..., 1] ** 2 + omega[..., 2] ** 2
        return {
            "not_finite": ~finite,
            "propeller_zero": av_min <= criteria.varpi_min,
            "sign_change": wrong_sign,
            "delta_ill_conditioned": (det == 0.0) | ~(cond <= criteria.cond_max),
            "attitude_limit": (np.abs(attitude[..., 0]) >= lim) | (np.abs(attitude[..., 1]) >= lim),
            "diverged": (
                (av_max > criteria.varpi_max)
                | (omega2 > criteria.omega_max**2)
                | (np.abs(z_error) > criteria.z_max)
            ),
        }


def check_judgeable(criteria: StabilityCriteria, duration: float) -> None:
    """Refuse a flight too short to be judged: shorter than the settling window.

    Settling is judged over the final ``settle_window`` seconds; a shorter flight has
    no such stretch, and without an event it would be called stable however its outputs
    were heading. The sweeps (:class:`tiltcas.sweep.explore.SweepConfig`) and ``tiltcas
    simulate`` call this before any flight (docs/stability.md).

    Parameters
    ----------
    criteria : StabilityCriteria
    duration : float
        Planned length of the flight, s.

    Raises
    ------
    ParameterError
        Naming the duration and the settling window.
    """
    window = float(criteria.settle_window)
    if float(duration) < window - 1e-9:
        raise ParameterError(
            "duration",
            duration,
            f"at least the settling window settle_window = {window:g} s: settling is judged over "
            f"the last {window:g} s of a flight (fly longer, or lower --settle-window)",
        )


def _describe(
    cause: str,
    varpi: Sequence[float],
    att: Sequence[float],
    omega: Sequence[float],
    z_err: float,
    det: float,
    cond: float,
    criteria: StabilityCriteria,
) -> str:
    """Human-readable detail of an event at one sample.

    On Python floats (a sweep describes most of its flights' events; NumPy's calls on
    four numbers cost more than the arithmetic): the same first index of the smallest or
    largest |varpi|, the same norm of omega summed in NumPy's order, the same text.
    """
    if cause in ("propeller_zero", "sign_change", "diverged"):
        vp = [float(v) for v in varpi]
        mags = [abs(v) for v in vp]
        if cause == "propeller_zero":
            i = mags.index(min(mags))
            return f"varpi{i + 1} = {vp[i]:.6g} rad/s"
        if cause == "sign_change":
            bad = [k for k, (v, sgn) in enumerate(zip(vp, REQUIRED_SIGNS, strict=True)) if v * sgn < 0]
            i = bad[0] if bad else mags.index(min(mags))
            return f"varpi{i + 1} = {vp[i]:.6g} rad/s"
        i = mags.index(max(mags))
        if mags[i] > criteria.varpi_max:
            return f"varpi{i + 1} = {vp[i]:.6g} rad/s (limit {criteria.varpi_max:g})"
        o = [float(w) for w in omega]
        w = math.sqrt(o[0] * o[0] + o[1] * o[1] + o[2] * o[2])
        if w > criteria.omega_max:
            return f"|omega| = {w:.6g} rad/s (limit {criteria.omega_max:g})"
        return f"|Z - Z_r| = {abs(z_err):.6g} m (limit {criteria.z_max:g})"
    if cause == "delta_ill_conditioned":
        return f"det = {det:.3e}, cond_1 = {cond:.3e} > {criteria.cond_max:g}"
    if cause == "attitude_limit":
        return f"phi = {att[0]:.4f}, theta = {att[1]:.4f} rad (limit {criteria.attitude_max:.4f})"
    if det == 0.0:  # Delta exactly singular: the command adj(Delta) rhs / det is infinite
        return "command not finite: det(Delta) = 0 (Delta singular)"
    return "state or command not finite"


class BatchMonitor:
    """Incremental, vectorised form of the criterion for many flights on one time grid.

    Feed the samples chunk by chunk, for all or some of the flights (those still
    flying). It checks events 1-6 on every sample, keeps the running summaries (largest
    |attitude|, smallest |varpi|, whether a sign changed) up to each flight's first
    event, and the errors over the final ``settle_window`` for the settling test, so a
    caller may store decimated series and still get the verdict of the full-resolution
    ones.

    Parameters
    ----------
    criteria : StabilityCriteria
        Thresholds.
    t_end : float
        Planned end time of the flights, s.
    batch : int
        Number of flights.
    """

    def __init__(self, criteria: StabilityCriteria, t_end: float, batch: int) -> None:
        self.criteria = criteria
        self.t_end = float(t_end)
        self.batch = int(batch)
        self.events: list[Verdict | None] = [None] * self.batch
        self.max_abs_attitude = np.zeros((self.batch, 3))
        self.min_abs_varpi = np.full((self.batch, 4), np.inf)
        self.sign_change = np.zeros(self.batch, dtype=bool)
        self.n_seen = np.zeros(self.batch, dtype=int)
        self.last_t = np.full(self.batch, -np.inf)
        self._tail_att = np.zeros((self.batch, 3))  # max |error| over the settling window
        self._tail_z = np.zeros(self.batch)
        self._tail_seen = np.zeros(self.batch, dtype=bool)

    @property
    def done(self) -> np.ndarray:
        """Boolean array: which flights have had an event."""
        return np.array([e is not None for e in self.events], dtype=bool)

    def update_samples(self, t: np.ndarray, idx: np.ndarray, samples: np.ndarray, reference: np.ndarray):
        """:meth:`update` on a chunk's samples (b, 32, n) in the layout of :mod:`tiltcas.flight.samples`.

        A NaN or an infinity anywhere in a sample makes the sum of its entries non-finite
        (the states are bounded by the divergence thresholds long before a sum overflows);
        einsum, not a matmul, so that OpenBLAS's threads do not spin against a C map's.
        """
        from tiltcas.flight.samples import ATTITUDE, COND, DET, OMEGA, VARPI, Z

        with np.errstate(invalid="ignore", over="ignore"):
            finite = np.isfinite(np.einsum("bkn->bn", samples))  # (b, n)

        def vec(cols: slice) -> np.ndarray:  # (b, n, k) views of the component-major rows
            return samples[:, cols, :].transpose(0, 2, 1)

        return self.update(
            t,
            idx,
            attitude=vec(ATTITUDE),
            z=samples[:, Z, :],
            varpi=vec(VARPI),
            omega=vec(OMEGA),
            det=samples[:, DET, :],
            cond=samples[:, COND, :],
            finite=finite,
            reference=reference,
        )

    def update(
        self,
        t: np.ndarray,
        idx: np.ndarray,
        *,
        attitude: np.ndarray,
        z: np.ndarray,
        varpi: np.ndarray,
        omega: np.ndarray,
        det: np.ndarray,
        cond: np.ndarray,
        finite: np.ndarray,
        reference: np.ndarray,
    ) -> np.ndarray:
        """Check the next samples of the flights ``idx``.

        Parameters
        ----------
        t : ndarray (n,)
            Sample times, s, after those of earlier calls.
        idx : ndarray (b,) of int
            Which flights the rows belong to (none of them done).
        attitude : ndarray (b, n, 3)
        z : ndarray (b, n)
        varpi : ndarray (b, n, 4)
        omega : ndarray (b, n, 3)
        det, cond : ndarray (b, n)
        finite : ndarray (b, n) of bool
        reference : ndarray (n, 4)
            y_r at the samples (the same for every flight).

        Returns
        -------
        ndarray (b,) of int
            Per row, how many samples to keep: up to and including the first event
            (``n`` when none occurred).
        """
        idx = np.asarray(idx, dtype=int)
        n = len(t)
        z_err = z - reference[None, :, 3]
        masks = event_masks(
            attitude=attitude,
            z_error=z_err,
            varpi=varpi,
            omega=omega,
            det=det,
            cond=cond,
            finite=finite,
            criteria=self.criteria,
        )
        events = [masks[c] for c in CAUSES[:6]]
        any_event = events[0] | events[1] | events[2] | events[3] | events[4] | events[5]
        if any_event.any():
            stacked = np.stack(events)  # (6, b, n)
            first = np.where(stacked.any(axis=2), stacked.argmax(axis=2), n)  # (6, b)
            k_event = first.min(axis=0)  # (b,)
        else:  # the common case: no event in this chunk (the stack and argmax are skipped)
            k_event = np.full(len(idx), n)
        keep = np.minimum(k_event + 1, n)
        all_valid = bool(np.all(keep == n))
        valid = np.arange(n)[None, :] < keep[:, None]  # (b, n)
        with np.errstate(invalid="ignore"):
            # fmax / fmin reductions ignore NaN as nanmax / nanmin do, without their copies
            att_abs = np.abs(attitude) if all_valid else np.where(valid[..., None], np.abs(attitude), 0.0)
            self.max_abs_attitude[idx] = np.fmax(self.max_abs_attitude[idx], np.fmax.reduce(att_abs, axis=1))
            vp_abs = np.abs(varpi) if all_valid else np.where(valid[..., None], np.abs(varpi), np.inf)
            self.min_abs_varpi[idx] = np.fmin(self.min_abs_varpi[idx], np.fmin.reduce(vp_abs, axis=1))
            wrong = masks["sign_change"] if all_valid else masks["sign_change"] & valid
            self.sign_change[idx] |= np.any(wrong, axis=1)
            in_tail = (t >= self.t_end - self.criteria.settle_window - 1e-12)[None, :] & valid
            tail = np.flatnonzero(in_tail.any(axis=0))
            if tail.size:
                # the errors from the first tail sample on (outside the tail they count 0)
                j0 = int(tail[0])
                in_tail = in_tail[:, j0:]
                err = np.abs(wrap_angle(attitude[:, j0:] - reference[None, j0:, 0:3]))
                err_att = np.where(in_tail[..., None], err, 0.0).max(axis=1)
                err_z = np.where(in_tail, np.abs(z_err[:, j0:]), 0.0).max(axis=1)
                self._tail_att[idx] = np.fmax(self._tail_att[idx], err_att)
                self._tail_z[idx] = np.fmax(self._tail_z[idx], err_z)
                self._tail_seen[idx] |= in_tail.any(axis=1)
        for j in np.flatnonzero(k_event < n):
            k = int(k_event[j])
            cause = CAUSES[int(np.flatnonzero(first[:, j] == k)[0])]
            i = int(idx[j])
            self.events[i] = Verdict(
                False,
                cause,
                float(t[k]),
                int(self.n_seen[i]) + k,
                _describe(
                    cause,
                    varpi[j, k],
                    attitude[j, k],
                    omega[j, k],
                    float(z_err[j, k]),
                    float(det[j, k]),
                    float(cond[j, k]),
                    self.criteria,
                ),
            )
        self.n_seen[idx] += keep
        self.last_t[idx] = t[keep - 1]
        return keep

    def c_arguments(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """The arrays of the monitor in C for the flights ``idx`` (:meth:`absorb` takes its results).

        The compiled vectorised chunk (:meth:`tiltcas.codegen.vectorize.VectorChunk.judged`)
        judges every sample with the expressions of :meth:`update`, in their order; the
        thresholds are computed here, in Python, as :meth:`update` computes them.

        Returns
        -------
        dict
            ``criteria`` (11 thresholds), ``layout`` (the sample's indices), ``state``
            (b, 13): the running summaries of each flight.
        """
        from tiltcas.flight.samples import ATTITUDE, COND, DET, N_SAMPLE, OMEGA, VARPI, Z

        c = self.criteria
        criteria = np.array(
            [
                c.varpi_min,
                c.cond_max,
                c.attitude_max,
                c.varpi_max,
                c.omega_max**2,
                c.z_max,
                self.t_end - c.settle_window - 1e-12,
                *REQUIRED_SIGNS,
            ],
            dtype=float,
        )
        layout = np.array([Z, OMEGA.start, VARPI.start, DET, COND, ATTITUDE.start, N_SAMPLE], dtype=np.int32)
        idx = np.asarray(idx, dtype=int)
        state = np.concatenate(
            [
                self.max_abs_attitude[idx],
                self.min_abs_varpi[idx],
                self.sign_change[idx, None].astype(float),
                self._tail_att[idx],
                self._tail_z[idx, None],
                self._tail_seen[idx, None].astype(float),
            ],
            axis=1,
        )
        return {"criteria": criteria, "layout": layout, "state": state}

    def absorb(
        self,
        t: np.ndarray,
        idx: np.ndarray,
        k_event: np.ndarray,
        cause: np.ndarray,
        state: np.ndarray,
        samples: np.ndarray,
        reference: np.ndarray,
    ) -> np.ndarray:
        """Take the judgement of the monitor in C on the next samples of the flights ``idx``.

        The counterpart of :meth:`update` for samples already judged in C (the arguments
        of :meth:`c_arguments`): the same summaries, events and verdicts.

        Parameters
        ----------
        t : ndarray (n,)
        idx : ndarray (b,) of int
        k_event, cause : ndarray (b,) of int
            Sample of each flight's first event (``n``: none) and its index in :data:`CAUSES`.
        state : ndarray (b, 13)
            The updated summaries.
        samples : ndarray (b, 32, n)
            The samples (to describe an event).
        reference : ndarray (n, 4)

        Returns
        -------
        ndarray (b,) of int
            How many samples to keep, as :meth:`update`.
        """
        from tiltcas.flight.samples import ATTITUDE, COND, DET, OMEGA, VARPI, Z

        idx = np.asarray(idx, dtype=int)
        n = len(t)
        self.max_abs_attitude[idx] = state[:, 0:3]
        self.min_abs_varpi[idx] = state[:, 3:7]
        self.sign_change[idx] = state[:, 7] != 0.0
        self._tail_att[idx] = state[:, 8:11]
        self._tail_z[idx] = state[:, 11]
        self._tail_seen[idx] = state[:, 12] != 0.0
        for j in np.flatnonzero(k_event < n):
            k, i, name = int(k_event[j]), int(idx[j]), CAUSES[int(cause[j])]
            v = samples[j, :, k].tolist()  # Python floats for _describe
            self.events[i] = Verdict(
                False,
                name,
                float(t[k]),
                int(self.n_seen[i]) + k,
                _describe(
                    name,
                    v[VARPI],
                    v[ATTITUDE],
                    v[OMEGA],
                    float(v[Z] - reference[k, 3]),
                    float(v[DET]),
                    float(v[COND]),
                    self.criteria,
                ),
            )
        keep = np.minimum(np.asarray(k_event, dtype=int) + 1, n)
        self.n_seen[idx] += keep
        self.last_t[idx] = t[keep - 1]
        return keep

    def fail(self, i: int, cause: str, t: float, detail: str) -> None:
        """Record an event of flight ``i`` found outside the samples (``integrator_failure``, ...)."""
        if self.events[i] is None:
            self.events[i] = Verdict(False, cause, float(t), int(self.n_seen[i]), detail)

    def verdict(self, i: int) -> Verdict:
        """The verdict of flight ``i`` (call after its last update).

        Returns
        -------
        Verdict
        """
        if self.events[i] is not None:
            return self.events[i]
        crit = self.criteria
        last = float(self.last_t[i])
        if last < self.t_end - 1e-9 or not self._tail_seen[i]:
            return Verdict(
                False,
                "not_settled",
                last,
                max(int(self.n_seen[i]) - 1, 0),
                f"flight ended at t = {last:g} s before {self.t_end:g} s",
            )
        names = ("phi", "theta", "psi")
        bad = [
            f"|{n} error| up to {e:.4g} rad"
            for n, e in zip(names, self._tail_att[i], strict=True)
            if e > crit.attitude_tol
        ]
        if self._tail_z[i] > crit.z_tol:
            bad.append(f"|Z error| up to {self._tail_z[i]:.4g} m")
        if bad:
            detail = "; ".join(bad) + f" over the last {crit.settle_window:g} s"
            return Verdict(False, "not_settled", last, int(self.n_seen[i]) - 1, detail)
        return Verdict(True)


class Monitor:
    """The criterion for one flight, fed chunk by chunk (a :class:`BatchMonitor` of one).

    Parameters
    ----------
    criteria : StabilityCriteria
        Thresholds.
    t_end : float
        Planned end time of the flight, s.
    """

    def __init__(self, criteria: StabilityCriteria, t_end: float) -> None:
        self.criteria = criteria
        self.t_end = float(t_end)
        self._b = BatchMonitor(criteria, t_end, 1)

    @property
    def done(self) -> bool:
        """True once an event has been found."""
        return self._b.events[0] is not None

    @property
    def event(self) -> Verdict | None:
        """The first event, if any."""
        return self._b.events[0]

    @property
    def max_abs_attitude(self) -> np.ndarray:
        """Largest |phi|, |theta|, |psi| up to the event, rad."""
        return self._b.max_abs_attitude[0]

    @property
    def min_abs_varpi(self) -> np.ndarray:
        """Smallest |varpi_i| up to the event, rad/s."""
        return self._b.min_abs_varpi[0]

    @property
    def sign_change(self) -> bool:
        """Whether some varpi_i left the required sign pattern."""
        return bool(self._b.sign_change[0])

    @property
    def n_seen(self) -> int:
        """Number of samples accepted so far."""
        return int(self._b.n_seen[0])

    def update(
        self,
        t: np.ndarray,
        *,
        attitude: np.ndarray,
        z: np.ndarray,
        varpi: np.ndarray,
        omega: np.ndarray,
        det: np.ndarray,
        cond: np.ndarray,
        finite: np.ndarray,
        reference: np.ndarray,
    ) -> int | None:
        """Check the next samples; return the local index of an event, if one occurs.

        Parameters
        ----------
        t : ndarray (n,)
            Sample times, s, increasing and after those of earlier calls.
        attitude, z, varpi, omega, det, cond, finite, reference :
            Samples, as in :func:`assess`.

        Returns
        -------
        int or None
            Index (into this chunk) of the first event sample; samples after it are
            ignored and later calls do nothing.
        """
        if self.done or len(t) == 0:
            return None
        keep = self._b.update(
            np.asarray(t),
            np.array([0]),
            attitude=attitude[None],
            z=z[None],
            varpi=varpi[None],
            omega=omega[None],
            det=det[None],
            cond=cond[None],
            finite=finite[None],
            reference=reference,
        )
        return None if not self.done else int(keep[0]) - 1

    def fail(self, cause: str, t: float, detail: str) -> None:
        """Record an event found outside the samples (e.g. ``integrator_failure``)."""
        self._b.fail(0, cause, t, detail)

    def verdict(self) -> Verdict:
        """The verdict of the flight seen so far (call after the last update).

        Returns
        -------
        Verdict
        """
        return self._b.verdict(0)


def assess(
    t: np.ndarray,
    *,
    attitude: np.ndarray,
    z: np.ndarray,
    varpi: np.ndarray,
    omega: np.ndarray,
    det: np.ndarray,
    cond: np.ndarray,
    finite: np.ndarray,
    reference: np.ndarray,
    criteria: StabilityCriteria,
    t_end: float | None = None,
) -> Verdict:
    """Apply the stability criterion to all samples of one flight at once.

    Parameters
    ----------
    t : ndarray (N,)
        Sample times, s.
    attitude : ndarray (N, 3)
        (phi, theta, psi), rad.
    z : ndarray (N,)
        Altitude Z, m.
    varpi : ndarray (N, 4)
        Propeller speeds, rad/s.
    omega : ndarray (N, 3)
        Body rates, rad/s.
    det, cond : ndarray (N,)
        Determinant and 1-norm condition number of Delta.
    finite : ndarray (N,) of bool
        Whether state and command are finite at each sample.
    reference : ndarray (N, 4)
        y_r at the samples (phi_r, theta_r, psi_r, Z_r).
    criteria : StabilityCriteria
        Thresholds.
    t_end : float, optional
        Planned end time (default: the last sample time).

    Returns
    -------
    Verdict
    """
    mon = Monitor(criteria, t[-1] if t_end is None else t_end)
    mon.update(
        t,
        attitude=attitude,
        z=z,
        varpi=varpi,
        omega=omega,
        det=det,
        cond=cond,
        finite=finite,
        reference=reference,
    )
    return mon.verdict()
