"""Claims beyond the paper state their configuration and name a capability as their source.

A reader sees "Gait 1 is stable" twice in the report: claim 18 (the paper's gains, differs)
and the vehicle stage's claims (gains (3, 3, 1), reproduced). The statements must say what
was flown so that they cannot be read as one statement with two verdicts, and no source may
point at the project's tracker ("issue 14") instead of something a reader can look up.
"""

import re

from tiltcas.allocation.cbf_qp import CbfLimits
from tiltcas.experiments import allocation_claims, dynamic_gaits
from tiltcas.experiments.allocation_claims import AllocationContext
from tiltcas.experiments.dynamic_gaits import DynamicGaitsContext

ISSUE = re.compile(r"\bissue\s*\d+", re.IGNORECASE)


def _flight_row(gait, gains, alloc, verdict="stable", cause=None):
    return {
        "gait": gait,
        "gains": gains,
        "allocation": alloc,
        "verdict": verdict,
        "cause": cause,
        "t_fail": 4.5 if verdict != "stable" else None,
        "min_s_varpi": 300.0,
        "qp_steps": 10,
    }


def _cmp_row(controller, alloc, start):
    return {
        "controller": controller,
        "allocation": alloc,
        "start": start,
        "verdict": "stable",
        "cause": None,
        "t_fail": None,
        "settling_time": 3.0,
        "peak_attitude_error": 0.1,
        "peak_z_error": 0.01,
        "bound_activity": {"fraction": 0.0, "min_s_varpi": 300.0},
    }


def _allocation_claims():
    rows = [
        _flight_row(g, gains, a, *(("unstable", "sign_change") if (g, a) == ("Gait 2", "exact") else ()))
        for g in ("Gait 1", "Gait 2")
        for gains in ("paper", "hurwitz")
        for a in ("exact", "cbf-qp")
    ]
    tri = [{"points": 5, "stable_exact": 3, "stable_cbf_qp": 3, "gained": 0, "lost": 0}]
    pairs = [("gait1", "exact"), ("gait1", "cbf-qp"), ("gait2", "exact"), ("gait2", "cbf-qp")]
    pairs.append(("oafl_qp", "qp"))
    cmp = [_cmp_row(c, a, s) for s in ("paper", "perturbed") for c, a in pairs]
    ctx = AllocationContext(rows, tri, CbfLimits(), False, cmp, 6.0)
    return {c.key.split(":")[-1]: c for c in allocation_claims.CLAIMS.evaluate(ctx)}


def test_allocation_claims_name_gains_start_plant_and_the_filter_as_source():
    claims = _allocation_claims()
    beyond = {k: c for k, c in claims.items() if c.source.startswith("not in the paper")}
    assert len(beyond) == 3, sorted(claims)
    for c in claims.values():
        assert not ISSUE.search(c.claim + " " + c.source), c.claim
    for c in beyond.values():
        assert "cbf-qp safety filter" in c.source
        assert "start" in c.claim and "idealised plant" in c.claim and "gains" in c.claim
    tri = next(c for c in beyond.values() if "widen" in c.claim)
    assert "gains (3, 3, 1) from the paper start" in tri.claim
    task = next(c for c in beyond.values() if "speed band" in c.claim)
    assert "from the paper and perturbed starts" in task.claim and "(paper gains)" in task.claim


def test_dynamic_gait_claim_names_the_gait_law_gains_and_start():
    from tiltcas.track.tracker import HURWITZ_GAINS

    row = {
        "controller": "gait_position",
        "task": "circle",
        "max_abs_alpha_dot": 1.0,
        "max_abs_attitude": 0.0,
        "verdict": "stable",
        "rms_position_error": 0.1,
    }
    (c,) = dynamic_gaits.CLAIMS.evaluate(DynamicGaitsContext([row], 1.0, True))
    g = HURWITZ_GAINS
    assert f"gains ({g.kp1[0]:g}, {g.kp2[0]:g}, {g.kp3[0]:g}) from the hover trim" in c.claim
    assert "position gait law" in c.claim and "idealised plant" in c.claim
    assert not ISSUE.search(c.claim + c.source)


def test_no_stage_title_or_claim_literal_cites_an_issue_number():
    """Every string a reader sees in the report layer: no 'issue 13' left in experiments/ or report/."""
    from pathlib import Path

    import tiltcas

    root = Path(tiltcas.__file__).parent
    found = [
        f"{p.relative_to(root)}:{i}"
        for sub in ("experiments", "report")
        for p in sorted((root / sub).rglob("*"))
        if p.is_file() and p.suffix in (".py", ".md", ".j2", ".txt", ".html")
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if ISSUE.search(line)
    ]
    assert found == []
