"""Generated C code: the gait FL controller (Eqs. (9)-(15)) and the closed-loop RK4 step.

The only module of tiltcas that writes C, calls a compiler or loads a library. The
pipeline runs one way::

    named casadi.Functions (CSE on)
      -> digest (serialized Functions + compiler identity + flags + casadi version)
      -> cache hit?  <build_dir>/<name>-<digest16>/  -> load
      -> else generate C with casadi.CodeGenerator into a fresh temporary directory,
         compile with an argument list (never a shell string), rename the directory
         into place atomically, load with casadi.external
      -> check that the loaded library carries the digest it was built for.

Two products:

* :func:`build` / :func:`compiled_chunk`: shared libraries in one absolute build
  directory (:func:`default_build_dir`, ``$TILTCAS_BUILD_DIR`` or the user cache dir),
  used by :class:`tiltcas.simulate.Simulator` with ``backend="compiled"``;
* :func:`export_controller`: a self-contained C99 folder (sources, header, README,
  Makefile, example, test program with reference vectors from the SX Functions,
  benchmark) that needs no Python to build or run (``tiltcas codegen``).

See ``docs/codegen.md``.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import shlex
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError, TiltcasError
from tiltcas.feedback import build_feedback
from tiltcas.model import build_model
from tiltcas.params import Vehicle, as_gait

__all__ = [
    "BUILD_DIR_ENV",
    "DEFAULT_FLAGS",
    "CONTROLLER_NAME",
    "CodegenError",
    "CompilerNotFoundError",
    "CompileError",
    "ExportError",
    "ArtifactMismatchError",
    "CompilerOptions",
    "Artifact",
    "NumpyCaller",
    "ExportResult",
    "default_build_dir",
    "find_compiler",
    "with_cse",
    "controller_function",
    "chunk_function",
    "formulation_digest",
    "build",
    "compiled_step",
    "compiled_chunk",
    "run_make",
    "random_controller_inputs",
    "export_controller",
]

#: Environment variable naming the build (cache) directory of compiled artifacts.
BUILD_DIR_ENV = "TILTCAS_BUILD_DIR"
#: Default compiler flags (the issue's -O3 -fPIC -shared).
DEFAULT_FLAGS: tuple[str, ...] = ("-O3", "-fPIC", "-shared")
#: C symbol of the exported controller.
CONTROLLER_NAME = "tiltcas_fl_control"
#: Bump when the generated layout or templates change: part of every digest.
CODEGEN_REVISION = 1
#: File that marks a finished export folder (written last, inside the temporary folder).
EXPORT_MANIFEST = "tiltcas_export.json"
#: Tolerance of the exported C test: max relative error against the SX reference.
EXPORT_TOLERANCE = 1e-12
_INSTALL_HINT = (
    "install a C compiler (Debian/Ubuntu: apt-get install gcc make; Fedora: dnf install gcc "
    "make; macOS: xcode-select --install) or point $CC at one"
)


class CodegenError(TiltcasError):
    """Code generation, compilation or loading failed (message says what to do)."""


class CompilerNotFoundError(CodegenError):
    """No C compiler was found."""


class CompileError(CodegenError):
    """The C compiler (or ``make``) returned an error.

    Attributes
    ----------
    command : list of str
        The argument list that was run.
    returncode : int
    stderr : str
        The full standard error of the command.
    """

    def __init__(self, command: Sequence[str], returncode: int, stderr: str, hint: str = "") -> None:
        self.command = list(command)
        self.returncode = returncode
        self.stderr = stderr
        lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
        excerpt = "\n".join(lines[:12]) + ("\n  ..." if len(lines) > 12 else "")
        super().__init__(
            f"command failed with exit status {returncode}: {shlex.join(self.command)}\n"
            f"{excerpt or '(no output on stderr)'}\n"
            + (hint or "check the compiler flags (CompilerOptions.flags) and the compiler installation")
        )


class ExportError(CodegenError):
    """The export folder cannot be written (or would overwrite something else)."""


class ArtifactMismatchError(CodegenError):
    """A loaded library does not carry the digest of the formulation it should implement."""


def default_build_dir() -> Path:
    """Absolute directory of the compiled-artifact cache.

    ``$TILTCAS_BUILD_DIR`` if set (made absolute against the working directory), else
    ``$XDG_CACHE_HOME/tiltcas/codegen``, else ``~/.cache/tiltcas/codegen``. Nothing in
    it belongs in git; deleting it only costs a rebuild.

    Returns
    -------
    pathlib.Path
    """
    env = os.environ.get(BUILD_DIR_ENV)
    if env:
        return Path(env).expanduser().resolve()
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return (Path(cache).expanduser() / "tiltcas" / "codegen").resolve()


def find_compiler(cc: str | None = None) -> str:
    """Absolute path of the C compiler: ``cc`` if given, else ``$CC``, else ``cc``, ``gcc``, ``clang``.

    A compiler named explicitly (argument or ``$CC``) must exist: there is no silent
    fallback to another one.

    Parameters
    ----------
    cc : str, optional
        A compiler name or path.

    Returns
    -------
    str

    Raises
    ------
    CompilerNotFoundError
        If none is found on PATH.
    """
    env = os.environ.get("CC")
    candidates = [cc] if cc else [env] if env else ["cc", "gcc", "clang"]
    for name in candidates:
        path = shutil.which(name)
        if path:
            return path
    raise CompilerNotFoundError(f"no C compiler found (tried {', '.join(candidates)}); {_INSTALL_HINT}")


@lru_cache(maxsize=8)
def _compiler_identity(path: str) -> str:
    """First line of ``<cc> --version`` (part of the digest)."""
    try:
        run = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=30)
    except OSError as exc:
        raise CompilerNotFoundError(f"cannot run the C compiler {path}: {exc}; {_INSTALL_HINT}") from None
    return (run.stdout.strip().splitlines() or [path])[0]


@dataclass(frozen=True)
class CompilerOptions:
    """How shared libraries are compiled.

    Attributes
    ----------
    cc : str, optional
        Compiler name or path (default: ``$CC``, then ``cc``, ``gcc``, ``clang``).
    flags : tuple of str
        Compiler flags, default ``-O3 -fPIC -shared``. Part of the cache digest.
    libs : tuple of str
        Libraries linked after the source, default ``-lm``.
    """

    cc: str | None = None
    flags: tuple[str, ...] = DEFAULT_FLAGS
    libs: tuple[str, ...] = ("-lm",)

    def __post_init__(self) -> None:
        for name in ("flags", "libs"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                raise ParameterError(name, value, "a tuple of strings, one argument each")
            object.__setattr__(self, name, tuple(value))
        if self.cc is not None and not isinstance(self.cc, str):
            raise ParameterError("cc", self.cc, "a compiler name or path")


def with_cse(fn: ca.Function, name: str | None = None) -> ca.Function:
    """The same SX Function rebuilt with common-subexpression elimination (``{"cse": True}``).

    Parameters
    ----------
    fn : casadi.Function
        An SX Function (input and output names are kept).
    name : str, optional
        New name (default: the same).

    Returns
    -------
    casadi.Function
    """
    if not fn.is_a("SXFunction"):
        raise ParameterError("fn", fn.name(), "an SX Function")
    ins = fn.sx_in()
    return ca.Function(name or fn.name(), ins, fn.call(ins), fn.name_in(), fn.name_out(), {"cse": True})


def controller_function(
    vehicle: Vehicle = Vehicle(), gait: Sequence[float] | None = None
) -> ca.Function:
    """The gait FL controller to export, Eqs. (13)-(15), with CSE.

    Parameters
    ----------
    vehicle : Vehicle
        Physical parameters (baked into the code as constants).
    gait : sequence of 4 float, optional
        If given, alpha (rad) is baked in as constants (F(alpha), tau(alpha) of Eqs. (3),
        (5) folded) and the Function has no ``alpha`` input.

    Returns
    -------
    casadi.Function
        ``tiltcas_fl_control(x[16], ref[16], alpha[4], gains[12]) -> (u[4], det_delta,
        cond_delta)``, or without ``alpha`` when ``gait`` is given.
    """
    law = build_feedback(vehicle)
    x, ref = ca.SX.sym("x", 16), ca.SX.sym("ref", 16)
    gains = ca.SX.sym("gains", 12)
    if gait is None:
        alpha = ca.SX.sym("alpha", 4)
        ins, names = [x, ref, alpha, gains], ["x", "ref", "alpha", "gains"]
        outs = law.control(x, ref, alpha, gains)[:3]
    else:
        model = build_model(vehicle)
        g = as_gait(gait)
        ins, names = [x, ref, gains], ["x", "ref", "gains"]
        outs = law.control_ft(x, ref, model.F(g), model.tau(g), gains)[:3]
    return ca.Function(
        CONTROLLER_NAME, ins, list(outs), names, ["u", "det_delta", "cond_delta"], {"cse": True}
    )


def chunk_function(step: ca.Function, n_steps: int) -> ca.Function:
    """``n_steps`` RK4 steps as one Function, the loop to be generated in C.

    The same formulation as :meth:`tiltcas.simulate.Simulator.chunk_function` for one
    flight: per-flight constants are single columns, repeated inside.

    Parameters
    ----------
    step : casadi.Function
        ``rk4_step(z[23], alloc[24], gains[12], offset[4], dt) -> (z_next, out[6])``.
    n_steps : int
        Steps per call (>= 1).

    Returns
    -------
    casadi.Function
        ``tiltcas_rk4_chunk_<n>(z, alloc, gains, offset, dt) -> (Z[23 x n], OUT[6 x n])``.
    """
    if int(n_steps) != n_steps or n_steps < 1:
        raise ParameterError("n_steps", n_steps, "an integer >= 1")
    n = int(n_steps)
    cse_step = with_cse(step, "tiltcas_rk4_step")
    acc = cse_step.mapaccum(f"tiltcas_rk4_acc_{n}", n)
    args = [ca.MX.sym(nm, step.size1_in(i)) for i, nm in enumerate(step.name_in())]
    return ca.Function(f"tiltcas_rk4_chunk_{n}", args, acc.call(args), step.name_in(), ["Z", "OUT"])


def formulation_digest(functions: Sequence[ca.Function], options: CompilerOptions) -> str:
    """SHA-256 of everything the compiled library depends on.

    The serialized Functions (expression graphs, names, sparsities), the compiler path
    and ``--version`` line, the flags and libraries, the CasADi version and
    :data:`CODEGEN_REVISION`. Two formulations with the same digest build the same code.

    Parameters
    ----------
    functions : sequence of casadi.Function
    options : CompilerOptions

    Returns
    -------
    str
        64 hex digits.
    """
    cc = find_compiler(options.cc)
    h = hashlib.sha256()
    header = {
        "revision": CODEGEN_REVISION, "casadi": ca.__version__, "cc": cc,
        "cc_version": _compiler_identity(cc), "flags": list(options.flags), "libs": list(options.libs),
    }  # fmt: skip
    h.update(json.dumps(header, sort_keys=True).encode())
    for fn in functions:
        h.update(fn.name().encode() + b"\0" + fn.serialize().encode() + b"\0")
    return h.hexdigest()


@dataclass(frozen=True)
class Artifact:
    """A compiled shared library in the build directory.

    Attributes
    ----------
    name : str
        Base name (``<name>.c``, ``<name>.h``, ``lib<name>.so``).
    directory : pathlib.Path
        ``<build_dir>/<name>-<digest[:16]>``.
    digest : str
        :func:`formulation_digest` of the functions and options it was built from.
    functions : tuple of str
        Names of the CasADi Functions in the library.
    cached : bool
        Whether this call found it in the cache (no generation, no compilation).
    """

    name: str
    directory: Path
    digest: str
    functions: tuple[str, ...]
    cached: bool

    @property
    def source(self) -> Path:
        """The generated C file."""
        return self.directory / f"{self.name}.c"

    @property
    def library(self) -> Path:
        """The shared library."""
        return self.directory / f"lib{self.name}.so"

    def embedded_digest(self) -> str:
        """The digest compiled into the library (``<name>_tiltcas_digest()``), read with ctypes."""
        lib = ctypes.CDLL(str(self.library))
        fn = getattr(lib, f"{self.name}_tiltcas_digest")
        fn.restype = ctypes.c_char_p
        return fn().decode()

    def load(self, function: str | None = None) -> ca.Function:
        """Load one Function with :func:`casadi.external`, after checking the embedded digest.

        Parameters
        ----------
        function : str, optional
            Function name (default: the first one of the library).

        Returns
        -------
        casadi.Function

        Raises
        ------
        ArtifactMismatchError
            If the library carries another digest than this artifact's.
        """
        fname = function or self.functions[0]
        if fname not in self.functions:
            raise ParameterError("function", fname, "one of " + ", ".join(self.functions))
        found = self.embedded_digest()
        if found != self.digest:
            raise ArtifactMismatchError(
                f"{self.library} was built for digest {found[:16]}, expected {self.digest[:16]}; "
                f"delete {self.directory} to rebuild"
            )
        return ca.external(fname, str(self.library))


def _generate(functions: Sequence[ca.Function], name: str, directory: Path, digest: str) -> None:
    """Write ``<name>.c`` and ``<name>.h`` with CasADi's CodeGenerator, digest symbol appended."""
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": True})
    for fn in functions:
        cg.add(fn)
    cg.generate(str(directory) + os.sep)
    with open(directory / f"{name}.c", "a", encoding="utf-8") as f:
        f.write(_DIGEST_FUNCTION.format(name=name, digest=digest))
    with open(directory / f"{name}.h", "a", encoding="utf-8") as f:
        f.write(_DIGEST_DECLARATION.format(name=name))


