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

Cost: `observe` per tick buffers; every TICK_CHUNK samples (8 ticks) one batch call per mode of
(TICK_CHUNK new + refresh x as many stored) x 11 inverse dynamics, about 0.5 ms from Python; `add` (rows
in bulk) linearizes once `chunk` samples are pending; `estimate` is a 10 x 10 solve.
"""
from __future__ import annotations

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


def estimated_names(layout) -> tuple:
    return tuple(n for n in layout if n.startswith("m_") or n.startswith("l_"))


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
        self.n_samples = 0    # samples ever taken
        self._last = None     # (t, x, u, mode) of the previous measurement
        self._count = 0
        self._pend = []       # new samples not yet linearized: (q, v, a, u, mode index)

    # ---- the current estimate -----------------------------------------------------------------
    def params(self, theta=None) -> np.ndarray:
        p = self.nominal.copy()
        th = self.theta if theta is None else theta
        p[self.idx] = self.nominal[self.idx] * (1 + th)
        return p

    def information(self):
        return self.H0 + self._H, self._b.copy()

    def estimate(self) -> np.ndarray:
        """Process what is pending and solve: the parameter vector (nominal sole and gravity)."""
        self.flush()
        H, b = self.information()
        self.theta = np.linalg.solve(H, b)
        return self.params()

    def std(self) -> np.ndarray:
        """Relative standard deviations of the estimated entries (names order), from the information."""
        return np.sqrt(np.diag(np.linalg.inv(self.information()[0])))

    def residual_rms(self) -> float:
        """RMS torque residual (N m) of the stored samples at their linearization points."""
        return float(np.sqrt(self._sqi[:self._n].sum() / max(5 * self._n, 1)))

    # ---- measurements ---------------------------------------------------------------------------
    def observe(self, t: float, x, u, mode: str) -> None:
        """One measurement: time, state [q; v], the torque applied from t on, the stance mode."""
        x = np.array(x, dtype=np.float64)
        u = np.array(u, dtype=np.float64)
        mode = str(getattr(mode, "value", mode))
        last, self._last = self._last, (float(t), x, u, mode)
        if last is None or last[3] != mode:
            return
        dt = float(t) - last[0]
        if not (DT_MIN < dt < DT_MAX) or not (np.isfinite(x).all() and np.isfinite(last[1]).all()
                                                and np.isfinite(last[2]).all()):
            return
        self._count += 1
        if (self._count - 1) % self.every:
            return
        x0 = last[1]
        self._pend.append(((0.5 * (x0[:5] + x[:5]))[None], (0.5 * (x0[5:] + x[5:]))[None],
                           ((x[5:] - x0[5:]) / dt)[None], last[2][None],
                           np.array([1 if mode == "R" else 0], np.int8)))
        if len(self._pend) >= self.tick_chunk:
            self.flush()

    def add(self, t, x, u, mode) -> None:
        """Rows of measurements in time order: t (K,), x (K, 10), u (K, 5) applied from t[k] on, mode
        a string ("L"/"R") for all rows or (K,) of them. Pairs of consecutive rows in one mode, DT_MIN..
        DT_MAX apart, form samples (an impact's rows, at one time, do not)."""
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
        if not self._pend:
            return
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
        self.n_samples += S
        # Round robin over the stored samples (a slot just written may come again: harmless).
        nre = min(self.refresh * len(slots), self._n)
        re = (self._rr + np.arange(nre)) % self._n
        self._rr = int((self._rr + nre) % self._n)
        self._linearize(np.unique(np.concatenate([slots, re]).astype(int)))

    def _linearize(self, slots) -> None:
        n = self.idx.size
        p0 = self.params()
        steps = FD_STEP * np.ones(n)
        P = np.repeat(p0[None], n + 1, axis=0)
        P[1 + np.arange(n), self.idx] += self.nominal[self.idx] * steps
        for md, name in ((0, "inverse_dynamics_L"), (1, "inverse_dynamics_R")):
            sl = slots[self._md[slots] == md]
            S = sl.size
            if S == 0:
                continue
            (uid, _) = self.m.batch(name, check=False, q=np.tile(self._q[sl], (n + 1, 1)),
                                    v=np.tile(self._v[sl], (n + 1, 1)), u_hat=np.tile(self._a[sl], (n + 1, 1)),
                                    p=np.repeat(P, S, axis=0))
            uid = uid.reshape(n + 1, S, 5)
            r0 = (uid[0] - self._u[sl]) / self.scale                       # (S, 5)
            J = ((uid[1:] - uid[0][None]) / steps[:, None, None]).transpose(1, 2, 0) / self.scale  # (S, 5, n)
            good = np.isfinite(r0).all(1) & np.isfinite(J).all((1, 2))
            J = np.where(good[:, None, None], J, 0.0)
            r0 = np.where(good[:, None], r0, 0.0)
            # Linear model r(theta) = r0 + J (theta - theta0), in information form per sample.
            Hn = np.matmul(J.transpose(0, 2, 1), J)
            bn = np.matmul(J.transpose(0, 2, 1), (J @ self.theta - r0)[:, :, None])[:, :, 0]
            self._H += Hn.sum(0) - self._Hi[sl].sum(0)
            self._b += bn.sum(0) - self._bi[sl].sum(0)
            self._Hi[sl], self._bi[sl] = Hn, bn
            self._sqi[sl] = (r0**2).sum(1) * self.scale**2


__all__ = ["Estimator", "estimated_names", "PRIOR"]
