"""Levels 2 and 3 of the paper's feedback (section 3.4), which it leaves open: a continuation from the
measured state when the graph's own edge would leave the mode's region.

At a waypoint the controller plans the cubic from the measured state x to the edge's target. Level 2
checks that segment in the compiled code (runtime.core.feasibility: lambda_y, CoP, friction on a grid and at
both ends, the swing ankle above the ground inside) and, when it fails, takes the best feasible one of
the `candidates` cheapest other targets of the mode from X and durations from T, ranked by the active
graph's values:
    J*(x, x_j, h) - gamma * travel(x, x_j) + V(j)        (V of an impact target: of its landing)
Level 3, when no stored pair is feasible, samples targets near the best-ranked stored ones (velocities,
and positions for ordinary targets; a heel-strike target keeps its posture, the foot on the ground, and
must pass the impact conditions) and durations near the stored ones, until a feasible one turns up or
the sample budget is spent. The sampling is seeded: runs are reproducible. The budgets (16 candidates,
16 samples, in batches of 8 segments per compiled call) keep a search within a 1 kHz tick.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from contract import layouts

from . import feasibility as fz
from .modes import Mode


@dataclass(frozen=True)
class Choice:
    """A continuation: target waypoint index (its stored role: impact or not), state, duration."""

    target: int
    xf: np.ndarray
    h: float
    level: int          # 1: the graph's edge; 2: another stored target/duration; 3: a sampled one
    margins: np.ndarray
    cost: float = float("nan")
    checked: int = 0    # segments checked to find it
    seconds: float = 0.0


def default_limits(graphs, params) -> fz.Limits:
    """The online region: looser than the build's design margins (0.2 W, 0.8 of the sole, 0.8) since it
    judges a segment about to be flown, yet with room for the plant's differences."""
    weight = fz.body_weight(params, graphs.param_layout)
    on = layouts.ONLINE
    return fz.Limits(lambda_y_min=on.lambda_y * weight, cop_fraction=on.cop, friction_max=on.friction,
                     clearance_min=0.0)


