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
vector (41, :func:`tiltcas.flight.plant.plant_parameters`)]``. The state of a sampled loop
carries, after the closed-loop state, the commands waiting in the delay line (4 per
sample of delay) and the noise generator's state.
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
from tiltcas.model.dynamics import Model, euler_yaw_rate, trig_from_rotation
from tiltcas.model.feedback import FeedbackLaw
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

    Attributes
    ----------
    closed_loop_ft : casadi.Function
        ``(t, x[23], alloc, gains, offset) -> (xdot, out[9])`` of the continuous law
        (also used for the outputs of a sampled loop's measurement).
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
    ) -> None:
        self.vehicle, self.model, self.law = vehicle, model, law
        self.plant, self.timing, self.reference = plant, timing, reference
        self.plant_fn = build_plant(plant.model, plant.rotor_inertia > 0, vehicle.g)
        sp_f, sp_t = model.F.sparsity_out(0), model.tau.sparsity_out(0)
        self._sp = (sp_f, sp_t)
        self.n_ctrl = sp_f.nnz() + sp_t.nnz()
        self.n_alloc = self.n_ctrl + N_PLANT_PARAMS
        self.n_delay = 4 * timing.delay_steps
        self.n_extra = self.n_delay + (1 if timing.noise > 0 else 0)
        self.closed_loop_ft = self._continuous()

    # ------------------------------------------------------------------ stages
    def _split(self, alloc: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        sp_f, sp_t = self._sp
        nf = sp_f.nnz()
        Fm = ca.SX(sp_f, alloc[0:nf])
        Tm = ca.SX(sp_t, alloc[nf : self.n_ctrl])
        return Fm, Tm, alloc[self.n_ctrl : self.n_alloc]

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

    def _continuous(self) -> ca.Function:
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", N_CL)
        alloc = ca.SX.sym("alloc", self.n_alloc)
        gains = ca.SX.sym("gains", 12)
        offset = ca.SX.sym("offset", 4)
        xp, psi_c = x[0 : N_CL - 1], x[N_CL - 1]
        Fm, Tm, p_plant = self._split(alloc)
        xc, trig = self._measure(xp, psi_c)
        ref = self.reference.function(t, offset)
        u, det, cond, _ = self.law.control_trig(xc, trig, ref, Fm, Tm, gains)
        u = self.allocate(u)
        xdot = self._rates(xp, u, p_plant)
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
            ``z = [t; closed-loop state (23); delay line; noise state]`` and ``dt`` the
            control period; the sample holds the state at the period's start, the U
            applied over it, det and cond of Delta at the sample and the noise-free
            measured attitude.
        """
        tm = self.timing
        z = ca.SX.sym("z", 1 + N_CL + self.n_extra)
        alloc = ca.SX.sym("alloc", self.n_alloc)
        gains = ca.SX.sym("gains", 12)
        offset = ca.SX.sym("offset", 4)
        period = ca.SX.sym("dt")
        t, x = z[0], z[1 : 1 + N_CL]
        buf = z[1 + N_CL : 1 + N_CL + self.n_delay]
        xp, psi_c = x[0 : N_CL - 1], x[N_CL - 1]
        Fm, Tm, p_plant = self._split(alloc)
        xc_true, trig = self._measure(xp, psi_c)
        xc, extra_next = xc_true, []
        if tm.noise > 0:
            noise, s_next = gaussian_noise(z[1 + N_CL + self.n_delay], len(NOISY_STATES))
            add = ca.SX.zeros(16)
            for j, i in enumerate(NOISY_STATES):
                add[i] = tm.noise * noise[j]
            xc = xc_true + add
            trig = ca.vertcat(*[f(xc[k]) for k in range(3) for f in (ca.sin, ca.cos)])
            extra_next = [s_next]
        ref = self.reference.function(t, offset)
        u_new, det, cond, _ = self.law.control_trig(xc, trig, ref, Fm, Tm, gains)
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
        z_next = ca.vertcat(t + period, xs, buf_next, *extra_next)
        sample = ca.vertcat(x, u_hold, det, cond, xc_true[0], xc_true[1], xc_true[2])
        return ca.Function(
            f"rk4_period_{substeps}",
            [z, alloc, gains, offset, period],
            [z_next, sample],
            ["z", "alloc", "gains", "offset", "dt"],
            ["z_next", "sample"],
        )

    # ------------------------------------------------------------------ per-flight data
    def flight_parameters(self, ctrl_alloc: np.ndarray, gaits: Sequence[Sequence[float]]) -> np.ndarray:
        """``alloc`` columns: nominal allocation (16 x n) stacked on the plant vectors."""
        return np.vstack([ctrl_alloc, plant_parameters(self.vehicle, self.plant, gaits)])

    def extra_state(self, gaits: Sequence[Sequence[float]]) -> np.ndarray:
        """Initial delay line (zero U: the motors hold their speed) and noise state, (n_extra x n)."""
        n = len(gaits)
        rows = [np.zeros((self.n_delay, n))]
        if self.timing.noise > 0:
            rows.append(np.array([[noise_seed(self.timing.seed, g) for g in gaits]]))
        return np.vstack(rows) if rows else np.zeros((0, n))
