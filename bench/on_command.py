"""On-command sweep (docs/robustness.md, "Walking at the commanded speed"): completes and on-command
counts of the paper's scenario over seeds, for one axis level and one set of controller options.

    python -m bench.on_command --axis model_error --level 0.03 --seeds 100 [--options '{"estimate": false}']
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor

_M = _G = None


def _load():
    global _M, _G
    if _M is None:
        import runtime
        _M = runtime.load_model()
        _G = runtime.load_graphs(model=_M)
    return _M, _G


def run_one(args):
    axis, level, seed, law, options = args
    import runtime
    from runtime.core.command import on_command, tolerance_for
    m, g = _load()
    kw = dict(model=m, graphs=g, seed=seed, law=law, friction_limit=1.0, controller_options=options or None)
    if axis == "noise":
        kw["noise"] = level
    else:
        kw["model_error"] = level
        kw["model_error_legs"] = "apart" if axis == "model_error_apart" else "alike"
    opts = dict(options or {})
    kw["controller_options"] = opts or None
    r = runtime.simulate(**kw)
    tol = tolerance_for(level) if axis != "noise" else 0.05
    oc = on_command(r, g, tol=tol)
    speeds = [p.speed for p in oc.phases]
    return seed, bool(r.success), bool(oc.ok), oc.reason, speeds


def sweep(axis, level, seeds, law="level2", options=None, workers=2):
    tasks = [(axis, level, s, law, options) for s in seeds]
    from runtime.analysis.threads import one_blas_thread
    with ProcessPoolExecutor(workers, initializer=one_blas_thread) as ex:
        out = list(ex.map(run_one, tasks))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--axis", default="model_error", choices=("noise", "model_error", "model_error_apart"))
    ap.add_argument("--level", type=float, action="append")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--law", default="level2")
    ap.add_argument("--options", default="{}")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("-v", action="store_true")
    a = ap.parse_args(argv)
    opts = json.loads(a.options)
    for level in a.level or [0.03]:
        t0 = time.time()
        out = sweep(a.axis, level, range(a.first, a.first + a.seeds), a.law, opts, a.workers)
        comp = sum(o[1] for o in out)
        onc = sum(o[2] for o in out)
        print(f"{a.axis} {level:g} {a.options}: completes {comp}/{len(out)}, on command {onc}/{len(out)} "
              f"({time.time() - t0:.0f} s)", flush=True)
        reasons = collections.Counter((o[3] or "").split(":")[0][:60] for o in out if not o[2])
        for k, v in reasons.most_common(6):
            print(f"   {v:3d}  {k}")
        if a.v:
            for o in out:
                if not o[2]:
                    print("   seed", o[0], o[3])


if __name__ == "__main__":
    main()
