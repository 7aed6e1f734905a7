"""Figures written by worker processes: the same files as in this process, errors named."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pytest

from tiltcas import figures


def _figure(seed: int):
    """A figure with the parts tiltcas's figures use: a mesh, a contour, lines, a legend outside."""
    rng = np.random.default_rng(seed)
    fig, axes = plt.subplots(1, 2, figsize=(6, 3), layout="constrained")
    img = rng.integers(0, 5, (12, 12)).astype(float)
    axes[0].pcolormesh(np.arange(13), np.arange(13), np.ma.masked_invalid(img), cmap="viridis")
    x = np.linspace(-1, 1, 41)
    axes[0].contour(x * 6 + 6, x * 6 + 6, np.add.outer(x**2, x**2) - 0.5, levels=[0.0], colors="c")
    axes[1].plot(x, np.sin(3 * x), label=r"$\sin 3x$")
    axes[1].set_xlabel(r"$\alpha_2$ [rad]")
    fig.legend(loc="outside lower center")
    fig.suptitle(f"figure {seed}")
    return fig


def test_background_files_equal_foreground(tmp_path):
    fore = [figures.save_now(_figure(k), tmp_path / f"fore{k}", ("png", "pdf")) for k in range(3)]
    with figures.figures_in_background(workers=2):
        back = [figures.save_figure(_figure(k), tmp_path / f"back{k}", ("png", "pdf")) for k in range(3)]
        assert plt.get_fignums() == []  # handed over and closed here
    for f, b in zip(fore, back, strict=True):
        assert [p.suffix for p in b] == [".png", ".pdf"]
        assert b[0].read_bytes() == f[0].read_bytes()  # PNG: byte for byte
        assert b[1].stat().st_size > 1000 and b[1].read_bytes()[:5] == b"%PDF-"


def test_wait_for_figures_inside_and_outside(tmp_path):
    figures.wait_for_figures()  # outside a block: nothing to wait for
    with figures.figures_in_background(workers=1):
        (png,) = figures.save_figure(_figure(5), tmp_path / "a")
        figures.wait_for_figures()
        assert png.exists()  # written before the block ends
        with figures.figures_in_background():  # nested: the outer block's workers
            (png2,) = figures.save_figure(_figure(6), tmp_path / "b")
    assert png2.exists()


def test_worker_failure_names_the_file(tmp_path):
    with pytest.raises(figures.FigureError, match=r"bad\.nosuchformat|bad"):
        with figures.figures_in_background(workers=1):
            figures.save_figure(_figure(1), tmp_path / "good")
            figures.save_figure(_figure(2), tmp_path / "bad", ("nosuchformat",))
    assert (tmp_path / "good.png").exists()  # the other figures are still written
    assert figures._pool is None  # the block is closed after a failure


def test_changed_rc_reaches_the_workers(tmp_path):
    with matplotlib.rc_context({"savefig.pad_inches": 0.8}):
        assert figures._changed_rc()["savefig.pad_inches"] == 0.8
        (fore,) = figures.save_now(_figure(3), tmp_path / "fore")
        with figures.figures_in_background(workers=1):
            (back,) = figures.save_figure(_figure(3), tmp_path / "back")
    (plain,) = figures.save_now(_figure(3), tmp_path / "plain")
    assert back.read_bytes() == fore.read_bytes()
    assert plt.imread(plain).shape != plt.imread(fore).shape  # the pad changes the image


def test_a_figure_without_a_layout_engine_is_cut_to_the_box_measured_after_a_draw(tmp_path):
    """save_now measures such a figure's tight box without drawing it first: the same PNG bytes."""

    def grid(seed):  # the robust atlases' shape: many panels, placed by hand, text outside them
        rng = np.random.default_rng(seed)
        fig, axes = plt.subplots(3, 4, figsize=(8, 6))
        for k, ax in enumerate(axes.flat):
            ax.imshow(rng.random((9, 9)), origin="lower", extent=(-1.5, 1.5, -1.5, 1.5))
            ax.set_title(f"case {k}", fontsize=8)
            ax.tick_params(labelsize=6, labelrotation=30)
        fig.colorbar(axes[0, 0].images[0], ax=axes, shrink=0.6, label="fraction stable")
        fig.suptitle("a title above the panels", y=1.04)
        fig.text(0.5, -0.05, "a note below them", ha="center")
        return fig

    fig = grid(1)
    assert fig.get_layout_engine() is None
    (ours,) = figures.save_now(fig, tmp_path / "ours", ("png",))
    ref = grid(1)
    ref.draw_without_rendering()
    box = ref.get_tightbbox().padded(plt.rcParams["savefig.pad_inches"])
    ref.savefig(tmp_path / "ref.png", dpi=figures.DPI, bbox_inches=box)
    assert ours.read_bytes() == (tmp_path / "ref.png").read_bytes()
