"""Batch-vectorised C of the RK4 step and the shared atan2 of every compiled path.

Two references:

* every compiled path (the vectorised C at any lane count, batch, chunk and thread count,
  and CasADi's own scalar C under a ``map``) must give the *same bits*
  (``assert_array_equal``): they perform the same IEEE operations and call the same
  ``tiltcas_atan2`` (:data:`tiltcas.codegen.builder.ATAN2_C`);
* CasADi's SX virtual machine, an independent implementation of every operation, which
  calls the C library's atan2: bit for bit on a step without atan2 (fmin / fmax on special
  values), within :data:`tiltcas.codegen.backend.VM_TOLERANCE` and with the same verdicts
  on flights (flights that end early included).

The atan2 itself is checked against mpmath (200 bits) in ulp, on edge cases (signed zeros,
infinities, NaN, subnormals, quadrant boundaries, the diagonal) and random points, and its
coefficients are recomputed from their definition.
"""

from __future__ import annotations

import os
import re
import shutil

import casadi as ca
import numpy as np
import pytest

from tiltcas.codegen import vectorize, with_cse
from tiltcas.codegen.backend import (
    VECTOR_MIN_BATCH,
    VECTORIZE_ENV,
    VM_TOLERANCE,
    NumpyCaller,
    compiled_chunk,
    vectorize_policy,
)
from tiltcas.codegen.builder import ATAN2_C, ATAN2_COEFFICIENTS, CompilerOptions, build_source, shared_atan2
from tiltcas.codegen.vectorize import (
    LANES_ENV,
    VECTOR_FLAGS,
    VectorChunk,
    preferred_lanes,
    vector_chunk,
    vector_source,
)
from tiltcas.errors import CodegenError, ParameterError
from tiltcas.flight.simulator import Simulator, closed_loop_state, paper_initial_state, rk4_chunk
from tiltcas.model.params import GAIT_1, GAIT_2, Gains, SimulationConfig

HAVE_CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler on PATH")
HURWITZ = Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)


def toy_step() -> ca.Function:
    """A step (z, p, dt) -> (z_next, sample) using operations beyond the plant's."""
    z, p, h = ca.SX.sym("z", 3), ca.SX.sym("p", 2), ca.SX.sym("dt")
    f = ca.vertcat(
        ca.sin(z[1]) * p[0] - ca.atan2(z[2], 1 + z[0] ** 2),
        ca.fmin(z[0], p[1]) + ca.exp(-ca.fabs(z[2])) + ca.sign(z[0]) * ca.sqrt(1 + z[1] ** 2),
        ca.if_else(z[0] > p[1], ca.cos(z[1]), ca.tanh(z[2])) + ca.floor(z[0] * 3) / 7 + z[1] ** 3,
    )
    sample = ca.vertcat(z, f, ca.fmax(z[0], z[1]), ca.log1p(z[2] ** 2), 1 / (2 + z[1]))
    return ca.Function("toy", [z, p, h], [z + h * f, sample], ["z", "p", "dt"], ["z_next", "sample"])


def sx_chunk(step: ca.Function, n: int, batch: int) -> ca.Function:
    return rk4_chunk(step, n).map(batch)


def casadi_c_chunk(step: ca.Function, n: int, batch: int, build_dir) -> NumpyCaller:
    """CasADi's scalar generated C of the chunk, the compiled backend below VECTOR_MIN_BATCH."""
    fn = compiled_chunk(step, n, batch, vectorize=False, build_dir=build_dir)
    assert isinstance(fn, NumpyCaller)
    return fn


def rel_diff(a, b) -> float:
    """Largest |a - b| / max(1, |b|) over the finite entries; NaN and infinities must match."""
    a, b = np.asarray(a), np.asarray(b)
    finite = np.isfinite(b)
    np.testing.assert_array_equal(a[~finite], b[~finite])
    return float((np.abs(a[finite] - b[finite]) / np.maximum(1.0, np.abs(b[finite]))).max())


