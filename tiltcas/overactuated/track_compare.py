"""Dynamic gaits against the eight-input controllers on the same tracking tasks (``track --compare``).

Two ways to translate a level tilt-rotor:

* ``gait_position``: the four-input FL with a moving gait (:mod:`tiltcas.track.tracker`), the
  tilts chosen by the outer position loop within a tilt-rate bound (default 2 rad/s);
* ``oafl``: the authors' over-actuated FL (:mod:`tiltcas.overactuated`: position-attitude
  outputs, Moore-Penrose pseudo-inverse, gains 750/1875/1562 and 750/1500/2577.3, the
  tilt rates are inputs, unbounded), given the same time-varying position reference
  [p_r, p_r', p_r'', p_r'''] with a level attitude reference, flown with the authors'
  1e-4 s RK4 step.

* ``oafl_qp``: the same FL outputs and gains with the bounded QP allocation of
  ``compare`` (OSQP, 1 ms sample; its tilt-rate bound is ``AllocationLimits``'), the
  reference at each sample (:class:`tiltcas.overactuated.tracking.TrackingQPFL`);
* ``nmpc``: the NMPC of ``compare`` (the condensed RTI, 20 ms sample, horizon 10) with the
  reference over the horizon as a parameter
  (:class:`tiltcas.overactuated.tracking.TrackingCondensedRTI`; the sqpmethod + OSQP RTI
  that flew here before is :class:`~tiltcas.overactuated.tracking.TrackingNMPC`).

All start from the level hover at the untilted gait (equal propeller speeds, the trim of
(0, 0, 0, 0)) and fly the tasks of :data:`TASKS`; the table reports tracking error
against tilt rate and tilt travel (sum over the rotors of the integral of |alpha_i'|).
The reproduce stage :mod:`tiltcas.experiments.dynamic_gaits` builds its claims from these rows.

A :class:`~tiltcas.flight.vehicles.VehicleSpec` (``spec``; default: the paper's vehicle) acts
as in ``compare`` (:mod:`tiltcas.overactuated.vehicle_compare`): its plant flies every
controller (the eight-input ones :func:`~tiltcas.overactuated.plant.build_oa_plant`),
and its design model is every controller's: with ``design="rigid"`` the eight-input FL,
the QP allocation's (Delta, b) and the NMPC's prediction are derived on Euler's equation
with the spec's rotor inertia, as the gait law's. Each row's ``design`` block names the
model (``model``, ``rotor_inertia``, ``rotor_terms``). A sampled control timing flies
the gait law only (:func:`check_spec`).
"""

from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np

from tiltcas.flight.vehicles import VehicleSpec
from tiltcas.flight.vehicles import check_spec as check_vehicle_spec
from tiltcas.model.params import REQUIRED_SIGNS, SimulationConfig, StabilityCriteria
from tiltcas.model.rk4 import rk4_chunk
from tiltcas.overactuated.config import AUTHORS_DT, OAGains
from tiltcas.overactuated.controllers import CONTROLLERS as CONTROLLERS_REGISTRY
from tiltcas.overactuated.controllers import BuildContext, names
from tiltcas.overactuated.controllers import controller as controller_entry
from tiltcas.overactuated.model import N_X, oa_state
from tiltcas.track.reference import PositionReference, position_reference

__all__ = [
    "TASKS",
    "CONTROLLERS",
    "LABELS",
    "OA_DECIMATION",
    "fly_oafl",
    "oa_loop",
    "fly_gait",
    "fly_sampled",
    "check_spec",
    "design_block",
    "design_label",
    "compare",
    "compare_flights",
    "fig_comparison",
    "task_slug",
    "table_markdown",
]

