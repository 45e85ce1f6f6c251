"""Is a run on command? The criterion of docs/robustness.md ("Walking at the commanded speed").

A run is *on command* when it completes and, in every walking phase, the phase's last step
- has a speed (hip travel between the phase's last two touchdowns over their interval) within `tol`
  (relative) of the gait speed of the phase's graph, and
- was walked on the gait's own waypoints: every segment started in that step leaves from and heads
  for a waypoint of the gait (a limp through another gait's or the stop's waypoint is not on command).

The phase's gait comes from the graph file alone: the cycle the graph's successor edges settle in
(in a valid file every waypoint's path enters the same one, docs/graph-file.md). Its gait is the gait
of the cycle's waypoints, its speed the cycle's travel over its duration. A graph whose cycle does not
travel (the stand-still self-loop) makes a standing phase: it is not judged here (the simulator already
fails a run that does not come to rest).

Pure functions of a SimResult (runtime.sim.result) and a GraphSet (contract.graphfile): no simulation.
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .errors import InputError

TOLERANCE = 0.05        # relative speed error of an on-command step
TOLERANCE_LARGE = 0.12  # at model error of +-10 % and more (the level)


def tolerance_for(model_error: float) -> float:
    """The criterion's speed tolerance at a model-error level: 5 %, or 12 % from +-10 % on."""
    return TOLERANCE_LARGE if float(model_error) >= 0.1 - 1e-12 else TOLERANCE


@dataclass(frozen=True)
class Gait:
    """The cycle a graph settles in: waypoint indices (effective destinations), edges, gait, speed."""

    graph: str
    gait: str
    cycle: tuple        # waypoint indices on the cycle (the edges' sources)
    edges: tuple        # edge indices, in order of travel
    speed: float        # m/s: the cycle's travel over its duration
    walking: bool       # False for a cycle that does not travel (standing still)


@dataclass(frozen=True)
class PhaseCommand:
    """One walking phase's last step against its gait."""

    index: int              # phase index in the scenario
    graph: str
    gait: str
    gait_speed: float       # m/s
    speed: Optional[float]  # m/s: the last step's hip speed; None without a full step
    rel_error: Optional[float]
    waypoints: tuple        # names of the waypoints the last step's segments left from and headed for
    on_gait: bool           # every one of them belongs to the gait
    ok: bool


@dataclass(frozen=True)
class OnCommand:
    ok: bool
    phases: list = field(default_factory=list)
    reason: Optional[str] = None
    tol: float = TOLERANCE

    def __bool__(self) -> bool:
        return self.ok


def gait_of(graphs, name: str) -> Gait:
    """The settled cycle of graph `name` (walked from its first ordinary waypoint); the graph file's
    arrays are read-only, so each file's gaits are found once (a run's result is judged on them)."""
    memo = _GAITS.get(id(graphs))
    if memo is None or memo[0]() is not graphs:
        memo = _GAITS[id(graphs)] = (weakref.ref(graphs), {})
        weakref.finalize(graphs, _GAITS.pop, id(graphs), None)
    gait = memo[1].get(name)
    if gait is None:
        gait = memo[1][name] = _gait_of(graphs, name)
    return gait


_GAITS: dict = {}   # id(graph file) -> (a weak reference to it, {graph name: Gait})


def _gait_of(graphs, name: str) -> Gait:
    if name not in graphs.graphs:
        raise InputError(f"no graph {name!r}; the graph file has {', '.join(graphs.graphs)}")
    E = graphs.edges
    ordinary = np.flatnonzero(np.asarray(graphs.after_impact) < 0)
    if ordinary.size == 0:
        raise InputError("the graph file has no ordinary waypoint")
    cycle = graphs.settled_cycle(name, int(ordinary[0]))
    if not cycle:
        raise InputError(f"graph {name!r} has no edge on the walk from waypoint {graphs.waypoint_names[ordinary[0]]}")
    edges = tuple(int(graphs.graphs[name].successor[w]) for w in cycle)
    duration = float(sum(E.duration[e] for e in edges))
    travel = float(sum(E.travel[e] for e in edges))
    gaits = {graphs.gaits[i] for i in cycle} | {graphs.gaits[int(E.target[e])] for e in edges}
    if len(gaits) != 1:
        raise InputError(f"graph {name!r} settles in a cycle over several gaits ({', '.join(sorted(gaits))})")
    speed = travel / duration if duration > 0 else 0.0
    return Gait(name, gaits.pop(), cycle, edges, speed, abs(travel) > 1e-9)


def _check_result(result):
    for attr in ("success", "phases", "events", "segments", "t", "hip"):
        if not hasattr(result, attr):
            raise InputError(f"on_command needs a SimResult (runtime.simulate); got {type(result).__name__} "
                             f"without {attr!r}")


def on_command(result, graphs, tol: float = TOLERANCE) -> OnCommand:
    """The criterion (module doc) for one run. tol: relative speed tolerance in (0, 1)."""
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.floating)) or not (
            math.isfinite(tol) and 0 < tol < 1):
        raise InputError(f"tol must be a relative tolerance in (0, 1), got {tol!r}")
    _check_result(result)
    names = graphs.waypoint_names
    gaits = {}
    records, reason = [], None
    if not result.success:
        f = result.failure
        cause = "did not complete" if f is None else getattr(f, "detail", None) or str(f)
        reason = f"the run did not complete: {cause}"
    t, hip = np.asarray(result.t), np.asarray(result.hip)
    ev_t = np.array([e[0] for e in result.events], dtype=float)   # Event(t, event)
    for k, ph in enumerate(result.phases):
        if ph.graph not in gaits:
            gaits[ph.graph] = gait_of(graphs, ph.graph)
        gait = gaits[ph.graph]
        if not gait.walking:
            continue
        ie = np.flatnonzero((ev_t > ph.start + 1e-12) & (ev_t <= ph.end + 1e-12))
        speed = rel = None
        wps: tuple = ()
        on_gait = False
        if ie.size and ie[-1] >= 1 and ph.completed:
            a, b = ev_t[ie[-1] - 1], ev_t[ie[-1]]
            ha, hb = np.interp([a, b], t, hip[:, 0])
            speed = float((hb - ha) / (b - a))
            rel = abs(speed - gait.speed) / abs(gait.speed)
            # SegmentRecord(t0, edge, source, target, h, graph)
            segs = [s for s in result.segments if a - 1e-12 <= s[0] < b - 1e-12]
            wps = tuple(dict.fromkeys(n for s in segs for n in (s[2], s[3])))
            on_gait = bool(segs) and all(graphs.gaits[names.index(n)] == gait.gait for n in wps)
        ok = speed is not None and rel <= tol and on_gait
        records.append(PhaseCommand(k, ph.graph, gait.gait, gait.speed, speed, rel, wps, on_gait, ok))
        if not ok and reason is None:
            if speed is None:
                reason = f"phase {k + 1} ({ph.graph}) has no full last step"
            elif not on_gait:
                off = [n for n in wps if graphs.gaits[names.index(n)] != gait.gait]
                reason = f"phase {k + 1} ({ph.graph}): the last step left the gait ({', '.join(off)})"
            else:
                reason = (f"phase {k + 1} ({ph.graph}): last step {speed:.4f} m/s, "
                          f"{100 * rel:.1f} % off the gait's {gait.speed:.4f} m/s")
    return OnCommand(reason is None, records, reason, float(tol))


__all__ = ["on_command", "OnCommand", "PhaseCommand", "Gait", "gait_of", "tolerance_for", "TOLERANCE",
           "TOLERANCE_LARGE"]
