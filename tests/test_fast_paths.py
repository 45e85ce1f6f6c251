"""The fast paths give the general paths' numbers: the specialized ticks and laws (contract.layouts
LAW_VARIANTS), jstar_grid, the bound law of Controller.step, BatchCall, the level-2/3 search that
checks its candidates one at a time in rank order with an early exit, Controller.step's fast path
against its general one, and the estimator's compiled linearization against the normal equations it computes
(docs/performance.md)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import runtime
from contract import layouts
from contract.layouts import LAW_VARIANTS, Feedback, LateRule, law_variant
from runtime.core import controller as controller_module
from runtime.core import estimation
from runtime.core import feasibility as fz
from runtime.core.controller import LAWS, ControllerConfig
from runtime.core.estimation import Estimator
from runtime.core.replanning import Replanner


def _states(graphs, rng, n=12):
    base = np.array(graphs.waypoints[graphs.index("b1")])
    return [base + np.r_[rng.normal(0, 0.02, 5), rng.normal(0, 0.5, 5)] for _ in range(n)]


@pytest.mark.parametrize("law", ["level1", "level2"])
def test_specialized_tick_and_law_equal_the_general_ones(model, graphs, law, make_rng):
    cfg = ControllerConfig(law=law, hold=1e-3)
    fb = np.array(cfg.feedback().vector())
    var = law_variant(cfg.feedback())
    assert var in LAW_VARIANTS
    rng = make_rng(4)
    xs, xf = graphs.waypoints[graphs.index("b1")], graphs.waypoints[graphs.index("c1")]
    pc = model.params
    pp = model.make_params(m_body=pc[list(model.param_layout).index("m_body")] * 1.03)
    for mode in ("L", "R"):
        gen, spec = model.function("tick_" + mode), model.function("tick_" + var + mode)
        lgen, lspec = model.function("law_" + mode), model.function("law_" + var + mode)
        ue = model.function("final_torque_" + mode)(xs, xf, 0.19, pc)
        sg = model.function("segment_" + mode)(xs, xf, 0.19, fb, pc, pp, ue)
        ss = model.function("segment_" + var + mode)(xs, xf, 0.19, fb, pc, pp, ue)
        for k, x in enumerate(_states(graphs, rng)):
            t = 0.19 * k / 8          # past h = 0.19 too: the late rule's branch
            w = rng.uniform(-0.05, 0.05, 5)
            a = gen(x, xs, xf, 0.19, t, 1e-3, 1e-3, w, fb, pc, pp, ue, sg)
            b = spec(x, xs, xf, 0.19, t, 1e-3, 1e-3, w, fb, pc, pp, ue, ss)
            for name, u, v in zip(gen.out_names, a, b):
                np.testing.assert_allclose(v, u, rtol=0, atol=1e-12, err_msg=f"{var}{mode} {name} t={t}")
            np.testing.assert_allclose(lspec(x, xs, xf, 0.19, t, 1e-3, fb, pc, ue),
                                       lgen(x, xs, xf, 0.19, t, 1e-3, fb, pc, ue), rtol=0, atol=1e-12)


@pytest.mark.parametrize("mode", ["L", "R"])
@pytest.mark.parametrize("var", ["", *LAW_VARIANTS])
def test_the_tick_in_two_parts_is_the_tick_in_one(model, graphs, mode, var, make_rng):
    """segment_<var><mode> (once per segment) and tick_<var><mode> (every tick): CasADi's evaluation of
    the two is tick_reference's bit for bit, and the compiled pair is it to 1e-12, for the laws'
    feedbacks, t before and past h, noise, a partial tick and a plant other than the controller's."""
    import casadi  # noqa: F401 - the reference is symbolic
    from model import closed_loop
    segment, tick = closed_loop.tick(mode, "ldl", var)
    ref = closed_loop.tick_reference(mode, "ldl", var)
    csegment, ctick = model.function("segment_" + var + mode), model.function("tick_" + var + mode)
    assert ctick.in_names == layouts.TICK_INPUTS and csegment.in_names == layouts.SEGMENT_INPUTS
    rng = make_rng(7)
    xs, xf = graphs.waypoints[graphs.index("b1")], graphs.waypoints[graphs.index("c1")]
    pc = model.params
    pp = model.make_params(m_body=pc[list(model.param_layout).index("m_body")] * 0.97)
    laws = [law for law in LAWS if law_variant(ControllerConfig(law=law).feedback()) == var] or list(LAWS)
    compared = 0
    for law in laws:
        fb = np.array(ControllerConfig(law=law, hold=1e-3).feedback().vector())
        ue = model.function("final_torque_" + mode)(xs, xf, 0.19, pc)
        fixed = dict(xs=xs, xf=xf, h=0.19, fb=fb, pc=pc, pp=pp, u_end=ue)
        seg_sym = np.array(segment(*(fixed[n] for n in layouts.SEGMENT_INPUTS))).ravel()
        seg_c = csegment(*(fixed[n] for n in layouts.SEGMENT_INPUTS))
        np.testing.assert_allclose(seg_c, seg_sym, rtol=1e-15, atol=1e-300)
        for k, x in enumerate(_states(graphs, rng, n=6)):
            ins = dict(fixed, x=x, t=0.19 * k / 4, dt=1e-3 if k % 3 else 4e-4, hold=1e-3,
                       w=rng.uniform(-0.05, 0.05, 5))
            want = ref(*(ins[n] for n in layouts.TICK_INPUTS if n != "seg"))
            got = tick(*(dict(ins, seg=seg_sym)[n] for n in layouts.TICK_INPUTS))
            c = ctick(*(dict(ins, seg=seg_c)[n] for n in layouts.TICK_INPUTS))
            for name, a, b, cc in zip(layouts.TICK_OUTPUTS, want, got, c):
                assert np.array_equal(np.array(a), np.array(b)), f"{var}{mode} {law} {name}"
                np.testing.assert_allclose(cc, np.array(a).reshape(np.shape(cc)), rtol=0, atol=1e-12,
                                           err_msg=f"{var}{mode} {law} {name}")
            compared += 1
    assert compared >= 6


