"""Stored targets corrected for another geometry (the controller's estimate of the robot).

A heel-strike waypoint (an impact waypoint, x_c and x_f of a gait) is a double-support posture: both
ankles on the ground, for the lengths the graphs were built with. For other lengths its posture
puts the swing ankle above or below the ground, so the touchdown comes early or late, and the step
is shorter or longer than designed. With unequal legs the two kinds of step then alternate short and
long (docs/robustness.md, "Legs apart"). `corrected_waypoints` moves the impact waypoints' postures,
velocities as stored, ordinary waypoints untouched, in one of four ways (CORRECTIONS):

- "symmetric" (the default of levels 2 and 3): the swing leg's hip and knee placed so that the swing
  ankle is where the stored posture puts it on a robot with both legs at their mean lengths; each
  leg's difference from that mean counts less LEGS_DEADBAND (an estimate's noise on legs alike
  changes nothing). Both kinds of step then are the same step. Legs alike: the stored targets.
- "placement": the swing ankle where the graph's own lengths put it, on the ground (the step's
  length as designed, whatever the lengths).
- "swing", "all": the least change of posture (Euclidean in q; the swing leg's hip and knee, or all
  joints) that puts the swing ankle on the ground: Newton on the one constraint
  c(q) = y_swing(q; p) - y_stance(q; p) = 0, dq = -c J^T / (J J^T).

Jacobians are central (one constraint) or forward (two) differences of the compiled `feet`, one
batch call per Newton step for all waypoints.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import InputError

CORRECTIONS = ("symmetric", "placement", "swing", "all")   # Controller(targets=...)
ITERATIONS = 6
TOL = 1e-12     # m
FD = 1e-7       # rad
JOINTS = "swing"
LEGS_DEADBAND = 0.005   # "symmetric": a leg's length within this fraction of the legs' mean counts as equal


def ground_gap(model, q, modes, params) -> np.ndarray:
    """Swing ankle height above the stance ankle for postures q (n, 5) in stance modes (n,)."""
    return ankle_offset(model, q, modes, params)[:, 1]


def ankle_offset(model, q, modes, params) -> np.ndarray:
    """Swing ankle minus stance ankle (x, y) for postures q (n, 5) in stance modes (n,): (n, 2)."""
    q = np.atleast_2d(np.asarray(q, float))
    (F,) = model.batch("feet", check=False, q=q, p=np.asarray(params, float))
    k = np.where(np.asarray(modes) == "L", 0, 1)
    i = np.arange(q.shape[0])
    return F[i, 1 - k] - F[i, k]


def _swing_joints(modes) -> np.ndarray:
    """(n, 2) indices into q of each posture's swing hip and knee (q = [body, hip_l, hip_r, knee_l,
    knee_r], contract/layouts.py): the right leg's in mode L, the left leg's in mode R."""
    sw = np.where(np.asarray(modes) == "L", 1, 0)
    return np.stack([1 + sw, 3 + sw], 1)


def legs_averaged(params, layout, deadband: float = LEGS_DEADBAND):
    """(`params` with each segment's two lengths replaced by their mean, `params` with their half
    difference shrunk by `deadband` times the mean: a symmetric robot, and the robot as corrected for)."""
    p = np.array(params, dtype=np.float64)
    q = p.copy()
    v = p.tolist()   # Python floats: the same arithmetic as float64, without numpy's per-scalar cost
    for seg in ("thigh", "shank"):
        i, j = layout.index(f"l_{seg}_l"), layout.index(f"l_{seg}_r")
        m, d = 0.5 * (v[i] + v[j]), 0.5 * (v[i] - v[j])
        d = math.copysign(max(abs(d) - deadband * m, 0.0), d) if d else 0.0
        p[i] = p[j] = m
        q[i], q[j] = m + d, m - d
    return p, q


def _impact_postures(graphs):
    """(a copy of the waypoints, the impact waypoints' rows, their modes, a copy of their postures)."""
    wp = np.array(graphs.waypoints, dtype=np.float64)
    imp = np.flatnonzero(np.asarray(graphs.after_impact) >= 0)
    return wp, imp, np.asarray(graphs.modes)[imp], wp[imp, :5].copy()


def placed_waypoints(model, graphs, params, reference=None, iterations: int = ITERATIONS) -> np.ndarray:
    """The graph file's waypoints, each impact waypoint's swing hip and knee moved so that, for
    `params`, the swing ankle is where the graph's own lengths put it: on the ground, the step's
    length kept (Newton on the two ankle coordinates, the stance leg and body as stored)."""
    params = np.asarray(params, dtype=np.float64)
    wp, imp, modes, q = _impact_postures(graphs)
    n = imp.size
    if n == 0:
        return wp
    if reference is None:
        want = ankle_offset(model, q, modes, graphs.params)
        want[:, 1] = 0.0
    else:
        want = ankle_offset(model, q, modes, reference)
    cols = _swing_joints(modes)
    rows = np.arange(n)
    for _ in range(int(iterations)):
        Q = np.repeat(q[None], 3, 0)
        Q[1, rows, cols[:, 0]] += FD
        Q[2, rows, cols[:, 1]] += FD
        c = ankle_offset(model, Q.reshape(-1, 5), np.tile(modes, 3), params).reshape(3, n, 2) - want
        if np.abs(c[0]).max() < TOL:
            break
        J = np.stack([(c[1] - c[0]) / FD, (c[2] - c[0]) / FD], 2)   # (n, 2 coords, 2 joints)
        dq = np.linalg.solve(J, -c[0][..., None])[..., 0]
        q[rows, cols[:, 0]] += dq[:, 0]
        q[rows, cols[:, 1]] += dq[:, 1]
    wp[imp, :5] = q
    return wp


def corrected_waypoints(model, graphs, params, iterations: int = ITERATIONS, joints: str = JOINTS) -> np.ndarray:
    """The graph file's waypoints, impact waypoints' postures corrected for `params` (module doc)."""
    params = np.asarray(params, dtype=np.float64)
    if params.shape != np.asarray(graphs.params).shape or not np.isfinite(params).all():
        raise InputError(f"params must be {np.asarray(graphs.params).size} finite numbers")
    if joints not in CORRECTIONS:
        raise InputError(f"joints must be one of {', '.join(map(repr, CORRECTIONS))}, got {joints!r}")
    if joints == "placement":
        return placed_waypoints(model, graphs, params, None, iterations)
    if joints == "symmetric":
        sym, eff = legs_averaged(params, graphs.param_layout)
        if (sym == eff).all():   # legs alike: nothing to correct (and no cost on a landing)
            return np.array(graphs.waypoints, dtype=np.float64)
        return placed_waypoints(model, graphs, eff, sym, iterations)
    wp, imp, modes, q = _impact_postures(graphs)
    n = imp.size
    if n == 0:
        return wp
    # Which joints move: all, or the swing leg's hip and knee only (stance leg and body kept).
    mask = np.ones((n, 5))
    if joints == "swing":
        mask[:] = 0
        mask[np.arange(n)[:, None], _swing_joints(modes)] = 1
    for _ in range(int(iterations)):
        # Rows: q, then q +- FD e_j for each joint j.
        Q = np.concatenate([q[None], q[None] + FD * np.eye(5)[:, None], q[None] - FD * np.eye(5)[:, None]])
        c = ground_gap(model, Q.reshape(-1, 5), np.tile(modes, 11), params).reshape(11, n)
        if np.abs(c[0]).max() < TOL:
            break
        J = ((c[1:6] - c[6:11]) / (2 * FD)).T * mask   # (n, 5)
        q -= (c[0] / np.maximum((J * J).sum(1), 1e-12))[:, None] * J
    wp[imp, :5] = q
    return wp


__all__ = ["CORRECTIONS", "ankle_offset", "corrected_waypoints", "ground_gap", "legs_averaged",
           "placed_waypoints"]
