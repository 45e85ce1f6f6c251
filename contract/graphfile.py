"""The graph file's format (docs/graph-file.md) and its reader: the file loaded into memory, checked,
as a frozen ``GraphSet``.

Only numpy, h5py and the standard library: graphbuild/graphfile.py writes with these definitions, the
runtime reads with them. The content checksum (``content_digest``) lives here too, so writer and reader
share one definition.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import struct
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Optional

import h5py
import numpy as np

from . import filesum

__all__ = [
    "GraphFileError", "GraphSet", "Edges", "Graph", "Refused", "load_graphs", "default_path", "content_digest",
    "FORMAT", "SCHEMA_VERSION", "REBUILD", "rebuild_command",
]

FORMAT = "gbmpc-graphs"
SCHEMA_VERSION = 1
REBUILD = "rebuild it with `make graphs`"
ENV_PATH = "GBMPC_GRAPHS"
CHECKSUM_ATTR = "checksum"
N_STATE = 10
N_INPUT = 5

# Root attributes the format defines; any other root attribute is an "extra" attribute.
ROOT_ATTRS = ("format", "schema_version", "created", "params", "param_layout", "R", "library_hash",
              "config", "units", CHECKSUM_ATTR)


class GraphFileError(ValueError):
    """The graph file is missing, unreadable, foreign, corrupt, inconsistent, or built for another model.

    ``reason`` is the problem alone; the message adds the file and the command that fixes it
    (``fix``; default: the rebuild command for that file, ``rebuild_command``).
    """

    def __init__(self, reason: str, path=None, fix: Optional[str] = None):
        self.reason = reason
        self.path = None if path is None else str(path)
        self.fix = fix if fix is not None else rebuild_command(path)
        where = f"graph file {self.path}: " if path is not None else "graph file: "
        super().__init__(f"{where}{reason}; {self.fix}")

    def __reduce__(self):  # crossing a process boundary (sweep workers) keeps reason, path and fix apart
        return (type(self), (self.reason, self.path, self.fix))


def rebuild_command(path=None) -> str:
    """How to rebuild the graph file at ``path``: `make graphs` builds build/graphs.h5 for the default
    robot; any other file (another robot or configuration) is rebuilt by graphbuild with its own config."""
    if path is None or Path(path).resolve() == _default_file():
        return REBUILD + " (or `python -m graphbuild --config YOUR.toml` for another robot)"
    return (f"rebuild it with `python -m graphbuild --config YOUR.toml --out {path}` "
            "(`make graphs` builds only the default robot's build/graphs.h5)")


def _default_file() -> Path:
    return (Path(__file__).resolve().parent.parent / "build" / "graphs.h5").resolve()


class _Invalid(Exception):
    """Internal: a problem found while checking a file's contents (turned into GraphFileError)."""


def default_path() -> Path:
    """``$GBMPC_GRAPHS`` if set, else ``<repo>/build/graphs.h5`` (repo: the folder holding ``contract/``)."""
    env = os.environ.get(ENV_PATH)
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent / "build" / "graphs.h5"


# ---------------------------------------------------------------------------------------------------------
# Generic reading and the checksum

def _is_string_array(a) -> bool:
    return isinstance(a, np.ndarray) and a.dtype.kind in "OUS"


def _to_str(x) -> str:
    """Text as str, refused (never raised as a UnicodeError) when it is not valid UTF-8."""
    try:
        if isinstance(x, bytes):
            return x.decode("utf-8")
        if isinstance(x, str):
            x.encode("utf-8")   # a surrogate escape h5py let through would fail the digest later
            return x
    except UnicodeError:
        raise _Invalid("text that is not valid UTF-8") from None
    raise _Invalid(f"expected text, found {type(x).__name__}")


def _read_value(obj):
    """A dataset's contents in memory: numeric ndarray, or object ndarray of str for text."""
    if h5py.check_string_dtype(obj.dtype) is not None:
        data = obj.asstr()[()]
        if isinstance(data, np.ndarray):
            return np.array([_to_str(x) for x in data.ravel()], dtype=object).reshape(data.shape)
        return _to_str(data)
    if obj.dtype.kind not in "biuf":
        raise _Invalid(f"dataset {obj.name} has unsupported dtype {obj.dtype}")
    return np.asarray(obj[()])


