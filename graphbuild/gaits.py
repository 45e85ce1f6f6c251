"""Steady gaits by Nelder-Mead (paper section 3.3, docs/graph-method.md, 'Waypoints').

One step of period T in mode L: x_a -(T1)-> x_b -(T-T1)-> x_c, impact LR; the other step is its
mirror. Postures q_b, q_c are fixed from the gait's numbers (postures.py); v_b, v_c and T1 are
found by Nelder-Mead on J*(x_a, x_b, T1) + J*(x_b, x_c, T - T1) plus a penalty outside the limits.
x_a = [C q_c; H_RL(C q_c) C v_c] closes the cycle.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from . import feasibility as fz
from . import postures
from .errors import GraphBuildError

MIRROR = np.array([0, 2, 1, 4, 3])  # C on q and v: swap left and right
PENALTY = 1e6


def mirror(x):
    x = np.asarray(x, float)
    # np.concatenate, not np.r_: the same array at a tenth of the cost (the optimizer calls this often)
    return np.concatenate((x[:5][MIRROR], x[5:][MIRROR])) if x.size == 10 else x[MIRROR]


@dataclass
class GaitResult:
    name: str
    states: dict            # "a".."f" -> (10,) state
    T: float
    T1: float
    jstar: float            # J* of one step (N m)^2 s
    torque_cost: float      # quadrature of u^T R u along the same trajectory
    margins: np.ndarray     # (2, 4) of the two segments, fz.MARGIN_NAMES order
    impact_margins: np.ndarray
    simplex_spread: float
    evaluations: int
    restarts: int
    speed: float
    stride: float
    info: dict = field(default_factory=dict)


def landing_map(model, params, qc):
    """H_RL at x_a's posture (the mirror of q_c): the impact map that closes the cycle. A design holds
    q_c fixed, so it takes this once and hands it to cycle_states."""
    return model.H("RL", mirror(qc), params)


def cycle_states(model, params, qb, qc, vb, vc, H=None):
    """x_a..x_f of the symmetric cycle from the free variables. H: landing_map(model, params, qc), when
    the caller has it."""
    xc = np.concatenate((qc, vc))
    xf = mirror(xc)
    qa = xf[:5]
    if H is None:
        H = landing_map(model, params, qc)
    xa = np.concatenate((qa, H @ xf[5:]))
    xb = np.concatenate((qb, vb))
    return {"a": xa, "b": xb, "c": xc, "d": mirror(xa), "e": mirror(xb), "f": xf}


def _evaluate(model, params, R, limits, s_grid, qb, qc, T, z, on_ground=True, check=None, H=None):
    """(J* plus the penalty, detail) at design variables z. on_ground=False: the heel strike's posture
    need not put the swing ankle on the ground (a stored posture for other lengths, bench/per_robot.py);
    its approach, impulse and lift-off still must hold. check: the objective's `design_check` (J*,
    margins, violation and impact in one C call), else made here; H: cycle_states' impact map."""
    vb, vc, T1 = z[:5], z[5:10], z[10]
    if not (0.05 * T < T1 < 0.95 * T):
        return PENALTY * (1 + abs(T1)), None
    X = cycle_states(model, params, qb, qc, vb, vc, H)
    xs, xf, h = np.stack([X["a"], X["b"]]), np.stack([X["b"], X["c"]]), np.array([T1, T - T1])
    check = check if check is not None else design_check(model, params, R, limits, s_grid)
    J, mg, bad, imp = check.check(xs, xf, h)
    ok_imp = fz.impact_conditions(imp)
    if not on_ground:
        ok_imp = bool((imp[list(fz.AT_STRIKE)] > 0).all())
    if not np.isfinite(J):
        return PENALTY * 10, None
    return J + (PENALTY * (1 + bad) if (bad > 0 or not ok_imp) else 0.0), (X, J, mg, imp)


def design_check(model, params, R, limits, s_grid):
    """The gait objective's check of its two edges a -> b -> c (fz.EdgeMargins): J*, margins, the
    violation of `limits` with the heel strike's floors, and the impact margins at x_c."""
    return fz.EdgeMargins(model, "L", 2, s_grid, params, limits.clearance, limits=limits, R=R, impact="LR")


def torque_cost(model, mode, xs, xf, h, R, params, n=400):
    """Quadrature (Simpson) of u_I^T R u_I along the explicit trajectory; J* approximates it."""
    s = np.linspace(0, 1, n + 1)
    q, v, uh = model.batch("trajectory", xs=xs, xf=xf, h=h, t=s * h)
    u, _ = model.batch("inverse_dynamics_" + mode, q=q, v=v, u_hat=uh, p=params)
    f = np.einsum("ni,ij,nj->n", u, R, u)
    w = np.ones(n + 1)
    w[1:-1:2], w[2:-1:2] = 4, 2
    return float(h / n / 3 * (w @ f))


