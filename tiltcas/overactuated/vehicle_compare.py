"""The comparison of Section 6.3 on a real vehicle: what each plant option means per controller.

A :class:`~tiltcas.flight.vehicles.VehicleSpec` given to :class:`~.compare.Comparison` acts on
the controllers as follows (docs/vehicle.md):

* **plant** (rigid body, rotor inertia, motor limits, parameter error): flies every
  controller. The gait FL flies :func:`tiltcas.flight.plant.build_plant` through
  :class:`tiltcas.flight.simulator.Simulator`; the eight-input controllers fly
  :func:`~.plant.build_oa_plant`, the same physics in the eight-input variables.
* **design** (``--design``): the design model of every controller. ``rigid`` derives the
  gait FL (:func:`tiltcas.model.dynamics.controller_rates`), the eight-input FL laws and the QP
  allocation's (Delta, b) (:func:`~.fl.build_oa_feedback` on
  :func:`~.model.build_oa_model`) on Euler's equation with the rotors' gyroscopic torque
  omega x h (J_r > 0); the FL laws leave out the rate h' (it would lower the relative
  degree). The NMPC predicts with :func:`~.nmpc.prediction_plant`, which has h' too.
  :func:`rotor_terms_of` names, per run, the rotor terms its design model has.
* **timing**: the gait FL and the eight-input FL laws (``oafl*`` but ``oafl_qp``) are
  sampled at the control rate with zero-order hold, delay and noise; ``oafl_qp`` samples
  at the control rate (instead of its 1 ms) with the same delay and noise; the NMPC
  samples at its own ``--sample-time``, so a control rate must equal 1 / that sample time.

:func:`check_plan` refuses, before anything is built, what cannot fly (the errors of
``tiltcas simulate``); :func:`vehicle_blocks_of` gives each run the ``plant`` and
``design`` blocks of ``tiltcas simulate --json``, with the time each motor bound was active.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.flight.vehicles import VehicleSpec
from tiltcas.model.params import Gains, SimulationConfig
from tiltcas.overactuated.config import AUTHORS_DT, NMPCConfig
from tiltcas.overactuated.controllers import controller as controller_entry

__all__ = [
    "check_plan",
    "design_of",
    "rotor_terms_of",
    "vehicle_blocks_of",
    "gait_jacobians",
]


def check_plan(
    spec: VehicleSpec,
    controllers: Sequence[str],
    integrators: Sequence[str],
    duration: float,
    nmpc_config: NMPCConfig,
    gait_dt: float,
) -> None:
    """Refuse a comparison on ``spec`` that cannot fly, before any work.

    Raises
    ------
    ParameterError
        A sampled controller with an integrator other than ``rk4``; a control rate that
        does not fit the flight (:meth:`ControlTiming.check_flight`: a rate <= 0 or slower
        than one sample per flight, a delay as long as the flight); a control period that
        is not a whole number of the eight-input plant step or of periods per flight;
        a control rate other than 1 / the NMPC sample time for an NMPC controller.
    """
    tm = spec.timing
    if not tm.discrete:
        return
    for i in integrators:
        if i != "rk4":
            raise ParameterError("integrator", i, "'rk4' with a sampled controller")
    rate = float(tm.rate)  # type: ignore[arg-type]
    entries = [controller_entry(c, "compare") for c in controllers]
    if any(e.family == "gait" for e in entries):
        from tiltcas.flight.timing import control_grid

        control_grid(tm, SimulationConfig(duration=duration, dt=gait_dt))
    tm.check_flight(duration)
    if any(e.eight_input for e in entries):
        m = round(1.0 / rate / AUTHORS_DT)
        if m < 1 or abs(m * AUTHORS_DT * rate - 1.0) > 1e-9:
            raise ParameterError(
                "control_rate", rate, f"a period that is a whole number of plant steps {AUTHORS_DT:g} s"
            )
    if any(e.family == "nmpc" for e in entries):
        ts = nmpc_config.sample_time
        if abs(rate * ts - 1.0) > 1e-9:
            raise ParameterError(
                "control_rate",
                rate,
                f"1 / the NMPC sample time ({1 / ts:g} Hz): the NMPC samples at --sample-time",
            )


def design_of(spec: VehicleSpec, controller: str) -> str:
    """The design model of a controller: the spec's, for every controller of the comparison."""
    controller_entry(controller)  # a controller of the registry, or a ParameterError
    return spec.design