def _norm_attr(v):
    if isinstance(v, (str, bytes)):
        return _to_str(v)
    a = np.asarray(v)
    if a.dtype.kind in "OUS":
        return np.array([_to_str(x) for x in a.ravel()], dtype=object).reshape(a.shape)
    if a.dtype.kind not in "biuf":
        raise _Invalid(f"attribute of unsupported dtype {a.dtype}")
    return a


def read_tree(f) -> tuple:
    """Everything in an open HDF5 file: ``({"/path": value}, {("/path", attr): value})``."""
    datasets, attrs = {}, {}

    def visit(group, prefix):
        for k in group.attrs.keys():
            attrs[(prefix or "/", k)] = _norm_attr(group.attrs[k])
        for name in sorted(group.keys()):
            obj = group[name]
            path = f"{prefix}/{name}"
            if isinstance(obj, h5py.Group):
                visit(obj, path)
            elif isinstance(obj, h5py.Dataset):
                datasets[path] = _read_value(obj)
                for k in obj.attrs.keys():
                    attrs[(path, k)] = _norm_attr(obj.attrs[k])
            else:
                raise _Invalid(f"unsupported object at {path}")

    visit(f, "")
    return datasets, attrs


def _feed(h, value) -> None:
    def put(b: bytes):
        h.update(struct.pack("<Q", len(b)))
        h.update(b)

    if isinstance(value, str):
        put(b"str")
        put(value.encode("utf-8"))
        return
    a = np.asarray(value)
    put(repr(tuple(a.shape)).encode())
    if a.dtype.kind in "OUS":
        put(b"strings")
        for x in a.ravel():
            put(_to_str(x).encode("utf-8"))
    else:
        le = a.dtype.newbyteorder("<")
        put(le.str.encode())
        put(np.ascontiguousarray(a, dtype=le).tobytes())


def content_digest(datasets: Mapping, attrs: Mapping) -> str:
    """sha256 over every dataset and attribute (path, dtype, shape, bytes) in sorted order, but the checksum.

    Returns ``"sha256:<hex>"``. Text is hashed as UTF-8, numbers as little-endian bytes of their dtype.
    """
    h = hashlib.sha256()
    for path in sorted(datasets):
        h.update(b"D")
        _feed(h, path)
        _feed(h, datasets[path])
    for key in sorted(attrs):
        if key == ("/", CHECKSUM_ATTR):
            continue
        h.update(b"A")
        _feed(h, f"{key[0]}@{key[1]}")
        _feed(h, attrs[key])
    return "sha256:" + h.hexdigest()


# ---------------------------------------------------------------------------------------------------------
# The in-memory result

def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Edges:
    """Edge candidates; all arrays (E,), read-only.

    ``source``/``target`` waypoint indices (the target may be an impact waypoint); ``dest`` the effective
    destination (``after_impact[target]`` for an impact target); ``duration`` seconds; ``duration_index``
    into ``GraphSet.durations``; ``jstar`` (N m)^2 s; ``travel`` m; ``margins`` (E, k) with ``margin_names``.
    """

    source: np.ndarray
    target: np.ndarray
    dest: np.ndarray
    duration: np.ndarray
    duration_index: np.ndarray
    jstar: np.ndarray
    travel: np.ndarray
    margins: np.ndarray
    margin_names: tuple

    def __len__(self) -> int:
        return int(self.source.shape[0])


@dataclass(frozen=True)
class Refused:
    """The optional /refused group: the candidates the build refused and the first check each failed;
    arrays (C,), read-only. ``source``/``target``/``duration_index``/``duration`` as in Edges; ``jstar``
    and ``travel`` (J* may be non-finite); ``margins`` (C, k) the edge margins with ``margin_names``;
    ``constraint`` the check's name (an edge-margin name, "jstar", "impact_conditions" or a build rule);
    ``at`` normalized time along the edge (NaN: not a point of the edge); ``value`` and ``limit`` the
    measured quantity there and what the check demands (NaN where none)."""

    source: np.ndarray
    target: np.ndarray
    duration: np.ndarray
    duration_index: np.ndarray
    jstar: np.ndarray
    travel: np.ndarray
    margins: np.ndarray
    margin_names: tuple
    constraint: tuple
    at: np.ndarray
    value: np.ndarray
    limit: np.ndarray

    def __len__(self) -> int:
        return int(self.source.shape[0])


@dataclass(frozen=True)
class Graph:
    """One graph (one gamma): ``successor`` (n,) edge index or -1 (impact waypoints), ``value`` (n,)
    N-step optimal cost ((N m)^2 s), ``gamma`` ((N m)^2 s per metre), ``n_steps``."""

    name: str
    gamma: float
    n_steps: int
    successor: np.ndarray
    value: np.ndarray