def _run(command: list[str], cwd: Path | None = None, timeout: float = 600.0) -> None:
    """Run an argument list; raise :class:`CompileError` with its stderr on failure."""
    try:
        run = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    except FileNotFoundError:
        raise CompilerNotFoundError(f"cannot run {command[0]!r}: not found; {_INSTALL_HINT}") from None
    except subprocess.TimeoutExpired:
        raise CompileError(command, -1, f"timed out after {timeout:g} s") from None
    if run.returncode != 0:
        raise CompileError(command, run.returncode, run.stderr or run.stdout)


def build(
    functions: Sequence[ca.Function],
    name: str,
    options: CompilerOptions = CompilerOptions(),
    build_dir: Path | str | None = None,
) -> Artifact:
    """Generate, compile and cache a shared library of CasADi Functions.

    Rebuilt only when :func:`formulation_digest` changes (formulation, compiler, flags).
    The library is built in a temporary directory and renamed into place, so a cache
    entry is either complete or absent.

    Parameters
    ----------
    functions : sequence of casadi.Function
        Functions to generate (their names become C symbols).
    name : str
        Base name of the C file and library (a C identifier).
    options : CompilerOptions
        Compiler and flags.
    build_dir : path, optional
        Cache directory (default :func:`default_build_dir`); made absolute.

    Returns
    -------
    Artifact

    Raises
    ------
    CompilerNotFoundError, CompileError, CodegenError
    """
    if not name.isidentifier():
        raise ParameterError("name", name, "a C identifier")
    root = Path(build_dir).resolve() if build_dir is not None else default_build_dir()
    digest = formulation_digest(functions, options)
    names = tuple(fn.name() for fn in functions)
    final = root / f"{name}-{digest[:16]}"
    manifest = final / "manifest.json"
    if manifest.is_file():
        try:
            if json.loads(manifest.read_text()).get("digest") == digest:
                return Artifact(name, final, digest, names, cached=True)
        except (OSError, ValueError):
            pass
        shutil.rmtree(final, ignore_errors=True)  # damaged entry: rebuild
    try:
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=root))
    except OSError as exc:
        raise CodegenError(f"cannot write the build directory {root}: {exc.strerror}; "
                           f"set ${BUILD_DIR_ENV} to a writable directory") from None  # fmt: skip
    try:
        _generate(functions, name, tmp, digest)
        cc = find_compiler(options.cc)
        command = [cc, *options.flags, "-o", str(tmp / f"lib{name}.so"), str(tmp / f"{name}.c"),
                   *options.libs]  # fmt: skip
        _run(command)
        info = {"digest": digest, "functions": list(names), "command": command,
                "casadi": ca.__version__, "cc_version": _compiler_identity(cc)}  # fmt: skip
        (tmp / "manifest.json").write_text(json.dumps(info, indent=2) + "\n")
        try:
            os.rename(tmp, final)
        except OSError:  # built concurrently by another process: keep theirs
            if not manifest.is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return Artifact(name, final, digest, names, cached=False)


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
        raise ParameterError(f"{self.function.name()}.{self.function.name_in(i)}", a.shape,
                             f"{n1} x {n2} entries (or {n1} x 1, or a scalar)")  # fmt: skip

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


