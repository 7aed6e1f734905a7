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
    "export_law",
    "law_build",
    "random_law_inputs",
    "DEFAULT_LAW_RATE",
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


#: Control rate of the example of a sampled law's export (``--control-rate``), Hz.
DEFAULT_LAW_RATE = 250.0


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
    measurement: str | None = None,
    target: str = "host",
    precision: str | None = None,
    build: bool | None = None,
    law=None,
    law_functions: tuple[ca.Function, ca.Function] | None = None,
    control_rate: float = DEFAULT_LAW_RATE,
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
    measurement : {"euler", "rotation"}, optional
        What the C function reads (:func:`tiltcas.codegen.controller_function`): the
        controller-model state ``x[16]`` (the paper law's default) or the plant state
        ``xp[22]`` with W_R, the formulation the simulator flies (the only one, and the
        default, of the other laws).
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
    law : tiltcas.model.laws.ControlLaw, optional
        The gait law; None or the paper's: the FL law of Eqs. (13)-(15), exported as
        before. ``integral`` or ``indi``: the sampled law with its state as caller-owned
        arrays (:func:`export_law`; docs/codegen.md, "Other laws"), which needs
        ``law_functions``.
    law_functions : (casadi.Function, casadi.Function), optional
        ``law_command`` and ``law_update`` of
        :meth:`tiltcas.flight.closed_loop.ExtendedLoop.law_step_functions` for ``law``
        (built a layer above: :func:`tiltcas.flight.law_export.export_law_controller`
        passes them).
    control_rate : float
        Other laws: the control rate of the example and of the cut-off check, Hz.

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
    if law is not None and getattr(law, "name", None) != "paper":
        return export_law(
            out,
            law,
            law_functions,
            vehicle,
            gait=gait,
            n_tests=n_tests,
            seed=seed,
            force=force,
            measurement=measurement,
            target=target,
            precision=precision,
            build=build,
            control_rate=control_rate,
        )
    if law_functions is not None:
        raise ParameterError("law_functions", "given", "none for the paper's law (it has no state)")
    measurement = "euler" if measurement is None else measurement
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


def _descriptions() -> dict[str, str]:
    """Layout with units of each input and output name of the exported Functions."""
    from tiltcas.model.dynamics import CONTROLLER_STATES, PLANT_STATES

    deriv, prime = ("", "/s", "/s^2", "/s^3"), "'"
    return {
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


def _io_table(fn: ca.Function) -> tuple[list[tuple[str, int, str]], list[tuple[str, int, str]]]:
    """(name, size, layout with units) of each controller input and output."""
    describe = _descriptions()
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


# ------------------------------------------------------------------ laws with state
#: Files of a sampled law's export besides the CasADi sources and the manifest.
LAW_EXPORT_FILES = EXPORT_FILES


def random_law_inputs(
    n: int,
    seed: int,
    law: str,
    n_states: int,
    vehicle: Vehicle = Vehicle(),
    gait: Sequence[float] | None = None,
) -> dict[str, np.ndarray]:
    """Random inputs of a sampled law's export, the law's states included.

    The state, reference, gait and gains of :func:`random_controller_inputs` (same seed),
    carried to the plant layout ``xp`` (W_R = R(phi, theta, psi) column-major), and, from
    a second stream: the law's states (integrators within 1; INDI filters: filtered Euler
    rates within 1 rad/s and their rates within 5, filtered Z'' within 3 m/s^2 and its rate
    within 20, filtered U within 500 rad/s^2 and its rate within 5000), the specific force
    (0, 0, g) + 3 m/s^2 per axis, the law's numbers (ki in [0, 4]; a cut-off of 1-20 Hz in
    rad/s and a damping of 0.5-1), U held within 800 rad/s^2, U applied equal to it on
    every other vector and one rotor off by up to 300 rad/s^2 on the others (the clamping
    of the integral law), and a period of 1-10 ms.

    Returns
    -------
    dict
        ``x`` (n, 16) the controller-model state, ``xp`` (n, 22), ``ref``, ``alpha``,
        ``gains``, ``s`` (n, n_states), ``f_b`` (n, 3), ``p`` (n, 4 or 2), ``u_held``,
        ``u_applied`` (n, 4), ``dt`` (n,).
    """
    data = random_controller_inputs(n, seed, gait)
    x = data["x"]
    model = build_model(vehicle)
    R = np.stack([np.asarray(model.W_R(*row[0:3])) for row in x])
    data["xp"] = np.concatenate([x[:, 3:9], R.transpose(0, 2, 1).reshape(-1, 9), x[:, 9:16]], axis=1)
    rng = np.random.default_rng([seed, 24])
    if law == "integral":
        data["s"] = rng.uniform(-1.0, 1.0, (n, n_states))
        data["p"] = rng.uniform(0.0, 4.0, (n, 4))
    else:
        scale = np.array([1.0] * 3 + [5.0] * 3 + [3.0, 20.0] + [500.0] * 4 + [5000.0] * 4)
        data["s"] = rng.uniform(-1.0, 1.0, (n, n_states)) * scale
        data["p"] = np.column_stack([2 * np.pi * rng.uniform(1.0, 20.0, n), rng.uniform(0.5, 1.0, n)])
    data["f_b"] = rng.uniform(-3.0, 3.0, (n, 3)) + np.array([0.0, 0.0, vehicle.g])
    data["u_held"] = rng.uniform(-800.0, 800.0, (n, 4))
    applied = data["u_held"].copy()
    rows = np.arange(1, n, 2)
    applied[rows, rng.integers(0, 4, rows.size)] += rng.uniform(-300.0, 300.0, rows.size)
    data["u_applied"] = applied
    data["dt"] = rng.uniform(1e-3, 1e-2, n)
    return data


def _law_reference_vectors(
    command: ca.Function,
    update: ca.Function,
    law: str,
    vehicle: Vehicle,
    gait,
    n: int,
    seed: int,
    precision: str = "double",
    fns: tuple[ca.Function, ca.Function, ca.Function] | None = None,
) -> dict:
    """Inputs and outputs of the SX Functions ``law_command`` / ``law_update`` on random inputs.

    The measurement is composed here from its definition (controller-model state and
    sin/cos of the Euler angles off W_R, Z'' = (W_R f_b)_3 - g), evaluated by CasADi's
    virtual machine; the initial state by its closed form in NumPy (exact Euler-rate
    kinematics of the gyro's rates, Z'' of the accelerometer).

    In single precision the inputs are rounded to float32 first (a baked-in gait is no
    input) and the outputs are the double-precision law at the rounded inputs, as for the
    FL law; ``fns`` (the exported Functions) then also give the magnitude of each state
    component's computation, (|J| |z|)_k with J the Jacobian of ``s_next`` (of ``s0``) with
    respect to all inputs z: the scale of the test's rounding tolerance.
    """
    from tiltcas.model.dynamics import N_PLANT, trig_from_rotation

    n_states = command.nnz_in(command.index_in("s"))
    data = random_law_inputs(4 * n, seed, law, n_states, vehicle, gait)
    if precision == "single":
        rounded = ("xp", "f_b", "s", "ref", "gains", "p", "u_held", "u_applied", "dt")
        rounded += ("alpha",) if gait is None else ()
        data = {k: (v.astype(np.float32).astype(float) if k in rounded else v) for k, v in data.items()}
    model = build_model(vehicle)
    xp, f_b, alpha = ca.SX.sym("xp", N_PLANT), ca.SX.sym("f_b", 3), ca.SX.sym("alpha", 4)
    R = ca.reshape(xp[6:15], 3, 3)
    acc = ca.mtimes(R[2, :], f_b) - vehicle.g
    meas = ca.Function("meas", [xp, f_b], [model.measure(xp), trig_from_rotation(R), acc])
    alloc = ca.Function("alloc", [alpha], [model.F(alpha), model.tau(alpha)])
    N = 4 * n
    xc, trig, a = meas.map(N)(data["xp"].T, data["f_b"].T)
    F, tau = alloc.map(N)(data["alpha"].T)
    args = [xc, trig, a, data["s"].T, data["ref"].T, F, tau, data["gains"].T, data["p"].T]
    u, det, cond = command.map(N)(*args)
    s_next = update.map(N)(*args, data["u_held"].T, data["u_applied"].T, data["dt"][None, :])
    det, cond = np.asarray(det).ravel(), np.asarray(cond).ravel()
    keep = np.flatnonzero(np.isfinite(cond) & (cond < 1e6))[:n]
    if keep.size < n:
        raise CodegenError(f"only {keep.size} of {N} random states are well conditioned")
    out = {k: v[keep] for k, v in data.items()}
    out.update(u=np.asarray(u).T[keep], det_delta=det[keep], cond_delta=cond[keep])
    out["s_next"] = np.asarray(s_next).T[keep]
    out["s0"] = law_initial_state_numpy(law, out["xp"], out["f_b"], vehicle.g, n_states)
    if precision == "single":
        out["s_mag"], out["s0_mag"] = _state_magnitudes(fns, out, law, gait)
    return out


def _state_magnitudes(fns, data: dict, law: str, gait) -> tuple[np.ndarray, np.ndarray]:
    """(|J| |z|) of ``s_next`` and of ``s0``: each component's magnitude of computation.

    The scale of the single-precision test: for a linear map with exact coefficients,
    |fl(A z) - A z| <= gamma_n (|A| |z|) with gamma_n ~ n u; here the coefficients are
    computed too and the maps are only linear to first order, so the factor c of the test
    (c u (|J| |z|)_k) is measured, not derived.
    """
    _, upd, init = fns
    out = []
    for fn in (upd, init):
        ins = fn.sx_in()
        z = ca.vertcat(*[ca.vec(v) for v in ins])
        J = ca.jacobian(fn.call(ins)[0], z)
        mag = ca.Function("mag", ins, [ca.mtimes(ca.fabs(J), ca.fabs(z))])
        keys = {"xp": "xp", "f_b": "f_b", "s": "s", "ref": "ref", "alpha": "alpha", "gains": "gains"}
        keys |= {"ki": "p", "indi_filter": "p", "u_held": "u_held", "u_applied": "u_applied", "dt": "dt"}
        args = []
        for name in fn.name_in():
            v = data[keys[name]]
            args.append(v[None, :] if v.ndim == 1 else v.T)
        out.append(np.asarray(mag.map(len(data["dt"]))(*args)).T)
    return out[0], out[1]


def law_initial_state_numpy(law: str, xp: np.ndarray, f_b: np.ndarray, g: float, n_states: int) -> np.ndarray:
    """The law's state at the first sample, by its closed form (the reference of ``tiltcas_law_init``).

    Integral: 0. INDI: H y' = y' (the Euler rates of the body rates, exact kinematics, with
    NumPy's sin, cos and tan of the angles atan2 reads off W_R), H Z'' = Z'' =
    (W_R f_b)_3 - g, every derivative and U_f zero.
    """
    s0 = np.zeros((len(xp), n_states))
    if law == "indi":
        R31, R32, R33 = xp[:, 8], xp[:, 11], xp[:, 14]  # the third row of W_R (column-major)
        phi, theta = np.arctan2(R32, R33), np.arctan2(-R31, np.hypot(R32, R33))
        p, q, r = xp[:, 15], xp[:, 16], xp[:, 17]
        a = q * np.sin(phi) + r * np.cos(phi)
        s0[:, 0] = p + a * np.tan(theta)
        s0[:, 1] = q * np.cos(phi) - r * np.sin(phi)
        s0[:, 2] = a / np.cos(theta)
        s0[:, 6] = R31 * f_b[:, 0] + R32 * f_b[:, 1] + R33 * f_b[:, 2] - g
    return s0


#: Tolerances of a law's single-precision test, as factors c of 2^-24: U, det_delta and
#: cond_delta as the FL law's (x cond_1(Delta), :data:`SINGLE_TOLERANCE`), and every state
#: component of s_next and s0 against c 2^-24 (|J| |z|)_k, the magnitude of its computation
#: (:func:`_state_magnitudes`). Measured: see docs/codegen.md ("Other laws").
LAW_SINGLE_TOLERANCE = {"u": 256.0, "det": 2.0, "cond": 2.0, "state": 16.0}


def _c_number(v: float, single: bool) -> str:
    """A C literal: 17 significant digits, or the float32 value with ``f``."""
    return repr(float(np.float32(v))) + "f" if single else repr(float(v))


def _law_tolerance_text(precision: str) -> str:
    if precision == "double":
        return (
            f"{EXPORT_TOLERANCE:g}: |a - b| / max(1, |b|) for `u`, `cond_delta` and every state, "
            "|a - b| / |b| for `det_delta`"
        )
    t = LAW_SINGLE_TOLERANCE
    return (
        f"in single precision, {t['u']:g} cond(Delta) 2^-24 for `u` (normwise, "
        f"|u_f - u|_inf / max(1, |u|_inf)), {t['det']:g} cond(Delta) 2^-24 for `det_delta` and "
        f"`cond_delta`, and |a - b| <= {t['state']:g} 2^-24 (|J| |z|)_k for every state component, "
        "(|J| |z|)_k the magnitude of its computation (J the Jacobian of the state with respect "
        "to all inputs z; the arrays REF_S_MAG, REF_S0_MAG); the reference is the double-precision "
        "law at the inputs rounded to float32"
    )


def law_build(symbol: str, command_call: str, update_call: str) -> tg.LawBuild:
    """The cross build of a sampled law's export (:class:`tiltcas.codegen.targets.LawBuild`).

    The probe's call of vector ``i`` is one control period: the command and the update.
    """
    return tg.LawBuild(
        sources=(symbol, "tiltcas_controller"),
        headers=(f"{symbol}.h", "tiltcas_controller.h"),
        entries=("tiltcas_law_command", "tiltcas_law_update", "tiltcas_law_init"),
        test="test_controller",
        reference="reference_data.h",
        n_tests="TILTCAS_N_TESTS",
        probe_setup="  {real} u[4], det_delta, cond_delta, s_next[TILTCAS_N_STATES];",
        probe_call=f"tiltcas_law_command({command_call}) | tiltcas_law_update({update_call})",
    )


_LAW_TEXT = {
    "integral": "the paper's feedback linearization with integral action, "
    "U = Delta^-1 (v + ki xi - Ma) with the PD v of Eqs. (14)-(15) and the integrators "
    "xi_{k+1} = xi_k + dt (y_r - y), stopped on every loop while the applied U differs from "
    "the held one (clamping).",
    "indi": "incremental nonlinear dynamic inversion at the outputs' third derivative, "
    "U = U_f + Delta^-1 (v - y'''_f), v the PD of Eqs. (14)-(15) on the measured y''; the "
    "Euler rates of the gyro, the accelerometer's Z'' and the applied U through the same "
    "second-order low-pass H (trapezoidal rule, input held over the period).",
}

_STATE_TEXT = {
    "integral": "**The state `s[4]`** holds the integrals xi of the output errors (phi, theta, "
    "psi [rad s], Z [m s]); `tiltcas_law_init` sets them to 0.",
    "indi": "**The state `s[16]`** holds the filters H(s) = wc^2 / (s^2 + 2 zeta wc s + wc^2): "
    "H y' and its rate for the Euler rates (s[0:3] rad/s, s[3:6] rad/s^2), H Z'' and its rate "
    "(s[6] m/s^2, s[7] m/s^3), H U and its rate (s[8:12] rad/s^2, s[12:16] rad/s^3). "
    "`tiltcas_law_init` starts them at rest on the first measurement (H y' = y', H Z'' = Z'', "
    "rates 0, H U = 0: the motors hold their speed).\n\n**The accelerometer.** `f_b[3]` is its "
    "specific force in the body frame, m/s^2 ((0, 0, g) at rest, level); the law uses the "
    "vertical acceleration Z'' = (W_R f_b)_3 - g, the specific force rotated to the world "
    "frame plus gravity (z up, g baked in).",
}


def _law_describe(name: str, law: str) -> str:
    table = {
        "f_b": "accelerometer specific force, body frame [m/s^2] ((0, 0, g) at rest, level)",
        "s": "the law's state at this sample (see above), caller-owned",
        "ki": "integral gains ki (phi, theta, psi, Z) [1/s^4]",
        "indi_filter": "the filter's natural frequency wc = 2 pi f_c [rad/s] and damping zeta [-]; "
        "f_c below half the control rate",
        "u_held": "U held over the period that ends [rad/s^2]",
        "u_applied": "U the motors applied over it [rad/s^2]",
        "dt": "the control period [s]",
        "s_next": "the law's state at the next sample (may be `s`)",
        "s0": "the law's initial state",
        "u": "U = d varpi / dt, propellers 1..4 [rad/s^2]: the law's command at this sample",
    }
    return table[name] if name in table else _descriptions()[name]


def _law_io(fn: ca.Function, real: str, law: str) -> tuple[str, str, list[tuple[str, int, str]], list]:
    """(C parameters, arg/res assignments, inputs, outputs) of one entry point's wrapper."""
    ins = [(fn.name_in(i), fn.nnz_in(i), _law_describe(fn.name_in(i), law)) for i in range(fn.n_in())]
    outs = [(fn.name_out(i), fn.nnz_out(i), _law_describe(fn.name_out(i), law)) for i in range(fn.n_out())]
    params = [f"{real} {n}" if n == "dt" else f"const {real} {n}[{k}]" for n, k, _ in ins]
    params += [f"{real} {n}[{k}]" if k > 1 or n.startswith("s") else f"{real} *{n}" for n, k, _ in outs]
    assign = []
    for i, (nm, _, _) in enumerate(ins):
        src = "&dt" if nm == "dt" else ("s_in" if nm == "s" and "s_next" in fn.name_out() else nm)
        assign.append(f"  arg[{i}] = {src};")
    assign += [f"  res[{i}] = {nm};" for i, (nm, _, _) in enumerate(outs)]
    return ", ".join(params), "\n".join(assign), ins, outs


def export_law(
    out: Path | str,
    law,
    law_functions: tuple[ca.Function, ca.Function] | None,
    vehicle: Vehicle = Vehicle(),
    gait: Sequence[float] | None = None,
    n_tests: int = 200,
    seed: int = 0,
    force: bool = False,
    measurement: str | None = None,
    target: str = "host",
    precision: str | None = None,
    build: bool | None = None,
    control_rate: float = DEFAULT_LAW_RATE,
    gains=None,
) -> ExportResult:
    """Write a self-contained C99 folder of a sampled law with state (``integral``, ``indi``).

    Three entry points (``tiltcas_law_init``, ``tiltcas_law_command``,
    ``tiltcas_law_update``, :func:`tiltcas.codegen.functions.law_functions`), the law's
    state in arrays the caller owns; the folder's structure is that of
    :func:`export_controller` (README, Makefile, example, reference test against the SX
    Functions with random measurements and law states, bench; Cortex-M targets in double
    precision). Parameters as :func:`export_controller`; ``law_functions`` is required.
    ``gains`` (:class:`~tiltcas.model.params.Gains`, default the law's pole placement,
    :func:`tiltcas.model.laws.default_gains`) and the law's numbers are the example's and
    the header's defaults (``TILTCAS_DEFAULT_GAINS``, ``TILTCAS_DEFAULT_PARAMS``); both stay
    inputs of the C functions.

    Raises
    ------
    ParameterError
        For a missing ``law_functions``, a measurement other than ``rotation``, single
        precision, an unknown target, or an INDI cut-off not below half ``control_rate``.
    """
    from tiltcas.codegen.functions import law_functions as compose
    from tiltcas.codegen.functions import law_symbol
    from tiltcas.model.laws import ControlLaw, default_gains
    from tiltcas.model.params import Gains

    if not isinstance(law, ControlLaw):
        raise ParameterError("law", law, "a tiltcas.model.laws.ControlLaw")
    if gains is None:
        gains = default_gains(law.name)[0]
    if not isinstance(gains, Gains):
        raise ParameterError("gains", type(gains).__name__, "a tiltcas.model.params.Gains")
    symbol = law_symbol(law.name)
    if law_functions is None or len(law_functions) != 2:
        raise ParameterError(
            "law_functions",
            law_functions,
            "(law_command, law_update) of ExtendedLoop.law_step_functions "
            "(tiltcas.flight.law_export.export_law_controller builds them)",
        )
    command, update = law_functions
    if command.nnz_in(command.index_in("s")) != law.n_states:
        raise ParameterError("law_functions", command.name(), f"the Functions of the {law.name} law")
    if int(n_tests) != n_tests or n_tests < 1:
        raise ParameterError("n_tests", n_tests, "an integer >= 1")
    if isinstance(seed, bool) or int(seed) != seed or not 0 <= seed < 2**63:
        raise ParameterError("seed", seed, "an integer in [0, 2**63)")
    if measurement not in (None, "rotation"):
        raise ParameterError(
            "measurement", measurement, f"rotation (the {law.name} law reads the plant state xp[22] with W_R)"
        )
    rate = float(control_rate)
    if not (np.isfinite(rate) and rate > 0):
        raise ParameterError("control_rate", control_rate, "a control rate > 0, Hz")
    law.check_rate(rate)
    g = None if gait is None else as_gait(gait)
    tgt = tg.get_target(target)
    prec = tg.check_precision(precision, tgt)
    if build:
        tg.require_tools(tgt)
    do_build = tgt.cross and (build if build is not None else not tg.missing_tools())
    try:
        out_dir = prepare_dir(out, force=force, option="--out")
        casadi_path(out_dir.path.resolve(), "--out")
    except OutputError as exc:
        raise ExportError(str(exc)) from None
    resolved = out_dir.path.resolve()
    extra = CROSS_FILES if tgt.cross else ()
    names = sorted([f"{symbol}.c", f"{symbol}.h", *LAW_EXPORT_FILES, *extra, EXPORT_MANIFEST])
    try:
        for name in names:
            out_dir.check_name(name)
    except OutputError as exc:
        raise ExportError(str(exc)) from None
    fns = compose(command, update, law.name, vehicle, g)
    digest = hashlib.sha256("".join(f.serialize() for f in fns).encode()).hexdigest()
    vectors = _law_reference_vectors(command, update, law.name, vehicle, g, int(n_tests), seed, prec, fns)
    options = {"with_header": True} | ({"casadi_real": "float"} if prec == "single" else {})

    def write(tmp: Path) -> None:
        cg = ca.CodeGenerator(f"{symbol}.c", options)
        for f in fns:
            cg.add(f)
        generate_sources(cg, tmp)
        tg.prepare_source(tmp / f"{symbol}.c", prec)
        _write_law_export(tmp, fns, law, vehicle, g, vectors, digest, seed, tgt, rate, do_build, gains, prec)

    write_staged(out_dir, names, write)
    names_out = tuple(sorted([*names, MANIFEST_NAME]))
    return ExportResult(resolved, names_out, g, int(n_tests), digest, tgt.name, prec)


def _write_law_export(
    directory: Path,
    fns: tuple[ca.Function, ca.Function, ca.Function],
    law,
    vehicle: Vehicle,
    gait,
    vectors: dict,
    digest: str,
    seed: int,
    target: tg.Target,
    rate: float,
    build: bool,
    gains,
    precision: str = "double",
) -> list[str]:
    """Write everything but the CasADi sources of a sampled law's export into ``directory``."""
    from tiltcas.codegen.functions import LAW_PARAM_NAMES, law_symbol
    from tiltcas.codegen.templates import (
        LAW_BENCH_C,
        LAW_MAIN_C,
        LAW_MAKEFILE,
        LAW_README,
        LAW_TEST_C,
        LAW_WRAPPER_C,
        LAW_WRAPPER_H,
    )
    from tiltcas.version import __version__ as tiltcas_version

    real = tg.C_TYPE[precision]
    single = precision == "single"
    lit = "f" if single else ""
    cmd, upd, init = fns
    symbol, p_name = law_symbol(law.name), LAW_PARAM_NAMES[law.name]
    has_fb = "f_b" in cmd.name_in()
    has_alpha = "alpha" in cmd.name_in()
    n_states, n_params = law.n_states, law.n_params
    sizes = {k: max(1, *(getattr(f, k)() for f in fns)) for k in ("sz_arg", "sz_res", "sz_iw", "sz_w")}
    init_p, init_a, init_in, init_out = _law_io(init, real, law.name)
    cmd_p, cmd_a, cmd_in, cmd_out = _law_io(cmd, real, law.name)
    upd_p, upd_a, upd_in, upd_out = _law_io(upd, real, law.name)

    def calls(names: dict[str, str]) -> tuple[str, str, str]:
        """The three call argument lists with the given expression per argument name."""

        def one(fn: ca.Function, outs: list[str]) -> str:
            return ", ".join([names.get(n, n) for n in fn.name_in()] + outs)

        return (
            one(init, [names.get("s0", "s0")]),
            one(cmd, [names.get("u", "u"), "&det_delta", "&cond_delta"]),
            one(upd, [names.get("s_next", "s_next")]),
        )

    ref_names = {
        "xp": "REF_XP[i]",
        "f_b": "REF_FB[i]",
        "s": "REF_S[i]",
        "ref": "REF_REF[i]",
        "alpha": "REF_ALPHA[i]",
        "gains": "REF_GAINS[i]",
        p_name: "REF_P[i]",
        "u_held": "REF_UH[i]",
        "u_applied": "REF_UA[i]",
        "dt": "REF_DT[i]",
    }
    t_init, t_cmd, t_upd = calls(ref_names)
    inplace = calls({**ref_names, "s": "s", "s_next": "s"})[2]
    p_default = ", ".join(_c_number(v, single) for v in law.params())
    g_default = ", ".join(_c_number(v, single) for v in gains.as_vector())
    files: dict[str, str] = {}
    gait_c = "none" if gait is None else " ".join(f"{a:g}" for a in gait)
    p_text = (
        "integral gains (phi, theta, psi, Z) [1/s^4]" if law.name == "integral" else "wc [rad/s], zeta [-]"
    )
    files["tiltcas_controller.h"] = LAW_WRAPPER_H.format(
        law=law.name,
        LAW=law.name.upper(),
        version=tiltcas_version,
        n_states=n_states,
        n_params=n_params,
        p_name=p_name,
        p_text=p_text,
        fixed=int(not has_alpha),
        gait=gait_c,
        has_fb=int(has_fb),
        single=int(single),
        p_default=p_default,
        g_default=g_default,
        init_params=init_p,
        command_params=cmd_p,
        update_params=upd_p,
        **sizes,
    )
    files["tiltcas_controller.c"] = LAW_WRAPPER_C.format(
        law=law.name,
        symbol=symbol,
        init_params=init_p,
        init_assign=init_a,
        command_params=cmd_p,
        command_assign=cmd_a,
        update_params=upd_p,
        update_assign=upd_a,
    )
    R = np.asarray(build_model(vehicle).W_R(0.05, -0.02, 0.1))
    w_r = ", ".join(_c_number(v, single) for v in R.T.ravel())
    # the example's accelerometer: at rest in hover, the specific force is W_R^T (0, 0, g)
    f_rest = R.T @ np.array([0.0, 0.0, vehicle.g])
    ex_names = {"s": "s", "s_next": "s", "u_held": "u", "u_applied": "u", "s0": "s"}
    e_init, e_cmd, e_upd = calls(ex_names)
    files["main.c"] = LAW_MAIN_C.format(
        real=real,
        w_r=w_r,
        f_b=(
            "  /* the accelerometer's specific force, body frame (m/s^2): W_R^T (0, 0, g) at rest */\n"
            f"  const {real} f_b[3] = {{{', '.join(_c_number(v, single) for v in f_rest)}}};\n"
            if has_fb
            else ""
        ),
        alpha=(
            f"  const {real} alpha[4] = {{-0.1{lit}, 0.1{lit}, -0.2{lit}, 0.1{lit}}}; /* Gait 1 */\n"
            if has_alpha
            else ""
        ),
        lit=lit,
        p_name=p_name,
        dt=_c_number(1.0 / rate, single),
        rate=rate,
        init_call=e_init,
        command_call=e_cmd,
        update_call=e_upd,
    )
    files["test_controller.c"] = LAW_TEST_C.format(
        law=law.name,
        symbol=symbol,
        real=real,
        command_call=t_cmd,
        update_call=t_upd,
        init_call=t_init,
        inplace_call=inplace,
    )
    files["bench_controller.c"] = LAW_BENCH_C.format(real=real, command_call=t_cmd, update_call=t_upd)
    n = len(vectors["det_delta"])
    unit = tg.UNIT_ROUNDOFF["single"]
    tol = {k: (LAW_SINGLE_TOLERANCE[k] * unit if single else 0.0) for k in LAW_SINGLE_TOLERANCE}
    data = [
        "/* Reference vectors: inputs and outputs of the CasADi SX Functions law_command and",
        f" * law_update (tiltcas' sampled {law.name} law) at export time (seed {seed}), {precision}",
        " * precision inputs. Generated by tiltcas; do not edit. */",
        f"#define TILTCAS_N_TESTS {n}",
        f"#define TILTCAS_TOLERANCE {0.0 if single else EXPORT_TOLERANCE!r}",
        f"#define TILTCAS_TOL_U {tol['u']!r}  /* x cond_1(Delta) of the vector */",
        f"#define TILTCAS_TOL_DET {tol['det']!r}",
        f"#define TILTCAS_TOL_COND {tol['cond']!r}",
        f"#define TILTCAS_TOL_STATE {tol['state']!r}  /* x (|J| |z|)_k, REF_S_MAG, REF_S0_MAG */",
        f"#define TILTCAS_NORMWISE {int(single)}  /* 1: the error of u is normwise */",
    ]
    arrays = [
        ("REF_XP", "xp", 22),
        ("REF_FB", "f_b", 3),
        ("REF_S", "s", n_states),
        ("REF_REF", "ref", 16),
        ("REF_ALPHA", "alpha", 4),
        ("REF_GAINS", "gains", 12),
        ("REF_P", "p", n_params),
        ("REF_UH", "u_held", 4),
        ("REF_UA", "u_applied", 4),
        ("REF_U", "u", 4),
        ("REF_S_NEXT", "s_next", n_states),
        ("REF_S0", "s0", n_states),
    ]
    inputs = {"xp", "f_b", "s", "ref", "alpha", "gains", "p", "u_held", "u_applied"}
    if single:
        arrays += [("REF_S_MAG", "s_mag", n_states), ("REF_S0_MAG", "s0_mag", n_states)]
    for cname, key, width in arrays:
        if (key == "alpha" and not has_alpha) or (key == "f_b" and not has_fb):
            continue
        ctype = real if key in inputs else "double"
        body = _c_array(vectors[key], single and key in inputs)
        data.append(f"static const {ctype} {cname}[TILTCAS_N_TESTS][{width}] = {{\n{body}\n}};")
    dts = ",\n".join("  " + _c_number(v, single) for v in vectors["dt"])
    data.append(f"static const {real} REF_DT[TILTCAS_N_TESTS] = {{\n{dts}\n}};")
    for cname, key in (("REF_DET", "det_delta"), ("REF_COND", "cond_delta")):
        body = ",\n".join("  " + repr(float(v)) for v in vectors[key])
        data.append(f"static const double {cname}[TILTCAS_N_TESTS] = {{\n{body}\n}};")
    if not single:  # the state's error scale: max(1, |b|) in double, (|J| |z|)_k in single
        data.append("#define S_SCALE(M, i, k, b) (fabs(b) > 1.0 ? fabs(b) : 1.0)")
    else:
        data.append("#define S_SCALE(M, i, k, b) ((M)[i][k] > 1e-30 ? (M)[i][k] : 1e-30)")
    files["reference_data.h"] = "\n".join(data) + "\n"
    files["Makefile"] = LAW_MAKEFILE.format(law=law.name, symbol=symbol)
    lb = law_build(symbol, t_cmd, t_upd)
    if target.cross:
        files.update(cross_files(precision))
        files["probe.c"] = PROBE_C.format(
            paint_kib=16,
            includes='#include "tiltcas_controller.h"',
            reference=lb.reference,
            setup=lb.probe_setup.format(real=real),
            call=lb.probe_call,
            n_tests=lb.n_tests,
        )
        files["Makefile"] += tg.cross_makefile(target, precision, lb)
    for fname, text in files.items():
        (directory / fname).write_text(text, encoding="utf-8")
    record = None
    if build:
        try:
            record = tg.measure(directory, target, lb)
        finally:
            shutil.rmtree(directory / "arm", ignore_errors=True)

    def rows(items):
        return "\n".join(f"| `{nm}` | {k} | {d} |" for nm, k, d in items)

    seen: dict[str, tuple[str, int, str]] = {}
    for item in [*init_in, *cmd_in, *upd_in]:
        seen.setdefault(item[0], item)
    gait_text = (
        "alpha is an input (`alpha[4]`, rad)."
        if gait is None
        else f"alpha = ({', '.join(f'{a:g}' for a in gait)}) rad is baked in as constants "
        "(F(alpha), tau(alpha) of Eqs. (3), (5) folded); there is no alpha input."
    )
    clamp = (
        "The integrators stop (all four) while they differ: conditional integration."
        if law.name == "integral"
        else "The filter of U reads `u_applied`."
    )
    rate_text = (
        f"The example runs at {rate:g} Hz. The filter's cut-off must stay below half the control "
        f"rate (this export: {law.cutoff:g} Hz, checked against {rate:g} Hz; the C does not check it)."
        if law.name == "indi"
        else f"The example runs at {rate:g} Hz."
    )
    readme = LAW_README.format(
        law=law.name,
        version=tiltcas_version,
        casadi=ca.__version__,
        law_text=_LAW_TEXT[law.name],
        digest=digest,
        gait_text=gait_text,
        m=vehicle.m,
        L=vehicle.L,
        g=vehicle.g,
        inertia=", ".join(f"{v:g}" for v in vehicle.inertia),
        Kf=vehicle.Kf,
        Km=vehicle.Km,
        n_tests=n,
        tol_text=_law_tolerance_text(precision),
        real=real,
        precision=precision,
        init_call=e_init,
        command_call=e_cmd,
        update_call=e_upd,
        fb_note=" and f_b (the accelerometer)" if has_fb else "",
        init_params=init_p,
        command_params=cmd_p,
        update_params=upd_p,
        sz_w=sizes["sz_w"],
        symbol=symbol,
        state_text=_STATE_TEXT[law.name],
        clamp_text=clamp,
        rate_text=rate_text,
        inputs=rows(seen.values()),
        outputs=rows([*cmd_out, *upd_out, *init_out]),
        seed=seed,
        manifest=EXPORT_MANIFEST,
        manifest_more=", and the sizes, stack and cost measured on the target" if target.cross else "",
        files_more=(
            "| `startup.c`, `mps2.ld`, `probe.c` | bare-metal startup, linker script, probe "
            "(instructions per control period, stack) |"
            if target.cross
            else ""
        ),
        target_text=cross_readme(target, precision, record) if target.cross else "",
    )
    files["README.md"] = readme
    (directory / "README.md").write_text(readme, encoding="utf-8")
    manifest = {
        "tiltcas": tiltcas_version,
        "casadi": ca.__version__,
        "digest": digest,
        "law": law.to_dict(),
        "gains": [float(v) for v in gains.as_vector()],
        "n_states": n_states,
        "entry_points": ["tiltcas_law_init", "tiltcas_law_command", "tiltcas_law_update"],
        "gait": None if gait is None else list(gait),
        "measurement": "rotation",
        "accelerometer": has_fb,
        "control_rate": rate,
        "target": target.name,
        "precision": precision,
        "vehicle": vehicle.__dict__ | {},
        "n_tests": n,
        "seed": seed,
        "tolerance": EXPORT_TOLERANCE if not single else None,
        "single_tolerance": None if not single else dict(LAW_SINGLE_TOLERANCE, unit_roundoff=unit),
        "target_build": record,
        "files": sorted([*files, f"{symbol}.c", f"{symbol}.h", EXPORT_MANIFEST]),
    }
    (directory / EXPORT_MANIFEST).write_text(json.dumps(manifest, indent=2, default=list) + "\n")
    return [*files, EXPORT_MANIFEST]