@pytest.mark.parametrize("mode", ["L", "R"])
def test_the_final_torque_is_the_plans_torque_at_its_end_and_the_late_rule_holds_it(model, graphs, mode):
    """final_torque_<mode> (the law's and the tick's input u_end, once per segment) is inverse
    dynamics at xf with the plan's acceleration at h; past h the law with the late rule TORQUE and no
    clamp returns it as it is, before h it does not."""
    xs, xf = graphs.waypoints[graphs.index("b1")], graphs.waypoints[graphs.index("c1")]
    p, h = model.params, 0.19
    ue = model.function("final_torque_" + mode)(xs, xf, h, p)
    _, _, uh = model.trajectory(xs, xf, h, h)
    np.testing.assert_allclose(ue, model.inverse_dynamics(mode, xf[:5], xf[5:], uh), rtol=0, atol=1e-9)
    fb = np.array(Feedback(kp=400, kd=40, guard=0.9, late=LateRule.TORQUE, clamp=0.0).vector())
    law = model.function("law_" + mode)
    x = xf + 1e-3
    np.testing.assert_array_equal(law(x, xs, xf, h, h + 0.004, 1e-3, fb, p, ue), ue)
    assert np.abs(law(x, xs, xf, h, h - 0.05, 1e-3, fb, p, ue) - ue).max() > 1e-3


def test_law_variant_picks_a_specialized_law_only_for_the_feedback_it_serves():
    assert {law: law_variant(ControllerConfig(law=law).feedback()) for law in LAWS} == {
        "level1": "plain_", "tracking": "guarded_", "replan": "", "level2": "guarded_", "level3": "guarded_"}
    assert law_variant(ControllerConfig(law="level2", guard=0.0).feedback()) == ""
    assert law_variant(ControllerConfig(law="level2", late="free-ankle").feedback()) == ""
    assert law_variant(Feedback(late=LateRule.TORQUE)) == ""


def test_jstar_grid_is_jstar_for_each_duration(model, graphs):
    n = layouts.JSTAR_DURATIONS
    x = np.array(graphs.waypoints[graphs.index("b1")])
    x[5] += 0.7
    hs = np.linspace(0.08, 1.2, n)
    R = np.asarray(graphs.R)
    for mode in ("L", "R"):
        xf = np.array(graphs.waypoints[graphs.index("c1")])
        (grid,) = model.batch("jstar_grid_" + mode, xs=x, xf=xf[None], h=hs[None], R=R)
        (one,) = model.batch("jstar_" + mode, xs=x, xf=xf, h=hs, R=R)
        np.testing.assert_array_equal(grid[0], one)


def test_batch_call_equals_model_batch(model, graphs):
    xf = np.asarray(graphs.waypoints)[:6]
    x = np.array(graphs.waypoints[graphs.index("b1")])
    bc = model.batch_call("region_L", xf.shape[0], ("xf", "h"))
    h = np.linspace(0.1, 0.6, xf.shape[0])
    bc.set(xs=x, xf=xf, h=h, clearance=np.array([0.0, 0.1]), p=model.params)
    (ref,) = model.batch("region_L", xs=x, xf=xf, h=h, clearance=np.array([0.0, 0.1]))
    np.testing.assert_array_equal(bc.run()[0], ref)


def _hard_state(graphs):
    x = np.array(graphs.waypoints[graphs.index("b1")])
    x[5] += 1.2   # the graph's own edge leaves the region from here (bench.closed_loop's case)
    return x


def test_level2_early_exit_takes_the_best_feasible_of_all_candidates(model, graphs):
    rp = Replanner(model, graphs, graphs.params)
    for dv in (0.6, 1.2, -0.8):
        x = np.array(graphs.waypoints[graphs.index("b1")])
        x[5] += dv
        tt, hh, cc = rp.ranked("low", "L", x)
        k = rp.candidates
        # The reference: every candidate's margins in one batch, the first feasible in rank order.
        mg = rp.margins("L", x, rp.wp[tt[:k]], hh[:k])
        ok = np.flatnonzero(rp.feasible(mg) & np.isfinite(cc[:k]))
        choice = rp.level2("low", "L", x)
        if ok.size == 0:
            assert choice is None
            continue
        i = ok[0]
        assert (choice.target, choice.h, choice.checked) == (tt[i], hh[i], i + 1)
        np.testing.assert_array_equal(choice.margins, mg[i])
        again = rp.level2("low", "L", x, skip=(choice.target, choice.h))   # the next feasible one
        assert (again is None and ok.size == 1) or (again.target, again.h) == (tt[ok[1]], hh[ok[1]])


def test_level3_draws_and_chooses_as_the_whole_batch_check(model, graphs):
    """Level 3 checks its samples one at a time; the random stream and the choice are those of
    checking each batch at once (the earlier implementation, restated here)."""
    x = _hard_state(graphs)
    for seed in range(3):
        rp, ref = Replanner(model, graphs, graphs.params, seed=seed), Replanner(model, graphs, graphs.params, seed=seed)
        got = rp.level3("low", "L", x)
        tt, hh, _ = ref.ranked("low", "L", x)
        tt, hh = tt[:4], hh[:4]
        want, drawn = None, 0
        while drawn < ref.samples and want is None:
            n = min(ref.batch, ref.samples - drawn)
            pick = ref.rng.integers(0, tt.size, n)
            tgt = tt[pick]
            xf = ref.wp[tgt].copy()
            ordinary = ~ref.impact[tgt]
            xf[:, :5] += ordinary[:, None] * ref.rng.normal(0, 0.05, (n, 5))
            xf[:, 5:] += ref.rng.normal(0, 0.3, (n, 5))
            h = np.clip(hh[pick] * np.exp(ref.rng.normal(0, 0.2, n)), 0.05, 1.5)
            drawn += n
            ok = ref.feasible(ref.margins("L", x, xf, h))
            for i in np.flatnonzero(ok):
                if ordinary[i] or fz.impact_ok(model, "LR", xf[i, :5], xf[i, 5:], ref.params)[0]:
                    want = (int(tgt[i]), h[i], xf[i])
                    break
        if want is None:
            assert got is None
        else:
            assert (got.target, got.h) == want[:2]
            np.testing.assert_array_equal(got.xf, want[2])
        assert rp.rng.bit_generator.state == ref.rng.bit_generator.state or want is not None


