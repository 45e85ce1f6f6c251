"""A designed stop: walking -> stand-still through one more waypoint, with swing-foot clearance.

The direct edge from a gait's landing waypoint x_a to the stand-still waypoint x_a0 has no design
freedom: both ends are fixed, so the cubic's swing-ankle path is whatever the interpolation gives.
In the default build it leaves the ground at the impact's small lift-off speed and stays within
0.5 mm of it for 0.15 s (only its 0.9 s version passes the check), and a plant a few percent off
the model scuffs there. A stop waypoint x_s (mode L, the swing foot up) splits the stop into
x_a -(h1)-> x_s -(h2)-> x_a0; its posture, velocity and both durations are found by Nelder-Mead on
J*(x_a, x_s, h1) + J*(x_s, x_a0, h2) with both edges inside the design limits and the swing ankle
above a clearance profile of `clearance` (ramping up from the lift-off as the edge check's).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from . import feasibility as fz
from . import postures
from .errors import GraphBuildError
from .gaits import PENALTY, minimize_restarts


@dataclass
class StopResult:
    gait: str
    state: np.ndarray       # x_s (10,)
    h1: float               # x_a -> x_s (s)
    h2: float               # x_s -> x_a0 (s)
    jstar: float            # J* of both edges, (N m)^2 s
    margins: np.ndarray     # (2, 4), fz.MARGIN_NAMES order, with the stop's clearance profile
    evaluations: int


def _evaluate(model, params, R, limits, s_grid, xa, x0, z, check=None):
    """(J* plus the penalty, detail) at design variables z; check: the stop's `design_check`, else made
    here."""
    q, v, h1, h2 = np.concatenate(([0.0], z[:4])), z[4:9], z[9], z[10]
    if not (0.1 < h1 < 1.5 and 0.1 < h2 < 1.5) or q[3] >= 0 or q[4] >= 0:
        return PENALTY * (10 + abs(h1) + abs(h2)), None
    xs = np.concatenate((q, v))
    check = check if check is not None else design_check(model, params, R, limits, s_grid)
    J, mg, bad, _ = check.check(np.stack([xa, xs]), np.stack([xs, x0]), np.array([h1, h2]))
    if not np.isfinite(J):
        return PENALTY * 10, None
    return J + (PENALTY * (1 + bad) if bad > 0 else 0.0), (xs, J, mg)


def design_check(model, params, R, limits, s_grid):
    """The stop objective's check of its two edges x_a -> x_s -> x_a0 (fz.EdgeMargins): J*, margins and
    the violation of `limits` (the stop's clearance profile)."""
    return fz.EdgeMargins(model, "L", 2, s_grid, params, limits.clearance, limits=limits, R=R)


def design(model, params, R, limits, s_grid, *, gait, xa, x0, hip_height, lift, restarts=3, max_evals=4000,
           xatol=1e-6, fatol=1e-6, seed=0):
    """x_s between x_a (a gait's landing, mode L) and x_a0; `limits.clearance` is the stop's profile.
    Raise GraphBuildError naming the violated condition when no feasible stop is found."""
    q0 = postures.mid_swing(model, params, hip_height, lift, what=f"stop from gait {gait!r}")
    h1, h2 = 0.35, 0.45
    z = np.r_[q0[1:], (x0[:5] - xa[:5]) / (h1 + h2), h1, h2]
    check = design_check(model, params, R, limits, s_grid)
    fun = lambda zz: _evaluate(model, params, R, limits, s_grid, xa, x0, zz, check=check)[0]
    steps = lambda k, _: np.r_[np.full(4, 0.1), np.full(5, 0.5), 0.05, 0.05] * (1.0 if k == 0 else 0.4)
    best, evals, _, _ = minimize_restarts(fun, z, steps, restarts, max_evals, xatol, fatol, seed)
    value, detail = _evaluate(model, params, R, limits, s_grid, xa, x0, best.x, check=check)
    if detail is None or value >= PENALTY:
        mg = None if detail is None else detail[2]
        raise GraphBuildError(
            f"the stop from gait {gait!r} found no waypoint with both edges feasible and the swing ankle "
            f"{limits.clearance_min} m clear (margins {None if mg is None else np.round(mg, 4).tolist()}); "
            f"lower [stand] stop_clearance or set stop_from = \"none\"")
    xs, J, mg = detail
    return StopResult(gait=gait, state=xs, h1=float(best.x[9]), h2=float(best.x[10]), jstar=float(J),
                      margins=mg, evaluations=evals)
