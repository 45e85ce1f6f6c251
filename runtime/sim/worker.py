"""The estimator's linearizations on a second thread while the simulator runs.

In a level-2/3 run about a quarter of the compiled work is the online estimator's linearizations
(docs/performance.md, "The estimator's linearizations on a second thread"). gbmpc_chunk
(codegen/batch.c) forms each block's samples and advances the window in the simulating thread,
queues the linearizations to a worker thread and goes on with the next chunk's ticks; the
estimator waits for the queue to empty before anything reads or changes its sums (Estimator._wait:
an estimate at a waypoint, a block that forms its samples in Python) and the simulator at the
run's end (Estimator.release). The worker runs the same calls on the same numbers in the same order,
so every run is the same bit for bit with or without it, as a robot would run its identification
beside its control loop. Whoever finds the next job queued and none running runs it, the
simulating thread too while it waits, so a worker that gets no CPU (a machine whose other cores
are busy) costs about what the linearizations in line cost.

The thread is used where this process may run on two or more CPUs and `enabled` is True (the
`threads_off` context turns it off: the sweeps' runs, whose processes already take every core).
One worker per library and simulating thread (a worker's queue takes one caller), started on first
use and stopped when the model goes away; a forked child starts its own.
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import threading
import weakref

JOBS = 16     # blocks queued at once (a chunk's each)
ROWS = 256    # samples a queued block holds; a larger block runs in line, after the queue
SLOTS = 768   # its slots (the samples and their round robin's refreshes)
SPIN = 2000  # yields while idle before the worker sleeps (about a millisecond: longer than Python takes
             # between two chunk calls, so the worker is awake when the next call queues)
START = True  # False: no thread, the simulating thread runs the queue when it waits (the tests' check)

enabled = True


def cpus() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:   # pragma: no cover - not Linux
        return os.cpu_count() or 1


@contextlib.contextmanager
def threads_off():
    """No estimator thread inside the block (restored after it)."""
    global enabled
    was, enabled = enabled, False
    try:
        yield
    finally:
        enabled = was


def _stop(free, ptr, pid) -> None:
    if os.getpid() == pid:   # a forked child's copy of the pointer names no thread of its own
        free(ctypes.c_void_p(ptr))


def estimator_thread(model, row_size: int):
    """The worker (a gbmpc_worker_t address as a ctypes c_void_p) for model's library in this
    process, started on first use, or None: turned off, one CPU, or the thread did not start (the
    chunk then linearizes in line: the same numbers)."""
    if not enabled or cpus() < 2:
        return None
    pid = os.getpid()
    key = (pid, threading.get_ident())
    have = model.__dict__.setdefault("_estimator_threads", {})
    handle = have.get(key)
    if handle is not None:
        return handle
    it = model.map_driver[1]
    ptr = model.worker_new_driver(it(JOBS), it(ROWS), it(row_size), it(SLOTS), it(SPIN), ctypes.c_int(START))
    if not ptr:
        return None
    handle = have[key] = ctypes.c_void_p(ptr)
    weakref.finalize(model, _stop, model.worker_free_driver, ptr, pid)
    return handle


__all__ = ["enabled", "estimator_thread", "threads_off", "cpus"]
