"""`python -m runtime graphs info|edges|path|switch|plot`: look inside a graph file (docs/inspect.md).

Reads the file through `contract.graphfile.load_graphs` only (no compiled library, no build code):

    info [FILE]                        provenance, waypoints, durations, edge counts, each graph's
                                       gamma and band, cycle (speed, cost per metre) and entries
    edges --from NAME [--graph G]      every candidate out of a waypoint: duration, J*, travel, path
                                       cost per gamma, margins; refused ones with the first failed check
    path --graph G --from NAME --steps K   the receding-horizon walk the graph gives, with times
    switch                             for every pair of graphs: steps, seconds and cost from the first
                                       one's cycle until on the second one's cycle
    plot [--out DIR]                   Figs. 4-6 (waypoints, each graph's edges) and the edge margins
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, TextIO

import numpy as np

from contract.graphfile import GraphFileError, GraphSet, load_graphs

LETTER_CYCLE = "abde"    # a gait's cycle in effective destinations (c and f jump on through impacts)


class InspectError(ValueError):
    """An unknown waypoint or graph, or a question the file cannot answer (one line, exit code 2)."""


# ----------------------------------------------------------------------------- walking a graph

def ordered(gs: GraphSet) -> list:
    """The graph names by increasing gamma (stand, low, high)."""
    return sorted(gs.graphs, key=lambda g: (gs.graphs[g].gamma, g))


def next_map(gs: GraphSet, graph: str) -> np.ndarray:
    """next(w): the waypoint graph `graph` moves w to (an impact waypoint: its landing), -1 at none."""
    succ = gs.graphs[graph].successor
    nxt = np.where(succ >= 0, gs.edges.dest[np.maximum(succ, 0)], -1)
    return np.where(gs.after_impact >= 0, gs.after_impact, nxt)


def home(gs: GraphSet, graph: str) -> int:
    """The waypoint a graph's cycle is looked for from: a0 for stand, else the graph's gait's first."""
    if graph != "stand" and graph in gs.gaits:
        return gs.gaits.index(graph)
    return gs.waypoint_names.index("a0") if "a0" in gs.waypoint_names else 0


def cycle(gs: GraphSet, graph: str, start: Optional[int] = None) -> list:
    """The cycle (ordinary waypoints in order of travel) the walk from `start` settles on, from its
    lowest-indexed waypoint."""
    cyc = list(gs.settled_cycle(graph, home(gs, graph) if start is None else int(start)))
    if not cyc:
        return []
    k = cyc.index(min(cyc))
    return cyc[k:] + cyc[:k]


@dataclass
class Step:
    """One edge of a walk: start time, source, raw target, landing (after an impact) or -1, edge index."""

    t: float
    source: int
    target: int
    landing: int
    edge: int


def walk(gs: GraphSet, graph: str, start: int, steps: int, stop_on=None) -> list:
    """The receding-horizon walk: `steps` edges (fewer at a dead end, or on reaching a waypoint of
    `stop_on`)."""
    succ = gs.graphs[graph].successor
    out, w, t = [], int(start), 0.0
    for _ in range(int(steps)):
        if stop_on is not None and w in stop_on:
            break
        e = int(succ[w])
        if e < 0:
            break
        tg = int(gs.edges.target[e])
        land = int(gs.after_impact[tg])
        out.append(Step(t, w, tg, land, e))
        t += float(gs.edges.duration[e])
        w = land if land >= 0 else tg
    return out


def entries(gs: GraphSet, graph: str) -> dict:
    """Ordinary waypoint -> (entry waypoint into the graph's cycle, steps) or (None, None)."""
    cyc = set(cycle(gs, graph))
    out = {}
    for w in range(gs.n_waypoints):
        if gs.after_impact[w] >= 0:
            continue
        st = walk(gs, graph, w, gs.n_waypoints + 1, stop_on=cyc)
        end = (st[-1].landing if st[-1].landing >= 0 else st[-1].target) if st else w
        out[w] = (end, len(st)) if end in cyc else (None, None)
    return out


def path_cost(gs: GraphSet, steps, gamma: float) -> tuple:
    """(seconds, J*, travel, path cost J* - gamma d) summed over the steps."""
    e = np.array([s.edge for s in steps], dtype=int)
    if not e.size:
        return 0.0, 0.0, 0.0, 0.0
    J, d = gs.edges.jstar[e].sum(), gs.edges.travel[e].sum()
    return float(gs.edges.duration[e].sum()), float(J), float(d), float(J - gamma * d)


