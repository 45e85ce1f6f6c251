"""Impact map, impact margins and the kinematic functions, against independent numpy kinematics.

Every link is a uniform rod (docs/conventions.md). The numpy kinematics here are written from docs/conventions.md alone
(no import of model/ internals): positions, velocities, momenta and kinetic energy of the 5 rods.
The impact checks are impulse-momentum laws, one per degree of freedom of the floating base:
linear momentum changes by the impulse; angular momentum about the new stance ankle is unchanged;
each part of the robot cut off from the new stance ankle by a joint keeps its angular momentum
about that joint; the new stance shank's changes by the impulse's moment about its knee.
"""
from __future__ import annotations

import numpy as np
import pytest

from contract.layouts import IMPACT_MARGINS
from model.functions import MIRROR_Q
from model.params import LAYOUT, Params, mirror_vector
from helpers import ev

EVENTS = {"LR": ("L", "R"), "RL": ("R", "L")}
LEG = {"L": 0, "R": 1}
JOINTS = {"L": (1, 3), "R": (2, 4)}  # (hip, knee) indices in q


def assert_rel(actual, expected, rtol, what="", scale=None):
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    if scale is None:
        scale = max(float(np.max(np.abs(expected))), 1e-12)
    np.testing.assert_allclose(actual, expected, rtol=0, atol=rtol * scale, err_msg=what)


def cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def down(phi):
    return np.array([np.sin(phi), -np.cos(phi)])


def ddown(phi, rate):
    return rate * np.array([np.cos(phi), np.sin(phi)])


def kinematics(q, v, p, hip=(0.0, 0.0), v_hip=(0.0, 0.0)):
    """Rods (name -> mass, inertia about com, com, com velocity, angle rate) and joint points.

    Points are in world axes; with hip = v_hip = 0 the ankle entries are relative to the hip.
    """
    P = dict(zip(LAYOUT, p))
    hip, v_hip = np.asarray(hip, float), np.asarray(v_hip, float)
    th, w = q[0], v[0]
    axis = np.array([-np.sin(th), np.cos(th)])
    daxis = w * np.array([-np.cos(th), -np.sin(th)])
    rods = {"body": (P["m_body"], P["m_body"] * P["l_body"] ** 2 / 12,
                     hip + 0.5 * P["l_body"] * axis, v_hip + 0.5 * P["l_body"] * daxis, w)}
    points = {"hip": (hip, v_hip)}
    for side, leg in (("l", "L"), ("r", "R")):
        ih, ik = JOINTS[leg]
        pt, wt = th + q[ih], w + v[ih]
        ps, ws = pt + q[ik], wt + v[ik]
        lt, ls = P["l_thigh_" + side], P["l_shank_" + side]
        mt, ms = P["m_thigh_" + side], P["m_shank_" + side]
        knee, v_knee = hip + lt * down(pt), v_hip + lt * ddown(pt, wt)
        ankle, v_ankle = knee + ls * down(ps), v_knee + ls * ddown(ps, ws)
        rods["thigh_" + leg] = (mt, mt * lt ** 2 / 12, hip + 0.5 * lt * down(pt),
                                v_hip + 0.5 * lt * ddown(pt, wt), wt)
        rods["shank_" + leg] = (ms, ms * ls ** 2 / 12, knee + 0.5 * ls * down(ps),
                                v_knee + 0.5 * ls * ddown(ps, ws), ws)
        points["knee_" + leg] = (knee, v_knee)
        points["ankle_" + leg] = (ankle, v_ankle)
    return rods, points


def linear_momentum(rods, names=None):
    names = rods if names is None else names
    return sum(rods[n][0] * rods[n][3] for n in names)


def angular_momentum(rods, about, names=None):
    names = rods if names is None else names
    return sum(rods[n][0] * cross(rods[n][2] - about, rods[n][3]) + rods[n][1] * rods[n][4]
               for n in names)


def kinetic_energy(rods):
    return sum(0.5 * m * c_v @ c_v + 0.5 * I * w ** 2 for m, I, _, c_v, w in rods.values())


def world_kinematics(q, v, p, pinned_leg):
    """World kinematics with the ankle of pinned_leg at the origin and at rest."""
    _, rel = kinematics(q, v, p)
    a, va = rel["ankle_" + pinned_leg]
    return kinematics(q, v, p, hip=-a, v_hip=-va)


