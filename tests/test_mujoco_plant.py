"""The MuJoCo plant (runtime/mujoco_plant.py) and the controller's landing rule for impacts that take
time (Controller(landing=...)).

Mapping tests first: any sign or offset error between the model's conventions and MuJoCo's would
show in the kinematics, the pinned-foot dynamics, the ground force or standing still. Then the
closed loop on the plant the controller was not derived from, fed measured states only."""
from __future__ import annotations

import json

import numpy as np
import pytest

import runtime
from contract.layouts import GROUND_FORCE as GF
from contract.layouts import STANCE_MARGINS as SM
from contract.layouts import TORQUES as TQ
from runtime import InputError
from runtime.core.controller import LANDING_TOL, Controller

mujoco = pytest.importorskip("mujoco")
from runtime.sim import mujoco_plant as mp  # noqa: E402

GAIT_SPEEDS = (0.5, 0.8, 0.5)


def _postures(graphs, rng, n=6):
    """Waypoint postures and random ones near them (both modes)."""
    wp = np.asarray(graphs.waypoints)
    idx = rng.choice(len(wp), size=n, replace=False)
    return [(wp[i][:5] + rng.uniform(-0.2, 0.2, 5), wp[i][5:] + rng.uniform(-1, 1, 5), graphs.modes[i])
            for i in idx]


@pytest.mark.parametrize("fields", [{}, {"m_body": 21.0, "l_thigh_l": 0.43, "l_shank_r": 0.37,
                                         "w_heel": 0.12, "w_toe": 0.17, "l_body": 0.55}])
def test_kinematics_match_the_model(model, graphs, make_rng, fields):
    """Ankles relative to the hip as Model.feet, for the parameter vector the MJCF was made from;
    both feet flat; the stance ankle at the origin and still."""
    p = model.make_params(**fields)
    pl = mp.MujocoBiped(p, graphs.param_layout)
    for q, v, mode in _postures(graphs, make_rng(1)):
        pl.set_state(q, v, mode, model.feet(q, p))
        np.testing.assert_allclose(pl.ankles() - pl.hip(), model.feet(q, p), atol=1e-12)
        np.testing.assert_allclose(pl.foot_angles(), 0, atol=1e-12)
        np.testing.assert_allclose(pl.ankles()[mp.Mode(mode).leg], 0, atol=1e-12)
        np.testing.assert_allclose(pl.stance_velocity(mp.Mode(mode).leg), 0, atol=1e-12)
        np.testing.assert_allclose(pl.measure(), np.r_[q, v], atol=0)


def test_mjcf_carries_the_parameter_vector(model, graphs):
    p = model.make_params(m_body=21.5, m_thigh=9.0, m_shank_l=11.0, g=9.7)
    pl = mp.MujocoBiped(p, graphs.param_layout, foot_mass=0.2)
    M = pl.model
    mass = {M.body(i).name: M.body_mass[i] for i in range(M.nbody)}
    assert mass["torso"] == pytest.approx(21.5) and mass["thigh_r"] == pytest.approx(9.0)
    assert mass["shank_l"] == pytest.approx(11.0) and mass["foot_l"] == pytest.approx(0.2)
    assert M.opt.gravity[2] == pytest.approx(-9.7)
    assert M.opt.timestep == pytest.approx(mp.TIMESTEP)
    # the soles meet the ground through contact pairs whose friction has its own time constant, which
    # only the elliptic cone honours (docs/mujoco.md, "Contact settings, and why")
    assert M.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and M.npair == 2
    np.testing.assert_allclose(M.pair_solreffriction, [[mp.FRICTION_TIME, 1.0]] * 2)
    np.testing.assert_allclose(M.pair_solref, [[mp.CONTACT_TIME, 1.0]] * 2)
    np.testing.assert_allclose(M.pair_friction[:, :2], mp.FRICTION)


