"""The hybrid simulator and the controller in closed loop: it integrates what it claims, impacts come
when the swing foot reaches the ground, waypoints are passed, the paper's scenario walks, falls are
reported."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from contract.layouts import STANCE_MARGINS
import runtime
from runtime import FailureKind, InputError, Push
from runtime.sim.scenario import PAPER, Phase, Scenario
from runtime.sim.simulator import perturbed_params

OTHER = {"L": "R", "R": "L"}
LEG = {"L": 0, "R": 1}


@pytest.fixture(scope="module")
def nominal(model, graphs):
    return runtime.simulate(model=model, graphs=graphs)


def clearance(fns, x, mode, p):
    ft = np.array(fns["feet"](x[:5], p))
    k = LEG[mode]
    return ft[1 - k, 1] - ft[k, 1]


def test_paper_scenario_walks_at_the_gait_speeds(nominal):
    r = nominal
    assert r.success and r.failure is None
    assert [p.graph for p in r.phases] == ["stand", "low", "high", "low", "stand"]
    assert [p.strides for p in r.phases[1:4]] == [3, 3, 3]
    # steady speed over each walking phase's last step: stride / period of its gait
    for p, want in zip(r.phases[1:4], (0.2 / 0.4, 0.4 / 0.5, 0.2 / 0.4)):
        assert p.steady_speed == pytest.approx(want, rel=0.02), p
        assert p.steady_stride == pytest.approx(want * (0.4 if want < 0.6 else 0.5), rel=0.02)
    # at rest at the end: standing on the stand waypoint with (almost) no kinetic energy
    assert r.kinetic[-1] < 1e-6
    assert r.waypoints[-1][1] == "a0"
    assert r.t[-1] - r.phases[-1].start > 0.54


def test_log_contract(nominal):
    r = nominal
    K = len(r.t)
    assert r.x.shape == (K, 10) and r.u.shape == (K, 5) and r.mode.shape == (K,)
    assert r.hip.shape == (K, 2) and r.ankles.shape == (K, 2, 2) and r.lam.shape == (K, 2)
    for a in (r.t, r.x, r.u, r.hip, r.ankles, r.lam, r.margins, r.kinetic):
        assert np.isfinite(a).all()
    assert set(np.unique(r.mode)) == {"L", "R"}
    assert np.all(np.diff(r.t) >= 0)
    # every impact logs the state just before and just after at the same time
    for te, ev in r.events:
        rows = np.flatnonzero(r.t == te)
        assert len(rows) == 2, (te, rows)
        assert [r.mode[i] for i in rows] == [ev[0], ev[1]]
    # the stance ankle is on the ground and does not move
    st = np.where(r.mode == "L", 0, 1)
    stance = r.ankles[np.arange(K), st]
    assert np.abs(stance[:, 1]).max() < 1e-9
    s = r.summary()
    assert s["success"] and s["impacts"] == len(r.events) == 10
    assert len(s["phases"]) == 5


def test_phase_energy_per_metre_is_the_joint_work_over_the_travel(nominal):
    """Each walking phase's energy_per_m against its definition, recomputed from the logged rows:
    sum of |u_j omega_j| dt over the phase's rows over the hip's travel, with the joint rates in the
    torque order and the stance ankle's the rate of the stance shank's absolute angle."""
    r = nominal
    K = len(r.t)
    stance = (r.mode == "R").astype(int)
    rates = np.empty((K, 5))
    rates[:, :4] = r.x[:, 6:10]
    rates[:, 4] = r.x[:, 5] + r.x[np.arange(K), 6 + stance] + r.x[np.arange(K), 8 + stance]
    dt = np.append(r.t[1:] - r.t[:-1], 0.0)
    walking = [p for p in r.phases if p.energy_per_m is not None]
    assert len(walking) == 3
    for p in walking:
        rows = (r.t >= p.start) & (r.t <= p.end)
        work = float(np.sum(np.abs(r.u[rows] * rates[rows]).sum(axis=1) * dt[rows]))
        travel = float(np.diff(np.interp([p.start, p.end], r.t, r.hip[:, 0]))[0])
        assert work > 0 and travel > 0
        assert p.energy_per_m == pytest.approx(work / travel, rel=1e-12), p


def test_positions_and_energy_are_those_of_the_logged_states(model, graphs, fns):
    """The ankles come from the compiled tick's feet (computed there for the clearance) and from the
    impact rows' own call; the kinetic energy is computed when first read. Both are the symbolic
    model's for the logged states, in the plant's parameters."""
    r = runtime.simulate(model=model, graphs=graphs, law="level1", model_error=0.03, seed=2)
    assert callable(r.__dict__["_lazy_kinetic"])   # nothing computed before it is read
    p = r.params_plant
    rows = sorted(set(np.linspace(0, len(r.t) - 1, 40).astype(int))
                  | {int(i) for te, _ in r.events for i in np.flatnonzero(r.t == te)})
    kinetic = r.kinetic
    assert not callable(r.__dict__["_lazy_kinetic"]) and r.kinetic is kinetic   # kept once computed
    for i in rows:
        feet = np.array(fns["feet"](r.x[i, :5], p))
        np.testing.assert_allclose(r.ankles[i] - r.hip[i], feet, rtol=0, atol=1e-12)
        kin, _ = fns["energy_" + r.mode[i]](r.x[i, :5], r.x[i, 5:], p)
        assert kinetic[i] == pytest.approx(float(kin), rel=1e-12, abs=1e-12)
    # given as an array, the field is that array; pickled, the energy goes along (not the model)
    from dataclasses import replace
    import pickle
    assert replace(r, kinetic=np.zeros(len(r.t))).kinetic.shape == (len(r.t),)
    fresh = runtime.simulate(model=model, graphs=graphs, law="level1")
    back = pickle.loads(pickle.dumps(fresh))
    assert callable(fresh.__dict__["_lazy_kinetic"]) and np.array_equal(back.kinetic, fresh.kinetic)


def test_runs_reuse_their_tick_loops(model, graphs):
    """A run gives its compiled loops back when it ends and the next run takes them: the same
    numbers, and no loop held by two runs."""
    from runtime.sim import loop
    a = runtime.simulate(model=model, graphs=graphs, law="level1")
    free = {k: loop._LOOPS.free(k, owner=model) for k in (("L", "plain_"), ("R", "plain_"))}
    assert all(free.values())
    b = runtime.simulate(model=model, graphs=graphs, law="level1")
    for f in ("t", "x", "u", "lam", "margins", "ankles"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    one = loop.take(model, "L", "plain_")
    two = loop.take(model, "L", "plain_")
    assert one is not two and one in free[("L", "plain_")]
    for lp in (one, two, one):
        loop.give_back(model, lp)
    assert len(loop._LOOPS.free(("L", "plain_"), owner=model)) <= loop.KEEP


def _rhs(fns, mode, u, p):
    f = fns["forward_" + mode]

    def rhs(_t, x):
        acc, _ = f(x[:5], x[5:], u, p)
        return np.concatenate([x[5:], np.array(acc).ravel()])
    return rhs


def test_replay_through_an_independent_integrator(nominal, fns):
    """The logged torques, held over each tick, integrated by scipy (DOP853, tight tolerance) on the
    symbolic model, from each logged state to the next: the simulator's states match to RK4's local
    error. Impacts: the symbolic impact map of the logged state before gives the logged state after.
    (A replay of the whole run from its first state alone would not match: without the controller's
    feedback the one-foot stance is unstable and 1e-10 grows to 1e-6 within a second.)"""
    r = nominal
    p = r.params_plant
    stop = r.events[3].t  # stand, the start, the whole first low-speed phase and one step of high
    worst, worst_impact, k, n_ticks = 0.0, 0.0, 0, 0
    while r.t[k + 1] <= stop:
        t0, t1, mode = r.t[k], r.t[k + 1], r.mode[k]
        x = r.x[k]
        if t1 == t0:  # an impact: just before -> just after
            assert r.mode[k + 1] == OTHER[mode]
            vp, _ = fns["impact_" + mode + OTHER[mode]](x[:5], x[5:], p)
            worst_impact = max(worst_impact, float(np.abs(np.concatenate([x[:5], np.array(vp).ravel()])
                                                          - r.x[k + 1]).max()))
        else:
            sol = solve_ivp(_rhs(fns, mode, r.u[k], p), (t0, t1), x, method="DOP853", rtol=1e-12, atol=1e-12)
            worst = max(worst, float(np.abs(sol.y[:, -1] - r.x[k + 1]).max()))
            n_ticks += 1
        k += 1
    assert n_ticks > 1500
    assert worst < 1e-9, worst
    assert worst_impact < 1e-12, worst_impact


def test_replay_over_a_whole_edge(nominal, fns):
    """One edge (b1 -> c1 of the low gait, ending in its impact) replayed from its first state alone:
    the error stays at integration level over the ~190 ticks."""
    r = nominal
    p = r.params_plant
    t0 = next(s[0] for s in r.segments if s[2] == "b1" and s[3] == "c1")
    te = next(e[0] for e in r.events if e[0] > t0)
    k = int(np.flatnonzero(r.t == t0)[0])
    x = r.x[k].copy()
    worst = 0.0
    while r.t[k + 1] <= te and r.t[k + 1] > r.t[k]:
        sol = solve_ivp(_rhs(fns, r.mode[k], r.u[k], p), (r.t[k], r.t[k + 1]), x, method="DOP853",
                        rtol=1e-12, atol=1e-12)
        x = sol.y[:, -1]
        k += 1
        worst = max(worst, float(np.abs(x - r.x[k]).max()))
    assert r.t[k] == te
    assert worst < 1e-7, worst


def test_impacts_happen_when_the_swing_foot_reaches_the_ground(nominal, fns):
    r = nominal
    p = r.params_plant
    for te, ev in r.events:
        i = int(np.flatnonzero(r.t == te)[0])
        assert abs(clearance(fns, r.x[i], ev[0], p)) < 1e-10
    # never below the ground between impacts: every tick start has the swing ankle above it, except
    # at the impacts themselves
    c = r.margins[:, STANCE_MARGINS.clearance]
    at_impact = np.isin(r.t, [e.t for e in r.events])
    assert (c[~at_impact] > -1e-12).all()


@pytest.mark.parametrize("scale, early", [(1.02, True), (0.98, False)])
def test_early_and_late_landings_are_found_by_the_foot_not_the_schedule(model, graphs, fns, scale, early):
    """A longer swing shank lands the foot before the plan, a shorter one after it (the first step
    from a0 swings the right leg; scaling both legs would cancel to first order)."""
    p = np.array(graphs.params)
    layout = graphs.param_layout
    p[layout.index("l_shank_r")] *= scale
    sc = Scenario((Phase("low", strides=1),), start="a0", name="one-step")
    r = runtime.simulate(sc, model=model, graphs=graphs, plant_params=p)
    assert len(r.events) == 1, r.failure
    te, ev = r.events[0]
    planned = r.segments[0].t0 + r.segments[0].h
    assert (te < planned - 1e-3) if early else (te > planned + 1e-3), (te, planned)
    i = int(np.flatnonzero(r.t == te)[0])
    assert abs(clearance(fns, r.x[i], ev[0], p)) < 1e-10


def test_waypoints_are_passed_within_the_discretization_error(model, graphs):
    """The sampled law reaches every waypoint up to its hold's error, which falls as dt^2."""
    errs = {}
    for dt in (1e-3, 5e-4):
        r = runtime.simulate(model=model, graphs=graphs, dt=dt)
        assert r.success
        errs[dt] = np.array([w[2] for w in r.waypoints])
    assert errs[1e-3].max() < 5e-4
    # waypoint by waypoint (the same walk at both steps); the largest error alone moves with which
    # waypoint it falls on
    assert errs[1e-3].size == errs[5e-4].size
    ratio = np.median(errs[1e-3][1:] / errs[5e-4][1:])
    assert 3.0 < ratio < 5.0, ratio


