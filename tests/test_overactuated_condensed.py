"""Condensed RTI (states eliminated, qpOASES): the same QP as HPIPM's, hot start, statuses, CLI."""

from __future__ import annotations

import os
import shutil
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from tiltcas.errors import ParameterError
from tiltcas.model.params import SimulationConfig
from tiltcas.overactuated.compare import oa_start_state
from tiltcas.overactuated.config import AllocationLimits, NMPCConfig
from tiltcas.overactuated.model import N_U, N_X
from tiltcas.overactuated.nmpc_condensed import CondensedRTI, _expansion
from tiltcas.overactuated.nmpc_hpipm import StructuredRTI
from tiltcas.overactuated.simulate import SampledLoop

#: Named tolerances of this file.
TOL = {
    # relative: the condensed cost and constraints against the sparse QP's at the expanded step
    # (an identity in exact arithmetic; round-off of the 80 x 80 products)
    "condensing_identity": 1e-10,
    # scaled units, the Gauss-Newton step of qpOASES (exact active set) against HPIPM's
    # interior point (residuals 1e-8, complementarity 1e-7)
    "step_vs_hpipm": 1e-6,
    # relative to each output's largest entry (or 1): the C condensing kernel against the
    # MX recursion (same products, summed in another order)
    "kernel_vs_mx": 1e-13,
    # rad, 0.1 s closed loop: compiled (C kernels) against the CasADi VM (round-off only)
    "compiled_vs_vm_attitude": 1e-12,
}

SMALL = NMPCConfig(horizon=6, sample_time=0.02, max_iter=60)


@pytest.fixture(scope="module")
def x0():
    return oa_start_state("perturbed")


@pytest.fixture(scope="module")
def point(x0):
    """A linearisation point off the dynamics (defects and a start mismatch), fixed seed."""
    cond = CondensedRTI(config=SMALL, compiled=False)
    xs = x0 / cond.x_scale
    w = cond._guess(xs) + 1e-3 * np.random.default_rng(3).standard_normal(cond.n_w)
    return cond, w, xs


def test_condensed_qp_is_the_sparse_qp_at_the_expanded_step(point):
    """For any input step: condensed cost = sparse cost, condensed rows = sparse state bounds."""
    cond, w, xs = point
    sparse = StructuredRTI(config=SMALL, compiled=False)
    h, g, a, b, lo, hi = (np.asarray(v) for v in sparse._qp_data(w, xs))
    hc, gc, ac, lba, uba, lbx, ubx, gx, cx = (np.asarray(v) for v in cond._qp_data(w, xs))
    n, nb = SMALL.horizon, N_X + N_U
    rng = np.random.default_rng(4)
    costs = []
    for _ in range(3):
        du = rng.standard_normal(n * N_U)
        d = np.concatenate([xs - w[:N_X], du, (gx @ du + cx.ravel())])[_expansion(n)]
        # the expanded step satisfies the linearised dynamics of the sparse QP
        np.testing.assert_allclose(a @ d, b.ravel(), atol=TOL["condensing_identity"] * np.abs(d).max())
        sparse_cost = 0.5 * d @ h @ d + g.ravel() @ d
        costs.append((0.5 * du @ hc @ du + gc.ravel() @ du, sparse_cost))
        # bounded-state rows: the sparse step bounds minus the condensed rows are the same slack
        rows = ac @ du
        sel = np.flatnonzero(np.isfinite(lo.ravel()[nb : nb + N_X]))
        xs_steps = np.stack([d[k * nb : k * nb + N_X][sel] for k in range(1, n + 1)]).ravel()
        lo_x = np.stack([lo.ravel()[k * nb : k * nb + N_X][sel] for k in range(1, n + 1)]).ravel()
        np.testing.assert_allclose(rows - lba.ravel(), xs_steps - lo_x, atol=1e-10)
    c = np.array(costs)
    # the two costs differ by a constant (the terms without du): their differences agree
    diff = c[:, 0] - c[:, 1]
    assert np.ptp(diff) <= TOL["condensing_identity"] * np.abs(c).max()
    # input bounds are the sparse QP's box on the inputs
    u_idx = (np.arange(n)[:, None] * nb + N_X + np.arange(N_U)[None, :]).ravel()
    np.testing.assert_array_equal(lbx.ravel(), lo.ravel()[u_idx])
    np.testing.assert_array_equal(ubx.ravel(), hi.ravel()[u_idx])