def cycle_numbers(gs: GraphSet, graph: str) -> dict:
    """A graph's cycle: waypoints, edges, seconds, J*, travel, speed (m/s), J* per metre."""
    cyc = cycle(gs, graph)
    if not cyc:
        return dict(cycle=[], steps=[])
    st = walk(gs, graph, cyc[0], len(cyc))
    sec, J, d, _ = path_cost(gs, st, gs.graphs[graph].gamma)
    return dict(cycle=cyc, steps=st, seconds=sec, jstar=J, travel=d, speed=d / sec if sec > 0 else 0.0,
                jstar_per_m=J / d if d > 1e-9 else math.inf)


def switch_rows(gs: GraphSet) -> list:
    """For every ordered pair of graphs and every waypoint of the first one's cycle: the walk on the
    second graph until it is on the second one's cycle (steps, seconds, J*, path cost at its gamma)."""
    rows = []
    names = ordered(gs)
    cycles = {g: cycle(gs, g) for g in names}
    landings = set(gs.after_impact[gs.after_impact >= 0].tolist())
    for a in names:
        for b in names:
            if a == b:
                continue
            target = set(cycles[b])
            for w in cycles[a]:
                st = walk(gs, b, w, 4 * gs.n_waypoints, stop_on=target)
                end = (st[-1].landing if st[-1].landing >= 0 else st[-1].target) if st else w
                sec, J, _, cost = path_cost(gs, st, gs.graphs[b].gamma)
                rows.append(dict(first=a, second=b, start=w, landing=w in landings or len(cycles[a]) == 1,
                                 reached=end in target, entry=end, steps=len(st), seconds=sec, jstar=J,
                                 cost=cost, walk=st))
    return rows


# ----------------------------------------------------------------------------- formatting

def _name(gs, i) -> str:
    return gs.waypoint_names[int(i)]


def format_walk(gs: GraphSet, steps, start: int) -> str:
    """a1 -> b1 -> (c1) d1 -> ...: the waypoints passed, impact waypoints in parentheses."""
    parts = [_name(gs, start)]
    for s in steps:
        parts.append(f"({_name(gs, s.target)}) {_name(gs, s.landing)}" if s.landing >= 0 else _name(gs, s.target))
    return " -> ".join(parts)


def format_cycle(gs: GraphSet, graph: str) -> str:
    c = cycle_numbers(gs, graph)
    return format_walk(gs, c["steps"], c["cycle"][0]) if c["cycle"] else "(none: a dead end)"


def _bands(gs: GraphSet) -> dict:
    raw = gs.extra.get("gamma_bands")
    if not isinstance(raw, str):
        return {}
    try:
        return {row["graph"]: row for row in json.loads(raw)}
    except (json.JSONDecodeError, KeyError, TypeError):
        return {}


def band_text(row: Optional[dict]) -> str:
    if row is None:
        return "band not stored (file built before gamma bands)"
    if row.get("lo") is None:
        return "no band: " + row.get("reason", "")
    hi = "inf" if row.get("open") else f"{row['hi']:.0f}"
    return f"band [{row['lo']:.0f}, {hi}], middle {row['auto']:.0f}" + ("" if row.get("inside", True) else
                                                                          "  (gamma OUTSIDE its band)")


def _table(head, rows, out):
    rows = [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in rows + [list(head)]) for i in range(len(head))]
    line = lambda r: "  ".join(c.rjust(w) for c, w in zip(r, widths))
    print(line(head), file=out)
    for r in rows:
        print(line(r), file=out)


def _num(x, fmt):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


# ----------------------------------------------------------------------------- the commands