@pytest.mark.parametrize("law", ["level1", "replan", "level2"])
def test_controller_step_is_the_law_on_the_segments_inputs(model, graphs, law, make_rng):
    c = runtime.Controller(model, graphs, graph="low", law=law, hold=1e-3)
    other = runtime.Controller(model, graphs, graph="low", law=law, hold=1e-3)   # shares the model
    rng = make_rng(1)
    x0 = np.array(graphs.waypoints[graphs.index("a1")])
    c.start(0.0, x0, "L", "a1")
    other.start(0.0, x0 + 0.01, "L", "a1")
    law_fn = model.function("law_L")
    for k in range(40):
        t = 0.004 * k
        x = x0 + rng.normal(0, 1e-3, 10)
        u = c.step(t, x, "L")
        other.step(t, x + 0.02, "L")   # interleaved: its own buffers
        if k == 20:
            c.params = c.params * 1.0 + 0.0   # a new parameter vector (same values) is read again
        seg = c.segment
        if seg.mode != "L":
            break
        ref = law_fn(x, seg.xs, seg.xf, seg.h, t - seg.t0, c.hold, c.fb, c.params,
                     model.function("final_torque_L")(seg.xs, seg.xf, seg.h, c.params))
        np.testing.assert_allclose(u, ref, rtol=0, atol=1e-12)


@pytest.mark.filterwarnings("ignore:overflow encountered")
def test_controller_step_refuses_bad_input_on_the_fast_path(model, graphs):
    c = runtime.Controller(model, graphs, graph="low", hold=1e-3)
    x = np.array(graphs.waypoints[graphs.index("a1")])
    c.step(0.0, x, "L")
    bad = x.copy()
    bad[3] = np.nan
    with pytest.raises(runtime.InputError, match="entries \\[3\\]"):
        c.step(0.001, bad, "L")
    with pytest.raises(runtime.InputError, match="finite number"):
        c.step(float("nan"), x, "L")
    with pytest.raises(runtime.InputError, match="shape"):
        c.step(0.001, x[:5], "L")
    for k, v in ((0, np.inf), (5, -np.inf)):
        inf = x.copy()
        inf[k] = v
        with pytest.raises(runtime.InputError, match=f"entries \\[{k}\\]"):
            c.step(0.001, inf, "L")
    big = x.copy()
    big[0] = 1e200    # finite, though x.x would overflow
    c.step(0.001, big, "L")
    big[:2] = 1.7e308   # finite, though their sum overflows: the slow check lets it through
    c.step(0.002, big, "L")


def test_batch_first_stops_at_the_first_row_within_the_bounds(model, graphs):
    """gbmpc_map_until: strict and non-strict lower bounds, upper bounds, NaN never within, a start."""
    W = np.asarray(graphs.waypoints)
    x = np.array(graphs.waypoints[graphs.index("b1")])
    n = 8
    bc = model.batch_call("region_L", n, ("xf", "h"))
    h = np.linspace(0.1, 0.8, n)
    bc.set(xs=x, xf=W[:n], h=h, clearance=np.array([0.0, 0.1]), p=model.params)
    mg = bc.run()[0].copy()
    col = layouts.EDGE_MARGINS.lambda_y_min
    inf = np.inf
    for thresh in np.sort(mg[:, col])[[0, 3, -1]]:
        for strict in (0, 1):
            lo = np.full(4, -inf)
            lo[col] = thresh
            st = np.zeros(4, int)
            st[col] = strict
            bc.until("margins", lo, st, np.full(4, inf))
            ok = (mg[:, col] > thresh) if strict else (mg[:, col] >= thresh)
            ok &= ~np.isnan(mg).any(1)   # NaN is never within
            want = int(np.argmax(ok)) if ok.any() else n
            assert bc.first() == want
            later = np.flatnonzero(ok[3:])
            assert bc.first(start=3) == (3 + later[0] if later.size else n)
    bc.until("margins", np.full(4, -inf), np.zeros(4, int), np.full(4, -inf))   # nothing is within
    assert bc.first() == n


@pytest.mark.parametrize("mode", ["L", "R"])
def test_point_by_point_check_decides_as_the_region_margins(model, graphs, mode, make_rng):
    """gbmpc_region_first leaves a candidate at its first point outside the limits; over random
    candidates (many infeasible, some feasible, some with a foot on the ground at an end) its first
    feasible row is the first row that feasible(region margins) accepts."""
    rp = Replanner(model, graphs, graphs.params)
    rng = make_rng(7)
    W = np.asarray(graphs.waypoints)
    mine = rp.targets[mode]
    hits = 0
    for trial in range(40):
        x = W[rng.choice(mine)] + np.r_[rng.normal(0, 0.01, 5), rng.normal(0, 0.3 * (trial % 3), 5)]
        n = rp.candidates
        xf = W[rng.choice(mine, n)]
        h = rng.uniform(0.05, 0.9, n)
        ok = rp.feasible(rp.margins(mode, x, xf, h))
        got = rp._first(rp_mode(mode), x, xf, h)
        if ok.any():
            i = int(np.argmax(ok))
            hits += 1
            assert got is not None and got[0] == i
            np.testing.assert_array_equal(got[1], rp.margins(mode, x, xf[i], h[i])[0])
        else:
            assert got is None
    assert hits > 0   # the construction reaches feasible candidates too


def rp_mode(mode):
    from runtime.core.modes import Mode
    return Mode(mode)


# ---- Controller.step's fast path and the estimator's compiled linearization ----------------------
def _replay(model, graphs, run, law, fast=True, idle=None, setup=None, **options):
    """Controller.step over the states of a run: the torques (K, 5) and the controller. idle: (budget,
    every): Controller.idle(budget) after every every-th step; setup: called with the controller
    before its first step."""
    c = runtime.Controller(model, graphs, law=law, hold=run.settings["dt"], **options)
    c.fast = fast
    if setup is not None:
        setup(c)
    c.start(0.0, run.x[0], "L", run.segments[0].source)
    switches = {p.start: p.graph for p in run.phases[1:]}
    u = np.empty((len(run.t), 5))
    for k in range(len(run.t)):
        for s0 in [s0 for s0 in switches if s0 <= run.t[k]]:
            c.set_graph(switches.pop(s0))
        u[k] = c.step(run.t[k], run.x[k], run.mode[k])
        if idle is not None and k % idle[1] == 0:
            c.idle(idle[0])
    return u, c


