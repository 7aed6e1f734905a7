"""Conditions (17), (19): CasADi expansion against sympy, the det(Delta) identity, the print."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tiltcas.cli import main as cli_main
from tiltcas.conditions import derived as C
from tiltcas.conditions import expansion as E
from tiltcas.conditions import printed as CP
from tiltcas.errors import ParameterError
from tiltcas.model.feedback import build_feedback
from tiltcas.model.params import Vehicle

sympy = pytest.importorskip("sympy")

VEH = Vehicle()
#: Tolerances, named.
TOL = {"coef_rel": 1e-10, "det_rel": 1e-11, "residual": 1e-12}


# ---------------------------------------------------------------- independent reference (sympy)
def _sympy_det():
    """det of Eq. (18) typed independently from Eqs. (2), (3), (5), in the trig symbols."""
    s = sympy.symbols("s1:5")
    c = sympy.symbols("c1:5")
    sf, cf, st, ct = sympy.symbols("sphi cphi stheta ctheta")
    a, b = sympy.symbols("a b", positive=True)  # a = L Kf, b = Km
    tau = sympy.Matrix(
        [
            [0, a * c[1] - b * s[1], 0, -a * c[3] + b * s[3]],
            [a * c[0] + b * s[0], 0, -a * c[2] - b * s[2], 0],
            [a * s[0] - b * c[0], -a * s[1] - b * c[1], a * s[2] - b * c[2], -a * s[3] - b * c[3]],
        ]
    )
    F = sympy.Matrix([[0, s[1], 0, -s[3]], [s[0], 0, -s[2], 0], [-c[0], c[1], -c[2], c[3]]])  # F / Kf
    row = sympy.Matrix([[-st, sf * ct, cf * ct]]) * F  # [0 0 1] W_R, Eq. (2)
    M = tau.col_join(row)
    det = sympy.expand(M.det(method="berkowitz"))
    gens = (*s, *c, sf, cf, st, ct)
    poly = sympy.Poly(det, *gens)
    return poly, gens, a, b


@pytest.fixture(scope="module")
def sym():
    poly, gens, a, b = _sympy_det()
    names = [str(g) for g in gens]
    terms = {}
    for monom, coef in poly.terms():
        factors = [names[i] for i, e in enumerate(monom) for _ in range(e)]
        terms[E.monomial_name(E.parse_monomial("*".join(factors)))] = coef
    return terms, a, b


def _num(expr, a, b):
    return float(expr.subs({a: VEH.L * VEH.Kf, b: VEH.Km}))


def test_expansion_matches_sympy(sym):
    terms, a, b = sym
    norm = _num(terms["c1*c2*c3*s4*stheta"], a, b)
    derived = C.condition_17(VEH)
    assert {t.monomial for t in derived.terms} == set(terms)
    for t in derived.terms:
        ref = _num(terms[t.monomial], a, b) / norm
        assert t.coefficient == pytest.approx(ref, rel=TOL["coef_rel"], abs=1e-14)


def test_symbolic_meanings_match_sympy(sym):
    terms, a, b = sym
    rho = sympy.Symbol("rho", positive=True)
    norm = terms["c1*c2*c3*s4*stheta"]
    meanings = C.coefficient_meanings(VEH)
    assert (
        sympy.simplify(
            sympy.sympify(meanings["_normaliser"].replace("^", "**"), locals={"L": a, "Kf": 1, "Km": b})
            - norm
        )
        == 0
    )
    for mono, expr in terms.items():
        mine = sympy.sympify(meanings[mono].replace("^", "**"), locals={"rho": rho})
        assert sympy.simplify(mine.subs(rho, a / b) - expr / norm) == 0, mono


def test_hover_is_restriction_and_matches_sympy(sym):
    terms, a, b = sym
    e19 = C.condition_19(VEH)
    restricted = C.condition_17(VEH).restrict({4: 0.0, 5: 0.0})
    # Eq. (19) normalisation (c1 c2 c3 c4 -> 4) equals Eq. (17)'s: the same scale 2 (L Kf)^2 Km.
    assert e19.scale == pytest.approx(C.condition_17(VEH).scale, rel=1e-12)
    assert {t.monomial for t in restricted.terms} == {t.monomial for t in e19.terms}
    norm = _num(terms["c1*c2*c3*c4*cphi*ctheta"], a, b) / 4.0
    for t in e19.terms:
        assert restricted.coefficient(t.monomial) == pytest.approx(t.coefficient, rel=1e-12)
        ref = _num(terms[t.monomial + "*cphi*ctheta"], a, b) / norm
        assert t.coefficient == pytest.approx(ref, rel=TOL["coef_rel"])


def test_expansion_reproduces_casadi_det_at_random_points():
    e = C.condition_17(VEH)
    fn = C.build_conditions(VEH).det_reduced
    rng = np.random.default_rng(7)
    pts = rng.uniform(-3, 3, size=(40, 6))
    ref = np.array([float(fn(p)) for p in pts]) / e.scale
    assert np.max(np.abs(e.evaluate(pts) - ref)) < TOL["residual"] * e.abs_sum()


def test_expansion_rejects_a_function_of_higher_degree():
    with pytest.raises(RuntimeError, match="not of degree"):
        E.expand(lambda pts: np.sin(2 * pts[0]) * np.cos(pts[1]), 2)
    e = E.expand(lambda pts: 3 * np.sin(pts[0]) * np.cos(pts[1]) - 0.5 + np.cos(pts[1]), 2)
    assert {t.monomial: t.coefficient for t in e.terms} == pytest.approx({"s1*c2": 3.0, "1": -0.5, "c2": 1.0})


def _m18_numpy(alpha, phi, theta):
    """Eq. (18) typed from the print with numpy (independent of tiltcas.model.dynamics)."""
    s, c = np.sin(alpha), np.cos(alpha)
    a, b = VEH.L * VEH.Kf, VEH.Km
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    return np.array(
        [
            [0, a * c[1] - b * s[1], 0, -a * c[3] + b * s[3]],
            [a * c[0] + b * s[0], 0, -a * c[2] - b * s[2], 0],
            [a * s[0] - b * c[0], -a * s[1] - b * c[1], a * s[2] - b * c[2], -a * s[3] - b * c[3]],
            [
                ct * sf * s[0] - ct * cf * c[0],
                -st * s[1] + ct * cf * c[1],
                -ct * sf * s[2] - ct * cf * c[2],
                st * s[3] + ct * cf * c[3],
            ],
        ]
    )


def test_det_delta_identity_at_random_points():
    law = build_feedback(VEH)
    rng = np.random.default_rng(11)
    ix, iy, iz = VEH.inertia
    for _ in range(25):
        x = rng.normal(size=16)
        x[0:2] = rng.uniform(-1.4, 1.4, 2)
        x[12:16] = rng.choice([-1, 1], 4) * rng.uniform(20, 900, 4)
        alpha = rng.uniform(-3, 3, 4)
        d = np.linalg.det(np.asarray(law.decoupling(x, alpha)[0]))
        k = 16 * VEH.Kf * abs(np.prod(x[12:16])) / (ix * iy * iz * VEH.m)
        assert d == pytest.approx(k * np.linalg.det(_m18_numpy(alpha, x[0], x[1])), rel=TOL["det_rel"])
    chk = C.identity_check(VEH, n_points=10)
    assert chk.max_rel_error_det < TOL["det_rel"]
    assert chk.max_rel_error_matrix < 1e-13
    assert chk.max_coefficient_difference < 1e-9


def test_zero_propeller_speed_makes_delta_singular():
    law = build_feedback(VEH)
    x = np.zeros(16)
    x[12:16] = [-300.0, 0.0, -300.0, 300.0]
    delta = np.asarray(law.decoupling(x, [0.1, 0.2, -0.1, 0.3])[0])
    assert np.allclose(delta[:, 1], 0.0)
    assert float(C.build_conditions(VEH).factor(x[12:16])) == 0.0


# ---------------------------------------------------------------- the print
def _printed_mismatches(printed, terms, a, b, norm_mono, norm_val, hover):
    """Printed monomials that disagree with sympy's coefficient (plain lookup, no pairing)."""
    norm = _num(terms[norm_mono], a, b) / norm_val
    bad = set()
    for t in printed.terms:
        key = t.monomial + ("*cphi*ctheta" if hover else "")
        ref = _num(terms[key], a, b) / norm if key in terms else 0.0
        if abs(ref - t.coefficient) > t.tolerance:
            bad.add(t.monomial)
    return bad


