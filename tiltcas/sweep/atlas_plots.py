"""Figures and the CSV of the gait atlases over region (22): Figs. 20-23 and the robust atlas.

:func:`atlas_figure` colours each grid gait of :func:`tiltcas.sweep.atlas.atlas` by its
verdict or cause, with region (22), the Section 6.2 triangle, the alpha2M end points of
Eq. (26), the singular curves of Condition (19) and the trim boundary;
:func:`robust_figure` colours each gait of :func:`tiltcas.sweep.robust.robust_atlas` by
the fraction of variants stable; :func:`write_atlas_csv` writes one row per grid gait.
No flight happens here.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from tiltcas.conditions.families import REGION_22, TRIANGLE_62, Case
from tiltcas.sweep.atlas import AtlasCase, check_triangle
from tiltcas.sweep.explore import Exploration
from tiltcas.sweep.robust import RobustCase

__all__ = ["CAUSE_COLOURS", "atlas_figure", "robust_figure", "write_atlas_csv"]

#: Colour of each cell by verdict / cause.
CAUSE_COLOURS: dict[str, str] = {
    "stable": "#2ca02c",
    "not_settled": "#f2d33c",
    "sign_change": "#d62728",
    "propeller_zero": "#ff7f0e",
    "attitude_limit": "#9467bd",
    "diverged": "#7f7f7f",
    "delta_ill_conditioned": "#000000",
    "not_finite": "#8c564b",
    "integrator_failure": "#e377c2",
    "allocation_failure": "#bcbd22",
    "start_failed": "#dddddd",
    "simulation_error": "#17becf",
}


# --------------------------------------------------------------------------- overlays
# The overlays depend on the case and the window only, not on the sweep's configuration:
# a stage that draws several configurations over the same cases (the admissible stage's
# five) computes each once (they were a third of that stage's time in this process).
@lru_cache(maxsize=64)
def _singular_curves(case: Case, window: tuple[float, float], n: int = 241) -> tuple[np.ndarray, ...]:
    """Zero curves of Condition (19) for the case, if :mod:`tiltcas.conditions.regions` provides them."""
    try:
        from tiltcas.conditions.regions import case_slice_of, zero_curves
    except ImportError:
        return ()
    curves = zero_curves(case_slice_of(case), window, n=n)
    for c in curves:
        c.setflags(write=False)
    return tuple(curves)


@lru_cache(maxsize=64)
def _trim_margin(case: Case, window: tuple[float, float], n: int = 161):
    """Trim margin over the window from :mod:`tiltcas.conditions.trim` (its zero level is the boundary).

    Only the axes and the margin are kept (read-only arrays, shared by the callers).
    """
    try:
        from tiltcas.conditions.trim import trim_region
    except ImportError:
        return None
    t = trim_region(case, n=n, window=window)
    for a in (t.alpha2, t.alpha4, t.margin):
        a.setflags(write=False)
    return SimpleNamespace(alpha2=t.alpha2, alpha4=t.alpha4, margin=t.margin)


# --------------------------------------------------------------------------- figures
def _grid_image(result: AtlasCase) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    r = result.resolution
    idx = np.round(result.points / r).astype(int)
    lo, hi = idx.min(axis=0), idx.max(axis=0)
    names = list(CAUSE_COLOURS)
    img = np.full((hi[1] - lo[1] + 1, hi[0] - lo[0] + 1), np.nan)
    for (i, j), c in zip(idx - lo, result.causes, strict=True):
        img[j, i] = names.index(c) if c in names else names.index("simulation_error")
    x = (np.arange(lo[0], hi[0] + 2) - 0.5) * r
    y = (np.arange(lo[1], hi[1] + 2) - 0.5) * r
    return x, y, img, names


def atlas_figure(
    results: Sequence[AtlasCase],
    path: str | Path,
    title: str,
    explorations: Sequence[Exploration] = (),
    formats: Sequence[str] = ("png", "pdf"),
    overlay_points: int = 161,
) -> list[Path]:
    """One figure, a panel per case: each grid gait coloured by verdict or cause (Figs. 20-23).

    Drawn on the same axes: region (22) (dashed), the Section 6.2 triangle (blue), the
    alpha2M end points of Eq. (26) (white diamonds), the singular curves of
    Condition (19) (black) and the trim-feasible boundary (cyan) when available.

    Parameters
    ----------
    results : sequence of AtlasCase
        One per panel.
    path : str or Path
        Output file (suffix replaced by each format).
    title : str
        Figure title.
    explorations : sequence of Exploration
        End points to mark (matched to the panels by case).
    formats : sequence of str
        File formats.
    overlay_points : int
        Grid points per axis of the singular curves and the trim boundary.

    Returns
    -------
    list of Path
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from tiltcas.flight.plots import save_figure

    n = len(results)
    ncol = min(n, 3)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(
        nrow, ncol, figsize=(4.2 * ncol, 4.1 * nrow + 1.0), squeeze=False, layout="constrained"
    )
    used: set[str] = set()
    names = list(CAUSE_COLOURS)
    cmap = ListedColormap([CAUSE_COLOURS[k] for k in names])
    for ax, res in zip(axes.flat, results, strict=False):
        x, y, img, _ = _grid_image(res)
        # rasterized: in the PDF the grid is one image (a vector quad per cell made the
        # PDF most of the figure's time); the axes, curves and text stay vectors
        ax.pcolormesh(
            x, y, np.ma.masked_invalid(img), cmap=cmap, vmin=-0.5, vmax=len(names) - 0.5, rasterized=True
        )
        used.update(res.causes)
        window = (float(min(x[0], y[0])), float(max(x[-1], y[-1])))
        for curve in _singular_curves(res.case, window, int(1.5 * overlay_points)):
            ax.plot(curve[:, 0], curve[:, 1], "k-", lw=1.0)
        trim = _trim_margin(res.case, window, overlay_points)
        if trim is not None and np.nanmin(trim.margin) < 0 < np.nanmax(trim.margin):
            ax.contour(trim.alpha2, trim.alpha4, trim.margin, levels=[0.0], colors="c", linewidths=1.4)
        for tri, style in ((REGION_22, "k--"), (TRIANGLE_62, "b-")):
            t = np.array([*tri, tri[0]])
            ax.plot(t[:, 0], t[:, 1], style, lw=1.2)
        for e in explorations:
            if e.case == res.case and e.alpha2M is not None:
                ax.plot([0, e.alpha2M], [0, e.alpha4M], "w-", lw=0.8)
                ax.plot(e.alpha2M, e.alpha4M, "wD", ms=5, mec="k")
        chk = check_triangle(res)
        ax.set_title(
            f"({res.case.alpha1:g}, {res.case.alpha3:g}): {chk.n_stable}/{chk.n_points} "
            "stable in the 6.2 triangle",
            fontsize=9,
        )
        ax.set_xlim(window)
        ax.set_ylim(window)
        ax.set_aspect("equal")
        ax.set_xlabel(r"$\alpha_2$ [rad]")
        ax.set_ylabel(r"$\alpha_4$ [rad]")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    handles = [Patch(color=CAUSE_COLOURS[k], label=k) for k in names if k in used]
    handles += [
        plt.Line2D([], [], color="k", ls="--", label="region (22)"),
        plt.Line2D([], [], color="b", label="Section 6.2 triangle"),
        plt.Line2D([], [], color="k", label="Condition (19) = 0"),
        plt.Line2D([], [], color="c", label="trim feasibility boundary"),
        plt.Line2D([], [], marker="D", color="w", mec="k", ls="", label=r"$\alpha_{2M}$, Eq. (26)"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5), fontsize=8)
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path, formats)


