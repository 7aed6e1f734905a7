"""Gait control laws beside the paper's: integral action and incremental NDI (INDI).

The paper's law (Eqs. (13)-(15)) cancels the design model exactly,
U = Delta^-1 (v - Ma), with a third-order PD v on each output. On a vehicle whose
parameters differ from the design's, the cancellation leaves a residual that the PD has no
integral action against: +5 % mass leaves a steady altitude error, +10 % arm length a
steady tilt. Two laws answer that, both with the decoupling matrix Delta that CasADi
derives for the gait (:func:`tiltcas.model.feedback.build_feedback`, ``parts_trig``):

``integral``
    v gains an integral of each output error, xi' = e = y_r - y,
    v = y_r''' + k1 e'' + k2 e' + k3 e + ki xi, so that on the design model each loop obeys
    e'''' + k1 e''' + k2 e'' + k3 e' + ki e = 0 (fourth order). A constant residual of
    the cancellation is integrated out. **Anti-windup by conditional integration**
    (clamping): the integrators stop while a motor limit changes the command
    (:func:`tiltcas.flight.actuators.saturate` returns another U than the law's), for all
    four loops at once, because Delta couples every rotor to every output and a saturated
    rotor makes every loop's error the wrong one to integrate. Clamping keeps no extra
    tuning parameter (back-calculation would need a tracking gain per loop) and never
    winds up while a bound holds.

``indi``
    The increment is taken at the level where U enters, the outputs' third derivative:
    y''' = Delta U + Ma (Eq. (12)). With U_f the applied U and y'''_f the measured third
    derivative, both through the same low-pass filter H, the drift is estimated as
    y'''_f - Delta U_f and the law is U = U_f + Delta^-1 (v - y'''_f). Only Delta (the
    control effectiveness) comes from the model; Ma, which holds the inertia, the mass and
    the gyroscopic and gravity terms, is measured. For the paper's dynamic extension
    (U = varpi', the motor acceleration) this is the natural level: at the second
    derivative level U does not appear (y'' depends on the rotor speeds, the state), so an
    increment there would need a motor-speed servo that the paper's plant does not have.
    The PD's y'' is measured too (it holds the model's thrust and inertia): the attitude
    channel filters the Euler rates y' (gyro and attitude, kinematics only) with the
    second-order H(s) = wc^2 / (s^2 + 2 zeta wc s + wc^2), whose states give H y'' and
    H y''' without a numerical derivative; the altitude channel filters the
    accelerometer's vertical acceleration Z'' (specific force rotated to the world frame,
    plus gravity), giving H Z'' and H Z'''. The actuator signal U goes through the same H
    (synchronised filters, Smeur, Chu and de Croon, JGCD 2016).

Default gains (when none are given) come from a stated pole placement: every loop's
characteristic polynomial is (s + p)^n with p = :data:`DEFAULT_POLE` rad/s (n = 4 for
``integral``: k = (4, 6, 4), ki = 1; n = 3 for ``indi``: k = (3, 3, 1)), computed by
:func:`pole_placement`, and every loop is checked Hurwitz by Routh-Hurwitz
(:func:`analyse_law`). The paper's law keeps the paper's gains.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.model.feedback import solve_decoupled
from tiltcas.model.gains import LoopAnalysis, analyse_gains, routh_verdict
from tiltcas.model.params import Gains

__all__ = [
    "LAW_NAMES",
    "DEFAULT_POLE",
    "DEFAULT_CUTOFF_HZ",
    "DEFAULT_DAMPING",
    "ControlLaw",
    "pole_placement",
    "default_gains",
    "hurwitz_verdict",
    "analyse_law",
    "integral_command",
    "indi_command",
    "filter_rates",
    "filter_step",
    "solve_decoupled",
    "continuous_law",
    "sampled_law",
    "initial_law_state",
]

#: The laws a gait flight can fly, the paper's first (the default of every command).
LAW_NAMES: tuple[str, ...] = ("paper", "integral", "indi")
#: The multiple closed-loop pole of the default gains of the new laws, rad/s (s = -p).
DEFAULT_POLE = 1.0
#: Default cut-off of the INDI filter H, Hz.
DEFAULT_CUTOFF_HZ = 5.0
#: Default damping ratio of H (Butterworth).
DEFAULT_DAMPING = 1.0 / math.sqrt(2.0)
#: Names of the four loops, in the order of y of Eq. (9).
LOOPS: tuple[str, ...] = ("phi", "theta", "psi", "Z")


def _positive(name: str, value: object, what: str) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParameterError(name, value, what) from None
    if not (math.isfinite(v) and v > 0):
        raise ParameterError(name, value, what)
    return v


@dataclass(frozen=True)
class ControlLaw:
    """Which gait law flies, and its parameters beyond the PD gains.

    Attributes
    ----------
    name : str
        One of :data:`LAW_NAMES`.
    ki : tuple of 4 float or None
        Integral gains of the ``integral`` law per loop (phi, theta, psi, Z), 1/s^4;
        None: the pole placement's (:func:`default_gains`). Ignored by the other laws.
    cutoff : float
        Cut-off (natural frequency) of the INDI filter H, Hz. With a sampled controller
        it must stay below half the control rate.
    damping : float
        Damping ratio of H.
    """

    name: str = "paper"
    ki: tuple[float, float, float, float] | None = None
    cutoff: float = DEFAULT_CUTOFF_HZ
    damping: float = DEFAULT_DAMPING

    def __post_init__(self) -> None:
        if self.name not in LAW_NAMES:
            raise ParameterError("law", self.name, "one of " + ", ".join(LAW_NAMES))
        if self.ki is not None:
            try:
                ki = tuple(float(k) for k in self.ki)  # type: ignore[union-attr]
            except (TypeError, ValueError):
                raise ParameterError("ki", self.ki, "4 integral gains (phi, theta, psi, Z) >= 0") from None
            if len(ki) != 4 or not all(math.isfinite(k) and k >= 0 for k in ki):
                raise ParameterError("ki", list(ki), "4 finite integral gains (phi, theta, psi, Z) >= 0")
            object.__setattr__(self, "ki", ki)
        object.__setattr__(self, "cutoff", _positive("cutoff", self.cutoff, "a filter cut-off > 0, Hz"))
        object.__setattr__(self, "damping", _positive("damping", self.damping, "a damping ratio > 0"))

    @property
    def n_states(self) -> int:
        """Internal states of the law: 0, 4 integrators, or 16 filter states."""
        return {"paper": 0, "integral": 4, "indi": 16}[self.name]

    @property
    def n_params(self) -> int:
        """Per-flight numbers the law reads at run time (ki, or wc and zeta)."""
        return {"paper": 0, "integral": 4, "indi": 2}[self.name]

    @property
    def integral_gains(self) -> tuple[float, float, float, float]:
        """ki, the given ones or the pole placement's."""
        return self.ki if self.ki is not None else default_gains("integral")[1]

    def params(self) -> np.ndarray:
        """The run-time vector: ki (integral), (wc rad/s, zeta) (indi), empty (paper)."""
        if self.name == "integral":
            return np.array(self.integral_gains, dtype=float)
        if self.name == "indi":
            return np.array([2 * math.pi * self.cutoff, self.damping])
        return np.zeros(0)

    def check_rate(self, rate: float | None) -> None:
        """Refuse an INDI filter whose cut-off is not below half the control rate (Nyquist)."""
        if self.name == "indi" and rate is not None and not self.cutoff < 0.5 * float(rate):
            half = 0.5 * float(rate)
            what = f"a cut-off below half the control rate ({half:g} Hz)"
            raise ParameterError("indi_cutoff", self.cutoff, what)

    def to_dict(self) -> dict:
        """JSON-ready form (the ``law`` block of a result and of a gains file)."""
        out: dict = {"name": self.name}
        if self.name == "integral":
            out["ki"] = list(self.integral_gains)
        if self.name == "indi":
            out["cutoff_hz"] = self.cutoff
            out["damping"] = self.damping
        return out