def random_state(rng):
    q = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.9, 0.9), rng.uniform(-0.9, 0.9),
                  rng.uniform(-1.3, 0.0), rng.uniform(-1.3, 0.0)])
    return q, rng.uniform(-2.0, 2.0, 5)


def perturbed_params(rng, rel=0.10):
    p = np.array(Params().vector())
    return p * (1.0 + rng.uniform(-rel, rel, p.size))


def leg_ik(target, lt, ls):
    """Absolute thigh and shank angles putting the ankle at `target` (relative to the hip), knee bent < 0."""
    D = np.hypot(*target)
    knee = -np.arccos(np.clip((D ** 2 - lt ** 2 - ls ** 2) / (2 * lt * ls), -1, 1))
    alpha = np.arctan2(target[0], -target[1])
    beta = np.arctan2(ls * np.sin(knee), lt + ls * np.cos(knee))
    phi_t = alpha - beta
    return phi_t, phi_t + knee


def heel_strike_state(p, event="LR", stride=0.5, hip_height=0.72, theta_body=0.05,
                      hip_speed=0.8, swing_velocity=(0.1, -0.25)):
    """Both ankles on the ground one stride apart, the new stance foot ahead and moving down.

    The hip sits midway and moves forward-down, perpendicular to the old stance leg's ankle-hip line;
    the body does not rotate. Joint rates solve the two ankle velocity conditions exactly.
    """
    old, new = EVENTS[event]
    P = dict(zip(LAYOUT, p))
    targets = {old: np.array([-stride / 2, -hip_height]), new: np.array([stride / 2, -hip_height])}
    q = np.zeros(5)
    q[0] = theta_body
    for leg, side in (("L", "l"), ("R", "r")):
        pt, ps = leg_ik(targets[leg], P["l_thigh_" + side], P["l_shank_" + side])
        ih, ik = JOINTS[leg]
        q[ih], q[ik] = pt - theta_body, ps - pt
    leg_dir = -targets[old] / np.linalg.norm(targets[old])  # old ankle -> hip
    v_hip = hip_speed * np.array([leg_dir[1], -leg_dir[0]])  # perpendicular, forward-down
    want = {old: -v_hip, new: np.asarray(swing_velocity, float) - v_hip}  # ankle rates rel. to hip
    v = np.zeros(5)
    for leg in ("L", "R"):
        ih, ik = JOINTS[leg]
        cols = []
        for j in (ih, ik):
            e = np.zeros(5)
            e[j] = 1.0
            cols.append(kinematics(q, e, p)[1]["ankle_" + leg][1])
        v[[ih, ik]] = np.linalg.solve(np.column_stack(cols), want[leg])
    return q, v


def test_feet_and_feet_velocity_match_numpy_kinematics(fns, make_rng):
    rng = make_rng(11)
    for _ in range(20):
        p = perturbed_params(rng)
        q, v = random_state(rng)
        _, pts = kinematics(q, v, p)
        (ft,) = ev(fns["feet"], q, p)
        (fv,) = ev(fns["feet_velocity"], q, v, p)
        assert ft.shape == (2, 2) and fv.shape == (2, 2)
        assert_rel(ft, np.vstack([pts["ankle_L"][0], pts["ankle_R"][0]]), 1e-12, "feet")
        assert_rel(fv, np.vstack([pts["ankle_L"][1], pts["ankle_R"][1]]), 1e-12, "feet_velocity")
        # docs/conventions.md: theta = 0 everywhere is the upright robot, ankles straight below the hip.
    (ft0,) = ev(fns["feet"], np.zeros(5), Params().vector())
    assert_rel(ft0, [[0, -0.8], [0, -0.8]], 1e-14)


def test_model_energy_matches_numpy_kinematics(fns, make_rng):
    rng = make_rng(12)
    for _ in range(10):
        p = perturbed_params(rng)
        q, v = random_state(rng)
        P = dict(zip(LAYOUT, p))
        for leg in ("L", "R"):
            rods, _ = world_kinematics(q, v, p, leg)
            T, V = ev(fns["energy_" + leg], q, v, p)
            assert_rel(T, kinetic_energy(rods), 1e-12, "kinetic")
            assert_rel(V, sum(m * P["g"] * c[1] for m, _, c, _, _ in rods.values()), 1e-12, "potential")


