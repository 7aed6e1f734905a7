"""Export of the gait FL controller as a self-contained C99 folder (``tiltcas codegen``).

The folder (sources, header, README, Makefile, example, test program with reference
vectors from the SX Functions, benchmark) needs no Python to build or run. It is written
into a temporary sibling and renamed into place: complete or absent. See
``docs/codegen.md``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from tiltcas.codegen import targets as tg
from tiltcas.codegen.builder import INSTALL_HINT, casadi_path, find_compiler, generate_sources
from tiltcas.codegen.functions import CONTROLLER_NAME, MEASUREMENTS, controller_function
from tiltcas.codegen.templates import (
    BENCH_C,
    CROSS_README,
    LINKER_LD,
    MAIN_C,
    MAKEFILE,
    PROBE_C,
    README,
    STARTUP_C,
    TEST_C,
    WRAPPER_C,
    WRAPPER_H,
)
from tiltcas.errors import (
    CodegenError,
    CompileError,
    CompilerNotFoundError,
    ExportError,
    OutputError,
    ParameterError,
)
from tiltcas.model.dynamics import build_model
from tiltcas.model.feedback import build_feedback
from tiltcas.model.params import Vehicle, as_gait
from tiltcas.outputs import MANIFEST_NAME, OutputDir, prepare_dir

__all__ = [
    "write_staged",
    "EXPORT_MANIFEST",
    "EXPORT_TOLERANCE",
    "SINGLE_TOLERANCE",
    "CROSS_FILES",
    "FL_BUILD",
    "cross_files",
    "ExportResult",
    "random_controller_inputs",
    "export_controller",
    "run_make",
]

#: File that marks a finished export folder (written last, inside the temporary folder).
EXPORT_MANIFEST = "tiltcas_export.json"
#: Files of an export besides the CasADi sources and the manifest.
EXPORT_FILES: tuple[str, ...] = (
    "tiltcas_controller.h",
    "tiltcas_controller.c",
    "main.c",
    "test_controller.c",
    "bench_controller.c",
    "reference_data.h",
    "Makefile",
    "README.md",
)
#: Tolerance of the exported C test: max relative error against the SX reference.
EXPORT_TOLERANCE = 1e-12
#: Tolerances of the single-precision test, as factors c of cond_1(Delta) x 2^-24 per
#: vector (error <= c cond u): the command U normwise, |U_f - U|_inf / max(1, |U|_inf), and
#: det_delta, cond_delta relative. Measured on 2000 random vectors (host, gcc 12): worst
#: 162 for U (99th percentile 20), 0.20 for det_delta, 0.28 for cond_delta; see
#: docs/codegen.md ("Single precision") for the analysis.
SINGLE_TOLERANCE = {"u": 256.0, "det": 2.0, "cond": 2.0}
#: Files a Cortex-M export adds (the bare-metal images' startup, linker script, probe).
CROSS_FILES: tuple[str, ...] = ("startup.c", "mps2.ld", "probe.c")
#: The cross build of the FL export, as data (:class:`tiltcas.codegen.targets.LawBuild`):
#: the law's objects, its entry points, the test and the probe's call of vector ``i``.
FL_BUILD = tg.LawBuild(
    sources=(CONTROLLER_NAME, "tiltcas_controller"),
    headers=(f"{CONTROLLER_NAME}.h", "tiltcas_controller.h"),
    entries=("tiltcas_controller", CONTROLLER_NAME),
    test="test_controller",
    reference="reference_data.h",
    n_tests="TILTCAS_N_TESTS",
    probe_setup="  {real} u[4], det_delta, cond_delta;",
    probe_call="tiltcas_controller({call})",
)


def cross_files(precision: str) -> dict[str, str]:
    """The bare-metal files every Cortex-M export shares: startup code and linker script."""
    return {"startup.c": STARTUP_C, "mps2.ld": LINKER_LD}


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
    target : str
        ``host``, ``cortex-m7`` or ``cortex-m4f``.
    precision : str
        ``double`` or ``single``.
    """

    directory: Path
    files: tuple[str, ...]
    gait: tuple[float, float, float, float] | None
    n_tests: int
    digest: str
    target: str = "host"
    precision: str = "double"

    @property
    def target_build(self) -> dict | None:
        """The cross build's record in ``tiltcas_export.json`` (None if not built)."""
        return json.loads((self.directory / EXPORT_MANIFEST).read_text()).get("target_build")

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {
            "directory": str(self.directory),
            "files": list(self.files),
            "gait": None if self.gait is None else list(self.gait),
            "n_tests": self.n_tests,
            "digest": self.digest,
            "target": self.target,
            "precision": self.precision,
        }


