"""``tiltcas vehicle``: the effective vehicle (nominal parameters, plant, design, timing)."""

from __future__ import annotations

import argparse

from tiltcas.cli.common import add_plant_options, print_json, vehicle_spec_from_args

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``vehicle`` command."""
    p = sub.add_parser(
        "vehicle",
        help="show the effective vehicle of a vehicle file and the plant options",
        description="Validate a vehicle file (TOML or JSON) and the plant options, and print the "
        "effective vehicle: the nominal parameters the controller is designed with, the plant that "
        "flies (model, rotor inertia, motor limits, parameter error), the design model and the "
        "controller timing. The printed JSON is itself a valid vehicle file.",
    )
    p.add_argument("--show", action="store_true", help="print the effective vehicle (the default action)")
    add_plant_options(p)
    p.add_argument(
        "--json", action="store_true", help="print JSON only (the vehicle-file layout) (default: text)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas vehicle``."""
    from tiltcas.flight.vehicles import com_offset, perturbed_vehicle

    spec = vehicle_spec_from_args(args)
    data = spec.to_dict()
    if args.json:
        print_json(data)
        return 0
    v, pl = spec.vehicle, spec.plant
    pv = perturbed_vehicle(v, pl.errors)
    print(f"nominal   m={v.m:g} kg L={v.L:g} m g={v.g:g} I={v.inertia} kg m^2 Kf={v.Kf:g} Km={v.Km:g}")
    print(f"plant     {pl.model}; J_r={pl.rotor_inertia:g} kg m^2; limits {pl.limits.to_dict()}")
    if pl.errors.active:
        print(f"          errors {dict(pl.errors.values)}")
        print(
            f"          effective m={pv.m:g} L={pv.L:g} I={pv.inertia} Kf={pv.Kf:g} Km={pv.Km:g} "
            f"com={com_offset(v, pl.errors)} m"
        )
    t = spec.timing
    timing = (
        "continuous"
        if not t.discrete
        else f"{t.rate:g} Hz, delay {t.delay_steps}, noise {t.noise:g} (seed {t.seed})"
    )
    print(f"design    {spec.design}; controller {timing}")
    print("paper's case" if spec.is_paper else "not the paper's case")
    return 0