def _pinned_acceleration(pl, foot):
    """MuJoCo's accelerations with the foot held (x, z, pitch) by an ideal constraint:
    [M J^T; J 0] [a; -f] = [tau - bias; -Jdot v]; returns (a, the foot's constraint force)."""
    M, d = pl.model, pl.data
    mujoco.mj_forward(M, d)
    Mm = np.zeros((M.nv, M.nv))
    try:
        mujoco.mj_fullM(M, d, Mm)        # mujoco >= 4
    except TypeError:
        mujoco.mj_fullM(M, Mm, d.qM)     # mujoco 3

    def jac(qpos):
        d.qpos[:] = qpos
        mujoco.mj_kinematics(M, d)
        mujoco.mj_comPos(M, d)
        jp, jr = np.zeros((3, M.nv)), np.zeros((3, M.nv))
        mujoco.mj_jacBody(M, d, jp, jr, pl.foot_body[foot])
        return np.vstack([jp[[0, 2]], jr[[1]]])

    q0, v = d.qpos.copy(), d.qvel.copy()
    eps = 1e-6
    jdv = (jac(q0 + eps * v) - jac(q0 - eps * v)) / (2 * eps) @ v
    J = jac(q0)
    d.qpos[:] = q0
    mujoco.mj_forward(M, d)
    K = np.block([[Mm, J.T], [J, np.zeros((3, 3))]])
    sol = np.linalg.solve(K, np.r_[d.qfrc_actuator - d.qfrc_bias, -jdv])
    return sol[:M.nv], -sol[M.nv:]


def test_pinned_foot_dynamics_match_F_u_plus_G(model, graphs, make_rng):
    """With the stance foot held and a near-massless swing foot, MuJoCo's joint accelerations are the
    model's F u + G and the foot's constraint force is the model's lambda: the ankle torque's sign
    (on the shank, MuJoCo's on the foot) and every joint's direction are checked here."""
    rng = make_rng(2)
    p = model.params
    pl = mp.MujocoBiped(p, graphs.param_layout, foot_mass=1e-9, armature=0.0)
    for q, v, mode in _postures(graphs, rng):
        u = rng.normal(0, 30, 5)
        pl.set_state(q, v, mode, model.feet(q, p))
        pl.actuate(u, mode)
        pl.model.actuator_gainprm[6:, 0] = 0        # no swing servo: the model's swing ankle is free
        pl.model.actuator_biasprm[6:, :] = 0
        acc, f = _pinned_acceleration(pl, mp.Mode(mode).leg)
        vdot, lam = model.forward(mode, q, v, u)
        np.testing.assert_allclose(acc[mp.Q_IDX], vdot, atol=1e-5 * (1 + np.abs(vdot).max()))
        np.testing.assert_allclose(f[:2], lam, rtol=1e-5, atol=1e-4)
        # the moment the ground puts on the held foot about the ankle: the ankle torque's reaction
        assert f[2] == pytest.approx(-u[TQ.ankle], abs=1e-4)


@pytest.fixture(scope="module")
def standing(model, graphs):
    sc = runtime.Scenario(phases=(runtime.Phase("stand", rest=2.0),), name="stand")
    return mp.simulate_mujoco(sc, model=model, graphs=graphs)


