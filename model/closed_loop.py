"""One control tick of the closed loop, for the runtime's hybrid simulator (compiled to C).

The controller holds its torque over a tick (zero-order hold, as a sampled controller does); the
plant's stance dynamics are integrated over the tick with classical RK4. The controller and the plant
have their own parameter vectors, so the same code runs the nominal robot and a robot with model error.

Control laws, selected by the feedback options fb (contract/layouts.py Feedback: replan, kp, kd, guard,
late, clamp) so one compiled function serves every variant:
  replan = 0, kp = kd = 0: level 1 of the paper (section 3.4): the cubic from the measured state at the
               segment's start xs to the target xf in h, tracked by inverse dynamics on the measured
               state x. Past h (a landing that comes late) u_hat holds its final value a + b h and the
               reference moves on with xf's velocity, so the swing foot keeps descending until it lands.
  kp, kd > 0:  the same plan tracked with joint-space feedback: u_hat + kp (q_ref - q) + kd (v_ref - v)
               (computed torque: the error obeys e'' + kd e' + kp e = 0 on the nominal model).
  replan > 0:  re-planned every tick: the cubic from the measured x (now, segment time t) to xf at the
               same arrival time h, while more than `replan` seconds are left. In the last `replan`
               seconds the law tracks the segment's plan from xs: the runtime re-anchors xs to the state
               measured at h - replan (a re-planned cubic over a vanishing horizon has gains ~ 1/(h-t)^2).
  guard > 0:   contact guard: the feedback (what tracking or re-planning adds to the plan's own
               acceleration) is scaled down, as little as needed, so that the contact the controller's
               model predicts keeps the CoP within that fraction of the heel and toe, lambda_y above
               GUARD.lambda_y of the weight and the friction ratio under GUARD.friction. Scaling in u_hat
               (not clamping the ankle torque alone) keeps torques and predicted contact consistent.
  late:        past h of a late landing (LateRule): ACCELERATION holds the plan's final acceleration
               (above); FREE_ANKLE zeroes the stance ankle torque (the CoP stays at the ankle while the
               robot falls onto the swing foot); TORQUE holds the plan's final torque (measured best: the contact it made at h changes
               little over the few ms a late foot needs, docs/robustness.md).
  clamp > 0:   ankle clamp, last: the stance ankle torque limited so that the predicted CoP stays within
               that fraction of the heel and toe (_ankle_clamp), where the guard cannot help: the plan
               itself asks for a torque that tips the foot (a state far off the graph after an impact).
Signal noise enters as u = u_I + |u_I| w with w drawn by the caller (the 'controller-to-robot' signal).
"""
from __future__ import annotations

import casadi as ca

from contract.layouts import (EDGE_MARGINS, FEEDBACK, GUARD, JSTAR_DURATIONS, LAW_VARIANTS, REGION_GRID,
                              REGION_POINT, SEGMENT_INPUTS, SEGMENT_SIZE, STANCE_MARGINS, TICK_INPUTS,
                              TICK_OUTPUTS, LateRule)

from . import floating as fb
from . import stance, waypoint
from .hoisting import hoist
from .params import LAYOUT

NP = len(LAYOUT)


def _is_rule(late, rule: LateRule):
    """late (a float input) selects `rule`: the rules are integers, so +-0.5 around each."""
    if rule == max(LateRule):
        return late > rule - 0.5
    return ca.logic_and(late > rule - 0.5, late < rule + 0.5)


def _pick(fixed, cond, a, b):
    """if_else(cond, a, b), or a / b alone when the variant fixes the choice (fixed True / False): SX
    evaluates both branches of an if_else, a specialized law only the one it takes."""
    if fixed is None:
        return ca.if_else(cond, a, b)
    return a if fixed else b