#: The tracking tasks: name -> ``--reference`` words.
TASKS: dict[str, list[str]] = {
    "step 1 1 0": ["step", "1", "1", "0"],
    "circle 1 10": ["circle", "1", "10"],
    "figure8 1 20": ["figure8", "1", "20"],
}
#: The controllers of the table, in its order: those of the registry that fly in ``track``
#: (:data:`tiltcas.overactuated.controllers.CONTROLLERS`).
CONTROLLERS: tuple[str, ...] = names("track")
#: Their labels.
LABELS: dict[str, str] = {
    "gait_position": "gait position law (4 inputs, |alpha'| <= 2 rad/s)",
    "oafl": "eight-input FL, pinv (oafl)",
    "oafl_qp": "eight-input FL, QP allocation (oafl_qp)",
    "nmpc": "NMPC, condensed RTI (nmpc)",
}
#: The controllers of the table that sample (:func:`fly_sampled`).
SAMPLED: tuple[str, ...] = tuple(c for c in CONTROLLERS if CONTROLLERS_REGISTRY[c].family in ("qp", "nmpc"))
#: Samples of the eight-input flight are kept every this many RK4 steps (0.01 s).
OA_DECIMATION = 100
#: Flights at least this long (s) take the compiled step by default (:func:`fly_oafl`).
COMPILE_FROM = 2.0


def check_spec(spec: VehicleSpec, controllers: tuple[str, ...]) -> None:
    """Refuse, before any flight, what the comparison cannot fly on ``spec``.

    Raises
    ------
    ParameterError
        For an unknown controller, or a sampled control timing with an eight-input
        controller (their tracking loops here are continuous or sample at their own
        rate; ``compare`` has the sampled ones).
    """
    from tiltcas.errors import ParameterError

    entries = [controller_entry(c, "track") for c in controllers]
    oa = [e.name for e in entries if not e.takes("timing", "track")]
    if spec.timing.discrete and oa:
        raise ParameterError(
            "control_rate",
            spec.timing.rate,
            "continuous control (no --control-rate) for the eight-input controllers of the tracking "
            "comparison (" + ", ".join(oa) + "); the gait law alone flies a sampled timing",
        )


def design_block(spec: VehicleSpec, controller: str) -> dict:
    """The design model a controller of the comparison was derived on (keys of ``compare``'s ``design``).

    Returns
    -------
    dict
        ``model`` (``"paper"`` or ``"rigid"``), ``rotor_inertia`` (J_r of the design
        model, kg m^2; 0 for the paper's) and ``rotor_terms``
        (:meth:`~tiltcas.overactuated.controllers.Controller.rotor_terms`).
    """
    entry = controller_entry(controller, "track")
    return {
        "model": spec.design,
        "rotor_inertia": BuildContext(spec).oa_design()["rotor_inertia"],
        "rotor_terms": entry.rotor_terms(spec),
    }


def oa_loop(spec: VehicleSpec = VehicleSpec()):  # noqa: ANN201 - FLLoop
    """The loop :func:`fly_oafl` flies: the pinv FL (position-attitude outputs), spec's plant and design."""
    return controller_entry("oafl", "track").build("track", BuildContext(check_vehicle_spec(spec)))


def _oa_macro_step(
    reference: PositionReference, dt: float, spec: VehicleSpec, compiled: bool = False
) -> ca.Function:
    """``OA_DECIMATION`` RK4 steps of the eight-input FL loop with a time-varying reference.

    ``compiled``: the RK4 step in C (:func:`~tiltcas.overactuated.simulate.compiled_like_vm`,
    the virtual machine's bits), one library per reference and vehicle.
    """
    loop = oa_loop(spec)
    n_y = loop.law.n_y
    z = ca.SX.sym("z", 1 + N_X)
    pw = ca.SX.sym("pw", 6 + 8)  # gains, allocation weights
    t, x = z[0], z[1:]

    def params(tt: ca.SX) -> ca.SX:
        pr = reference.function(tt)
        ref = ca.vertcat(*[ca.vertcat(pr[k], ca.SX.zeros(n_y - 3)) for k in range(4)])
        return ca.vertcat(ref, pw)

    def f(tt: ca.SX, xx: ca.SX) -> tuple[ca.SX, ca.SX]:
        return loop.closed_loop(xx, params(tt))

    k1, out = f(t, x)
    k2, _ = f(t + dt / 2, x + dt / 2 * k1)
    k3, _ = f(t + dt / 2, x + dt / 2 * k2)
    k4, _ = f(t + dt, x + dt * k3)
    rate = out[4:8]
    inner = ca.Function(
        "oa_track_step",
        [z, pw],
        [
            ca.vertcat(t + dt, x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)),
            ca.vertcat(ca.sum1(ca.fabs(rate)) * dt, ca.mmax(ca.fabs(rate))),
        ],
        ["z", "pw"],
        ["z_next", "rate"],
    )
    if compiled:
        from tiltcas.overactuated.simulate import compiled_like_vm

        inner = compiled_like_vm(inner, "tiltcas_oa_track_step")
    acc = inner.mapaccum("oa_track_acc", OA_DECIMATION)
    zs, pws = ca.MX.sym("z", 1 + N_X), ca.MX.sym("pw", 14)
    z_all, rates = acc(zs, pws)
    sample = ca.vertcat(zs, ca.sum2(rates[0, :]), ca.mmax(rates[1, :]))
    return ca.Function(
        "oa_track_macro", [zs, pws], [z_all[:, OA_DECIMATION - 1], sample], ["z", "pw"], ["z_next", "sample"]
    )


