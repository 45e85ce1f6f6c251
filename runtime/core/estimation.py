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

import time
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
        self._q, self._v, self._a, self._u = (np.zeros((W, 5)) for _ in range(4))
        self._md = np.zeros(W, dtype=np.int8)          # 0: L, 1: R
        self._Hi = np.zeros((W, n, n))
        self._bi = np.zeros((W, n))
        self._sqi = np.zeros(W)
        self._H = np.zeros((n, n))   # running sums of the stored samples' contributions
        self._b = np.zeros(n)
        self._n = 0           # samples stored (<= W)
        self._head = 0        # next slot to write
        self._rr = 0          # next stored sample to re-linearize (round robin)
        self._n_samples = 0   # samples ever taken
        self._last = None     # (t, x, u, mode) of the previous measurement
        self._count = 0
        self._pend = []       # new samples not yet linearized: (q, v, a, u, mode index)
        # observe's samples as raw rows (x0, x1, u, dt, mode) until their chunk is complete: one
        # conversion for the chunk (_block); a spare set for while a spread job still reads the last one.
        self._rows, self._spare = self._tick_rows(self.tick_chunk), self._tick_rows(self.tick_chunk)
        self._nt = 0
        self.spread = False   # observe leaves its linearizations to work() (module doc)
        self._job = None      # a linearization under way: a generator, one stage per next()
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
        last, self._last = self._last, (t, x, u, mode)
        if last is None or last[3] != mode:
            return
        dt = t - last[0]
        if not (DT_MIN < dt < DT_MAX) or not (_finite(x) and _finite(last[1]) and _finite(last[2])):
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
            for _ in self._linearize(slots):
                pass

    # ---- a linearization spread over ticks (spread) --------------------------------------------
    def _start_job(self) -> None:
        """observe's chunk is complete: its linearization becomes the job (the previous one finished
        first, so the jobs keep their order); the rows it reads are set aside until it has read them."""
        self.finish()
        rows, n = self._rows, self._nt
        self._rows, self._spare, self._nt = self._spare, rows, 0
        self._job = self._flush_job(rows, n)

    def _flush_job(self, rows, n):
        self._pend.append(self._block(rows, n))
        slots = self._store()
        yield
        yield from self._linearize(slots)

    def work(self, budget: float) -> bool:
        """Advance the linearization under way, stage by stage, until `budget` seconds have passed
        (at least one stage). True when none is left."""
        job = self._job
        if job is None:
            return True
        end = time.perf_counter() + budget
        for _ in job:
            if time.perf_counter() >= end:
                return False
        self._job = None
        return True

    def finish(self) -> None:
        """Complete the linearization under way (before anything reads or changes the sums)."""
        job, self._job = self._job, None
        if job is not None:
            for _ in job:
                pass

    # ---- linearization -----------------------------------------------------------------------
    def _store(self) -> Optional[np.ndarray]:
        """The pending samples into the window; the slots to linearize (the new ones and the round
        robin's), sorted, or None when nothing is pending."""
        if not self._pend:
            return None
        q, v, a, u, md = (np.concatenate([p[j] for p in self._pend]) for j in range(5))
        self._pend = []
        S = q.shape[0]
        W = self.window
        slots = (self._head + np.arange(S)) % W
        if S > W:
            q, v, a, u, md, slots = q[-W:], v[-W:], a[-W:], u[-W:], md[-W:], slots[-W:]
        self._q[slots], self._v[slots], self._a[slots], self._u[slots], self._md[slots] = q, v, a, u, md
        self._head = int((self._head + S) % W)
        self._n = min(self._n + S, W)
        self._n_samples += S
        # Round robin over the stored samples (a slot just written may come again: harmless).
        nre = min(self.refresh * len(slots), self._n)
        re = (self._rr + np.arange(nre)) % self._n
        self._rr = int((self._rr + nre) % self._n)
        return np.unique(np.concatenate([slots, re]).astype(int))

    def _linearize(self, slots):
        """Linearize the samples in `slots` at the current estimate: their contributions to the normal
        equations replace the ones they had. A generator that pauses (yield) between stages: the
        inverse dynamics EVAL_CHUNK samples at a time, then the Jacobians and the contributions of all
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
            for k in range(0, sl.size, EVAL_CHUNK):
                part = sl[k:k + EVAL_CHUNK]
                uid[:, o:o + part.size] = self._inverse_dynamics(int(self._md[part[0]]), part, P)
                o += part.size
                yield
        order = np.concatenate(groups)
        r0 = (uid[0] - self._u[order]) / self.scale                                              # (S, 5)
        J = ((uid[1:] - uid[0][None]) / self._steps[:, None, None]).transpose(1, 2, 0) / self.scale  # (S, 5, n)
        good = np.isfinite(r0).all(1) & np.isfinite(J).all((1, 2))
        J = np.where(good[:, None, None], J, 0.0)
        r0 = np.where(good[:, None], r0, 0.0)
        yield
        # Linear model r(theta) = r0 + J (theta - theta0), in information form per sample.
        Hn = np.matmul(J.transpose(0, 2, 1), J)
        bn = np.matmul(J.transpose(0, 2, 1), (J @ self.theta - r0)[:, :, None])[:, :, 0]
        yield
        o = 0
        for sl in groups:
            e = slice(o, o + sl.size)
            o += sl.size
            self._H += Hn[e].sum(0) - self._Hi[sl].sum(0)
            self._b += bn[e].sum(0) - self._bi[sl].sum(0)
            self._Hi[sl], self._bi[sl] = Hn[e], bn[e]
            self._sqi[sl] = (r0[e]**2).sum(1) * self.scale**2

    def _perturbed(self) -> np.ndarray:
        """The finite differences' parameter sets at the current estimate (row 0 the estimate itself,
        row 1 + i entry idx[i] moved), built once per estimate."""
        if self._P_theta is None or not np.array_equal(self._P_theta, self.theta):
            n = self.idx.size
            P = np.repeat(self.params()[None], n + 1, axis=0)
            P[1 + np.arange(n), self.idx] += self.nominal[self.idx] * self._steps
            self._P, self._P_theta = P, self.theta.copy()
        return self._P

    def _inverse_dynamics(self, md, part, P) -> np.ndarray:
        """u_ID of the samples `part` (all in mode md) at the parameter sets P: (len(P), len(part), 5),
        in one prebuilt batch call per mode and size (row i * len(part) + s: set i, sample s)."""
        m, S = P.shape[0], part.size
        bc = self._batches.get((md, S))
        if bc is None:
            bc = self._batches[(md, S)] = self.m.batch_call(("inverse_dynamics_L", "inverse_dynamics_R")[md],
                                                            m * S, ("q", "v", "u_hat", "p"))
        inp = bc.inputs
        inp["q"].reshape(m, S, 5)[...] = self._q[part]
        inp["v"].reshape(m, S, 5)[...] = self._v[part]
        inp["u_hat"].reshape(m, S, 5)[...] = self._a[part]
        inp["p"].reshape(m, S, -1)[...] = P[:, None]
        return bc.run()[0].reshape(m, S, 5)


def _finite(a) -> bool:
    """All entries finite: one dot product (NaN and inf propagate), the exact test only when it
    overflows."""
    return a.dot(a) < np.inf or bool(np.isfinite(a).all())

__all__ = ["Estimator", "estimated_names", "PRIOR"]
