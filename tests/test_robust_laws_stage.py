"""The robust-laws stage's RotorPy rows: resumable flights, and claims built from their outcomes."""

from __future__ import annotations

import json

import pytest

from tiltcas.experiments import robust_laws as rl
from tiltcas.experiments.robust_laws_claims import CLAIMS, LAWS, LawsContext
from tiltcas.model.laws import ControlLaw, default_gains
from tiltcas.model.params import GAIT_1, GAIT_2


def _outcome(stable: bool, t: float | None = None) -> dict:
    return {
        "stable": stable,
        "reason": "stable" if stable else "attitude_limit",
        "t_fail": t,
        "detail": "" if stable else "phi = 1.58 rad (limit 1.5708)",
        "seconds": 1.0,
    }


def _ctx(rotorpy, gaits=("Gait 1", "Gait 2")) -> LawsContext:
    gains = {law: "g" for law, _ in LAWS}
    return LawsContext({}, {}, gains, 16, 20, 0.5, False, rotorpy, gaits, 250.0)


def test_rotorpy_claims_follow_the_outcomes():
    rp = {
        "paper": [_outcome(False, 3.36), _outcome(False, 3.8)],
        "integral": [_outcome(True), _outcome(False, 6.6)],
        "indi": [_outcome(True), _outcome(True)],
        "integral_tuned": [_outcome(True), _outcome(True)],
    }
    claims = {c.key: c for c in CLAIMS.evaluate(_ctx(rp))}
    assert [claims[f"laws-{n}"].verdict for n in (17, 18, 19, 20)] == [
        "differs",
        "differs",
        "reproduced",
        "reproduced",
    ]
    c = claims["laws-18"]
    assert c.numbers["stable"] == [True, False]
    assert "Gait 2 attitude_limit at t = 6.60 s" in c.ours
    assert "Gaits" not in c.claim and "Gait 1 and Gait 2 are stable" in c.claim
    # A stage that could not fly RotorPy has no RotorPy rows (and its report says why).
    assert not any(c.key in {"laws-17", "laws-18"} for c in CLAIMS.evaluate(_ctx(None)))


def test_quick_rows_name_one_gait():
    rp = {law: [_outcome(True)] for law, _ in LAWS}
    c = {c.key: c for c in CLAIMS.evaluate(_ctx(rp, ("Gait 1",)))}["laws-19"]
    assert "Gait 1 is stable" in c.claim and c.verdict == "reproduced"


def test_rotorpy_rows_resume_and_refly_a_changed_job(tmp_path, monkeypatch):
    calls = []

    def fake(job):
        calls.append(job)
        return _outcome(job[0].name == "indi")

    monkeypatch.setattr(rl, "_rotorpy_flight", fake)
    cache = tmp_path / "store" / "rp.json"
    jobs = {
        "indi/Gait 1": (ControlLaw("indi"), default_gains("indi")[0], tuple(GAIT_1)),
        "paper/Gait 2": (ControlLaw(), default_gains("paper")[0], tuple(GAIT_2)),
    }
    first = rl.rotorpy_rows(jobs, cache)
    assert len(calls) == 2 and first["indi/Gait 1"]["stable"] and not first["paper/Gait 2"]["stable"]
    assert set(json.loads(cache.read_text())) == set(jobs)
    assert rl.rotorpy_rows(jobs, cache) == first and len(calls) == 2  # nothing flown again
    jobs["indi/Gait 1"] = (ControlLaw("indi", cutoff=4.0), default_gains("indi")[0], tuple(GAIT_1))
    rl.rotorpy_rows(jobs, cache)
    assert len(calls) == 3 and calls[-1][0].cutoff == pytest.approx(4.0)  # only the changed job
