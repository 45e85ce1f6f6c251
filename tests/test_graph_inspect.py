"""`python -m runtime graphs`: info, edges, path, switch, plot on the default build; the refused
candidates the build stores; gamma bands and gamma = "auto" (graphbuild/gamma.py)."""
from __future__ import annotations

import dataclasses
import io
import math
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

import runtime
from contract.graphfile import content_digest, load_graphs, read_tree, CHECKSUM_ATTR
from contract.layouts import EDGE_MARGINS
from graphbuild import build, config, edges as edgemod, feasibility as fz, gamma as gammamod
from runtime.analysis import graphs as gi


@pytest.fixture(scope="module")
def built(default_build):
    return default_build


def run(*argv):
    out = io.StringIO()
    code = gi.main([str(a) for a in argv], output=out)
    return code, out.getvalue()


def test_info_names_the_cycles_the_dp_finds(built):
    r, path = built
    code, text = run("info", path)
    assert code == 0
    gs = load_graphs(path)
    for s in r.summaries:
        cyc = [gs.waypoint_names[w] for w in gi.cycle(gs, s.name)]
        assert sorted(cyc) == sorted(s.cycle)
        k = cyc.index(s.cycle[0])
        assert cyc[k:] + cyc[:k] == s.cycle           # same order of travel as the build's summary
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(f"{s.name}: gamma"))
        assert f"gamma {s.gamma:g}" in line and "band [" in line
        cycle_line = text.splitlines()[text.splitlines().index(line) + 1]
        assert all(nm in cycle_line for nm in s.cycle)
        # entries as the build's summary has them
        ent = gi.entries(gs, s.name)
        assert {gs.waypoint_names[w]: (gs.waypoint_names[e] if e is not None else None)
                for w, (e, _) in ent.items()} == s.entries
    # the cycles' speeds are the gaits' (stride / period)
    assert gi.cycle_numbers(gs, "low")["speed"] == pytest.approx(0.5, abs=1e-9)
    assert gi.cycle_numbers(gs, "high")["speed"] == pytest.approx(0.8, abs=1e-9)
    assert f"{len(gs.edges)} feasible of {r.n_candidates} candidates" in text


def test_edges_lists_every_candidate_and_the_edge_each_graph_takes(built):
    r, path = built
    gs = load_graphs(path)
    X = r.waypoints
    src, _, _ = edgemod.candidates(X, r.durations)
    for name in ("a0", "b2", "e1", "s1"):
        i = gs.waypoint_names.index(name)
        code, text = run("edges", "--from", name, "--file", path)
        assert code == 0
        assert int((gs.edges.source == i).sum()) + int((gs.refused.source == i).sum()) == int((src == i).sum())
        rows = {}
        for ln in text.splitlines():
            parts = ln.split()
            if parts and parts[0].isdigit():
                rows[int(parts[0])] = parts[-1]
        assert set(rows) == set(np.flatnonzero(gs.edges.source == i).tolist())
        for g, graph in gs.graphs.items():
            assert g in rows[int(graph.successor[i])].split(",")


def test_refused_candidates_name_the_check_the_edge_check_measures(built, model):
    r, path = built
    gs = load_graphs(path)
    R = gs.refused
    assert len(gs.edges) + len(R) == r.n_candidates
    lim = build.limits_of(config.default(), gs.params, list(gs.param_layout))
    names = set(EDGE_MARGINS.names)
    by_margin = np.array([c in names for c in R.constraint])
    assert by_margin.sum() > 2000 and {"stand_duration", "transition_gait"} <= set(R.constraint)
    # a margin-named refusal: the edge check's own measure of that margin is outside its limit
    assert not fz.satisfied(R.margins[by_margin], lim).any()
    col = np.array([EDGE_MARGINS.index(c) if c in names else -1 for c in R.constraint])
    for k, c in enumerate(EDGE_MARGINS.names):
        sel = col == k
        v, worst = R.value[sel], R.margins[sel, k]
        if c == "clearance_min":
            assert np.all(worst <= 0) and np.all(R.value[sel] - R.limit[sel] <= np.maximum(worst, 0) + 1e-12)
        elif c == "lambda_y_min":
            assert np.all(v < lim.lambda_y_min) and np.all(v >= worst)
        else:
            assert np.all(~(v <= R.limit[sel])) and np.all(~(v > worst))
    # the stored margins are the edge check's, recomputed here for a sample of each kind
    rng = np.random.default_rng(0)
    for c in ("clearance_min", "lambda_y_min", "cop_use_max"):
        for i in rng.choice(np.flatnonzero(np.array(R.constraint) == c), 3, replace=False):
            mode = gs.modes[R.source[i]]
            m = fz.edge_margins(model, mode, gs.waypoints[R.source[i]][None], gs.waypoints[R.target[i]][None],
                                np.array([R.duration[i]]), fz.grid(40), gs.params, lim.clearance)
            np.testing.assert_array_equal(m[0], R.margins[i])
            # at the reported time, the quantity is the failing one: the check on that point alone fails
            s = np.array([R.at[i]]) if 0 < R.at[i] < 1 else np.array([0.5])
            cons, at, val, _ = fz.first_failure(model, mode, gs.waypoints[R.source[i]][None],
                                                gs.waypoints[R.target[i]][None], np.array([R.duration[i]]), s,
                                                gs.params, lim)
            if 0 < R.at[i] < 1:
                assert EDGE_MARGINS.names[cons[0]] == c and val[0] == pytest.approx(R.value[i], rel=1e-9)
    # and edges prints it with where and by how much
    i = int(np.flatnonzero(np.array(R.constraint) == "clearance_min")[0])
    code, text = run("edges", "--from", gs.waypoint_names[R.source[i]], "--file", path)
    assert code == 0 and "clearance_min" in text and f"s={R.at[i]:.3f}" in text


