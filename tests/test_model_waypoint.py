"""Closed-form inter-waypoint control (docs/method.md, 'Inter-waypoint control') against its definition.

q*, v*, u_hat* form a double-integrator trajectory between the boundary states; J* is the integral
of |u_I|_R^2 with the inverse dynamics frozen at the midpoint state (u_I = A u_hat + c, A and c taken
numerically from inverse_dynamics_*), computed here by quadrature; u_hat* minimizes that frozen cost
among all inputs reaching the same end state; control_* and probe_* are the trajectory fed through
inverse dynamics.
"""
from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial import legendre
from scipy.integrate import quad

from model.functions import MIRROR_Q, MIRROR_U
from model.params import Params, mirror_vector
from helpers import assert_rel, ev

MODES = ("L", "R")


def random_edge(rng):
    """A random (xs, xf, h) of walking-like size."""
    def state():
        q = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.7, 0.7), rng.uniform(-0.7, 0.7),
                      rng.uniform(-1.1, -0.05), rng.uniform(-1.1, -0.05)])
        return np.concatenate([q, rng.uniform(-1.5, 1.5, 5)])
    return state(), state(), rng.uniform(0.2, 0.8)


def random_spd(rng, n=5):
    B = rng.normal(size=(n, n))
    return B @ B.T + 0.5 * np.eye(n)


def perturbed_params(rng, rel=0.10):
    p = np.array(Params().vector())
    return p * (1.0 + rng.uniform(-rel, rel, p.size))


def frozen_affine(fns, mode, xs, xf, p):
    """A, c with inverse_dynamics(q_m, v_m, u_hat) = A u_hat + c, taken numerically."""
    qm, vm = (xs[:5] + xf[:5]) / 2, (xs[5:] + xf[5:]) / 2
    ID = fns["inverse_dynamics_" + mode]
    c = ev(ID, qm, vm, np.zeros(5), p)[0]
    A = np.column_stack([ev(ID, qm, vm, e, p)[0] - c for e in np.eye(5)])
    return A, c


def traj(fns, xs, xf, h, t):
    return ev(fns["trajectory"], xs, xf, h, t)


def test_trajectory_meets_boundary_states(fns, make_rng):
    rng = make_rng(1)
    for _ in range(20):
        xs, xf, h = random_edge(rng)
        q0, v0, _ = traj(fns, xs, xf, h, 0.0)
        qh, vh, _ = traj(fns, xs, xf, h, h)
        assert_rel(q0, xs[:5], 1e-13, "q*(0)")
        assert_rel(v0, xs[5:], 1e-13, "v*(0)")
        assert_rel(qh, xf[:5], 1e-12, "q*(h)")
        assert_rel(vh, xf[5:], 1e-12, "v*(h)")


def test_trajectory_is_a_double_integrator_path(fns, make_rng):
    """v* = dq*/dt and u_hat* = dv*/dt (central differences), u_hat* affine in t."""
    rng = make_rng(2)
    d = 1e-5
    for _ in range(10):
        xs, xf, h = random_edge(rng)
        for t in rng.uniform(0.05 * h, 0.95 * h, 4):
            qa, va, ua = traj(fns, xs, xf, h, t - d)
            q, v, u = traj(fns, xs, xf, h, t)
            qb, vb, ub = traj(fns, xs, xf, h, t + d)
            assert_rel((qb - qa) / (2 * d), v, 1e-7, "v* = dq*/dt")
            assert_rel((vb - va) / (2 * d), u, 1e-7, "u_hat* = dv*/dt")
            assert_rel((ua + ub) / 2, u, 1e-12, "u_hat* affine")
        u0, uh = traj(fns, xs, xf, h, 0.0)[2], traj(fns, xs, xf, h, h)[2]
        assert_rel(traj(fns, xs, xf, h, 0.3 * h)[2], 0.7 * u0 + 0.3 * uh, 1e-12, "u_hat* affine")


