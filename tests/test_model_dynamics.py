"""Stance dynamics of the floating-base model against physics and against the pinned derivation.

- the floating-base and pinned-chain derivations agree (vdot, lambda, kinetic and potential energy);
- with zero torques T + V is conserved along an integrated fall; with torques d(T+V)/dt is the
  power of the torques (pointwise, and integrated along a flow as work);
- F u + G is the forward dynamics; inverse dynamics inverts it both ways with the same lambda;
- the two constrained solvers ('ldl', 'qr') agree;
- the closed forms of the hot loops (the plant's forward dynamics, the law's inverse dynamics) agree
  with the floating-base model and with each other.
"""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from contract.layouts import STANCE_MARGINS
from model import functions as model_functions
from model import stance
from model.params import LAYOUT, Params, mirror_vector
from helpers import assert_rel, ev

MODES = ("L", "R")
STANCE_JOINTS = {"L": (1, 3), "R": (2, 4)}  # (hip, knee) indices in q of the stance leg


def random_state(rng):
    """A random posture in a walking-like range (bent knees negative) and a random velocity."""
    q = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.9, 0.9), rng.uniform(-0.9, 0.9),
                  rng.uniform(-1.3, 0.0), rng.uniform(-1.3, 0.0)])
    v = rng.uniform(-2.0, 2.0, 5)
    return q, v


def perturbed_params(rng, rel=0.10):
    """Each parameter off by up to rel, independently (so left and right legs differ)."""
    p = np.array(Params().vector())
    p = p * (1.0 + rng.uniform(-rel, rel, p.size))
    Params.from_vector(p)  # still physical
    return p


def bounded(rhs, limit=100_000):
    """rhs that fails the test (instead of stalling it) after `limit` evaluations."""
    count = [0]

    def wrapped(t, x):
        count[0] += 1
        if count[0] > limit:
            raise AssertionError(f"integration needed more than {limit} right-hand-side evaluations")
        return rhs(t, x)
    return wrapped


def torque_power(v, u, mode):
    """Power of u_I: each joint torque times its relative rate; the stance ankle on the stance
    shank's absolute rate (docs/conventions.md, 'Inputs')."""
    ih, ik = STANCE_JOINTS[mode]
    return (u[0] * v[1] + u[1] * v[2] + u[2] * v[3] + u[3] * v[4]
            + u[4] * (v[0] + v[ih] + v[ik]))


@pytest.fixture(scope="module")
def fns_qr():
    return model_functions.by_name("qr")


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("which", ["nominal", "perturbed"])
def test_floating_base_agrees_with_pinned_chain(fns, pinned, p_default, make_rng, mode, which):
    rng = make_rng(101 + (mode == "R") + 10 * (which == "perturbed"))
    for _ in range(25):
        p = p_default if which == "nominal" else perturbed_params(rng)
        if which == "perturbed":
            P = dict(zip(LAYOUT, p))
            assert P["m_thigh_l"] != P["m_thigh_r"] and P["l_shank_l"] != P["l_shank_r"]
        q, v = random_state(rng)
        u = rng.uniform(-80, 80, 5)
        vdot, lam = ev(fns["forward_" + mode], q, v, u, p)
        kin, pot = ev(fns["energy_" + mode], q, v, p)
        vdot_p, lam_p, kin_p, pot_p = ev(pinned["forward_" + mode], q, v, u, p)
        assert_rel(vdot, vdot_p, 1e-9, "vdot")
        assert_rel(lam, lam_p, 1e-9, "lambda")
        assert_rel(kin, kin_p, 1e-9, "kinetic energy")
        assert_rel(pot, pot_p, 1e-9, "potential energy")


def assert_inverts(forward, inverse, q, v, p, rng, rtol, what):
    """inverse(q, v, acceleration) -> (u, lambda) undoes forward(q, v, u) -> (acceleration, lambda)
    both ways, u -> vdot -> u and u_hat -> u -> vdot = u_hat, with the same ground force. Returns
    (u_hat, the inverse's u and lambda there)."""
    u = rng.uniform(-80, 80, 5)
    vdot, lam = ev(forward, q, v, u, p)
    u_back, lam_id = ev(inverse, q, v, vdot, p)
    assert_rel(u_back, u, rtol, f"{what}: u -> vdot -> u")
    assert_rel(lam_id, lam, rtol, f"{what}: the inverse's lambda vs the forward's")
    u_hat = rng.uniform(-20, 20, 5)
    u_id, lam_id = ev(inverse, q, v, u_hat, p)
    vdot2, lam2 = ev(forward, q, v, u_id, p)
    assert_rel(vdot2, u_hat, rtol, f"{what}: u_hat -> u -> vdot")
    assert_rel(lam_id, lam2, rtol, f"{what}: lambda of u_hat")
    return u_hat, u_id, lam_id


