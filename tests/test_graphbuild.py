"""The offline graph build on the compiled model: feasibility checks, gaits, the default graphs."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import runtime
from graphbuild import build, config, edges, feasibility as fz, gaits
from graphbuild.config import ConfigError

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def built(default_build):
    return default_build


def test_default_graphs_settle_on_their_gaits(built):
    r, _ = built
    by_name = {s.name: s for s in r.summaries}
    assert by_name["stand"].cycle == ["a0"]
    assert sorted(by_name["low"].cycle) == ["a1", "b1", "d1", "e1"]
    assert sorted(by_name["high"].cycle) == ["a2", "b2", "d2", "e2"]
    for s in r.summaries:
        assert s.on_gait, s
        # every waypoint's path enters this graph's cycle: start, speed up, slow down, stop
        assert all(v is not None for v in s.entries.values()), s.entries


def test_gaits_respect_margins_and_close_their_cycle(built, model):
    r, _ = built
    p = model.params
    cfg = config.default()
    lim = build.limits_of(cfg, p, model.param_layout)
    for g in r.gaits:
        X = g.states
        # x_d = [q_c; H_LR(q_c) v_c] and the mirror relations of paper eq. 16
        np.testing.assert_allclose(X["d"][5:], model.H("LR", X["c"][:5]) @ X["c"][5:], atol=1e-12)
        np.testing.assert_allclose(X["d"], gaits.mirror(X["a"]), atol=1e-12)
        np.testing.assert_allclose(X["e"], gaits.mirror(X["b"]), atol=1e-12)
        np.testing.assert_allclose(X["f"], gaits.mirror(X["c"]), atol=1e-12)
        assert fz.satisfied(g.margins, lim).all(), (g.name, g.margins)
        ok, mg = fz.impact_ok(model, "LR", X["c"][:5], X["c"][5:], p)
        assert ok, mg
        # heel strike: both ankles on the ground one stride apart
        ft = model.feet(X["c"][:5])
        assert ft[1, 0] - ft[0, 0] == pytest.approx(g.stride, abs=1e-9)
        assert ft[1, 1] == pytest.approx(ft[0, 1], abs=1e-9)


def test_stored_edges_match_runtime(built, model):
    r, path = built
    gs = runtime.load_graphs(path, model=model)
    rng = np.random.default_rng(0)
    for e in rng.choice(gs.edges.source.size, size=20, replace=False):
        s, t = gs.edges.source[e], gs.edges.target[e]
        mode = gs.modes[s]
        J = model.jstar(mode, gs.waypoints[s], gs.waypoints[t], gs.edges.duration[e], R=gs.R)
        assert gs.edges.jstar[e] == pytest.approx(J, rel=1e-12)
    np.testing.assert_array_equal(gs.R, config.default().R)
    # the default walking gaits take gamma = "auto": the middle of each graph's band, as built
    assert [gs.graphs[n].gamma for n in ("stand", "low", "high")] == [0.0, r.gammas["low"], r.gammas["high"]]
    for n in ("low", "high"):
        assert r.bands[n].contains(gs.graphs[n].gamma) and gs.graphs[n].gamma == round(r.bands[n].auto)


def test_same_configuration_gives_identical_arrays(built, model):
    r1, _ = built
    r2 = build.run(model, config.default(), progress=False)
    np.testing.assert_array_equal(r1.waypoints.states, r2.waypoints.states)
    for k in r1.edges:
        np.testing.assert_array_equal(r1.edges[k], r2.edges[k])
    for name in r1.graphs:
        np.testing.assert_array_equal(r1.graphs[name][0], r2.graphs[name][0])


def _edge(model, xs, xf, h, mode="L"):
    return fz.edge_margins(model, mode, xs[None], xf[None], np.array([h]), fz.grid(40), model.params)[0]


def test_feasibility_catches_planted_violations(built, model):
    r, _ = built
    cfg = config.default()
    lim = build.limits_of(cfg, model.params, model.param_layout)
    low = r.gaits[0]
    b, c = low.states["b"], low.states["c"]
    h = low.T - low.T1
    assert fz.satisfied(_edge(model, b, c, h), lim).all()

    def planted(index, delta):
        target = c.copy()
        target[index] += delta
        return _edge(model, b, target, h)

    # early touchdown: the stance knee arriving fast brings the swing foot down before the end
    m = planted(8, 8.0)
    M = fz.M
    assert m[M.clearance_min] < 0 and m[M.lambda_y_min] > 0 and not fz.satisfied(m, lim).all()
    # CoP beyond the toe with the foot still pressed down (lambda_y > 0)
    m = planted(7, 4.0)
    assert m[M.lambda_y_min] > 0 and m[M.cop_use_max] > 1 and not fz.satisfied(m, lim).all()
    # lambda_y < 0: the body thrown upwards
    m = planted(5, -8.0)
    assert m[M.lambda_y_min] < 0 and not fz.satisfied(m, lim).all()


@pytest.mark.parametrize("text, match", [
    ('[[gait]]\nname = "x"\nstride = 2.0\nperiod = 0.4\nclearance = 0.03\n', "gait 'x'.*stride"),
    ('[[gait]]\nname = "x"\nstride = 0.2\nperiod = -0.4\nclearance = 0.03\n', "gait 'x'.*period"),
    ('[[gait]]\nname = "x"\nstride = 0.2\nperiod = 0.4\nclearance = 0.9\n', "gait 'x'.*clearance"),
    ('n_stepz = 3\n', "n_stepz"),
    ('[margins]\ncop = 1.5\n', "cop"),
    ('[robot]\nm_body = -1\n', "m_body"),
    ('[stand]\nstop_from = "sprint"\n', "stop_from.*sprint"),
    ('[stand]\nstop_clearance = -0.01\n', "stop_clearance"),
])
def test_config_rejects_bad_values(tmp_path, text, match):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match=match):
        config.load(bad)


def test_config_round_trips_through_toml(tmp_path):
    cfg = config.default()
    path = tmp_path / "c.toml"
    path.write_text(config.to_toml(cfg))
    assert config.load(path) == cfg


def test_command_refuses_a_graph_that_misses_its_gait(tmp_path):
    """R five times larger, with the paper's fixed gammas (configs/nelder-mead.toml), moves the low/high
    boundary far above gamma 12000: the high graph then settles on the low gait, and the command must
    say so, exit non-zero and write nothing."""
    import subprocess
    import sys
    out = tmp_path / "g.h5"
    proc = subprocess.run([sys.executable, "-m", "graphbuild", "--no-progress", "--out", str(out),
                           "--config", str(REPO / "configs" / "nelder-mead.toml"),
                           "--set", "R_scale=20.0"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "MISSES ITS GAIT" in proc.stdout and "high" in proc.stdout
    # No graph file; only the diagnostic report, which names the problem in words.
    report = tmp_path / "g.h5.failed.txt"
    assert not out.exists() and list(tmp_path.iterdir()) == [report]
    assert "graph 'low' (gamma 6000) settles on the 'stand' gait's cycle" in proc.stderr
    assert "raise gamma of [[gait]] 'low'" in report.read_text()


@pytest.mark.slow
def test_a_robot_that_cannot_brake_is_named_as_such(tmp_path):
    """Longer shanks (0.45 m) with the Nelder-Mead gaits (configs/nelder-mead.toml; the default robust
    design builds for this robot): every graph's cycle is on its gait, but nothing leaves the high
    gait. The command must say the robot could not stop or slow down from the high waypoints (not that
    all three graphs miss their gaits) and write a report with the gait-to-gait edge counts."""
    import subprocess
    import sys
    cfg = tmp_path / "c.toml"
    cfg.write_text((REPO / "configs" / "nelder-mead.toml").read_text() + "\n[robot]\nl_shank = 0.45\n")
    out = tmp_path / "g.h5"
    proc = subprocess.run([sys.executable, "-m", "graphbuild", "--no-progress", "--config", str(cfg), "--out", str(out)],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "MISSES ITS GAIT" not in proc.stdout and "ELSEWHERE" not in proc.stdout
    assert "graph 'stand': its cycle is right, but from 4 waypoints (high: a2, b2, d2, e2)" in proc.stderr
    assert "could not stop from there" in proc.stderr and "could not slow down to the 'low' gait" in proc.stderr
    text = (tmp_path / "g.h5.failed.txt").read_text()
    assert "feasible edges from the gait of a row's waypoints" in text and not out.exists()


def test_command_reports_bad_configuration(tmp_path):
    import subprocess
    import sys
    cfg = tmp_path / "c.toml"
    cfg.write_text('[[gait]]\nname = "fast"\nstride = 0.2\nperiod = 0.0\nclearance = 0.03\n')
    proc = subprocess.run([sys.executable, "-m", "graphbuild", "--config", str(cfg), "--out",
                           str(tmp_path / "g.h5")], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2
    assert "gait 'fast'" in proc.stderr and "period" in proc.stderr and "Traceback" not in proc.stderr


def test_infeasible_gait_is_an_error_naming_gait_and_condition(model):
    from graphbuild.errors import GraphBuildError
    cfg = config.from_mapping({"margins": {"cop": 0.02}, "optimizer": {"restarts": 0, "max_evals": 300}})
    with pytest.raises(GraphBuildError, match=r"gait 'low'.*(CoP use|lambda_y|friction|clearance)"):
        build.design_gaits(model, cfg, model.params, progress=False)


def _swing_heights(model, xs, xf, h, n=400):
    """Swing-ankle height above the stance ankle (mode L) along the edge's cubic, computed here
    pose by pose (not by the batch probe the build uses)."""
    t = np.linspace(0.0, h, n + 1)
    out = []
    for ti in t:
        q = model.trajectory(xs, xf, h, ti)[0]
        f = model.feet(q)
        out.append(f[1, 1] - f[0, 1])
    return t, np.array(out)


def test_designed_stop_lifts_the_foot_clear_and_the_stand_graph_takes_it(built, model):
    r, path = built
    cfg = config.default()
    gs = runtime.load_graphs(path, model=model)
    assert r.stop is not None and r.stop.gait == "low"
    s, a1, a0 = gs.index("s1"), gs.index("a1"), gs.index("a0")
    assert gs.modes[s] == "L" and gs.after_impact[s] == -1
    np.testing.assert_array_equal(gs.waypoints[s], r.stop.state)
    stand = gs.graphs["stand"]
    e1, e2 = stand.successor[a1], stand.successor[s]
    assert gs.edges.target[e1] == s and gs.edges.target[e2] == a0
    assert gs.edges.duration[e1] == pytest.approx(r.stop.h1) and gs.edges.duration[e2] == pytest.approx(r.stop.h2)
    # the swing ankle follows the stop's clearance profile along both edges (5 % of slack for the
    # denser grid here), and the direct edge it replaces did not
    c, ramp = cfg.stand.stop_clearance, cfg.margins.clearance_ramp
    for xs, xf, h, ground_start in ((gs.waypoints[a1], gs.waypoints[s], r.stop.h1, True),
                                    (gs.waypoints[s], gs.waypoints[a0], r.stop.h2, False)):
        t, y = _swing_heights(model, xs, xf, h)
        need = c * np.minimum(1.0, (t / ramp) ** 2) if ground_start else np.full_like(t, c)
        assert (y[1:-1] >= 0.95 * need[1:-1] - 1e-6).all(), (y - need).min()
    _, y_direct = _swing_heights(model, gs.waypoints[a1], gs.waypoints[a0], 0.9)
    assert y_direct[1:-1].min() < 0.2 * c
    # cheaper than the direct stop too, so the DP needs no special rule to take it
    direct = model.jstar("L", gs.waypoints[a1], gs.waypoints[a0], 0.9, R=gs.R)
    assert r.stop.jstar < direct


def test_stop_can_be_turned_off():
    assert config.load(None, {"stand": {"stop_from": "none"}}).stand.stop_from == "none"


def _main(argv, capsys):
    from graphbuild.__main__ import main
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_the_command_leaves_an_up_to_date_file_alone_and_force_rebuilds(built, tmp_path, capsys, monkeypatch):
    """A graph file of this library, configuration and build code is not built again (the file's
    bytes stay); --force goes on to the build (stopped here by a build that fails at once)."""
    import shutil

    from graphbuild.errors import GraphBuildError
    out = tmp_path / "graphs.h5"
    shutil.copyfile(built[1], out)
    before = out.read_bytes()

    def refuse(*a, **k):
        raise GraphBuildError("the build ran")
    monkeypatch.setattr(build, "run", refuse)
    rc, text, err = _main(["--no-progress", "--out", out], capsys)
    assert rc == 0, err
    assert "up to date" in text and "--force rebuilds it" in text and out.read_bytes() == before
    rc, text, err = _main(["--no-progress", "--out", out, "--force"], capsys)
    assert rc == 1 and "the build ran" in err and out.read_bytes() == before
    # another configuration is another build
    rc, text, err = _main(["--no-progress", "--out", out, "--set", "n_steps=41"], capsys)
    assert rc == 1 and "the build ran" in err


def test_up_to_date_only_for_the_same_library_configuration_and_code(built, model, tmp_path, monkeypatch):
    import shutil

    from graphbuild import fingerprint
    path = built[1]
    toml = config.to_toml(config.default())
    assert fingerprint.up_to_date(path, model, toml) is not None
    assert fingerprint.up_to_date(tmp_path / "missing.h5", model, toml) is None
    assert fingerprint.up_to_date(path, model, config.to_toml(config.from_mapping({"n_steps": 41}))) is None
    corrupt = tmp_path / "corrupt.h5"
    shutil.copyfile(path, corrupt)
    data = bytearray(corrupt.read_bytes())
    data[len(data) // 2] ^= 0xFF
    corrupt.write_bytes(bytes(data))
    assert fingerprint.up_to_date(corrupt, model, toml) is None

    class OtherLibrary:
        manifest_hash = "0" * 64
        param_layout = model.param_layout
    assert fingerprint.up_to_date(path, OtherLibrary(), toml) is None
    monkeypatch.setattr(fingerprint, "builder_hash", lambda: "f" * 64)
    assert fingerprint.up_to_date(path, model, toml) is None


def test_builder_hash_covers_the_build_code_and_moves_with_it(tmp_path):
    from contract import manifest
    from graphbuild import fingerprint
    names = {f.relative_to(fingerprint.ROOT).as_posix() for f in fingerprint.builder_files()}
    assert {"graphbuild/__main__.py", "graphbuild/gaits.py", "graphbuild/polish.py", "contract/graphfile.py",
            "runtime/core/model.py", "model/params.py"} <= names
    assert not any(n.startswith("tests/") for n in names)
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("x = 1\n")
    b.write_text("y = 2\n")
    h = manifest.files_hash(tmp_path, [a, b], [b"numpy=1"])
    assert h == manifest.files_hash(tmp_path, [a, b], [b"numpy=1"])
    assert h != manifest.files_hash(tmp_path, [a, b], [b"numpy=2"])
    b.write_text("y = 3\n")
    assert h != manifest.files_hash(tmp_path, [a, b], [b"numpy=1"])
