"""Closed-loop speed: the paper's scenario as a real-time factor, the cost of one control tick, and the
controller's per-tick cost from Python for every variant.

Rows, each beside a named alternative measured in the same run:
- real-time factor (simulated s / wall s) of `runtime.simulate()` at 1 kHz for every law, and the
  default law at 500 Hz; for the laws with the online estimator, beside its linearizations in line
  instead of on the second thread, for level 1 and tracking beside every landing in Python and
  beside every arrival and landing in Python (no hand-over in the chunk's call), the default and
  its alternatives run in turn, trial by trial;
- per tick: the chained C loop (runtime.sim.loop, one C call per segment) for the specialized ticks of
  level 1 and level 2 (contract.layouts.law_variant) and the general tick_L, the specialized ones
  also from the library built for the x86-64 baseline (build/baseline) when the default one is built
  for x86-64-v3 (contract/isa.py), against one Python call per tick of the same compiled tick, and
  against MuJoCo's mj_step (bench.mujoco_biped) when installed;
- Controller.step per variant over its own nominal run (median, 99th percentile, max), its fast path
  beside its general path (Controller.fast = False), and beside the raw compiled law, the same law evaluated by CasADi, and the level-2/3 pieces (one region check, the
  ranking, one search), against the 1 ms budget of a 1 kHz loop;
- the worst Controller.step over a 100-seed +-3 % model-error sweep per searching law (wall time and
  the thread's CPU time, which leaves out the time the OS gave other processes), against 500 us:
  step alone beside step with Controller.idle() after it (the estimator's work out of step), and
  level 2 with idle on robots whose legs differ (its target corrections at waypoints), and the
  controller with its work spread over ticks (Controller search_delay 1 for level 2, 2 for level 3,
  runs simulated with it) beside it in line; each seed
  replayed three times, and beside the first replay's maximum the maximum over steps of each step's
  least CPU time in the three (the controller's own worst step, without the machine's noise).
The machine's load (os.getloadavg) is printed with the rows: on a shared machine the wall-time maxima
are the scheduler's.
"""
from __future__ import annotations

import gc
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import TextIO

import numpy as np

import runtime
from runtime.sim.loop import TickLoop
from runtime.core.replanning import Replanner

REPO = Path(__file__).resolve().parent.parent

TRIALS = 15


def _median(fn, trials=TRIALS):
    ts = []
    for _ in range(trials):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), ts


def _alternating(fn, alts, trials=TRIALS):
    """fn and each of alts run in turn, trial by trial, so all see the same minutes of a machine whose
    speed moves: fn's median, and for each alternative its median and the median of the paired ratios
    alt / fn. Each runs once untimed first (its first call's set-up: buffers, a thread)."""
    fs = (fn, *alts)
    for f in fs:
        f()
    ts = [[] for _ in fs]
    for _ in range(trials):
        for f, t in zip(fs, ts):
            t0 = time.perf_counter()
            f()
            t.append(time.perf_counter() - t0)
    a = np.array(ts[0])
    return float(np.median(a)), [(float(np.median(b)), float(np.median(np.array(b) / a))) for b in ts[1:]]


def _rtf(m, g, dt, output, law=None):
    """The real-time factor; for a law with the online estimator, beside its linearizations in line
    instead of on the second thread (runtime/sim/worker.py), and for a law that hands over in the
    chunk's call, beside every landing in Python and beside every arrival and landing in Python:
    the default and its alternatives run in turn."""
    from runtime.sim import worker
    from runtime.sim.simulator import Simulator
    kw = dict(model=m, graphs=g, dt=dt, **({} if law is None else {"law": law}))
    r = runtime.simulate(**kw)

    def run():
        runtime.simulate(**kw)

    def in_line():
        with worker.threads_off():
            runtime.simulate(**kw)

    def with_off(flag):
        def off():
            setattr(Simulator, flag, False)
            try:
                runtime.simulate(**kw)
            finally:
                setattr(Simulator, flag, True)
        return off

    alts = []
    if runtime.Controller(m, g, **({} if law is None else {"law": law})).estimator is not None \
            and worker.estimator_thread(m, 1) is not None:
        alts.append(("estimator in line (no second thread)", in_line, "the thread's gain"))
    elif r.settings["law"] in ("level1", "tracking"):   # the laws that hand over in the chunk's call
        alts.append(("every landing in Python (Simulator.LANDINGS off)", with_off("LANDINGS"),
                     "the landings' gain"))
        alts.append(("every arrival and landing in Python (Simulator.HANDOVER off)", with_off("HANDOVER"),
                     "the hand-over's gain"))
    rows = []
    if not alts:
        wall, _ = _median(run)
    else:   # all in turn with the default
        wall, out = _alternating(run, [fn for _, fn, _ in alts])
        rows = [(name, other, gain, ratio) for (name, _, gain), (other, ratio) in zip(alts, out)]
    ticks = int(np.sum(np.diff(r.t) > 0))
    print(f"  paper scenario, {r.settings['law']:>8}, control at {1 / dt:>5.0f} Hz: {r.duration:.2f} s simulated in {wall * 1e3:6.2f} ms "
          f"-> real-time factor {r.duration / wall:6.0f}x  ({ticks} ticks, {wall / ticks * 1e6:.2f} us per tick "
          f"all in; success {r.success})", file=output)
    for name, other, gain, ratio in rows:
        print(f"  {'':>24}{name}: {other * 1e3:6.2f} ms -> {r.duration / other:6.0f}x; "
              f"{gain} {ratio:.2f}x (median of the paired ratios, runs in turn)", file=output)
    return r.duration / wall


