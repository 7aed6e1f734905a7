"""Shared libraries of CasADi Functions: generate, compile, cache by digest, load.

The pipeline runs one way::

    named casadi.Functions (CSE on)
      -> digest (serialized Functions + compiler identity + flags + casadi version)
      -> cache hit?  <build_dir>/<name>-<digest16>/  -> load
      -> else generate C with casadi.CodeGenerator into a fresh temporary directory,
         compile with an argument list (never a shell string), rename the directory
         into place atomically, load with casadi.external
      -> check that the loaded library carries the digest it was built for.

The build directory is one absolute directory (:func:`default_build_dir`,
``$TILTCAS_BUILD_DIR`` or the user cache dir). See ``docs/codegen.md``.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import casadi as ca

from tiltcas.codegen.templates import DIGEST_DECLARATION, DIGEST_FUNCTION
from tiltcas.errors import (
    ArtifactMismatchError,
    CodegenError,
    CompileError,
    CompilerNotFoundError,
    OutputError,
    ParameterError,
)
from tiltcas.progress import slow_step

__all__ = [
    "BUILD_DIR_ENV",
    "DEFAULT_FLAGS",
    "CODEGEN_REVISION",
    "vm_min_max",
    "ATAN2_COEFFICIENTS",
    "ATAN2_C",
    "shared_atan2",
    "CompilerOptions",
    "Artifact",
    "default_build_dir",
    "casadi_path",
    "generate_sources",
    "find_compiler",
    "formulation_digest",
    "formulation_key",
    "build",
    "source_key",
    "build_source",
]

#: Environment variable naming the build (cache) directory of compiled artifacts.
BUILD_DIR_ENV = "TILTCAS_BUILD_DIR"
#: Default compiler flags (the issue's -O3 -fPIC -shared).
DEFAULT_FLAGS: tuple[str, ...] = ("-O3", "-fPIC", "-shared")
#: Bump when the generated layout or templates change: part of every digest.
#: 2: manifests record the formulation key (libraries found without a compiler).
#: 3: ``casadi_fmin``/``casadi_fmax`` with the SX virtual machine's bits (:func:`vm_min_max`).
#: (The simulator's libraries carry :data:`ATAN2_C`: its text is hashed into their keys.)
CODEGEN_REVISION = 3

#: Coefficients c_0..c_21 of P(t) in atan(s) = s + s t P(t), t = s^2, s in [0, 1]: the
#: polynomial interpolating (atan(sqrt t)/sqrt t - 1)/t at the 22 Chebyshev nodes of [0, 1],
#: solved in 60 digits with mpmath and rounded to doubles (tests/test_vectorize.py
#: recomputes them). Its relative error on [0, 1], coefficients rounded, is 2.3e-17.
ATAN2_COEFFICIENTS: tuple[float, ...] = (
    -0.3333333333333333,
    0.1999999999999992,
    -0.14285714285701234,
    0.11111111110268297,
    -0.0909090906193528,
    0.07692307078827029,
    -0.06666657934573768,
    0.05882264416776449,
    -0.052624922290256754,
    0.04758080083637821,
    -0.043306538430670664,
    0.03938687540798632,
    -0.035271331066871296,
    0.030330719265790507,
    -0.024191345810140718,
    0.01718398172211335,
    -0.010412153260359241,
    0.005140912856746939,
    -0.0019612554271685326,
    0.0005376839297396244,
    -9.371186345052626e-05,
    7.767624330289919e-06,
)


def _estrin(coefficients: Sequence[float]) -> tuple[str, str]:
    """C declarations of t^2, t^4, ... and the expression of sum c_k t^k by Estrin's scheme.

    Pairs c_2i + c_2i+1 t, then pairs of those with t^2, and so on: a dependency chain of
    about log2(n) multiply-adds instead of Horner's n, for the lanes of a vector loop.
    """
    terms = [repr(float(c)) for c in coefficients]
    powers, power = [], "t"
    while len(terms) > 1:
        terms = [
            f"({terms[i]} + {terms[i + 1]} * {power})" if i + 1 < len(terms) else terms[i]
            for i in range(0, len(terms), 2)
        ]
        if len(terms) > 1:
            nxt = f"t{2 ** (len(powers) + 1)}"
            powers.append(f"{nxt} = {power} * {power}")
            power = nxt
    decl = f"  const double {', '.join(powers)};\n" if powers else ""
    return decl, terms[0]


#: Leading coefficients of P evaluated by Horner's rule around the Estrin tail: they carry
#: most of the value, and Horner's last steps round least. Measured on 2e5 points (as
#: tests/test_vectorize.py) with an earlier version that also corrected s by the division's
#: remainder (Dekker's exact product and a second division): Horner alone 1.28 ulp, Estrin
#: alone 1.45, 6 leading Horner steps 1.25 (1.34 on 5e5 points); 9.3, 6.4 and 7.0 ns per
#: vectorised call. Without that correction the largest error is 1.46 ulp on 5e5 points
#: (1.28 on the test's 2e4, mean 0.23, 95 % equal to glibc's), and the paper's 2000-step
#: vectorised chunk took 0.56 against 0.60 ms of CPU per flight (interleaved builds).
_ATAN2_HORNER = 6


def _atan2_c() -> str:
    powers, poly = _estrin(ATAN2_COEFFICIENTS[_ATAN2_HORNER:])
    for c in reversed(ATAN2_COEFFICIENTS[:_ATAN2_HORNER]):
        poly = f"{c!r} + t * ({poly})"
    return f"""