# --------------------------------------------------------------------------- data
def write_atlas_csv(path: Path, results: Sequence[AtlasCase]) -> Path:
    """One row per grid gait: case, (alpha2, alpha4), verdict, cause, propeller, t_fail, detail."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "family",
                "alpha1",
                "alpha3",
                "alpha2",
                "alpha4",
                "stable",
                "cause",
                "propeller",
                "t_fail",
                "detail",
            ]
        )
        for res in results:
            for (a2, a4), o in zip(res.points, res.outcomes, strict=True):
                w.writerow(
                    [
                        res.case.family,
                        res.case.alpha1,
                        res.case.alpha3,
                        f"{a2:.6g}",
                        f"{a4:.6g}",
                        int(o.stable),
                        o.cause or "",
                        o.propeller or "",
                        "" if o.t_fail is None else f"{o.t_fail:.4g}",
                        o.detail,
                    ]
                )
    return path


def robust_figure(
    results: Sequence[RobustCase], path: str | Path, title: str, formats: Sequence[str] = ("png", "pdf")
) -> list[Path]:
    """A panel per case: each grid gait coloured by the fraction of stable variants (Figs. 20-23 style).

    Region (22) dashed, the Section 6.2 triangle blue; 1 (green) is stable on every
    variant, 0 (red) on none.
    """
    import matplotlib.pyplot as plt

    from tiltcas.flight.plots import save_figure

    n = len(results)
    ncol = min(n, 4)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 3.4 * nrow + 0.8), squeeze=False)
    mesh = None
    for ax, res in zip(axes.flat, results, strict=False):
        r = res.resolution
        idx = np.round(res.points / r).astype(int)
        lo, hi = idx.min(axis=0), idx.max(axis=0)
        img = np.full((hi[1] - lo[1] + 1, hi[0] - lo[0] + 1), np.nan)
        for (i, j), f in zip(idx - lo, res.fraction, strict=True):
            img[j, i] = f
        x = (np.arange(lo[0], hi[0] + 2) - 0.5) * r
        y = (np.arange(lo[1], hi[1] + 2) - 0.5) * r
        mesh = ax.pcolormesh(
            x, y, np.ma.masked_invalid(img), cmap="RdYlGn", vmin=0.0, vmax=1.0, rasterized=True
        )  # one image in the PDF, as in atlas_figure
        for tri, style in ((REGION_22, "k--"), (TRIANGLE_62, "b-")):
            t = np.array([*tri, tri[0]])
            ax.plot(t[:, 0], t[:, 1], style, lw=1.2)
        ax.set_title(res.case.label, fontsize=9)
        ax.set_xlabel(r"$\alpha_2$ (rad)")
        ax.set_ylabel(r"$\alpha_4$ (rad)")
        ax.set_aspect("equal")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    if mesh is not None:
        fig.colorbar(mesh, ax=axes.ravel().tolist(), shrink=0.8, label="fraction of variants stable")
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path, formats)
