"""The graph file: atomic writing (graphbuild.graphfile), checked loading (runtime.graphs)."""
import ast
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from graphbuild import dp, graphfile
from graphbuild.errors import GraphBuildError
from contract import graphfile as rg
from contract.graphfile import GraphFileError, load_graphs

REPO = Path(__file__).resolve().parent.parent

CONFIG = '[dp]\nn_steps = 7\n\n[graphs]\nstand = 0.0\nlow = 6000.0\nhigh = 12000.0\n'


def make_contents(seed=0):
    """A small consistent graph set: one walking gait (a..f, c and f impact) and a stand-still waypoint."""
    rng = np.random.default_rng(seed)
    names = ["a1", "b1", "c1", "d1", "e1", "f1", "a0"]
    n = len(names)
    after = np.array([-1, -1, 3, -1, -1, 0, -1])
    pairs = [(0, 1), (1, 2), (3, 4), (4, 5), (6, 6), (6, 0), (0, 6), (1, 5), (4, 2), (3, 6)]
    source = np.array([s for s, _ in pairs for _ in range(2)])
    target = np.array([t for _, t in pairs for _ in range(2)])
    duration = np.tile([0, 1], len(pairs))
    n_edges = source.shape[0]
    jstar = rng.random(n_edges) * 100.0
    travel = np.where(source == target, 0.0, rng.random(n_edges) * 0.3)
    margins = rng.standard_normal((n_edges, 3))
    graphs = {}
    for gname, gamma in (("stand", 0.0), ("low", 6000.0), ("high", 12000.0)):
        cost = dp.edge_costs(jstar, travel, gamma)
        succ, value = dp.solve_graph(n, source, target, after, cost, 7)
        graphs[gname] = {"gamma": gamma, "n_steps": 7, "successor": succ, "value": value}
    return dict(
        waypoints=rng.standard_normal((n, 10)),
        names=names,
        gaits=["walk"] * 6 + ["stand"],
        modes=["L", "L", "L", "R", "R", "R", "L"],
        after_impact=after,
        durations=np.array([0.25, 0.4]),
        edges=dict(source=source, target=target, duration=duration, jstar=jstar, travel=travel,
                   margins=margins),
        margin_names=["lambda_y", "cop", "clearance"],
        graphs=graphs,
        params=rng.random(4) + 0.5,
        param_layout=["m_body", "l_thigh", "l_shank", "g"],
        R=np.diag([1.0, 2.0, 3.0, 4.0, 5.0]),
        library_hash="f00dcafe" * 8,
        config=CONFIG,
        extra={"builder": "tests", "seed": np.int64(seed)},
        created="2026-01-02T03:04:05Z",
    )


@pytest.fixture
def contents():
    return make_contents()


@pytest.fixture
def good_file(tmp_path, contents):
    return graphfile.write(tmp_path / "graphs.h5", **contents)


class FakeModel:
    def __init__(self, manifest_hash, params, param_layout):
        self.manifest_hash = manifest_hash
        self.params = np.asarray(params)
        self.param_layout = tuple(param_layout)


def rechecksum(path):
    """Recompute both checksums (contents, then file bytes) after an in-place edit, so that a later check
    is the one that fires."""
    with h5py.File(path, "r+") as f:
        datasets, attrs = rg.read_tree(f)
        f.attrs["checksum"] = rg.content_digest(datasets, attrs)
    graphfile.seal(path)


def refused(path, match, model=None):
    with pytest.raises(GraphFileError, match=match) as info:
        load_graphs(path, model=model)
    assert "make graphs" in str(info.value)
    assert str(path) in str(info.value)
    return info.value


# ------------------------------------------------------------------------------------------------------

