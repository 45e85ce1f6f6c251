"""The controller on an estimate of the robot: building its estimator and adopting new parameters.

Kept apart from runtime/core/controller.py (which calls these two functions): the estimator is
runtime/core/estimation.py, the target correction runtime/core/targets.py; docs/robustness.md ("Walking at the
commanded speed") has what each contributes, measured.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError
from .targets import corrected_waypoints

ADOPT = 0.002   # relative change of some entry before the controller adopts a new estimate


def make_estimator(model, params, layout, estimate, default: bool):
    """None (no estimation), or an Estimator: `estimate` None (the law's default), a bool, an
    Estimator, or a dict of Estimator keywords."""
    from .estimation import Estimator
    if estimate is None:
        estimate = default
    if isinstance(estimate, Estimator):
        return estimate
    if isinstance(estimate, dict):
        return Estimator(model, params, layout, **estimate)
    if isinstance(estimate, bool):
        return Estimator(model, params, layout) if estimate else None
    raise InputError(f"estimate must be a bool, an Estimator or a dict of its options, got {estimate!r}")


def checked_params(ctrl, params) -> np.ndarray:
    """params as the controller's parameter vector, or InputError naming what it must be."""
    p = np.asarray(params, dtype=np.float64)
    if p.shape != ctrl.params.shape or not np.isfinite(p).all() or (p <= 0).any():
        raise InputError(f"params must be {ctrl.params.size} finite positive numbers")
    return p


def adopt(ctrl, p: np.ndarray, force: bool = False) -> bool:
    """Give controller `ctrl` the parameter vector `p`, float64, finite and positive (checked_params;
    the estimator's are by construction): module doc of runtime.controller.set_params."""
    ref = ctrl.estimate_params if ctrl.estimate_params is not None else ctrl.params
    # as max(|p - ref| / |nominal|) > ADOPT, without the reduction's call (a waypoint's tick)
    moved = force or bool((np.abs(p - ref) / ctrl._abs_nominal > ADOPT).any())
    # Targets are corrected once the robot has stood on each leg (its first landing): standing on one
    # leg tells the two legs' lengths apart poorly (docs/robustness.md, "Legs apart").
    correct = ctrl.correct_targets and (force or ctrl.landings > 0)
    due = correct and not ctrl.targets_corrected
    if not (moved or due):
        return False
    if moved:
        ctrl.estimate_params = p
        if ctrl.adapt_law:
            ctrl.params = p
    if correct:
        ctrl._wp = corrected_waypoints(ctrl.model, ctrl.graphs, p, joints=ctrl.correct_targets)
        ctrl.targets_corrected = True
    if ctrl.replanner is not None and ctrl.adapt_checks:
        ctrl.replanner.set_params(ctrl.estimate_params if ctrl.estimate_params is not None else ctrl.params, ctrl._wp)
    return True

PATH_DEPTH = 6   # edges of the active graph's path whose targets level 2 may take instead


def path_targets(ctrl, graph, node, depth: int = PATH_DEPTH) -> frozenset:
    """Targets of the first `depth` edges of graph `graph`'s path from waypoint `node` (cached): the
    alternatives that keep the robot on the way the graph is taking it (back into its cycle)."""
    key = (graph, int(node))
    out = ctrl._paths.get(key)
    if out is None:
        g, E = ctrl.graphs, ctrl.graphs.edges
        targets, w = [], int(node)
        for _ in range(depth):
            e = g.edge_of(graph, w)
            if e < 0:
                break
            targets.append(int(E.target[e]))
            w = int(E.dest[e])
        out = ctrl._paths[key] = frozenset(targets)
    return out