# ------------------------------------------------------------------ no compiler needed
def test_source_rejects_a_step_of_another_signature():
    x = ca.SX.sym("x", 2)
    with pytest.raises(ParameterError, match="z_next"):
        vector_source(ca.Function("f", [x, ca.SX.sym("dt")], [x]), "f")
    with pytest.raises(ParameterError, match="scalar"):
        vector_source(ca.Function("f", [x, ca.SX.sym("dt", 2)], [x, x]), "f")
    mx = ca.MX.sym("x", 2)
    with pytest.raises(ParameterError, match="SX Function"):
        vector_source(ca.Function("f", [mx, ca.MX.sym("dt")], [mx, mx]), "f")
    with pytest.raises(ParameterError, match="lanes"):
        vector_source(toy_step(), "f", lanes=0)


def test_source_refuses_an_operation_it_does_not_translate():
    z, h = ca.SX.sym("z", 1), ca.SX.sym("dt")
    step = ca.Function("g", [z, h], [z + h * ca.erfinv(z), z])
    with pytest.raises(CodegenError, match="OP_ERFINV"):
        vector_source(step, "g")


def test_source_is_one_lane_loop_per_instruction_without_fast_math_flags():
    step = with_cse(Simulator().step, "tiltcas_rk4_step")
    src = vector_source(step, "v", lanes=4)
    # one lane loop per operation and output; inputs and constants are read where used
    ops = [step.instruction_id(k) for k in range(step.n_instructions())]
    n_read = sum(op in (ca.OP_INPUT, ca.OP_CONST) for op in ops)
    assert sum(ln.startswith("  L_ ") for ln in src.splitlines()) == len(ops) - n_read
    n_w = int(re.search(r"double w\[(\d+)\]\[LANES\];", src).group(1))
    used = {int(m) for m in re.findall(r"w\[(\d+)\]\[l\]", src)}
    assert used == set(range(n_w)) and n_w <= step.sz_w()  # lowest free slot first: no gaps
    assert "#define LANES 4" in src
    from tiltcas.codegen.vectorize import VECTOR_FLAGS

    assert "-ffp-contract=off" in VECTOR_FLAGS
    assert not any("fast-math" in f or "march=native" in f or "unsafe" in f for f in VECTOR_FLAGS)


def test_vectorize_policy(monkeypatch):
    monkeypatch.delenv(VECTORIZE_ENV, raising=False)
    assert vectorize_policy() == "auto"
    monkeypatch.setenv(VECTORIZE_ENV, "0")
    assert vectorize_policy() == "off"
    monkeypatch.setenv(VECTORIZE_ENV, "sometimes")
    with pytest.raises(ParameterError, match=VECTORIZE_ENV):
        vectorize_policy()


def test_preferred_lanes_from_the_cpu_flags_or_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv(LANES_ENV, raising=False)
    cases = [
        ("processor\t: 0\nflags\t\t: fpu sse2 avx avx2 fma avx512f avx512dq\n", 8),
        ("processor\t: 0\nflags\t\t: fpu sse2 avx avx2 fma avx512_vnni_x\n", 4),  # no avx512f token
        ("processor\t: 0\nFeatures\t: fp asimd\n", 4),  # no flags line (aarch64)
    ]
    for i, (text, lanes) in enumerate(cases):
        info = tmp_path / f"cpuinfo{i}"  # a new file each time: the flags are read once per path
        monkeypatch.setattr(vectorize, "CPUINFO", str(info))
        info.write_text(text)
        assert vectorize.cpu_has_avx512() == (lanes == 8)
        assert preferred_lanes() == lanes
    monkeypatch.setattr(vectorize, "CPUINFO", str(tmp_path / "none"))
    assert preferred_lanes() == 4  # no such file (not Linux)
    monkeypatch.setenv(LANES_ENV, " 6 ")
    assert preferred_lanes() == 6
    for bad in ("0", "65", "eight", "4.5"):
        monkeypatch.setenv(LANES_ENV, bad)
        with pytest.raises(ParameterError, match=rf"{LANES_ENV}.*{re.escape(bad)}.*1 to 64"):
            preferred_lanes()