def pole_placement(order: int, pole: float = DEFAULT_POLE) -> tuple[float, ...]:
    """Coefficients (after the leading 1) of (s + pole)^order, highest power first.

    Parameters
    ----------
    order : int
        Order of the loop (3: the PD of Eqs. (14)-(15); 4: with the integral).
    pole : float
        The multiple pole is at s = -pole, rad/s (> 0).

    Returns
    -------
    tuple of float
        (c1, ..., c_order) of s^order + c1 s^(order-1) + ... + c_order.
    """
    p = _positive("pole", pole, "a pole magnitude > 0, rad/s")
    return tuple(float(c) for c in np.poly([-p] * int(order))[1:])


def default_gains(name: str, pole: float = DEFAULT_POLE, pole_z: float | None = None):
    """Gains of a law from the pole placement (the paper law: the paper's gains).

    Parameters
    ----------
    name : str
        One of :data:`LAW_NAMES`.
    pole, pole_z : float
        Multiple pole of the attitude loops and of the altitude loop (default the same).

    Returns
    -------
    (Gains, ki)
        ``ki`` is a 4-tuple for ``integral``, None otherwise.
    """
    if name not in LAW_NAMES:
        raise ParameterError("law", name, "one of " + ", ".join(LAW_NAMES))
    if name == "paper":
        return Gains(), None
    pz = pole if pole_z is None else pole_z
    order = 4 if name == "integral" else 3
    a, z = pole_placement(order, pole), pole_placement(order, pz)
    gains = Gains((a[0],) * 3, (a[1],) * 3, (a[2],) * 3, z[0], z[1], z[2])
    ki = (a[3], a[3], a[3], z[3]) if name == "integral" else None
    return gains, ki


