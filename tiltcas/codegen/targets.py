"""Targets of the exported C: the host and two Cortex-M flight controllers.

An export (:func:`tiltcas.codegen.export_controller`, the cbf-qp allocation of
:mod:`tiltcas.allocation.export`) is written for one :class:`Target` and one precision.
A Cortex-M export gains make targets that cross-compile its law with ``arm-none-eabi-gcc``
at ``-Wall -Wextra -Werror`` (and ``-Wdouble-promotion`` in single precision), link two
bare-metal images for an MPS2 board model of ``qemu-system-arm`` (startup code, vector
table, linker script of :mod:`tiltcas.codegen.templates`) and run them:

* ``arm/test.elf``: the export's own reference test (the host's ``test_*.c``), output by
  semihosting through newlib's ``--specs=rdimon.specs`` (``make qemu-test``);
* ``arm/probe.elf``: the law alone, without stdio (so without newlib's heap), which counts
  instructions per call under ``qemu-system-arm -icount shift=0`` and paints the stack to
  measure its depth (``make qemu-probe``).

This module holds the target definitions and flags, the source rewrites of single
precision (:func:`prepare_source`), the Makefile fragment (:func:`cross_makefile`), and
the parsers of what the tools print: ``arm-none-eabi-size`` (:func:`parse_size`),
``-fstack-usage`` / ``-fcallgraph-info=su`` (:func:`parse_callgraph`,
:func:`worst_stack`), the link map (:func:`map_heap_symbols`) and the probe
(:func:`parse_probe`). :func:`measure` runs the build and gathers them (the numbers an
export records in ``tiltcas_export.json`` and its README). What each law contributes
is one :class:`LawBuild` (data), so adding a law to the export is one more entry.
See ``docs/codegen.md``.
"""

from __future__ import annotations

import os
import re
import shutil
import struct
import subprocess
from dataclasses import dataclass
from pathlib import Path

from tiltcas.errors import CompileError, CompilerNotFoundError, ParameterError

__all__ = [
    "APT_LINE",
    "PRECISIONS",
    "TARGETS",
    "UNIT_ROUNDOFF",
    "LawBuild",
    "Target",
    "get_target",
    "check_precision",
    "missing_tools",
    "require_tools",
    "prepare_source",
    "float_math",
    "float_literals",
    "quiet_unused_parameters",
    "cross_makefile",
    "parse_size",
    "parse_callgraph",
    "worst_stack",
    "find_recursion",
    "map_heap_symbols",
    "parse_probe",
    "measure",
    "report_markdown",
    "fmt_bytes",
    "C_TYPE",
    "HEAP_SYMBOLS",
    "LIBM_FUNCTIONS",
]

#: The one line that installs what a Cortex-M export needs (Debian/Ubuntu).
APT_LINE = "apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
#: Floating-point precisions of an export: the C type of ``casadi_real``.
PRECISIONS: tuple[str, ...] = ("double", "single")
#: Unit roundoff of each precision (round to nearest): 2^-53 and 2^-24.
UNIT_ROUNDOFF = {"double": 2.0**-53, "single": 2.0**-24}
#: C type of each precision.
C_TYPE = {"double": "double", "single": "float"}
#: libm functions CasADi's generated C may call; single precision calls their ``f`` forms.
LIBM_FUNCTIONS: tuple[str, ...] = (
    "sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "asinh",
    "acosh", "atanh", "exp", "expm1", "log", "log1p", "log10", "sqrt", "cbrt", "fabs",
    "fmin", "fmax", "floor", "ceil", "pow", "fmod", "erf", "hypot", "copysign", "round",
    "trunc", "remainder",
)  # fmt: skip


