"""Dynamic programming over the waypoint graph [22], and the analysis of its result.

Conventions (shared by every function here):

- Waypoints are ``0..n-1``; edge ``e`` leaves ``source[e]`` and leads to ``dest[e]``, its *effective*
  destination: the target waypoint, or, when the target is an impact waypoint, the waypoint the impact
  lands on (``effective_targets``). Impact waypoints are never edge sources.
- ``after_impact[w]`` is the waypoint impact waypoint ``w`` lands on, ``-1`` for a non-impact waypoint.
- The N-step value is ``V_N(x) = min over N-edge paths from x of the summed edge costs`` (``V_0 = 0``);
  a waypoint from which no N-edge path exists has ``+inf`` and successor ``-1``. The successor of ``x`` is
  the first edge of an N-step optimal path; among equal totals, the lowest edge index.
- A graph's successors define a function ``next(w) = dest[successor[w]]`` (and ``after_impact[w]`` on an
  impact waypoint); ``follow``, ``settled_cycle`` and ``entries`` walk it.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from .errors import GraphBuildError

__all__ = [
    "edge_costs", "effective_targets", "Plan", "solve", "solve_graph", "brute_force",
    "follow", "settled_cycle", "entries", "Entries", "check_connectivity",
]

# Below this many edges one thread is faster than splitting the work.
_PARALLEL_MIN_EDGES = 200_000
# Edges per piece of work: the candidate buffer (8 bytes an edge) then fits in a core's cache.
_CHUNK_EDGES = 1 << 17


def edge_costs(jstar, travel, gamma: float) -> np.ndarray:
    """Path cost of each edge [19, 20]: ``J* - gamma * d`` ((N m)^2 s; gamma in (N m)^2 s per metre)."""
    jstar = np.asarray(jstar, dtype=np.float64)
    travel = np.asarray(travel, dtype=np.float64)
    if jstar.shape != travel.shape:
        raise GraphBuildError(f"jstar has shape {jstar.shape}, travel {travel.shape}: expected equal")
    if not np.isfinite(gamma):
        raise GraphBuildError(f"gamma must be finite, got {gamma}")
    return jstar - float(gamma) * travel


def _index_array(a, what: str, length: Optional[int] = None) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 1:
        raise GraphBuildError(f"{what} must be one-dimensional, got shape {a.shape}")
    if a.size and a.dtype.kind not in "iu":
        if a.dtype.kind == "f" and np.all(a == np.round(a)):
            a = a.astype(np.int64)
        else:
            raise GraphBuildError(f"{what} must hold integers, got dtype {a.dtype}")
    if length is not None and a.shape[0] != length:
        raise GraphBuildError(f"{what} has {a.shape[0]} entries, expected {length}")
    return a.astype(np.int64, copy=False)


def _check_after_impact(after_impact, n: int) -> np.ndarray:
    after_impact = _index_array(after_impact, "after_impact", n)
    bad = np.flatnonzero((after_impact < -1) | (after_impact >= n))
    if bad.size:
        raise GraphBuildError(f"after_impact out of range [-1, {n}) at waypoints {bad.tolist()}")
    chained = np.flatnonzero((after_impact >= 0) & (after_impact[np.maximum(after_impact, 0)] >= 0))
    if chained.size:
        raise GraphBuildError(f"impact waypoints {chained.tolist()} land on impact waypoints: "
                              "an impact must land on a non-impact waypoint")
    return after_impact


def effective_targets(target, after_impact) -> np.ndarray:
    """Where each edge really leads: ``after_impact[target]`` if the target is an impact waypoint, else target."""
    after_impact = _check_after_impact(after_impact, len(np.asarray(after_impact)))
    target = _index_array(target, "target")
    n = after_impact.shape[0]
    bad = np.flatnonzero((target < 0) | (target >= n))
    if bad.size:
        raise GraphBuildError(f"target out of range [0, {n}) at edges {bad[:10].tolist()}")
    landing = after_impact[target]
    return np.where(landing >= 0, landing, target)


def _check_edges(n: int, source, dest, cost=None):
    if not (isinstance(n, (int, np.integer)) and n >= 0):
        raise GraphBuildError(f"n must be a non-negative integer, got {n!r}")
    source = _index_array(source, "source")
    dest = _index_array(dest, "dest", source.shape[0])
    for name, a in (("source", source), ("dest", dest)):
        bad = np.flatnonzero((a < 0) | (a >= n))
        if bad.size:
            raise GraphBuildError(f"{name} out of range [0, {n}) at edges {bad[:10].tolist()}")
    if cost is None:
        return source, dest
    cost = np.asarray(cost, dtype=np.float64)
    if cost.shape != source.shape:
        raise GraphBuildError(f"cost has shape {cost.shape}, expected {source.shape}")
    bad = np.flatnonzero(~np.isfinite(cost))
    if bad.size:
        raise GraphBuildError(f"non-finite edge costs at edges {bad[:10].tolist()}")
    return source, dest, cost


def _default_threads() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


class Plan:
    """The layout `solve` makes of a graph's edges, made once for many solves on the same edges with
    other costs (a gamma scan, `tail_value`'s window): the edges sorted by source (and by dest
    within a source), the source blocks, the pieces of work and their thread groups. Its `solve`
    is `solve` on these edges, the same numbers."""

    def __init__(self, n: int, source, dest, *, threads: Optional[int] = None):
        source, dest = _check_edges(n, source, dest)
        self.n, self.source, self.dest = n, source, dest
        n_edges = self.n_edges = source.shape[0]
        if n_edges == 0:
            return
        # Sort by source, and by dest within a source: the gathers V[dest] then walk memory more orderly.
        # (Ties are broken by edge index explicitly below, so this order need not be stable.)
        self.order = order = np.argsort(source * np.int64(n) + dest)
        src_sorted = source[order]
        self.dest_sorted = np.ascontiguousarray(dest[order])
        self.starts = starts = np.flatnonzero(np.r_[True, src_sorted[1:] != src_sorted[:-1]])
        self.owners = owners = src_sorted[starts]  # the waypoint of each source block
        if threads is None:  # automatic: as many as the cores, but not for small problems
            threads = min(_default_threads(), max(1, n_edges // _PARALLEL_MIN_EDGES))
        threads = max(1, min(int(threads), len(starts)))
        # Pieces of whole source blocks, about _CHUNK_EDGES edges each, so that the candidate buffer stays in
        # cache; then `threads` groups of consecutive pieces, about equal in edges.
        piece_cuts = np.unique(np.r_[0, np.searchsorted(starts, np.arange(_CHUNK_EDGES, n_edges, _CHUNK_EDGES)),
                                     len(starts)])
        self.edge_at = edge_at = np.r_[starts, n_edges]
        pieces = [(int(edge_at[a]), int(edge_at[b]), int(a), int(b), starts[a:b] - edge_at[a])
                  for a, b in zip(piece_cuts[:-1], piece_cuts[1:])]
        group_cuts = np.searchsorted([p[0] for p in pieces], np.linspace(0, n_edges, threads + 1)[1:-1])
        groups = [g for g in np.split(np.arange(len(pieces)), group_cuts) if g.size]
        self.groups = [[pieces[i] for i in g] for g in groups]
        self.non_owners = np.ones(n, dtype=bool)
        self.non_owners[owners] = False
        self.counts = np.diff(edge_at)

    def solve(self, cost, n_steps: int, terminal=None):
        """`solve` on the plan's edges with this cost: (successor, value)."""
        n, n_edges = self.n, self.n_edges
        cost = np.asarray(cost, dtype=np.float64)
        if cost.shape != (n_edges,):
            raise GraphBuildError(f"cost has shape {cost.shape}, expected {(n_edges,)}")
        bad = np.flatnonzero(~np.isfinite(cost))
        if bad.size:
            raise GraphBuildError(f"non-finite edge costs at edges {bad[:10].tolist()}")
        if not (isinstance(n_steps, (int, np.integer)) and n_steps >= 1):
            raise GraphBuildError(f"n_steps must be a positive integer, got {n_steps!r}")
        successor = np.full(n, -1, dtype=np.int64)
        value = np.full(n, np.inf)
        if n_edges == 0:
            return successor, value
        order, dest_sorted, starts, owners, groups = self.order, self.dest_sorted, self.starts, self.owners, self.groups
        cost_sorted = np.ascontiguousarray(cost[order])
        block_min = np.empty(len(starts))
        v_prev = np.zeros(n) if terminal is None else np.array(terminal, dtype=float).reshape(n)
        v_next = np.full(n, np.inf)

        def step(group):
            buf = np.empty(max(p[1] - p[0] for p in group))
            for e_lo, e_hi, b_lo, b_hi, local_starts in group:
                out = buf[:e_hi - e_lo]
                # Indices were range-checked above, so 'clip' (no per-element error check) is safe and faster.
                np.take(v_prev, dest_sorted[e_lo:e_hi], out=out, mode="clip")
                np.add(out, cost_sorted[e_lo:e_hi], out=out)
                np.minimum.reduceat(out, local_starts, out=block_min[b_lo:b_hi])

        non_owners = self.non_owners
        pool = ThreadPoolExecutor(len(groups)) if len(groups) > 1 else None
        try:
            for k in range(n_steps):
                if k == n_steps - 1:
                    v_before_last = v_prev.copy()  # V_{N-1}, for the argmin below
                if pool is None:
                    step(groups[0])
                else:
                    list(pool.map(step, groups))
                v_next[owners] = block_min
                v_prev, v_next = v_next, v_prev
                if k == 0:
                    v_next[non_owners] = np.inf  # the V_0 array, reused from now on: no path from non-owners
        finally:
            if pool is not None:
                pool.shutdown()
        value = v_prev  # V_N
        # The argmin of the last step: recompute its candidates (same arithmetic, so the same values).
        candidates = np.take(v_before_last, dest_sorted, mode="clip")
        candidates += cost_sorted
        ties = candidates == np.repeat(block_min, self.counts)
        del candidates
        first = np.minimum.reduceat(np.where(ties, order, n_edges), starts)
        reachable = np.isfinite(block_min)
        successor[owners[reachable]] = first[reachable]
        return successor, value