def hurwitz_verdict(coeffs: Sequence[float]) -> str:
    """Routh-Hurwitz verdict of s^n + c1 s^(n-1) + ... + cn (n = 3 or 4).

    Returns ``"hurwitz"``, ``"marginal"`` (no root in the open right half-plane, some on
    the imaginary axis) or ``"unstable"``. Cubics use :func:`tiltcas.model.gains.routh_verdict`;
    quartics the conditions c_i > 0, c1 c2 > c3, c1 c2 c3 > c3^2 + c1^2 c4, with the
    boundary (equality, or c4 = 0) judged on the roots.
    """
    c = [float(v) for v in coeffs]
    if len(c) == 3:
        return routh_verdict(*c)
    if len(c) != 4:
        raise ParameterError("coefficients", c, "3 or 4 coefficients")
    for i, v in enumerate(c):
        if not math.isfinite(v):
            raise ParameterError(f"c{i + 1}", v, "a finite coefficient")
    c1, c2, c3, c4 = c
    d2, d3 = c1 * c2 - c3, c1 * c2 * c3 - c3 * c3 - c1 * c1 * c4
    scale = max(abs(c1 * c2 * c3), c3 * c3, c1 * c1 * abs(c4), 1e-300)
    if min(c) > 0 and d2 > 0 and d3 > 1e-12 * scale:
        return "hurwitz"
    roots = np.roots([1.0, *c])
    return "marginal" if roots.real.max() <= 1e-9 * max(1.0, abs(roots).max()) else "unstable"


def analyse_law(law: ControlLaw, gains: Gains) -> dict[str, LoopAnalysis]:
    """Poles and verdict of each loop's error dynamics on the design model.

    The paper's and the INDI law give the third-order loops of Eqs. (14)-(15)
    (:func:`tiltcas.model.gains.analyse_gains`); the integral law the fourth-order loop
    s^4 + k1 s^3 + k2 s^2 + k3 s + ki.
    """
    if law.name != "integral":
        return analyse_gains(gains)
    out = {}
    for (loop, (k1, k2, k3)), ki in zip(gains.loops().items(), law.integral_gains, strict=True):
        poly = (1.0, float(k1), float(k2), float(k3), float(ki))
        poles = tuple(sorted((complex(p) for p in np.roots(poly)), key=lambda p: (p.real, p.imag)))
        out[loop] = LoopAnalysis(loop, (k1, k2, k3), poly, poles, hurwitz_verdict(poly[1:]))  # type: ignore[arg-type]
    return out


def _pd(y, y1, y2, ref: ca.SX, gains: ca.SX) -> ca.SX:
    """The v of Eqs. (14)-(15) for given (measured or model) y, y', y''."""
    r0, r1, r2, r3 = ref[0:4], ref[4:8], ref[8:12], ref[12:16]
    k1 = ca.vertcat(gains[0:3], gains[9])
    k2 = ca.vertcat(gains[3:6], gains[10])
    k3 = ca.vertcat(gains[6:9], gains[11])
    return r3 + k1 * (r2 - y2) + k2 * (r1 - y1) + k3 * (r0 - y)


