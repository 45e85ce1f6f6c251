"""Before/after check of a change that must keep the results: a fixed set of runs (every law nominal,
noise, model error alike and apart, level 3, a fall, two pushes), their r.x, r.u, r.t, r.lam,
r.margins, r.events, r.segments, success and failure, dumped by one checkout and compared with
another's (not a benchmark; not in BENCHMARKS).

    PYTHONPATH=<old checkout> python bench/same_runs.py dump old.pkl     (with that checkout's build/)
    PYTHONPATH=<new checkout> python bench/same_runs.py dump new.pkl
    python bench/same_runs.py compare old.pkl new.pkl                   (ALL OK: within 1e-12)
"""
import pickle, sys
import numpy as np

RUNS = [("nominal-" + law, dict(law=law)) for law in ("level1", "tracking", "replan", "level2", "level3")]
RUNS += [("noise0.05s4", dict(noise=0.05, seed=4)),
         ("me0.03s1", dict(model_error=0.03, seed=1)),
         ("me0.10s3", dict(model_error=0.10, seed=3)),
         ("me0.10s3-l3", dict(model_error=0.10, seed=3, law="level3")),
         ("apart0.03s5", dict(model_error=0.03, seed=5, model_error_legs="apart")),
         ("me0.05s7-l1", dict(model_error=0.05, seed=7, law="level1")),
         ("noise0.01s3-l3", dict(noise=0.01, seed=3, law="level3")),
         ("push", dict(push=(1.55, 12.0))), ("push-", dict(push=(2.7, -15.0)))]

def dump(out):
    import runtime
    from runtime.sim.simulator import Push
    m = runtime.load_model(); g = runtime.load_graphs(model=m)
    res = {}
    for name, kw in RUNS:
        kw = dict(kw)
        if "push" in kw:
            t, i = kw.pop("push"); kw["pushes"] = [Push(t, i)]
        r = runtime.simulate(model=m, graphs=g, **kw)
        res[name] = dict(x=r.x, u=r.u, t=r.t, events=[tuple(e) for e in r.events],
                         segments=[tuple(s) for s in r.segments], success=r.success,
                         failure=None if r.failure is None else (str(r.failure.kind), r.failure.t),
                         mar=r.margins, lam=r.lam, stats=None)
        print(name, r.success, len(r.t), len(r.events), len(r.segments), r.failure)
    pickle.dump(res, open(out, "wb"))

def compare(a, b):
    A, B = pickle.load(open(a, "rb")), pickle.load(open(b, "rb"))
    worst = 0.0; ok = True
    for name in A:
        ra, rb = A[name], B[name]
        msgs = []
        for k in ("x", "u", "t", "lam", "mar"):
            if ra[k].shape != rb[k].shape:
                msgs.append(f"{k} shape {ra[k].shape} vs {rb[k].shape}"); continue
            with np.errstate(invalid="ignore"):
                d = np.nanmax(np.abs(ra[k] - rb[k])) if ra[k].size else 0.0
            same_nan = np.array_equal(np.isnan(ra[k]), np.isnan(rb[k]))
            if k in ("x", "u", "t"):
                worst = max(worst, d)
            if d > 1e-12 or not same_nan:
                msgs.append(f"{k} max diff {d:.3g}")
            elif d > 0:
                msgs.append(f"{k} {d:.1e}")
        for k in ("success", "failure"):
            if ra[k] != rb[k]:
                msgs.append(f"{k}: {ra[k]} vs {rb[k]}")
        for k in ("events", "segments"):
            if len(ra[k]) != len(rb[k]):
                msgs.append(f"{k} count {len(ra[k])} vs {len(rb[k])}"); continue
            for ea, eb in zip(ra[k], rb[k]):
                for fa, fb in zip(ea, eb):
                    if isinstance(fa, float):
                        if abs(fa - fb) > 1e-12: msgs.append(f"{k} {ea} vs {eb}"); break
                    elif fa != fb: msgs.append(f"{k} {ea} vs {eb}"); break
        bad = any("diff" in s or "count" in s or "shape" in s or " vs " in s for s in msgs)
        ok &= not bad
        print(f"{'FAIL' if bad else 'ok  '} {name:16s} {'; '.join(msgs[:6]) or 'bit-for-bit'}")
    print("ALL OK" if ok else "DIFFERENCES", f"(worst |dx|,|du|,|dt| {worst:.3g})")

if __name__ == "__main__":
    dump(sys.argv[2]) if sys.argv[1] == "dump" else compare(sys.argv[2], sys.argv[3])
