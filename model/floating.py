"""Floating-base Lagrangian of the planar biped (docs/conventions.md), in CasADi SX.

q_hat = [x_hip, y_hip, theta_body, hip_l, hip_r, knee_l, knee_r]. The equations of motion are
    M_hat(q) dv_hat/dt = bias(q, v) + J_hat_I(q)^T lambda + N_hat_I u_I,
with bias = centrifugal/Coriolis + gravity forces (paper h_hat + g_hat). M_hat and J_hat do not
depend on the hip position, so everything here is a function of q (5), v (5) and p.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .params import LAYOUT

MODES = ("L", "R")
EVENTS = {"LR": ("L", "R"), "RL": ("R", "L")}
LEG = {"L": 0, "R": 1}


def param_dict(p):
    """Named entries of a symbolic parameter vector."""
    return {name: p[i] for i, name in enumerate(LAYOUT)}


def _down(phi):
    """Unit vector of a link pointing 'down' at absolute angle phi (CCW from -y)."""
    return ca.vertcat(ca.sin(phi), -ca.cos(phi))


@dataclass
class Links:
    """Points and absolute angles of every link, hip at `hip`."""

    hip: ca.SX
    knees: tuple
    ankles: tuple
    coms: list          # centres of mass, same order as masses/lengths/angles
    masses: list
    lengths: list
    angles: list        # absolute link angles (the rates give the angular velocities)


def links(q, p, hip=None) -> Links:
    """Forward kinematics from the hip (world axes). hip defaults to the origin."""
    P = param_dict(p)
    hip = ca.vertcat(0, 0) if hip is None else hip
    th_b = q[0]
    body_axis = ca.vertcat(-ca.sin(th_b), ca.cos(th_b))  # up, leans back for th_b > 0
    coms = [hip + 0.5 * P["l_body"] * body_axis]
    masses = [P["m_body"]]
    lengths = [P["l_body"]]
    angles = [th_b]
    knees, ankles = [], []
    for side, ih, ik in (("l", 1, 3), ("r", 2, 4)):
        phi_t = th_b + q[ih]
        phi_s = phi_t + q[ik]
        lt, ls = P["l_thigh_" + side], P["l_shank_" + side]
        knee = hip + lt * _down(phi_t)
        ankle = knee + ls * _down(phi_s)
        knees.append(knee)
        ankles.append(ankle)
        coms += [hip + 0.5 * lt * _down(phi_t), knee + 0.5 * ls * _down(phi_s)]
        masses += [P["m_thigh_" + side], P["m_shank_" + side]]
        lengths += [lt, ls]
        angles += [phi_t, phi_s]
    return Links(hip, tuple(knees), tuple(ankles), coms, masses, lengths, angles)


def feet(q, p):
    """Ankle positions relative to the hip: (2, 2), rows left and right (paper p_l, p_r)."""
    L = links(q, p)
    return ca.horzcat(L.ankles[0], L.ankles[1]).T


def feet_velocity(q, v, p):
    """Ankle velocities relative to the hip, (2, 2), rows left and right."""
    P = feet(q, p)
    return ca.vertcat(
        (ca.jacobian(P[0, :].T, q) @ v).T,
        (ca.jacobian(P[1, :].T, q) @ v).T,
    )


def ankle_jacobian(q, p, mode):
    """J_I: d(stance ankle relative to the hip)/dq, (2, 5)."""
    return ca.jacobian(links(q, p).ankles[LEG[mode]], q)


def full_jacobian(q, p, mode):
    """J_hat_I = [I2, J_I]: the stance ankle's world position over q_hat."""
    return ca.horzcat(ca.SX.eye(2), ankle_jacobian(q, p, mode))


def input_map(mode):
    """N_hat_I (7, 5): generalized forces on q_hat of u_I (docs/conventions.md, 'Inputs').

    Each torque's virtual work is tau times the relative rate of the two links it joins; the
    stance ankle works on the stance shank's absolute rate (the foot is fixed).
    """
    N = ca.SX.zeros(7, 5)
    N[3, 0] = 1  # tau_hip_l on hip_l
    N[4, 1] = 1  # tau_hip_r on hip_r
    N[5, 2] = 1  # tau_knee_l on knee_l
    N[6, 3] = 1  # tau_knee_r on knee_r
    k = LEG[mode]
    for row in (2, 3 + k, 5 + k):  # theta_body + hip_i + knee_i of the stance leg
        N[row, 4] = 1
    return N


@dataclass
class Lagrangian:
    M: ca.SX        # (7, 7) M_hat
    bias: ca.SX     # (7,) centrifugal, Coriolis and gravity: h_hat + g_hat
    kinetic: ca.SX
    potential: ca.SX   # with the hip at height 0


def lagrangian(q, v_hat, p) -> Lagrangian:
    """M_hat and the bias forces for the floating base with velocity v_hat = [v_hip; v].

    v_hat may be an expression in q (the pinned base velocity); the derivation uses a free
    symbol w in its place and substitutes v_hat at the end, so dM/dq sees only M's dependence.
    """
    x = ca.SX.sym("x_hip", 2)
    w = ca.SX.sym("w", 7)
    q_hat = ca.vertcat(x, q)
    L = links(q, p, hip=x)
    P = param_dict(p)
    M = ca.SX.zeros(7, 7)
    V = 0
    for com, m, l, ang in zip(L.coms, L.masses, L.lengths, L.angles):
        Jc = ca.jacobian(com, q_hat)
        Jw = ca.jacobian(ang, q_hat)
        M += m * (Jc.T @ Jc) + (m * l**2 / 12) * (Jw.T @ Jw)
        V += m * P["g"] * com[1]
    # M_hat and the joint gravity forces do not depend on the hip position: set x = 0.
    M = ca.substitute(M, x, ca.DM.zeros(2))
    V = ca.substitute(V, x, ca.DM.zeros(2))
    # Coriolis/centrifugal: -(dM/dt w - 1/2 d(w^T M w)/dq_hat), with dM/dt = sum_j dM/dq_j w_j.
    Mw = M @ w
    dMdt_w = ca.jacobian(Mw, q) @ w[2:]
    dT_dq = ca.vertcat(ca.SX.zeros(2), ca.gradient(0.5 * ca.dot(w, Mw), q))
    grav = ca.vertcat(0, -sum(L.masses) * P["g"], -ca.gradient(V, q))
    bias = -(dMdt_w - dT_dq) + grav
    kinetic = 0.5 * ca.dot(w, Mw)
    bias, kinetic = ca.substitute([bias, kinetic], [w], [v_hat])
    return Lagrangian(M, bias, kinetic, V)


def base_velocity(q, v, p, mode):
    """Hip velocity when the stance ankle is fixed: J_hat_I v_hat = 0 => v_hip = -J_I v."""
    return -ankle_jacobian(q, p, mode) @ v


def constraint_drift(q, v, p, mode):
    """dJ_hat_I/dt v_hat = dJ_I/dt v (the I2 block is constant)."""
    J = ankle_jacobian(q, p, mode)
    return ca.jacobian(J @ v, q) @ v
