"""Benchmarks (not tests): `python -m bench` runs all, `python -m bench NAME` one.

Each benchmark is a module with `run(output)` that prints its table to output; register it in
BENCHMARKS below.
"""
from __future__ import annotations

BENCHMARKS = {
    "model": "bench.model",  # per-call cost of the compiled model: runtime, casadi, pure C; ldl vs qr
    "graphs": "bench.graphs",  # default graph build time, edges checked per second
    "dp": "bench.dp",  # DP time on synthetic graphs from 1e3 to 1e7 edges
    "closed_loop": "bench.closed_loop",  # real-time factor, per-tick cost (vs MuJoCo), controller per call
    "mujoco": "bench.mujoco_biped",  # mj_step for the same biped beside our tick (optional dependency)
    "sweep": "bench.sweep",  # a 100-seed sweep's wall time: local processes vs a Dask LocalCluster
}
