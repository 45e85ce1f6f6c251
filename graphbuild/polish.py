"""The gait design's second stage ([optimizer] polish, docs/config.md): SLSQP from the Nelder-Mead
optimum, with the limits as smooth constraints at every check point.

Nelder-Mead on J* plus a penalty stalls where the optimum touches a limit (the penalty is a cliff
there), at a point that depends on where it started: a stride 5 mm longer could end 18 % higher in J*
(docs/config.md). Written as constraints smooth in the design variables (lambda_y; the CoP and friction
bounds as inequalities linear in the ankle torque and the ground force; the clearance above its
profile; the impact's speeds and impulse), SLSQP moves along the limits to the constrained optimum,
a little inside them (MARGIN). The polished point is kept only if the design's own check accepts it
and its J* is lower; otherwise the Nelder-Mead result stands.

With sample robots ([optimizer] robust; docs/config.md, "Why the default design is polished, and
robust"), the cycle's two edges, planned between the gait's own waypoints, must also keep the CoP,
the friction ratio and lambda_y within limits when the robot's parameters are each sample's: what the
controller asks of a plant that is not its model. The nominal J* then rises, and the polished point
is kept when the design's check accepts it, whatever its J* against Nelder-Mead's (which ignores the
samples). An SLSQP run that ends on a failed line search is confirmed by a restart from its point.
"""
from __future__ import annotations

import ctypes
import dataclasses

import numpy as np
from scipy.optimize import minimize

from contract.layouts import IMPACT_MARGINS as IM
from contract.layouts import GROUND_FORCE, LANED, LANES, TORQUES
from runtime.core.errors import EvaluationError
from runtime.core.feasibility import M, clearance_profile, edge_margins

from . import gaits
from .errors import GraphBuildError

# Constraint units: N (lambda_y, and the CoP bounds times lambda_y in N m), cm of clearance, 10 mm/s
# and 10 mN s at the impact; the polished point keeps this much inside every limit.
MARGIN = 0.01
FD_STEP = 1e-7      # finite-difference step on the design variables (rad/s, s)
MAX_ITER = 500
RESTARTS = 2         # SLSQP runs from an unconverged point before the result counts as unconverged
SAME_OPTIMUM = 1e-6  # relative J* within which a restart finds the same optimum


def _segments(model, params, qb, qc, T, z, H=None):
    X = gaits.cycle_states(model, params, qb, qc, z[:5], z[5:10], H)
    return X, np.stack([X["a"], X["b"]]), np.stack([X["b"], X["c"]]), np.array([z[10], T - z[10]])


def constraints(model, params, limits, s_grid, qb, qc, T, z, H=None) -> np.ndarray:
    """Every limit of the gait at design variables z as one vector, >= 0 where it holds (H: the impact
    map H_RL at x_a's posture, gaits.cycle_states')."""
    _, xs, xf, h = _segments(model, params, qb, qc, T, z, H)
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