def solve(n: int, source, dest, cost, n_steps: int, *, after_impact=None, threads: Optional[int] = None,
          terminal=None, plan: Optional[Plan] = None):
    """N-step value iteration: return ``(successor, value)``.

    ``successor`` (n,) int64: the first edge of an N-step optimal path from each waypoint (lowest edge index
    among ties), -1 where no N-edge path exists. ``value`` (n,) float64: the optimal N-step cost, +inf there.

    Edges are sorted by source once; each step gathers ``cost + V[dest]`` and takes the minimum per source
    with ``np.minimum.reduceat``. ``threads`` splits the edges into that many blocks of whole sources, processed
    in parallel (numpy releases the GIL in these loops); default: the usable cores, one thread per
    200 000 edges at most.

    ``terminal`` (n,) is the value V_0 the recursion starts from (default zeros, the paper's N-step
    cost); ``tail_value`` gives one that removes the horizon's end effects.

    With ``after_impact``, the impact rules of the graph file apply to the result: impact waypoints
    (which must have no outgoing edges, and must not be a dest) get successor -1 and the value of the
    waypoint they land on.

    ``plan``: a `Plan` of these edges (source, dest), for many solves with other costs.
    """
    if after_impact is not None:
        after_impact = _check_after_impact(after_impact, n)
        impact = after_impact >= 0
        source_c, dest_c = (plan.source, plan.dest) if plan is not None else _check_edges(n, source, dest)
        bad = np.flatnonzero(impact[source_c])
        if bad.size:
            raise GraphBuildError(f"edges {bad[:10].tolist()} leave impact waypoints "
                                  f"{sorted(set(source_c[bad].tolist()))}: impact waypoints are never edge sources")
        bad = np.flatnonzero(impact[dest_c])
        if bad.size:
            raise GraphBuildError(f"edges {bad[:10].tolist()} have an impact waypoint as dest: "
                                  "pass effective_targets(target, after_impact)")
        successor, value = solve(n, source_c, dest_c, cost, n_steps, threads=threads, terminal=terminal, plan=plan)
        landing = np.flatnonzero(impact)
        successor[landing] = -1
        value[landing] = value[after_impact[landing]]
        return successor, value
    if plan is None:
        source, dest, cost = _check_edges(n, source, dest, cost)
        plan = Plan(n, source, dest, threads=threads)
    elif plan.n != n:
        raise GraphBuildError(f"the plan is for {plan.n} waypoints, not {n}")
    return plan.solve(cost, n_steps, terminal)


