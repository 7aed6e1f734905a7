"""Stage ``identification``: a vehicle recovered from its own flight log.

A vehicle whose true parameters differ from the paper's by 7-12 % (m +10 %, L -7 %, Ixx +12 %,
Iyy -10 %, Izz +7 %, K_f +8 %, K_m -12 %) and whose centre of mass sits (3, -2, 4) mm off the
arms' centre flies the default excitation plan of ``tiltcas excite`` (a 0.1-2 Hz multisine) on
the rigid plant, with INDI designed on the paper's vehicle (the paper's law leaves the offset's
moment uncancelled and fails), logged at 250 Hz with gyro noise 0.005 rad/s, accelerometer noise
0.05 m/s^2 and motor-speed noise 2 rad/s. ``tiltcas identify``'s estimator, started from the
paper's vehicle with the mass, the arm length and the offset's height com_z given, writes the
vehicle file with its intervals; the same log without the arm length must be refused by name
(the moment scale), and without com_z along the thrust line; with Ixx given in place of L, L is
estimated. Gait 1 is flown with the same INDI on plant variants drawn from the file's
covariance, with and without the centre-of-mass offset's share.

The full run flies 60 s and 2 x 8 variants; ``--quick`` flies 30 s and 2 x 2 variants.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from tiltcas.errors import TiltcasError
from tiltcas.experiments.identification_claims import CLAIMS, IdentificationContext
from tiltcas.processes import ordered_map
from tiltcas.report import StageResult

__all__ = ["TRUE_ERRORS", "TRUE_COM", "LOG_POLE", "LOG_CUTOFF", "offset_vehicle", "log_law", "run"]

#: Relative departures of the true vehicle from the paper's.
TRUE_ERRORS: dict[str, float] = {
    "m": 0.10,
    "L": -0.07,
    "Ixx": 0.12,
    "Iyy": -0.10,
    "Izz": 0.07,
    "Kf": 0.08,
    "Km": -0.12,
}
#: The true centre-of-mass offset, body axes, m (from the arms' centre).
TRUE_COM: dict[str, float] = {"com_x": 0.003, "com_y": -0.002, "com_z": 0.004}
#: The law that flies the excitation log: INDI (the paper's law leaves the offset's moment
#: uncancelled), all loops' poles at -LOG_POLE rad/s, its filters' cut-off LOG_CUTOFF Hz.
LOG_POLE = 3.0
LOG_CUTOFF = 20.0


def offset_vehicle():
    """The spec that flies the log, the true parameters and the true offset.

    The law is designed on the paper's vehicle; the plant carries :data:`TRUE_ERRORS` and
    :data:`TRUE_COM` (as ``param_error``, com_* in units of the paper's L).

    Returns
    -------
    (VehicleSpec, dict)
        The spec and the truth of every parameter of :data:`tiltcas.identify.model.PARAMETERS`.
    """
    from tiltcas.flight.vehicles import ParameterErrors, PlantOptions, VehicleSpec
    from tiltcas.identify.estimate import initial_values
    from tiltcas.model.params import Vehicle

    v0 = Vehicle()
    errors = ParameterErrors(tuple({**TRUE_ERRORS, **{k: c / v0.L for k, c in TRUE_COM.items()}}.items()))
    spec = VehicleSpec(v0, PlantOptions("rigid", errors=errors), "rigid")
    # The parameters the plant flies with (the offset as the plant computes it from the errors).
    return spec, initial_values(spec, {})


def log_law():
    """(ControlLaw, Gains) of the excitation flight: INDI, poles at -LOG_POLE, cut-off LOG_CUTOFF Hz."""
    from tiltcas.model.laws import ControlLaw, default_gains

    return ControlLaw("indi", cutoff=LOG_CUTOFF), default_gains("indi", LOG_POLE)[0]


def _identify_task(job: tuple) -> tuple[str, object]:
    """One identification (a worker's task): ``("ok", Identification)`` or ``("refused", dict)``."""
    from tiltcas.identify.estimate import UnidentifiableError, identify

    log, gait, known, settings = job
    try:
        kwargs = {} if settings is None else {"settings": settings}
        return "ok", identify(log, gait, known, **kwargs)
    except UnidentifiableError as exc:
        return "refused", {"stage": exc.stage, "directions": exc.directions, "message": str(exc)}


def _identified(done: tuple[str, object]):
    """The Identification of a task that must not have been refused."""
    kind, value = done
    if kind != "ok":
        raise TiltcasError(f"identification refused where the stage expects an estimate: {value['message']}")
    return value


def run(out: str | Path = "out", quick: bool = False, seed: int = 0) -> StageResult:
    """Fly, identify, refuse, check variants; write the vehicle file, the figure and the data.

    Parameters
    ----------
    out : str or Path
        Output directory.
    quick : bool
        CI: a 30 s log and 2 variants (else 60 s and 8).
    seed : int
        Seed of the log noise and the variants.

    Returns
    -------
    StageResult
    """
    from tiltcas.flight.plots import save_figure
    from tiltcas.flight.simulator import Simulator
    from tiltcas.flight.starts import initial_state
    from tiltcas.flight.vehicles import PlantOptions, VehicleSpec, load_vehicle
    from tiltcas.identify.estimate import Settings
    from tiltcas.identify.excite import fly_plan, multisine
    from tiltcas.identify.plots import validation_figure
    from tiltcas.identify.vehicle_file import variants_from_uncertainty, vehicle_file_text
    from tiltcas.model.params import GAIT_1, SimulationConfig

    t0 = time.perf_counter()
    out = Path(out)
    res = StageResult("identification", "Your vehicle from its own flight log")
    duration = 30.0 if quick else 60.0
    n_var = 2 if quick else 8
    spec, truth = offset_vehicle()
    law, gains = log_law()
    _, ref = multisine(duration)
    log, _ = fly_plan(ref, spec, GAIT_1, duration, gains, seed=seed, law=law)
    # The four identifications of the same log, side by side on the cores (each whole in one
    # process: the same numbers as one after the other).
    jobs = [
        (log, GAIT_1, {k: truth[k] for k in ("m", "L", "com_z")}, None),
        (log, GAIT_1, {"m": truth["m"]}, Settings(refine=False, holdout=0.0)),  # refused: scale
        (log, GAIT_1, {k: truth[k] for k in ("m", "L")}, None),  # refused: com_z
        (log, GAIT_1, {k: truth[k] for k in ("m", "Ixx", "com_z")}, None),
    ]
    from tiltcas.codegen.vectorize import cpu_count

    done = ordered_map(_identify_task, jobs, min(2, cpu_count()))
    ident, by_inertia = _identified(done[0]), _identified(done[3])
    refusal = done[1][1]["message"] if done[1][0] == "refused" else ""
    com_refusal = done[2][1] if done[2][0] == "refused" else None
    (out / "data").mkdir(parents=True, exist_ok=True)
    vfile = out / "data" / "identified_vehicle.toml"
    vfile.write_text(vehicle_file_text(ident, vfile, spec.vehicle.g))
    figs = save_figure(validation_figure(ident), out / "identification_validation", ("png", "pdf"))
    base = load_vehicle(vfile)

    def fly_variants(exclude: tuple[str, ...]) -> list[tuple[bool, str | None]]:
        out = []
        for errors in variants_from_uncertainty(vfile, n_var, seed, exclude):
            sim = Simulator(VehicleSpec(base.vehicle, PlantOptions("rigid", errors=errors), "rigid"), law=law)
            r = sim.run(
                GAIT_1, gains, initial_state("paper", GAIT_1, base.vehicle), SimulationConfig(duration=20.0)
            )
            out.append((bool(r.verdict.stable), r.verdict.cause))
        return out

    variants = fly_variants(())
    variants_no_com = fly_variants(("com_x", "com_y", "com_z"))
    com_mm = ", ".join(f"{1e3 * c:g}" for c in TRUE_COM.values())
    ctx = IdentificationContext(
        truth=truth,
        values={k: ident.values[k] for k in ident.free},
        std=dict(ident.std),
        intervals={k: ident.interval(k) for k in ident.free},
        validation=ident.validation,
        cpu=ident.stages["cpu_seconds"],
        refusal=refusal,
        variants=variants,
        variants_no_com=variants_no_com,
        label=f"{duration:g} s log at 250 Hz, rigid plant, centre of mass off by ({com_mm}) mm, "
        f"flown with INDI (poles -{LOG_POLE:g}, {LOG_CUTOFF:g} Hz) designed on the paper's vehicle; "
        "noise 0.005 rad/s, 0.05 m/s^2, 2 rad/s; "
        "m, L and com_z given",
        com_refusal=com_refusal,
        by_inertia={
            "value": by_inertia.values["L"],
            "interval": by_inertia.interval("L"),
            "errors": {k: by_inertia.values[k] / truth[k] - 1 for k in ("Kf", "Km", "L", "Iyy", "Izz")},
        },
    )
    res.claims.extend(CLAIMS.evaluate(ctx))
    data = out / "data" / "identification.json"
    summary = ident.to_dict()
    summary["truth"] = truth
    summary["law"] = {**law.to_dict(), "pole": LOG_POLE}
    summary["variants"] = variants
    summary["variants_without_com"] = variants_no_com
    summary["com_refusal"] = com_refusal
    summary["with_Ixx_given"] = by_inertia.to_dict()["parameters"]
    data.write_text(json.dumps(summary, indent=1, default=float))
    res.data.extend([vfile, data])
    res.figures.extend(figs)
    rows = ["| parameter | truth | estimate | 95 % interval |", "|---|---|---|---|"]
    for k in ident.free:
        lo, hi = ident.interval(k)
        rows.append(f"| {k} | {truth[k]:.5g} | {ident.values[k]:.5g} | {lo:.5g} .. {hi:.5g} |")
    res.markdown = "\n".join(
        [
            "A vehicle 7-12 % off the paper's, its centre of mass a few mm off the arms' centre, flies the "
            "default excitation plan with INDI (the paper's law does not hold it); the estimator recovers it "
            "from the noisy log with the mass, the arm length and the offset's height com_z given "
            "(docs/identification.md).",
            "",
            *rows,
            "",
            "![held-out prediction](identification_validation.png)",
        ]
    )
    res.seconds = time.perf_counter() - t0
    return res
