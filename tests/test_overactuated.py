"""Eight-input model, over-actuated FL and allocation against independent references."""

from __future__ import annotations

import numpy as np
import pytest

from tiltcas.errors import ParameterError
from tiltcas.model.dynamics import build_model, plant_state
from tiltcas.model.params import Vehicle
from tiltcas.overactuated.allocation import QPAllocator, input_scale, min_norm
from tiltcas.overactuated.config import AllocationLimits, NMPCConfig, OAGains
from tiltcas.overactuated.fl import build_oa_feedback
from tiltcas.overactuated.metrics import overshoot, settling_time
from tiltcas.overactuated.model import build_oa_model, from_gait_state, oa_state, varpi_of_w

#: Named tolerances of this file.
TOL = {
    "model": 1e-12,  # eight-input model vs the foundation model, relative
    "fd": 1e-6,  # central finite differences, relative
    # Delta u + b = v, relative to |v - b|: raw-unit cond(Delta) ~ 1e6 for position-attitude
    "linearization": {"position_attitude": 1e-6, "attitude_altitude": 1e-8},
    # the same at the states of default_rng(31): the paper's law itself reaches 5.7e-6 there
    # (measured; the rigid law 4.1e-6 at the same state), a matter of the state's conditioning
    "linearization_rng31": {"position_attitude": 1e-5, "attitude_altitude": 1e-8},
    "pinv": 1e-9,  # QR-based law vs numpy.linalg.pinv on a well-conditioned state, relative
    "qp_vs_closed_form": 1e-6,  # OSQP (eps 1e-7) vs the weighted minimum norm, relative
    "qp_equality": 1e-5,  # residual of Delta u = rhs in the QP, relative
    # d y^(k)/dt along the design model by central differences (step 1e-7 s) vs y^(k+1),
    # relative to max |y^(k+1)|: rounding ~1e-16 |y^(k)| / 1e-7 s
    "fd_chain": 1e-6,
}

RNG = np.random.default_rng(7)
VEH = Vehicle()


def random_state(rng=RNG, tilt=0.3, speed=(330.0, 400.0)) -> np.ndarray:
    att = rng.uniform(-0.4, 0.4, 3)
    varpi = np.array([-1, 1, -1, 1]) * rng.uniform(*speed, 4)
    return oa_state(
        tuple(varpi),
        tuple(rng.uniform(-tilt, tilt, 4)),
        tuple(rng.normal(0, 0.3, 3)),
        tuple(rng.normal(0, 0.5, 3)),
        tuple(att),
        tuple(rng.normal(0, 0.5, 3)),
    )


def test_model_matches_foundation_plant():
    """With d alpha/dt = 0 the 26-state model is the foundation's plant in w instead of varpi."""
    oa, base = build_oa_model(VEH), build_model(VEH)
    for _ in range(5):
        x = random_state()
        alpha = x[22:26]
        varpi = varpi_of_w(x[18:22])
        x22 = np.array(plant_state(tuple(varpi), tuple(x[0:3]), tuple(x[3:6]), (0, 0, 0), tuple(x[15:18])))
        x22[6:15] = x[6:15]
        U = RNG.normal(0, 50, 4)  # d varpi/dt
        f22 = np.asarray(base.plant(x22, U, alpha)).ravel()
        u8 = np.r_[2 * np.abs(varpi) * U, np.zeros(4)]  # d w/dt = 2 |varpi| d varpi/dt, Eq. (11)
        f26 = np.asarray(oa.plant(x, u8)).ravel()
        np.testing.assert_allclose(f26[:18], f22[:18], rtol=TOL["model"], atol=1e-12)
        np.testing.assert_allclose(f26[18:22], u8[:4], rtol=0, atol=0)
        np.testing.assert_array_equal(f26[22:26], 0.0)
        np.testing.assert_allclose(from_gait_state(x22, alpha), x, rtol=1e-12, atol=1e-9)


