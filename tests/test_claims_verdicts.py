"""The report's verdicts against independent computations (issue 11, item 7).

Each test reads the claim objects the registry produced in the quick reproduce run
(``claims.json`` of the shared ``reproduced_quick`` fixture) and checks them against a
computation made here, independently of tiltcas: the determinant of Eq. (18) typed
from Eqs. (2), (3), (5) and expanded by sympy, and the print as transcribed in
``tiltcas/conditions/data/printed_conditions.json`` (the paper's text, not a result).
"""

from __future__ import annotations

import json
import math
from importlib import resources

import numpy as np
import pytest

from tiltcas.conditions.families import REGION_22, all_cases
from tiltcas.model.params import Vehicle
from tiltcas.report.claims import Claim

sympy = pytest.importorskip("sympy")

VEH = Vehicle()
#: Factor order of a canonical monomial (the test's own, independent of tiltcas.conditions.expansion).
ORDER = ["s1", "c1", "s2", "c2", "s3", "c3", "s4", "c4", "sphi", "cphi", "stheta", "ctheta"]


def _canon(factors) -> str:
    return "*".join(sorted(factors, key=ORDER.index))


@pytest.fixture(scope="module")
def claims(reproduced_quick) -> dict[str, Claim]:
    raw = json.loads((reproduced_quick / "claims.json").read_text())
    return {c["key"]: Claim.from_dict(c) for c in raw}


@pytest.fixture(scope="module")
def det18():
    """det of Eq. (18) in the trig symbols: {canonical monomial: float coefficient}."""
    s = sympy.symbols("s1:5")
    c = sympy.symbols("c1:5")
    sf, cf, st, ct = sympy.symbols("sphi cphi stheta ctheta")
    a, b = VEH.L * VEH.Kf, VEH.Km  # torque arm L Kf and drag Km
    tau = sympy.Matrix(
        [
            [0, a * c[1] - b * s[1], 0, -a * c[3] + b * s[3]],
            [a * c[0] + b * s[0], 0, -a * c[2] - b * s[2], 0],
            [a * s[0] - b * c[0], -a * s[1] - b * c[1], a * s[2] - b * c[2], -a * s[3] - b * c[3]],
        ]
    )
    F = sympy.Matrix([[0, s[1], 0, -s[3]], [s[0], 0, -s[2], 0], [-c[0], c[1], -c[2], c[3]]])
    M = tau.col_join(sympy.Matrix([[-st, sf * ct, cf * ct]]) * F)
    gens = (s[0], c[0], s[1], c[1], s[2], c[2], s[3], c[3], sf, cf, st, ct)
    poly = sympy.Poly(sympy.expand(M.det(method="berkowitz")), *gens)
    names = [str(g) for g in gens]
    return {
        _canon([names[i] for i, e in enumerate(monom) for _ in range(e)]): float(coef)
        for monom, coef in poly.terms()
        if abs(float(coef)) > 1e-300
    }


def _printed(eq: str) -> list[tuple[str, float, float]]:
    """(canonical monomial, coefficient, half a unit of the last digit) in printed order."""
    raw = json.loads(
        resources.files("tiltcas.conditions").joinpath("data/printed_conditions.json").read_text()
    )
    out = []
    for g in raw[f"eq{eq}"]["groups"]:
        text = g["coefficient"].strip()
        coef = float(text)
        half = 0.5 * 10.0 ** -len(text.split(".")[1]) * (1 + 1e-9)
        for m in g["terms"]:
            sign = -1.0 if m.strip().startswith("-") else 1.0
            out.append((_canon(m.strip().lstrip("+-").split("*")), sign * coef, half))
    return out


def _mismatches(printed, derived) -> list[int]:
    """1-based positions of printed terms whose monomial/coefficient the derivation lacks."""
    return [
        i for i, (m, coef, half) in enumerate(printed, 1) if m not in derived or abs(derived[m] - coef) > half
    ]


def test_eq19_reproduced(claims, det18):
    # Eq. (19): phi = theta = 0 (sphi = stheta = 0, cphi = ctheta = 1), normalised c1 c2 c3 c4 = 4.
    hover: dict[str, float] = {}
    for m, v in det18.items():
        f = m.split("*")
        if "sphi" in f or "stheta" in f:
            continue
        key = _canon([x for x in f if x not in ("cphi", "ctheta")])
        hover[key] = hover.get(key, 0.0) + v
    scale = hover["c1*c2*c3*c4"] / 4.0
    hover = {m: v / scale for m, v in hover.items() if abs(v / scale) > 1e-9}
    printed = _printed("19")
    assert _mismatches(printed, hover) == []  # independent: every printed term of (19) agrees
    assert {m for m, _, _ in printed} == set(hover)  # and the print lacks none
    c = claims["eq19_printed"]
    assert c.verdict == "reproduced"
    assert c.numbers["agree"] == c.numbers["printed_terms"] == len(printed) == 15
    assert c.numbers["misprints"] == []


def test_eq17_differs_in_exactly_the_misprinted_terms(claims, det18):
    scale = det18["c1*c2*c3*s4*stheta"]  # Eq. (17)'s normalisation: that term = 1
    derived = {m: v / scale for m, v in det18.items() if abs(v / scale) > 1e-9}
    printed = _printed("17")
    bad = _mismatches(printed, derived)
    assert bad == [9, 27]
    # 9th: s_theta printed where the derivation has c_theta, coefficient as printed.
    m9, c9, h9 = printed[8]
    fix9 = _canon([f if f != "stheta" else "ctheta" for f in m9.split("*")])
    assert "stheta" in m9.split("*") and abs(derived[fix9] - c9) <= h9
    # 27th: the factor s2 is missing.
    m27, c27, h27 = printed[26]
    fix27 = _canon([*m27.split("*"), "s2"])
    assert "s2" not in m27.split("*") and abs(derived[fix27] - c27) <= h27
    # The claim says the same, term by term.
    c = claims["eq17_printed"]
    assert c.verdict == "differs" and c.reason
    assert c.numbers["printed_terms"] == len(printed) and c.numbers["agree"] == len(printed) - 2
    ms = {m["position"]: m for m in c.numbers["misprints"]}
    assert sorted(ms) == bad
    assert ms[9]["kind"] == "wrong_factor" and _canon(ms[9]["derived"].split("*")) == fix9
    assert ms[27]["kind"] == "missing_factor" and _canon(ms[27]["derived"].split("*")) == fix27
    assert "9th" in c.summary and "27th" in c.summary


