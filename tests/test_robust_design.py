"""The robust gait design ([optimizer] robust, graphbuild/polish.py) and the build rule that keeps a
walking gait's steps at the gait's own durations."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from graphbuild import build, config, polish
from graphbuild import feasibility as fz


def _cycle_cop_use(model, g, params, s_grid):
    """The largest CoP use of the gait's two cycle edges for a robot with `params`, by the runtime's
    edge check (another path than polish's constraint vector)."""
    xs, xf = np.stack([g.states["a"], g.states["b"]]), np.stack([g.states["b"], g.states["c"]])
    mg = fz.edge_margins(model, "L", xs, xf, np.array([g.T1, g.T - g.T1]), s_grid, params)
    return float(mg[:, fz.M.cop_use_max].max())


@pytest.mark.slow
def test_a_robust_gait_keeps_its_sample_robots_on_the_sole(model):
    """Nelder-Mead's high gait asks some +-5 % robots for more than 0.9 of the sole; the robust design's
    gait keeps every sample robot within it, by the runtime's own edge check, and stays feasible for
    the nominal robot."""
    cfg = config.from_mapping({"optimizer": {"robust": 0.05, "robust_samples": 12, "robust_cop": 0.9}})
    gait = next(g for g in cfg.gaits if g.name == "high")
    params = np.array(cfg.robot.vector())
    layout = list(model.param_layout)
    s_grid = fz.grid(cfg.check_points)
    samples, limits = build.robust_samples(cfg, params, layout)
    assert samples.shape == (12, len(layout)) and not np.allclose(samples, params)
    nm = build._design_one(model, dataclasses.replace(cfg, optimizer=dataclasses.replace(cfg.optimizer, robust=0.0)),
                           params, dataclasses.replace(gait, polish=False))
    before = [_cycle_cop_use(model, nm, p, s_grid) for p in samples]
    assert max(before) > 0.95, before           # the test can fail: the samples do ask for more
    rob = build._design_one(model, cfg, params, dataclasses.replace(gait, polish=True))
    assert rob.info["polished"]
    after = [_cycle_cop_use(model, rob, p, s_grid) for p in samples]
    assert max(after) <= 0.9 + 1e-6, after
    assert rob.info["sample_cop_use"] == pytest.approx(max(after), abs=1e-9)
    lim = build.design_limits(build.limits_of(cfg, params, layout), cfg.margins.design_slack)
    assert fz.violation(rob.margins, lim).sum() == 0
    assert _cycle_cop_use(model, rob, params, s_grid) < 0.76


def test_the_robust_keys_are_checked():
    for bad, match in (({"robust": 0.6}, "robust is the sample robots"), ({"robust": "yes"}, "robust is"),
                       ({"robust_samples": 0}, "robust_samples must be a positive integer"),
                       ({"robust_cop": 1.5}, "robust_cop is a fraction"),
                       ({"robust_legs": "left"}, "robust_legs must be")):
        with pytest.raises(config.ConfigError, match=match):
            config.from_mapping({"optimizer": bad})
    cfg = config.from_mapping({"optimizer": {"robust": 0.03, "robust_legs": "apart"}})
    assert 'robust_legs = "apart"' in config.to_toml(cfg)


def test_sample_robots_are_drawn_around_the_robot_and_repeatably(model):
    cfg = config.from_mapping({"optimizer": {"robust": 0.05, "robust_samples": 20, "robust_legs": "alike"}})
    params = np.array(cfg.robot.vector())
    layout = list(model.param_layout)
    a, lim = build.robust_samples(cfg, params, layout)
    b, _ = build.robust_samples(cfg, params, layout)
    assert np.array_equal(a, b)
    ratio = a / params
    assert np.all(np.abs(ratio - 1) <= 0.05 + 1e-12) and np.all(ratio[:, layout.index("g")] == 1)
    assert np.array_equal(ratio[:, layout.index("l_thigh_l")], ratio[:, layout.index("l_thigh_r")])
    weights = np.array([fz.body_weight(p, layout) for p in a])
    assert np.allclose(lim.lambda_y_min, cfg.margins.lambda_y * weights)


def test_a_walking_gaits_steps_keep_its_durations(default_build):
    """Every stored edge between consecutive waypoints of a walking gait has that gait's duration for
    that part of the step, and the designed stop's edges the stop's; the others are refused by the
    build rule."""
    from graphbuild import edges
    r, _ = default_build
    X, ed = r.waypoints, r.edges
    index = {nm: i for i, nm in enumerate(X.names)}
    cfg = config.default()
    walking = [g for g in r.gaits if any(c.name == g.name and c.gamma is not None for c in cfg.gaits)]
    assert walking
    refused = np.asarray(r.refused["constraint"], dtype=object) == edges.GAIT_DURATION
    assert refused.any()
    steps = [(a, b, h) for g in walking for (a, b), h in zip(build.cycle_pairs(X, g.name), (g.T1, g.T - g.T1) * 2)]
    # and the designed stop's two edges, which the stand graph takes at their own durations
    steps += [("a1", "s1", r.stop.h1), ("s1", "a0", r.stop.h2)]
    assert build.designed_steps(cfg, X, r.gaits, r.stop) == steps
    for a, b, h in steps:
        sel = (ed["source"] == index[a]) & (ed["target"] == index[b])
        assert sel.sum() == 1 and r.durations[ed["duration"][sel][0]] == pytest.approx(h, abs=1e-12)
        gone = refused & (r.refused["source"] == index[a]) & (r.refused["target"] == index[b])
        assert not np.any(r.durations[r.refused["duration"][gone]] == h)


def test_a_gaits_own_robust_key_sets_its_samples_spread(model, monkeypatch):
    """[[gait]] robust overrides [optimizer] robust for that gait's samples (0: its polish without
    samples); a spread out of range is refused naming the gait."""
    from graphbuild import gaits
    seen = {}
    monkeypatch.setattr(gaits, "design", lambda *a, name, **k: name)

    def fake_polish(model_, params, R, limits, s_grid, g, *samples):
        seen[g] = (np.max(np.abs(samples[0] / params - 1)) if samples else 0.0)
        return dataclasses.make_dataclass("R", ["name", "info"])(g, {"polished": True, "polish_converged": True})

    monkeypatch.setattr(polish, "polish", fake_polish)
    cfg = config.from_mapping({"optimizer": {"robust": 0.02, "robust_samples": 50}})
    for own in (None, 0.09, 0.0):
        build._design_one(model, cfg, model.params, config.Gait(f"g{own}", stride=0.3, period=0.45, clearance=0.04,
                                                               robust=own))
    assert 0.015 < seen["gNone"] <= 0.02 and 0.07 < seen["g0.09"] <= 0.09 and seen["g0.0"] == 0.0
    assert config.default().gaits[0].robust == 0.07 and config.default().gaits[1].robust is None
    with pytest.raises(config.ConfigError, match="gait 'w': robust is the sample robots"):
        config.from_mapping({"gaits": "extend", "gait": [{"name": "w", "stride": 0.3, "period": 0.45,
                                                          "clearance": 0.04, "robust": 0.7}]})


def test_only_the_stand_still_waypoint_loops_on_itself(default_build):
    from graphbuild import edges
    r, _ = default_build
    ed, i0 = r.edges, r.waypoints.index("a0")
    loops = ed["source"] == ed["target"]
    assert loops.any() and np.all(ed["source"][loops] == i0)
    refused = np.asarray(r.refused["constraint"], dtype=object) == edges.SELF_LOOP
    assert refused.any() and np.all(r.refused["source"][refused] == r.refused["target"][refused])


@pytest.mark.slow
def test_the_docs_other_robot_builds_and_walks(model, tmp_path):
    """docs/config.md's first recipe, [robot] m_body = 25: the build succeeds (its stop waypoint once
    looped on itself and the stand graph settled there) and the paper's scenario walks on command."""
    import runtime
    from runtime.core.command import on_command
    cfg = config.from_mapping({"robot": {"m_body": 25.0}})
    r = build.run(model, cfg, out=None, progress=False)
    assert r.ok, [(s.name, s.cycle) for s in r.summaries]
    build.write(tmp_path / "heavy.h5", model, cfg, r)
    g = runtime.load_graphs(tmp_path / "heavy.h5", model=model)
    run = runtime.simulate(model=model, graphs=g)
    assert run.success and on_command(run, g).ok, run.failure


def test_the_stop_waypoint_is_entered_from_its_gaits_landing_only(default_build):
    """A graph must not start walking through the designed stop (a0 -> s1 -> c1 once did)."""
    from graphbuild import edges
    r, _ = default_build
    ed, s1, a1 = r.edges, r.waypoints.index("s1"), r.waypoints.index("a1")
    into = ed["target"] == s1
    assert into.any() and np.all(ed["source"][into] == a1)
    refused = np.asarray(r.refused["constraint"], dtype=object) == edges.STOP_ENTRY
    assert refused.any() and np.all(r.refused["target"][refused] == s1)
    assert np.all(r.refused["source"][refused] != a1)


def test_a_design_runs_with_one_blas_thread():
    """BLAS threads change a design's last digits (docs/performance.md): every design runs on one."""
    from threadpoolctl import threadpool_info
    from runtime.analysis.threads import one_blas_thread
    with one_blas_thread():
        blas = [i for i in threadpool_info() if i.get("user_api") == "blas"]
        assert blas and all(i["num_threads"] == 1 for i in blas)
