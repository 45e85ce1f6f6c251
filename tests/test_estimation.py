"""Online identification (runtime/estimation.py) and its use by the controller (runtime/adaptation.py),
and the target correction (runtime/targets.py)."""
from __future__ import annotations

import numpy as np
import pytest

import runtime
from runtime.core.estimation import Estimator
from runtime.core.errors import InputError
from runtime.core.targets import LEGS_DEADBAND, ankle_offset, corrected_waypoints, ground_gap, legs_averaged


@pytest.fixture(scope="module")
def wrong(model):
    """A plant with known wrong parameters: every mass and length off by 2.5-5 %, the legs apart."""
    return model.make_params(m_body=21.0, l_body=0.48, m_thigh_l=10.4, m_thigh_r=9.6, m_shank_l=9.6,
                             m_shank_r=10.5, l_thigh_l=0.412, l_thigh_r=0.39, l_shank_l=0.388, l_shank_r=0.41)


@pytest.fixture(scope="module")
def open_loop_run(model, graphs, wrong):
    """Measurements of that plant under the nominal controller (no estimation in the loop)."""
    return runtime.simulate(model=model, graphs=graphs, plant_params=wrong, scenario=runtime.Scenario(
        (runtime.Phase("stand", rest=0.54), runtime.Phase("low", strides=4), runtime.Phase("stand", rest=0.54))),
        controller_options={"estimate": False}, max_time=4.0)


def _rel(p, ref, est):
    return np.abs(p[est.idx] - ref[est.idx]) / ref[est.idx]


def test_converges_to_the_plants_parameters(model, graphs, wrong, open_loop_run):
    r = open_loop_run
    assert r.t[-1] > 2.0 and len(r.events) >= 2      # standing and a few steps (it need not finish)
    est = Estimator(model, graphs.params)
    # Fed as a robot would feed it: rows in time order, in pieces.
    for a in range(0, len(r.t), 97):
        est.add(r.t[a:a + 97], r.x[a:a + 97], r.u[a:a + 97], r.mode[a:a + 97])
    p = est.estimate()
    assert _rel(graphs.params, wrong, est).max() > 0.03        # the nominal model is far off
    assert _rel(p, wrong, est).max() < 0.01                   # the estimate within 1 % (0.59 % measured)
    assert np.array_equal(p[~np.isin(np.arange(p.size), est.idx)],
                          graphs.params[~np.isin(np.arange(p.size), est.idx)])   # sole and g nominal
    assert est.n_samples > 500


def test_per_tick_observations_give_the_same_estimate(model, graphs, wrong, open_loop_run):
    r = open_loop_run
    k = np.searchsorted(r.t, 2.0)
    a, b = Estimator(model, graphs.params), Estimator(model, graphs.params)
    a.add(r.t[:k], r.x[:k], r.u[:k], r.mode[:k])
    for i in range(k):
        b.observe(r.t[i], r.x[i], r.u[i], r.mode[i])
    assert np.allclose(a.estimate(), b.estimate(), rtol=1e-3)


def test_the_closed_loop_runs_on_the_estimate(model, graphs, wrong):
    r = runtime.simulate(model=model, graphs=graphs, plant_params=wrong)
    assert r.success
    est_idx = Estimator(model, graphs.params)
    assert _rel(r.params_controller, wrong, est_idx).max() < 0.01


def test_a_nominal_plant_keeps_the_nominal_model(model, graphs):
    r = runtime.simulate(model=model, graphs=graphs)
    assert np.array_equal(r.params_controller, graphs.params)
    speeds = [p.steady_speed for p in r.phases[1:4]]
    assert np.allclose(speeds, [0.5, 0.8, 0.5], atol=5e-5)


