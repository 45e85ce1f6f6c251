"""Feasibility of explicit inter-waypoint trajectories, evaluated in the compiled code in batches.

An edge (xs -> xf in time h, mode I) is feasible when along a dense grid of its cubic trajectory,
under the inverse-dynamics torque:
  - lambda_y >= lambda_min (N), the CoP within the allowed part of the sole, |lambda_x|/lambda_y <= mu,
    at the grid points and at both ends (the torque just before a heel strike is where the CoP runs
    furthest toward the toe: without the end points the closed loop met the toe at 0.997 of its
    length in the high gait);
  - the swing ankle stays above the ground at every interior grid point (a touchdown on the way is
    an unplanned impact); where the edge starts at an impact's landing state or ends at a heel strike
    its clearance is zero at that end, and the end checks replace the grid there;
  - when the target is an impact waypoint, the impact conditions of S_{I-I+} hold there (A.12).
Margins are recorded for every checked edge: smallest clearance, smallest lambda_y, largest CoP use
(fraction of the sole), largest friction ratio.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MARGIN_NAMES = ("clearance_min", "lambda_y_min", "cop_use_max", "friction_max")
MARGIN_UNITS = ("m", "N", "1", "1")


@dataclass(frozen=True)
class Limits:
    lambda_y_min: float   # N
    cop_fraction: float   # usable fraction of heel and toe lengths
    friction_max: float   # bound on |lambda_x| / lambda_y
    clearance_min: float  # m, smallest swing-ankle height at interior grid points


def grid(n_points: int) -> np.ndarray:
    """Normalized times of the check, interior points only (the ends are checked separately)."""
    return (np.arange(1, n_points + 1) - 0.5) / n_points


def edge_margins(model, mode, xs, xf, h, s, params):
    """Margins of many edges at once. xs, xf: (E, 10); h: (E,); s: (S,) normalized times.

    Returns (E, 4) margins in MARGIN_NAMES order and the raw per-point arrays for diagnostics.
    """
    xs, xf, h = np.atleast_2d(xs), np.atleast_2d(xf), np.atleast_1d(h)
    n_grid = s.size
    s = np.concatenate([s, [0.0, 1.0]])  # the ends: contact margins only (clearance is 0 at a touchdown)
    E, S = xs.shape[0], s.size
    rep = lambda a: np.repeat(a, S, axis=0)
    u, lam, feet, _ = model.batch("probe_" + mode, xs=rep(xs), xf=rep(xf), h=np.repeat(h, S),
                                  s=np.tile(s, E), p=params)
    k = 0 if mode == "L" else 1
    clearance = (feet[:, 1 - k, 1] - feet[:, k, 1]).reshape(E, S)
    lam = lam.reshape(E, S, 2)
    lam_y = lam[..., 1]
    lay = list(model.param_layout)
    w_heel, w_toe = params[lay.index("w_heel")], params[lay.index("w_toe")]
    with np.errstate(divide="ignore", invalid="ignore"):
        cop = u[:, 4].reshape(E, S) / lam_y
        cop_use = np.where(cop >= 0, cop / w_toe, -cop / w_heel)
        cop_use = np.where(lam_y > 0, cop_use, np.inf)
        fric = np.where(lam_y > 0, np.abs(lam[..., 0]) / lam_y, np.inf)
    margins = np.stack([clearance[:, :n_grid].min(1), lam_y.min(1), cop_use.max(1), fric.max(1)], axis=1)
    return margins


def satisfied(margins, limits: Limits):
    """Boolean per edge: every recorded margin within its limit."""
    m = np.atleast_2d(margins)
    return ((m[:, 0] > limits.clearance_min) & (m[:, 1] >= limits.lambda_y_min)
            & (m[:, 2] <= limits.cop_fraction) & (m[:, 3] <= limits.friction_max))


def violation(margins, limits: Limits):
    """A non-negative measure of how far each edge is outside the limits (0 when feasible)."""
    m = np.atleast_2d(margins)
    scale = np.array([0.01, 0.05 * max(limits.lambda_y_min, 1.0), 0.1, 0.1])
    parts = np.stack([
        np.maximum(limits.clearance_min - m[:, 0], 0) / scale[0],
        np.maximum(limits.lambda_y_min - m[:, 1], 0) / scale[1],
        np.maximum(m[:, 2] - limits.cop_fraction, 0) / scale[2],
        np.maximum(m[:, 3] - limits.friction_max, 0) / scale[3],
    ], axis=1)
    return np.nan_to_num(parts, nan=1e6, posinf=1e6).sum(1)


def impact_ok(model, event, q, v, params, lift_min=0.0):
    """Impact conditions at a heel-strike waypoint (A.12): (ok, margins)."""
    mg = model.impact_margins(event, q, v, params)
    ok = abs(mg[0]) < 1e-9 and mg[1] > 0 and mg[2] > 0 and mg[3] > lift_min
    return ok, mg
