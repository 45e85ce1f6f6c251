"""Write the graph file (layout: docs/graph-file.md) atomically.

The file is written to a temporary file in the destination folder, checksummed, read back and checked by
the runtime's own loader, and only then moved over the destination with ``os.replace``. On any error the
temporary file is removed and the destination is left as it was.
"""
from __future__ import annotations

import json
import os
import tempfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Mapping, Optional, Sequence

import h5py
import numpy as np

from contract import filesum
from contract.graphfile import (CHECKSUM_ATTR, FORMAT, N_INPUT, N_STATE, ROOT_ATTRS, SCHEMA_VERSION,
                            GraphFileError, content_digest, load_graphs, read_tree)

from contract.layouts import EDGE_MARGINS

from .errors import GraphBuildError

REFUSED_MARGINS = EDGE_MARGINS.names   # the columns of /refused/margins

import tomllib

__all__ = ["write", "seal", "UNITS"]

# Units and meaning of each item, stored as JSON text in the root attribute "units".
UNITS = {
    "waypoints/state": "x = [q; v]: q (5) rad, v (5) rad/s, conventions of docs/conventions.md",
    "durations": "s",
    "edges/duration": "index into /durations",
    "edges/jstar": "(N m)^2 s, optimal inter-waypoint cost J*",
    "edges/travel": "m, horizontal travel of the body along the edge",
    "edges/margins": "per column, see the attribute names",
    "graphs/*/gamma": "(N m)^2 s per m; edge path cost = jstar - gamma * travel",
    "graphs/*/n_steps": "number of DP steps N",
    "graphs/*/successor": "edge index, -1 at impact waypoints",
    "graphs/*/value": "(N m)^2 s, optimal n_steps-step path cost",
    "R": "5x5 weight on the stance-mode torques u_I (N m) in J* = integral of u_I^T R u_I dt (paper eq. 4)",
    "params": "model parameters in SI units, named by param_layout",
}

_EDGE_KEYS = ("source", "target", "duration", "jstar", "travel", "margins")
_REFUSED_KEYS = _EDGE_KEYS + ("constraint", "at", "value", "limit")
_GRAPH_KEYS = ("gamma", "n_steps", "successor", "value")


def _ints(a, what, shape=None):
    a = np.asarray(a)
    if a.size and a.dtype.kind not in "iu":
        raise GraphBuildError(f"{what} must hold integers, got dtype {a.dtype}")
    a = a.astype(np.int64)
    if shape is not None and a.shape != shape:
        raise GraphBuildError(f"{what} has shape {a.shape}, expected {shape}")
    return a


def _floats(a, what, shape=None):
    a = np.asarray(a)
    if a.dtype.kind not in "iuf":
        raise GraphBuildError(f"{what} must be numeric, got dtype {a.dtype}")
    a = a.astype(np.float64)
    if shape is not None and (a.ndim != len(shape)
                              or any(s is not None and s != t for s, t in zip(shape, a.shape))):
        raise GraphBuildError(f"{what} has shape {a.shape}, expected {shape}")
    return a


def _texts(seq, what, n=None):
    items = list(seq)
    bad = [x for x in items if not isinstance(x, str)]
    if bad:
        raise GraphBuildError(f"{what} must be strings, found {bad[0]!r}")
    if n is not None and len(items) != n:
        raise GraphBuildError(f"{what} has {len(items)} entries, expected {n}")
    return np.array(items, dtype=object)


def _graph_fields(name, g):
    if isinstance(g, Mapping):
        unknown = set(g) - set(_GRAPH_KEYS)
        missing = set(_GRAPH_KEYS) - set(g)
        if unknown or missing:
            raise GraphBuildError(f"graph {name!r}: unknown keys {sorted(unknown)}, missing {sorted(missing)}")
        return {k: g[k] for k in _GRAPH_KEYS}
    try:
        return {k: getattr(g, k) for k in _GRAPH_KEYS}
    except AttributeError as e:
        raise GraphBuildError(f"graph {name!r} lacks a field: {e}") from None


