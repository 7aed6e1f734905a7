"""Figures of tracking flights with a moving gait (no simulation inside)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt

from tiltcas.flight.plots import save_figure
from tiltcas.track.tracker import TrackResult

__all__ = ["save_track", "fig_track", "fig_controller_paths"]


def fig_track(result: TrackResult):  # noqa: ANN201 - matplotlib Figure
    """X-Y path against the reference, the position error, the tilts and the attitude."""
    import numpy as np

    fig, ax = plt.subplots(2, 2, figsize=(10, 7))
    ax[0, 0].plot(result.reference[:, 0], result.reference[:, 1], "k--", lw=1, label="reference")
    ax[0, 0].plot(result.position[:, 0], result.position[:, 1], lw=1.5, label="flown")
    ax[0, 0].set(
        xlabel="X (m)", ylabel="Y (m)", aspect="equal", title=f"{result.law}: {result.reference_name}"
    )
    ax[0, 0].legend(fontsize=8)
    e = np.linalg.norm(result.position - result.reference, axis=1)
    ax[0, 1].semilogy(result.t, np.maximum(e, 1e-12))
    ax[0, 1].set(xlabel="t (s)", ylabel="|p - p_r| (m)", title="position error")
    for i in range(4):
        ax[1, 0].plot(result.t, result.alpha[:, i], label=f"alpha{i + 1}")
    ax[1, 0].set(xlabel="t (s)", ylabel="tilt (rad)", title="gait")
    ax[1, 0].legend(fontsize=8, ncol=2)
    for i, nm in enumerate(("phi", "theta", "psi")):
        ax[1, 1].plot(result.t, result.attitude[:, i], label=nm)
    ax[1, 1].set(xlabel="t (s)", ylabel="rad", title="attitude (held level)")
    ax[1, 1].legend(fontsize=8)
    fig.tight_layout()
    return fig


def save_track(result: TrackResult, path: str | Path, formats: Sequence[str] | None = None) -> list[Path]:
    """Write :func:`fig_track` to ``path`` (format from the suffix, ``.png`` if none)."""
    p = Path(path)
    return save_figure(fig_track(result), p, formats or ((p.suffix.lstrip(".") or "png"),))


def fig_controller_paths(task: str, reference: dict, flights: dict[str, dict]):  # noqa: ANN201 - Figure
    """One column per controller: the X-Y path against the reference, and the tilts over time.

    Parameters
    ----------
    task : str
        Title of the figure.
    reference : dict
        ``t`` (M,) and ``position`` (M, 3): p_r, m.
    flights : dict
        Column title -> ``t`` (N,), ``position`` (N, 3), ``alpha`` (N, 4) of one flight
        (NaN rows, after a failure, are not drawn).

    Returns
    -------
    matplotlib.figure.Figure
    """
    import numpy as np

    n = max(len(flights), 1)
    fig, ax = plt.subplots(2, n, figsize=(3.4 * n, 6.2), squeeze=False)
    pr = np.asarray(reference["position"])
    for j, (title, f) in enumerate(flights.items()):
        p, a, t = np.asarray(f["position"]), np.asarray(f["alpha"]), np.asarray(f["t"])
        top, bottom = ax[0, j], ax[1, j]
        top.plot(pr[:, 0], pr[:, 1], "k--", lw=1, label="reference")
        top.plot(p[:, 0], p[:, 1], lw=1.3, label="flown")
        top.set(xlabel="X (m)", ylabel="Y (m)", title=title)
        top.set_aspect("equal", adjustable="datalim")
        top.title.set_fontsize(8)
        for i in range(a.shape[1]):
            bottom.plot(t, a[:, i], lw=1, label=f"alpha{i + 1}")
        bottom.set(xlabel="t (s)", ylabel="tilt (rad)")
    ax[0, 0].legend(fontsize=7, loc="best")
    ax[1, 0].legend(fontsize=7, ncol=2, loc="best")
    fig.suptitle(task)
    fig.tight_layout()
    return fig