def test_stands_at_a0_and_the_ground_carries_the_weight(standing, model, graphs):
    r = standing
    assert r.success, r.failure
    a0 = graphs.waypoints[graphs.index("a0")]
    assert np.abs(r.x[-1] - a0).max() < 2e-3
    weight = r.params_plant[list(graphs.param_layout).index("g")] * (
        sum(r.params_plant[list(graphs.param_layout).index(n)] for n in
            ("m_body", "m_thigh_l", "m_thigh_r", "m_shank_l", "m_shank_r")) + 2 * mp.FOOT_MASS)
    late = r.t > 1.0
    np.testing.assert_allclose(r.lam[late, GF.y], weight, rtol=2e-3)
    np.testing.assert_allclose(r.lam[late, GF.x], 0, atol=0.5)
    # the measured centre of pressure is where the ankle torque puts it: u_ankle / lambda_y
    np.testing.assert_allclose(r.margins[late, SM.cop], r.u[late, TQ.ankle] / r.lam[late, GF.y], atol=2e-3)
    # and the model's ground force for the measured state and torque agrees
    k = int(np.flatnonzero(late)[-1])
    lam_model = model.ground_force("L", r.x[k, :5], r.x[k, 5:], r.u[k])
    np.testing.assert_allclose(r.lam[k], lam_model, rtol=0.01, atol=1.0)
    assert r.contact["penetration_max"] < 2e-3 and r.events == []


def test_a_push_changes_the_velocity_as_the_models_push_map(standing, model, graphs):
    """A push (runtime.Push) on the MuJoCo plant: an impulse at the body's centre of mass, the loaded
    foot held by the ground; the measured velocity jump is the model's push map's (push_<mode>)."""
    sc = runtime.Scenario(phases=(runtime.Phase("stand", rest=2.0),), name="stand")
    t_push, impulse = 0.5004, np.array([3.0, -1.0])
    r = mp.simulate_mujoco(sc, model=model, graphs=graphs, pushes=[runtime.Push(t_push, *impulse)])
    assert r.success, r.failure
    k0 = int(np.searchsorted(standing.t, 0.5))           # the tick the push lands in
    np.testing.assert_array_equal(r.x[k0], standing.x[k0])
    jump = r.x[k0 + 1, 5:] - standing.x[k0 + 1, 5:]
    v_plus, _ = model.function("push_L")(standing.x[k0, :5], standing.x[k0, 5:], impulse, r.params_plant)
    want = np.asarray(v_plus).ravel() - standing.x[k0, 5:]
    assert np.abs(want).max() > 0.1
    np.testing.assert_allclose(jump, want, atol=0.05 * np.abs(want).max())


def test_result_has_what_the_simulator_records(standing, tmp_path):
    r = standing
    K = len(r.t)
    assert r.x.shape == (K, 10) and r.u.shape == (K, 5) and r.lam.shape == (K, 2)
    assert r.margins.shape == (K, len(SM)) and r.hip.shape == (K, 2) and r.ankles.shape == (K, 2, 2)
    assert r.kinetic.shape == (K,) and set(r.mode) == {"L"} and r.foot_tilt.shape == (K,)
    assert r.segments[0].source == "a0" and r.waypoints[0].name == "a0"
    s = json.loads(json.dumps(r.summary()))
    assert s["settings"]["plant"] == "mujoco" and "contact" in s and s["success"]
    np.testing.assert_allclose(r.hip[:, 1], 0.776, atol=2e-3)


def test_simulate_runs_the_mujoco_plant_by_name(standing, model, graphs):
    """runtime.simulate(plant="mujoco") is the MuJoCo plant with the same settings; a bad plant name or
    a setting that does not apply is refused."""
    sc = runtime.Scenario(phases=(runtime.Phase("stand", rest=2.0),), name="stand")
    r = runtime.simulate(sc, model=model, graphs=graphs, plant="mujoco", plant_options={"foot_mass": mp.FOOT_MASS})
    np.testing.assert_array_equal(r.x, standing.x)
    np.testing.assert_array_equal(r.u, standing.u)
    assert r.settings["plant"] == "mujoco"
    with pytest.raises(InputError, match="plant must be one of 'rigid', 'mujoco'"):
        runtime.simulate(sc, model=model, graphs=graphs, plant="bullet")
    with pytest.raises(InputError, match="friction_limit does not apply"):
        runtime.simulate(sc, model=model, graphs=graphs, plant="mujoco", friction_limit=1.0)
    with pytest.raises(InputError, match="plant_options apply to plant='mujoco' only"):
        runtime.simulate(sc, model=model, graphs=graphs, plant_options={"foot_mass": 0.1})