def test_first_failure_is_the_earliest_point_of_the_check():
    """On a planted profile: the earliest failing point wins, ties go to EDGE_MARGINS order."""
    class Fake:
        param_layout = ("w_heel", "w_toe")

        def batch(self, name, xs, xf, h, s, p):
            n = s.size
            u = np.zeros((n, 6))
            lam = np.tile([0.0, 100.0], (n, 1))
            lam[np.isclose(s, 0.625), 1] = 10.0           # lambda_y too small late in the edge
            u[np.isclose(s, 0.375), 4] = 50.0              # CoP beyond the toe earlier
            feet = np.zeros((n, 2, 2))
            feet[:, 1, 1] = 0.05
            return u, lam, feet, None

    lim = fz.Limits(lambda_y_min=20.0, cop_fraction=0.8, friction_max=0.8, clearance_min=0.0)
    x = np.zeros((1, 10))
    c, at, v, lm = fz.first_failure(Fake(), "L", x, x, np.array([0.5]), fz.grid(4), np.array([0.15, 0.15]), lim)
    assert EDGE_MARGINS.names[c[0]] == "cop_use_max" and at[0] == 0.375
    assert v[0] == pytest.approx(50.0 / 100.0 / 0.15) and lm[0] == 0.8


def test_switch_agrees_with_the_controller_following_the_graphs(built, model):
    r, path = built
    gs = load_graphs(path, model=model)
    rows = {(row["first"], row["second"], gs.waypoint_names[row["start"]]): row for row in gi.switch_rows(gs)}
    sim = runtime.simulate(model=model, graphs=gs)
    assert sim.success
    checked = []
    for before, phase in zip(sim.phases, sim.phases[1:]):
        segs = [s for s in sim.segments if s.t0 >= phase.start - 1e-9]
        start = segs[0].source
        target = {gs.waypoint_names[w] for w in gi.cycle(gs, phase.graph)}
        steps = next(k for k, s in enumerate(segs) if s.source in target)
        seconds = segs[steps].t0 - phase.start
        row = rows[(before.graph, phase.graph, start)]
        assert row["reached"] and row["landing"]
        assert row["steps"] == steps, (before.graph, phase.graph, start)
        assert row["seconds"] == pytest.approx(seconds, abs=0.02)
        checked.append((before.graph, phase.graph))
    assert checked == [("stand", "low"), ("low", "high"), ("high", "low"), ("low", "stand")]
    code, text = run("switch", "--file", path)
    assert code == 0 and "NEVER" not in text
    for a, b in checked:
        assert f"{a} -> {b}" in text


def test_path_walks_the_successors_with_times(built):
    _, path = built
    code, text = run("path", "--graph", "stand", "--from", "a2", "--steps", 8, "--file", path)
    assert code == 0
    gs = load_graphs(path)
    st = gi.walk(gs, "stand", gs.waypoint_names.index("a2"), 8)
    assert gs.waypoint_names[st[-1].target] == "a0"
    total = sum(gs.edges.duration[s.edge] for s in st)
    assert f"total {total:.3f} s" in text


@pytest.mark.parametrize("argv, match", [
    (["edges", "--from", "zz9"], "no waypoint named 'zz9'"),
    (["path", "--graph", "sprint", "--from", "a0"], "no graph named 'sprint'"),
    (["edges", "--from", "a1", "--graph", "sprint"], "no graph named 'sprint'"),
    (["path", "--graph", "low", "--from", "a0", "--steps", "0"], "--steps must be at least 1"),
])
def test_unknown_names_are_one_line_errors(built, argv, match, capsys):
    _, path = built
    code, _ = run(*argv, "--file", path)
    err = capsys.readouterr().err
    assert code == 2 and match in err and len(err.strip().splitlines()) == 1