@dataclass(frozen=True)
class Target:
    """Where an export is meant to run.

    Attributes
    ----------
    name : str
        ``host``, ``cortex-m7`` or ``cortex-m4f`` (``--target``).
    arch : tuple of str
        Code-generation flags of ``arm-none-eabi-gcc`` (empty for the host).
    machine : str or None
        The ``qemu-system-arm -machine`` board model that runs the test images.
    board : str
        What that board is, for the README.
    fpu : str
        The floating-point unit, for the README.
    default_precision : str
        Precision used when ``--precision`` is not given.
    """

    name: str
    arch: tuple[str, ...]
    machine: str | None
    board: str
    fpu: str
    default_precision: str

    @property
    def cross(self) -> bool:
        """Whether the target is built with the cross toolchain."""
        return bool(self.arch)

    def warnings(self, precision: str) -> tuple[str, ...]:
        """Warning flags of the cross build: an error on any warning."""
        extra = ("-Wdouble-promotion",) if precision == "single" else ()
        return ("-Wall", "-Wextra", "-Werror", *extra)


#: The targets of ``tiltcas codegen --target``.
TARGETS: dict[str, Target] = {
    "host": Target("host", (), None, "this machine ($CC)", "the host's", "double"),
    "cortex-m7": Target(
        "cortex-m7",
        ("-mcpu=cortex-m7", "-mfpu=fpv5-d16", "-mfloat-abi=hard", "-mthumb"),
        "mps2-an500",
        "Arm MPS2 with the AN500 FPGA image (Cortex-M7), as modelled by QEMU",
        "FPv5-D16: single and double precision in hardware",
        "double",
    ),
    "cortex-m4f": Target(
        "cortex-m4f",
        ("-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-mthumb"),
        "mps2-an386",
        "Arm MPS2 with the AN386 FPGA image (Cortex-M4), as modelled by QEMU",
        "FPv4-SP-D16: single precision in hardware only (double is emulated in software)",
        "single",
    ),
}


def get_target(name: str) -> Target:
    """The :class:`Target` called ``name``.

    Raises
    ------
    ParameterError
        If there is no such target.
    """
    if name not in TARGETS:
        raise ParameterError("target", name, f"one of {', '.join(TARGETS)}")
    return TARGETS[name]


def check_precision(precision: str | None, target: Target) -> str:
    """``precision``, or the target's default when None.

    Raises
    ------
    ParameterError
        If it is not ``double`` or ``single``.
    """
    if precision is None:
        return target.default_precision
    if precision not in PRECISIONS:
        raise ParameterError("precision", precision, f"one of {', '.join(PRECISIONS)}")
    return precision


#: The cross tools and the Debian package of each.
_TOOLS = {
    "arm-none-eabi-gcc": "gcc-arm-none-eabi",
    "arm-none-eabi-size": "binutils-arm-none-eabi (comes with gcc-arm-none-eabi)",
    "qemu-system-arm": "qemu-system-arm",
    "make": "make",
}


