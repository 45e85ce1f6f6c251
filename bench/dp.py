"""Benchmark of graphbuild.dp.solve: time against the number of edges (expected: linear).

Synthetic random graphs, n = edges / 50 waypoints, N = 100 steps; the median of a few repeats. The
named alternative, a value iteration with ``np.minimum.at`` (unbuffered scatter-min), runs in the same
process at 1e5 edges for comparison.

    python -m bench dp            (bench/__main__.py calls run(output))
    python bench/dp.py --sizes 1e3 1e4 --repeats 3
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from typing import Optional, Sequence

import numpy as np

if __package__ in (None, ""):  # run as a file: make the repository importable
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from graphbuild import dp  # noqa: E402

DEFAULT_SIZES = (1e3, 1e4, 1e5, 1e6, 1e7)


def solve_minimum_at(n: int, source, dest, cost, n_steps: int):
    """The naive alternative: N steps of ``V_new = inf; np.minimum.at(V_new, source, cost + V[dest])``.

    Gives the same values as ``dp.solve``; the argmin of the last step by a second pass.
    """
    value = np.zeros(n)
    for _ in range(n_steps):
        cand = cost + value[dest]
        new = np.full(n, np.inf)
        np.minimum.at(new, source, cand)
        value = new
    successor = np.full(n, -1, dtype=np.int64)
    tied = np.flatnonzero(cand == value[source])
    first = np.full(n, len(source), dtype=np.int64)
    np.minimum.at(first, source[tied], tied)
    ok = np.isfinite(value) & (first < len(source))
    successor[ok] = first[ok]
    return successor, value


def random_graph(n_edges: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    n = max(2, n_edges // 50)
    source = rng.integers(0, n, n_edges)
    dest = rng.integers(0, n, n_edges)
    jstar, travel, gamma = rng.random(n_edges) * 100.0, rng.random(n_edges) * 0.3, 300.0
    cost = dp.edge_costs(jstar, travel, gamma)  # J* - gamma d, about half of them negative
    return n, source, dest, cost


def _time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv: Optional[Sequence[str]] = None, output=None) -> int:
    parser = argparse.ArgumentParser(prog="bench.dp", description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", type=float, default=list(DEFAULT_SIZES), help="edge counts")
    parser.add_argument("--steps", type=int, default=100, help="DP steps N")
    parser.add_argument("--repeats", type=int, default=3, help="repeats per size (median reported)")
    parser.add_argument("--threads", type=int, default=None, help="threads for solve (default: automatic)")
    parser.add_argument("--naive-size", type=float, default=1e5, help="edge count for np.minimum.at")
    args = parser.parse_args(argv)
    out = output or sys.stdout

    def say(line=""):
        print(line, file=out, flush=True)

    cores = dp._default_threads()
    say(f"graphbuild.dp.solve: random graphs, n = edges/50 waypoints, N = {args.steps} steps, "
        f"median of {args.repeats}, {cores} usable core(s), threads={args.threads or 'auto'}")
    dp.solve(*random_graph(1000, seed=1), 5, threads=args.threads)  # warm-up (imports, thread pool, caches)
    say(f"{'edges':>10} {'waypoints':>10} {'time [s]':>10} {'ns/edge-step':>13} {'ratio':>7}")
    prev = None
    for size in args.sizes:
        n_edges = int(size)
        n, source, dest, cost = random_graph(n_edges)
        repeats = args.repeats if n_edges < 10**7 else min(args.repeats, 3)
        t = _time(lambda: dp.solve(n, source, dest, cost, args.steps, threads=args.threads), repeats)
        ratio = f"{t / prev:7.2f}" if prev else f"{'-':>7}"
        say(f"{n_edges:>10d} {n:>10d} {t:>10.4f} {1e9 * t / (n_edges * args.steps):>13.2f} {ratio}")
        prev = t

    n_edges = int(args.naive_size)
    n, source, dest, cost = random_graph(n_edges)
    t_fast = _time(lambda: dp.solve(n, source, dest, cost, args.steps, threads=args.threads), args.repeats)
    t_naive = _time(lambda: solve_minimum_at(n, source, dest, cost, args.steps), args.repeats)
    s_fast, v_fast = dp.solve(n, source, dest, cost, args.steps)
    s_naive, v_naive = solve_minimum_at(n, source, dest, cost, args.steps)
    same = np.array_equal(v_fast, v_naive) and np.array_equal(s_fast, s_naive)
    say()
    say(f"alternative at {n_edges} edges, N = {args.steps}:")
    say(f"  {'sort + np.minimum.reduceat (dp.solve)':<42} {t_fast:>9.4f} s")
    say(f"  {'np.minimum.at (solve_minimum_at)':<42} {t_naive:>9.4f} s   "
        f"time ratio np.minimum.at / dp.solve = {t_naive / t_fast:.2f}, same result: {same}")
    if not same:
        say("ERROR: the two implementations disagree")
        return 1
    return 0


def run(output=None) -> int:
    """Entry point of ``python -m bench dp`` (the bench registry's convention): the default table."""
    return main([], output=output)


if __name__ == "__main__":
    sys.exit(main())
