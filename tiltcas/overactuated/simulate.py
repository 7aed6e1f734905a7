"""Closed loops of the eight-input controllers, with fixed-step and CVODES integrators.

Two kinds of loop:

* **continuous FL** (:class:`FLLoop`): the over-actuated FL law of
  :mod:`tiltcas.overactuated.fl` is evaluated inside the ODE (as the gait simulator of
  :mod:`tiltcas.flight.simulator` does), so the closed loop is one ODE. ``rk4`` compiles a
  chunk of fixed steps into one ``mapaccum`` Function; ``cvodes`` integrates the same
  ODE adaptively (BDF, tight tolerances) as the accuracy reference.
* **sampled controllers** (:class:`SampledLoop`): a controller that solves a QP or an
  NLP per sample (the bounded allocation, the NMPC) holds its command over the sample
  time (zero-order hold); the plant is integrated between samples by RK4 steps of
  ``config.dt`` (one compiled ``mapaccum`` per sample) or by CVODES.

Every flight is judged by the one criterion of :mod:`tiltcas.flight.stability` on samples
spaced ``config.dt``, with varpi = sign(w) sqrt(|w|), and stops at the first event.
One event is added for the sampled controllers: ``solver_failure`` (documented in
:data:`SOLVER_FAILURE`). The FL laws feed the ``delta_ill_conditioned`` event with the
condition number of the unit-balanced Gram matrix (see :class:`~.fl.OAFeedback`); the
NMPC inverts nothing and reports 1.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.flight.stability import Monitor
from tiltcas.model.params import SimulationConfig, StabilityCriteria, Vehicle
from tiltcas.overactuated.config import OAGains
from tiltcas.overactuated.fl import build_oa_feedback
from tiltcas.overactuated.flight import OAFlight, euler_from_oa_states
from tiltcas.overactuated.model import N_U, N_X, build_oa_model, varpi_of_w

__all__ = [
    "FLLoop",
    "compiled_like_vm",
    "SampledLoop",
    "SampledFL",
    "Command",
    "SOLVER_FAILURE",
    "MAX_FALLBACKS",
    "FEED_INTERVAL",
]

#: Extra verdict cause of the sampled loops: the controller produced no usable command
#: (solver failure, infeasible problem or NaN) for more than MAX_FALLBACKS samples in a
#: row, or at the first sample (when there is no earlier plan to fall back on).
SOLVER_FAILURE = "solver_failure"
#: Consecutive failed samples a sampled loop bridges with its fallback before stopping.
MAX_FALLBACKS = 5
#: Flight time :class:`SampledLoop` gives the stability monitor at once, s: one call per
#: 50 samples of the 1 ms QP allocation instead of one per sample (the monitor's call
#: costs about as much as the allocation's QP); the verdict and the flight are the same.
FEED_INTERVAL: float = 0.05


def _feed(
    mon: Monitor, t: np.ndarray, x: np.ndarray, u: np.ndarray, det: np.ndarray, cond: np.ndarray
) -> int:
    """Give samples to the monitor; return how many to keep (up to the event)."""
    finite = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(u), axis=1)
    k = mon.update(
        t,
        attitude=euler_from_oa_states(x),
        z=x[:, 2],
        varpi=varpi_of_w(x[:, 18:22]),
        omega=x[:, 15:18],
        det=det,
        cond=cond,
        finite=finite,
        reference=np.zeros((len(t), 4)),
    )
    return len(t) if k is None else k + 1


def _rk4(f: Callable, x: ca.SX, h: float | ca.SX) -> ca.SX:
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def compiled_like_vm(fn: ca.Function, name: str) -> ca.Function:
    """An SX Function compiled to C so that it gives the virtual machine's bits, or ``fn`` itself.

    Compiled with the simulator's flags (``codegen.backend.SIMULATOR_FLAGS``: no FMA
    contraction, at the baseline instruction set) and the C library's atan2, as the
    virtual machine calls it: the same operations in the same order, so the same bits
    (tests/test_track_compare.py compares flights). Falls back to ``fn`` when no library
    can be built or found (no compiler and nothing cached).

    Parameters
    ----------
    fn : casadi.Function
    name : str
        Name of the library in the compile cache.

    Returns
    -------
    casadi.Function
        With ``fn``'s signature.
    """
    from tiltcas import codegen
    from tiltcas.codegen.backend import SIMULATOR_FLAGS

    try:
        try:
            art = codegen.build([fn], name, codegen.CompilerOptions(flags=SIMULATOR_FLAGS))
        except codegen.CompileError:
            art = codegen.build([fn], name)
        return art.load(fn.name())
    except codegen.CodegenError:
        return fn  # no compiler, no cached library: the virtual machine (same bits)


class FLLoop:
    """The plant under a continuous-time over-actuated FL law (built once).

    Parameters
    ----------
    vehicle : Vehicle
    outputs : str
        ``"position_attitude"`` or ``"attitude_altitude"``.
    chain : str
        Attitude derivative chain (see :func:`~.fl.build_oa_feedback`).
    criteria : StabilityCriteria
    plant : casadi.Function, optional
        The plant that flies, ``(x[26], u[8]) -> xdot`` (default: the paper's,
        :func:`~.model.build_oa_model`; a real vehicle: :func:`~.plant.build_oa_plant`).
    design : str
        Design model of the law (:func:`~.fl.build_oa_feedback`): ``"paper"`` (Eq. (4))
        or ``"rigid"`` (Euler's equation and the rotors' gyroscopic torque).
    rotor_inertia : float
        J_r of the rigid design model, kg m^2.
    compiled : bool
        Run the ``rk4`` chunks on the RK4 step compiled to C (:mod:`tiltcas.codegen`,
        cached; built on the first ``rk4`` flight) instead of CasADi's virtual machine:
        the same results bit for bit (tested), about ten times faster. Without a C
        compiler (and no cached build) the virtual machine flies.
    """

    def __init__(
        self,
        vehicle: Vehicle = Vehicle(),
        outputs: str = "position_attitude",
        chain: str = "authors",
        criteria: StabilityCriteria = StabilityCriteria(),
        plant: ca.Function | None = None,
        design: str = "paper",
        rotor_inertia: float = 0.0,
        compiled: bool = True,
    ) -> None:
        self.vehicle, self.criteria = vehicle, criteria
        self.compiled = bool(compiled)
        self._chunk_step: ca.Function | None = None
        self.law = build_oa_feedback(vehicle, outputs, chain, design, rotor_inertia)
        self.model = build_oa_model(vehicle)
        self.plant = self.model.plant if plant is None else plant
        n_y = self.law.n_y
        x = ca.SX.sym("x", N_X)
        p = ca.SX.sym("p", 4 * n_y + 6 + N_U)  # ref, gains, weights
        ref, gains, weights = p[0 : 4 * n_y], p[4 * n_y : 4 * n_y + 6], p[4 * n_y + 6 :]
        u, det, cond, _ = self.law.control(x, ref, gains, weights)
        xdot = self.plant(x, u)
        self.n_p = p.numel()
        self.closed_loop = ca.Function(
            "oa_fl_closed_loop", [x, p], [xdot, ca.vertcat(u, det, cond)], ["x", "p"], ["xdot", "out"]
        )
        h = ca.SX.sym("h")
        x_next = _rk4(lambda xx: self.closed_loop(xx, p)[0], x, h)
        self.step = ca.Function(
            "oa_fl_rk4_step",
            [x, p, h],
            [x_next, ca.vertcat(u, det, cond)],
            ["x", "p", "dt"],
            ["x_next", "out"],
        )
        self._chunks: dict[int, ca.Function] = {}
        self._maps: dict[int, ca.Function] = {}  # the outputs along a CVODES chunk, per length
        self._cvodes: dict[tuple, ca.Function] = {}

    def parameters(
        self, gains: OAGains, weights: Sequence[float] | None = None, ref: Sequence[float] | None = None
    ) -> np.ndarray:
        """Pack the reference (default zero), gains and allocation weights (default 1)."""
        n_y = self.law.n_y
        r = np.zeros(4 * n_y) if ref is None else np.asarray(ref, float).reshape(4 * n_y)
        w = np.ones(N_U) if weights is None else np.asarray(weights, float).reshape(N_U)
        if not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ParameterError("weights", w.tolist(), "8 finite positive allocation weights")
        return np.concatenate([r, gains.as_vector(), w])

    def eigenvalues(self, x: Sequence[float], gains: OAGains | None = None) -> np.ndarray:
        """Eigenvalues of the closed-loop Jacobian d xdot / d x at a state (stiffness check).

        An explicit RK4 step h is stable on a mode lambda only if |h lambda| <~ 2.8.

        Parameters
        ----------
        x : sequence of 26 float
        gains : OAGains, optional

        Returns
        -------
        ndarray of complex (26,)
        """
        if not hasattr(self, "_jac"):
            xs = ca.SX.sym("x", N_X)
            ps = ca.SX.sym("p", self.n_p)
            self._jac = ca.Function("oa_fl_jac", [xs, ps], [ca.jacobian(self.closed_loop(xs, ps)[0], xs)])
        p = self.parameters(OAGains() if gains is None else gains)
        return np.linalg.eigvals(np.asarray(self._jac(np.asarray(x, float), p)))

    def _chunk(self, m: int) -> ca.Function:
        if m not in self._chunks:
            self._chunks[m] = self.chunk_step().mapaccum(f"oa_fl_rk4_chunk_{m}", m)
        return self._chunks[m]

    def chunk_step(self) -> ca.Function:
        """The RK4 step the chunks repeat: :attr:`step` compiled to C, or :attr:`step` itself.

        Compiled with the simulator's flags (``codegen.backend.SIMULATOR_FLAGS``, no FMA
        contraction at the baseline instruction set): the same operations in the same
        order as the virtual machine, so the same bits. Falls back to :attr:`step` when
        ``compiled`` is False or no library can be built or found.
        """
        if self._chunk_step is None:
            self._chunk_step = self.step
            if self.compiled:
                self._chunk_step = compiled_like_vm(self.step, "tiltcas_oa_fl_step")
        return self._chunk_step

    def _cvodes_fn(self, m: int, dt: float, config: SimulationConfig) -> ca.Function:
        key = (m, dt, config.rtol, config.atol)
        if key not in self._cvodes:
            x = ca.SX.sym("x", N_X)
            p = ca.SX.sym("p", self.n_p)
            xdot, _ = self.closed_loop(x, p)
            opts = {
                "abstol": config.atol,
                "reltol": config.rtol,
                "max_num_steps": 500000,
                "disable_internal_warnings": True,
            }
            grid = [dt * (k + 1) for k in range(m)]
            self._cvodes[key] = ca.integrator(
                "oa_fl_cvodes", "cvodes", {"x": x, "p": p, "ode": xdot}, 0.0, grid, opts
            )
        return self._cvodes[key]

    def run(
        self,
        x0: Sequence[float],
        gains: OAGains | None = None,
        config: SimulationConfig = SimulationConfig(duration=6.0, dt=1e-4),
        weights: Sequence[float] | None = None,
        name: str = "oafl",
        record_every: int = 1,
    ) -> OAFlight:
        """Fly once from ``x0`` to the zero reference.

        Parameters
        ----------
        x0 : sequence of 26 float
            Initial state (:func:`~.model.oa_state`).
        gains : OAGains, optional
            Default :class:`OAGains` (the authors' gains).
        config : SimulationConfig
            Duration, step, integrator (``rk4`` or ``cvodes``), tolerances, chunk.
        weights : sequence of 8 float, optional
            Allocation weights W (default 1: the Moore-Penrose pseudo-inverse).
        name : str
            Controller name recorded in the result.
        record_every : int
            Keep every k-th sample (the verdict uses all).

        Returns
        -------
        OAFlight
        """
        x = np.asarray(x0, dtype=float).reshape(-1)
        if x.size != N_X or not np.all(np.isfinite(x)):
            raise ParameterError("x0", x.shape, f"{N_X} finite entries")
        p = self.parameters(OAGains() if gains is None else gains, weights)
        dt, n_total = config.dt, config.n_steps
        n_chunk = max(1, min(int(round(config.chunk / dt)), n_total))
        mon = Monitor(self.criteria, n_total * dt)
        ts, xs, outs = [], [], []
        done = 0
        while done < n_total and not mon.done:
            m = min(n_chunk, n_total - done)
            t = done * dt + dt * np.arange(m)
            if config.integrator == "rk4":
                xk, ok = self._chunk(m)(x, p, dt)
                xk, ok = np.asarray(xk), np.asarray(ok)
                states = np.column_stack([x, xk[:, : m - 1]]).T
                out = ok.T
                x_last = xk[:, m - 1]
            else:
                try:
                    xk = np.asarray(self._cvodes_fn(m, dt, config)(x0=x, p=p)["xf"])
                except RuntimeError as exc:
                    if m > 1:  # localise the failure: retry this stretch in shorter chunks
                        n_chunk = max(1, m // 8)
                        continue
                    msg = str(exc).strip().splitlines()[-1][-160:]
                    mon.fail("integrator_failure", t[0], f"CVODES gave up after t = {t[0]:g} s: {msg}")
                    break
                states = np.column_stack([x, xk[:, : m - 1]]).T
                if m not in self._maps:
                    self._maps[m] = self.closed_loop.map(m)
                out = np.asarray(self._maps[m](states.T, p)[1]).T
                x_last = xk[:, m - 1]
            keep = _feed(mon, t, states, out[:, 0:8], out[:, 8], out[:, 9])
            ts.append(t[:keep])
            xs.append(states[:keep])
            outs.append(out[:keep])
            x = x_last
            done += m
        if not mon.done:  # final sample t = duration
            out = np.asarray(self.closed_loop(x, p)[1]).ravel()[None, :]
            t = np.array([n_total * dt])
            keep = _feed(mon, t, x[None, :], out[:, 0:8], out[:, 8], out[:, 9])
            ts.append(t[:keep])
            xs.append(x[None, :][:keep])
            outs.append(out[:keep])
        if not ts:  # failed before the first sample was stored
            out = np.asarray(self.closed_loop(x, p)[1]).ravel()[None, :]
            ts, xs, outs = [np.array([done * dt])], [x[None, :]], [out]
        t_all, x_all, o_all = np.concatenate(ts), np.concatenate(xs), np.concatenate(outs)
        if record_every > 1:
            idx = np.unique(np.r_[np.arange(0, len(t_all), record_every), len(t_all) - 1])
            t_all, x_all, o_all = t_all[idx], x_all[idx], o_all[idx]
        return OAFlight.from_states(
            name, config.integrator, t_all, x_all, o_all[:, 0:8], o_all[:, 9], mon.verdict()
        )


@dataclass(frozen=True)
class Command:
    """What a sampled controller returns for one sample.

    Attributes
    ----------
    u : ndarray (8,)
        The command to hold over the sample (already the fallback when ``ok`` is False
        and a fallback exists; None when there is none).
    ok : bool
        Whether the solve produced a usable command.
    status : str
        The solver's status string.
    solve_ms : float
        Wall time of the solve, ms.
    cond : float
        Condition number of the matrix the controller inverted (1: none; a sampled FL
        law gives its Gram matrix's, for the ``delta_ill_conditioned`` event).
    """

    u: np.ndarray | None
    ok: bool
    status: str
    solve_ms: float
    cond: float = 1.0


class SampledLoop:
    """The plant under a sampled controller with zero-order hold (built once).

    Parameters
    ----------
    vehicle : Vehicle
    criteria : StabilityCriteria
    plant : casadi.Function, optional
        The plant that flies (default: the paper's; see :class:`FLLoop`).
    timing : ControlTiming, optional
        Delay and measurement noise of the sampled controller (its rate is the
        controller's ``sample_time``): the command computed at sample k is applied from
        sample k + ``delay_steps`` (zero input before: the motors and tilts hold), and the
        controller sees the state through :func:`~.plant.noisy_measurement` when
        ``noise`` > 0. Default: none of them.
    noise_key : sequence of float
        What the noise stream is seeded with besides ``timing.seed``
        (:func:`tiltcas.flight.actuators.noise_seed`).
    compiled : bool
        Step the plant between samples (``rk4``) on its RK4 step compiled to C
        (:func:`compiled_like_vm`: the virtual machine's bits, tested) instead of the
        virtual machine (a 0.5 s QP-FL flight from the perturbed start: 0.17 against 0.21 s
        of CPU; the QP of each sample is most of it). Without a C compiler (and no cached
        build) the virtual machine flies.
    """

    def __init__(
        self,
        vehicle: Vehicle = Vehicle(),
        criteria: StabilityCriteria = StabilityCriteria(),
        plant: ca.Function | None = None,
        timing=None,
        noise_key: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
        compiled: bool = True,
    ) -> None:
        self.vehicle, self.criteria = vehicle, criteria
        self.model = build_oa_model(vehicle)
        self.plant = self.model.plant if plant is None else plant
        self.timing, self.noise_key = timing, tuple(noise_key)
        #: Flight time the monitor is fed at once, s (0: every sample; the result is the same).
        self.feed_interval = FEED_INTERVAL
        x = ca.SX.sym("x", N_X)
        u = ca.SX.sym("u", N_U)
        h = ca.SX.sym("h")
        x_next = _rk4(lambda xx: self.plant(xx, u), x, h)
        self.step = ca.Function("oa_zoh_rk4_step", [x, u, h], [x_next], ["x", "u", "dt"], ["x_next"])
        self.compiled = bool(compiled)
        self._chunk_step: ca.Function | None = None
        self._chunks: dict[int, ca.Function] = {}
        self._cvodes: dict[tuple, ca.Function] = {}

    def chunk_step(self) -> ca.Function:
        """The RK4 step between samples: :attr:`step` compiled (:func:`compiled_like_vm`) or itself."""
        if self._chunk_step is None:
            self._chunk_step = self.step
            if self.compiled:
                self._chunk_step = compiled_like_vm(self.step, "tiltcas_oa_zoh_step")
        return self._chunk_step

    def _advance(self, x: np.ndarray, u: np.ndarray, m: int, config: SimulationConfig) -> np.ndarray:
        """States after 1..m steps of ``config.dt`` under the held u, shape (26, m)."""
        if config.integrator == "rk4":
            if m not in self._chunks:  # evaluated on bound arrays: no DM conversion per sample
                from tiltcas.codegen.backend import BoundCall

                self._chunks[m] = BoundCall(self.chunk_step().mapaccum(f"oa_zoh_chunk_{m}", m))
            call = self._chunks[m]
            # mapaccum maps u and dt too: every step's column gets the held u and dt
            call.inputs[0][:] = x
            call.inputs[1].reshape(m, N_U)[:] = u
            call.inputs[2][:] = config.dt
            call()
            return call.outputs[0].reshape(N_X, m, order="F").copy()
        key = (m, config.dt, config.rtol, config.atol)
        if key not in self._cvodes:
            xs = ca.SX.sym("x", N_X)
            us = ca.SX.sym("u", N_U)
            opts = {
                "abstol": config.atol,
                "reltol": config.rtol,
                "max_num_steps": 200000,
                "disable_internal_warnings": True,
            }
            grid = [config.dt * (k + 1) for k in range(m)]
            self._cvodes[key] = ca.integrator(
                "oa_zoh_cvodes",
                "cvodes",
                {"x": xs, "p": us, "ode": self.plant(xs, us)},
                0.0,
                grid,
                opts,
            )
        return np.asarray(self._cvodes[key](x0=x, p=u)["xf"])

    def run(
        self,
        controller,
        x0: Sequence[float],
        config: SimulationConfig = SimulationConfig(duration=6.0, dt=1e-4),
        name: str = "sampled",
        record_every: int = 1,
    ) -> OAFlight:
        """Fly once under ``controller``.

        Parameters
        ----------
        controller : object
            Has ``sample_time`` (s), ``reset()`` and ``command(t, x) -> Command``; on a
            failed solve it returns its documented fallback in ``Command.u`` (or None).
        x0 : sequence of 26 float
        config : SimulationConfig
            ``dt`` is the plant step and the verdict's sample spacing; the controller
            sample time must be a multiple of it.
        name : str
        record_every : int

        Returns
        -------
        OAFlight
            With ``solve_ms`` (every sample; the controller's wall time), ``solve_cpu_ms``
            (this thread's CPU time of each ``command`` call) and ``faults`` (each failed sample: step,
            t, status, action).
        """
        x = np.asarray(x0, dtype=float).reshape(-1)
        if x.size != N_X or not np.all(np.isfinite(x)):
            raise ParameterError("x0", x.shape, f"{N_X} finite entries")
        ts_ctrl = float(controller.sample_time)
        m = int(round(ts_ctrl / config.dt))
        if m < 1 or abs(m * config.dt - ts_ctrl) > 1e-9 * ts_ctrl:
            raise ParameterError("sample_time", ts_ctrl, f"a multiple of dt = {config.dt:g}")
        if ts_ctrl > config.duration * (1 + 1e-12):
            raise ParameterError("sample_time", ts_ctrl, f"at most the flight time {config.duration:g} s")
        n_total = config.n_steps
        n_samples = int(np.ceil(n_total / m))
        mon = Monitor(self.criteria, n_total * config.dt)
        controller.reset()
        ts, xs, us, cs, solve_ms, faults = [], [], [], [], [], []
        solve_cpu_ms: list[float] = []
        bad_run = 0
        delay, sigma = (0, 0.0) if self.timing is None else (self.timing.delay_steps, self.timing.noise)
        waiting = [np.zeros(N_U)] * delay  # commands in the delay line
        if sigma > 0:
            from tiltcas.flight.actuators import noise_seed
            from tiltcas.overactuated.plant import noisy_measurement

            measure, s_noise = noisy_measurement(), noise_seed(self.timing.seed, self.noise_key)
        # The monitor is fed every ``batch`` samples (its verdict does not depend on how the
        # samples are cut: it reads them in order and stops at the first event). Samples
        # flown after an event in a batch are dropped with their solve times and faults,
        # so the flight is the one fed sample by sample (tested).
        batch = max(1, int(round(self.feed_interval / ts_ctrl)))
        pending: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

        def flush() -> int | None:
            """Feed the pending samples; the sample of the event (the last kept), else None."""
            if not pending:
                return None
            t = np.concatenate([p[1] for p in pending])
            states = np.concatenate([p[2] for p in pending])
            uu = np.concatenate([p[3] for p in pending])
            cc = np.concatenate([p[4] for p in pending])
            keep = _feed(mon, t, states, uu, np.ones(len(t)), cc)
            rest, event = keep, None
            for k, tk, sk, uk, ck in pending:
                take = min(len(tk), rest)
                if take:
                    ts.append(tk[:take])
                    xs.append(sk[:take])
                    us.append(uk[:take])
                    cs.append(ck[:take])
                rest -= take
                if mon.done and rest == 0:
                    event = k
                    break
            pending.clear()
            if event is not None:  # the samples after the event's were not flown
                del solve_ms[event + 1 :], solve_cpu_ms[event + 1 :]
                faults[:] = [f for f in faults if f["step"] <= event]
            return event

        for k in range(n_samples):
            t0 = k * m * config.dt
            x_meas = x
            try:
                if sigma > 0:
                    xm, s_noise = measure(x, s_noise, sigma)
                    x_meas, s_noise = np.asarray(xm).ravel(), float(s_noise)
                c0 = time.thread_time()
                cmd: Command = controller.command(t0, x_meas)
                solve_cpu_ms.append(1e3 * (time.thread_time() - c0))
            except Exception:
                if flush() is not None:  # a state past the event's: that flight has ended
                    break
                raise
            solve_ms.append(cmd.solve_ms)
            u = cmd.u
            if not cmd.ok or u is None or not np.all(np.isfinite(u)):
                bad_run += 1
                usable = u is not None and np.all(np.isfinite(u)) and bad_run <= MAX_FALLBACKS
                faults.append(
                    {"step": k, "t": t0, "status": cmd.status, "action": "fallback" if usable else "stop"}
                )
                if not usable:
                    if flush() is not None:
                        break
                    mon.fail(
                        SOLVER_FAILURE,
                        t0,
                        f"sample {k} (t = {t0:g} s): status {cmd.status!r}, "
                        f"{bad_run} failed sample(s) in a row",
                    )
                    break
            else:
                bad_run = 0
            cond = cmd.cond
            if delay:
                waiting.append(u)
                u = waiting.pop(0)
            steps = min(m, n_total - k * m)
            try:
                xk = self._advance(x, u, steps, config)
            except RuntimeError as exc:
                if flush() is not None:
                    break
                msg = str(exc).strip().splitlines()[-1][-160:]
                mon.fail("integrator_failure", t0, f"CVODES gave up after t = {t0:g} s: {msg}")
                break
            t = t0 + config.dt * np.arange(steps)
            states = np.column_stack([x, xk[:, : steps - 1]]).T
            pending.append((k, t, states, np.tile(u, (steps, 1)), np.full(steps, cond)))
            x = xk[:, steps - 1]
            if (len(pending) >= batch or k == n_samples - 1) and flush() is not None:
                break
        if not mon.done and ts:
            t = np.array([n_total * config.dt])
            keep = _feed(mon, t, x[None, :], us[-1][-1:], np.ones(1), cs[-1][-1:])
            ts.append(t[:keep])
            xs.append(x[None, :][:keep])
            us.append(us[-1][-1:][:keep])
            cs.append(cs[-1][-1:][:keep])
        if not ts:  # stopped at the very first sample
            ts, xs, us, cs = [np.array([0.0])], [x[None, :]], [np.full((1, N_U), np.nan)], [np.ones(1)]
        t_all, x_all, u_all = np.concatenate(ts), np.concatenate(xs), np.concatenate(us)
        c_all = np.concatenate(cs)
        if record_every > 1:
            idx = np.unique(np.r_[np.arange(0, len(t_all), record_every), len(t_all) - 1])
            t_all, x_all, u_all, c_all = t_all[idx], x_all[idx], u_all[idx], c_all[idx]
        return OAFlight.from_states(
            name,
            config.integrator,
            t_all,
            x_all,
            u_all,
            c_all,
            mon.verdict(),
            sample_time=ts_ctrl,
            solve_ms=np.asarray(solve_ms),
            solve_cpu_ms=np.asarray(solve_cpu_ms),
            faults=faults,
        )


class SampledFL:
    """A continuous eight-input FL law of :class:`FLLoop` sampled at a control rate.

    At each sample the law of the loop is evaluated at the (measured) state and its U is
    held (zero-order hold) by :class:`SampledLoop`.

    Parameters
    ----------
    loop : FLLoop
        Gives the law (``closed_loop``'s ``out``: u, det, cond).
    p : ndarray
        The loop's parameter vector (:meth:`FLLoop.parameters`).
    sample_time : float
        s.
    """

    def __init__(self, loop, p: np.ndarray, sample_time: float) -> None:
        self.sample_time = float(sample_time)
        x = ca.SX.sym("x", N_X)
        out = loop.closed_loop(x, ca.DM(p))[1]
        self._fn = ca.Function("oa_fl_sampled", [x], [out[0:N_U], out[N_U + 1]], ["x"], ["u", "cond"])

    def reset(self) -> None:
        """Nothing to forget (the law has no memory)."""

    def command(self, t: float, x: np.ndarray):
        """The law's U at the measured state x, and the condition number of its Gram matrix."""
        t0 = time.perf_counter()
        u, cond = self._fn(x)
        u = np.asarray(u, float).ravel()
        ok = bool(np.all(np.isfinite(u)))
        return Command(
            u, ok, "solved" if ok else "non-finite U", 1e3 * (time.perf_counter() - t0), float(cond)
        )