def _refused(refused, n_margins):
    """The optional /refused group (docs/graph-file.md): the refused candidates and why."""
    unknown = set(refused) - set(_REFUSED_KEYS)
    missing = set(_REFUSED_KEYS) - set(refused)
    if unknown or missing:
        raise GraphBuildError(f"refused: unknown keys {sorted(unknown)}, missing {sorted(missing)}")
    k = _ints(refused["source"], "refused source").shape[0]
    out = {key: _ints(refused[key], f"refused {key}", (k,)) for key in ("source", "target", "duration")}
    out.update({key: _floats(refused[key], f"refused {key}", (k,)) for key in ("jstar", "travel", "at", "value", "limit")})
    out["margins"] = _floats(refused["margins"], "refused margins", (k, n_margins))
    out["constraint"] = _texts(refused["constraint"], "refused constraint", k)
    return out


def _prepare(waypoints, names, gaits, modes, after_impact, durations, edges, margin_names, graphs, params,
             param_layout, R, library_hash, config, extra, refused=None):
    state = _floats(waypoints, "waypoints", (None, N_STATE))
    n = state.shape[0]
    out = {
        "state": state,
        "names": _texts(names, "names", n),
        "gaits": _texts(gaits, "gaits", n),
        "modes": _texts(modes, "modes", n),
        "after_impact": _ints(after_impact, "after_impact", (n,)),
        "durations": _floats(durations, "durations", (None,)),
    }
    edges = dict(edges)
    if "margin_names" in edges:
        if margin_names is not None:
            raise GraphBuildError("margin_names given twice (in edges and as an argument)")
        margin_names = edges.pop("margin_names")
    unknown = set(edges) - set(_EDGE_KEYS)
    missing = set(_EDGE_KEYS) - set(edges)
    if unknown or missing:
        raise GraphBuildError(f"edges: unknown keys {sorted(unknown)}, missing {sorted(missing)}")
    source = _ints(edges["source"], "edges source")
    if source.ndim != 1:
        raise GraphBuildError(f"edges source must be one-dimensional, got shape {source.shape}")
    n_edges = source.shape[0]
    margins = _floats(edges["margins"], "edges margins", (n_edges, None))
    if margin_names is None:
        raise GraphBuildError("margin_names missing (one name per margins column)")
    out["edges"] = {
        "source": source,
        "target": _ints(edges["target"], "edges target", (n_edges,)),
        "duration": _ints(edges["duration"], "edges duration", (n_edges,)),
        "jstar": _floats(edges["jstar"], "edges jstar", (n_edges,)),
        "travel": _floats(edges["travel"], "edges travel", (n_edges,)),
        "margins": margins,
    }
    out["margin_names"] = _texts(margin_names, "margin_names", margins.shape[1])
    if not graphs:
        raise GraphBuildError("no graphs to write")
    out["graphs"] = {}
    for name, g in graphs.items():
        if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
            raise GraphBuildError(f"graph name {name!r} is not a valid HDF5 name")
        g = _graph_fields(name, g)
        n_steps = g["n_steps"]
        if not isinstance(n_steps, (int, np.integer)) or isinstance(n_steps, bool):
            raise GraphBuildError(f"graph {name!r}: n_steps must be an integer, got {n_steps!r}")
        out["graphs"][name] = {
            "gamma": float(g["gamma"]),
            "n_steps": int(n_steps),
            "successor": _ints(g["successor"], f"graph {name!r} successor", (n,)),
            "value": _floats(g["value"], f"graph {name!r} value", (n,)),
        }
    out["params"] = _floats(params, "params", (None,))
    out["param_layout"] = _texts(param_layout, "param_layout", out["params"].shape[0])
    out["R"] = _floats(R, "R", (N_INPUT, N_INPUT))
    if not isinstance(library_hash, str) or not library_hash:
        raise GraphBuildError(f"library_hash must be a non-empty string, got {library_hash!r}")
    out["library_hash"] = library_hash
    if not isinstance(config, str):
        raise GraphBuildError(f"config must be the build configuration as TOML text, got {type(config).__name__}")
    try:
        tomllib.loads(config)
    except tomllib.TOMLDecodeError as e:
        raise GraphBuildError(f"config is not valid TOML: {e}") from None
    out["config"] = config
    extra = dict(extra or {})
    clash = sorted(set(extra) & set(ROOT_ATTRS))
    if clash:
        raise GraphBuildError(f"extra attributes {clash} would overwrite the format's own attributes")
    out["extra"] = extra
    out["refused"] = None if refused is None else _refused(refused, len(REFUSED_MARGINS))
    return out