def design(model, params, R, limits, s_grid, *, name, stride, period, clearance, hip_height,
           hip_height_swing, restarts=4, max_evals=6000, xatol=1e-7, fatol=1e-6, seed=0):
    """Optimize one gait; raise GraphBuildError naming the gait and the violated condition."""
    what = f"gait {name!r}"
    qc = postures.heel_strike(model, params, stride, hip_height, what=what + " heel strike")
    qb = postures.mid_swing(model, params, hip_height_swing, clearance, what=what + " mid-swing")
    qa = mirror(qc)
    T = period
    # Start from finite differences of the posture sequence, T1 = T/2.
    vb0 = (qc - qa) / T
    vc0 = (qc - qb) / (T / 2)
    z0 = np.r_[vb0, vc0, T / 2]
    check = design_check(model, params, R, limits, s_grid)
    H = landing_map(model, params, qc)
    fun = lambda z: _evaluate(model, params, R, limits, s_grid, qb, qc, T, z, check=check, H=H)[0]
    steps = lambda k, z: np.r_[np.full(10, 0.5 if k == 0 else 0.2), 0.05 * z[10] / 0.25]
    best, evals, n_restarts, spread = minimize_restarts(fun, z0, steps, restarts, max_evals, xatol, fatol, seed)
    value, detail = _evaluate(model, params, R, limits, s_grid, qb, qc, T, best.x, check=check, H=H)
    if detail is None or value >= PENALTY:
        _explain_failure(model, params, limits, s_grid, qb, qc, T, best.x, what)
    X, J, mg, imp = detail
    T1 = float(best.x[10])
    tc = (torque_cost(model, "L", X["a"], X["b"], T1, R, params)
          + torque_cost(model, "L", X["b"], X["c"], T - T1, R, params))
    return GaitResult(name=name, states=X, T=T, T1=T1, jstar=float(J), torque_cost=tc, margins=mg,
                      impact_margins=imp, simplex_spread=spread, evaluations=evals,
                      restarts=n_restarts, speed=stride / period, stride=stride,
                      info={"found_again": bool(best.found_again)})


def minimize_restarts(fun, z0, steps, restarts, max_evals, xatol, fatol, seed):
    """Nelder-Mead from z0, restarted from its optimum until a restart finds it again (or `restarts`
    run out). steps(k, z): the initial simplex's step per variable for run k from z, each step's sign
    drawn from the seed. Returns (best OptimizeResult, evaluations, restarts used, simplex spread)."""
    rng = np.random.default_rng(seed)
    best, evals, spread, n_restarts = None, 0, np.inf, 0
    start = np.asarray(z0, float)
    for k in range(restarts + 1):
        step = steps(k, start)
        simplex = np.tile(start, (start.size + 1, 1))
        for i in range(start.size):
            simplex[i + 1, i] += step[i] * (1 if rng.random() < 0.5 else -1)
        res = minimize(fun, start, method="Nelder-Mead", options=dict(
            initial_simplex=simplex, maxfev=max_evals, xatol=xatol, fatol=fatol, adaptive=True))
        evals += res.nfev
        if best is None or res.fun < best.fun - 1e-9:
            best = res
            spread = float(np.max(np.abs(res.final_simplex[0] - res.final_simplex[0][0])))
        n_restarts = k
        if k > 0 and abs(res.fun - best.fun) <= fatol * max(1.0, abs(best.fun)) and best.fun < PENALTY:
            best.found_again = True
            break  # a restart from the optimum found it again: converged
        start = best.x
    best.found_again = getattr(best, "found_again", False)
    return best, evals, n_restarts, spread


def _explain_failure(model, params, limits, s_grid, qb, qc, T, z, what):
    vb, vc, T1 = z[:5], z[5:10], z[10]
    X = cycle_states(model, params, qb, qc, vb, vc)
    mg = fz.edge_margins(model, "L", np.stack([X["a"], X["b"]]), np.stack([X["b"], X["c"]]),
                         np.array([T1, T - T1]), s_grid, params, limits.clearance)
    ok, imp = fz.impact_ok(model, "LR", qc, vc, params)
    problems = []
    for seg, m in zip(("a->b", "b->c"), mg):
        c, lam, cop, fr = (m[getattr(fz.M, n)] for n in ("clearance_min", "lambda_y_min", "cop_use_max",
                                                            "friction_max"))
        for nm, val, lim, bad in (("clearance above its profile", c, 0.0, c <= 0),
                                  ("lambda_y", lam, limits.lambda_y_min, lam < limits.lambda_y_min),
                                  ("CoP use", cop, limits.cop_fraction, cop > limits.cop_fraction),
                                  ("friction ratio", fr, limits.friction_max, fr > limits.friction_max)):
            if bad:
                problems.append(f"{seg}: {nm} {val:.4g} beyond the limit {lim:.4g}")
    if not ok:
        problems.append(f"impact conditions at x_c fail (margins {np.round(imp, 4).tolist()})")
    raise GraphBuildError(f"{what} did not converge to a feasible point: " + "; ".join(problems or ["unknown"]))
