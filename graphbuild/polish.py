"""The gait design's second stage ([optimizer] polish, docs/config.md): SLSQP from the Nelder-Mead
optimum, with the limits as smooth constraints at every check point.

Nelder-Mead on J* plus a penalty stalls where the optimum touches a limit (the penalty is a cliff
there), at a point that depends on where it started: a stride 5 mm longer could end 18 % higher in J*
(docs/config.md). Written as constraints smooth in the design variables (lambda_y; the CoP and friction
bounds as inequalities linear in the ankle torque and the ground force; the clearance above its
profile; the impact's speeds and impulse), SLSQP moves along the limits to the constrained optimum,
a little inside them (MARGIN). The polished point is kept only if the design's own check accepts it
and its J* is lower; otherwise the Nelder-Mead result stands.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import minimize

from contract.layouts import IMPACT_MARGINS as IM
from contract.layouts import TORQUES
from runtime.core.feasibility import clearance_profile

from . import gaits

# Constraint units: N (lambda_y, and the CoP bounds times lambda_y in N m), cm of clearance, 10 mm/s
# and 10 mN s at the impact; the polished point keeps this much inside every limit.
MARGIN = 0.01
FD_STEP = 1e-7      # finite-difference step on the design variables (rad/s, s)
MAX_ITER = 500


def _segments(model, params, qb, qc, T, z):
    X = gaits.cycle_states(model, params, qb, qc, z[:5], z[5:10])
    return X, np.stack([X["a"], X["b"]]), np.stack([X["b"], X["c"]]), np.array([z[10], T - z[10]])


def constraints(model, params, limits, s_grid, qb, qc, T, z) -> np.ndarray:
    """Every limit of the gait at design variables z as one vector, >= 0 where it holds."""
    _, xs, xf, h = _segments(model, params, qb, qc, T, z)
    s = np.concatenate([s_grid, [0.0, 1.0]])
    n = s.size
    u, lam, feet, _ = model.batch("probe_L", xs=np.repeat(xs, n, 0), xf=np.repeat(xf, n, 0), h=np.repeat(h, n),
                                  s=np.tile(s, 2), p=params)
    lay = list(model.param_layout)
    w_heel, w_toe = params[lay.index("w_heel")], params[lay.index("w_toe")]
    ly, lx, ua = lam[:, 1], lam[:, 0], u[:, TORQUES.ankle]
    clr = (feet[:, 1, 1] - feet[:, 0, 1]).reshape(2, n)     # mode L: right ankle above the left
    need = clearance_profile(np.broadcast_to(s_grid, (2, s_grid.size)), h, clr[:, -2], clr[:, -1],
                             *limits.clearance)
    imp = model.impact_margins("LR", qc, z[5:10], params)
    return np.concatenate([
        ly - limits.lambda_y_min,
        limits.cop_fraction * w_toe * ly - ua, ua + limits.cop_fraction * w_heel * ly,
        limits.friction_max * ly - lx, limits.friction_max * ly + lx,
        (clr[:, :s_grid.size] - need).ravel() * 100.0,
        100.0 * np.array([imp[IM.approach_speed] - limits.lift_off, imp[IM.impulse_y] - limits.impulse,
                          imp[IM.lift_off_speed] - limits.lift_off]),
        [z[10] - 0.05 * T, 0.95 * T - z[10]],
    ])


def polish(model, params, R, limits, s_grid, g: gaits.GaitResult) -> gaits.GaitResult:
    """Gait g (a Nelder-Mead result) moved to the constrained optimum near it, or g itself
    (info["polished"] says which)."""
    qb, qc, T = g.states["b"][:5], g.states["c"][:5], g.T
    z0 = np.r_[g.states["b"][5:], g.states["c"][5:], g.T1]
    scale = max(abs(g.jstar), 1.0)    # J* of order one: SLSQP's tolerances are absolute

    def cost(z):
        _, xs, xf, h = _segments(model, params, qb, qc, T, z)
        return (model.jstar("L", xs[0], xf[0], h[0], R, params) + model.jstar("L", xs[1], xf[1], h[1], R, params)) / scale

    with np.errstate(all="ignore"):
        res = minimize(cost, z0, method="SLSQP", options=dict(maxiter=MAX_ITER, ftol=1e-12, eps=FD_STEP),
                       constraints=[dict(type="ineq", fun=lambda z: constraints(model, params, limits, s_grid,
                                                                                qb, qc, T, z) - MARGIN)])
    value, detail = (gaits._evaluate(model, params, R, limits, s_grid, qb, qc, T, res.x)
                     if np.all(np.isfinite(res.x)) else (np.inf, None))
    if detail is None or value >= gaits.PENALTY or value >= g.jstar:
        return dataclasses.replace(g, info=dict(g.info, polished=False, polish_message=str(res.message)))
    X, J, mg, imp = detail
    T1 = float(res.x[10])
    tc = (gaits.torque_cost(model, "L", X["a"], X["b"], T1, R, params)
          + gaits.torque_cost(model, "L", X["b"], X["c"], T - T1, R, params))
    return dataclasses.replace(g, states=X, T1=T1, jstar=float(J), torque_cost=tc, margins=mg, impact_margins=imp,
                               evaluations=g.evaluations + int(res.nfev),
                               info=dict(g.info, polished=True, nelder_mead_jstar=g.jstar))
