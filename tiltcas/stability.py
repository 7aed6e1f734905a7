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
the simulator when the adaptive integrator gives up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltcas.params import REQUIRED_SIGNS, StabilityCriteria

__all__ = ["Verdict", "CAUSES", "Monitor", "assess", "event_masks", "wrap_angle"]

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


def _first(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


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

    Parameters
    ----------
    attitude : ndarray (N, 3)
        (phi, theta, psi), rad.
    z_error : ndarray (N,)
        Z - Z_r, m.
    varpi : ndarray (N, 4)
        Propeller speeds, rad/s.
    omega : ndarray (N, 3)
        Body rates, rad/s.
    det, cond : ndarray (N,)
        Determinant and 1-norm condition number of Delta.
    finite : ndarray (N,) of bool
        Whether the state and command of each sample are finite.
    criteria : StabilityCriteria
        Thresholds.

    Returns
    -------
    dict of str to ndarray of bool
    """
    with np.errstate(invalid="ignore"):
        signs = np.asarray(REQUIRED_SIGNS, dtype=float)
        bad_delta = (det == 0.0) | ~(cond <= criteria.cond_max)
        return {
            "not_finite": ~finite,
            "propeller_zero": np.any(np.abs(varpi) <= criteria.varpi_min, axis=1),
            "sign_change": np.any(varpi * signs < 0.0, axis=1),
            "delta_ill_conditioned": bad_delta,
            "attitude_limit": np.any(np.abs(attitude[:, :2]) >= criteria.attitude_max, axis=1),
            "diverged": (
                np.any(np.abs(varpi) > criteria.varpi_max, axis=1)
                | (np.linalg.norm(omega, axis=1) > criteria.omega_max)
                | (np.abs(z_error) > criteria.z_max)
            ),
        }


def _describe(cause: str, k: int, data: dict[str, np.ndarray], criteria: StabilityCriteria) -> str:
    varpi, att = data["varpi"][k], data["attitude"][k]
    if cause in ("propeller_zero", "sign_change", "diverged"):
        i = int(np.argmin(np.abs(varpi))) if cause != "diverged" else int(np.argmax(np.abs(varpi)))
        if cause == "sign_change":
            bad = np.flatnonzero(varpi * np.asarray(REQUIRED_SIGNS) < 0)
            i = int(bad[0]) if bad.size else i
        return f"varpi{i + 1} = {varpi[i]:.6g} rad/s"
    if cause == "delta_ill_conditioned":
        return f"det = {data['det'][k]:.3e}, cond_1 = {data['cond'][k]:.3e} > {criteria.cond_max:g}"
    if cause == "attitude_limit":
        return f"phi = {att[0]:.4f}, theta = {att[1]:.4f} rad (limit {criteria.attitude_max:.4f})"
    return "state or command not finite"


class Monitor:
    """Incremental form of the criterion: feed the samples of a flight chunk by chunk.

    It checks events 1-6 on every sample it is given, keeps the running summaries
    (largest |attitude|, smallest |varpi|, whether a sign changed) up to the first event,
    and the samples of the final ``settle_window`` for the settling test, so a caller
    may store a decimated series and still get the verdict of the full-resolution one.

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
        self.event: Verdict | None = None
        self.max_abs_attitude = np.zeros(3)
        self.min_abs_varpi = np.full(4, np.inf)
        self.sign_change = False
        self.n_seen = 0
        self._tail_t = np.empty(0)
        self._tail_att = np.empty((0, 3))
        self._tail_z = np.empty(0)
        self._last_t = -np.inf

    @property
    def done(self) -> bool:
        """True once an event has been found."""
        return self.event is not None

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
        masks = event_masks(
            attitude=attitude, z_error=z - reference[:, 3], varpi=varpi, omega=omega,
            det=det, cond=cond, finite=finite, criteria=self.criteria,
        )  # fmt: skip
        hits = [(k, CAUSES.index(c), c) for c, m in masks.items() if (k := _first(m)) is not None]
        stop = len(t)
        if hits:
            k, _, cause = min(hits)
            data = {"varpi": varpi, "attitude": attitude, "det": det, "cond": cond}
            self.event = Verdict(
                False, cause, float(t[k]), self.n_seen + k,
                _describe(cause, k, data, self.criteria),
            )  # fmt: skip
            stop = k + 1
        with np.errstate(invalid="ignore"):
            self.max_abs_attitude = np.fmax(
                self.max_abs_attitude, np.nanmax(np.abs(attitude[:stop]), axis=0)
            )
            self.min_abs_varpi = np.fmin(
                self.min_abs_varpi, np.nanmin(np.abs(varpi[:stop]), axis=0)
            )
            signs = np.asarray(REQUIRED_SIGNS, dtype=float)
            self.sign_change |= bool(np.any(varpi[:stop] * signs < 0.0))
        self.n_seen += stop
        self._last_t = float(t[stop - 1])
        keep_from = self.t_end - self.criteria.settle_window
        sel = t[:stop] >= keep_from - 1e-12
        if np.any(sel):
            self._tail_t = np.concatenate([self._tail_t, t[:stop][sel]])
            err_att = attitude[:stop][sel] - reference[:stop][sel, :3]
            self._tail_att = np.concatenate([self._tail_att, err_att])
            self._tail_z = np.concatenate([self._tail_z, (z - reference[:, 3])[:stop][sel]])
        return None if stop == len(t) else stop - 1

    def fail(self, cause: str, t: float, detail: str) -> None:
        """Record an event found outside the samples (e.g. ``integrator_failure``)."""
        if not self.done:
            self.event = Verdict(False, cause, float(t), self.n_seen, detail)

    def verdict(self) -> Verdict:
        """The verdict of the flight seen so far (call after the last update).

        Returns
        -------
        Verdict
        """
        if self.event is not None:
            return self.event
        crit = self.criteria
        complete = self._last_t >= self.t_end - 1e-9
        if not complete or self._tail_t.size == 0:
            return Verdict(
                False, "not_settled", self._last_t, max(self.n_seen - 1, 0),
                f"flight ended at t = {self._last_t:g} s before {self.t_end:g} s",
            )  # fmt: skip
        att_err = np.max(np.abs(wrap_angle(self._tail_att)), axis=0)
        z_err = float(np.max(np.abs(self._tail_z)))
        names = ("phi", "theta", "psi")
        bad = [f"|{n} error| up to {e:.4g} rad" for n, e in zip(names, att_err, strict=True)
               if e > crit.attitude_tol]  # fmt: skip
        if z_err > crit.z_tol:
            bad.append(f"|Z error| up to {z_err:.4g} m")
        if bad:
            detail = "; ".join(bad) + f" over the last {crit.settle_window:g} s"
            return Verdict(False, "not_settled", self._last_t, self.n_seen - 1, detail)
        return Verdict(True)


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
        t, attitude=attitude, z=z, varpi=varpi, omega=omega, det=det, cond=cond,
        finite=finite, reference=reference,
    )  # fmt: skip
    return mon.verdict()