def _write_contents(f: h5py.File, c: dict, created: str) -> None:
    text = h5py.string_dtype("utf-8")
    f.attrs["format"] = FORMAT
    f.attrs["schema_version"] = np.int64(SCHEMA_VERSION)
    f.attrs["created"] = created
    f.attrs["params"] = c["params"]
    f.attrs.create("param_layout", c["param_layout"], dtype=text)
    f.attrs["R"] = c["R"]
    f.attrs["library_hash"] = c["library_hash"]
    f.attrs["config"] = c["config"]
    f.attrs["units"] = json.dumps(UNITS, indent=1, sort_keys=True)
    for k, v in c["extra"].items():
        f.attrs[k] = v

    w = f.create_group("waypoints")
    w.create_dataset("state", data=c["state"])
    w.create_dataset("name", data=c["names"], dtype=text)
    w.create_dataset("gait", data=c["gaits"], dtype=text)
    w.create_dataset("mode", data=c["modes"], dtype=text)
    w.create_dataset("after_impact", data=c["after_impact"])
    f.create_dataset("durations", data=c["durations"])

    e = f.create_group("edges")
    for k in ("source", "target", "duration", "jstar", "travel", "margins"):
        e.create_dataset(k, data=c["edges"][k])
    e["margins"].attrs.create("names", c["margin_names"], dtype=text)

    gs = f.create_group("graphs")
    for name, g in c["graphs"].items():
        grp = gs.create_group(name)
        grp.attrs["gamma"] = np.float64(g["gamma"])
        grp.attrs["n_steps"] = np.int64(g["n_steps"])
        grp.create_dataset("successor", data=g["successor"])
        grp.create_dataset("value", data=g["value"])

    if c.get("refused") is not None:
        r = f.create_group("refused")
        for k, v in c["refused"].items():
            r.create_dataset(k, data=v, dtype=text if k == "constraint" else None)
        r["margins"].attrs.create("names", np.array(REFUSED_MARGINS, dtype=object), dtype=text)


def seal(path) -> None:
    """Fill in the byte checksum (contract/filesum.py) of a closed file made with its user block; any
    later change to the file (an in-place h5py edit too) needs a new seal to load."""
    with open(path, "r+b") as fh:
        data = fh.read()
        if len(data) <= filesum.HEADER_SIZE or data[filesum.HEADER_SIZE:][:8] != filesum.HDF5_SIGNATURE:
            raise GraphBuildError(f"{path} has no {filesum.HEADER_SIZE}-byte user block to hold its checksum")
        fh.seek(0)
        fh.write(filesum.header(data[filesum.HEADER_SIZE:]))
        fh.flush()
        os.fsync(fh.fileno())


def write(path, *, waypoints, names: Sequence[str], gaits: Sequence[str], modes: Sequence[str], after_impact,
          durations, edges: Mapping, graphs: Mapping, params, param_layout: Sequence[str], R,
          library_hash: str, config: str, margin_names: Optional[Sequence[str]] = None,
          extra: Optional[Mapping] = None, created: Optional[str] = None,
          refused: Optional[Mapping] = None) -> Path:
    """Write the graph file to ``path`` atomically; return the path.

    ``edges``: source, target, duration (index into durations), jstar, travel, margins (E, k), and
    margin_names (here or as the argument). ``graphs``: name -> {gamma, n_steps, successor, value} (a
    mapping or an object with those attributes). ``extra``: further root attributes. ``created``
    defaults to now (ISO 8601 UTC). ``refused``: the optional /refused group (source, target, duration,
    jstar, travel, margins (C, 4: the edge margins), constraint, at, value, limit). The written file is read back with ``contract.graphfile.load_graphs``
    before it replaces ``path``; any inconsistency raises GraphBuildError and leaves no file behind.
    """
    path = Path(path)
    contents = _prepare(waypoints, names, gaits, modes, after_impact, durations, edges, margin_names, graphs,
                        params, param_layout, R, library_hash, config, extra, refused)
    if created is None:
        created = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with h5py.File(tmp, "w", userblock_size=filesum.HEADER_SIZE) as f:
            _write_contents(f, contents, created)
            f.flush()
            datasets, attrs = read_tree(f)
            f.attrs[CHECKSUM_ATTR] = content_digest(datasets, attrs)
        seal(tmp)
        # mkstemp makes the file private (0600); give it the permissions a plain open() would.
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        try:
            load_graphs(tmp)
        except GraphFileError as e:
            raise GraphBuildError(f"refusing to write {path}: {e.reason}") from None
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path