# ------------------------------------------------------------------ compiled
@needs_cc
def test_toy_step_same_bits_on_every_compiled_path_and_near_the_vm(tmp_path):
    step = toy_step()
    rng = np.random.default_rng(3)
    for batch, lanes, threads in [(1, 4, 1), (13, 4, 2), (29, 4, 3), (8, 8, 1)]:
        z = rng.normal(size=(3, batch))
        p = rng.normal(size=(2, batch))
        vc = vector_chunk(step, 40, threads=threads, lanes=lanes, build_dir=tmp_path)
        assert isinstance(vc, VectorChunk) and vc.lanes == lanes
        z_end, S = vc(z, p, 0.05)
        z_c, S_c = casadi_c_chunk(step, 40, batch, tmp_path)(z, p, 0.05)
        np.testing.assert_array_equal(z_end, z_c)
        np.testing.assert_array_equal(S, S_c)
        z_ref, S_ref = sx_chunk(step, 40, batch)(z, p, 0.05)
        assert rel_diff(z_end, z_ref) <= 1e-13 and rel_diff(S, S_ref) <= 1e-13


@needs_cc
def test_callers_in_several_threads_share_the_part_threads_and_get_the_same_bits(tmp_path):
    """Parts of a batch run in one pool per process; concurrent callers neither wait on
    each other forever nor mix their flights (each result equals its own serial call)."""
    from concurrent.futures import ThreadPoolExecutor

    from tiltcas.codegen import vectorize

    step = toy_step()
    rng = np.random.default_rng(11)
    vc = vector_chunk(step, 60, threads=3, lanes=4, build_dir=tmp_path)
    serial = vector_chunk(step, 60, threads=1, lanes=4, build_dir=tmp_path)
    cases = [(rng.normal(size=(3, 12 + k)), rng.normal(size=(2, 12 + k))) for k in range(6)]
    want = [serial(z, p, 0.05) for z, p in cases]
    with ThreadPoolExecutor(4) as callers:
        got = list(callers.map(lambda c: vc(c[0], c[1], 0.05), cases))
    for (z_end, S), (z_ref, S_ref) in zip(got, want, strict=True):
        np.testing.assert_array_equal(z_end, z_ref)
        np.testing.assert_array_equal(S, S_ref)
    pid, size, pool = vectorize._POOL  # noqa: SLF001 - the pool outlives the calls
    assert pid == os.getpid() and size >= 2 and vectorize._pool(2) is pool  # noqa: SLF001


@needs_cc
def test_calls_sharing_a_flight_counter_step_each_flight_once(tmp_path):
    """The threads of a batch share one counter: a call steps the flights from the counter's
    value on, and a call that finds the counter spent steps none (writes nothing)."""
    import ctypes

    step = toy_step()
    rng = np.random.default_rng(5)
    batch, n = 11, 30
    z = np.asfortranarray(rng.normal(size=(3, batch)))
    p = np.asfortranarray(rng.normal(size=(2, batch)))
    vc = vector_chunk(step, n, threads=1, lanes=4, build_dir=tmp_path)
    z_ref, S_ref = vc(z, p, 0.05)

    def call(counter):
        z_end = np.full((3, batch), -7.0, order="F")
        S = np.full((n, vc.ns * batch), -7.0, order="F")
        ptrs = (ctypes.c_void_p * 1)(p.ctypes.data)
        status = vc._fn(  # noqa: SLF001 - the C entry point itself
            z.ctypes.data, ptrs, 0.05, batch, n, z_end.ctypes.data, S.ctypes.data, n, counter.ctypes.data
        )
        assert status == 0
        return z_end, S

    counter = np.array([4], dtype=np.int32)  # flights 0-3 taken by another call
    z_end, S = call(counter)
    np.testing.assert_array_equal(z_end[:, 4:], z_ref[:, 4:])
    np.testing.assert_array_equal(S[:, 4 * vc.ns :], S_ref[:, 4 * vc.ns :])
    assert (z_end[:, :4] == -7.0).all() and (S[:, : 4 * vc.ns] == -7.0).all()
    # every lane load takes one number: 7 flights, then 4 empty lanes' loads
    assert int(counter[0]) == batch + 4
    z_end, S = call(counter)  # the counter is spent: nothing stepped, nothing written
    assert (z_end == -7.0).all() and (S == -7.0).all()


