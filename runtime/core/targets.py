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

Jacobians are central (one constraint) or forward (two) differences of the compiled `feet`: for
"swing" and "all" one batch call per Newton step for all waypoints; "symmetric" and "placement" run
their whole Newton in one C call (Placement: a correction at a waypoint, inside a control tick).
"""
from __future__ import annotations

import ctypes
import math

import numpy as np

from .errors import EvaluationError, InputError

CORRECTIONS = ("symmetric", "placement", "swing", "all")   # Controller(targets=...)
ITERATIONS = 6
TOL = 1e-12     # m
ACCEPT = 0.01    # m: a placement that ends farther than this from its place keeps the stored posture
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


def _legs_alike(params, layout, deadband: float = LEGS_DEADBAND) -> bool:
    """(sym == eff).all() of legs_averaged(params, layout, deadband), in Python floats (the same
    arithmetic) without its arrays: the robot as corrected for is the symmetric one."""
    v = np.asarray(params, dtype=np.float64).tolist()
    for seg in ("thigh", "shank"):
        i, j = layout.index(f"l_{seg}_l"), layout.index(f"l_{seg}_r")
        m, d = 0.5 * (v[i] + v[j]), 0.5 * (v[i] - v[j])
        d = math.copysign(max(abs(d) - deadband * m, 0.0), d) if d else 0.0
        if not (m + d == m and m - d == m):
            return False
    return True


def _impact_postures(graphs):
    """(a copy of the waypoints, the impact waypoints' rows, their modes, a copy of their postures)."""
    wp = np.array(graphs.waypoints, dtype=np.float64)
    imp = np.flatnonzero(np.asarray(graphs.after_impact) >= 0)
    return wp, imp, np.asarray(graphs.modes)[imp], wp[imp, :5].copy()


class Placement:
    """placed_waypoints for one model and graph file: the impact waypoints' arrays and the compiled
    Newton's arguments (codegen/batch.c gbmpc_place_swing) prepared once, so that a correction at a
    waypoint is one C call."""

    def __init__(self, model, graphs):
        self.model, self.graphs = model, graphs
        wp, imp, modes, q = _impact_postures(graphs)
        self._wp, self._imp, self._q0 = wp, imp, np.ascontiguousarray(q)   # the C call reads q0 by pointer
        self._ref = np.array(graphs.params, dtype=np.float64)
        it = model.map_driver[1]
        ints = lambda a: np.ascontiguousarray(a, dtype=np.dtype(it))
        self._stance = ints(np.where(modes == "L", 0, 1))
        self._cols = ints(_swing_joints(modes))
        n, n_p = imp.size, self._ref.size
        self._q, self._p, self._pw = np.zeros((n, 5)), np.zeros(n_p), np.zeros(n_p)
        self._scratch = np.zeros(8 * max(n, 1))
        f, vp = model.function("feet"), ctypes.c_void_p
        ptr = lambda a: vp(a.ctypes.data)
        self._head = (vp(f.address), it(n), ptr(self._q), ptr(self._stance), ptr(self._cols), ptr(self._p),
                      ptr(self._pw))
        self._kept = np.zeros(1, dtype=np.dtype(it))
        # the C call's arguments around the per-call want_ref, iterations and accept
        self._numerics = (ctypes.c_double(TOL), ctypes.c_double(FD), ptr(self._q0))
        self._outputs = (ptr(self._kept), ptr(self._scratch), f._iw_p, f._w_p)
        self._it = it
        self.kept = 0   # impact waypoints the last call left as stored (their Newton did not reach)

    def waypoints(self, params, reference=None, iterations: int = ITERATIONS, accept: float = ACCEPT) -> np.ndarray:
        """placed_waypoints(model, graphs, params, reference, iterations, accept)."""
        wp = self._wp.copy()
        if self._imp.size == 0:
            return wp
        self._q[...] = self._q0
        self._p[...] = params
        self._pw[...] = self._ref if reference is None else reference
        it = self._it
        k = self.model.place_swing_driver(*self._head, it(reference is not None), it(int(iterations)),
                                          *self._numerics, ctypes.c_double(accept), *self._outputs)
        if k < 0:
            raise EvaluationError(f"feet: evaluation for impact waypoint {-2 - k} of the placement failed")
        self.kept = int(self._kept[0])
        wp[self._imp, :5] = self._q
        return wp


_PLACEMENTS: list = []   # the last few (model, graphs, Placement), newest last


def placement(model, graphs) -> Placement:
    """The Placement of this model and graph file (kept for the last four pairs)."""
    for m, g, pl in _PLACEMENTS:
        if m is model and g is graphs:
            return pl
    pl = Placement(model, graphs)
    _PLACEMENTS.append((model, graphs, pl))
    del _PLACEMENTS[:-4]
    return pl


def placed_waypoints(model, graphs, params, reference=None, iterations: int = ITERATIONS,
                     accept: float = ACCEPT) -> np.ndarray:
    """The graph file's waypoints, each impact waypoint's swing hip and knee moved so that, for
    `params`, the swing ankle is where `reference`'s lengths put it (default: where the graph's own
    lengths put it, on the ground): Newton on the two ankle coordinates with forward differences,
    the stance leg and body as stored, until every offset is within TOL (at most `iterations` steps),
    compiled (Placement). A waypoint whose ankle is then not within `accept` (m) of its place keeps
    its stored posture: no posture of that leg reaches it (legs some 5 % or more apart), and
    Newton's last iterate can be metres off (docs/robustness.md, "Legs apart")."""
    return placement(model, graphs).waypoints(np.asarray(params, dtype=np.float64), reference, iterations, accept)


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
        if _legs_alike(params, graphs.param_layout):   # nothing to correct (and no cost on a landing)
            return np.array(graphs.waypoints, dtype=np.float64)
        sym, eff = legs_averaged(params, graphs.param_layout)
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


__all__ = ["CORRECTIONS", "Placement", "ankle_offset", "corrected_waypoints", "ground_gap", "legs_averaged",
           "placed_waypoints", "placement"]