@pytest.mark.parametrize("mode", MODES)
def test_jstar_equals_quadrature_of_frozen_cost(fns, make_rng, mode):
    rng = make_rng(3 + (mode == "R"))
    for i in range(8):
        xs, xf, h = random_edge(rng)
        p = perturbed_params(rng) if i % 2 else np.array(Params().vector())
        R = np.eye(5) if i == 0 else random_spd(rng)
        A, c = frozen_affine(fns, mode, xs, xf, p)
        # inverse dynamics is affine in u_hat: the numerically taken (A, c) reproduce it
        w = rng.uniform(-20, 20, 5)
        qm, vm = (xs[:5] + xf[:5]) / 2, (xs[5:] + xf[5:]) / 2
        assert_rel(A @ w + c, ev(fns["inverse_dynamics_" + mode], qm, vm, w, p)[0], 1e-10)

        def integrand(t):
            u = A @ traj(fns, xs, xf, h, t)[2] + c
            return u @ R @ u

        J_quad, err = quad(integrand, 0.0, h, epsabs=0.0, epsrel=1e-13, limit=200)
        (J,) = ev(fns["jstar_" + mode], xs, xf, h, R, p)
        assert J_quad > 0
        assert abs(J - J_quad) <= 1e-10 * J_quad, (J, J_quad)


def _gauss(h, n=12):
    x, w = legendre.leggauss(n)
    return h * (x + 1) / 2, w * h / 2


@pytest.mark.parametrize("mode", MODES)
def test_closed_form_input_is_optimal_for_frozen_cost(fns, make_rng, mode):
    """No perturbation delta(t) with int delta = int t delta = 0 (keeps both boundary states of the
    double integrator) lowers the frozen cost; the increase is exactly int |A delta|_R^2."""
    rng = make_rng(5 + (mode == "R"))
    for _ in range(4):
        xs, xf, h = random_edge(rng)
        p = perturbed_params(rng)
        R = random_spd(rng)
        A, c = frozen_affine(fns, mode, xs, xf, p)
        ts, ws = _gauss(h)  # exact for the polynomial integrands below (degree <= 2*5)
        U = np.array([traj(fns, xs, xf, h, t)[2] for t in ts])  # (n, 5)

        def cost(Uh):
            Ui = Uh @ A.T + c
            return float(np.sum(ws * np.einsum("ni,ij,nj->n", Ui, R, Ui)))

        J0 = cost(U)
        assert abs(J0 - ev(fns["jstar_" + mode], xs, xf, h, R, p)[0]) <= 1e-10 * J0
        for _ in range(6):
            # Legendre polynomials of degree 2..5 on [0, h]: orthogonal to 1 and t.
            coef = rng.normal(size=(4, 5)) * rng.uniform(0.5, 30)
            basis = np.array([legendre.legval(2 * ts / h - 1, np.eye(6)[k]) for k in range(2, 6)])  # (4, n)
            delta = basis.T @ coef  # (n, 5)
            # boundary states kept: v(h) = vs + int u_hat, q(h) = qs + h vs + int (h - t) u_hat
            scale = np.abs(delta).max() * h
            assert np.abs(ws @ delta).max() < 1e-12 * scale
            assert np.abs((ws * (h - ts)) @ delta).max() < 1e-12 * scale * h
            for eps in (0.05, 0.5, 2.0):
                J = cost(U + eps * delta)
                gain = eps ** 2 * float(np.sum(ws * np.einsum("ni,ij,nj->n", delta @ A.T, R, delta @ A.T)))
                assert J > J0
                assert abs((J - J0) - gain) <= 1e-9 * (J0 + gain)
        # Contrast: a constant perturbation (which moves the end state) changes the cost to first order,
        # so the stationarity above is a property of u_hat*, not of the test.
        const = np.tile(rng.normal(size=5), (ts.size, 1))
        slope = (cost(U + 1e-6 * const) - cost(U - 1e-6 * const)) / 2e-6
        assert abs(slope) > 1e-6 * J0