def _newlib_present() -> bool:
    """Whether newlib for arm-none-eabi is installed (its rdimon.specs is what links the test)."""
    gcc = shutil.which("arm-none-eabi-gcc")
    if gcc is None:
        return False
    try:
        run = subprocess.run(
            [gcc, "-print-file-name=rdimon.specs"], capture_output=True, text=True, timeout=30
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return os.path.isabs(run.stdout.strip()) and os.path.isfile(run.stdout.strip())


def missing_tools(qemu: bool = True) -> list[str]:
    """Names of what a cross build (and, with ``qemu``, a QEMU run) lacks: [] if nothing."""
    names = ["arm-none-eabi-gcc", "arm-none-eabi-size", "make"] + (["qemu-system-arm"] if qemu else [])
    missing = [n for n in names if shutil.which(n) is None]
    if "arm-none-eabi-gcc" not in missing and not _newlib_present():
        missing.append("newlib for arm-none-eabi (libnewlib-arm-none-eabi)")
    return missing


def require_tools(target: Target, qemu: bool = True) -> None:
    """Raise, before any work, if a build for ``target`` cannot run here.

    Raises
    ------
    CompilerNotFoundError
        Naming every missing tool and the ``apt-get`` line that installs them.
    """
    if not target.cross:
        return
    missing = missing_tools(qemu)
    if missing:
        raise CompilerNotFoundError(
            f"the {target.name} build needs {', '.join(missing)}, not found on PATH; "
            f"Debian/Ubuntu: {APT_LINE}"
        )


# ------------------------------------------------------------------ source rewrites
_LIBM_CALL = re.compile(r"(?<![\w.])(" + "|".join(LIBM_FUNCTIONS) + r")\s*\(")
_DEFINITION = re.compile(
    r"^(?:static |CASADI_SYMBOL_EXPORT )?[A-Za-z_][\w \*]*?\b\w+\(([^()]*)\)\s*\{\s*$", re.MULTILINE
)


def float_math(source: str) -> str:
    """``source`` with every libm call in its ``float`` form (``sin(`` to ``sinf(``, ...).

    CasADi's generator writes ``casadi_real`` for the type (option ``casadi_real``) but
    calls the ``double`` functions of libm, which would convert each argument to double
    and back (in software on a single-precision FPU). Names inside identifiers
    (``casadi_fabs``) are left alone.
    """
    return _LIBM_CALL.sub(lambda m: m.group(1) + "f(", source)


_LITERAL_OPERAND = re.compile(r"(?<=\()(\d+\.\d*(?:[eE][+-]?\d+)?)(?=\*)")


def float_literals(source: str) -> str:
    """``source`` with ``f`` on each exact literal factor (``(2.*a)`` to ``(2.f*a)``).

    CasADi writes its ``twice`` as ``(2.*a)``. In single precision a double literal in a
    binary expression promotes the other operand to double (``-Wdouble-promotion``; in
    software on a single-precision FPU). Only literals that float32 represents exactly are
    rewritten, so no value changes.
    """

    def fix(m: re.Match) -> str:
        text = m.group(1)
        v = float(text)
        return text + "f" if float(struct.unpack("f", struct.pack("f", v))[0]) == v else text

    return _LITERAL_OPERAND.sub(fix, source)


def quiet_unused_parameters(source: str) -> str:
    """``source`` with ``(void)p;`` for every parameter of every function it defines.

    CasADi's calling convention hands ``iw``, ``w`` and ``mem`` to every function
    whether it uses them or not, which ``-Wextra`` (``-Wunused-parameter``) and
    ``-Werror`` reject. The casts change no generated instruction.
    """

    def add(m: re.Match) -> str:
        names = []
        for p in m.group(1).split(","):
            p = p.strip()
            if p and p != "void":
                names.append(re.findall(r"\w+", p)[-1])
        if not names:
            return m.group(0)
        return m.group(0) + "\n  " + " ".join(f"(void){n};" for n in names)

    return _DEFINITION.sub(add, source)


def prepare_source(path: Path, precision: str) -> None:
    """Rewrite CasADi's generated ``path`` in place for a warning-free cross build.

    Unused parameters are marked (:func:`quiet_unused_parameters`); in single precision the
    libm calls take their ``float`` forms (:func:`float_math`) and exact literal operands
    their ``f`` suffix (:func:`float_literals`).
    """
    text = quiet_unused_parameters(path.read_text(encoding="utf-8"))
    if precision == "single":
        text = float_literals(float_math(text))
    path.write_text(text, encoding="utf-8")


# ------------------------------------------------------------------ per-law build data
@dataclass(frozen=True)
class LawBuild:
    """What the cross build of one exported law needs, as data.

    Attributes
    ----------
    sources : tuple of str
        The law's C files (without ``.c``): compiled into the law's objects, whose size
        and stack are reported.
    headers : tuple of str
        Headers the objects depend on.
    entries : tuple of str
        Entry points whose worst-case stack is reported.
    test : str
        The reference test program (without ``.c``), the same file as the host's
        ``make test``.
    reference : str
        The reference-vector header included by the test and the probe.
    n_tests : str
        C macro with the number of reference vectors.
    probe_setup : str
        C statements of the probe's call of vector ``i`` before the call (the output
        arrays, the work arrays of a CasADi-level entry point).
    probe_call : str
        C expression calling the law on reference vector ``i`` (an ``int``, 0 on success).
    work_bytes : int
        Work arrays the caller provides (0 when the entry point keeps them on its stack).
    """

    sources: tuple[str, ...]
    headers: tuple[str, ...]
    entries: tuple[str, ...]
    test: str
    reference: str
    n_tests: str
    probe_setup: str
    probe_call: str
    work_bytes: int = 0


def cross_makefile(target: Target, precision: str, law: LawBuild) -> str:
    """The make targets of the cross build (appended to the export's Makefile)."""
    from tiltcas.codegen.templates import CROSS_MAKEFILE

    objs = " ".join(f"arm/{s}.o" for s in law.sources)
    return CROSS_MAKEFILE.format(
        target=target.name,
        board=target.board,
        machine=target.machine,
        precision=precision,
        arch=" ".join(target.arch),
        warn=" ".join(target.warnings(precision)),
        law_objs=objs,
        headers=" ".join(law.headers),
        test=law.test,
        reference=law.reference,
    )


# ------------------------------------------------------------------ parsers
def parse_size(text: str) -> dict[str, dict[str, int]]:
    """``arm-none-eabi-size`` (Berkeley format) output as ``{file: {text, data, bss}}``."""
    out: dict[str, dict[str, int]] = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 6 and parts[0].isdigit():
            out[os.path.basename(parts[5])] = {
                "text": int(parts[0]),
                "data": int(parts[1]),
                "bss": int(parts[2]),
            }
    return out


_NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
_EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
_BYTES = re.compile(r"\\n(\d+) bytes \(([^)]*)\)")


def parse_callgraph(texts: list[str]) -> tuple[dict[str, tuple[int | None, str]], dict[str, set[str]]]:
    """Frames and call edges from GCC's ``-fcallgraph-info=su`` files (``.ci``, VCG).

    Returns
    -------
    frames : dict
        ``{function: (bytes, qualifier)}``; ``(None, "external")`` for a function called
        but not compiled here (libm, libc).
    calls : dict
        ``{function: set of callees}``.
    """
    frames: dict[str, tuple[int | None, str]] = {}
    calls: dict[str, set[str]] = {}
    for text in texts:
        for title, label in _NODE.findall(text):
            m = _BYTES.search(label)
            if m:
                frames[title] = (int(m.group(1)), m.group(2))
            else:
                frames.setdefault(title, (None, "external"))
        for src, dst in _EDGE.findall(text):
            calls.setdefault(src, set()).add(dst)
    return frames, calls


def find_recursion(calls: dict[str, set[str]]) -> list[str]:
    """A cycle of the call graph (a list of functions), or [] if there is none."""
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(f: str) -> list[str]:
        state[f] = 1
        path.append(f)
        for g in sorted(calls.get(f, ())):
            if state.get(g) == 1:
                return path[path.index(g) :] + [g]
            if g not in state:
                found = visit(g)
                if found:
                    return found
        path.pop()
        state[f] = 2
        return []

    for f in sorted(calls):
        if f not in state:
            found = visit(f)
            if found:
                return found
    return []


def worst_stack(entry: str, frames: dict, calls: dict) -> tuple[int, list[str], list[str]]:
    """Worst-case stack of ``entry``: the deepest path of frames through the call graph.

    Functions not compiled here (``frames`` value ``None``: libm) count 0 and are listed.

    Returns
    -------
    bytes : int
    path : list of str
        The deepest call path.
    external : list of str
        The functions not counted.

    Raises
    ------
    ParameterError
        If ``entry`` is not in the graph, the graph is recursive, or a frame is dynamic
        and unbounded.
    """
    if entry not in frames:
        raise ParameterError("entry point", entry, f"one of the compiled functions {sorted(frames)}")
    cycle = find_recursion(calls)
    if cycle:
        raise ParameterError("call graph", " -> ".join(cycle), "no recursion")
    memo: dict[str, tuple[int, list[str]]] = {}
    external: set[str] = set()

    def depth(f: str) -> tuple[int, list[str]]:
        if f in memo:
            return memo[f]
        size, kind = frames.get(f, (None, "external"))
        if size is None:
            external.add(f)
            memo[f] = (0, [f])
            return memo[f]
        if kind not in ("static", "dynamic,bounded"):
            raise ParameterError(f"stack frame of {f}", kind, "static or bounded")
        best = (0, [])
        for g in sorted(calls.get(f, ())):
            d = depth(g)
            if d[0] > best[0] or not best[1]:
                best = d
        memo[f] = (size + best[0], [f, *best[1]])
        return memo[f]

    total, path = depth(entry)
    return total, path, sorted(external)


#: Symbols of a heap in a link map (newlib's malloc family and the break it grows).
HEAP_SYMBOLS: tuple[str, ...] = ("malloc", "_malloc_r", "calloc", "realloc", "free", "_free_r", "_sbrk")


def map_heap_symbols(map_text: str) -> list[str]:
    """Heap symbols (:data:`HEAP_SYMBOLS`) that a GNU ld link map mentions: [] for no heap."""
    found = []
    for name in HEAP_SYMBOLS:
        if re.search(rf"(?<![\w]){re.escape(name)}(?![\w])", map_text):
            found.append(name)
    return found


def parse_probe(text: str) -> dict[str, float]:
    """The probe's ``tiltcas-probe key=value ...`` line as numbers, with instructions per call.

    ``insns_per_call`` = (ticks of the calls - ticks of an empty loop of as many calls)
    x instructions per tick / calls; instructions per tick come from a calibration loop of a
    known instruction count timed by the same SysTick.

    Raises
    ------
    ParameterError
        If no such line is found.
    """
    for line in text.splitlines():
        if line.startswith("tiltcas-probe "):
            values = dict(kv.split("=", 1) for kv in line.split()[1:])
            got = {k: float(v) for k, v in values.items()}
            per_tick = got["cal_insns"] / got["cal_ticks"]
            got["insns_per_tick"] = per_tick
            got["insns_per_call"] = (got["ticks"] - got["empty_ticks"]) * per_tick / got["calls"]
            return got
    raise ParameterError("probe output", text[-300:], "a line starting with 'tiltcas-probe '")


def _make(directory: Path, target: str, timeout: float = 600.0) -> str:
    make = shutil.which("make")
    if make is None:
        raise CompilerNotFoundError(f"'make' not found; Debian/Ubuntu: {APT_LINE} make")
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
            f"the cross build needs arm-none-eabi-gcc, newlib and qemu-system-arm ({APT_LINE})",
        )
    return run.stdout