class _SampleProbe:
    """The cycle's two edges probed for every sample robot: (ankle torque, lambda_x, lambda_y) at every
    check point and both ends, robot by robot. The planned points do not depend on the robot, so
    they and their terms are evaluated once per edge and point (`trajectory_s`, as probe_L does
    inside, and `contact_terms_L`); the rest of the contact quantities (`contact_L`) for every robot,
    four robots per call (its lane variant, codegen/lanes.py; gbmpc_map_grid over robot groups and
    points). The same operations as probe_L's, bit for bit (tests/test_design_paths.py). What does
    not change with the design variables (the grid, the parameters in lanes, each row's sole, the
    buffers and the C call's arguments) is built once: a batch of thousands of rows allocated afresh
    at every constraint evaluation costs the build more in page faults than the evaluations
    themselves (docs/performance.md, "The graph build")."""

    EDGES = 2

    def __init__(self, model, samples, s_grid):
        s = np.concatenate([s_grid, [0.0, 1.0]])
        self.model, self.n, self.k = model, s.size, samples.shape[0]
        rows = self.rows = self.EDGES * self.n
        lay = list(model.param_layout)
        self.w_heel = np.repeat(samples[:, lay.index("w_heel")], rows)
        self.w_toe = np.repeat(samples[:, lay.index("w_toe")], rows)
        self._points = model.batch_call("trajectory_s", rows, ("xs", "xf", "h", "s"))
        self._points.set(s=np.tile(s, self.EDGES))
        bufs = self._points.inputs
        self._xs, self._xf = (bufs[nm].reshape(self.EDGES, self.n, -1) for nm in ("xs", "xf"))
        self._h = bufs["h"].reshape(self.EDGES, self.n)
        self._terms = model.batch_call("contact_terms_L", rows, ("q", "v", "u_hat"))
        q, v, uh = self._points.outputs
        self._terms.set(q=q, v=v, u_hat=uh)   # the points' outputs, copied in after each run
        terms = self._terms.outputs[0]
        # The robots in groups of LANES lanes (the last group filled with its last robot): parameter
        # entry i of lane l of group g at p4[g, i, l]; outputs likewise, per group and point.
        L = LANES
        self.groups = -(-self.k // L)
        padded = np.concatenate([samples, np.repeat(samples[-1:], self.groups * L - self.k, 0)])
        self._p4 = np.ascontiguousarray(padded.reshape(self.groups, L, -1).transpose(0, 2, 1))
        f = model.function("contact_L")
        size = lambda shape: int(np.prod(shape)) if shape else 1
        outs = {n: np.zeros((self.groups, rows, size(sh), L)) for n, sh in zip(f.out_names, f.out_shapes)}
        self._ankle, self._lam = outs["ankle"], outs["lam"]
        tin = self._terms.inputs
        # contact_L's inputs: the point's (one row per point, shared by the lanes) and the robots' p
        # (contract.layouts.LANED), each as (pointer, stride per group, stride per point); outputs likewise
        if tuple(LANED["contact_L"]) != ("p",):
            raise GraphBuildError(f"the sample probe lays out p in lanes, contract.layouts.LANED has "
                                  f"{LANED['contact_L']} for contact_L")
        shared = {"q": tin["q"], "v": tin["v"], "u_hat": tin["u_hat"], "terms": terms}
        ins = dict(shared, p=self._p4)
        per_point = dict({n: a.shape[1] for n, a in shared.items()}, p=0)
        per_group = dict({n: 0 for n in shared}, p=self._p4[0].size)
        it = model.map_driver[1]
        vp = ctypes.c_void_p
        arr = lambda t, xs: (t * len(xs))(*xs)
        names = f.in_names
        self._args = (vp(model.lane_address("contact_L")), it(self.groups), it(rows), it(len(names)),
                      arr(vp, [ins[n].ctypes.data for n in names]),
                      arr(it, [per_group[n] for n in names]), arr(it, [per_point[n] for n in names]),
                      it(len(f.out_names)), arr(vp, [outs[n].ctypes.data for n in f.out_names]),
                      arr(it, [outs[n][0].size for n in f.out_names]),
                      arr(it, [outs[n][0, 0].size for n in f.out_names]), f._iw_p, f._w_p)
        self._grid = model.map_grid_driver
        self._copy = [(tin[n], out) for n, out in zip(("q", "v", "u_hat"), (q, v, uh))]

    def __call__(self, xs, xf, h):
        self._xs[...] = xs[:, None, :]
        self._xf[...] = xf[:, None, :]
        self._h[...] = h[:, None]
        self._points.run()
        for dst, src in self._copy:
            dst[...] = src
        self._terms.run()
        rc = self._grid(*self._args)
        if rc:
            raise EvaluationError(f"contact_L's lane variant: evaluation {rc - 1} of the sample probe failed"
                                  if rc > 0 else "the grid driver refused contact_L's lane variant")
        # (group, point, lane) -> (robot, point), robot by robot
        by_robot = lambda a: a.transpose(0, 2, 1).reshape(-1, self.rows)[:self.k].ravel()
        G = GROUND_FORCE
        return (by_robot(self._ankle[:, :, 0, :]), by_robot(self._lam[:, :, G.x, :]),
                by_robot(self._lam[:, :, G.y, :]))


def sample_constraints(probe: _SampleProbe, limits, qb, qc, T, z, nominal, H=None) -> np.ndarray:
    """The CoP, friction and lambda_y limits of the cycle's two edges for every sample robot (the
    probe's; `limits` a SampleLimits), each the least over the edge's check points, >= 0 where they
    hold. The waypoints are the nominal robot's (`nominal` parameters): the graph stores those."""
    _, xs, xf, h = _segments(probe.model, nominal, qb, qc, T, z, H)
    ua, lx, ly = probe(xs, xf, h)
    ly_min = np.repeat(limits.lambda_y_min, probe.EDGES * probe.n)
    c = limits.cop_fraction
    out = np.stack([ly - ly_min, c * probe.w_toe * ly - ua, ua + c * probe.w_heel * ly,
                    limits.friction_max * ly - lx, limits.friction_max * ly + lx])
    # The least of each limit per robot and edge: 10 constraints per robot instead of 420 keep SLSQP's
    # subproblems small (the same optimum, measured on the default gaits, in less time).
    return out.reshape(5, probe.k * probe.EDGES, -1).min(axis=2).ravel()


@dataclasses.dataclass(frozen=True)
class SampleLimits:
    """What the sample robots must keep: lambda_y_min per robot (N, from its own weight), the CoP as a
    fraction of its own sole, the friction ratio."""
    lambda_y_min: np.ndarray
    cop_fraction: float
    friction_max: float


def polish(model, params, R, limits, s_grid, g: gaits.GaitResult, samples=None,
           sample_limits: SampleLimits | None = None) -> gaits.GaitResult:
    """Gait g (a Nelder-Mead result) moved to the constrained optimum near it, or g itself
    (info["polished"] says which). samples: (k, parameters) robots whose limits (sample_limits) the
    cycle's edges keep too (a robust design); info["sample_cop_use"] is their largest CoP use."""
    qb, qc, T = g.states["b"][:5], g.states["c"][:5], g.T
    z0 = np.r_[g.states["b"][5:], g.states["c"][5:], g.T1]
    scale = max(abs(g.jstar), 1.0)    # J* of order one: SLSQP's tolerances are absolute
    H = gaits.landing_map(model, params, qc)   # q_c is fixed here

    def cost(z):
        _, xs, xf, h = _segments(model, params, qb, qc, T, z, H)
        return (model.jstar("L", xs[0], xf[0], h[0], R, params) + model.jstar("L", xs[1], xf[1], h[1], R, params)) / scale

    cons = [dict(type="ineq", fun=lambda z: constraints(model, params, limits, s_grid, qb, qc, T, z, H) - MARGIN)]
    robust = samples is not None and len(samples) > 0
    if robust:
        samples = np.asarray(samples, dtype=np.float64)
        probe = _SampleProbe(model, samples, s_grid)
        cons.append(dict(type="ineq", fun=lambda z: sample_constraints(probe, sample_limits, qb, qc, T, z, params, H)))
    with np.errstate(all="ignore"):
        res = minimize(cost, z0, method="SLSQP", options=dict(maxiter=MAX_ITER, ftol=1e-12, eps=FD_STEP),
                       constraints=cons)
        converged, nfev = bool(res.success), int(res.nfev)
        # SLSQP on finite differences often ends on a failed line search at the optimum itself: a
        # restart from its point that finds the same J* again confirms it (as Nelder-Mead's restarts do).
        for _ in range(RESTARTS if not converged and np.all(np.isfinite(res.x)) else 0):
            again = minimize(cost, res.x, method="SLSQP", options=dict(maxiter=MAX_ITER, ftol=1e-12, eps=FD_STEP),
                             constraints=cons)
            nfev += int(again.nfev)
            if abs(again.fun - res.fun) <= SAME_OPTIMUM * max(1.0, abs(res.fun)):
                converged = True
                break
            if again.fun < res.fun and np.all(np.isfinite(again.x)):
                res = again
    value, detail = (gaits._evaluate(model, params, R, limits, s_grid, qb, qc, T, res.x)
                     if np.all(np.isfinite(res.x)) else (np.inf, None))
    if detail is None or value >= gaits.PENALTY or (value >= g.jstar and not robust):
        return dataclasses.replace(g, info=dict(g.info, polished=False, polish_message=str(res.message),
                                                polish_converged=converged))
    X, J, mg, imp = detail
    T1 = float(res.x[10])
    tc = (gaits.torque_cost(model, "L", X["a"], X["b"], T1, R, params)
          + gaits.torque_cost(model, "L", X["b"], X["c"], T - T1, R, params))
    return dataclasses.replace(g, states=X, T1=T1, jstar=float(J), torque_cost=tc, margins=mg, impact_margins=imp,
                               evaluations=g.evaluations + nfev,
                               info=dict(g.info, polished=True, nelder_mead_jstar=g.jstar,
                                         polish_message=str(res.message), polish_converged=converged,
                                         **({"sample_cop_use": sample_cop_use(model, samples, s_grid, X, T1, T)}
                                            if robust else {})))


def sample_cop_use(model, samples, s_grid, X, T1, T) -> float:
    """The largest CoP use (fraction of each robot's own sole) of the cycle's edges over the samples,
    by the edge check's own margins."""
    xs, xf, h = np.stack([X["a"], X["b"]]), np.stack([X["b"], X["c"]]), np.array([T1, T - T1])
    return max(float(edge_margins(model, "L", xs, xf, h, s_grid, p)[:, M.cop_use_max].max()) for p in samples)
