"""One control tick of the closed loop, for the runtime's hybrid simulator (compiled to C).

The controller holds its torque over a tick (zero-order hold, as a sampled controller does); the
plant's stance dynamics are integrated over the tick with classical RK4. The controller and the plant
have their own parameter vectors, so the same code runs the nominal robot and a robot with model error.

Control laws (selected by `replan`, so one compiled function serves every variant):
  replan <= 0: level 1 of the paper (section 3.4): the cubic from the measured state at the segment's
               start xs to the target xf in h, tracked by inverse dynamics on the measured state x.
               Past h (a landing that comes late) u_hat holds its final value a + b h, so the torque
               stays continuous and the swing foot keeps descending until it lands.
  replan  > 0: re-planned every tick: the cubic from the measured x (now, segment time t) to xf at h;
               its horizon is max(h - t, replan) so it never collapses in the last instants.
Signal noise enters as u = u_I + |u_I| w with w drawn by the caller (the 'controller-to-robot' signal).
"""
from __future__ import annotations

import casadi as ca

from . import floating as fb
from . import stance, waypoint
from .params import LAYOUT

NP = len(LAYOUT)
TICK_OUTPUTS = ("x_next", "u", "lam", "margins", "clearance_next", "hip_height_next")


def control_law(x, xs, xf, h, t, hold, replan, p, mode):
    """u_I of the selected law (module doc) on the measured state x at segment time t.

    hold: how long the torque is held (the tick, s; 0 for a continuous law). Held, a torque computed at
    the tick's start lags the plan by hold/2 and the arrival misses the waypoint by O(hold) (about
    0.1 rad/s in velocity at 1 kHz); so the law is evaluated at the tick's midpoint, the state predicted
    there from the measured one with the planned acceleration. The hold then delivers the planned
    acceleration on average over the tick to second order.
    """
    half = hold / 2
    _, _, uh_now = waypoint.trajectory(xs, xf, h, ca.fmin(t, h))
    # Level 1: the cubic from xs; past h it holds its final value.
    _, _, uh_level1 = waypoint.trajectory(xs, xf, h, ca.fmin(t + half, h))
    # Re-planned from the measured state now, horizon never below `replan`.
    horizon = ca.fmax(h - t, replan)
    _, _, uh_re0 = waypoint.trajectory(x, xf, horizon, 0)
    _, _, uh_re = waypoint.trajectory(x, xf, horizon, ca.fmin(half, horizon))
    re = replan > 0
    uh = ca.if_else(re, uh_re, uh_level1)
    a0 = ca.if_else(re, uh_re0, uh_now)
    q_mid = x[:5] + half * x[5:] + half**2 / 2 * a0
    v_mid = x[5:] + half * a0
    return _inverse_dynamics(mode)(q_mid, v_mid, uh, p)


def _inverse_dynamics(mode):
    """Inverse dynamics as a Function, so it can be applied to expressions (it differentiates in q)."""
    q, v, w, p = ca.SX.sym("q", 5), ca.SX.sym("v", 5), ca.SX.sym("w", 5), ca.SX.sym("p", NP)
    u, _ = stance.inverse_dynamics(q, v, w, p, mode)
    return ca.Function("id_" + mode, [q, v, w, p], [u])


def _rhs(mode, solver):
    """The plant's stance dynamics in joint coordinates (stance.forward_reduced: the same Lagrangian,
    a 5x5 solve; 15 % fewer instructions than the constrained 7x7 form, which the tests compare)."""
    q, v, u, p = ca.SX.sym("q", 5), ca.SX.sym("v", 5), ca.SX.sym("u", 5), ca.SX.sym("p", NP)
    acc, lam = stance.forward_reduced(q, v, u, p, mode) if solver == "ldl" else stance.forward(q, v, u, p, mode, solver)
    return ca.Function("rhs_" + mode, [q, v, u, p], [acc, lam])


