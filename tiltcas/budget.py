"""Work and memory estimated before they are spent.

Every command that sweeps or builds a problem (``explore``, ``atlas``, ``compare``,
``codegen``, and any new sweep such as ``atlas4d``) first computes how many flights or
variables it is about to create and how much memory that takes, and refuses with a
:class:`tiltcas.errors.BudgetError` naming the estimate, the limit and the option that
raises it. The estimates are deliberately simple upper bounds: counts are exact or
over-counted, bytes come from per-item constants measured on this code (see the
constants below and ``tests/test_hardening.py``).

Use from a command::

    est = sweep_estimate(n_flights, config.simulation, batch=args.batch, workers=n)
    check(est, max_flights=args.max_flights, memory_limit=args.memory_limit)

The CLI options are added by :func:`add_budget_options` (``--max-flights``,
``--memory-limit``); their defaults are :data:`DEFAULT_MAX_FLIGHTS` and
:func:`default_memory_limit`.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass

from tiltcas.errors import BudgetError

__all__ = [
    "DEFAULT_MAX_FLIGHTS",
    "FLIGHT_RECORD_BYTES",
    "SAMPLE_BYTES",
    "Estimate",
    "parse_size",
    "format_size",
    "physical_memory",
    "default_memory_limit",
    "grid_points_upper_bound",
    "sweep_estimate",
    "flights_estimate",
    "batch_estimate",
    "nmpc_estimate",
    "export_estimate",
    "check",
    "add_budget_options",
]

#: Default largest number of flights one command may simulate (``--max-flights``).
#: The paper-scale atlas (20 cases, 0.05 rad, margin 0.1) is about 24,000 flights, the
#: finest exploration (0.01 rad, every step) about 19,000.
DEFAULT_MAX_FLIGHTS: int = 200_000
#: Bytes a sweep holds per flight until it ends: gait, outcome, keys, bookkeeping
#: (measured about 2.3 kB in CPython 3.11, rounded up).
FLIGHT_RECORD_BYTES: int = 4096
#: Bytes of one output sample of one flight in flight (32 outputs + 24 states of float64,
#: and the copies numpy makes of them), per integration step.
SAMPLE_BYTES: int = 1024
#: Fixed memory of a tiltcas process with CasADi, numpy and matplotlib loaded, bytes
#: (measured about 100 MB peak for ``compare --controllers nmpc --horizon 10``).
BASE_BYTES: int = 256 * 2**20
#: Memory of one NMPC shooting interval (symbolic graph, solver, QP matrices), bytes
#: (measured: ``--horizon 400`` passed 1.5 GB while still building, about 3.7 MB per interval).
NMPC_INTERVAL_BYTES: int = 4 * 2**20
#: Largest number of NMPC solves of one flight (duration / sample time).
MAX_NMPC_STEPS: int = 1_000_000
#: Memory of one reference vector of a C export (inputs, outputs and their C text), bytes.
EXPORT_VECTOR_BYTES: int = 8 * 2**10

_UNITS = {"": 1, "B": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


@dataclass(frozen=True)
class Estimate:
    """What a command is about to spend.

    Attributes
    ----------
    what : str
        The work, e.g. ``"atlas of 20 cases at resolution 0.05 rad"``.
    flights : int
        Flights (simulations) it would run; 0 for work that is not flights.
    bytes : int
        Peak memory it would take, bytes (an upper estimate).
    variables : int
        Decision variables of an optimisation problem it builds (0 if none).
    """

    what: str
    flights: int = 0
    bytes: int = 0
    variables: int = 0

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {"what": self.what, "flights": self.flights, "bytes": self.bytes, "variables": self.variables}


def parse_size(text: str | int | float) -> int:
    """A memory size in bytes from ``"4G"``, ``"512M"``, ``"2.5GB"``, ``"1e9"`` (powers of 1024).

    Raises
    ------
    BudgetError
        If the text is not a positive size.
    """
    if isinstance(text, (int, float)):
        value, unit = float(text), ""
    else:
        m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([KMGT]?)(?:i?B)?\s*", str(text), re.I)
        if m is None:
            raise BudgetError(f"memory size {text!r} is not allowed: expected e.g. 4G, 512M or 2000000000")
        value, unit = float(m.group(1)), m.group(2).upper()
    size = value * _UNITS[unit]
    if not math.isfinite(size) or size < 1 or size > 2**60:
        raise BudgetError(f"memory size {text!r} is not allowed: expected a size between 1 B and 1 EiB")
    return int(size)


def format_size(n: float) -> str:
    """Bytes as a short human text (``"3.2 GiB"``)."""
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def physical_memory() -> int | None:
    """Physical memory of the machine, bytes (None if unknown)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def default_memory_limit() -> int:
    """Default ``--memory-limit``: half the physical memory, at most 8 GiB (4 GiB if unknown)."""
    phys = physical_memory()
    return 4 * 2**30 if phys is None else int(min(8 * 2**30, phys // 2))


def grid_points_upper_bound(resolution: float, margin: float, box: Sequence[Sequence[float]]) -> float:
    """Points of a square grid of step ``resolution`` over a box grown by ``margin``.

    Computed in floating point (no array is built), so any input gives a number (inf for
    absurd ones) instead of an overflow.

    Parameters
    ----------
    resolution, margin : float
        Grid step and margin, rad.
    box : sequence of points
        The region's vertices; their bounding box is used.
    """
    lo = [min(p[i] for p in box) - margin for i in range(2)]
    hi = [max(p[i] for p in box) + margin for i in range(2)]
    n = 1.0
    for a, b in zip(lo, hi, strict=True):
        n *= (b - a) / resolution + 3.0
    return n if math.isfinite(n) else math.inf


def sweep_estimate(
    what: str, flights: float, duration: float, dt: float, batch: int = 8, workers: int = 1
) -> Estimate:
    """Memory of a sweep of ``flights`` flights: the records it keeps plus the batches in flight.

    Parameters
    ----------
    what : str
        Description for the message.
    flights : float
        Number of flights (may be a float upper bound, even inf).
    duration, dt : float
        Flight length and step, s (the histories of a batch are held while it runs).
    batch : int
        Flights simulated at once by one worker.
    workers : int
        Worker processes simulating at once.
    """
    steps = duration / dt
    in_flight = min(flights, batch * workers) * steps * SAMPLE_BYTES
    total = BASE_BYTES * (1 + workers) + flights * FLIGHT_RECORD_BYTES + in_flight
    f = flights if math.isfinite(flights) else float(2**62)
    return Estimate(what, int(min(f, 2**62)), int(min(total, 2**62)))


def flights_estimate(what: str, flights: int, duration: float, dt: float) -> Estimate:
    """Memory of ``flights`` flights run in this process whose histories are all kept.

    Parameters
    ----------
    what : str
        Description for the message.
    flights : int
        Number of flights.
    duration, dt : float
        Flight length and the smallest step or sample time, s.
    """
    total = BASE_BYTES + flights * (duration / dt) * SAMPLE_BYTES
    return Estimate(what, int(flights), int(min(total, 2**62)))


def batch_estimate(what: str, flights: int, samples: int, every: int, width: int) -> Estimate:
    """Memory of one batch of flights flown at once, every recorded sample kept.

    Each flight keeps ``(samples - 1) // every + 2`` recorded samples (the grid and one
    off-grid last sample, as :class:`tiltcas.flight.samples.SeriesRecorder` allocates them)
    of ``width`` numbers, and a few more per sample for its result.

    Parameters
    ----------
    what : str
        Description for the message.
    flights : int
        Flights of the batch.
    samples : int
        Samples of one flight (steps + 1).
    every : int
        Every how many samples one is kept.
    width : int
        Numbers per sample.
    """
    slots = (int(samples) - 1) // int(every) + 2
    total = BASE_BYTES + int(flights) * slots * (int(width) + 4) * 8
    return Estimate(what, int(flights), int(min(total, 2**62)))


def nmpc_estimate(
    horizon: int, n_states: int, n_inputs: int, duration: float, sample_time: float
) -> Estimate:
    """Size of an NMPC problem of ``horizon`` intervals flown for ``duration`` s.

    The variables are ``(horizon + 1) * n_states + horizon * n_inputs`` (multiple shooting);
    the work is ``duration / sample_time`` solves (checked against :data:`MAX_NMPC_STEPS`).
    """
    variables = (horizon + 1) * n_states + horizon * n_inputs
    steps = duration / sample_time
    mem = BASE_BYTES + horizon * NMPC_INTERVAL_BYTES
    est = Estimate(
        f"NMPC of horizon {horizon} ({variables} variables), {steps:.3g} solves per flight",
        0,
        int(min(mem, 2**62)),
        int(variables),
    )
    if not steps <= MAX_NMPC_STEPS:
        raise BudgetError(
            f"{est.what}: more than {MAX_NMPC_STEPS} solves per flight; "
            "shorten --duration or lengthen --sample-time"
        )
    return est


def export_estimate(n_tests: int) -> Estimate:
    """Memory of a C export with ``n_tests`` reference vectors."""
    return Estimate(
        f"C export with {n_tests} reference vectors", 0, int(BASE_BYTES + 4 * n_tests * EXPORT_VECTOR_BYTES)
    )


def check(estimate: Estimate, max_flights: int | None = None, memory_limit: int | None = None) -> Estimate:
    """Refuse work beyond the limits, before it starts.

    Parameters
    ----------
    estimate : Estimate
    max_flights : int, optional
        Largest number of flights (default :data:`DEFAULT_MAX_FLIGHTS`).
    memory_limit : int, optional
        Largest memory, bytes (default :func:`default_memory_limit`).

    Returns
    -------
    Estimate
        The same estimate (so calls can be chained).

    Raises
    ------
    BudgetError
        Naming the estimate, the limit and the option that raises it.
    """
    mf = DEFAULT_MAX_FLIGHTS if max_flights is None else int(max_flights)
    ml = default_memory_limit() if memory_limit is None else int(memory_limit)
    if estimate.flights > mf:
        raise BudgetError(
            f"{estimate.what}: {estimate.flights:.4g} flights would exceed the limit of {mf} "
            "(coarser resolution, fewer cases, or raise --max-flights)"
        )
    if estimate.bytes > ml:
        raise BudgetError(
            f"{estimate.what}: about {format_size(estimate.bytes)} of memory would exceed the limit of "
            f"{format_size(ml)} (smaller problem, or raise --memory-limit)"
        )
    return estimate


def _size_arg(text: str) -> int:
    try:
        return parse_size(text)
    except BudgetError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _count_arg(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    return n


def add_budget_options(parser: argparse.ArgumentParser, flights: bool = True) -> None:
    """Add ``--max-flights`` (if ``flights``) and ``--memory-limit`` to a command.

    They land in ``args.max_flights`` and ``args.memory_limit`` (bytes).
    """
    g = parser.add_argument_group("limits (checked before any work; docs/cli.md)")
    if flights:
        g.add_argument(
            "--max-flights",
            type=_count_arg,
            default=DEFAULT_MAX_FLIGHTS,
            metavar="N",
            help=f"refuse to start more than N flights (default: {DEFAULT_MAX_FLIGHTS})",
        )
    g.add_argument(
        "--memory-limit",
        type=_size_arg,
        default=default_memory_limit(),
        metavar="SIZE",
        help="refuse work whose estimated memory exceeds SIZE, e.g. 4G or 512M "
        f"(default: half the physical memory, at most 8G: {format_size(default_memory_limit())} here)",
    )