def test_comparison_with_print_flags_exactly_the_terms_sympy_disagrees_with(sym):
    terms, a, b = sym
    printed = CP.load_printed()
    for eq, hover, mono, val in (
        ("17", False, "c1*c2*c3*s4*stheta", 1.0),
        ("19", True, "c1*c2*c3*c4*cphi*ctheta", 4.0),
    ):
        derived = C.condition_19(VEH) if hover else C.condition_17(VEH)
        disc = CP.compare(printed[eq], derived)
        flagged = {d.printed.monomial for d in disc if d.printed is not None}
        assert flagged == _printed_mismatches(printed[eq], terms, a, b, mono, val, hover)
        for d in disc:
            if d.derived is not None:  # what the derivation has instead is sympy's term
                ref = _num(terms[d.derived.monomial + ("*cphi*ctheta" if hover else "")], a, b)
                assert d.derived.coefficient == pytest.approx(ref / (_num(terms[mono], a, b) / val), rel=1e-9)
    # The print of Eq. (17) has as many terms as the derivation; (19) agrees term by term.
    assert len(printed["17"].terms) == len(C.condition_17(VEH).terms)
    assert CP.compare(printed["19"], C.condition_19(VEH)) == []


def _corrupt(tmp_path, edit):
    raw = json.loads((Path(CP.__file__).parent / "data" / "printed_conditions.json").read_text())
    edit(raw["eq17"]["groups"])
    p = tmp_path / "corrupt.json"
    p.write_text(json.dumps(raw))
    return CP.compare(CP.load_printed(p)["17"], C.condition_17(VEH))