class Replanner:
    """Level-2/3 search for one graph file and one controller model (params)."""

    def __init__(self, model, graphs, params, limits: Optional[fz.Limits] = None,
                 candidates: int = 16, samples: int = 16, batch: int = 8, seed: int = 0):
        self.m, self.g = model, graphs
        self.params = np.asarray(params, dtype=np.float64)
        self.limits = limits or default_limits(graphs, self.params)
        self._region = {m: model.function("region_" + m) for m in Mode}
        self._clr = np.array(self.limits.clearance, dtype=np.float64)
        # Budgets: a search must fit a 1 kHz tick (docs/robustness.md has the measured costs).
        self.candidates, self.samples, self.batch = int(candidates), int(samples), int(batch)
        self.rng = np.random.default_rng([seed, 3])
        self.wp = np.asarray(graphs.waypoints, dtype=np.float64)
        impact = np.asarray(graphs.after_impact) >= 0
        landing = np.zeros(len(impact), bool)
        landing[np.asarray(graphs.after_impact)[impact]] = True
        modes = np.asarray(graphs.modes)
        self.impact = impact
        # Targets of a mode: as the build's candidates (no landing waypoint: it is reached by an impact).
        self.targets = {m: np.flatnonzero((modes == m) & ~landing) for m in Mode}
        self.durations = np.asarray(graphs.durations, dtype=np.float64)
        self.R = np.asarray(graphs.R, dtype=np.float64)
        self.stats = {"checks": 0, "level2": 0, "level3": 0, "failed": 0}

    # ---- checks -----------------------------------------------------------------------------
    def margins(self, mode, x, xf, h) -> np.ndarray:
        """(E, 4) margins of segments from x (one state) to xf (E, 10) in h (E,): the compiled
        region_<mode> (feasibility.edge_margins on a 12-point grid and both ends), one C call."""
        xf = np.atleast_2d(xf)
        self.stats["checks"] += xf.shape[0]
        if xf.shape[0] == 1:
            return self._region[mode](x, xf[0], float(np.ravel(h)[0]), self._clr, self.params)[None]
        h = np.broadcast_to(np.asarray(h, float), (xf.shape[0],))
        return self.m.batch("region_" + mode, check=False, xs=np.asarray(x, float), xf=xf, h=h,
                            clearance=self._clr, p=self.params)[0]

    def feasible(self, margins) -> np.ndarray:
        return fz.satisfied(margins, self.limits)

    def _impact_ok(self, mode, xf) -> bool:
        ok, _ = fz.impact_ok(self.m, Mode.of(mode).event, xf[:5], xf[5:], self.params)
        return ok

    # ---- level 2 ----------------------------------------------------------------------------
    def ranked(self, graph_name, mode, x):
        """Stored (target, duration) pairs of the mode, cheapest first by the graph's values."""
        G = self.g.graphs[graph_name]
        tj = self.targets[mode]
        T = self.durations
        tt, dd = np.repeat(tj, T.size), np.tile(np.arange(T.size), tj.size)
        xf = self.wp[tt]
        J = self.m.batch("jstar_" + mode, xs=np.broadcast_to(x, xf.shape), xf=xf, h=T[dd], R=self.R,
                         p=self.params)[0].ravel()
        k = Mode.of(mode).leg
        f0 = self.m.feet(np.asarray(x[:5], float), self.params)[k, 0]
        ft = self.m.batch("feet", q=xf[:, :5], p=self.params)[0][:, k, 0]
        cost = J - G.gamma * (f0 - ft) + G.value[tt]
        cost = np.where(np.isfinite(cost), cost, np.inf)
        order = np.argsort(cost, kind="stable")
        return tt[order], T[dd[order]], cost[order]

    def level2(self, graph_name, mode, x, skip=None) -> Optional[Choice]:
        t0 = time.perf_counter()
        tt, hh, cc = self.ranked(graph_name, mode, x)
        tt, hh, cc = tt[:self.candidates], hh[:self.candidates], cc[:self.candidates]
        checked = 0
        for lo in range(0, tt.size, self.batch):
            sl = slice(lo, lo + self.batch)
            if not np.isfinite(cc[sl][0]):
                break
            mg = self.margins(mode, x, self.wp[tt[sl]], hh[sl])
            checked += mg.shape[0]
            ok = self.feasible(mg) & np.isfinite(cc[sl])
            if skip is not None:
                ok &= ~((tt[sl] == skip[0]) & np.isclose(hh[sl], skip[1]))
            if ok.any():
                i = int(np.argmax(ok))
                self.stats["level2"] += 1
                return Choice(int(tt[sl][i]), self.wp[tt[sl][i]].copy(), float(hh[sl][i]), 2, mg[i],
                              float(cc[sl][i]), checked, time.perf_counter() - t0)
        return None

    # ---- level 3 ----------------------------------------------------------------------------
    def level3(self, graph_name, mode, x, n_best: int = 4, sigma_q: float = 0.05,
               sigma_v: float = 0.3, sigma_h: float = 0.2) -> Optional[Choice]:
        """Sample near the n_best stored pairs (level-2 ranking) until one is feasible or the sample
        budget is spent."""
        t0 = time.perf_counter()
        tt, hh, cc = self.ranked(graph_name, mode, x)
        tt, hh = tt[:n_best], hh[:n_best]
        checked = 0
        while checked < self.samples:
            n = min(self.batch, self.samples - checked)
            pick = self.rng.integers(0, tt.size, n)
            tgt = tt[pick]
            xf = self.wp[tgt].copy()
            ordinary = ~self.impact[tgt]
            xf[:, :5] += ordinary[:, None] * self.rng.normal(0, sigma_q, (n, 5))
            xf[:, 5:] += self.rng.normal(0, sigma_v, (n, 5))
            h = np.clip(hh[pick] * np.exp(self.rng.normal(0, sigma_h, n)), 0.05, 1.5)
            mg = self.margins(mode, x, xf, h)
            checked += n
            ok = self.feasible(mg)
            for i in np.flatnonzero(ok):
                if ordinary[i] or self._impact_ok(mode, xf[i]):
                    self.stats["level3"] += 1
                    return Choice(int(tgt[i]), xf[i], float(h[i]), 3, mg[i], float("nan"), checked,
                                  time.perf_counter() - t0)
        self.stats["failed"] += 1
        return None