def control_law(x, xs, xf, h, t, hold, feedback, p, mode, u_end, variant=None):
    """u_I of the selected law (module doc) on the measured state x at segment time t; u_end: the
    plan's final torque (plan_final_torque), which the late rule TORQUE holds past h.

    variant: None (every branch, selected by feedback), or a dict of contract.layouts.LAW_VARIANTS
    fixing which branches run (replan, guard, clamp: on or off; late: the rule); the feedback's values
    stay inputs, and the result is the general law's for any feedback that variant serves.

    hold: how long the torque is held (the tick, s; 0 for a continuous law). Held, a torque computed at
    the tick's start lags the plan by hold/2 and the arrival misses the waypoint by O(hold) (about
    0.1 rad/s in velocity at 1 kHz); so the law is evaluated at the tick's midpoint, the state predicted
    there from the measured one with the planned acceleration. The hold then delivers the planned
    acceleration on average over the tick to second order.
    """
    F = FEEDBACK.unpack(feedback)
    replan, kp, kd, cop, late, clamp = (F[n] for n in ("replan", "kp", "kd", "guard", "late", "clamp"))
    V = variant or {}
    fix_re = False if V.get("replan") is False else None
    half = hold / 2
    re = ca.logic_and(replan > 0, h - t > replan)
    # The plan the law follows: from xs over [0, h] (level 1), or from x now over [t, h] (re-planned).
    _, _, uh_now = waypoint.trajectory(xs, xf, h, ca.fmin(t, h))
    if fix_re is None:
        horizon = ca.if_else(re, h - t, 1.0)   # 1.0: any positive value where the branch is unused
        _, _, uh_re0 = waypoint.trajectory(x, xf, horizon, 0)
        a0 = ca.if_else(re, uh_re0, uh_now)
    else:
        a0 = uh_now
    q_mid = x[:5] + half * x[5:] + half**2 / 2 * a0
    v_mid = x[5:] + half * a0
    tm = t + half
    q_l1, v_l1, uh_l1 = waypoint.trajectory(xs, xf, h, ca.fmin(tm, h))
    q_l1 = q_l1 + ca.fmax(tm - h, 0) * xf[5:]   # past h the reference moves on with xf's velocity
    uh_track = uh_l1 + kp * (q_l1 - q_mid) + kd * (v_l1 - v_mid)
    if fix_re is None:
        _, _, uh_re = waypoint.trajectory(x, xf, horizon, ca.fmin(half, horizon))
        uh = ca.if_else(re, uh_re, uh_track)
    else:
        uh = uh_track
    ident = _inverse_dynamics(mode)
    u1, lam1 = ident(q_mid, v_mid, uh, p)
    if V.get("guard") is False:
        return _law_tail(u1, q_mid, v_mid, h, t, late, clamp, p, mode, u_end, V)
    # Contact guard: u_I and lambda are affine in u_hat, so along u_hat(a) = uh_l1 + a (uh - uh_l1)
    # every contact condition is a + b a >= 0; take the largest a in [0, 1] that keeps them all.
    u0, lam0 = ident(q_mid, v_mid, uh_l1, p)
    du, dl = u1 - u0, lam1 - lam0
    P = fb.param_dict(p)
    weight = (P["m_body"] + P["m_thigh_l"] + P["m_thigh_r"] + P["m_shank_l"] + P["m_shank_r"]) * P["g"]
    conds = [(lam0[1] - GUARD.lambda_y * weight, dl[1]),
             (cop * P["w_toe"] * lam0[1] - u0[4], cop * P["w_toe"] * dl[1] - du[4]),
             (u0[4] + cop * P["w_heel"] * lam0[1], du[4] + cop * P["w_heel"] * dl[1]),
             (GUARD.friction * lam0[1] - lam0[0], GUARD.friction * dl[1] - dl[0]),
             (GUARD.friction * lam0[1] + lam0[0], GUARD.friction * dl[1] + dl[0])]
    alpha = 1
    for a, b in conds:
        alpha = ca.fmin(alpha, ca.if_else(b < -1e-12, ca.fmax(-a / ca.fmin(b, -1e-12), 0), 1))
    u = _pick(V.get("guard"), cop > 0, u0 + alpha * du, u1)
    return _law_tail(u, q_mid, v_mid, h, t, late, clamp, p, mode, u_end, V)


def _law_tail(u, q_mid, v_mid, h, t, late, clamp, p, mode, u_end, V):
    """The late rule and the ankle clamp, last (V: the variant's fixed choices, control_law)."""
    rule = V.get("late")
    if rule is None or rule == LateRule.FREE_ANKLE:
        free = ca.logic_and(_is_rule(late, LateRule.FREE_ANKLE), t >= h) if rule is None else t >= h
        u = ca.vertcat(u[:4], ca.if_else(free, 0, u[4]))
    if rule is None or rule == LateRule.TORQUE:
        # Torque hold: past h, the plan's own torque at its end (u_end): the contact it made there
        # changes little over the few ms a late foot needs.
        hold_end = ca.logic_and(_is_rule(late, LateRule.TORQUE), t >= h) if rule is None else t >= h
        u = ca.if_else(hold_end, u_end, u)
    if V.get("clamp") is False:
        return u
    clamped = _ankle_clamp(u, q_mid, v_mid, p, clamp, mode)
    return clamped if V.get("clamp") else ca.if_else(clamp > 0, clamped, u)


