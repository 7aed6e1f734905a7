"""Progress on stderr for long work, with one switch for the whole run (``--no-progress``).

The sweeps show tqdm bars of their own. This module serves the work below the commands
that has no bar: a first compile (:mod:`tiltcas.codegen.builder`, which can take a minute
and is silent otherwise) and a single long flight (``simulate``, ``track``).

* :func:`shown` switches progress off for the body of a ``with``; the CLI wraps
  every command in it, from its ``--no-progress``. It also sets
  :data:`ENV_NO_PROGRESS` for the body, so worker processes started there stay quiet too.
  ``TILTCAS_NO_PROGRESS=1`` in the environment switches progress off for library use.
* :func:`slow_step` prints a line when a step (a compile) is still running after
  :data:`NOTICE_AFTER` seconds, and how long it took once done: a quick step prints nothing.
* :func:`flight_bar` shows a bar over the simulated time of one flight (on a terminal); the engines report
  through :func:`tick` (nothing to do where no bar is open).
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator

__all__ = ["ENV_NO_PROGRESS", "NOTICE_AFTER", "enabled", "flight_bar", "shown", "slow_step", "tick"]

#: Environment variable that switches progress off (any value but ``""`` and ``"0"``).
ENV_NO_PROGRESS = "TILTCAS_NO_PROGRESS"
#: Seconds a step runs before :func:`slow_step` says so.
NOTICE_AFTER = 1.0

_ticker: contextvars.ContextVar[Callable[[float, float], None] | None] = contextvars.ContextVar(
    "tiltcas_progress_ticker", default=None
)


def enabled() -> bool:
    """Whether progress is shown (not switched off by :func:`shown` or :data:`ENV_NO_PROGRESS`)."""
    return os.environ.get(ENV_NO_PROGRESS, "") in ("", "0")


@contextlib.contextmanager
def shown(on: bool = True) -> Iterator[None]:
    """Progress off for the body unless ``on``; the previous setting is restored after it.

    ``on`` keeps the current setting: a :data:`ENV_NO_PROGRESS` of the environment stays.
    """
    if on:
        yield
        return
    old = os.environ.get(ENV_NO_PROGRESS)
    os.environ[ENV_NO_PROGRESS] = "1"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(ENV_NO_PROGRESS, None)
        else:
            os.environ[ENV_NO_PROGRESS] = old


@contextlib.contextmanager
def slow_step(what: str, after: float | None = None) -> Iterator[None]:
    """Say on stderr that ``what`` is under way if it takes more than ``after`` seconds.

    Prints ``tiltcas: <what>...`` once the body has run ``after`` seconds (default
    :data:`NOTICE_AFTER`), then ``tiltcas: <what>: done in 12.3 s`` when it ends; nothing
    for a quicker body or with progress off.

    Parameters
    ----------
    what : str
        E.g. ``"compiling tiltcas_chunk (first use, cached afterwards)"``.
    after : float, optional
        Seconds of silence first.
    """
    if not enabled():
        yield
        return
    t0 = time.perf_counter()
    said = threading.Event()

    def say() -> None:
        said.set()
        print(f"tiltcas: {what}...", file=sys.stderr, flush=True)

    timer = threading.Timer(NOTICE_AFTER if after is None else after, say)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        if said.is_set():
            print(f"tiltcas: {what}: done in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


@contextlib.contextmanager
def flight_bar(duration: float, desc: str) -> Iterator[None]:
    """A tqdm bar on stderr over ``duration`` simulated seconds, advanced by the engines' :func:`tick`.

    Parameters
    ----------
    duration : float
        Planned flight time, s.
    desc : str
        The bar's label (the command's name).
    """
    from tqdm import tqdm

    bar = tqdm(
        total=round(float(duration), 6),
        desc=desc,
        unit="s",
        unit_scale=False,
        file=sys.stderr,
        # On a terminal only: a single flight's bar in a log file or a pipe is noise between
        # the lines a script reads there (its one-line errors).
        disable=not enabled() or not _is_terminal(sys.stderr),
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} s flown [{elapsed}<{remaining}]",
    )

    def advance(t_done: float, t_total: float) -> None:
        bar.update(max(0.0, min(float(t_done), bar.total) - bar.n))

    token = _ticker.set(advance)
    try:
        yield
    finally:
        _ticker.reset(token)
        bar.close()


def tick(t_done: float, t_total: float) -> None:
    """An engine's report: ``t_done`` of ``t_total`` simulated seconds flown (no-op without a bar)."""
    f = _ticker.get()
    if f is not None:
        f(t_done, t_total)