def rotor_terms_of(spec: VehicleSpec, controller: str) -> list[str]:
    """The rotor torques in a controller's design model (the ``design.rotor_terms`` of a run).

    Returns
    -------
    list of str
        :meth:`tiltcas.overactuated.controllers.Controller.rotor_terms` of the controller.
    """
    return controller_entry(controller).rotor_terms(spec)


def vehicle_blocks_of(spec: VehicleSpec, run, gait_dt: float) -> dict:
    """The ``plant`` and ``design`` blocks of one run (the layout of ``tiltcas simulate --json``).

    Parameters
    ----------
    spec : VehicleSpec
    run : Run
        A run of :meth:`~.compare.Comparison.run`.
    gait_dt : float
        Sample spacing of the continuous gait-FL runs, s.

    Returns
    -------
    dict
        ``{"plant": ..., "design": ...}``; ``plant.bound_time`` holds the seconds each
        motor bound was active per rotor (None without limits), ``design.sample_time``
        the controller's sample time (0: evaluated in the ODE), ``design.model`` and
        ``design.rotor_inertia`` the design model the controller was derived on and
        ``design.rotor_terms`` its rotor torques (:func:`rotor_terms_of`).
    """
    from tiltcas.flight.timing import vehicle_blocks
    from tiltcas.overactuated.plant import oa_bound_seconds

    f = run.flight
    gait = controller_entry(run.controller).family == "gait"
    if gait:
        dt = gait_dt if not spec.timing.discrete else 1.0 / float(spec.timing.rate)  # type: ignore[arg-type]
    else:
        dt = AUTHORS_DT
    bound_time = oa_bound_seconds(spec.plant, f.varpi, f.varpi_dot, dt)
    design = design_of(spec, run.controller)
    blocks = vehicle_blocks(spec.vehicle, spec.plant, design, spec.timing, bound_time)
    if gait:
        ts = 0.0 if not spec.timing.discrete else dt
    else:
        ts = float(f.sample_time)
    blocks["design"]["sample_time"] = ts
    blocks["design"]["rotor_terms"] = rotor_terms_of(spec, run.controller)
    return blocks


def gait_jacobians(sim, controller: str, flight, idx: np.ndarray) -> np.ndarray:
    """Jacobians of the ODE the integrator steps for a gait-FL run on a real vehicle.

    Continuous law: d xdot / d x of the extended closed loop
    (:attr:`tiltcas.flight.closed_loop.ExtendedLoop.closed_loop_ft`). Sampled law: the plant
    under the held U of each sample (the RK4 substeps of a control period).

    Returns
    -------
    ndarray (len(idx), 23, 23)
    """
    loop = sim._loop
    gait = controller_entry(controller).gait
    alloc = loop.flight_parameters(sim._allocations([gait]), [gait])[:, 0]
    x = flight.states[idx]
    n = x.shape[1]
    xs = ca.SX.sym("x", n)
    if not sim.timing.discrete:
        gv = ca.DM(Gains().as_vector())
        xdot = sim.closed_loop_ft(0.0, xs, ca.DM(alloc), gv, ca.DM.zeros(4))[0]
        fn = ca.Function("gait_full_cl_jac", [xs], [ca.jacobian(xdot, xs)])
        jac = np.asarray(fn.map(len(idx))(x.T))
    else:
        us = ca.SX.sym("u", 4)
        p_plant = ca.DM(alloc[loop.n_ctrl :])
        xdot = loop._rates(xs[0 : n - 1], us, p_plant)
        fn = ca.Function("gait_full_zoh_jac", [xs, us], [ca.jacobian(xdot, xs)])
        u = np.nan_to_num(flight.inputs[idx], nan=0.0)
        jac = np.asarray(fn.map(len(idx))(x.T, u.T))
    return jac.reshape(n, len(idx), n).transpose(1, 0, 2)