def test_round_trip_of_every_array_and_attribute(good_file, contents):
    gs = load_graphs(good_file)
    c = contents
    np.testing.assert_array_equal(gs.waypoints, c["waypoints"])
    assert gs.waypoints.dtype == np.float64 and gs.waypoints.shape == (7, 10)
    assert list(gs.waypoint_names) == c["names"]
    assert list(gs.gaits) == c["gaits"]
    assert list(gs.modes) == c["modes"]
    np.testing.assert_array_equal(gs.after_impact, c["after_impact"])
    assert gs.after_impact.dtype == np.int64
    np.testing.assert_array_equal(gs.durations, c["durations"])
    e = c["edges"]
    for k in ("source", "target", "jstar", "travel", "margins"):
        np.testing.assert_array_equal(getattr(gs.edges, k), e[k])
    np.testing.assert_array_equal(gs.edges.duration_index, e["duration"])
    np.testing.assert_array_equal(gs.edges.duration, c["durations"][e["duration"]])
    assert gs.edges.duration.dtype == np.float64
    np.testing.assert_array_equal(gs.edges.dest, dp.effective_targets(e["target"], c["after_impact"]))
    assert gs.edges.margin_names == tuple(c["margin_names"])
    assert len(gs.edges) == e["source"].shape[0]
    assert set(gs.graphs) == {"stand", "low", "high"}
    for name, g in c["graphs"].items():
        got = gs.graphs[name]
        assert got.name == name and got.gamma == g["gamma"] and got.n_steps == g["n_steps"]
        np.testing.assert_array_equal(got.successor, g["successor"])
        np.testing.assert_array_equal(got.value, g["value"])  # bit-exact
    np.testing.assert_array_equal(gs.params, c["params"])
    assert gs.param_layout == tuple(c["param_layout"])
    np.testing.assert_array_equal(gs.R, c["R"])
    assert gs.library_hash == c["library_hash"]
    assert gs.config == CONFIG
    assert gs.created == c["created"]
    assert gs.schema_version == 1 and gs.checksum.startswith("sha256:")
    assert gs.units["edges/jstar"].startswith("(N m)^2 s")
    assert gs.extra["builder"] == "tests" and gs.extra["seed"] == 0
    assert gs.path == str(good_file)


def test_file_layout_is_as_documented(good_file):
    with h5py.File(good_file, "r") as f:
        assert f.attrs["format"] == "gbmpc-graphs"
        assert f.attrs["schema_version"] == 1
        assert json.loads(f.attrs["units"])["durations"] == "s"
        assert f["waypoints/state"].dtype == np.float64
        assert f["waypoints/name"].asstr()[0] == "a1"
        assert f["edges/source"].dtype == np.int64
        assert list(f["edges/margins"].attrs["names"]) == ["lambda_y", "cop", "clearance"]
        assert f["graphs/low"].attrs["gamma"] == 6000.0
        assert f["graphs/low/successor"].shape == (7,)
    doc = (REPO / "docs" / "graph-file.md").read_text()
    for item in ("/waypoints/state", "/waypoints/after_impact", "/edges/margins", "/graphs/<name>",
                 "schema_version", "checksum", "make graphs"):
        assert item in doc


def test_default_created_is_iso_utc(tmp_path, contents):
    contents.pop("created")
    gs = load_graphs(graphfile.write(tmp_path / "g.h5", **contents))
    assert gs.created.endswith("Z") and gs.created[4] == "-" and gs.created[10] == "T"


def test_lookups_and_immutability(good_file, contents):
    gs = load_graphs(good_file)
    assert gs.index("d1") == 3
    with pytest.raises(KeyError, match="no waypoint named 'zz'"):
        gs.index("zz")
    for w in range(7):
        assert gs.edge_of("low", w) == contents["graphs"]["low"]["successor"][w]
    assert gs.edge_of("low", gs.index("c1")) == -1
    with pytest.raises(KeyError, match="no graph named"):
        gs.edge_of("fast", 0)
    with pytest.raises(IndexError):
        gs.edge_of("low", 7)
    with pytest.raises(ValueError):
        gs.edges.jstar[0] = 1.0  # read-only arrays
    with pytest.raises(dataclasses.FrozenInstanceError):
        gs.library_hash = "x"
    with pytest.raises(TypeError):
        gs.graphs["new"] = gs.graphs["low"]


def test_default_path_from_environment(good_file, monkeypatch):
    monkeypatch.setenv("GBMPC_GRAPHS", str(good_file))
    assert load_graphs().path == str(good_file)
    monkeypatch.delenv("GBMPC_GRAPHS")
    assert rg.default_path() == REPO / "build" / "graphs.h5"


# ------------------------------------------------------------------------------------------------------
# Atomic writing

def test_failed_write_leaves_no_file(tmp_path, contents):
    contents["extra"] = {"bad": object()}  # h5py cannot store it: fails in the middle of the write
    with pytest.raises(TypeError):
        graphfile.write(tmp_path / "graphs.h5", **contents)
    assert os.listdir(tmp_path) == []