def test_samples_are_the_pairs_of_one_mode_in_time_order(model, graphs, open_loop_run):
    """add's samples (pairs formed in C) against the pairs written out here: consecutive rows in one
    mode, DT_MIN..DT_MAX apart (an impact's two rows at one time are not), every `every`-th of them
    by a count that runs across calls; the same rows whether the blocks carry one mode string or a
    mode per row, and whatever the blocks' boundaries."""
    from runtime.core import estimation
    from runtime.core.estimation import RAW
    r = open_loop_run
    K = int(np.searchsorted(r.t, 2.5))
    t, x, u, md = r.t[:K], r.x[:K], r.u[:K], r.mode[:K]
    dt = np.diff(t)
    ok = np.flatnonzero((md[1:] == md[:-1]) & (dt > estimation.DT_MIN) & (dt < estimation.DT_MAX))
    k = ok[::2]
    want = np.zeros((k.size, RAW.size))
    want[:, RAW.x0], want[:, RAW.x1], want[:, RAW.u] = x[k], x[k + 1], u[k]
    want[:, RAW.dt], want[:, RAW.mode] = dt[k], md[k] == "R"
    cuts = np.flatnonzero(md[1:] != md[:-1]) + 1
    assert len(cuts) >= 2 and (dt[cuts - 1] == 0).any()   # impacts: mode changes, rows at one time
    one = np.unique(np.r_[0, cuts, np.arange(0, K, 37), K])    # blocks of one mode
    for edges, per_row in ((one, False), (np.r_[np.arange(0, K, 53), K], True)):
        est = Estimator(model, graphs.params, every=2, chunk=10**9)   # nothing linearized yet
        for i, j in zip(edges[:-1], edges[1:]):
            est.add(t[i:j], x[i:j], u[i:j], md[i:j] if per_row else str(md[i]))
        np.testing.assert_array_equal(np.concatenate(est._pend), want)