def _load():
    return "load %.2f %.2f %.2f" % os.getloadavg()


def _baseline_model(m, output):
    """The same library built for the x86-64 baseline (GBMPC_ISA=baseline, contract/isa.py) in
    build/baseline, the named alternative of a library built for x86-64-v3; None when the default
    build already is the baseline."""
    from contract import isa
    if m.manifest.get("isa", isa.BASELINE) == isa.BASELINE:
        return None
    folder = m.build_dir / "baseline"
    cmd = [sys.executable, "-m", "codegen", "--build-dir", str(folder)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO,
                          env={**os.environ, isa.ENV: isa.BASELINE})
    if proc.returncode != 0:
        raise RuntimeError(f"command {' '.join(cmd)} failed:\n{proc.stderr}")
    output.write("    " + proc.stdout)
    return runtime.load_model(folder)


def _tick_costs(m, g, output):
    from contract.layouts import law_variant
    x0 = np.array(g.waypoints[g.index("b1")])
    xf = np.array(g.waypoints[g.index("c1")])
    p = m.params
    n = 190
    print(f"  one tick (RK4, 1 ms, law inside), median over {n}-tick edges ({_load()}):", file=output)
    base = _baseline_model(m, output)

    def chained(model, ctrl, var):
        loop = TickLoop(model, "L", variant=var)
        loop.set_segment(xs=x0, xf=xf, h=0.19, fb=ctrl.fb, pc=p, pp=p,
                         u_end=model.function("final_torque_L")(x0, xf, 0.19, p))
        loop.reserve(n)
        loop.per["t"][:n] = np.arange(n) * 1e-3
        loop.per["dt"][:n] = 1e-3
        loop.per["hold"][:n] = 1e-3
        t, _ = _median(lambda: loop.run(x0, n), trials=51)
        return t / n * 1e6

    c_us = None
    isa_name = m.manifest.get("isa", "baseline")
    for law in ("level1", "level2"):
        ctrl = runtime.Controller(m, g, law=law)
        for var in dict.fromkeys((law_variant(ctrl.feedback), "")):
            us = chained(m, ctrl, var)
            c_us = c_us or us
            print(f"    chained in C, {law:<7} tick_{var}L{' ' * (10 - len(var))}{us:7.2f} us   {us / c_us:4.1f}x"
                  f"  ({isa_name})", file=output)
            if base is not None and var:
                b_us = chained(base, ctrl, var)
                print(f"    chained in C, {law:<7} tick_{var}L{' ' * (10 - len(var))}{b_us:7.2f} us   "
                      f"{b_us / c_us:4.1f}x  (baseline x86-64 build: {b_us / us:.2f}x the {isa_name} one's)",
                      file=output)
    fb = runtime.Controller(m, g).fb   # the default variant's feedback selector
    tick = m.function("tick_L")
    w = np.zeros(5)
    u_end = m.function("final_torque_L")(x0, xf, 0.19, p)
    seg = m.function("segment_L")(x0, xf, 0.19, fb, p, p, u_end)

    def python_loop():
        x = x0
        for k in range(n):
            x = tick(x, x0, xf, 0.19, k * 1e-3, 1e-3, 1e-3, w, fb, p, p, u_end, seg)[0]
    pyloop, _ = _median(python_loop, trials=51)
    py_us = pyloop / n * 1e6
    print(f"    one Python call per tick (tick_L)    {py_us:7.2f} us   {py_us / c_us:4.1f}x", file=output)
    try:
        from bench import mujoco_biped
    except ImportError:
        mujoco_biped = None
    if mujoco_biped is not None and mujoco_biped.available():
        import io
        rows = mujoco_biped.run(io.StringIO(), repeats=7)
        for r in rows:
            if r["name"].startswith("mujoco"):
                print(f"    {r['name']:<36} {r['us_per_step']:7.2f} us   {r['us_per_step'] / c_us:4.1f}x", file=output)
    else:
        print("    MuJoCo mj_step: not installed (pip install -e '.[bench]')", file=output)
    return c_us


