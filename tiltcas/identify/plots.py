"""The validation figure of an identification: held-out measurement and prediction per output."""

from __future__ import annotations

from pathlib import Path

from tiltcas.identify.estimate import OUTPUTS

__all__ = ["validation_figure", "save_validation_figure"]


def validation_figure(ident):
    """Six panels (p, q, r, fx, fy, fz): measured and predicted on the held-out part, with the errors.

    The panel titles give the RMS prediction error beside the output's noise level.
    """
    from matplotlib.figure import Figure  # no pyplot: a file, on any backend

    pred = ident.prediction
    fig = Figure(figsize=(11, 7), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True).T.ravel()
    if not pred:
        fig.text(0.5, 0.5, "no held-out part (--holdout 0)", ha="center")
    else:
        t = pred["t"]
        for j, (ax, (name, unit)) in enumerate(zip(axes, OUTPUTS, strict=True)):
            ax.plot(t, pred["measured"][:, j], lw=0.5, color="0.6", label="measured")
            ax.plot(t, pred["predicted"][:, j], lw=0.8, color="C0", label="predicted")
            v = ident.validation[name]
            ax.set_title(
                f"{name}: rms error {v['rms']:.3g} {unit}, noise {v['noise']:.3g} ({v['ratio']:.2f}x)",
                fontsize=9,
            )
            ax.set_ylabel(f"{name}, {unit}")
        axes[0].legend(fontsize=8, loc="upper right")
        for ax in (axes[2], axes[5]):
            ax.set_xlabel("t, s")
        seg = pred["segment"]
        fig.suptitle(
            f"held-out prediction: body rates over segments of {seg} samples from a fitted initial rate; "
            "specific force from the motor speeds",
            fontsize=10,
        )
    return fig


def save_validation_figure(ident, path: str | Path) -> Path:
    """Write :func:`validation_figure` to ``path`` (the format from its suffix)."""
    validation_figure(ident).savefig(path, dpi=110)
    return Path(path)
