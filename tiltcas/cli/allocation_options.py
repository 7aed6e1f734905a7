"""CLI options of the allocation stage (``--allocation exact|cbf-qp`` and its bounds).

Shared by the commands that fly the gait FL (``simulate``, ``explore``, ``atlas``,
``compare``); defaults and help come from :class:`tiltcas.allocation.cbf_qp.CbfLimits`. See
``docs/allocation.md``.
"""

from __future__ import annotations

import argparse

from tiltcas.cli.common import finite_float

__all__ = ["add_allocation_options", "limits_from_args", "sweep_allocation_block"]


def add_allocation_options(parser: argparse.ArgumentParser) -> None:
    """``--allocation``, ``--varpi-bounds VMIN VMAX``, ``--u-max A``, ``--cbf-gamma G``."""
    from tiltcas.allocation.cbf_qp import ALLOCATIONS, CbfLimits

    d = CbfLimits()
    group = parser.add_argument_group("allocation (docs/allocation.md)")
    group.add_argument(
        "--allocation",
        choices=ALLOCATIONS,
        default="exact",
        help="exact: U = Delta^-1 (v - Ma), Eq. (13); cbf-qp: the QP safety filter that keeps "
        "s_i varpi_i in the bounds (rk4 only) (default: exact)",
    )
    group.add_argument(
        "--varpi-bounds",
        nargs=2,
        type=finite_float,
        metavar=("VMIN", "VMAX"),
        default=[d.varpi_min, d.varpi_max],
        help=f"cbf-qp: bounds of s_i varpi_i, rad/s (default: {d.varpi_min:g} {d.varpi_max:g})",
    )
    group.add_argument(
        "--u-max",
        type=finite_float,
        metavar="A",
        default=d.u_max,
        help=f"cbf-qp: bound of |U_i| = |d varpi_i/dt|, rad/s^2 (default: {d.u_max:g})",
    )
    group.add_argument(
        "--cbf-gamma",
        type=finite_float,
        metavar="G",
        default=d.gamma,
        help=f"cbf-qp: rate gamma of the barrier conditions h' + gamma h >= 0, 1/s (default: {d.gamma:g})",
    )


def limits_from_args(args: argparse.Namespace):
    """The :class:`~tiltcas.allocation.cbf_qp.CbfLimits` of the options (validated: bad bounds raise)."""
    from tiltcas.allocation.cbf_qp import CbfLimits

    vmin, vmax = args.varpi_bounds
    return CbfLimits(varpi_min=vmin, varpi_max=vmax, u_max=args.u_max, gamma=args.cbf_gamma)


def sweep_allocation_block(runner) -> dict:
    """The ``allocation`` block of a sweep's JSON (``explore``, ``atlas``); empty for ``exact``.

    A sweep keeps one :class:`~tiltcas.sweep.explore.Outcome` per gait (what the store holds), not
    the per-step statistics of ``simulate``'s block; so the sweep's block aggregates the
    verdicts of every gait the sweep judged: how many, how many ended by
    ``allocation_failure``, and the count of each cause.

    Parameters
    ----------
    runner : tiltcas.sweep.executors.Runner
        The sweep's runner, after the sweep.

    Returns
    -------
    dict
        ``{}`` or ``{"allocation": {...}}``.
    """
    config = runner.config
    if config.allocation == "exact":
        return {}
    outcomes = list(runner._memory.values())  # every gait judged (computed or from the store)
    causes: dict[str, int] = {}
    for o in outcomes:
        key = "stable" if o.stable else str(o.cause)
        causes[key] = causes.get(key, 0) + 1
    return {
        "allocation": {
            "allocation": config.allocation,
            "limits": config.limits.to_dict(),
            "flights": len(outcomes),
            "allocation_failures": causes.get("allocation_failure", 0),
            "causes": dict(sorted(causes.items())),
            "per_flight_statistics": "simulate --allocation cbf-qp --json (a sweep stores verdicts only)",
        }
    }