def test_bad_file_is_a_one_line_error_without_traceback(tmp_path):
    bad = tmp_path / "g.h5"
    bad.write_bytes(b"not hdf5 at all")
    for argv in (["info", str(bad)], ["switch", "--file", str(bad)], ["info", str(tmp_path / "none.h5")]):
        proc = subprocess.run([sys.executable, "-m", "runtime", "graphs", *argv], capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
        assert "make graphs" in proc.stderr


def test_a_file_built_before_the_refused_group_still_loads(built, tmp_path):
    _, path = built
    old = tmp_path / "old.h5"
    shutil.copy(path, old)
    with h5py.File(old, "r+") as f:
        del f["refused"]
        del f.attrs["gamma_bands"]
        datasets, attrs = read_tree(f)
        f.attrs[CHECKSUM_ATTR] = content_digest(datasets, attrs)
    from graphbuild.graphfile import seal
    seal(old)   # the file checksum too, after the in-place edit (docs/graph-file.md)
    gs = load_graphs(old)
    assert gs.refused is None
    code, text = run("edges", "--from", "a1", "--file", old)
    assert code == 0 and "not stored in this file" in text
    code, text = run("info", old)
    assert code == 0 and "band not stored" in text


def test_plot_writes_the_figures(built, tmp_path):
    _, path = built
    code, text = run("plot", "--out", tmp_path / "figs", "--file", path)
    assert code == 0
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert names == sorted(["fig4_waypoints.png", "fig5_stand.png", "fig5_low.png", "fig5_high.png",
                            "fig6_graphs.png", "edge_margins.png"])
    assert all((tmp_path / "figs" / n).stat().st_size > 10_000 for n in names)


def test_projection_is_the_left_to_right_ankle_vector(built, model):
    _, path = built
    gs = load_graphs(path)
    from runtime.analysis import graph_figures as gf
    p = gf.projection(gs)
    for i in range(gs.n_waypoints):
        f = model.feet(gs.waypoints[i, :5])
        shift = gf.LANDING_SHIFT if i in set(gs.after_impact[gs.after_impact >= 0].tolist()) else 0.0
        np.testing.assert_allclose(p[i], f[1] - f[0] - [0.0, shift], atol=1e-12)


# ----------------------------------------------------------------------------- gamma bands

def test_default_bands_hold_the_papers_gammas_and_their_edges_are_where_the_dp_flips(built):
    r, _ = built
    cfg = config.default()
    for name, gamma in r.gammas.items():
        b = r.bands[name]
        assert b.exists and b.contains(gamma), (name, b)
    dest = runtime.load_graphs  # noqa: F841  (keep the import used)
    X, ed = r.waypoints, r.edges
    d = edgemod.np.asarray(build.dp.effective_targets(ed["target"], X.after_impact))

    def on(name, g):
        succ, _ = build.solve_gamma(cfg, X, ed, d, g)
        return build.summarize(name, g, X, succ, d).on_gait

    for name in ("low", "high"):
        b = r.bands[name]
        assert on(name, b.lo) and not on(name, b.lo - 2.0)
        if math.isfinite(b.hi):
            assert on(name, b.hi) and not on(name, b.hi + 2.0)
    assert math.isinf(r.bands["high"].hi) and r.bands["stand"].lo == 0.0
    assert r.bands["low"].lo > r.bands["stand"].hi and r.bands["high"].lo > r.bands["low"].hi


def test_band_bisection_and_dominance_on_planted_lines():
    # per edge: stand 1000; slow 2000 - 0.1 g (cheapest from 10000); fast 3300 - 0.2 g (from 13000);
    # poor 2800 - 0.15 g lies above the chord of slow and fast (2650 at its travel)
    lines = [gammamod.CycleLine("stand", (), 1000.0, 0.0), gammamod.CycleLine("slow", (), 2000.0, 0.1),
             gammamod.CycleLine("fast", (), 3300.0, 0.2), gammamod.CycleLine("poor", (), 2800.0, 0.15)]
    env = gammamod.envelope(lines, 1e5)
    assert env["stand"] == (0.0, pytest.approx(10000.0))
    assert env["slow"] == (pytest.approx(10000.0), pytest.approx(13000.0))
    assert env["fast"][0] == pytest.approx(13000.0) and math.isinf(env["fast"][1])
    assert env["poor"] is None            # never the cheapest
    why = gammamod.why_dominated(lines[3], lines, 1e5)
    assert "dominated" in why and "cost per metre" in why

    def winner(g):
        return {ln.gait: ln.gait == min(lines, key=lambda x: float(x.cost(g))).gait for ln in lines}
    memo = {}
    b = gammamod.band("fast", winner, 40000.0, memo=memo)
    assert b.lo == pytest.approx(13000.0, abs=1.0) and math.isinf(b.hi)
    slow = gammamod.band("slow", winner, 40000.0, memo=memo)
    assert slow.lo == pytest.approx(10000.0, abs=1.0) and slow.hi == pytest.approx(13000.0, abs=1.0)
    assert b.auto == pytest.approx(b.lo * gammamod.OPEN_BAND_FACTOR)
    assert not gammamod.band("poor", winner, 40000.0, memo=memo).exists


def test_auto_gamma_is_accepted_and_refused_values_name_the_choice(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('gaits = "replace"\n[[gait]]\nname = "w"\nstride = 0.2\nperiod = 0.4\nclearance = 0.03\ngamma = "auto"\n')
    assert config.load(p).gaits[0].gamma == "auto"
    p.write_text('[[gait]]\nname = "w"\nstride = 0.2\nperiod = 0.4\nclearance = 0.03\ngamma = "fast"\n')
    with pytest.raises(config.ConfigError, match='gamma must be a non-negative number or "auto"'):
        config.load(p)


def test_a_gait_added_with_auto_gets_its_graph_and_the_others_keep_their_gaits(built, model, monkeypatch):
    """configs/added-gait.toml: a fifth gait (0.88 m/s) with gamma = "auto" added to the defaults. The four default
    gaits and the stop are reused from the default build (same configuration, same seeded designs);
    only the new gait is designed here, as the default walking gaits are (polished over samples)."""
    from pathlib import Path
    r0, _ = built
    cfg = config.load(Path(__file__).resolve().parent.parent / "configs" / "added-gait.toml")
    new = [g for g in cfg.gaits if g.name not in {x.name for x in r0.gaits}]
    assert [g.gamma for g in new] == ["auto"] and [g.name for g in cfg.gaits[:4]] == [g.name for g in r0.gaits]

    def design_waypoints(model_, cfg_, params, progress=True, log=print, workers=None):
        return r0.waypoints.states[0], list(r0.gaits) + [build._design_one(model_, cfg_, params, new[0])], r0.stop

    monkeypatch.setattr(build, "design_waypoints", design_waypoints)
    r = build.run(model, cfg, out=None, progress=False)
    assert r.ok, [(s.name, s.cycle) for s in r.summaries]
    assert r.gaits[-1].info["polished"] and "sample_cop_use" in r.gaits[-1].info
    name = new[0].name
    b = r.bands[name]
    assert b.exists and r.gammas[name] == round(b.auto) and b.lo < r.gammas[name] < b.hi
    for g in ("low", "high"):
        assert r.bands[g].contains(r.gammas[g])
    label = new[0].label
    assert sorted(next(s for s in r.summaries if s.name == name).cycle) == sorted(c + label for c in "abde")
    # faster than high: its band lies above high's, which now ends
    assert r.bands["high"].hi < b.lo and math.isinf(b.hi) and math.isfinite(r.bands["high"].hi)


def test_an_auto_gamma_without_a_band_fails_the_build_with_its_report(built, model, monkeypatch):
    """A twin of the low gait with gamma = "auto" never wins (low is as cheap per metre): the build must
    not stop with an exception before its report, but go on, fail, and name the gait and the fix."""
    r0, _ = built
    cfg0 = config.default()
    twin = dataclasses.replace(next(g for g in cfg0.gaits if g.name == "low"), name="twin", label="5", gamma="auto")
    cfg = dataclasses.replace(cfg0, gaits=cfg0.gaits + (twin,))
    twin_result = dataclasses.replace(next(g for g in r0.gaits if g.name == "low"), name="twin")
    monkeypatch.setattr(build, "design_waypoints", lambda model_, cfg_, params, progress=True, log=print, workers=None:
                        (r0.waypoints.states[0], list(r0.gaits) + [twin_result], r0.stop))
    r = build.run(model, cfg, out=None, progress=False)
    assert not r.ok and not r.bands["twin"].exists and "twin" in r.gammas
    (line,) = [x for x in build.outside_bands(r) if x.startswith("twin:")]
    assert line.startswith("twin: no gamma settles on its cycle") and 'it has gamma = "auto"' in line
    assert "make it a transition gait" in line


def test_every_shipped_configuration_loads():
    """configs/*.toml parse and validate (a key renamed in graphbuild/config.py would break them)."""
    from pathlib import Path
    folder = Path(__file__).resolve().parent.parent / "configs"
    files = sorted(folder.glob("*.toml"))
    assert {f.name for f in files} >= {"added-gait.toml", "nelder-mead.toml", "robust.toml", "polished.toml"}
    for f in files:
        cfg = config.load(f)
        assert cfg.gaits and all(g.name for g in cfg.gaits)
    assert config.load(folder / "polished.toml").optimizer.polish
