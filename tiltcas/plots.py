"""Figures from results. No simulation happens inside a plotting function.

Every function takes result objects and a matplotlib ``Axes`` or a file path; labels
come from :data:`tiltcas.model.OUTPUTS` so no unit is hard-coded twice. Files are
written through :func:`save_figure` (PNG and, on request, PDF), with the
non-interactive Agg backend.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from tiltcas.model import OUTPUTS  # noqa: E402
from tiltcas.simulate import FlightResult  # noqa: E402

__all__ = [
    "plot_attitude",
    "plot_altitude",
    "plot_speeds",
    "save_figure",
    "save_flight",
    "flight_figures",
]


def _mark_failure(ax: Axes, result: FlightResult) -> None:
    v = result.verdict
    if v.t_fail is not None and v.cause not in (None, "not_settled"):
        ax.axvline(v.t_fail, color="k", ls=":", lw=1)
        ax.annotate(
            v.cause,
            (v.t_fail, 0.97),
            xycoords=("data", "axes fraction"),
            ha="right",
            va="top",
            fontsize=8,
            rotation=90,
        )


def plot_attitude(result: FlightResult, ax: Axes, label_prefix: str = "") -> Axes:
    """Attitude history (phi, theta, psi), as Figs. 14 and 17."""
    for i, (_name, _unit, tex) in enumerate(OUTPUTS[:3]):
        ax.plot(result.t, result.attitude[:, i], label=f"{label_prefix}{tex}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"attitude [{OUTPUTS[0][1]}]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    _mark_failure(ax, result)
    return ax


def plot_altitude(result: FlightResult, ax: Axes, label: str | None = None) -> Axes:
    """Altitude history Z, as Figs. 15 and 18."""
    name, unit, tex = OUTPUTS[3]
    ax.plot(result.t, result.z, label=label or tex)
    ax.plot(result.t, result.reference[:, 3], "k--", lw=0.8, label=f"{tex}$_r$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{name} [{unit}]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    _mark_failure(ax, result)
    return ax


def plot_speeds(result: FlightResult, ax: Axes) -> Axes:
    """Propeller-speed histories varpi_1..4, as Figs. 16 and 19 (zero line drawn)."""
    for i in range(4):
        ax.plot(result.t, result.varpi[:, i], label=rf"$\varpi_{i + 1}$")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\varpi$ [rad/s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8, ncol=2)
    _mark_failure(ax, result)
    return ax


def save_figure(fig: Figure, path: str | Path, formats: Iterable[str] = ("png",)) -> list[Path]:
    """Save a figure under ``path`` (suffix replaced per format) and close it.

    Parameters
    ----------
    fig : Figure
    path : str or Path
        Target; its suffix is replaced by each format.
    formats : iterable of str
        e.g. ``("png", "pdf")``.

    Returns
    -------
    list of Path
        The files written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for fmt in formats:
        target = path.with_suffix("." + fmt)
        fig.savefig(target, dpi=130, bbox_inches="tight")
        written.append(target)
    plt.close(fig)
    return written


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
    fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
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
        fig, ax = plt.subplots(figsize=(6.4, 3.6))
        fn(result, ax)
        ax.set_title(f"Fig. {num}: {kind} history of {name} - {_title(result)}", fontsize=9)
        written += save_figure(fig, out / f"fig{num:02d}_{kind}", formats)
    return written


def finite_range(values: np.ndarray) -> tuple[float, float]:
    """Min and max of the finite entries (for axis limits)."""
    v = np.asarray(values)[np.isfinite(values)]
    return (float(v.min()), float(v.max())) if v.size else (0.0, 1.0)