@pytest.mark.parametrize("event", list(EVENTS))
def test_impact_obeys_impulse_momentum_laws(fns, make_rng, event):
    old, new = EVENTS[event]
    rng = make_rng(21 + (event == "RL"))
    for _ in range(25):
        p = perturbed_params(rng)
        q, vm = random_state(rng)
        vp, Lam = ev(fns["impact_" + event], q, vm, p)
        before, pts_b = world_kinematics(q, vm, p, old)  # old stance ankle pinned at the origin
        a = pts_b["ankle_" + new][0]                     # the impact point
        mass = sum(r[0] for r in before.values())
        # After: the hip velocity follows from the linear momentum balance m dv_com = Lambda ...
        _, rel_b = kinematics(q, vm, p)
        rods_rel_b, _ = kinematics(q, vm, p)
        rods_rel_a, rel_a = kinematics(q, vp, p)
        v_hip_b = -rel_b["ankle_" + old][1]
        v_hip_a = v_hip_b + (Lam - (linear_momentum(rods_rel_a) - linear_momentum(rods_rel_b))) / mass
        # ... and then the new stance ankle must be at rest (the foot is pinned after the impact),
        scale_v = np.abs(vm).sum() + 1.0
        assert_rel(v_hip_a + rel_a["ankle_" + new][1], np.zeros(2), 1e-10, "new ankle velocity", scale_v)
        after, pts_a = kinematics(q, vp, p, hip=pts_b["hip"][0], v_hip=v_hip_a)
        assert_rel(pts_a["ankle_" + new][1], np.zeros(2), 1e-10, "new ankle velocity", scale_v)
        # Angular momentum about the impact point is unchanged (the impulse acts there).
        Lb, La = angular_momentum(before, a), angular_momentum(after, a)
        sc = np.sum([r[0] * np.abs(r[3]).sum() for r in before.values()]) + 1.0
        assert abs(La - Lb) < 1e-10 * sc, (La, Lb)
        # Parts cut off from the impact point by one joint keep their angular momentum about it.
        hip = pts_b["hip"][0]
        knee_old, knee_new = pts_b["knee_" + old][0], pts_b["knee_" + new][0]
        for names, about in ((["body"], hip), (["thigh_" + old, "shank_" + old], hip),
                             (["shank_" + old], knee_old)):
            assert abs(angular_momentum(after, about, names) - angular_momentum(before, about, names)) \
                < 1e-10 * sc, names
        # The new stance shank's changes by the moment of the impulse about its knee.
        dL = angular_momentum(after, knee_new, ["shank_" + new]) - angular_momentum(before, knee_new, ["shank_" + new])
        assert abs(dL - cross(a - knee_new, Lam)) < 1e-10 * sc
        # Linear momentum change equals the impulse (world velocities, both computed independently).
        assert_rel(linear_momentum(after) - linear_momentum(before), Lam, 1e-10, "impulse",
                   np.abs(Lam).max() + sc)
        # Kinetic energy does not increase (inelastic), and the model's energies agree.
        Tb, Ta = kinetic_energy(before), kinetic_energy(after)
        assert Ta <= Tb * (1 + 1e-12)
        assert_rel(ev(fns["energy_" + old], q, vm, p)[0], Tb, 1e-12)
        assert_rel(ev(fns["energy_" + new], q, vp, p)[0], Ta, 1e-12)


@pytest.mark.parametrize("event", list(EVENTS))
def test_impact_matrix_is_the_linear_impact_map(fns, make_rng, event):
    rng = make_rng(31 + (event == "RL"))
    for _ in range(20):
        p = perturbed_params(rng)
        q, vm = random_state(rng)
        (H,) = ev(fns["H_" + event], q, p)
        vp, _ = ev(fns["impact_" + event], q, vm, p)
        assert H.shape == (5, 5)
        assert_rel(H @ vm, vp, 1e-10, "H v- vs impact v+")
        # H depends on q only: the impact is linear in v-.
        vm2 = rng.uniform(-2, 2, 5)
        vp2, L2 = ev(fns["impact_" + event], q, vm2, p)
        vp3, L3 = ev(fns["impact_" + event], q, 2.0 * vm - 3.0 * vm2, p)
        _, L1 = ev(fns["impact_" + event], q, vm, p)
        assert_rel(vp3, 2.0 * vp - 3.0 * vp2, 1e-10)
        assert_rel(L3, 2.0 * L1 - 3.0 * L2, 1e-10)