def plan_final_torque(xs, xf, h, p, mode):
    """The plan's own torque at its end: inverse dynamics at xf with u_hat(h). It depends on the
    segment and the parameters only, so the caller computes it once per segment (final_torque_<mode>)
    and hands it to the law and the tick as their input u_end."""
    _, _, uh_end = waypoint.trajectory(xs, xf, h, h)
    u_end, _ = _inverse_dynamics(mode)(xf[:5], xf[5:], uh_end, p)
    return u_end


def final_torque(mode: str) -> ca.Function:
    """final_torque_<mode>(xs, xf, h, p) -> u_end: plan_final_torque, the law's and the tick's input."""
    xs, xf, h, p = ca.SX.sym("xs", 10), ca.SX.sym("xf", 10), ca.SX.sym("h"), ca.SX.sym("p", NP)
    return ca.Function("final_torque_" + mode, [xs, xf, h, p], ca.cse([plan_final_torque(xs, xf, h, p, mode)]),
                       ["xs", "xf", "h", "p"], ["u_end"])


def _ankle_clamp(u, q, v, p, frac, mode):
    """The stance ankle torque limited so that the CoP the model predicts stays within `frac` of the
    heel and toe. Where the plan itself asks for more (a state far off the graph, the other torques
    fixed), the foot would roll over its edge; limited, the robot follows the plan less closely and
    the next re-check plans from where it is. lambda_y is affine in the ankle torque:
    lambda_y(u4) = la + lb u4, so CoP = u4 / lambda_y(u4) in [-frac w_heel, frac w_toe] is linear."""
    P = fb.param_dict(p)
    lam_y = _lambda_y(mode)
    la = lam_y(q, v, ca.vertcat(u[:4], 0), p)
    lb = lam_y(q, v, ca.vertcat(u[:4], 1), p) - la
    ct, ch = frac * P["w_toe"], frac * P["w_heel"]
    # u4 <= ct (la + lb u4) and u4 >= -ch (la + lb u4); at either bound lambda_y = la / (1 -+ ...) > 0.
    den_t, den_h = 1 - ct * lb, 1 + ch * lb
    hi = ca.if_else(den_t > 1e-9, ct * la / ca.fmax(den_t, 1e-9), ca.inf)
    lo = ca.if_else(den_h > 1e-9, -ch * la / ca.fmax(den_h, 1e-9), -ca.inf)
    ok = ca.logic_and(la > 0, lo <= hi)   # else no ankle torque alone keeps the contact: leave it
    return ca.vertcat(u[:4], ca.if_else(ok, ca.fmin(ca.fmax(u[4], lo), hi), u[4]))


def _lambda_y(mode):
    """The stance dynamics' normal force lambda_y for torque u, as a Function."""
    q, v, u, p = ca.SX.sym("q", 5), ca.SX.sym("v", 5), ca.SX.sym("u", 5), ca.SX.sym("p", NP)
    return ca.Function("lam_y_" + mode, [q, v, u, p], [stance.forward_chain(q, v, u, p, mode)[1][1]])


def _inverse_dynamics(mode):
    """The law's inverse dynamics as a Function, so it can be applied to expressions: the closed form
    (stance.inverse_chain), a third of the floating-base form's operations, which the tests compare."""
    q, v, w, p = ca.SX.sym("q", 5), ca.SX.sym("v", 5), ca.SX.sym("w", 5), ca.SX.sym("p", NP)
    u, lam = stance.inverse_chain(q, v, w, p, mode)
    return ca.Function("id_" + mode, [q, v, w, p], [u, lam])


def _rhs(mode, solver):
    """The plant's stance dynamics in joint coordinates: the closed form (stance.forward_chain), a
    sixth of the floating-base form's operations, which the tests compare."""
    q, v, u, p = ca.SX.sym("q", 5), ca.SX.sym("v", 5), ca.SX.sym("u", 5), ca.SX.sym("p", NP)
    acc, lam = stance.forward_chain(q, v, u, p, mode) if solver == "ldl" else stance.forward(q, v, u, p, mode, solver)
    return ca.Function("rhs_" + mode, [q, v, u, p], [acc, lam])


