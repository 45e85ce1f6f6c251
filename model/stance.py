"""Stance phase, impact and energy from the floating-base model (paper eqs. 1, 2, A.3-A.8).

Two solvers for the constrained systems: "ldl" (default; LDL^T of the SPD mass matrix, then the
2x2 Schur complement of the contact in closed form) and "qr" (CasADi's default symbolic QR of the
full KKT system). They must agree; the benchmark compares their cost.

The hot loops (the simulator's tick, the control law, the estimator, the online region check) use
the same stance dynamics in closed form, written in the links' absolute angles (`forward_chain`,
`inverse_chain`: a third to a sixth of the operations); the graph build and the compiled model
functions keep the floating-base form. The tests hold the two against each other.
"""
from __future__ import annotations

import casadi as ca

from . import floating as fb

SOLVERS = ("ldl", "qr")


def _solve2(S, b):
    """S^-1 b for a 2x2 S in closed form."""
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    inv = ca.vertcat(ca.horzcat(S[1, 1], -S[0, 1]), ca.horzcat(-S[1, 0], S[0, 0])) / det
    return inv @ b


def _constrained(M, J, rhs, rhs_c, solver):
    """Solve M a = rhs + J^T lam, J a = rhs_c for (a, lam). rhs may have several columns."""
    if solver == "ldl":
        D, LT, perm = ca.ldl(M, False)
        Minv = lambda B: ca.ldl_solve(B, D, LT, perm)
        Mi_rhs, Mi_JT = Minv(rhs), Minv(J.T)
        S = J @ Mi_JT
        lam = _solve2(S, rhs_c - J @ Mi_rhs)
        return Mi_rhs + Mi_JT @ lam, lam
    if solver == "qr":
        n, m = M.shape[0], J.shape[0]
        K = ca.vertcat(ca.horzcat(M, -J.T), ca.horzcat(J, ca.SX.zeros(m, m)))
        sol = ca.solve(K, ca.vertcat(rhs, rhs_c))
        return sol[:n, :], sol[n:, :]
    raise ValueError(f"unknown solver {solver!r}; use one of {SOLVERS}")


def v_hat(q, v, p, mode):
    return ca.vertcat(fb.base_velocity(q, v, p, mode), v)


def forward(q, v, u, p, mode, solver="ldl"):
    """Stance dynamics: (dv/dt, lambda) for torques u_I. Both affine in u."""
    vh = v_hat(q, v, p, mode)
    lag = fb.lagrangian(q, vh, p)
    J = fb.full_jacobian(q, p, mode)
    rhs = lag.bias + fb.input_map(mode) @ u
    a, lam = _constrained(lag.M, J, rhs, -fb.constraint_drift(q, v, p, mode), solver)
    return a[2:], lam


def _chain(q, v, p, mode):
    """The five links as a chain hung from the fixed stance ankle, in absolute link angles.

    Links in the order body, stance thigh, stance shank, swing thigh, swing shank: angles phi = A q
    (A constant, unit triangular), rates omega = A v. Every point is a sum over links of a length
    times e(phi_j) = (sin phi_j, -cos phi_j), the link's downward unit vector (floating._down), so a
    point is a dict {link: coefficient}; the stance leg is walked upward, hence its negative terms.
    """
    P = fb.param_dict(p)
    k = fb.LEG[mode]
    st, sw = ("l", "r") if k == 0 else ("r", "l")
    hip_st, hip_sw = 1 + k, 2 - k           # q entries: hip_l, hip_r, knee_l, knee_r
    knee_st, knee_sw = hip_st + 2, hip_sw + 2
    index = (hip_st, hip_sw, knee_st, knee_sw)
    phi, omega = _links(q, index), _links(v, index)
    lengths = [P["l_body"], P["l_thigh_" + st], P["l_shank_" + st], P["l_thigh_" + sw], P["l_shank_" + sw]]
    masses = [P["m_body"], P["m_thigh_" + st], P["m_shank_" + st], P["m_thigh_" + sw], P["m_shank_" + sw]]
    knee = {2: -lengths[2]}
    hip = {**knee, 1: -lengths[1]}
    coms = [{**hip, 0: -0.5 * lengths[0]},        # the body points up from the hip: -e(theta_body)
            {**knee, 1: -0.5 * lengths[1]},
            {2: -0.5 * lengths[2]},
            {**hip, 3: 0.5 * lengths[3]},
            {**hip, 3: lengths[3], 4: 0.5 * lengths[4]}]
    return phi, omega, lengths, masses, coms, index


