"""Worker processes that die with the process that started them.

A ProcessPoolExecutor's workers outlive a parent killed with SIGKILL until their current task ends
(a gait design runs for tens of seconds). Each worker therefore asks the kernel to kill it when its
parent dies (Linux prctl PR_SET_PDEATHSIG) and, where that is unavailable, watches its parent id
from a thread. On an error or Ctrl-C in the parent, `terminate` ends the workers at once rather than
waiting for their tasks.
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading

PR_SET_PDEATHSIG = 1
POLL = 0.5   # s between the watcher's looks at its parent id


def die_with_parent(parent: int | None = None) -> None:
    """Call first thing in a worker process; parent: the starting process's pid (os.getpid() there),
    so that a parent already gone by now is noticed too."""
    parent = os.getppid() if parent is None else int(parent)
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:   # the parent died before the request took effect
        os._exit(1)

    def watch():
        import time
        while os.getppid() == parent:
            time.sleep(POLL)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def terminate(executor) -> None:
    """End a ProcessPoolExecutor's workers now (running tasks are abandoned)."""
    procs = list((getattr(executor, "_processes", None) or {}).values())
    executor.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.kill()
    for p in procs:
        p.join(5)