@pytest.fixture(scope="module")
def closed_forms():
    """stance.forward_chain and stance.inverse_chain (the tick's plant and the law's inverse
    dynamics, model/closed_loop.py) as Functions per mode."""
    q, v, u, p = ca.SX.sym("q", 5), ca.SX.sym("v", 5), ca.SX.sym("u", 5), ca.SX.sym("p", len(LAYOUT))
    out = {}
    for mode in MODES:
        out["forward_" + mode] = ca.Function("fc", [q, v, u, p], list(stance.forward_chain(q, v, u, p, mode)))
        out["inverse_" + mode] = ca.Function("ic", [q, v, u, p], list(stance.inverse_chain(q, v, u, p, mode)))
    return out


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("which", ["nominal", "perturbed"])
def test_closed_forms_agree_with_floating_base(fns, pinned, closed_forms, p_default, make_rng, mode, which):
    rng = make_rng(131 + (mode == "R") + 10 * (which == "perturbed"))
    for _ in range(25):
        p = p_default if which == "nominal" else perturbed_params(rng)
        q, v = random_state(rng)
        u = rng.uniform(-80, 80, 5)
        vdot, lam = ev(closed_forms["forward_" + mode], q, v, u, p)
        vdot_f, lam_f = ev(fns["forward_" + mode], q, v, u, p)
        assert_rel(vdot, vdot_f, 1e-11, "closed-form vdot vs floating base")
        assert_rel(lam, lam_f, 1e-11, "closed-form lambda vs floating base")
        vdot_p, lam_p, _, _ = ev(pinned["forward_" + mode], q, v, u, p)
        assert_rel(vdot, vdot_p, 1e-9, "closed-form vdot vs pinned chain")
        assert_rel(lam, lam_p, 1e-9, "closed-form lambda vs pinned chain")
        # the inverse: the closed-form forward's, and the floating base's
        w, u_c, lam_c = assert_inverts(closed_forms["forward_" + mode], closed_forms["inverse_" + mode], q, v, p,
                                       rng, 1e-10, "closed forms")
        u_f, lam_f = ev(fns["inverse_dynamics_" + mode], q, v, w, p)
        assert_rel(u_c, u_f, 1e-11, "closed-form inverse dynamics u vs floating base")
        assert_rel(lam_c, lam_f, 1e-11, "closed-form inverse dynamics lambda vs floating base")


@pytest.mark.parametrize("mode", MODES)
def test_zero_torque_fall_conserves_energy(fns, p_default, mode):
    """u = 0 (stance ankle included): the robot falls; T + V must stay constant for 1 s."""
    q0 = np.array([0.15, 0.35, -0.25, -0.3, -0.6])
    if mode == "R":
        q0 = model_functions.MIRROR_Q @ q0
    v0 = np.array([0.2, -0.3, 0.4, 0.1, -0.2])
    forward, energy = fns["forward_" + mode], fns["energy_" + mode]
    u0 = np.zeros(5)

    def rhs(t, x):
        vdot = np.array(forward(x[:5], x[5:], u0, p_default)[0]).ravel()
        return np.concatenate([x[5:], vdot])

    sol = solve_ivp(bounded(rhs), (0.0, 1.0), np.concatenate([q0, v0]), method="DOP853",
                    rtol=1e-10, atol=1e-12, dense_output=False, t_eval=np.linspace(0, 1, 101))
    assert sol.success, sol.message
    T = np.empty(sol.t.size)
    V = np.empty(sol.t.size)
    for i, x in enumerate(sol.y.T):
        T[i], V[i] = (float(e) for e in energy(x[:5], x[5:], p_default))
    E = T + V
    # The motion must be substantial (the check is not vacuous): energy flows between T and V.
    assert np.ptp(V) > 50.0 and np.max(T) > 50.0
    scale = np.max(np.abs(T)) + np.max(np.abs(V))
    assert np.max(np.abs(E - E[0])) < 1e-9 * scale, np.max(np.abs(E - E[0])) / scale


@pytest.fixture(scope="module")
def energy_rate_functions(fns):
    """(q, v, vdot, p) -> d(T+V)/dt, by AD of the model's energy Function (a black box here)."""
    q, v, vd = ca.SX.sym("q", 5), ca.SX.sym("v", 5), ca.SX.sym("vd", 5)
    p = ca.SX.sym("p", len(LAYOUT))
    out = {}
    for mode in MODES:
        T, V = fns["energy_" + mode](q, v, p)
        E = T + V
        rate = ca.jacobian(E, q) @ v + ca.jacobian(E, v) @ vd
        out[mode] = ca.Function("Edot_" + mode, [q, v, vd, p], [rate])
    return out


