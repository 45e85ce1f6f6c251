"""Gamma bands: for each gait, the range of gamma over which the DP settles on the gait's cycle
(docs/inspect.md, "Gamma bands"), and why a gait has none.

Two views of one question. The DP minimizes the cost of N edges, so for large N a graph settles on the
cycle with the lowest mean cost per edge, mean(J*) - gamma mean(d): a line in gamma for each gait's
cycle (`cycle_line`). The lower envelope of those lines says which gait can win where, and a gait whose
line never touches it is *dominated* (its J* per metre is too high for its travel). The DP's own answer,
which also needs every waypoint to enter the cycle and includes the cycles that mix gaits, is found by
scanning gamma and bisecting each edge of the band on the DP itself (`band`); a DP costs about a
millisecond on the default build.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

AUTO = "auto"
SCAN_POINTS = 96          # gammas of the coarse scan over [0, top]
OPEN_BAND_FACTOR = 1.5    # an open band [lo, inf) has no middle: "auto" takes lo * 1.5


@dataclass(frozen=True)
class CycleLine:
    """A gait's cycle as a line in gamma: mean cost per edge = jstar - gamma * travel (means per edge)."""

    gait: str
    waypoints: tuple        # the cycle's raw (source, target) name pairs
    jstar: float            # (N m)^2 s per edge, the cheapest duration of each pair
    travel: float           # m per edge
    missing: Optional[str] = None   # "b5 -> c5" when a pair has no feasible edge (no line)

    def cost(self, gamma):
        return self.jstar - np.asarray(gamma, float) * self.travel


@dataclass
class Band:
    """The gammas where a graph on ``gait`` settles on its cycle (lo, hi; hi = inf: open above)."""

    gait: str
    lo: Optional[float] = None
    hi: Optional[float] = None
    others: list = field(default_factory=list)   # further disjoint runs, (lo, hi)
    reason: str = ""                             # why there is no band (empty when there is one)
    envelope: Optional[tuple] = None             # (lo, hi) where its line is the lowest, None: dominated

    @property
    def exists(self) -> bool:
        return self.lo is not None

    @property
    def auto(self) -> Optional[float]:
        """The gamma "auto" picks: the band's middle (an open band: lo * OPEN_BAND_FACTOR)."""
        if not self.exists:
            return None
        if math.isinf(self.hi):
            return self.lo * OPEN_BAND_FACTOR if self.lo > 0 else 1.0
        return 0.5 * (self.lo + self.hi)

    def contains(self, gamma: float) -> bool:
        return any(lo <= gamma <= hi for lo, hi in [(self.lo, self.hi)] + list(self.others)
                   if lo is not None)

    def as_dict(self) -> dict:
        return dict(gait=self.gait, lo=self.lo, hi=None if self.hi is None or math.isinf(self.hi) else self.hi,
                    open=bool(self.hi is not None and math.isinf(self.hi)), auto=self.auto,
                    others=[list(o) for o in self.others], reason=self.reason,
                    envelope=None if self.envelope is None else [self.envelope[0], None if math.isinf(
                        self.envelope[1]) else self.envelope[1]])


def cycle_line(gait: str, pairs: Sequence[tuple], names: Sequence[str], source, target, jstar, travel) -> CycleLine:
    """The line of the cycle through ``pairs`` ((source name, raw target name) in order of travel)."""
    index = {nm: i for i, nm in enumerate(names)}
    J, d = [], []
    for a, b in pairs:
        sel = np.flatnonzero((source == index[a]) & (target == index[b]))
        if not sel.size:
            return CycleLine(gait, tuple(pairs), math.nan, math.nan, missing=f"{a} -> {b}")
        # travel depends on the end postures only, so the cheapest duration is the same at every gamma
        J.append(float(np.min(jstar[sel])))
        d.append(float(travel[sel[0]]))
    return CycleLine(gait, tuple(pairs), float(np.mean(J)), float(np.mean(d)))