def test_condensed_step_is_hpipms_step_and_the_one_call_step(point):
    cond, w, xs = point
    w_c, step_c, st_c = cond.rti_step(w, xs)
    w_h, step_h, st_h = StructuredRTI(config=SMALL, compiled=False).rti_step(w, xs)
    assert st_c == st_h == "Solve_Succeeded"
    np.testing.assert_allclose(w_c, w_h, rtol=0, atol=TOL["step_vs_hpipm"])
    assert step_c == pytest.approx(step_h, rel=1e-4)
    out = cond._step_first.call([w, xs])
    # the one-call step solved this QP by its feasible unconstrained minimizer (LDL^T), the
    # separate calls by qpOASES: the same solution to round-off (1.4e-13 relative measured)
    assert float(out[7]) == 0.0
    np.testing.assert_allclose(np.asarray(out[0]).ravel(), w_c, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(out[1]).ravel(), w_c[N_X : N_X + N_U] * cond.u_scale, rtol=1e-12)
    assert float(out[3]) == pytest.approx(float(cond._resid(w_c, xs)), rel=1e-12, abs=1e-15)


def test_bound_command_is_the_dm_calls_of_the_step_functions(x0):
    """command (bound arrays, shift in the step) against the step Functions called on DMs."""
    import casadi as ca

    cond, ref = CondensedRTI(config=SMALL, compiled=False), CondensedRTI(config=SMALL, compiled=False)
    xs = x0 / ref.x_scale
    w = ca.DM(ref._guess(xs))
    for _ in range(SMALL.max_iter):  # the first sample: the unshifted step to convergence
        out = ref._step_first.call([w, xs])
        w = out[0]
        if float(out[2]) < 1e-8:
            break
    states = [x0, x0 * (1 + 1e-3), x0 * (1 - 2e-3)]
    for k, x in enumerate(states):
        if k:  # later samples: one shifted step from the last plan
            out = ref._step.call([w, x / ref.x_scale])
            w = out[0]
        cmd = cond.command(0.02 * k, x)
        assert cmd.ok and cmd.status == "Solve_Succeeded"
        np.testing.assert_allclose(cmd.u, np.asarray(out[1]).ravel(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(cond._plan.w, np.asarray(w).ravel(), rtol=0, atol=1e-12)


def test_hessian_kernel_is_casadis_product(point):
    """The C kernel (blocked rank-k updates over the non-zero columns) against CasADi's mtimes."""
    from tiltcas.overactuated.nmpc_condensed import condensing, hessian_function, hessian_kernel

    cond, w, xs = point
    parts, lo, hi = condensing(cond, cond.lbw, cond.ubw)
    jt, rc = parts.call([w, xs])[:2]
    n_cols, n_rows = np.asarray(jt).shape
    assert n_cols == SMALL.horizon * N_U and lo.size == hi.size == n_rows
    # the ranges hold every non-zero of J_c at this (random) point, and skip something
    j = np.asarray(jt).T
    cols = np.arange(n_cols)
    outside = (cols[None, :] < lo[:, None]) | (cols[None, :] >= hi[:, None])
    assert np.all(j[outside] == 0.0) and np.count_nonzero(j[~outside]) > 0
    assert outside.mean() > 0.4  # stage k's state rows need du_0..du_{k-1} only, its input rows du_k
    ref = hessian_function(n_cols, n_rows).call([jt, rc])
    got = hessian_kernel(n_cols, lo, hi).call([jt, rc])
    for a, b in zip(got, ref, strict=True):
        a, b = np.asarray(a), np.asarray(b)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-13 * np.abs(b).max())
    h = np.asarray(got[0])
    np.testing.assert_array_equal(h, h.T)  # mirrored exactly
    with pytest.raises(ParameterError, match=r"\(lo, hi\)\[\d+\] = \(\d+, \d+\)"):  # names the bad range
        hessian_kernel(n_cols, lo, hi + n_cols)
    with pytest.raises(ParameterError, match="lo <= hi"):
        hessian_kernel(n_cols, hi, lo)  # reversed ranges
    # built without target_clones (the fallback for a C library without ifuncs): same bits
    from tiltcas.codegen.builder import CompilerOptions, build_source
    from tiltcas.overactuated import nmpc_condensed as nc

    blocks = nc._row_blocks(lo, hi) or [(0, 0, 0, 0)]
    src = nc.HESSIAN_KERNEL_C.format(
        nc=n_cols,
        nr=lo.size,
        nb=len(blocks),
        **{k: ", ".join(str(b[i]) for b in blocks) for i, k in enumerate(("b_row", "b_cnt", "b_lo", "b_hi"))},
    )
    flags = (*nc.HESSIAN_KERNEL_FLAGS, "-DTILTCAS_NO_CLONES")
    plain = build_source(src, f"tiltcas_test_hess_plain_n{n_cols}", CompilerOptions(flags=flags))
    got_plain = ca.external("nmpc_cond_hess", str(plain.library)).call([jt, rc])
    for a, b in zip(got_plain, got, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_condensed_flights_do_not_depend_on_earlier_flights(x0):
    """reset() drops qpOASES's working set: a second flight with the same object is the first."""
    cond = CondensedRTI(config=SMALL, compiled=False)
    cfg = SimulationConfig(duration=0.1, dt=1e-3)
    a = SampledLoop().run(cond, x0, cfg, name="a")
    SampledLoop().run(cond, x0 * (1 + 1e-3), cfg, name="other")
    b = SampledLoop().run(cond, x0, cfg, name="b")
    assert not a.faults and len(a.t) == len(b.t)
    np.testing.assert_array_equal(a.attitude, b.attitude)


def test_condensed_refuses_a_state_of_the_wrong_shape(x0):
    cond = CondensedRTI(config=SMALL, compiled=False)
    for bad in (x0[:-1], np.r_[x0, 0.0], x0.reshape(2, -1)):
        with pytest.raises(ParameterError, match=r"x = .* plant state of shape \(26,\)"):
            cond.command(0.0, bad)


def test_condensed_reports_an_infeasible_qp(x0):
    lim = AllocationLimits(varpi_min=340.0, w_rate_max=1e4)  # w must jump from 9e4 to 1.16e5
    bad = CondensedRTI(config=replace(SMALL, limits=lim), compiled=False)
    cmd = bad.command(0.0, x0)
    assert not cmd.ok and cmd.u is None and cmd.status.startswith("failed: qpOASES status")
    # a shifted step that fails: reachable w at the first sample, then w below the bound
    reach = x0.copy()
    reach[18:22] *= 1.2e5 / np.abs(reach[18:22])
    assert bad.command(0.0, reach).ok
    cmd = bad.command(SMALL.sample_time, x0)
    assert not cmd.ok and cmd.status.startswith("failed: qpOASES status")
    np.testing.assert_array_equal(cmd.u, bad._plan.w[N_X + N_X + N_U : 2 * (N_X + N_U)] * bad.u_scale)


def test_qpoases_banner_does_not_reach_stdout(x0, capfd):
    """qpOASES prints a banner on stdout for every new memory: ``compare --json`` must stay JSON."""
    capfd.readouterr()
    cond = CondensedRTI(config=SMALL, compiled=False)
    SampledLoop().run(cond, x0, SimulationConfig(duration=0.04, dt=1e-3), name="quiet")
    cond.reset()
    out = capfd.readouterr().out
    assert out == ""


def _mapped_casadi_openblas() -> list[str]:
    """Files of CasADi's OpenBLAS mapped into this process (Linux: /proc/self/maps)."""
    with open("/proc/self/maps") as fh:
        return sorted({line.split()[-1] for line in fh if "libcasadi-tp-openblas" in line})


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="needs /proc/self/maps")
def test_building_sets_qpoases_blas_to_one_thread():
    """Every loaded copy of CasADi's OpenBLAS (the one qpOASES calls) runs one thread once built."""
    import ctypes

    from tiltcas.overactuated.nmpc_condensed import limit_blas_threads

    CondensedRTI(config=SMALL, compiled=False)
    mapped = _mapped_casadi_openblas()
    if not mapped:
        pytest.skip("this CasADi build ships no OpenBLAS")
    libs = [ctypes.CDLL(p) for p in mapped]  # already loaded: the same objects
    for lib in libs:
        lib.openblas_set_num_threads(2)
    CondensedRTI(config=SMALL, compiled=False)
    assert [lib.openblas_get_num_threads() for lib in libs] == [1] * len(libs)
    assert _mapped_casadi_openblas() == mapped  # no other copy was loaded
    assert limit_blas_threads(1) == 1
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ParameterError, match="threads"):
            limit_blas_threads(bad)