def compiled_step(
    step: ca.Function,
    options: CompilerOptions = CompilerOptions(),
    build_dir: Path | str | None = None,
) -> ca.Function:
    """One closed-loop RK4 step as its own generated, compiled and loaded library.

    Parameters
    ----------
    step : casadi.Function
        The SX ``rk4_step(z[23], alloc[24], gains[12], offset[4], dt) -> (z_next, out[6])``
        of :class:`tiltcas.simulate.Simulator` (plant Eqs. (1)-(7) under Eqs. (13)-(15)).
    options : CompilerOptions
    build_dir : path, optional

    Returns
    -------
    casadi.Function
        ``tiltcas_rk4_step`` loaded with :func:`casadi.external`, same signature.
    """
    fn = with_cse(step, "tiltcas_rk4_step")
    return build([fn], "tiltcas_rk4_step", options, build_dir).load(fn.name())


def compiled_chunk(
    step: ca.Function,
    n_steps: int,
    batch: int = 1,
    threads: int = 1,
    options: CompilerOptions = CompilerOptions(),
    build_dir: Path | str | None = None,
) -> NumpyCaller:
    """The compiled counterpart of :meth:`tiltcas.simulate.Simulator.chunk_function`.

    The whole chunk (``n_steps`` RK4 steps of the closed loop, loop included) is
    generated in C and compiled once per ``(formulation, n_steps, flags)``; the batch is
    a CasADi ``map`` over threads of the loaded library.

    Parameters
    ----------
    step : casadi.Function
        The SX ``rk4_step`` of the simulator (its formulation is hashed).
    n_steps, batch, threads : int
        Steps per call, flights per call, threads of the ``map``.
    options : CompilerOptions
    build_dir : path, optional

    Returns
    -------
    NumpyCaller
        ``(z0[23 x B], alloc[24 x B], gains[12 x B], offset[4 x B], dt) -> (Z[23 x n B],
        OUT[6 x n B])`` as NumPy arrays, the layout of the SX chunk function.
    """
    chunk = chunk_function(step, n_steps)
    ext = build([chunk], chunk.name(), options, build_dir).load(chunk.name())
    if batch > 1:
        ext = ext.map(batch, "thread", threads) if threads > 1 else ext.map(batch)
    return NumpyCaller(ext)


