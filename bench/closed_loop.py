"""Closed-loop speed: the paper's scenario as a real-time factor, the cost of one control tick, and the
controller's per-tick cost from Python for every variant.

Rows, each beside a named alternative measured in the same run:
- real-time factor (simulated s / wall s) of `runtime.simulate()` at 1 kHz with level1 and the
  default law, and at 500 Hz;
- per tick: the chained C loop (runtime.sim.loop, one C call per segment) against one Python call per tick
  of the same compiled tick_L, and against MuJoCo's mj_step (bench.mujoco_biped) when installed;
- Controller.step per variant over its own nominal run (median, 99th percentile, max) beside the raw
  compiled law, the same law evaluated by CasADi, and the level-2/3 pieces (one region check, one
  search), against the 1 ms budget of a 1 kHz loop.
"""
from __future__ import annotations

import sys
import time
from typing import TextIO

import numpy as np

import runtime
from runtime.sim.loop import TickLoop
from runtime.core.replanning import Replanner

TRIALS = 15


def _median(fn, trials=TRIALS):
    ts = []
    for _ in range(trials):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), ts


def _rtf(m, g, dt, output, law=None):
    kw = dict(model=m, graphs=g, dt=dt, **({} if law is None else {"law": law}))
    r = runtime.simulate(**kw)
    wall, _ = _median(lambda: runtime.simulate(**kw))
    ticks = int(np.sum(np.diff(r.t) > 0))
    print(f"  paper scenario, {r.settings['law']:>8}, control at {1 / dt:>5.0f} Hz: {r.duration:.2f} s simulated in {wall * 1e3:6.2f} ms "
          f"-> real-time factor {r.duration / wall:6.0f}x  ({ticks} ticks, {wall / ticks * 1e6:.2f} us per tick "
          f"all in; success {r.success})", file=output)
    return r.duration / wall


def _tick_costs(m, g, output):
    x0 = np.array(g.waypoints[g.index("b1")])
    xf = np.array(g.waypoints[g.index("c1")])
    p = m.params
    n = 190
    loop = TickLoop(m, "L")
    fb = runtime.Controller(m, g).fb   # the default variant's feedback selector
    loop.set_segment(xs=x0, xf=xf, h=0.19, fb=fb, pc=p, pp=p)
    loop.reserve(n)
    loop.per["t"][:n] = np.arange(n) * 1e-3
    loop.per["dt"][:n] = 1e-3
    loop.per["hold"][:n] = 1e-3
    chained, _ = _median(lambda: loop.run(x0, n), trials=51)
    tick = m.function("tick_L")
    w = np.zeros(5)

    def python_loop():
        x = x0
        for k in range(n):
            x = tick(x, x0, xf, 0.19, k * 1e-3, 1e-3, 1e-3, w, fb, p, p)[0]
    pyloop, _ = _median(python_loop, trials=51)
    c_us, py_us = chained / n * 1e6, pyloop / n * 1e6
    print(f"  one tick (RK4, 1 ms, law inside), median over {n}-tick edges:", file=output)
    print(f"    chained in C (runtime.sim.loop)      {c_us:7.2f} us   1.0x", file=output)
    print(f"    one Python call per tick         {py_us:7.2f} us   {py_us / c_us:4.1f}x", file=output)
    try:
        from bench import mujoco_biped
    except ImportError:
        mujoco_biped = None
    if mujoco_biped is not None and mujoco_biped.available():
        import io
        rows = mujoco_biped.run(io.StringIO(), repeats=7)
        for r in rows:
            if r["name"].startswith("mujoco"):
                print(f"    {r['name']:<32} {r['us_per_step']:7.2f} us   {r['us_per_step'] / c_us:4.1f}x", file=output)
    else:
        print("    MuJoCo mj_step: not installed (pip install -e '.[bench]')", file=output)
    return c_us


def _controller_costs(m, g, output):
    """Per tick of the paper's scenario, each variant: Controller.step fed the states of that variant's
    own nominal run, so its waypoints, landings and level-2/3 checks come where they do in a run."""
    from runtime.core.controller import LAWS
    print("  controller per tick from Python (us), the paper's scenario: median / 99th percentile / max",
          file=output)
    x = np.array(g.waypoints[g.index("a1")])
    for law in LAWS:
        r = runtime.simulate(model=m, graphs=g, law=law)
        c = runtime.Controller(m, g, law=law, hold=1e-3)
        c.start(0.0, r.x[0], "L", r.segments[0].source)
        switches = {p.start: p.graph for p in r.phases[1:]}
        ts = np.empty(len(r.t))
        for k in range(len(r.t)):
            for s0 in [s0 for s0 in switches if s0 <= r.t[k]]:
                c.set_graph(switches.pop(s0))
            t0 = time.perf_counter()
            c.step(r.t[k], r.x[k], r.mode[k])
            ts[k] = time.perf_counter() - t0
        us = ts * 1e6
        extra = ""
        if c.replanner is not None:
            extra = f"  (level-2/3 searches {c.replanner.stats['level2'] + c.replanner.stats['level3']})"
        print(f"    Controller.step {law:<9}        {np.median(us):7.2f} / {np.percentile(us, 99):7.2f} / "
              f"{us.max():8.1f}{extra}", file=output)
    c = runtime.Controller(m, g, graph="low", hold=1e-3)
    c.start(0.0, x, "L", "a1")
    seg = c.segment
    n = 20000
    law = m.function("law_L")
    raw = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        law(x, seg.xs, seg.xf, seg.h, 0.05, 1e-3, c.fb, c.params)
        raw[k] = time.perf_counter() - t0
    print(f"    raw compiled law_L ({c.law})     {np.median(raw) * 1e6:7.2f} / {np.percentile(raw, 99) * 1e6:7.2f}",
          file=output)
    try:
        from model import closed_loop
        f = closed_loop.law("L")
        cas = np.empty(2000)
        for k in range(cas.size):
            t0 = time.perf_counter()
            f(x, seg.xs, seg.xf, seg.h, 0.05, 1e-3, c.fb, c.params)
            cas[k] = time.perf_counter() - t0
        print(f"    the same law in CasADi           {np.median(cas) * 1e6:7.2f} / {np.percentile(cas, 99) * 1e6:7.2f}",
              file=output)
    except ImportError:
        pass
    rp = Replanner(m, g, g.params)
    xb = np.array(g.waypoints[g.index("b1")])
    xb[5] += 1.2
    for name, fn in (("one region check", lambda: rp.margins("L", xb, g.waypoints[g.index("c1")], 0.19)),
                     ("level-2 search", lambda: rp.level2("low", "L", xb)),
                     ("level-3 search (16 samples)", lambda: rp.level3("low", "L", xb))):
        ts = np.array([_median(fn, trials=1)[0] for _ in range(200)]) * 1e6
        print(f"    {name:<32} {np.median(ts):7.1f} / {np.percentile(ts, 99):7.1f}", file=output)
    print("    (budget of a 1 kHz loop: 1000 us)", file=output)


def run(output: TextIO = sys.stdout) -> None:
    m = runtime.load_model()
    g = runtime.load_graphs(model=m)
    _rtf(m, g, 1e-3, output, law="level1")
    _rtf(m, g, 1e-3, output)
    _rtf(m, g, 2e-3, output)
    _tick_costs(m, g, output)
    _controller_costs(m, g, output)
