"""The estimator: equation error on filtered derivatives, then output error on short segments.

Data (a :class:`~tiltcas.identify.logs.FlightLog` on a uniform grid of period dt):

1. **Low-pass.** Motor speeds, body rates and specific force go through one zero-phase
   low-pass (4th-order Butterworth, forward and backward, ``scipy.signal.sosfiltfilt``)
   of cut-off ``cutoff`` (default 8 Hz); omega_B' and U = varpi' are the central
   differences (:func:`numpy.gradient`) of the filtered body rates and speeds.
2. **Equation error (the fast start).** Gauss-Newton on, per sample,
   ``omega'_f - omega_dot(theta; omega_f, varpi_f, U_f)`` and ``f_f - f(theta; varpi_f)``
   (:func:`tiltcas.identify.model.rate_and_force`, the plant's own equations), each
   channel weighted by the inverse of its residual RMS.
3. **Output error (the refinement).** The training part of the log is cut into segments of
   ``horizon`` seconds; on each the rigid plant's body rates are integrated (RK4 between
   samples, the filtered motor speeds linear in between) from a free initial rate, and
   compared with the *measured* rates; the specific force with the measured one. The
   segments' initial rates are eliminated (Schur complement) from the Levenberg-Marquardt
   Gauss-Newton steps on the shared parameters.
4. **Uncertainty.** The Gauss-Newton covariance sigma^2 (J^T J)^-1 of the weighted
   residuals (``"gauss-newton"``), and the cluster-robust sandwich
   H^-1 (sum_s g_s g_s^T) H^-1 with one cluster per segment (``"robust"``, the default:
   the residuals are coloured within a segment by the filtered motor-speed noise that the
   rate integration accumulates).
5. **Identifiability.** The eigen-decomposition of the reduced Gauss-Newton matrix in the
   scaled parameters (:class:`~tiltcas.identify.model.Scaling`: relative for positive
   parameters, units of the arm length for the centre-of-mass offset): a direction whose
   standard deviation exceeds ``max_std`` (or which is singular) is refused with its
   combination named (:class:`UnidentifiableError`), before any number is reported. The
   centre-of-mass offset has its own limit in metres (``max_com_std``) on the
   eigen-directions of its covariance block: its moment is -m c x f (f the measured
   specific force), so the offset along the thrust line is seen only through the variation
   of the thrust direction, and is refused with that direction and its angle to the mean
   specific force named (:func:`_check_com`).
6. **Validation.** On the held-out last part of the log (``holdout``, default 20 %), with
   the parameters fixed, the segment prediction over ``validation_horizon`` (default 0.1 s;
   only the initial rates fitted) and
   the specific force; the RMS error per output beside the noise level of that output,
   estimated from the log (the RMS of signal minus its low-pass, corrected for the share
   of white noise the low-pass keeps).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.identify.logs import FlightLog
from tiltcas.identify.model import ADDITIVE, PARAMETERS, UNITS, Scaling, parameters_of, rate_and_force

__all__ = [
    "Settings",
    "Identification",
    "UnidentifiableError",
    "OUTPUTS",
    "identify",
    "initial_values",
    "noise_levels",
    "low_pass",
]

#: Measured outputs the model predicts: body rates and specific force, body axes.
OUTPUTS: tuple[tuple[str, str], ...] = (
    ("p", "rad/s"),
    ("q", "rad/s"),
    ("r", "rad/s"),
    ("fx", "m/s^2"),
    ("fy", "m/s^2"),
    ("fz", "m/s^2"),
)
_Z95 = 1.959963984540054


class UnidentifiableError(ParameterError):
    """The log does not determine a combination of the free parameters (named in the message).

    Attributes
    ----------
    stage : str
        Where it was found: ``"equation error"``, ``"output error"`` or ``"centre of mass"``.
    directions : list of dict
        Each refused combination: ``std`` (scaled, or m for the centre of mass),
        ``singular``, ``direction`` (parameter -> coefficient, largest 1), ``give`` (the
        parameters one of which fixes it), and for the centre of mass ``thrust_line`` (the
        mean specific force direction, body axes) and ``angle_deg`` (between the two).
    """

    def __init__(self, field: str, value: object, allowed: str, stage: str = "", directions=()) -> None:
        super().__init__(field, value, allowed)
        self.stage = stage
        self.directions = list(directions)

    def to_dict(self) -> dict:
        """JSON-ready: the stage, the refused directions and the message."""
        return {
            "refused": "unidentifiable",
            "stage": self.stage,
            "directions": self.directions,
            "message": str(self),
        }


@dataclass(frozen=True)
class Settings:
    """Settings of :func:`identify`.

    Attributes
    ----------
    plant : str
        ``"rigid"`` (omega x I_B omega, the default) or ``"paper"`` (Eq. (4)).
    rotor : bool
        Estimate the rotor inertia J_r (its gyroscopic and reaction torques).
    cutoff : float
        Cut-off of the zero-phase low-pass, Hz.
    horizon : float
        Length of an output-error segment of the estimation, s.
    validation_horizon : float
        Length of a prediction segment of the validation, s.
    holdout : float
        Share of the log (at its end) kept out of the estimation for validation (0: none).
    max_std : float
        Largest standard deviation of a scaled parameter direction (0.1: 10 % relative).
    max_com_std : float
        Largest standard deviation of the free centre-of-mass offset along any direction, m
        (the eigen-directions of its covariance block; the weak one lies along the thrust
        line, see :func:`identify`).
    covariance : str
        ``"robust"`` (cluster sandwich) or ``"gauss-newton"``.
    iterations : int
        Largest number of Gauss-Newton iterations of each stage.
    refine : bool
        Run the output-error refinement (False: equation error only).
    """

    plant: str = "rigid"
    rotor: bool = False
    cutoff: float = 8.0
    horizon: float = 0.25
    holdout: float = 0.2
    validation_horizon: float = 0.1
    max_std: float = 0.1
    max_com_std: float = 0.001
    covariance: str = "robust"
    iterations: int = 30
    refine: bool = True

    def __post_init__(self) -> None:
        if self.plant not in ("rigid", "paper"):
            raise ParameterError("plant", self.plant, "'rigid' or 'paper'")
        for name in ("cutoff", "horizon", "validation_horizon", "max_std", "max_com_std"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ParameterError(name, v, "a finite number > 0")
        if not (isinstance(self.holdout, (int, float)) and 0 <= self.holdout <= 0.5):
            raise ParameterError("holdout", self.holdout, "a share in [0, 0.5]")
        if self.covariance not in ("robust", "gauss-newton"):
            raise ParameterError("covariance", self.covariance, "'robust' or 'gauss-newton'")
        if not (isinstance(self.iterations, int) and 1 <= self.iterations <= 1000):
            raise ParameterError("iterations", self.iterations, "an integer in [1, 1000]")


@dataclass(frozen=True)
class Identification:
    """What :func:`identify` found.

    Attributes
    ----------
    values : dict
        Every parameter of :data:`~tiltcas.identify.model.PARAMETERS`, physical units
        (the known and fixed ones as given).
    free : tuple of str
        The estimated parameters.
    std : dict
        Standard deviation of each free parameter (the chosen covariance).
    covariance : ndarray (p, p)
        Covariance of the free parameters, physical units.
    covariances : dict
        Both estimates: ``"robust"`` and ``"gauss-newton"`` (physical units).
    known : dict
        The parameters given (physical units).
    noise : dict
        Noise level of each output, estimated from the log.
    validation : dict
        Held-out RMS error, noise and ratio per output (empty without a held-out part).
    stages : dict
        Iterations, costs and seconds of each stage.
    settings : Settings
    gait : tuple of 4 float or None
    notes : tuple of str
    """

    values: dict
    free: tuple[str, ...]
    std: dict
    covariance: np.ndarray
    covariances: dict
    known: dict
    noise: dict
    validation: dict
    stages: dict
    settings: Settings
    gait: tuple[float, ...] | None
    notes: tuple[str, ...] = field(default=())
    prediction: dict = field(default_factory=dict, repr=False)

    def interval(self, name: str) -> tuple[float, float]:
        """The 95 % interval of a free parameter (normal approximation)."""
        v, s = self.values[name], self.std[name]
        return v - _Z95 * s, v + _Z95 * s

    def correlation(self) -> np.ndarray:
        """Correlation matrix of the free parameters."""
        d = np.sqrt(np.diag(self.covariance))
        return self.covariance / np.outer(d, d)

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        params = {}
        for k in PARAMETERS:
            e = {"value": self.values[k], "unit": UNITS[k]}
            if k in self.free:
                lo, hi = self.interval(k)
                e.update(std=self.std[k], low95=lo, high95=hi, status="estimated")
            else:
                e["status"] = "known" if k in self.known else "fixed"
            params[k] = e
        return {
            "parameters": params,
            "free": list(self.free),
            "correlation": np.round(self.correlation(), 6).tolist(),
            "covariance_kind": self.settings.covariance,
            "noise": self.noise,
            "validation": self.validation,
            "stages": self.stages,
            "settings": {k: getattr(self.settings, k) for k in self.settings.__dataclass_fields__},
            "gait": None if self.gait is None else list(self.gait),
            "notes": list(self.notes),
        }


def low_pass(x: np.ndarray, cutoff: float, dt: float) -> np.ndarray:
    """The zero-phase 4th-order Butterworth low-pass of the module docstring, along axis 0."""
    from scipy.signal import butter, sosfiltfilt

    nyq = 0.5 / dt
    if cutoff >= nyq:
        raise ParameterError("cutoff", cutoff, f"a cut-off below the Nyquist frequency {nyq:g} Hz")
    sos = butter(4, cutoff, fs=1.0 / dt, output="sos")
    return sosfiltfilt(sos, x, axis=0)


def noise_levels(log: FlightLog, cutoff: float) -> dict[str, float]:
    """Noise standard deviation of each output (and the motor speeds), estimated from the log.

    The RMS of the signal minus its low-pass, divided by sqrt(1 - 2 cutoff dt) (the share of
    a white noise's variance above the cut-off); exact for white noise on a signal without
    content above the cut-off, an upper bound otherwise.
    """
    keep = math.sqrt(max(1e-6, 1.0 - 2.0 * cutoff * log.dt))
    out = {}
    for names, sig in (
        (("p", "q", "r"), log.omega),
        (("fx", "fy", "fz"), log.force),
        (("varpi1", "varpi2", "varpi3", "varpi4"), log.varpi),
    ):
        hp = sig - low_pass(sig, cutoff, log.dt)
        for j, n in enumerate(names):
            out[n] = float(np.sqrt(np.mean(hp[:, j] ** 2)) / keep)
    return out


def initial_values(init, known: Mapping[str, float], rotor_inertia: float = 0.0) -> dict[str, float]:
    """Initial values of every parameter: a vehicle (or VehicleSpec), overridden by ``known``."""
    from tiltcas.flight.vehicles import VehicleSpec, com_offset

    if isinstance(init, VehicleSpec):
        v = init.vehicle
        c = com_offset(v, init.plant.errors)
        jr = init.plant.rotor_inertia
        from tiltcas.flight.vehicles import perturbed_vehicle

        v = perturbed_vehicle(v, init.plant.errors)
    else:
        v, c, jr = init, (0.0, 0.0, 0.0), rotor_inertia
    vals = {
        "m": v.m,
        "Kf": v.Kf,
        "Km": v.Km,
        "L": v.L,
        "Ixx": v.inertia[0],
        "Iyy": v.inertia[1],
        "Izz": v.inertia[2],
        "com_x": c[0],
        "com_y": c[1],
        "com_z": c[2],
        "Jr": jr,
    }
    for k, x in known.items():
        if k not in vals:
            raise ParameterError("known", k, "one of " + ", ".join(PARAMETERS))
        vals[k] = float(x)
    return parameters_of(vals)


# ----------------------------------------------------------------------------- CasADi pieces
def _theta_expr(z: ca.SX, free_idx: Sequence[int], fixed_z: np.ndarray, scales: np.ndarray) -> ca.SX:
    parts = []
    fi = {j: i for i, j in enumerate(free_idx)}
    for k in range(len(PARAMETERS)):
        parts.append((z[fi[k]] if k in fi else float(fixed_z[k])) * float(scales[k]))
    return ca.vertcat(*parts)


def _equation_error_fn(model: str, rotor: bool, g: float, p: int) -> ca.Function:
    """Per-sample residual (6) and its Jacobian in the scaled free parameters.

    theta = scales * (sel z + fixed).
    """
    rf = rate_and_force(model, rotor, g)
    z = ca.SX.sym("z", p)
    sel = ca.SX.sym("sel", len(PARAMETERS), p)  # theta / scale = sel z + fixed
    fixed = ca.SX.sym("fixed", len(PARAMETERS))
    scales = ca.SX.sym("scales", len(PARAMETERS))
    a, w, v, u, wd, f = (
        ca.SX.sym(n, k) for n, k in (("a", 4), ("w", 3), ("v", 4), ("u", 4), ("wd", 3), ("f", 3))
    )
    theta = scales * (sel @ z + fixed)
    od, fm = rf(theta, a, w, v, u)
    r = ca.vertcat(wd - od, f - fm)
    return ca.Function("eq_err", [z, sel, fixed, scales, a, w, v, u, wd, f], [r, ca.jacobian(r, z)])


def _segment_fn(model: str, rotor: bool, g: float, p: int, n: int) -> ca.Function:
    """One output-error segment of n samples: residuals (6 n) and Jacobians in z (free) and omega0."""
    rf = rate_and_force(model, rotor, g)
    z = ca.SX.sym("z", p)
    sel = ca.SX.sym("sel", len(PARAMETERS), p)
    fixed = ca.SX.sym("fixed", len(PARAMETERS))
    scales = ca.SX.sym("scales", len(PARAMETERS))
    w0 = ca.SX.sym("w0", 3)
    A = ca.SX.sym("alpha", 4, n)
    V = ca.SX.sym("varpi", 4, n)
    U = ca.SX.sym("U", 4, n)
    Wm = ca.SX.sym("omega_meas", 3, n)
    Fm = ca.SX.sym("force_meas", 3, n)
    h = ca.SX.sym("dt")
    theta = scales * (sel @ z + fixed)

    def rate(w, k0, k1, s):  # inputs linear between samples k0 and k1 at fraction s
        a = (1 - s) * A[:, k0] + s * A[:, k1]
        v = (1 - s) * V[:, k0] + s * V[:, k1]
        u = (1 - s) * U[:, k0] + s * U[:, k1]
        return rf(theta, a, w, v, u)[0]

    w = w0
    res = []
    for k in range(n):
        fk = rf(theta, A[:, k], w, V[:, k], U[:, k])[1]
        res.append(ca.vertcat(w - Wm[:, k], Fm[:, k] - fk))
        if k + 1 < n:
            k1 = rate(w, k, k + 1, 0.0)
            k2 = rate(w + h / 2 * k1, k, k + 1, 0.5)
            k3 = rate(w + h / 2 * k2, k, k + 1, 0.5)
            k4 = rate(w + h * k3, k, k + 1, 1.0)
            w = w + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    r = ca.vertcat(*res)
    return ca.Function(
        "segment",
        [z, sel, fixed, scales, w0, A, V, U, Wm, Fm, h],
        [r, ca.jacobian(r, z), ca.jacobian(r, w0)],
    )


# ----------------------------------------------------------------------------- helpers
def _directions(
    H: np.ndarray, free: Sequence[str], max_std: float, z: np.ndarray, norm: np.ndarray | None = None
) -> list[dict]:
    """Eigen-directions of H whose standard deviation exceeds max_std, worst first.

    H is in the scaled parameters z, or in z * norm when ``norm`` is given (a diagonal
    normalisation). Each direction is reported as the relative change of each positive
    parameter (dz / z) and the change of z itself for com_* and Jr, largest entry 1.
    """
    lam, vec = np.linalg.eigh(0.5 * (H + H.T))
    lam_max = max(float(lam[-1]), 1e-300)
    out = []
    for i in range(len(lam)):
        singular = lam[i] <= 1e-9 * lam_max
        std = math.inf if lam[i] <= 0 else 1.0 / math.sqrt(lam[i])
        if singular or std > max_std:
            v = vec[:, i] if norm is None else vec[:, i] / norm
            v = np.array([v[j] if free[j] in ADDITIVE else v[j] / z[j] for j in range(len(free))])
            v = v / np.max(np.abs(v))
            v = v * np.sign(v[np.argmax(np.abs(v))])
            # Largest first as printed (3 digits), ties in the order of ``free``: the text of
            # a direction must not follow the last bits of entries that print the same.
            order = sorted(range(len(free)), key=lambda j: (-round(abs(float(v[j])), 3), j))
            terms = {free[j]: round(float(v[j]), 3) for j in order if abs(v[j]) >= 0.05}
            out.append({"std": std, "singular": bool(singular), "direction": terms})
    return out


def _direction_text(d: dict, scaling_note: str) -> str:
    terms = " ".join(f"{c:+.2f} {k}" for k, c in d["direction"].items())
    how = "is singular" if d["singular"] else f"has a standard deviation of {d['std']:.3g} (scaled)"
    return f"the combination [{terms}] ({scaling_note}) {how}"


_SCALING_NOTE = "relative changes; com_* in units of L, Jr in 1e-4 kg m^2"


def _refuse(dirs: list[dict], max_std: float, stage: str) -> None:
    names = sorted({k for d in dirs for k in d["direction"]})
    parts = "; ".join(_direction_text(d, _SCALING_NOTE) for d in dirs)
    for d in dirs:
        d["give"] = list(d["direction"])
    why = (
        " (a centre-of-mass offset along the thrust makes no moment, tau = -m c x f: "
        "see docs/identification.md)"
        if any(k in _COM for k in names)
        else ""
    )
    raise UnidentifiableError(
        f"identify ({stage})",
        "unidentifiable parameters",
        f"a log that determines every free parameter: {parts} (limit {max_std:g}){why}; "
        f"give one of {', '.join(names)} with --known KEY=VALUE, or excite the log more (tiltcas excite)",
        stage,
        dirs,
    )


_COM = ("com_x", "com_y", "com_z")


def _check_com(cov: np.ndarray, free: Sequence[str], force: np.ndarray, max_com_std: float) -> None:
    """Refuse a centre-of-mass offset the log does not pin down (its weak direction named).

    The offset c enters only the moment equation, as the moment of the total rotor force
    about the centre of mass: tau_c = -c x F = -m c x f, with f the specific force (body
    axes) the accelerometer measures. An offset along f makes no moment, so the offset
    along the thrust line (the mean of f) is determined only by how much the direction of
    f varies during the log; with a fixed gait it varies little, and with untilted rotors
    not at all (f stays along e_z: com_z is then singular). ``cov`` is the covariance of
    the free parameters in metres for com_*.
    """
    idx = [i for i, k in enumerate(free) if k in _COM]
    if not idx:
        return
    names = [free[i] for i in idx]
    block = cov[np.ix_(idx, idx)]
    lam, vec = np.linalg.eigh(0.5 * (block + block.T))
    fbar = np.mean(force, axis=0)
    fdir = fbar / max(np.linalg.norm(fbar), 1e-300)
    dirs = []
    for j in range(len(lam) - 1, -1, -1):
        std = math.sqrt(max(float(lam[j]), 0.0))
        if std <= max_com_std:
            continue
        v = vec[:, j] / np.max(np.abs(vec[:, j]))
        v = v * np.sign(v[np.argmax(np.abs(v))])
        full = np.zeros(3)
        for k, c in zip(names, v, strict=True):
            full[_COM.index(k)] = c
        cos = abs(float(full @ fdir)) / max(np.linalg.norm(full), 1e-300)
        angle = math.degrees(math.acos(min(1.0, cos)))
        terms = {names[i]: round(float(v[i]), 3) for i in np.argsort(-np.abs(v)) if abs(v[i]) >= 0.005}
        dirs.append(
            {
                "std": std,
                "singular": False,
                "direction": terms,
                "give": [max(terms, key=lambda k: abs(terms[k]))],
                "thrust_line": [round(float(x), 6) for x in fdir],
                "angle_deg": angle,
            }
        )
    if not dirs:
        return
    parts = "; ".join(
        "the offset along [{}] has a standard deviation of {:.3g} mm, {:.2f} deg from the thrust line "
        "(mean specific force direction [{}], body axes)".format(
            " ".join(f"{c:+.3f} {k}" for k, c in d["direction"].items()),
            1e3 * d["std"],
            d["angle_deg"],
            " ".join(f"{x:+.3f}" for x in d["thrust_line"]),
        )
        for d in dirs
    )
    give = sorted({k for d in dirs for k in d["give"]})
    raise UnidentifiableError(
        "identify (centre of mass)",
        "unidentifiable centre-of-mass offset",
        f"a log that determines the offset within {1e3 * max_com_std:g} mm (--max-com-std): {parts}. "
        "An offset along the thrust makes no moment (tau = -m c x f), so only the variation of the "
        f"thrust direction separates it; give {' or '.join(give)} with --known {give[0]}=VALUE (measured, "
        "e.g. by balancing the vehicle on an edge), or fly a gait with more tilt",
        "centre of mass",
        dirs,
    )


def _check_excitation(log: FlightLog, noise: dict[str, float]) -> None:
    """A log whose body rates hardly move beyond their noise cannot identify the moment equation."""
    spread = np.std(log.omega, axis=0)
    level = np.array([noise["p"], noise["q"], noise["r"]])
    if np.all(spread < 5 * np.maximum(level, 1e-9)):
        raise ParameterError(
            f"{log.source}: excitation",
            f"body-rate spread {np.round(spread, 5).tolist()} rad/s",
            f"at least 5x the rate noise ({np.round(level, 5).tolist()} rad/s) on some axis: "
            "the log is too quiet (fly an excitation plan: tiltcas excite)",
        )


def _check_speed_units(log: FlightLog, vals: Mapping[str, float], alpha: np.ndarray) -> None:
    """Motor speeds in rpm where rad/s are declared: the hover thrust would need a K_f 91x too small."""
    fn = rate_and_force("rigid", False, 9.80665)
    theta = [vals[k] for k in PARAMETERS]
    sub = slice(None, None, max(1, log.n // 500))
    fz_model = np.array(
        [
            float(fn(theta, a, [0, 0, 0], v, [0, 0, 0, 0])[1][2])
            for a, v in zip(alpha[sub], log.varpi[sub], strict=True)
        ]
    )
    ratio = float(np.mean(log.force[sub, 2]) / np.mean(fz_model))
    rpm = (2 * math.pi / 60) ** 2
    if abs(math.log(ratio / rpm)) < math.log(3):
        raise ParameterError(
            f"{log.source}: motor speeds",
            f"hover thrust needs K_f = {ratio * vals['Kf']:.3g} ({ratio:.4f} x the initial {vals['Kf']:.3g})",
            "motor speeds in rad/s: these look like rpm (the ratio is near (2 pi / 60)^2 = 0.011); "
            "declare --speed-unit rpm",
        )
    if not 1 / 30 < ratio < 30:
        raise ParameterError(
            f"{log.source}: motor speeds",
            f"hover thrust needs K_f = {ratio * vals['Kf']:.3g} ({ratio:.3g} x the initial {vals['Kf']:.3g})",
            "speeds and a mass consistent with the initial vehicle within a factor 30 "
            "(check the unit of the speeds, --known m, and --init)",
        )


# ----------------------------------------------------------------------------- the estimator
def identify(
    log: FlightLog,
    gait: Sequence[float] | None = None,
    known: Mapping[str, float] | None = None,
    init=None,
    settings: Settings = Settings(),
) -> Identification:
    """Estimate the vehicle's parameters from a log (the stages of the module docstring).

    Parameters
    ----------
    log : FlightLog
    gait : sequence of 4 float, optional
        Tilt angles, rad, where the log has none.
    known : dict, optional
        Parameters given (physical units; names of :data:`~tiltcas.identify.model.PARAMETERS`),
        e.g. ``{"m": 0.45, "L": 0.19}``. Jr is fixed (at 0 or the initial vehicle's) unless
        ``settings.rotor``.
    init : Vehicle or VehicleSpec, optional
        The initial guess (default: the paper's vehicle).
    settings : Settings

    Returns
    -------
    Identification

    Raises
    ------
    UnidentifiableError
        Naming the combination the log does not determine.
    ParameterError
        A bad gait, log (too quiet, speeds in rpm) or setting.
    """
    from tiltcas.model.params import Vehicle, as_gait

    t_start = time.process_time()
    known = dict(known or {})
    init = Vehicle() if init is None else init
    g = (init.vehicle if hasattr(init, "vehicle") else init).g
    vals0 = initial_values(init, known)
    if log.alpha is None:
        if gait is None:
            raise ParameterError("gait", None, "the tilt angles (--gait) for a log without alpha columns")
        alpha = np.tile(np.asarray(as_gait(gait), float), (log.n, 1))
    else:
        alpha = log.alpha
    free = tuple(k for k in PARAMETERS if k not in known and (k != "Jr" or settings.rotor))
    if not free:
        raise ParameterError("known", sorted(known), "at least one parameter left to estimate")
    free_idx = [PARAMETERS.index(k) for k in free]
    p = len(free)
    scaling = Scaling(vals0)
    scales = scaling.scales()
    z_all = scaling.to_z(vals0)
    fixed = z_all.copy()
    fixed[free_idx] = 0.0
    sel = np.zeros((len(PARAMETERS), p))
    sel[free_idx, range(p)] = 1.0
    z = z_all[free_idx].copy()
    notes = list(log.notes)

    noise = noise_levels(log, settings.cutoff)
    _check_excitation(log, noise)
    _check_speed_units(log, vals0, alpha)
    dt = log.dt
    n_train = int(round(log.n * (1.0 - settings.holdout)))
    lp = {k: low_pass(getattr(log, k), settings.cutoff, dt) for k in ("varpi", "omega", "force")}
    omega_dot = np.gradient(lp["omega"], dt, axis=0)
    udot = np.gradient(lp["varpi"], dt, axis=0)

    # ---- stage 1: equation error
    t1 = time.perf_counter()
    tr = slice(0, n_train)
    eq = _equation_error_fn(settings.plant, settings.rotor, g, p).map(n_train)
    data = [a[tr].T for a in (alpha, lp["omega"], lp["varpi"], udot, omega_dot, lp["force"])]

    def eval_eq(zz):
        r, J = eq(zz, sel, fixed, scales, *data)
        return np.asarray(r), np.asarray(J).reshape(6, n_train, p)

    r, J = eval_eq(z)
    sigma = np.sqrt(np.mean(r**2, axis=1))
    H0 = np.einsum("cnp,cnq,c->pq", J, J, 1 / sigma**2)
    d0 = np.sqrt(np.diag(H0))
    blind = [i for i in range(p) if not d0[i] > 1e-12 * np.max(d0)]
    if blind:  # a parameter no equation sees (e.g. com_z with untilted rotors: f stays on e_z)
        _refuse(
            [{"std": math.inf, "singular": True, "direction": {free[i]: 1.0}} for i in blind],
            settings.max_std,
            "equation error",
        )
    dirs = _directions(H0 / np.outer(d0, d0), free, 0.0, z, d0)
    singular = [d for d in dirs if d["singular"]]
    if singular:
        _refuse(singular, settings.max_std, "equation error")
    it1 = 0
    for k_it in range(1, settings.iterations + 1):
        it1 = k_it
        w = 1 / sigma[:, None]
        Jw = (J * w[:, :, None]).reshape(-1, p)
        rw = (r * w).reshape(-1)
        step = np.linalg.lstsq(Jw, -rw, rcond=None)[0]
        z = z + step
        r, J = eval_eq(z)
        sigma = np.sqrt(np.mean(r**2, axis=1))
        if np.max(np.abs(step)) < 1e-8:
            break
    z_eq = z.copy()
    stages = {
        "equation_error": {"iterations": it1, "seconds": time.perf_counter() - t1, "rms": sigma.tolist()},
    }

    # ---- stage 2: output error on segments
    nh = max(5, int(round(settings.horizon / dt)))
    seg = _segment_fn(settings.plant, settings.rotor, g, p, nh)

    def segment_data(lo: int, hi: int):
        ns = (hi - lo) // nh
        if ns < 1:
            return 0, None
        idx = lo + np.arange(ns * nh)

        def cols(a):  # (k, N) -> (k, nh * ns): segment-major columns, as map wants them
            return a[idx].T

        return ns, (
            cols(alpha),
            cols(lp["varpi"]),
            cols(udot),
            cols(log.omega),
            cols(log.force),
            lp["omega"][lo + nh * np.arange(ns)].T,
        )

    def evaluate(fn_map, zz, w0, d):
        a, v, u, wm, fm, _ = d
        r, Jz, J0 = fn_map(zz, sel, fixed, scales, w0, a, v, u, wm, fm, dt)
        ns = w0.shape[1]
        return (
            np.asarray(r).reshape(6 * nh, ns, order="F").T.reshape(ns, nh, 6),
            np.asarray(Jz).reshape(6 * nh, p, ns, order="F").transpose(2, 0, 1).reshape(ns, nh, 6, p),
            np.asarray(J0).reshape(6 * nh, 3, ns, order="F").transpose(2, 0, 1).reshape(ns, nh, 6, 3),
        )

    cov = {}
    t2 = time.perf_counter()
    ns, dtrain = segment_data(0, n_train)
    it2 = 0
    if settings.refine:
        if ns < 2 * p:
            raise ParameterError(
                f"{log.source}: duration",
                float(log.t[-1] - log.t[0]),
                f"a training part of at least {2 * p} segments of {settings.horizon:g} s",
            )
        fmap = seg.map(ns)
        w0 = dtrain[5].copy()
        r, Jz, J0 = evaluate(fmap, z, w0, dtrain)
        sig = np.sqrt(np.mean(r**2, axis=(0, 1)))
        mu = 1e-3
        cost = float(np.sum((r / sig) ** 2))
        for k_it in range(1, settings.iterations + 1):
            it2 = k_it
            Wt = 1 / sig**2
            A = np.einsum("snci,sncj,c->sij", J0, J0, Wt)
            B = np.einsum("snci,sncj,c->sij", J0, Jz, Wt)
            C = np.einsum("snci,sncj,c->ij", Jz, Jz, Wt)
            g0 = np.einsum("snci,snc,c->si", J0, r, Wt)
            gz = np.einsum("snci,snc,c->i", Jz, r, Wt)
            Ainv = np.linalg.inv(A)
            H = C - np.einsum("sji,sjk,skl->il", B, Ainv, B)
            gr = gz - np.einsum("sji,sjk,sk->i", B, Ainv, g0)
            accepted = False
            for _ in range(12):
                dz = -np.linalg.solve(H + mu * np.diag(np.diag(H)), gr)
                dw = -np.einsum("sij,sj->si", Ainv, g0 + B @ dz)
                zn, wn = z + dz, w0 + dw.T
                rn, Jzn, J0n = evaluate(fmap, zn, wn, dtrain)
                cn = float(np.sum((rn / sig) ** 2))
                if np.isfinite(cn) and cn <= cost:
                    accepted = True
                    z, w0, r, Jz, J0 = zn, wn, rn, Jzn, J0n
                    mu = max(mu / 10, 1e-9)
                    break
                mu *= 10
            new_sig = np.sqrt(np.mean(r**2, axis=(0, 1)))
            cost = float(np.sum((r / new_sig) ** 2))
            converged = not accepted or np.max(np.abs(dz)) < 1e-7
            sig = new_sig
            if converged:
                break
        # Final matrices at the solution.
        Wt = 1 / sig**2
        A = np.einsum("snci,sncj,c->sij", J0, J0, Wt)
        B = np.einsum("snci,sncj,c->sij", J0, Jz, Wt)
        C = np.einsum("snci,sncj,c->ij", Jz, Jz, Wt)
        H = C - np.einsum("sji,sjk,skl->il", B, np.linalg.inv(A), B)
        # Profile score per segment (J0^T W r = 0 at the optimum of the initial rates).
        gs = np.einsum("snci,snc,c->si", Jz, r, Wt) - np.einsum(
            "sji,sjk,sk->si", B, np.linalg.inv(A), np.einsum("snci,snc,c->si", J0, r, Wt)
        )
        resid_sigma = sig
    else:
        Wt = 1 / sigma**2
        Jn = J.transpose(1, 0, 2)  # (N, 6, p)
        rn = r.T
        H = np.einsum("nci,ncj,c->ij", Jn, Jn, Wt)
        # Clusters of the horizon's length for the sandwich.
        nn = (n_train // nh) * nh
        gs = np.einsum("nci,nc,c->ni", Jn[:nn], rn[:nn], Wt).reshape(-1, nh, p).sum(axis=1)
        ns = gs.shape[0]
        resid_sigma = sigma
    dirs = _directions(H, free, settings.max_std, z)
    if dirs:
        _refuse(dirs, settings.max_std, "output error" if settings.refine else "equation error")
    Hinv = np.linalg.inv(H)
    meat = gs.T @ gs * (ns / max(1, ns - p))
    cov_z = {"gauss-newton": Hinv, "robust": Hinv @ meat @ Hinv}
    s_free = scales[free_idx]
    for k, c in cov_z.items():
        cov[k] = c * np.outer(s_free, s_free)
    stages["output_error" if settings.refine else "equation_error_only"] = {
        "iterations": it2,
        "segments": int(ns),
        "segment_samples": int(nh),
        "seconds": time.perf_counter() - t2,
        "rms": [float(s) for s in resid_sigma],
    }
    z_all = fixed.copy()
    z_all[free_idx] = z
    values = scaling.to_physical(z_all)
    values.update({k: float(v) for k, v in known.items()})
    C_use = cov[settings.covariance]
    _check_com(C_use, free, log.force[:n_train], settings.max_com_std)
    std = {k: float(math.sqrt(C_use[i, i])) for i, k in enumerate(free)}
    stages["equation_error"]["start"] = {k: float(z_eq[i] * s_free[i]) for i, k in enumerate(free)}

    # ---- validation on the held-out part
    validation, prediction = {}, {}
    if settings.holdout > 0:
        nh = max(5, int(round(settings.validation_horizon / dt)))
        seg = _segment_fn(settings.plant, settings.rotor, g, p, nh)
        nv, dval = segment_data(n_train, log.n)
        if nv >= 1:
            vmap = seg.map(nv)
            w0 = dval[5].copy()
            for _ in range(3):  # the initial rates only (linear up to round-off in w0)
                r, _, J0 = evaluate(vmap, z, w0, dval)
                A = np.einsum("snci,sncj->sij", J0[:, :, 0:3], J0[:, :, 0:3])
                g0 = np.einsum("snci,snc->si", J0[:, :, 0:3], r[:, :, 0:3])
                w0 = w0 - np.einsum("sij,sj->si", np.linalg.inv(A), g0).T
            r, _, _ = evaluate(vmap, z, w0, dval)
            rms = np.sqrt(np.mean(r**2, axis=(0, 1)))
            for j, (name, unit) in enumerate(OUTPUTS):
                validation[name] = {
                    "rms": float(rms[j]),
                    "noise": noise[name],
                    "ratio": float(rms[j] / max(noise[name], 1e-300)),
                    "unit": unit,
                }
            idx = n_train + np.arange(nv * nh)
            flat = r.reshape(-1, 6)
            measured = np.hstack([log.omega[idx], log.force[idx]])
            predicted = measured + np.hstack([flat[:, 0:3], -flat[:, 3:6]])
            prediction = {"t": log.t[idx], "measured": measured, "predicted": predicted, "segment": nh}
    stages["cpu_seconds"] = time.process_time() - t_start
    return Identification(
        values=values,
        free=free,
        std=std,
        covariance=C_use,
        covariances=cov,
        known={k: float(v) for k, v in known.items()},
        noise=noise,
        validation=validation,
        stages=stages,
        settings=settings,
        gait=None if gait is None else tuple(float(a) for a in gait),
        notes=tuple(notes),
        prediction=prediction,
    )