@pytest.mark.parametrize("kw, match", [
    ({"foot_mass": 0.0}, "foot_mass"), ({"foot_mass": -0.1}, "foot_mass"),
    ({"contact_time": 1e-4}, "two MuJoCo timesteps"), ({"contact_time": float("nan")}, "contact_time"),
    ({"dt": 1.1e-3}, "whole number"), ({"friction": 0}, "friction"), ({"noise": 2.0}, "noise"),
    ({"seed": -1}, "seed"), ({"model_error_legs": "both"}, "model_error_legs"),
    ({"friction_time": 1e-4}, "friction_time .* two MuJoCo timesteps"), ({"friction_time": -1}, "friction_time")])
def test_bad_input_is_refused(model, graphs, kw, match):
    with pytest.raises(InputError, match=match):
        mp.simulate_mujoco(model=model, graphs=graphs, **kw)


# ---- the landing rule, in the controller (no MuJoCo needed) -----------------------------------
def _on_heel_strike_edge(model, graphs):
    """A controller on the low graph's edge into heel strike c1, fed its plan's states at 1 kHz up
    to 3 ms before its end; returns (controller, segment, the last tick's time)."""
    c = Controller(model, graphs, graph="low", hold=1e-3)
    seg = c.start(0.0, graphs.waypoints[graphs.index("b1")], "L", "b1")
    assert seg.impact
    ts = np.arange(0.0, seg.h - 3e-3, 1e-3)
    for t in ts:
        q, v, _ = model.trajectory(seg.xs, seg.xf, seg.h, t)
        c.step(t, np.r_[q, v], "L")
    return c, seg, ts[-1]


def test_a_landing_measured_mid_impact_starts_from_the_impact_maps_prediction(model, graphs):
    c, seg, t_last = _on_heel_strike_edge(model, graphs)
    xc = np.asarray(seg.xf)
    v_plus = model.impact("LR", xc[:5], xc[5:])[0]
    # handed over 1 ms later mid-impact: the velocity 2 rad/s off the rigid post-impact one
    t = t_last + 1e-3
    ringing = np.r_[xc[:5], v_plus + np.array([0.5, -2.0, 1.5, 2.0, -1.0])]
    u = c.step(t, ringing, "R")
    new = c.segment
    assert c.history[-1][2] == "land" and graphs.waypoint_names[new.source] == "d1"
    # the plan starts from [q; H(q) v-], v- the last state before the impact, on with the plan
    _, v_last, acc = model.trajectory(seg.xs, seg.xf, seg.h, t_last)
    H = model.H("LR", ringing[:5])
    np.testing.assert_allclose(new.xs[:5], ringing[:5], atol=0)
    np.testing.assert_allclose(new.xs[5:], H @ (v_last + 1e-3 * acc), atol=1e-9)
    assert np.abs(new.xs[5:] - ringing[5:]).max() > 1.0
    # within the window the law runs on the plan's state: the plan's own torque, not the ringing's
    law = model.function("law_R")
    u_end = c.final_torque(new, "R")
    u_plan = law(new.xs, new.xs, new.xf, new.h, 0.0, 1e-3, c.fb, c.params, u_end)
    np.testing.assert_allclose(u, u_plan, atol=1e-9)
    u_meas = law(ringing, new.xs, new.xf, new.h, 0.0, 1e-3, c.fb, c.params, u_end)
    assert np.abs(u_meas - u_plan).max() > 1.0
    # the edge absorbs the landing: no mid-segment checks on it
    assert c.check_time() is None
    # after the window the measurement is used as it is
    tau = c.landing_settle + 2e-3
    q, v, _ = model.trajectory(new.xs, new.xf, new.h, tau)
    x_off = np.r_[q, v] + 1e-3
    u_after = c.step(t + tau, x_off, "R")
    np.testing.assert_allclose(u_after, law(x_off, new.xs, new.xf, new.h, tau, 1e-3, c.fb, c.params, u_end),
                               atol=1e-9)


