"""Stance phase, impact and energy from the floating-base model (paper eqs. 1, 2, A.3-A.8).

Two solvers for the constrained systems: "ldl" (default; LDL^T of the SPD mass matrix, then the
2x2 Schur complement of the contact in closed form) and "qr" (CasADi's default symbolic QR of the
full KKT system). They must agree; the benchmark compares their cost.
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


def forward_reduced(q, v, u, p, mode):
    """The same stance dynamics in the 5 joint coordinates (the simulator's hot loop): with the stance
    ankle fixed, v_hat = Z v, Z = [-J_I; I5], and Z^T J_hat^T = 0 removes lambda:
        Z^T M Z dv/dt = Z^T (bias + N u - M [-dJ_I/dt v; 0]),
    one 5x5 LDL^T solve instead of the 7x7 one and the contact's Schur complement. lambda then comes
    from the x/y rows, M a_hat - bias (N has no x/y rows), as in inverse_dynamics."""
    vh = v_hat(q, v, p, mode)
    lag = fb.lagrangian(q, vh, p)
    J = fb.ankle_jacobian(q, p, mode)
    Z = ca.vertcat(-J, ca.SX.eye(5))
    drift = ca.vertcat(-fb.constraint_drift(q, v, p, mode), ca.SX.zeros(5))
    rhs = Z.T @ (lag.bias + fb.input_map(mode) @ u - lag.M @ drift)
    D, LT, perm = ca.ldl(Z.T @ lag.M @ Z, False)
    acc = ca.ldl_solve(rhs, D, LT, perm)
    lam = (lag.M @ (Z @ acc + drift) - lag.bias)[:2]
    return acc, lam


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
