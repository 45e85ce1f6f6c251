"""Feedback beyond level 1 and the robustness sweeps: the contact guard, levels 2 and 3 on constructed
cases, the re-planning law's last instants, the offline absorbed-error margins, sweep counting, Dask."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import runtime
from contract.layouts import GROUND_FORCE, TORQUES, Feedback, LateRule
from runtime import FailureKind
from runtime.core import feasibility as fz
from runtime.core.replanning import Replanner
from runtime.analysis.sweep import sweep


def _law(model, mode, x, xs, xf, h, t, fb: Feedback, p):
    u_end = model.function("final_torque_" + mode)(xs, xf, h, p)
    return model.function("law_" + mode)(x, xs, xf, h, t, 0.0, np.asarray(fb.vector()), p, u_end)


def _cop_use(model, mode, x, u, p):
    lam = model.ground_force(mode, x[:5], x[5:], u, p)
    lay = list(model.param_layout)
    cop = u[4] / lam[1]
    return cop / (p[lay.index("w_toe")] if cop >= 0 else p[lay.index("w_heel")]), lam


def test_contact_guard_keeps_the_predicted_cop_on_the_sole(model, graphs):
    """A large velocity error makes tracking ask for a torque that tips the foot; the guard scales the
    feedback down until the predicted CoP is back within its fraction of the sole."""
    g, p = graphs, np.array(graphs.params)
    e = g.edge_of("low", g.index("a1"))
    xs, xf, h = g.waypoints[g.edges.source[e]], g.waypoints[g.edges.target[e]], g.edges.duration[e]
    x = xs.copy()
    x[5] += 1.5   # body pitch rate off by 1.5 rad/s
    fb = Feedback(kp=400.0, kd=40.0)
    use_free, _ = _cop_use(model, "L", x, _law(model, "L", x, xs, xf, h, 0.0, fb, p), p)
    assert abs(use_free) > 1.0   # the unguarded law would tip the foot
    fb = dataclasses.replace(fb, guard=0.8)
    use, lam = _cop_use(model, "L", x, _law(model, "L", x, xs, xf, h, 0.0, fb, p), p)
    assert abs(use) <= 0.8 + 1e-9 and lam[1] > 0


def test_guard_leaves_a_feasible_plan_alone(model, graphs):
    g, p = graphs, np.array(graphs.params)
    e = g.edge_of("high", g.index("a2"))
    xs, xf, h = g.waypoints[g.edges.source[e]], g.waypoints[g.edges.target[e]], g.edges.duration[e]
    for t in (0.0, 0.3 * h, 0.9 * h):
        u0 = _law(model, "L", xs, xs, xf, h, t, Feedback(), p)
        u1 = _law(model, "L", xs, xs, xf, h, t, Feedback(guard=0.9), p)
        np.testing.assert_allclose(u1, u0, rtol=0, atol=1e-9)


def test_ankle_clamp_leaves_the_graphs_plans_alone(model, graphs):
    """On the plan's own states the edges keep the design's CoP margin (0.8 of the sole), so the
    clamp at its default changes nothing on any edge a graph uses."""
    from runtime.core.controller import CLAMP
    g, p, E = graphs, np.array(graphs.params), graphs.edges
    used = {g.edge_of(name, int(s)) for name in g.graphs for s in E.source} - {-1}
    assert len(used) > 20
    for e in sorted(used):
        xs, xf, h = g.waypoints[E.source[e]], g.waypoints[E.target[e]], float(E.duration[e])
        mode = g.modes[E.source[e]]
        for t in np.linspace(0, h, 9):
            q, v, _ = model.trajectory(xs, xf, h, t)
            x = np.concatenate([np.ravel(q), np.ravel(v)])
            u0 = _law(model, mode, x, xs, xf, h, t, Feedback(), p)
            u1 = _law(model, mode, x, xs, xf, h, t, Feedback(guard=0.9, clamp=CLAMP), p)
            np.testing.assert_allclose(u1, u0, rtol=0, atol=1e-7)


def test_ankle_clamp_keeps_the_cop_on_the_sole_where_the_plan_itself_tips_the_foot(model, graphs):
    """From a state far off the graph the plan's own torque tips the foot: the guard (which scales
    only the feedback) cannot help, the clamp limits the ankle torque to the clamp's fraction of the
    sole; the other torques are left as they were."""
    g, p = graphs, np.array(graphs.params)
    e = g.edge_of("low", g.index("a1"))
    xf, h = g.waypoints[g.edges.target[e]], 0.12
    x = g.waypoints[g.edges.source[e]].copy()
    x[5:] += [1.5, -1.0, 1.0, 0.5, -0.5]
    bare = _law(model, "L", x, x, xf, h, 0.0, Feedback(kp=400, kd=40, guard=0.9, late=LateRule.TORQUE), p)
    use_bare, _ = _cop_use(model, "L", x, bare, p)
    assert abs(use_bare) > 1.0
    for clamp in (0.85, 0.6):
        u = _law(model, "L", x, x, xf, h, 0.0, Feedback(kp=400, kd=40, guard=0.9, late=LateRule.TORQUE, clamp=clamp), p)
        use, lam = _cop_use(model, "L", x, u, p)
        assert lam[1] > 0
        np.testing.assert_allclose(abs(use), clamp, rtol=0, atol=1e-9)   # at the bound, no further
        np.testing.assert_allclose(u[:4], bare[:4], rtol=0, atol=1e-9)


def _broken_state(graphs):
    """b1 with the body pitch rate off: the low graph's edge b1 -> c1 from it leaves the region."""
    x = np.array(graphs.waypoints[graphs.index("b1")])
    x[5] += 1.2
    return x


