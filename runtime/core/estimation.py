"""Online identification of the robot's physical parameters from what a robot measures.

The estimator sees the measured joint state x = [q; v], the torque applied over each control tick
and the stance mode, never the plant's parameter vector. Consecutive measurements in one mode give a
sample: the acceleration (v1 - v0) / dt averaged over the tick (the torque is held, so there is no
jump inside), at the tick's midpoint state; inverse dynamics (the compiled `inverse_dynamics_<mode>`,
the stance constraint inside) must reproduce the applied torque:

    r(p) = u_ID(q_mid, v_mid, (v1 - v0) / dt; p) - u_applied           (5 numbers per sample)

u_ID is linear in the masses (a regressor) and smooth in the lengths. The estimate minimizes the sum of
squared residuals plus a prior toward the nominal vector (relative standard deviation `prior`) by
Gauss-Newton in information form: every sample is linearized once, at the estimate current when it
arrives (its Jacobian by finite differences of the compiled function, one batch call for a chunk of
samples), and its normal equations are accumulated; `estimate()` solves the 10 x 10 system. Exact in
the masses; in the lengths each update re-linearizes around a better point, so a few steps converge.

Estimated: the five masses and five lengths (runtime's layout names starting m_ and l_). The sole
(w_heel, w_toe) does not enter the dynamics and gravity is not the robot's: both stay nominal.

Cost: `observe` per tick keeps the measurement and, every EVERY ticks, the pair's raw rows; every
TICK_CHUNK samples a linearization of (TICK_CHUNK new + refresh x as many stored) samples x 11 inverse
dynamics: one prebuilt batch call per EVAL_CHUNK samples, then a few array operations on all of them.
By default observe runs it at once; with `spread` it is a job that `work()` advances between ticks
(Controller.step calls it on its quiet ticks), finished at once whenever anything reads or changes
the sums (flush, estimate, add, the next chunk): the same operations on the same numbers in the same
order, so the estimates are the same bit for bit. `add` (rows in bulk) linearizes once `chunk`
samples are pending; `estimate` is a 10 x 10 solve.
"""
from __future__ import annotations

import math
import time
from collections import deque
from typing import Optional

import numpy as np

from .errors import InputError

PRIOR = 0.2         # relative standard deviation of the prior around the nominal parameters
EVERY = 2           # use every EVERY-th tick's sample
CHUNK = 4           # samples linearized per batch call (add)
TICK_CHUNK = 4      # observe (one tick at a time): new samples linearized together (a batch call's
                    # fixed cost, about 0.3 ms from Python, dominates: 1 at a time costs more ticks)
FD_STEP = 1e-6      # relative finite-difference step for the Jacobian in the lengths
DT_MIN, DT_MAX = 2e-4, 0.011   # s: a pair of measurements this far apart forms a sample
SCALE = 2.0         # N m: residual scale (the information is J^T J / SCALE^2)
WINDOW = 2000       # samples kept
REFRESH = 2         # stored samples re-linearized per new sample
EVAL_CHUNK = 4      # samples per batch call of a linearization (44 inverse dynamics: one short pause point)


def estimated_names(layout) -> tuple:
    return tuple(n for n in layout if n.startswith("m_") or n.startswith("l_"))


BOUND = 2.0   # an estimate stays within [nominal / BOUND, nominal * BOUND]