def _key(d):
    return (d.kind, d.printed and d.printed.monomial, d.derived and d.derived.monomial)


CORRUPTIONS = {
    "coefficient": (lambda g: g[9].update(coefficient="+5.529"), ("coefficient", "c1*c2*c3*s4*cphi*ctheta")),
    "rounding": (lambda g: g[14].update(coefficient="+0.9717"), ("coefficient", "c1*c2*s3*s4*cphi*ctheta")),
    "sign": (lambda g: g[1].update(coefficient="+1.000"), ("sign", "c1*s2*c3*c4*stheta")),
    "dropped": (lambda g: g[2].update(terms=["+c1*c2*s4*stheta"]), ("missing_factor", "c1*c2*s4*stheta")),
    "extra_factor": (
        lambda g: g[0].update(terms=["+c1*c2*c3*s4*cphi*stheta"]),
        ("extra_factor", "c1*c2*c3*s4*cphi*stheta"),
    ),
    "swapped": (lambda g: g[3].update(terms=["+c1*s2*s3*c4*ctheta"]), ("wrong_factor", "c1*s2*s3*c4*ctheta")),
    "deleted": (lambda g: g.pop(5), ("missing_term", None)),
    "added": (
        lambda g: g.append({"coefficient": "+3.000", "terms": ["+s1*s2*s3*s4*stheta"]}),
        ("extra_term", "s1*s2*s3*s4*stheta"),
    ),
}