@pytest.mark.parametrize("law,error", [("level1", 0.0), ("replan", 0.0), ("level2", 0.03), ("level3", 0.03)])
def test_controller_step_fast_path_gives_the_general_paths_torques(model, graphs, law, error, monkeypatch):
    """The same run replayed through step's fast path (bound law, cached times, the estimator's
    linearizations queued and run on quiet steps, at two budgets) and its general path (every check, the
    law with all inputs, linearizations at once): the same torques, history and estimate, bit for bit."""
    run = runtime.simulate(model=model, graphs=graphs, law=law, model_error=error, seed=2)
    ref, cref = _replay(model, graphs, run, law, fast=False)
    for budget in (0.0, 1.0):   # one job per quiet step; everything at once
        monkeypatch.setattr(controller_module, "WORK_BUDGET", budget)
        u, c = _replay(model, graphs, run, law)
        np.testing.assert_array_equal(u, ref)
        assert c.history == cref.history
        np.testing.assert_array_equal(c.params, cref.params)
        if c.estimator is not None:
            for a, b in zip(c.estimator.information(), cref.estimator.information()):
                np.testing.assert_array_equal(a, b)


def _reference_rows(est, slots, step=1e-6):
    """Each sample's [H_i | b_i] and squared residual from central differences of the compiled
    inverse dynamics (numpy): the Gauss-Newton normal equations of the residual in theta."""
    n, p0 = est.idx.size, est.params()
    HB, sq = np.zeros((slots.size, n, n + 1)), np.zeros(slots.size)
    for i, s in enumerate(slots):
        name = ("inverse_dynamics_L", "inverse_dynamics_R")[est._md[s]]
        P = np.repeat(p0[None], 2 * n + 1, axis=0)
        d = est.nominal[est.idx] * step
        P[1 + np.arange(n), est.idx] += d
        P[1 + n + np.arange(n), est.idx] -= d
        (uid, _) = est.m.batch(name, check=False, q=est._q[s], v=est._v[s], u_hat=est._a[s], p=P)
        J = ((uid[1:n + 1] - uid[n + 1:]) / (2 * step)).T / est.scale          # (5, n)
        r0 = (uid[0] - est._u[s]) / est.scale
        if not (np.isfinite(J).all() and np.isfinite(r0).all()):
            continue   # a sample that is not finite weighs nothing
        HB[i, :, :n], HB[i, :, n] = J.T @ J, J.T @ (J @ est.theta - r0)
        sq[i] = ((uid[0] - est._u[s])**2).sum()
    return HB, sq


@pytest.fixture(scope="module")
def error_run(model, graphs):
    return runtime.simulate(model=model, graphs=graphs, law="level2", model_error=0.05, seed=3)


def test_compiled_normal_equations_are_those_of_inverse_dynamics(model, graphs, error_run, make_rng):
    """The C linearization (normal_rows_<mode> through gbmpc_normal_update) against central differences
    of the compiled inverse dynamics, both modes, a theta away from zero, a sample that is not finite,
    a slot listed twice; the running sum stays the sum of the stored contributions."""
    r, rng = error_run, make_rng(3)
    est = Estimator(model, graphs.params)
    est.add(r.t[:3000], r.x[:3000], r.u[:3000], r.mode[:3000])
    est.estimate()
    assert (est.theta != 0).any()
    kinds = set()
    for trial in range(4):
        slots = rng.choice(est._n, size=12, replace=False)
        if trial == 2:
            est._q[slots[0], 1] = np.nan
        if trial == 3:
            slots = np.r_[slots, slots[:2]]
        kinds |= set(est._md[slots].tolist())
        est._slots[:slots.size] = slots
        est._update(0, None, slots.size)
        ref, sq = _reference_rows(est, slots)
        scale = np.abs(ref).max()
        np.testing.assert_allclose(est._HBi[slots], ref, rtol=0, atol=1e-6 * scale, err_msg=f"trial {trial}")
        np.testing.assert_allclose(est._sqi[slots], sq, rtol=1e-12, atol=1e-12)
        if trial == 2:
            assert not est._HBi[slots[0]].any() and est._sqi[slots[0]] == 0
        np.testing.assert_allclose(est._HB, est._HBi[:est._n].sum(0), rtol=0, atol=1e-9 * np.abs(est._HB).max())
    assert kinds == {0, 1}


def test_spread_estimator_estimates_as_the_one_at_once(model, graphs, error_run, make_rng):
    """observe with the linearizations queued and advanced by work() at random budgets (often none
    at all between chunks), against observe linearizing at once: the same estimates, bit for bit."""
    r, rng = error_run, make_rng(5)
    spread, once = Estimator(model, graphs.params), Estimator(model, graphs.params)
    spread.spread = True
    queued = 0
    for k in range(len(r.t)):
        for est in (spread, once):
            est.observe(r.t[k], r.x[k], r.u[k], r.mode[k])
        queued = max(queued, len(spread._jobs))
        if rng.random() < 0.5:
            spread.work(float(rng.choice([0.0, 2e-5, 1.0])))
        if k % 701 == 700:
            np.testing.assert_array_equal(spread.estimate(), once.estimate())
    assert queued > 1   # jobs did wait in the queue
    for x, y in zip(spread.information(), once.information()):
        np.testing.assert_array_equal(x, y)
    assert spread.n_samples == once.n_samples and spread.residual_rms() == once.residual_rms()


@pytest.mark.parametrize("mode", ["L", "R"])
def test_check_margins_is_margins_and_feasible(model, graphs, mode, make_rng):
    rp = Replanner(model, graphs, graphs.params)
    rng = make_rng(11)
    W = np.asarray(graphs.waypoints)
    E, modes = graphs.edges, np.asarray(graphs.modes)
    edges = np.flatnonzero(modes[np.asarray(E.source)] == mode)   # the graph's own: mostly feasible
    seen = set()
    for trial in range(30):
        e = edges[rng.integers(edges.size)]
        x = W[E.source[e]] + np.r_[rng.normal(0, 0.01, 5), rng.normal(0, 0.4 * (trial % 3), 5)]
        xf, h = W[E.target[e]], float(E.duration[e])
        ok, mg = rp.check_margins(mode, x, xf, h)
        ref = rp.margins(mode, x, xf, h)
        np.testing.assert_array_equal(mg, ref)
        assert ok == rp.feasible(ref)[0]
        seen.add(ok)
    assert seen == {True, False}