def fly_oafl(
    reference: PositionReference,
    duration: float,
    gains: OAGains | None = None,
    x0: np.ndarray | None = None,
    series: bool = False,
    spec: VehicleSpec = VehicleSpec(),
    compiled: bool | None = None,
) -> dict:
    """Fly the eight-input FL on a position reference; metrics as :meth:`TrackResult.metrics`.

    ``spec`` (default: the paper's case) gives the nominal vehicle, the plant that flies
    and the law's design model (see the module notes). ``compiled``: step in C (the
    virtual machine's bits: the choice changes only the time), by default for flights of
    at least :data:`COMPILE_FROM` seconds. On this 2-core AMD EPYC a 4 s circle took 1.37 s
    in the virtual machine and 0.11 s compiled; its library (one per reference and
    vehicle, cached) took 1-1.5 s to build.

    Returns
    -------
    dict
        ``rms_position_error``, ``max_position_error``, ``final_position_error`` (m),
        ``rms_attitude`` and ``max_abs_attitude`` (rad, roll and pitch from W_R),
        ``max_abs_alpha`` (rad), ``max_abs_alpha_dot`` (rad/s, over every RK4 step),
        ``tilt_travel`` (rad), ``finite``, ``seconds``; with ``series``, also ``t``,
        ``position`` and ``alpha`` every :data:`OA_DECIMATION` steps.
        ``x0`` (26 states, :func:`~tiltcas.overactuated.model.oa_state`) defaults to the
        level hover at the untilted gait.
    """
    t0 = time.perf_counter()
    vehicle = check_vehicle_spec(spec).vehicle
    if compiled is None:
        compiled = duration >= COMPILE_FROM
    macro = _oa_macro_step(reference, AUTHORS_DT, spec, bool(compiled))
    n = int(round(duration / (AUTHORS_DT * OA_DECIMATION)))
    chunk = rk4_chunk(macro, min(n, 100), "oa_track_chunk")
    if x0 is None:
        x0 = oa_state(tuple(s * vehicle.hover_speed() for s in REQUIRED_SIGNS))
    z = np.concatenate([[0.0], np.asarray(x0, float)])
    pw = np.concatenate([(gains or OAGains()).as_vector(), np.ones(8)])
    rows = []
    done = 0
    while done < n:
        m = min(100, n - done)
        fn = chunk if m == 100 or n < 100 else rk4_chunk(macro, m, "oa_track_chunk")
        z_end, S = fn(z, pw)
        S = np.asarray(S)
        rows.append(S)
        z = np.asarray(z_end).ravel()
        done += m
        if not np.all(np.isfinite(z)):
            break
    S = np.vstack(rows)
    t = S[:, 0]
    pos = S[:, 1:4]
    R = S[:, 7:16].reshape(-1, 3, 3).transpose(0, 2, 1)  # column-major W_R
    ok = np.all(np.isfinite(S), axis=1)
    e = np.linalg.norm(pos - reference.evaluate(t), axis=1)[ok]
    phi = np.arctan2(R[:, 2, 1], R[:, 2, 2])[ok]
    theta = np.arcsin(np.clip(-R[:, 2, 0], -1, 1))[ok]
    extra = {"t": t, "position": pos, "alpha": S[:, 23:27]} if series else {}
    return {
        **extra,
        "rms_position_error": float(np.sqrt(np.mean(e**2))),
        "max_position_error": float(np.max(e)),
        "final_position_error": float(e[-1]),
        "rms_attitude": float(np.sqrt(np.mean(phi**2 + theta**2))),
        "max_abs_attitude": float(max(np.max(np.abs(phi)), np.max(np.abs(theta)))),
        "max_abs_alpha": float(np.max(np.abs(S[ok, 23:27]))),
        "max_abs_alpha_dot": float(np.max(S[ok, -1])),
        "tilt_travel": float(np.sum(S[ok, -2])),
        "finite": bool(np.all(ok)),
        "seconds": time.perf_counter() - t0,
    }


