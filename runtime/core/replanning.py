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
the sample budget is spent. The sampling is seeded: runs are reproducible.

Cost (a search must fit a 1 kHz tick, docs/performance.md): the ranking is one compiled call over all
of the mode's stored pairs (J* of each, buffers built once); the candidates are then checked one compiled
region check at a time in rank order and the search stops at the first feasible one, the answer of
checking them all and taking the best feasible. Level 3 draws its samples in batches of `batch` (the
random stream, so the runs, do not depend on how many are checked) and checks them in order the same way.
A controller's real-time loop can have a level-3 call's random numbers drawn on an earlier quiet tick
(Replanner.draw_ahead): the same calls on the same stream in the same order, so the same samples.
"""
from __future__ import annotations

import ctypes
import functools
import math
import time
import weakref
from collections import deque
from dataclasses import dataclass
from typing import Optional

import numpy as np

from contract import layouts

from contract.layouts import EDGE_MARGINS

from . import feasibility as fz
from .errors import EvaluationError, InputError
from .modes import Mode
from .pool import Pool


CLEARANCE_TOL = 0.001  # m (docs/robustness.md: measured)
# level3's sampling: the n_best ranked pairs it samples near, and the spreads of its samples
LEVEL3 = dict(n_best=4, sigma_q=0.05, sigma_v=0.3, sigma_h=0.2)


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
                 candidates: int = 16, samples: int = 16, batch: int = 8, seed: int = 0,
                 clearance_tol: float = CLEARANCE_TOL):
        self.m, self.g = model, graphs
        self.params = np.asarray(params, dtype=np.float64)
        if isinstance(clearance_tol, bool) or not (np.isfinite(clearance_tol) and clearance_tol >= 0):
            raise ValueError(f"clearance_tol must be a length >= 0 (m), got {clearance_tol!r}")
        self.clearance_tol = float(clearance_tol)   # m: a predicted dip of the swing ankle this deep passes
        self._own_limits = limits is None
        self.limits = limits or default_limits(graphs, self.params)
        self._region = {m: model.function("region_" + m) for m in Mode}
        self._clr = np.array(self.limits.clearance, dtype=np.float64)
        # Budgets: a search must fit a 1 kHz tick (docs/robustness.md has the measured costs).
        self.candidates, self.samples, self.batch = int(candidates), int(samples), int(batch)
        self.rng = np.random.default_rng([seed, 3])
        # level3's batches of random numbers drawn ahead (draw_ahead): (key, the generator's state
        # before them, the numbers); off until a controller that searches at level 3 turns it on
        self.draws_ahead, self._ahead = False, deque()
        self._among_memo = (None, None, None)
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
        # Per mode, what the ranking needs of the stored (target, duration) pairs that does not depend
        # on the measured state: their swing-foot positions and a prebuilt J* batch over them
        # (self._pairs and self._feet_batches, which come with _Prebuilt below), built again whenever
        # the stored targets, durations, weight or parameters change (_pairs_of).
        self._rank_memo = None
        self._search_id, self._searching = 0, False   # searching(): one ranking for its level 2 and 3
        self._resume = False
        self._feet = model.function("feet")
        # The region check's bound calls, the early-exit check's buffers and arguments and the
        # ranking's prebuilt batches: from a replanner gone, for this model, graph file and size
        # (_Prebuilt), else built now. Every input they take from this replanner is written at each
        # use or checked against what they were built on (_pairs_of), so the numbers are the same.
        it = model.map_driver[1]
        cap = max(self.candidates, self.batch, 1)
        pre = _Prebuilt.take(model, graphs, cap, self._clr.size)
        weakref.finalize(self, _Prebuilt.give_back, model, pre)
        pre.clr[...] = self._clr
        self._clr = pre.clr   # the early-exit check reads it by pointer
        self._check = pre.check
        for rb in self._check.values():
            rb.set(clearance=self._clr)
        M_ = fz.M
        self._lim = (M_.clearance_min, M_.lambda_y_min, M_.cop_use_max, M_.friction_max)
        self._xf_rows, self._h_rows, self._xs_buf, self._p_buf = pre.xf_rows, pre.h_rows, pre.xs_buf, pre.p_buf
        self._keep, self._first_args = pre.keep, pre.first_args
        self._int_t, self._driver = it, model.region_first_driver
        self._c_checks = pre.c_checks   # bound_check's structs by mode
        self._pairs, self._feet_batches = pre.pairs, pre.feet_batches
        for m in Mode:
            self._pairs_of(m)   # built now (about 0.5 ms), not in the first search; or checked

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

    def set_params(self, params, waypoints=None) -> None:
        """Check and rank on another model of the robot (and, given, corrected waypoint states)."""
        self.params = np.asarray(params, dtype=np.float64)
        if self._own_limits:
            self.limits = default_limits(self.g, self.params)
        if waypoints is not None:
            self.wp = np.asarray(waypoints, dtype=np.float64)

    def feasible(self, margins) -> np.ndarray:
        m = np.array(np.atleast_2d(margins), dtype=np.float64)
        m[:, EDGE_MARGINS.clearance_min] += self.clearance_tol
        return fz.satisfied(m, self.limits)

    def _ok(self, mg) -> bool:
        """feasible() of one margins row, without numpy's per-call overhead (the same comparisons)."""
        c, ly, cu, fr = self._lim
        L = self.limits
        m = mg.tolist()   # Python floats compare as float64 does, faster than numpy scalars
        return (m[c] + self.clearance_tol > 0 and m[ly] >= L.lambda_y_min and m[cu] <= L.cop_fraction
                and m[fr] <= L.friction_max)

    def check(self, mode, x, xf, h) -> bool:
        """Whether the segment from x to xf in h stays in the region (feasible(margins(...)) of one)."""
        self.stats["checks"] += 1
        rb = self._check[mode]
        return self._ok(rb.call(x, xf, h, self.params))

    def check_margins(self, mode, x, xf, h) -> tuple:
        """check of one segment and the margins it decided on, (1, 4): margins(...) and
        feasible(...)[0] in one bound call."""
        self.stats["checks"] += 1
        mg = self._check[mode].call(x, xf, h, self.params)
        return self._ok(mg), mg[None]

    def bound_check(self, mode, xf):
        """check_margins of the segment to xf for a C caller that writes the measured state and the
        time left itself (codegen/batch.c gbmpc_check_t; the simulator's chunk, gbmpc_chunk): a
        reference to it, with xf, the parameters and the limits written in. The same compiled call
        and the same comparisons as check_margins; a caller that acts on its decision counts it in
        stats, and bound_margins are the margins it decided on."""
        c = self._c_checks.get(mode)
        if c is None:
            c = self._c_checks[mode] = self._c_check(mode)
        st, xf_in, p_in, _, _ = c
        xf_in[...] = xf
        p_in[...] = self.params
        L = self.limits
        st.lim[0], st.lim[1], st.lim[2], st.lim[3] = self.clearance_tol, L.lambda_y_min, L.cop_fraction, \
            L.friction_max
        return c[3]

    def bound_margins(self, mode) -> np.ndarray:
        """(1, 4): the margins bound_check's last evaluation wrote."""
        return self._c_checks[mode][4].copy()[None]

    def _c_check(self, mode):
        call, ins, outs = self._check[mode].for_c()
        st = _check_struct(self._int_t)(call=call, x=ins["xs"].ctypes.data, h=ins["h"].ctypes.data,
                                        margins=outs[0].ctypes.data)
        for i, j in enumerate(self._lim):
            st.ix[i] = j
        return st, ins["xf"], ins["p"], ctypes.byref(st), outs[0]

    def _impact_ok(self, mode, xf) -> bool:
        ok, _ = fz.impact_ok(self.m, Mode.of(mode).event, xf[:5], xf[5:], self.params)
        return ok

    # ---- level 2 ----------------------------------------------------------------------------
    def _pairs_of(self, mode):
        """(tt, dd, ft, jb, grid) of `mode`: the stored pairs (target, duration index), their swing-foot
        positions and a prebuilt J* batch over them. J* of one target for all durations is one
        jstar_grid call (the midpoint dynamics once) when there are at most JSTAR_DURATIONS of them,
        else one jstar call per pair."""
        tj, T, R = self.targets[mode], self.durations, self.R
        xt = self.wp.take(tj, axis=0)
        have = self._pairs.get(mode)
        same = lambda a, b: a.shape == b.shape and (a == b).all()
        if have is not None and same(T, have[1]) and same(R, have[2]) and xt.shape == have[0].shape:
            out = have[3]
            moved = not (xt == have[0]).all()
            if not moved and (out[5] == self.params).all():
                return out
            # Other parameters (an adopted estimate) or targets (corrected for it): the prebuilt
            # batches are kept, their target rows written again; the J* batch takes p at every ranking.
            tt, dd, _, jb, grid, _ = out
            if moved and grid:
                jb.set(xf=xt)
            elif moved:
                jb.set(xf=self.wp[tt])
            out = (tt, dd, self._pair_feet(mode, tt, moved), jb, grid, self.params.copy())
            self._pairs[mode] = (xt.copy() if moved else have[0],) + have[1:3] + (out,)
            return out
        nh = layouts.JSTAR_DURATIONS
        grid = T.size <= nh
        tt, dd = np.repeat(tj, T.size), np.tile(np.arange(T.size), tj.size)
        if grid:
            jb = self.m.batch_call("jstar_grid_" + mode, tj.size, ("xf",))
            jb.set(xf=xt, h=np.concatenate([T, np.ones(nh - T.size)]), R=R)
        else:
            jb = self.m.batch_call("jstar_" + mode, tt.size, ("xf", "h"))
            jb.set(xf=self.wp[tt], h=T[dd], R=R)
        out = (tt, dd, self._pair_feet(mode, tt), jb, grid, self.params.copy())
        self._pairs[mode] = (xt.copy(), T.copy(), R.copy(), out)
        return out

    def _pair_feet(self, mode, tt, moved: bool = False) -> np.ndarray:
        """The swing foot's x (relative to the hip) at each pair's target, for the current parameters
        (a prebuilt feet batch over the pairs, kept while the pairs are; moved: the targets' postures
        changed)."""
        if not tt.size:
            return np.zeros(0)
        # one evaluation per target waypoint (the pairs repeat each target once per duration)
        fb = self._feet_batches.get(mode)
        if fb is None or fb[0] is not tt:
            targets, back = np.unique(tt, return_inverse=True)
            bc = self.m.batch_call("feet", targets.size, ("q",))
            bc.set(q=self.wp[targets][:, :5])
            fb = self._feet_batches[mode] = (tt, bc, targets, back.ravel())
        elif moved:
            fb[1].set(q=self.wp[fb[2]][:, :5])
        fb[1].set(p=self.params)
        return fb[1].run()[0][fb[3], mode.leg, 0]

    def _among(self, tt, allowed) -> np.ndarray:
        """tt's entries that are in `allowed` (waypoint indices), as a mask (not to be changed in
        place: level 3 after level 2 in one search gets the same one)."""
        memo = self._among_memo
        if memo[0] is tt and memo[1] is allowed:
            return memo[2]
        mask = np.zeros(self.wp.shape[0], dtype=bool)
        mask[list(allowed)] = True
        out = mask[tt]
        self._among_memo = (tt, allowed, out)
        return out

    def ranked(self, graph_name, mode, x):
        """Stored (target, duration) pairs of the mode, cheapest first by the graph's values."""
        x = np.asarray(x, dtype=np.float64)
        mode = Mode.of(mode)
        # Level 3 after level 2 within one search (search()): the same ranking.
        key = (graph_name, mode, x.tobytes())
        memo = self._rank_memo
        if self._searching and memo is not None and memo[0] == key and memo[1] == self._search_id:
            return memo[2]
        pairs = self._pairs_of(mode)   # the swing-foot positions of the current parameters
        if not np.isfinite(x).all():
            raise InputError(f"jstar_{mode}: input 'xs' must be finite")
        G = self.g.graphs[graph_name]
        tt, dd, ft, jb, grid, _ = pairs
        T = self.durations
        value = G.value[tt]
        jb.set(xs=x, p=self.params)
        J = jb.run()[0][:, :T.size].ravel() if grid else jb.run()[0]
        f0 = self._feet(x[:5], self.params)[mode.leg, 0]
        cost = J - G.gamma * (f0 - ft) + value
        cost = np.where(np.isfinite(cost), cost, np.inf)
        order = np.argsort(cost, kind="stable")
        out = tt[order], T[dd[order]], cost[order]
        self._rank_memo = (key, self._search_id, out)
        return out

    def _first(self, mode, x, xf, h, accept=None):
        """Rows of xf (k, 10), h (k,) from x checked in order in one C call up to the first feasible one
        that `accept(i)` (default: any) takes: (i, its margins), or None. The answer of checking all of
        them and taking the first feasible accepted one."""
        n = len(h)
        self._xs_buf[...] = x
        self._p_buf[...] = self.params
        self._xf_rows[:n] = xf
        self._h_rows[:n] = h
        L = self.limits
        self._keep[1][:] = (L.lambda_y_min, L.cop_fraction, L.friction_max, self.clearance_tol)
        point, xs, xfp, hp, p, clr, grid, ng, lim, ix, iw, w = self._first_args[mode]
        it = self._int_t
        start = 0
        while start < n:
            i = self._driver(point, it(start), it(n), xs, xfp, hp, p, clr, grid, ng, lim, ix, iw, w)
            if i < 0:
                raise EvaluationError(f"region_point_{mode}: evaluation {-2 - i} failed" if i < -1
                                      else "the region check driver refused the call")
            self.stats["checks"] += min(i + 1, n) - start
            if i >= n:
                return None
            if accept is None or accept(i):
                return i, self._check[mode].call(x, self._xf_rows[i].copy(), float(h[i]), self.params)
            start = i + 1
        return None

    def searching(self, resume: bool = False) -> "Replanner":
        """A context in which level2 and level3 calls from one state share one ranking (it is the
        same answer: the ranking depends on the graph, the mode, the state and the parameters only).
        resume: the search of the last context goes on (its ranking still holds; a search spread
        over ticks, Controller search_delay). The replanner is its own context (entering it is two
        assignments), and holds no reference to itself, so that it goes, and gives back its
        _Prebuilt, as soon as its controller does."""
        self._resume = resume
        return self

    def __enter__(self):
        if self._resume:
            self._resume = False
        else:
            self._search_id += 1
        self._searching = True
        return self

    def __exit__(self, *exc):
        self._searching = False
        return False

    def search(self, graph_name, mode, x, level: int) -> Optional[Choice]:
        """Level 2, then level 3 when `level` >= 3 and level 2 finds nothing: one ranking for both."""
        with self:
            choice = self.level2(graph_name, mode, x)
            if choice is None and level >= 3:
                choice = self.level3(graph_name, mode, x)
            return choice

    def level2(self, graph_name, mode, x, skip=None, allowed=None, no_later=None) -> Optional[Choice]:
        """The best feasible of the `candidates` cheapest stored pairs; `allowed`: only these target
        waypoints (e.g. those on the active graph's path, runtime.adaptation.path_targets);
        no_later=(target, h): that target only within h (a re-check must not postpone its arrival)."""
        t0 = time.perf_counter()
        tt, hh, cc = self.ranked(graph_name, mode, x)
        if allowed is not None:
            keep = self._among(tt, allowed)
            if no_later is not None:
                keep = keep & ((tt != no_later[0]) | (hh <= no_later[1] + 1e-9))
            tt, hh, cc = tt[keep], hh[keep], cc[keep]
        n = min(tt.size, self.candidates)
        if n and not cc[n - 1] < math.inf:   # sorted: past the first infinite, all are
            n = int(np.count_nonzero(cc[:n] < math.inf))
        accept = None
        if skip is not None:   # (np.isclose's test)
            accept = lambda i: not (tt[i] == skip[0] and abs(hh[i] - skip[1]) <= 1e-08 + 1e-05 * abs(skip[1]))
        found = self._first(Mode.of(mode), np.asarray(x, dtype=np.float64), self.wp[tt[:n]], hh[:n], accept)
        if found is None:
            return None
        i, mg = found
        self.stats["level2"] += 1
        return Choice(int(tt[i]), self.wp[tt[i]].copy(), float(hh[i]), 2, mg, float(cc[i]), i + 1,
                      time.perf_counter() - t0)

    # ---- level 3 ----------------------------------------------------------------------------
    def level3(self, graph_name, mode, x, n_best: int = LEVEL3["n_best"], sigma_q: float = LEVEL3["sigma_q"],
               sigma_v: float = LEVEL3["sigma_v"], sigma_h: float = LEVEL3["sigma_h"], allowed=None) -> Optional[Choice]:
        """Sample near the n_best stored pairs (level-2 ranking; `allowed`: of these targets only)
        until one is feasible or the sample budget is spent."""
        t0 = time.perf_counter()
        tt, hh, cc = self.ranked(graph_name, mode, x)
        if allowed is not None:
            keep = self._among(tt, allowed)
            tt, hh, cc = tt[keep], hh[keep], cc[keep]
        tt, hh = tt[:n_best], hh[:n_best]
        x = np.asarray(x, dtype=np.float64)
        mode = Mode.of(mode)
        drawn = 0
        while drawn < self.samples:
            n = min(self.batch, self.samples - drawn)
            pick, dq, dv, eh = self._draws((tt.size, n, sigma_q, sigma_v, sigma_h))
            tgt = tt[pick]
            xf = self.wp[tgt].copy()
            ordinary = ~self.impact[tgt]
            xf[:, :5] += ordinary[:, None] * dq
            xf[:, 5:] += dv
            h = np.minimum(np.maximum(hh[pick] * eh, 0.05), 1.5)   # np.clip's numbers, without its wrapper
            found = self._first(mode, x, xf, h, lambda i: ordinary[i] or self._impact_ok(mode, xf[i]))
            if found is not None:
                i, mg = found
                self.stats["level3"] += 1
                return Choice(int(tgt[i]), xf[i], float(h[i]), 3, mg, float("nan"), drawn + i + 1,
                              time.perf_counter() - t0)
            drawn += n
        self.stats["failed"] += 1
        return None

    def _draw(self, key) -> tuple:
        """One level-3 batch's random numbers, key (pairs sampled from, batch size, sigma_q, sigma_v,
        sigma_h): the picks, the posture and velocity offsets, the duration factors."""
        k, n, sq, sv, sh = key
        rng = self.rng
        return rng.integers(0, k, n), rng.normal(0, sq, (n, 5)), rng.normal(0, sv, (n, 5)), np.exp(rng.normal(0, sh, n))

    def _draws(self, key) -> tuple:
        """The next batch's numbers: drawn ahead when that batch was for the same key, else drawn now
        (the generator first put back to where the unused batches ahead began)."""
        ahead = self._ahead
        if ahead:
            head = ahead.popleft()
            if head[0] == key:
                return head[2]
            self.rng.bit_generator.state = head[1]
            ahead.clear()
        return self._draw(key)

    @property
    def ahead_wanted(self) -> bool:
        """A quiet tick should call draw_ahead: it is on, and nothing is drawn ahead."""
        return self.draws_ahead and not self._ahead

    def draw_ahead(self) -> None:
        """Draw the batches of one level3 call with its default sampling (LEVEL3) now, for a quiet tick
        of a real-time loop: the search at a later landing or check takes them instead of drawing.
        The numbers come from the same generator in the same order, so every sample is the one it
        would have drawn; a call whose batches differ (fewer pairs to sample from, other sigmas) has
        the generator put back and draws its own."""
        if self._ahead:
            return
        L = LEVEL3
        for drawn in range(0, self.samples, self.batch):
            key = (L["n_best"], min(self.batch, self.samples - drawn), L["sigma_q"], L["sigma_v"], L["sigma_h"])
            self._ahead.append((key, self.rng.bit_generator.state, self._draw(key)))