def test_rankings_on_corrected_targets_reuse_the_prebuilt_batches_with_the_same_numbers(model, graphs):
    """Corrected targets (an adopted estimate with unequal legs) write the prebuilt J* and feet
    batches again instead of building them: the ranking is the one of batches built afresh."""
    from runtime.core.targets import corrected_waypoints
    apart = model.make_params(l_thigh_l=0.42, l_shank_l=0.41, l_thigh_r=0.395)
    wp = corrected_waypoints(model, graphs, apart, joints="symmetric")
    x = _hard_state(graphs)
    reused = Replanner(model, graphs, graphs.params)
    before = reused.ranked("low", "L", x)
    built = {m: reused._pairs[m][3][3] for m in ("L", "R")}
    reused.set_params(apart, wp)
    fresh = Replanner(model, graphs, graphs.params)
    fresh.set_params(apart, wp)
    fresh._pairs.clear()
    fresh._feet_batches.clear()
    got, want = reused.ranked("low", "L", x), fresh.ranked("low", "L", x)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)
    assert any(not np.array_equal(a, b) for a, b in zip(got, before))   # the targets did move
    assert reused._pairs["L"][3][3] is built["L"]   # and the batch was kept


def test_a_replanner_takes_the_prebuilt_parts_of_one_gone_with_the_same_numbers(model, graphs):
    """A replanner that goes gives back its bound calls, buffers and prebuilt batches (_Prebuilt) as
    soon as nothing holds it, and the next one of its kind takes them, even after the one before ran
    on other parameters, corrected targets and other limits: its rankings, checks, level-2 and
    level-3 choices are those of a replanner built afresh."""
    from runtime.core import replanning
    from runtime.core.targets import corrected_waypoints
    apart = model.make_params(l_thigh_l=0.42, l_shank_l=0.41, l_thigh_r=0.395)
    xs = [_hard_state(graphs)]
    for dv in (0.6, 1.2, -0.8):
        x = np.array(graphs.waypoints[graphs.index("b1")])
        x[5] += dv
        xs.append(x)
    xc = np.array(graphs.waypoints[graphs.index("c1")])

    def answers(rp):
        out = []
        for x in xs:
            out.append(rp.ranked("low", "L", x))
            ok, mg = rp.check_margins("L", x, xc, 0.19)
            # on the replanner's own limits' clearance, whatever the parts held before
            ref = model.function("region_L")(x, xc, 0.19, np.array(rp.limits.clearance), rp.params)
            assert np.array_equal(mg[0], ref)
            out.append((ok, mg))
            with rp.searching():
                for c in (rp.level2("low", "L", x), rp.level3("low", "L", x)):
                    out.append(None if c is None else (c.target, c.h, c.checked, c.margins))
        return out

    def same(got, want):
        for a, b in zip(got, want):
            if a is None or b is None:
                assert a is b
                continue
            for u, v in zip(a, b):
                assert np.array_equal(np.asarray(u), np.asarray(v))

    other = dataclasses.replace(replanning.default_limits(graphs, apart), clearance_min=0.01, clearance_ramp=0.05)
    kinds = {"between": dict(params=apart, limits=other, seed=2), "taken": dict(params=graphs.params, seed=1)}
    want = {}
    for name, kw in kinds.items():   # each built afresh
        replanning._PREBUILT.clear(model)
        want[name] = answers(Replanner(model, graphs, **kw))
    replanning._PREBUILT.clear(model)
    gone = Replanner(model, graphs, graphs.params, seed=1)
    pre = gone._check
    gone.set_params(apart, corrected_waypoints(model, graphs, apart, joints="symmetric"))
    answers(gone)
    del gone
    for name, kw in kinds.items():   # each on the parts of the ones gone before it
        rp = Replanner(model, graphs, **kw)
        assert rp._check is pre
        same(answers(rp), want[name])
        if name == "between":
            del rp
    taken = rp
    alive = Replanner(model, graphs, graphs.params)   # while `taken` lives, its parts are its own
    assert alive._check is not taken._check


def test_prepare_builds_ahead_and_changes_no_number(model, graphs):
    r = runtime.simulate(model=model, graphs=graphs, model_error=0.03, seed=1)
    us = []
    for ready in (False, True):
        c = runtime.Controller(model, graphs, hold=r.settings["dt"])
        c.start(0.0, r.x[0], "L", r.segments[0].source)
        if ready:
            c.prepare()
            # the bound law and the landing scan's buffers, for the measurements LANDING_LOOKBACK keeps
            assert c._bound_law is not None and c._scan[0].shape[0] >= 13
        sw = {p.start: p.graph for p in r.phases[1:]}
        u = []
        for k in range(len(r.t)):
            for s0 in [s0 for s0 in sw if s0 <= r.t[k]]:
                c.set_graph(sw.pop(s0))
            u.append(c.step(r.t[k], r.x[k], r.mode[k]).copy())
        us.append(np.array(u))
    np.testing.assert_array_equal(us[0], us[1])


def _landing_records(model, graphs, seed):
    """The controller's remembered measurements just before each landing of a +-3 % run."""
    r = runtime.simulate(model=model, graphs=graphs, model_error=0.03, seed=seed)
    c = runtime.Controller(model, graphs, hold=r.settings["dt"])
    c.start(0.0, r.x[0], "L", r.segments[0].source)
    sw = {p.start: p.graph for p in r.phases[1:]}
    out = []
    for k in range(len(r.t)):
        for s0 in [s0 for s0 in sw if s0 <= r.t[k]]:
            c.set_graph(sw.pop(s0))
        if r.mode[k] != c.segment.mode:
            out.append((c, list(c._recent), float(r.t[k])))
        c.step(r.t[k], r.x[k], r.mode[k])
    return out