def test_the_clamp_is_what_carries_a_landing_far_off_its_waypoint(model, nelder_mead_graphs):
    """Model error +-3 %, seed 7, on the Nelder-Mead gaits (configs/nelder-mead.toml; docs/robustness.md):
    a landing far off its waypoint, no stored continuation, the plan's first tick tips the foot.
    Without the clamp that is a fall there; with it the run completes and the plant's CoP stays on
    its sole at every tick."""
    graphs = nelder_mead_graphs
    kw = dict(model_error=0.03, seed=7, model=model, graphs=graphs, law="level2")
    # Level 2 as it was (nominal model, any stored alternative): the case the clamp was made for.
    old = {"estimate": False, "scope": "all", "replanner_options": {"clearance_tol": 0.0}}
    bare = runtime.simulate(controller_options={**old, "clamp": 0.0}, **kw)
    assert not bare.success and bare.failure.kind is FailureKind.TOE and "beyond the toe" in bare.failure.detail
    # The default (on the estimate, alternatives on the path) does not land that far off.
    assert runtime.simulate(controller_options={"clamp": 0.0}, **kw).success
    r = runtime.simulate(controller_options=old, **kw)
    assert r.success, r.failure
    lay = list(graphs.param_layout)
    w_toe, w_heel = r.params_plant[lay.index("w_toe")], r.params_plant[lay.index("w_heel")]
    cop = r.u[:, TORQUES.ankle] / r.lam[:, GROUND_FORCE.y]
    assert (r.lam[:, GROUND_FORCE.y] > 0).all() and (cop < w_toe).all() and (cop > -w_heel).all()
    assert bare.failure.t < r.t[-1]