@dataclass(frozen=True)
class GraphSet:
    """The whole graph file in memory (arrays read-only). See docs/graph-file.md for units."""

    path: str
    waypoints: np.ndarray
    waypoint_names: tuple
    gaits: tuple
    modes: tuple
    after_impact: np.ndarray
    durations: np.ndarray
    edges: Edges
    graphs: Mapping[str, Graph]
    params: np.ndarray
    param_layout: tuple
    R: np.ndarray
    library_hash: str
    config: str
    created: str
    units: Mapping[str, str]
    checksum: str
    schema_version: int
    extra: Mapping[str, object] = field(default_factory=dict)
    refused: Optional[Refused] = None   # None: a file built without the optional /refused group

    @property
    def n_waypoints(self) -> int:
        return int(self.waypoints.shape[0])

    def index(self, name: str) -> int:
        """The index of the waypoint called ``name``; KeyError naming the known ones otherwise."""
        try:
            return self.waypoint_names.index(name)
        except ValueError:
            raise KeyError(f"no waypoint named {name!r}; known: {', '.join(self.waypoint_names)}") from None

    def edge_of(self, graph_name: str, waypoint_index: int) -> int:
        """The edge graph ``graph_name`` takes from a waypoint (-1 at an impact waypoint)."""
        if graph_name not in self.graphs:
            raise KeyError(f"no graph named {graph_name!r}; known: {', '.join(self.graphs)}")
        i = int(waypoint_index)
        if not 0 <= i < self.n_waypoints:
            raise IndexError(f"waypoint index {waypoint_index} out of range [0, {self.n_waypoints})")
        return int(self.graphs[graph_name].successor[i])

    def settled_cycle(self, graph_name: str, start: int) -> tuple:
        """The cycle graph ``graph_name``'s walk from waypoint ``start`` settles on: waypoint indices in
        order of travel, from the first one the walk meets twice (an impact waypoint steps to its
        landing, an ordinary one along its successor edge to that edge's destination). Empty when the
        walk reaches a waypoint without an edge."""
        succ = self.graphs[graph_name].successor
        w, seen, path = int(start), {}, []
        while w not in seen:
            seen[w] = len(path)
            path.append(w)
            if self.after_impact[w] >= 0:
                w = int(self.after_impact[w])
            elif succ[w] >= 0:
                w = int(self.edges.dest[succ[w]])
            else:
                return ()
        return tuple(path[seen[w]:])


# ---------------------------------------------------------------------------------------------------------
# Checking and assembling

def _get(datasets, path):
    if path not in datasets:
        raise _Invalid(f"dataset {path} is missing")
    return datasets[path]


def _attr(attrs, path, name):
    if (path, name) not in attrs:
        raise _Invalid(f"attribute {name!r} of {path} is missing")
    return attrs[(path, name)]