def test_landing_scan_in_c_is_the_numpy_scan(model, graphs):
    """pre_impact's one-segment C scan gives the numpy scan's tick and acceleration bit for bit: on every
    landing of two model-error runs (a rigid plant: no jump before the impact), and on records with a
    planted jump, a NaN velocity and a repeated time."""
    cases = _landing_records(model, graphs, seed=1) + _landing_records(model, graphs, seed=2)
    assert len(cases) >= 16
    for c, rec, t in cases:
        c._recent = rec
        if rec[0][2] is not rec[-1][2]:
            continue
        tp, xp, a = c.pre_impact(t)
        i, A = c.impact_scan(rec)
        assert (tp, xp is rec[i][1]) == (rec[i][0], True)
        np.testing.assert_array_equal(a, A[i])
    c, rec, t = cases[len(cases) // 2]
    seg = rec[0][2]
    for plant in ("jump", "nan", "same time"):
        planted = [(tk, x.copy(), s) for tk, x, s in rec]
        k = len(planted) // 2
        if plant == "jump":
            planted[k][1][7] += 1.0                       # 1 rad/s in a tick: far over LANDING_JUMP
        elif plant == "nan":   # a NaN entry hides the pair's jump in another (numpy's max is NaN)
            planted[k][1][6] = np.nan
            planted[k][1][7] += 1.0
        else:
            planted[k] = (planted[k - 1][0], planted[k][1], seg)
        c._recent = planted
        tp, xp, a = c.pre_impact(t)
        i, A = c.impact_scan(planted)
        assert tp == planted[i][0] and xp is planted[i][1]
        np.testing.assert_array_equal(a, A[i])
        assert i == {"jump": k - 1, "nan": len(planted) - 1}.get(plant, i)


def test_one_search_shares_one_ranking(model, graphs):
    """Within Replanner.searching() level 2 and 3 from one state rank once; outside, each call ranks."""
    rp = Replanner(model, graphs, graphs.params)
    x = np.array(graphs.waypoints[graphs.index("b1")])
    x[5] += 1.2
    with rp.searching():
        first = rp.ranked("low", "L", x)
        assert rp.ranked("low", "L", x) is first
        assert rp.ranked("low", "L", x + 1e-9) is not first   # another state: ranked again
    again = rp.ranked("low", "L", x)
    assert again is not first and rp.ranked("low", "L", x) is not again
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)


def test_idle_takes_the_background_work_out_of_step_with_the_same_numbers(model, graphs):
    """A loop that calls Controller.idle() after its steps (every step, one job each; or every 50th, the
    rest waiting for the next waypoint's estimate) gets the torques, history and estimate of step
    alone, bit for bit; once idle has been called, a quiet step only queues work."""
    run = runtime.simulate(model=model, graphs=graphs, law="level2", model_error=0.03, seed=2)
    ref, cref = _replay(model, graphs, run, "level2")
    for idle in ((0.0, 1), (1.0, 50)):
        u, c = _replay(model, graphs, run, "level2", idle=idle)
        np.testing.assert_array_equal(u, ref)
        assert c.history == cref.history
        for a, b in zip(c.estimator.information(), cref.estimator.information()):
            np.testing.assert_array_equal(a, b)
    c = runtime.Controller(model, graphs, law="level2", hold=run.settings["dt"])
    queued = []
    for k in range(200):   # standing: quiet steps only, a job queued every few
        c.step(run.t[k], run.x[k], run.mode[k])
        if k == 100:
            assert c.idle(1.0) and not c.estimator._jobs
        queued.append(len(c.estimator._jobs))
    assert max(queued[:100]) <= 1 < queued[-1] and queued[101:] == sorted(queued[101:])
    assert runtime.Controller(model, graphs, law="level1").idle()   # no estimator: nothing to do


def _assert_same_run(r0, s0, r1, s1):
    """Two simulator runs (results r, simulators s) are the same: every logged array bit for bit, the
    events, segments, waypoint visits, phases and failure, and the controller's history."""
    for f in ("t", "x", "u", "lam", "margins", "mode", "hip", "ankles"):
        assert np.array_equal(np.asarray(getattr(r0, f)), np.asarray(getattr(r1, f))), f
    for f in ("events", "segments", "waypoints", "phases"):
        assert repr(getattr(r0, f)) == repr(getattr(r1, f)), f
    assert repr(r0.failure) == repr(r1.failure) and r0.success == r1.success
    assert s0.ctrl.history == s1.ctrl.history


_ONE_CALL_CASES = {
    "level2": dict(law="level2"),
    "level2-model-error": dict(law="level2", model_error=0.03, seed=1),
    "level3-noise": dict(law="level3", noise=0.05, seed=4),
    "level2-push": dict(law="level2", pushes=(runtime.Push(2.0, 15.0),), noise=0.01, seed=2),
    "level2-fall": dict(law="level2", model_error=0.10, model_error_legs="apart", friction_limit=0.25, seed=0),
    "replan": dict(law="replan", noise=0.02, seed=3),
    # the hand-over at ordinary targets in the call (loop.Handover)
    "level1": dict(law="level1"),
    "level1-model-error-apart": dict(law="level1", model_error=0.02, model_error_legs="apart", seed=3),
    "tracking-push": dict(law="tracking", pushes=(runtime.Push(1.1, 6.0),)),
    "tracking-late": dict(law="tracking", model_error=0.03, seed=0),   # every landing after its planned time
    "level1-max-time": dict(law="level1", max_time=2.5),
    "level1-500Hz": dict(law="level1", dt=2e-3),
}


