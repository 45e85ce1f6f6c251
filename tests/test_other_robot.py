"""Another robot from the command line: the runtime runs any graph file it can verify, with the robot's
parameters taken from the file (the controller's model), and plant parameters drawn around those."""
import json

import numpy as np
import pytest

import runtime
from graphbuild import graphfile


@pytest.fixture(scope="module")
def heavy_file(graphs, tmp_path_factory):
    """The default graphs re-written as built for a 25 kg body (a file the default robot's check refused)."""
    gs = graphs
    p = np.array(gs.params)
    p[gs.param_layout.index("m_body")] = 25.0
    path = tmp_path_factory.mktemp("heavy") / "heavy.h5"
    e = gs.edges
    graphfile.write(path, waypoints=gs.waypoints, names=gs.waypoint_names, gaits=gs.gaits, modes=gs.modes,
                    after_impact=gs.after_impact, durations=gs.durations,
                    edges=dict(source=e.source, target=e.target, duration=e.duration_index, jstar=e.jstar,
                               travel=e.travel, margins=e.margins, margin_names=list(e.margin_names)),
                    graphs={k: dict(gamma=g.gamma, n_steps=g.n_steps, successor=g.successor, value=g.value)
                            for k, g in gs.graphs.items()},
                    params=p, param_layout=list(gs.param_layout), R=gs.R, library_hash=gs.library_hash,
                    config=gs.config.replace("m_body = 20.0", "m_body = 25.0"))
    return path


def test_the_files_parameters_are_the_robots(model, heavy_file):
    gs = runtime.load_graphs(heavy_file, model=model)
    i = gs.param_layout.index("m_body")
    assert gs.params[i] == 25.0 and model.params[i] == 20.0
    r = runtime.simulate(model=model, graphs=gs, max_time=2.0)
    assert r.params_controller[i] == 25.0 and r.params_plant[i] == 25.0
    r = runtime.simulate(model=model, graphs=gs, model_error=0.03, seed=1, max_time=2.0)
    assert r.params_controller[i] == 25.0
    rel = r.params_plant / r.params_controller - 1
    assert np.all(np.abs(rel) <= 0.03 + 1e-12) and r.params_plant[i] != 25.0


@pytest.mark.parametrize("how", ["option", "environment"])
def test_the_command_line_runs_another_robots_file(model, heavy_file, tmp_path, monkeypatch, capsys, how):
    from runtime.analysis import cli
    args = ["simulate", "--out", str(tmp_path), "--no-figures"]
    if how == "option":
        args += ["--graphs", str(heavy_file)]
    else:
        monkeypatch.setenv("GBMPC_GRAPHS", str(heavy_file))
    rc = cli.main(args)
    captured = capsys.readouterr()
    assert rc in (0, 1), captured.err        # 1: the robot fell; never 2, a refused file
    assert "built for another model" not in captured.err and "error" not in captured.err
    assert json.loads((tmp_path / "summary.json").read_text())["impacts"] >= 1