def fly_gait(
    reference: PositionReference,
    duration: float,
    rate_max: float = 2.0,
    series: bool = False,
    spec: VehicleSpec = VehicleSpec(),
    criteria: StabilityCriteria = StabilityCriteria(),
) -> dict:
    """Fly the position gait law (:class:`tiltcas.track.tracker.Tracker`); its metrics.

    With ``series``, also ``t``, ``position`` and ``alpha`` of the samples. ``spec``
    (default: the paper's vehicle) gives the tracker's vehicle, plant, design and timing;
    ``criteria`` judges the flight (a ``duration`` shorter than its settling window is
    refused).
    """
    t0 = time.perf_counter()
    ctx = BuildContext(check_vehicle_spec(spec), criteria, reference=reference, tilt_rate_max=rate_max)
    tracker = controller_entry("gait_position", "track").build("track", ctx)
    r = tracker.run(config=SimulationConfig(duration=duration))
    d = r.metrics()
    d["finite"] = bool(np.all(np.isfinite(r.position)))
    d["seconds"] = time.perf_counter() - t0
    if series:
        d.update({"t": r.t, "position": r.position, "alpha": r.alpha})
    return d


def fly_sampled(
    controller: str,
    reference: PositionReference,
    duration: float,
    series: bool = False,
    spec: VehicleSpec = VehicleSpec(),
    x0: np.ndarray | None = None,
) -> dict:
    """Fly ``oafl_qp`` or ``nmpc`` (the settings of ``compare``) on a position reference; metrics.

    The plant is integrated with the authors' 1e-4 s RK4 step under the zero-order hold
    of :class:`tiltcas.overactuated.simulate.SampledLoop`; the metrics are those of
    :func:`fly_oafl`, on every plant step up to the end or the first event, with
    ``verdict``, ``cause`` and the number of solver faults (with ``series``: ``t``,
    ``position``, ``alpha`` of the plant samples kept). ``spec`` (default: the paper's
    vehicle) gives the plant that flies and the controller's design model; ``x0`` (26
    states) defaults to the level hover at the untilted gait.
    """
    from tiltcas.errors import ParameterError
    from tiltcas.overactuated.simulate import SampledLoop

    t0 = time.perf_counter()
    s = check_vehicle_spec(spec)
    check_spec(s, (controller,))
    entry = controller_entry(controller, "track")
    if entry.family not in ("qp", "nmpc"):
        raise ParameterError("controller", controller, "a sampled controller of track: " + ", ".join(SAMPLED))
    ctx = BuildContext(s, reference=reference)
    ctrl = entry.build("track", ctx)
    vehicle = s.vehicle
    if x0 is None:
        x0 = oa_state(tuple(sg * vehicle.hover_speed() for sg in REQUIRED_SIGNS))
    cfg = SimulationConfig(duration=duration, dt=AUTHORS_DT, chunk=0.5)
    f = SampledLoop(vehicle, plant=ctx.oa_plant()).run(ctrl, np.asarray(x0, float), cfg, name=controller)
    ok = np.all(np.isfinite(f.position), axis=1) & np.all(np.isfinite(f.alpha_dot), axis=1)
    e = np.linalg.norm(f.position[ok] - reference.evaluate(f.t[ok]), axis=1)
    ad = np.abs(f.alpha_dot[ok])
    extra = {"t": f.t, "position": f.position, "alpha": f.alpha} if series else {}
    return {
        **extra,
        "rms_position_error": float(np.sqrt(np.mean(e**2))),
        "max_position_error": float(np.max(e)),
        "final_position_error": float(e[-1]),
        "rms_attitude": float(np.sqrt(np.mean(np.sum(f.attitude[ok][:, 0:2] ** 2, axis=1)))),
        "max_abs_attitude": float(np.max(np.abs(f.attitude[ok][:, 0:2]))),
        "max_abs_alpha": float(np.max(np.abs(f.alpha[ok]))),
        "max_abs_alpha_dot": float(np.max(ad)),
        "tilt_travel": float(np.sum(np.trapezoid(ad, f.t[ok], axis=0))),
        "finite": bool(np.all(ok)),
        "verdict": "stable" if f.verdict.stable else "unstable",
        "cause": f.verdict.cause,
        "t_end": float(f.t[ok][-1]),
        "faults": len(f.faults),
        "seconds": time.perf_counter() - t0,
    }