def test_compiled_region_check_matches_the_edge_check(model, graphs, make_rng):
    """region_<mode> (one C call, levels 2/3 online) gives edge_margins' numbers on its grid."""
    from model.closed_loop import REGION_GRID
    rng = make_rng(7)
    p = np.array(graphs.params)
    E = graphs.edges
    for e in rng.choice(len(E), 12, replace=False):
        mode = graphs.modes[E.source[e]]
        xs = graphs.waypoints[E.source[e]] + rng.normal(0, 0.02, 10)
        xf, h = graphs.waypoints[E.target[e]], E.duration[e]
        for clr in ((0.0, 0.1), (0.005, 0.1)):
            want = fz.edge_margins(model, mode, xs[None], xf[None], np.array([h]), fz.grid(REGION_GRID), p, clr)[0]
            got = model.function("region_" + mode)(xs, xf, h, np.array(clr), p)
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_level2_picks_the_best_feasible_stored_alternative(model, graphs):
    rp = Replanner(model, graphs, graphs.params, candidates=10**6)   # no budget: compare with brute force
    x = _broken_state(graphs)
    e = graphs.edge_of("low", graphs.index("b1"))
    own = rp.margins("L", x, graphs.waypoints[graphs.edges.target[e]], graphs.edges.duration[e])
    assert not rp.feasible(own)[0]           # level 1 provably leaves the region here
    choice = rp.level2("low", "L", x)
    assert choice is not None and choice.level == 2
    assert rp.feasible(rp.margins("L", x, choice.xf, choice.h))[0]
    # brute force: every stored (target, duration) of the mode, the cheapest feasible by the graph
    tt, hh, cc = rp.ranked("low", "L", x)
    ok = rp.feasible(rp.margins("L", x, rp.wp[tt], hh)) & np.isfinite(cc)
    best = np.flatnonzero(ok)[np.argmin(cc[ok])]
    assert (choice.target, choice.h) == (tt[best], hh[best])
    np.testing.assert_array_equal(choice.xf, graphs.waypoints[choice.target])


def test_level3_finds_a_continuation_where_no_stored_target_works(model, graphs):
    rp = Replanner(model, graphs, graphs.params, samples=256, seed=1)
    x = _broken_state(graphs)
    # Construct the case: every stored target of mode L moved off (velocities +1.5 rad/s on the
    # body), so that no stored pair is feasible; the true waypoints are then what sampling must find.
    tj = rp.targets["L"]
    rp.wp = rp.wp.copy()
    rp.wp[tj, 5] += 1.5
    assert rp.level2("low", "L", x) is None
    choice = rp.level3("low", "L", x)
    assert choice is not None and choice.level == 3
    assert rp.feasible(fz.edge_margins(model, "L", x[None], choice.xf[None], np.array([choice.h]),
                                       fz.grid(40), np.array(graphs.params), rp.limits.clearance))[0]
    assert not np.any(np.all(np.isclose(rp.wp[tj], choice.xf), axis=1))   # not a stored state
    if rp.impact[choice.target]:
        ok, _ = fz.impact_ok(model, "LR", choice.xf[:5], choice.xf[5:], np.array(graphs.params))
        assert ok


def test_level3_sampling_is_reproducible(model, graphs):
    x = _broken_state(graphs)
    out = []
    for _ in range(2):
        rp = Replanner(model, graphs, graphs.params, samples=64, seed=4)
        rp.wp = rp.wp.copy()
        rp.wp[rp.targets["L"], 5] += 1.5
        c = rp.level3("low", "L", x)
        out.append(None if c is None else (c.target, c.h, c.xf.tolist()))
    assert out[0] == out[1]


def test_replan_law_reanchors_for_the_last_instants(model, graphs):
    from runtime.core.controller import REPLAN_MIN
    r = runtime.simulate(model=model, graphs=graphs, law="replan")
    assert r.success
    c = runtime.Controller(model, graphs, law="replan", hold=1e-3)
    c.start(0.0, r.x[0], "L", "a0")
    h = c.segment.h
    c.step(h - REPLAN_MIN - 1e-3, r.x[0], "L")
    assert not c.segment.anchored
    c.step(h - REPLAN_MIN + 1e-4, r.x[0], "L")
    assert c.segment.anchored and abs(c.segment.t0 + c.segment.h - h) < 1e-12


