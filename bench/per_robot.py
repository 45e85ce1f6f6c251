"""Upper bounds for a controller that re-designs its graphs for the robot it finds (docs/robustness.md,
"Why the stored gaits leave the region"). Each robot is one the model-error sweep draws (same seed,
same draw as runtime.simulate); the controller is told the robot's parameters (an oracle).

    python -m bench.per_robot rebuild  --level 0.03 --seeds 0-8 [--auto]
        graphs built for the robot with the default configuration ([robot] set to its parameters;
        --auto: low and high with gamma = "auto"), then the paper's scenario on them
    python -m bench.per_robot redesign --level 0.03 --seeds 2,39,44,93 [--gaits low,high] [--stored]
        the stored graph with the gaits' cycles re-optimized for the robot by Nelder-Mead (velocities
        from the stored ones, T1 kept; heel-strike postures corrected onto the ground for its lengths,
        or --stored: kept, the impact's height ignored), the rest of the graph as stored
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import tempfile

import numpy as np

LABELS = {"low": "1", "high": "2"}
AUTO_GAITS = '''gaits = "extend"
[[gait]]
name = "low"
stride = 0.20
period = 0.40
clearance = 0.03
gamma = "auto"
label = "1"
[[gait]]
name = "high"
stride = 0.40
period = 0.50
clearance = 0.05
gamma = "auto"
label = "2"
'''


def _seeds(text):
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def robot(graphs, level, seed, legs="alike"):
    from runtime.sim.simulator import perturbed_params
    return perturbed_params(np.array(graphs.params), graphs.param_layout, level, np.random.default_rng([seed, 1]), legs)


def walk(model, graphs, pp, seed, level):
    """The paper's scenario on graphs (whose parameters the controller takes) with plant pp."""
    import runtime
    from runtime.core.command import on_command, tolerance_for
    r = runtime.simulate(model=model, graphs=graphs, plant_params=pp, seed=seed, friction_limit=1.0)
    oc = on_command(r, graphs, tol=tolerance_for(level))
    return r.success, oc.ok, oc.reason


def rebuild(model, g0, level, seed, auto, folder):
    """Graphs built for the robot; (built, completes, on command, reason)."""
    import runtime
    pp = robot(g0, level, seed)
    cfg = os.path.join(folder, f"robot{seed}.toml")
    out = cfg.replace(".toml", ".h5")
    with open(cfg, "w") as f:
        f.write((AUTO_GAITS if auto else "") + "[robot]\n"
                + "".join(f"{n} = {float(v)!r}\n" for n, v in zip(g0.param_layout, pp) if n != "g"))
    proc = subprocess.run([sys.executable, "-m", "graphbuild", "--no-progress", "--config", cfg, "--out", out],
                          capture_output=True, text=True)
    if proc.returncode:
        lines = [ln.strip() for ln in proc.stderr.splitlines() if ln.strip().startswith("- ")]
        return False, False, False, (lines[0] if lines else proc.stderr.strip().splitlines()[-1])[:160]
    return (True,) + walk(model, runtime.load_graphs(out, model=model), pp, seed, level)


def redesign_cycle(model, g0, W, pp, gait, stored_postures):
    """Re-optimize one gait's cycle in the waypoint array W (in place) for parameters pp."""
    from graphbuild import build, config, gaits
    from graphbuild import feasibility as gfz
    from runtime.core.targets import corrected_waypoints
    cfg = config.default()
    names = list(g0.waypoint_names)
    lab = LABELS[gait]
    Wc = W if stored_postures else corrected_waypoints(model, g0, pp, joints="swing")
    qb, qc = W[names.index("b" + lab)][:5], Wc[names.index("c" + lab)][:5]
    vb, vc = W[names.index("b" + lab)][5:], W[names.index("c" + lab)][5:]
    T = next(x for x in cfg.gaits if x.name == gait).period
    E = g0.edges
    d = E.duration[(E.source == names.index("a" + lab)) & (E.target == names.index("b" + lab))]
    T1 = float(d[d < T].min())
    lim = build.design_limits(build.limits_of(cfg, pp, list(model.param_layout)), cfg.margins.design_slack)
    s = gfz.grid(cfg.check_points)

    check = gaits.design_check(model, pp, cfg.R, lim, s)   # built once, as gaits.design's
    H = gaits.landing_map(model, pp, qc)

    def cost(z):
        return gaits._evaluate(model, pp, cfg.R, lim, s, qb, qc, T, np.r_[z, T1], on_ground=not stored_postures,
                               check=check, H=H)[0]

    before = cost(np.r_[vb, vc])
    best, *_ = gaits.minimize_restarts(cost, np.r_[vb, vc], lambda k, z: np.full(10, 0.2 if k == 0 else 0.05),
                                       2, 3000, 1e-7, 1e-6, 0)
    for k, v in gaits.cycle_states(model, pp, qb, qc, best.x[:5], best.x[5:]).items():
        W[names.index(k + lab)] = v
    return before, best.fun


def main(argv=None):
    import runtime
    ap = argparse.ArgumentParser(prog="python -m bench.per_robot")
    ap.add_argument("what", choices=("rebuild", "redesign"))
    ap.add_argument("--level", type=float, default=0.03)
    ap.add_argument("--seeds", default="0-8")
    ap.add_argument("--auto", action="store_true", help="rebuild: low and high with gamma = \"auto\"")
    ap.add_argument("--gaits", default="low,high", help="redesign: the gaits whose cycles are re-optimized")
    ap.add_argument("--stored", action="store_true", help="redesign: keep the stored postures")
    a = ap.parse_args(argv)
    m = runtime.load_model()
    g0 = runtime.load_graphs(model=m)
    seeds = _seeds(a.seeds)
    counts = np.zeros(3, int)
    with tempfile.TemporaryDirectory(prefix="gbmpc-per-robot-") as folder:
        for seed in seeds:
            if a.what == "rebuild":
                row = rebuild(m, g0, a.level, seed, a.auto, folder)
            else:
                pp = robot(g0, a.level, seed)
                W = np.array(g0.waypoints)
                for gait in a.gaits.split(","):
                    before, after = redesign_cycle(m, g0, W, pp, gait, a.stored)
                    print(f"  seed {seed} {gait}: design cost {before:.0f} -> {after:.0f}", flush=True)
                row = (True,) + walk(m, dataclasses.replace(g0, waypoints=W, params=pp), pp, seed, a.level)
            counts += np.array(row[:3], int)
            print(f"seed {seed}: built {row[0]}, completes {row[1]}, on command {row[2]}"
                  + (f" ({row[3]})" if row[3] else ""), flush=True)
    print(f"{a.what} +-{a.level:g}, {len(seeds)} robots: built {counts[0]}, complete {counts[1]}, "
          f"on command {counts[2]}")


if __name__ == "__main__":
    main()
