import numpy as np
import pytest

from tiltcas.model.gains import analyse_gains, analyse_loop, routh_verdict
from tiltcas.model.params import Gains


def test_paper_gains_attitude_marginal_altitude_hurwitz():
    a = analyse_gains(Gains())
    for loop in ("phi", "theta", "psi"):
        assert a[loop].verdict == "marginal"
        # (s + 1)(s^2 + 1): closed-form roots -1, +-j
        np.testing.assert_allclose(sorted(a[loop].poles, key=lambda p: p.imag), [-1j, -1, 1j], atol=1e-12)
    assert a["Z"].verdict == "hurwitz"
    assert max(p.real for p in a["Z"].poles) < 0


@pytest.mark.parametrize("k", [(1, 1, 1), (10, 5, 10), (3, 3, 1), (0.5, 1, 1), (2, -1, 1), (6, 11, 6)])
def test_poles_satisfy_vieta_and_match_the_companion_eigenvalues(k):
    a = analyse_loop("x", *k)
    p = np.array(a.poles)
    # Vieta's formulas: exact relations between roots and coefficients.
    assert np.sum(p) == pytest.approx(-k[0], abs=1e-9)
    assert (p[0] * p[1] + p[0] * p[2] + p[1] * p[2]) == pytest.approx(k[1], abs=1e-9)
    assert np.prod(p) == pytest.approx(-k[2], abs=1e-9)
    companion = np.array([[0, 1, 0], [0, 0, 1], [-k[2], -k[1], -k[0]]], dtype=float)
    eig = np.sort_complex(np.linalg.eigvals(companion))
    # A triple root (3, 3, 1) is ill-conditioned: eps**(1/3) ~ 6e-6 is all one can ask.
    tol = 1e-4 if k == (3, 3, 1) else 1e-9
    np.testing.assert_allclose(np.sort_complex(p), eig, atol=tol)
    np.testing.assert_allclose(np.sort_complex(p), np.sort_complex(np.roots([1, *k])), atol=tol)


def test_verdicts_follow_routh_hurwitz_and_agree_with_poles_off_the_boundary():
    assert routh_verdict(6, 11, 6) == "hurwitz"  # (s+1)(s+2)(s+3)
    assert routh_verdict(3, 3, 1) == "hurwitz"  # (s+1)^3
    assert routh_verdict(1, 1, 1) == "marginal"
    assert routh_verdict(1, 1, 0) == "marginal"
    assert routh_verdict(0.5, 1, 1) == "unstable"
    assert routh_verdict(-1, 1, 1) == "unstable"
    rng = np.random.default_rng(3)
    for _ in range(200):
        k = rng.uniform(-1, 5, 3)
        v = routh_verdict(*k)
        re_max = np.roots([1, *k]).real.max()
        if abs(re_max) > 1e-6:
            assert (v == "hurwitz") == (re_max < 0)


def test_boundary_cases_of_the_verdict():
    assert routh_verdict(0, 4, 0) == "marginal"  # s (s^2 + 4): 0, +-2j, all simple
    assert routh_verdict(0, 0, 0) == "unstable"  # s^3: triple root at 0
    assert routh_verdict(2, 0, 0) == "unstable"  # s^2 (s + 2): double root at 0
    assert routh_verdict(2, 3, 0) == "marginal"  # s (s^2 + 2 s + 3)
    assert routh_verdict(0, 1, 1) == "unstable"  # k1 = 0 < k3 / k2: right half-plane pair