def envelope(lines: Sequence[CycleLine], top: float) -> dict:
    """gait -> (lo, hi) where its line is the lowest of ``lines`` on [0, inf), or None (dominated)."""
    ok = [ln for ln in lines if ln.missing is None]
    cuts = {0.0, top}
    for i, a in enumerate(ok):
        for b in ok[i + 1:]:
            if a.travel != b.travel:
                g = (a.jstar - b.jstar) / (a.travel - b.travel)
                if 0 < g < top:
                    cuts.add(g)
    cuts = sorted(cuts)
    out = {ln.gait: None for ln in lines}
    probes = [0.5 * (x + y) for x, y in zip(cuts, cuts[1:])] + [top * 2]
    spans = [(x, y) for x, y in zip(cuts, cuts[1:])] + [(top, math.inf)]
    for g, (x, y) in zip(probes, spans):
        best = min(ok, key=lambda ln: float(ln.cost(g)))
        cur = out[best.gait]
        out[best.gait] = (x, y) if cur is None else (min(cur[0], x), max(cur[1], y))
    return out


def why_dominated(line: CycleLine, lines: Sequence[CycleLine], top: float) -> str:
    """Where the line comes closest to the cheapest of the others, and by how much it loses there."""
    others = [ln for ln in lines if ln.missing is None and ln.gait != line.gait]
    if not others:
        return "no other cycle to compare with"
    cuts = {0.0, top}
    for ln in others:
        if ln.travel != line.travel:
            g = (ln.jstar - line.jstar) / (ln.travel - line.travel)
            if 0 < g < top:
                cuts.add(g)
    cuts |= {(a.jstar - b.jstar) / (a.travel - b.travel) for a in others for b in others
             if a.travel != b.travel and 0 < (a.jstar - b.jstar) / (a.travel - b.travel) < top}
    best = None
    for g in sorted(cuts):
        win = min(others, key=lambda ln: float(ln.cost(g)))
        gap = float(line.cost(g) - win.cost(g))
        if best is None or gap < best[0]:
            best = (gap, g, win.gait)
    gap, g, win = best
    per_m = line.jstar / line.travel if line.travel > 0 else math.inf
    return (f"its cost per metre ({per_m:.0f}) is dominated: at every gamma another cycle is cheaper per edge; "
            f"closest at gamma {g:.0f}, where {win!r} is cheaper by {gap:.1f} (N m)^2 s per edge")


def band(gait: str, on_cycle: Callable[[float], bool], top: float, hints: Sequence[float] = (),
         tol: float = 1.0, memo: Optional[dict] = None) -> Band:
    """The gammas in [0, inf) where ``on_cycle(gamma)`` holds (the DP settles on the gait's cycle).

    Scans [0, top] on SCAN_POINTS gammas plus ``hints`` (e.g. the middles of the envelope's spans, so a
    narrow band is not stepped over), then bisects each edge of every run to ``tol``. A run that holds
    at ``top`` is taken as open above (beyond ``top`` the cycle of the largest travel per edge wins).
    ``memo`` caches on_cycle by gamma across gaits (one DP answers every gait at a gamma).
    """
    memo = {} if memo is None else memo

    def test(g):
        g = float(g)
        if g not in memo:
            memo[g] = on_cycle(g)
        return memo[g][gait] if isinstance(memo[g], dict) else memo[g]

    grid = sorted({float(x) for x in np.linspace(0.0, top, SCAN_POINTS)} | {float(h) for h in hints if 0 <= h <= top})
    hits = [test(g) for g in grid]
    runs, i = [], 0
    while i < len(grid):
        if not hits[i]:
            i += 1
            continue
        j = i
        while j + 1 < len(grid) and hits[j + 1]:
            j += 1
        lo = grid[i] if i == 0 else _edge(test, grid[i - 1], grid[i], tol)
        hi = math.inf if j == len(grid) - 1 else _edge(test, grid[j + 1], grid[j], tol)
        runs.append((lo, hi))
        i = j + 1
    if not runs:
        return Band(gait)
    runs.sort(key=lambda r: -(r[1] - r[0]))
    return Band(gait, runs[0][0], runs[0][1], others=runs[1:])


def _edge(test, out: float, inside: float, tol: float) -> float:
    """Bisect between a gamma where the test fails and one where it holds; return the holding end."""
    while abs(inside - out) > tol:
        mid = 0.5 * (out + inside)
        if test(mid):
            inside = mid
        else:
            out = mid
    return inside
