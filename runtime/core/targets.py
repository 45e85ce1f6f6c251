"""Stored targets corrected for another geometry (the controller's estimate of the robot).

A heel-strike waypoint (an impact waypoint, x_c and x_f of a gait) is a double-support posture: both
ankles on the ground, for the lengths the graphs were built with. For other lengths its posture
puts the swing ankle above or below the ground, so the touchdown comes late or early and the landing
state is off its waypoint. `corrected_waypoints` moves each impact waypoint's posture the least (in
q, Euclidean) that puts the swing ankle back on the ground for the given parameters: Newton steps on
the one constraint c(q) = y_swing(q; p) - y_stance(q; p) = 0, dq = -c J^T / (J J^T), J = dc/dq by
central differences of the compiled `feet` (one batch call per step for all waypoints). Velocities
stay as stored. Ordinary waypoints are not touched.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError

ITERATIONS = 6
TOL = 1e-12     # m
FD = 1e-7       # rad
JOINTS = "swing"


def ground_gap(model, q, modes, params) -> np.ndarray:
    """Swing ankle height above the stance ankle for postures q (n, 5) in stance modes (n,)."""
    q = np.atleast_2d(np.asarray(q, float))
    (F,) = model.batch("feet", check=False, q=q, p=np.asarray(params, float))
    k = np.where(np.asarray(modes) == "L", 0, 1)
    i = np.arange(q.shape[0])
    return F[i, 1 - k, 1] - F[i, k, 1]


def corrected_waypoints(model, graphs, params, iterations: int = ITERATIONS, joints: str = JOINTS) -> np.ndarray:
    """The graph file's waypoints, impact waypoints' postures corrected for `params` (module doc)."""
    params = np.asarray(params, dtype=np.float64)
    if params.shape != np.asarray(graphs.params).shape or not np.isfinite(params).all():
        raise InputError(f"params must be {np.asarray(graphs.params).size} finite numbers")
    wp = np.array(graphs.waypoints, dtype=np.float64)
    imp = np.flatnonzero(np.asarray(graphs.after_impact) >= 0)
    if imp.size == 0:
        return wp
    modes = np.asarray(graphs.modes)[imp]
    q = wp[imp, :5].copy()
    n = imp.size
    # Which joints move: all, or the swing leg's hip and knee only (stance leg and body kept).
    mask = np.ones((n, 5))
    if joints == "swing":
        mask[:] = 0
        sw = np.where(modes == "L", 1, 0)   # swing leg: right (index 2, 4) in mode L, left (1, 3) in R
        mask[np.arange(n), 1 + sw] = 1
        mask[np.arange(n), 3 + sw] = 1
    elif joints != "all":
        raise InputError(f"joints must be 'all' or 'swing', got {joints!r}")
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


__all__ = ["corrected_waypoints", "ground_gap"]