def _reference_vectors(
    fn: ca.Function,
    vehicle: Vehicle,
    gait,
    n: int,
    seed: int,
    measurement: str = "euler",
    precision: str = "double",
) -> dict:
    """Inputs and outputs of the foundation's SX law on random inputs.

    ``fl_control`` for the Euler-angle input; for ``measurement="rotation"`` the state is
    carried to the plant layout (W_R = R(phi, theta, psi), Eq. (2)) and the reference is
    ``fl_control_trig`` on ``measure`` and ``trig_from_rotation``, the simulator's law.
    In single precision the inputs are rounded to float32 first and the outputs are the
    double-precision law at the rounded inputs: the test then measures the rounding of
    the float arithmetic alone (the C function receives exactly these inputs).
    """
    law = build_feedback(vehicle)
    data = random_controller_inputs(4 * n, seed, gait)
    if measurement == "rotation":
        from tiltcas.model.dynamics import N_PLANT, trig_from_rotation

        model = build_model(vehicle)
        xp = ca.SX.sym("xp", N_PLANT)
        ref, alpha, gains = ca.SX.sym("ref", 16), ca.SX.sym("alpha", 4), ca.SX.sym("gains", 12)
        trig = trig_from_rotation(ca.reshape(xp[6:15], 3, 3))
        F, tau = model.F(alpha), model.tau(alpha)
        law_fn = ca.Function(
            "ref_law", [xp, ref, alpha, gains], law.control_trig(model.measure(xp), trig, ref, F, tau, gains)
        )
        x = data["x"]
        R = np.stack([np.asarray(model.W_R(*row[0:3])) for row in x])  # (n, 3, 3)
        xp_num = np.concatenate(
            [x[:, 3:9], R.transpose(0, 2, 1).reshape(-1, 9), x[:, 9:16]], axis=1
        )  # column-major W_R
        data["x"] = xp_num
    else:
        law_fn = law.control
    if precision == "single":  # a baked-in gait is no input: its alpha stays as it is
        data = {
            k: v if (k == "alpha" and gait is not None) else v.astype(np.float32).astype(float)
            for k, v in data.items()
        }
    u, det, cond, _ = law_fn.map(4 * n)(data["x"].T, data["ref"].T, data["alpha"].T, data["gains"].T)
    det, cond = np.asarray(det).ravel(), np.asarray(cond).ravel()
    keep = np.flatnonzero(np.isfinite(cond) & (cond < 1e6))[:n]
    if keep.size < n:
        raise CodegenError(f"only {keep.size} of {4 * n} random states are well conditioned")
    out = {k: v[keep] for k, v in data.items()}
    out.update(u=np.asarray(u).T[keep], det_delta=det[keep], cond_delta=cond[keep])
    return out


def write_staged(out_dir: OutputDir, names: Sequence[str], write: Callable[[Path], None]) -> None:
    """Write an export folder's files so that a crash leaves the folder as it was.

    ``write(tmp)`` writes the files ``names`` into a staging folder. A new folder is staged
    as a sibling and renamed into place (complete or absent). An existing one (possibly
    the caller's working directory) is never renamed or removed: the files are staged
    inside it and moved into place one by one, each checked by ``out_dir`` (a user's file
    is never replaced), and the manifest is written last. Every export of tiltcas (the FL
    law, the cbf-qp allocation) writes through here.

    Raises
    ------
    ExportError
        If the folder cannot be written.
    """
    target = out_dir.path.resolve()
    fresh = not target.exists()
    try:
        stage_parent = target.parent if fresh else target
        stage_parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=stage_parent))
    except OSError as exc:
        raise ExportError(
            f"cannot write to {stage_parent}: {exc.strerror}; choose a writable --out"
        ) from None
    try:
        tmp.chmod(0o755)  # mkdtemp makes it private; an export is meant to be shared
        write(tmp)
        if fresh:
            staged = OutputDir(tmp, {}, False, "--out")
            for name in names:
                staged.adopt(name)
            staged.finish()
            os.rename(tmp, target)
        else:
            for name in names:
                out_dir.check_name(name)
                os.replace(tmp / name, target / name)
                out_dir.adopt(name)
            out_dir.finish(remove_stale=True)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise ExportError(f"cannot write the export to {target}: {exc.strerror or exc}") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if not fresh:
        shutil.rmtree(tmp, ignore_errors=True)  # the (now empty) staging folder, ours