def test_every_edge_stores_the_error_it_absorbs(default_build, graphs):
    from graphbuild import robustness
    names = graphs.edges.margin_names
    assert names[-1] == "absorbed_error"
    col = graphs.edges.margins[:, names.index("absorbed_error")]
    assert set(np.unique(col)) <= set((0.0,) + robustness.LADDER)
    assert (col > 0).mean() > 0.5   # most edges absorb at least the smallest error


def test_absorbed_error_is_what_the_samples_show(model, default_build):
    """Recompute one edge by hand: at its stored size all sampled plans are feasible, one rung up not."""
    from graphbuild import build, config, robustness
    r, _ = default_build
    cfg = config.default()
    lim = build.limits_of(cfg, r.params, list(model.param_layout))
    X, ed = r.waypoints, r.edges
    col = ed["margins"][:, -1]
    e = int(np.flatnonzero((col > 0) & (col < robustness.LADDER[-1]))[0])
    D = robustness.directions(model, X, ed["source"][e:e + 1], r.params)[0]
    scale = np.r_[np.ones(5), np.full(5, 1 / robustness.V_SCALE)]
    mode = X.modes[ed["source"][e]]
    h = r.durations[ed["duration"][e]]

    def all_ok(size):
        xs = X.states[ed["source"][e]] + size * D * scale
        xf = np.repeat(X.states[ed["target"][e]][None], len(D), axis=0)
        mg = fz.edge_margins(model, mode, xs, xf, np.full(len(D), h), fz.grid(cfg.check_points), r.params,
                             lim.clearance)
        return fz.satisfied(mg, lim).all()

    k = robustness.LADDER.index(col[e])
    assert all_ok(col[e]) and not all_ok(robustness.LADDER[k + 1])


def test_a_sweep_counts_a_planted_failure(default_build, model):
    _, path = default_build
    res = sweep("push", levels=[0.0, 60.0], laws=["level1"], graphs_path=path, workers=2)
    assert res.successes == {"level1": [1, 0]} and res.on_command == {"level1": [1, 0]}
    assert "1/1" in res.table() and "0/0" in res.table()
    fell = [r for r in res.runs if r["level"] == 60.0][0]
    assert fell["failure"] is not None and not fell["success"]


def test_model_error_axes_run_what_simulate_runs_with_those_legs(default_build, model, graphs):
    """Per run, a sweep on model_error (legs alike) and on model_error_apart gives what simulate gives
    directly with model_error_legs alike and apart; the two readings differ on these seeds."""
    from runtime.analysis.sweep import FRICTION_LIMIT
    _, path = default_build
    outcome = {}
    for axis, legs in (("model_error", "alike"), ("model_error_apart", "apart")):
        res = sweep(axis, levels=[0.03], seeds=2, laws=["level1"], graphs_path=path, workers=1)
        assert res.settings["model_error_legs"] == legs
        got = sorted((r["seed"], r["success"], r["failure"], r["impacts"], r["on_command"]) for r in res.runs)
        want = []
        for seed in range(2):
            d = runtime.simulate(model=model, graphs=graphs, law="level1", seed=seed, model_error=0.03,
                                 model_error_legs=legs, friction_limit=FRICTION_LIMIT)
            want.append((seed, bool(d.success), None if d.failure is None else [float(d.failure.t), d.failure.detail],
                         len(d.events), d.on_command))
        assert got == want
        outcome[legs] = got
    assert outcome["alike"] != outcome["apart"]