def solve_graph(n: int, source, target, after_impact, cost, n_steps: int, *, threads: Optional[int] = None):
    """``solve`` with the impact rules applied: the graph for one gamma, as stored in the graph file.

    ``target`` is the raw target (possibly an impact waypoint); edges leaving an impact waypoint are an
    error. Impact waypoints get successor -1 and the value of the waypoint they land on.
    """
    after_impact = _check_after_impact(after_impact, n)
    dest = effective_targets(target, after_impact)
    return solve(n, source, dest, cost, n_steps, after_impact=after_impact, threads=threads)


def brute_force(n: int, source, dest, cost, n_steps: int, terminal=None):
    """Enumerate every N-edge path from every waypoint (small graphs only); same result contract as ``solve``.

    Path costs are summed from the last edge back to the first, like the value iteration, so that
    integer-valued costs give bit-identical totals and identical tie-breaking.
    """
    source, dest, cost = _check_edges(n, source, dest, cost)
    out_edges = [np.flatnonzero(source == w).tolist() for w in range(n)]

    def all_paths(w, k):
        """(total cost, first edge) of every k-edge path from w."""
        if k == 0:
            return [(0.0 if terminal is None else float(terminal[w]), -1)]
        result = []
        for e in out_edges[w]:
            for rest_cost, _ in all_paths(int(dest[e]), k - 1):
                result.append((float(cost[e]) + rest_cost, e))
        return result

    successor = np.full(n, -1, dtype=np.int64)
    value = np.full(n, np.inf)
    for w in range(n):
        paths = all_paths(w, n_steps)
        if paths:
            best = min(c for c, _ in paths)
            value[w] = best
            successor[w] = min(e for c, e in paths if c == best)
    return successor, value