def export_controller(
    out: Path | str,
    vehicle: Vehicle = Vehicle(),
    gait: Sequence[float] | None = None,
    n_tests: int = 200,
    seed: int = 0,
    force: bool = False,
    measurement: str = "euler",
    target: str = "host",
    precision: str | None = None,
    build: bool | None = None,
) -> ExportResult:
    """Write a self-contained C99 folder of the gait FL controller.

    The folder holds the generated ``tiltcas_fl_control.c/.h``, a plain-array wrapper
    ``tiltcas_controller.c/.h``, ``README.md`` (signature, units, layouts), a
    ``Makefile`` (``make``, ``make test``, ``make bench``), ``main.c``,
    ``test_controller.c`` with ``reference_data.h`` (outputs of the SX Function
    ``fl_control`` at export time) and ``bench_controller.c``. A Cortex-M ``target``
    adds ``startup.c``, ``mps2.ld`` and ``probe.c`` and the make targets ``cross``,
    ``qemu-test``, ``qemu-probe`` and ``memory`` (:mod:`tiltcas.codegen.targets`). A new
    folder is written into a temporary sibling and renamed into place: it is complete or
    absent.

    Parameters
    ----------
    out : path
        Folder to write. If it exists it must be empty or a previous export (its
        files are then updated in place, never the folder renamed or removed: ``out``
        may be the working directory).
    vehicle : Vehicle
        Physical parameters, baked in.
    gait : sequence of 4 float, optional
        Bake alpha in (the function has no alpha input); default alpha is an input.
    n_tests : int
        Number of reference vectors (>= 100 recommended).
    seed : int
        Seed of the reference inputs.
    force : bool
        Also write into a non-empty folder that is not a previous export. Even then no
        file tiltcas did not write is replaced or deleted (:mod:`tiltcas.outputs`).
    measurement : {"euler", "rotation"}
        What the C function reads (:func:`tiltcas.codegen.controller_function`): the
        controller-model state ``x[16]`` (default) or the plant state ``xp[22]`` with
        W_R, the formulation the simulator flies.
    target : {"host", "cortex-m7", "cortex-m4f"}
        Where the export is to run (:data:`tiltcas.codegen.targets.TARGETS`).
    precision : {"double", "single"}, optional
        ``casadi_real`` of the generated C and the type of every array of the wrapper
        (default: the target's, double for host and cortex-m7, single for cortex-m4f).
    build : bool, optional
        Cortex-M targets: cross-build the staged folder, run its test and probe under
        QEMU and record sizes, stack and instruction counts in ``tiltcas_export.json``
        and the README. None (default): when the tools are installed; True: required
        (a missing tool is an error before any work); False: never.

    Returns
    -------
    ExportResult

    Raises
    ------
    ParameterError
        For an unknown target or precision.
    CompilerNotFoundError
        If ``build`` is True and a cross tool is missing (before any work).
    ExportError
        If the folder cannot be written or would overwrite other files.
    """
    if int(n_tests) != n_tests or n_tests < 1:
        raise ParameterError("n_tests", n_tests, "an integer >= 1")
    if isinstance(seed, bool) or int(seed) != seed or not 0 <= seed < 2**63:
        raise ParameterError("seed", seed, "an integer in [0, 2**63)")
    g = None if gait is None else as_gait(gait)
    if measurement not in MEASUREMENTS:
        raise ParameterError("measurement", measurement, f"one of {MEASUREMENTS}")
    tgt = tg.get_target(target)
    prec = tg.check_precision(precision, tgt)
    if build:
        tg.require_tools(tgt)
    do_build = tgt.cross and (build if build is not None else not tg.missing_tools())
    try:
        out_dir = prepare_dir(out, force=force, option="--out")
        casadi_path(out_dir.path.resolve(), "--out")  # else CasADi writes into the working directory
    except OutputError as exc:
        raise ExportError(str(exc)) from None
    resolved = out_dir.path.resolve()
    extra = CROSS_FILES if tgt.cross else ()
    names = sorted([f"{CONTROLLER_NAME}.c", f"{CONTROLLER_NAME}.h", *EXPORT_FILES, *extra, EXPORT_MANIFEST])
    try:
        for name in names:  # before any work: nothing of the user's would be replaced
            out_dir.check_name(name)
    except OutputError as exc:
        raise ExportError(str(exc)) from None
    fn = controller_function(vehicle, g, measurement)
    digest = hashlib.sha256(fn.serialize().encode()).hexdigest()
    vectors = _reference_vectors(fn, vehicle, g, int(n_tests), seed, measurement, prec)
    options = {"with_header": True} | ({"casadi_real": "float"} if prec == "single" else {})

    def write(tmp: Path) -> None:
        cg = ca.CodeGenerator(f"{CONTROLLER_NAME}.c", options)
        cg.add(fn)
        generate_sources(cg, tmp)
        tg.prepare_source(tmp / f"{CONTROLLER_NAME}.c", prec)
        _write_export(tmp, fn, vehicle, g, vectors, digest, seed, tgt, prec, do_build)

    write_staged(out_dir, names, write)
    names_out = tuple(sorted([*names, MANIFEST_NAME]))
    return ExportResult(resolved, names_out, g, int(n_tests), digest, tgt.name, prec)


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
        raise CompilerNotFoundError(f"'make' not found; {INSTALL_HINT}")
    find_compiler()  # the Makefile uses $CC (default cc): say what is missing before make does
    command = [make, "-s", "--no-print-directory", "-C", str(directory), target]
    try:
        run = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise CompileError(command, -1, f"timed out after {timeout:g} s") from None
    if run.returncode != 0:
        raise CompileError(
            command,
            run.returncode,
            (run.stderr + "\n" + run.stdout).strip(),
            f"the exported folder needs a C99 compiler ($CC, default cc) and make; "
            f"if one is missing, {INSTALL_HINT}",
        )
    return run.stdout