def _numpy_flags(lp, n, friction_limit, hip_min):
    """The chunk's row checks as numpy reductions over every row (what gbmpc_ticks must decide)."""
    SM = STANCE_MARGINS
    X, U, mar = lp.S[1:n + 1], lp.out["u"][:n], lp.out["margins"][:n]
    finite = np.isfinite(X).all(1) & np.isfinite(U).all(1) & np.isfinite(mar).all(1)
    flags = (~finite | (mar[:, SM.lambda_y] <= 0) | (mar[:, SM.toe_margin] < 0) | (mar[:, SM.heel_margin] < 0)
             | (lp.out["clearance_next"][:n, 0] <= 0) | (lp.out["hip_height_next"][:n, 0] < hip_min))
    if friction_limit is not None:
        flags |= mar[:, SM.friction_ratio] > friction_limit
    return flags


@pytest.mark.parametrize("case", ["clean", "hip", "friction", "toe", "nan", "short last"])
def test_checked_ticks_stop_at_the_first_row_numpy_flags(model, graphs, case):
    """The simulator's chunk in C (TickLoop.run_checked): the ticks' times and lengths it writes are
    numpy's, its states those of the plain loop, and it stops at the first row the numpy checks flag."""
    from runtime.sim.loop import TickLoop
    x0, xf = np.array(graphs.waypoints[graphs.index("b1")]), np.array(graphs.waypoints[graphs.index("c1")])
    p, n, dt, tau = model.params.copy(), 150, 1e-3, 0.0123
    ctrl = runtime.Controller(model, graphs, law="level1")
    pp = p.copy()
    if case == "toe":
        pp[list(graphs.param_layout).index("w_toe")] = 0.004
    if case == "nan":
        x0 = x0.copy()
        x0[7] = np.nan
    last = 4e-4 if case == "short last" else None
    plain, checked = (TickLoop(model, "L") for _ in range(2))
    for lp in (plain, checked):
        lp.set_segment(xs=x0, xf=xf, h=0.19, fb=ctrl.fb, pc=p, pp=pp, u_end=np.zeros(5))
        lp.reserve(n)
        lp.per["w"][:n] = 0.0
    plain.per["t"][:n] = tau + dt * np.arange(n)
    plain.per["dt"][:n] = dt
    if last is not None:
        plain.per["dt"][n - 1] = last
    plain.per["hold"][:n] = plain.per["dt"][:n]
    plain.run(x0, n)
    hip = plain.out["hip_height_next"][:n, 0]
    fr = plain.out["margins"][:n, STANCE_MARGINS.friction_ratio]
    fl = float(np.sort(fr)[-5]) if case == "friction" else None   # four rows over it
    hip_min = float(hip[0]) - 1e-9 if case == "hip" else 0.2   # the hip rises, then falls below its start
    want = _numpy_flags(plain, n, fl, hip_min)
    if case in ("clean", "short last"):
        assert not want.any()
    else:
        assert want.any()
    ran, flagged = checked.run_checked(x0, n, tau, dt, last, fl, hip_min)
    k = int(np.argmax(want)) + 1 if want.any() else n
    assert k > 20 or case == "nan"   # a row in the middle of the chunk, not its first
    assert (ran, flagged) == (k, bool(want.any()))
    for name in ("t", "dt", "hold"):
        assert np.array_equal(checked.per[name][:ran], plain.per[name][:ran]), name
    assert np.array_equal(checked.S[:ran + 1], plain.S[:ran + 1], equal_nan=True)


