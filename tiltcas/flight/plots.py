"""Figures from results. No simulation happens inside a plotting function.

Every function takes result objects and a matplotlib ``Axes`` or a file path; labels
come from :data:`tiltcas.model.dynamics.OUTPUTS` so no unit is hard-coded twice. Files are
written through :func:`save_figure` (PNG and, on request, PDF). No backend is chosen
here: a notebook keeps its own, and the ``tiltcas`` command chooses the non-interactive
Agg backend for itself.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

from tiltcas.figures import save_figure  # in this process, or in workers (tiltcas.figures)
from tiltcas.flight.simulator import FlightResult
from tiltcas.model.dynamics import OUTPUTS

__all__ = [
    "plot_attitude",
    "plot_altitude",
    "plot_speeds",
    "save_figure",
    "save_flight",
    "flight_figures",
    "SERIES_STYLES",
    "series_style",
    "coincident_groups",
    "overlap_note",
]


#: Line styles of series that may coincide (propellers 1-4, tilt angles 1-4, controllers):
#: colour, dash pattern and marker all differ, so a line drawn over another stays visible.
SERIES_STYLES: tuple[dict, ...] = (
    {"color": "tab:blue", "ls": "-", "marker": "o"},
    {"color": "tab:orange", "ls": "-", "marker": "s"},
    {"color": "tab:green", "ls": (0, (5, 2)), "marker": "^"},
    {"color": "tab:red", "ls": (0, (5, 2)), "marker": "v"},
    {"color": "tab:purple", "ls": (0, (1, 1.5)), "marker": "D"},
    {"color": "tab:brown", "ls": (0, (3, 1, 1, 1)), "marker": "P"},
    {"color": "tab:pink", "ls": (0, (6, 1.5, 1, 1.5, 1, 1.5)), "marker": "X"},
    {"color": "tab:olive", "ls": "-", "marker": "*"},
    {"color": "tab:cyan", "ls": (0, (2, 2)), "marker": "h"},
)
#: Two series "coincide" on a plot when they differ by less than this fraction of the
#: panel's data range (about a line width at the report's size).
COINCIDENCE_FRACTION: float = 0.01


def series_style(k: int, n_points: int, n_markers: int = 8, n_series: int = 4) -> dict:
    """Keyword arguments of ``ax.plot`` for the k-th of several series that may coincide.

    The markers of series k are shifted by k / n_series of their spacing, so the markers
    of coinciding lines sit side by side instead of on top of each other.

    Parameters
    ----------
    k : int
        Index of the series.
    n_points : int
        Number of samples of the series.
    n_markers : int
        Markers per line.
    n_series : int
        Number of series drawn on the axes.

    Returns
    -------
    dict
    """
    style = dict(SERIES_STYLES[k % len(SERIES_STYLES)])
    every = max(1, n_points // n_markers)
    offset = min(n_points - 1, (k % max(n_series, 1)) * every // max(n_series, 1)) if n_points else 0
    style.update(markevery=(max(offset, 0), every), ms=4, lw=1.2, mfc="none")
    return style


def coincident_groups(
    series: dict[str, np.ndarray], fraction: float = COINCIDENCE_FRACTION
) -> list[tuple[list[str], float]]:
    """Groups of series that a reader cannot tell apart, with their largest difference.

    Parameters
    ----------
    series : dict of str to ndarray
        Label to samples (all of one length, on one time grid; NaN ignored).
    fraction : float
        Series closer than ``fraction`` of the data range of all series coincide.

    Returns
    -------
    list of (list of str, float)
        Each group (two labels or more) and the largest absolute difference inside it.
    """
    labels = list(series)
    if not labels:
        return []
    values = [np.asarray(series[k], dtype=float) for k in labels]
    finite = np.concatenate([v[np.isfinite(v)] for v in values]) if values else np.array([])
    span = float(finite.max() - finite.min()) if finite.size else 0.0
    tol = fraction * span if span > 0 else np.inf
    groups: list[tuple[list[str], float]] = []
    used: set[int] = set()
    for i, vi in enumerate(values):
        if i in used:
            continue
        members, worst = [i], 0.0
        for j in range(i + 1, len(values)):
            vj = values[j]
            if j in used or vj.shape != vi.shape:
                continue
            d = np.abs(vi - vj)
            d = d[np.isfinite(d)]
            diff = float(d.max()) if d.size else 0.0
            if diff < tol:
                members.append(j)
                worst = max(worst, diff)
        if len(members) > 1:
            used.update(members)
            groups.append(([labels[m] for m in members], worst))
    return groups


def overlap_note(groups: Sequence[tuple[Sequence[str], float]], unit: str) -> str:
    """Text of a legend note naming the coinciding series (empty if none).

    Parameters
    ----------
    groups : sequence of (labels, max difference)
        From :func:`coincident_groups`.
    unit : str
        Unit of the differences.

    Returns
    -------
    str
    """
    if not groups:
        return ""
    lines = [f"{' and '.join(g)} overlap (max diff {d:.2g} {unit})" for g, d in groups]
    return "\n".join(lines)


def _mark_failure(ax: Axes, result: FlightResult) -> None:
    v = result.verdict
    if v.t_fail is not None and v.cause not in (None, "not_settled"):
        ax.axvline(v.t_fail, color="k", ls=":", lw=1, label=f"{v.cause} at t = {v.t_fail:.3g} s")


def _legend_right(ax: Axes, note: str = "", fontsize: float = 8) -> None:
    """Legend beside the axes (it hides no data), the overlap note as its title."""
    leg = ax.legend(
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        borderaxespad=0.0,
        fontsize=fontsize,
        title=note or None,
        title_fontsize=fontsize - 1,
    )
    leg._legend_box.align = "left"  # noqa: SLF001 - left-align the multi-line note


def plot_attitude(result: FlightResult, ax: Axes, label_prefix: str = "") -> Axes:
    """Attitude history (phi, theta, psi), as Figs. 14 and 17."""
    series = {}
    for i, (_name, _unit, tex) in enumerate(OUTPUTS[:3]):
        lab = f"{label_prefix}{tex}"
        ax.plot(result.t, result.attitude[:, i], label=lab, **series_style(i, len(result.t), n_series=3))
        series[lab] = result.attitude[:, i]
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"attitude [{OUTPUTS[0][1]}]")
    ax.grid(True, alpha=0.3)
    _mark_failure(ax, result)
    _legend_right(ax, overlap_note(coincident_groups(series), OUTPUTS[0][1]))
    return ax


def plot_altitude(result: FlightResult, ax: Axes, label: str | None = None) -> Axes:
    """Altitude history Z, as Figs. 15 and 18."""
    name, unit, tex = OUTPUTS[3]
    ax.plot(result.t, result.z, label=label or tex, **series_style(0, len(result.t), n_series=2))
    ax.plot(result.t, result.reference[:, 3], "k--", lw=0.8, label=f"{tex}$_r$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{name} [{unit}]")
    ax.grid(True, alpha=0.3)
    _mark_failure(ax, result)
    groups = coincident_groups({label or tex: result.z, f"{tex}$_r$": result.reference[:, 3]})
    _legend_right(ax, overlap_note(groups, unit))
    return ax


def plot_speeds(result: FlightResult, ax: Axes) -> Axes:
    """Propeller-speed histories varpi_1..4, as Figs. 16 and 19 (zero line drawn).

    Propellers whose speeds coincide (in Gait 1, varpi_1 with varpi_3 and varpi_2 with
    varpi_4) are drawn with different dashes and staggered markers and named in the
    legend's note with their largest difference.
    """
    series = {}
    for i in range(4):
        lab = rf"$\varpi_{i + 1}$"
        ax.plot(result.t, result.varpi[:, i], label=lab, **series_style(i, len(result.t)))
        series[lab] = result.varpi[:, i]
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\varpi$ [rad/s]")
    ax.grid(True, alpha=0.3)
    _mark_failure(ax, result)
    _legend_right(ax, overlap_note(coincident_groups(series), "rad/s"))
    return ax


def _title(result: FlightResult) -> str:
    g = ", ".join(f"{a:g}" for a in result.gait)
    return f"gait ({g}): {result.verdict.label}" + (
        f" ({result.verdict.cause})" if result.verdict.cause else ""
    )


def save_flight(result: FlightResult, path: str | Path) -> list[Path]:
    """One figure with the attitude, altitude and speed histories of a flight.

    Parameters
    ----------
    result : FlightResult
    path : str or Path
        Output file; the format follows its suffix (``.png`` if none).

    Returns
    -------
    list of Path
    """
    path = Path(path)
    fig, axes = plt.subplots(3, 1, figsize=(8.5, 8), sharex=True, layout="constrained")
    plot_attitude(result, axes[0])
    plot_altitude(result, axes[1])
    plot_speeds(result, axes[2])
    axes[0].set_title(_title(result))
    fmt = path.suffix.lstrip(".") or "png"
    return save_figure(fig, path, (fmt,))


def flight_figures(
    result: FlightResult,
    numbers: Sequence[int],
    out: str | Path,
    name: str,
    formats: Iterable[str] = ("png", "pdf"),
) -> list[Path]:
    """The paper's three figures of one flight (attitude, altitude, speeds).

    Parameters
    ----------
    result : FlightResult
    numbers : sequence of 3 int
        Figure numbers (e.g. 14, 15, 16).
    out : str or Path
        Output directory.
    name : str
        Name of the flight for the titles (e.g. "Gait 1").
    formats : iterable of str
        File formats.

    Returns
    -------
    list of Path
    """
    out = Path(out)
    written: list[Path] = []
    kinds = (("attitude", plot_attitude), ("altitude", plot_altitude), ("speeds", plot_speeds))
    for num, (kind, fn) in zip(numbers, kinds, strict=True):
        fig, ax = plt.subplots(figsize=(7.6, 3.6), layout="constrained")
        fn(result, ax)
        ax.set_title(f"Fig. {num}: {kind} history of {name}\n{_title(result)}", fontsize=9)
        written += save_figure(fig, out / f"fig{num:02d}_{kind}", formats)
    return written


def finite_range(values: np.ndarray) -> tuple[float, float]:
    """Min and max of the finite entries (for axis limits)."""
    v = np.asarray(values)[np.isfinite(values)]
    return (float(v.min()), float(v.max())) if v.size else (0.0, 1.0)
