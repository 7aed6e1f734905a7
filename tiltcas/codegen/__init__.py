"""Generated C code: the gait FL controller (Eqs. (9)-(15)) and the closed-loop RK4 step.

The only part of tiltcas that writes C, calls a compiler or loads a library. Modules:

* :mod:`~tiltcas.codegen.builder`: compiler options, digest, build (cache) directory,
  generate / compile / load (:func:`build`, :class:`Artifact`): shared libraries in one
  absolute build directory (:func:`default_build_dir`, ``$TILTCAS_BUILD_DIR`` or the user
  cache dir), rebuilt only when the digest of the formulation changes;
* :mod:`~tiltcas.codegen.functions`: the named CasADi Functions generated as C
  (:func:`controller_function`, :func:`chunk_function`, :func:`with_cse`);
* :mod:`~tiltcas.codegen.backend`: the compiled simulator backend
  (:func:`compiled_step`, :func:`compiled_chunk`, :class:`NumpyCaller`), used by
  :class:`tiltcas.flight.simulator.Simulator` with ``backend="compiled"``;
* :mod:`~tiltcas.codegen.export`: :func:`export_controller`, a self-contained C99 folder
  (sources, header, README, Makefile, example, test program with reference vectors from
  the SX Functions, benchmark) that needs no Python to build or run (``tiltcas
  codegen``), and :func:`run_make`;
* :mod:`~tiltcas.codegen.templates`: the C, Makefile and README text templates.

The exceptions live in :mod:`tiltcas.errors` and are re-exported here. See
``docs/codegen.md``.
"""

from __future__ import annotations

# Re-exported with "as" but not in __all__, as before: CODEGEN_REVISION, EXPORT_MANIFEST,
# and EXPORT_TOLERANCE.
from tiltcas.codegen.backend import SIMULATOR_FLAGS, NumpyCaller, compiled_chunk, compiled_step
from tiltcas.codegen.builder import (
    BUILD_DIR_ENV,
    DEFAULT_FLAGS,
    Artifact,
    CompilerOptions,
    build,
    default_build_dir,
    find_compiler,
    formulation_digest,
    formulation_key,
)
from tiltcas.codegen.builder import CODEGEN_REVISION as CODEGEN_REVISION
from tiltcas.codegen.export import EXPORT_MANIFEST as EXPORT_MANIFEST
from tiltcas.codegen.export import EXPORT_TOLERANCE as EXPORT_TOLERANCE
from tiltcas.codegen.export import (
    ExportResult,
    export_controller,
    random_controller_inputs,
    run_make,
)
from tiltcas.codegen.functions import CONTROLLER_NAME, chunk_function, controller_function, with_cse
from tiltcas.errors import (
    ArtifactMismatchError,
    CodegenError,
    CompileError,
    CompilerNotFoundError,
    ExportError,
)

__all__ = [
    "BUILD_DIR_ENV",
    "DEFAULT_FLAGS",
    "SIMULATOR_FLAGS",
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
    "formulation_key",
    "build",
    "compiled_step",
    "compiled_chunk",
    "run_make",
    "random_controller_inputs",
    "export_controller",
]
