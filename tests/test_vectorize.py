"""Batch-vectorised C of the RK4 step: bit-identical to CasADi's SX virtual machine.

The reference is CasADi itself evaluating the same SX algorithm (the SX backend of the
simulator, and ``Function.map`` of a step), an independent implementation of every
operation: the vectorised C must reproduce it bit for bit (``assert_array_equal``), on
the simulator's step (flights that end early included) and on a synthetic step that
exercises operations the plant does not use (genericity over the step Function).
"""

from __future__ import annotations

import shutil

import casadi as ca
import numpy as np
import pytest

from tiltcas.codegen import with_cse
from tiltcas.codegen.backend import VECTORIZE_ENV, compiled_chunk, vectorize_policy
from tiltcas.codegen.vectorize import VectorChunk, vector_chunk, vector_source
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
    assert sum(ln.startswith("  L_ ") for ln in src.splitlines()) == step.n_instructions()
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


# ------------------------------------------------------------------ compiled
@needs_cc
def test_toy_step_bit_identical_to_sx_any_batch_and_threads(tmp_path):
    step = toy_step()
    rng = np.random.default_rng(3)
    for batch, lanes, threads in [(1, 4, 1), (13, 4, 2), (8, 8, 1)]:
        z = rng.normal(size=(3, batch))
        p = rng.normal(size=(2, batch))
        vc = vector_chunk(step, 40, threads=threads, lanes=lanes, build_dir=tmp_path)
        assert isinstance(vc, VectorChunk) and vc.lanes == lanes
        z_end, S = vc(z, p, 0.05)
        z_ref, S_ref = sx_chunk(step, 40, batch)(z, p, 0.05)
        np.testing.assert_array_equal(z_end, np.asarray(z_ref))
        np.testing.assert_array_equal(S, np.asarray(S_ref))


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
def test_rk4_chunk_bit_identical_to_sx_on_random_states():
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
    z_ref, S_ref = sx_chunk(sim.step, 25, batch)(z, alloc, gains, offs, 0.01)
    np.testing.assert_array_equal(z_end, np.asarray(z_ref))
    np.testing.assert_array_equal(S, np.asarray(S_ref))


@needs_cc
def test_flights_bit_identical_to_the_sx_backend_including_early_exits(monkeypatch):
    monkeypatch.setenv(VECTORIZE_ENV, "on")
    rng = np.random.default_rng(11)
    gaits = [tuple(g) for g in rng.uniform(-1.5, 1.5, size=(20, 4))]
    gaits += [tuple(g) for g in rng.uniform(-0.4, 0.4, size=(20, 4))] + [GAIT_1, GAIT_2]
    config = SimulationConfig(duration=3.0, dt=0.01, chunk=0.5)
    sx = Simulator(backend="sx").run_batch(gaits, HURWITZ, config=config, threads=1)
    vec = Simulator(backend="compiled").run_batch(gaits, HURWITZ, config=config, threads=2)
    ends = [3.0 if r.verdict.t_fail is None else r.verdict.t_fail for r in sx]
    assert sum(t < 2.5 for t in ends) >= 5 and sum(t >= 3.0 - 1e-9 for t in ends) >= 5  # both kinds
    for a, b in zip(sx, vec, strict=True):
        assert a.verdict == b.verdict
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(a.min_abs_varpi, b.min_abs_varpi)