class _Prebuilt:
    """What a Replanner builds once for a model, a graph file and a candidate buffer size: the region
    check's bound calls (one per mode), the early-exit check's buffers and C arguments (codegen/batch.c
    gbmpc_region_first: the grid, the limits' buffer, the point's entries), bound_check's structs,
    and the ranking's prebuilt pairs and batches (Replanner._pairs_of). A replanner gone gives them
    back (weakref.finalize); the next one of the same kind takes them instead of building its own."""
    __slots__ = ("graphs", "key", "check", "clr", "xf_rows", "h_rows", "xs_buf", "p_buf", "keep",
                 "first_args", "c_checks", "pairs", "feet_batches")

    def __init__(self, model, graphs, cap: int, n_clr: int):
        self.graphs, self.key = weakref.ref(graphs), (id(graphs), cap, n_clr)
        self.clr = np.zeros(n_clr)
        self.check = {m: model.function("region_" + m).bind("xs", "xf", "h", "p") for m in Mode}
        it = model.map_driver[1]
        self.xf_rows, self.h_rows = np.zeros((cap, layouts.NX)), np.zeros(cap)
        self.xs_buf, self.p_buf = np.zeros(layouts.NX), np.zeros(len(graphs.param_layout))
        grid = np.array([(i + 0.5) / layouts.REGION_GRID for i in range(layouts.REGION_GRID)])
        lim = np.zeros(4)   # lambda_y_min, cop_fraction, friction_max, clearance_tol: written per call
        RP = layouts.REGION_POINT
        ix = np.array([RP.lambda_y, RP.cop_use, RP.friction, RP.clearance], dtype=np.dtype(it))
        self.keep = (grid, lim, ix)   # the driver reads them by pointer
        ptr = lambda a: ctypes.c_void_p(a.ctypes.data)
        self.first_args = {}
        for m in Mode:
            pf = model.function("region_point_" + m)
            self.first_args[m] = (ctypes.c_void_p(pf.address), ptr(self.xs_buf), ptr(self.xf_rows),
                                  ptr(self.h_rows), ptr(self.p_buf), ptr(self.clr), ptr(grid), it(grid.size),
                                  ptr(lim), ptr(ix), pf._iw_p, pf._w_p)
        self.c_checks, self.pairs, self.feet_batches = {}, {}, {}

    @staticmethod
    def take(model, graphs, cap: int, n_clr: int) -> "_Prebuilt":
        # not one built for another graph file that took a freed one's id
        return _PREBUILT.take((id(graphs), cap, n_clr), lambda: _Prebuilt(model, graphs, cap, n_clr), owner=model,
                              fits=lambda pre: pre.graphs() is graphs)

    @staticmethod
    def give_back(model, pre: "_Prebuilt") -> None:
        if pre.graphs() is not None:
            _PREBUILT.give_back(pre.key, pre, owner=model)


_PREBUILT = Pool(2)   # model -> (graph file, candidates, clearance entries) -> parts no replanner holds


@functools.lru_cache(maxsize=None)
def _check_struct(int_t):
    """codegen/batch.c's gbmpc_check_t for the library's casadi_int type."""
    vp = ctypes.c_void_p
    fields = [("call", vp), ("x", vp), ("h", vp), ("margins", vp), ("ix", int_t * 4), ("lim", ctypes.c_double * 4)]
    return type("gbmpc_check_t", (ctypes.Structure,), {"_fields_": fields})