def measure(directory: Path | str, target: Target, law: LawBuild, run_qemu: bool = True) -> dict:
    """Cross-build ``directory`` (an export for ``target``) and gather its memory and cost.

    Runs ``make cross`` (both images), reads ``arm-none-eabi-size`` of the law's objects
    and of the probe image, the worst-case stack of each entry point from the ``.ci``
    files, checks the call graph for recursion, the law's objects for mutable globals
    (data + bss) and the probe's link map for a heap; with ``run_qemu``, runs ``make
    qemu-test`` (its last line) and ``make qemu-probe`` (instructions per call, measured
    stack). The build products stay in ``directory/arm`` (``make clean`` removes them).

    Returns
    -------
    dict
        JSON-ready record (``tiltcas_export.json``'s ``"target_build"``).
    """
    d = Path(directory)
    _make(d, "cross")
    objs = [f"arm/{s}.o" for s in law.sources]
    xsize = shutil.which("arm-none-eabi-size") or "arm-none-eabi-size"
    sizes = parse_size(
        subprocess.run(
            [xsize, *objs, "arm/probe.elf"], cwd=d, capture_output=True, text=True, check=True
        ).stdout
    )
    law_sizes = {k: v for k, v in sizes.items() if k.endswith(".o")}
    frames, calls = parse_callgraph([(d / f"arm/{s}.ci").read_text() for s in law.sources])
    stacks = {}
    for entry in law.entries:
        total, path, external = worst_stack(entry, frames, calls)
        stacks[entry] = {"bytes": total, "path": path, "not_counted": external}
    heap = map_heap_symbols((d / "arm/probe.map").read_text())
    xnm = shutil.which("arm-none-eabi-nm") or "arm-none-eabi-nm"
    undefined = subprocess.run([xnm, "-u", *objs], cwd=d, capture_output=True, text=True, check=True).stdout
    calls_out = sorted({ln.split()[-1] for ln in undefined.splitlines() if ln.strip().startswith("U ")})
    record = {
        "target": target.name,
        "machine": target.machine,
        "flags": [*target.arch, "-O2", "-std=c99", "-ffp-contract=off"],
        "objects": law_sizes,
        "law_text": sum(v["text"] for v in law_sizes.values()),
        "law_data_bss": sum(v["data"] + v["bss"] for v in law_sizes.values()),
        "probe_image": sizes.get("probe.elf"),
        "stack": stacks,
        "caller_work_bytes": law.work_bytes,
        "recursion": find_recursion(calls),
        "external_calls": calls_out,
        "heap_symbols_in_probe_map": heap,
        "compiler": subprocess.run(
            [shutil.which("arm-none-eabi-gcc") or "arm-none-eabi-gcc", "-dumpfullversion"],
            capture_output=True,
            text=True,
        ).stdout.strip(),
    }
    if run_qemu:
        test = _make(d, "qemu-test").strip().splitlines()
        record["qemu_test"] = test[-3:]
        probe = parse_probe(_make(d, "qemu-probe"))
        record["qemu_probe"] = {
            "insns_per_call": round(probe["insns_per_call"], 1),
            "insns_per_tick": probe["insns_per_tick"],
            "calls": int(probe["calls"]),
            "measured_stack_bytes": int(probe["stack"]),
            "estimate": "QEMU -icount shift=0 retires one instruction per ns of virtual time; "
            "timed by the SysTick of the board model (25 MHz); no pipeline, cache, flash "
            "wait-state or FPU-latency model: instructions, not cycles",
        }
    return record