@needs_cc
def test_fmin_fmax_bit_identical_to_casadi_on_special_values(tmp_path):
    """fmin / fmax, written as selects, give CasADi's bits on signed zeros, infinities, NaN."""
    z, h = ca.SX.sym("z", 2), ca.SX.sym("dt")
    step = ca.Function(
        "minmax",
        [z, h],
        [z + 0 * h, ca.vertcat(ca.fmin(z[0], z[1]), ca.fmax(z[0], z[1]))],
        ["z", "dt"],
        ["z_next", "sample"],
    )
    special = [0.0, -0.0, 1.0, -1.0, 5e-324, -5e-324, np.inf, -np.inf, np.nan, -np.nan]
    pairs = np.array([(a, b) for a in special for b in special]).T  # (2, 100)
    for lanes in (1, 4):
        _, S = vector_chunk(step, 1, lanes=lanes, build_dir=tmp_path)(pairs, 0.0)
        _, S_ref = sx_chunk(step, 1, pairs.shape[1])(pairs, 0.0)
        np.testing.assert_array_equal(S.view(np.uint64), np.asarray(S_ref).view(np.uint64))


@needs_cc
def test_atan2_special_values_on_every_compiled_path(tmp_path):
    """Signed zeros, infinities, NaN, subnormals: C99 Annex F's values (glibc's bits), any lanes."""
    z, h = ca.SX.sym("z", 2), ca.SX.sym("dt")
    step = ca.Function("at2", [z, h], [z + 0 * h, ca.atan2(z[0], z[1])], ["z", "dt"], ["z_next", "sample"])
    special = [0.0, -0.0, 1.0, -1.0, 5e-324, -5e-324, 2.2e-308, 1e308, -1e308, np.inf, -np.inf, np.nan]
    pairs = np.array([(a, b) for a in special for b in special]).T  # (2, 144): y, x
    outs = [vector_chunk(step, 1, lanes=lanes, build_dir=tmp_path)(pairs, 0.0)[1] for lanes in (1, 4, 8)]
    outs.append(casadi_c_chunk(step, 1, pairs.shape[1], tmp_path)(pairs, 0.0)[1])
    for o in outs[1:]:
        np.testing.assert_array_equal(o.view(np.uint64), outs[0].view(np.uint64))
    got, libm = outs[0].ravel(), np.arctan2(pairs[0], pairs[1])
    nan = np.isnan(libm)
    np.testing.assert_array_equal(np.isnan(got), nan)
    exact = ~nan & (
        np.isinf(pairs).any(axis=0) | (pairs == 0).any(axis=0) | (np.abs(pairs[0]) == np.abs(pairs[1]))
    )
    assert exact.sum() > 60
    np.testing.assert_array_equal(got[exact].view(np.uint64), libm[exact].view(np.uint64))  # signs of 0 too
    assert np.abs(got[~nan] - libm[~nan]).max() <= 2 * np.spacing(np.pi)


def _edge_points(rng, n):
    """(y, x) pairs: random magnitudes, the unit circle, the diagonal, subnormals, huge values."""
    sign = lambda: rng.choice([-1.0, 1.0], n)  # noqa: E731
    e = rng.uniform(-40, 40, n)
    groups = [
        (
            sign() * rng.uniform(1, 2, n) * 2.0 ** np.round(e),
            sign() * rng.uniform(1, 2, n) * 2.0 ** np.round(e + rng.normal(0, 4, n)),
        ),
        (np.sin(th := rng.uniform(-np.pi, np.pi, n)), np.cos(th)),
        (sign() * rng.uniform(0.999, 1.001, n), sign() * 1.0),  # near |y| = |x| (the swap)
        (sign() * rng.uniform(1e-9, 1e-6, n), sign() * 1.0),  # near the axes
        (sign() * 2.0 ** rng.uniform(-1074, -1022, n), sign() * 2.0 ** rng.uniform(-1074, -1000, n)),
        (sign() * 2.0 ** rng.uniform(-1074, -1022, n), sign() * rng.uniform(0.5, 2, n)),
        (sign() * 2.0 ** rng.uniform(900, 1023.9, n), sign() * 2.0 ** rng.uniform(900, 1023.9, n)),
        (sign() * 2.0 ** rng.uniform(-1000, 1000, n), sign() * 2.0 ** rng.uniform(-1000, 1000, n)),
    ]
    return np.concatenate([g[0] for g in groups]), np.concatenate([g[1] for g in groups])