def info(gs: GraphSet, out: TextIO, show_config: bool = False) -> None:
    print(f"graph file {gs.path}", file=out)
    print(f"  created {gs.created}, schema {gs.schema_version}, {gs.checksum}", file=out)
    print(f"  library {gs.library_hash}", file=out)
    R = np.asarray(gs.R)
    Rtext = f"{R[0, 0]:g} I" if np.allclose(R, R[0, 0] * np.eye(R.shape[0])) else np.array2string(R)
    print(f"  R = {Rtext}", file=out)
    print("  parameters: " + ", ".join(f"{k} {v:g}" for k, v in zip(gs.param_layout, gs.params)), file=out)
    if show_config:
        print("  config:\n" + "\n".join("    " + ln for ln in gs.config.splitlines()), file=out)
    else:
        print(f"  config: {len(gs.config.splitlines())} lines of TOML (--config prints them)", file=out)

    print(f"\nwaypoints ({gs.n_waypoints}): q in degrees [body, hip_l, hip_r, knee_l, knee_r], v in rad/s", file=out)
    rows = []
    for i, nm in enumerate(gs.waypoint_names):
        land = _name(gs, gs.after_impact[i]) if gs.after_impact[i] >= 0 else "-"
        q = np.degrees(gs.waypoints[i, :5])
        v = gs.waypoints[i, 5:]
        rows.append([nm, gs.gaits[i], gs.modes[i], land, " ".join(f"{x:7.2f}" for x in q),
                     " ".join(f"{x:6.2f}" for x in v)])
    _table(("name", "gait", "mode", "impact->", "q deg", "v rad/s"), rows, out)
    print(f"\ndurations ({len(gs.durations)}) s: " + ", ".join(f"{h:.3f}" for h in gs.durations), file=out)
    refused = gs.refused
    counts = ""
    if refused is not None:
        from collections import Counter
        c = Counter(refused.constraint)
        counts = "; refused by " + ", ".join(f"{k} {v}" for k, v in c.most_common())
    total = len(gs.edges) + (len(refused) if refused is not None else 0)
    print(f"edges: {len(gs.edges)} feasible" + (f" of {total} candidates" if refused is not None else "")
          + (counts or " (refused candidates not stored in this file)"), file=out)

    bands = _bands(gs)
    print("\ngraphs (gamma in (N m)^2 s per m; cost per metre: the cycle's J* over its travel):", file=out)
    for g in ordered(gs):
        graph, c = gs.graphs[g], cycle_numbers(gs, g)
        print(f"  {g}: gamma {graph.gamma:g}, {band_text(bands.get(g))}", file=out)
        print(f"    cycle {format_cycle(gs, g)}", file=out)
        if c["cycle"]:
            per_m = "-" if not math.isfinite(c["jstar_per_m"]) else f"{c['jstar_per_m']:.0f}"
            print(f"    {len(c['steps'])} edges in {c['seconds']:.3f} s, travel {c['travel']:.3f} m, speed "
                  f"{c['speed']:.3f} m/s, J* {c['jstar']:.1f}, J* per metre {per_m}", file=out)
        ent = entries(gs, g)
        print("    entries: " + ", ".join(f"{_name(gs, w)}->{_name(gs, e) if e is not None else 'ELSEWHERE'}"
                                          + (f"({k})" if k else "") for w, (e, k) in ent.items()), file=out)


