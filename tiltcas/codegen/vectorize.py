"""Batch-vectorised C of an SX step Function: the batch innermost, lanes of a SIMD register.

CasADi's code generator writes one flight's arithmetic as scalar C; a core's vector
units (4 doubles with AVX2, 8 with AVX-512) then sit idle. This module reads the
algorithm of an SX Function instruction by instruction (``n_instructions``,
``instruction_id``, ``instruction_input``, ``instruction_output``,
``instruction_constant``) and writes the same algorithm over a block of ``lanes``
flights at once, in structure-of-arrays layout: every work variable is ``lanes``
doubles, every instruction a loop over the lanes, which the compiler turns into vector
instructions. A driver loops over blocks and over the steps of a chunk (the RK4 loop
of :func:`tiltcas.flight.simulator.rk4_chunk`), in the memory layout of
:func:`tiltcas.codegen.backend.compiled_chunk`.

Bit-identity with CasADi's SX virtual machine holds by construction: every lane
performs the same IEEE operations in the same order (the C expression of each operation
is the one of CasADi's ``casadi_math``; ``fmin`` and ``fmax`` are selects with the bits
of its virtual machine), the transcendental functions are the same libm calls per lane,
and the flags forbid what could change a rounding: no ``-ffast-math``,
``-ffp-contract=off`` (no fused multiply-add contraction). :data:`VECTOR_FLAGS` says why
each flag is there. The tests check the identity on flights, including flights that end
early. CasADi's *generated* C (the scalar compiled backend of batches below
:data:`~tiltcas.codegen.backend.VECTOR_MIN_BATCH`) calls libm's ``fmin``/``fmax``, which
on a tie of signed zeros (``fmin(0.0, -0.0)``) return the second argument on glibc
x86-64, where the virtual machine returns the first: the builder rewrites those two
helpers as the same selects (:func:`tiltcas.codegen.builder.vm_min_max`), so all three
agree on every input and a sweep's numbers do not depend on its batch size.

Generic over the step Function: any SX Function ``step(z, p1, ..., pk, dt) ->
(z_next, sample)`` with dense vector inputs and outputs, ``z_next`` of the size of
``z`` and a scalar ``dt`` (the plant options of :mod:`tiltcas.flight.simulator` change the
sizes, not this code).
"""

from __future__ import annotations

import ctypes
import functools
import heapq
import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import casadi as ca
import numpy as np

from tiltcas.codegen.builder import ATAN2_C, DEFAULT_FLAGS, CompilerOptions, build_source
from tiltcas.errors import ArtifactMismatchError, CodegenError, ParameterError

__all__ = [
    "AVX512_LANES",
    "DEFAULT_LANES",
    "LANES_ENV",
    "MAX_LANES",
    "cpu_has_avx512",
    "preferred_lanes",
    "VECTOR_FLAGS",
    "GCC_ONLY_FLAGS",
    "vector_source",
    "VectorChunk",
    "vector_chunk",
]

#: Flights per block (lanes of every work variable) on a CPU without AVX-512: one AVX2
#: register. Every instruction of the step is a loop over the lanes through the work vector
#: in memory, so a block's work vector (205 slots for the paper's step) stays in the level-1
#: cache at 4 lanes (6.5 kB) better than at 8 (13 kB): on a 2-core AMD EPYC with AVX2 (Zen
#: 3), the raw 2000-step chunk of 64 flights took 0.88 against 1.07 ms of CPU per flight (4
#: and 8 lanes, interleaved builds, ``benchmarks/bench_vector_floor.py``) when the machine
#: was slow, and 0.59-0.60 against 0.63 when it was fast; 2 lanes took twice as long. The
#: lanes change no number (each lane is its own flight; the tests compare 1, 4 and 8).
DEFAULT_LANES = 4

#: Flights per block where the CPU has AVX-512F: one 512-bit register. On a 2-core AMD EPYC
#: with AVX-512 (Zen 5 class: ``avx512_vp2intersect``, ``avx512_bf16``), 8 lanes against 4:
#: the raw 2000-step chunk of 64 flights 0.204 against 0.318 ms of CPU per flight, and
#: ``Simulator.run_batch`` of 64 flights on 2 threads 0.326 against 0.458 ms (median of 15
#: interleaved pair ratios 0.72); from 5 flights on 27 % less, for 1-3 flights 2-5 % more
#: (one block of 8 lanes mostly empty). Its library takes about 1.4x as long to compile
#: (15.6 against 10.9 s for the paper's step). Not measured on other AVX-512 CPUs (Zen 4
#: splits a 512-bit operation in two; some Intel cores lower their clock): set
#: :data:`LANES_ENV` to choose.
AVX512_LANES = 8

#: Environment variable that sets the flights per block of every vectorised chunk (an
#: integer from 1 to :data:`MAX_LANES`), instead of :func:`preferred_lanes`'s choice.
LANES_ENV = "TILTCAS_VECTOR_LANES"

#: The most lanes :data:`LANES_ENV` may ask for (a block's work vector grows with them).
MAX_LANES = 64

#: Where :func:`cpu_has_avx512` reads the CPU's flags (Linux).
CPUINFO = "/proc/cpuinfo"


def cpu_has_avx512() -> bool:
    """True if this CPU and OS run AVX-512F code (Linux's ``/proc/cpuinfo`` flags; else False).

    The kernel lists ``avx512f`` only where it also saves the 512-bit registers, which is
    what the ``target_clones`` loader of the library checks too. Read once per process.
    """
    return _lists_avx512f(CPUINFO)


