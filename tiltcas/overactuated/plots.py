"""Figures 24-27 of the comparison: attitude, altitude, propeller speeds, tilt angles.

Plotting only (no simulation): each function takes :class:`~.compare.Run` objects and
returns a matplotlib Figure; files are written by :func:`tiltcas.plots.save_figure`.
Columns are the starts, lines (or rows) the controllers.
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from tiltcas.model import OUTPUTS
from tiltcas.overactuated.compare import Run

__all__ = ["fig_attitude", "fig_altitude", "fig_speeds", "fig_tilt"]


def _grid(runs: Sequence[Run]) -> tuple[list[str], list[str]]:
    starts = list(dict.fromkeys(r.start for r in runs))
    ctrls = list(dict.fromkeys(r.controller for r in runs))
    return starts, ctrls


def _pick(runs: Sequence[Run], c: str, s: str) -> Run | None:
    for r in runs:
        if r.controller == c and r.start == s:
            return r
    return None


def _mark(ax, r: Run) -> None:
    v = r.flight.verdict
    if v.t_fail is not None and v.cause not in (None, "not_settled"):
        ax.axvline(v.t_fail, color="k", ls=":", lw=0.8)


def fig_attitude(runs: Sequence[Run]) -> Figure:
    """Fig. 24: phi, theta, psi (rows) per start (columns), one line per controller."""
    starts, ctrls = _grid(runs)
    fig, axes = plt.subplots(3, len(starts), figsize=(5.5 * len(starts), 7), sharex=True, squeeze=False)
    for j, s in enumerate(starts):
        for c in ctrls:
            r = _pick(runs, c, s)
            if r is None:
                continue
            for i in range(3):
                axes[i, j].plot(r.flight.t, r.flight.attitude[:, i], lw=1, label=c)
                _mark(axes[i, j], r)
        for i in range(3):
            axes[i, j].set_ylabel(f"{OUTPUTS[i][2]} [rad]")
            axes[i, j].grid(True, alpha=0.3)
        axes[0, j].set_title(f"start: {s}")
        axes[-1, j].set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle("Fig. 24: attitude history (fixed-step runs)")
    return fig


def fig_altitude(runs: Sequence[Run]) -> Figure:
    """Fig. 25: altitude Z per start, one line per controller."""
    starts, ctrls = _grid(runs)
    fig, axes = plt.subplots(1, len(starts), figsize=(5.5 * len(starts), 3.5), squeeze=False)
    for j, s in enumerate(starts):
        ax = axes[0, j]
        for c in ctrls:
            r = _pick(runs, c, s)
            if r is not None:
                ax.plot(r.flight.t, r.flight.z, lw=1, label=c)
                _mark(ax, r)
        ax.set_title(f"start: {s}")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("Z [m]")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle("Fig. 25: altitude history (fixed-step runs)")
    return fig


def _per_controller(runs: Sequence[Run], key: str, ylabel: str, title: str, zero: bool) -> Figure:
    starts, ctrls = _grid(runs)
    fig, axes = plt.subplots(
        len(ctrls), len(starts), figsize=(5.5 * len(starts), 1.9 * len(ctrls)), sharex=True, squeeze=False
    )
    for i, c in enumerate(ctrls):
        for j, s in enumerate(starts):
            ax = axes[i, j]
            r = _pick(runs, c, s)
            if r is None:
                continue
            data = getattr(r.flight, key)
            sym = r"\varpi" if key == "varpi" else r"\alpha"
            for k in range(4):
                ax.plot(r.flight.t, data[:, k], lw=0.9, label=rf"${sym}_{k + 1}$")
            if zero:
                ax.axhline(0.0, color="k", lw=0.6)
            _mark(ax, r)
            ax.set_title(f"{c} / {s}", fontsize=8)
            ax.set_ylabel(ylabel, fontsize=8)
            ax.grid(True, alpha=0.3)
        axes[i, -1].legend(fontsize=6, loc="right", ncol=2)
    for j in range(len(starts)):
        axes[-1, j].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def fig_speeds(runs: Sequence[Run]) -> Figure:
    """Fig. 26: propeller speeds varpi_1..4, one row per controller."""
    return _per_controller(runs, "varpi", r"$\varpi$ [rad/s]", "Fig. 26: propeller speeds", True)


def fig_tilt(runs: Sequence[Run]) -> Figure:
    """Fig. 27: tilt angles alpha_1..4, one row per controller."""
    return _per_controller(runs, "alpha", r"$\alpha$ [rad]", "Fig. 27: tilt angles", False)
