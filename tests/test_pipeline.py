"""One user's pipeline end to end: a plan, a logged flight, an identified vehicle file,
and the robust atlas drawn from its uncertainty, flown with the incremental law.

The logged vehicle has its centre of mass (3, -2, 4) mm off the arms' centre, which the paper's
law cannot fly: the log is flown with INDI (poles at -3, filters at 20 Hz).

References: the identified parameters against the truth that flew (the log is made by
``simulate --log-out`` on a vehicle whose errors are known), and the robust atlas's variants
against the file's stated intervals.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tiltcas.cli import main

GAIT = ["-0.1", "0.1", "-0.2", "0.1"]


@pytest.mark.slow
def test_plan_log_identify_and_robust_atlas_from_the_file(tmp_path, capsys):
    plan, log, veh = tmp_path / "plan.csv", tmp_path / "log.csv", tmp_path / "v.toml"
    assert main(["excite", "--gait", *GAIT, "--duration", "40", "--out", str(plan), "--json"]) == 0
    capsys.readouterr()
    com = {"com_x": 0.003, "com_y": -0.002, "com_z": 0.004}  # m; --param-error takes units of L
    truth = {"Kf": 0.06, "Km": -0.05, "I": 0.08, **{k: c / 0.1785 for k, c in com.items()}}
    fly = ["simulate", "--gait", *GAIT, "--reference-file", str(plan), "--duration", "40", "--dt", "0.004"]
    fly += [
        "--start",
        "trim",
        "--law",
        "indi",
        "--kp",
        "9",
        "27",
        "27",
        "--kpz",
        "9",
        "27",
        "27",
        "--indi-cutoff",
        "20",
        "--plant",
        "rigid",
        "--design",
        "rigid",
        "--backend",
        "sx",
    ]
    fly += ["--param-error", *[f"{k}={v}" for k, v in truth.items()], "--log-out", str(log)]
    assert main([*fly, "--log-noise", "gyro=0.005", "--json"]) == 0
    capsys.readouterr()
    ident = ["identify", "--log", str(log), "--gait", *GAIT, "--known", "m=0.429", "--known", "L=0.1785"]
    ident += ["--known", f"com_z={com['com_z']}"]  # the offset along the thrust line (docs/identification.md)
    assert main([*ident, "--out", str(veh), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    from tiltcas.model.params import Vehicle

    v, est = Vehicle(), d["parameters"]
    for key, attr, rel in (("Kf", "Kf", 0.06), ("Km", "Km", -0.05)):
        assert est[key]["status"] == "estimated"
        assert est[key]["value"] == pytest.approx(getattr(v, attr) * (1 + rel), rel=0.02), key
    for key in ("com_x", "com_y"):  # across the thrust: within 0.05 mm
        assert est[key]["value"] == pytest.approx(com[key], abs=5e-5), key
    atlas = ["atlas", "--robust", "4", "--spread", "from-file", "--vehicle", str(veh), "--family", "equal"]
    atlas += ["--resolution", "0.5", "--start", "trim", "--law", "indi", "--out", str(tmp_path / "robust")]
    assert main([*atlas, "--no-figures", "--no-store", "--no-progress", "--backend", "sx", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["config"]["law"]["name"] == "indi"
    assert set(r["spread"]) >= {"Kf", "Km"} and all(0 < s < 0.1 for s in r["spread"].values())
    assert np.mean([c["mean_fraction"] for c in r["cases"]]) > 0.5