def _next_map(successor, dest, after_impact=None) -> np.ndarray:
    """The successor function as an array: next waypoint of each waypoint, -1 where the path stops."""
    successor = _index_array(successor, "successor")
    dest = _index_array(dest, "dest")
    n = successor.shape[0]
    bad = np.flatnonzero((successor < -1) | (successor >= dest.shape[0]))
    if bad.size:
        raise GraphBuildError(f"successor out of range [-1, {dest.shape[0]}) at waypoints {bad.tolist()}")
    nxt = np.where(successor >= 0, dest[np.maximum(successor, 0)], -1)
    if after_impact is not None:
        after_impact = _check_after_impact(after_impact, n)
        nxt = np.where(after_impact >= 0, after_impact, nxt)
    bad = np.flatnonzero((nxt < -1) | (nxt >= n))
    if bad.size:
        raise GraphBuildError(f"successor edges of waypoints {bad.tolist()} lead outside [0, {n})")
    return nxt


def follow(successor, dest, start: int, max_steps: int, *, after_impact=None) -> list:
    """The waypoints visited from ``start`` (included) along the successors, at most ``max_steps`` moves.

    Stops early at a waypoint without successor. With ``after_impact`` an impact waypoint moves to its
    landing waypoint (a move that takes no time).
    """
    nxt = _next_map(successor, dest, after_impact)
    w = int(start)
    if not 0 <= w < nxt.shape[0]:
        raise GraphBuildError(f"start {start} out of range [0, {nxt.shape[0]})")
    seq = [w]
    for _ in range(int(max_steps)):
        w = int(nxt[w])
        if w < 0:
            break
        seq.append(w)
    return seq


