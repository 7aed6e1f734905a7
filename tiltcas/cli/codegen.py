"""``tiltcas codegen``: export a gait law as a self-contained C99 folder.

The paper's FL law (default), or with ``--law integral|indi`` the sampled law with its
state as caller-owned arrays (:func:`tiltcas.flight.law_export.export_law_controller`).
"""

from __future__ import annotations

import argparse
import shlex
import sys

from tiltcas.cli.common import add_law_options, finite_float, int_in, law_from_args, print_json, seed_int

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``codegen`` command."""
    p = sub.add_parser(
        "codegen",
        help="export a gait law as C99 sources with a Makefile and a reference test",
        description="Write a self-contained folder: the CasADi-generated controller "
        "(Eqs. (13)-(15); with --law integral|indi the sampled law with its state as "
        "caller-owned arrays), a plain-array wrapper, README (signature, units, layouts), "
        "Makefile, example main.c and a C test whose reference vectors come from the SX "
        "Functions now. Build and check it with `make -C DIR test` (no Python needed). "
        "See docs/codegen.md.",
    )
    p.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="folder to write (absent, empty, or written by tiltcas before; no default)",
    )
    p.add_argument(
        "--gait",
        nargs=4,
        type=finite_float,
        metavar=("A1", "A2", "A3", "A4"),
        help="bake these tilt angles (rad) in as constants (default: none, alpha is an input "
        "of the C function)",
    )
    p.add_argument(
        "--measurement",
        choices=("euler", "rotation"),
        default=None,
        help="what the C function reads: euler = controller-model state x[16] with the Euler "
        "angles; rotation = plant state xp[22] with the rotation matrix W_R (column-major), "
        "sin/cos read off W_R, the formulation the simulator flies (default: euler for the "
        "paper law; the integral and indi laws read rotation only)",
    )
    add_law_options(p)
    p.add_argument(
        "--control-rate",
        type=finite_float,
        default=None,
        metavar="HZ",
        help="--law integral|indi: the control rate of the example main.c (dt = 1/HZ) and of the "
        "check of --indi-cutoff (below half of it); dt stays an input of the C update "
        "(default: 250)",
    )
    p.add_argument(
        "--tests",
        type=int_in(1, 1_000_000),
        default=200,
        metavar="N",
        help="number of random reference vectors in the C test, 1..1000000 (default: 200)",
    )
    p.add_argument(
        "--seed",
        type=seed_int,
        default=0,
        metavar="S",
        help="seed of the reference vectors, an integer in [0, 2**63) (default: 0)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="write into a non-empty folder tiltcas did not write: only the export's files are "
        "added, nothing of yours is replaced or deleted (default: off)",
    )
    p.add_argument(
        "--check",
        action="store_true",
        help="run `make -C DIR test` after exporting (needs cc and make); with a cortex-m "
        "--target also build, test and measure on QEMU (a missing cross tool is an error "
        "before any work) (default: off)",
    )
    from tiltcas.budget import add_budget_options

    add_budget_options(p, flights=False)
    p.add_argument(
        "--allocation",
        choices=("exact", "cbf-qp"),
        default="exact",
        help="cbf-qp: also export the QP safety filter (docs/allocation.md) into DIR/cbf_qp "
        "(its own make test / make bench) (default: exact, the controller alone)",
    )
    p.add_argument(
        "--target",
        choices=("host", "cortex-m7", "cortex-m4f"),
        default="host",
        help="where the C is to run: host, or a flight controller: cortex-m7 (double-precision "
        "FPU, QEMU board mps2-an500) or cortex-m4f (single-precision FPU, mps2-an386), which add "
        "make cross / qemu-test / qemu-probe / memory and record sizes, stack and instructions per "
        "call when arm-none-eabi-gcc and qemu-system-arm are installed (default: host)",
    )
    p.add_argument(
        "--precision",
        choices=("double", "single"),
        default=None,
        help="floating-point type of the generated C and of every array of the interface "
        "(default: double, single for cortex-m4f; the cbf-qp allocation is double only)",
    )
    p.add_argument("--json", action="store_true", help="print what was written as JSON (default: text)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas codegen``.

    Returns
    -------
    int
        0 on success; 1 if ``--check`` found no compiler or the build or test failed
        (one message on stderr); bad input raises and exits with 2.
    """
    from tiltcas.budget import check, export_estimate
    from tiltcas.codegen import CompileError, CompilerNotFoundError, export_controller, run_make
    from tiltcas.codegen import targets as tg

    check(export_estimate(args.tests), memory_limit=args.memory_limit)
    target = tg.get_target(getattr(args, "target", "host"))
    precision = tg.check_precision(getattr(args, "precision", None), target)
    build = True if (args.check and target.cross) else None
    allocation = getattr(args, "allocation", "exact") == "cbf-qp"
    law, gains = law_from_args(args)
    measurement = _check_law(args, law, target, precision, allocation)
    if build:  # before any work: a build was asked for and needs the cross tools
        tg.require_tools(target)
    if allocation:  # both folders are checked before either export writes anything
        from tiltcas.allocation.export import ALLOCATION_PRECISIONS, prepare_allocation_dir
        from tiltcas.codegen.builder import casadi_path
        from tiltcas.errors import ParameterError
        from tiltcas.outputs import prepare_dir

        if precision not in ALLOCATION_PRECISIONS:
            given = getattr(args, "precision", None) is not None
            raise ParameterError(
                "--precision with --allocation cbf-qp"
                if given
                else f"--precision (the default of --target {target.name}) with --allocation cbf-qp",
                precision,
                "double (the cbf-qp filter's PDAS KKT check works at a relative 1e-12, below "
                "float32's resolution); pass --precision double, or export the FL law alone in single "
                "precision",
            )
        fl_dir = casadi_path(prepare_dir(args.out, force=args.force, option="--out").path.resolve(), "--out")
        prepare_allocation_dir(fl_dir / "cbf_qp", force=args.force, cross=target.cross)
    kwargs = dict(
        gait=args.gait,
        n_tests=args.tests,
        seed=args.seed,
        force=args.force,
        measurement=measurement,
        target=target.name,
        precision=precision,
        build=build,
    )
    if law.name == "paper":
        result = export_controller(args.out, **kwargs)
    else:
        from tiltcas.codegen.export import DEFAULT_LAW_RATE
        from tiltcas.flight.law_export import export_law_controller

        rate = DEFAULT_LAW_RATE if args.control_rate is None else args.control_rate
        result = export_law_controller(args.out, law, control_rate=rate, gains=gains, **kwargs)
    out = result.to_dict()
    out["measurement"] = measurement
    out["law"] = law.to_dict()
    status = 0
    alloc_dir = None
    if allocation:
        from tiltcas.allocation.export import export_allocation

        alloc = export_allocation(
            result.directory / "cbf_qp",
            n_tests=max(args.tests, 200),
            seed=args.seed,
            force=args.force,
            target=target.name,
            precision=precision,
            build=build,
        )
        out["allocation"] = alloc.to_dict()
        out["allocation"]["target_build"] = alloc.target_build
        alloc_dir = alloc.directory
    out["target_build"] = result.target_build
    if args.check:
        try:
            out["check"] = run_make(result.directory, "test").strip().splitlines()[-2:]
            if alloc_dir is not None:
                out["allocation_check"] = run_make(alloc_dir, "test").strip().splitlines()[-2:]
        except (CompilerNotFoundError, CompileError) as exc:
            print(
                f"tiltcas codegen: exported to {result.directory}, but the check failed: {exc}",
                file=sys.stderr,
            )
            status = 1
    if args.json:
        print_json(out)
    else:
        mode = "alpha is an input" if result.gait is None else f"gait {tuple(result.gait)} baked in"
        what = "the FL controller" if law.name == "paper" else f"the sampled {law.name} law"
        print(
            f"exported {what} to {result.directory} ({mode}, {result.n_tests} reference "
            f"vectors, {target.name}, {precision} precision)"
        )
        for line in out.get("check", []) + out.get("allocation_check", []):
            print(line)
        for what, record in (
            ("FL law" if law.name == "paper" else f"{law.name} law", out["target_build"]),
            ("cbf-qp", (out.get("allocation") or {}).get("target_build")),
        ):
            if record:
                print(_summary(what, record))
        print(f"build and test: make -C {shlex.quote(str(result.directory))} test")
        if target.cross:
            where = shlex.quote(str(result.directory))
            print(f"on the board model: make -C {where} qemu-test (and qemu-probe, memory)")
            if result.target_build is None:
                print(f"not measured: {', '.join(tg.missing_tools())} missing ({tg.APT_LINE})")
        if alloc_dir is not None:
            print(f"cbf-qp allocation: make -C {shlex.quote(str(alloc_dir))} test (make bench: ns per call)")
    return status