def edges(gs: GraphSet, source: int, out: TextIO, graph: Optional[str] = None) -> None:
    names = [graph] if graph else ordered(gs)
    E = gs.edges
    mn = list(E.margin_names)
    taken = {g: int(gs.graphs[g].successor[source]) for g in names}
    sel = np.flatnonzero(E.source == source)
    sel = sel[np.lexsort((E.duration[sel], E.target[sel]))]
    n_refused = "" if gs.refused is None else f" of {sel.size + int((gs.refused.source == source).sum())} candidates"
    print(f"edges out of {_name(gs, source)} (gait {gs.gaits[source]}, mode {gs.modes[source]}): "
          f"{sel.size} feasible{n_refused}; path cost J* - gamma d per graph, margins as docs/graph-file.md",
          file=out)
    if gs.after_impact[source] >= 0:
        print(f"  {_name(gs, source)} is an impact waypoint: the state jumps at once to "
              f"{_name(gs, gs.after_impact[source])}; no edge leaves it", file=out)
        return
    head = ["edge", "target", "h s", "J*", "travel m"] + [f"cost@{g}" for g in names] + \
           [{"clearance_min": "clear mm", "lambda_y_min": "lam_y N", "cop_use_max": "CoP",
             "friction_max": "fric", "absorbed_error": "absorbs"}.get(m, m) for m in mn] + ["taken by"]
    rows = []
    for e in sel:
        tg = _name(gs, E.target[e]) + (f"->{_name(gs, E.dest[e])}" if E.dest[e] != E.target[e] else "")
        cost = [f"{E.jstar[e] - gs.graphs[g].gamma * E.travel[e]:.1f}" for g in names]
        marg = [(f"{v * 1000:.2f}" if m == "clearance_min" else f"{v:.1f}" if m == "lambda_y_min" else f"{v:.3f}")
                for m, v in zip(mn, E.margins[e])]
        by = ",".join(g for g in names if taken[g] == e) or "-"
        rows.append([str(e), tg, f"{E.duration[e]:.3f}", f"{E.jstar[e]:.1f}", f"{E.travel[e]:.4f}", *cost, *marg, by])
    _table(head, rows, out)
    R = gs.refused
    if R is None:
        print("refused candidates: not stored in this file (built before they were); rebuild it with "
              "`make graphs` to see why candidates were refused", file=out)
        return
    sel = np.flatnonzero(R.source == source)
    sel = sel[np.lexsort((R.duration[sel], R.target[sel]))]
    print(f"\nrefused candidates out of {_name(gs, source)}: {sel.size} (the first check each fails, "
          "at normalized time s along the edge)", file=out)
    rows = []
    for i in sel:
        c = R.constraint[i]
        at = R.at[i]
        where = "-" if not math.isfinite(at) else f"s={at:.3f} (t={at * R.duration[i]:.3f} s)"
        v, lim = R.value[i], R.limit[i]
        if c == "clearance_min":
            meas, by = f"ankle {v * 1000:.2f} mm < {lim * 1000:.2f} mm", f"{(lim - v) * 1000:.2f} mm"
        elif c == "lambda_y_min":
            meas, by = f"lambda_y {v:.1f} N < {lim:.1f} N", f"{lim - v:.1f} N"
        elif c in ("cop_use_max", "friction_max"):
            label = "CoP use" if c == "cop_use_max" else "friction"
            meas, by = f"{label} {_num(v, '{:.3f}')} > {lim:.3f}", _num(v - lim, "{:.3f}")
        else:
            meas, by = {"impact_conditions": "the target's impact conditions fail",
                        "jstar": "J* not finite (singular plan)",
                        "stand_duration": "build rule: the self-loop keeps its own duration only",
                        "transition_gait": "build rule: a transition gait is passed, never cycled",
                        "gait_duration": "build rule: a designed step (gait or stop) keeps its own durations only",
                        "self_loop": "build rule: only the stand-still waypoint loops on itself"}.get(c, c), "-"
        tg = _name(gs, R.target[i])
        rows.append([tg, f"{R.duration[i]:.3f}", _num(float(R.jstar[i]), "{:.1f}"), f"{R.travel[i]:.4f}", c,
                     where, meas, by])
    _table(("target", "h s", "J*", "travel m", "failed", "where", "measured", "by"), rows, out)


def path(gs: GraphSet, graph: str, start: int, steps: int, out: TextIO) -> None:
    gamma = gs.graphs[graph].gamma
    if gs.after_impact[start] >= 0:
        print(f"{_name(gs, start)} is a heel strike: the state continues at once from "
              f"{_name(gs, gs.after_impact[start])}", file=out)
        start = int(gs.after_impact[start])
    st = walk(gs, graph, start, steps)
    cyc = set(cycle(gs, graph))
    print(f"graph {graph} (gamma {gamma:g}) from {_name(gs, start)}, {len(st)} steps:", file=out)
    rows = []
    for k, s in enumerate(st):
        e = s.edge
        to = _name(gs, s.target) + (f" => {_name(gs, s.landing)}" if s.landing >= 0 else "")
        end = s.landing if s.landing >= 0 else s.target
        rows.append([k + 1, f"{s.t:.3f}", f"{s.t + gs.edges.duration[e]:.3f}", _name(gs, s.source), to,
                     f"{gs.edges.duration[e]:.3f}", f"{gs.edges.jstar[e]:.1f}", f"{gs.edges.travel[e]:.4f}",
                     f"{gs.edges.jstar[e] - gamma * gs.edges.travel[e]:.1f}", "yes" if end in cyc else "-"])
    _table(("step", "t0 s", "t1 s", "from", "to", "h s", "J*", "travel m", "cost", "on cycle"), rows, out)
    sec, J, d, cost = path_cost(gs, st, gamma)
    print(f"total {sec:.3f} s, travel {d:.3f} m, J* {J:.1f}, path cost {cost:.1f}", file=out)


