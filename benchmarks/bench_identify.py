"""Issue 27 targets: 20 seeded 60 s logs at 250 Hz on the rigid plant (gyro 0.005 rad/s, accel
0.05 m/s^2, motor 2 rad/s), mass and arm length given; the true vehicle differs from the paper's
by 5-15 %. Reports per parameter the worst relative error, the share of logs whose 95 % interval
holds the truth (robust and Gauss-Newton covariance), the worst held-out ratio and the CPU time.

Run: python benchmarks/bench_identify.py [N_SEEDS]   (about 10 s per seed)
"""

import json
import sys
import time

import numpy as np

from tiltcas.flight.vehicles import PlantOptions, VehicleSpec
from tiltcas.identify.estimate import identify
from tiltcas.identify.excite import fly_plan, multisine
from tiltcas.model.params import GAIT_1, Vehicle

Z95 = 1.959963984540054


def main(n: int = 20) -> dict:
    v0 = Vehicle()
    tv = Vehicle(
        m=v0.m * 1.1,
        L=v0.L * 0.93,
        inertia=(v0.inertia[0] * 1.12, v0.inertia[1] * 0.9, v0.inertia[2] * 1.07),
        Kf=v0.Kf * 1.08,
        Km=v0.Km * 0.88,
    )
    truth = dict(
        Kf=tv.Kf,
        Km=tv.Km,
        Ixx=tv.inertia[0],
        Iyy=tv.inertia[1],
        Izz=tv.inertia[2],
        com_x=0.0,
        com_y=0.0,
        com_z=0.0,
    )
    spec = VehicleSpec(tv, PlantOptions("rigid"), "rigid")
    _, ref = multisine(60.0)
    rows = []
    for seed in range(n):
        log, _ = fly_plan(ref, spec, GAIT_1, duration=60.0, seed=seed)
        t0 = time.process_time()
        r = identify(log, GAIT_1, {"m": tv.m, "L": tv.L})
        cpu = time.process_time() - t0
        row = {"seed": seed, "cpu": cpu, "ratio": max(v["ratio"] for v in r.validation.values())}
        for k in r.free:
            i = r.free.index(k)
            scale = truth[k] or tv.L
            row[k] = {
                "rel_error": (r.values[k] - truth[k]) / scale,
                "in_robust": abs(r.values[k] - truth[k]) <= Z95 * r.std[k],
                "in_gn": abs(r.values[k] - truth[k]) <= Z95 * np.sqrt(r.covariances["gauss-newton"][i, i]),
            }
        rows.append(row)
        print(json.dumps(row, default=float), flush=True)
    keys = [k for k in truth if k in rows[0]]
    summary = {
        k: {
            "max_abs_rel_error": max(abs(r[k]["rel_error"]) for r in rows),
            "coverage_robust": float(np.mean([r[k]["in_robust"] for r in rows])),
            "coverage_gn": float(np.mean([r[k]["in_gn"] for r in rows])),
        }
        for k in keys
    }
    summary["max_heldout_ratio"] = max(r["ratio"] for r in rows)
    summary["max_cpu_s"] = max(r["cpu"] for r in rows)
    print(json.dumps(summary, indent=1))
    return summary


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20)