def _check_law(args: argparse.Namespace, law, target, precision: str, allocation: bool) -> str:
    """The measurement of the export; refuse, before any work, what a law's export cannot do."""
    from tiltcas.errors import ParameterError

    rate = getattr(args, "control_rate", None)
    if law.name == "paper":
        if rate is not None:
            raise ParameterError(
                "control_rate", rate, "--law integral|indi (the paper law's export has no state, no period)"
            )
        return args.measurement or "euler"
    if args.measurement == "euler":
        raise ParameterError(
            "measurement",
            "euler",
            f"rotation (the {law.name} law's export reads the plant state xp[22] with W_R)",
        )
    if rate is not None and not rate > 0:
        raise ParameterError("control_rate", rate, "a control rate > 0, Hz")
    from tiltcas.codegen.export import DEFAULT_LAW_RATE

    law.check_rate(DEFAULT_LAW_RATE if rate is None else rate)
    if allocation:
        raise ParameterError(
            "allocation", "cbf-qp", f"exact with --law {law.name} (cbf-qp flies the paper law only)"
        )
    return "rotation"


def _summary(what: str, record: dict) -> str:
    """One line of what the cross build measured."""
    stack = ", ".join(f"{e} {v['bytes']} B" for e, v in record["stack"].items())
    probe = record.get("qemu_probe") or {}
    test = (record.get("qemu_test") or ["not run"])[-1]
    return (
        f"{what} on {record['target']}: text {record['law_text']} B, data+bss {record['law_data_bss']} B, "
        f"worst-case stack {stack} (measured {probe.get('measured_stack_bytes', '-')} B), "
        f"~{probe.get('insns_per_call', 0):.0f} instructions per call (QEMU estimate), qemu-test {test}"
    )
