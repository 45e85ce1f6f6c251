"""A 100-seed sweep's wall time on this machine's cores: local processes (runtime.analysis.sweep's
default) beside a Dask LocalCluster with as many single-threaded workers, the same runs in one run of
the benchmark. Both include starting the workers (each loads the library and the graph file)."""
from __future__ import annotations

import os
import sys
import time
from typing import TextIO


def run(output: TextIO = sys.stdout, seeds: int = 100, law: str = "level2", level: float = 0.03) -> None:
    from runtime.analysis.sweep import sweep
    cores = os.cpu_count() or 1
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"  {seeds}-seed sweep, {law}, +-{level:.0%} model error, {cores} workers (load {load}):", file=output)
    t0 = time.perf_counter()
    local = sweep("model_error", levels=[level], seeds=seeds, laws=[law], workers=cores)
    t_local = time.perf_counter() - t0
    ok = local.successes
    print(f"    local processes      {t_local:6.2f} s   1.00x   successes {ok}", file=output)
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        print("    Dask LocalCluster: not installed (pip install -e '.[dask]')", file=output)
        return
    t0 = time.perf_counter()
    with LocalCluster(n_workers=cores, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            Client(cl) as client:
        dask = sweep("model_error", levels=[level], seeds=seeds, laws=[law], scheduler=client)
    t_dask = time.perf_counter() - t0
    print(f"    Dask LocalCluster    {t_dask:6.2f} s   {t_dask / t_local:4.2f}x   successes {dask.successes}"
          f"{'' if dask.successes == ok else '  (DIFFERENT)'}", file=output)
