"""Figures of tracking flights with a moving gait (no simulation inside)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from tiltcas.plots import plt, save_figure
from tiltcas.track import TrackResult

__all__ = ["save_track", "fig_track"]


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