class Estimator:
    """Sliding-window Gauss-Newton estimate of the masses and lengths (module doc).

    model: runtime Model; params: the nominal vector (the prior's centre and the start); layout: its
    names (default the model's). prior: relative standard deviation of the prior; every: use every
    every-th tick; chunk: samples linearized per batch call; window: samples kept (the oldest leave);
    refresh: stored samples re-linearized at the current estimate per new sample (round robin), so
    that the normal equations follow the estimate (the lengths enter nonlinearly).
    """

    def __init__(self, model, params=None, layout=None, prior: float = PRIOR, every: int = EVERY,
                 chunk: int = CHUNK, scale: float = SCALE, window: int = WINDOW, refresh: int = REFRESH):
        self.m = model
        self.layout = tuple(layout if layout is not None else model.param_layout)
        self.nominal = np.array(model.params if params is None else params, dtype=np.float64)
        if self.nominal.shape != (len(self.layout),) or not np.isfinite(self.nominal).all():
            raise InputError(f"params must be {len(self.layout)} finite numbers in the layout "
                             f"{', '.join(self.layout)}")
        for name, val in (("prior", prior), ("scale", scale)):
            if isinstance(val, bool) or not (np.isfinite(val) and val > 0):
                raise InputError(f"{name} must be a number > 0, got {val!r}")
        for name, val in (("every", every), ("chunk", chunk), ("window", window)):
            if isinstance(val, bool) or int(val) != val or val < 1:
                raise InputError(f"{name} must be an integer >= 1, got {val!r}")
        if isinstance(refresh, bool) or int(refresh) != refresh or refresh < 0:
            raise InputError(f"refresh must be an integer >= 0, got {refresh!r}")
        self.names = estimated_names(self.layout)
        self.idx = np.array([self.layout.index(n) for n in self.names])
        self.prior, self.every, self.chunk, self.scale = float(prior), int(every), int(chunk), float(scale)
        self.tick_chunk = TICK_CHUNK   # observe(): linearize this many new samples at a time
        self.window, self.refresh = int(window), int(refresh)
        n = self.idx.size
        # Unknowns: theta = p[idx] / nominal[idx] - 1 (relative deviations).
        self.H0 = np.eye(n) / self.prior**2
        self.theta = np.zeros(n)
        W = self.window
        self._qva = np.zeros((W, 15))   # q, v, a side by side: one gather for the batch inputs
        self._q, self._v, self._a = self._qva[:, :5], self._qva[:, 5:10], self._qva[:, 10:]
        self._u = np.zeros((W, 5))
        self._md = np.zeros(W, dtype=np.int8)          # 0: L, 1: R
        # Each stored sample's contribution [H_i | b_i] and their running sum [H | b], side by side so
        # that one sum serves both.
        self._HBi = np.zeros((W, n, n + 1))
        self._Hi, self._bi = self._HBi[:, :, :n], self._HBi[:, :, n]
        self._sqi = np.zeros(W)
        self._HB = np.zeros((n, n + 1))
        self._H, self._b = self._HB[:, :n], self._HB[:, n]
        self._n = 0           # samples stored (<= W)
        self._head = 0        # next slot to write
        self._rr = 0          # next stored sample to re-linearize (round robin)
        self._n_samples = 0   # samples ever taken
        self._last = None     # (t, x, u, mode) of the previous measurement
        self._last_ok = False  # its x and u finite
        self._count = 0
        self._pend = []       # new samples not yet linearized: (q, v, a, u, mode index)
        # observe's samples as raw rows (x0, x1, u, dt, mode) until their chunk is complete: one
        # conversion for the chunk (_block); sets of rows a queued job has read come back to _free.
        self._rows, self._free = self._tick_rows(self.tick_chunk), []
        self._nt = 0
        self.spread = False   # observe leaves its linearizations to work() (module doc)
        self._jobs = deque()  # linearizations queued, in order: generators, one stage per next()
        self._steps = FD_STEP * np.ones(n)
        self._P, self._P_theta = None, None   # the finite differences' parameter sets, for this theta
        self._batches = {}    # (mode index, samples): prebuilt inverse-dynamics batch calls

    # ---- the current estimate -----------------------------------------------------------------
    def params(self, theta=None) -> np.ndarray:
        p = self.nominal.copy()
        th = self.theta if theta is None else theta
        p[self.idx] = self.nominal[self.idx] * (1 + th)
        return p

    @property
    def n_samples(self) -> int:
        """Samples ever taken (a linearization under way included)."""
        self.finish()
        return self._n_samples

    def information(self):
        self.finish()
        return self.H0 + self._H, self._b.copy()

    def estimate(self) -> np.ndarray:
        """Process what is pending and solve: the parameter vector (nominal sole and gravity). Each
        estimated entry stays within a factor BOUND of nominal: measurements a rigid model cannot
        explain (a soft impact ringing for milliseconds) must not turn a mass negative; a solve that
        is not finite keeps the previous estimate."""
        self.flush()
        H, b = self.information()
        with np.errstate(all="ignore"):
            theta = np.linalg.solve(H, b)
        if np.isfinite(theta).all():
            self.theta = np.clip(theta, 1 / BOUND - 1, BOUND - 1)
        return self.params()

    def std(self) -> np.ndarray:
        """Relative standard deviations of the estimated entries (names order), from the information."""
        return np.sqrt(np.diag(np.linalg.inv(self.information()[0])))

    def residual_rms(self) -> float:
        """RMS torque residual (N m) of the stored samples at their linearization points."""
        self.finish()
        return float(np.sqrt(self._sqi[:self._n].sum() / max(5 * self._n, 1)))

    # ---- measurements ---------------------------------------------------------------------------
    def observe(self, t: float, x, u, mode: str) -> None:
        """One measurement: time, state [q; v], the torque applied from t on, the stance mode."""
        self.measure(float(t), np.array(x, dtype=np.float64), np.array(u, dtype=np.float64),
                     str(getattr(mode, "value", mode)))

    def measure(self, t: float, x: np.ndarray, u: np.ndarray, mode: str) -> None:
        """observe for a caller that hands over its own arrays, already in form: t a float, x (10,)
        and u (5,) float64 that nobody changes afterwards, mode "L" or "R" (Controller.step)."""
        x_ok = _finite(x)
        last, self._last = self._last, (t, x, u, mode)
        last_ok, self._last_ok = self._last_ok, x_ok and _finite(u)
        if last is None or last[3] != mode:
            return
        dt = t - last[0]
        if not (DT_MIN < dt < DT_MAX) or not (x_ok and last_ok):
            return
        self._count += 1
        if (self._count - 1) % self.every:
            return
        i = self._nt
        if i == self._rows[0].shape[0]:
            self._rows = tuple(np.concatenate([r, r]) for r in self._rows)   # tick_chunk raised
        x0, x1, u0, dts, md = self._rows
        x0[i], x1[i], u0[i], dts[i], md[i] = last[1], x, last[2], dt, mode == "R"
        self._nt = i + 1
        if len(self._pend) + self._nt >= self.tick_chunk:
            if self.spread:
                self._start_job()
            else:
                self.flush()

    @staticmethod
    def _tick_rows(n):
        return np.zeros((n, 10)), np.zeros((n, 10)), np.zeros((n, 5)), np.zeros(n), np.zeros(n, np.int8)

    @staticmethod
    def _block(rows, n) -> tuple:
        """n raw sample rows as a pending block (q, v, a, u, mode index): the midpoint state and the
        tick's mean acceleration, entry by entry the numbers of one row at a time."""
        x0, x1, u, dt, md = rows
        mid = 0.5 * (x0[:n] + x1[:n])
        return mid[:, :5], mid[:, 5:], (x1[:n, 5:] - x0[:n, 5:]) / dt[:n, None], u[:n].copy(), md[:n].copy()

    def _drain(self) -> None:
        if self._nt:
            self._pend.append(self._block(self._rows, self._nt))
            self._nt = 0

    def add(self, t, x, u, mode) -> None:
        """Rows of measurements in time order: t (K,), x (K, 10), u (K, 5) applied from t[k] on, mode
        a string ("L"/"R") for all rows or (K,) of them. Pairs of consecutive rows in one mode, DT_MIN..
        DT_MAX apart, form samples (an impact's rows, at one time, do not)."""
        self.finish()
        self._drain()   # observe's samples first: the order they came in
        t = np.asarray(t, float).ravel()
        K = t.size
        if K == 0:
            return
        x = np.asarray(x, float).reshape(K, 10)
        u = np.asarray(u, float).reshape(K, 5)
        if isinstance(mode, str):
            modes = np.full(K, str(getattr(mode, "value", mode)))
        else:
            modes = np.array([str(getattr(m, "value", m)) for m in np.ravel(mode)])
        if self._last is not None:
            lt, lx, lu, lm = self._last
            t = np.concatenate([[lt], t]); x = np.vstack([lx, x]); u = np.vstack([lu, u])
            modes = np.concatenate([[lm], modes])
        self._last = (t[-1], x[-1].copy(), u[-1].copy(), str(modes[-1]))
        self._last_ok = _finite(self._last[1]) and _finite(self._last[2])
        if t.size < 2:
            return
        dt = np.diff(t)
        fin = np.isfinite(x).all(1) & np.isfinite(u).all(1)
        ok = (modes[1:] == modes[:-1]) & (dt > DT_MIN) & (dt < DT_MAX) & fin[1:] & fin[:-1]
        k = np.flatnonzero(ok)
        if k.size == 0:
            return
        pick = (self._count + np.arange(k.size)) % self.every == 0   # a running count across calls
        self._count += k.size
        k = k[pick]
        if k.size == 0:
            return
        q_mid = 0.5 * (x[k, :5] + x[k + 1, :5])
        v_mid = 0.5 * (x[k, 5:] + x[k + 1, 5:])
        acc = (x[k + 1, 5:] - x[k, 5:]) / dt[k][:, None]
        self._pend.append((q_mid, v_mid, acc, u[k], (modes[k] == "R").astype(np.int8)))
        if sum(p[0].shape[0] for p in self._pend) >= self.chunk:
            self.flush()

    def flush(self) -> None:
        """Linearize the pending samples (and re-linearize `refresh` stored ones per new one)."""
        self.finish()
        self._drain()
        slots = self._store()
        if slots is not None:
            for _ in self._linearize(slots, chunk=slots.size):   # no pauses: one batch call per mode
                pass

    # ---- a linearization spread over ticks (spread) --------------------------------------------
    def _start_job(self) -> None:
        """observe's chunk is complete: its linearization joins the queue (the jobs run in order, so
        each sees the window as it would at once); the rows it reads are its own until it has read them."""
        rows, n = self._rows, self._nt
        self._rows = self._free.pop() if self._free else self._tick_rows(rows[0].shape[0])
        self._nt = 0
        pend, self._pend = self._pend, []   # what add left pending goes first, as in flush
        self._jobs.append(self._flush_job(pend, rows, n))

    def _flush_job(self, pend, rows, n):
        if pend or self._head + n > self.window:
            self._pend = pend + [self._block(rows, n)]
            slots = self._store()
        else:
            slots = self._store_rows(rows, n)
        self._free.append(rows)
        yield
        yield from self._linearize(slots)

    def work(self, budget: float) -> bool:
        """Advance the queued linearizations, stage by stage, until `budget` seconds have passed (at
        least one stage). True when none is left."""
        jobs = self._jobs
        if not jobs:
            return True
        clock = time.perf_counter
        end = clock() + budget
        while jobs:
            for _ in jobs[0]:
                if clock() >= end:
                    return False
            jobs.popleft()
            if clock() >= end:
                break
        return not jobs

    def finish(self) -> None:
        """Complete the queued linearizations (before anything reads or changes the sums)."""
        jobs = self._jobs
        while jobs:
            for _ in jobs.popleft():
                pass

    # ---- linearization -----------------------------------------------------------------------
    def _store(self) -> Optional[np.ndarray]:
        """The pending samples into the window; the slots to linearize (the new ones and the round
        robin's), sorted, or None when nothing is pending."""
        if not self._pend:
            return None
        pend, self._pend = self._pend, []
        q, v, a, u, md = pend[0] if len(pend) == 1 else (np.concatenate([p[j] for p in pend]) for j in range(5))
        S = q.shape[0]
        W, h = self.window, self._head
        if h + S <= W:   # the common case, in slices: the same slots
            slots = range(h, h + S)
            self._q[h:h + S], self._v[h:h + S], self._a[h:h + S], self._u[h:h + S], self._md[h:h + S] = q, v, a, u, md
        else:
            slots = (h + np.arange(S)) % W
            if S > W:
                q, v, a, u, md, slots = q[-W:], v[-W:], a[-W:], u[-W:], md[-W:], slots[-W:]
            self._q[slots], self._v[slots], self._a[slots], self._u[slots], self._md[slots] = q, v, a, u, md
        return self._advance(S, slots)

    def _store_rows(self, rows, n) -> np.ndarray:
        """_block and _store of n raw rows at once, straight into the window (nothing else pending,
        the slots in one run): the same numbers in the same slots."""
        x0, x1, u, dt, md = rows
        h = self._head
        self._qva[h:h + n, :10] = 0.5 * (x0[:n] + x1[:n])    # q and v at the midpoint
        self._a[h:h + n] = (x1[:n, 5:] - x0[:n, 5:]) / dt[:n, None]
        self._u[h:h + n], self._md[h:h + n] = u[:n], md[:n]
        return self._advance(n, range(h, h + n))

    def _advance(self, S, slots) -> np.ndarray:
        """The window's counters after S samples went into `slots`; the slots to linearize."""
        W = self.window
        self._head = int((self._head + S) % W)
        self._n = min(self._n + S, W)
        self._n_samples += S
        # Round robin over the stored samples (a slot just written may come again: harmless).
        nre = min(self.refresh * len(slots), self._n)
        rr, n = self._rr, self._n
        self._rr = int((rr + nre) % n)
        if len(slots) + nre <= 64:   # a tick's chunk: the sorted union in Python, the same integers
            return np.array(sorted({*map(int, slots), *((rr + i) % n for i in range(nre))}), dtype=int)
        re = (rr + np.arange(nre)) % n
        return np.unique(np.concatenate([np.asarray(slots), re]).astype(int))

    def _linearize(self, slots, chunk: int = EVAL_CHUNK):
        """Linearize the samples in `slots` at the current estimate: their contributions to the normal
        equations replace the ones they had. A generator that pauses (yield) between stages: the
        inverse dynamics `chunk` samples at a time, then the Jacobians and the contributions of all
        the samples at once, then the sums (mode L's samples, then R's). Each sample sees the same
        operations whatever the grouping, so the numbers are those of one batch per mode
        (tests/test_fast_paths.py)."""
        n = self.idx.size
        P = self._perturbed()
        kind = self._md[slots]
        groups = [sl for sl in (slots[kind == 0], slots[kind == 1]) if sl.size]
        uid = np.empty((n + 1, slots.size, 5))
        o = 0
        for sl in groups:
            for k in range(0, sl.size, chunk):
                part = sl[k:k + chunk]
                uid[:, o:o + part.size] = self._inverse_dynamics(int(self._md[part[0]]), part, P)
                o += part.size
                yield
        order = np.concatenate(groups) if len(groups) > 1 else groups[0]
        r0 = (uid[0] - self._u[order]) / self.scale                                              # (S, 5)
        J = ((uid[1:] - uid[0][None]) / self._steps[:, None, None]).transpose(1, 2, 0) / self.scale  # (S, 5, n)
        if not math.isfinite(r0.sum() + J.sum()):   # a finite sum: every entry finite, nothing to zero
            good = np.isfinite(r0).all(1) & np.isfinite(J).all((1, 2))
            J = np.where(good[:, None, None], J, 0.0)   # the same layout as J's
            r0 = np.where(good[:, None], r0, 0.0)
        yield
        # Linear model r(theta) = r0 + J (theta - theta0), in information form per sample.
        JT = J.transpose(0, 2, 1)
        Hn = np.matmul(JT, J)
        bn = np.matmul(JT, (J @ self.theta - r0)[:, :, None])
        HBn = np.concatenate([Hn, bn], axis=2)   # [H_i | b_i]
        old = self._HBi[order]                   # the contributions they replace
        yield
        o = 0
        for sl in groups:
            e = slice(o, o + sl.size)
            o += sl.size
            self._HB += HBn[e].sum(0) - old[e].sum(0)
        self._HBi[order] = HBn
        self._sqi[order] = (r0**2).sum(1) * self.scale**2

    def _perturbed(self) -> np.ndarray:
        """The finite differences' parameter sets at the current estimate (row 0 the estimate itself,
        row 1 + i entry idx[i] moved), built once per estimate."""
        if self._P_theta is not self.theta:   # estimate() replaces theta, never changes it in place
            n = self.idx.size
            P = np.repeat(self.params()[None], n + 1, axis=0)
            P[1 + np.arange(n), self.idx] += self.nominal[self.idx] * self._steps
            self._P, self._P_theta = P, self.theta
        return self._P

    def _inverse_dynamics(self, md, part, P) -> np.ndarray:
        """u_ID of the samples `part` (all in mode md) at the parameter sets P: (len(P), len(part), 5),
        in one prebuilt batch call per mode and size (row i * len(part) + s: set i, sample s)."""
        m, S = P.shape[0], part.size
        entry = self._batches.get((md, S))
        if entry is None:
            bc = self.m.batch_call(("inverse_dynamics_L", "inverse_dynamics_R")[md], m * S, ("q", "v", "u_hat", "p"))
            inp = bc.inputs
            entry = self._batches[(md, S)] = [bc, inp["q"].reshape(m, S, 5), inp["v"].reshape(m, S, 5),
                                              inp["u_hat"].reshape(m, S, 5), inp["p"].reshape(m, S, -1), None]
        bc, q, v, a, p, p_of = entry
        if p_of is not P:   # the parameter sets change with the estimate only
            p[...] = P[:, None]
            entry[5] = P
        qva = self._qva[part]
        q[...], v[...], a[...] = qva[:, :5], qva[:, 5:10], qva[:, 10:]
        return bc.run()[0].reshape(m, S, 5)

def _finite(a) -> bool:
    """All entries finite: one dot product (NaN and inf propagate), the exact test only when it
    overflows."""
    return a.dot(a) < np.inf or bool(np.isfinite(a).all())

__all__ = ["Estimator", "estimated_names", "PRIOR"]
