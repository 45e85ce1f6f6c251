"""What a new user hit from the README alone: outputs that overwrite each other, flags that did
nothing, inputs refused only after long work, a gait list silently replaced, a raw Dask traceback."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from graphbuild import config
from graphbuild.config import ConfigError

REPO = Path(__file__).resolve().parent.parent
GAIT = '[[gait]]\nname = "fast"\nstride = 0.3\nperiod = 0.45\nclearance = 0.04\ngamma = 9000.0\n'


def test_a_single_run_does_not_overwrite_the_demos_summary(model, graphs, tmp_path, monkeypatch, capsys):
    from runtime.analysis import cli
    monkeypatch.chdir(tmp_path)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "summary.json").write_text("demo")
    assert cli.main(["simulate", "--graphs", str(graphs.path), "--no-figures"]) == 0
    assert (tmp_path / "out" / "summary.json").read_text() == "demo"
    assert json.loads((tmp_path / "out" / "run" / "summary.json").read_text())["success"]


def test_a_custom_scenarios_figures_are_named_for_it(model, graphs, tmp_path, capsys):
    from runtime.analysis import cli
    sc = tmp_path / "short_walk.toml"
    sc.write_text('[[phase]]\ngraph = "stand"\nrest = 0.3\n[[phase]]\ngraph = "low"\nstrides = 2\n'
                  '[[phase]]\ngraph = "stand"\nrest = 0.5\n')
    rc = cli.main(["simulate", "--graphs", str(graphs.path), "--scenario", str(sc), "--out", str(tmp_path / "o"),
                   "--no-gif"])
    assert rc in (0, 1)
    names = sorted(p.name for p in (tmp_path / "o").iterdir())
    assert "short_walk_stick.png" in names and not any(n.startswith("run_") for n in names)


def test_demo_without_figures_draws_none(model, graphs, tmp_path, capsys, monkeypatch):
    from runtime.analysis import cli, figures
    drawn = []
    monkeypatch.setattr(figures, "_save", lambda fig, path, dpi=120: drawn.append(path) or path)
    assert cli.main(["simulate", "--demo", "--seeds", "1", "--graphs", str(graphs.path), "--no-figures",
                     "--out", str(tmp_path)]) == 0
    assert drawn == [] and [p.name for p in tmp_path.iterdir()] == ["summary.json"]


@pytest.mark.parametrize("value", ["1e9", "100000000", "0", "2.5"])
def test_impossible_n_steps_is_refused_before_any_work(tmp_path, value):
    proc = subprocess.run([sys.executable, "-m", "graphbuild", "--no-progress", "--set", f"n_steps={value}",
                           "--out", str(tmp_path / "g.h5"), "--build-dir", str(tmp_path / "no-library")],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    # Refused by the configuration (exit 2) before the library is even looked for.
    assert proc.returncode == 2 and "n_steps must be a positive integer at most" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_gait_tables_must_say_how_they_combine_with_the_defaults(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(GAIT)
    with pytest.raises(ConfigError, match='gaits = "extend".*gaits = "replace"'):
        config.load(path)
    path.write_text('gaits = "extend"\n' + GAIT)
    cfg = config.load(path)
    assert [g.name for g in cfg.gaits] == ["low", "high", "mid", "midlow", "fast"]
    assert cfg.gaits[-1].label == "5" and "added fast" in cfg.gaits_note
    path.write_text('gaits = "replace"\n' + GAIT)
    cfg = config.load(path)
    assert [g.name for g in cfg.gaits] == ["fast"] and "defaults dropped" in cfg.gaits_note
    path.write_text('gaits = "extend"\n' + GAIT.replace('"fast"', '"low"'))
    cfg = config.load(path)
    assert [g.name for g in cfg.gaits] == ["low", "high", "mid", "midlow"] and cfg.gaits[0].stride == 0.3
    assert cfg.gaits[0].label == "1" and "replaced the default low" in cfg.gaits_note


def test_the_build_says_which_gaits_it_uses(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('gaits = "extend"\n' + GAIT)
    proc = subprocess.run([sys.executable, "-m", "graphbuild", "--config", str(path), "--out", str(tmp_path / "g.h5"),
                           "--build-dir", str(tmp_path / "no-library")], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert 'gaits: low, high, mid, midlow, fast: the default gaits, added fast (gaits = "extend")' in proc.stdout


def test_every_configuration_key_is_documented():
    """docs/config.md names every key of the build configuration (a user adds a gait and changes the
    robot from it alone)."""
    import dataclasses
    from model.params import LAYOUT, PAIRED
    text = (REPO / "docs" / "config.md").read_text()
    tables = ("robot", "stand", "margins", "optimizer")
    assert all(f"`[{t}]`" in text for t in tables) and "`[[gait]]`" in text
    keys = [f.name for f in dataclasses.fields(config.BuildConfig)
            if f.name not in tables + ("gaits", "gaits_note")]
    keys += ["gaits"]
    for cls in (config.Gait, config.Stand, config.Margins, config.Optimizer):
        keys += [f.name for f in dataclasses.fields(cls)]
    keys += list(LAYOUT) + list(PAIRED)
    missing = [k for k in keys if f"`{k}`" not in text]
    assert not missing, f"docs/config.md lacks {missing}"
    for d in config.DEFAULT_GAITS:
        assert f"`{d.name}`" in text


def test_an_unreachable_dask_scheduler_is_one_line_with_the_fix(tmp_path):
    pytest.importorskip("distributed")
    proc = subprocess.run([sys.executable, "-m", "runtime", "sweep", "--axis", "noise", "--seeds", "1",
                           "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "1", "--out", str(tmp_path)],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    lines = [x for x in proc.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "did not answer" in lines[0] and "dask scheduler" in lines[0] and "dask worker" in lines[0]


def test_impact_event_names_are_explained_where_the_api_is(model):
    assert "left stance to right stance" in model.H.__doc__
    readme = (REPO / "README.md").read_text()
    assert 'm.H("LR", q)' in readme and "left stance to right stance" in readme


def test_gait_design_warns_naming_the_gait_when_it_has_not_converged(model):
    """Without a restart nothing confirms the optimum, and a spread limit below the final simplex's
    width flags it too: both warn, naming the gait; the report prints the warning."""
    import dataclasses
    from graphbuild import build, diagnose
    base = config.default()
    cfg = dataclasses.replace(base, gaits=base.gaits[:1],
                              optimizer=dataclasses.replace(base.optimizer, restarts=0, polish=False))
    _, results = build.design_gaits(model, cfg, model.params, progress=False, workers=1)
    r = build.BuildResult(None, None, None, results, {}, 0, {}, [])
    (w,) = diagnose.gait_warnings(r, cfg)
    assert w.startswith("WARNING: gait 'low': the design did not converge") and "no restart found" in w
    tight = dataclasses.replace(cfg, optimizer=dataclasses.replace(cfg.optimizer, spread_limit=1e-12))
    (w,) = diagnose.gait_warnings(r, tight)
    assert "above spread_limit 1e-12" in w
    lines = []
    build.report(dataclasses.replace(r, waypoints=type("W", (), {"names": []})(), durations=[],
                                     edges={"source": np.zeros(0)}), out=lines.append, cfg=cfg)
    assert any(x.startswith("WARNING: gait 'low'") for x in lines)


def test_a_polish_that_stops_early_or_is_not_kept_warns_naming_the_gait(model, monkeypatch):
    """SLSQP cut off after two iterations: either its point is kept though it has not converged, or
    the gait falls back to Nelder-Mead's; both warn, naming the gait."""
    import dataclasses
    from graphbuild import build, diagnose
    from graphbuild import polish as polish_module
    monkeypatch.setattr(polish_module, "MAX_ITER", 2)
    base = config.default()
    cfg = dataclasses.replace(base, gaits=base.gaits[:1],
                              optimizer=dataclasses.replace(base.optimizer, robust_samples=8))
    _, results = build.design_gaits(model, cfg, model.params, progress=False, workers=1)
    assert not results[0].info["polish_converged"]
    (w,) = diagnose.gait_warnings(build.BuildResult(None, None, None, results, {}, 0, {}, []), cfg)
    assert w.startswith("WARNING: gait 'low': ") and ("stopped before it converged" in w
                                                      or "polish was not kept" in w)


