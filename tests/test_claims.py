"""The claim registry: verdict rule for configurations, keys, validation, JSON round trip."""

import json

import pytest

from tiltcas.report.claims import (
    VERDICTS,
    Claim,
    ClaimRegistry,
    Configuration,
    StageResult,
    count_verdicts,
    first_sentence,
)


def _row(name, verdict, ours="x = 1", reason=""):
    return Configuration(
        name, ours, f"config {name}", verdict, reason or ("" if verdict == "reproduced" else "why")
    )


def test_report_reexports_the_registry_types():
    import tiltcas.report as report

    assert report.Claim is Claim and report.StageResult is StageResult and report.VERDICTS == VERDICTS


def test_verdict_is_the_primary_configuration_s():
    rows = [_row("paper", "differs", "3/20", "the gains"), _row("hurwitz", "reproduced", "19/20")]
    c = Claim.from_configurations("claim", "Section 6.2", rows)
    assert c.verdict == "differs" and c.ours == "3/20" and c.reason == "the gains"
    assert [r.name for r in c.configurations] == ["paper", "hurwitz"]
    assert "hurwitz: reproduced" in c.headline
    # The primary may be named; it moves first and decides the verdict.
    c2 = Claim.from_configurations("claim", "Section 6.2", rows, primary="hurwitz")
    assert c2.verdict == "reproduced" and c2.configurations[0].name == "hurwitz"
    assert c2.config.startswith("hurwitz: ")
    with pytest.raises(ValueError, match="primary = 'nope'"):
        Claim.from_configurations("claim", "s", rows, primary="nope")
    with pytest.raises(ValueError, match="no configuration"):
        Claim.from_configurations("claim", "s", [])


def test_counts_are_claims_not_configurations():
    rows = [_row("a", "reproduced"), _row("b", "differs"), _row("c", "differs")]
    claims = [Claim.from_configurations("one", "s", rows), Claim("two", "s", "o", "c", "differs", "r")]
    assert count_verdicts(claims) == {"claims": 2, "reproduced": 1, "differs": 1}


def test_validation():
    with pytest.raises(ValueError, match="verdict = 'maybe'"):
        Claim("c", "s", "o", "cfg", "maybe")
    with pytest.raises(ValueError, match="differs but gives no reason"):
        Claim("c", "s", "o", "cfg", "differs", "  ")
    with pytest.raises(ValueError, match="configuration 'x' differs"):
        Configuration("x", "o", "cfg", "differs")
    with pytest.raises(TypeError, match="Configuration objects"):
        Claim("c", "s", "o", "cfg", "reproduced", configurations=({"name": "x"},))


def test_registry_keys_order_none_and_type_checks():
    reg = ClaimRegistry("demo")

    @reg.register
    def first(ctx):
        return Claim("first", "s", f"{ctx['x']}", "cfg", "reproduced" if ctx["x"] > 0 else "differs", "neg")

    @reg.register
    def skipped(ctx):
        return None  # not computed in this run

    @reg.register
    def keyed(ctx):
        return Claim("keyed", "s", "o", "cfg", "reproduced", key="custom")

    assert reg.keys == ("first", "skipped", "keyed") and len(reg) == 3
    claims = reg.evaluate({"x": 2})
    assert [c.key for c in claims] == ["first", "custom"]
    assert reg.evaluate({"x": -1})[0].verdict == "differs"  # the verdict follows the number
    assert [c.key for c in reg.evaluate({"x": 1}, only=["keyed"])] == ["custom"]
    with pytest.raises(ValueError, match="unknown claims"):
        reg.evaluate({"x": 1}, only=["nope"])
    with pytest.raises(ValueError, match="registered twice"):
        reg.register(first)

    @reg.register
    def bad(ctx):
        return "not a claim"

    with pytest.raises(TypeError, match="'bad' returned str"):
        reg.evaluate({"x": 1})


def test_json_round_trip():
    c = Claim.from_configurations(
        "claim", "src", [_row("p", "differs"), _row("q", "reproduced")], key="k", numbers={"n": [1, 2]}
    )
    d = json.loads(json.dumps(c.to_dict()))
    assert d["headline"] == c.headline and d["configurations"][1]["name"] == "q"
    back = Claim.from_dict(d)
    assert back == c and back.numbers == {"n": [1, 2]}


def test_numbers_are_plain_json():
    import numpy as np

    c = Claim("c", "s", "o", "cfg", "reproduced", numbers={"sign": np.int64(-1), "x": np.array([1.5, 2.0])})
    d = json.loads(json.dumps(c.to_dict()))
    assert d["numbers"] == {"sign": -1, "x": [1.5, 2.0]}


def test_first_sentence():
    assert first_sentence("Typo in the print: x. More text.") == "Typo in the print: x"
    assert (
        first_sentence("as printed (Eq. (13) cannot use it); next") == "as printed (Eq. (13) cannot use it)"
    )
    assert first_sentence("see Figs. 2-9, e.g. here. Then") == "see Figs. 2-9, e.g. here"
    assert first_sentence("det 1.5e-12 is small. Next") == "det 1.5e-12 is small"
    long = "word " * 100
    s = first_sentence(long, limit=40)
    assert len(s) <= 44 and s.endswith("...")


def _tilt_run(start, integrator, rate, alpha):
    from types import SimpleNamespace

    import numpy as np

    m = SimpleNamespace(max_abs_alpha=alpha, max_abs_alpha_dot=rate, tilt_travel=alpha)
    flight = SimpleNamespace(alpha=np.full((3, 4), alpha))
    return SimpleNamespace(controller="oafl", start=start, integrator=integrator, metrics=m, flight=flight)


def test_tilt_claim_wording_follows_both_integrators():
    """Fig. 27: one claim, paper start first; the reason quotes both integrators' rates."""
    from tiltcas.experiments.overactuated_claims import CLAIMS, FAST_TILT_RATE, OAContext

    runs = [
        _tilt_run("paper", "rk4", 0.0, 0.0),
        _tilt_run("paper", "cvodes", 44.0, 2e-7),  # round-off: a fast rate at a tiny tilt
        _tilt_run("perturbed", "rk4", 30.0, 0.4),
        _tilt_run("perturbed", "cvodes", 35.0, 0.4),
    ]
    (c,) = CLAIMS.evaluate(OAContext(runs, 6.0), only=["tilt_over_rapid"])
    assert [k.name for k in c.configurations] == ["paper start", "perturbed start"]
    assert c.verdict == "differs" and c.configurations[1].verdict == "reproduced"
    assert (
        f"not above {FAST_TILT_RATE:g} rad/s with both integrators (RK4 0 rad/s, CVODES 44 rad/s)" in c.reason
    )
    assert "round-off" in c.reason and "perturbed start: reproduced" in c.headline