def _links(a, index):
    """A q (or A v, A dv/dt): the five links' absolute angles from the joint angles, in _chain's order."""
    hip_st, hip_sw, knee_st, knee_sw = index
    return [a[0], a[0] + a[hip_st], a[0] + a[hip_st] + a[knee_st], a[0] + a[hip_sw], a[0] + a[hip_sw] + a[knee_sw]]


def _chain_terms(q, v, p, mode):
    """The chain's equations of motion in the link angles (docs/method.md, "The hot loops' dynamics
    in closed form"): with c_b = sum_j r_bj e(phi_j) the centre of mass of link b,
        M dw/dt + b = Q,   M_ij = K_ij cos(phi_i - phi_j) + [i = j] I_i,   K_ij = sum_b m_b r_bi r_bj,
        b_i = sum_j K_ij sin(phi_i - phi_j) w_j^2 + g R_i sin(phi_i),   R_i = sum_b m_b r_bi,
    Q the joint torques' generalized forces on the link angles. Returns M, b, the ground force as a
    function of dw/dt (Newton's law on the centre of mass) and the chain's index map."""
    P = fb.param_dict(p)
    phi, omega, lengths, masses, coms, index = _chain(q, v, p, mode)
    sin, cos = [ca.sin(a) for a in phi], [ca.cos(a) for a in phi]
    K, R = {}, {}
    for m, c in zip(masses, coms):
        for i in c:
            R[i] = R.get(i, 0) + m * c[i]
            for j in c:
                if i <= j:
                    K[i, j] = K.get((i, j), 0) + m * c[i] * c[j]
    M = ca.SX(5, 5)
    bias = [P["g"] * R[i] * sin[i] for i in range(5)]
    for (i, j), kij in K.items():
        if i == j:
            M[i, i] = kij + masses[i] * lengths[i] ** 2 / 12
            continue
        M[i, j] = M[j, i] = kij * (cos[i] * cos[j] + sin[i] * sin[j])
        s_ij = sin[i] * cos[j] - cos[i] * sin[j]
        bias[i] = bias[i] + kij * s_ij * omega[j] ** 2
        bias[j] = bias[j] - kij * s_ij * omega[i] ** 2

    def ground_force(dw):
        # lambda = m a_com + (0, m g), a_com m = sum_j R_j (dw_j e'(phi_j) - w_j^2 e(phi_j)).
        lam_x = sum(R[j] * (dw[j] * cos[j] - omega[j] ** 2 * sin[j]) for j in range(5))
        lam_y = sum(R[j] * (dw[j] * sin[j] + omega[j] ** 2 * cos[j]) for j in range(5)) + sum(masses) * P["g"]
        return ca.vertcat(lam_x, lam_y)
    return M, ca.vertcat(*bias), ground_force, index


def forward_chain(q, v, u, p, mode):
    """The stance dynamics in closed form: (dv/dt, lambda) for torques u_I, as `forward` (the same
    Lagrangian, a sixth of its operations; the tests compare them). The simulator's plant."""
    M, bias, ground_force, (hip_st, hip_sw, knee_st, knee_sw) = _chain_terms(q, v, p, mode)
    k = fb.LEG[mode]
    t_hip_st, t_hip_sw, t_knee_st, t_knee_sw, t_ankle = u[k], u[1 - k], u[2 + k], u[3 - k], u[4]
    # Each torque's power on the link rates: a joint acts on the link below it and, opposite, above.
    Q = ca.vertcat(-t_hip_st - t_hip_sw, t_hip_st - t_knee_st, t_knee_st + t_ankle, t_hip_sw - t_knee_sw, t_knee_sw)
    D, LT, perm = ca.ldl(M, False)
    dw = ca.ldl_solve(Q - bias, D, LT, perm)
    acc = [None] * 5
    acc[0], acc[hip_st], acc[knee_st] = dw[0], dw[1] - dw[0], dw[2] - dw[1]
    acc[hip_sw], acc[knee_sw] = dw[3] - dw[0], dw[4] - dw[3]
    return ca.vertcat(*acc), ground_force(dw)