_REF_UNITS = ("rad", "rad", "rad", "m")


def _io_table(fn: ca.Function) -> tuple[list[tuple[str, int, str]], list[tuple[str, int, str]]]:
    """(name, size, layout with units) of each controller input and output."""
    from tiltcas.model.dynamics import CONTROLLER_STATES, PLANT_STATES

    deriv, prime = ("", "/s", "/s^2", "/s^3"), "'"
    describe = {
        "x": "controller-model state: " + ", ".join(f"{n} [{u}]" for n, u in CONTROLLER_STATES),
        "ref": "reference and its derivatives [y_r, y_r', y_r'', y_r'''], each (phi, theta, "
        "psi, Z): "
        + "; ".join(
            ", ".join(
                f"{o}{prime * k} [{u}{deriv[k]}]"
                for o, u in zip(("phi_r", "theta_r", "psi_r", "Z_r"), _REF_UNITS, strict=True)
            )
            for k in range(4)
        ),
        "xp": "plant state of Eqs. (1)-(7): "
        + ", ".join(f"{n} [{u}]" for n, u in PLANT_STATES)
        + " (W_R column-major; the law reads sin/cos of the Euler angles off W_R, "
        "psi = atan2(R21, R11))",
        "alpha": "tilt angles alpha1..alpha4 [rad] (the gait, Eqs. (3), (5))",
        "gains": "kp1 (phi, theta, psi) [1/s], kp2 (3) [1/s^2], kp3 (3) [1/s^3], "
        "kpz1 [1/s], kpz2 [1/s^2], kpz3 [1/s^3] (Eqs. (14), (15))",
        "u": "U = d varpi / dt, propellers 1..4 [rad/s^2] (Eq. (13))",
        "det_delta": "determinant of the decoupling matrix Delta of Eq. (12) (rows in "
        "rad/s^3 or m/s^3 per rad/s^2); 0 means singular",
        "cond_delta": "1-norm condition number norm1(Delta) norm1(inv(Delta)) [-]; inf or huge "
        "means the command is not to be trusted",
    }
    ins = [(fn.name_in(i), fn.nnz_in(i), describe[fn.name_in(i)]) for i in range(fn.n_in())]
    outs = [(fn.name_out(i), fn.nnz_out(i), describe[fn.name_out(i)]) for i in range(fn.n_out())]
    return ins, outs


