"""Gait schedules: tilt angles alpha(t) that move, with the rates the controller needs.

A schedule is data: a small frozen object whose :meth:`Schedule.expressions` gives
alpha(t), alpha'(t) and alpha''(t) as CasADi expressions of the time symbol, so the
dynamic-gait law (:mod:`tiltcas.track.dynamic_feedback`) receives the exact rates (the drift
of Eq. (12) gains the terms in alpha', the decoupling matrix keeps its form). A fixed
gait is the :class:`Constant` schedule.

Schedules:

* :class:`Constant`: alpha(t) = alpha0 (the gaits of the paper);
* :class:`Transition`: a minimum-jerk (quintic) switch between two gaits over a given
  time, s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (zero rate and acceleration at both ends),
  the smooth counterpart of the straight switch of Section 7;
* :class:`Periodic`: a Fourier series, the periodic gait of the paper's last sentence;
* :class:`Piecewise`: knots (t_k, alpha_k) from a CSV file joined by the shape-preserving
  cubic (PCHIP) of scipy: C^1, and it never leaves the range of its knots.

Every constructor validates its input (a schedule must stay inside (-pi/2, pi/2)) and
raises :class:`tiltcas.errors.ParameterError` before anything is flown.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.inputs import read_text
from tiltcas.model.params import as_gait, check_finite, check_positive

__all__ = [
    "Schedule",
    "Constant",
    "Transition",
    "Periodic",
    "Piecewise",
    "from_csv",
    "pchip_expressions",
    "read_csv_rows",
    "check_knots",
    "TILT_LIMIT",
    "MAX_CSV_BYTES",
    "MAX_CSV_ROWS",
]

#: Every tilt angle must stay strictly inside (-TILT_LIMIT, TILT_LIMIT), rad.
TILT_LIMIT: float = math.pi / 2
#: Largest CSV file of knots (schedule or reference), bytes: checked before it is read.
MAX_CSV_BYTES: int = 16 * 2**20
#: Largest number of CSV rows (knots): 10^5 knots build in about 6 s and 300 MB, and
#: every knot is a segment of the piecewise expression evaluated at each step.
MAX_CSV_ROWS: int = 100_000


def check_knots(name: str, tk: np.ndarray, y: np.ndarray, m: np.ndarray) -> None:
    """Refuse knots whose cubic segments overflow (values too large, or times too close).

    The Hermite coefficients of :func:`pchip_expressions` divide value differences by the
    knot gaps and their squares; they must all be finite.
    """
    h = np.diff(tk)[:, None]
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        d = (y[1:] - y[:-1]) / h
        coeffs = (d, (3 * d - 2 * m[:-1] - m[1:]) / h, (m[:-1] + m[1:] - 2 * d) / h**2, m)
    for c in coeffs:
        bad = np.flatnonzero(~np.isfinite(c).all(axis=-1))
        if bad.size:
            k = int(min(bad[0], tk.size - 2))
            raise ParameterError(
                name,
                f"knots t = {tk[k]:g} and {tk[k + 1]:g}",
                "knots whose slopes and curvatures are finite (values not that large, times not that close)",
            )


def _inside(name: str, values: np.ndarray) -> None:
    bad = np.flatnonzero(np.abs(np.asarray(values, float)).max(axis=-1) >= TILT_LIMIT)
    if bad.size:
        raise ParameterError(
            name, np.asarray(values)[bad[0]].tolist(), "tilt angles inside (-pi/2, pi/2) rad"
        )


@dataclass(frozen=True)
class Schedule:
    """Base class: a gait alpha(t) (4 tilt angles, rad) and its time derivatives."""

    def expressions(self, t: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        """(alpha, alpha', alpha'') at the scalar symbol ``t`` (rad, rad/s, rad/s^2)."""
        raise NotImplementedError

    @property
    def name(self) -> str:
        """Short description recorded with results."""
        return type(self).__name__.lower()

    def rate_bound(self) -> float:
        """An upper bound of max_t sum_i |alpha_i'(t)|, rad/s (for certified path checks)."""
        raise NotImplementedError

    @property
    def function(self) -> ca.Function:
        """``schedule(t) -> (alpha, alpha_dot, alpha_ddot)``, built once."""
        fn = self.__dict__.get("_function")
        if fn is None:
            t = ca.SX.sym("t")
            a, a1, a2 = self.expressions(t)
            fn = ca.Function("schedule", [t], [a, a1, a2], ["t"], ["alpha", "alpha_dot", "alpha_ddot"])
            object.__setattr__(self, "_function", fn)
        return fn

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """alpha, alpha', alpha'' at sample times, each of shape (N, 4)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = self.function.map(t.size)(t.reshape(1, -1))
        return tuple(np.asarray(o).T for o in out)  # type: ignore[return-value]


@dataclass(frozen=True)
class Constant(Schedule):
    """alpha(t) = gait: the fixed gait of the paper.

    Attributes
    ----------
    gait : tuple of 4 float
        Tilt angles, rad.
    """

    gait: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        g = as_gait(self.gait, "gait")
        _inside("gait", np.array([g]))
        object.__setattr__(self, "gait", g)

    def expressions(self, t: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:  # noqa: D102
        a = ca.DM(self.gait) + 0 * t
        return a, ca.SX.zeros(4) + 0 * t, ca.SX.zeros(4) + 0 * t

    def rate_bound(self) -> float:  # noqa: D102
        return 0.0


def min_jerk(tau: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """s, s', s'' of the quintic 10 tau^3 - 15 tau^4 + 6 tau^5 (tau in [0, 1], clamped)."""
    c = ca.fmin(ca.fmax(tau, 0), 1)
    inside = ca.logic_and(tau > 0, tau < 1)
    s = c**3 * (10 - 15 * c + 6 * c**2)
    s1 = ca.if_else(inside, 30 * c**2 * (1 - c) ** 2, 0)
    s2 = ca.if_else(inside, 60 * c * (1 - c) * (1 - 2 * c), 0)
    return s, s1, s2


@dataclass(frozen=True)
class Transition(Schedule):
    """Minimum-jerk switch from ``start`` to ``end`` during [t0, t0 + duration].

    alpha(t) = start + s(tau) (end - start), tau = (t - t0) / duration, with the quintic
    s of :func:`min_jerk`; the peak rate is 15/8 |end - start| / duration.

    Attributes
    ----------
    start, end : tuple of 4 float
        Gaits, rad.
    duration : float
        Length of the switch, s (> 0).
    t0 : float
        Start time of the switch, s.
    """

    start: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    end: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    duration: float = 1.0
    t0: float = 0.0

    def __post_init__(self) -> None:
        for nm in ("start", "end"):
            g = as_gait(getattr(self, nm), nm)
            _inside(nm, np.array([g]))
            object.__setattr__(self, nm, g)
        object.__setattr__(self, "duration", check_positive("duration", self.duration))
        object.__setattr__(self, "t0", check_finite("t0", self.t0))

    def expressions(self, t: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:  # noqa: D102
        d = ca.DM(self.end) - ca.DM(self.start)
        s, s1, s2 = min_jerk((t - self.t0) / self.duration)
        return ca.DM(self.start) + s * d, s1 / self.duration * d, s2 / self.duration**2 * d

    def rate_bound(self) -> float:  # noqa: D102
        return 15.0 / 8.0 * float(np.sum(np.abs(np.subtract(self.end, self.start)))) / self.duration

    def peak_rate(self) -> float:
        """max_t max_i |alpha_i'(t)|, rad/s (closed form)."""
        return 15.0 / 8.0 * float(np.max(np.abs(np.subtract(self.end, self.start)))) / self.duration


@dataclass(frozen=True)
class Periodic(Schedule):
    """Fourier series alpha(t) = mean + sum_k a_k cos(k w t) + b_k sin(k w t), w = 2 pi / period.

    Attributes
    ----------
    mean : tuple of 4 float
        Mean gait, rad.
    period : float
        Period, s (> 0).
    cos, sin : tuple of tuples of 4 float
        Coefficients a_k, b_k (k = 1..K), rad; the same number of harmonics each.
    """

    mean: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    period: float = 1.0
    cos: tuple[tuple[float, float, float, float], ...] = ()
    sin: tuple[tuple[float, float, float, float], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean", as_gait(self.mean, "mean"))
        object.__setattr__(self, "period", check_positive("period", self.period))
        a = tuple(as_gait(c, f"cos[{k}]") for k, c in enumerate(self.cos))
        b = tuple(as_gait(c, f"sin[{k}]") for k, c in enumerate(self.sin))
        n = max(len(a), len(b))
        a += ((0.0,) * 4,) * (n - len(a))
        b += ((0.0,) * 4,) * (n - len(b))
        object.__setattr__(self, "cos", a)
        object.__setattr__(self, "sin", b)
        # alpha'' has the terms (k w)^2 a_k, computed as floats: (n w)^2 must be finite
        # (a period of 1e-300 s overflows it).
        w = 2 * math.pi / self.period
        if not (math.isfinite(w) and math.isfinite((n * w) * (n * w))):
            raise ParameterError(
                "period",
                self.period,
                "a period long enough that the rates and accelerations of the gait are finite floats, s",
            )
        # Range check on a grid fine enough that, with the Lipschitz bound of the series,
        # the sampled maximum plus the slack between samples decides (-pi/2, pi/2).
        lip = self._lipschitz()
        n_pts = int(min(2e5, max(64 * (n + 1), math.ceil(lip * self.period / 1e-3))))
        tt = np.linspace(0.0, self.period, n_pts, endpoint=False)
        vals = self._values(tt)
        worst = int(np.argmax(np.abs(vals).max(axis=1)))
        if np.abs(vals).max() + lip * self.period / n_pts / 2 >= TILT_LIMIT:
            raise ParameterError(
                "periodic schedule",
                f"alpha = {vals[worst].round(6).tolist()} at t = {tt[worst]:.6g} s",
                "tilt angles inside (-pi/2, pi/2) rad at every time (with margin)",
            )

    def _lipschitz(self) -> float:
        w = 2 * math.pi / self.period
        return float(
            max(
                sum(
                    k * w * (abs(a[i]) + abs(b[i]))
                    for k, (a, b) in enumerate(zip(self.cos, self.sin, strict=True), 1)
                )
                for i in range(4)
            )
        )

    def _values(self, t: np.ndarray) -> np.ndarray:
        w = 2 * math.pi / self.period
        out = np.tile(np.asarray(self.mean), (t.size, 1))
        for k, (a, b) in enumerate(zip(self.cos, self.sin, strict=True), 1):
            out += np.outer(np.cos(k * w * t), a) + np.outer(np.sin(k * w * t), b)
        return out

    def expressions(self, t: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:  # noqa: D102
        w = 2 * math.pi / self.period
        a0, a1, a2 = ca.DM(self.mean) + 0 * t, ca.SX.zeros(4), ca.SX.zeros(4)
        for k, (a, b) in enumerate(zip(self.cos, self.sin, strict=True), 1):
            c, s = ca.cos(k * w * t), ca.sin(k * w * t)
            A, B = ca.DM(a), ca.DM(b)
            a0 = a0 + c * A + s * B
            a1 = a1 + k * w * (-s * A + c * B)
            a2 = a2 - (k * w) ** 2 * (c * A + s * B)
        return a0, a1, a2

    def rate_bound(self) -> float:  # noqa: D102
        w = 2 * math.pi / self.period
        return float(
            sum(
                k * w * (np.sum(np.abs(a)) + np.sum(np.abs(b)))
                for k, (a, b) in enumerate(zip(self.cos, self.sin, strict=True), 1)
            )
        )


@dataclass(frozen=True)
class Piecewise(Schedule):
    """Knots (t_k, alpha_k) joined by the shape-preserving cubic (PCHIP), held outside.

    Between knots each angle is the monotone piecewise cubic Hermite interpolant of
    Fritsch and Carlson (``scipy.interpolate.PchipInterpolator``): continuous rate, no
    overshoot, so the schedule stays within the range of its knots. Before the first and
    after the last knot the end gaits are held (rate zero).

    Attributes
    ----------
    times : tuple of float
        Strictly increasing knot times, s (at least 2).
    gaits : tuple of tuples of 4 float
        One gait per knot, rad.
    source : str
        Where the knots came from (recorded with results).
    """

    times: tuple[float, ...] = (0.0, 1.0)
    gaits: tuple[tuple[float, float, float, float], ...] = ((0.0,) * 4, (0.0,) * 4)
    source: str = ""
    _slopes: np.ndarray = field(default=None, init=False, repr=False, compare=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        from scipy.interpolate import PchipInterpolator

        t = np.array([check_finite(f"times[{k}]", v) for k, v in enumerate(self.times)])
        if t.size < 2:
            raise ParameterError("times", list(self.times), "at least 2 knot times")
        if len(self.gaits) != t.size:
            raise ParameterError("gaits", len(self.gaits), f"one gait per knot time ({t.size})")
        steps = np.diff(t)
        if np.any(steps <= 0):
            k = int(np.flatnonzero(steps <= 0)[0])
            raise ParameterError(
                "times", f"t[{k}] = {t[k]:g}, t[{k + 1}] = {t[k + 1]:g}", "strictly increasing knot times"
            )
        g = np.array([as_gait(v, f"gaits[{k}]") for k, v in enumerate(self.gaits)])
        _inside("gaits", g)
        check_knots("times", t, g, np.zeros_like(g))  # before PCHIP, which fails on overflow
        slopes = PchipInterpolator(t, g, axis=0).derivative()(t)
        check_knots("times", t, g, slopes)
        object.__setattr__(self, "times", tuple(t.tolist()))
        object.__setattr__(self, "gaits", tuple(tuple(r) for r in g.tolist()))
        object.__setattr__(self, "_slopes", slopes)

    def expressions(self, t: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:  # noqa: D102
        return pchip_expressions(t, np.asarray(self.times), np.asarray(self.gaits), self._slopes)

    def rate_bound(self) -> float:  # noqa: D102
        # |p'| of a cubic Hermite segment is at most max(|m_k|, |m_k+1|) + 3/2 |secant| ...
        # bounded here by sampling each segment densely plus the bound of p'' times the gap.
        tk = np.asarray(self.times)
        tt = np.concatenate([np.linspace(a, b, 65) for a, b in zip(tk[:-1], tk[1:], strict=True)])
        _, a1, a2 = self.evaluate(tt)
        gap = float(np.max(np.diff(tk))) / 64
        return float(np.max(np.sum(np.abs(a1), axis=1)) + np.max(np.sum(np.abs(a2), axis=1)) * gap)

    @property
    def name(self) -> str:  # noqa: D102
        return f"piecewise({self.source})" if self.source else "piecewise"


def pchip_expressions(t: ca.SX, tk: np.ndarray, y: np.ndarray, m: np.ndarray) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Piecewise cubic Hermite through (tk, y) with slopes m, held outside; value, rate, acceleration.

    Parameters
    ----------
    t : casadi.SX
        Scalar time symbol.
    tk : ndarray (n,)
        Strictly increasing knot times.
    y, m : ndarray (n, d)
        Values and slopes at the knots (e.g. PCHIP slopes).

    Returns
    -------
    tuple of 3 casadi.SX (d,)
    """
    h = np.diff(tk)[:, None]
    # Hermite cubic of each segment: y_k + m_k s + c2 s^2 + c3 s^3, s = t - t_k.
    d = (y[1:] - y[:-1]) / h
    c2 = (3 * d - 2 * m[:-1] - m[1:]) / h
    c3 = (m[:-1] + m[1:] - 2 * d) / h**2
    tc = ca.fmin(ca.fmax(t, tk[0]), tk[-1])
    inside = ca.logic_and(t > tk[0], t < tk[-1])
    n = tk.size - 1

    def pw(values: np.ndarray) -> ca.SX:  # piecewise constant over the segments
        return ca.pw_const(tc, ca.DM(tk[1:-1]), ca.DM(values)) if n > 1 else ca.SX(values[0]) + 0 * t

    s = tc - pw(tk[:-1])
    a0, a1, a2 = [], [], []
    for i in range(y.shape[1]):
        k0, k1, k2, k3 = pw(y[:-1, i]), pw(m[:-1, i]), pw(c2[:, i]), pw(c3[:, i])
        a0.append(k0 + s * (k1 + s * (k2 + s * k3)))
        a1.append(ca.if_else(inside, k1 + s * (2 * k2 + 3 * s * k3), 0))
        a2.append(ca.if_else(inside, 2 * k2 + 6 * s * k3, 0))
    return ca.vertcat(*a0), ca.vertcat(*a1), ca.vertcat(*a2)


def _short(row: list[str], width: int = 80) -> list[str]:
    """A CSV row for a message: each field cut to ``width`` characters."""
    return [c if len(c) <= width else c[:width] + f"... ({len(c)} characters)" for c in row]


def read_csv_rows(path: str | Path, n_columns: int, layout: str) -> np.ndarray:
    """Numeric rows of a CSV file (an optional non-numeric header row is skipped).

    Parameters
    ----------
    path : path
        The file.
    n_columns : int
        Numbers expected on each row.
    layout : str
        The expected columns, for error messages (e.g. ``"t,X,Y,Z"``).

    Returns
    -------
    ndarray (n_rows, n_columns)

    Raises
    ------
    ParameterError
        On a missing file, an empty file or a row without ``n_columns`` finite numbers.
    """
    p = Path(path)
    if not p.is_file():
        raise ParameterError("file", str(p), f"an existing CSV file with columns {layout}")
    # A regular UTF-8 file of at most MAX_CSV_BYTES, its size checked before it is read.
    text = read_text(p, "file", MAX_CSV_BYTES, kind="CSV")
    reader = csv.reader(io.StringIO(text))  # lines one at a time: the row limit bounds memory
    rows = []
    try:
        for r in reader:
            if r and any(c.strip() for c in r):
                rows.append(r)
                if len(rows) > MAX_CSV_ROWS + 1:  # + 1: a header
                    raise ParameterError("file", str(p), f"a CSV file of at most {MAX_CSV_ROWS} rows")
    except csv.Error as exc:  # e.g. a field over csv.field_size_limit() (131,072 characters)
        raise ParameterError(f"{p.name} line {reader.line_num}", str(exc), f"a CSV row {layout}") from None
    out = []
    for k, row in enumerate(rows):
        try:
            vals = [float(c) for c in row]
        except ValueError:
            if k == 0:
                continue  # header
            raise ParameterError(
                f"{p.name} row {k + 1}", _short(row), f"{n_columns} numbers {layout}"
            ) from None
        if len(vals) != n_columns or not all(math.isfinite(v) for v in vals):
            raise ParameterError(f"{p.name} row {k + 1}", _short(row), f"{n_columns} finite numbers {layout}")
        out.append(vals)
    if not out:
        raise ParameterError("file", str(p), f"a CSV file with at least one row {layout}")
    return np.array(out)


def from_csv(path: str | Path) -> Piecewise:
    """Read a :class:`Piecewise` schedule from a CSV file ``t,alpha1,alpha2,alpha3,alpha4``.

    A first row that is not numeric is taken as a header. Times must be strictly
    increasing; every angle finite and inside (-pi/2, pi/2) rad.

    Raises
    ------
    ParameterError
        On a missing file, a row without 5 numbers, missing or non-monotone times.
    """
    rows = read_csv_rows(path, 5, "t,alpha1,alpha2,alpha3,alpha4")
    return Piecewise(
        tuple(rows[:, 0].tolist()), tuple(tuple(r) for r in rows[:, 1:].tolist()), Path(path).name
    )