def inverse_chain(q, v, uhat, p, mode):
    """u_I and lambda for joint accelerations uhat in closed form, as `inverse_dynamics` (the same
    Lagrangian; the tests compare them): Q = M dw/dt + b, then the torques from Q joint by joint,
    from the swing foot and the body inward. The control law's inverse dynamics."""
    M, bias, ground_force, index = _chain_terms(q, v, p, mode)
    dw = ca.vertcat(*_links(uhat, index))
    Q = M @ dw + bias
    t_knee_sw = Q[4]
    t_hip_sw = Q[3] + t_knee_sw
    t_hip_st = -Q[0] - t_hip_sw
    t_knee_st = t_hip_st - Q[1]
    t_ankle = Q[2] - t_knee_st
    k = fb.LEG[mode]
    hips, knees = [None, None], [None, None]
    hips[k], hips[1 - k], knees[k], knees[1 - k] = t_hip_st, t_hip_sw, t_knee_st, t_knee_sw
    return ca.vertcat(hips[0], hips[1], knees[0], knees[1], t_ankle), ground_force(dw)


def F_G(q, v, p, mode, solver="ldl"):
    """F_I (5, 5) and G_I (5,) of dv/dt = F_I u_I + G_I, and lambda = Lu u + l0."""
    vh = v_hat(q, v, p, mode)
    lag = fb.lagrangian(q, vh, p)
    J = fb.full_jacobian(q, p, mode)
    rhs = ca.horzcat(lag.bias, fb.input_map(mode))  # column 0: u = 0; columns 1..5: unit inputs
    drift = -fb.constraint_drift(q, v, p, mode)
    rhs_c = ca.horzcat(drift, ca.SX.zeros(2, 5))
    a, lam = _constrained(lag.M, J, rhs, rhs_c, solver)
    return a[2:, 1:], a[2:, 0], lam[:, 1:], lam[:, 0]


def F_only(q, p, mode, solver="ldl"):
    """F_I(q): the input columns of the stance solve, without the velocity terms."""
    lag = fb.lagrangian(q, ca.SX.zeros(7), p)
    J = fb.full_jacobian(q, p, mode)
    a, _ = _constrained(lag.M, J, fb.input_map(mode), ca.SX.zeros(2, 5), solver)
    return a[2:, :]


def inverse_dynamics(q, v, uhat, p, mode):
    """u_I and lambda with F_I u_I + G_I = uhat; no matrix inverse (docs/method.md, 'Inverse dynamics').

    The stance constraint fixes the hip acceleration, the x/y rows of the Lagrangian give lambda
    (J_hat = [I2, J], N_hat has zero x/y rows), and N_I is unit triangular in the joint rows.
    """
    vh = v_hat(q, v, p, mode)
    lag = fb.lagrangian(q, vh, p)
    J = fb.ankle_jacobian(q, p, mode)
    a_hip = -(J @ uhat + fb.constraint_drift(q, v, p, mode))
    r = lag.M @ ca.vertcat(a_hip, uhat) - lag.bias
    lam = r[:2]
    rq = r[2:] - J.T @ lam  # = N_I u_I, rows [theta_body, hip_l, hip_r, knee_l, knee_r]
    k = fb.LEG[mode]
    ankle = rq[0]
    hips = [rq[1], rq[2]]
    knees = [rq[3], rq[4]]
    hips[k] = hips[k] - ankle
    knees[k] = knees[k] - ankle
    return ca.vertcat(hips[0], hips[1], knees[0], knees[1], ankle), lam


def impact(q, v_minus, p, event, solver="ldl"):
    """Inelastic impact (A.5-A.8): (v_plus, impulse Lambda at the new stance ankle).

    v_hat- has the old stance foot pinned; the impulse makes the new stance ankle's world
    velocity zero. M_hat dv_hat = J_hat_{I+}^T Lambda, J_hat_{I+} v_hat+ = 0.
    """
    old, new = fb.EVENTS[event]
    vh = v_hat(q, v_minus, p, old)
    M = fb.lagrangian(q, ca.SX.zeros(7), p).M
    J = fb.full_jacobian(q, p, new)
    dv, Lam = _constrained(M, J, ca.SX.zeros(7, 1), -J @ vh, solver)
    return (vh + dv)[2:], Lam


def impact_matrix(q, p, event, solver="ldl"):
    """H_{I-I+}(q): v+ = H v- (the map is linear in v-)."""
    vm = ca.SX.sym("vm", 5)
    vp, _ = impact(q, vm, p, event, solver)
    return ca.jacobian(vp, vm)


def energy(q, v, p, mode):
    """(kinetic, potential) with the stance ankle at height 0."""
    vh = v_hat(q, v, p, mode)
    lag = fb.lagrangian(q, vh, p)
    hip_y = -fb.links(q, p).ankles[fb.LEG[mode]][1]
    P = fb.param_dict(p)
    mass = sum(fb.links(q, p).masses)
    return lag.kinetic, lag.potential + mass * P["g"] * hip_y