@functools.lru_cache(maxsize=4)
def _lists_avx512f(path: str) -> bool:
    try:
        with open(path, encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return "avx512f" in line.split(":", 1)[-1].split()
    except OSError:
        pass
    return False


def preferred_lanes() -> int:
    """Flights per block of a vectorised chunk on this machine.

    :data:`LANES_ENV` if set, else :data:`AVX512_LANES` where :func:`cpu_has_avx512`, else
    :data:`DEFAULT_LANES`. The lanes change no number, only the time (and the library: each
    count is its own build in the cache).

    Raises
    ------
    ParameterError
        If :data:`LANES_ENV` is not an integer from 1 to :data:`MAX_LANES`.
    """
    value = os.environ.get(LANES_ENV, "").strip()
    if value:
        try:
            lanes = int(value)
        except ValueError:
            lanes = 0
        if not 1 <= lanes <= MAX_LANES:
            raise ParameterError(LANES_ENV, value, f"an integer from 1 to {MAX_LANES}")
        return lanes
    return AVX512_LANES if cpu_has_avx512() else DEFAULT_LANES


#: Flags of the vectorised library. ``-O3`` turns on gcc's loop vectoriser;
#: ``-ffp-contract=off`` forbids fusing a multiply and an add into one FMA (one rounding
#: instead of two: not the scalar path's result); ``-fno-math-errno`` lets ``sqrt`` be
#: the vector instruction (IEEE, correctly rounded, same value) rather than a libm call
#: kept for ``errno``; ``-fno-trapping-math`` lets gcc if-convert the selects of the shared
#: atan2 (:data:`tiltcas.codegen.builder.ATAN2_C`), whose ordered comparisons may raise
#: the invalid flag on NaN: without it the loop over the lanes keeps its branches and is
#: not vectorised (floating-point traps are off in every process; no value changes);
#: ``-fno-semantic-interposition`` as for the scalar library; ``-fschedule-insns
#: -fsched-pressure`` turn on gcc's instruction scheduling before register allocation
#: (off by default on x86), mindful of register pressure: the step's values live in vector
#: registers and its RK4 stages are long dependency chains, which the scheduler interleaves
#: (it moves instructions, never changes one: the same bits, checked by the tests). On this
#: 2-core AMD EPYC (AVX2) the paper's 2000-step judged chunk of 64 flights took 0.48 against
#: 0.55 ms of CPU per flight (interleaved builds, three runs: -11 to -13 %); CasADi's scalar
#: C gains nothing from it (1.98 against 1.97 ms), so the scalar flags stay as they are. No
#: ``-march=native``: a library in a shared cache must run on every machine of a
#: cluster. The instruction set is chosen at load time instead: the evaluation is
#: compiled for AVX-512, AVX2 and the x86-64 baseline (``target_clones``) and the
#: loader picks the best one the CPU has; none of them changes a rounding.
VECTOR_FLAGS: tuple[str, ...] = (
    *DEFAULT_FLAGS,
    "-ffp-contract=off",
    "-fno-math-errno",
    "-fno-trapping-math",
    "-fno-semantic-interposition",
    "-fschedule-insns",
    "-fsched-pressure",
)

#: The flags of :data:`VECTOR_FLAGS` that only gcc takes: a compiler that rejects one
#: builds the chunk without them (:func:`tiltcas.codegen.compiled_chunk`); they change no
#: number, only speed.
GCC_ONLY_FLAGS: tuple[str, ...] = ("-fno-semantic-interposition", "-fschedule-insns", "-fsched-pressure")

# C expression of each operation, as in CasADi's casadi_math (calc.hpp): x, y are
# the operands. Only operations whose scalar semantics is stated here are accepted.
_UNARY = {
    "OP_ASSIGN": "{x}",
    "OP_NEG": "-{x}",
    "OP_EXP": "exp({x})",
    "OP_LOG": "log({x})",
    "OP_SQRT": "sqrt({x})",
    "OP_SQ": "{x}*{x}",
    "OP_TWICE": "2.*{x}",
    "OP_INV": "1./{x}",
    "OP_SIN": "sin({x})",
    "OP_COS": "cos({x})",
    "OP_TAN": "tan({x})",
    "OP_ASIN": "asin({x})",
    "OP_ACOS": "acos({x})",
    "OP_ATAN": "atan({x})",
    "OP_SINH": "sinh({x})",
    "OP_COSH": "cosh({x})",
    "OP_TANH": "tanh({x})",
    "OP_ASINH": "asinh({x})",
    "OP_ACOSH": "acosh({x})",
    "OP_ATANH": "atanh({x})",
    "OP_ERF": "erf({x})",
    "OP_LOG1P": "log1p({x})",
    "OP_EXPM1": "expm1({x})",
    "OP_FLOOR": "floor({x})",
    "OP_CEIL": "ceil({x})",
    "OP_FABS": "fabs({x})",
    "OP_SIGN": "({x}<0 ? -1. : ({x}>0 ? 1. : {x}))",
    "OP_NOT": "(double)(!{x})",
}
_BINARY = {
    "OP_ADD": "{x}+{y}",
    "OP_SUB": "{x}-{y}",
    "OP_MUL": "{x}*{y}",
    "OP_DIV": "{x}/{y}",
    "OP_POW": "pow({x},{y})",
    "OP_CONSTPOW": "pow({x},{y})",
    # The shared atan2 of every compiled path (codegen.builder.ATAN2_C): IEEE operations
    # and selects, inlined and vectorised, in place of one libm call per lane.
    "OP_ATAN2": "tiltcas_atan2({x},{y})",
    # fmin / fmax as selects that CasADi's SX virtual machine matches bit for bit (a tie
    # of signed zeros gives x, NaN in x gives y, NaN in y gives x); libm's fmin / fmax,
    # which CasADi's generated C calls, give y on a tie on glibc x86-64 (the builder
    # rewrites that C's helpers to these selects: codegen.builder.vm_min_max). Inlined (and
    # vectorised) instead of a libm call per lane: the 20 s tracking flight's chunk, with
    # 54 of them per step, 2.57 -> 2.41 ms. tests/test_vectorize.py compares the bits
    # with the virtual machine on signed zeros, infinities and NaN.
    "OP_FMIN": "({y}<{x} || {x}!={x} ? {y} : {x})",
    "OP_FMAX": "({y}>{x} || {x}!={x} ? {y} : {x})",
    "OP_FMOD": "fmod({x},{y})",
    "OP_HYPOT": "hypot({x},{y})",
    "OP_COPYSIGN": "copysign({x},{y})",
    "OP_LT": "(double)({x}<{y})",
    "OP_LE": "(double)({x}<={y})",
    "OP_EQ": "(double)({x}=={y})",
    "OP_NE": "(double)({x}!={y})",
    "OP_AND": "(double)({x}&&{y})",
    "OP_OR": "(double)({x}||{y})",
    "OP_IF_ELSE_ZERO": "({x}==0 ? 0. : {y})",
}


def _op_tables() -> tuple[dict[int, str], dict[int, str]]:
    un = {getattr(ca, k): v for k, v in _UNARY.items() if hasattr(ca, k)}
    bi = {getattr(ca, k): v for k, v in _BINARY.items() if hasattr(ca, k)}
    return un, bi


def _op_name(op: int) -> str:
    for k in dir(ca):
        if k.startswith("OP_") and getattr(ca, k) == op:
            return k
    return str(op)


def _c_double(v: float) -> str:
    """A C literal of exactly the double ``v`` (shortest round-trip repr, or a macro)."""
    v = float(v)
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    return repr(v)


def _check_step(step: ca.Function) -> tuple[int, list[int], int]:
    """Sizes (nx, parameter sizes, n_sample) of a step ``(z, p..., dt) -> (z_next, sample)``."""
    if not step.is_a("SXFunction"):
        raise ParameterError("step", step.name(), "an SX Function (the vectoriser reads its instructions)")
    if step.n_in() < 2 or step.n_out() != 2:
        raise ParameterError(
            "step", f"{step.n_in()} inputs, {step.n_out()} outputs", "(z, p..., dt) -> (z_next, sample)"
        )
    for i in range(step.n_in()):
        if not step.sparsity_in(i).is_dense() or step.size2_in(i) != 1:
            raise ParameterError(f"{step.name()}.{step.name_in(i)}", step.size_in(i), "a dense column")
    for i in range(2):
        if not step.sparsity_out(i).is_dense() or step.size2_out(i) != 1:
            raise ParameterError(f"{step.name()}.{step.name_out(i)}", step.size_out(i), "a dense column")
    nx = step.nnz_in(0)
    if step.nnz_out(0) != nx:
        raise ParameterError(f"{step.name()}.{step.name_out(0)}", step.nnz_out(0), f"{nx} entries, as z")
    if step.nnz_in(step.n_in() - 1) != 1:
        raise ParameterError(
            f"{step.name()}.{step.name_in(step.n_in() - 1)}", step.size_in(step.n_in() - 1), "a scalar"
        )
    return nx, [step.nnz_in(i) for i in range(1, step.n_in() - 1)], step.nnz_out(1)


def _body(fn: ca.Function) -> tuple[list[str], int]:
    """One C statement per operation of ``fn``: a loop over the lanes ``l`` of ``w[.][l]``.

    The operations are CasADi's instructions in CasADi's order, but the values get work
    slots of their own: the instruction list is read as a graph (each value is the
    instruction that makes it), inputs and constants are read where they are used
    (``a0[3*LANES+l]``, ``0.5``) instead of being copied into the work vector first, and
    each value takes the lowest slot free at its instruction (a slot is freed after the
    last use of its value); the outputs are written at the end. Every lane performs the
    same IEEE operations on the same operands as CasADi's virtual machine, only the
    storage differs, so the bits are the same. On this 2-core AMD EPYC (AVX2) the 2000-step
    chunk of the paper's step took 0.59-0.60 against 0.66 ms of CPU per flight with
    CasADi's own slots and input copies (``benchmarks/bench_vector_floor.py``, interleaved).
    Every loop has a constant trip count and no dependence between lanes, which gcc's loop
    vectoriser turns into one vector operation per register width; libm calls stay one
    call per lane.

    Returns
    -------
    lines : list of str
    n_slots : int
        Size of the work vector (values alive at once, at most).
    """
    un, bi = _op_tables()
    value_of: dict[int, int] = {}  # CasADi work slot -> the value (instruction index) it holds
    ops: list[tuple[int, int, tuple[int, ...]]] = []  # (instruction, op, operand values)
    operand: dict[int, str] = {}  # value -> C operand of an input or a constant
    outputs: list[tuple[int, int, int]] = []  # (output, nonzero, value)
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        if op == ca.OP_OUTPUT:
            (a,) = fn.instruction_input(k)
            i, nz = fn.instruction_output(k)
            outputs.append((i, nz, value_of[a]))
            continue
        o = fn.instruction_output(k)[0]
        if op == ca.OP_INPUT:
            i, nz = fn.instruction_input(k)
            operand[k] = f"a{i}[{nz}*LANES+l]"
        elif op == ca.OP_CONST:
            operand[k] = _c_double(fn.instruction_constant(k))
        elif op in bi or op in un:
            ops.append((k, op, tuple(value_of[a] for a in fn.instruction_input(k))))
        else:
            raise CodegenError(
                f"{fn.name()}: instruction {k} is {_op_name(op)}, which the vectoriser does not "
                "translate; use the scalar compiled backend"
            )
        value_of[o] = k
    last_use = {}
    for j, (_, _, args) in enumerate(ops):
        for a in args:
            last_use[a] = j
    for _, _, v in outputs:
        last_use[v] = len(ops)  # alive until the outputs are written
    free: list[int] = []
    slot: dict[int, int] = {}
    n_slots = 0
    lines = []

    def c_of(v: int) -> str:
        return operand[v] if v in operand else f"w[{slot[v]}][l]"

    for j, (k, op, args) in enumerate(ops):
        xs = [c_of(a) for a in args]
        for a in dict.fromkeys(args):  # a lane reads its operands before it writes the result
            if a in slot and last_use[a] == j:
                heapq.heappush(free, slot[a])
        if free:
            slot[k] = heapq.heappop(free)
        else:
            slot[k], n_slots = n_slots, n_slots + 1
        expr = bi[op].format(x=xs[0], y=xs[1]) if len(args) == 2 else un[op].format(x=xs[0])
        lines.append(f"L_ w[{slot[k]}][l] = {expr};")
    for i, nz, v in outputs:
        lines.append(f"L_ r{i}[{nz}*LANES+l] = {c_of(v)};")
    return lines, n_slots


_TEMPLATE = """\
/* Batch-vectorised RK4 chunk, generated by tiltcas.codegen.vectorize from {fname}
 * ({n_instr} instructions, {sz_w} work slots, {lanes} lanes). Do not edit. */
#include <math.h>
#include <string.h>
#include <stddef.h>

#define LANES {lanes}
#define NX {nx}
#define NS {ns}
#define NP {np}
#define L_ for (l = 0; l < LANES; ++l)

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define TILTCAS_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define TILTCAS_CLONES
#endif
{atan2}
static const int p_sizes[NP > 0 ? NP : 1] = {{{p_sizes}}};

/* One step of {lanes} flights: inputs and outputs component-major, lanes innermost. */
TILTCAS_CLONES
static void step_block({args}, {ress}) {{
  double w[{sz_w}][LANES];
  int l;
{body}
}}

/* The stability monitor (tiltcas.flight.stability, events 1-6 and the running summaries),
 * judged on each lane's sample after every step, so that a batch needs no Python per
 * sample. crit: varpi_min, cond_max, attitude_max, varpi_max, omega_max^2, z_max, the first
 * time of the settling window, the required signs of varpi 1..4; lay: where z, omega,
 * varpi, det, cond and the attitude sit in a sample; ms: per flight, 13 summaries (max
 * |attitude| 3, min |varpi| 4, sign changed, max settling error of the attitude 3 and of
 * Z, window seen), updated in place. The expressions are those of the NumPy monitor, in
 * its order (tests/test_vectorize.py compares the verdicts). */
typedef struct {{
  const double *ref, *t, *crit;
  const int* lay;
  double* ms;
  int *k_event, *cause;
}} monitor_t;

/* np.minimum / np.maximum: NaN if either is */
static double np_min(double a, double b) {{ return a != a ? a : (b != b ? b : (a < b ? a : b)); }}
static double np_max(double a, double b) {{ return a != a ? a : (b != b ? b : (a > b ? a : b)); }}
/* NumPy's float remainder (Python's sign convention), from the exact fmod */
static double np_mod(double a, double b) {{
  double m = fmod(a, b);
  if (m != 0.) {{
    if ((b < 0.) != (m < 0.)) m += b;
  }} else m = copysign(0., b);
  return m;
}}
static double wrap(double a) {{
  return -(np_mod(-a + 3.141592653589793, 6.283185307179586) - 3.141592653589793);
}}

/* fmax / fmin as selects (the C99 functions on these operands: NaN gives the other) */
#define SEL_MAX(a, b) ((a) != (a) ? (b) : ((b) != (b) ? (a) : ((a) > (b) ? (a) : (b))))
#define SEL_MIN(a, b) ((a) != (a) ? (b) : ((b) != (b) ? (a) : ((a) < (b) ? (a) : (b))))

/* Judge the samples sb of a block of lanes, lane l at step jl[l]: ev[l] = the cause 0..5 or -1; the
 * summaries st[13][LANES] of the lanes still flying (live[l]) are updated, the sample of
 * an event included. Lane loops of selects, which gcc vectorises like the step. */
TILTCAS_CLONES
static void judge_block(const double* restrict sb, const int* restrict jl, const monitor_t* mo,
                        const int* restrict live, double st[13][LANES], int* restrict ev) {{
  const double* c = mo->crit;
  const int* ly = mo->lay;
  const double *vp0 = sb + ly[2] * LANES, *w0 = sb + ly[1] * LANES, *at = sb + ly[5] * LANES;
  const double *zz = sb + ly[0] * LANES, *dd = sb + ly[3] * LANES, *cc = sb + ly[4] * LANES;
  double sum[LANES];
  int l, k;
  for (l = 0; l < LANES; ++l) sum[l] = 0.;
  for (k = 0; k < ly[6]; ++k)
    for (l = 0; l < LANES; ++l) sum[l] += sb[k * LANES + l];
  for (l = 0; l < LANES; ++l) {{
    const double* ref = mo->ref + 4 * (size_t)jl[l];
    const double v0 = vp0[l], v1 = vp0[LANES + l], v2 = vp0[2 * LANES + l], v3 = vp0[3 * LANES + l];
    const double a0 = fabs(v0), a1 = fabs(v1), a2 = fabs(v2), a3 = fabs(v3);
    const int wrong = (v0 * c[7] < 0.) | (v1 * c[8] < 0.) | (v2 * c[9] < 0.) | (v3 * c[10] < 0.);
    const double amin = np_min(np_min(a0, a1), np_min(a2, a3));
    const double amax = np_max(np_max(a0, a1), np_max(a2, a3));
    const double p = fabs(at[l]), q = fabs(at[LANES + l]), r = fabs(at[2 * LANES + l]);
    const double zerr = zz[l] - ref[3];
    const double w2 = w0[l] * w0[l] + w0[LANES + l] * w0[LANES + l] + w0[2 * LANES + l] * w0[2 * LANES + l];
    const int e0 = !(sum[l] - sum[l] == 0.), e1 = amin <= c[0];
    const int e3 = (dd[l] == 0.) | !(cc[l] <= c[1]), e4 = (p >= c[2]) | (q >= c[2]);
    const int e5 = (amax > c[3]) | (w2 > c[4]) | (fabs(zerr) > c[5]);
    const int e = e0 ? 0 : (e1 ? 1 : (wrong ? 2 : (e3 ? 3 : (e4 ? 4 : (e5 ? 5 : -1)))));
    const int on = live[l];
    ev[l] = on ? e : -1;
    st[0][l] = on ? SEL_MAX(st[0][l], p) : st[0][l];
    st[1][l] = on ? SEL_MAX(st[1][l], q) : st[1][l];
    st[2][l] = on ? SEL_MAX(st[2][l], r) : st[2][l];
    st[3][l] = on ? SEL_MIN(st[3][l], a0) : st[3][l];
    st[4][l] = on ? SEL_MIN(st[4][l], a1) : st[4][l];
    st[5][l] = on ? SEL_MIN(st[5][l], a2) : st[5][l];
    st[6][l] = on ? SEL_MIN(st[6][l], a3) : st[6][l];
    st[7][l] = on & wrong ? 1. : st[7][l];
  }}
  for (l = 0; l < LANES; ++l) {{ /* the settling window: fmod is a libm call per lane */
    const double* ref = mo->ref + 4 * (size_t)jl[l];
    if (!live[l] || !(mo->t[jl[l]] >= c[6])) continue;
    for (k = 0; k < 3; ++k) st[8 + k][l] = fmax(st[8 + k][l], fabs(wrap(at[k * LANES + l] - ref[k])));
    st[11][l] = fmax(st[11][l], fabs(zz[l] - ref[3]));
    st[12][l] = 1.;
  }}
}}

/* Steps n_steps RK4 steps of `batch` flights (columns), the layout of the compiled
 * chunk: z0 and z_end are NX x batch, params[i] is p_sizes[i] x batch (column-major),
 * S is ld x (NS batch) column-major (flight-major, then component, then step; ld >=
 * n_steps: the series of one component of one flight are ld doubles apart, so that a
 * caller's longer buffer takes the samples in place).
 * The LANES lanes of a block are slots that flights pass through: each lane has its own
 * flight and its own step, and a lane whose flight is done (n_steps steps, or, with a
 * monitor, its first event) takes the next flight of the batch at its step 0. A flight's
 * operations do not depend on its lane or on the flights beside it, so the bits are the
 * same as in blocks of flights that start together, without lanes idling beside an
 * ended flight. With a monitor, a flight is judged after each step and no longer stepped
 * after its event (k_event: its step, n_steps if none; its later samples are zero; z_end:
 * its state after that step). Lanes with no flight left repeat the last flight's start
 * and record nothing. */
/* Rows of S written: every row (every == 1), else the rows of the steps k0 + j that are
 * multiples of `every`, the chunk's last row and each flight's event row (the rows a
 * decimated series keeps, tiltcas.flight.samples.SeriesRecorder). */
#define KEEP_ROW(J) (every == 1 || (k0 + (J)) % every == 0 || (J) == n_steps - 1)
/* The index of the next flight of the batch, counted up once per lane load. Threads that
 * share one counter (shared_next) share the batch flight by flight: a thread on a faster
 * or less loaded core takes more flights, and none waits for a fixed half. Which thread
 * and lane a flight runs in changes none of its bits. */
#if defined(__GNUC__) || defined(__clang__)
#define TAKE_FLIGHT(P) __atomic_fetch_add((P), 1, __ATOMIC_RELAXED)
#else
#include <stdatomic.h>
#define TAKE_FLIGHT(P) atomic_fetch_add_explicit((_Atomic int*)(P), 1, memory_order_relaxed)
#endif
static int run_chunk(const double* z0, const double* const* params, double dt, int batch, int n_steps,
                     double* z_end, double* S, size_t ld, const monitor_t* mo, long k0, long every,
                     int* shared_next) {{
  double zb[2][NX * LANES], pb[NP > 0 ? NP : 1][{p_max} * LANES], dtb[LANES];
  double sb[NS * LANES];
  double st[13][LANES];
  int fl[LANES], jl[LANES], on[LANES], ev[LANES];
  int l, k, i, cur = 0, own_next = 0, live = 0;
  int* const next_flight = shared_next ? shared_next : &own_next;
  const size_t m = ld;
  if (batch < 0 || n_steps < 1 || ld < (size_t)n_steps || k0 < 0 || every < 1) return 1;
  if (batch == 0) return 0;
  for (l = 0; l < LANES; ++l) dtb[l] = dt;
/* Put flight `next` (or the last flight's start, recording nothing) into lane L of zb[B]. */
#define LOAD_LANE(L, B)                                                                         \
  do {{                                                                                          \
    const int n_ = TAKE_FLIGHT(next_flight);                                                   \
    const int c_ = n_ < batch ? n_ : batch - 1;                                                 \
    on[L] = n_ < batch;                                                                         \
    if (on[L]) ++live;                                                                          \
    fl[L] = c_; jl[L] = 0;                                                                      \
    for (k = 0; k < NX; ++k) zb[B][k * LANES + (L)] = z0[(size_t)c_ * NX + k];                  \
    for (i = 0; i < NP; ++i)                                                                    \
      for (k = 0; k < p_sizes[i]; ++k) pb[i][k * LANES + (L)] = params[i][(size_t)c_ * p_sizes[i] + k]; \
    if (mo) {{                                                                                   \
      for (k = 0; k < 13; ++k) st[k][L] = mo->ms[13 * (size_t)c_ + k];                          \
      if (on[L]) {{ mo->k_event[c_] = n_steps; mo->cause[c_] = -1; }}                            \
    }}                                                                                           \
  }} while (0)
  for (l = 0; l < LANES; ++l) LOAD_LANE(l, 0);
  while (live > 0) {{
    step_block({call_args}, zb[1 - cur], sb);
    if (mo) judge_block(sb, jl, mo, on, st, ev);
    for (l = 0; l < LANES; ++l) {{
      int c, j, end, event;
      if (!on[l]) continue;
      c = fl[l];
      j = jl[l];
      event = mo && ev[l] >= 0;
      if (event || KEEP_ROW(j))
        for (k = 0; k < NS; ++k) S[(size_t)j + m * ((size_t)NS * c + k)] = sb[k * LANES + l];
      end = ++jl[l] == n_steps;
      if (event) {{
        mo->k_event[c] = j;
        mo->cause[c] = ev[l];
        end = 1;
        for (k = 0; k < NS; ++k) /* the samples the flight did not reach */
          for (i = j + 1; i < n_steps; ++i)
            if (KEEP_ROW(i)) S[(size_t)i + m * ((size_t)NS * c + k)] = 0.;
      }}
      if (!end) continue;
      for (k = 0; k < NX; ++k) z_end[(size_t)c * NX + k] = zb[1 - cur][k * LANES + l];
      if (mo)
        for (k = 0; k < 13; ++k) mo->ms[13 * (size_t)c + k] = st[k][l];
      --live;
      LOAD_LANE(l, 1 - cur);
    }}
    cur = 1 - cur;
  }}
#undef LOAD_LANE
  return 0;
}}
#undef KEEP_ROW

/* next: NULL (this call steps every flight of the batch) or a counter shared by the calls
 * of several threads on the same arrays, 0 before the first of them starts (each flight is
 * then stepped by exactly one of the calls). */
int {name}_chunk(const double* z0, const double* const* params, double dt,
                 int batch, int n_steps, double* z_end, double* S, long ld, int* next) {{
  return ld < 0 ? 1 : run_chunk(z0, params, dt, batch, n_steps, z_end, S, (size_t)ld, NULL, 0, 1, next);
}}

int {name}_chunk_judged(const double* z0, const double* const* params, double dt, int batch, int n_steps,
                        double* z_end, double* S, long ld, int* next, const double* ref, const double* t,
                        const double* crit, const int* lay, double* ms, int* k_event, int* cause,
                        long k0, long every) {{
  monitor_t mo;
  mo.ref = ref; mo.t = t; mo.crit = crit; mo.lay = lay; mo.ms = ms; mo.k_event = k_event; mo.cause = cause;
  return ld < 0 ? 1 : run_chunk(z0, params, dt, batch, n_steps, z_end, S, (size_t)ld, &mo, k0, every, next);
}}

int {name}_lanes(void) {{ return LANES; }}
"""


def vector_source(step: ca.Function, name: str, lanes: int | None = None) -> str:
    """C source of the batch-vectorised chunk of an SX step Function.

    Parameters
    ----------
    step : casadi.Function
        SX ``(z, p1, ..., pk, dt) -> (z_next, sample)`` (dense columns, scalar ``dt``),
        e.g. the CSE'd ``rk4_step`` of :class:`tiltcas.flight.simulator.Simulator`.
    name : str
        Prefix of the C symbols (``<name>_chunk``, ``<name>_lanes``).
    lanes : int, optional
        Flights per block (>= 1); default :func:`preferred_lanes`.

    Returns
    -------
    str

    Raises
    ------
    ParameterError
        If the step does not have that signature.
    CodegenError
        If it contains an operation the vectoriser does not translate.
    """
    if lanes is None:
        lanes = preferred_lanes()
    if isinstance(lanes, bool) or int(lanes) != lanes or lanes < 1:
        raise ParameterError("lanes", lanes, "an integer >= 1")
    if not name.isidentifier():
        raise ParameterError("name", name, "a C identifier")
    nx, psz, ns = _check_step(step)
    n_in = step.n_in()
    args = ", ".join(f"const double* restrict a{i}" for i in range(n_in))
    ress = "double* restrict r0, double* restrict r1"
    call = ["zb[cur]", *[f"pb[{i}]" for i in range(len(psz))], "dtb"]
    body, n_slots = _body(step)
    return _TEMPLATE.format(
        fname=step.name(),
        atan2=ATAN2_C,
        n_instr=step.n_instructions(),
        sz_w=max(1, n_slots),
        lanes=int(lanes),
        nx=nx,
        ns=ns,
        np=len(psz),
        p_sizes=", ".join(map(str, psz)) or "0",
        p_max=max(psz, default=1),
        args=args,
        ress=ress,
        body="\n".join("  " + ln for ln in body),
        name=name,
        call_args=", ".join(call),
    )


class VectorChunk:
    """The loaded vectorised chunk, called like :class:`tiltcas.codegen.backend.NumpyCaller`.

    ``(z0[nx x B], p1[. x B], ..., dt) -> (z_end[nx x B], S[n x ns B])``, NumPy arrays in
    the layout of the scalar compiled chunk. A batch is shared by ``threads`` threads
    flight by flight (one counter of the batch's flights that every thread's lanes take
    the next flight from, so a thread on a slower core takes fewer; ctypes releases the
    GIL during the call), which changes no number.

    Parameters
    ----------
    library : path
        The shared library.
    name : str
        Symbol prefix.
    nx, p_sizes, ns, n_steps : int
        Sizes of the step and steps per call.
    threads : int
        Threads per call.
    """

    def __init__(
        self, library: Path, name: str, nx: int, p_sizes: list[int], ns: int, n_steps: int, threads: int = 1
    ) -> None:
        self.library = Path(library)
        self.name = name
        self._lib = ctypes.CDLL(str(library))
        self._fn = getattr(self._lib, f"{name}_chunk")
        self._fn.restype = ctypes.c_int
        self._fn.argtypes = [
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_double,
            ctypes.c_int,
            ctypes.c_int,
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_long,
            ctypes.c_void_p,
        ]
        self._judged = getattr(self._lib, f"{name}_chunk_judged")
        self._judged.restype = ctypes.c_int
        self._judged.argtypes = self._fn.argtypes + [ctypes.c_void_p] * 7 + [ctypes.c_long] * 2
        self.lanes = int(getattr(self._lib, f"{name}_lanes")())
        self.nx, self.p_sizes, self.ns, self.n_steps = nx, list(p_sizes), ns, int(n_steps)
        self.threads = max(1, int(threads))

    def __repr__(self) -> str:
        return f"VectorChunk({self.library.name}, n_steps={self.n_steps}, lanes={self.lanes})"

    def with_steps(self, n_steps: int, threads: int | None = None) -> VectorChunk:
        """The same loaded library, called for ``n_steps`` steps.

        The C takes the length at run time, so no source is generated or looked up (unlike
        :func:`vector_chunk`, about 40 ms for the paper's step).
        """
        if isinstance(n_steps, bool) or int(n_steps) != n_steps or n_steps < 1:
            raise ParameterError("n_steps", n_steps, "an integer >= 1")
        threads = self.threads if threads is None else threads
        return VectorChunk(self.library, self.name, self.nx, self.p_sizes, self.ns, int(n_steps), threads)

    def _col(self, a: object, rows: int, batch: int, what: str) -> np.ndarray:
        x = np.asarray(a, dtype=float)
        if x.ndim == 1 and x.size == rows:
            x = x.reshape(rows, 1)
        if x.shape == (rows, 1) and batch > 1:
            x = np.repeat(x, batch, axis=1)
        if x.shape != (rows, batch):
            raise ParameterError(what, x.shape, f"({rows}, {batch})")
        return np.asfortranarray(x)

    def __call__(self, z0: object, *rest: object) -> tuple[np.ndarray, np.ndarray]:
        """Run ``n_steps`` steps of every column; returns ``(z_end, S)``."""
        return self._run(z0, rest, None)

    def judged(
        self,
        z0: object,
        *rest: object,
        t: np.ndarray,
        reference: np.ndarray,
        criteria: np.ndarray,
        layout: np.ndarray,
        state: np.ndarray,
        out: np.ndarray | None = None,
        k0: int = 0,
        every: int = 1,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Run the chunk with the stability monitor in C, judging every sample as it is made.

        The arrays of the monitor are built by :class:`tiltcas.flight.stability.BatchMonitor`
        (:meth:`~tiltcas.flight.stability.BatchMonitor.c_arguments`); a flight is not
        stepped after its first event (its later samples are zero).

        Parameters
        ----------
        z0, *rest
            As for a call: ``z0``, the parameters, ``dt``.
        t : ndarray (n_steps,)
            Time of each step's sample.
        reference : ndarray (n_steps, 4)
            y_r at those times (the same for every flight).
        criteria : ndarray (11,)
            Thresholds (see the C).
        layout : ndarray (7,) of int32
            Indices of z, omega, varpi, det, cond, attitude in a sample, and its size.
        state : ndarray (B, 13)
            The monitor's running summaries of each flight; a copy is updated and returned.
        out : ndarray (B, ns, n_steps), optional
            Where to write the samples, in place of a new ``S``: a view of a longer buffer
            (the series recorder's), its last axis contiguous and its first two evenly
            strided (``out.strides[0] == ns * out.strides[1]``); then ``S`` is ``out``.
        k0, every : int
            Which samples to write, for a decimated series: with ``every`` > 1 only those of
            the steps ``k0 + j`` that are multiples of ``every``, the chunk's last one and
            each flight's event sample (what :class:`tiltcas.flight.samples.SeriesRecorder`
            keeps); the other samples of a new ``S`` are 0. Default: every sample. Storing
            a sample costs about a tenth of a step (2000 steps of 256 flights on this 2-core
            AMD EPYC: 0.64 against 0.57 ms of CPU per flight with two samples written).

        Returns
        -------
        z_end, S : ndarray
        k_event : ndarray (B,) of int
            Step of each flight's first event (``n_steps``: none).
        cause : ndarray (B,) of int
            Its index in :data:`tiltcas.flight.stability.CAUSES` (-1: none).
        state : ndarray (B, 13)
        """
        t = np.ascontiguousarray(t, dtype=float)
        ref = np.ascontiguousarray(reference, dtype=float)
        if t.shape != (self.n_steps,) or ref.shape != (self.n_steps, 4):
            raise ParameterError(
                "t, reference", (t.shape, ref.shape), f"({self.n_steps},), ({self.n_steps}, 4)"
            )
        crit = np.ascontiguousarray(criteria, dtype=float)
        lay = np.ascontiguousarray(layout, dtype=np.int32)
        if crit.shape != (11,) or lay.shape != (7,) or int(lay[6]) > self.ns or int(lay.min()) < 0:
            raise ParameterError(
                "criteria, layout", (crit.shape, lay.tolist()), f"11 thresholds, 7 indices <= {self.ns}"
            )
        if isinstance(k0, bool) or not isinstance(k0, (int, np.integer)) or k0 < 0:
            raise ParameterError("k0", k0, "an integer >= 0")
        if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
            raise ParameterError("every", every, "an integer >= 1")
        ms = np.array(state, dtype=float, order="C")
        batch = ms.shape[0]
        if ms.shape != (batch, 13):
            raise ParameterError("state", ms.shape, "(B, 13)")
        k_event = np.empty(batch, dtype=np.int32)
        cause = np.empty(batch, dtype=np.int32)
        mon = (t, ref, crit, lay, ms, k_event, cause, int(k0), int(every))
        z_end, S = self._run(z0, rest, mon, out)
        return z_end, S, k_event.astype(int), cause.astype(int), ms

    def _samples_into(self, out: np.ndarray, batch: int) -> int:
        """The leading dimension (doubles between a flight's components) of a caller's buffer."""
        shape = (batch, self.ns, self.n_steps)
        if not isinstance(out, np.ndarray) or out.dtype != np.float64 or out.shape != shape:
            raise ParameterError(
                "out", getattr(out, "shape", type(out).__name__), f"a float64 array of shape {shape}"
            )
        if not out.flags.writeable:
            raise ParameterError("out", "a read-only array", "a writeable array")
        s0, s1, s2 = out.strides
        if s2 != 8 or s1 % 8 or s1 < 8 * self.n_steps or (batch > 1 and s0 != self.ns * s1):
            raise ParameterError(
                "out.strides", out.strides, "a contiguous last axis and flights ns * ld apart (ld >= n_steps)"
            )
        return s1 // 8

    def _run(
        self, z0: object, rest: tuple, mon: tuple | None, out: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        if len(rest) != len(self.p_sizes) + 1:
            raise ParameterError("args", 1 + len(rest), f"{len(self.p_sizes) + 2} inputs")
        z = np.asarray(z0, dtype=float)
        batch = 1 if z.ndim == 1 else z.shape[1]
        z = self._col(z, self.nx, batch, "z0")
        ps = [
            self._col(p, n, batch, f"p{i + 1}")
            for i, (p, n) in enumerate(zip(rest[:-1], self.p_sizes, strict=True))
        ]
        dt = float(np.asarray(rest[-1], dtype=float).reshape(-1)[0])
        if mon is not None and mon[4].shape[0] != batch:
            raise ParameterError("state", mon[4].shape, f"({batch}, 13)")
        z_end = np.empty((self.nx, batch), order="F")
        every = 1 if mon is None else mon[-1]  # rows written: every one, or a decimated series'
        if out is None:  # zeros where a decimated chunk writes nothing (calloc: no cost)
            S = (np.zeros if every > 1 else np.empty)((self.n_steps, self.ns * batch), order="F")
            ld, base = self.n_steps, S.ctypes.data
        else:
            ld = self._samples_into(out, batch)
            S, base = out, out.ctypes.data
        n_thr = max(1, min(self.threads, batch // self.lanes))
        # One counter of flights for every thread's call: each lane that frees up takes the
        # next flight of the whole batch, so a thread on a slower core steps fewer flights
        # instead of holding the batch up with a fixed share (the bits of a flight do not
        # depend on its thread or lane).
        counter = np.zeros(1, dtype=np.int32)
        ptrs = (ctypes.c_void_p * max(1, len(ps)))(*[p.ctypes.data for p in ps])
        nxt = counter.ctypes.data
        args = (z.ctypes.data, ptrs, dt, batch, self.n_steps, z_end.ctypes.data, base, ld, nxt)
        if mon is None:
            call = functools.partial(self._fn, *args)
        else:
            t, ref, crit, lay, ms, k_event, cause, k0, every = mon
            call = functools.partial(
                self._judged,
                *args,
                ref.ctypes.data,
                t.ctypes.data,
                crit.ctypes.data,
                lay.ctypes.data,
                ms.ctypes.data,
                k_event.ctypes.data,
                cause.ctypes.data,
                k0,
                every,
            )
        # The first call in the calling thread, the others in the shared pool; every call is
        # waited for before anything returns or raises (the C writes into these arrays).
        futures = [_pool(n_thr - 1).submit(call) for _ in range(n_thr - 1)]
        try:
            status = [call()]
        finally:
            status_rest = [f.result() for f in futures]
        status += status_rest
        if any(status):
            raise CodegenError(f"{self.library.name}: chunk returned error status {max(status)}")
        return z_end, S


_POOL: tuple[int, int, ThreadPoolExecutor] | None = None
_POOL_LOCK = threading.Lock()


def _pool(n: int) -> ThreadPoolExecutor:
    """The threads that run the parts of a batch: one pool per process, kept between calls.

    Starting threads for every chunk cost the calling thread about 0.25 ms a call (a 20 s
    batch makes four calls); the pool's threads only ever run a part's C call, which
    submits nothing, so callers in several threads share it without deadlock. A process
    forked from this one makes its own (its threads are not copied by ``fork``).
    """
    global _POOL
    with _POOL_LOCK:
        if _POOL is None or _POOL[0] != os.getpid() or _POOL[1] < n:
            size = max(n, cpu_count())
            _POOL = (os.getpid(), size, ThreadPoolExecutor(size, thread_name_prefix="tiltcas-vector"))
        return _POOL[2]


def vector_chunk(
    step: ca.Function,
    n_steps: int,
    threads: int = 1,
    lanes: int | None = None,
    options: CompilerOptions | None = None,
    build_dir: Path | str | None = None,
) -> VectorChunk:
    """Generate, compile (cached by content) and load the vectorised chunk of a step.

    Parameters
    ----------
    step : casadi.Function
        SX ``(z, p..., dt) -> (z_next, sample)`` (see :func:`vector_source`); the caller
        passes the CSE'd step (:func:`tiltcas.codegen.functions.with_cse`).
    n_steps : int
        Steps per call (a run-time argument of the C; the library serves every length).
    threads : int
        Threads per call.
    lanes : int, optional
        Flights per block; default :func:`preferred_lanes` (8 where the CPU has AVX-512F,
        else 4, or ``$TILTCAS_VECTOR_LANES``).
    options : CompilerOptions, optional
        Default: :data:`VECTOR_FLAGS`.
    build_dir : path, optional

    Returns
    -------
    VectorChunk
    """
    if int(n_steps) != n_steps or n_steps < 1:
        raise ParameterError("n_steps", n_steps, "an integer >= 1")
    name = "tiltcas_vec"
    source = vector_source(step, name, lanes)
    opts = options or CompilerOptions(flags=VECTOR_FLAGS)
    art = build_source(source, name, opts, build_dir)
    found = art.embedded_digest()
    if found != art.digest:
        raise ArtifactMismatchError(
            f"{art.library} was built for digest {found[:16]}, expected {art.digest[:16]}; "
            f"delete {art.directory} to rebuild"
        )
    nx, psz, ns = _check_step(step)
    return VectorChunk(art.library, name, nx, psz, ns, int(n_steps), threads)


def cpu_count() -> int:
    """Cores available to this process (affinity-aware where the OS says)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1