def _wrench_fd(alpha, w, h=1e-6):
    """d([F; tau](alpha) w)/d alpha by central differences on the foundation's F and tau."""
    base = build_model(VEH)

    def b(a):
        return np.vstack([np.asarray(base.F(a)), np.asarray(base.tau(a))]) @ w

    cols = []
    for i in range(4):
        e = np.zeros(4)
        e[i] = h
        cols.append((b(alpha + e) - b(alpha - e)) / (2 * h))
    return np.column_stack(cols)


def test_position_attitude_decoupling_is_the_authors_matrix():
    """Delta = J_R [[F; tau], d([F; tau] w)/d alpha], b = [(1/m) dR/dt F w; 0] (Section 6.3)."""
    fb = build_oa_feedback(VEH, "position_attitude")
    base = build_model(VEH)
    for _ in range(4):
        x = random_state()
        R = x[6:15].reshape(3, 3, order="F")
        omega, w, alpha = x[15:18], x[18:22], x[22:26]
        B = np.vstack([np.asarray(base.F(alpha)), np.asarray(base.tau(alpha))])
        JR = np.zeros((6, 6))
        JR[:3, :3] = R / VEH.m
        JR[3:, 3:] = np.diag(1 / np.asarray(VEH.inertia))
        expected = JR @ np.hstack([B, _wrench_fd(alpha, w)])
        hat = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
        b_expected = np.r_[R @ hat @ B[:3] @ w / VEH.m, np.zeros(3)]
        D, b = (np.asarray(v) for v in fb.decoupling(x))
        scale = np.abs(expected).max(axis=1, keepdims=True)
        np.testing.assert_allclose(D / scale, expected / scale, atol=TOL["fd"])
        np.testing.assert_allclose(b.ravel(), b_expected, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("outputs", ["position_attitude", "attitude_altitude"])
def test_law_linearizes_exactly(outputs):
    """On the model it is derived on, Delta u + b equals the commanded v (the designed error ODE)."""
    fb = build_oa_feedback(VEH, outputs)
    gains = OAGains().as_vector()
    for _ in range(4):
        x = random_state()
        ref = RNG.normal(0, 0.1, 4 * fb.n_y)
        u, _, cond, v = (np.asarray(a).ravel() for a in fb.control(x, ref, gains, np.ones(8)))
        D, b = (np.asarray(a) for a in fb.decoupling(x))
        rhs = v - b.ravel()
        np.testing.assert_allclose(D @ u, rhs, atol=TOL["linearization"][outputs] * np.abs(rhs).max())
        # v is the third-order PD: v = r3 + k1 (r2 - y2) + k2 (r1 - y1) + k3 (r0 - y)
        y, y1, y2 = (np.asarray(a).ravel() for a in fb.outputs(x))
        n = fb.n_y
        k = OAGains()
        kk = [k.position] * 3 + [k.attitude] * 3 if n == 6 else [k.attitude] * 3 + [k.position]
        k1, k2, k3 = (np.array([g[i] for g in kk]) for i in range(3))
        r0, r1, r2, r3 = (ref[i * n : (i + 1) * n] for i in range(4))
        np.testing.assert_allclose(v, r3 + k1 * (r2 - y2) + k2 * (r1 - y1) + k3 * (r0 - y), rtol=1e-12)
        assert 1.0 <= cond < 1e8


#: (outputs, chain) of the eight-input FL laws (the chain matters for position_attitude only).
LAWS = [("position_attitude", "authors"), ("position_attitude", "exact"), ("attitude_altitude", "authors")]


def _design_flow(model, outputs, x, u):
    """The design model's rate along (x, u), on the layout the law's outputs are derived on.

    Returns a function of a step ``h`` giving the 26-state x moved by ``h`` along the flow:
    position_attitude is derived on the 26-state model; attitude_altitude on the Euler
    model (Eq. (8)), whose state is mapped back to the 26-state layout through Eq. (2).
    """
    if outputs == "position_attitude":
        xd = np.asarray(model.plant(x, u)).ravel()
        return lambda h: x + h * xd
    xe = np.asarray(model.to_euler(x)).ravel()
    xed = np.asarray(model.euler_model(xe, u)).ravel()

    def moved(h):
        z = xe + h * xed
        return oa_state(
            tuple(varpi_of_w(z[12:16])),
            tuple(z[16:20]),
            tuple(z[3:6]),
            tuple(z[6:9]),
            tuple(z[0:3]),
            tuple(z[9:12]),
        )

    return moved


@pytest.mark.parametrize("jr", [0.0, 3.0e-6])
@pytest.mark.parametrize("outputs,chain", LAWS)
def test_rigid_design_law_linearizes_exactly_on_its_design_model(outputs, chain, jr):
    """--design rigid: on its own model (Euler's equation, gyroscopic rotor torque) y3 = v.

    At random states: Delta u + b = v (the law's algebra, as for the paper's law); and,
    independently of Delta and b, each derivative of the law's chain is the time derivative
    of the previous one along the design model's flow under the commanded u (central
    differences): y' of y (of p only for the authors' chain, whose a' := omega is exact at
    R = I only), y'' of y', and v of y''. The paper's law fails the y'' check on
    the same rigid model by far more (its y'' has no omega x I omega, no gyroscopic torque).
    """
    fb = build_oa_feedback(VEH, outputs, chain, "rigid", jr)
    paper = build_oa_feedback(VEH, outputs, chain)
    model = build_oa_model(VEH, "rigid", jr)
    assert (fb.design, fb.rotor_inertia, paper.design) == ("rigid", jr, "paper")
    gains = OAGains().as_vector()
    rng = np.random.default_rng(31)
    h = 1e-7
    paper_miss, rigid_miss = [], []
    for _ in range(4):
        x = random_state(rng)
        ref = rng.normal(0, 0.1, 4 * fb.n_y)
        for law in (fb, paper):
            u, _, _, v = (np.asarray(a).ravel() for a in law.control(x, ref, gains, np.ones(8)))
            if law is fb:
                D, b = (np.asarray(a) for a in law.decoupling(x))
                rhs = v - b.ravel()
                atol = TOL["linearization_rng31"][outputs] * np.abs(rhs).max()
                np.testing.assert_allclose(D @ u, rhs, atol=atol)
            moved = _design_flow(model, outputs, x, u)
            chain_now = [np.asarray(a).ravel() for a in law.outputs(x)] + [v]
            miss = []
            for order in range(3):
                hi, lo = (np.asarray(law.outputs(moved(s))[order]).ravel() for s in (h, -h))
                nxt = chain_now[order + 1]
                # the authors' chain takes omega for a' (exact at R = I only): y' of y on p only
                rows = (
                    slice(0, 3)
                    if (order, chain, outputs) == (0, "authors", "position_attitude")
                    else slice(None)
                )
                d = ((hi - lo) / (2 * h) - nxt)[rows]
                miss.append(np.abs(d).max() / np.abs(nxt[rows]).max())
            if law is fb:  # v = Delta u + b up to the residual of the law's algebra
                assert max(miss[:2]) < TOL["fd_chain"], miss
                assert miss[2] < TOL["fd_chain"] + TOL["linearization_rng31"][outputs], miss
                rigid_miss.append(miss[1])
            else:
                paper_miss.append(miss[1])
    # the paper law's y'' misses the rigid model's by 1e-4 .. 6e-3 of |y''| (measured), the
    # rigid law's by the differencing error (~1e-11): a hundred times its worst case is far off
    assert min(paper_miss) > 100 * max(rigid_miss), (paper_miss, rigid_miss)


def test_paper_design_is_the_formulation_of_before():
    """design="paper" (what compare passes with no option set) builds the very same Functions."""
    from tiltcas.overactuated.nmpc import prediction_plant

    assert build_oa_model(VEH, "paper", 0.0) is build_oa_model(VEH)
    assert prediction_plant(VEH, "paper") is build_oa_model(VEH).plant
    for outputs, chain in LAWS:
        old, new = (
            build_oa_feedback(VEH, outputs, chain),
            build_oa_feedback(VEH, outputs, chain, "paper", 0.0),
        )
        for name in ("outputs", "decoupling", "ydddot", "control"):
            a, b = getattr(old, name), getattr(new, name)
            assert a.name() == b.name() and a.serialize() == b.serialize()
    rigid = build_oa_feedback(VEH, "position_attitude", "authors", "rigid")
    assert rigid.control.name() == "oa_position_attitude_rigid_control"


def test_rigid_design_needs_a_known_design():
    with pytest.raises(ParameterError, match="design"):
        build_oa_feedback(VEH, "position_attitude", "authors", "euler")
    with pytest.raises(ParameterError, match="rotor_inertia"):
        build_oa_model(VEH, "paper", 1e-5)  # Eq. (4) has no rotors
    with pytest.raises(ParameterError, match="rotor_inertia"):
        build_oa_model(VEH, "rigid", -1e-5)


def test_output_derivatives_by_finite_differences():
    """y1 = dy/dt along the plant: exactly for p and the Euler outputs, at R = I for the authors' chain."""
    oa = build_oa_model(VEH)
    u = np.r_[RNG.normal(0, 1e5, 4), RNG.normal(0, 0.5, 4)]
    h = 1e-6
    for outputs in ("position_attitude", "attitude_altitude"):
        fb = build_oa_feedback(VEH, outputs)
        x = random_state()
        if outputs == "position_attitude":
            x[6:15] = np.eye(3).ravel()  # the authors' attitude chain is exact at R = I
        xd = np.asarray(oa.plant(x, u)).ravel()
        for order in (0, 1):
            lo = np.asarray(fb.outputs(x - h * xd)[order]).ravel()
            hi = np.asarray(fb.outputs(x + h * xd)[order]).ravel()
            fd = (hi - lo) / (2 * h)
            nxt = np.asarray(fb.outputs(x)[order + 1]).ravel()
            if outputs == "position_attitude" and order == 0:
                np.testing.assert_allclose(fd, nxt, rtol=1e-5, atol=1e-6)
            elif outputs == "attitude_altitude":
                # Euler outputs: derived on the Eq. (8) model, so compare only Z (exact on the plant)
                np.testing.assert_allclose(fd[3], nxt[3], rtol=1e-5, atol=1e-6)


def test_law_is_the_moore_penrose_pseudo_inverse():
    """With W = I the command is numpy.linalg.pinv(Delta) (v - b) (well-conditioned scaled test)."""
    fb = build_oa_feedback(VEH, "attitude_altitude")
    x = random_state()
    u, _, _, v = (
        np.asarray(a).ravel() for a in fb.control(x, np.zeros(16), OAGains().as_vector(), np.ones(8))
    )
    D, b = (np.asarray(a) for a in fb.decoupling(x))
    expected = np.linalg.pinv(D) @ (v - b.ravel())
    np.testing.assert_allclose(u, expected, rtol=TOL["pinv"] * 1e3, atol=TOL["pinv"] * np.abs(expected).max())
    # min_norm with W = I is the same
    np.testing.assert_allclose(
        min_norm(D, v - b.ravel()), expected, rtol=1e-6, atol=1e-9 * np.abs(expected).max()
    )


def test_weighted_min_norm_closed_form():
    A = RNG.normal(size=(4, 8))
    rhs = RNG.normal(size=4)
    W = RNG.uniform(0.5, 3, 8)
    Wi = np.diag(1 / W)
    expected = Wi @ A.T @ np.linalg.solve(A @ Wi @ A.T, rhs)
    np.testing.assert_allclose(min_norm(A, rhs, W), expected, rtol=1e-12, atol=1e-12)
    with pytest.raises(ParameterError):
        min_norm(A, rhs, -W)


def test_qp_equals_min_norm_when_no_bound_is_active():
    fb = build_oa_feedback(VEH, "position_attitude")
    x = random_state()
    D = np.asarray(fb.decoupling(x)[0])
    rhs = RNG.normal(0, 1, 6)
    W = RNG.uniform(0.5, 2.0, 8)
    qp = QPAllocator(6, VEH, AllocationLimits.none(), weights=W)
    u, status = qp.solve(D, rhs, x)
    Ds = input_scale(VEH)
    expected = min_norm(D, rhs, W / Ds**2)  # weights on u~ = u / D are W / D^2 on u
    assert status == "solved"
    np.testing.assert_allclose(u, expected, rtol=0, atol=TOL["qp_vs_closed_form"] * np.abs(expected).max())


def test_qp_respects_bounds_and_reports_infeasibility():
    fb = build_oa_feedback(VEH, "position_attitude")
    x = random_state(tilt=0.2)
    D = np.asarray(fb.decoupling(x)[0])
    lim = AllocationLimits(alpha_max=0.6, alpha_rate_max=0.5, w_rate_max=2e5)
    qp = QPAllocator(6, VEH, lim, sample_time=1e-3)
    # a reachable command: the min-norm of a small rhs is inside the box
    rhs = D @ np.r_[np.full(4, 1e3), np.full(4, 0.05)]
    u, status = qp.solve(D, rhs, x)
    assert status == "solved"
    np.testing.assert_allclose(D @ u, rhs, atol=TOL["qp_equality"] * np.abs(rhs).max())
    # an unreachable one: the hard QP is infeasible, the soft one stays in the box
    u, status = qp.solve(D, 1e3 * rhs, x)
    assert status.startswith("soft:") and "infeasible" in status
    assert np.all(np.abs(u[4:]) <= lim.alpha_rate_max * (1 + 1e-4))
    assert np.all(np.abs(u[:4]) <= lim.w_rate_max * (1 + 1e-4))
    u, status = qp.solve(D, np.full(6, np.nan), x)
    assert u is None and status.startswith("failed")


def test_settling_and_overshoot_closed_forms():
    t = np.linspace(0, 10, 100001)
    e = np.exp(-t) * np.cos(2 * t)
    # overshoot of e^-t cos 2t after the peak at t = 0: the first minimum at tan(2t) = -1/2
    tm = (np.pi - np.arctan(0.5)) / 2
    np.testing.assert_allclose(overshoot(e), -np.exp(-tm) * np.cos(2 * tm), rtol=1e-6)
    # settling into |e| <= 0.05: the last crossing of the envelope-bounded signal
    st = settling_time(t, e, 0.05)
    k = np.flatnonzero(np.abs(e) > 0.05)[-1]
    assert st == pytest.approx(t[k + 1]) and np.exp(-st) > 0.05  # within the envelope bound
    assert settling_time(t, np.ones_like(t), 0.5) is None
    assert settling_time(t, np.zeros_like(t), 0.5) == 0.0


def test_configs_validate():
    with pytest.raises(ParameterError):
        NMPCConfig(solver="qpoases")
    with pytest.raises(ParameterError):
        NMPCConfig(horizon=0)
    with pytest.raises(ParameterError):
        AllocationLimits(varpi_min=900.0, varpi_max=800.0)
    with pytest.raises(ParameterError):
        OAGains(position=(1.0, 2.0))
    lo, hi = AllocationLimits(varpi_min=10, varpi_max=20).w_bounds()
    np.testing.assert_array_equal(lo, [-400, 100, -400, 100])
    np.testing.assert_array_equal(hi, [-100, 400, -100, 400])
    # validators shared with tiltcas.model.params; inf means "no bound" for the allocation limits
    assert AllocationLimits.none().alpha_rate_max == np.inf
    for bad in (-1.0, np.nan, "x"):
        with pytest.raises(ParameterError):
            AllocationLimits(alpha_rate_max=bad)
    with pytest.raises(ParameterError):
        NMPCConfig(sample_time=np.inf)
    assert OAGains(position=[1, 2, 3]).position == (1.0, 2.0, 3.0)


def _run(controller, start, settling, overshoot_value, verdict="stable", cause=None):
    from types import SimpleNamespace

    outputs = ("phi", "theta", "psi", "Z")
    m = SimpleNamespace(
        settling_time={"all": settling},
        overshoot=dict.fromkeys(outputs, overshoot_value),
        excursion=dict.fromkeys(outputs, overshoot_value),
        verdict=verdict,
        cause=cause,
    )
    return SimpleNamespace(controller=controller, start=start, integrator="rk4", metrics=m)


def test_speed_claim_says_when_the_gait_controller_does_not_settle():
    from tiltcas.experiments.overactuated_claims import CLAIMS, OAContext

    runs = [
        _run("oafl", "paper", 3.35, 0.0),
        _run("gait1", "paper", None, 2.3, "unstable", "not_settled"),
        _run("gait2", "paper", 5.0, 0.5),
    ]
    (c,) = CLAIMS.evaluate(OAContext(runs, 6.0), only=["faster_response"])
    assert [k.name for k in c.configurations] == ["paper start"]  # only the paper start was flown
    assert c.verdict == "reproduced"
    assert (
        "settles (5% band) in 3.35 s where the gait controller does not settle (unstable, not_settled)"
        in c.ours
    )
    assert "settling (5% band) 3.35 s vs 5 s" in c.ours
    assert "1 of 2 comparison" in c.reason and "-1.25+-0.72j" in c.reason  # poles from analyse_loop


@pytest.mark.parametrize("outputs", ["position_attitude", "attitude_altitude"])
def test_compiled_fl_chunks_fly_the_virtual_machine_bit_for_bit(outputs):
    """FLLoop's rk4 chunks on the RK4 step compiled to C give the virtual machine's flight to
    the last bit (same operations, same order, no FMA contraction), through a stiff transient
    (the pinv loop's |h lambda| ~ 1e8 at the start) and across a chunk edge."""
    from tiltcas.model.params import SimulationConfig, StabilityCriteria
    from tiltcas.overactuated.compare import oa_start_state
    from tiltcas.overactuated.simulate import FLLoop

    crit = StabilityCriteria(settle_window=0.06)
    cfg = SimulationConfig(duration=0.06, dt=1e-4, chunk=0.025)  # chunks of 250 steps and a tail of 100
    flights = {}
    for compiled in (False, True):
        loop = FLLoop(outputs=outputs, criteria=crit, compiled=compiled)
        flights[compiled] = loop.run(oa_start_state("perturbed"), config=cfg)
        assert (loop.chunk_step() is loop.step) == (not compiled)
    a, b = flights[False], flights[True]
    for name in ("t", "states", "inputs", "cond"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.verdict == b.verdict
    assert np.abs(a.alpha_dot).max() > 1.0  # the tilts move: not a trivial flight


def test_the_qp_allocation_flies_each_flight_from_the_same_solver_state():
    """A flight of oafl_qp gives the same numbers whatever the allocator solved before.

    OSQP keeps its warm start and its adapted rho between solves: without the reset at each
    flight's start, the paper-start flight flown after a perturbed one differed from the same
    flight flown first (the round-off reruns in a worker process then changed the base runs).
    """
    from tiltcas.model.params import StabilityCriteria
    from tiltcas.overactuated.compare import Comparison

    crit = StabilityCriteria(settle_window=0.5)
    first = Comparison(criteria=crit).fly("oafl_qp", "paper", "rk4", 0.5)
    other = Comparison(criteria=crit)
    other.fly("oafl_qp", "perturbed", "rk4", 0.5)  # something else first, same controller
    again = other.fly("oafl_qp", "paper", "rk4", 0.5)
    for key in ("position", "attitude", "varpi", "alpha"):
        np.testing.assert_array_equal(getattr(again, key), getattr(first, key))
