"""The closed loop of a real vehicle: measure -> law -> allocation -> actuators -> plant.

:class:`tiltcas.flight.simulator.Simulator` flies the paper's case (paper plant, paper design,
continuous law) with its own, unchanged formulation. Any other case is built here as the
same kind of CasADi Functions (a continuous right-hand side, or one control period of a
sampled controller as an RK4 *step*), so the simulator's chunks, batches, compiled
backend and verdict work unchanged. One evaluation is a pipeline of small stages::

    measure (W_R -> Euler angles, unwrapped yaw, + noise)  ->  law (Eqs. (13)-(15))
      -> allocate (identity today: U of Eq. (13))          ->  actuators (saturate)
      -> plant (tiltcas.flight.plant.build_plant)

``allocate`` is the slot for another allocation stage (e.g. a QP safety filter mapping
the law's v to U), and the per-flight vector ``alloc`` (controller allocation, then
plant parameters) is the slot for a schedule's data.

Per-flight inputs: ``alloc = [F, tau nonzeros of the *nominal* vehicle (16), plant
vector (41, :func:`tiltcas.flight.plant.plant_parameters`), the law's run-time numbers
(:meth:`tiltcas.model.laws.ControlLaw.params`)]``. The law's own states (the integral
law's integrators, the incremental law's filters; :mod:`tiltcas.model.laws`) follow the
closed-loop state: ODE states of the continuous loop, updated once a sample by a sampled
controller. The state of a sampled loop carries after them the commands waiting in the
delay line (4 per sample of delay) and the noise generator's state.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.flight.actuators import gaussian_noise, noise_seed, saturate
from tiltcas.flight.plant import N_PLANT_PARAMS, build_plant, plant_parameters
from tiltcas.flight.samples import N_CL
from tiltcas.flight.vehicles import ControlTiming, PlantOptions
from tiltcas.model.dynamics import Model, euler_rates, euler_yaw_rate, trig_from_rotation
from tiltcas.model.feedback import FeedbackLaw
from tiltcas.model.laws import ControlLaw, continuous_law, initial_law_state, sampled_law
from tiltcas.model.params import SimulationConfig, Vehicle
from tiltcas.model.reference import Reference

__all__ = ["ExtendedLoop", "NOISY_STATES", "unwrap_near"]

#: Controller-model states that the measurement noise perturbs: phi, theta, psi, Z, vZ, p, q, r.
NOISY_STATES: tuple[int, ...] = (0, 1, 2, 5, 8, 9, 10, 11)


def unwrap_near(psi_wrapped: ca.SX, psi_cont: ca.SX) -> ca.SX:
    """The branch of ``psi_wrapped`` (mod 2 pi) nearest to the continuous (integrated) yaw ``psi_cont``."""
    return psi_wrapped + 2 * np.pi * ca.floor((psi_cont - psi_wrapped) / (2 * np.pi) + 0.5)


class ExtendedLoop:
    """Closed-loop Functions of one vehicle (plant, design law, timing).

    Parameters
    ----------
    vehicle : Vehicle
        Nominal parameters (the controller's).
    model : Model
        Nominal model (measurement, allocation structure).
    law : FeedbackLaw
        The law on its design model.
    plant : PlantOptions
    timing : ControlTiming
    reference : Reference
    control_law : ControlLaw
        The gait law (default the paper's).

    Attributes
    ----------
    closed_loop_ft : casadi.Function
        ``(t, x[23 + n_law], alloc, gains, offset) -> (xdot, out[9])`` of the continuous law
        (also used for the outputs of a sampled loop's measurement).
    n_law : int
        The law's internal states (after the 23 of the closed loop).
    n_alloc : int
        Size of ``alloc``.
    n_extra : int
        Extra states of the sampled loop (delay line, noise state).
    """

    def __init__(
        self,
        vehicle: Vehicle,
        model: Model,
        law: FeedbackLaw,
        plant: PlantOptions,
        timing: ControlTiming,
        reference: Reference,
        control_law: ControlLaw = ControlLaw(),
    ) -> None:
        self.vehicle, self.model, self.law = vehicle, model, law
        self.plant, self.timing, self.reference = plant, timing, reference
        self.control_law = control_law
        control_law.check_rate(timing.rate)
        self.n_law = control_law.n_states
        self.plant_fn = build_plant(plant.model, plant.rotor_inertia > 0, vehicle.g)
        sp_f, sp_t = model.F.sparsity_out(0), model.tau.sparsity_out(0)
        self._sp = (sp_f, sp_t)
        self.n_ctrl = sp_f.nnz() + sp_t.nnz()
        self.n_alloc = self.n_ctrl + N_PLANT_PARAMS + control_law.n_params
        self.n_delay = 4 * timing.delay_steps
        self.n_extra = self.n_delay + (1 if timing.noise > 0 else 0)
        self.closed_loop_ft = self._continuous()

    # ------------------------------------------------------------------ stages
    def _split(self, alloc: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        sp_f, sp_t = self._sp
        nf = sp_f.nnz()
        Fm = ca.SX(sp_f, alloc[0:nf])
        Tm = ca.SX(sp_t, alloc[nf : self.n_ctrl])
        n_plant = self.n_ctrl + N_PLANT_PARAMS
        return Fm, Tm, alloc[self.n_ctrl : n_plant], alloc[n_plant : self.n_alloc]

    def _measure(self, xp: ca.SX, psi_c: ca.SX) -> tuple[ca.SX, ca.SX]:
        """The controller's state (Euler angles of W_R, yaw on the integrated branch) and trig."""
        xc = self.model.measure(xp)
        psi = unwrap_near(xc[2], psi_c)
        xc = ca.vertcat(xc[0:2], psi, xc[3:])
        return xc, trig_from_rotation(ca.reshape(xp[6:15], 3, 3))

    @staticmethod
    def allocate(u_law: ca.SX) -> ca.SX:
        """Allocation stage between the law and the actuators (identity: exact inversion)."""
        return u_law

    def _rates(self, xp: ca.SX, u_cmd: ca.SX, p_plant: ca.SX) -> ca.SX:
        """Closed-loop state rates for a command: actuators, plant, continuous yaw."""
        u_applied = saturate(u_cmd, xp[18:22], self.plant.limits)
        trig = trig_from_rotation(ca.reshape(xp[6:15], 3, 3))
        return ca.vertcat(self.plant_fn(xp, u_applied, p_plant), euler_yaw_rate(trig, xp[15:18]))

    def _vertical_acceleration(self, xp: ca.SX, p_plant: ca.SX) -> ca.SX:
        """Z'' of the plant: what the accelerometer's specific force, rotated, plus gravity gives.

        It does not depend on U (the thrust is set by the rotor speeds, a state).
        """
        return self.plant_fn(xp, ca.DM.zeros(4), p_plant)[5]

    def _law_continuous(self, xc, trig, ref, Fm, Tm, gains, s, p_law, xp, p_plant):
        """The law's command (with det, cond of Delta) and the rates of its own states."""
        name = self.control_law.name
        if name == "paper":
            u, det, cond, _ = self.law.control_trig(xc, trig, ref, Fm, Tm, gains)
            return u, det, cond, ca.SX(0, 1)
        parts = self.law.parts_trig(xc, trig, Fm, Tm)
        sig, acc = self._measured_rates(xc, trig)[0], None
        if name == "indi":
            acc = self._vertical_acceleration(xp, p_plant)
        limits = self.plant.limits

        def applied(u: ca.SX) -> ca.SX:
            return saturate(u, xp[18:22], limits)

        return continuous_law(name, parts, ref, gains, p_law, s, sig, xc[8], acc, applied, limits.active)

    @staticmethod
    def _measured_rates(xc: ca.SX, trig: ca.SX) -> tuple[ca.SX, ca.SX]:
        """INDI's y': the Euler rates of the gyro's body rates (exact kinematics), and vZ.

        Returns (Euler rates, y' of the four outputs). The design model's y' is the
        approximation of Eq. (8), (phi, theta, psi)' = omega_B; measured second and third
        derivatives of that approximation would not be the outputs' derivatives.
        """
        sig = euler_rates(trig, xc[9:12])
        return sig, ca.vertcat(sig, xc[8])

    def law_initial_state(self) -> ca.Function:
        """``law_init(x[23], alloc) -> s0``: the law's states at the start of a flight.

        Integrators start at zero; the INDI filters at rest on the first measurement
        (H y' = y', H Z'' = Z'', derivatives zero) and U_f = 0 (the motors hold their speed).
        """
        x = ca.SX.sym("x", N_CL)
        alloc = ca.SX.sym("alloc", self.n_alloc)
        name = self.control_law.name
        sig = acc = None
        if name == "indi":
            xp = x[0 : N_CL - 1]
            _, _, p_plant, _ = self._split(alloc)
            xc, trig = self._measure(xp, x[N_CL - 1])
            sig = self._measured_rates(xc, trig)[0]
            acc = self._vertical_acceleration(xp, p_plant)
        s0 = initial_law_state(name, sig, acc)
        return ca.Function("law_init", [x, alloc], [s0], ["x", "alloc"], ["s0"])

    def _continuous(self) -> ca.Function:
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", N_CL + self.n_law)
        alloc = ca.SX.sym("alloc", self.n_alloc)
        gains = ca.SX.sym("gains", 12)
        offset = ca.SX.sym("offset", 4)
        xp, psi_c, s = x[0 : N_CL - 1], x[N_CL - 1], x[N_CL:]
        Fm, Tm, p_plant, p_law = self._split(alloc)
        xc, trig = self._measure(xp, psi_c)
        ref = self.reference.function(t, offset)
        u, det, cond, s_dot = self._law_continuous(xc, trig, ref, Fm, Tm, gains, s, p_law, xp, p_plant)
        u = self.allocate(u)
        xdot = ca.vertcat(self._rates(xp, u, p_plant), s_dot)
        out = ca.vertcat(u, det, cond, xc[0], xc[1], xc[2])
        return ca.Function(
            "closed_loop_full",
            [t, x, alloc, gains, offset],
            [xdot, out],
            ["t", "x", "alloc", "gains", "offset"],
            ["xdot", "out"],
        )

    # ------------------------------------------------------------------ sampled control
    def substeps(self, config: SimulationConfig) -> int:
        """RK4 steps per control period: the fewest with a step no longer than ``config.dt``."""
        self.timing.check_flight(config.duration, config.dt)
        period = 1.0 / float(self.timing.rate)  # type: ignore[arg-type]
        return max(1, math.ceil(period / config.dt - 1e-9))

    def grid(self, config: SimulationConfig) -> tuple[float, int]:
        """Sample time and number of samples of a flight: (dt, n) or (1/rate, duration * rate)."""
        if not self.timing.discrete:
            return config.dt, config.n_steps
        self.timing.check_flight(config.duration)
        rate = float(self.timing.rate)  # type: ignore[arg-type]
        n = int(round(config.duration * rate))
        if abs(n / rate - config.duration) > 1e-9 * max(1.0, config.duration):
            raise ParameterError(
                "duration", config.duration, f"a whole number of control periods (1/{rate:g} Hz)"
            )
        return 1.0 / rate, n

    def discrete_step(self, substeps: int) -> ca.Function:
        """One control period: sample (with noise), law, delay line, ZOH over ``substeps`` RK4 steps.

        Returns
        -------
        casadi.Function
            ``rk4_period(z, alloc, gains, offset, dt) -> (z_next, sample[32])`` with
            ``z = [t; closed-loop state (23); law states; delay line; noise state]`` and ``dt`` the
            control period; the sample holds the state at the period's start, the U
            applied over it, det and cond of Delta at the sample and the noise-free
            measured attitude.
        """
        tm = self.timing
        nl = self.n_law
        z = ca.SX.sym("z", 1 + N_CL + nl + self.n_extra)
        alloc = ca.SX.sym("alloc", self.n_alloc)
        gains = ca.SX.sym("gains", 12)
        offset = ca.SX.sym("offset", 4)
        period = ca.SX.sym("dt")
        t, x = z[0], z[1 : 1 + N_CL]
        s = z[1 + N_CL : 1 + N_CL + nl]
        buf = z[1 + N_CL + nl : 1 + N_CL + nl + self.n_delay]
        xp, psi_c = x[0 : N_CL - 1], x[N_CL - 1]
        Fm, Tm, p_plant, p_law = self._split(alloc)
        xc_true, trig = self._measure(xp, psi_c)
        xc, extra_next = xc_true, []
        acc = self._vertical_acceleration(xp, p_plant) if self.control_law.name == "indi" else None
        if tm.noise > 0:
            n_draw = len(NOISY_STATES) + (1 if acc is not None else 0)
            noise, s_next = gaussian_noise(z[1 + N_CL + nl + self.n_delay], n_draw)
            add = ca.SX.zeros(16)
            for j, i in enumerate(NOISY_STATES):
                add[i] = tm.noise * noise[j]
            xc = xc_true + add
            trig = ca.vertcat(*[f(xc[k]) for k in range(3) for f in (ca.sin, ca.cos)])
            if acc is not None:  # the accelerometer, with the same standard deviation (m/s^2)
                acc = acc + tm.noise * noise[len(NOISY_STATES)]
            extra_next = [s_next]
        ref = self.reference.function(t, offset)
        u_new, det, cond, law_update = self._law_sampled(xc, trig, ref, Fm, Tm, gains, s, p_law, acc, period)
        u_new = self.allocate(u_new)
        if tm.delay_steps:
            u_hold, buf_next = buf[0:4], ca.vertcat(buf[4:], u_new)
        else:
            u_hold, buf_next = u_new, ca.SX(0, 1)
        h = period / substeps
        xs = x
        for _ in range(substeps):
            k1 = self._rates(xs[0 : N_CL - 1], u_hold, p_plant)
            k2 = self._rates((xs + h / 2 * k1)[0 : N_CL - 1], u_hold, p_plant)
            k3 = self._rates((xs + h / 2 * k2)[0 : N_CL - 1], u_hold, p_plant)
            k4 = self._rates((xs + h * k3)[0 : N_CL - 1], u_hold, p_plant)
            xs = xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        law_next = law_update(u_hold, saturate(u_hold, xp[18:22], self.plant.limits))
        z_next = ca.vertcat(t + period, xs, law_next, buf_next, *extra_next)
        sample = ca.vertcat(x, u_hold, det, cond, xc_true[0], xc_true[1], xc_true[2])
        return ca.Function(
            f"rk4_period_{substeps}",
            [z, alloc, gains, offset, period],
            [z_next, sample],
            ["z", "alloc", "gains", "offset", "dt"],
            ["z_next", "sample"],
        )

    def _law_sampled(self, xc, trig, ref, Fm, Tm, gains, s, p_law, acc, T, clamp: bool | None = None):
        """The law at a sample: the command, det, cond, and the update of its states.

        The update is a function of the U held over the period (after the delay line) and
        of the U the motors applied (after their limits): the integral law stops
        integrating where they differ (clamping), the INDI filter reads the applied one
        (:func:`tiltcas.model.laws.sampled_law`).
        """
        name = self.control_law.name
        if name == "paper":
            u, det, cond, _ = self.law.control_trig(xc, trig, ref, Fm, Tm, gains)
            return u, det, cond, lambda u_held, u_applied: ca.SX(0, 1)
        parts = self.law.parts_trig(xc, trig, Fm, Tm)
        sig = self._measured_rates(xc, trig)[0]
        clamp = self.plant.limits.active if clamp is None else clamp
        return sampled_law(name, parts, ref, gains, p_law, s, sig, xc[8], acc, T, clamp)

    def law_step_functions(self) -> tuple[ca.Function, ca.Function]:
        """The sampled law as two Functions of its measurements (what an export runs).

        Returns
        -------
        command : casadi.Function
            ``law_command(xc[16], trig[6], acc, s[n_law], ref[16], F, tau, gains[12], p_law)
            -> (u[4], det_delta, cond_delta)``: ``xc`` the measured controller-model state
            (Euler angles, position, velocity, body rates, rotor speeds), ``trig`` the sines
            and cosines of its Euler angles, ``acc`` the measured vertical acceleration Z''
            (INDI; unused by the other laws), ``s`` the law's states, ``F``/``tau`` the
            allocation matrices' structural nonzeros as in ``alloc``, ``p_law``
            (:meth:`~tiltcas.model.laws.ControlLaw.params`).
        update : casadi.Function
            ``law_update(xc, trig, acc, s, ref, F, tau, gains, p_law, u_held[4], u_applied[4], dt)
            -> s_next``: the law's states after one control period ``dt`` over which
            ``u_held`` (the command out of the delay line) was held and ``u_applied`` (what the
            motors made of it under their limits) acted. The integral law stops where they
            differ (always compared here; the simulator compares them only with motor limits,
            where they can differ).

        Both are the expressions the simulator's sampled controller flies
        (:meth:`discrete_step`).
        """
        sp_f, sp_t = self._sp
        xc, trig, acc = ca.SX.sym("xc", 16), ca.SX.sym("trig", 6), ca.SX.sym("acc")
        s, ref = ca.SX.sym("s", self.n_law), ca.SX.sym("ref", 16)
        Fm, Tm = ca.SX.sym("F", sp_f), ca.SX.sym("tau", sp_t)
        gains, p_law = ca.SX.sym("gains", 12), ca.SX.sym("p_law", self.control_law.n_params)
        u_held, u_applied, T = ca.SX.sym("u_held", 4), ca.SX.sym("u_applied", 4), ca.SX.sym("dt")
        u, det, cond, update = self._law_sampled(xc, trig, ref, Fm, Tm, gains, s, p_law, acc, T, clamp=True)
        ins = [xc, trig, acc, s, ref, Fm, Tm, gains, p_law]
        names = ["xc", "trig", "acc", "s", "ref", "F", "tau", "gains", "p_law"]
        command = ca.Function("law_command", ins, [u, det, cond], names, ["u", "det_delta", "cond_delta"])
        step = ca.Function(
            "law_update",
            [*ins, u_held, u_applied, T],
            [update(u_held, u_applied)],
            [*names, "u_held", "u_applied", "dt"],
            ["s_next"],
        )
        return command, step

    # ------------------------------------------------------------------ per-flight data
    def flight_parameters(self, ctrl_alloc: np.ndarray, gaits: Sequence[Sequence[float]]) -> np.ndarray:
        """``alloc`` columns: nominal allocation (16 x n), the plant vectors, the law's numbers."""
        law = np.tile(self.control_law.params().reshape(-1, 1), (1, len(gaits)))
        return np.vstack([ctrl_alloc, plant_parameters(self.vehicle, self.plant, gaits), law])

    def extra_state(self, gaits: Sequence[Sequence[float]]) -> np.ndarray:
        """Initial delay line (zero U: the motors hold their speed) and noise state, (n_extra x n)."""
        n = len(gaits)
        rows = [np.zeros((self.n_delay, n))]
        if self.timing.noise > 0:
            rows.append(np.array([[noise_seed(self.timing.seed, g) for g in gaits]]))
        return np.vstack(rows) if rows else np.zeros((0, n))