HAVE_CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler on PATH")


@pytest.mark.compiler
@needs_cc
def test_condensing_kernel_is_the_mx_condensing(point):
    """The C recursion on the stage Jacobians' non-zeros gives condensing()'s outputs."""
    from tiltcas.overactuated.nmpc_condensed import (
        condensing,
        condensing_kernel,
        condensing_with_kernel,
        residual_stage_functions,
    )

    cond, w, xs = point
    ref_fn = condensing(cond, cond.lbw, cond.ubw)[0]
    stage, terminal = residual_stage_functions(cond)
    kernel = condensing_kernel(cond, cond.lbw, cond.ubw)
    fn = condensing_with_kernel(cond, cond.lbw, cond.ubw, stage.map(SMALL.horizon), terminal, kernel)
    assert fn.name_out() == ref_fn.name_out()
    for name, a, b in zip(fn.name_out(), fn.call([w, xs]), ref_fn.call([w, xs]), strict=True):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape, name
        np.testing.assert_allclose(
            a, b, rtol=0, atol=TOL["kernel_vs_mx"] * max(np.abs(b).max(), 1.0), err_msg=name
        )


@pytest.mark.compiler
@needs_cc
def test_compiled_condensed_flies_the_vm_loop(x0):
    cfg = SimulationConfig(duration=0.1, dt=1e-3)
    fast = SampledLoop().run(CondensedRTI(config=SMALL), x0, cfg, name="compiled")
    ref = SampledLoop().run(CondensedRTI(config=SMALL, compiled=False), x0, cfg, name="vm")
    assert not fast.faults and not ref.faults and len(fast.t) == len(ref.t)
    dev = np.abs(fast.attitude - ref.attitude).max()
    assert dev < TOL["compiled_vs_vm_attitude"]


