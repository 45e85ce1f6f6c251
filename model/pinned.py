"""A second, independent derivation of the stance phase: the 5-link chain pinned at the stance ankle.

Used only by the tests to check the floating-base model. It shares nothing with floating.py but
the parameter layout: positions are built from the stance ankle upward, the mass matrix from the
kinetic energy's Hessian, Coriolis terms from Christoffel symbols, the generalized forces of the
torques from their power, and the ground force from Newton's law on the centre of mass.
"""
from __future__ import annotations

import casadi as ca

from .params import LAYOUT


def _chain(q, p, stance):
    P = {name: p[i] for i, name in enumerate(LAYOUT)}
    s, w = ("l", "r") if stance == "L" else ("r", "l")
    ih, ik = (1, 3) if stance == "L" else (2, 4)
    jh, jk = (2, 4) if stance == "L" else (1, 3)
    th = q[0]
    ang_st_thigh = th + q[ih]
    ang_st_shank = ang_st_thigh + q[ik]
    ang_sw_thigh = th + q[jh]
    ang_sw_shank = ang_sw_thigh + q[jk]
    # A link at absolute angle a hangs along (sin a, -cos a) from its upper end.
    d = lambda a: ca.vertcat(ca.sin(a), -ca.cos(a))
    ankle = ca.vertcat(0, 0)
    knee = ankle - P["l_shank_" + s] * d(ang_st_shank)
    hip = knee - P["l_thigh_" + s] * d(ang_st_thigh)
    top = hip + P["l_body"] * ca.vertcat(-ca.sin(th), ca.cos(th))
    sw_knee = hip + P["l_thigh_" + w] * d(ang_sw_thigh)
    sw_ankle = sw_knee + P["l_shank_" + w] * d(ang_sw_shank)
    bodies = [  # (mass, length, centre of mass, absolute angle)
        (P["m_body"], P["l_body"], (hip + top) / 2, th),
        (P["m_thigh_" + s], P["l_thigh_" + s], (hip + knee) / 2, ang_st_thigh),
        (P["m_shank_" + s], P["l_shank_" + s], (knee + ankle) / 2, ang_st_shank),
        (P["m_thigh_" + w], P["l_thigh_" + w], (hip + sw_knee) / 2, ang_sw_thigh),
        (P["m_shank_" + w], P["l_shank_" + w], (sw_knee + sw_ankle) / 2, ang_sw_shank),
    ]
    return bodies, hip, sw_ankle, P


def dynamics(q, v, u, p, stance):
    """(dv/dt, lambda) of the pinned chain under u_I (docs/conventions.md order)."""
    bodies, _, _, P = _chain(q, p, stance)
    T = 0
    V = 0
    for m, l, c, a in bodies:
        vc = ca.jacobian(c, q) @ v
        wa = ca.jacobian(a, q) @ v
        T += 0.5 * m * ca.dot(vc, vc) + 0.5 * (m * l**2 / 12) * wa**2
        V += m * P["g"] * c[1]
    M = ca.hessian(T, v)[0]
    # Christoffel form: c_i = sum_jk (dM_ij/dq_k - 1/2 dM_jk/dq_i) v_j v_k
    cor = ca.jacobian(M @ v, q) @ v - ca.gradient(0.5 * ca.dot(v, M @ v), q)
    grav = ca.gradient(V, q)
    # Power of the torques: each joint torque times its relative rate; the stance ankle works on
    # the stance shank's absolute rate (the foot is fixed to the ground).
    ih, ik = (1, 3) if stance == "L" else (2, 4)
    rate_ankle = v[0] + v[ih] + v[ik]
    power = u[0] * v[1] + u[1] * v[2] + u[2] * v[3] + u[3] * v[4] + u[4] * rate_ankle
    B = ca.jacobian(ca.gradient(power, v), u)
    acc = ca.solve(M, B @ u - cor - grav)
    # Ground force: total mass times the acceleration of the centre of mass, plus weight.
    mass = sum(b[0] for b in bodies)
    com = sum(b[0] * b[2] for b in bodies) / mass
    Jc = ca.jacobian(com, q)
    a_com = Jc @ acc + ca.jacobian(Jc @ v, q) @ v
    lam = mass * a_com + ca.vertcat(0, mass * P["g"])
    return acc, lam, T, V


def functions():
    """CasADi Functions of the pinned derivation, named like the floating-base ones."""
    q, v = ca.SX.sym("q", 5), ca.SX.sym("v", 5)
    u, p = ca.SX.sym("u", 5), ca.SX.sym("p", len(LAYOUT))
    out = {}
    for mode in ("L", "R"):
        acc, lam, T, V = dynamics(q, v, u, p, mode)
        out["forward_" + mode] = ca.Function(
            "pinned_forward_" + mode, [q, v, u, p], [acc, lam, T, V],
            ["q", "v", "u", "p"], ["vdot", "lam", "kinetic", "potential"])
    return out
