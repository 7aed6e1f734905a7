"""The vehicle stage's claims registry (keys vehicle-1 .. vehicle-15), on hand-made outcomes."""

from types import SimpleNamespace

from tiltcas.experiments.vehicle_claims import CLAIMS, CONDITIONS, ConditionResult, VehicleContext
from tiltcas.report.claims import ClaimRegistry


def _out(stable, reason="stable", t_fail=None, detail=""):
    return SimpleNamespace(stable=stable, reason=reason, t_fail=t_fail, detail=detail)


def _context():
    ok = [_out(True)]
    ideal = ConditionResult("idealised vehicle (the paper's model)", ok, ok, 3, 4, [])
    conds = {k: ConditionResult(label, ok, ok, 3, 4, [], 0, 0, 10) for k, label in CONDITIONS}
    # (d): one of two variants of Gait 2 fails, and one case leaves the triangle
    fail = _out(False, "sign_change", 4.63, "varpi_3 changed sign")
    conds["d"] = ConditionResult(
        CONDITIONS[3][1], ok * 2, [_out(True), fail], 2, 3, ["case X: 1/3"], 2, 1, 10
    )
    return VehicleContext(ideal, conds, n_cases=4, step=0.5)


def test_fifteen_claims_with_the_stage_keys_in_report_order():
    assert isinstance(CLAIMS, ClaimRegistry) and len(CLAIMS) == 15
    claims = CLAIMS.evaluate(_context())
    assert [c.key for c in claims] == [f"vehicle-{i}" for i in range(1, 16)]
    for i, (_, label) in enumerate(CONDITIONS):
        g1, g2, tri = claims[3 * i : 3 * i + 3]
        setup = f"with gains (3, 3, 1) from the paper start, {label}"
        assert g1.claim == f"Gait 1 is stable on a real vehicle {setup}"
        assert g2.claim == f"Gait 2 is stable on a real vehicle {setup}"
        assert tri.claim.startswith("All cases but (alpha1, alpha3) = (0.2, 0.4)")
        assert tri.claim.endswith(setup)
        assert g1.source.startswith("Section 6.1") and tri.source.startswith("Section 6.2")
        assert "real-vehicle plant" in g1.source and "issue" not in g1.source + tri.source


def test_the_statement_names_the_gains_and_start_flown():
    """Claim 18 (paper gains) and these claims must not read as one statement with two verdicts."""
    ctx = _context()
    other = VehicleContext(
        ctx.ideal, ctx.conditions, ctx.n_cases, ctx.step, gains=(1.0, 1.0, 1.0), start="trim"
    )
    c = CLAIMS.evaluate(other)[0]
    assert "with gains (1, 1, 1) from the trim start" in c.claim
    assert c.config.startswith(CONDITIONS[0][1] + "; trim start, gains (1, 1, 1), 20 s")


def test_verdicts_and_reasons_follow_the_numbers():
    claims = {c.key: c for c in CLAIMS.evaluate(_context())}
    assert (
        claims["vehicle-1"].verdict == "reproduced"
        and claims["vehicle-1"].ours == "stable on 1/1 plant variant"
    )
    assert claims["vehicle-3"].verdict == "reproduced"  # agree 4/4
    g1, g2, tri = claims["vehicle-10"], claims["vehicle-11"], claims["vehicle-12"]
    assert g1.verdict == "reproduced" and g1.ours == "stable on 2/2 plant variants"
    assert g2.verdict == "differs"
    assert g2.ours == "stable on 1/2 plant variants; sign_change at t = 4.63 s (varpi_3 changed sign)"
    assert "sign_change at t = 4.63 s" in g2.reason and "idealised vehicle gives: stable on 1/1" in g2.reason
    assert tri.verdict == "differs" and tri.ours.startswith("2/4 cases stable on the whole triangle")
    assert "2 of 10 grid gaits lose stability and 1 gain it" in tri.reason and "case X: 1/3" in tri.reason
    assert tri.numbers == {"contains": 2, "agree": 3, "cases": 4, "lost": 2, "gained": 1}


def test_a_condition_not_flown_gives_no_claim():
    ctx = _context()
    part = VehicleContext(ctx.ideal, {"a": ctx.conditions["a"]}, ctx.n_cases, ctx.step)
    assert [c.key for c in CLAIMS.evaluate(part)] == ["vehicle-1", "vehicle-2", "vehicle-3"]