def _canonical(cycle: list) -> list:
    """Rotate a cycle to start at its smallest waypoint index (order of travel kept)."""
    k = cycle.index(min(cycle))
    return cycle[k:] + cycle[:k]


def settled_cycle(successor, dest, start: int, *, after_impact=None) -> Optional[list]:
    """The cycle the path from ``start`` ends in, rotated to start at its smallest index; None at a dead end."""
    nxt = _next_map(successor, dest, after_impact)
    seen = {}
    w = int(start)
    if not 0 <= w < nxt.shape[0]:
        raise GraphBuildError(f"start {start} out of range [0, {nxt.shape[0]})")
    path = []
    while w >= 0 and w not in seen:
        seen[w] = len(path)
        path.append(w)
        w = int(nxt[w])
    if w < 0:
        return None
    return _canonical(path[seen[w]:])


@dataclass(frozen=True)
class Entries:
    """Where every waypoint's successor path settles.

    ``cycles``    the distinct cycles, each a tuple of waypoint indices in canonical rotation, sorted;
    ``cycle_of``  (n,) index into ``cycles`` of the cycle each waypoint reaches, -1 for a dead end;
    ``entry``     (n,) the first waypoint of that cycle the path reaches (the waypoint itself if on it), -1;
    ``steps``     (n,) moves from the waypoint to its entry, -1 for a dead end.
    """

    cycles: tuple
    cycle_of: np.ndarray
    entry: np.ndarray
    steps: np.ndarray


def entries(successor, dest, *, after_impact=None) -> Entries:
    """For each waypoint: the cycle its successor path reaches and where it enters it (O(n))."""
    nxt = _next_map(successor, dest, after_impact)
    n = nxt.shape[0]
    cycle_of = np.full(n, -2, dtype=np.int64)  # -2: not yet visited
    entry = np.full(n, -1, dtype=np.int64)
    steps = np.full(n, -1, dtype=np.int64)
    raw_cycles = []
    for s in range(n):
        if cycle_of[s] != -2:
            continue
        path, on_path = [], {}
        w = s
        while w >= 0 and cycle_of[w] == -2 and w not in on_path:
            on_path[w] = len(path)
            path.append(w)
            w = int(nxt[w])
        if w >= 0 and w in on_path:  # a new cycle, closed by this walk
            cyc = path[on_path[w]:]
            cid = len(raw_cycles)
            raw_cycles.append(_canonical(cyc))
            for c in cyc:
                cycle_of[c], entry[c], steps[c] = cid, c, 0
            path = path[:on_path[w]]
            w = cyc[0]
        # Now w is a dead end (-1) or already classified; unwind the tail backwards.
        if w < 0:
            cid, ent, k = -1, -1, -1
        else:
            cid, ent, k = int(cycle_of[w]), int(entry[w]), int(steps[w])
        for c in reversed(path):
            if cid < 0:
                cycle_of[c], entry[c], steps[c] = -1, -1, -1
            else:
                k += 1
                cycle_of[c], entry[c], steps[c] = cid, ent, k
    # Sort the cycles for a deterministic numbering, independent of the scan order.
    order = sorted(range(len(raw_cycles)), key=lambda i: raw_cycles[i])
    renumber = np.full(len(raw_cycles) + 1, -1, dtype=np.int64)
    for new, old in enumerate(order):
        renumber[old] = new
    cycle_of = renumber[cycle_of]  # -1 maps to the last slot, which holds -1
    return Entries(tuple(tuple(raw_cycles[i]) for i in order), cycle_of, entry, steps)


def _label(i: int, names: Optional[Sequence[str]]) -> str:
    return str(names[i]) if names is not None else str(i)


