"""Tracking flights with a moving gait: the plant (Eqs. (1)-(7)) under the dynamic-gait FL.

A gait law gives alpha(t) and alpha'(t) to the law of :mod:`tiltcas.track.dynamic_feedback`:

* ``fixed``, ``transition``, ``periodic``, ``piecewise``: a schedule of
  :mod:`tiltcas.track.schedule`, open loop in position;
* ``position``: the outer loop of :mod:`tiltcas.track.position_loop` chooses theta' (alpha =
  c + B theta) from the X-Y reference, within the tilt-rate bound and the admissible box.

The closed loop is one ODE (plant state, the controller's continuous yaw, the gait) with
the outer loop inside it, integrated by fixed-step RK4 in chunks (CasADi ``mapaccum``;
``backend="compiled"`` generates and compiles the chunk in C via :mod:`tiltcas.codegen`,
a plain C loop around the step, and flies the whole flight in one call,
:meth:`Tracker.samples_per_call`). Each chunk is
judged by the one criterion of :mod:`tiltcas.flight.stability` (the attitude reference is level,
the altitude reference Z_r(t), a sample output); a flight that meets a singular gait
ends with that verdict, it does not raise. Condition (17) is certified along the planned
schedule or region before flight and along the samples flown after
(:mod:`tiltcas.track.schedule_check`).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from tiltcas.conditions.derived import build_conditions
from tiltcas.errors import CodegenError, ParameterError
from tiltcas.flight.actuators import saturate
from tiltcas.flight.closed_loop import unwrap_near
from tiltcas.flight.results import copy_blocks
from tiltcas.flight.stability import Monitor, Verdict, check_judgeable
from tiltcas.flight.timing import bound_seconds, control_grid, substeps, vehicle_blocks
from tiltcas.flight.vehicles import SpecParts, VehicleSpec, check_spec
from tiltcas.model.dynamics import N_PLANT, build_model, euler_rates, euler_yaw_rate, trig_from_rotation
from tiltcas.model.laws import ControlLaw, continuous_law, default_gains, initial_law_state, sampled_law
from tiltcas.model.params import Gains, SimulationConfig, StabilityCriteria
from tiltcas.model.rk4 import rk4_chunk
from tiltcas.progress import tick
from tiltcas.track.dynamic_feedback import build_dynamic_feedback
from tiltcas.track.plant import moving_gait_plant
from tiltcas.track.position_loop import TILT_PATTERN, GaitRegion, PositionGains, outer_law
from tiltcas.track.reference import PositionReference, hover
from tiltcas.track.schedule import Constant, Schedule
from tiltcas.track.schedule_check import (
    PathCertificate,
    certify_flown,
    certify_region,
    certify_schedule,
    condition_17_cached,
)

__all__ = [
    "HURWITZ_GAINS",
    "TRACK_POLE",
    "TrackResult",
    "Tracker",
    "GAIT_LAWS",
    "JSON_KEYS",
    "track_default_gains",
]

#: Default gains of ``tiltcas track``: attitude loops (s + 4)^3 (Hurwitz; the paper's
#: K = (1, 1, 1) is marginal, k1 k2 = k3), the paper's altitude gains.
HURWITZ_GAINS = Gains((12.0,) * 3, (48.0,) * 3, (64.0,) * 3, 10.0, 5.0, 10.0)
#: The closed-loop pole of the default gains of the integral and INDI laws in tracking, rad/s:
#: every loop (s + 4)^n, the attitude pole of :data:`HURWITZ_GAINS`. A position loop moves the
#: gait under the law, so its loops must be faster than those of a hover (poles at -1).
TRACK_POLE = 4.0


def track_default_gains(name: str) -> tuple[Gains, tuple[float, float, float, float] | None]:
    """Default (gains, ki) of a control law in tracking flights.

    The paper's law: :data:`HURWITZ_GAINS`; the integral and INDI laws: the pole placement
    :func:`tiltcas.model.laws.default_gains` at s = -:data:`TRACK_POLE` on every loop.
    """
    if name == "paper":
        return HURWITZ_GAINS, None
    return default_gains(name, TRACK_POLE)


#: Gait laws of ``tiltcas track --gait-law``.
GAIT_LAWS: tuple[str, ...] = ("fixed", "transition", "periodic", "piecewise", "position")
#: Keys of the JSON result (the public contract of ``tiltcas track --json``).
JSON_KEYS: tuple[str, ...] = (
    "rms_position_error",
    "max_position_error",
    "final_position_error",
    "rms_attitude",
    "max_abs_attitude",
    "max_abs_alpha",
    "max_abs_alpha_dot",
    "tilt_travel",
    "min_abs_det",
    "verdict",
    "cause",
    "t_fail",
)


N_Z = N_PLANT + 1 + 4  # plant state, continuous yaw, gait
#: Sample layout: closed-loop state (27), alpha' (4), U (4), det, cond, (phi, theta, psi), f17,
#: the reference position p_r(t) (3).
S_ALPHA = slice(N_PLANT + 1, N_Z)
S_ALPHA_DOT = slice(N_Z, N_Z + 4)
S_U = slice(N_Z + 4, N_Z + 8)
S_DET, S_COND = N_Z + 8, N_Z + 9
S_ATT = slice(N_Z + 10, N_Z + 13)
S_F17 = N_Z + 13
S_REF = slice(N_Z + 14, N_Z + 17)
N_S = N_Z + 17
#: Most samples the compiled backend computes in one call (200 s at dt = 0.01 s).
COMPILED_CALL_MAX = 20_000


@dataclass(frozen=True)
class TrackResult:
    """One tracking flight.

    Attributes
    ----------
    law : str
        Gait law.
    reference_name : str
    t : ndarray (N,)
        Sample times, s (up to the first event).
    position, reference : ndarray (N, 3)
        Flown and reference position, m.
    attitude : ndarray (N, 3)
        (phi, theta, psi) measured, rad.
    alpha, alpha_dot : ndarray (N, 4)
        Tilt angles and rates, rad, rad/s.
    varpi, u : ndarray (N, 4)
    det_delta, cond_delta, f17 : ndarray (N,)
        det and cond_1 of Delta (Eq. (12)) and the left side of Condition (17).
    verdict : Verdict
    preflight : PathCertificate
        Condition (17) along the planned schedule or over the admissible box.
    flown : PathCertificate
        Condition (17) along the samples flown.
    """

    law: str
    reference_name: str
    t: np.ndarray
    position: np.ndarray
    reference: np.ndarray
    attitude: np.ndarray
    alpha: np.ndarray
    alpha_dot: np.ndarray
    varpi: np.ndarray
    u: np.ndarray
    det_delta: np.ndarray
    cond_delta: np.ndarray
    f17: np.ndarray
    verdict: Verdict
    preflight: PathCertificate
    flown: PathCertificate
    extra: dict = field(default_factory=dict)

    def metrics(self) -> dict:
        """The tracking metrics of :data:`JSON_KEYS` (errors in m, angles in rad)."""
        ok = np.all(np.isfinite(self.position), axis=1) & np.all(np.isfinite(self.alpha), axis=1)
        e = np.linalg.norm(self.position[ok] - self.reference[ok], axis=1)
        att = self.attitude[ok][:, 0:2]
        ad = self.alpha_dot[ok]
        t = self.t[ok]
        travel = float(np.sum(np.trapezoid(np.abs(ad), t, axis=0))) if t.size > 1 else 0.0
        v = self.verdict
        return {
            "rms_position_error": float(np.sqrt(np.mean(e**2))) if e.size else math.nan,
            "max_position_error": float(np.max(e)) if e.size else math.nan,
            "final_position_error": float(e[-1]) if e.size else math.nan,
            "rms_attitude": float(np.sqrt(np.mean(np.sum(att**2, axis=1)))) if e.size else math.nan,
            "max_abs_attitude": float(np.max(np.abs(att))) if e.size else math.nan,
            "max_abs_alpha": float(np.max(np.abs(self.alpha[ok]))) if e.size else math.nan,
            "max_abs_alpha_dot": float(np.max(np.abs(ad))) if e.size else math.nan,
            "tilt_travel": travel,
            "min_abs_det": self.flown.min_abs,
            "verdict": "stable" if v.stable else "unstable",
            "cause": v.cause,
            "t_fail": v.t_fail,
        }

    def to_dict(self) -> dict:
        """JSON-ready dict: :meth:`metrics` first, then the certificates and context."""
        d = self.metrics()
        d.update(
            {
                "law": self.law,
                "reference": self.reference_name,
                "detail": self.verdict.detail,
                "min_abs_det_at": self.flown.min_at,
                "min_abs_det_delta": float(np.nanmin(np.abs(self.det_delta))) if self.t.size else math.nan,
                "preflight": self.preflight.to_dict(),
                "flown": self.flown.to_dict(),
                "final_position": self.position[-1].tolist() if self.t.size else [],
                **self.extra,
            }
        )
        return d


class _BufferedCall:
    """Call a loaded chunk on NumPy arrays, reusing one CasADi work buffer per thread.

    :class:`tiltcas.codegen.backend.NumpyCaller` makes a new ``Function.buffer()`` per
    call; for a whole flight (2001 steps) that buffer holds about 475,000 doubles, and
    allocating it cost about 0.8 ms per call, near a tenth of the flight. The buffer
    is kept per thread (a tracker may be shared by threads); the outputs are fresh
    arrays, as with ``NumpyCaller``.
    """

    def __init__(self, function: ca.Function) -> None:
        self.function = function
        self._out = [(function.size1_out(i), function.size2_out(i)) for i in range(function.n_out())]
        self._local = threading.local()

    def __call__(self, z: np.ndarray, params: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        local = self._local
        if not hasattr(local, "buffer"):
            local.buffer = self.function.buffer()
        buf, evaluate = local.buffer
        ins = [np.ascontiguousarray(a, dtype=float).ravel() for a in (z, params, [dt])]
        outs = [np.empty(shape, order="F") for shape in self._out]
        for i, a in enumerate(ins):
            buf.set_arg(i, memoryview(a))
        for i, a in enumerate(outs):
            buf.set_res(i, memoryview(a.reshape(-1, order="F")))
        evaluate()
        if buf.ret() != 0:
            raise CodegenError(f"{self.function.name()} returned error status {buf.ret()}")
        return outs[0], outs[1]


def _compiled_flight_chunk(step: ca.Function, n: int):  # noqa: ANN202 - VectorChunk or _BufferedCall
    """``n`` steps of one flight in compiled C, the samples written where NumPy reads them.

    The driver of :mod:`tiltcas.codegen.vectorize` at one lane: a plain C loop over the
    steps around the CSE'd step, which writes each sample into the output array. CasADi's
    C of the same chunk (:func:`tiltcas.codegen.compiled_chunk`, a ``mapaccum``) repeats
    the parameters over the steps and copies the state history and the samples between
    its nested accumulators and into the transposed output: for the 20 s figure-eight
    that was about a fifth of the chunk (3.2 -> 2.6 ms). The numbers are the same bit for
    bit (the same IEEE operations in the same order, no contraction into FMA; checked by
    tests/test_track.py). CasADi's C is used instead when ``$TILTCAS_VECTORIZE`` is
    ``off``, or when the driver cannot be built (an operation it does not translate, a
    compiler without its flags or ``target_clones``).
    """
    from tiltcas.codegen import compiled_chunk
    from tiltcas.codegen.backend import vectorize_policy
    from tiltcas.codegen.functions import with_cse
    from tiltcas.codegen.vectorize import vector_chunk
    from tiltcas.errors import CompilerNotFoundError

    if vectorize_policy() != "off":
        try:
            return vector_chunk(with_cse(step, "tiltcas_rk4_step"), n, lanes=1)
        except CompilerNotFoundError:
            raise
        except CodegenError:
            pass
    return _BufferedCall(compiled_chunk(step, n).function)


class Tracker(SpecParts):
    """Closed loop of one vehicle, one position reference and one gait law, built once.

    Parameters
    ----------
    reference : PositionReference, optional
        Default :func:`tiltcas.track.reference.hover`.
    law : str
        One of :data:`GAIT_LAWS`; ``position`` uses ``region`` and ``pgains``, every
        other law the ``schedule``.
    schedule : Schedule, optional
        The gait schedule (default the constant untilted gait).
    region : GaitRegion, optional
        Admissible box of the position law (default :class:`GaitRegion`).
    pgains : PositionGains, optional
        Gains and tilt-rate bound of the position law (default :class:`PositionGains`).
    spec : VehicleSpec
        The vehicle, whole, as in :class:`tiltcas.flight.simulator.Simulator` (default: the
        paper's case). Its plant flies, with the allocation F_p(alpha), tau_p(alpha)
        following the moving gait (:mod:`tiltcas.track.plant`); its design model is the
        dynamic-gait law's (:func:`tiltcas.track.dynamic_feedback.build_dynamic_feedback`);
        a sampled timing (ZOH, delay, seeded noise) runs the law and the outer loop every
        1/rate s and holds their commands (U, and alpha' of the position law), while a
        scheduled gait moves continuously. Read back as ``vehicle``, ``plant``,
        ``design``, ``timing``.
    criteria : StabilityCriteria
        As in :class:`tiltcas.flight.simulator.Simulator`.
    backend : str
        ``"sx"`` or ``"compiled"``.
    control_law : ControlLaw
        The attitude and altitude law under the gait (default the paper's, Eqs. (9)-(15) with
        alpha' known): ``integral`` or ``indi`` of :mod:`tiltcas.model.laws`, on the moving
        gait's Delta and drift Ma + Gamma alpha' (:func:`tiltcas.track.dynamic_feedback.
        build_dynamic_feedback`, ``parts_trig``). Their states follow the closed-loop state
        (continuous) or are updated once a period (sampled), as in
        :class:`tiltcas.flight.closed_loop.ExtendedLoop`; INDI's accelerometer reads Z'' of
        the plant that flies.
    """

    def __init__(
        self,
        reference: PositionReference | None = None,
        law: str = "position",
        schedule: Schedule | None = None,
        region: GaitRegion | None = None,
        pgains: PositionGains | None = None,
        spec: VehicleSpec = VehicleSpec(),
        criteria: StabilityCriteria = StabilityCriteria(),
        backend: str = "sx",
        control_law: ControlLaw = ControlLaw(),
    ) -> None:
        self.spec = check_spec(spec)
        timing = spec.timing
        if not isinstance(control_law, ControlLaw):
            raise ParameterError("control_law", control_law, "a tiltcas.model.laws.ControlLaw")
        control_law.check_rate(timing.rate)
        self.control_law = control_law
        self.n_law = control_law.n_states
        if law not in GAIT_LAWS:
            raise ParameterError("gait_law", law, "one of " + ", ".join(GAIT_LAWS))
        if backend not in ("sx", "compiled"):
            raise ParameterError("backend", backend, "'sx' or 'compiled'")
        self.law, self.backend = law, backend
        region = region if region is not None else GaitRegion()
        pgains = pgains if pgains is not None else PositionGains()
        self.reference = reference if reference is not None else hover()
        self.schedule = schedule if schedule is not None else Constant(region.center)
        self.region, self.pgains = region, pgains
        self.criteria = criteria
        self.n_cmd = 8 if law == "position" else 4  # a sampled controller holds U (and theta')
        self.n_delay = self.n_cmd * timing.delay_steps
        self.n_extra = self.n_delay + (1 if timing.noise > 0 else 0)
        self._steps: dict[int, ca.Function] = {}
        self.step = self._build_step() if not timing.discrete else None
        self._chunks: dict[tuple[int, str], ca.Function] = {}
        self._preflight: dict[float, PathCertificate] = {}

    def start_gait(self) -> np.ndarray:
        """alpha(0)."""
        if self.law == "position":
            return np.array(self.region.center)
        return self.schedule.evaluate(np.array([0.0]))[0][0]

    def trim_start(self) -> np.ndarray:
        """The level hover trim of alpha(0) (:func:`tiltcas.conditions.trim.trim_state`), computed once."""
        if "_x0" not in self.__dict__:
            from tiltcas.conditions.trim import trim_state

            self._x0 = trim_state(tuple(self.start_gait()), self.vehicle)
        return self._x0.copy()

    def _law(self):  # noqa: ANN202
        """The dynamic-gait law on the design model (rigid: with the nominal J_r)."""
        jr = self.plant.rotor_inertia if self.design == "rigid" else 0.0
        return build_dynamic_feedback(self.vehicle, self.design, jr)

    def _outer(self, model, xp: ca.SX, trig: ca.SX, alpha: ca.SX, pr, P: ca.SX) -> ca.SX:
        """The alpha' of the position law (:func:`tiltcas.track.position_loop.outer_law`) at one instant.

        ``trig`` is (sin phi, cos phi, sin theta, cos theta, sin psi, cos psi) of the
        measured attitude: the loop rotates nu by the yaw through sin psi, cos psi.
        """
        pg, center, tmax = P[12:18], P[18:22], P[22]
        theta = ca.DM(TILT_PATTERN).T @ (alpha - center) / 2
        R = ca.reshape(xp[6:15], 3, 3)
        w = xp[18:22] * ca.fabs(xp[18:22])
        acc = (R @ model.F(alpha) @ w)[0:2] / self.vehicle.m
        theta_dot, _ = outer_law(
            self.vehicle,
            xp[0:2],
            xp[3:5],
            acc,
            ca.SX.nan(),
            theta,
            tuple(p[0:2] for p in pr),
            center,
            tmax,
            pg,
            yaw_trig=(trig[4], trig[5]),
            alpha=alpha,
        )
        return ca.DM(TILT_PATTERN) @ theta_dot

    def _build_step(self) -> ca.Function:
        model = build_model(self.vehicle)
        law = self._law()
        plant = moving_gait_plant(self.vehicle, self.plant)
        f17 = build_conditions(self.vehicle).det_reduced
        scale17 = condition_17_cached(self.vehicle).scale
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", N_Z + self.n_law)  # closed-loop state, then the law's own states
        P = ca.SX.sym("params", 12 + 6 + 4 + 1)  # gains, position gains, center, tilt_max
        gains = P[0:12]
        xp, psi_c, alpha_s = x[0:N_PLANT], x[N_PLANT], x[N_PLANT + 1 : N_Z]
        xc = model.measure(xp)
        psi = unwrap_near(xc[2], psi_c)
        xc = ca.vertcat(xc[0:2], psi, xc[3:])
        trig = trig_from_rotation(ca.reshape(xp[6:15], 3, 3))
        pr = self.reference.function(t)
        if self.law == "position":
            alpha = alpha_s
            alpha_dot = self._outer(model, xp, trig, alpha, pr, P)
        else:
            alpha, alpha_dot, _ = self.schedule.expressions(t)
        ref = ca.vertcat(0, 0, 0, pr[0][2], 0, 0, 0, pr[1][2], 0, 0, 0, pr[2][2], 0, 0, 0, pr[3][2])
        name = self.control_law.name
        if name == "paper":
            u, det, cond, _ = law.control_trig(xc, trig, ref, alpha, alpha_dot, gains)
            s_dot = ca.SX(0, 1)
        else:
            parts, sig, acc = self._law_inputs(law, model, plant, xp, xc, trig, alpha, alpha_dot)
            p_law = ca.DM(self.control_law.params())
            limits = self.plant.limits

            def applied(uc: ca.SX) -> ca.SX:
                return saturate(uc, xp[18:22], limits)

            u, det, cond, s_dot = continuous_law(
                name, parts, ref, gains, p_law, x[N_Z:], sig, xc[8], acc, applied, limits.active
            )
        xp_dot = model.plant(xp, u, alpha) if self.plant.is_paper else plant(xp, u, alpha, alpha_dot)
        xdot = ca.vertcat(xp_dot, euler_yaw_rate(trig, xp[15:18]), alpha_dot, s_dot)
        f = f17(ca.vertcat(alpha, xc[0], xc[1])) / scale17
        out = ca.vertcat(alpha_dot, u, det, cond, xc[0], xc[1], psi, f, pr[0])
        cl = ca.Function("track_closed_loop", [t, x, P], [xdot, out])

        z = ca.SX.sym("z", 1 + N_Z + self.n_law)
        h = ca.SX.sym("dt")
        tt, xx = z[0], z[1:]
        k1, o = cl(tt, xx, P)
        k2, _ = cl(tt + h / 2, xx + h / 2 * k1, P)
        k3, _ = cl(tt + h / 2, xx + h / 2 * k2, P)
        k4, _ = cl(tt + h, xx + h * k3, P)
        x_next = xx + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        sample = ca.vertcat(xx[0:N_Z], o)
        if self.law != "position":  # the gait is the schedule's, not its integral
            x_next[N_PLANT + 1 : N_Z] = self.schedule.expressions(tt + h)[0]
            sample[N_PLANT + 1 : N_Z] = self.schedule.expressions(tt)[0]
        return ca.Function(
            "track_rk4_step",
            [z, P, h],
            [ca.vertcat(tt + h, x_next), sample],
            ["z", "params", "dt"],
            ["z_next", "sample"],
        )

    def _truth_acc(self, model, plant, xp: ca.SX, alpha: ca.SX) -> ca.SX:
        """Z'' of the plant that flies (the accelerometer's, INDI): free of U and of alpha'."""
        zero = ca.DM.zeros(4)
        xd = model.plant(xp, zero, alpha) if self.plant.is_paper else plant(xp, zero, alpha, zero)
        return xd[5]

    def _law_inputs(self, law, model, plant, xp, xc, trig, alpha, alpha_dot):
        """The design model's (y, y', y'', Delta, drift), the gyro's Euler rates, the accelerometer's Z''."""
        parts = law.parts_trig(xc, trig, alpha, alpha_dot)
        sig = euler_rates(trig, xc[9:12])
        acc = self._truth_acc(model, plant, xp, alpha) if self.control_law.name == "indi" else None
        return parts, sig, acc

    def _law_start(self, x_cl: np.ndarray) -> np.ndarray:
        """The law's states at the start (:func:`tiltcas.model.laws.initial_law_state`) for x (27)."""
        if self.n_law == 0:
            return np.zeros(0)
        x = ca.SX.sym("x", N_Z)
        xp, alpha = x[0:N_PLANT], x[N_PLANT + 1 : N_Z]
        model = build_model(self.vehicle)
        trig = trig_from_rotation(ca.reshape(xp[6:15], 3, 3))
        sig = euler_rates(trig, model.measure(xp)[9:12])
        plant = moving_gait_plant(self.vehicle, self.plant)
        acc = self._truth_acc(model, plant, xp, alpha)
        s0 = initial_law_state(self.control_law.name, sig, acc)
        return np.asarray(ca.Function("track_law_init", [x], [s0])(x_cl)).ravel()

    def period_step(self, n_sub: int) -> ca.Function:
        """One period of the sampled controller: sample (with noise), law and outer loop, delay, ZOH.

        The same stages as :meth:`tiltcas.flight.closed_loop.ExtendedLoop.discrete_step`, with the
        gait as a state: ``z = [t; closed-loop state (27); delay line (n_cmd per sample);
        noise state]``, ``n_sub`` RK4 steps of the plant over one period ``dt`` with the
        held commands. A scheduled gait moves continuously (the servos follow the
        schedule); the position law's alpha' is a command, held like U. The sample has
        the layout of :meth:`_build_step`'s: state at the period's start, the alpha' and
        U applied over it, det and cond of Delta, the noise-free attitude, f17, p_r.
        """
        if n_sub not in self._steps:
            self._steps[n_sub] = self._build_period_step(n_sub)
        return self._steps[n_sub]

    def _build_period_step(self, n_sub: int) -> ca.Function:
        from tiltcas.flight.actuators import gaussian_noise
        from tiltcas.flight.closed_loop import NOISY_STATES

        tm = self.timing
        model = build_model(self.vehicle)
        law = self._law()
        plant = moving_gait_plant(self.vehicle, self.plant)
        f17 = build_conditions(self.vehicle).det_reduced
        scale17 = condition_17_cached(self.vehicle).scale
        nl = self.n_law
        z = ca.SX.sym("z", 1 + N_Z + nl + self.n_extra)
        P = ca.SX.sym("params", 12 + 6 + 4 + 1)
        period = ca.SX.sym("dt")
        t, x = z[0], z[1 : 1 + N_Z]
        s_law = z[1 + N_Z : 1 + N_Z + nl]
        buf = z[1 + N_Z + nl : 1 + N_Z + nl + self.n_delay]
        xp, psi_c, alpha_s = x[0:N_PLANT], x[N_PLANT], x[N_PLANT + 1 : N_Z]
        xc = model.measure(xp)
        psi = unwrap_near(xc[2], psi_c)
        xc_true = ca.vertcat(xc[0:2], psi, xc[3:])
        trig_true = trig_from_rotation(ca.reshape(xp[6:15], 3, 3))
        xc, trig, extra_next = xc_true, trig_true, []
        name = self.control_law.name
        if self.law == "position":  # the gait of the sample (the outer loop's alpha' comes below)
            alpha = alpha_s
        else:
            alpha, alpha_dot, _ = self.schedule.expressions(t)
        acc = self._truth_acc(model, plant, xp, alpha) if name == "indi" else None
        if tm.noise > 0:
            n_draw = len(NOISY_STATES) + (1 if acc is not None else 0)
            noise, s_next = gaussian_noise(z[1 + N_Z + nl + self.n_delay], n_draw)
            add = ca.SX.zeros(16)
            for j, i in enumerate(NOISY_STATES):
                add[i] = tm.noise * noise[j]
            xc = xc_true + add
            trig = ca.vertcat(*[f(xc[k]) for k in range(3) for f in (ca.sin, ca.cos)])
            if acc is not None:  # the accelerometer, with the same standard deviation (m/s^2)
                acc = acc + tm.noise * noise[len(NOISY_STATES)]
            extra_next = [s_next]
        pr = self.reference.function(t)
        if self.law == "position":  # the outer loop reads X-Y (not noisy) and the measured yaw
            alpha_dot = self._outer(model, xp, trig, alpha, pr, P)
        ref = ca.vertcat(0, 0, 0, pr[0][2], 0, 0, 0, pr[1][2], 0, 0, 0, pr[2][2], 0, 0, 0, pr[3][2])
        if name == "paper":
            u_new, det, cond, _ = law.control_trig(xc, trig, ref, alpha, alpha_dot, P[0:12])
            law_update = None
        else:
            parts = law.parts_trig(xc, trig, alpha, alpha_dot)
            sig = euler_rates(trig, xc[9:12])
            p_law = ca.DM(self.control_law.params())
            clamp = self.plant.limits.active
            u_new, det, cond, law_update = sampled_law(
                name, parts, ref, P[0:12], p_law, s_law, sig, xc[8], acc, period, clamp
            )
        cmd = ca.vertcat(u_new, alpha_dot) if self.law == "position" else u_new
        if tm.delay_steps:
            hold, buf_next = buf[0 : self.n_cmd], ca.vertcat(buf[self.n_cmd :], cmd)
        else:
            hold, buf_next = cmd, ca.SX(0, 1)
        u_hold = hold[0:4]

        def rates(tt: ca.SX, xs: ca.SX) -> ca.SX:
            xps = xs[0:N_PLANT]
            if self.law == "position":
                a, ad = xs[N_PLANT + 1 : N_Z], hold[4:8]
            else:
                a, ad, _ = self.schedule.expressions(tt)
            tr = trig_from_rotation(ca.reshape(xps[6:15], 3, 3))
            return ca.vertcat(plant(xps, u_hold, a, ad), euler_yaw_rate(tr, xps[15:18]), ad)

        h = period / n_sub
        xs = x
        for k in range(n_sub):
            tk = t + k * h
            k1 = rates(tk, xs)
            k2 = rates(tk + h / 2, xs + h / 2 * k1)
            k3 = rates(tk + h / 2, xs + h / 2 * k2)
            k4 = rates(tk + h, xs + h * k3)
            xs = xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        sample_x = x
        ad_applied = hold[4:8] if self.law == "position" else alpha_dot
        if self.law != "position":  # the gait is the schedule's, not its integral
            xs[N_PLANT + 1 : N_Z] = self.schedule.expressions(t + period)[0]
            sample_x = ca.vertcat(x[0 : N_PLANT + 1], alpha)
        f = f17(ca.vertcat(alpha, xc_true[0], xc_true[1])) / scale17
        sample = ca.vertcat(sample_x, ad_applied, u_hold, det, cond, xc_true[0], xc_true[1], psi, f, pr[0])
        law_next = ca.SX(0, 1)
        if law_update is not None:
            law_next = law_update(u_hold, saturate(u_hold, xp[18:22], self.plant.limits))
        return ca.Function(
            f"track_period_{n_sub}",
            [z, P, period],
            [ca.vertcat(t + period, xs, law_next, buf_next, *extra_next), sample],
            ["z", "params", "dt"],
            ["z_next", "sample"],
        )

    def chunk(self, n: int, config: SimulationConfig | None = None) -> ca.Function:
        """``n`` RK4 steps (or control periods) as one Function (compiled for ``backend="compiled"``)."""
        step = self.step
        if self.timing.discrete:
            step = self.period_step(substeps(self.timing, (config or SimulationConfig()).dt))
        key = (n, step.name())
        if key not in self._chunks:
            if self.backend == "compiled":
                self._chunks[key] = _compiled_flight_chunk(step, n)
            else:
                self._chunks[key] = rk4_chunk(step, n, "track_chunk")
        return self._chunks[key]

    def preflight(self, duration: float) -> PathCertificate:
        """Condition (17) along the planned gaits at level attitude, before flight."""
        key = 0.0 if self.law == "position" else float(duration)
        if key not in self._preflight:  # depends on the plan only: computed once
            if self.law == "position":
                self._preflight[key] = certify_region(self.region, vehicle=self.vehicle)
            else:
                self._preflight[key] = certify_schedule(self.schedule, duration, vehicle=self.vehicle)
        return self._preflight[key]

    def run(
        self,
        gains: Gains = HURWITZ_GAINS,
        x0: np.ndarray | None = None,
        config: SimulationConfig = SimulationConfig(),
        preflight: PathCertificate | None = None,
    ) -> TrackResult:
        """Fly once.

        Parameters
        ----------
        gains : Gains
            FL gains (default :data:`HURWITZ_GAINS`).
        x0 : ndarray (22,), optional
            Initial plant state; default the level hover trim of alpha(0).
        config : SimulationConfig
            Duration and step (RK4 only).
        preflight : PathCertificate, optional
            A certificate computed already (default: :meth:`preflight`).

        Returns
        -------
        TrackResult
        """
        if config.integrator != "rk4":
            raise ParameterError(
                "integrator", config.integrator, "'rk4' (tracking flights use fixed-step RK4)"
            )
        dt, n_total = control_grid(self.timing, config)  # refuses a duration off the control grid
        check_judgeable(self.criteria, config.duration)  # no verdict without a settling window
        a0 = self.start_gait()
        if x0 is None:
            x0 = self.trim_start()
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (N_PLANT,) or not np.all(np.isfinite(x0)):
            raise ParameterError("x0", x0.shape, f"{N_PLANT} finite plant states")
        pre = preflight if preflight is not None else self.preflight(config.duration)
        P = np.concatenate(
            [gains.as_vector(), self.pgains.as_vector(), np.array(self.region.center), [self.region.tilt_max]]
        )
        extra = [np.zeros(self.n_delay)]
        if self.timing.noise > 0:
            from tiltcas.flight.actuators import noise_seed

            extra.append([noise_seed(self.timing.seed, a0)])
        x_cl = np.concatenate([x0, [math.atan2(x0[7], x0[6])], a0])
        z = np.concatenate([[0.0], x_cl, self._law_start(x_cl), *extra])
        n_samples = n_total + 1  # t = 0, dt, ..., duration: the last call makes one step more
        per_call = self.samples_per_call(n_samples, dt, config)
        mon = Monitor(self.criteria, n_total * dt)
        blocks, times = [], []
        done = 0
        while done < n_samples and not mon.done:
            m = min(per_call, n_samples - done)
            z_end, S = self.chunk(m, config)(z, P, dt)
            S = np.asarray(S).reshape(m, N_S)
            tk = dt * np.arange(done, done + m)
            stop = self._judge(mon, tk, S)
            keep = m if stop is None else stop + 1
            blocks.append(S[:keep])
            times.append(tk[:keep])
            z = np.asarray(z_end).ravel()
            done += m
            tick(min(done, n_total) * dt, n_total * dt)  # a flight bar, if the command opened one
        S = blocks[0] if len(blocks) == 1 else np.vstack(blocks)
        t = times[0] if len(times) == 1 else np.concatenate(times)
        att = S[:, S_ATT]
        bound_time = None  # a plant without limits has none (and its samples are not copied)
        if self.plant.limits.active:
            held = t < (n_total - 0.5) * dt  # each sample holds for dt (the one at t = duration does not)
            bound_time = bound_seconds(self.plant, S[held, 18:22], S[held, S_U], dt)
        flown = certify_flown(t, S[:, S_ALPHA], att[:, 0:2], self.vehicle, values=S[:, S_F17])
        return TrackResult(
            self.law,
            self.reference.name,
            t,
            S[:, 0:3],
            S[:, S_REF],
            att,
            S[:, S_ALPHA],
            S[:, S_ALPHA_DOT],
            S[:, 18:22],
            S[:, S_U],
            S[:, S_DET],
            S[:, S_COND],
            S[:, S_F17],
            mon.verdict(),
            pre,
            flown,
            {
                "schedule": self.schedule.name if self.law != "position" else "position",
                "control_law": self.control_law.to_dict(),
                **self._blocks(bound_time),
            },
        )

    def _blocks(self, bound_time: dict | None) -> dict:
        """:func:`tiltcas.flight.timing.vehicle_blocks`, its fixed part built once per tracker."""
        if "_blocks_fixed" not in self.__dict__:
            self._blocks_fixed = vehicle_blocks(self.vehicle, self.plant, self.design, self.timing, None)
        d = copy_blocks(self._blocks_fixed)
        d["plant"]["bound_time"] = bound_time
        return d

    def samples_per_call(self, n_samples: int, dt: float, config: SimulationConfig) -> int:
        """Samples computed per call of the chunk.

        The compiled backend computes the whole flight in one call (up to
        :data:`COMPILED_CALL_MAX` samples) and judges it once: a failing flight then
        costs no more than a stable one, and the judging, whose cost per call is fixed,
        is paid once. The ``sx`` backend runs chunks of ``config.chunk`` seconds and stops
        after the chunk of the first event. Either way the samples are the same numbers
        (the same step, called in a loop).
        """
        if self.backend == "compiled":
            return min(n_samples, COMPILED_CALL_MAX)
        return max(1, min(int(round(config.chunk / dt)), n_samples))

    def _judge(self, mon: Monitor, t: np.ndarray, S: np.ndarray) -> int | None:
        ref = np.zeros((t.size, 4))
        ref[:, 3] = S[:, S_REF.start + 2]
        with np.errstate(invalid="ignore", over="ignore"):
            finite = np.isfinite(S.sum(axis=1))
        return mon.update(
            t,
            attitude=S[:, S_ATT],
            z=S[:, 2],
            varpi=S[:, 18:22],
            omega=S[:, 15:18],
            det=S[:, S_DET],
            cond=S[:, S_COND],
            finite=finite,
            reference=ref,
        )