@pytest.mark.parametrize("window", [2000, 50])
def test_blocks_in_c_give_the_python_paths_sums(model, graphs, open_loop_run, window):
    """add's path for the simulator's blocks (one C call, gbmpc_estimator_block) against the general
    path on the same rows: the same window, counters, pending rows, sums and estimates, bit for bit.
    Blocks of one mode of every length (one row, a few: fewer samples than a chunk, so pending; longer
    than a small window), an estimate adopted between them, and a row that is not finite."""
    r = open_loop_run
    K = int(np.searchsorted(r.t, 3.0))
    t, x, u, md = r.t[:K].copy(), r.x[:K].copy(), r.u[:K].copy(), r.mode[:K]
    x[K // 3, 7] = np.nan
    cuts = np.flatnonzero(md[1:] != md[:-1]) + 1
    rng = np.random.default_rng(5)
    edges = np.unique(np.r_[0, cuts, np.cumsum(rng.choice([1, 2, 3, 7, 20, 120], 400)), K])
    edges = edges[edges <= K]
    fast, slow = Estimator(model, graphs.params, window=window), Estimator(model, graphs.params, window=window)
    used = []
    original = fast._add_block_in_c
    fast._add_block_in_c = lambda *a: (used.append(1), original(*a))
    for n, (i, j) in enumerate(zip(edges[:-1], edges[1:])):
        fast.add(t[i:j], x[i:j], u[i:j], str(md[i]))
        slow.add(list(t[i:j]), x[i:j], u[i:j], md[i:j])   # a list and a mode per row: the general path
        if n % 40 == 39:   # an estimate adopted: the next blocks linearize at it
            np.testing.assert_array_equal(fast.estimate(), slow.estimate())
        for name in ("_head", "_n", "_n_samples", "_rr", "_count", "_pend_n"):
            assert getattr(fast, name) == getattr(slow, name), name
        np.testing.assert_array_equal(fast._HB, slow._HB)
    assert len(used) > 50 and fast._n_samples > 500
    for name in ("_HBi", "_sqi", "_qva", "_u", "_md"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)
    np.testing.assert_array_equal(fast.estimate(), slow.estimate())


def test_an_estimator_takes_the_window_of_one_gone_all_zero_and_estimates_as_a_fresh_one(
        model, graphs, open_loop_run):
    """The window's arrays come back when an estimator goes (estimation._Window) and the next one of
    that size starts from them zeroed: the same estimate and information as from fresh arrays. Two
    estimators alive never share them."""
    import gc
    from runtime.core import estimation
    r = open_loop_run

    def fed(est):
        for a in range(0, len(r.t), 97):
            est.add(r.t[a:a + 97], r.x[a:a + 97], r.u[a:a + 97], r.mode[a:a + 97])
        return est.estimate(), est.information()

    gc.collect()   # estimators that other tests left in cycles give theirs back first
    estimation._WINDOWS.clear()
    first = Estimator(model, graphs.params)
    win = first._window
    p1, (H1, b1) = fed(first)
    assert first._n == first.window   # the whole window used
    del first
    gc.collect()
    second = Estimator(model, graphs.params)
    assert second._window is win and win.used == 0
    for a in (second._qva, second._u, second._md, second._HBi, second._sqi):
        assert not a.any()
    other = Estimator(model, graphs.params)
    assert other._window is not win
    p2, (H2, b2) = fed(second)
    assert np.array_equal(p1, p2) and np.array_equal(H1, H2) and np.array_equal(b1, b2)


def test_a_sample_is_formed_as_the_raw_row_says(model, graphs, open_loop_run):
    """The window's sample (formed in C from the raw row, contract.layouts.ESTIMATOR_ROW): the
    midpoint state and the tick's mean acceleration of the two measurements, the torque, the mode."""
    r = open_loop_run
    k = int(np.searchsorted(r.t, 1.0))
    while r.mode[k] != r.mode[k + 1] or r.mode[k] != "R":
        k += 1
    est = Estimator(model, graphs.params, every=1)
    est.add(r.t[k:k + 2], r.x[k:k + 2], r.u[k:k + 2], r.mode[k:k + 2])
    est.flush()
    dt = r.t[k + 1] - r.t[k]
    np.testing.assert_array_equal(est._qva[0, :10], 0.5 * (r.x[k] + r.x[k + 1]))
    np.testing.assert_array_equal(est._qva[0, 10:], (r.x[k + 1, 5:] - r.x[k, 5:]) / dt)
    np.testing.assert_array_equal(est._u[0], r.u[k])
    assert est._md[0] == 1 and est.n_samples == 1


def test_bad_input(model, graphs):
    for kw in ({"prior": 0}, {"prior": float("nan")}, {"every": 0}, {"window": 0}, {"refresh": -1},
               {"chunk": 1.5}, {"params": np.zeros(3)}):
        with pytest.raises(InputError):
            Estimator(model, **kw)
    with pytest.raises(InputError, match="the model's parameter layout"):
        Estimator(model, layout=tuple(reversed(model.param_layout)))
    with pytest.raises(InputError):
        runtime.Controller(model, graphs, estimate="yes")
    with pytest.raises(InputError):
        runtime.Controller(model, graphs, scope="nowhere")
    with pytest.raises(InputError):
        runtime.Controller(model, graphs, targets="some")


@pytest.mark.parametrize("joints", ["all", "swing"])
def test_corrected_targets_are_double_support_postures(model, graphs, joints):
    wrong = model.make_params(l_thigh_l=0.42, l_shank_l=0.41, l_thigh_r=0.395)   # legs 3 cm apart
    imp = np.flatnonzero(np.asarray(graphs.after_impact) >= 0)
    modes = np.asarray(graphs.modes)[imp]
    before = ground_gap(model, graphs.waypoints[imp, :5], modes, wrong)
    assert np.abs(before).max() > 1e-3                         # off the ground for these lengths
    wp = corrected_waypoints(model, graphs, wrong, joints=joints)
    assert np.abs(ground_gap(model, wp[imp, :5], modes, wrong)).max() < 1e-9
    ordinary = np.setdiff1d(np.arange(graphs.n_waypoints), imp)
    assert np.array_equal(wp[ordinary], graphs.waypoints[ordinary])
    assert np.array_equal(wp[:, 5:], graphs.waypoints[:, 5:])   # velocities as stored
    assert np.abs(wp[imp, :5] - graphs.waypoints[imp, :5]).max() < (0.1 if joints == "all" else 0.3)
    if joints == "swing":   # the body and the stance leg as stored
        for i, k in enumerate(imp):
            st = [0, 1, 3] if modes[i] == "L" else [0, 2, 4]
            assert np.array_equal(wp[k, st], graphs.waypoints[k, st])
    same = corrected_waypoints(model, graphs, graphs.params)
    assert np.abs(same - graphs.waypoints).max() < 1e-12


def _impact_rows(graphs):
    imp = np.flatnonzero(np.asarray(graphs.after_impact) >= 0)
    return imp, np.asarray(graphs.modes)[imp]


def test_placed_targets_keep_the_graphs_foot_placement(model, graphs):
    wrong = model.make_params(l_thigh_l=0.42, l_shank_l=0.41, l_thigh_r=0.395)
    imp, modes = _impact_rows(graphs)
    stored = graphs.waypoints[imp, :5]
    want = ankle_offset(model, stored, modes, graphs.params)
    assert np.abs(ankle_offset(model, stored, modes, wrong) - want).max() > 5e-3
    wp = corrected_waypoints(model, graphs, wrong, joints="placement")
    got = ankle_offset(model, wp[imp, :5], modes, wrong)
    assert np.abs(got[:, 0] - want[:, 0]).max() < 1e-9         # the step's length as designed
    assert np.abs(got[:, 1]).max() < 1e-9                      # on the ground for these lengths
    for i, k in enumerate(imp):                                 # only the swing leg's hip and knee move
        st = [0, 1, 3] if modes[i] == "L" else [0, 2, 4]
        assert np.array_equal(wp[k, st], graphs.waypoints[k, st])
    assert np.array_equal(wp[:, 5:], graphs.waypoints[:, 5:])


def test_symmetric_targets_step_as_a_robot_with_both_legs_at_their_mean(model, graphs):
    lay = graphs.param_layout
    wrong = model.make_params(l_thigh_l=0.42, l_shank_l=0.41, l_thigh_r=0.395)   # legs 3.5 cm apart
    sym, eff = legs_averaged(wrong, lay)
    for seg in ("thigh", "shank"):
        i, j = lay.index(f"l_{seg}_l"), lay.index(f"l_{seg}_r")
        assert sym[i] == sym[j] == pytest.approx(0.5 * (wrong[i] + wrong[j]))
        # the half difference, less the dead band
        assert eff[i] - eff[j] == pytest.approx(wrong[i] - wrong[j] - 2 * LEGS_DEADBAND * sym[i] * np.sign(wrong[i] - wrong[j]))
    imp, modes = _impact_rows(graphs)
    stored = graphs.waypoints[imp, :5]
    wp = corrected_waypoints(model, graphs, wrong, joints="symmetric")
    assert np.abs(ankle_offset(model, wp[imp, :5], modes, eff) - ankle_offset(model, stored, modes, sym)).max() < 1e-9
    assert np.abs(wp[imp, :5] - stored).max() > 0.01
    # Legs alike (any lengths) or apart within the dead band: the stored targets, bit for bit.
    alike = model.make_params(l_thigh_l=0.42, l_thigh_r=0.42, l_shank_l=0.38, l_shank_r=0.38)
    assert np.array_equal(corrected_waypoints(model, graphs, alike, joints="symmetric"), graphs.waypoints)
    near = model.make_params(l_thigh_l=0.4 * (1 + 0.8 * LEGS_DEADBAND), l_thigh_r=0.4 * (1 - 0.8 * LEGS_DEADBAND))
    assert np.array_equal(corrected_waypoints(model, graphs, near, joints="symmetric"), graphs.waypoints)


def test_symmetric_targets_put_a_robot_with_unequal_legs_on_command(model, graphs):
    """Seed 2 at +-3 %, legs apart (right leg 1.4 cm longer): with the stored targets its steps
    alternate 0.50 / 0.46 m/s and the low phase ends off command; the default corrects them. (With
    the designed stop 1 cm clear, the default before, this robot fell in the stop: completing at all
    needs the default's 2.5 cm.)"""
    kw = dict(model=model, graphs=graphs, model_error=0.03, model_error_legs="apart", seed=2)
    stored = runtime.simulate(controller_options={"targets": False}, **kw)
    assert stored.success and not stored.on_command
    r = runtime.simulate(**kw)
    assert r.success and r.on_command
    with pytest.raises(InputError, match="symmetric"):
        runtime.Controller(model, graphs, targets="legs")


def test_targets_are_corrected_from_the_first_landing_on(model, graphs):
    """Standing on one leg tells the legs apart poorly, so an estimate adopted before the first
    landing leaves the stored targets; the first adoption after it corrects them."""
    apart = model.make_params(l_thigh_l=0.42, l_shank_l=0.41, l_thigh_r=0.395)
    c = runtime.Controller(model, graphs)
    assert c.correct_targets == "symmetric" and c.landings == 0
    assert c.set_params(apart)
    assert np.array_equal(c._wp, graphs.waypoints)
    c.landings = 1
    c.set_params(apart)   # not moved, but the targets are due
    np.testing.assert_array_equal(c._wp, corrected_waypoints(model, graphs, apart, joints="symmetric"))
    assert not np.array_equal(c._wp, graphs.waypoints)
    assert runtime.Controller(model, graphs, law="level1").correct_targets is None   # no estimate, no correction


def _placed_reference(model, graphs, params, reference, iterations):
    """The placement's Newton in numpy (forward differences, all postures together, LAPACK's 2 x 2
    solves): the reference for the compiled one."""
    imp, modes = _impact_rows(graphs)
    q = np.array(graphs.waypoints, dtype=np.float64)[imp, :5]
    want = ankle_offset(model, q, modes, graphs.params if reference is None else reference)
    if reference is None:
        want[:, 1] = 0.0
    sw = np.where(modes == "L", 1, 0)
    cols, rows, fd = np.stack([1 + sw, 3 + sw], 1), np.arange(imp.size), 1e-7
    for _ in range(iterations):
        Q = np.repeat(q[None], 3, 0)
        Q[1, rows, cols[:, 0]] += fd
        Q[2, rows, cols[:, 1]] += fd
        c = ankle_offset(model, Q.reshape(-1, 5), np.tile(modes, 3), params).reshape(3, imp.size, 2) - want
        if np.abs(c[0]).max() < 1e-12:
            break
        J = np.stack([(c[1] - c[0]) / fd, (c[2] - c[0]) / fd], 2)
        dq = np.linalg.solve(J, -c[0][..., None])[..., 0]
        q[rows, cols[:, 0]] += dq[:, 0]
        q[rows, cols[:, 1]] += dq[:, 1]
    return q


@pytest.mark.parametrize("iterations", [1, 2, 6])
def test_compiled_placement_is_the_numpy_newton(model, graphs, iterations, make_rng):
    """Placement's one C call (codegen/batch.c gbmpc_place_swing) takes the numpy Newton's steps: after
    one or two of them (not converged) and at convergence, to 1e-12 rad, for robots +-3 % off nominal,
    both ways of wanting the ankle (the graph's placement on the ground; a reference robot's)."""
    from runtime.core.targets import placed_waypoints
    rng = make_rng(9)
    imp, _ = _impact_rows(graphs)
    moved = 0.0
    for _ in range(10):
        p = np.asarray(graphs.params) * (1 + rng.uniform(-0.03, 0.03, len(graphs.params)))
        sym, eff = legs_averaged(p, graphs.param_layout)
        for ref in (None, sym):
            got = placed_waypoints(model, graphs, eff, ref, iterations=iterations, accept=np.inf)
            want = _placed_reference(model, graphs, eff, ref, iterations)
            np.testing.assert_allclose(got[imp, :5], want, rtol=0, atol=1e-12)
            moved = max(moved, np.abs(want - graphs.waypoints[imp, :5]).max())
            others = np.setdiff1d(np.arange(len(graphs.waypoints)), imp)
            assert np.array_equal(got[others], graphs.waypoints[others]) and np.array_equal(got[:, 5:], graphs.waypoints[:, 5:])
    assert moved > 1e-3   # the postures did move


def test_a_placement_no_leg_reaches_keeps_the_stored_posture(model, graphs):
    """Legs 12 % apart: some impact waypoints' swing ankle cannot be put where the mean legs put it
    (Newton's last iterate is centimetres to metres off); those keep their stored posture, the others
    are placed to 1e-9 m, and without the rule (accept=inf) the unreached ones are left off their place."""
    from runtime.core.targets import placed_waypoints, placement
    imp, modes = _impact_rows(graphs)
    apart = model.make_params(l_thigh_l=0.4 * 1.06, l_thigh_r=0.4 * 0.94, l_shank_l=0.4 * 1.06, l_shank_r=0.4 * 0.94)
    sym, eff = legs_averaged(apart, graphs.param_layout)
    want = ankle_offset(model, graphs.waypoints[imp, :5], modes, sym)
    wp = placed_waypoints(model, graphs, eff, sym)
    kept = placement(model, graphs).kept
    stored = (wp[imp, :5] == graphs.waypoints[imp, :5]).all(1)
    off = np.abs(ankle_offset(model, wp[imp, :5], modes, eff) - want).max(1)
    assert 0 < kept == stored.sum() < imp.size
    assert (off[~stored] < 1e-9).all()
    raw = placed_waypoints(model, graphs, eff, sym, accept=np.inf)
    raw_off = np.abs(ankle_offset(model, raw[imp, :5], modes, eff) - want).max(1)
    assert (raw_off[stored] > 0.01).all() and placement(model, graphs).kept == 0


def test_legs_alike_is_legs_averageds_own_verdict(graphs, make_rng):
    """corrected_waypoints' test of legs alike (targets._legs_alike, a landing's cost) says what
    comparing legs_averaged's two vectors says: legs equal, inside and just outside the deadband."""
    from runtime.core import targets as T
    lay, p0 = list(graphs.param_layout), np.array(graphs.params, dtype=float)
    rng = make_rng(5)
    verdicts = set()
    for _ in range(3000):
        p = p0 * (1 + rng.uniform(-0.05, 0.05, p0.size) * (rng.random() < 0.5))
        if rng.random() < 0.3:
            for seg in ("thigh", "shank"):
                p[lay.index(f"l_{seg}_r")] = p[lay.index(f"l_{seg}_l")]
        if rng.random() < 0.3:   # at the deadband's edge
            i, j = lay.index("l_shank_l"), lay.index("l_shank_r")
            mean = 0.5 * (p[i] + p[j])
            half = T.LEGS_DEADBAND * mean * (1 + rng.choice([-1e-15, 0.0, 1e-15, 1e-9]))
            p[i], p[j] = mean + half, mean - half
        sym, eff = T.legs_averaged(p, lay)
        want = bool((sym == eff).all())
        assert T._legs_alike(p, lay) == want
        verdicts.add(want)
    assert verdicts == {True, False}