@pytest.mark.parametrize("case", sorted(_ONE_CALL_CASES))
def test_chunks_in_one_call_give_the_chunk_at_a_time_run(model, graphs, case, monkeypatch):
    """Simulator._chunk's one C call (the estimator's block, the region check at the chunk's end and
    the chunks after checks that pass: codegen/batch.c gbmpc_chunk) against a chunk at a time
    (TickLoop.run_checked, the rows' times in numpy) with the estimator fed by the log's listener
    and the checks in Python: the same run, bit for bit."""
    from runtime.sim import loop
    from runtime.sim.simulator import Simulator, prepare, sim_config

    calls = []
    run_chunk, run_checked = loop.TickLoop.run_chunk, loop.TickLoop.run_checked

    def counted(self, *a, **kw):
        calls.append(kw.get("check", a[13] if len(a) > 13 else None) is not None)
        return run_chunk(self, *a, **kw)

    def counted_checked(self, *a, **kw):
        calls.append(False)
        return run_checked(self, *a, **kw)

    monkeypatch.setattr(loop.TickLoop, "run_chunk", counted)
    monkeypatch.setattr(loop.TickLoop, "run_checked", counted_checked)
    runs = {}
    for one_call in (False, True):
        monkeypatch.setattr(Simulator, "ONE_CALL", one_call)
        calls.clear()
        m, g, sc = prepare(model, graphs, None, sim_config(**_ONE_CALL_CASES[case]))
        sim = Simulator(m, g, sc, sim_config(**_ONE_CALL_CASES[case]))
        runs[one_call] = (sim.run(), sim, len(calls), sum(calls))
    (r0, s0, n0, _), (r1, s1, n1, checked) = runs[False], runs[True]
    _assert_same_run(r0, s0, r1, s1)
    assert s0.rng.bit_generator.state == s1.rng.bit_generator.state   # the same draws, no more
    rp0, rp1 = s0.ctrl.replanner, s1.ctrl.replanner
    if rp0 is not None:
        assert rp0.stats == rp1.stats and rp0.stats["checks"] > 0
        assert checked > 0   # the region check went into the call
    e0, e1 = s0.ctrl.estimator, s1.ctrl.estimator
    if e0 is not None:
        assert e0.n_samples == e1.n_samples > 0
        assert np.array_equal(e0.theta, e1.theta) and np.array_equal(e0.information()[0], e1.information()[0])
    if case in ("level2", "level2-model-error", "level3-noise"):
        # the checks that pass no longer end a call: several chunks in each
        assert n1 < n0 / 3, (n0, n1)
    if case.startswith(("level1", "tracking")):
        # arrivals at ordinary targets no longer end a call
        assert n1 < 0.8 * n0, (n0, n1)


def _hand_over_off_and_on(model, graphs, scenario, cfg, monkeypatch, flag="HANDOVER"):
    """The same run with Simulator's `flag` off (HANDOVER: every arrival in Python; LANDINGS: every
    landing) and on, asserted the same bit for bit: the second run's (result, simulator) and the
    count of arrivals at ordinary targets the chunk's call made in each (with flag LANDINGS, of
    landings)."""
    from runtime.sim import loop
    from runtime.sim.simulator import Simulator, prepare

    kind = loop.Handover.LANDING if flag == "LANDINGS" else loop.Handover.ARRIVAL
    made = []
    arrivals = loop.Handover.arrivals

    def counted(self):
        out = arrivals.fget(self)
        made.append(int((out[2] == kind).sum()))
        return out

    monkeypatch.setattr(loop.Handover, "arrivals", property(counted))
    runs = {}
    for on in (False, True):
        monkeypatch.setattr(Simulator, flag, on)
        made.clear()
        m, g, sc = prepare(model, graphs, scenario, cfg)
        sim = Simulator(m, g, sc, cfg)
        runs[on] = (sim.run(), sim, sum(made))
    (r0, s0, n0), (r1, s1, n1) = runs[False], runs[True]
    _assert_same_run(r0, s0, r1, s1)
    return r1, s1, n0, n1


@pytest.mark.parametrize("case", ["level1", "tracking-push", "level1-max-time", "tracking-late"])
def test_hand_overs_in_the_call_are_the_arrivals_made_in_python(model, graphs, case, monkeypatch):
    """Simulator.HANDOVER (codegen/batch.c gbmpc_handovers): the controller's arrivals at ordinary
    targets made in the chunk's C call against the same run with every arrival in Python: the same
    run bit for bit, the same controller history and segments, and the call made most of them."""
    from runtime.sim.simulator import sim_config

    _, s1, n0, n1 = _hand_over_off_and_on(model, graphs, None, sim_config(**_ONE_CALL_CASES[case]), monkeypatch)
    arrived = sum(h == "arrive" for _, _, h in s1.ctrl.history)
    assert n0 == 0 and 0 < n1 <= arrived
    if case == "level1":
        assert n1 >= 0.5 * arrived, (n1, arrived)   # the walking phases' arrivals: in the call


@pytest.mark.parametrize("case", ["level1", "tracking-push", "level1-max-time", "tracking-late", "level1-500Hz",
                                  "level1-model-error-apart"])
def test_landings_in_the_call_are_the_landings_made_in_python(model, graphs, case, monkeypatch):
    """Simulator.LANDINGS (codegen/batch.c gbmpc_landing): the planned landings located, checked and
    made in the chunk's C call (the next phase begun at one that ends a walking phase), the late
    stretch of an impact edge there too, and the call going on in the other stance's loop, against
    the same run with every landing in Python: the same run bit for bit (rows, events, segments,
    visits, phases, controller history), and in a nominal run every landing in the call."""
    from runtime.sim.simulator import sim_config

    r1, s1, n0, n1 = _hand_over_off_and_on(model, graphs, None, sim_config(**_ONE_CALL_CASES[case]), monkeypatch,
                                           "LANDINGS")
    landed = len(r1.events)
    assert n0 == 0 and n1 <= landed
    if case in ("level1", "level1-500Hz", "tracking-late"):
        assert r1.success and n1 == landed > 0, (n1, landed)
    elif case != "level1-model-error-apart":
        assert n1 > 0


@pytest.mark.parametrize("limit", [7, 64])
@pytest.mark.parametrize("law", ["level1", "tracking"])
def test_a_long_walk_in_the_call_keeps_to_its_limits(model, graphs, law, limit, monkeypatch):
    """60 landings and as many arrivals: each call stops where its records (loop.Handover.
    MAX_ARRIVALS, lowered to 7 here) or the log's room end, and the next goes on, across the phase
    switches; the same run bit for bit as every arrival and landing in Python."""
    from runtime.sim import loop
    from runtime.sim.scenario import Phase, Scenario
    from runtime.sim.simulator import sim_config

    sc = Scenario((Phase("stand", rest=0.3), Phase("low", strides=30), Phase("high", strides=25),
                   Phase("low", strides=5), Phase("stand", rest=0.5)), start="a0", name="long")
    per_call = []
    arrivals = loop.Handover.arrivals

    def counted(self):
        out = arrivals.fget(self)
        per_call.append(len(out[0]))
        return out

    monkeypatch.setattr(loop.Handover, "arrivals", property(counted))
    monkeypatch.setattr(loop.Handover, "MAX_ARRIVALS", limit)
    r1, s1, n0, n1 = _hand_over_off_and_on(model, graphs, sc, sim_config(law=law), monkeypatch)
    assert r1.success and len(r1.events) == 60 and n0 == 0 and n1 > 0
    calls = [n for n in per_call if n]
    assert len(calls) >= 3 and max(calls) <= limit and (limit == 64 or calls.count(limit) >= 10), calls