def _controller_costs(m, g, output):
    """Per tick of the paper's scenario, each variant: Controller.step fed the states of that variant's
    own nominal run, so its waypoints, landings and level-2/3 checks come where they do in a run."""
    from runtime.core.controller import LAWS
    print(f"  controller per tick from Python (us), the paper's scenario: median / 99th percentile / max "
          f"({_load()})", file=output)
    print("    (each law: step's fast path, then its general path, Controller.fast = False, in the same minute)",
          file=output)
    x = np.array(g.waypoints[g.index("a1")])
    for law in LAWS:
        r = runtime.simulate(model=m, graphs=g, law=law)
        medians = []
        for fast in (True, False):
            ts, cpu, c = _replay(m, g, r, law, fast=fast)
            us = ts * 1e6
            medians.append(np.median(us))
            extra = ""
            if c.replanner is not None:
                extra = f"  (level-2/3 searches {c.replanner.stats['level2'] + c.replanner.stats['level3']})"
            name = f"Controller.step {law}" if fast else "  general path"
            ratio = "" if fast else f"  median {medians[1] / medians[0]:4.1f}x the fast path's"
            print(f"    {name:<34} {np.median(us):7.2f} / {np.percentile(us, 99):7.2f} / "
                  f"{us.max():8.1f}  (max CPU {cpu.max() * 1e6:6.1f}){extra}{ratio}", file=output)
        if c.estimator is not None:   # the estimator's queued work in idle() after each step instead
            ts, cpu, c = _replay(m, g, r, law, idle=True)
            us = ts * 1e6
            print(f"    {'  with idle() after each step':<34} {np.median(us):7.2f} / {np.percentile(us, 99):7.2f} / "
                  f"{us.max():8.1f}  (max CPU {cpu.max() * 1e6:6.1f})", file=output)
    c = runtime.Controller(m, g, graph="low", hold=1e-3)
    c.start(0.0, x, "L", "a1")
    seg = c.segment
    n = 20000
    law = m.function("law_L")
    u_end = c.final_torque(seg)
    raw = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        law(x, seg.xs, seg.xf, seg.h, 0.05, 1e-3, c.fb, c.params, u_end)
        raw[k] = time.perf_counter() - t0
    print(f"    raw compiled law_L ({c.law})     {np.median(raw) * 1e6:7.2f} / {np.percentile(raw, 99) * 1e6:7.2f}",
          file=output)
    try:
        from model import closed_loop
        f = closed_loop.law("L")
        cas = np.empty(2000)
        for k in range(cas.size):
            t0 = time.perf_counter()
            f(x, seg.xs, seg.xf, seg.h, 0.05, 1e-3, c.fb, c.params, u_end)
            cas[k] = time.perf_counter() - t0
        print(f"    the same law in CasADi           {np.median(cas) * 1e6:7.2f} / {np.percentile(cas, 99) * 1e6:7.2f}",
              file=output)
    except ImportError:
        pass
    rp = Replanner(m, g, g.params)
    xb = np.array(g.waypoints[g.index("b1")])
    xb[5] += 1.2
    xc = g.waypoints[g.index("c1")]
    states = [xb + np.r_[np.zeros(6), 1e-9 * k, np.zeros(3)] for k in range(200)]   # no memoized ranking
    for name, fn in (("one region check", lambda x: rp.check("L", x, xc, 0.19)),
                     ("level-2 ranking (J* of all pairs)", lambda x: rp.ranked("low", "L", x)),
                     ("level-2 search", lambda x: rp.level2("low", "L", x)),
                     ("level-3 search (16 samples)", lambda x: rp.level3("low", "L", x)),
                     ("level 2 then level 3", lambda x: (rp.level2("low", "L", x), rp.level3("low", "L", x)))):
        ts = np.array([_median(lambda: fn(x), trials=1)[0] for x in states]) * 1e6
        print(f"    {name:<34} {np.median(ts):7.1f} / {np.percentile(ts, 99):7.1f}", file=output)
    print("    (budget of a 1 kHz loop: 1000 us)", file=output)


