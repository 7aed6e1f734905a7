"""Worker processes tied to their parent: a sweep or comparison killed leaves no orphans.

* :func:`die_with_parent`, the initializer of every pool of worker processes: a worker
  ends when the process that started it ends, however it ends (SIGKILL included);
* :func:`process_pool`, the pool every executor uses (``spawn``, workers tied to this
  process): one place, so no pool is started without the tie (the 4-D atlas's was);
* :func:`ordered_map`, independent tasks over such a pool, results in the tasks' order
  (the same numbers as a serial loop: each task is computed whole in one process);
* :func:`ignoring_sigint`, for helper processes that this process stops itself (a Dask
  LocalCluster): started inside it, they ignore the terminal's Ctrl-C, which reaches the
  whole process group, and are closed in order by this process instead of dying with a
  traceback each.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterator

__all__ = ["die_with_parent", "ignoring_sigint", "ordered_map", "process_pool"]


def die_with_parent(parent: int) -> None:
    """Worker initializer: end this process when the process that started it ends.

    On Linux the kernel sends SIGKILL at the parent's death (``PR_SET_PDEATHSIG`` through
    :mod:`ctypes`), so a sweep killed even by SIGKILL leaves no orphaned workers; where that
    is not available, a daemon thread polls the parent's pid.
    """
    import signal
    import threading
    import time

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(1, int(signal.SIGKILL), 0, 0, 0) == 0:  # 1 = PR_SET_PDEATHSIG
                if os.getppid() != parent:  # the parent died before the prctl call
                    os._exit(1)
                return
        except (OSError, AttributeError):
            pass

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(1.0)

    threading.Thread(target=watch, name="tiltcas-parent-watch", daemon=True).start()


def _init_worker(parent: int, initializer: Callable | None, initargs: tuple) -> None:
    die_with_parent(parent)
    if initializer is not None:
        initializer(*initargs)


def process_pool(workers: int, initializer: Callable | None = None, initargs: tuple = ()):
    """A ``spawn`` process pool whose workers die with this process.

    Parameters
    ----------
    workers : int
        Number of worker processes.
    initializer, initargs : optional
        A further initializer of each worker, run after it is tied to this process.

    Returns
    -------
    concurrent.futures.ProcessPoolExecutor
        ``spawn`` context: no CasADi state is forked. Its workers are ended by the kernel
        when this process ends (:func:`die_with_parent`); the multiprocessing resource
        tracker, which ends when the last process holding its pipe does, goes with them.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(
        workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
        initargs=(os.getpid(), initializer, tuple(initargs)),
    )


def ordered_map(fn: Callable, tasks, workers: int = 1) -> list:
    """``[fn(t) for t in tasks]``, over ``workers`` processes of :func:`process_pool` if more than one.

    Each task runs whole in one process, so the results are those of the serial loop, in the
    tasks' order, whatever ``workers`` is. ``fn`` and the tasks must pickle (``fn`` a module's
    function). The first task to fail raises here, after the tasks already running end.

    Parameters
    ----------
    fn : callable
        Of one task.
    tasks : iterable
    workers : int
        Processes (1, or a single task: this process, no pool).

    Returns
    -------
    list
    """
    tasks = list(tasks)
    if workers <= 1 or len(tasks) <= 1:
        return [fn(t) for t in tasks]
    with process_pool(min(workers, len(tasks))) as pool:
        futures = [pool.submit(fn, t) for t in tasks]
        try:
            return [f.result() for f in futures]
        except BaseException:
            for f in futures:
                f.cancel()
            raise


@contextlib.contextmanager
def ignoring_sigint() -> Iterator[None]:
    """Ignore SIGINT while processes are started inside this context; restore it after.

    A signal ignored at ``exec`` stays ignored in the new program, and Python installs its
    KeyboardInterrupt handler only where SIGINT is not ignored at start-up: processes spawned
    here never see the terminal's Ctrl-C (sent to the whole foreground process group). This
    process gets it as usual after the context, and must stop them itself. Outside the main
    thread (where signal handlers cannot be set) it does nothing.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