def fmt_bytes(n: int | None) -> str:
    """``1234`` as ``"1234 B (1.21 KiB)"``."""
    if n is None:
        return "n/a"
    return f"{n} B ({n / 1024:.2f} KiB)"


def report_markdown(record: dict | None) -> str:
    """What :func:`measure` recorded, as the Markdown table of an export's README."""
    if record is None:
        return (
            "Not measured at export (the cross tools were not installed, or the build was not "
            "asked for): `make memory`, `make qemu-test` and `make qemu-probe` measure it."
        )
    objs = ", ".join(f"`{k}` {v['text']}" for k, v in record["objects"].items())
    lines = [
        f"Measured at export ({record['compiler'] and 'arm-none-eabi-gcc ' + record['compiler']}, "
        f"`{' '.join(record['flags'])}`):",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| text of the law's objects ({objs}) | {fmt_bytes(record['law_text'])} |",
        f"| data + bss of the law's objects (mutable globals) | {record['law_data_bss']} B |",
    ]
    for entry, st in record["stack"].items():
        lines.append(
            f"| worst-case stack of `{entry}` (-fstack-usage along {' -> '.join(st['path'])}; "
            f"not counted: {', '.join(st['not_counted']) or 'nothing'}) | {fmt_bytes(st['bytes'])} |"
        )
    if record.get("caller_work_bytes"):
        lines.append(f"| work arrays the caller provides | {fmt_bytes(record['caller_work_bytes'])} |")
    image = record.get("probe_image") or {}
    heap = ", ".join(record["heap_symbols_in_probe_map"]) or "none"
    lines += [
        f"| recursion in the call graph | {' -> '.join(record['recursion']) or 'none'} |",
        f"| heap symbols in the probe's link map | {heap} |",
        f"| probe image (law + libm + startup): text / data / bss | {image.get('text')} / "
        f"{image.get('data')} / {image.get('bss')} B |",
    ]
    probe = record.get("qemu_probe")
    if probe:
        lines += [
            f"| stack of one call measured under QEMU (painted; libm included) | "
            f"{fmt_bytes(probe['measured_stack_bytes'])} |",
            f"| instructions per call under QEMU (an estimate, not cycles) | {probe['insns_per_call']:.0f} |",
        ]
    if record.get("qemu_test"):
        lines.append(f"| reference test on the board model | {' '.join(record['qemu_test'])} |")
    return "\n".join(lines)