@needs_cc
def test_atan2_error_against_mpmath_and_the_same_bits_scalar_and_vector(tmp_path):
    """Measured: at most 1.46 ulp (5e5 points), 1.28 on these; bound checked: 1.5 ulp. glibc: 0.52 ulp."""
    mp = pytest.importorskip("mpmath")
    src = (
        "#include <math.h>\n"
        + ATAN2_C
        + """
void scalar(const double* y, const double* x, double* r, int n) {
  for (int i = 0; i < n; ++i) { volatile double a = y[i], b = x[i]; r[i] = tiltcas_atan2(a, b); }
}
__attribute__((target_clones("avx2", "default")))
void vec(const double* restrict y, const double* restrict x, double* restrict r, int n) {
  for (int i = 0; i < n; ++i) r[i] = tiltcas_atan2(y[i], x[i]);
}
"""
    )
    import ctypes

    lib = ctypes.CDLL(
        str(build_source(src, "atan2_check", CompilerOptions(flags=VECTOR_FLAGS), tmp_path).library)
    )
    y, x = _edge_points(np.random.default_rng(5), 2500)

    def run(name):
        r = np.empty_like(y)
        getattr(lib, name)(*(ctypes.c_void_p(a.ctypes.data) for a in (y, x, r)), ctypes.c_int(y.size))
        return r

    scalar, vec = run("scalar"), run("vec")
    np.testing.assert_array_equal(scalar.view(np.uint64), vec.view(np.uint64))
    mp.mp.prec = 200
    worst = 0.0
    for yi, xi, ri in zip(y, x, scalar, strict=True):
        exact = mp.atan2(mp.mpf(yi), mp.mpf(xi))
        ulp = np.spacing(abs(float(exact))) if float(exact) != 0 else 5e-324
        worst = max(worst, float(abs(mp.mpf(ri) - exact)) / ulp)
    assert 0.5 < worst <= 1.5


def test_atan2_coefficients_are_the_chebyshev_interpolant():
    """ATAN2_COEFFICIENTS: P(t) = (atan(sqrt t)/sqrt t - 1)/t interpolated at 22 Chebyshev nodes."""
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 60
    n = len(ATAN2_COEFFICIENTS)
    nodes = [(1 + mp.cos(mp.pi * (k + mp.mpf(1) / 2) / n)) / 2 for k in range(n)]
    vals = [(mp.atan(mp.sqrt(t)) / mp.sqrt(t) - 1) / t for t in nodes]
    c = mp.lu_solve(mp.matrix([[t**j for j in range(n)] for t in nodes]), mp.matrix(vals))
    assert tuple(float(c[j]) for j in range(n)) == ATAN2_COEFFICIENTS
    mp.mp.dps = 15


def test_shared_atan2_rewrites_calls_not_other_names():
    src = (
        "#include <math.h>\ndouble f(double a, double b) { return atan2(a, b) + my_atan2(a) + x.atan2(b); }\n"
    )
    out = shared_atan2(src)
    assert "tiltcas_atan2(a, b)" in out and "my_atan2(a)" in out and "x.atan2(b)" in out
    assert out.count("static inline") == 1 and shared_atan2("int f(void);") == "int f(void);"
    with pytest.raises(CodegenError, match="math.h"):
        shared_atan2("double f(double a) { return atan2(a, a); }")


@needs_cc
def test_rk4_chunk_same_bits_vectorised_and_casadi_c_near_the_vm(tmp_path):
    sim = Simulator()
    rng = np.random.default_rng(7)
    batch = 11
    gaits = rng.uniform(-1.4, 1.4, size=(batch, 4))
    x0 = np.tile(paper_initial_state(), (batch, 1)) + rng.normal(scale=0.05, size=(batch, 22))
    z = np.vstack([np.full((1, batch), 0.3), closed_loop_state(x0).T])
    alloc = sim._allocations([tuple(g) for g in gaits])
    gains = np.tile(HURWITZ.as_vector()[:, None], (1, batch))
    offs = rng.normal(scale=0.1, size=(4, batch))
    vc = compiled_chunk(sim.step, 25, batch, threads=2, vectorize=True)
    assert isinstance(vc, VectorChunk)
    z_end, S = vc(z, alloc, gains, offs, 0.01)
    z_c, S_c = casadi_c_chunk(sim.step, 25, batch, None)(z, alloc, gains, offs, 0.01)
    np.testing.assert_array_equal(z_end, z_c)
    np.testing.assert_array_equal(S, S_c)
    z_ref, S_ref = sx_chunk(sim.step, 25, batch)(z, alloc, gains, offs, 0.01)
    assert rel_diff(z_end, z_ref) <= VM_TOLERANCE and rel_diff(S, S_ref) <= VM_TOLERANCE