@pytest.mark.parametrize("mode", MODES)
def test_energy_rate_equals_torque_power(fns, energy_rate_functions, make_rng, mode):
    rng = make_rng(202 + (mode == "R"))
    for _ in range(30):
        p = perturbed_params(rng)
        q, v = random_state(rng)
        u = rng.uniform(-80, 80, 5)
        vdot, _ = ev(fns["forward_" + mode], q, v, u, p)
        (dE,) = ev(energy_rate_functions[mode], q, v, vdot, p)
        power = torque_power(v, u, mode)
        scale = np.sum(np.abs(u) * (np.abs(v[1:]).sum() + np.abs(v).sum())) + 1.0
        assert abs(dE - power) < 1e-9 * scale, (dE, power)
        # Each torque alone, too: a torque on the wrong joint would cancel in a sum only by luck.
        for k in range(5):
            uk = np.zeros(5)
            uk[k] = u[k]
            vdot_k, _ = ev(fns["forward_" + mode], q, v, uk, p)
            (dE_k,) = ev(energy_rate_functions[mode], q, v, vdot_k, p)
            (dE_0,) = ev(energy_rate_functions[mode], q, v, ev(fns["forward_" + mode], q, v, 0 * u, p)[0], p)
            assert abs((dE_k - dE_0) - torque_power(v, uk, mode)) < 1e-9 * scale
        assert abs(dE_0) < 1e-9 * scale  # no torque, no power


@pytest.mark.parametrize("mode", MODES)
def test_work_of_smooth_torques_equals_energy_change(fns, p_default, make_rng, mode):
    """Along an integrated flow with smooth random torques, E(t) - E(0) = integral of the power."""
    rng = make_rng(303 + (mode == "R"))
    amp = rng.uniform(-40, 40, 5)
    omega = rng.uniform(2, 12, 5)
    phase = rng.uniform(0, 2 * np.pi, 5)
    torques = lambda t: amp * np.sin(omega * t + phase)
    q0 = np.array([0.05, 0.3, -0.3, -0.2, -0.5])
    if mode == "R":
        q0 = model_functions.MIRROR_Q @ q0
    v0 = rng.uniform(-0.5, 0.5, 5)
    forward, energy = fns["forward_" + mode], fns["energy_" + mode]

    def rhs(t, x):
        u = torques(t)
        vdot = np.array(forward(x[:5], x[5:10], u, p_default)[0]).ravel()
        return np.concatenate([x[5:10], vdot, [torque_power(x[5:10], u, mode)]])

    sol = solve_ivp(bounded(rhs), (0.0, 0.5), np.concatenate([q0, v0, [0.0]]), method="DOP853",
                    rtol=1e-10, atol=1e-12, t_eval=np.linspace(0, 0.5, 26))
    assert sol.success, sol.message
    E = np.array([sum(float(e) for e in energy(x[:5], x[5:10], p_default)) for x in sol.y.T])
    W = sol.y[10]
    assert np.max(np.abs(W)) > 1.0  # the torques do real work
    scale = np.max(np.abs(E)) + np.max(np.abs(W))
    np.testing.assert_allclose(E - E[0], W, rtol=0, atol=1e-8 * scale)


@pytest.mark.parametrize("mode", MODES)
def test_F_u_plus_G_is_forward_dynamics(fns, make_rng, mode):
    rng = make_rng(404 + (mode == "R"))
    for _ in range(20):
        p = perturbed_params(rng)
        q, v = random_state(rng)
        u = rng.uniform(-80, 80, 5)
        vdot, lam = ev(fns["forward_" + mode], q, v, u, p)
        (F,) = ev(fns["F_" + mode], q, p)
        (G,) = ev(fns["G_" + mode], q, v, p)
        F2, G2 = ev(fns["FG_" + mode], q, v, p)
        (lam_gf,) = ev(fns["ground_force_" + mode], q, v, u, p)
        assert F.shape == (5, 5) and G.shape == (5,)
        assert_rel(F @ u + G, vdot, 1e-10, "F u + G vs forward")
        assert_rel(F2, F, 1e-10, "FG.F vs F")
        assert_rel(G2, G, 1e-10, "FG.G vs G")
        assert_rel(lam_gf, lam, 1e-12, "ground_force vs forward lam")
        # G is the zero-torque acceleration; F does not depend on v.
        assert_rel(ev(fns["forward_" + mode], q, v, np.zeros(5), p)[0], G, 1e-10)
        assert np.linalg.cond(F) < 1e6  # fully actuated in stance


@pytest.mark.parametrize("mode", MODES)
def test_inverse_dynamics_inverts_forward(fns, make_rng, mode):
    rng = make_rng(505 + (mode == "R"))
    for _ in range(20):
        p = perturbed_params(rng)
        q, v = random_state(rng)
        assert_inverts(fns["forward_" + mode], fns["inverse_dynamics_" + mode], q, v, p, rng, 1e-9, "floating base")


