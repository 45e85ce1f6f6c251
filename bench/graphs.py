"""The default graph build: total time by stage, and edge checks per second through one batched C
call (graphbuild.feasibility.edge_margins) beside the same checks as one runtime call per grid point.

Goal: the default build under 10 s on a 2-core machine.
"""
from __future__ import annotations

import statistics
import sys
import time

import numpy as np

import runtime
from graphbuild import build, config, edges, feasibility as fz


def run(output=None) -> int:
    out = output or sys.stdout
    say = lambda s="": print(s, file=out)
    m = runtime.load_model()
    cfg = config.default()
    runs = []
    for _ in range(3):
        r = build.run(m, cfg, progress=False)
        runs.append(r.timings)
    say("default graph build (median of 3 runs, seconds)")
    say(f"{'stage':>8} {'median':>8}")
    for k in ("gaits", "edges", "dp", "total"):
        say(f"{k:>8} {statistics.median(t[k] for t in runs):8.3f}")
    say(f"edges: {r.edges['source'].size} feasible of {r.n_candidates} candidates, "
        f"{cfg.check_points} grid points each")

    X, durations = r.waypoints, r.durations
    src, dst, dur = edges.candidates(X, durations)
    sel = np.flatnonzero(np.array(X.modes)[src] == "L")
    xs, xf, h = X.states[src[sel]], X.states[dst[sel]], durations[dur[sel]]
    s = fz.grid(cfg.check_points)
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        fz.edge_margins(m, "L", xs, xf, h, s, m.params)
        times.append(time.perf_counter() - t0)
    batched = statistics.median(times)
    probe = m.function("probe_L")
    n_loop = min(200, sel.size)
    p = m.params
    t0 = time.perf_counter()
    for i in range(n_loop):
        for sk in s:
            probe(xs[i], xf[i], h[i], sk, p)
    looped = (time.perf_counter() - t0) / n_loop * sel.size
    say("")
    say("edge checks (mode L candidates)")
    say(f"{'method':>34} {'edges/s':>10} {'ratio':>7}")
    say(f"{'batched C call (edge_margins)':>34} {sel.size / batched:10.0f} {'1.0':>7}")
    say(f"{'one raw runtime call per point':>34} {sel.size / looped:10.0f} {looped / batched:7.1f}x slower")

    # The gait and stop designs' objective: two edges at a time, thousands of times.
    lim = build.design_limits(build.limits_of(cfg, m.params, list(m.param_layout)), cfg.margins.design_slack)
    prepared = fz.EdgeMargins(m, "L", 2, s, m.params, lim.clearance)
    pair = (xs[:2], xf[:2], h[:2])
    rows = [("EdgeMargins (batch built once)", lambda: prepared(*pair)),
            ("edge_margins", lambda: fz.edge_margins(m, "L", *pair, s, m.params, lim.clearance))]
    per_call = [_per_call(fn) for _, fn in rows]
    mg = prepared(*pair)
    say("")
    say("the designs' two-edge check, per call (us, median of 7 x 500)")
    for (name, _), us in zip(rows, per_call):
        say(f"{name:>34} {us:10.1f} {us / per_call[0]:7.2f}x")
    say(f"{'violation of those margins':>34} {_per_call(lambda: fz.violation(mg, lim)):10.1f}")
    return 0


def _per_call(fn, n=500, trials=7) -> float:
    ts = []
    for _ in range(trials):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        ts.append((time.perf_counter() - t0) / n)
    return statistics.median(ts) * 1e6


if __name__ == "__main__":
    sys.exit(run())