def _rest_scenarios():
    from runtime.sim.scenario import Phase, Scenario
    return {
        # many stand self-loops in the call, each phase's rest completed in Python
        "long-rest": Scenario((Phase("stand", rest=1.5), Phase("low", strides=3), Phase("stand", rest=0.8)),
                              start="a0", name="long-rest"),
        # the last phase's settle time runs out at an arrival the call leaves to Python
        "unsettled": Scenario((Phase("stand", rest=0.3), Phase("low", strides=4),
                               Phase("stand", rest=0.54, settle=0.2)), start="a0", name="unsettled"),
        "unsettled-high": Scenario((Phase("stand", rest=0.3), Phase("high", strides=4),
                                    Phase("stand", rest=0.54, settle=0.9)), start="a0", name="unsettled-high"),
        "rest-zero": Scenario((Phase("stand", rest=0.0), Phase("low", strides=2), Phase("stand", rest=0.0)),
                              start="a0", name="rest-zero"),
    }


@pytest.mark.parametrize("law", ["level1", "tracking"])
@pytest.mark.parametrize("case", ["long-rest", "unsettled", "unsettled-high", "rest-zero"])
def test_hand_overs_in_a_rest_phase_keep_its_clock(model, graphs, case, law, monkeypatch):
    """In a phase that rests, the call hands over at the self-loops and the other arrivals too, and
    stops where Simulator._arrival ends the phase (the rest complete) or the run (the settle time
    past): the same run as every arrival in Python, bit for bit, with more arrivals in the call."""
    from runtime.sim.result import FailureKind
    from runtime.sim.simulator import sim_config

    scenario = _rest_scenarios()[case]
    r1, s1, n0, n1 = _hand_over_off_and_on(model, graphs, scenario, sim_config(law=law), monkeypatch)
    hist = s1.ctrl.history
    arrived = sum(h == "arrive" for _, _, h in hist)
    rests = sum(1 for (_, a, h), (_, b, _) in zip(hist, hist[1:]) if h == "arrive" and a == b)
    assert n0 == 0 and 0 < n1 <= arrived
    # Python makes only the arrivals that end a phase or the run (one per rest phase at most)
    assert n1 >= arrived - len(scenario.phases), (n1, arrived)
    if case.startswith("unsettled"):
        assert not r1.success and r1.failure.kind == FailureKind.UNSETTLED, r1.failure
    else:
        assert r1.success and (rests > 0) == (case != "rest-zero"), rests   # rest 0: no self-loop


def test_level3_draws_ahead_the_numbers_it_would_draw_itself(model, graphs):
    """Replanner.draw_ahead (Controller.step's quiet ticks): every level-3 call takes the samples of a
    replanner that never draws ahead, whether it found one in its first batch (a batch left ahead),
    in its second, none, or samples otherwise than what was drawn ahead (n_best, a sigma: the
    generator put back first)."""
    base = np.array(graphs.waypoints[graphs.index("b1")])
    calls = [(0.4, {}), (0.8, {}), (1.2, {}), (0.4, {}), (0.4, {"n_best": 2}), (1.2, {"sigma_h": 0.1}),
             (0.8, {}), (0.4, {}), (1.2, {}), (0.8, {"n_best": 3})]
    for seed in (0, 1):
        rp, ref = (Replanner(model, graphs, graphs.params, seed=seed) for _ in range(2))
        rp.draws_ahead = True
        seen = set()
        for dv, kw in calls:
            if rp.ahead_wanted:
                rp.draw_ahead()
            x = base.copy()
            x[5] += dv
            got, want = rp.level3("low", "L", x, **kw), ref.level3("low", "L", x, **kw)
            assert (got is None) == (want is None)
            if want is not None:
                assert (got.target, got.h, got.checked) == (want.target, want.h, want.checked)
                np.testing.assert_array_equal(got.xf, want.xf)
            seen.add("none" if want is None else "first batch" if want.checked <= ref.batch else "later batch")
        assert seen == {"none", "first batch", "later batch"}
        # the last call sampled otherwise: the generator was put back and drew as the reference's did
        assert rp.rng.bit_generator.state == ref.rng.bit_generator.state


def test_controller_step_with_level3_draws_ahead_is_the_step_without(model, graphs):
    """A level-3 controller's quiet steps draw its searches' numbers ahead; the torques and choices of
    a run's replay are those of a controller that never does."""
    r = runtime.simulate(model=model, graphs=graphs, law="level3", model_error=0.03, seed=1)
    outs = []
    for ahead in (True, False):
        us, c = _replay(model, graphs, r, "level3", setup=lambda c: setattr(c.replanner, "draws_ahead", ahead))
        outs.append((us, c.history, c.replanner.stats))
    assert outs[0][2]["level3"] + outs[0][2]["failed"] >= 2   # level 3 searched in the replay
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    assert outs[0][1] == outs[1][1]


def test_a_search_resumed_at_a_later_tick_keeps_its_ranking(model, graphs):
    """Replanner.searching(resume=True) (a search spread over ticks) goes on with the last context's
    ranking; a new context ranks again, to the same numbers."""
    rp = Replanner(model, graphs, graphs.params)
    x = _hard_state(graphs)
    with rp.searching():
        first = rp.ranked("low", "L", x)
    with rp.searching(resume=True):
        assert rp.ranked("low", "L", x) is first
    with rp.searching():
        again = rp.ranked("low", "L", x)
    assert again is not first
    for a, b in zip(again, first):
        np.testing.assert_array_equal(a, b)