def compare(
    duration: float = 20.0,
    tasks: dict[str, list[str]] | None = None,
    controllers: tuple[str, ...] = CONTROLLERS,
    spec: VehicleSpec = VehicleSpec(),
    criteria: StabilityCriteria = StabilityCriteria(),
) -> list[dict]:
    """One row per task and controller: ``task``, ``controller``, the metrics and ``design``."""
    return compare_flights(duration, tasks, controllers, spec, criteria)[0]


#: Keys of a flight's time series (kept out of the rows and the JSON).
SERIES_KEYS: tuple[str, ...] = ("t", "position", "alpha")


def compare_flights(
    duration: float = 20.0,
    tasks: dict[str, list[str]] | None = None,
    controllers: tuple[str, ...] = CONTROLLERS,
    spec: VehicleSpec = VehicleSpec(),
    criteria: StabilityCriteria = StabilityCriteria(),
    workers: int = 1,
) -> tuple[list[dict], dict[str, dict[str, dict]]]:
    """The rows of :func:`compare` and, per task and controller, the series flown.

    Parameters
    ----------
    duration : float
        s.
    tasks : dict, optional
        Name -> ``--reference`` words (default :data:`TASKS`).
    controllers : tuple of str
        Of :data:`CONTROLLERS`.
    spec : VehicleSpec, optional
        The vehicle: its plant flies every controller, its design model is every
        controller's (default: the paper's; see the module notes).
    criteria : StabilityCriteria, optional
        Judges the position gait law's flights (a ``duration`` shorter than its settling
        window is refused).
    workers : int, optional
        Processes flying the (task, controller) pairs side by side (default 1: this
        process); each flight is flown whole in one process, so the rows and series are
        the same for any number. The NMPC's solve times are then measured beside another
        flight.

    Returns
    -------
    rows : list of dict
        With ``design`` (:func:`design_block`): the design model the controller used.
    series : dict
        ``series[task][controller]`` has ``t`` (N,), ``position`` (N, 3), ``alpha`` (N, 4),
        and ``series[task]["reference"]`` p_r on the gait law's samples (or the first
        controller's).
    """
    s = check_vehicle_spec(spec)
    check_spec(s, controllers)  # before any flight
    if any(controller_entry(c, "track").family == "gait_position" for c in controllers):
        from tiltcas.flight.stability import check_judgeable

        check_judgeable(criteria, duration)  # the gait law's flights are judged, before any flight

    from tiltcas.processes import ordered_map

    tasks = tasks or TASKS
    jobs = [(ctrl, tuple(words), duration, s, criteria) for words in tasks.values() for ctrl in controllers]
    flown = iter(ordered_map(_fly_task, jobs, workers))
    rows, series = [], {}
    for name, words in tasks.items():
        ref = position_reference(words)
        per = series.setdefault(name, {})
        for ctrl in controllers:
            d = next(flown)
            per[ctrl] = {k: np.asarray(d.pop(k)) for k in SERIES_KEYS}
            rows.append({"task": name, "controller": ctrl, **d, "design": design_block(s, ctrl)})
        t_ref = np.linspace(0.0, duration, 401)
        per["reference"] = {"t": t_ref, "position": ref.evaluate(t_ref)}
    return rows, series