def _replay(m, g, r, law, fast=True, idle=False, search_delay=0):
    """Controller.step over the states of run r: wall and thread-CPU seconds per call (fast: step's
    fast path, else its general one; idle: Controller.idle() after each step, untimed, as a loop that
    sends the torque first and then does the background work; search_delay: the Controller's), and
    the controller."""
    c = runtime.Controller(m, g, law=law, hold=r.settings["dt"], search_delay=search_delay)
    c.fast = fast
    c.start(0.0, r.x[0], "L", r.segments[0].source)
    # What a robot's process does before its loop: the first step's allocations, and the objects it
    # holds frozen out of the cyclic collector's passes (docs/performance.md).
    c.prepare()
    gc.collect()
    gc.freeze()
    switches = {p.start: p.graph for p in r.phases[1:]}
    wall, cpu = np.empty(len(r.t)), np.empty(len(r.t))
    clock, thread = time.perf_counter_ns, time.thread_time_ns
    for k in range(len(r.t)):
        for s0 in [s0 for s0 in switches if s0 <= r.t[k]]:
            c.set_graph(switches.pop(s0))
        tk, xk, mk = r.t[k], r.x[k], r.mode[k]
        c0 = thread()      # a system call: outside the wall-time window
        t0 = clock()
        c.step(tk, xk, mk)
        t1 = clock()
        cpu[k], wall[k] = thread() - c0, t1 - t0
        if idle:
            c.idle()
    gc.unfreeze()
    return wall * 1e-9, cpu * 1e-9, c


def _worst_case_sweep(m, g, output, seeds=100, level=0.03, replays=3):
    """The worst Controller.step of the searching laws over a model-error sweep (each seed's run
    replayed `replays` times with step alone, and as many with idle() after each step).

    A step's work is the same in every replay; the machine's noise (an interrupt or the hypervisor
    charged to the thread) is not, and lands on other steps each time. So beside the first replay's
    maximum, the row reports the maximum over steps of each step's least CPU time over the replays:
    the controller's own worst step (docs/performance.md, "The worst step"). The rows with a
    search_delay (runtime.Controller) leave a search to the next ticks, the named alternative of
    searching in the tick of the failed check; their runs are simulated with it too."""
    print(f"  worst Controller.step over {seeds} seeds at +-{level:.0%} model error (us; {_load()}):", file=output)
    print("    (step alone: it runs the estimator's queued work on quiet ticks; with idle: the loop calls "
          "Controller.idle() after each step, as a robot's would once the torque is out; "
          f"'worst work': the maximum over steps of a step's least CPU time in {replays} replays)", file=output)
    rows = [(law, idle, "alike", 0) for law in ("level2", "level3") for idle in (False, True)]
    rows += [("level2", True, "apart", 0), ("level2", True, "alike", 1), ("level3", False, "alike", 2),
             ("level3", True, "alike", 2)]
    for law, idle, legs, delay in rows:
        walls, cpus, least, searches = [], [], [], 0
        for seed in range(seeds):
            r = runtime.simulate(model=m, graphs=g, law=law, model_error=level, model_error_legs=legs, seed=seed,
                                 controller_options={"search_delay": delay})
            reps = [_replay(m, g, r, law, idle=idle, search_delay=delay) for _ in range(replays)]
            w, c, ctrl = reps[0]
            walls.append(w)
            cpus.append(c)
            least.append(np.min([rc for _, rc, _ in reps], axis=0))
            searches += sum(1 for h in ctrl.history if h[2].startswith(("level", "no-alt")))
        w, c, lc = (np.concatenate(a) * 1e6 for a in (walls, cpus, least))
        name = law + (" with idle" if idle else "") + (", legs apart" if legs == "apart" else "") \
            + (f", search_delay {delay}" if delay else "")
        print(f"    {name:<45} median {np.median(w):5.2f}, p99 {np.percentile(w, 99):6.2f}, p99.99 "
              f"{np.percentile(w, 99.99):7.1f}, max wall {w.max():7.1f}, max CPU {c.max():6.1f}, "
              f"worst work {lc.max():6.1f} over {w.size} steps ({searches} searches)  budget 500", file=output)


def run(output: TextIO = sys.stdout) -> None:
    from runtime.core.controller import LAWS
    m = runtime.load_model()
    g = runtime.load_graphs(model=m)
    print(f"  ({_load()}; {os.cpu_count()} cores)", file=output)
    for law in LAWS:
        _rtf(m, g, 1e-3, output, law=law)
    _rtf(m, g, 2e-3, output)
    _tick_costs(m, g, output)
    _controller_costs(m, g, output)
    _worst_case_sweep(m, g, output)