def check_connectivity(n: int, source, dest, *, after_impact=None, cycle: Optional[Sequence[int]] = None,
                       names: Optional[Sequence[str]] = None) -> None:
    """Refuse a graph build that would leave waypoints without a path; raise GraphBuildError naming them.

    Checks, on the edge candidates before the DP (``dest`` effective, see ``effective_targets``):
    every non-impact waypoint has an outgoing edge; no impact waypoint is an edge source or a dest; and,
    when ``cycle`` is given (the graph's final cycle as waypoints in order of travel, in effective
    destinations: e.g. [a, b, d, e] for a walking gait whose c and f are impact waypoints), consecutive
    cycle waypoints are joined by an edge and every non-impact waypoint has a path into the cycle.
    """
    source, dest = _check_edges(n, source, dest)
    if names is not None and len(names) != n:
        raise GraphBuildError(f"names has {len(names)} entries, expected {n}")
    impact = np.zeros(n, dtype=bool)
    if after_impact is not None:
        impact = _check_after_impact(after_impact, n) >= 0
    problems, other = [], []

    has_out = np.zeros(n, dtype=bool)
    has_out[source] = True
    leaving = np.flatnonzero(impact & has_out)
    if leaving.size:
        other.append("impact waypoints with outgoing edges: " + ", ".join(_label(i, names) for i in leaving))
    into = np.unique(dest[impact[dest]])
    if into.size:
        other.append("edges whose dest is an impact waypoint (apply effective_targets): "
                     + ", ".join(_label(i, names) for i in into))
    no_out = np.flatnonzero(~impact & ~has_out)
    if no_out.size:
        problems.append(f"{no_out.size} waypoint(s) without an outgoing edge: "
                        + ", ".join(_label(i, names) for i in no_out))

    unreachable = np.zeros(0, dtype=np.int64)
    if cycle is not None:
        cycle = [int(c) for c in cycle]
        if not cycle:
            raise GraphBuildError("cycle is empty")
        for c in cycle:
            if not 0 <= c < n or impact[c]:
                raise GraphBuildError(f"cycle waypoint {c} is out of range or an impact waypoint")
        pairs = set(zip(source.tolist(), dest.tolist()))
        for a, b in zip(cycle, cycle[1:] + cycle[:1]):
            if (a, b) not in pairs:
                other.append(f"the cycle has no edge {_label(a, names)} -> {_label(b, names)}")
        reached = np.zeros(n, dtype=bool)
        reached[cycle] = True
        while True:  # backwards reachability, one edge layer per pass
            grow = reached[dest] & ~reached[source]
            if not grow.any():
                break
            reached[source[grow]] = True
        unreachable = np.flatnonzero(~impact & ~reached)
        if unreachable.size:
            problems.append(f"{unreachable.size} waypoint(s) without a path into the cycle "
                            f"[{', '.join(_label(c, names) for c in cycle)}]: "
                            + ", ".join(_label(i, names) for i in unreachable))
    if problems or other:
        raise GraphBuildError("graph connectivity check failed: " + "; ".join(problems + other),
                              no_outgoing=no_out, unreachable=unreachable, other=other)


def tail_value(n: int, source, dest, cost, n_steps: int, *, window: int = 12, threads: Optional[int] = None,
               plan: Optional[Plan] = None):
    """A terminal value for `solve` that estimates the cost beyond the horizon (relative values).

    With V_0 = 0 the first edge of an N-step optimal path depends on which edge the horizon ends
    with: a walking cycle alternates dear and cheap edges, so from rest an N-step path may buy one
    more self-loop to end on a cheap edge, and the receding-horizon policy then never starts
    walking. V_N - N*rho (rho the average cost per edge) converges to the relative value up to an
    oscillation with the cycles' period; averaging V_N .. V_{N+window-1}, each shifted by its minimum,
    removes it for cycles whose lengths divide `window` (12: lengths 1, 2, 3, 4, 6).
    Unreachable waypoints keep +inf. plan: a Plan of these edges (built here when None).
    """
    if plan is None:
        source, dest, cost = _check_edges(n, source, dest, cost)
        plan = Plan(n, source, dest, threads=threads)
    acc = np.zeros(n)
    V = None
    for k in range(window):
        _, V = solve(n, source, dest, cost, n_steps if V is None else 1, terminal=V, plan=plan)
        finite = np.isfinite(V)
        acc += np.where(finite, V - (V[finite].min() if finite.any() else 0.0), np.inf)
    return acc / window