/* tiltcas_atan2: atan2 from IEEE-754 operations in a fixed order (tiltcas.codegen.builder).
 * No libm call and no data-dependent branch (selects only), so that gcc's loop vectoriser
 * turns a loop of calls into vector instructions and every vector width, and the scalar
 * build, give the same bits. Needs -ffp-contract=off where the target has FMA (the
 * two-sum below must not be fused), and -fno-trapping-math for gcc to vectorise it (it
 * then if-converts comparisons that may raise a flag; no value changes).
 * Reduction: s = min(|x|,|y|)/max(|x|,|y|) in [0, 1], one correctly rounded division;
 * atan(s) = s + s t P(t), t = s^2, P the interpolant of ATAN2_COEFFICIENTS (evaluated
 * by Estrin's scheme: a short dependency chain); the result is
 * b + g (s + lo), b in {{0, pi/2, pi}} (two doubles) and g = +-1, summed with Knuth's
 * two-sum, and given the sign of y. Special values as C99 Annex F. */
static inline __attribute__((always_inline)) double tiltcas_atan2(double y, double x) {{
  /* every operation is done on every input and the result picked by selects: a division
   * or an addition inside a branch would not be if-converted (it may raise a flag) */
  const double ax = fabs(x), ay = fabs(y);
  const int sw = ay > ax;
  const double n = sw ? ax : ay, d = sw ? ay : ax;
  const int same = ax == ay, zero = ax == 0.;
  const double q0 = n / d;
  const double s = same ? (zero ? 0. : 1.) : q0;
  const double t = s * s;
{powers}  const double q = {poly};
  const double lo = (s * t) * q;
  const double gx = copysign(1., x);
  const int neg = gx < 0.;
  const double g = (sw ? -1. : 1.) * gx;
  const double bh = sw ? 1.5707963267948966 : (neg ? 3.141592653589793 : 0.);
  const double bl = sw ? 6.123233995736766e-17 : (neg ? 1.2246467991473532e-16 : 0.);
  const double gs = g * s, h = bh + gs, v = h - bh;
  const double err = (bh - (h - v)) + (gs - v);
  const double r = copysign(h + (err + (bl + g * lo)), y);
  const double nan = x + y;
  const int isnan_ = (x != x) | (y != y);
  return isnan_ ? nan : r;
}}
"""


#: C of ``tiltcas_atan2(y, x)``, the atan2 of every compiled simulator path (the scalar C of
#: CasADi's generator, through :func:`shared_atan2`, and the batch-vectorised C of
#: :mod:`tiltcas.codegen.vectorize`), so that their results are the same bits whatever the
#: batch size or vector width. Needs ``<math.h>`` (``fabs``, ``copysign``).
ATAN2_C = _atan2_c()

#: CasADi's generated helpers call libm's fmin/fmax, which on a tie of signed zeros return
#: the second argument (glibc x86-64), where CasADi's SX virtual machine and the
#: batch-vectorised C of :mod:`tiltcas.codegen.vectorize` return the first. These selects
#: have the virtual machine's bits (a tie gives x, NaN in x gives y, NaN in y gives x).
_LIBM_MIN_MAX = {
    "  return fmin(x, y);": "  return (y<x || x!=x) ? y : x;",
    "  return fmax(x, y);": "  return (y>x || x!=x) ? y : x;",
}
#: How to get a C compiler (ends every message about a missing one).
INSTALL_HINT = (
    "install a C compiler (Debian/Ubuntu: apt-get install gcc make; Fedora: dnf install gcc "
    "make; macOS: xcode-select --install) or point $CC at one"
)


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
    name, value = BUILD_DIR_ENV, env
    expected = f"a directory for the compiled-code cache (set ${BUILD_DIR_ENV} to an absolute path)"
    try:
        if env:
            root = Path(env).expanduser().resolve()
        else:
            name, value = "XDG_CACHE_HOME", os.environ.get("XDG_CACHE_HOME")
            cache = value or str(Path.home() / ".cache")
            root = (Path(cache).expanduser() / "tiltcas" / "codegen").resolve()
    except RuntimeError as exc:  # "~user" of no such user, or no home directory at all
        raise ParameterError(
            f"${name}" if value else "home directory", value if value else str(exc), expected
        ) from None
    if not _utf8(root):
        what = f"${name}" if value else "home directory"
        raise ParameterError(what, str(root), expected + " named in UTF-8")
    return root


def _utf8(path: Path | str) -> bool:
    """Whether a path can be handed to CasADi, which takes file names as UTF-8 text."""
    try:
        os.fspath(path).encode("utf-8")
    except UnicodeEncodeError:  # bytes of no UTF-8 character, decoded by Python as surrogates
        return False
    return True


def casadi_path(path: Path | str, option: str) -> Path:
    """``path`` made absolute, checked to be a path CasADi's code generator can write into.

    ``casadi.CodeGenerator.generate(prefix)`` silently drops a prefix that is not valid
    UTF-8 and writes into the working directory instead; such a path is refused here,
    before any work, so generated files are only ever written inside the folder given.

    Raises
    ------
    OutputError
        If the absolute path (the working directory included) is not valid UTF-8.
    """
    a = Path(path).absolute()
    if not _utf8(a):
        raise OutputError(
            f"{option} {os.fspath(path)!r}: the path {str(a)!r} is not valid UTF-8, and CasADi's "
            "code generator can only write into a folder named in UTF-8; choose another path"
        )
    return a


def generate_sources(cg: ca.CodeGenerator, directory: Path | str) -> None:
    """Write the sources of ``cg`` into ``directory`` (never elsewhere, see :func:`casadi_path`).

    Raises
    ------
    OutputError
        If the folder's path is not valid UTF-8.
    """
    casadi_path(directory, "the folder")
    cg.generate(os.fspath(directory) + os.sep)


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
    raise CompilerNotFoundError(f"no C compiler found (tried {', '.join(candidates)}); {INSTALL_HINT}")


@lru_cache(maxsize=8)
def _compiler_identity(path: str) -> str:
    """First line of ``<cc> --version`` (part of the digest)."""
    try:
        run = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=30)
    except OSError as exc:
        raise CompilerNotFoundError(f"cannot run the C compiler {path}: {exc}; {INSTALL_HINT}") from None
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


def formulation_key(functions: Sequence[ca.Function], options: CompilerOptions, atan2: bool = False) -> str:
    """SHA-256 of the formulation alone: :func:`formulation_digest` without the compiler.

    The serialized Functions, the flags and libraries, the CasADi version and
    :data:`CODEGEN_REVISION`. Recorded in every manifest, so that a machine without a
    compiler can still find a library built elsewhere from the same formulation
    (:func:`build`).

    Parameters
    ----------
    functions : sequence of casadi.Function
    options : CompilerOptions
    atan2 : bool
        Whether the C calls :data:`ATAN2_C` (:func:`shared_atan2`); its text is then hashed.

    Returns
    -------
    str
        64 hex digits.
    """
    h = hashlib.sha256()
    header = {
        "revision": CODEGEN_REVISION,
        "casadi": ca.__version__,
        "flags": list(options.flags),
        "libs": list(options.libs),
    }
    if atan2:
        header["atan2"] = hashlib.sha256(ATAN2_C.encode()).hexdigest()
    h.update(json.dumps(header, sort_keys=True).encode())
    for fn in functions:
        h.update(fn.name().encode() + b"\0" + fn.serialize().encode() + b"\0")
    return h.hexdigest()


def _cached_without_compiler(root: Path, name: str, key: str) -> tuple[Path, str] | None:
    """Directory and digest of the newest entry ``<root>/<name>-*`` whose manifest records ``key``."""
    found = []
    for manifest in root.glob(f"{name}-*/manifest.json"):
        try:
            info = json.loads(manifest.read_text())
        except (OSError, ValueError):
            continue
        if info.get("formulation_key") == key and (manifest.parent / f"lib{name}.so").is_file():
            found.append((manifest.stat().st_mtime, manifest.parent, info["digest"]))
    return max(found)[1:] if found else None


def formulation_digest(
    functions: Sequence[ca.Function], options: CompilerOptions, key: str | None = None
) -> str:
    """SHA-256 of everything the compiled library depends on.

    The :func:`formulation_key` (serialized Functions: expression graphs, names,
    sparsities; flags and libraries; CasADi version; :data:`CODEGEN_REVISION`) and the
    compiler path and ``--version`` line. Two formulations with the same digest build
    the same code.

    Parameters
    ----------
    functions : sequence of casadi.Function
    options : CompilerOptions
    key : str, optional
        Their :func:`formulation_key`, if already computed.

    Returns
    -------
    str
        64 hex digits.

    Raises
    ------
    CompilerNotFoundError
    """
    cc = find_compiler(options.cc)
    header = {
        "formulation": key or formulation_key(functions, options),
        "cc": cc,
        "cc_version": _compiler_identity(cc),
    }
    return hashlib.sha256(json.dumps(header, sort_keys=True).encode()).hexdigest()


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


def vm_min_max(source: str) -> str:
    """Generated C whose ``casadi_fmin`` and ``casadi_fmax`` give the SX virtual machine's bits.

    So that the compiled backend, the batch-vectorised C and the virtual machine agree
    on every input, ties of signed zeros included (a sweep's numbers must not depend on
    its batch size). A source without those helpers is returned as it is.

    Raises
    ------
    CodegenError
        If a helper is there but its body is not the one this CasADi version is known
        to write (a newer CasADi: the replacement needs checking).
    """
    for helper, (libm, select) in zip(("casadi_fmin", "casadi_fmax"), _LIBM_MIN_MAX.items(), strict=True):
        if f"casadi_real {helper}(casadi_real x, casadi_real y)" not in source:
            continue
        if libm not in source:
            raise CodegenError(
                f"CasADi {ca.__version__} generated a {helper} this tiltcas does not know; "
                "expected its body to call libm (tiltcas.codegen.builder.vm_min_max)"
            )
        source = source.replace(libm, select)
    return source


_ATAN2_CALL = re.compile(r"(?<![\w.])atan2\(")


def shared_atan2(source: str) -> str:
    """Generated C whose ``atan2`` calls are :data:`ATAN2_C`'s ``tiltcas_atan2``.

    Libm's ``atan2`` is a scalar call whose bits depend on the C library and the CPU it
    dispatches to; the batch-vectorised C cannot call it per lane at speed. The simulator's
    compiled paths therefore all call this one function (defined after ``<math.h>``).

    Raises
    ------
    CodegenError
        If the source calls ``atan2`` but does not include ``<math.h>``.
    """
    if not _ATAN2_CALL.search(source):
        return source
    include = "#include <math.h>\n"
    if include not in source:
        raise CodegenError(
            "generated C calls atan2 without including <math.h> (tiltcas.codegen.shared_atan2)"
        )
    source = _ATAN2_CALL.sub("tiltcas_atan2(", source)
    return source.replace(include, include + ATAN2_C, 1)


def _generate(
    functions: Sequence[ca.Function], name: str, directory: Path, digest: str, atan2: bool = False
) -> None:
    """Write ``<name>.c`` and ``<name>.h`` with CasADi's CodeGenerator, digest symbol appended.

    The C's fmin and fmax get the virtual machine's bits (:func:`vm_min_max`); with
    ``atan2``, its atan2 calls are :data:`ATAN2_C`'s (:func:`shared_atan2`).
    """
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": True})
    for fn in functions:
        cg.add(fn)
    generate_sources(cg, directory)
    path = directory / f"{name}.c"
    text = vm_min_max(path.read_text(encoding="utf-8"))
    path.write_text(shared_atan2(text) if atan2 else text, encoding="utf-8")
    with open(path, "a", encoding="utf-8") as f:
        f.write(DIGEST_FUNCTION.format(name=name, digest=digest))
    with open(directory / f"{name}.h", "a", encoding="utf-8") as f:
        f.write(DIGEST_DECLARATION.format(name=name))


def _run(command: list[str], cwd: Path | None = None, timeout: float = 600.0) -> None:
    """Run an argument list; raise :class:`CompileError` with its stderr on failure."""
    try:
        run = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    except FileNotFoundError:
        raise CompilerNotFoundError(f"cannot run {command[0]!r}: not found; {INSTALL_HINT}") from None
    except subprocess.TimeoutExpired:
        raise CompileError(command, -1, f"timed out after {timeout:g} s") from None
    if run.returncode != 0:
        raise CompileError(command, run.returncode, run.stderr or run.stdout)


def build(
    functions: Sequence[ca.Function],
    name: str,
    options: CompilerOptions = CompilerOptions(),
    build_dir: Path | str | None = None,
    atan2: bool = False,
) -> Artifact:
    """Generate, compile and cache a shared library of CasADi Functions.

    Rebuilt only when :func:`formulation_digest` changes (formulation, compiler, flags).
    The library is built in a temporary directory and renamed into place, so a cache
    entry is either complete or absent. On a machine without a C compiler (and none
    named by ``options.cc`` or ``$CC``), a cached library with the same
    :func:`formulation_key` is used as it is: built by another compiler, from the same
    formulation and flags.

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
    atan2 : bool
        Replace libm's ``atan2`` by :data:`ATAN2_C` (:func:`shared_atan2`): the simulator's
        libraries, whose results must not depend on which compiled path ran them.

    Returns
    -------
    Artifact

    Raises
    ------
    CompilerNotFoundError, CompileError, CodegenError
    """
    if not name.isidentifier():
        raise ParameterError("name", name, "a C identifier")
    root = default_build_dir() if build_dir is None else casadi_path(Path(build_dir).resolve(), "build_dir")
    names = tuple(fn.name() for fn in functions)
    key = formulation_key(functions, options, atan2)
    try:
        digest = formulation_digest(functions, options, key)
    except CompilerNotFoundError as exc:
        # No compiler here. A library of the same formulation built on another machine
        # (a shared cache) still serves, unless a compiler was named (cc or $CC).
        entry = None if (options.cc or os.environ.get("CC")) else _cached_without_compiler(root, name, key)
        if entry is None:
            raise CompilerNotFoundError(f"{exc} (no cached {name} of this formulation in {root})") from None
        return Artifact(name, entry[0], entry[1], names, cached=True)
    return _build_entry(
        root, name, key, digest, names, options, lambda d: _generate(functions, name, d, digest, atan2)
    )


def _build_entry(
    root: Path,
    name: str,
    key: str,
    digest: str,
    names: tuple[str, ...],
    options: CompilerOptions,
    write: Callable[[Path], None],
) -> Artifact:
    """The cache entry ``<root>/<name>-<digest16>``: found, or written by ``write(tmp)`` and compiled."""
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
        raise CodegenError(
            f"cannot write the build directory {root}: {exc.strerror}; "
            f"set ${BUILD_DIR_ENV} to a writable directory"
        ) from None
    try:
        # A first compile can take a minute: said on stderr once it takes more than a moment.
        with slow_step(f"compiling {name} (first use, cached afterwards)"):
            write(tmp)
            cc = find_compiler(options.cc)
            command = [
                cc,
                *options.flags,
                "-o",
                str(tmp / f"lib{name}.so"),
                str(tmp / f"{name}.c"),
                *options.libs,
            ]
            _run(command)
        info = {
            "digest": digest,
            "formulation_key": key,
            "functions": list(names),
            "command": command,
            "casadi": ca.__version__,
            "cc_version": _compiler_identity(cc),
        }
        (tmp / "manifest.json").write_text(json.dumps(info, indent=2) + "\n")
        try:
            os.rename(tmp, final)
        except OSError:  # built concurrently by another process: keep theirs
            if not manifest.is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return Artifact(name, final, digest, names, cached=False)


def source_key(source: str, options: CompilerOptions) -> str:
    """SHA-256 of a C source, the flags and libraries and :data:`CODEGEN_REVISION`.

    The :func:`formulation_key` of a library that tiltcas writes itself
    (:mod:`tiltcas.codegen.vectorize`) rather than through ``casadi.CodeGenerator``.

    Parameters
    ----------
    source : str
    options : CompilerOptions

    Returns
    -------
    str
    """
    h = hashlib.sha256()
    header = {"revision": CODEGEN_REVISION, "flags": list(options.flags), "libs": list(options.libs)}
    h.update(json.dumps(header, sort_keys=True).encode())
    h.update(source.encode())
    return h.hexdigest()


def build_source(
    source: str,
    name: str,
    options: CompilerOptions = CompilerOptions(),
    build_dir: Path | str | None = None,
) -> Artifact:
    """Compile and cache a C source as ``lib<name>.so``, the cache rules of :func:`build`.

    Parameters
    ----------
    source : str
        Complete C source (the digest symbol is appended).
    name : str
        Base name (a C identifier).
    options : CompilerOptions
    build_dir : path, optional

    Returns
    -------
    Artifact
        ``functions`` is empty: the library is loaded with ctypes, not ``casadi.external``.
    """
    if not name.isidentifier():
        raise ParameterError("name", name, "a C identifier")
    root = Path(build_dir).resolve() if build_dir is not None else default_build_dir()
    key = source_key(source, options)
    try:
        cc = find_compiler(options.cc)
        header = {"formulation": key, "cc": cc, "cc_version": _compiler_identity(cc)}
        digest = hashlib.sha256(json.dumps(header, sort_keys=True).encode()).hexdigest()
    except CompilerNotFoundError as exc:
        entry = None if (options.cc or os.environ.get("CC")) else _cached_without_compiler(root, name, key)
        if entry is None:
            raise CompilerNotFoundError(f"{exc} (no cached {name} of this source in {root})") from None
        return Artifact(name, entry[0], entry[1], (), cached=True)

    def write(directory: Path) -> None:
        (directory / f"{name}.c").write_text(source + DIGEST_FUNCTION.format(name=name, digest=digest))

    return _build_entry(root, name, key, digest, (), options, write)
