import numpy as np
import pytest

from tiltcas.flight.stability import CAUSES, Monitor, assess, wrap_angle
from tiltcas.model.params import StabilityCriteria

CRIT = StabilityCriteria()


def flight(n=501, t_end=5.0):
    t = np.linspace(0.0, t_end, n)
    return {
        "t": t,
        "attitude": np.zeros((n, 3)),
        "z": np.zeros(n),
        "varpi": np.tile([-300.0, 300.0, -300.0, 300.0], (n, 1)),
        "omega": np.zeros((n, 3)),
        "det": np.ones(n),
        "cond": np.full(n, 10.0),
        "finite": np.ones(n, bool),
        "reference": np.zeros((n, 4)),
    }


def judge(f, **kw):
    t = f.pop("t")
    return assess(t, criteria=kw.get("criteria", CRIT), **f)


def test_quiet_flight_is_stable():
    v = judge(flight())
    assert v.stable and v.cause is None and v.label == "stable"


def test_propeller_touching_zero_is_reported_with_time_and_propeller():
    f = flight()
    f["varpi"][200:, 2] = -0.5  # |varpi3| below varpi_min = 1
    f["cond"][200:] = 1e12  # Delta also singular then: the propeller is the named cause
    v = judge(f)
    assert not v.stable and v.cause == "propeller_zero"
    assert v.t_fail == pytest.approx(2.0) and v.index == 200 and "varpi3" in v.detail


def test_sign_change_between_samples():
    f = flight()
    f["varpi"][300:, 1] = -50.0
    v = judge(f)
    assert v.cause == "sign_change" and v.t_fail == pytest.approx(3.0) and "varpi2" in v.detail


@pytest.mark.parametrize(
    "mutate, cause, k",
    [
        (lambda f: f["cond"].__setitem__(slice(100, None), 1e9), "delta_ill_conditioned", 100),
        (lambda f: f["attitude"].__setitem__((slice(50, None), 1), 1.6), "attitude_limit", 50),
        (lambda f: f["omega"].__setitem__((slice(70, None), 0), 150.0), "diverged", 70),
        (lambda f: f["z"].__setitem__(slice(80, None), -120.0), "diverged", 80),
        (lambda f: f["finite"].__setitem__(slice(10, None), False), "not_finite", 10),
    ],
)
def test_each_event(mutate, cause, k):
    f = flight()
    mutate(f)
    v = judge(f)
    assert v.cause == cause and v.index == k


def test_earliest_event_wins_then_precedence():
    f = flight()
    f["attitude"][100:, 0] = 1.6
    f["cond"][50:] = 1e9
    assert judge(f).cause == "delta_ill_conditioned"
    g = flight()
    g["attitude"][100:, 0] = 1.6
    g["cond"][100:] = 1e9
    assert judge(g).cause == "delta_ill_conditioned"  # same sample: precedence order
    assert CAUSES.index("delta_ill_conditioned") < CAUSES.index("attitude_limit")


def test_not_settled_uses_the_final_window_only():
    f = flight()
    t = f["t"]
    f["attitude"][:, 2] = 0.5 * np.exp(-3.0 * t)  # 0.5 * exp(-9) ~ 6e-5 in the final 2 s
    assert judge(f).stable
    g = flight()
    g["attitude"][:, 0] = 0.03 * np.sin(t)  # 0.03 > attitude_tol = 0.02 in the window
    v = judge(g)
    assert v.cause == "not_settled" and "phi" in v.detail
    loose = StabilityCriteria(attitude_tol=0.05)
    assert judge(flight() | {"attitude": g["attitude"]}, criteria=loose).stable


def test_monitor_chunked_equals_whole():
    f = flight()
    f["varpi"][333:, 0] = 0.2
    whole = judge(dict(f))
    mon = Monitor(CRIT, 5.0)
    t = f.pop("t")
    for a in range(0, len(t), 97):
        sl = slice(a, a + 97)
        mon.update(t[sl], **{k: v[sl] for k, v in f.items()})
    assert mon.verdict() == whole
    assert mon.min_abs_varpi[0] == pytest.approx(0.2)


def test_wrap_angle():
    np.testing.assert_allclose(
        wrap_angle([0.0, 2 * np.pi + 0.1, -np.pi - 0.1, np.pi]), [0.0, 0.1, np.pi - 0.1, np.pi], atol=1e-12
    )
