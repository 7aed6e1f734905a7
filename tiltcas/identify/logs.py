"""Flight logs for identification: the CSV schema, PX4 ULog through ``pyulog``, and the checks.

A :class:`FlightLog` holds what the estimator needs on one time grid, in tiltcas's frames
(body axes with z along the untilted rotor axes, x towards rotor 1 and y towards rotor 2;
world Z up, the frames of Eqs. (1)-(7)):

==============  ========  =======================================================
CSV column      unit      meaning
==============  ========  =======================================================
``t``           s         time stamps, strictly increasing
``varpi1..4``   rad/s     propeller speeds (signed as Eq. (1): varpi_1,3 < 0;
                          magnitudes only are accepted and signed so)
``p, q, r``     rad/s     body rates (gyroscope)
``fx, fy, fz``  m/s^2     specific force in body axes (accelerometer at the
                          centre of mass: reads +g on fz in hover)
``qw..qz``      -         optional attitude quaternion W_R (Hamilton, scalar first)
``phi..psi``    rad       optional attitude as the Z-Y-X Euler angles of Eq. (2)
``alpha1..4``   rad       optional tilt angles (else the gait given to identify)
==============  ========  =======================================================

The attitude is read and checked but the estimator does not need it: the moment and
thrust equations in body axes do not depend on it (:mod:`tiltcas.identify.model`).

Bad input is a :class:`tiltcas.errors.ParameterError` naming the problem: a missing
column or topic, a time stamp that repeats or goes back (its index), a share of
non-finite samples above :data:`MAX_BAD_SHARE` (below it the rows are dropped and counted,
the gaps interpolated on the uniform grid), a gap longer than :data:`MAX_GAP`, a log
shorter than :data:`MIN_DURATION`.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.inputs import read_text
from tiltcas.model.params import REQUIRED_SIGNS

__all__ = [
    "FlightLog",
    "CSV_COLUMNS",
    "MAX_BAD_SHARE",
    "MAX_GAP",
    "MIN_DURATION",
    "MAX_LOG_BYTES",
    "ULOG_TOPICS",
    "MotorMap",
    "read_log",
    "read_csv_log",
    "read_ulog",
    "write_csv_log",
    "prepare_log",
    "euler_from_quaternion",
]

#: Required CSV columns and their units.
CSV_COLUMNS: dict[str, str] = {
    "t": "s",
    **{f"varpi{i}": "rad/s" for i in range(1, 5)},
    "p": "rad/s",
    "q": "rad/s",
    "r": "rad/s",
    "fx": "m/s^2",
    "fy": "m/s^2",
    "fz": "m/s^2",
}
_QUAT = ("qw", "qx", "qy", "qz")
_EULER = ("phi", "theta", "psi")
_ALPHA = tuple(f"alpha{i}" for i in range(1, 5))
#: Largest share of samples with a NaN or infinite entry that is dropped (above: refused).
MAX_BAD_SHARE = 0.05
#: Longest gap between kept samples, s (dropped rows, or missing ULog messages).
MAX_GAP = 0.1
#: Shortest log, s.
MIN_DURATION = 5.0
#: Largest log file read, bytes.
MAX_LOG_BYTES = 512 * 2**20
_RPM = 2.0 * math.pi / 60.0

#: The PX4 topics read from a ULog, in order of preference per quantity (fields in brackets).
ULOG_TOPICS: dict[str, tuple[str, ...]] = {
    "body rates": ("vehicle_angular_velocity[xyz]", "sensor_combined[gyro_rad]"),
    "specific force": ("vehicle_acceleration[xyz]", "sensor_combined[accelerometer_m_s2]"),
    "attitude": ("vehicle_attitude[q]",),
    "motor speeds": ("esc_status[esc[i].esc_rpm]", "actuator_outputs[output] with --motor-map"),
}


@dataclass(frozen=True)
class FlightLog:
    """Signals of one flight on one uniform time grid, tiltcas's frames and units.

    Attributes
    ----------
    t : ndarray (N,)
        Time, s (uniform).
    varpi : ndarray (N, 4)
        Propeller speeds, rad/s, signed as Eq. (1).
    omega : ndarray (N, 3)
        Body rates, rad/s.
    force : ndarray (N, 3)
        Specific force in body axes, m/s^2.
    attitude : ndarray (N, 3) or None
        (phi, theta, psi), rad.
    alpha : ndarray (N, 4) or None
        Tilt angles, rad.
    source : str
    notes : tuple of str
        What reading did (rows dropped, signs applied, units converted).
    """

    t: np.ndarray
    varpi: np.ndarray
    omega: np.ndarray
    force: np.ndarray
    attitude: np.ndarray | None = None
    alpha: np.ndarray | None = None
    source: str = "log"
    notes: tuple[str, ...] = field(default=())

    @property
    def dt(self) -> float:
        """Sample period, s."""
        return float(self.t[1] - self.t[0])

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    def slice(self, start: int, stop: int) -> FlightLog:
        """The samples ``start:stop``."""

        def cut(a):
            return None if a is None else a[start:stop]

        return replace(
            self,
            t=self.t[start:stop],
            varpi=self.varpi[start:stop],
            omega=self.omega[start:stop],
            force=self.force[start:stop],
            attitude=cut(self.attitude),
            alpha=cut(self.alpha),
        )


@dataclass(frozen=True)
class MotorMap:
    """Propeller speed from a normalised actuator output (ULog without ``esc_status``).

    varpi = speed_min + (speed_max - speed_min) * (out - out_min) / (out_max - out_min):
    an affine map of the command, the steady state of the motor (its lag is not modelled;
    an error of the map's scale shows up as an error of K_f and K_m).
    """

    out_min: float
    out_max: float
    speed_min: float
    speed_max: float

    @classmethod
    def parse(cls, text: str) -> MotorMap:
        """From ``OUT_MIN,OUT_MAX,SPEED_MIN,SPEED_MAX`` (e.g. ``1000,2000,0,1100``)."""
        try:
            vals = [float(v) for v in str(text).split(",")]
        except ValueError:
            vals = []
        if (
            len(vals) != 4
            or not all(math.isfinite(v) for v in vals)
            or vals[1] <= vals[0]
            or vals[3] <= vals[2]
        ):
            raise ParameterError(
                "motor_map",
                text,
                "OUT_MIN,OUT_MAX,SPEED_MIN,SPEED_MAX with OUT_MIN < OUT_MAX, SPEED_MIN < SPEED_MAX",
            )
        return cls(*vals)

    def speed(self, out: np.ndarray) -> np.ndarray:
        """Speed magnitudes, rad/s."""
        return self.speed_min + (self.speed_max - self.speed_min) * (out - self.out_min) / (
            self.out_max - self.out_min
        )


def euler_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles (phi, theta, psi) of Eq. (2) of unit quaternions (N, 4), scalar first."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    r21, r11 = 2 * (x * y + w * z), 1 - 2 * (y * y + z * z)
    r31 = 2 * (x * z - w * y)
    r32, r33 = 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return np.column_stack([np.arctan2(r32, r33), np.arctan2(-r31, np.hypot(r32, r33)), np.arctan2(r21, r11)])


def _signed_speeds(varpi: np.ndarray, notes: list[str]) -> np.ndarray:
    finite = varpi[np.all(np.isfinite(varpi), axis=1)]
    if finite.size and np.all(finite >= 0):
        notes.append("motor speeds given as magnitudes: signed as Eq. (1) (varpi_1,3 < 0)")
        return varpi * np.asarray(REQUIRED_SIGNS, float)
    wrong = np.asarray(REQUIRED_SIGNS) * np.median(finite, axis=0) < 0 if finite.size else []
    if np.any(wrong):
        i = int(np.flatnonzero(wrong)[0]) + 1
        raise ParameterError(
            f"varpi{i}",
            float(np.median(finite[:, i - 1])),
            "the sign of Eq. (1) (varpi_1,3 < 0, varpi_2,4 > 0)",
        )
    return varpi


def prepare_log(
    t: np.ndarray,
    varpi: np.ndarray,
    omega: np.ndarray,
    force: np.ndarray,
    attitude: np.ndarray | None = None,
    alpha: np.ndarray | None = None,
    source: str = "log",
    notes: Sequence[str] = (),
) -> FlightLog:
    """Check raw samples and put them on a uniform grid (the checks of the module docstring).

    Raises
    ------
    ParameterError
        Naming the problem (time stamps, non-finite share, gaps, length).
    """
    notes = list(notes)
    t = np.asarray(t, float)
    n = t.size
    if n < 10:
        raise ParameterError(
            f"{source}: samples", n, f"a log of at least {MIN_DURATION:g} s (it has {n} samples)"
        )
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise ParameterError(f"{source}: t[{i}]", float(t[i]), "finite time stamps")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.flatnonzero(d <= 0)[0]) + 1
        what = "a duplicated time stamp" if d[i - 1] == 0 else "a time stamp that goes back"
        raise ParameterError(
            f"{source}: t[{i}]",
            float(t[i]),
            f"strictly increasing time stamps ({what}: t[{i - 1}] = {t[i - 1]!r})",
        )
    cols = [np.asarray(varpi, float), np.asarray(omega, float), np.asarray(force, float)]
    extra = [None if a is None else np.asarray(a, float) for a in (attitude, alpha)]
    all_cols = np.hstack(cols + [a for a in extra if a is not None])
    bad = ~np.all(np.isfinite(all_cols), axis=1)
    share = bad.mean()
    if share > MAX_BAD_SHARE:
        raise ParameterError(
            f"{source}: non-finite samples",
            f"{int(bad.sum())} of {n} ({100 * share:.1f} %)",
            f"at most {100 * MAX_BAD_SHARE:g} % of the samples with a NaN or infinite entry "
            "(they are dropped)",
        )
    if bad.any():
        notes.append(f"dropped {int(bad.sum())} of {n} samples with a NaN or infinite entry")
    keep = ~bad
    tk = t[keep]
    gaps = np.diff(tk)
    if gaps.size and gaps.max() > MAX_GAP:
        i = int(np.argmax(gaps))
        raise ParameterError(
            f"{source}: gap", f"{gaps[i]:.3g} s after t = {tk[i]:.6g} s", f"gaps of at most {MAX_GAP:g} s"
        )
    if tk[-1] - tk[0] < MIN_DURATION:
        raise ParameterError(
            f"{source}: duration", float(tk[-1] - tk[0]), f"a log of at least {MIN_DURATION:g} s"
        )
    dt = float(np.median(np.diff(t)))
    m = int(math.floor((tk[-1] - tk[0]) / dt + 1e-9)) + 1
    grid = tk[0] + dt * np.arange(m)
    uniform = np.max(np.abs(np.diff(t) - dt)) <= 1e-6 * dt and not bad.any()

    def on_grid(a: np.ndarray | None) -> np.ndarray | None:
        if a is None:
            return None
        a = a[keep]
        if uniform:
            return a[:m].copy()
        return np.column_stack([np.interp(grid, tk, a[:, j]) for j in range(a.shape[1])])

    if not uniform:
        notes.append(f"resampled on a uniform grid of {dt:.6g} s (linear interpolation)")
    att = on_grid(extra[0])
    if att is not None and att.shape[1] == 3:  # Euler angles: interpolate the unwrapped yaw
        pass
    varpi_g = _signed_speeds(on_grid(cols[0]), notes)
    return FlightLog(
        grid, varpi_g, on_grid(cols[1]), on_grid(cols[2]), att, on_grid(extra[1]), source, tuple(notes)
    )


def read_csv_log(path: str | Path, speed_unit: str = "rad/s") -> FlightLog:
    """Read a CSV log of the schema of the module docstring.

    Parameters
    ----------
    path : str or Path
    speed_unit : str
        Unit of the ``varpi`` columns: ``"rad/s"`` (the schema) or ``"rpm"`` (converted).

    Raises
    ------
    ParameterError
        A missing column (named), a value that is not a number, or a failed check of
        :func:`prepare_log`.
    """
    name = str(path)
    text = read_text(path, "log", limit=MAX_LOG_BYTES, kind="CSV")
    lines = text.splitlines()
    while lines and (not lines[0].strip() or lines[0].lstrip().startswith("#")):
        lines.pop(0)
    if not lines:
        raise ParameterError("log", name, "a CSV file with a header row")
    header = [h.strip() for h in lines[0].split(",")]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise ParameterError(
            f"{name}: columns",
            ", ".join(missing),
            "the columns " + ", ".join(CSV_COLUMNS) + " (docs/identification.md)",
        )
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise ParameterError(f"{name}: columns", ", ".join(dup), "each column once")
    try:
        data = np.loadtxt(io.StringIO("\n".join(lines[1:])), delimiter=",", ndmin=2, comments="#")
    except ValueError as exc:
        raise ParameterError(
            f"{name}: values", str(exc).splitlines()[0][:160], "numbers in every column"
        ) from None
    if data.shape[1] != len(header):
        raise ParameterError(
            f"{name}: row width", data.shape[1], f"{len(header)} values per row (the header's)"
        )

    def col(names: Sequence[str]) -> np.ndarray:
        return data[:, [header.index(c) for c in names]]

    notes = []
    varpi = col([f"varpi{i}" for i in range(1, 5)])
    if speed_unit == "rpm":
        varpi = varpi * _RPM
        notes.append("motor speeds converted from rpm to rad/s")
    elif speed_unit != "rad/s":
        raise ParameterError("speed_unit", speed_unit, "'rad/s' or 'rpm'")
    attitude = None
    if all(c in header for c in _QUAT):
        q = col(_QUAT)
        attitude = euler_from_quaternion(np.where(np.isfinite(q), q, np.nan))
    elif all(c in header for c in _EULER):
        attitude = col(_EULER)
    alpha = col(_ALPHA) if all(c in header for c in _ALPHA) else None
    return prepare_log(
        col(["t"])[:, 0], varpi, col(["p", "q", "r"]), col(["fx", "fy", "fz"]), attitude, alpha, name, notes
    )


def write_csv_log(log: FlightLog, path: str | Path) -> Path:
    """Write a log in the CSV schema (every column of the log; the attitude as Euler angles)."""
    names = list(CSV_COLUMNS)
    parts = [log.t[:, None], log.varpi, log.omega, log.force]
    if log.attitude is not None:
        names += list(_EULER)
        parts.append(log.attitude)
    if log.alpha is not None:
        names += list(_ALPHA)
        parts.append(log.alpha)
    buf = io.StringIO()
    np.savetxt(buf, np.hstack(parts), delimiter=",", fmt="%.10g", header=",".join(names), comments="")
    Path(path).write_text(buf.getvalue())
    return Path(path)


def _ulog_field(ulog, topic: str, fields: Sequence[str]) -> tuple[np.ndarray, np.ndarray] | None:
    for d in ulog.data_list:
        if d.name == topic and d.multi_id == 0:
            if not all(f in d.data for f in fields):
                return None
            return d.data["timestamp"] * 1e-6, np.column_stack([d.data[f] for f in fields]).astype(float)
    return None


def read_ulog(
    path: str | Path, motor_map: MotorMap | None = None, motor_order: Sequence[int] = (0, 1, 2, 3)
) -> FlightLog:
    """Read a PX4 ULog (``pyulog``), in tiltcas's frames.

    Topics (:data:`ULOG_TOPICS`): the body rates of ``vehicle_angular_velocity`` (else
    ``sensor_combined.gyro_rad``) give the time grid; the specific force of
    ``vehicle_acceleration`` (else ``sensor_combined.accelerometer_m_s2``), the attitude of
    ``vehicle_attitude.q`` and the motor speeds are interpolated onto it. Motor speeds come
    from ``esc_status.esc[i].esc_rpm`` (rpm, converted to rad/s); where the log has only
    ``actuator_outputs.output[i]``, ``motor_map`` turns the outputs into speeds
    (:class:`MotorMap`). PX4's body frame is FRD and its world frame NED; tiltcas's are
    FLU-like (z up): y and z of every body vector change sign, and W_R = D R_PX4 D with
    D = diag(1, -1, -1). ``motor_order[i]`` is the PX4 motor index of tiltcas's rotor
    i + 1 (rotor 1 on +x, 2 on +y, 3 on -x, 4 on -y). The tilt angles come from ``--gait``.

    Raises
    ------
    ParameterError
        pyulog missing, a file it cannot parse, a missing topic (named).
    """
    try:
        from pyulog import ULog
    except ImportError:
        raise ParameterError(
            "format", "ulog", "the pyulog package to read ULog files (pip install 'tiltcas[ulog]')"
        ) from None
    name = str(path)
    if not Path(name).is_file():
        raise ParameterError("log", name, "a readable ULog file")
    order = [int(i) for i in motor_order]
    if len(order) != 4 or len(set(order)) != 4 or min(order) < 0:
        raise ParameterError("motor_order", motor_order, "four distinct PX4 motor indices >= 0")
    try:
        ulog = ULog(name)
    except Exception as exc:  # noqa: BLE001 - pyulog raises bare exceptions on a bad file
        raise ParameterError(
            "log", name, f"a ULog file pyulog can read ({type(exc).__name__}: {exc})"
        ) from None
    flip = np.array([1.0, -1.0, -1.0])
    gyro = _ulog_field(ulog, "vehicle_angular_velocity", [f"xyz[{i}]" for i in range(3)])
    if gyro is None:
        gyro = _ulog_field(ulog, "sensor_combined", [f"gyro_rad[{i}]" for i in range(3)])
    acc = _ulog_field(ulog, "vehicle_acceleration", [f"xyz[{i}]" for i in range(3)])
    if acc is None:
        acc = _ulog_field(ulog, "sensor_combined", [f"accelerometer_m_s2[{i}]" for i in range(3)])
    notes = []
    esc = _ulog_field(ulog, "esc_status", [f"esc[{i}].esc_rpm" for i in order])
    if esc is not None:
        motors = (esc[0], np.abs(esc[1]) * _RPM)
        notes.append("motor speeds from esc_status.esc_rpm (rpm -> rad/s)")
    else:
        out = _ulog_field(ulog, "actuator_outputs", [f"output[{i}]" for i in order])
        if out is not None and motor_map is None:
            raise ParameterError(
                f"{name}: motor speeds",
                "actuator_outputs only",
                "esc_status in the log, or --motor-map OUT_MIN,OUT_MAX,SPEED_MIN,SPEED_MAX "
                "for actuator_outputs",
            )
        motors = None if out is None else (out[0], motor_map.speed(out[1]))
        if out is not None:
            notes.append("motor speeds from actuator_outputs through the motor map (steady-state, no lag)")
    for what, got in (("body rates", gyro), ("specific force", acc), ("motor speeds", motors)):
        if got is None:
            raise ParameterError(f"{name}: topic", what, "one of " + ", ".join(ULOG_TOPICS[what]))
    t = gyro[0]

    def onto(sig: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        ts, v = sig
        inside = (t >= ts[0]) & (t <= ts[-1])
        out = np.full((t.size, v.shape[1]), np.nan)
        for j in range(v.shape[1]):
            out[inside, j] = np.interp(t[inside], ts, v[:, j])
        return out

    attitude = None
    att = _ulog_field(ulog, "vehicle_attitude", [f"q[{i}]" for i in range(4)])
    if att is not None:
        q = onto(att)
        q = q * np.array([1.0, 1.0, -1.0, -1.0])  # D R D: the rotation about (x, -y, -z)
        attitude = euler_from_quaternion(np.where(np.isfinite(q), q, 1.0))
        attitude[~np.all(np.isfinite(q), axis=1)] = np.nan
    # Keep the span all topics cover.
    lo = max(s[0][0] for s in (gyro, acc, motors))
    hi = min(s[0][-1] for s in (gyro, acc, motors))
    sel = (t >= lo) & (t <= hi)
    varpi = onto(motors) * np.asarray(REQUIRED_SIGNS, float)
    return prepare_log(
        t[sel],
        varpi[sel],
        gyro[1][sel] * flip,
        onto(acc)[sel] * flip,
        None if attitude is None else attitude[sel],
        None,
        name,
        notes,
    )


def read_log(
    path: str | Path, fmt: str | None = None, speed_unit: str = "rad/s", **ulog_options
) -> FlightLog:
    """Read a log by format (``"csv"`` or ``"ulog"``; default from the suffix: ``.ulg`` is ULog)."""
    if fmt is None:
        fmt = "ulog" if str(path).lower().endswith((".ulg", ".ulog")) else "csv"
    if fmt == "csv":
        return read_csv_log(path, speed_unit)
    if fmt == "ulog":
        return read_ulog(path, **ulog_options)
    raise ParameterError("format", fmt, "'csv' or 'ulog'")
