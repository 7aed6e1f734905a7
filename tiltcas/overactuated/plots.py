"""Figures 24-27 of the comparison: attitude, altitude, propeller speeds, tilt angles.

Plotting only (no simulation): each function takes :class:`~.compare.Run` objects and
returns a matplotlib Figure; files are written by :func:`tiltcas.flight.plots.save_figure`.
Columns are the starts, lines (or rows) the controllers. Controllers appear under the
human labels of :data:`CONTROLLER_LABELS`; lines that coincide are drawn with distinct
dashes and markers and named in a note; legends sit outside the axes.
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from tiltcas.flight.plots import coincident_groups, series_style
from tiltcas.model.dynamics import OUTPUTS
from tiltcas.overactuated.compare import Run
from tiltcas.overactuated.controllers import controller

__all__ = [
    "fig_attitude",
    "fig_altitude",
    "fig_speeds",
    "fig_tilt",
    "CONTROLLER_LABELS",
    "controller_label",
    "TILT_LINEAR_RANGE",
    "NO_MOTION",
]

#: The one mapping from controller names (:data:`~.controllers.CONTROLLERS`) to the
#: labels a reader sees in Figs. 24-27.
CONTROLLER_LABELS: dict[str, str] = {
    "gait1": "gait FL, Gait 1",
    "gait2": "gait FL, Gait 2",
    "oafl": "OA-FL, position-attitude (authors')",
    "oafl_attalt": "OA-FL, attitude-altitude, authors' gains",
    "oafl_attalt_gait_gains": "OA-FL, attitude-altitude, gait gains",
    "oafl_qp": "OA-FL, QP allocation (OSQP)",
    "nmpc": "NMPC (RTI)",
    "nmpc_rti_osqp": "NMPC (RTI, OSQP)",
    "nmpc_sqp": "NMPC (SQP)",
    "nmpc_ipopt": "NMPC (Ipopt)",
}
#: A row of Fig. 27 whose tilts leave +-TILT_LINEAR_RANGE rad gets a symlog axis, linear
#: within that range and logarithmic beyond, so a runaway to thousands of radians and the
#: motion before it are both legible.
TILT_LINEAR_RANGE: float = 1.0
#: A tilt history whose largest excursion |alpha - alpha(0)| stays below this (rad) is
#: shown as text ("no motion"), not drawn: plotted at full scale it would be float noise.
NO_MOTION: float = 1e-9


def controller_label(name: str) -> str:
    """Human label of a controller (the code name if it has none)."""
    return CONTROLLER_LABELS.get(name, name)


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


def _common_grid(series: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, np.ndarray]:
    """Series resampled on one time grid, NaN after a flight stopped."""
    series = {k: v for k, v in series.items() if len(v[0]) > 1}
    if not series:
        return {}
    t_end = max(float(t[-1]) for t, _ in series.values())
    n = max(len(t) for t, _ in series.values())
    grid = np.linspace(0.0, t_end, min(n, 2000))
    return {k: np.where(grid <= t[-1], np.interp(grid, t, y), np.nan) for k, (t, y) in series.items()}


def _overlap_lines(series: dict[str, tuple[np.ndarray, np.ndarray]], where: str, unit: str) -> list[str]:
    groups = coincident_groups(_common_grid(series))
    return [f"{where}: {' = '.join(g)} (max diff {d:.2g} {unit})" for g, d in groups]


def _merge_notes(notes: Sequence[str]) -> list[str]:
    """One line per overlap pattern: the panels where it occurs and its largest difference."""
    by_pattern: dict[str, tuple[list[str], float, str]] = {}
    for n in notes:
        where, what = n.split(": ", 1)
        pattern, diff = what.rsplit(" (max diff ", 1)
        value, unit = diff.rstrip(")").split(" ", 1)
        places, worst, _ = by_pattern.get(pattern, ([], 0.0, unit))
        by_pattern[pattern] = ([*places, where], max(worst, float(value)), unit)
    lines = []
    for pattern, (places, worst, unit) in by_pattern.items():
        at = places[0] if len(places) == 1 else f"{len(places)} panels"
        lines.append(f"{pattern}: {at} (max diff {worst:.2g} {unit})")
    return lines


def _footnote(fig: Figure, lines: Sequence[str], extra: Sequence[str] = ()) -> None:
    text = list(extra)
    if lines:
        text += ["Overlapping lines (drawn with distinct dashes and markers):", *lines]
    if text:
        fig.text(0.01, 0.0, "\n".join(text), fontsize=7, ha="left", va="top", wrap=False)


def _controller_handles(ctrls: Sequence[str]) -> list:
    return [
        plt.Line2D(
            [],
            [],
            **{**series_style(k, 1, n_series=len(ctrls)), "markevery": None},
            label=controller_label(c),
        )
        for k, c in enumerate(ctrls)
    ]


def fig_attitude(runs: Sequence[Run]) -> Figure:
    """Fig. 24: phi, theta, psi (rows) per start (columns), one line per controller."""
    starts, ctrls = _grid(runs)
    fig, axes = plt.subplots(
        3,
        len(starts),
        figsize=(5.0 * len(starts) + 2.8, 7.5),
        sharex=True,
        squeeze=False,
        layout="constrained",
    )
    notes: list[str] = []
    for j, s in enumerate(starts):
        for i in range(3):
            ax = axes[i, j]
            series = {}
            for k, c in enumerate(ctrls):
                r = _pick(runs, c, s)
                if r is None:
                    continue
                f = r.flight
                ax.plot(f.t, f.attitude[:, i], **series_style(k, len(f.t), n_series=len(ctrls)))
                series[controller_label(c)] = (f.t, f.attitude[:, i])
                _mark(ax, r)
            ax.set_ylabel(f"{OUTPUTS[i][2]} [{OUTPUTS[i][1]}]")
            ax.grid(True, alpha=0.3)
            notes += _overlap_lines(series, f"{s} start, {OUTPUTS[i][0]}", OUTPUTS[i][1])
        axes[0, j].set_title(f"start: {s}")
        axes[-1, j].set_xlabel("t [s]")
    handles = _controller_handles(ctrls)
    handles.append(plt.Line2D([], [], color="k", ls=":", lw=0.8, label="stability event"))
    fig.legend(handles=handles, loc="outside right upper", fontsize=8)
    fig.suptitle("Fig. 24: attitude history (fixed-step runs)")
    _footnote(fig, _merge_notes(notes))
    return fig


def fig_altitude(runs: Sequence[Run]) -> Figure:
    """Fig. 25: altitude Z per start, one line per controller."""
    starts, ctrls = _grid(runs)
    fig, axes = plt.subplots(
        1, len(starts), figsize=(5.0 * len(starts) + 2.8, 3.8), squeeze=False, layout="constrained"
    )
    notes: list[str] = []
    for j, s in enumerate(starts):
        ax = axes[0, j]
        series = {}
        for k, c in enumerate(ctrls):
            r = _pick(runs, c, s)
            if r is not None:
                f = r.flight
                ax.plot(f.t, f.z, **series_style(k, len(f.t), n_series=len(ctrls)))
                series[controller_label(c)] = (f.t, f.z)
                _mark(ax, r)
        ax.set_title(f"start: {s}")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{OUTPUTS[3][0]} [{OUTPUTS[3][1]}]")
        ax.grid(True, alpha=0.3)
        notes += _overlap_lines(series, f"{s} start", OUTPUTS[3][1])
    handles = _controller_handles(ctrls)
    handles.append(plt.Line2D([], [], color="k", ls=":", lw=0.8, label="stability event"))
    fig.legend(handles=handles, loc="outside right upper", fontsize=8)
    fig.suptitle("Fig. 25: altitude history (fixed-step runs)")
    _footnote(fig, _merge_notes(notes))
    return fig


def _quad_legend(fig: Figure, sym: str) -> None:
    handles = [
        plt.Line2D([], [], **{**series_style(k, 1), "markevery": None}, label=rf"${sym}_{k + 1}$")
        for k in range(4)
    ]
    handles.append(plt.Line2D([], [], color="k", ls=":", lw=0.8, label="stability event"))
    fig.legend(handles=handles, loc="outside right upper", fontsize=8)


def _draw_quad(ax: Axes, t: np.ndarray, data: np.ndarray, sym: str) -> dict[str, tuple]:
    series = {}
    for k in range(4):
        ax.plot(t, data[:, k], **series_style(k, len(t)))
        series[rf"${sym}_{k + 1}$"] = (t, data[:, k])
    return series


def fig_speeds(runs: Sequence[Run]) -> Figure:
    """Fig. 26: propeller speeds varpi_1..4, one row per controller."""
    starts, ctrls = _grid(runs)
    fig, axes = plt.subplots(
        len(ctrls),
        len(starts),
        figsize=(4.8 * len(starts) + 1.6, 1.9 * len(ctrls) + 1.0),
        sharex=True,
        squeeze=False,
        layout="constrained",
    )
    notes: list[str] = []
    for i, c in enumerate(ctrls):
        for j, s in enumerate(starts):
            ax = axes[i, j]
            r = _pick(runs, c, s)
            if r is None:
                ax.set_axis_off()
                continue
            series = _draw_quad(ax, r.flight.t, r.flight.varpi, r"\varpi")
            ax.axhline(0.0, color="k", lw=0.6)
            _mark(ax, r)
            ax.set_title(f"{controller_label(c)}, {s} start", fontsize=8)
            ax.set_ylabel(r"$\varpi$ [rad/s]", fontsize=8)
            ax.grid(True, alpha=0.3)
            notes += _overlap_lines(series, f"{controller_label(c)}, {s} start", "rad/s")
    for j in range(len(starts)):
        axes[-1, j].set_xlabel("t [s]")
    _quad_legend(fig, r"\varpi")
    fig.suptitle("Fig. 26: propeller speeds")
    _footnote(fig, _merge_notes(notes))
    return fig


def fig_tilt(runs: Sequence[Run]) -> Figure:
    """Fig. 27: tilt angles alpha_1..4 of the controllers that move them.

    One row per controller that commands the tilt (the gait FL flies fixed tilts and is
    named in the footnote, not drawn). A panel whose tilts stay within :data:`NO_MOTION`
    of their start shows the text "no motion (max |alpha - alpha0| = ... rad)" instead of
    the float noise. The two starts of a row share one y-range; a row whose tilts leave
    +-:data:`TILT_LINEAR_RANGE` (a runaway to thousands of radians) gets a symlog axis,
    linear inside that range and logarithmic beyond, and its peak in the panel title.
    """
    starts, ctrls = _grid(runs)
    fixed = [c for c in ctrls if controller(c).family == "gait"]  # no tilt to draw
    rows = [c for c in ctrls if c not in fixed] or ctrls
    fig, axes = plt.subplots(
        len(rows),
        len(starts),
        figsize=(4.8 * len(starts) + 1.6, 1.9 * len(rows) + 1.4),
        sharex=True,
        squeeze=False,
        layout="constrained",
    )
    notes: list[str] = []
    for i, c in enumerate(rows):
        flown = [r for r in (_pick(runs, c, s) for s in starts) if r is not None and len(r.flight.alpha)]
        peak = max([float(np.nanmax(np.abs(r.flight.alpha))) for r in flown] + [1e-3])
        log = peak > TILT_LINEAR_RANGE
        for j, s in enumerate(starts):
            ax = axes[i, j]
            ax.set_ylabel(r"$\alpha$ [rad]", fontsize=8)
            ax.grid(True, alpha=0.3)
            r = _pick(runs, c, s)
            title = f"{controller_label(c)}, {s} start"
            if r is None or not len(r.flight.alpha):
                ax.set_title(title, fontsize=8)
                ax.text(0.5, 0.5, "not flown", transform=ax.transAxes, ha="center", va="center", fontsize=8)
                continue
            f = r.flight
            if log:
                ax.set_yscale("symlog", linthresh=TILT_LINEAR_RANGE, linscale=1.5)
                ax.axhspan(-TILT_LINEAR_RANGE, TILT_LINEAR_RANGE, color="0.92", zorder=0)
            ax.set_ylim(-1.15 * peak, 1.15 * peak)
            ax.set_xlim(0.0, float(f.t[-1]) if len(f.t) > 1 else 1.0)
            exc = float(np.nanmax(np.abs(f.alpha - f.alpha[0])))
            if exc < NO_MOTION:
                a0 = ", ".join(f"{(v if abs(v) > 5e-7 else 0.0):.3g}" for v in f.alpha[0])
                ax.set_title(title, fontsize=8)
                ax.text(
                    0.5,
                    0.5,
                    f"no motion (max |alpha - alpha0| = {exc:.1g} rad)\nalpha = ({a0}) rad throughout",
                    transform=ax.transAxes,
                    ha="center",
                    va="center",
                    fontsize=8,
                )
                continue
            series = _draw_quad(ax, f.t, f.alpha, r"\alpha")
            _mark(ax, r)
            top = float(np.nanmax(np.abs(f.alpha)))
            if log:
                lin = f"{TILT_LINEAR_RANGE:g}"
                title += f"\nmax |alpha| = {top:.3g} rad; log scale beyond +-{lin} rad (shaded: linear)"
            ax.set_title(title, fontsize=8)
            notes += _overlap_lines(series, f"{controller_label(c)}, {s} start", "rad")
    for j in range(len(starts)):
        axes[-1, j].set_xlabel("t [s]")
    _quad_legend(fig, r"\alpha")
    fig.suptitle("Fig. 27: tilt angles of the controllers that command them")
    extra = []
    if fixed and len(rows) < len(ctrls):
        names = ", ".join(controller_label(c) for c in fixed)
        extra.append(f"Not drawn: {names} (tilt angles fixed by design: the gait).")
    _footnote(fig, _merge_notes(notes), extra)
    return fig