@pytest.mark.parametrize("event", list(EVENTS))
def test_heel_strike_has_positive_impact_margins(fns, p_default, event):
    old, new = EVENTS[event]
    q, vm = heel_strike_state(p_default, event)
    # The constructed state is what it claims to be (checked with the independent kinematics).
    world, pts = world_kinematics(q, vm, p_default, old)
    assert_rel(pts["ankle_" + new][0], [0.5, 0.0], 1e-12, "one stride ahead, on the ground")
    assert pts["ankle_" + new][1][1] < 0 and pts["hip"][1][0] > 0
    (m,) = ev(fns["impact_margins_" + event], q, vm, p_default)
    vp, Lam = ev(fns["impact_" + event], q, vm, p_default)
    assert m.shape == (4,)
    I = IMPACT_MARGINS
    assert abs(m[I.height]) < 1e-12                 # both feet on the ground
    assert m[I.approach_speed] > 0                  # the new foot approaches
    assert m[I.impulse_y] > 0 and Lam[1] > 0        # the ground pushes up
    assert m[I.lift_off_speed] > 0                  # the old foot lifts off
    # Lift-off, from the independent kinematics: the old ankle's world velocity after the impact.
    after, pts_a = world_kinematics(q, vp, p_default, new)
    assert pts_a["ankle_" + old][1][1] > 0
    assert_rel(m[I.lift_off_speed], pts_a["ankle_" + old][1][1], 1e-10)


@pytest.mark.parametrize("event", list(EVENTS))
def test_impact_margins_consistent_with_feet_and_impact(fns, make_rng, event):
    old, new = EVENTS[event]
    ko, kn = LEG[old], LEG[new]
    rng = make_rng(41 + (event == "RL"))
    for _ in range(20):
        p = perturbed_params(rng)
        q, vm = random_state(rng)
        (m,) = ev(fns["impact_margins_" + event], q, vm, p)
        (ft,) = ev(fns["feet"], q, p)
        (fvm,) = ev(fns["feet_velocity"], q, vm, p)
        vp, Lam = ev(fns["impact_" + event], q, vm, p)
        (fvp,) = ev(fns["feet_velocity"], q, vp, p)
        # World velocities: before, the old ankle is at rest; after, the new one.
        new_world_before = fvm[kn] - fvm[ko]
        old_world_after = fvp[ko] - fvp[kn]
        by_name = dict(height=ft[kn, 1] - ft[ko, 1], approach_speed=-new_world_before[1], impulse_y=Lam[1],
                       lift_off_speed=old_world_after[1])
        expected = [by_name[n] for n in IMPACT_MARGINS]   # the layout's order, written by name
        assert_rel(m, expected, 1e-10, "impact margins")


@pytest.mark.parametrize("symmetric", [True, False])
def test_impact_mirror_symmetry(fns, make_rng, symmetric):
    rng = make_rng(51 + symmetric)
    C = MIRROR_Q
    for _ in range(15):
        p = np.array(Params().vector()) if symmetric else perturbed_params(rng)
        pm = p if symmetric else np.array(mirror_vector(p))
        q, vm = random_state(rng)
        (H_LR,) = ev(fns["H_LR"], q, pm)
        (H_RL,) = ev(fns["H_RL"], C @ q, p)
        assert_rel(H_RL, C @ H_LR @ C, 1e-10, "H_RL(Cq) = C H_LR(q) C")
        vp_L, Lam_L = ev(fns["impact_LR"], q, vm, pm)
        vp_R, Lam_R = ev(fns["impact_RL"], C @ q, C @ vm, p)
        assert_rel(vp_R, C @ vp_L, 1e-10)
        assert_rel(Lam_R, Lam_L, 1e-10)
        assert_rel(ev(fns["impact_margins_RL"], C @ q, C @ vm, p)[0],
                   ev(fns["impact_margins_LR"], q, vm, pm)[0], 1e-10)