def tick(mode: str, solver: str = "ldl") -> ca.Function:
    """tick_<mode>(x, xs, xf, h, t, dt, hold, w, replan, pc, pp) -> x_next, u, lam, margins,
    clearance_next, hip_height_next.

    The torque is the law's for a hold of `hold` seconds, integrated over dt: a caller locating an
    event inside a tick integrates part of it (dt < hold) with the tick's own torque.

    u is the torque the plant receives over [t, t + dt] (noise included); lam and margins (as
    model.regions.stance_margins, with the plant's parameters) hold at the tick's start; the clearance
    (swing ankle above the stance ankle) and hip height (above the stance ankle) at its end.
    """
    x, xs, xf = ca.SX.sym("x", 10), ca.SX.sym("xs", 10), ca.SX.sym("xf", 10)
    h, t, dt, replan = ca.SX.sym("h"), ca.SX.sym("t"), ca.SX.sym("dt"), ca.SX.sym("replan")
    hold, w = ca.SX.sym("hold"), ca.SX.sym("w", 5)
    pc, pp = ca.SX.sym("pc", NP), ca.SX.sym("pp", NP)
    u_ctrl = control_law(x, xs, xf, h, t, hold, replan, pc, mode)
    u = u_ctrl + ca.norm_2(u_ctrl) * w
    rhs = _rhs(mode, solver)

    def f(xx):
        acc, lam = rhs(xx[:5], xx[5:], u, pp)
        return ca.vertcat(xx[5:], acc), lam

    k1, lam = f(x)
    k2, _ = f(x + dt / 2 * k1)
    k3, _ = f(x + dt / 2 * k2)
    k4, _ = f(x + dt * k3)
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    P = fb.param_dict(pp)
    cop = u[4] / lam[1]
    k = fb.LEG[mode]
    ft0 = fb.feet(x[:5], pp)
    margins = ca.vertcat(lam[1], cop, P["w_toe"] - cop, cop + P["w_heel"], ft0[1 - k, 1] - ft0[k, 1],
                         ca.fabs(lam[0]) / lam[1])
    ft1 = fb.feet(x_next[:5], pp)
    outs = [x_next, u, lam, margins, ft1[1 - k, 1] - ft1[k, 1], -ft1[k, 1]]
    return ca.Function("tick_" + mode, [x, xs, xf, h, t, dt, hold, w, replan, pc, pp], ca.cse(outs),
                       ["x", "xs", "xf", "h", "t", "dt", "hold", "w", "replan", "pc", "pp"], list(TICK_OUTPUTS))


def law(mode: str) -> ca.Function:
    """law_<mode>(x, xs, xf, h, t, hold, replan, p) -> u: the control law alone (Controller.step)."""
    x, xs, xf = ca.SX.sym("x", 10), ca.SX.sym("xs", 10), ca.SX.sym("xf", 10)
    h, t, hold, replan = ca.SX.sym("h"), ca.SX.sym("t"), ca.SX.sym("hold"), ca.SX.sym("replan")
    p = ca.SX.sym("p", NP)
    u = control_law(x, xs, xf, h, t, hold, replan, p, mode)
    return ca.Function("law_" + mode, [x, xs, xf, h, t, hold, replan, p], ca.cse([u]),
                       ["x", "xs", "xf", "h", "t", "hold", "replan", "p"], ["u"])


def push(mode: str, solver: str = "ldl") -> ca.Function:
    """push_<mode>(q, v, impulse, p) -> v_plus, ground_impulse: an impulse (N s, world x/y) on the
    body's centre of mass with the stance foot held: M_hat dv_hat = J_c^T P + J_hat_I^T Lambda,
    J_hat_I dv_hat = 0. ground_impulse is Lambda (its y part < 0 means the push would lift the foot)."""
    q, v, P, p = ca.SX.sym("q", 5), ca.SX.sym("v", 5), ca.SX.sym("impulse", 2), ca.SX.sym("p", NP)
    hip = ca.SX.sym("x_hip", 2)
    Jc = ca.jacobian(fb.links(q, p, hip=hip).coms[0], ca.vertcat(hip, q))  # does not depend on hip
    M = fb.lagrangian(q, ca.SX.zeros(7), p).M
    J = fb.full_jacobian(q, p, mode)
    dv, Lam = stance._constrained(M, J, Jc.T @ P, ca.SX.zeros(2, 1), solver)
    return ca.Function("push_" + mode, [q, v, P, p], ca.cse([v + dv[2:], Lam]),
                       ["q", "v", "impulse", "p"], ["v_plus", "ground_impulse"])


def build(solver: str = "ldl") -> list[ca.Function]:
    out = []
    for mode in fb.MODES:
        tk = tick(mode, solver)
        out += [law(mode), tk, push(mode, solver)]
    return out