def _flights(backend, gaits, config, threads, monkeypatch, policy="auto"):
    monkeypatch.setenv(VECTORIZE_ENV, policy)
    return Simulator(backend=backend).run_batch(gaits, HURWITZ, config=config, threads=threads)


@needs_cc
def test_flights_same_bits_for_any_batch_chunk_and_threads_and_the_vm_verdicts(monkeypatch):
    """Batches below and above VECTOR_MIN_BATCH, two chunk lengths, 1 and 2 threads: one result."""
    rng = np.random.default_rng(11)
    gaits = [tuple(g) for g in rng.uniform(-1.5, 1.5, size=(20, 4))]
    gaits += [tuple(g) for g in rng.uniform(-0.4, 0.4, size=(20, 4))] + [GAIT_1, GAIT_2]
    config = SimulationConfig(duration=3.0, dt=0.01, chunk=0.5)
    ref = _flights("compiled", gaits, config, 2, monkeypatch)  # one batch of 42: vectorised
    assert len(gaits) >= VECTOR_MIN_BATCH
    ends = [3.0 if r.verdict.t_fail is None else r.verdict.t_fail for r in ref]
    assert sum(t < 2.5 for t in ends) >= 5 and sum(t >= 3.0 - 1e-9 for t in ends) >= 5  # both kinds
    other = SimulationConfig(duration=3.0, dt=0.01, chunk=0.37)
    runs = {
        "batches of 7, CasADi's C": [
            r
            for i in range(0, len(gaits), 7)
            for r in _flights("compiled", gaits[i : i + 7], config, 1, monkeypatch)
        ],
        "one batch, CasADi's C": _flights("compiled", gaits, config, 2, monkeypatch, "off"),
        "batches of 17, chunk 0.37 s, one thread": [
            r
            for i in range(0, len(gaits), 17)
            for r in _flights("compiled", gaits[i : i + 17], other, 1, monkeypatch)
        ],
        "single flights, vectorised": [
            _flights("compiled", [g], config, 1, monkeypatch, "on")[0] for g in gaits[:6]
        ],
    }
    for name, results in runs.items():
        for a, b in zip(ref, results, strict=False):
            assert a.verdict == b.verdict, name
            for f in ("t", "x", "u", "attitude", "det_delta", "cond_delta", "min_abs_varpi"):
                np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f"{name}: {f}")
    sx = _flights("sx", gaits, config, 1, monkeypatch)
    worst = 0.0
    for a, b in zip(ref, sx, strict=True):
        assert a.verdict == b.verdict
        np.testing.assert_array_equal(a.t, b.t)
        worst = max(worst, rel_diff(a.x, b.x), rel_diff(a.u, b.u))
    assert worst <= VM_TOLERANCE


