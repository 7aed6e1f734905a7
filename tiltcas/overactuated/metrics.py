"""Metrics of the Section 6.3 comparison, computed from :class:`~.flight.OAFlight` samples.

Definitions (all on the stored samples, spaced ``config.dt``):

settling time of an output
    the earliest time after which |e(t)| <= band for every later sample, with e the
    output error (attitude errors wrapped to (-pi, pi]) and band = 5 % of the peak
    |e| (:data:`SETTLING_FRACTION`), at least :data:`SETTLING_FLOOR` (1e-6 rad or m, so
    that round-off of an output that never moves is not timed); None when the
    output has not settled by the end of the flight or the flight stopped on an event.
    ``settling_time_abs`` uses instead the settling tolerance of the stability
    criterion (``attitude_tol`` rad, ``z_tol`` m), which a small excursion never leaves;
overshoot of an output
    with e* the error of largest magnitude (at t*, t = 0 included), the largest
    excursion of the opposite sign after t*: max(0, max_{t > t*} -sign(e*) e(t)), in
    the output's unit. For a start at rest on the reference (the paper's start) e* is
    the first deviation and the overshoot is how far the output swings back past zero;
excursion of an output
    how far |e| grows beyond its initial value: max(0, max_t |e(t)| - |e(0)|); for the
    paper's start (e(0) = 0) it is the peak deviation, for a perturbed start the part of
    an oscillation that exceeds the initial error (the overshoot above misses it when
    the response keeps oscillating with growing amplitude);
peak |alpha|, peak |d alpha/dt|
    over all rotors and samples (a peak faster than the sample spacing is missed:
    the peak tilt rate is a lower bound);
tilt travel
    total variation sum_i sum_k |alpha_i(t_{k+1}) - alpha_i(t_k)|, rad (converges to
    int sum_i |d alpha_i/dt| dt and does not depend on sampling a peak);
control effort
    int sum_i |d varpi_i/dt| dt, the total change of propeller speed, rad/s (the
    same physical quantity for the four-input and the eight-input controllers).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from tiltcas.flight.stability import wrap_angle
from tiltcas.model.params import StabilityCriteria
from tiltcas.overactuated.flight import OAFlight


def _peak(a) -> float:
    """Largest |a| over the samples that are not NaN; NaN (without NumPy's warning) if none is.

    E.g. the tilt rate of a flight that stopped at its first sample.
    """
    a = np.abs(np.asarray(a, dtype=float))
    return float(np.nanmax(a)) if np.any(~np.isnan(a)) else float("nan")


__all__ = [
    "FlightMetrics",
    "flight_metrics",
    "settling_time",
    "overshoot",
    "OUTPUTS",
    "SETTLING_FRACTION",
    "SETTLING_FLOOR",
]

#: Settling band as a fraction of the peak error.
SETTLING_FRACTION: float = 0.05
#: Smallest settling band, rad or m: errors below it are round-off, not a response.
SETTLING_FLOOR: float = 1.0e-6

#: Outputs of the common task (attitude-altitude of Section 5.3).
OUTPUTS: tuple[str, ...] = ("phi", "theta", "psi", "Z")


def settling_time(t: np.ndarray, e: np.ndarray, tol: float) -> float | None:
    """Earliest time after which |e| <= tol at every later sample (None if the last exceeds).

    Parameters
    ----------
    t, e : ndarray (N,)
    tol : float

    Returns
    -------
    float or None
    """
    outside = np.flatnonzero(~(np.abs(e) <= tol))
    if outside.size == 0:
        return float(t[0])
    k = int(outside[-1])
    return None if k == len(t) - 1 else float(t[k + 1])


def overshoot(e: np.ndarray) -> float:
    """max(0, max_{k > k*} -sign(e*) e_k) with e* = e_{k*} the error of largest magnitude."""
    if e.size == 0 or not np.all(np.isfinite(e)):
        return float("nan")
    k = int(np.argmax(np.abs(e)))
    if e[k] == 0.0 or k == len(e) - 1:
        return 0.0
    return float(max(0.0, np.max(-np.sign(e[k]) * e[k + 1 :])))


def _solve_stats(ms: np.ndarray) -> dict | None:
    if ms.size < 2:
        return None if ms.size == 0 else {"first": float(ms[0])}
    rest = ms[1:]
    return {
        "first": float(ms[0]),
        "median": float(np.median(rest)),
        "p95": float(np.percentile(rest, 95)),
        "max": float(np.max(rest)),
    }


@dataclass(frozen=True)
class FlightMetrics:
    """The metrics row of one flight (see the module docstring for the definitions).

    Attributes
    ----------
    controller, start, integrator : str
    settling_time : dict of str to float or None
        Per output of :data:`OUTPUTS` and ``"all"`` (the largest; None if any is None),
        5 % band of the peak error.
    settling_time_abs : dict of str to float or None
        The same with the criterion's absolute tolerances.
    overshoot : dict of str to float
        Per output, rad or m.
    peak_error : dict of str to float
        max |e| per output.
    excursion : dict of str to float
        max(0, max |e| - |e(0)|) per output.
    max_abs_alpha, max_abs_alpha_dot, tilt_travel, control_effort : float
    verdict : str
        ``stable`` or ``unstable``.
    cause : str or None
    t_fail : float or None
    t_end : float
    solve_ms : dict or None
        ``first``, ``median``, ``p95``, ``max`` (the last three after the first solve) of
        the wall time per solve, ms.
    solve_cpu_ms : dict or None
        The same of the solving thread's CPU time, ms: on a loaded machine the wall time
        also holds the time the thread waited for a core (preemption), this does not.
    n_faults : int
    """

    controller: str
    start: str
    integrator: str
    settling_time: dict
    settling_time_abs: dict
    overshoot: dict
    peak_error: dict
    excursion: dict
    max_abs_alpha: float
    max_abs_alpha_dot: float
    tilt_travel: float
    control_effort: float
    verdict: str
    cause: str | None
    t_fail: float | None
    t_end: float
    solve_ms: dict | None = None
    n_faults: int = 0
    solve_cpu_ms: dict | None = None
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready dict (the contract of ``tiltcas compare --json``)."""
        return asdict(self)


def flight_metrics(
    flight: OAFlight, start: str, criteria: StabilityCriteria = StabilityCriteria()
) -> FlightMetrics:
    """Compute the metrics row of one flight.

    Parameters
    ----------
    flight : OAFlight
    start : str
        Name of the initial condition.
    criteria : StabilityCriteria
        Supplies the settling tolerances.

    Returns
    -------
    FlightMetrics
    """
    t = flight.t
    errors = {
        "phi": wrap_angle(flight.attitude[:, 0]),
        "theta": wrap_angle(flight.attitude[:, 1]),
        "psi": wrap_angle(flight.attitude[:, 2]),
        "Z": flight.z,
    }
    tols = {
        "phi": criteria.attitude_tol,
        "theta": criteria.attitude_tol,
        "psi": criteria.attitude_tol,
        "Z": criteria.z_tol,
    }
    v = flight.verdict
    failed_event = not v.stable and v.cause != "not_settled"
    st: dict[str, float | None] = {}
    st_abs: dict[str, float | None] = {}
    for name, e in errors.items():
        peak = _peak(e)
        band = max(SETTLING_FRACTION * peak, SETTLING_FLOOR)
        st[name] = None if failed_event else settling_time(t, e, band)
        st_abs[name] = None if failed_event else settling_time(t, e, tols[name])
    for d in (st, st_abs):
        d["all"] = None if any(d[n] is None for n in OUTPUTS) else max(d[n] for n in OUTPUTS)
    with np.errstate(invalid="ignore"):
        travel = float(np.nansum(np.abs(np.diff(flight.alpha, axis=0))))
        vd = np.abs(flight.varpi_dot)
        effort = float(np.nansum(0.5 * (vd[1:] + vd[:-1]).sum(axis=1) * np.diff(t))) if len(t) > 1 else 0.0
        return FlightMetrics(
            controller=flight.controller,
            start=start,
            integrator=flight.integrator,
            settling_time=st,
            settling_time_abs=st_abs,
            overshoot={n: overshoot(e) for n, e in errors.items()},
            peak_error={n: _peak(e) for n, e in errors.items()},
            excursion={n: float(max(0.0, _peak(e) - abs(e[0]))) for n, e in errors.items()},
            max_abs_alpha=_peak(flight.alpha),
            max_abs_alpha_dot=_peak(flight.alpha_dot),
            tilt_travel=travel,
            control_effort=effort,
            verdict=v.label,
            cause=v.cause,
            t_fail=v.t_fail,
            t_end=float(t[-1]),
            solve_ms=_solve_stats(flight.solve_ms),
            n_faults=len(flight.faults),
            solve_cpu_ms=_solve_stats(flight.solve_cpu_ms),
        )