def _c_params(fn: ca.Function, real: str = "double") -> str:
    ins, outs = _io_table(fn)
    params = [f"const {real} {n}[{k}]" for n, k, _ in ins]
    params += [f"{real} {n}[{k}]" if k > 1 else f"{real} *{n}" for n, k, _ in outs]
    return ", ".join(params)


def _c_array(values: np.ndarray, single: bool = False) -> str:
    """Rows of C initializers: 17 significant digits, or the exact float32 value with ``f``."""
    rows = np.atleast_2d(values)
    if single:
        return ",\n".join(
            "  {" + ", ".join(repr(float(np.float32(v))) + "f" for v in row) + "}" for row in rows
        )
    return ",\n".join("  {" + ", ".join(repr(float(v)) for v in row) + "}" for row in rows)


def _tolerance_text(precision: str) -> tuple[str, str]:
    """(tolerance, error measure) of the reference test, for the README and the test's comment."""
    if precision == "double":
        return (
            f"{EXPORT_TOLERANCE:g}",
            "|a - b| / max(1, |b|) for `u` and `cond_delta`, and |a - b| / |b| for `det_delta`.",
        )
    t = SINGLE_TOLERANCE
    return (
        f"{t['u']:g} cond(Delta) 2^-24 for u, {t['det']:g} cond(Delta) 2^-24 for det and cond",
        "|u_f - u|_inf / max(1, |u|_inf) (normwise) for `u`, |a - b| / |b| for `det_delta` and "
        "|a - b| / max(1, |b|) for `cond_delta`; the tolerance of each vector is c cond_1(Delta) "
        "2^-24 with c = "
        f"{t['u']:g} for `u` and {t['det']:g} for the others (docs/codegen.md, Single precision).",
    )


