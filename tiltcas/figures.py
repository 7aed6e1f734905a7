"""Writing figure files, in this process or in worker processes while this one goes on.

Most of a figure's cost is not in building it but in laying it out and writing it (text
extents, constrained layout, rasterising the PNG, writing the PDF): in ``tiltcas reproduce``
that was most of the conditions and admissible stages. :func:`save_figure` writes a figure
at once; inside :func:`figures_in_background` it pickles the figure instead (a few
milliseconds; matplotlib figures are picklable) and a pool of worker processes lays it
out and writes its files, while this process builds the next figure or flies the next
sweep. The files are the same: the worker unpickles the same figure and runs the same
:func:`save_now` under this process's changed ``rcParams`` (tested byte for byte on PNG;
a PDF differs only in its creation date).

The block waits for every figure at its end and raises the first error, naming the file;
the paths :func:`save_figure` returns are the paths that will exist then. If the block is
left by an exception, figures not yet started are dropped (a rerun draws them again) and
the exception goes on.

This is a ground module: it imports matplotlib only when a figure is written, and the
workers import nothing of tiltcas but it.
"""

from __future__ import annotations

import contextlib
import os
import pickle
from collections.abc import Iterable, Iterator
from pathlib import Path

__all__ = ["save_figure", "save_now", "figures_in_background", "wait_for_figures", "FigureError"]

#: Resolution of every PNG tiltcas writes, dots per inch.
DPI = 130


class FigureError(RuntimeError):
    """A figure written in a worker process failed; the message names its file."""


_pool = None  # the active _Background of figures_in_background, or None


def save_now(fig, path: str | Path, formats: Iterable[str] = ("png",)) -> list[Path]:
    """Lay a figure out once, write it in every format and close it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : str or Path
        Target; its suffix is replaced by each format.
    formats : iterable of str
        e.g. ``("png", "pdf")``.

    Returns
    -------
    list of Path
        The files written.
    """
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    written = []
    # Lay the figure out once (its layout engine and its tight box), then write every format
    # with that layout and box: savefig(bbox_inches="tight") would run the layout engine
    # twice and draw three times per format (a multi-panel figure's layout is most of it).
    # A figure without a layout engine has nothing to lay out: its tight box is measured
    # without the draw (the same files, byte for byte, on the 70 figures of a full
    # reproduction; 20 % less CPU on those 18 figures).
    if fig.get_layout_engine() is not None:
        fig.draw_without_rendering()
    bbox = fig.get_tightbbox().padded(plt.rcParams["savefig.pad_inches"])
    if fig.get_layout_engine() is not None:
        fig.set_layout_engine("none")  # keep the positions just computed
    for fmt in formats:
        target = path.with_suffix("." + fmt)
        fig.savefig(target, dpi=DPI, bbox_inches=bbox)
        written.append(target)
    plt.close(fig)
    return written


def save_figure(fig, path: str | Path, formats: Iterable[str] = ("png",)) -> list[Path]:
    """Write a figure (:func:`save_now`), or hand it to the workers of :func:`figures_in_background`.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        Closed in this process either way.
    path : str or Path
        Target; its suffix is replaced by each format.
    formats : iterable of str
        e.g. ``("png", "pdf")``.

    Returns
    -------
    list of Path
        The files written (in the background: the files that exist when the block ends).
    """
    formats = tuple(formats)
    if _pool is None:
        return save_now(fig, path, formats)
    return _pool.submit(fig, Path(path), formats)


def _changed_rc() -> dict:
    """The rcParams this process changed from matplotlib's defaults (the workers start at those)."""
    import matplotlib as mpl

    default = mpl.rcParamsDefault
    out = {}
    for key, value in mpl.rcParams.items():
        if key == "backend" or key not in default:
            continue
        try:
            same = value == default[key]
        except Exception:  # noqa: BLE001 - incomparable values count as changed
            same = False
        if not (same is True or (hasattr(same, "all") and bool(same.all()))):
            out[key] = value
    return out


def _worker_init() -> None:
    import signal

    import matplotlib

    matplotlib.use("Agg")
    # A terminal's Ctrl-C reaches the whole process group: the workers leave it to this
    # process, which stops them in order (no traceback from each worker).
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _save_pickled(blob: bytes, path: str, formats: tuple[str, ...], rc: dict) -> list[str]:
    import matplotlib as mpl

    with mpl.rc_context(rc):
        fig = pickle.loads(blob)
        return [str(p) for p in save_now(fig, path, formats)]


class _Background:
    """The worker pool of one :func:`figures_in_background` block and its pending figures."""

    def __init__(self, workers: int) -> None:
        from tiltcas.processes import process_pool

        self.executor = process_pool(workers, initializer=_worker_init)
        self.pending: list[tuple[Path, object]] = []
        self.rc = _changed_rc()

    def submit(self, fig, path: Path, formats: tuple[str, ...]) -> list[Path]:
        import matplotlib.pyplot as plt

        blob = pickle.dumps(fig, protocol=pickle.HIGHEST_PROTOCOL)
        plt.close(fig)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.pending.append((path, self.executor.submit(_save_pickled, blob, str(path), formats, self.rc)))
        return [path.with_suffix("." + fmt) for fmt in formats]

    def wait(self) -> None:
        """Wait for every pending figure; raise the first failure, naming its file."""
        pending, self.pending = self.pending, []
        first = None
        for path, future in pending:
            try:
                future.result()
            except Exception as exc:  # noqa: BLE001 - re-raised with the file's name
                if first is None:
                    first = FigureError(f"writing the figure {path} failed: {type(exc).__name__}: {exc}")
                    first.__cause__ = exc
        if first is not None:
            raise first

    def close(self, cancel: bool) -> None:
        self.executor.shutdown(wait=True, cancel_futures=cancel)


def wait_for_figures() -> None:
    """Inside :func:`figures_in_background`, wait until every figure handed over so far is written.

    Outside such a block it returns at once (:func:`save_figure` wrote them already).

    Raises
    ------
    FigureError
        If a figure could not be written (the first, by file).
    """
    if _pool is not None:
        _pool.wait()


@contextlib.contextmanager
def figures_in_background(workers: int | None = None) -> Iterator[None]:
    """Within the block, :func:`save_figure` hands figures to worker processes; wait at its end.

    Nested blocks share the outer block's workers (an inner block's figures are waited for
    at the outer block's end, or by :func:`wait_for_figures`).

    Parameters
    ----------
    workers : int, optional
        Worker processes (default: the cores of this machine).

    Raises
    ------
    FigureError
        At the end of the block, if a figure could not be written (the first, by file).
    """
    global _pool
    if _pool is not None:
        yield
        return
    _pool = _Background(max(1, workers or os.cpu_count() or 1))
    pool = _pool
    ok = False
    try:
        yield
        pool.wait()
        ok = True
    finally:
        _pool = None
        pool.close(cancel=not ok)
