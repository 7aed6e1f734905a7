"""Compiled backend of the simulator: the RK4 step and chunk as loaded C libraries.

Used by :class:`tiltcas.flight.simulator.Simulator` with ``backend="compiled"``; the libraries
are built and cached by :func:`tiltcas.codegen.builder.build`.
"""

from __future__ import annotations

import os
from pathlib import Path

import casadi as ca
import numpy as np

from tiltcas.codegen.builder import DEFAULT_FLAGS, Artifact, CompilerOptions, build, find_compiler
from tiltcas.codegen.functions import chunk_function, with_cse
from tiltcas.errors import CodegenError, CompileError, CompilerNotFoundError, ParameterError

__all__ = [
    "BoundCall",
    "NumpyCaller",
    "compiled_step",
    "compiled_chunk",
    "SIMULATOR_FLAGS",
    "VECTORIZE_ENV",
    "VECTOR_MIN_BATCH",
    "VM_TOLERANCE",
    "vectorize_policy",
    "auto_backend",
]

#: Environment variable choosing the batch-vectorised C (:mod:`tiltcas.codegen.vectorize`)
#: for the compiled chunk: ``auto`` (default: when the batch has at least
#: :data:`VECTOR_MIN_BATCH` flights), ``on`` (always) or ``off`` (never: CasADi's scalar C).
VECTORIZE_ENV = "TILTCAS_VECTORIZE"
#: Smallest batch for which ``auto`` takes the vectorised chunk. The vectorised chunk is
#: faster from a full block of lanes on (``benchmarks/bench_simulate.py``,
#: docs/codegen.md), but its library takes about a minute of CPU to compile once per
#: formulation (three instruction sets): small batches (tests, the sweeps' default of 8)
#: keep CasADi's scalar C; the 4-D atlas (batch 64) and large batches take it.
VECTOR_MIN_BATCH = 16

#: How far the compiled backend may be from the SX virtual machine: the largest
#: |x_compiled - x_sx| / max(1, |x_sx|) over every state of every sample of a flight. The
#: compiled paths (CasADi's scalar C and the vectorised C, any batch, chunk, thread or
#: worker count) give each other the same bits; they call tiltcas's own atan2
#: (:data:`tiltcas.codegen.builder.ATAN2_C`, within 1.46 ulp of the exact value), where the
#: virtual machine calls the C library's. Measured over 800 flights of 20 s (400 gaits,
#: paper and Hurwitz gains): at most 1.7e-11, and the same verdict (cause, time, sample)
#: for all 800 (docs/codegen.md). The margin covers longer or more sensitive flights; a
#: flight whose verdict sits on a threshold can still be judged differently.
VM_TOLERANCE = 1e-10

#: Flags of the simulator's libraries: the builder's defaults and
#: ``-fno-semantic-interposition``. CasADi's generated helpers (``casadi_sq``,
#: ``casadi_fabs``, ``casadi_sign``, ...) are global functions, and in a ``-fPIC`` library
#: the compiler must assume that another library interposes them, so it calls each one
#: through the PLT instead of inlining it. The flag lets it inline them: 18 % less CPU per
#: RK4 step on gcc 12, with bit-identical results (``docs/benchmarks.md``).
#: ``-ffp-contract=off``, as for the vectorised C: no multiply-add fused into one rounding
#: on a target with FMA, so the scalar and the vectorised chunk give the same bits (the
#: x86-64 baseline has no FMA; other targets and ``-march`` defaults may).  A compiler
#: that rejects a flag gets the defaults alone.
SIMULATOR_FLAGS: tuple[str, ...] = (*DEFAULT_FLAGS, "-fno-semantic-interposition", "-ffp-contract=off")


def _build(
    functions: list[ca.Function], name: str, options: CompilerOptions | None, build_dir: Path | str | None
) -> Artifact:
    """``build`` with the given options, or with :data:`SIMULATOR_FLAGS` (then the defaults).

    Always with the shared atan2 (:func:`tiltcas.codegen.builder.shared_atan2`): every
    compiled path of the simulator calls the same ``tiltcas_atan2`` as the vectorised C.
    """
    if options is not None:
        return build(functions, name, options, build_dir, atan2=True)
    try:
        return build(functions, name, CompilerOptions(flags=SIMULATOR_FLAGS), build_dir, atan2=True)
    except CompileError:
        return build(functions, name, CompilerOptions(), build_dir, atan2=True)
    except CompilerNotFoundError as first:  # no compiler: a cached build with either flags serves
        try:
            return build(functions, name, CompilerOptions(), build_dir, atan2=True)
        except CompilerNotFoundError:
            raise first from None