def integral_command(y, y1, y2, delta, ma, ref, gains, ki, xi):
    """The integral law: U = Delta^-1 (v + ki xi - Ma), and the error e = y_r - y.

    Returns
    -------
    (u, det, cond, v, e)
    """
    v = _pd(y, y1, y2, ref, gains) + ki * xi
    u, det, cond = solve_decoupled(delta, v - ma)
    return u, det, cond, v, ref[0:4] - y


def indi_command(y, y1, y2m, y3m, delta, u_f, ref, gains):
    """The incremental law: U = U_f + Delta^-1 (v - y'''_f), v on the measured y''.

    Returns
    -------
    (u, det, cond, v)
    """
    v = _pd(y, y1, y2m, ref, gains)
    du, det, cond = solve_decoupled(delta, v - y3m)
    return u_f + du, det, cond, v


def filter_rates(q_f: ca.SX, q_d: ca.SX, q: ca.SX, wc: ca.SX, zeta: ca.SX) -> tuple[ca.SX, ca.SX]:
    """State rates of H(s) = wc^2 / (s^2 + 2 zeta wc s + wc^2) driven by ``q``.

    The states are (q_f, q_d) = (H q, H q'); ``q_d'`` (the second return value) is H q''.
    """
    return q_d, wc * wc * (q - q_f) - 2 * zeta * wc * q_d


def filter_step(q_f: ca.SX, q_d: ca.SX, q: ca.SX, wc: ca.SX, zeta: ca.SX, T: ca.SX) -> tuple[ca.SX, ca.SX]:
    """One sample of H discretised by the trapezoidal rule with the input held over T.

    x_{k+1} = (I - A T/2)^-1 ((I + A T/2) x_k + B T q_k) for x = (q_f, q_d): A-stable at
    every T, the same DC gain as H, no trigonometric or exponential call (the cut-off is a
    run-time number).
    """
    a, b = wc * wc, 2 * zeta * wc
    h = T / 2
    # M = I - A h = [[1, -h], [a h, 1 + b h]], det = 1 + b h + a h^2.
    det = 1 + b * h + a * h * h
    r0 = q_f + h * q_d
    r1 = q_d + h * (-a * q_f - b * q_d) + T * a * q
    return ((1 + b * h) * r0 + h * r1) / det, (-a * h * r0 + r1) / det


def continuous_law(name, parts, ref, gains, p_law, s, sig, vz, acc, applied, clamp: bool):
    """The integral or INDI law in continuous time: command, det and cond of Delta, state rates.

    One assembly for every closed loop that flies these laws (the fixed-gait loop of
    :class:`tiltcas.flight.closed_loop.ExtendedLoop`, the moving-gait tracker of
    :mod:`tiltcas.track.tracker`): they differ only in where ``parts`` come from.

    Parameters
    ----------
    name : str
        ``"integral"`` or ``"indi"``.
    parts : tuple
        (y, y1, y2, Delta, drift) of the design model: the outputs, their first two
        derivatives, the decoupling matrix and the U-free part of the third derivative
        (Ma; with a moving gait Ma + Gamma alpha_dot).
    ref, gains, p_law, s
        Reference (16), PD gains (12), the law's run-time numbers
        (:meth:`ControlLaw.params`) and its states.
    sig, vz, acc
        INDI's measurements: Euler rates of the gyro (3, exact kinematics), the vertical
        speed Z', the accelerometer's Z'' (unused by the integral law).
    applied : callable
        U -> the U the motors apply (after their limits).
    clamp : bool
        Whether the integral law clamps (a limit can make ``applied(u)`` differ from u).

    Returns
    -------
    (u, det, cond, s_dot)
    """
    y, y1, y2, delta, drift = parts
    if name == "integral":
        u, det, cond, _, e = integral_command(y, y1, y2, delta, drift, ref, gains, p_law, s)
        if clamp:
            e = ca.if_else(ca.mmax(ca.fabs(applied(u) - u)) > 0, ca.DM.zeros(4), e)
        return u, det, cond, e
    wc, zeta = p_law[0], p_law[1]
    s_f, s_d, a_f, a_d, u_f, u_d = s[0:3], s[3:6], s[6], s[7], s[8:12], s[12:16]
    s_f1, s_d1 = filter_rates(s_f, s_d, sig, wc, zeta)
    a_f1, a_d1 = filter_rates(a_f, a_d, acc, wc, zeta)
    y2m, y3m = ca.vertcat(s_d, a_f), ca.vertcat(s_d1, a_d)
    u, det, cond, _ = indi_command(y, ca.vertcat(sig, vz), y2m, y3m, delta, u_f, ref, gains)
    u_f1, u_d1 = filter_rates(u_f, u_d, applied(u), wc, zeta)
    return u, det, cond, ca.vertcat(s_f1, s_d1, a_f1, a_d1, u_f1, u_d1)