def _tick_expressions(mode: str, solver: str, variant: str) -> tuple[dict, dict]:
    """The tick's inputs (TICK_INPUTS but seg) and outputs (TICK_OUTPUTS) as SX, by name: one tick in
    one expression (tick_reference), which tick() splits."""
    x, xs, xf = ca.SX.sym("x", 10), ca.SX.sym("xs", 10), ca.SX.sym("xf", 10)
    h, t, dt, fbk = ca.SX.sym("h"), ca.SX.sym("t"), ca.SX.sym("dt"), ca.SX.sym("fb", len(FEEDBACK))
    hold, w = ca.SX.sym("hold"), ca.SX.sym("w", 5)
    pc, pp, u_end = ca.SX.sym("pc", NP), ca.SX.sym("pp", NP), ca.SX.sym("u_end", 5)
    u_ctrl = control_law(x, xs, xf, h, t, hold, fbk, pc, mode, u_end, LAW_VARIANTS.get(variant))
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
    margins = ca.vertcat(*(dict(lambda_y=lam[1], cop=cop, toe_margin=P["w_toe"] - cop,
                                heel_margin=cop + P["w_heel"], clearance=ft0[1 - k, 1] - ft0[k, 1],
                                friction_ratio=ca.fabs(lam[0]) / lam[1])[n] for n in STANCE_MARGINS))
    ft1 = fb.feet(x_next[:5], pp)
    outs = dict(x_next=x_next, u=u, lam=lam, margins=margins, clearance_next=ft1[1 - k, 1] - ft1[k, 1],
                hip_height_next=-ft1[k, 1], feet=ft0)
    ins = dict(x=x, xs=xs, xf=xf, h=h, t=t, dt=dt, hold=hold, w=w, fb=fbk, pc=pc, pp=pp, u_end=u_end)
    return ins, outs


def tick_reference(mode: str, solver: str = "ldl", variant: str = "") -> ca.Function:
    """The tick as one function of TICK_INPUTS but seg: what segment_<variant><mode> and
    tick_<variant><mode> compute together (the tests compare them)."""
    ins, outs = _tick_expressions(mode, solver, variant)
    names = [n for n in TICK_INPUTS if n != "seg"]
    return ca.Function("tick_reference_" + variant + mode, [ins[n] for n in names],
                       ca.cse([outs[n] for n in TICK_OUTPUTS]), names, list(TICK_OUTPUTS))


def tick(mode: str, solver: str = "ldl", variant: str = "") -> tuple[ca.Function, ca.Function]:
    """(segment_<variant><mode>, tick_<variant><mode>): one control tick in two parts.

    tick_<mode>(x, xs, xf, h, t, dt, hold, w, fb, pc, pp, u_end, seg) -> x_next, u, lam, margins,
    clearance_next, hip_height_next, feet.

    The torque is the law's for a hold of `hold` seconds, integrated over dt: a caller locating an
    event inside a tick integrates part of it (dt < hold) with the tick's own torque.

    u is the torque the plant receives over [t, t + dt] (noise included); lam, margins (as
    model.regions.stance_margins, with the plant's parameters) and feet (the function `feet`: both
    ankles relative to the hip, which the clearance needs anyway and the log keeps) hold at the
    tick's start; the clearance (swing ankle above the stance ankle) and hip height (above the stance
    ankle) at its end.

    segment_<mode>(xs, xf, h, fb, pc, pp, u_end) -> seg: the tick's subexpressions that depend on
    SEGMENT_INPUTS alone (the plan's coefficients, the parameters' products), which a segment's ticks
    would otherwise compute again in every tick (CasADi's extract_parametric). The same operations
    split in two, so tick(..., segment(...)) is tick_reference's number bit for bit.
    """
    ins, outs = _tick_expressions(mode, solver, variant)
    flat = ca.vertcat(*(ca.vec(e) for e in ca.cse([outs[n] for n in TICK_OUTPUTS])))
    par = ca.vertcat(*(ins[n] for n in SEGMENT_INPUTS))
    rest, seg, values = hoist(flat, par, SEGMENT_SIZE, "seg", f"tick_{variant}{mode}")
    parts, at = [], 0
    for name in TICK_OUTPUTS:
        e = outs[name]
        parts.append(ca.reshape(rest[at:at + e.numel()], e.size1(), e.size2()))
        at += e.numel()
    ins = dict(ins, seg=seg)
    segment = ca.Function("segment_" + variant + mode, [ins[k] for k in SEGMENT_INPUTS], ca.cse([values]),
                          list(SEGMENT_INPUTS), ["seg"])
    return segment, ca.Function("tick_" + variant + mode, [ins[k] for k in TICK_INPUTS], ca.cse(parts),
                                list(TICK_INPUTS), list(TICK_OUTPUTS))