def test_a_rigid_landing_is_taken_as_measured(model, graphs):
    """The post-impact state within LANDING_TOL of the prediction: used as it is (the project's
    simulator's impacts), so the rule changes nothing there."""
    c, seg, t_last = _on_heel_strike_edge(model, graphs)
    xc = np.asarray(seg.xf)
    x_plus = np.r_[xc[:5], model.impact("LR", xc[:5], xc[5:])[0] + 0.5 * LANDING_TOL]
    c.step(t_last + 1e-3, x_plus, "R")
    np.testing.assert_array_equal(c.segment.xs, x_plus)
    assert c._settle_from is None and c.check_time() is not None or c.replanner is None


def test_measured_landing_option_keeps_the_old_rule(model, graphs):
    c, seg, t_last = _on_heel_strike_edge(model, graphs)
    c.landing = "measured"
    x = np.r_[np.asarray(seg.xf)[:5], np.full(5, 3.0)]
    c.step(t_last + 1e-3, x, "R")
    np.testing.assert_array_equal(c.segment.xs, x)


def test_pre_impact_skips_the_ticks_where_the_impact_began(model, graphs):
    c, seg, t_last = _on_heel_strike_edge(model, graphs)
    t0, x0, _ = c._recent[-1]
    # two more ticks in mode L, the second already decelerated by the impact (3 rad/s in 1 ms)
    q, v, _ = model.trajectory(seg.xs, seg.xf, seg.h, t0 + 1e-3)
    c.step(t0 + 1e-3, np.r_[q, v], "L")
    q2, v2, _ = model.trajectory(seg.xs, seg.xf, seg.h, t0 + 2e-3)
    bumped = np.r_[q2, v2 - np.array([0, 0, 3.0, 0, 0])]
    c.step(t0 + 2e-3, bumped, "L")
    tp, xp, _ = c.pre_impact(t0 + 3e-3)
    assert tp == pytest.approx(t0 + 1e-3)
    np.testing.assert_array_equal(xp, np.r_[q, v])


@pytest.mark.parametrize("kw, match", [({"landing": "guess"}, "landing rule"),
                                       ({"landing_settle": -0.01}, "landing_settle"),
                                       ({"landing_settle": True}, "landing_settle")])
def test_landing_options_are_checked(model, graphs, kw, match):
    with pytest.raises(InputError, match=match):
        Controller(model, graphs, **kw)


# ---- the closed loop on MuJoCo, measured states only -------------------------------------------
def _speeds(r):
    return [p.steady_speed for p in r.phases[1:4]]


@pytest.mark.slow
@pytest.mark.parametrize("foot_mass, contact_time", [(0.05, 0.01), (0.01, 0.02), (0.5, 0.005)])
def test_paper_scenario_on_mujoco_default_law(model, graphs, foot_mass, contact_time):
    r = mp.simulate_mujoco(model=model, graphs=graphs, foot_mass=foot_mass, contact_time=contact_time)
    assert r.success, r.failure
    assert [p.graph for p in r.phases] == ["stand", "low", "high", "low", "stand"]
    for got, want in zip(_speeds(r), GAIT_SPEEDS):
        assert got == pytest.approx(want, rel=0.05)
    assert len(r.events) == 10 and r.kinetic[-1] < 0.05
    # the controller saw a landing at every touchdown, within a few ms of the foot's first contact
    assert all(0 <= b - a <= 5e-3 for a, b in r.contact["touchdowns"])


