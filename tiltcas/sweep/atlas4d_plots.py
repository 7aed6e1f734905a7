"""Figures of a 4-D gait atlas: a 2-D slice through any gait, and projections.

A *slice* fixes two of the four tilt angles at the grid values nearest a given gait and
colours every cell of the other two by its verdict (stable, singular hover trim, or the
cause of the failure). A *projection* shows, for each pair of values of two angles,
the fraction of admissible gaits over the two others. Both read the atlas with
:func:`tiltcas.sweep.query.load_atlas`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap

from tiltcas.errors import ParameterError
from tiltcas.sweep.query import load_atlas

__all__ = ["slice_figure", "projection_figure", "slice_labels"]


def _axes_pair(axes: Sequence[int]) -> tuple[int, int]:
    try:
        i, j = (int(a) for a in axes)
    except (TypeError, ValueError):
        raise ParameterError("axes", axes, "two distinct angle numbers in 1-4") from None
    if not (1 <= i <= 4 and 1 <= j <= 4 and i != j):
        raise ParameterError("axes", axes, "two distinct angle numbers in 1-4")
    return i - 1, j - 1


def slice_labels(directory: str | Path, point: Sequence[float], axes: Sequence[int] = (2, 4)):
    """Verdict labels of the 2-D slice through ``point`` over ``axes``.

    Returns
    -------
    x, y : ndarray
        Grid values of the two angles, rad.
    labels : ndarray of str (len(x), len(y))
        ``"stable"``, ``"singular"``, ``"not_computed"`` or the failure cause.
    fixed : dict
        The two fixed angles (1-based number: value, rad).
    """
    i, j = _axes_pair(axes)
    a = load_atlas(directory)
    cell = a.cell_of(point, "point")
    sel: list = list(cell)
    sel[i] = slice(None)
    sel[j] = slice(None)
    t = tuple(sel)
    known, stable, singular, cause = a.known[t], a.stable[t], a.singular[t], a.cause[t]
    names = np.array(a.causes, dtype=object)[np.maximum(cause, 0)]
    labels = np.where(~known, "not_computed", np.where(stable & singular, "singular", names))
    if i > j:
        labels = labels.T
    fixed = {k + 1: float(a.axes[k][cell[k]]) for k in range(4) if k not in (i, j)}
    return a.axes[i], a.axes[j], labels.astype(str), fixed


def slice_figure(
    directory: str | Path,
    point: Sequence[float],
    axes: Sequence[int] = (2, 4),
    path: str | Path = "slice.png",
) -> Path:
    """Draw the 2-D slice through ``point`` (verdict of every cell) and save it to ``path``."""
    x, y, labels, fixed = slice_labels(directory, point, axes)
    i, j = _axes_pair(axes)
    cats = sorted(set(labels.ravel()), key=lambda c: (c != "stable", c))
    code = np.vectorize({c: k for k, c in enumerate(cats)}.get)(labels)
    base = ["#2ca02c", "#d62728", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"]
    colours = [
        base[0]
        if c == "stable"
        else "#dddddd"
        if c == "not_computed"
        else "#000000"
        if c == "singular"
        else base[1 + k % (len(base) - 1)]
        for k, c in enumerate(cats)
    ]
    fig, ax = plt.subplots(figsize=(6, 5))
    r = x[1] - x[0] if len(x) > 1 else 0.1
    s = y[1] - y[0] if len(y) > 1 else 0.1
    ax.pcolormesh(
        np.append(x - r / 2, x[-1] + r / 2),
        np.append(y - s / 2, y[-1] + s / 2),
        code.T,
        cmap=ListedColormap(colours),
        vmin=-0.5,
        vmax=len(cats) - 0.5,
        rasterized=True,  # one image in the PDF, not a vector quad per cell
    )
    ax.plot([point[i]], [point[j]], "w*", ms=12, mec="k")
    for k, c in enumerate(cats):
        ax.plot([], [], "s", color=colours[k], label=c)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_xlabel(f"alpha{i + 1} (rad)")
    ax.set_ylabel(f"alpha{j + 1} (rad)")
    ax.set_title("slice at " + ", ".join(f"alpha{k} = {v:g}" for k, v in fixed.items()), fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def projection(directory: str | Path, axes: Sequence[int] = (2, 4)):
    """Fraction of admissible gaits over the two other angles, per cell of ``axes``.

    Returns
    -------
    x, y : ndarray
    fraction : ndarray (len(x), len(y))
        NaN where no cell is computed.
    """
    i, j = _axes_pair(axes)
    a = load_atlas(directory)
    other = tuple(k for k in range(4) if k not in (i, j))
    n_known = a.known.sum(axis=other)
    n_adm = a.admissible.sum(axis=other)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(n_known > 0, n_adm / np.maximum(n_known, 1), np.nan)
    return a.axes[i], a.axes[j], frac if i < j else frac.T


def projection_figure(
    directory: str | Path, axes: Sequence[int] = (2, 4), path: str | Path = "projection.png"
) -> Path:
    """Draw :func:`projection` and save it to ``path``."""
    x, y, frac = projection(directory, axes)
    i, j = _axes_pair(axes)
    fig, ax = plt.subplots(figsize=(6, 5))
    r = x[1] - x[0] if len(x) > 1 else 0.1
    s = y[1] - y[0] if len(y) > 1 else 0.1
    m = ax.pcolormesh(
        np.append(x - r / 2, x[-1] + r / 2),
        np.append(y - s / 2, y[-1] + s / 2),
        frac.T,
        vmin=0,
        vmax=1,
        rasterized=True,
    )
    fig.colorbar(m, ax=ax, label="fraction admissible")
    ax.set_xlabel(f"alpha{i + 1} (rad)")
    ax.set_ylabel(f"alpha{j + 1} (rad)")
    others = [k + 1 for k in range(4) if k not in (i, j)]
    ax.set_title(f"projection over alpha{others[0]}, alpha{others[1]}", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