def test_feasible_unconstrained_minimizer_is_the_qp_solution_else_qpoases_solves(point):
    """unconstrained_or_qp: where -H^-1 g satisfies every bound it is qpOASES's solution (the
    convex QP's minimizer, multipliers zero) and qpOASES is not called; with a bound cutting
    it, qpOASES solves (its solution and multipliers, a bound active)."""
    from tiltcas.overactuated.nmpc_condensed import unconstrained_or_qp

    cond, w, xs = point
    h, g, a, lba, uba, lbx, ubx, _, _ = (np.asarray(v) for v in cond._qp_data(w, xs))
    solve = unconstrained_or_qp(cond._qp_data, cond.qp)
    free = np.linalg.solve(h, -g.ravel())  # NumPy's LU: an independent factorisation
    assert np.all(free >= lbx.ravel()) and np.all(free <= ubx.ravel())
    out = solve(h, g, a, lba, uba, lbx, ubx)
    assert float(out[4]) == 0.0  # the minimizer was feasible: no qpOASES
    ref = cond.qp(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    scale = np.abs(free).max()
    np.testing.assert_allclose(np.asarray(out[0]).ravel(), np.asarray(ref["x"]).ravel(), atol=1e-12 * scale)
    np.testing.assert_allclose(np.asarray(out[0]).ravel(), free, atol=1e-12 * scale)
    assert float(out[1]) == pytest.approx(float(ref["cost"]), rel=1e-12)
    assert not np.any(np.asarray(out[2])) and not np.any(np.asarray(out[3]))
    cut = ubx.copy().ravel()
    i = int(np.argmax(np.abs(free)))
    cut[i], lbx_cut = abs(free[i]) / 2, lbx.ravel().copy()
    lbx_cut[i] = -abs(free[i]) / 2  # |du_i| <= half the unconstrained one: a bound is active
    out = solve(h, g, a, lba, uba, lbx_cut, cut)
    ref = cond.qp(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx_cut, ubx=cut)
    assert float(out[4]) == 1.0 and cond.qp.stats()["success"]
    np.testing.assert_allclose(np.asarray(out[0]).ravel(), np.asarray(ref["x"]).ravel(), atol=1e-9 * scale)
    assert abs(abs(float(np.asarray(out[0]).ravel()[i])) - abs(free[i]) / 2) < 1e-9 * scale  # at the bound
    assert np.abs(np.asarray(out[3])).max() > 0  # a bound multiplier