@pytest.mark.parametrize("name", sorted(CORRUPTIONS))
def test_corrupted_transcription_is_caught(tmp_path, name):
    edit, (kind, printed_mono) = CORRUPTIONS[name]
    base = {_key(d) for d in CP.compare(CP.load_printed()["17"], C.condition_17(VEH))}
    new = [d for d in _corrupt(tmp_path, edit) if _key(d) not in base]
    assert len(new) == 1, [d.describe() for d in new]
    assert new[0].kind == kind
    assert (new[0].printed.monomial if new[0].printed else None) == printed_mono


def test_rounding_within_print_precision_is_not_flagged(tmp_path):
    base = {_key(d) for d in CP.compare(CP.load_printed()["17"], C.condition_17(VEH))}
    new = [d for d in _corrupt(tmp_path, lambda g: g[2].update(coefficient="-2.88")) if _key(d) not in base]
    assert new == []


def test_bad_monomials_and_files():
    with pytest.raises(ParameterError, match="x1"):
        E.parse_monomial("c1*x1")
    with pytest.raises(ParameterError, match="at most one factor"):
        E.parse_monomial("c1*s1")
    with pytest.raises(ParameterError, match="readable JSON"):
        CP.load_printed("/nonexistent/printed.json")


def test_cli_conditions_json(capsys):
    assert cli_main(["conditions", "--json", "--no-meanings"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"terms", "discrepancies", "identity", "normalisation"}
    mono = {t["monomial"]: t["coefficient"] for t in out["terms"]}
    assert mono["c1*c2*c3*s4*stheta"] == pytest.approx(1.0, abs=1e-12)
    for d in out["discrepancies"]:
        assert set(d) == {"printed", "derived", "kind"}
        for side in ("printed", "derived"):
            if d[side] is not None:
                assert all(f in E.FACTOR_NAMES for f in d[side]["monomial"].split("*"))
    assert cli_main(["conditions", "--hover", "--json", "--no-meanings"]) == 0
    hover = json.loads(capsys.readouterr().out)
    assert {t["monomial"]: t["coefficient"] for t in hover["terms"]}["c1*c2*c3*c4"] == pytest.approx(4.0)


def test_cli_conditions_bad_file_exits_2(capsys):
    assert cli_main(["conditions", "--printed", "/nonexistent.json"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nonexistent" in err


@pytest.mark.slow
def test_stage_writes_figures_2_to_13(tmp_path, reproduced_quick, monkeypatch):
    import json
    from pathlib import Path

    import matplotlib.figure

    from tiltcas.experiments import conditions as stage
    from tiltcas.report.claims import Claim

    # The shared ``reproduce --quick`` run rendered every figure; a real PNG/PDF is there.
    written = {p.name: p for p in reproduced_quick.iterdir() if p.suffix in (".png", ".pdf")}
    for n in range(2, 14):
        for ext in (".png", ".pdf"):
            hits = [p for k, p in written.items() if k.startswith(f"fig{n:02d}_") and k.endswith(ext)]
            assert hits and all(p.stat().st_size > 1000 for p in hits), (n, ext)
    # A second run of the stage recomputes everything; only the rendering is skipped (it is
    # most of the stage's time and the figures were checked above): savefig touches its file.
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda self, fname, *a, **k: Path(fname).touch())
    res = stage.run(tmp_path, quick=True)
    names = {p.name for p in res.figures}
    assert {n for n in names if n.startswith("fig")} <= set(written)
    for n in range(2, 14):
        assert any(x.startswith(f"fig{n:02d}_") and x.endswith(".png") for x in names), n
        assert any(x.startswith(f"fig{n:02d}_") and x.endswith(".pdf") for x in names), n
    assert all(p.exists() for p in res.figures + res.data)
    by_source = {c.source: c for c in res.claims}
    # The stage's verdict on Eq. (17) follows the comparison, whatever it finds.
    n_disc = len(CP.compare(CP.load_printed()["17"], C.condition_17(VEH)))
    assert by_source["Eq. (17)"].verdict == ("differs" if n_disc else "reproduced")

    # Same inputs, same claims (no run time in them): the shared ``reproduce --quick`` run
    # made the same stage in another directory, in another order of stages.
    def as_json(c: Claim) -> dict:
        return json.loads(json.dumps(c.to_dict(), default=str))

    shared = {
        (d["claim"], d["source"]): d for d in json.loads((reproduced_quick / "claims.json").read_text())
    }
    assert len(res.claims) >= 5
    for c in res.claims:
        d = as_json(c)
        assert (d["claim"], d["source"]) in shared, d["claim"]
        other = shared[d["claim"], d["source"]]
        assert {k: v for k, v in d.items() if k != "key"} == {k: v for k, v in other.items() if k != "key"}


OTHER_VEHICLE = Vehicle(L=0.31, Kf=3.1e-5, Km=7.7e-7, inertia=(0.02, 0.03, 0.05), m=1.7)


@pytest.mark.parametrize("vehicle", [Vehicle(), OTHER_VEHICLE])
def test_mirror_symmetries_of_the_conditions(vehicle):
    checks = C.symmetry_check(vehicle)
    assert [c.name for c in checks] == [s[0] for s in C.SYMMETRIES]
    for c in checks:
        assert c.holds and c.difference_17 <= 1e-12 and c.difference_19 <= 1e-12, c
    # Independently of the expansions: the CasADi det of Eq. (18) at random angles.
    det = C.build_conditions(vehicle).det_reduced
    rng = np.random.default_rng(11)
    for _ in range(200):
        a = rng.uniform(-1.5, 1.5, 6)
        ref = float(det(a))
        for _, perm, negate in C.SYMMETRIES:
            b = a[list(perm)].copy()
            b[list(negate)] *= -1
            assert float(det(b)) == pytest.approx(ref, rel=1e-12, abs=1e-14 * abs(ref))


def test_near_symmetries_are_not_symmetries():
    """The check can fail: other exchanges, or an exchange without its attitude flip."""
    e17, e19 = C.condition_17(), C.condition_19()
    assert e19.substituted((1, 0, 2, 3)).difference(e19) > 0.1  # alpha1 <-> alpha2
    assert e17.substituted((2, 1, 0, 3, 4, 5)).difference(e17) > 0.1  # alpha1 <-> alpha3, phi kept
    assert e17.substituted((0, 3, 2, 1, 4, 5)).difference(e17) > 0.1  # alpha2 <-> alpha4, theta kept


def test_substituted_expansion_evaluates_as_the_substitution():
    e = C.condition_17()
    rng = np.random.default_rng(5)
    x = rng.uniform(-2, 2, (50, 6))
    perm, negate = (3, 0, 5, 1, 2, 4), (1, 4)
    y = x[:, list(perm)].copy()
    y[:, list(negate)] *= -1
    np.testing.assert_allclose(e.substituted(perm, negate).evaluate(x), e.evaluate(y), rtol=1e-12, atol=1e-12)
    with pytest.raises(ParameterError, match="perm"):
        e.substituted((0, 0, 1, 2, 3, 4))


def test_symmetry_consequences_for_the_figures():
    """Figs. 2-9: each surface is symmetric about alpha2 = alpha4; in Fig. 6 (alpha1 = -alpha3)
    the cases (a, -a) and (-a, a) have the same surface, so five cases give three surfaces."""
    from tiltcas.conditions.families import FAMILIES
    from tiltcas.conditions.regions import surface

    for fam in FAMILIES.values():
        for case in fam.cases():
            v = surface(case, n=41).values
            np.testing.assert_allclose(v, v.T, rtol=0, atol=1e-12 * np.abs(v).max())
    cases = FAMILIES["negative"].cases()
    values = [surface(c, n=41).values for c in cases]
    distinct: list[np.ndarray] = []
    for v in values:
        if not any(np.allclose(v, w, rtol=0, atol=1e-12) for w in distinct):
            distinct.append(v)
    assert len(cases) == 5 and len(distinct) == 3
    np.testing.assert_allclose(values[0], values[4], rtol=0, atol=1e-12)  # (-1.4, 1.4) and (1.4, -1.4)
