"""Issue 27 targets over seeded logs: 60 s at 250 Hz on the rigid plant (gyro 0.005 rad/s, accel
0.05 m/s^2, motor 2 rad/s); the true vehicle differs from the paper's by 7-12 %.

Three cases, each over the same seeds:

``scale``
    The law knows the true vehicle (paper law, gains (3, 3, 1)), no centre-of-mass offset; m, L
    and com_z (= 0) given: K_f, K_m, the inertias, com_x, com_y.
``inertia``
    The same logs with m, Ixx and com_z given instead of L: L is estimated.
``com``
    A centre-of-mass offset of (3, -2, 4) mm, flown with INDI designed on the paper's vehicle
    (poles at -3, cut-off 20 Hz; tiltcas.experiments.identification.offset_vehicle); m, L and
    com_z given. The same log without com_z must be refused along the thrust line.

Per case and parameter: the worst relative error (com_*: the error in mm), the share of logs
whose 95 % interval holds the truth (robust and Gauss-Newton covariance); the worst held-out
ratio and the CPU time of identify.

Run: python benchmarks/bench_identify.py [N_SEEDS] [CASE ...]   (about 45 s per seed for all three)
"""

import json
import sys
import time

import numpy as np

from tiltcas.experiments.identification import TRUE_ERRORS, log_law, offset_vehicle
from tiltcas.flight.vehicles import ParameterErrors, PlantOptions, VehicleSpec, perturbed_vehicle
from tiltcas.identify.estimate import UnidentifiableError, identify
from tiltcas.identify.excite import fly_plan, multisine
from tiltcas.model.params import GAIT_1, Vehicle

Z95 = 1.959963984540054
CASES = ("scale", "inertia", "com")


def _row(r, truth, seed, cpu) -> dict:
    row = {"seed": seed, "cpu": cpu, "ratio": max(v["ratio"] for v in r.validation.values())}
    for i, k in enumerate(r.free):
        err = r.values[k] - truth[k]
        row[k] = {
            "error": 1e3 * err if k.startswith("com") else err / truth[k],
            "in_robust": bool(abs(err) <= Z95 * r.std[k]),
            "in_gn": bool(abs(err) <= Z95 * np.sqrt(r.covariances["gauss-newton"][i, i])),
        }
    return row


def _summary(rows: list[dict]) -> dict:
    keys = [k for k in rows[0] if isinstance(rows[0][k], dict)]
    out = {
        k: {
            "max_abs_error": max(abs(r[k]["error"]) for r in rows),
            "unit": "mm" if k.startswith("com") else "relative",
            "inside_robust": int(sum(r[k]["in_robust"] for r in rows)),
            "inside_gn": int(sum(r[k]["in_gn"] for r in rows)),
            "logs": len(rows),
        }
        for k in keys
    }
    out["all_inside_robust"] = int(sum(all(r[k]["in_robust"] for k in keys) for r in rows))
    out["max_heldout_ratio"] = max(r["ratio"] for r in rows)
    out["max_cpu_s"] = max(r["cpu"] for r in rows)
    return out


def main(n: int = 20, cases=CASES) -> dict:
    v0 = Vehicle()
    tv = perturbed_vehicle(v0, ParameterErrors(tuple(TRUE_ERRORS.items())))
    truth = dict(
        m=tv.m,
        Kf=tv.Kf,
        Km=tv.Km,
        L=tv.L,
        Ixx=tv.inertia[0],
        Iyy=tv.inertia[1],
        Izz=tv.inertia[2],
        com_x=0.0,
        com_y=0.0,
        com_z=0.0,
    )
    spec = VehicleSpec(tv, PlantOptions("rigid"), "rigid")
    ospec, otruth = offset_vehicle()
    law, gains = log_law()
    _, ref = multisine(60.0)
    rows = {c: [] for c in cases}
    refusals = []
    for seed in range(n):
        if "scale" in cases or "inertia" in cases:
            log, _ = fly_plan(ref, spec, GAIT_1, duration=60.0, seed=seed)
            for case, known in (
                ("scale", {"m": tv.m, "L": tv.L, "com_z": 0.0}),
                ("inertia", {"m": tv.m, "Ixx": tv.inertia[0], "com_z": 0.0}),
            ):
                if case in cases:
                    t0 = time.process_time()
                    r = identify(log, GAIT_1, known)
                    rows[case].append(_row(r, truth, seed, time.process_time() - t0))
                    print(case, json.dumps(rows[case][-1], default=float), flush=True)
        if "com" in cases:
            log, _ = fly_plan(ref, ospec, GAIT_1, duration=60.0, seed=seed, law=law, gains=gains)
            t0 = time.process_time()
            r = identify(log, GAIT_1, {k: otruth[k] for k in ("m", "L", "com_z")})
            rows["com"].append(_row(r, otruth, seed, time.process_time() - t0))
            print("com", json.dumps(rows["com"][-1], default=float), flush=True)
            try:
                identify(log, GAIT_1, {k: otruth[k] for k in ("m", "L")})
                refusals.append(None)
            except UnidentifiableError as exc:
                d = exc.directions[0]
                refusals.append({"stage": exc.stage, "std_mm": 1e3 * d["std"], "angle_deg": d["angle_deg"]})
            print("com refusal", json.dumps(refusals[-1]), flush=True)
    summary = {c: _summary(rows[c]) for c in cases}
    if "com" in cases:
        ok = [r for r in refusals if r is not None and r["stage"] == "centre of mass"]
        summary["com"]["refused_without_com_z"] = len(ok)
        summary["com"]["refusal_std_mm"] = (
            [min(r["std_mm"] for r in ok), max(r["std_mm"] for r in ok)] if ok else []
        )
        summary["com"]["refusal_angle_deg_max"] = max(r["angle_deg"] for r in ok) if ok else None
    print(json.dumps(summary, indent=1))
    return summary


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20, tuple(sys.argv[2:]) or CASES)