def _numeric(a, path, kind, shape):
    if not isinstance(a, np.ndarray) or a.dtype.kind not in kind:
        raise _Invalid(f"{path} must be numeric ({'integer' if kind == 'iu' else 'float'}), "
                       f"found {getattr(a, 'dtype', type(a).__name__)}")
    if len(shape) != a.ndim or any(s is not None and s != t for s, t in zip(shape, a.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise _Invalid(f"{path} has shape {a.shape}, expected {want}")
    return a.astype(np.int64 if kind == "iu" else np.float64, copy=False)


def _strings(a, path, n):
    if not _is_string_array(a) or a.ndim != 1 or (n is not None and a.shape[0] != n):
        raise _Invalid(f"{path} must be a text array of length {n}, found "
                       f"{getattr(a, 'shape', type(a).__name__)}")
    return tuple(str(x) for x in a)


def _scalar(v, what, kind):
    a = np.asarray(v)
    if a.size != 1 or a.dtype.kind not in kind:
        raise _Invalid(f"{what} must be a single {'integer' if kind == 'iu' else 'number'}, found {v!r}")
    return a.reshape(()).item()


def _text(v, what):
    if not isinstance(v, str):
        raise _Invalid(f"{what} must be text, found {type(v).__name__}")
    return v


def _in_range(a, lo, hi, what):
    bad = np.flatnonzero((a < lo) | (a >= hi))
    if bad.size:
        raise _Invalid(f"{what} out of range [{lo}, {hi}) at positions {bad[:10].tolist()}")


def _assemble(path, datasets, attrs) -> GraphSet:
    fmt = attrs.get(("/", "format"))
    if fmt != FORMAT:
        raise _Invalid(f"not a gbmpc graph file (root attribute format is {fmt!r}, expected {FORMAT!r})")
    version = _scalar(_attr(attrs, "/", "schema_version"), "schema_version", "iu")
    if version != SCHEMA_VERSION:
        newer = "newer" if version > SCHEMA_VERSION else "older"
        raise _Invalid(f"schema version {version} is {newer} than the one this code reads ({SCHEMA_VERSION})")
    stored = _attr(attrs, "/", CHECKSUM_ATTR)
    actual = content_digest(datasets, attrs)
    if stored != actual:
        raise _Invalid(f"checksum mismatch (stored {stored}, contents hash to {actual}): the file is corrupt "
                       "or was changed after it was written")

    state = _numeric(_get(datasets, "/waypoints/state"), "/waypoints/state", "f", (None, N_STATE))
    n = state.shape[0]
    names = _strings(_get(datasets, "/waypoints/name"), "/waypoints/name", n)
    if len(set(names)) != n:
        dup = sorted({x for x in names if names.count(x) > 1})
        raise _Invalid(f"waypoint names are not unique: {dup}")
    gaits = _strings(_get(datasets, "/waypoints/gait"), "/waypoints/gait", n)
    modes = _strings(_get(datasets, "/waypoints/mode"), "/waypoints/mode", n)
    bad = [i for i, m in enumerate(modes) if m not in ("L", "R")]
    if bad:
        raise _Invalid(f"/waypoints/mode must be 'L' or 'R', found {modes[bad[0]]!r} at waypoint {names[bad[0]]}")
    after = _numeric(_get(datasets, "/waypoints/after_impact"), "/waypoints/after_impact", "iu", (n,))
    _in_range(after, -1, n, "/waypoints/after_impact")
    impact = after >= 0
    chained = np.flatnonzero(impact & impact[np.maximum(after, 0)])
    if chained.size:
        raise _Invalid(f"impact waypoints {[names[i] for i in chained]} land on impact waypoints")
    if not np.all(np.isfinite(state)):
        raise _Invalid("/waypoints/state holds non-finite values")

    durations = _numeric(_get(datasets, "/durations"), "/durations", "f", (None,))
    m = durations.shape[0]
    if not np.all(np.isfinite(durations) & (durations > 0)):
        raise _Invalid("/durations must be finite and positive")

    source = _numeric(_get(datasets, "/edges/source"), "/edges/source", "iu", (None,))
    n_edges = source.shape[0]
    target = _numeric(_get(datasets, "/edges/target"), "/edges/target", "iu", (n_edges,))
    dur_i = _numeric(_get(datasets, "/edges/duration"), "/edges/duration", "iu", (n_edges,))
    jstar = _numeric(_get(datasets, "/edges/jstar"), "/edges/jstar", "f", (n_edges,))
    travel = _numeric(_get(datasets, "/edges/travel"), "/edges/travel", "f", (n_edges,))
    margins = _numeric(_get(datasets, "/edges/margins"), "/edges/margins", "f", (n_edges, None))
    margin_names = _strings(_attr(attrs, "/edges/margins", "names"), "/edges/margins@names", margins.shape[1])
    _in_range(source, 0, n, "/edges/source")
    _in_range(target, 0, n, "/edges/target")
    _in_range(dur_i, 0, m, "/edges/duration")
    leaving = np.flatnonzero(impact[source])
    if leaving.size:
        raise _Invalid(f"edges {leaving[:10].tolist()} leave impact waypoints")
    if not np.all(np.isfinite(jstar) & (jstar >= 0)):
        raise _Invalid("/edges/jstar must be finite and >= 0")
    if not np.all(np.isfinite(travel)):
        raise _Invalid("/edges/travel holds non-finite values")
    dest = np.where(impact[target], after[target], target)

    graphs = {}
    graph_names = sorted({p.split("/")[2] for p in datasets if p.startswith("/graphs/")}
                         | {k[0].split("/")[2] for k in attrs if k[0].startswith("/graphs/")})
    for g in graph_names:
        base = f"/graphs/{g}"
        gamma = float(_scalar(_attr(attrs, base, "gamma"), f"{base}@gamma", "iuf"))
        n_steps = int(_scalar(_attr(attrs, base, "n_steps"), f"{base}@n_steps", "iu"))
        if not np.isfinite(gamma) or n_steps < 1:
            raise _Invalid(f"{base}: gamma must be finite and n_steps >= 1 (found {gamma}, {n_steps})")
        succ = _numeric(_get(datasets, f"{base}/successor"), f"{base}/successor", "iu", (n,))
        value = _numeric(_get(datasets, f"{base}/value"), f"{base}/value", "f", (n,))
        _in_range(succ, -1, n_edges, f"{base}/successor")
        missing = np.flatnonzero(~impact & (succ < 0))
        if missing.size:
            raise _Invalid(f"{base}: waypoints {[names[i] for i in missing[:10]]} have no successor edge")
        extra_succ = np.flatnonzero(impact & (succ >= 0))
        if extra_succ.size:
            raise _Invalid(f"{base}: impact waypoints {[names[i] for i in extra_succ[:10]]} have a successor")
        wrong = np.flatnonzero((succ >= 0) & (source[np.maximum(succ, 0)] != np.arange(n)))
        if wrong.size:
            raise _Invalid(f"{base}: successor edges of waypoints {[names[i] for i in wrong[:10]]} "
                           "do not leave those waypoints")
        if not np.all(np.isfinite(value)):
            raise _Invalid(f"{base}/value holds non-finite values")
        off = np.flatnonzero(impact & (value != value[np.maximum(after, 0)]))
        if off.size:
            raise _Invalid(f"{base}: the values of impact waypoints {[names[i] for i in off[:10]]} differ "
                           "from those of the waypoints they land on")
        graphs[g] = Graph(g, gamma, n_steps, _frozen(succ), _frozen(value))

    if not graphs:
        raise _Invalid("the file holds no graphs (/graphs is empty)")

    params = _numeric(_attr(attrs, "/", "params"), "/@params", "f", (None,))
    layout = _strings(_attr(attrs, "/", "param_layout"), "/@param_layout", params.shape[0])
    R = _numeric(_attr(attrs, "/", "R"), "/@R", "f", (N_INPUT, N_INPUT))
    library_hash = _text(_attr(attrs, "/", "library_hash"), "library_hash")
    config = _text(_attr(attrs, "/", "config"), "config")
    created = _text(_attr(attrs, "/", "created"), "created")
    try:
        units = json.loads(_text(_attr(attrs, "/", "units"), "units"))
    except json.JSONDecodeError as e:
        raise _Invalid(f"units is not JSON: {e}") from None
    if not isinstance(units, dict):
        raise _Invalid("units must be a JSON object")
    extra = {k[1]: v for k, v in attrs.items() if k[0] == "/" and k[1] not in ROOT_ATTRS}

    refused = _refused(datasets, attrs, n, m) if any(p.startswith("/refused/") for p in datasets) else None
    edges = Edges(_frozen(source), _frozen(target), _frozen(dest), _frozen(durations[dur_i]), _frozen(dur_i),
                  _frozen(jstar), _frozen(travel), _frozen(margins), margin_names)
    return GraphSet(
        path=str(path), waypoints=_frozen(state), waypoint_names=names, gaits=gaits, modes=modes,
        after_impact=_frozen(after), durations=_frozen(durations), edges=edges,
        graphs=types.MappingProxyType(graphs), params=_frozen(params), param_layout=layout, R=_frozen(R),
        library_hash=library_hash, config=config, created=created, units=types.MappingProxyType(units),
        checksum=stored, schema_version=int(version), extra=types.MappingProxyType(extra), refused=refused)


def _refused(datasets, attrs, n: int, m: int) -> Refused:
    """The optional /refused group, checked like /edges (files built before it simply lack it)."""
    base = "/refused"
    source = _numeric(_get(datasets, f"{base}/source"), f"{base}/source", "iu", (None,))
    k = source.shape[0]
    target = _numeric(_get(datasets, f"{base}/target"), f"{base}/target", "iu", (k,))
    dur_i = _numeric(_get(datasets, f"{base}/duration"), f"{base}/duration", "iu", (k,))
    _in_range(source, 0, n, f"{base}/source")
    _in_range(target, 0, n, f"{base}/target")
    _in_range(dur_i, 0, m, f"{base}/duration")
    fl = {key: _numeric(_get(datasets, f"{base}/{key}"), f"{base}/{key}", "f", (k,))
          for key in ("jstar", "travel", "at", "value", "limit")}
    margins = _numeric(_get(datasets, f"{base}/margins"), f"{base}/margins", "f", (k, None))
    names = _strings(_attr(attrs, f"{base}/margins", "names"), f"{base}/margins@names", margins.shape[1])
    constraint = _strings(_get(datasets, f"{base}/constraint"), f"{base}/constraint", k)
    durations = _get(datasets, "/durations")
    return Refused(_frozen(source), _frozen(target), _frozen(np.asarray(durations, float)[dur_i]), _frozen(dur_i),
                   _frozen(fl["jstar"]), _frozen(fl["travel"]), _frozen(margins), names, constraint,
                   _frozen(fl["at"]), _frozen(fl["value"]), _frozen(fl["limit"]))


def _check_model(gs: GraphSet, model, params=None) -> None:
    """The file must fit the model's compiled library (hash and parameter names). Its parameter values
    are the robot it was built for, and the runtime uses them; only with ``params`` given must they
    equal those."""
    problems = []
    want_hash = str(model.manifest_hash)
    if gs.library_hash != want_hash:
        problems.append(f"library_hash differs: the file was built with {gs.library_hash!r}, "
                        f"the model's library is {want_hash!r}")
    layout = tuple(str(x) for x in model.param_layout)
    if layout != gs.param_layout:
        only_file = [x for x in gs.param_layout if x not in layout]
        only_model = [x for x in layout if x not in gs.param_layout]
        detail = f" (only in the file: {only_file}; only in the model: {only_model})" if only_file or only_model \
            else " (same names, different order)"
        problems.append(f"param_layout differs{detail}")
    elif params is not None:
        params = np.asarray(params, dtype=np.float64).ravel()
        if params.shape != gs.params.shape:
            problems.append(f"params differ in length: file {gs.params.shape[0]}, given {params.shape[0]}")
        else:
            diff = np.flatnonzero(params != gs.params)
            if diff.size:
                problems.append("params differ: " + ", ".join(
                    f"{layout[i]} file {float(gs.params[i])!r} given {float(params[i])!r}" for i in diff[:10]))
    if problems:
        raise _Invalid("built for another model: " + "; ".join(problems))


def load_graphs(path=None, model=None, params=None) -> GraphSet:
    """Read and check the graph file (everything in memory, the file closed).

    Parameters
    ----------
    path : path, optional
        The graph file (default ``default_path()``: $GBMPC_GRAPHS, else build/graphs.h5).
    model : Model, optional
        With a model (attributes ``manifest_hash``, ``param_layout``), the file must have been built
        against that compiled library. The robot's parameters are the file's (``GraphSet.params``, what
        the controller uses), whatever the library's defaults.
    params : array, optional
        With a model: the file must also have been built for exactly these parameters.

    Returns
    -------
    GraphSet
        Waypoints, edges, graphs (successor, value, gamma per graph), parameters, provenance.

    Raises
    ------
    GraphFileError
        A missing, unreadable, foreign, corrupt or inconsistent file, or one built for another model;
        the message names the problem and the command that rebuilds the file. Every byte is checked
        against the file's checksum (contract/filesum.py) before the HDF5 library reads any.
    """
    path = default_path() if path is None else Path(path)
    if not path.exists():
        raise GraphFileError("not found", path)
    if not path.is_file():
        raise GraphFileError("is not a regular file", path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise GraphFileError(f"cannot be read: {e}", path) from None
    # The bytes are verified before the HDF5 library sees any of them, and those same bytes are parsed.
    problem = filesum.verify(data)
    if problem is not None:
        raise GraphFileError(problem, path)
    try:
        f = h5py.File(io.BytesIO(data), "r")
    except OSError as e:
        raise GraphFileError(f"not a readable HDF5 file (truncated or not HDF5?): {e}", path) from None
    try:
        with f:
            datasets, attrs = read_tree(f)
    except _Invalid as e:
        raise GraphFileError(str(e), path) from None
    except (OSError, KeyError, RuntimeError, ValueError, TypeError) as e:
        raise GraphFileError(f"cannot be read (truncated or corrupt?): {type(e).__name__}: {e}", path) from None
    try:
        gs = _assemble(path, datasets, attrs)
        if model is not None:
            _check_model(gs, model, params)
    except _Invalid as e:
        raise GraphFileError(str(e), path) from None
    except (KeyError, IndexError, ValueError, TypeError) as e:   # a shape or type _assemble did not foresee
        raise GraphFileError(f"inconsistent contents: {type(e).__name__}: {e}", path) from None
    return gs
