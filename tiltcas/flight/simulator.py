"""Closed-loop simulation: plant (Eqs. (1)-(7)) under the gait FL law (Eqs. (9)-(15)).

The closed loop is one continuous-time ODE: at every evaluation the controller
measures the plant state (Euler angles extracted from W_R), applies the law of
:mod:`tiltcas.model.feedback` and the plant integrates ``U``. Two integrators solve it:

* ``rk4``: classical fixed-step Runge-Kutta, one step a CasADi Function, whole chunks
  of steps one ``mapaccum`` Function and many gaits at once one ``map`` over threads:
  no Python loop over steps;
* ``cvodes``: SUNDIALS' adaptive BDF through :func:`casadi.integrator`, tight
  tolerances, the accuracy reference.

A flight is judged by the one criterion of :mod:`tiltcas.flight.stability`; the simulation
stops at the first event, reports it, and never raises on a bad trajectory.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import casadi as ca
import numpy as np

from tiltcas.budget import batch_estimate, check
from tiltcas.errors import ParameterError
from tiltcas.flight.closed_loop import unwrap_near
from tiltcas.flight.results import FlightResult, FlightSummary, block_copier
from tiltcas.flight.samples import N_CL, N_SAMPLE, VARPI, SeriesRecorder
from tiltcas.flight.stability import BatchMonitor, Verdict
from tiltcas.flight.starts import START_KINDS, initial_state, paper_initial_state
from tiltcas.flight.vehicles import SpecParts, VehicleSpec, check_spec
from tiltcas.model.dynamics import N_PLANT, build_model, euler_yaw_rate, trig_from_rotation
from tiltcas.model.feedback import build_feedback
from tiltcas.model.laws import ControlLaw
from tiltcas.model.params import (
    Gains,
    SimulationConfig,
    StabilityCriteria,
    Vehicle,
    as_gait,
    as_vector,
)
from tiltcas.model.reference import Reference
from tiltcas.model.rk4 import rk4_chunk
from tiltcas.progress import tick

__all__ = [
    "batch_inputs",
    "check_batch_memory",
    "FlightResult",
    "Simulator",
    "paper_initial_state",
    "simulate",
    "simulate_controller_model",
    "SIMULATOR_REVISION",
    "rk4_chunk",
    # re-exported from tiltcas.flight.starts and tiltcas.flight.results for convenience
    "initial_state",
    "START_KINDS",
]

#: Judge the samples of a vectorised compiled chunk in C, inside the chunk
#: (:meth:`tiltcas.codegen.vectorize.VectorChunk.judged`), rather than with NumPy after it
#: (:meth:`tiltcas.flight.stability.BatchMonitor.update`): the same verdicts and summaries
#: (tests/test_vectorize.py), no Python per sample. False only to compare the two.
C_MONITOR = True

#: Smallest batch that takes the vectorised C once it is loaded (:meth:`Simulator._vectorize`):
#: with blocks of 4 lanes whose lanes take the next flight when theirs ended, a batch of 1,
#: 2 or 3 flights costs what CasADi's scalar C costs (``run_batch`` of 200 steps: 1.24, 0.68,
#: 0.47 against 1.26, 0.67, 0.46 ms per flight, Hurwitz gains, interleaved), so a sweep's
#: survivors stay on it to the last flight: the monitor in C, and no scalar chunk to compile
#: for each new chunk length (with blocks of 8 lanes, 1 and 2 flights had cost 0.53 and 0.26
#: against 0.25 and 0.23 ms, and this was 3, on AVX2; where the CPU has AVX-512 the blocks
#: are of 8 lanes, :func:`tiltcas.codegen.vectorize.preferred_lanes`, and 1-3 flights cost
#: 2-5 % more than in blocks of 4, 5 and more 27 % less).
VECTOR_SMALL_BATCH = 1

#: Largest sample block of a chunk judged in C, which doubles from one call to the next
#: (:func:`_next_chunk`), bytes: 32 MiB, 2048 steps of 64 flights.
JUDGED_CHUNK_BYTES = 32 * 2**20

#: CVODES's bound on internal steps per output interval (see ``_cvodes_function``).
CVODES_MAX_STEPS = 20000

#: Revision of the closed-loop formulation; results stores include it in their keys so
#: that a change of the simulated equations never reuses results of the old ones.
#: 2: the controller's yaw is continuous across +-pi (unwrapped), not atan2's branch.
#: 3: the compiled backend's atan2 is tiltcas's own (:data:`tiltcas.codegen.builder.ATAN2_C`).
#: 4: that atan2 without its remainder correction (compiled flights differ in the last bits).
#: 5: the last sample (t = duration) of a compiled flight comes from the compiled step too,
#: not from the virtual machine (its last bits, and its law's time, that of the chunk's steps).
#: 6: Delta of every law solved from its cofactors (:func:`tiltcas.model.feedback.adjugate_solve`),
#: not by a symbolic QR: every flight differs in its last bits.
SIMULATOR_REVISION = 6


def closed_loop_state(x0: np.ndarray) -> np.ndarray:
    """Append the initial continuous yaw (atan2 of W_R) to plant states (..., 22)."""
    return np.concatenate([x0, np.arctan2(x0[..., 7], x0[..., 6])[..., None]], axis=-1)


def _check_rotations(x0_arr: np.ndarray, tol: float = 1e-6) -> None:
    """Each initial W_R (entries 6..14, column-major) is a rotation: R^T R = I, det R = +1."""
    R = x0_arr[:, 6:15].reshape(-1, 3, 3).transpose(0, 2, 1)
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((err > tol) | (det <= 0))
    if bad.size:
        i = int(bad[0])
        raise ParameterError(
            f"x0s[{i}] W_R",
            np.round(R[i], 6).tolist(),
            f"a rotation matrix (|R^T R - I| <= {tol:g}, det R = +1)",
        )


def batch_inputs(
    gaits: Sequence[Sequence[float]],
    gains: Gains | Sequence[Gains],
    x0s: Sequence[Sequence[float]] | None,
    offset: Sequence[float],
    record_every: int,
) -> tuple[list, list, np.ndarray, np.ndarray]:
    """The checked inputs of a batch of flights (every engine's ``run_batch`` starts here).

    Returns
    -------
    gaits : list of 4-tuples
    gains : list of Gains
        One per flight.
    x0 : ndarray (n, 22)
        Default the start of Section 5.3 for every flight.
    offset : ndarray (4,)
        The constant part of the reference.

    Raises
    ------
    ParameterError
        Naming the bad value: a gait, the count of gains, the shape, finiteness or the
        rotation matrices of the starts, ``record_every`` < 1, or a reference offset that
        is not finite or has |phi_r|, |theta_r| >= pi/2.
    """
    gaits_t = [as_gait(g, f"gaits[{i}]") for i, g in enumerate(gaits)]
    n = len(gaits_t)
    if n == 0:  # nothing to fly: nothing else is checked
        return [], [], np.zeros((0, N_PLANT)), np.zeros(4)
    gain_list = list(gains) if not isinstance(gains, Gains) else [gains] * n
    if len(gain_list) != n:
        raise ParameterError("gains", len(gain_list), f"one Gains or {n} of them")
    if x0s is None:
        x0_arr = np.tile(paper_initial_state(), (n, 1))
    else:
        x0_arr = np.asarray(x0s, dtype=float)
        if x0_arr.shape != (n, N_PLANT):
            raise ParameterError("x0s", x0_arr.shape, f"shape ({n}, {N_PLANT})")
        if not np.all(np.isfinite(x0_arr)):
            raise ParameterError("x0s", "non-finite entries", "finite initial states")
        _check_rotations(x0_arr)
    if int(record_every) < 1:
        raise ParameterError("record_every", record_every, "an integer >= 1")
    offset_v = np.asarray(as_vector(offset, 4, "reference"), dtype=float)
    if not np.all(np.isfinite(offset_v)) or np.any(np.abs(offset_v[0:2]) >= np.pi / 2):
        raise ParameterError("reference", offset_v.tolist(), "finite values with |phi_r|, |theta_r| < pi/2")
    return gaits_t, gain_list, x0_arr, offset_v


def check_batch_memory(
    flights: int, samples: int, record_every: int, width: int, memory_limit: int | None = None
) -> None:
    """Refuse, before it flies, a batch whose recorded samples would not fit in memory.

    Raises
    ------
    tiltcas.errors.BudgetError
        Naming the batch, the estimate and the limit (:func:`tiltcas.budget.batch_estimate`).
    """
    est = batch_estimate(
        f"a batch of {flights} flights of {samples} samples", flights, samples, record_every, width
    )
    check(est, max_flights=flights, memory_limit=memory_limit)


class Simulator(SpecParts):
    """Closed-loop simulator of one vehicle and one reference, built once.

    Parameters
    ----------
    spec : VehicleSpec
        The vehicle, whole: nominal parameters (what the law is designed with), the plant
        that flies, the design model of the law and the control timing (default: the
        paper's case, :class:`~tiltcas.flight.vehicles.VehicleSpec`). Its parts are read
        back as the properties ``vehicle``, ``plant``, ``design`` and ``timing``.
    reference : Reference, optional
        Reference trajectory; default the constant reference (Section 5.3: zero).
    criteria : StabilityCriteria
        Thresholds of the stability criterion.
    backend : str
        ``"sx"``: RK4 chunks run in CasADi's SX virtual machine; ``"compiled"``: the
        chunks are generated in C, compiled and cached by :mod:`tiltcas.codegen`
        (needs a C compiler; see ``docs/codegen.md``). Results agree to round-off.
    drift : str
        Drift term of the law, ``"derived"`` (default) or ``"printed"`` (Eq. (12) as
        printed, a sensitivity check; :func:`tiltcas.model.feedback.build_feedback`).
    law : ControlLaw
        The gait law: the paper's (default), ``integral`` or ``indi``
        (:mod:`tiltcas.model.laws`); a law other than the paper's flies on the pipeline of
        :class:`~tiltcas.flight.closed_loop.ExtendedLoop` with its states after the
        closed-loop state.

    Notes
    -----
    The paper's case (the default spec) uses the formulation below, unchanged; any
    other case the pipeline of :class:`tiltcas.flight.closed_loop.ExtendedLoop` with the same
    chunk, batch and backend machinery.
    """

    def __init__(
        self,
        spec: VehicleSpec = VehicleSpec(),
        reference: Reference | None = None,
        criteria: StabilityCriteria = StabilityCriteria(),
        backend: str = "sx",
        drift: str = "derived",
        law: ControlLaw = ControlLaw(),
    ) -> None:
        if backend not in ("sx", "compiled"):
            raise ParameterError("backend", backend, "'sx' or 'compiled'")
        self.spec = check_spec(spec)
        if not isinstance(criteria, StabilityCriteria):
            raise ParameterError("criteria", criteria, "a tiltcas.model.params.StabilityCriteria")
        vehicle, plant, design, timing = spec.vehicle, spec.plant, spec.design, spec.timing
        if not isinstance(law, ControlLaw):
            raise ParameterError("law", law, "a tiltcas.model.laws.ControlLaw")
        self.drift = drift
        self.control_law = law
        self.backend = backend
        self.reference = reference if reference is not None else Reference.constant()
        self.criteria = criteria
        self.model = build_model(vehicle)
        jr = plant.rotor_inertia if design == "rigid" else 0.0
        self.law = build_feedback(vehicle, drift, design, jr)
        self._loop = None
        if plant.is_paper and design == "paper" and not timing.discrete and law.name == "paper":
            self.closed_loop, self.closed_loop_ft = self._build_closed_loop()
            self.step = self._build_rk4_step()
        else:
            from tiltcas.flight.closed_loop import ExtendedLoop

            self._loop = ExtendedLoop(vehicle, self.model, self.law, plant, timing, self.reference, law)
            self.closed_loop = None
            self.closed_loop_ft = self._loop.closed_loop_ft
            self.step = self._build_rk4_step()
            self._steps: dict[int, ca.Function] = {}
        self._chunks: dict[tuple[int, int, int], ca.Function] = {}
        self._vector_chunks: dict[tuple[int, int, str], object] = {}  # loaded vectorised C (_vectorize)
        self._info = None  # a copier of the static plant and design blocks (block_copier)
        self._cvodes: dict[tuple[int, float, float, float], ca.Function] = {}
        self._maps: dict[tuple[str, int], ca.Function] = {}

    # ------------------------------------------------------------------ building
    def _build_closed_loop(self) -> tuple[ca.Function, ca.Function]:
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", N_CL)  # plant state (Eqs. (1)-(7)) and the continuous yaw
        xp, psi_c = x[0:N_PLANT], x[N_PLANT]
        alpha = ca.SX.sym("alpha", 4)
        sp_f, sp_t = self.model.F.sparsity_out(0), self.model.tau.sparsity_out(0)
        nf, nt = sp_f.nnz(), sp_t.nnz()
        alloc = ca.SX.sym("alloc", nf + nt)  # nonzeros of F(alpha), then of tau(alpha)
        gains = ca.SX.sym("gains", 12)
        offset = ca.SX.sym("offset", 4)
        Fm, Tm = ca.SX(sp_f, alloc[0:nf]), ca.SX(sp_t, alloc[nf : nf + nt])
        xc = self.model.measure(xp)
        # The controller's yaw y3 must be continuous: atan2 of W_R jumps by 2 pi at +-pi,
        # which would make U jump by 2 pi K_P3. Take the branch nearest the integrated yaw.
        psi = unwrap_near(xc[2], psi_c)
        xc = ca.vertcat(xc[0:2], psi, xc[3:])
        ref = self.reference.function(t, offset)
        # The sines and cosines of the measured Euler angles, read off W_R algebraically
        # (no sin/cos of atan2): same values as control_ft, a third fewer transcendentals.
        trig = trig_from_rotation(ca.reshape(xp[6:15], 3, 3))
        u, det, cond, _ = self.law.control_trig(xc, trig, ref, Fm, Tm, gains)
        xdot = ca.vertcat(self.model.plant_ft(xp, u, Fm, Tm), euler_yaw_rate(trig, xp[15:18]))
        names = ["t", "x", "alloc", "gains", "offset"]
        # The sample outputs carry the attitude the controller measured (phi, theta as
        # euler_zyx, psi on the integrated yaw's branch): read off here, not recomputed.
        out = ca.vertcat(u, det, cond, xc[0], xc[1], psi)
        cl_ft = ca.Function(
            "closed_loop_ft",
            [t, x, alloc, gains, offset],
            [xdot, out],
            names,
            ["xdot", "out"],
        )
        alloc_a = ca.vertcat(self.model.F(alpha).nz[:], self.model.tau(alpha).nz[:])
        cl = ca.Function(
            "closed_loop",
            [t, x, alpha, gains, offset],
            cl_ft(t, x, alloc_a, gains, offset),
            ["t", "x", "alpha", "gains", "offset"],
            ["xdot", "out"],
        )
        return cl, cl_ft

    def with_plant_errors(self, errors) -> Simulator:
        """The same simulator on a plant that differs only in its parameter errors, sharing every Function.

        The errors enter a flight as run-time numbers (the plant vector of ``alloc``,
        :func:`tiltcas.flight.plant.plant_parameters`), never the closed loop's expressions,
        so the plant variants of a robust sweep fly on one built (and compiled) loop. Only a
        simulator whose plant already has errors (the extended pipeline) can be shared so.

        Parameters
        ----------
        errors : ParameterErrors
            Active errors (an empty set would be the paper's plant, another formulation).

        Returns
        -------
        Simulator
            A shallow copy: same Functions and caches, the spec's plant errors replaced.
        """
        import copy
        from dataclasses import replace

        if self._loop is None or not self.plant.errors.active or not errors.active:
            raise ParameterError("errors", errors, "active errors, on a simulator of a plant with errors")
        new = copy.copy(self)
        plant = replace(self.plant, errors=errors)
        new.spec = check_spec(replace(self.spec, plant=plant))
        new._loop = copy.copy(self._loop)
        new._loop.plant = plant
        new._info = None
        return new

    @property
    def extended_loop(self):
        """The :class:`~tiltcas.flight.closed_loop.ExtendedLoop` that flies (None: the paper's case)."""
        return self._loop

    def allocation(self, gait: Sequence[float]) -> np.ndarray:
        """The structural nonzeros of F(alpha) and tau(alpha) of a gait (Eqs. (3), (5)), 16 values."""
        return self._allocations([gait])[:, 0]

    def _build_rk4_step(self) -> ca.Function:
        z = ca.SX.sym("z", 1 + self.closed_loop_ft.size1_in(1))  # [t; x; psi_c; law states]
        alloc = ca.SX.sym("alloc", self.closed_loop_ft.size1_in(2))
        gains = ca.SX.sym("gains", 12)
        offset = ca.SX.sym("offset", 4)
        h = ca.SX.sym("dt")
        t, x = z[0], z[1:]

        def f(tt: ca.SX, xx: ca.SX) -> tuple[ca.SX, ca.SX]:
            xdot, out = self.closed_loop_ft(tt, xx, alloc, gains, offset)
            return xdot, out

        k1, out = f(t, x)
        k2, _ = f(t + h / 2, x + h / 2 * k1)
        k3, _ = f(t + h / 2, x + h / 2 * k2)
        k4, _ = f(t + h, x + h * k3)
        x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        # The sample at the start of the step: its state and the outputs there, one column,
        # so that a chunk's samples come out as one (N_SAMPLE x n) block per flight.
        return ca.Function(
            "rk4_step",
            [z, alloc, gains, offset, h],
            [ca.vertcat(t + h, x_next), ca.vertcat(x[0:N_CL], out)],
            ["z", "alloc", "gains", "offset", "dt"],
            ["z_next", "sample"],
        )

    def chunk_function(
        self, n_steps: int, batch: int, threads: int = 1, step: ca.Function | None = None
    ) -> ca.Function:
        """``n_steps`` RK4 steps for ``batch`` flights at once (``mapaccum`` + ``map``).

        Parameters
        ----------
        n_steps : int
            Steps per call.
        batch : int
            Number of flights (columns).
        threads : int
            Threads of the ``map`` (1: serial).
        step : casadi.Function, optional
            The step to repeat (default :attr:`step`; a sampled controller passes its
            control-period step).

        Returns
        -------
        casadi.Function
            ``(z0[24 x B], alloc[16 x B], gains[12 x B], offset[4 x B], dt)`` to
            ``(z_end[24 x B], S[n x 32 B])``: per flight, [t; plant state; yaw] after the
            last step, and the n samples at the start of each step, one row each:
            closed-loop state (23), U (4), det, cond, (phi, theta, psi). Flight-major and
            then component-major, so ``S.T.reshape(B, 32, n)`` is a view.
        """
        step = self.step if step is None else step
        key = (n_steps, batch, threads) if step is self.step else (n_steps, batch, threads, step.name())
        if key not in self._chunks and self.backend == "compiled":
            from tiltcas.codegen import compiled_chunk  # same layout, NumPy in and out

            vec = self._vectorize(step, batch)
            # The vectorised chunk takes the batch at each call: one per length serves all sizes.
            fn = self._vector_chunks.get((n_steps, threads, step.name())) if vec else None
            if fn is None:
                fn = compiled_chunk(step, n_steps, batch, threads, vectorize=vec)
            if hasattr(fn, "judged"):
                self._vector_chunks[(n_steps, threads, step.name())] = fn
            self._chunks[key] = fn
        if key not in self._chunks:
            fn = rk4_chunk(step, n_steps)
            if batch > 1:
                mode = "thread" if threads > 1 else "serial"
                fn = fn.map(batch, mode, threads) if mode == "thread" else fn.map(batch)
            self._chunks[key] = fn
        return self._chunks[key]

    def _vectorize(self, step: ca.Function, batch: int) -> bool:
        """Whether a compiled chunk of ``batch`` flights takes the vectorised C.

        As :func:`tiltcas.codegen.backend.compiled_chunk` decides by its policy
        (``$TILTCAS_VECTORIZE``: ``on``, ``off``, or ``auto``: a batch of at least
        :data:`~tiltcas.codegen.backend.VECTOR_MIN_BATCH`, because the vectorised library
        costs a compilation), except that under ``auto``, once this simulator has loaded that
        library for the step (a sweep's batches of 64), the survivors of a batch whose other
        flights ended (down to :data:`VECTOR_SMALL_BATCH`) take it too: the same bits, the
        monitor in C, and less CPU per flight (``docs/benchmarks.md``).
        """
        from tiltcas.codegen.backend import VECTOR_MIN_BATCH, vectorize_policy

        policy = vectorize_policy()
        if policy != "auto":
            return policy == "on"
        loaded = self._loaded_vector_chunk(step) is not None
        return batch >= VECTOR_MIN_BATCH or (batch >= VECTOR_SMALL_BATCH and loaded)

    def _loaded_vector_chunk(self, step: ca.Function):
        """A vectorised chunk this simulator has loaded for ``step`` (any length), or None."""
        return next((fn for k, fn in self._vector_chunks.items() if k[2] == step.name()), None)

    def _cvodes_function(self, n_steps: int, dt: float, config: SimulationConfig) -> ca.Function:
        key = (n_steps, dt, config.rtol, config.atol)
        if key not in self._cvodes:
            t = ca.SX.sym("t")
            x = ca.SX.sym("x", self.closed_loop_ft.size1_in(1))
            if self._loop is None:
                p = ca.SX.sym("p", 4 + 12 + 4 + 1)  # alpha, gains, offset, t0
                xdot, _ = self.closed_loop(p[20] + t, x, p[0:4], p[4:16], p[16:20])
            else:  # the per-flight vector in place of alpha
                na = self._loop.n_alloc
                p = ca.SX.sym("p", na + 12 + 4 + 1)
                xdot, _ = self.closed_loop_ft(
                    p[na + 16] + t, x, p[0:na], p[na : na + 12], p[na + 12 : na + 16]
                )
            grid = [dt * (k + 1) for k in range(n_steps)]
            # max_num_steps bounds CVODES's internal steps per output interval (dt,
            # 0.01 s by default): 20000 means a step below dt / 20000 (5e-7 s), which only
            # a flight already past its failure needs. A larger bound changes nothing before
            # the failure and costs up to ten times more CPU in each failing attempt of the
            # localisation below (Gait 2: 47 s with 200000, 4 s with 20000, same t_fail).
            opts = {
                "abstol": config.atol,
                "reltol": config.rtol,
                "max_num_steps": CVODES_MAX_STEPS,
                "print_stats": False,
                "disable_internal_warnings": True,
            }
            self._cvodes[key] = ca.integrator(
                "cvodes_chunk", "cvodes", {"t": t, "x": x, "p": p, "ode": xdot}, 0.0, grid, opts
            )
        return self._cvodes[key]

    # ------------------------------------------------------------------ running
    def run(
        self,
        gait: Sequence[float],
        gains: Gains = Gains(),
        x0: Sequence[float] | None = None,
        config: SimulationConfig = SimulationConfig(),
        offset: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
        record_every: int = 1,
    ) -> FlightResult:
        """Simulate one flight.

        Parameters
        ----------
        gait : sequence of 4 float
            Tilt angles, rad.
        gains : Gains
            Controller gains.
        x0 : sequence of 22 float, optional
            Initial plant state; default :func:`paper_initial_state`.
        config : SimulationConfig
            Duration, step and integrator.
        offset : sequence of 4 float
            Constant part of the reference (phi_r, theta_r, psi_r, Z_r).
        record_every : int
            Keep every k-th sample in the result (the verdict uses all).

        Returns
        -------
        FlightResult
        """
        return self.run_batch(
            [gait], gains, None if x0 is None else [x0], config, offset, record_every=record_every
        )[0]

    def run_batch(
        self,
        gaits: Sequence[Sequence[float]],
        gains: Gains | Sequence[Gains] = Gains(),
        x0s: Sequence[Sequence[float]] | None = None,
        config: SimulationConfig = SimulationConfig(),
        offset: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
        threads: int | None = None,
        record_every: int = 1,
        memory_limit: int | None = None,
    ) -> list[FlightResult]:
        """Simulate many flights at once (same duration and step).

        Parameters
        ----------
        gaits : sequence of gaits
            One gait (4 tilt angles, rad) per flight.
        gains : Gains or sequence of Gains
            One gain set for all, or one per flight.
        x0s : sequence of initial states, optional
            One 22-entry plant state per flight; default the paper's start for all.
        config : SimulationConfig
            Duration, step and integrator.
        offset : sequence of 4 float
            Constant part of the reference.
        threads : int, optional
            Threads for the RK4 ``map`` (default: all cores); results do not depend on it.
        record_every : int
            Keep every k-th sample in the results.

        memory_limit : int, optional
            Largest memory of the batch's recorded samples, bytes (default
            :func:`tiltcas.budget.default_memory_limit`); a larger batch is refused before it
            flies (fly it in parts, or keep fewer samples with ``record_every``).

        Returns
        -------
        list of FlightResult
        """
        flown = self._fly(gaits, gains, x0s, config, offset, threads, record_every, memory_limit, True)
        return [self._result(g, k, config, s, m) for g, k, s, m in flown]

    def verdicts(
        self,
        gaits: Sequence[Sequence[float]],
        gains: Gains | Sequence[Gains] = Gains(),
        x0s: Sequence[Sequence[float]] | None = None,
        config: SimulationConfig = SimulationConfig(),
        offset: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
        threads: int | None = None,
    ) -> list[FlightSummary]:
        """Fly a batch as :meth:`run_batch` does and keep only each flight's verdict and summaries.

        The same flights (the same verdicts, summaries and bound times as the results of
        :meth:`run_batch`), without their series: no sample is kept but the few the recorder
        needs, and no :class:`FlightResult` is built (about a fifth of a sweep's Python per
        flight: 0.223 -> 0.205 ms of CPU a flight here). The parameters are those of
        :meth:`run_batch`.

        Returns
        -------
        list of FlightSummary
        """
        every = config.n_steps + 1  # the first and each flight's last sample (a sampled grid has fewer)
        flown = self._fly(gaits, gains, x0s, config, offset, threads, every, None, False)
        return [
            FlightSummary(g, m.verdict(), m.max_abs_attitude, m.min_abs_varpi, m.sign_change, m.bound_time)
            for g, _, _, m in flown
        ]

    def _fly(self, gaits, gains, x0s, config, offset, threads, record_every, memory_limit, series):
        """The checked inputs flown: (gait, gains, series or None, monitor) per flight."""
        gaits_t, gain_list, x0_arr, offset_v = batch_inputs(gaits, gains, x0s, offset, record_every)
        if not gaits_t:
            return []
        if self.timing.discrete and config.integrator != "rk4":
            raise ParameterError("integrator", config.integrator, "'rk4' with a sampled controller")
        n_steps = config.n_steps
        if self._loop is not None:
            n_steps = self._loop.grid(config)[1]  # a sampled controller must fit the flight
            if self.timing.discrete:
                self._loop.substeps(config)
        check_batch_memory(len(gaits_t), n_steps + 1, int(record_every), N_SAMPLE, memory_limit)
        if config.integrator == "rk4":
            flown = self._run_rk4(
                gaits_t, gain_list, x0_arr, config, offset_v, threads, int(record_every), series
            )
        else:
            flown = [
                self._run_cvodes(g, k, x0, config, offset_v, int(record_every))
                for g, k, x0 in zip(gaits_t, gain_list, x0_arr, strict=True)
            ]
        return [(g, k, s, m) for g, k, (s, m) in zip(gaits_t, gain_list, flown, strict=True)]

    # ------------------------------------------------------------------ internals
    def _run_rk4(self, gaits, gain_list, x0_arr, config, offset, threads, record_every, series=True):
        n, dt, n_total = len(gaits), config.dt, config.n_steps
        step = self.step
        loop = self._loop
        if loop is not None:
            dt, n_total = loop.grid(config)
            if self.timing.discrete:
                step = self._period_step(loop.substeps(config))
        n_chunk = max(1, min(int(round(config.chunk / dt)), n_total))
        threads = threads or os.cpu_count() or 1
        z = np.vstack([np.zeros((1, n)), closed_loop_state(x0_arr).T])
        alloc = self._allocations(gaits)
        if loop is not None:
            alloc = loop.flight_parameters(alloc, gaits)
            z = np.vstack([z, self._law_start(z[1:], alloc)])
            if self.timing.discrete:
                z = np.vstack([z, loop.extra_state(gaits)])
        bounds = _BoundClock(self.plant.limits, n, dt) if self.plant.limits.active else None
        gmat = np.array([k.as_vector() for k in gain_list]).T
        offs = np.tile(offset.reshape(4, 1), (1, n))
        mon = BatchMonitor(self.criteria, n_total * dt, n)
        rec = SeriesRecorder(n, n_total + 1, record_every)
        done_steps, n_next = 0, n_chunk
        while done_steps < n_total:
            alive = np.flatnonzero(~mon.done)
            if alive.size == 0:
                break
            m = min(n_next, n_total - done_steps)
            b = alive.size
            fn = self.chunk_function(m, b, min(threads, b), step)
            t = (done_steps + np.arange(m)) * dt  # k dt: the same bits whatever the chunk length
            args = (z[:, alive], alloc[:, alive], gmat[:, alive], offs[:, alive], dt)
            judged = getattr(fn, "judged", None) if C_MONITOR else None
            if judged is not None:  # the vectorised C judges each sample as it makes it
                ref = self.reference.evaluate(t, offset)[:, 0:4]
                out = rec.in_place(done_steps, alive, m)  # straight into the recorder, if it can
                # A decimated series needs only its grid samples, each chunk's last and the
                # events (the motor-limit clocks read every sample).
                every = record_every if bounds is None else 1
                z_end, samples, k_event, cause, state = judged(
                    *args, t=t, reference=ref, **mon.c_arguments(alive), out=out, k0=done_steps, every=every
                )
                if out is None:
                    samples = np.asarray(samples).T.reshape(b, N_SAMPLE, m)  # a view, as below
                ref_keep = ref, mon.absorb(t, alive, k_event, cause, state, samples, ref)
                n_next = _next_chunk(n_chunk, m, b)
                written = out is not None
            else:
                z_end, samples = fn(*args)
                # Flight-major, then component-major: a (b, 32, m) view for the compiled backend
                # (Fortran-ordered output), one copy for the DM of the SX backend.
                samples = np.ascontiguousarray(np.asarray(samples).T).reshape(b, N_SAMPLE, m)
                ref_keep = self._feed_batch(mon, alive, t, samples, offset)
                written = False
            rec.add(done_steps, alive, t, samples, *ref_keep, written=written)
            if bounds is not None:
                bounds.add(alive, samples, ref_keep[1])
            z[:, alive] = np.asarray(z_end)
            done_steps += m
            tick(done_steps * dt, n_total * dt)  # a flight bar, if the command opened one
        alive = np.flatnonzero(~mon.done)
        if alive.size:  # the sample at t = duration
            t_end = np.array([float(n_total * dt)])
            args = (z[:, alive], alloc[:, alive], gmat[:, alive], offs[:, alive], dt)
            if self.backend == "compiled":
                # The sample a chunk would write at the next step: one step of the same chunk
                # (its state after that step is not kept), so every sample of a compiled
                # flight, the last included, comes from the compiled step and its atan2.
                samples = self._next_samples(step, args)
            elif loop is not None and self.timing.discrete:
                outs = self._mapped(step, alive.size)(*args)[1]
                samples = np.asarray(outs).T[:, :, None].copy()
            else:
                n_x = self.closed_loop_ft.size1_in(1)
                final = self._mapped(self.closed_loop_ft, alive.size)
                outs = final(t_end[0], z[1 : 1 + n_x, alive], *args[1:4])[1]
                samples = np.concatenate([z[1 : 1 + N_CL, alive].T, np.asarray(outs).T], axis=1)[:, :, None]
            rec.add(n_total, alive, t_end, samples, *self._feed_batch(mon, alive, t_end, samples, offset))
        kept = rec.all_series() if series else [None] * n
        return list(zip(kept, SingleMonitor.each(mon, bounds), strict=True))

    def _next_samples(self, step: ca.Function, args: tuple) -> np.ndarray:
        """The samples (b, 32, 1) that the compiled chunk would write at its next step.

        One step of a one-step chunk: the vectorised library if this simulator has loaded
        it for ``step`` (whatever the batch size: the same bits as CasADi's scalar C, and
        no second library to build), else the chunk :meth:`chunk_function` chooses.
        """
        b = args[0].shape[1]
        loaded = self._loaded_vector_chunk(step)
        if loaded is not None:
            key = (1, 1, step.name())
            if key not in self._vector_chunks:
                self._vector_chunks[key] = loaded.with_steps(1, 1)
            fn = self._vector_chunks[key]
        else:
            fn = self.chunk_function(1, b, 1, step)
        return np.asarray(fn(*args)[1]).T.reshape(b, N_SAMPLE, 1).copy()

    def _law_start(self, x_cl: np.ndarray, alloc: np.ndarray) -> np.ndarray:
        """The law's initial states (n_law x n) for closed-loop states (23 x n)."""
        n_law, n = self._loop.n_law, x_cl.shape[1]
        if n_law == 0:
            return np.zeros((0, n))
        key = ("law_init", n)
        if key not in self._maps:
            self._maps[key] = self._loop.law_initial_state().map(n)
        return np.asarray(self._maps[key](x_cl, alloc)).reshape(n_law, n)

    def _period_step(self, substeps: int) -> ca.Function:
        """The sampled controller's control-period step with ``substeps`` RK4 steps (cached)."""
        if substeps not in self._steps:
            self._steps[substeps] = self._loop.discrete_step(substeps)
        return self._steps[substeps]

    def _allocations(self, gaits: Sequence[Sequence[float]]) -> np.ndarray:
        """:meth:`allocation` of many gaits, one column each (16 x n), in one mapped call."""
        key = ("allocation", len(gaits))
        if key not in self._maps:
            alpha = ca.SX.sym("alpha", 4)
            nz = ca.vertcat(self.model.F(alpha).nz[:], self.model.tau(alpha).nz[:])
            self._maps[key] = ca.Function("allocation", [alpha], [nz]).map(len(gaits))
        return np.asarray(self._maps[key](np.asarray(gaits, dtype=float).T))

    def _feed_batch(
        self, mon: BatchMonitor, flights: np.ndarray, t: np.ndarray, samples: np.ndarray, offset: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Judge the samples (b, 32, n) of a chunk: closed-loop state, U, det, cond, attitude.

        Returns the reference y_r at ``t`` (n, 4; shared by all flights) and, per flight,
        how many samples to keep (up to its first event).
        """
        ref = self.reference.evaluate(t, offset)[:, 0:4]
        return ref, mon.update_samples(t, flights, samples, ref)

    def _run_cvodes(self, gait, gains: Gains, x0, config, offset, record_every):
        dt, n_total = config.dt, config.n_steps
        n_chunk = max(1, min(int(round(config.chunk / dt)), n_total))
        mon = BatchMonitor(self.criteria, n_total * dt, 1)
        rec = SeriesRecorder(1, n_total + 1, record_every)
        one = np.array([0])
        gv = gains.as_vector()
        x = closed_loop_state(np.asarray(x0, dtype=float))
        cl, par = self.closed_loop, np.asarray(gait, dtype=float)
        if self._loop is not None:
            cl, par = (
                self.closed_loop_ft,
                self._loop.flight_parameters(self._allocations([gait]), [gait])[:, 0],
            )
            x = np.concatenate([x, self._law_start(x[:, None], par[:, None])[:, 0]])
        bounds = _BoundClock(self.plant.limits, 1, dt) if self.plant.limits.active else None
        _, out0 = cl(0.0, x, par, gv, offset)
        t0 = np.array([0.0])
        first = np.concatenate([x[0:N_CL], np.asarray(out0).ravel()])[None, :, None]
        rec.add(0, one, t0, first, *self._feed_batch(mon, one, t0, first, offset))
        done_steps = 0
        while done_steps < n_total and not mon.done[0]:
            m = min(n_chunk, n_total - done_steps)
            integ = self._cvodes_function(m, dt, config)
            t_start = done_steps * dt
            try:
                xs = np.asarray(integ(x0=x, p=np.concatenate([par, gv, offset, [t_start]]))["xf"])
            except RuntimeError as exc:
                if m > 1:  # localise the failure: retry this stretch in shorter chunks
                    n_chunk = max(1, m // 8)
                    continue
                msg = str(exc).strip().splitlines()[-1][-200:]
                mon.fail(0, "integrator_failure", t_start, f"CVODES gave up after t = {t_start:g} s: {msg}")
                break
            t = t_start + dt * np.arange(1, m + 1)
            outs = np.asarray(self._mapped(cl, m)(t[None, :], xs, par, gv, offset)[1])
            samples = np.concatenate([xs[0:N_CL], outs])[None]
            ref_keep = self._feed_batch(mon, one, t, samples, offset)
            rec.add(done_steps + 1, one, t, samples, *ref_keep)
            if bounds is not None:
                bounds.add(one, samples, ref_keep[1])
            x = xs[:, -1]
            done_steps += m
        return rec.series(0), SingleMonitor(mon, 0, bounds)

    def _mapped(self, fn: ca.Function, n: int) -> ca.Function:
        """``fn.map(n)``, built once per (function, n)."""
        key = (fn.name(), n)
        if key not in self._maps:
            self._maps[key] = fn.map(n)
        return self._maps[key]

    def _vehicle_info(self, bound_time: dict | None) -> dict:
        """The ``plant`` and ``design`` blocks of a result: what flew, and the time at each bound.

        The blocks are the same for every flight of this simulator but ``bound_time``: they
        are built once (``dataclasses.asdict`` per flight was a tenth of a sweep's CPU) and
        each result gets its own copy of the dictionaries.
        """
        if self._info is None:
            from dataclasses import asdict

            from tiltcas.flight.vehicles import com_offset, perturbed_vehicle

            plant = self.plant.to_dict()
            plant["effective"] = {
                **asdict(perturbed_vehicle(self.vehicle, self.plant.errors)),
                "com_offset": list(com_offset(self.vehicle, self.plant.errors)),
            }
            design = {
                "nominal": asdict(self.vehicle),
                "model": self.design,
                "rotor_inertia": self.plant.rotor_inertia if self.design == "rigid" else 0.0,
                "drift": self.drift,
                "timing": self.timing.to_dict(),
                "law": self.control_law.to_dict(),
            }
            self._info = block_copier((plant, design))
        plant, design = self._info()
        plant["bound_time"] = bound_time
        return {"plant": plant, "design": design}

    def _result(self, gait, gains, config, s: dict, mon: SingleMonitor) -> FlightResult:
        return FlightResult(
            gait=gait,
            t=s["t"],
            x=s["x"],
            attitude=s["attitude"],
            z=s["z"],
            varpi=s["varpi"],
            u=s["u"],
            det_delta=s["det"],
            cond_delta=s["cond"],
            reference=s["reference"],
            verdict=mon.verdict(),
            max_abs_attitude=mon.max_abs_attitude,
            min_abs_varpi=mon.min_abs_varpi,
            sign_change=mon.sign_change,
            vehicle_info=self._vehicle_info(mon.bound_time),
            gains=gains,
            config=config,
            criteria=self.criteria,
            reference_name=self.reference.name,
            law=self.control_law,
        )


def _next_chunk(n_chunk: int, m: int, b: int) -> int:
    """Steps of the next chunk judged in C, after one of ``m`` steps for ``b`` flights.

    The chunk length (``SimulationConfig.chunk``) is when the batch returns to Python (to
    drop the flights that ended, tick a progress bar, see an interrupt). A chunk judged in
    C needs no return to pack the survivors into full blocks of lanes: a lane whose flight
    ended takes the next flight of the chunk (:mod:`tiltcas.codegen.vectorize`). So the
    next chunk doubles (its sample block kept within :data:`JUDGED_CHUNK_BYTES`), which
    saves the fixed cost of a call. Chunks give the same bits whatever their lengths (each
    sample's time is k dt).
    """
    return max(n_chunk, min(2 * m, JUDGED_CHUNK_BYTES // (8 * N_SAMPLE * max(b, 1))))


class _BoundClock:
    """Seconds each motor bound was active, per flight (on every sample up to the event)."""

    def __init__(self, limits, n: int, dt: float) -> None:
        from tiltcas.flight.actuators import BOUNDS

        self.limits, self.dt, self.names = limits, dt, BOUNDS
        self.counts = np.zeros((n, len(BOUNDS), 4), dtype=np.int64)

    def add(self, flights: np.ndarray, samples: np.ndarray, keep: np.ndarray) -> None:
        from tiltcas.flight.actuators import bound_activity
        from tiltcas.flight.samples import U

        varpi = samples[:, VARPI, :].transpose(0, 2, 1)  # (b, n, 4)
        u = samples[:, U, :].transpose(0, 2, 1)
        active = bound_activity(varpi, u, self.limits)  # (b, n, 3, 4)
        kept = np.arange(samples.shape[2])[None, :] < np.asarray(keep)[:, None]
        self.counts[flights] += (active & kept[:, :, None, None]).sum(axis=1)

    def seconds(self, i: int) -> dict[str, list[float]]:
        return {b: [float(c * self.dt) for c in self.counts[i, k]] for k, b in enumerate(self.names)}


class SingleMonitor:
    """One flight's view of a :class:`BatchMonitor`, with the interface of :class:`Monitor`."""

    def __init__(self, mon: BatchMonitor, i: int, bounds: _BoundClock | None = None) -> None:
        self.max_abs_attitude = mon.max_abs_attitude[i].copy()
        self.min_abs_varpi = mon.min_abs_varpi[i].copy()
        self.sign_change = bool(mon.sign_change[i])
        self._verdict = mon.verdict(i)
        self.bound_time = None if bounds is None else bounds.seconds(i)

    @classmethod
    def each(cls, mon: BatchMonitor, bounds: _BoundClock | None = None) -> list[SingleMonitor]:
        """``SingleMonitor(mon, i, bounds)`` of every flight, the summaries copied once for all."""
        att, varpi = mon.max_abs_attitude.copy(), mon.min_abs_varpi.copy()
        sign = mon.sign_change.tolist()
        out = []
        for i in range(len(sign)):
            m = cls.__new__(cls)
            m.max_abs_attitude, m.min_abs_varpi, m.sign_change = att[i], varpi[i], bool(sign[i])
            m._verdict = mon.verdict(i)
            m.bound_time = None if bounds is None else bounds.seconds(i)
            out.append(m)
        return out

    def verdict(self) -> Verdict:
        return self._verdict


_DEFAULT: dict[tuple[Vehicle, StabilityCriteria], Simulator] = {}


def simulate(
    gait: Sequence[float],
    gains: Gains = Gains(),
    x0: Sequence[float] | None = None,
    config: SimulationConfig = SimulationConfig(),
    vehicle: Vehicle = Vehicle(),
    criteria: StabilityCriteria = StabilityCriteria(),
) -> FlightResult:
    """Simulate one flight with the constant zero reference of Section 5.3.

    Convenience wrapper around a cached :class:`Simulator`.

    Parameters
    ----------
    gait : sequence of 4 float
        Tilt angles, rad.
    gains : Gains
        Controller gains.
    x0 : sequence of 22 float, optional
        Initial plant state (default: Section 5.3).
    config : SimulationConfig
        Duration, step, integrator.
    vehicle : Vehicle
        Physical parameters.
    criteria : StabilityCriteria
        Thresholds of the verdict.

    Returns
    -------
    FlightResult
    """
    key = (vehicle, criteria)
    if key not in _DEFAULT:
        _DEFAULT[key] = Simulator(VehicleSpec(vehicle), None, criteria)
    return _DEFAULT[key].run(gait, gains, x0, config)


def simulate_controller_model(
    gait: Sequence[float],
    gains: Gains = Gains(),
    x0: Sequence[float] | None = None,
    duration: float = 20.0,
    dt: float = 0.01,
    vehicle: Vehicle = Vehicle(),
    tol: float = 1e-12,
    design: str = "paper",
    rotor_inertia: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Fly the FL law on its own design model (Eq. (8) in place of Eq. (7)).

    On this model the decoupling is exact, so each output error follows the designed
    linear error dynamics; comparing with the plant isolates what the Euler-rate
    approximation of Eq. (8) does. Integrated with CVODES at tolerance ``tol``.

    Parameters
    ----------
    gait : sequence of 4 float
        Tilt angles, rad.
    gains : Gains
    x0 : sequence of 16 float, optional
        Controller-model state (default: the start of Section 5.3).
    duration, dt : float
        Flight time and output sample time, s.
    vehicle : Vehicle
    tol : float
        CVODES relative and absolute tolerance.
    design : str
        Design model (and model flown): ``"paper"`` (Eqs. (1)-(6), (8)) or ``"rigid"``
        (with omega x I_B omega and, for ``rotor_inertia`` > 0, the rotors' gyroscopic
        torque; :func:`tiltcas.model.dynamics.controller_rates`).
    rotor_inertia : float
        J_r of each rotor, kg m^2 (rigid design only).

    Returns
    -------
    t : ndarray (N,)
    x : ndarray (N, 16)
        Controller-model states (phi, theta, psi, X, Y, Z, vX, vY, vZ, p, q, r, varpi1..4).
    """
    gait = as_gait(gait)
    if x0 is None:
        x0 = np.zeros(16)
        x0[12:16] = paper_initial_state()[18:22]
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (16,) or not np.all(np.isfinite(x0)):
        raise ParameterError("x0", x0.shape, "16 finite controller-model states")
    model = build_model(vehicle)
    law = (
        build_feedback(vehicle)
        if design == "paper"
        else build_feedback(vehicle, "derived", design, rotor_inertia)
    )
    x = ca.SX.sym("x", 16)
    u = law.control(x, ca.DM.zeros(16), gait, gains.as_vector())[0]
    if design == "paper":
        ode = model.controller_model(x, u, gait)
    else:
        from tiltcas.model.dynamics import controller_rates, rotation_zyx

        Fa, Ta = model.F(ca.DM(gait)), model.tau(ca.DM(gait))
        R = rotation_zyx(x[0], x[1], x[2])
        ode = controller_rates(x, R, u, ca.SX(Fa), ca.SX(Ta), vehicle, design, rotor_inertia)
    n = int(round(duration / dt))
    grid = [dt * (k + 1) for k in range(n)]
    integ = ca.integrator(
        "controller_model_cl",
        "cvodes",
        {"x": x, "ode": ode},
        0.0,
        grid,
        {"abstol": tol, "reltol": tol, "max_num_steps": 200000},
    )
    xs = np.asarray(integ(x0=x0)["xf"]).T
    return np.concatenate([[0.0], np.asarray(grid)]), np.vstack([x0, xs])