def law(mode: str, variant: str = "") -> ca.Function:
    """law_<variant><mode>(x, xs, xf, h, t, hold, fb, p, u_end) -> u: the control law alone (Controller.step)."""
    x, xs, xf = ca.SX.sym("x", 10), ca.SX.sym("xs", 10), ca.SX.sym("xf", 10)
    h, t, hold, fbk = ca.SX.sym("h"), ca.SX.sym("t"), ca.SX.sym("hold"), ca.SX.sym("fb", len(FEEDBACK))
    p, u_end = ca.SX.sym("p", NP), ca.SX.sym("u_end", 5)
    u = control_law(x, xs, xf, h, t, hold, fbk, p, mode, u_end, LAW_VARIANTS.get(variant))
    return ca.Function("law_" + variant + mode, [x, xs, xf, h, t, hold, fbk, p, u_end], ca.cse([u]),
                       ["x", "xs", "xf", "h", "t", "hold", "fb", "p", "u_end"], ["u"])


def jstar_grid(mode: str) -> ca.Function:
    """jstar_grid_<mode>(xs, xf, h, R, p) -> J: J* of xs -> xf for JSTAR_DURATIONS durations h at once
    (the level-2 ranking). The midpoint's inverse dynamics (A, c), which does not depend on h, is
    computed once; then one small function per duration (a CasADi map: a loop in C, little code to
    bring into the cache) does what jstar_<mode> does with them, so each J is the same number."""
    xs, xf, R, p = ca.SX.sym("xs", 10), ca.SX.sym("xf", 10), ca.SX.sym("R", 5, 5), ca.SX.sym("p", NP)
    h = ca.SX.sym("h")
    A, c = ca.SX.sym("A", 5, 5), ca.SX.sym("c", 5)
    one = ca.Function("jstar_given_" + mode, [xs, xf, h, R, A, c],
                      ca.cse([waypoint.jstar_affine(xs, xf, h, R, A, c)]))
    qm, vm = (xs[:5] + xf[:5]) / 2, (xs[5:] + xf[5:]) / 2
    A_, c_ = waypoint._affine_inverse_dynamics(mode)(qm, vm, p)
    mid = ca.Function("jstar_mid_" + mode, [xs, xf, p], ca.cse([ca.densify(A_), ca.densify(c_)]))
    Xs, Xf, H = ca.MX.sym("xs", 10), ca.MX.sym("xf", 10), ca.MX.sym("h", JSTAR_DURATIONS)
    Rm, Pm = ca.MX.sym("R", 5, 5), ca.MX.sym("p", NP)
    Am, cm = mid(Xs, Xf, Pm)
    J = one.map(JSTAR_DURATIONS, "serial")(Xs, Xf, H.T, Rm, Am, cm)
    return ca.Function("jstar_grid_" + mode, [Xs, Xf, H, Rm, Pm], [J.T], ["xs", "xf", "h", "R", "p"], ["J"])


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