@pytest.mark.slow
def test_a_loaded_landing_sole_does_not_creep(model, graphs):
    """The soft contact's friction (docs/mujoco.md, "Contact settings, and why"): with the friction
    dimensions on the normal contact's 20 ms time constant, a landing sole creeps 10-14 mm under a
    load well inside its friction cone and a phase runs 3.9-5 % off its speed; with their own 2 ms it
    stops within a few mm and every phase is on command."""
    kw = dict(model=model, graphs=graphs, foot_mass=0.1, contact_time=0.02)
    r = mp.simulate_mujoco(**kw)
    assert r.on_command, r.command.reason
    assert r.contact["slide_max"] < 4e-3 and len(r.contact["slides"]) == 10
    for got, want in zip(_speeds(r), GAIT_SPEEDS):
        assert got == pytest.approx(want, rel=0.02)
    creep = mp.simulate_mujoco(friction_time=None, **kw)
    assert min(creep.contact["slides"]) > 8e-3
    assert max(abs(s - w) / w for s, w in zip(_speeds(creep), GAIT_SPEEDS)) > 0.03


@pytest.mark.slow
def test_handed_the_state_as_measured_without_the_rule_it_does_not_walk_as_well(model, graphs):
    """landing="measured" (the state handed over as it is at the load switch): the paper's law falls
    within 0.1 s of the first landing (the foot may touch once more on the way down); level 2 walks off
    command (0.5 kg feet, 20 ms contact); with the rule both walk, level 2 on command."""
    r = mp.simulate_mujoco(model=model, graphs=graphs, law="level1", controller_options={"landing": "measured"})
    assert not r.success and r.failure.t < r.events[0][0] + 0.1
    r = mp.simulate_mujoco(model=model, graphs=graphs, law="level1")
    assert r.success, r.failure
    heavy = dict(model=model, graphs=graphs, contact_time=0.02, foot_mass=0.5)
    r = mp.simulate_mujoco(controller_options={"landing": "measured"}, **heavy)
    assert r.success and not r.on_command
    assert mp.simulate_mujoco(**heavy).on_command


@pytest.mark.slow
def test_noise_and_model_error_on_mujoco(model, graphs):
    for kw in ({"noise": 0.01, "seed": 1}, {"model_error": 0.03, "seed": 2}):
        r = mp.simulate_mujoco(model=model, graphs=graphs, **kw)
        assert r.success, (kw, r.failure)
        assert r.settings["noise"] == kw.get("noise", 0.0)


def test_figures_draw_a_mujoco_result(standing, tmp_path):
    from runtime.analysis import figures
    figures.stick_diagram(standing, tmp_path / "stick.png")
    figures.margins(standing, tmp_path / "margins.png")
    assert (tmp_path / "stick.png").stat().st_size > 0


def test_the_runtime_imports_no_mujoco():
    """The runtime proper, the plant module included, does not import mujoco (nor casadi) until a
    MuJoCo plant is made."""
    import subprocess
    import sys
    code = ("import sys, runtime, runtime.sim.mujoco_plant, runtime.core.controller; "
            "bad = [m for m in ('mujoco', 'casadi') if m in sys.modules]; print(bad); sys.exit(bool(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_work_left_to_later_ticks_keeps_a_predicted_landings_edge_absorbing(model, graphs, monkeypatch):
    """search_delay on the soft plant (step's landing rule predicts the post-impact state): when the
    tick after a landing replaces the predicted landing's edge (its target corrected for the
    estimate, or a continuation), the replacement absorbs the landing as the edge did (no re-checks
    during it), and the run walks."""
    from runtime.core import controller as C
    seen = []
    resolve = C.Controller.resolve

    def watched(self, t):
        before, seg = self._absorbing, self.segment
        out = resolve(self, t)
        if before is seg and out is not seg:
            seen.append(self._absorbing is out)
        return out

    monkeypatch.setattr(C.Controller, "resolve", watched)
    r = runtime.simulate(plant="mujoco", model=model, graphs=graphs, model_error=0.03, seed=1,
                         controller_options={"search_delay": 2})
    assert r.success
    assert seen and all(seen)