def random_controller_inputs(
    n: int, seed: int = 0, gait: Sequence[float] | None = None
) -> dict[str, np.ndarray]:
    """Random, well-conditioned inputs of the controller (test and benchmark vectors).

    Attitude |phi|, |theta| <= 0.5 rad, psi in [-pi, pi], positions within 5 m, speeds
    within 2 m/s, rates within 1 rad/s, propeller speeds 200-600 rad/s with the signs of
    Eq. (1), references within 0.3 rad / 1 m (derivatives within 0.5), tilt angles within
    0.3 rad (or ``gait``), gains in [0.5, 12].

    Parameters
    ----------
    n : int
        Number of input sets.
    seed : int
        Seed of :func:`numpy.random.default_rng`.
    gait : sequence of 4 float, optional
        Use this alpha for all sets.

    Returns
    -------
    dict
        ``x`` (n, 16), ``ref`` (n, 16), ``alpha`` (n, 4), ``gains`` (n, 12).
    """
    rng = np.random.default_rng(seed)
    x = np.empty((n, 16))
    x[:, 0:2] = rng.uniform(-0.5, 0.5, (n, 2))
    x[:, 2] = rng.uniform(-np.pi, np.pi, n)
    x[:, 3:6] = rng.uniform(-5.0, 5.0, (n, 3))
    x[:, 6:9] = rng.uniform(-2.0, 2.0, (n, 3))
    x[:, 9:12] = rng.uniform(-1.0, 1.0, (n, 3))
    x[:, 12:16] = rng.uniform(200.0, 600.0, (n, 4)) * np.array([-1.0, 1.0, -1.0, 1.0])
    ref = rng.uniform(-0.5, 0.5, (n, 16))
    ref[:, 0:4] = rng.uniform(-0.3, 0.3, (n, 4)) * np.array([1.0, 1.0, 1.0, 3.0])
    alpha = np.tile(as_gait(gait), (n, 1)) if gait is not None else rng.uniform(-0.3, 0.3, (n, 4))
    gains = rng.uniform(0.5, 12.0, (n, 12))
    return {"x": x, "ref": ref, "alpha": alpha, "gains": gains}


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_controller` wrote.

    Attributes
    ----------
    directory : pathlib.Path
        The export folder (absolute).
    files : tuple of str
        File names written.
    gait : tuple of 4 float or None
        The baked-in gait, or None when alpha is an input.
    n_tests : int
        Number of reference vectors in the C test.
    digest : str
        SHA-256 of the controller's serialized formulation.
    """

    directory: Path
    files: tuple[str, ...]
    gait: tuple[float, float, float, float] | None
    n_tests: int
    digest: str

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {"directory": str(self.directory), "files": list(self.files),
                "gait": None if self.gait is None else list(self.gait),
                "n_tests": self.n_tests, "digest": self.digest}  # fmt: skip


def _reference_vectors(fn: ca.Function, vehicle: Vehicle, gait, n: int, seed: int) -> dict:
    """Inputs and outputs of the foundation's SX ``fl_control`` on random inputs."""
    law = build_feedback(vehicle)
    data = random_controller_inputs(4 * n, seed, gait)
    u, det, cond, _ = law.control.map(4 * n)(data["x"].T, data["ref"].T, data["alpha"].T, data["gains"].T)
    det, cond = np.asarray(det).ravel(), np.asarray(cond).ravel()
    keep = np.flatnonzero(np.isfinite(cond) & (cond < 1e6))[:n]
    if keep.size < n:
        raise CodegenError(f"only {keep.size} of {4 * n} random states are well conditioned")
    out = {k: v[keep] for k, v in data.items()}
    out.update(u=np.asarray(u).T[keep], det_delta=det[keep], cond_delta=cond[keep])
    return out


def export_controller(
    out: Path | str,
    vehicle: Vehicle = Vehicle(),
    gait: Sequence[float] | None = None,
    n_tests: int = 200,
    seed: int = 0,
    force: bool = False,
) -> ExportResult:
    """Write a self-contained C99 folder of the gait FL controller.

    The folder holds the generated ``tiltcas_fl_control.c/.h``, a plain-array wrapper
    ``tiltcas_controller.c/.h``, ``README.md`` (signature, units, layouts), a
    ``Makefile`` (``make``, ``make test``, ``make bench``), ``main.c``,
    ``test_controller.c`` with ``reference_data.h`` (outputs of the SX Function
    ``fl_control`` at export time) and ``bench_controller.c``. It is written into a
    temporary sibling and renamed into place: it is complete or absent.

    Parameters
    ----------
    out : path
        Folder to create. If it exists it must be empty or a previous export
        (it is then replaced).
    vehicle : Vehicle
        Physical parameters, baked in.
    gait : sequence of 4 float, optional
        Bake alpha in (the function has no alpha input); default alpha is an input.
    n_tests : int
        Number of reference vectors (>= 100 recommended).
    seed : int
        Seed of the reference inputs.
    force : bool
        Replace a non-empty folder that is not a previous export.

    Returns
    -------
    ExportResult

    Raises
    ------
    ExportError
        If the folder cannot be written or would overwrite other files.
    """
    if int(n_tests) != n_tests or n_tests < 1:
        raise ParameterError("n_tests", n_tests, "an integer >= 1")
    g = None if gait is None else as_gait(gait)
    target = Path(out).expanduser().resolve()
    if target.exists():
        if not target.is_dir():
            raise ExportError(f"{target} exists and is not a directory")
        previous = (target / EXPORT_MANIFEST).is_file()
        if any(target.iterdir()) and not (previous or force):
            raise ExportError(f"{target} is not empty and not a previous export; choose another --out")
    fn = controller_function(vehicle, g)
    digest = hashlib.sha256(fn.serialize().encode()).hexdigest()
    vectors = _reference_vectors(fn, vehicle, g, int(n_tests), seed)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=target.parent))
    except OSError as exc:
        raise ExportError(
            f"cannot write to {target.parent}: {exc.strerror}; choose a writable --out"
        ) from None
    try:
        tmp.chmod(0o755)  # mkdtemp makes it private; an export is meant to be shared
        cg = ca.CodeGenerator(f"{CONTROLLER_NAME}.c", {"with_header": True})
        cg.add(fn)
        cg.generate(str(tmp) + os.sep)
        files = _write_export(tmp, fn, vehicle, g, vectors, digest, seed)
        _replace_dir(tmp, target)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise ExportError(f"cannot write the export to {target}: {exc.strerror or exc}") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    names = tuple(sorted([f"{CONTROLLER_NAME}.c", f"{CONTROLLER_NAME}.h", *files]))
    return ExportResult(target, names, g, int(n_tests), digest)


def _replace_dir(new: Path, target: Path) -> None:
    """Move a finished folder into place, replacing an old one, never leaving a mix."""
    if target.exists():
        old = target.with_name(f".{target.name}.old-{os.getpid()}")
        os.rename(target, old)
        try:
            os.rename(new, target)
        except OSError:
            os.rename(old, target)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(new, target)


def run_make(directory: Path | str, target: str = "test", timeout: float = 600.0) -> str:
    """Run ``make -C directory target`` (argument list); return its standard output.

    Raises
    ------
    CompilerNotFoundError
        If ``make`` is not installed.
    CompileError
        If make fails (the message has its stderr excerpt).
    """
    make = shutil.which("make")
    if make is None:
        raise CompilerNotFoundError(f"'make' not found; {_INSTALL_HINT}")
    find_compiler()  # the Makefile uses $CC (default cc): say what is missing before make does
    command = [make, "-s", "--no-print-directory", "-C", str(directory), target]
    try:
        run = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise CompileError(command, -1, f"timed out after {timeout:g} s") from None
    if run.returncode != 0:
        raise CompileError(command, run.returncode, (run.stderr + "\n" + run.stdout).strip(),
                           f"the exported folder needs a C99 compiler ($CC, default cc) and make; "
                           f"if one is missing, {_INSTALL_HINT}")  # fmt: skip
    return run.stdout


# ---------------------------------------------------------------------------- templates
_DIGEST_FUNCTION = """
/* Added by tiltcas.codegen: the formulation digest this library was built for. */
const char* {name}_tiltcas_digest(void) {{ return "{digest}"; }}
"""
_DIGEST_DECLARATION = """
/* Added by tiltcas.codegen. */
const char* {name}_tiltcas_digest(void);
"""

_REF_UNITS = ("rad", "rad", "rad", "m")


def _io_table(fn: ca.Function) -> tuple[list[tuple[str, int, str]], list[tuple[str, int, str]]]:
    """(name, size, layout with units) of each controller input and output."""
    from tiltcas.model import CONTROLLER_STATES

    deriv, prime = ("", "/s", "/s^2", "/s^3"), "'"
    describe = {
        "x": "controller-model state: " + ", ".join(f"{n} [{u}]" for n, u in CONTROLLER_STATES),
        "ref": "reference and its derivatives [y_r, y_r', y_r'', y_r'''], each (phi, theta, "
        "psi, Z): " + "; ".join(
            ", ".join(f"{o}{prime * k} [{u}{deriv[k]}]" for o, u in zip(
                ("phi_r", "theta_r", "psi_r", "Z_r"), _REF_UNITS, strict=True))
            for k in range(4)),
        "alpha": "tilt angles alpha1..alpha4 [rad] (the gait, Eqs. (3), (5))",
        "gains": "kp1 (phi, theta, psi) [1/s], kp2 (3) [1/s^2], kp3 (3) [1/s^3], "
        "kpz1 [1/s], kpz2 [1/s^2], kpz3 [1/s^3] (Eqs. (14), (15))",
        "u": "U = d varpi / dt, propellers 1..4 [rad/s^2] (Eq. (13))",
        "det_delta": "determinant of the decoupling matrix Delta of Eq. (12) (rows in "
        "rad/s^3 or m/s^3 per rad/s^2); 0 means singular",
        "cond_delta": "1-norm condition number norm1(Delta) norm1(inv(Delta)) [-]; inf or huge "
        "means the command is not to be trusted",
    }  # fmt: skip
    ins = [(fn.name_in(i), fn.nnz_in(i), describe[fn.name_in(i)]) for i in range(fn.n_in())]
    outs = [(fn.name_out(i), fn.nnz_out(i), describe[fn.name_out(i)]) for i in range(fn.n_out())]
    return ins, outs


def _c_params(fn: ca.Function) -> str:
    ins, outs = _io_table(fn)
    params = [f"const double {n}[{k}]" for n, k, _ in ins]
    params += [f"double {n}[{k}]" if k > 1 else f"double *{n}" for n, k, _ in outs]
    return ", ".join(params)


def _c_array(values: np.ndarray) -> str:
    rows = np.atleast_2d(values)
    return ",\n".join("  {" + ", ".join(repr(float(v)) for v in row) + "}" for row in rows)


_WRAPPER_H = """\
/* Plain-array interface of the tiltcas gait FL controller (generated by tiltcas {version}).
 * See README.md for the layout and units of every argument. */
#ifndef TILTCAS_CONTROLLER_H
#define TILTCAS_CONTROLLER_H
#ifdef __cplusplus
extern "C" {{
#endif

#define TILTCAS_GAIT_FIXED {fixed}  /* 1: alpha baked in ({gait}); 0: alpha is an input */
#define TILTCAS_SZ_ARG {sz_arg}
#define TILTCAS_SZ_RES {sz_res}
#define TILTCAS_SZ_IW {sz_iw}
#define TILTCAS_SZ_W {sz_w}

/* Evaluate Eqs. (13)-(15). Returns 0 on success. Reentrant (work arrays on the stack,
 * {stack} bytes). Check det_delta / cond_delta before applying u. */
int tiltcas_controller({params});

#ifdef __cplusplus
}}
#endif
#endif
"""

_WRAPPER_C = """\
/* Plain-array interface of the tiltcas gait FL controller (generated). */
#include "tiltcas_controller.h"
#include "tiltcas_fl_control.h"

int tiltcas_controller({params}) {{
  const casadi_real* arg[TILTCAS_SZ_ARG];
  casadi_real* res[TILTCAS_SZ_RES];
  casadi_int iw[TILTCAS_SZ_IW];
  casadi_real w[TILTCAS_SZ_W];
{assign}
  return tiltcas_fl_control(arg, res, iw, w, 0);
}}
"""

_MAIN_C = """\
/* Example: one call of the exported controller at a hover-like state. */
#include <stdio.h>
#include "tiltcas_controller.h"

int main(void) {{
  /* x = [phi theta psi, X Y Z, vX vY vZ, p q r, varpi1..4] (rad, m, m/s, rad/s) */
  const double x[16] = {{0.05, -0.02, 0.1, 0, 0, 1, 0, 0, 0, 0, 0, 0, -300, 300, -300, 300}};
  /* ref = [y_r, y_r', y_r'', y_r'''] with y = (phi, theta, psi, Z) */
  const double ref[16] = {{0, 0, 0, 1}};
{alpha}  const double gains[12] = {{{gains}}};
  double u[4], det_delta, cond_delta;
  if (tiltcas_controller({call}) != 0) {{
    fprintf(stderr, "evaluation failed\\n");
    return 1;
  }}
  printf("U = [%.9g, %.9g, %.9g, %.9g] rad/s^2\\n", u[0], u[1], u[2], u[3]);
  printf("det(Delta) = %.6g, cond_1(Delta) = %.6g\\n", det_delta, cond_delta);
  if (!(cond_delta < 1e8)) printf("warning: Delta is (nearly) singular, do not apply U\\n");
  return 0;
}}
"""

_TEST_C = """\
/* Compares the compiled controller with reference vectors computed at export time by
 * the CasADi SX Function fl_control. Error: |a - b| / max(1, |b|) for u and cond_delta,
 * |a - b| / |b| for det_delta (never 0 in the vectors). Exit status 0 iff all pass. */
#include <math.h>
#include <stdio.h>
#include "tiltcas_controller.h"
#include "tiltcas_fl_control.h"
#include "reference_data.h"

static double rel(double a, double b, double floor) {{
  double s = fabs(b) > floor ? fabs(b) : floor;
  return fabs(a - b) / s;
}}

static void worse(double e, double* worst, int* bad) {{
  if (!(e <= TILTCAS_TOLERANCE)) *bad = 1; /* also catches NaN */
  if (e > *worst || e != e) *worst = e;
}}

int main(void) {{
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  double eu = 0.0, ed = 0.0, ec = 0.0;
  int i, k, bad = 0;
  tiltcas_fl_control_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  if (sz_arg > TILTCAS_SZ_ARG || sz_res > TILTCAS_SZ_RES || sz_iw > TILTCAS_SZ_IW
      || sz_w > TILTCAS_SZ_W) {{
    printf("FAIL: work sizes of tiltcas_fl_control exceed the wrapper's arrays\\n");
    return 1;
  }}
  for (i = 0; i < TILTCAS_N_TESTS; ++i) {{
    double u[4], det_delta, cond_delta;
    if (tiltcas_controller({call}) != 0) {{
      printf("FAIL: evaluation %d returned an error\\n", i);
      return 1;
    }}
    for (k = 0; k < 4; ++k) worse(rel(u[k], REF_U[i][k], 1.0), &eu, &bad);
    worse(rel(det_delta, REF_DET[i], 0.0), &ed, &bad);
    worse(rel(cond_delta, REF_COND[i], 1.0), &ec, &bad);
  }}
  printf("%d reference vectors: max relative error u %.3e, det_delta %.3e, cond_delta %.3e "
         "(tolerance %.0e)\\n", TILTCAS_N_TESTS, eu, ed, ec, TILTCAS_TOLERANCE);
  printf(bad ? "FAIL\\n" : "PASS\\n");
  return bad;
}}
"""

_BENCH_C = """\
/* Nanoseconds per controller call: median over repeats of a loop over the reference
 * inputs. Usage: ./bench_controller [calls_per_repeat] */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "tiltcas_controller.h"
#include "reference_data.h"

#define REPEATS 21

static double now(void) {{
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}}

static int cmp(const void* a, const void* b) {{
  double x = *(const double*)a, y = *(const double*)b;
  return (x > y) - (x < y);
}}

int main(int argc, char** argv) {{
  long n = argc > 1 ? atol(argv[1]) : 200000, c;
  double t[REPEATS];
  volatile double sink = 0.0;
  int r, i;
  if (n < 1) n = 1;
  for (r = 0; r < REPEATS; ++r) {{
    double t0 = now();
    for (c = 0; c < n; ++c) {{
      double u[4], det_delta, cond_delta;
      i = (int)(c % TILTCAS_N_TESTS);
      tiltcas_controller({call});
      sink += u[0];
    }}
    t[r] = (now() - t0) / (double)n * 1e9;
  }}
  qsort(t, REPEATS, sizeof(double), cmp);
  printf("ns per call: median %.1f, min %.1f (%ld calls x %d repeats)\\n", t[REPEATS / 2], t[0],
         n, REPEATS);
  return sink == 12345.678 ? 2 : 0;
}}
"""

_MAKEFILE = """\
# Exported tiltcas gait FL controller: no Python needed.
#   make          build the example (./example)
#   make test     build and run the reference test (exit status 0 = pass)
#   make bench    nanoseconds per call
# Override e.g.: make test CC=clang CFLAGS="-O2 -std=c99"
CC ?= cc
CFLAGS ?= -O3 -std=c99 -Wall
LDLIBS ?= -lm
OBJS = tiltcas_fl_control.o tiltcas_controller.o
HDRS = tiltcas_fl_control.h tiltcas_controller.h

all: example

example: main.o $(OBJS)
\t$(CC) $(CFLAGS) -o $@ main.o $(OBJS) $(LDLIBS)

test_controller: test_controller.o $(OBJS)
\t$(CC) $(CFLAGS) -o $@ test_controller.o $(OBJS) $(LDLIBS)

bench_controller: bench_controller.o $(OBJS)
\t$(CC) $(CFLAGS) -o $@ bench_controller.o $(OBJS) $(LDLIBS)

%.o: %.c $(HDRS)
\t$(CC) $(CFLAGS) -c -o $@ $<

test_controller.o bench_controller.o: reference_data.h

test: test_controller
\t./test_controller

bench: bench_controller
\t./bench_controller

clean:
\trm -f *.o example test_controller bench_controller

.PHONY: all test bench clean
"""

_README = """\
# tiltcas gait feedback-linearization controller (exported C99)

Generated by tiltcas {version} (CasADi {casadi}) from the attitude-altitude feedback
linearization of Shen & Tsuchiya, *Gait Analysis for a Tiltrotor: The Dynamic Invertible
Gait*, Eqs. (9)-(15): U = Delta(x, alpha)^-1 (v - Ma(x, alpha)), with the third-order PD
v = y_r''' + K1 (y_r'' - y'') + K2 (y_r' - y') + K3 (y_r - y) on y = (phi, theta, psi, Z).
Formulation digest: `{digest}`.

**Gait:** {gait_text}

Vehicle (baked in as constants): m = {m} kg, L = {L} m, g = {g} m/s^2,
I_B = diag({inertia}) kg m^2, Kf = {Kf} N s^2, Km = {Km} N m s^2.

## Build and check (no Python needed)

```sh
make            # ./example: one call at a hover-like state
make test       # {n_tests} reference vectors from the CasADi SX Function, tolerance {tol:g}
make bench      # nanoseconds per call
```

`CC`, `CFLAGS`, `LDLIBS` can be overridden (`make test CC=clang`). The test's error is
|a - b| / max(1, |b|) for `u` and `cond_delta`, and |a - b| / |b| for `det_delta`.

## Signature

```c
#include "tiltcas_controller.h"
int tiltcas_controller({params});
```

Returns 0 on success. All arrays are `double`, dense, in the order below. Reentrant:
the work arrays ({sz_w} doubles) live on the stack. The CasADi-level function
`{name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem)`
(`{name}.h`, with `{name}_work` for the work sizes) is also available.

### Inputs

| name | size | layout and units |
|---|---|---|
{inputs}

### Outputs

| name | size | layout and units |
|---|---|---|
{outputs}

**Singular commands.** Delta is inverted by a QR factorization without pivoting checks:
if `det_delta` is 0 or `cond_delta` is huge (tiltcas' stability criterion uses 1e8) or
not finite, `u` is meaningless; the caller must detect this and fall back.

The controller model approximates the Euler rates by the body rates (Eq. (8)); pass
the attitude as (phi, theta, psi) of W_R = Rz(psi) Ry(theta) Rx(phi) (Eq. (2)).

## Files

| file | what |
|---|---|
| `{name}.c`, `{name}.h` | generated by CasADi's CodeGenerator (CSE on) |
| `tiltcas_controller.c`, `.h` | the plain-array interface above |
| `main.c` | example |
| `test_controller.c`, `reference_data.h` | reference test ({n_tests} random states, seed {seed}) |
| `bench_controller.c` | timing loop |
| `{manifest}` | what was exported, by which versions |
"""


def _write_export(directory: Path, fn: ca.Function, vehicle: Vehicle, gait, vectors: dict,
                  digest: str, seed: int) -> list[str]:  # fmt: skip
    """Write everything but the CasADi sources into ``directory``; return the file names."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        tiltcas_version = version("tiltcas")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        tiltcas_version = "unknown"
    ins, outs = _io_table(fn)
    has_alpha = "alpha" in fn.name_in()
    params = _c_params(fn)
    sizes = {"sz_arg": max(1, fn.sz_arg()), "sz_res": max(1, fn.sz_res()),
             "sz_iw": max(1, fn.sz_iw()), "sz_w": max(1, fn.sz_w())}  # fmt: skip
    assign = [f"  arg[{i}] = {n};" for i, (n, _, _) in enumerate(ins)]
    assign += [f"  res[{i}] = {n};" for i, (n, _, _) in enumerate(outs)]
    ref_args = ["REF_X[i]", "REF_REF[i]"] + (["REF_ALPHA[i]"] if has_alpha else []) + ["REF_GAINS[i]"]
    call = ", ".join([*ref_args, "u", "&det_delta", "&cond_delta"])
    gait_c = "none" if gait is None else " ".join(f"{a:g}" for a in gait)
    files: dict[str, str] = {}
    files["tiltcas_controller.h"] = _WRAPPER_H.format(
        version=tiltcas_version, fixed=int(not has_alpha), gait=gait_c, params=params,
        stack=8 * (sizes["sz_w"] + sizes["sz_iw"] + sizes["sz_arg"] + sizes["sz_res"]), **sizes,
    )  # fmt: skip
    files["tiltcas_controller.c"] = _WRAPPER_C.format(params=params, assign="\n".join(assign))
    example_alpha = "  const double alpha[4] = {-0.1, 0.1, -0.2, 0.1}; /* Gait 1 */\n" if has_alpha else ""
    files["main.c"] = _MAIN_C.format(
        alpha=example_alpha, gains="1, 1, 1, 1, 1, 1, 1, 1, 1, 10, 5, 10",
        call=", ".join(["x", "ref"] + (["alpha"] if has_alpha else []) + ["gains", "u", "&det_delta",
                                                                         "&cond_delta"]),
    )  # fmt: skip
    files["test_controller.c"] = _TEST_C.format(call=call)
    files["bench_controller.c"] = _BENCH_C.format(call=call)
    n = len(vectors["det_delta"])
    data = [
        "/* Reference vectors: inputs and outputs of the CasADi SX Function fl_control at",
        f" * export time (seed {seed}). Generated by tiltcas; do not edit. */",
        f"#define TILTCAS_N_TESTS {n}", f"#define TILTCAS_TOLERANCE {EXPORT_TOLERANCE!r}",
    ]  # fmt: skip
    arrays = [("REF_X", "x", 16), ("REF_REF", "ref", 16), ("REF_ALPHA", "alpha", 4),
              ("REF_GAINS", "gains", 12), ("REF_U", "u", 4)]  # fmt: skip
    for cname, key, width in arrays:
        if key == "alpha" and not has_alpha:
            continue
        data.append(f"static const double {cname}[TILTCAS_N_TESTS][{width}] = {{\n"
                    f"{_c_array(vectors[key])}\n}};")  # fmt: skip
    for cname, key in (("REF_DET", "det_delta"), ("REF_COND", "cond_delta")):
        body = ",\n".join("  " + repr(float(v)) for v in vectors[key])
        data.append(f"static const double {cname}[TILTCAS_N_TESTS] = {{\n{body}\n}};")
    files["reference_data.h"] = "\n".join(data) + "\n"
    files["Makefile"] = _MAKEFILE

    def rows(items):
        return "\n".join(f"| `{nm}` | {k} | {d} |" for nm, k, d in items)

    gait_text = (
        "alpha is an input (`alpha[4]`, rad)." if gait is None else
        f"alpha = ({', '.join(f'{a:g}' for a in gait)}) rad is baked in as constants "
        "(F(alpha), tau(alpha) of Eqs. (3), (5) folded); there is no alpha input."
    )  # fmt: skip
    files["README.md"] = _README.format(
        version=tiltcas_version, casadi=ca.__version__, digest=digest, gait_text=gait_text,
        m=vehicle.m, L=vehicle.L, g=vehicle.g, inertia=", ".join(f"{v:g}" for v in vehicle.inertia),
        Kf=vehicle.Kf, Km=vehicle.Km, n_tests=n, tol=EXPORT_TOLERANCE, params=params,
        sz_w=sizes["sz_w"], name=CONTROLLER_NAME, inputs=rows(ins), outputs=rows(outs),
        seed=seed, manifest=EXPORT_MANIFEST,
    )  # fmt: skip
    for fname, text in files.items():
        (directory / fname).write_text(text, encoding="utf-8")
    manifest = {
        "tiltcas": tiltcas_version, "casadi": ca.__version__, "digest": digest,
        "gait": None if gait is None else list(gait), "vehicle": vehicle.__dict__ | {},
        "n_tests": n, "seed": seed, "tolerance": EXPORT_TOLERANCE,
        "files": sorted([*files, f"{CONTROLLER_NAME}.c", f"{CONTROLLER_NAME}.h", EXPORT_MANIFEST]),
    }  # fmt: skip
    (directory / EXPORT_MANIFEST).write_text(json.dumps(manifest, indent=2, default=list) + "\n")
    return [*files, EXPORT_MANIFEST]
