"""How far the stored gaits are from feasible for a robot with other parameters (docs/robustness.md,
"Why the stored gaits leave the region").

For each robot the model-error sweep draws (the same seeds and draw as runtime.simulate), the CoP use
of every edge of the low and high gaits' cycles, planned between the stored waypoints with that
robot's parameters, and the change of each edge's CoP use for one parameter at a time +3 %.

    python -m bench.gait_sensitivity [--level 0.03] [--legs alike|apart] [--seeds 100]
"""
from __future__ import annotations

import argparse

import numpy as np

from contract.layouts import EDGE_MARGINS

CHECK_POINTS = 40           # the build's default edge-check grid
STEP = 0.03                 # one parameter at a time, relative


def cycle_edges(graphs, graph_name):
    """Edge indices of the cycle the graph settles on from its gait's first waypoint."""
    start = next(i for i, gait in enumerate(graphs.gaits) if gait == graph_name)
    return [graphs.edge_of(graph_name, w) for w in graphs.settled_cycle(graph_name, start)]


def cop_use(model, graphs, edge, params):
    from runtime.core import feasibility as fz
    E = graphs.edges
    src, dst = int(E.source[edge]), int(E.target[edge])
    mg = fz.edge_margins(model, graphs.modes[src], graphs.waypoints[src][None], graphs.waypoints[dst][None],
                         np.array([E.duration[edge]]), fz.grid(CHECK_POINTS), params)
    return float(mg[0, EDGE_MARGINS.index("cop_use_max")])


def main(argv=None):
    import runtime

    from .per_robot import robot
    ap = argparse.ArgumentParser(prog="python -m bench.gait_sensitivity")
    ap.add_argument("--level", type=float, default=0.03)
    ap.add_argument("--legs", default="alike", choices=("alike", "apart"))
    ap.add_argument("--seeds", type=int, default=100)
    a = ap.parse_args(argv)
    m = runtime.load_model()
    g = runtime.load_graphs(model=m)
    p0 = np.array(g.params, dtype=np.float64)
    edges = [e for name in ("low", "high") for e in dict.fromkeys(cycle_edges(g, name))]
    label = {e: f"{g.waypoint_names[g.edges.source[e]]}->{g.waypoint_names[g.edges.target[e]]}" for e in edges}
    use = np.array([[cop_use(m, g, e, robot(g, a.level, s, a.legs)) for e in edges] for s in range(a.seeds)])
    print(f"model error +-{a.level:g} ({a.legs}), {a.seeds} robots: CoP use of the cycle edges (fraction of the sole)")
    print("| edge | nominal | median | 90th pct | max | robots > 1 |\n|---|---|---|---|---|---|")
    for j, e in enumerate(edges):
        print(f"| {label[e]} | {cop_use(m, g, e, p0):.3f} | {np.median(use[:, j]):.3f} | "
              f"{np.percentile(use[:, j], 90):.3f} | {use[:, j].max():.3f} | {(use[:, j] > 1).sum()} |")
    print(f"robots with some cycle edge above 1: {(use.max(1) > 1).sum()}, above 0.9: {(use.max(1) > 0.9).sum()}")
    print(f"\none parameter +{STEP:.0%}: CoP use of each edge (changes above 0.01)")
    for e in edges:
        base = cop_use(m, g, e, p0)
        moved = []
        for i, name in enumerate(g.param_layout):
            p = p0.copy()
            p[i] *= 1 + STEP
            v = cop_use(m, g, e, p)
            if abs(v - base) > 0.01:
                moved.append(f"{name} {v:.2f}")
        print(f"  {label[e]} ({base:.2f}): " + ", ".join(moved))


if __name__ == "__main__":
    main()