@needs_cc
def test_flights_same_bits_at_four_and_eight_lanes(monkeypatch):
    """The paper's step in blocks of 4 and of 8 flights (AVX2's and AVX-512's choice): one result."""
    rng = np.random.default_rng(12)
    gaits = [tuple(g) for g in rng.uniform(-1.5, 1.5, size=(12, 4))] + [GAIT_1, GAIT_2]
    gaits += [tuple(g) for g in rng.uniform(-0.4, 0.4, size=(7, 4))]
    config = SimulationConfig(duration=3.0, dt=0.01, chunk=0.5)
    runs = {}
    for lanes in (4, 8):
        monkeypatch.setenv(LANES_ENV, str(lanes))
        runs[lanes] = _flights("compiled", gaits, config, 2, monkeypatch, "on")
        assert vector_chunk(with_cse(Simulator().step, "tiltcas_rk4_step"), 1).lanes == lanes
    ends = [3.0 if r.verdict.t_fail is None else r.verdict.t_fail for r in runs[4]]
    assert sum(t < 2.5 for t in ends) >= 3 and sum(t >= 3.0 - 1e-9 for t in ends) >= 3  # both kinds
    for a, b in zip(runs[4], runs[8], strict=True):
        assert a.verdict == b.verdict
        for f in ("t", "x", "u", "attitude", "det_delta", "cond_delta", "min_abs_varpi"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


@needs_cc
@pytest.mark.parametrize("policy", ["off", "on"])
def test_last_sample_of_a_compiled_flight_is_the_chunk_sample_of_a_longer_flight(monkeypatch, policy):
    """The sample at t = duration comes from the compiled step, like every other sample.

    A flight of 2 s and the same flight of 2.5 s: the 2 s flight's last sample (state, U,
    det, cond, attitude) has the bits of the longer flight's sample at 2 s, which its chunk
    wrote. A last sample from the virtual machine (the C library's atan2), as before,
    differed from it in 14 of these 21 flights.
    """
    rng = np.random.default_rng(3)
    gaits = [tuple(np.asarray(GAIT_1) + rng.uniform(-0.3, 0.3, 4)) for _ in range(24)]
    short = _flights("compiled", gaits, SimulationConfig(duration=2.0, dt=0.01), 1, monkeypatch, policy)
    longer = _flights("compiled", gaits, SimulationConfig(duration=2.5, dt=0.01), 1, monkeypatch, policy)
    reached = 0
    for a, b in zip(short, longer, strict=True):
        n = len(a.t)
        if n < 201:  # ended early: its last sample is its event's, written by the chunk
            continue
        reached += 1
        assert b.t[n - 1] == a.t[-1] == 2.0
        for f in ("x", "u", "attitude", "det_delta", "cond_delta"):
            np.testing.assert_array_equal(getattr(a, f)[-1], getattr(b, f)[n - 1], err_msg=f)
            np.testing.assert_array_equal(getattr(a, f)[:-1], getattr(b, f)[: n - 1], err_msg=f)
    assert reached >= 8


@needs_cc
@pytest.mark.parametrize("policy", ["off", "on"])
def test_last_sample_of_a_sampled_controller_flight_is_the_chunk_sample_of_a_longer_flight(
    monkeypatch, policy
):
    """The same with a sampled controller (100 Hz, rigid plant): the chunk steps control periods.

    Before, the last sample came from the virtual machine's period step and differed in 7
    of these 15 flights that reach the end.
    """
    from tiltcas.flight.vehicles import ControlTiming, PlantOptions, VehicleSpec

    monkeypatch.setenv(VECTORIZE_ENV, policy)
    rng = np.random.default_rng(3)
    gaits = [tuple(np.asarray(GAIT_1) + rng.uniform(-0.3, 0.3, 4)) for _ in range(20)]
    spec = VehicleSpec(plant=PlantOptions("rigid"), design="rigid", timing=ControlTiming(100.0))
    sim = Simulator(spec, backend="compiled")
    short = sim.run_batch(gaits, config=SimulationConfig(duration=1.0, dt=0.01))
    longer = sim.run_batch(gaits, config=SimulationConfig(duration=1.5, dt=0.01))
    reached = 0
    for a, b in zip(short, longer, strict=True):
        n = len(a.t)
        if n < 101:
            continue
        reached += 1
        assert b.t[n - 1] == a.t[-1] == 1.0
        for f in ("x", "u", "attitude", "det_delta", "cond_delta"):
            np.testing.assert_array_equal(getattr(a, f)[-1], getattr(b, f)[n - 1], err_msg=f)
    assert reached >= 8


@needs_cc
def test_with_steps_calls_the_same_library_for_another_length(tmp_path):
    """A 2-step chunk made by with_steps gives the first two steps of the 5-step chunk's bits."""
    step = with_cse(toy_step(), "toy")
    five = vector_chunk(step, 5, build_dir=tmp_path)
    two = five.with_steps(2)
    assert two.library == five.library and two.n_steps == 2 and two.threads == five.threads
    rng = np.random.default_rng(5)
    z = rng.uniform(-1, 1, (step.nnz_in(0), 6))
    params = [rng.uniform(0.5, 1.5, (step.nnz_in(i), 6)) for i in range(1, step.n_in() - 1)]
    _, s5 = five(z, *params, 0.01)
    _, s2 = two(z, *params, 0.01)
    ns = step.nnz_out(1)
    np.testing.assert_array_equal(
        np.asarray(s2).T.reshape(6, ns, 2), np.asarray(s5).T.reshape(6, ns, 5)[:, :, :2]
    )
    with pytest.raises(ParameterError, match="n_steps"):
        five.with_steps(0)
