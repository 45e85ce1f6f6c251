"""How large a state error each edge absorbs under level-1 feedback, sampled offline.

Level 1 re-plans an edge's cubic from the state measured at its source waypoint. For an edge, error
size e and K seeded random directions d (unit vectors in the scaled state space: q in rad, v times
V_SCALE s), the plan from x_s + e d to x_f in h is checked like any edge (runtime.core.feasibility, the
build's limits). An edge absorbs e when all K plans are feasible; `absorbed` is the largest size of
the ladder absorbed together with every smaller one (0: not even the smallest).

A landing waypoint's swing foot is on the ground by definition (the state comes from an impact), so
there the directions keep it there: their q part is projected onto the tangent of clearance(q) = 0.
"""
from __future__ import annotations

import numpy as np

from . import feasibility as fz

LADDER = (0.0025, 0.005, 0.01, 0.02, 0.04, 0.08)
SAMPLES = 16
V_SCALE = 0.25   # s: a velocity error of 4 rad/s weighs as 1 rad of position error


def _clearance(model, q, mode, params):
    k = 0 if mode == "L" else 1
    f = model.batch("feet", q=q, p=params)[0]
    return f[:, 1 - k, 1] - f[:, k, 1]


def directions(model, X, sources, params, samples=SAMPLES, seed=0, eps=1e-6):
    """(E, K, 10) unit directions per edge source, seeded per source waypoint (the same for every
    edge leaving it), tangent to the ground contact at landing waypoints."""
    landing = np.zeros(len(X.names), bool)
    landing[X.after_impact[X.after_impact >= 0]] = True
    out = {}
    for i in np.unique(sources):
        rng = np.random.default_rng([seed, int(i)])
        d = rng.normal(size=(samples, 10))
        if landing[i]:
            q = X.states[i, :5]
            c0 = _clearance(model, q[None], X.modes[i], params)[0]
            g = np.array([(_clearance(model, (q + eps * np.eye(5)[j])[None], X.modes[i], params)[0] - c0) / eps
                          for j in range(5)])
            d[:, :5] -= np.outer(d[:, :5] @ g / (g @ g), g)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        out[int(i)] = d
    return np.stack([out[int(i)] for i in sources])


def absorbed(model, X, durations, edges, limits, n_points, params, ladder=LADDER, samples=SAMPLES, seed=0):
    """(E,) the largest error of `ladder` every smaller one included that each edge absorbs."""
    src, tgt = edges["source"], edges["target"]
    h = np.asarray(durations, float)[edges["duration"]]
    E = src.size
    D = directions(model, X, src, params, samples, seed)
    scale = np.r_[np.ones(5), np.full(5, 1 / V_SCALE)]
    s = fz.grid(n_points)
    result = np.zeros(E)
    alive = np.ones(E, bool)
    for e in ladder:
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        xs = X.states[src[idx]][:, None, :] + e * D[idx] * scale
        xf = np.repeat(X.states[tgt[idx]][:, None, :], samples, axis=1)
        hh = np.repeat(h[idx], samples)
        ok = np.zeros(idx.size * samples, bool)
        modes = np.repeat(np.array(X.modes)[src[idx]], samples)
        xs, xf = xs.reshape(-1, 10), xf.reshape(-1, 10)
        for mode in ("L", "R"):
            sel = np.flatnonzero(modes == mode)
            if sel.size:
                mg = fz.edge_margins(model, mode, xs[sel], xf[sel], hh[sel], s, params, limits.clearance)
                ok[sel] = fz.satisfied(mg, limits)
        good = ok.reshape(idx.size, samples).all(1)
        result[idx[good]] = e
        alive[idx[~good]] = False
    return result