def test_failed_write_keeps_the_existing_file(good_file, contents, monkeypatch):
    before = good_file.read_bytes()
    calls = {"n": 0}
    original = h5py.Group.create_dataset

    def failing(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 8:
            raise OSError("disk full (simulated)")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", failing)
    changed = make_contents(seed=1)
    with pytest.raises(OSError, match="simulated"):
        graphfile.write(good_file, **changed)
    assert calls["n"] == 8
    assert sorted(os.listdir(good_file.parent)) == ["graphs.h5"]
    assert good_file.read_bytes() == before
    monkeypatch.undo()
    gs = load_graphs(good_file)
    np.testing.assert_array_equal(gs.waypoints, contents["waypoints"])


def test_inconsistent_contents_are_refused_before_replacing(good_file, contents):
    before = good_file.read_bytes()
    succ = contents["graphs"]["low"]["successor"]
    succ[0] = succ[1]  # an edge that leaves b1, not a1
    with pytest.raises(GraphBuildError, match="do not leave those waypoints"):
        graphfile.write(good_file, **contents)
    assert sorted(os.listdir(good_file.parent)) == ["graphs.h5"]
    assert good_file.read_bytes() == before


@pytest.mark.parametrize("change, match", [
    (lambda c: c["edges"].pop("travel"), "missing \\['travel'\\]"),
    (lambda c: c["edges"].update(speed=np.zeros(20)), "unknown keys \\['speed'\\]"),
    (lambda c: c.update(config="not = [toml"), "not valid TOML"),
    (lambda c: c.update(names=["a"] * 6), "names has 6 entries"),
    (lambda c: c.update(extra={"checksum": "x"}), "overwrite"),
    (lambda c: c.update(R=np.eye(4)), "R has shape"),
])
def test_writer_rejects_bad_arguments(tmp_path, contents, change, match):
    change(contents)
    with pytest.raises(GraphBuildError, match=match):
        graphfile.write(tmp_path / "g.h5", **contents)
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------------------------------------------------
# Refusals: each names the problem and the rebuild command

def test_missing_file_is_refused(tmp_path):
    refused(tmp_path / "nope.h5", "not found")


def test_truncated_file_is_refused(good_file):
    data = good_file.read_bytes()
    good_file.write_bytes(data[: len(data) // 2])
    refused(good_file, "truncated")


def test_garbage_file_is_refused(tmp_path):
    path = tmp_path / "graphs.h5"
    path.write_bytes(np.random.default_rng(0).bytes(5000))
    refused(path, "not a readable HDF5 file")


def test_foreign_hdf5_file_is_refused(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f.create_dataset("x", data=np.arange(3))
    refused(path, "not a gbmpc graph file")
    # Another program's file with a valid gbmpc checksum: refused by its format attribute.
    with h5py.File(path, "w", userblock_size=512) as f:
        f.attrs["format"] = "someone-elses-graphs"
    graphfile.seal(path)
    refused(path, "someone-elses-graphs")


def test_future_schema_version_is_refused(good_file):
    with h5py.File(good_file, "r+") as f:
        f.attrs["schema_version"] = np.int64(2)
    rechecksum(good_file)
    refused(good_file, "schema version 2 is newer")


def test_flipped_value_is_refused_by_the_checksum(good_file):
    with h5py.File(good_file, "r+") as f:
        f["edges/jstar"][3] = f["edges/jstar"][3] * (1 + 1e-15) + 1e-300
    refused(good_file, "file checksum mismatch")
    graphfile.seal(good_file)   # the bytes' checksum renewed: the contents' checksum still catches it
    refused(good_file, "checksum mismatch \\(stored")


def test_flipped_text_is_refused_by_the_checksum(good_file):
    with h5py.File(good_file, "r+") as f:
        f.attrs["config"] = CONFIG.replace("6000", "6001")
    refused(good_file, "file checksum mismatch")
    graphfile.seal(good_file)
    refused(good_file, "checksum mismatch \\(stored")


def test_flipped_byte_on_disk_is_refused(good_file):
    with h5py.File(good_file, "r") as f:
        offset = f["graphs/high/value"].id.get_offset()
    data = bytearray(good_file.read_bytes())
    data[offset + 2] ^= 0x10
    good_file.write_bytes(bytes(data))
    refused(good_file, "checksum mismatch")


@pytest.mark.parametrize("edit, match", [
    (lambda f: f["edges/target"].__setitem__(0, 99), "/edges/target out of range"),
    (lambda f: f["edges/duration"].__setitem__(1, 2), "/edges/duration out of range"),
    (lambda f: f["graphs/stand/successor"].__setitem__(0, 1000), "successor out of range"),
    (lambda f: f["graphs/stand/successor"].__setitem__(2, 0), "impact waypoints \\['c1'\\] have a successor"),
    (lambda f: f["graphs/stand/successor"].__setitem__(0, -1), "\\['a1'\\] have no successor"),
    (lambda f: f["graphs/low/value"].__setitem__(5, 1.0), "impact waypoints \\['f1'\\] differ"),
    (lambda f: f["graphs/low/value"].__setitem__(1, np.inf), "non-finite"),
    (lambda f: f["waypoints/mode"].__setitem__(0, "X"), "must be 'L' or 'R'"),
    (lambda f: f["waypoints/after_impact"].__setitem__(2, 5), "land on impact waypoints"),
    (lambda f: f["edges/margins"].attrs.__setitem__("names", ["a", "b"]), "margins@names"),
    (lambda f: f.__delitem__("edges/travel"), "/edges/travel is missing"),
])
def test_inconsistent_file_is_refused(good_file, edit, match):
    with h5py.File(good_file, "r+") as f:
        edit(f)
    rechecksum(good_file)
    refused(good_file, match)


def test_shape_mismatch_is_refused(good_file):
    with h5py.File(good_file, "r+") as f:
        del f["edges/jstar"]
        f.create_dataset("edges/jstar", data=np.ones(3))
    rechecksum(good_file)
    refused(good_file, "/edges/jstar has shape \\(3,\\), expected \\(20\\)")


def test_model_check(good_file, contents):
    c = contents
    gs = load_graphs(good_file, model=FakeModel(c["library_hash"], c["params"], c["param_layout"]))
    assert gs.library_hash == c["library_hash"]
    refused(good_file, "library_hash differs.*'deadbeef'",
            model=FakeModel("deadbeef", c["params"], c["param_layout"]))
    layout = list(c["param_layout"])
    layout[1] = "l_femur"
    refused(good_file, "param_layout differs.*only in the file: \\['l_thigh'\\]",
            model=FakeModel(c["library_hash"], c["params"], layout))
    refused(good_file, "same names, different order",
            model=FakeModel(c["library_hash"], c["params"], c["param_layout"][::-1]))
    params = c["params"].copy()
    params[2] *= 1.03
    # Another robot's file: the library fits, its parameters are the file's (what the runtime uses) ...
    gs = load_graphs(good_file, model=FakeModel(c["library_hash"], params, c["param_layout"]))
    np.testing.assert_array_equal(gs.params, c["params"])
    # ... unless the caller asks for particular ones.
    with pytest.raises(GraphFileError, match="params differ: l_shank") as info:
        load_graphs(good_file, model=FakeModel(c["library_hash"], params, c["param_layout"]), params=params)
    assert f"python -m graphbuild --config YOUR.toml --out {good_file}" in str(info.value)


# ------------------------------------------------------------------------------------------------------

def test_contract_imports_only_numpy_h5py_and_stdlib():
    """The graph-file format and the manifest are shared by the offline stage and the runtime: they
    depend on neither (nor on casadi)."""
    allowed = set(sys.stdlib_module_names) | {"numpy", "h5py", "__future__", ".", "contract"}
    for f in sorted((REPO / "contract").glob("*.py")):
        roots = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                roots |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                roots.add("." if node.level else node.module.split(".")[0])
        assert roots <= allowed, (f.name, roots - allowed)
    code = ("import sys, contract.graphfile, contract.manifest, contract.layouts; "
            "bad = [m for m in ('casadi', 'model', 'codegen', 'graphbuild', 'runtime') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


def test_the_layers_import_only_what_they_need():
    """`import runtime` loads neither the simulator nor matplotlib, the control core loads no simulator,
    and the graph build loads the compiled-model loader but not the controller."""
    cases = {
        "import runtime; runtime.load_model; runtime.load_graphs":
            ("casadi", "matplotlib", "runtime.sim", "runtime.analysis", "runtime.core.controller"),
        "import runtime; runtime.Controller":
            ("casadi", "matplotlib", "runtime.sim", "runtime.analysis"),
        "import runtime; runtime.simulate": ("casadi", "matplotlib", "runtime.analysis"),
        "import graphbuild.build": ("runtime.core.controller", "runtime.sim", "matplotlib"),
    }
    for code, banned in cases.items():
        probe = (f"import sys, warnings; warnings.simplefilter('error'); {code}; "
                 f"bad = [m for m in {banned!r} if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
        done = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True)
        assert done.returncode == 0, (code, done.stdout + done.stderr)


def test_python_m_runtime_runs_without_a_warning():
    done = subprocess.run([sys.executable, "-W", "error", "-m", "runtime", "--help"], cwd=REPO,
                          capture_output=True, text=True)
    assert done.returncode == 0 and "simulate" in done.stdout and not done.stderr, done.stdout + done.stderr