def test_bound_ticks_write_the_callers_rows_and_nothing_else(model, graphs):
    """TickLoop.bind (the simulator's log): run_checked at row `at` writes the states and the bound
    outputs there, as the unbound loop writes them into its own buffers, touches no other row, and
    locate reads the bound states; rows past the arrays and an offset without them are refused."""
    from runtime.core.errors import EvaluationError
    from runtime.sim.loop import BOUND, TickLoop
    x0, xf = np.array(graphs.waypoints[graphs.index("b1")]), np.array(graphs.waypoints[graphs.index("c1")])
    ctrl = runtime.Controller(model, graphs, law="level1")
    n, dt, tau, at, rows = 120, 1e-3, 0.0123, 11, 160
    own, bound = (TickLoop(model, "L") for _ in range(2))
    for lp in (own, bound):
        lp.set_segment(xs=x0, xf=xf, h=0.19, fb=ctrl.fb, pc=model.params, pp=model.params, u_end=np.zeros(5))
        lp.reserve(n)
        lp.per["w"][:n] = 0.0
    arrays = {nm: np.full((rows, own.nx if nm == "x" else own.out_size[nm]), -7.0) for nm in ("x",) + BOUND}
    bound.bind(**arrays)
    want = own.run_checked(x0, n, tau, dt, None, None, 0.2)
    assert bound.run_checked(x0, n, tau, dt, None, None, 0.2, at) == want == (n, False)
    written = {"x": slice(at, at + n + 1)} | {nm: slice(at, at + n) for nm in BOUND}
    for nm, a in arrays.items():
        ref = own.S[:n + 1] if nm == "x" else own.out[nm][:n]
        assert np.array_equal(a[written[nm]], ref), nm
        rest = np.ones(rows, bool)
        rest[written[nm]] = False
        assert (a[rest] == -7.0).all(), nm
    for k in (0, n // 2, n - 1):
        assert np.array_equal(bound.start_state(k), own.start_state(k)) and bound.start_state(k).base is not None
        b0, x_own = own.locate(k, 1e-12)
        b1, x_bound = bound.locate(k, 1e-12)
        assert b0 == b1 and np.array_equal(x_own, x_bound)
    with pytest.raises(EvaluationError, match="outside the bound arrays"):
        bound.run_checked(x0, n, tau, dt, None, None, 0.2, rows - n)
    bound.unbind()
    with pytest.raises(EvaluationError, match="needs bound arrays"):
        bound.run_checked(x0, n, tau, dt, None, None, 0.2, at)
    assert bound.run_checked(x0, n, tau, dt, None, None, 0.2) == want
    assert np.array_equal(bound.S[:n + 1], own.S[:n + 1])
    with pytest.raises(EvaluationError, match="C-contiguous float64"):
        bound.bind(**dict(arrays, u=arrays["u"][:, :4]))


def _illinois(lp, k, tol):
    """The impact's length inside tick k of TickLoop lp's last run, by Illinois in Python on the
    compiled tick (the reference for gbmpc_locate): (length, end state)."""
    inputs = dict(lp._fixed, x=lp.start_state(k).copy(), t=lp.per["t"][k], hold=lp.per["hold"][k], w=lp.per["w"][k].copy())

    def tick(s):
        out = lp.f(*[inputs[n] if n != "dt" else s for n in lp.f.in_names])
        return dict(zip(lp.f.out_names, out))
    a, b = 0.0, float(lp.per["dt"][k])
    fa = float(tick(0.0)["margins"][STANCE_MARGINS.clearance])
    out = tick(b)
    fb, side = float(out["clearance_next"]), 0
    for _ in range(100):
        if b - a < tol:
            break
        c = b - fb * (b - a) / (fb - fa) if fb != fa else 0.5 * (a + b)
        if not a < c < b:
            c = 0.5 * (a + b)
        oc = tick(c)
        fc = float(oc["clearance_next"])
        if abs(fc) < 1e-13:
            b, out = c, oc
            break
        if fc <= 0:
            b, fb, out = c, fc, oc
            if side == -1:
                fa *= 0.5
            side = -1
        else:
            a, fa = c, fc
            if side == 1:
                fb *= 0.5
            side = 1
    return b, np.array(out["x_next"], dtype=np.float64)


def test_impacts_are_located_in_c_as_by_the_root_finding_in_python(model, graphs, monkeypatch):
    """Every landing of a noisy level-2 run and of a level-1 fall: gbmpc_locate's length and state
    are those of Illinois in Python on the same compiled tick, bit for bit."""
    from runtime.sim import loop
    from runtime.sim.simulator import ROOT_TOL
    seen, located = [], loop.TickLoop.locate

    def both(self, k, tol):
        got = located(self, k, tol)
        seen.append((got, _illinois(self, k, tol)))
        return got
    monkeypatch.setattr(loop.TickLoop, "locate", both)
    runtime.simulate(model=model, graphs=graphs, law="level2", noise=0.05, seed=3)
    runtime.simulate(model=model, graphs=graphs, law="level1", noise=0.05, seed=7)
    assert len(seen) >= 15
    for (b, x), (rb, rx) in seen:
        assert 0 < b <= 1e-3 and b == rb and np.array_equal(x, rx)
    assert ROOT_TOL == 1e-12


def test_controller_step_matches_the_compiled_loop(nominal, model, graphs):
    """Controller.step, fed the logged states, gives the torques the compiled loop applied."""
    r = nominal
    c = runtime.Controller(model, graphs, graph="stand", hold=1e-3)
    c.start(0.0, r.x[0], "L", "a0")
    switches = {p.start: p.graph for p in r.phases[1:]}
    checked = 0
    for k in range(len(r.t) - 1):
        for ts in [s for s in switches if s <= r.t[k]]:
            c.set_graph(switches.pop(ts))
        u = c.step(r.t[k], r.x[k], r.mode[k])
        full_tick = r.t[k + 1] - r.t[k] > 1e-3 - 1e-12  # the last tick of a segment is shorter
        if full_tick and r.t[k] != r.t[k - 1]:
            assert np.abs(u - r.u[k]).max() < 1e-8, (k, r.t[k])
            checked += 1
    assert checked > 5000


def test_noise_is_bounded_by_its_level(model, graphs, nominal):
    r = runtime.simulate(model=model, graphs=graphs, noise=0.01, seed=3)
    c = runtime.Controller(model, graphs, hold=1e-3)
    # compare the first stand phase's torques with the law on the same states
    seen = 0
    for k in range(0, 200):  # from t = 0: the controller's first call fixes the segment's xs
        u_law = c.step(r.t[k], r.x[k], r.mode[k])
        d = np.abs(r.u[k] - u_law)
        assert (d <= 0.01 * np.linalg.norm(u_law) + 1e-12).all()
        seen += d.max() > 1e-6
    assert seen > 150  # the noise is there
    r2 = runtime.simulate(model=model, graphs=graphs, noise=0.01, seed=3)
    np.testing.assert_array_equal(r.u, r2.u)


def _asymmetric(graphs):
    """The nominal vector with the right leg made unlike the left: a factor, not a value, is shared."""
    lay = list(graphs.param_layout)
    p = np.array(graphs.params, dtype=float)
    for i, name in enumerate(lay):
        if name.endswith("_r"):
            p[i] *= 1.25
    return lay, p


def test_model_error_moves_the_legs_alike_by_default(graphs):
    lay, p = _asymmetric(graphs)
    q = perturbed_params(p, lay, 0.03, np.random.default_rng(5))
    f = q / p
    assert f[lay.index("g")] == 1.0
    for name in ("m_thigh", "m_shank", "l_thigh", "l_shank"):
        assert f[lay.index(name + "_r")] == pytest.approx(f[lay.index(name + "_l")], rel=1e-15, abs=0)
    # One factor per Table 1 parameter, each within the level, each its own.
    table1 = np.array([f[i] for i, n in enumerate(lay) if n != "g" and not n.endswith("_r")]) - 1
    assert len(table1) == 8
    assert (np.abs(table1) <= 0.03).all() and len(np.unique(np.round(table1, 12))) == len(table1)
    # The same draw as "apart": the left leg and the rest get the factors they had before.
    q_apart = perturbed_params(p, lay, 0.03, np.random.default_rng(5), legs="apart")
    keep = [i for i, n in enumerate(lay) if not n.endswith("_r")]
    np.testing.assert_array_equal(q[keep], q_apart[keep])


def test_model_error_with_the_legs_apart_is_the_old_draw(graphs):
    lay, p = _asymmetric(graphs)
    q = perturbed_params(p, lay, 0.03, np.random.default_rng(5), legs="apart")
    f = 1.0 + np.random.default_rng(5).uniform(-0.03, 0.03, size=p.shape)
    want = p * f
    g = lay.index("g")
    want[g] = p[g]
    np.testing.assert_array_equal(q, want)
    rel = np.delete(q / p - 1, g)
    assert (np.abs(rel) <= 0.03).all() and len(np.unique(np.round(rel, 12))) == len(rel)


def test_simulate_draws_the_plant_with_the_legs_asked_for(model, graphs):
    pc = np.array(graphs.params)
    lay = graphs.param_layout
    short = Scenario((Phase("stand", rest=0.05),))
    for legs in ("alike", "apart"):
        r = runtime.simulate(short, model=model, graphs=graphs, model_error=0.03, seed=4, model_error_legs=legs)
        assert r.settings["model_error_legs"] == legs
        want = perturbed_params(pc, lay, 0.03, np.random.default_rng([4, 1]), legs)
        np.testing.assert_array_equal(r.params_plant, want)
    assert runtime.simulate(short, model=model, graphs=graphs).settings["model_error_legs"] == "alike"


def test_bad_legs_are_refused(model, graphs):
    p = np.array(graphs.params)
    for bad in ("both", "Apart", None, 1):
        with pytest.raises(InputError, match="legs must be one of 'alike', 'apart'"):
            perturbed_params(p, graphs.param_layout, 0.03, np.random.default_rng(0), legs=bad)
        with pytest.raises(InputError, match="model_error_legs must be one of 'alike', 'apart'"):
            runtime.simulate(model=model, graphs=graphs, model_error=0.03, model_error_legs=bad)


def test_a_push_that_must_topple_it_is_a_reported_fall(model, graphs):
    r = runtime.simulate(model=model, graphs=graphs, pushes=[Push(0.3, -60.0)])
    assert not r.success
    t, cause = r.failure.t, r.failure.detail
    assert r.failure.kind is FailureKind.PUSH_LIFTS   # backwards, at 60 N s, the stance foot lifts
    assert 0.3 <= t < 1.0
    assert cause and isinstance(cause, str)
    for a in (r.x, r.u, r.margins):
        assert np.isfinite(a).all()
    assert r.summary()["failure"] == {"kind": r.failure.kind.value, "time": t, "cause": cause}
    # the log stops at the fall
    assert r.t[-1] == pytest.approx(t)


def test_push_obeys_impulse_momentum(model, graphs, fns):
    """Total linear momentum changes by the push plus the ground's impulse; the stance foot stays."""
    import casadi as ca
    from model import floating as fb
    from model.stance import v_hat
    x = np.array(graphs.waypoints[graphs.index("b1")])
    p = np.array(graphs.params)
    P = np.array([7.0, -2.0])
    vp, lam = model.function("push_L")(x[:5], x[5:], P, p)
    q = ca.SX.sym("q", 5)
    v = ca.SX.sym("v", 5)
    M = fb.lagrangian(q, ca.SX.zeros(7), p).M
    mom = ca.Function("mom", [q, v], [(M @ v_hat(q, v, p, "L"))[:2]])
    dp = np.array(mom(x[:5], vp) - mom(x[:5], x[5:])).ravel()
    np.testing.assert_allclose(dp, P + lam, atol=1e-9)


def test_bad_input_is_refused(model, graphs):
    with pytest.raises(InputError, match="noise"):
        runtime.simulate(model=model, graphs=graphs, noise=-0.1)
    with pytest.raises(InputError, match="model_error"):
        runtime.simulate(model=model, graphs=graphs, model_error=float("nan"))
    with pytest.raises(InputError, match="seed"):
        runtime.simulate(model=model, graphs=graphs, seed=-1)
    with pytest.raises(runtime.ScenarioError, match="no graph 'fast'"):
        runtime.simulate(Scenario((Phase("fast", strides=2),)), model=model, graphs=graphs)
    with pytest.raises(runtime.ScenarioError, match="exactly one of strides"):
        Phase("low")
    with pytest.raises(InputError, match="plant_params"):
        runtime.simulate(model=model, graphs=graphs, plant_params=np.ones(3))


def test_scenario_toml(tmp_path, model, graphs):
    from runtime.sim import scenario as scm
    f = tmp_path / "s.toml"
    f.write_text('name = "short"\nstart = "a0"\n[[phase]]\ngraph = "low"\nstrides = 2\n'
                 '[[phase]]\ngraph = "stand"\nrest = 0.27\n', encoding="utf-8")
    sc = scm.load(f)
    assert sc.phases == (Phase("low", strides=2), Phase("stand", rest=0.27))
    r = runtime.simulate(f, model=model, graphs=graphs)
    assert r.success and len(r.events) >= 2
    f.write_text('[[phase]]\ngraph = "low"\nstrides = 2\nspeed = 3\n', encoding="utf-8")
    with pytest.raises(scm.ScenarioError, match="unknown keys"):
        scm.load(f)
    f.write_text('[[phase]\n', encoding="utf-8")
    with pytest.raises(scm.ScenarioError, match="not valid TOML"):
        scm.load(f)
    assert scm.resolve(None) is PAPER


def test_a_rest_phase_that_keeps_walking_is_a_failure_within_its_settle_time(model, graphs):
    """The high graph never comes to rest: the run fails within one edge after `settle`, whether
    the next event is an arrival or a landing (a robot that only lands is caught too)."""
    from runtime.sim.scenario import Scenario
    sc = Scenario(phases=(Phase("low", strides=2), Phase("high", rest=0.5, settle=0.4)), start="a0")
    r = runtime.simulate(sc, model=model, graphs=graphs)
    assert not r.success and r.failure.kind is FailureKind.UNSETTLED
    assert "did not come to rest within 0.4 s" in r.failure.detail
    start = r.phases[1].start
    assert start + 0.4 < r.failure.t <= start + 0.4 + max(graphs.edges.duration) + 1e-9
    assert len(r.events) >= 3
    # Caught at a landing too: a settle time that ends between an arrival and the next landing fails
    # at that landing (the walk up to it is the same, the settle time only judges it).
    long = runtime.simulate(Scenario(phases=(Phase("low", strides=2), Phase("high", rest=0.5, settle=5.0)),
                                     start="a0"), model=model, graphs=graphs)
    t0 = long.phases[1].start
    visits = [v.t for v in long.waypoints]
    land = next(e.t for e in long.events if e.t > t0 + 0.3 and any(t0 < v < e.t - 1e-6 for v in visits))
    before = max(v for v in visits if v < land - 1e-6)
    settle = 0.5 * (before + land) - t0
    r = runtime.simulate(Scenario(phases=(Phase("low", strides=2), Phase("high", rest=0.5, settle=settle)),
                                  start="a0"), model=model, graphs=graphs)
    assert not r.success and r.failure.kind is FailureKind.UNSETTLED
    assert r.failure.t == pytest.approx(land, abs=1e-9) and r.events[-1].t == pytest.approx(land, abs=1e-9)


def test_cli_writes_summary_and_figures(tmp_path, model, graphs, monkeypatch, capsys):
    import json
    from runtime.analysis import cli
    monkeypatch.setenv("GBMPC_GRAPHS", str(graphs.path))
    rc = cli.main(["simulate", "--out", str(tmp_path), "--no-gif"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "completed, on command; 10 impacts" in out
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["success"] and data["on_command"] and len(data["phases"]) == 5
    assert [p["graph"] for p in data["command"]["phases"]] == ["low", "high", "low"]
    for name in ("run_stick.png", "run_phase.png", "run_joints.png", "run_margins.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    assert not list(tmp_path.glob(".*"))  # no temporary files left
    rc = cli.main(["simulate", "--out", str(tmp_path), "--scenario", str(tmp_path / "missing.toml")])
    assert rc == 2
    assert "cannot read scenario file" in capsys.readouterr().err
    rc = cli.main(["simulat"])
    assert rc == 2
    assert "unknown command 'simulat'" in capsys.readouterr().err