def test_dask_gives_the_same_counts_as_local_processes(default_build):
    distributed = pytest.importorskip("distributed")
    _, path = default_build
    kw = dict(levels=[0.03], seeds=4, laws=["level1", "tracking"], graphs_path=path)
    local = sweep("noise", workers=2, **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        remote = sweep("noise", scheduler=client, **kw)
    assert remote.successes == local.successes
    key = lambda r: (r["law"], r["level"], r["seed"])
    assert [(key(r), r["success"], r["failure"]) for r in sorted(remote.runs, key=key)] == \
           [(key(r), r["success"], r["failure"]) for r in sorted(local.runs, key=key)]


def test_sweep_refuses_bad_input(graphs):
    from runtime.core.errors import InputError
    with pytest.raises(InputError, match="unknown sweep axis"):
        sweep("wind")
    with pytest.raises(InputError, match="unknown control law"):
        sweep("noise", laws=["level9"])
    with pytest.raises(InputError, match="levels must be finite"):
        sweep("noise", levels=[-0.1])
    with pytest.raises(InputError, match="model_error_apart"):
        sweep("model_error_legs")   # the message lists every axis, the new one too


def test_level2_rechecks_during_a_segment_and_switches(model, graphs):
    """Mid-segment, a measured state whose plan to the target leaves the region makes level 2 take
    another target at once; a state on the plan keeps the segment."""
    from runtime.core.controller import CHECK_PERIOD
    c = runtime.Controller(model, graphs, graph="low", law="level2", hold=1e-3)
    x = np.array(graphs.waypoints[graphs.index("a1")])
    seg = c.start(0.0, x, "L", "a1")
    q, v, _ = model.trajectory(seg.xs, seg.xf, seg.h, CHECK_PERIOD)
    on_plan = np.r_[q, v]
    c.step(CHECK_PERIOD, on_plan, "L")
    assert c.segment is seg
    # Construct the case: a velocity error that takes the plan out of the region while some stored
    # alternative stays feasible (searched over joints and sizes, then checked by the controller).
    rp = Replanner(model, graphs, graphs.params)
    left = seg.h - 2 * CHECK_PERIOD
    bad = None
    for j in range(5, 10):
        for dv in (0.5, 1.0, 1.5, -0.5, -1.0, -1.5):
            trial = on_plan.copy()
            trial[j] += dv
            if not rp.feasible(rp.margins("L", trial, seg.xf, left))[0] and rp.level2("low", "L", trial):
                bad = trial
                break
        if bad is not None:
            break
    assert bad is not None, "no constructed case found"
    c.step(2 * CHECK_PERIOD, bad, "L")
    assert c.segment is not seg and c.segment.edge == -1 and c.segment.t0 == 2 * CHECK_PERIOD
    assert c.history[-1][2] == "level2-mid"
    assert c.replanner.feasible(c.replanner.margins("L", bad, c.segment.xf, c.segment.h))[0]


def _searched(c):
    return [h for h in c.history if h[2].startswith(("level", "no-alternative"))]


@pytest.mark.parametrize("law", ["level2", "level3"])
def test_a_search_left_to_the_next_ticks_finds_what_it_would_have_found_at_once(model, graphs, law):
    """search_delay 1 (2): a waypoint's step holds the graph's edge; the next step makes its region
    check, the one after runs the search (with 2 the ranking, then level 2 and level 3 one step
    apart) from the waypoint's state and time, and takes the continuation the search at once took,
    beginning at the waypoint's time. (No estimator here: the schedule alone.)"""
    base = np.array(graphs.waypoints[graphs.index("b1")])
    seen = set()
    for j, dv in ((5, 0.6), (5, 0.8), (5, 1.2), (5, 3.0), (7, 1.8)):   # (7, 1.8): level 2 fails, level 3 finds
        x = base.copy()
        x[j] += dv
        now = runtime.Controller(model, graphs, graph="low", law=law, hold=1e-3, estimate=False)
        now.start(0.0, x, "L", "b1")
        want = now.segment
        how = _searched(now)[0][2] if _searched(now) else "kept"
        seen.add(how)
        for delay in (1, 2):
            c = runtime.Controller(model, graphs, graph="low", law=law, hold=1e-3, estimate=False, search_delay=delay)
            edge = c.start(0.0, x, "L", "b1")
            assert edge.edge >= 0 and not _searched(c)   # the graph's edge, the check pending
            u0 = c.step(0.0, x, "L")
            np.testing.assert_array_equal(u0, model.function("law_L")(x, edge.xs, edge.xf, edge.h, 0.0, 1e-3, c.fb,
                                                                      c.params, c.final_torque(edge)))
            took = None   # the step whose call took the continuation up
            for k in range(1, 6):
                c.step(k * 1e-3, x, "L")
                if took is None and c.segment is not edge:
                    took = k
            # the check at step 1; with delay 1 the search at 2, with 2 the ranking at 2, level 2 at 3, level 3 at 4
            assert took == {"kept": None, "no-alternative": None, "level2": 1 + delay, "level3": 2 * delay}[how]
            got = c.segment
            assert _searched(c) == _searched(now)
            assert (got.target, got.h, got.t0, got.source) == (want.target, want.h, want.t0, want.source)
            np.testing.assert_array_equal(got.xs, want.xs)
            np.testing.assert_array_equal(got.xf, want.xf)
    assert {"level2", "no-alternative"} <= seen and ("level3" in seen) == (law == "level3")


def _replay_gap(model, graphs, r, law, **options):
    """Controller.step with `options` fed run r's states: the largest torque difference from the
    run's over its full ticks (before its first landing when `before_landing`), the ticks
    compared, the controller."""
    before = options.pop("before_landing", False)
    c = runtime.Controller(model, graphs, law=law, hold=1e-3, **options)
    c.start(0.0, r.x[0], "L", r.segments[0].source)
    switches = {p.start: p.graph for p in r.phases[1:]}
    worst, n = 0.0, 0
    for k in range(len(r.t) - 1):
        if before and r.t[k] >= r.events[0].t:
            break
        for s0 in [s0 for s0 in switches if s0 <= r.t[k]]:
            c.set_graph(switches.pop(s0))
        u = c.step(r.t[k], r.x[k], r.mode[k])
        if r.t[k + 1] - r.t[k] > 1e-3 - 1e-12 and (k == 0 or r.t[k] != r.t[k - 1]):
            worst, n = max(worst, float(np.abs(u - r.u[k]).max())), n + 1
    return worst, n, c


def test_the_simulator_runs_what_was_left_to_the_next_ticks_as_step_does(model, graphs):
    """search_delay in a simulation: the ticks after a waypoint and after a failed check run as
    Controller.step with the same delay runs them, fed the run's states, and not as without it.
    Without the estimator and with step taking the landing as measured (the simulator's rigid
    landing), over the whole run and its searches at waypoints and during segments; with the
    estimator (its adoption a tick after each waypoint), up to the first landing."""
    from runtime.sim.simulator import Simulator, prepare, sim_config
    for law in ("level2", "level3"):
        for delay in (1, 2):
            opts = {"search_delay": delay, "estimate": False}
            cfg = sim_config(law=law, model_error=0.03, seed=1, controller_options=opts)
            m, g, sc = prepare(model, graphs, None, cfg)
            sim = Simulator(m, g, sc, cfg)
            r = sim.run()
            assert r.success
            gap, n, c = _replay_gap(model, graphs, r, law, landing="measured", **opts)
            searched = _searched(sim.ctrl)
            assert n > 6000 and gap < 1e-9 and _searched(c) == searched
            assert sum(not h[2].endswith("-mid") for h in searched) >= 3 and any(h[2].endswith("-mid") for h in searched)
            gap0, _, _ = _replay_gap(model, graphs, r, law, landing="measured", estimate=False)
            assert gap0 > 1e-3
            r = runtime.simulate(model=model, graphs=graphs, law=law, model_error=0.03, seed=1,
                                 controller_options={"search_delay": delay})
            assert r.success and r.command
            gap, n, _ = _replay_gap(model, graphs, r, law, search_delay=delay, before_landing=True)
            gap0, _, _ = _replay_gap(model, graphs, r, law, before_landing=True)
            assert n > 500 and gap < 1e-8 < gap0, (gap, gap0)


def test_search_delay_is_checked(model, graphs):
    for bad in (3, -1, 1.0, True, "1"):
        with pytest.raises(runtime.InputError, match="search_delay"):
            runtime.Controller(model, graphs, law="level2", search_delay=bad)