def _fly_task(job: tuple) -> dict:
    """One (controller, task) flight of :func:`compare_flights`, with its series (a worker's task)."""
    name, words, duration, spec, criteria = job
    rr = position_reference(list(words))
    family = controller_entry(name, "track").family
    if family == "gait_position":
        return fly_gait(rr, duration, series=True, spec=spec, criteria=criteria)
    if family == "fl":
        return fly_oafl(rr, duration, series=True, spec=spec)
    return fly_sampled(name, rr, duration, series=True, spec=spec)


def design_label(row: dict) -> str:
    """A row's design model for the table: ``paper``, ``rigid`` or ``rigid (gyroscopic, ...)``."""
    d = row.get("design") or {"model": "paper", "rotor_terms": []}
    return d["model"] + (f" ({', '.join(d['rotor_terms'])})" if d["rotor_terms"] else "")


def table_markdown(rows: list[dict]) -> str:
    """Tracking error against tilt rate and tilt travel, one row per flight.

    When a row's design model is not the paper's, a ``design`` column names each row's
    (:func:`design_label`); the paper's table keeps its columns.
    """
    shown = any(design_label(r) != "paper" for r in rows)
    head = (
        "| task | controller |"
        + (" design |" if shown else "")
        + " rms error [m] | final error [m] | max abs attitude [rad] | "
        "max abs alpha [rad] | max abs alpha-dot [rad/s] | tilt travel [rad] | verdict |\n"
        "|---|---|" + ("---|" if shown else "") + "---|---|---|---|---|---|---|\n"
    )

    def f(v: float) -> str:
        return f"{v:.3g}" if isinstance(v, float) and math.isfinite(v) else str(v)

    def verdict(r: dict) -> str:
        v = r.get("verdict", "finite" if r.get("finite") else "not finite")
        return v + (f" ({r['cause']})" if r.get("cause") else "")

    return head + "".join(
        f"| {r['task']} | {r['controller']} |"
        + (f" {design_label(r)} |" if shown else "")
        + f" {f(r['rms_position_error'])} | "
        f"{f(r['final_position_error'])} | {f(r['max_abs_attitude'])} | {f(r['max_abs_alpha'])} | "
        f"{f(r['max_abs_alpha_dot'])} | {f(r['tilt_travel'])} | {verdict(r)} |\n"
        for r in rows
    )


def fig_comparison(rows: list[dict]):  # noqa: ANN201 - matplotlib Figure
    """Tracking error against the largest tilt rate and the tilt travel (log axes), per controller."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4.2))
    markers = {"step 1 1 0": "s", "circle 1 10": "o", "figure8 1 20": "^"}
    colors = {c: f"C{k}" for k, c in enumerate(CONTROLLERS)}
    for r in rows:
        c = colors.get(r["controller"], "k")
        m = markers.get(r["task"], "x")
        ax[0].loglog(max(r["max_abs_alpha_dot"], 1e-6), r["rms_position_error"], m, color=c, ms=8)
        ax[1].loglog(max(r["tilt_travel"], 1e-6), r["rms_position_error"], m, color=c, ms=8)
    ax[0].set(xlabel="max |alpha'| (rad/s)", ylabel="rms position error (m)", title="error vs tilt rate")
    ax[1].set(xlabel="tilt travel (rad)", ylabel="rms position error (m)", title="error vs tilt travel")
    flown = [c for c in CONTROLLERS if any(r["controller"] == c for r in rows)]
    handles = [plt.Line2D([], [], color=colors[c], marker="o", ls="") for c in flown]
    handles += [plt.Line2D([], [], color="0.4", marker=m, ls="") for t, m in markers.items()]
    labels = [LABELS[c] for c in flown] + [t for t in markers]
    fig.legend(handles, labels, fontsize=7, loc="lower center", ncol=4, frameon=False)
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    return fig


def task_slug(task: str) -> str:
    """File-name part of a task: ``"figure8 1 20"`` -> ``"figure8_1_20"``."""
    return "_".join(task.split()).replace(".", "p").replace("-", "m")
