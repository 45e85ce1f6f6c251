"""Mode regions S_L, S_R, S_LR, S_RL (paper A.9-A.12) as margins: a region holds where all its
margins are positive (or zero where the paper has an equality). Margins rather than booleans so
that the graph build can record how close an edge comes to a boundary.
"""
from __future__ import annotations

import casadi as ca

from contract.layouts import IMPACT_MARGINS, STANCE_MARGINS

from . import floating as fb
from . import stance


def stance_margins(q, v, u, p, mode, solver="ldl"):
    """Margins of S_I under u_I, a vector in contract.layouts.STANCE_MARGINS order:

    lambda_y (N), > 0 in S_I; cop (m): centre of pressure ahead of the stance ankle, tau_ankle /
    lambda_y; toe_margin w_toe - cop and heel_margin cop + w_heel (m), both >= 0 in S_I; clearance:
    swing ankle height above the stance ankle (m), > 0 between impacts (A.11 foot order);
    friction_ratio |lambda_x| / lambda_y (reported; the paper has no friction bound).
    """
    P = fb.param_dict(p)
    _, lam = stance.forward(q, v, u, p, mode, solver)
    cop = u[4] / lam[1]
    ft = fb.feet(q, p)
    k = fb.LEG[mode]
    clearance = ft[1 - k, 1] - ft[k, 1]
    m = dict(lambda_y=lam[1], cop=cop, toe_margin=P["w_toe"] - cop, heel_margin=cop + P["w_heel"],
             clearance=clearance, friction_ratio=ca.fabs(lam[0]) / lam[1])
    return ca.vertcat(*(m[n] for n in STANCE_MARGINS))


def impact_margins(q, v_minus, p, event, solver="ldl"):
    """Margins of S_{I-I+} (A.12), a vector in contract.layouts.IMPACT_MARGINS order:

    height of the new stance ankle above the old one (m), = 0 at the event; approach_speed relative
    to the old one, v_old,y- - v_new,y- (m/s), > 0; impulse_y, the vertical impulse Lambda_y (N s),
    > 0; lift_off_speed of the old stance ankle relative to the new one after the impact, > 0.
    """
    old, new = fb.EVENTS[event]
    ko, kn = fb.LEG[old], fb.LEG[new]
    ft = fb.feet(q, p)
    vel_minus = fb.feet_velocity(q, v_minus, p)
    v_plus, Lam = stance.impact(q, v_minus, p, event, solver)
    vel_plus = fb.feet_velocity(q, v_plus, p)
    m = dict(height=ft[kn, 1] - ft[ko, 1], approach_speed=vel_minus[ko, 1] - vel_minus[kn, 1],
             impulse_y=Lam[1], lift_off_speed=vel_plus[ko, 1] - vel_plus[kn, 1])
    return ca.vertcat(*(m[n] for n in IMPACT_MARGINS))