def _write_export(
    directory: Path,
    fn: ca.Function,
    vehicle: Vehicle,
    gait,
    vectors: dict,
    digest: str,
    seed: int,
    target: tg.Target = tg.TARGETS["host"],
    precision: str = "double",
    build: bool = False,
) -> list[str]:
    """Write everything but the CasADi sources into ``directory``; return the file names."""
    from tiltcas.version import __version__ as tiltcas_version

    real = tg.C_TYPE[precision]
    single = precision == "single"
    ins, outs = _io_table(fn)
    has_alpha = "alpha" in fn.name_in()
    rotation = "xp" in fn.name_in()
    params = _c_params(fn, real)
    sizes = {
        "sz_arg": max(1, fn.sz_arg()),
        "sz_res": max(1, fn.sz_res()),
        "sz_iw": max(1, fn.sz_iw()),
        "sz_w": max(1, fn.sz_w()),
    }
    assign = [f"  arg[{i}] = {n};" for i, (n, _, _) in enumerate(ins)]
    assign += [f"  res[{i}] = {n};" for i, (n, _, _) in enumerate(outs)]
    ref_args = ["REF_X[i]", "REF_REF[i]"] + (["REF_ALPHA[i]"] if has_alpha else []) + ["REF_GAINS[i]"]
    call = ", ".join([*ref_args, "u", "&det_delta", "&cond_delta"])
    gait_c = "none" if gait is None else " ".join(f"{a:g}" for a in gait)
    real_bytes = 4 if single else 8
    files: dict[str, str] = {}
    files["tiltcas_controller.h"] = WRAPPER_H.format(
        version=tiltcas_version,
        fixed=int(not has_alpha),
        rotation=int(rotation),
        gait=gait_c,
        params=params,
        single=int(single),
        stack=real_bytes * (sizes["sz_w"] + sizes["sz_arg"] + sizes["sz_res"]) + 8 * sizes["sz_iw"],
        **sizes,
    )
    files["tiltcas_controller.c"] = WRAPPER_C.format(params=params, assign="\n".join(assign))
    example_alpha = f"  const {real} alpha[4] = {{-0.1, 0.1, -0.2, 0.1}}; /* Gait 1 */\n" if has_alpha else ""
    if rotation:  # W_R = R(0.05, -0.02, 0.1), column-major
        R = np.asarray(build_model(vehicle).W_R(0.05, -0.02, 0.1))
        suffix = "f" if single else ""
        w_r = ", ".join(repr(float(np.float32(v) if single else v)) + suffix for v in R.T.ravel())
        state = (
            "  /* xp = [X Y Z, vX vY vZ, W_R column-major (9), p q r, varpi1..4] (m, m/s, -, "
            "rad/s); W_R = R(0.05, -0.02, 0.1) */\n"
            f"  const {real} xp[22] = {{0, 0, 1, 0, 0, 0, {w_r}, 0, 0, 0, -300, 300, -300, 300}};\n"
        )
    else:
        lit = "f" if single else ""
        state = (
            "  /* x = [phi theta psi, X Y Z, vX vY vZ, p q r, varpi1..4] (rad, m, m/s, rad/s) */\n"
            f"  const {real} x[16] = {{0.05{lit}, -0.02{lit}, 0.1{lit}, 0, 0, 1, 0, 0, 0, 0, 0, 0, "
            "-300, 300, -300, 300};\n"
        )
    files["main.c"] = MAIN_C.format(
        state=state,
        alpha=example_alpha.replace("-0.1, 0.1, -0.2, 0.1", "-0.1f, 0.1f, -0.2f, 0.1f")
        if single
        else example_alpha,
        real=real,
        gains="1, 1, 1, 1, 1, 1, 1, 1, 1, 10, 5, 10",
        call=", ".join(
            ["xp" if rotation else "x", "ref"]
            + (["alpha"] if has_alpha else [])
            + ["gains", "u", "&det_delta", "&cond_delta"]
        ),
    )
    tol_text, err_text = _tolerance_text(precision)
    refnote = (
        " at the inputs rounded to float32 (the arrays below), so that the test measures the "
        "float arithmetic alone"
        if single
        else ""
    )
    files["test_controller.c"] = TEST_C.format(
        call=call, real=real, tol_text=tol_text, refnote=refnote, errnote=err_text.replace("`", "")
    )
    files["bench_controller.c"] = BENCH_C.format(call=call, real=real)
    n = len(vectors["det_delta"])
    unit = tg.UNIT_ROUNDOFF["single"]
    tol = (0.0, 0.0, 0.0) if not single else tuple(SINGLE_TOLERANCE[k] * unit for k in ("u", "det", "cond"))
    data = [
        "/* Reference vectors: inputs and outputs of the CasADi SX Function fl_control at",
        f" * export time (seed {seed}), {precision} precision inputs. Generated by tiltcas; do not edit. */",
        f"#define TILTCAS_N_TESTS {n}",
        f"#define TILTCAS_TOLERANCE {0.0 if single else EXPORT_TOLERANCE!r}",
        f"#define TILTCAS_TOL_U {tol[0]!r}  /* x cond_1(Delta) of the vector */",
        f"#define TILTCAS_TOL_DET {tol[1]!r}",
        f"#define TILTCAS_TOL_COND {tol[2]!r}",
        f"#define TILTCAS_NORMWISE {int(single)}  /* 1: the error of u is normwise */",
    ]
    arrays = [
        ("REF_X", "x", 22 if rotation else 16),
        ("REF_REF", "ref", 16),
        ("REF_ALPHA", "alpha", 4),
        ("REF_GAINS", "gains", 12),
    ]
    for cname, key, width in arrays:
        if key == "alpha" and not has_alpha:
            continue
        data.append(
            f"static const {real} {cname}[TILTCAS_N_TESTS][{width}] = "
            f"{{\n{_c_array(vectors[key], single)}\n}};"
        )
    data.append(f"static const double REF_U[TILTCAS_N_TESTS][4] = {{\n{_c_array(vectors['u'])}\n}};")
    for cname, key in (("REF_DET", "det_delta"), ("REF_COND", "cond_delta")):
        body = ",\n".join("  " + repr(float(v)) for v in vectors[key])
        data.append(f"static const double {cname}[TILTCAS_N_TESTS] = {{\n{body}\n}};")
    files["reference_data.h"] = "\n".join(data) + "\n"
    files["Makefile"] = MAKEFILE
    if target.cross:
        files.update(cross_files(precision))
        files["probe.c"] = PROBE_C.format(
            paint_kib=16,
            includes='#include "tiltcas_controller.h"',
            reference=FL_BUILD.reference,
            setup=FL_BUILD.probe_setup.format(real=real),
            call=FL_BUILD.probe_call.format(call=call),
            n_tests=FL_BUILD.n_tests,
        )
        files["Makefile"] = MAKEFILE + tg.cross_makefile(target, precision, FL_BUILD)

    def rows(items):
        return "\n".join(f"| `{nm}` | {k} | {d} |" for nm, k, d in items)

    gait_text = (
        "alpha is an input (`alpha[4]`, rad)."
        if gait is None
        else f"alpha = ({', '.join(f'{a:g}' for a in gait)}) rad is baked in as constants "
        "(F(alpha), tau(alpha) of Eqs. (3), (5) folded); there is no alpha input."
    )
    for fname, text in files.items():
        if fname != "README.md":
            (directory / fname).write_text(text, encoding="utf-8")
    record = None
    if build:  # the staged folder is complete but for README and manifest: build it here
        try:
            record = tg.measure(directory, target, FL_BUILD)
        finally:
            shutil.rmtree(directory / "arm", ignore_errors=True)
    readme = dict(
        version=tiltcas_version,
        casadi=ca.__version__,
        digest=digest,
        gait_text=gait_text,
        m=vehicle.m,
        L=vehicle.L,
        g=vehicle.g,
        inertia=", ".join(f"{v:g}" for v in vehicle.inertia),
        Kf=vehicle.Kf,
        Km=vehicle.Km,
        n_tests=n,
        tol_text=tol_text,
        err_text=err_text,
        params=params,
        real=real,
        precision=precision,
        sz_w=sizes["sz_w"],
        name=CONTROLLER_NAME,
        inputs=rows(ins),
        outputs=rows(outs),
        seed=seed,
        manifest=EXPORT_MANIFEST,
        manifest_more=", and the sizes, stack and cost measured on the target" if target.cross else "",
        files_more=(
            "| `startup.c`, `mps2.ld`, `probe.c` | bare-metal startup, linker script, probe "
            "(instructions per call, stack) |"
            if target.cross
            else ""
        ),
        target_text=cross_readme(target, precision, record) if target.cross else "",
    )
    files["README.md"] = README.format(**readme)
    (directory / "README.md").write_text(files["README.md"], encoding="utf-8")
    manifest = {
        "tiltcas": tiltcas_version,
        "casadi": ca.__version__,
        "digest": digest,
        "gait": None if gait is None else list(gait),
        "measurement": "rotation" if rotation else "euler",
        "target": target.name,
        "precision": precision,
        "vehicle": vehicle.__dict__ | {},
        "n_tests": n,
        "seed": seed,
        "tolerance": EXPORT_TOLERANCE if not single else None,
        "single_tolerance": None if not single else dict(SINGLE_TOLERANCE, unit_roundoff=unit),
        "target_build": record,
        "files": sorted([*files, f"{CONTROLLER_NAME}.c", f"{CONTROLLER_NAME}.h", EXPORT_MANIFEST]),
    }
    (directory / EXPORT_MANIFEST).write_text(json.dumps(manifest, indent=2, default=list) + "\n")
    return [*files, EXPORT_MANIFEST]


def cross_readme(target: tg.Target, precision: str, record: dict | None) -> str:
    """The README section of a Cortex-M export, with what was measured (if built)."""
    flags = " ".join([*target.arch, "-O2", *target.warnings(precision)])
    return CROSS_README.format(
        target=target.name,
        precision=precision,
        board=target.board,
        machine=target.machine,
        fpu=target.fpu,
        apt=tg.APT_LINE,
        flags=f"`{flags}`",
        measured=tg.report_markdown(record),
    )