def region(mode: str) -> ca.Function:
    """region_<mode>(xs, xf, h, clearance, p) -> margins: the online region check of levels 2 and 3 in
    one call, the same margins as runtime.core.feasibility.edge_margins on its grid of REGION_GRID interior
    points and both ends (clearance = [profile height, ramp]: the swing ankle's required height).

    The points are one compiled function called in a loop (a CasADi map), not REGION_GRID + 2 inlined
    copies: the same operations per point, a tenth of the code, so a check after a landing (the other
    mode's code not in the cache) costs less."""
    point = region_point(mode)
    grid = [(i + 0.5) / REGION_GRID for i in range(REGION_GRID)]
    S = grid + [0.0, 1.0]
    # The reduction over the points, in the order the points come.
    pts, hh, cc = ca.SX.sym("pts", 4, len(S)), ca.SX.sym("h"), ca.SX.sym("clearance", 2)
    P = REGION_POINT
    c0, c1 = pts[P.clearance, len(S) - 2], pts[P.clearance, len(S) - 1]
    big = 1e300
    clearance, lam_min, cop_max, fric_max = big, big, -big, -big
    for j, sj in enumerate(S):
        lam_min, cop_max, fric_max = (ca.fmin(lam_min, pts[P.lambda_y, j]), ca.fmax(cop_max, pts[P.cop_use, j]),
                                      ca.fmax(fric_max, pts[P.friction, j]))
        if 0 < sj < 1:
            t0 = ca.if_else(ca.fabs(c0) < 1e-6, sj * hh, ca.inf)
            t1 = ca.if_else(ca.fabs(c1) < 1e-6, (1 - sj) * hh, ca.inf)
            tg = ca.fmin(t0, t1)
            ramp = ca.if_else(cc[1] > 0, ca.fmin(1, (tg / ca.if_else(cc[1] > 0, cc[1], 1)) ** 2), 1)
            clearance = ca.fmin(clearance, pts[P.clearance, j] - cc[0] * ramp)
    out = ca.vertcat(*(dict(clearance_min=clearance, lambda_y_min=lam_min, cop_use_max=cop_max,
                            friction_max=fric_max)[n] for n in EDGE_MARGINS))
    reduce = ca.Function("region_reduce_" + mode, [pts, hh, cc], ca.cse([out]))
    Xs, Xf, H = ca.MX.sym("xs", 10), ca.MX.sym("xf", 10), ca.MX.sym("h")
    C, Pm = ca.MX.sym("clearance", 2), ca.MX.sym("p", NP)
    allpts = point.map(len(S), "serial")(Xs, Xf, H, ca.DM(S).T, Pm)
    return ca.Function("region_" + mode, [Xs, Xf, H, C, Pm], [reduce(allpts, H, C)],
                       ["xs", "xf", "h", "clearance", "p"], ["margins"])


def region_point(mode: str) -> ca.Function:
    """region_point_<mode>(xs, xf, h, s, p) -> point: one point of the region check at normalized time
    s (contract.layouts.REGION_POINT: lambda_y, CoP use, friction ratio, clearance). The search's
    early-exit check (codegen/batch.c gbmpc_region_first) evaluates these one at a time."""
    xs, xf, h, s = ca.SX.sym("xs", 10), ca.SX.sym("xf", 10), ca.SX.sym("h"), ca.SX.sym("s")
    p = ca.SX.sym("p", NP)
    q, v, w = ca.SX.sym("q", 5), ca.SX.sym("v", 5), ca.SX.sym("w", 5)
    u_id, lam_id = stance.inverse_chain(q, v, w, p, mode)   # the closed form, as the law's
    probe = ca.Function("probe", [q, v, w, p], [u_id, lam_id, fb.feet(q, p)])
    P = fb.param_dict(p)
    k = fb.LEG[mode]
    # One point at normalized time s: (lambda_y, CoP use, friction ratio, clearance).
    qq, vv, uu = waypoint.trajectory(xs, xf, h, s * h)
    u, lam, ft = probe(qq, vv, uu, p)
    lam_y = lam[1]
    pos = lam_y > 0
    cop = u[4] / ca.if_else(pos, lam_y, 1)
    use = ca.if_else(pos, ca.if_else(cop >= 0, cop / P["w_toe"], -cop / P["w_heel"]), ca.inf)
    fric = ca.if_else(pos, ca.fabs(lam[0]) / ca.if_else(pos, lam_y, 1), ca.inf)
    vals = dict(lambda_y=lam_y, cop_use=use, friction=fric, clearance=ft[1 - k, 1] - ft[k, 1])
    return ca.Function("region_point_" + mode, [xs, xf, h, s, p],
                       ca.cse([ca.vertcat(*(vals[n] for n in REGION_POINT))]), ["xs", "xf", "h", "s", "p"],
                       ["point"])


def build(solver: str = "ldl") -> list[ca.Function]:
    out = []
    for mode in fb.MODES:
        out += [law(mode), *tick(mode, solver), push(mode, solver), region(mode), region_point(mode),
                jstar_grid(mode), final_torque(mode)]
        for var in LAW_VARIANTS:
            out += [law(mode, var), *tick(mode, solver, var)]
    return out