class NumpyCaller:
    """Call a CasADi Function on NumPy arrays without DM conversions (``Function.buffer``).

    Inputs are broadcast like CasADi does (a single column to all columns, a scalar to
    every entry); outputs are fresh Fortran-ordered arrays of the output shapes.
    Returning NumPy directly saves the DM to NumPy conversion, which costs more than the
    compiled arithmetic for a long chunk.

    Parameters
    ----------
    function : casadi.Function
        Any Function with dense inputs and outputs.
    """

    def __init__(self, function: ca.Function) -> None:
        self.function = function
        self._in = [(function.size1_in(i), function.size2_in(i)) for i in range(function.n_in())]
        self._out = [(function.size1_out(i), function.size2_out(i)) for i in range(function.n_out())]

    def __repr__(self) -> str:
        return f"NumpyCaller({self.function})"

    def _arg(self, i: int, value: object) -> np.ndarray:
        n1, n2 = self._in[i]
        a = np.asarray(value, dtype=float)
        if a.size == n1 * n2:
            return np.asfortranarray(a.reshape((n1, n2), order="F"))
        if a.size == 1:
            return np.full((n1, n2), float(a.ravel()[0]), order="F")
        if a.size == n1:
            return np.asfortranarray(np.repeat(a.reshape(n1, 1), n2, axis=1))
        raise ParameterError(
            f"{self.function.name()}.{self.function.name_in(i)}",
            a.shape,
            f"{n1} x {n2} entries (or {n1} x 1, or a scalar)",
        )

    def __call__(self, *args: object) -> tuple[np.ndarray, ...]:
        """Evaluate; returns one array per output."""
        if len(args) != len(self._in):
            raise ParameterError("args", len(args), f"{len(self._in)} inputs")
        ins = [self._arg(i, a) for i, a in enumerate(args)]
        outs = [np.empty(shape, order="F") for shape in self._out]
        buf, evaluate = self.function.buffer()
        for i, a in enumerate(ins):
            buf.set_arg(i, memoryview(a.reshape(-1, order="F")))
        for i, a in enumerate(outs):
            buf.set_res(i, memoryview(a.reshape(-1, order="F")))
        evaluate()
        if buf.ret() != 0:
            raise CodegenError(f"{self.function.name()} returned error status {buf.ret()}")
        return tuple(outs)


class BoundCall:
    """Evaluate a CasADi Function in place on NumPy arrays bound to one reused work buffer.

    :class:`NumpyCaller` converts its arguments and makes a new ``Function.buffer()`` on
    every call. For a function called every control sample with the same shapes, this
    class creates the buffer once and binds it to arrays that live as long as it does:
    write the inputs into :attr:`inputs` in place, call, read :attr:`outputs`. No
    conversion, no allocation per call.

    Parameters
    ----------
    function : casadi.Function
        Any Function (compiled, external, or an MX graph calling plugins).

    Attributes
    ----------
    inputs, outputs : tuple of ndarray
        One 1-D array per input and output: its non-zeros in CasADi's (column-major)
        order, i.e. all its entries for a dense one. Overwrite the inputs in place
        (``a[:] = ...``, ``np.copyto``, ``out=``). Read-only: the buffer holds raw pointers
        into these arrays, so they must not be replaced (and cannot be).

    Notes
    -----
    Not thread-safe: one buffer (one work memory of ``function``) per object.
    """

    def __init__(self, function: ca.Function) -> None:
        self.function = function
        self._inputs = tuple(np.zeros(function.nnz_in(i)) for i in range(function.n_in()))
        self._outputs = tuple(np.zeros(function.nnz_out(i)) for i in range(function.n_out()))
        self._buf, self._evaluate = function.buffer()
        for i, a in enumerate(self._inputs):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self._outputs):
            self._buf.set_res(i, memoryview(a))

    @property
    def inputs(self) -> tuple[np.ndarray, ...]:
        """The bound input arrays (write into them in place)."""
        return self._inputs

    @property
    def outputs(self) -> tuple[np.ndarray, ...]:
        """The bound output arrays (read them after a call)."""
        return self._outputs

    def __repr__(self) -> str:
        return f"BoundCall({self.function})"

    def __call__(self) -> int:
        """Evaluate on the bound inputs into the bound outputs; return the status (0: success)."""
        self._evaluate()
        return int(self._buf.ret())