def test_the_default_gaits_converge(default_build):
    from graphbuild import diagnose
    assert diagnose.gait_warnings(default_build[0], config.default()) == []


def test_a_gaits_own_polish_key_overrides_the_optimizers(model, monkeypatch):
    """[[gait]] polish = true/false decides for that gait; left out, [optimizer] polish does; a value
    that is not a bool is refused; the key survives the configuration's TOML (stored in graph files)."""
    import types
    from graphbuild import build, gaits
    from graphbuild import polish as polish_module
    polished = []
    monkeypatch.setattr(gaits, "design", lambda *a, name, **k: name)

    def fake_polish(model_, params, R, limits, s_grid, g, *samples):
        polished.append(g)
        return types.SimpleNamespace(name=g, info={"polished": True, "polish_converged": True})

    monkeypatch.setattr(polish_module, "polish", fake_polish)
    for opt in (False, True):
        cfg = config.from_mapping({"optimizer": {"polish": opt}})
        polished.clear()
        for own in (True, False, None):
            g = config.Gait(f"g{own}", stride=0.3, period=0.45, clearance=0.04, polish=own)
            r = build._design_one(model, cfg, model.params, g)
            assert getattr(r, "name", r) == g.name
        assert polished == (["gTrue", "gNone"] if opt else ["gTrue"])
    with pytest.raises(config.ConfigError, match="polish must be true or false"):
        config.from_mapping({"gaits": "extend", "gait": [{"name": "brisk", "stride": 0.3, "period": 0.45,
                                                          "clearance": 0.04, "polish": "yes"}]})
    cfg = config.from_mapping({"gaits": "extend", "gait": [{"name": "brisk", "stride": 0.3, "period": 0.45,
                                                            "clearance": 0.04, "polish": True}]})
    assert "polish = true" in config.to_toml(cfg)
    assert config.load(REPO / "configs" / "polished-walking.toml").gaits[0].polish is True


@pytest.mark.slow
def test_the_default_gait_design_is_stable_to_small_changes_of_stride(model):
    """At 0.65 m/s, strides 0.300 and 0.305 m give J* 5513 and 6496 with Nelder-Mead alone (stalled on
    the penalty's cliff); the default design (polished over the sample robots) follows the stride
    smoothly."""
    import dataclasses
    from graphbuild import build
    cfg = config.default()
    nm = dataclasses.replace(cfg, optimizer=dataclasses.replace(cfg.optimizer, polish=False))
    out, out_nm = {}, {}
    for stride in (0.300, 0.305):
        g = config.Gait("brisk", stride=stride, period=stride / 0.65, clearance=0.04, gamma=9000.0)
        r = build._design_one(model, cfg, model.params, g)
        assert r.info["polished"] and r.info["polish_converged"]
        assert r.info["sample_cop_use"] <= cfg.optimizer.robust_cop + 1e-6
        out[stride] = r.jstar
        out_nm[stride] = build._design_one(model, nm, model.params, g).jstar
    assert abs(out_nm[0.305] / out_nm[0.300] - 1) > 0.1, out_nm    # what the polish removes
    assert abs(out[0.305] / out[0.300] - 1) < 0.01, out
