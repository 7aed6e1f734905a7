"""Worker processes tied to their parent: a sweep or comparison killed leaves no orphans."""

from __future__ import annotations

import os
import sys

__all__ = ["die_with_parent"]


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