def _barycentric(n: int) -> np.ndarray:
    tri = np.array(REGION_22)
    pts = [
        (i * tri[0] + j * tri[1] + (n - i - j) * tri[2]) / n for i in range(n + 1) for j in range(n + 1 - i)
    ]
    return np.array(pts)


def test_region22_certified_for_20_of_20(claims, det18):
    # Independent: Condition (19) from the sympy det, sampled densely over the closed triangle.
    hover = {m: v for m, v in det18.items() if "sphi" not in m.split("*") and "stheta" not in m.split("*")}
    scale = hover["c1*c2*c3*c4*cphi*ctheta"] / 4.0
    pts = _barycentric(120)
    a2, a4 = pts[:, 0], pts[:, 1]
    c = claims["region_22"]
    assert c.verdict == "reproduced"
    cases = all_cases()
    assert len(cases) == 20 and sorted(c.numbers["free"]) == sorted(k.label for k in cases)
    for case in cases:
        trig = {
            "s1": np.sin(case.alpha1),
            "c1": np.cos(case.alpha1),
            "s3": np.sin(case.alpha3),
            "c3": np.cos(case.alpha3),
            "s2": np.sin(a2),
            "c2": np.cos(a2),
            "s4": np.sin(a4),
            "c4": np.cos(a4),
            "cphi": 1.0,
            "ctheta": 1.0,
        }
        f = sum(v / scale * math.prod(trig[x] for x in m.split("*")) for m, v in hover.items())
        sign = c.numbers["sign"][case.label]
        assert np.all(np.sign(f) == sign), case.label  # no zero curve in the triangle
        # A proved lower bound cannot exceed what any sample shows.
        assert c.numbers["lower_bound"][case.label] <= np.abs(f).min() * (1 + 1e-9), case.label


def test_gait_verdicts_follow_the_gain_analysis(claims):
    """Section 3.2 / 6.1: independent Routh-Hurwitz of s^3 + s^2 + s + 1 (the paper's gains)."""
    poles = np.roots([1.0, 1.0, 1.0, 1.0])
    assert np.isclose(max(poles.real), 0.0, atol=1e-12)  # (s + 1)(s^2 + 1): poles +-j, marginal
    assert claims["paper_gains_stabilise"].verdict == "differs"
    assert "marginal" in claims["paper_gains_stabilise"].ours
    # A marginal loop cannot regulate the errors to zero: both gaits differ from "stable".
    assert claims["gait1_stable"].verdict == claims["gait2_stable"].verdict == "differs"


def _trim_signs_ok(alpha1, alpha3, a2, a4) -> np.ndarray:
    """Hover trim at zero attitude, typed from Eqs. (1), (3), (5): w solves tau w = 0, F_z w = m g.

    Returns, per point, whether varpi = sign(w) sqrt|w| has the paper's signs
    (varpi_1,3 < 0 < varpi_2,4).
    """
    a, b = VEH.L * VEH.Kf, VEH.Km
    s1, c1, s3, c3 = np.sin(alpha1), np.cos(alpha1), np.sin(alpha3), np.cos(alpha3)
    ok = np.zeros(len(a2), dtype=bool)
    for k, (x2, x4) in enumerate(zip(a2, a4, strict=True)):
        s2, c2, s4, c4 = np.sin(x2), np.cos(x2), np.sin(x4), np.cos(x4)
        M = np.array(
            [
                [0, a * c2 - b * s2, 0, -a * c4 + b * s4],
                [a * c1 + b * s1, 0, -a * c3 - b * s3, 0],
                [a * s1 - b * c1, -a * s2 - b * c2, a * s3 - b * c3, -a * s4 - b * c4],
                [-VEH.Kf * c1, VEH.Kf * c2, -VEH.Kf * c3, VEH.Kf * c4],
            ]
        )
        w = np.linalg.solve(M, [0.0, 0.0, 0.0, VEH.m * VEH.g])
        ok[k] = w[0] < 0 < w[1] and w[2] < 0 < w[3]
    return ok


def test_exceptional_case_matches_an_independent_trim(claims):
    """Section 6.2's exceptional case by the trim proxy: (0.2, 0.4) has no feasible trim in (22).

    Independent of tiltcas.conditions.trim: the 4 x 4 trim system typed here, on a barycentric grid of
    the closed triangle (a different grid from the stage's). This is also the independent
    check behind the trim-start regression snapshot ``agree == 5`` of tests/test_executors.py.
    """
    pts = _barycentric(24)
    c = claims["exceptional_case"]
    share = c.numbers["trim_share_22"]
    for case in all_cases():
        mine = float(np.mean(_trim_signs_ok(case.alpha1, case.alpha3, pts[:, 0], pts[:, 1])))
        assert (mine == 0.0) == (share[case.label] == 0.0), (case.label, mine, share[case.label])
        assert mine == pytest.approx(share[case.label], abs=0.15), case.label  # two grids, same region
    assert c.numbers["worst"] == "half (0.2, 0.4)" and c.verdict == "reproduced"
