"""BLAS on one thread, for every stage that runs work in parallel processes (the graph build, the sweeps).

OpenBLAS starts a thread per core in each process. Worker processes already have a core each, and
their BLAS threads on the same cores wait on each other; the thread count also changes the last
digits of a sum, so a result would depend on the machine's cores (docs/performance.md, "One BLAS
thread per design").
"""
from __future__ import annotations


def one_blas_thread():
    """BLAS on one thread in this process from now on; the return value, used as a context manager,
    restores the previous count at its end."""
    from threadpoolctl import threadpool_limits
    return threadpool_limits(1)