def compiled_step(
    step: ca.Function,
    options: CompilerOptions | None = None,
    build_dir: Path | str | None = None,
) -> ca.Function:
    """One closed-loop RK4 step as its own generated, compiled and loaded library.

    Parameters
    ----------
    step : casadi.Function
        The SX ``rk4_step(z[24], alloc[16], gains[12], offset[4], dt) -> (z_next, sample[32])``
        of :class:`tiltcas.flight.simulator.Simulator` (plant Eqs. (1)-(7) under Eqs. (13)-(15)).
    options : CompilerOptions, optional
        Default: :data:`SIMULATOR_FLAGS` (falling back to the builder's defaults).
    build_dir : path, optional

    Returns
    -------
    casadi.Function
        ``tiltcas_rk4_step`` loaded with :func:`casadi.external`, same signature.
    """
    fn = with_cse(step, "tiltcas_rk4_step")
    return _build([fn], "tiltcas_rk4_step", options, build_dir).load(fn.name())


def auto_backend() -> str:
    """The simulator backend ``auto`` stands for: ``"compiled"`` if a C compiler is found, else ``"sx"``.

    The sweeps' ``backend="auto"``, ``tiltcas simulate --backend auto`` and the full
    reproduction's allocation stage choose by it.
    """
    try:
        find_compiler()
    except CompilerNotFoundError:
        return "sx"
    return "compiled"


def vectorize_policy() -> str:
    """``auto``, ``on`` or ``off``: the value of ``$TILTCAS_VECTORIZE`` (default ``auto``)."""
    value = os.environ.get(VECTORIZE_ENV, "auto").strip().lower() or "auto"
    aliases = {"1": "on", "true": "on", "yes": "on", "0": "off", "false": "off", "no": "off"}
    value = aliases.get(value, value)
    if value not in ("auto", "on", "off"):
        raise ParameterError(VECTORIZE_ENV, value, "auto, on or off")
    return value


def compiled_chunk(
    step: ca.Function,
    n_steps: int,
    batch: int = 1,
    threads: int = 1,
    options: CompilerOptions | None = None,
    build_dir: Path | str | None = None,
    vectorize: bool | None = None,
):
    """The compiled counterpart of :meth:`tiltcas.flight.simulator.Simulator.chunk_function`.

    The whole chunk (``n_steps`` RK4 steps of the closed loop, loop included) is
    generated in C and compiled once per ``(formulation, n_steps, flags)``; the batch is
    a CasADi ``map`` over threads of the loaded library.

    Parameters
    ----------
    step : casadi.Function
        The SX ``rk4_step`` of the simulator (its formulation is hashed).
    n_steps, batch, threads : int
        Steps per call, flights per call, threads of the ``map``.
    options : CompilerOptions, optional
        Default: :data:`SIMULATOR_FLAGS` (falling back to the builder's defaults).
    build_dir : path, optional

    vectorize : bool, optional
        Take the batch-vectorised C (:func:`tiltcas.codegen.vectorize.vector_chunk`,
        bit-identical results) instead of CasADi's scalar C under a ``map``. Default:
        :func:`vectorize_policy` (``auto``: for a batch of at least
        :data:`VECTOR_MIN_BATCH`). With ``options`` given, the vectorised library is
        compiled with those flags plus ``-ffp-contract=off``.

    Returns
    -------
    NumpyCaller or VectorChunk
        ``(z0[24 x B], alloc[16 x B], gains[12 x B], offset[4 x B], dt) -> (z_end[24 x B],
        S[n x 32 B])`` as NumPy arrays, the layout of the SX chunk function.
    """
    if vectorize is None:
        policy = vectorize_policy()
        vectorize = policy == "on" or (policy == "auto" and batch >= VECTOR_MIN_BATCH)
    if vectorize:
        from tiltcas.codegen.vectorize import GCC_ONLY_FLAGS, VECTOR_FLAGS, vector_chunk

        opts = options
        if opts is not None and "-ffp-contract=off" not in opts.flags:
            opts = CompilerOptions(opts.cc, (*opts.flags, "-ffp-contract=off"), opts.libs)
        try:
            return vector_chunk(
                with_cse(step, "tiltcas_rk4_step"), n_steps, threads, options=opts, build_dir=build_dir
            )
        except CompileError:
            if opts is not None:
                raise
            # a compiler without target_clones or one of the flags: the portable subset
            flags = tuple(f for f in VECTOR_FLAGS if f not in GCC_ONLY_FLAGS)
            return vector_chunk(
                with_cse(step, "tiltcas_rk4_step"),
                n_steps,
                threads,
                options=CompilerOptions(flags=flags),
                build_dir=build_dir,
            )
    chunk = chunk_function(step, n_steps)
    ext = _build([chunk], chunk.name(), options, build_dir).load(chunk.name())
    if batch > 1:
        ext = ext.map(batch, "thread", threads) if threads > 1 else ext.map(batch)
    return NumpyCaller(ext)
