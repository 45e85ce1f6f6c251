"""The named CasADi Functions that every later stage uses: the one source of truth for each formula.

`build()` returns them in a fixed order; codegen compiles exactly this set, the runtime calls the
compiled copies by these names. Every input and output is named. p is the parameter vector
(model.params.LAYOUT).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from contract.layouts import CONTACT_TERMS, TORQUES

from . import floating as fb
from . import closed_loop, identification, regions, stance, waypoint
from .hoisting import hoist
from .params import LAYOUT

NP = len(LAYOUT)
MODES = fb.MODES
EVENTS = tuple(fb.EVENTS)

# Mirror C on q and v (paper eq. 16), and the mirror on u_I (entries 0<->1 and 2<->3).
MIRROR_Q = np.array([[1, 0, 0, 0, 0], [0, 0, 1, 0, 0], [0, 1, 0, 0, 0], [0, 0, 0, 0, 1], [0, 0, 0, 1, 0]], float)
MIRROR_U = np.array([[0, 1, 0, 0, 0], [1, 0, 0, 0, 0], [0, 0, 0, 1, 0], [0, 0, 1, 0, 0], [0, 0, 0, 0, 1]], float)


def _sym():
    return (ca.SX.sym("q", 5), ca.SX.sym("v", 5), ca.SX.sym("u", 5), ca.SX.sym("p", NP))


def build(solver: str = "ldl") -> list[ca.Function]:
    """All runtime functions, in a fixed order. solver: 'ldl' (default) or 'qr' (CasADi default)."""
    q, v, u, p = _sym()
    uhat = ca.SX.sym("u_hat", 5)
    xs, xf = ca.SX.sym("xs", 10), ca.SX.sym("xf", 10)
    h, t, s = ca.SX.sym("h"), ca.SX.sym("t"), ca.SX.sym("s")
    R = ca.SX.sym("R", 5, 5)

    def F(name, ins, outs, names_in, names_out):
        # Common-subexpression elimination roughly halves the generated instruction count.
        return ca.Function(name, ins, ca.cse(list(outs)), names_in, names_out)

    out = [
        F("feet", [q, p], [fb.feet(q, p)], ["q", "p"], ["feet"]),
        F("feet_velocity", [q, v, p], [fb.feet_velocity(q, v, p)], ["q", "v", "p"], ["feet_velocity"]),
        F("trajectory", [xs, xf, h, t], list(waypoint.trajectory(xs, xf, h, t)),
          ["xs", "xf", "h", "t"], ["q", "v", "u_hat"]),
        # The same at normalized time s, as probe_<mode> evaluates it (CasADi simplifies (s h) / h to s,
        # so this is not `trajectory` at t = s h in the last bit).
        F("trajectory_s", [xs, xf, h, s], list(waypoint.trajectory(xs, xf, h, s * h)),
          ["xs", "xf", "h", "s"], ["q", "v", "u_hat"]),
    ]
    for mode in MODES:
        Fm, Gm, _, _ = stance.F_G(q, v, p, mode, solver)
        acc, lam = stance.forward(q, v, u, p, mode, solver)
        u_id, lam_id = stance.inverse_dynamics(q, v, uhat, p, mode)
        kin, pot = stance.energy(q, v, p, mode)
        # Level-1 control law on a measured state x at time t of an edge (xs, xf, h).
        x = ca.SX.sym("x", 10)
        _, _, uh_t = waypoint.trajectory(xs, xf, h, t)
        u_ctrl = ca.Function("id", [q, v, uhat, p], [u_id])(x[:5], x[5:], uh_t, p)
        # Feasibility probe at normalized time s of an edge: planned state, torque, ground force.
        qs_, vs_, uhs_ = waypoint.trajectory(xs, xf, h, s * h)
        probe = ca.Function("probe", [q, v, uhat, p], [u_id, lam_id, fb.feet(q, p), fb.feet_velocity(q, v, p)])
        pu, pl, pf, pfv = probe(qs_, vs_, uhs_, p)
        # The online estimator's per-sample normal equations (applied torque ua, column scales dp).
        ne = len(identification.ESTIMATED)
        ua, dp, th, sc = ca.SX.sym("u", 5), ca.SX.sym("dp", ne), ca.SX.sym("theta", ne), ca.SX.sym("scale")
        nH, nb, nsq = identification.normal_rows(q, v, uhat, ua, p, dp, th, sc, mode)
        out += [
            F("F_" + mode, [q, p], [stance.F_only(q, p, mode, solver)], ["q", "p"], ["F"]),
            F("G_" + mode, [q, v, p], [Gm], ["q", "v", "p"], ["G"]),
            F("FG_" + mode, [q, v, p], [Fm, Gm], ["q", "v", "p"], ["F", "G"]),
            F("forward_" + mode, [q, v, u, p], [acc, lam], ["q", "v", "u", "p"], ["vdot", "lam"]),
            F("ground_force_" + mode, [q, v, u, p], [lam], ["q", "v", "u", "p"], ["lam"]),
            F("inverse_dynamics_" + mode, [q, v, uhat, p], [u_id, lam_id],
              ["q", "v", "u_hat", "p"], ["u", "lam"]),
            F("energy_" + mode, [q, v, p], [kin, pot], ["q", "v", "p"], ["kinetic", "potential"]),
            F("stance_margins_" + mode, [q, v, u, p], [regions.stance_margins(q, v, u, p, mode, solver)],
              ["q", "v", "u", "p"], ["margins"]),
            F("jstar_" + mode, [xs, xf, h, R, p], [waypoint.jstar(xs, xf, h, R, p, mode)],
              ["xs", "xf", "h", "R", "p"], ["J"]),
            F("control_" + mode, [x, xs, xf, h, t, p], [u_ctrl], ["x", "xs", "xf", "h", "t", "p"], ["u"]),
            F("probe_" + mode, [xs, xf, h, s, p], [pu, pl, pf, pfv],
              ["xs", "xf", "h", "s", "p"], ["u", "lam", "feet", "feet_velocity"]),
            *_contact(F, mode, q, v, uhat, p, u_id, lam_id),
            F("normal_rows_" + mode, [q, v, uhat, ua, p, dp, th, sc], [nH, nb, nsq],
              ["q", "v", "u_hat", "u", "p", "dp", "theta", "scale"], ["H", "b", "sq"]),
        ]
    for event in EVENTS:
        vp, Lam = stance.impact(q, v, p, event, solver)
        out += [
            F("H_" + event, [q, p], [stance.impact_matrix(q, p, event, solver)], ["q", "p"], ["H"]),
            F("impact_" + event, [q, v, p], [vp, Lam], ["q", "v", "p"], ["v_plus", "impulse"]),
            F("impact_margins_" + event, [q, v, p], [regions.impact_margins(q, v, p, event, solver)],
              ["q", "v", "p"], ["margins"]),
        ]
    # The simulator's hot loop: one tick (any dt) and RUN_TICKS ticks per call.
    out += closed_loop.build(solver)
    return out


def _contact(F, mode, q, v, uhat, p, u_id, lam_id) -> list[ca.Function]:
    """What the contact limits read of the inverse dynamics (the ankle torque and lambda) in two parts:
    contact_terms_<mode>(q, v, u_hat) -> terms, the subexpressions of the planned point alone (its
    sines and cosines among them; CasADi's extract_parametric), and contact_<mode>(q, v, u_hat, terms,
    p), the rest. The robust design's sample probe evaluates the first once per point and the second
    for every sample robot, four robots per call (contract.layouts.LANED, graphbuild/polish.py). The
    same operations split in two: the numbers of inverse_dynamics_<mode>, bit for bit."""
    out = ca.vertcat(*ca.cse([ca.vertcat(u_id[TORQUES.ankle], lam_id)]))
    rest, terms, values = hoist(out, ca.vertcat(q, v, uhat), CONTACT_TERMS, "terms", "contact_" + mode)
    return [F("contact_terms_" + mode, [q, v, uhat], [values], ["q", "v", "u_hat"], ["terms"]),
            F("contact_" + mode, [q, v, uhat, terms, p], [rest[0], rest[1:3]],
              ["q", "v", "u_hat", "terms", "p"], ["ankle", "lam"])]


def by_name(solver: str = "ldl") -> dict[str, ca.Function]:
    return {f.name(): f for f in build(solver)}