@pytest.mark.parametrize("mode", MODES)
def test_control_is_inverse_dynamics_at_measured_state(fns, make_rng, mode):
    rng = make_rng(7 + (mode == "R"))
    for _ in range(15):
        xs, xf, h = random_edge(rng)
        p = perturbed_params(rng)
        t = rng.uniform(0, h)
        x = random_edge(rng)[0]  # a measured state off the planned path
        (u,) = ev(fns["control_" + mode], x, xs, xf, h, t, p)
        uh = traj(fns, xs, xf, h, t)[2]
        assert_rel(u, ev(fns["inverse_dynamics_" + mode], x[:5], x[5:], uh, p)[0], 1e-11, "control")


@pytest.mark.parametrize("mode", MODES)
def test_probe_is_trajectory_through_inverse_dynamics_and_feet(fns, make_rng, mode):
    rng = make_rng(9 + (mode == "R"))
    for _ in range(15):
        xs, xf, h = random_edge(rng)
        p = perturbed_params(rng)
        s = rng.uniform(0, 1)
        u, lam, ft, fv = ev(fns["probe_" + mode], xs, xf, h, s, p)
        q, v, uh = traj(fns, xs, xf, h, s * h)
        u_id, lam_id = ev(fns["inverse_dynamics_" + mode], q, v, uh, p)
        assert_rel(u, u_id, 1e-11, "probe u")
        assert_rel(lam, lam_id, 1e-11, "probe lam")
        assert_rel(ft, ev(fns["feet"], q, p)[0], 1e-12, "probe feet")
        assert_rel(fv, ev(fns["feet_velocity"], q, v, p)[0], 1e-12, "probe feet_velocity")


@pytest.mark.parametrize("mode", MODES)
def test_controlled_robot_follows_the_planned_trajectory(fns, p_default, make_rng, mode):
    """Closing the loop (control_* on the simulated state, forward_* as the plant) reproduces the plan.

    With exact inverse dynamics the closed loop is dv/dt = u_hat*(t) whatever the state, so classical
    RK4 (exact for this cubic solution) must land on the plan to round-off; a fixed step count keeps
    a wrong model from stalling an adaptive integrator.
    """
    rng = make_rng(11 + (mode == "R"))
    xs, xf, h = random_edge(rng)
    control, forward = fns["control_" + mode], fns["forward_" + mode]

    def rhs(t, x):
        u = np.array(control(x, xs, xf, h, t, p_default)).ravel()
        return np.concatenate([x[5:], np.array(forward(x[:5], x[5:], u, p_default)[0]).ravel()])

    n = 30
    dt = h / n
    x, t = xs.copy(), 0.0
    for i in range(n):
        k1 = rhs(t, x)
        k2 = rhs(t + dt / 2, x + dt / 2 * k1)
        k3 = rhs(t + dt / 2, x + dt / 2 * k2)
        k4 = rhs(t + dt, x + dt * k3)
        x, t = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), (i + 1) * dt
        if i + 1 == n // 3:
            q, v, _ = traj(fns, xs, xf, h, t)
            assert_rel(x, np.concatenate([q, v]), 1e-9, "state at h/3")
    assert_rel(x, xf, 1e-9, "state at h")


@pytest.mark.parametrize("symmetric", [True, False])
def test_jstar_mirror_symmetry(fns, make_rng, symmetric):
    """jstar_R(C xs, C xf) = jstar_L(xs, xf) (R mirrored along with u_I; legs swapped in p if asymmetric)."""
    rng = make_rng(13 + symmetric)
    C = np.kron(np.eye(2), MIRROR_Q)
    for _ in range(10):
        xs, xf, h = random_edge(rng)
        p = np.array(Params().vector()) if symmetric else perturbed_params(rng)
        pm = p if symmetric else np.array(mirror_vector(p))
        for R in (np.eye(5), random_spd(rng)):
            J_L = ev(fns["jstar_L"], xs, xf, h, R, pm)[0]
            J_R = ev(fns["jstar_R"], C @ xs, C @ xf, h, MIRROR_U @ R @ MIRROR_U, p)[0]
            assert abs(J_R - J_L) <= 1e-10 * abs(J_L)