@pytest.mark.parametrize("mode", MODES)
def test_ldl_and_qr_solvers_agree(fns, fns_qr, make_rng, mode):
    rng = make_rng(606 + (mode == "R"))
    event = "LR" if mode == "L" else "RL"
    for _ in range(10):
        p = perturbed_params(rng)
        q, v = random_state(rng)
        u = rng.uniform(-80, 80, 5)
        for name, args in (("forward_" + mode, (q, v, u, p)), ("F_" + mode, (q, p)),
                           ("FG_" + mode, (q, v, p)), ("impact_" + event, (q, v, p)),
                           ("H_" + event, (q, p)), ("stance_margins_" + mode, (q, v, u, p))):
            for a, b in zip(ev(fns[name], *args), ev(fns_qr[name], *args)):
                assert_rel(a, b, 1e-9, name)


@pytest.mark.parametrize("symmetric", [True, False])
def test_mirror_symmetry_of_stance(fns, make_rng, symmetric):
    """Mode R at (C q, C v, C_u u) is mode L at (q, v, u) mirrored: for symmetric parameters with the
    same p, otherwise with mode L evaluated on mirror_vector(p) (legs swapped)."""
    C, Cu = model_functions.MIRROR_Q, model_functions.MIRROR_U
    rng = make_rng(707 + symmetric)
    for _ in range(15):
        p = np.array(Params().vector()) if symmetric else perturbed_params(rng)
        pm = p if symmetric else np.array(mirror_vector(p))
        q, v = random_state(rng)
        u = rng.uniform(-80, 80, 5)
        vdot_L, lam_L = ev(fns["forward_L"], q, v, u, pm)
        vdot_R, lam_R = ev(fns["forward_R"], C @ q, C @ v, Cu @ u, p)
        assert_rel(vdot_R, C @ vdot_L, 1e-10, "forward")
        assert_rel(lam_R, lam_L, 1e-10, "lambda (x and y)")
        assert_rel(ev(fns["energy_R"], C @ q, C @ v, p), ev(fns["energy_L"], q, v, pm), 1e-10, "energy")
        (F_L,) = ev(fns["F_L"], q, pm)
        (F_R,) = ev(fns["F_R"], C @ q, p)
        assert_rel(F_R, C @ F_L @ Cu, 1e-10, "F_R(Cq) = C F_L(q) C_u")
        assert_rel(ev(fns["G_R"], C @ q, C @ v, p)[0], C @ ev(fns["G_L"], q, v, pm)[0], 1e-10, "G")
        uh = rng.uniform(-20, 20, 5)
        u_L, l_L = ev(fns["inverse_dynamics_L"], q, v, uh, pm)
        u_R, l_R = ev(fns["inverse_dynamics_R"], C @ q, C @ v, C @ uh, p)
        assert_rel(u_R, Cu @ u_L, 1e-10, "inverse dynamics")
        assert_rel(l_R, l_L, 1e-10)
        assert_rel(ev(fns["stance_margins_R"], C @ q, C @ v, Cu @ u, p)[0],
                   ev(fns["stance_margins_L"], q, v, u, pm)[0], 1e-10, "stance margins")
        assert_rel(ev(fns["feet"], C @ q, p)[0], ev(fns["feet"], q, pm)[0][::-1], 1e-12, "feet rows swap")
    if not symmetric:  # the asymmetric case is not trivially symmetric: p itself would not do
        assert not np.allclose(ev(fns["forward_R"], C @ q, C @ v, Cu @ u, p)[0],
                               C @ ev(fns["forward_L"], q, v, u, p)[0], rtol=1e-6)


@pytest.mark.parametrize("mode", MODES)
def test_stance_margins_match_forward_and_feet(fns, make_rng, mode):
    rng = make_rng(808 + (mode == "R"))
    k = 0 if mode == "L" else 1
    for _ in range(20):
        p = perturbed_params(rng)
        P = dict(zip(LAYOUT, p))
        q, v = random_state(rng)
        u = rng.uniform(-80, 80, 5)
        _, lam = ev(fns["forward_" + mode], q, v, u, p)
        (ft,) = ev(fns["feet"], q, p)
        (m,) = ev(fns["stance_margins_" + mode], q, v, u, p)
        cop = u[4] / lam[1]
        by_name = dict(lambda_y=lam[1], cop=cop, toe_margin=P["w_toe"] - cop, heel_margin=cop + P["w_heel"],
                       clearance=ft[1 - k, 1] - ft[k, 1], friction_ratio=abs(lam[0]) / lam[1])
        expected = [by_name[n] for n in STANCE_MARGINS]   # the layout's order, written by name
        assert m.shape == (len(STANCE_MARGINS),)
        np.testing.assert_allclose(m, expected, rtol=1e-10, atol=1e-10)