def sampled_law(name, parts, ref, gains, p_law, s, sig, vz, acc, T, clamp: bool):
    """The integral or INDI law at one sample of a sampled controller (see :func:`continuous_law`).

    Returns
    -------
    (u, det, cond, update)
        ``update(u_held, u_applied) -> s_next``: the law's states after one period ``T``
        over which ``u_held`` (the command out of the delay line) was held and ``u_applied``
        (what the motors made of it) acted. The integral law integrates by the Euler rule
        and stops (``clamp``) where the two differ; INDI's filters take one trapezoidal step
        (:func:`filter_step`), the actuator filter on ``u_applied``.
    """
    y, y1, y2, delta, drift = parts
    if name == "integral":
        u, det, cond, _, e = integral_command(y, y1, y2, delta, drift, ref, gains, p_law, s)

        def update_integral(u_held: ca.SX, u_applied: ca.SX) -> ca.SX:
            if not clamp:
                return s + T * e
            bound = ca.mmax(ca.fabs(u_applied - u_held)) > 0
            return s + T * ca.if_else(bound, ca.DM.zeros(4), e)

        return u, det, cond, update_integral
    wc, zeta = p_law[0], p_law[1]
    s_f, s_d, a_f, a_d, u_f, u_d = s[0:3], s[3:6], s[6], s[7], s[8:12], s[12:16]
    y2m = ca.vertcat(s_d, a_f)
    y3m = ca.vertcat(filter_rates(s_f, s_d, sig, wc, zeta)[1], a_d)
    u, det, cond, _ = indi_command(y, ca.vertcat(sig, vz), y2m, y3m, delta, u_f, ref, gains)

    def update_indi(u_held: ca.SX, u_applied: ca.SX) -> ca.SX:
        return ca.vertcat(
            *filter_step(s_f, s_d, sig, wc, zeta, T),
            *filter_step(a_f, a_d, acc, wc, zeta, T),
            *filter_step(u_f, u_d, u_applied, wc, zeta, T),
        )

    return u, det, cond, update_indi


def initial_law_state(name: str, sig, acc) -> ca.SX:
    """The law's states at the start of a flight: integrators at zero; INDI's filters at rest.

    At rest on the first measurement: H y' = y' (``sig``, the Euler rates), H Z'' = Z''
    (``acc``), derivatives zero, U_f = 0 (the motors hold their speed).
    """
    if name == "integral":
        return ca.SX.zeros(4, 1)
    if name == "indi":
        return ca.vertcat(sig, ca.SX.zeros(3), acc, ca.SX.zeros(9))
    return ca.SX(0, 1)


def law_from_mapping(data: Mapping, source: str = "gains") -> ControlLaw:
    """A :class:`ControlLaw` from the ``law`` table of a gains file (see :mod:`tiltcas.model.gains_file`)."""
    known = {"name", "ki", "cutoff_hz", "damping"}
    for k in data:
        if k not in known:
            raise ParameterError(f"{source}: law key", k, "one of " + ", ".join(sorted(known)))
    kwargs: dict = {"name": data.get("name", "paper")}
    if "ki" in data:
        kwargs["ki"] = data["ki"]
    if "cutoff_hz" in data:
        kwargs["cutoff"] = data["cutoff_hz"]
    if "damping" in data:
        kwargs["damping"] = data["damping"]
    return ControlLaw(**kwargs)