def switch(gs: GraphSet, out: TextIO) -> int:
    """Print the switch table; return the number of pairs that never get there."""
    rows, never = [], 0
    for r in switch_rows(gs):
        mark = "*" if r["landing"] else ""
        if not r["reached"]:
            never += 1
        rows.append([f"{r['first']} -> {r['second']}", _name(gs, r["start"]) + mark,
                     str(r["steps"]) if r["reached"] else "NEVER",
                     f"{r['seconds']:.3f}" if r["reached"] else "-", f"{r['jstar']:.1f}", f"{r['cost']:.1f}",
                     _name(gs, r["entry"]) if r["reached"] else "-", format_walk(gs, r["walk"], r["start"])])
    print("switching graphs: from each waypoint of the first graph's cycle, the second graph's walk until "
          "it is on its cycle\n(* a landing waypoint: where a scenario's phase switches after an impact; "
          "cost at the second graph's gamma)", file=out)
    _table(("switch", "from", "steps", "seconds", "J*", "cost", "enters at", "walk"), rows, out)
    if never:
        print(f"{never} start(s) never reach the second graph's cycle", file=out)
    return never


def plot(gs: GraphSet, out_dir: Path, out: TextIO) -> list:
    from . import graph_figures as gf
    paths = gf.all_figures(gs, out_dir)
    print(f"figures in {Path(out_dir).resolve()}/: " + ", ".join(p.name for p in paths), file=out)
    return paths


# ----------------------------------------------------------------------------- command line

def _waypoint(gs: GraphSet, name: str) -> int:
    if name not in gs.waypoint_names:
        raise InspectError(f"no waypoint named {name!r} in {gs.path}; known: {', '.join(gs.waypoint_names)}")
    return gs.waypoint_names.index(name)


def _graph(gs: GraphSet, name: Optional[str]) -> Optional[str]:
    if name is not None and name not in gs.graphs:
        raise InspectError(f"no graph named {name!r} in {gs.path}; known: {', '.join(gs.graphs)}")
    return name


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m runtime graphs",
                                 description="Look inside a graph file: its waypoints, edges, graphs, the walks "
                                             "they give, switches between them, and figures (docs/inspect.md).")
    sub = ap.add_subparsers(dest="command", metavar="{info,edges,path,switch,plot}")
    sub.required = True
    file_help = "the graph file (default $GBMPC_GRAPHS, else build/graphs.h5)"

    p = sub.add_parser("info", help="provenance, waypoints, durations, edge counts, each graph's cycle")
    p.add_argument("file", nargs="?", type=Path, help=file_help)
    p.add_argument("--file", dest="file_opt", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--config", action="store_true", help="print the build configuration (TOML) too")

    p = sub.add_parser("edges", help="every candidate edge out of a waypoint, refused ones with the failed check")
    p.add_argument("--from", dest="source", required=True, metavar="NAME", help="waypoint name, e.g. a1")
    p.add_argument("--graph", help="show the path cost of this graph only")
    p.add_argument("--file", type=Path, help=file_help)

    p = sub.add_parser("path", help="the receding-horizon walk a graph gives from a waypoint")
    p.add_argument("--graph", required=True, help="graph name, e.g. low")
    p.add_argument("--from", dest="source", required=True, metavar="NAME", help="waypoint name, e.g. a0")
    p.add_argument("--steps", type=int, default=12, help="edges to walk (default 12)")
    p.add_argument("--file", type=Path, help=file_help)

    p = sub.add_parser("switch", help="steps, seconds and cost of every switch between two graphs")
    p.add_argument("--file", type=Path, help=file_help)

    p = sub.add_parser("plot", help="Figs. 4-6 and the edge margins as PNG files")
    p.add_argument("--out", type=Path, default=Path("out/graphs"), help="folder (default out/graphs)")
    p.add_argument("--file", type=Path, help=file_help)
    return ap


def main(argv: Optional[list] = None, output: Optional[TextIO] = None) -> int:
    output = output or sys.stdout
    a = parser().parse_args(argv)
    try:
        file = getattr(a, "file_opt", None) or a.file
        gs = load_graphs(file)
        if a.command == "info":
            info(gs, output, show_config=a.config)
        elif a.command == "edges":
            edges(gs, _waypoint(gs, a.source), output, _graph(gs, a.graph))
        elif a.command == "path":
            if a.steps < 1:
                raise InspectError(f"--steps must be at least 1, got {a.steps}")
            path(gs, _graph(gs, a.graph), _waypoint(gs, a.source), a.steps, output)
        elif a.command == "switch":
            switch(gs, output)
        elif a.command == "plot":
            plot(gs, a.out, output)
    except (GraphFileError, InspectError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader went away (`| head`): not an error of ours
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return 0
