"""Online identification of the robot's physical parameters from what a robot measures.

The estimator sees the measured joint state x = [q; v], the torque applied over each control tick
and the stance mode, never the plant's parameter vector. Consecutive measurements in one mode give a
sample: the acceleration (v1 - v0) / dt averaged over the tick (the torque is held, so there is no
jump inside), at the tick's midpoint state; inverse dynamics (the stance constraint inside, in the
closed form the control law uses, model/stance.py inverse_chain) must reproduce the applied torque:

    r(p) = u_ID(q_mid, v_mid, (v1 - v0) / dt; p) - u_applied           (5 numbers per sample)

u_ID is linear in the masses (a regressor) and smooth in the lengths. The estimate minimizes the sum of
squared residuals plus a prior toward the nominal vector (relative standard deviation `prior`) by
Gauss-Newton in information form: every sample is linearized at the estimate current when it
arrives (the exact Jacobian of inverse dynamics in the estimated entries: the compiled
normal_rows_<mode>, model/identification.py), and its normal equations are accumulated; `estimate()`
solves the 10 x 10 system. Exact in the masses; in the lengths each update re-linearizes around a
better point, so a few steps converge.

Estimated: the five masses and five lengths (contract.layouts.estimated: the names starting m_ and
l_). The sole (w_heel, w_toe) does not enter the dynamics and gravity is not the robot's: both stay
nominal.

Cost: `observe` per tick keeps the measurement and, every EVERY ticks, the pair as a raw row (RAW);
every TICK_CHUNK samples one C call (codegen/batch.c gbmpc_normal_update) forms the samples from
their rows into the window and linearizes them with `refresh` stored ones each (its cost:
docs/performance.md). By default observe runs it at once; with `spread` it is a job that `work()` runs
between ticks (Controller.step calls it on its quiet ticks), run at once whenever anything reads or changes
the sums (flush, estimate, add, the next chunk): the same C call on the same numbers in the same
order, so the estimates are the same bit for bit. `add` (rows in bulk) linearizes once `chunk`
samples are pending; `estimate` is a 10 x 10 solve. The simulator hands its blocks to the same C
block call inside its own (block_start, block_end), which may queue their linearizations to a
second thread (runtime/sim/worker.py): every read or change of the sums waits for that queue first
(_wait), and the simulator waits for it before a run ends (release).
"""
from __future__ import annotations

import ctypes
import functools
import time
import weakref
from collections import deque

import numpy as np

from contract import layouts

from .errors import EvaluationError, InputError
from .pool import Pool

try:   # numpy.linalg.solve's own kernel (the same LAPACK call), without the wrapper's checks and
    # error-state switching: a 10 x 10 float64 solve at every waypoint, inside a control tick
    from numpy.linalg._umath_linalg import solve1 as _solve1
except ImportError:   # pragma: no cover - a numpy without it
    _solve1 = None


def _solve(H, b) -> np.ndarray:
    """np.linalg.solve(H, b) for float64 H (n, n), b (n,); NaN entries (and numpy's RuntimeWarning)
    where it would fail, which the estimator's H never does: the prior's H0 keeps it positive definite
    and a sample that is not finite weighs nothing."""
    if _solve1 is None:
        try:
            return np.linalg.solve(H, b)
        except np.linalg.LinAlgError:
            return np.full(b.shape, np.nan)
    return _solve1(H, b, signature="dd->d")


PRIOR = 0.2         # relative standard deviation of the prior around the nominal parameters
EVERY = 2           # use every EVERY-th tick's sample
CHUNK = 4           # samples linearized per call (add)
TICK_CHUNK = 2      # observe (one tick at a time): new samples linearized together (docs/performance.md:
                    # 2 gives Controller.step the lowest median and 99th percentile of 1, 2 and 4)
DT_MIN, DT_MAX = 2e-4, 0.011   # s: a pair of measurements this far apart forms a sample
SCALE = 2.0         # N m: residual scale (the information is J^T J / SCALE^2)
WINDOW = 2000       # samples kept
REFRESH = 2         # stored samples re-linearized per new sample


def estimated_names(layout) -> tuple:
    """The entries the estimator fits (contract.layouts.estimated: the compiled normal_rows' unknowns)."""
    return layouts.estimated(layout)


BOUND = 2.0   # an estimate stays within [nominal / BOUND, nominal * BOUND]


class Estimator:
    """Sliding-window Gauss-Newton estimate of the masses and lengths (module doc).

    model: runtime Model; params: the nominal vector (the prior's centre and the start); layout: its
    names (default the model's). prior: relative standard deviation of the prior; every: use every
    every-th tick; chunk: samples linearized per call (add); window: samples kept (the oldest leave);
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
        if self.layout != tuple(model.param_layout):
            raise InputError(f"layout must be the model's parameter layout ({', '.join(model.param_layout)}): "
                             "the compiled normal equations take that vector")
        self.names = estimated_names(self.layout)
        self.idx = np.array([self.layout.index(n) for n in self.names])
        self._nominal_estimated = self.nominal[self.idx]
        self.prior, self.every, self.chunk, self.scale = float(prior), int(every), int(chunk), float(scale)
        self.tick_chunk = TICK_CHUNK   # observe(): linearize this many new samples at a time
        self.window, self.refresh = int(window), int(refresh)
        n = self.idx.size
        # Unknowns: theta = p[idx] / nominal[idx] - 1 (relative deviations).
        self.H0 = np.eye(n) / self.prior**2
        self.theta = np.zeros(n)
        W = self.window
        # The window's arrays, all zero, from the arrays of estimators gone (_Window: about 2 MB, which
        # a fresh allocation would map and fault in page by page at every run).
        win = self._window = _Window.take(W, n)
        weakref.finalize(self, _Window.give_back, win)
        self._qva = win.qva   # q, v, a side by side: one gather for the batch inputs
        self._q, self._v, self._a = self._qva[:, :5], self._qva[:, 5:10], self._qva[:, 10:]
        self._u = win.u
        self._md = win.md          # 0: L, 1: R
        # Each stored sample's contribution [H_i | b_i] and their running sum [H | b], side by side so
        # that one sum serves both.
        self._HBi = win.HBi
        self._Hi, self._bi = self._HBi[:, :, :n], self._HBi[:, :, n]
        self._sqi = win.sqi
        self._HB = np.zeros((n, n + 1))
        self._H, self._b = self._HB[:, :n], self._HB[:, n]
        self._n = 0           # samples stored (<= W)
        self._head = 0        # next slot to write
        self._rr = 0          # next stored sample to re-linearize (round robin)
        self._n_samples = 0   # samples ever taken
        self._last = None     # (t, x, u, mode) of the previous measurement
        self._count = 0
        self._pend, self._pend_n = [], 0   # new samples not yet linearized: raw rows (RAW), their count
        # observe's samples as raw rows until their chunk is complete; the rows of a queued job come
        # back to _free once it has run.
        self._rows, self._free = _Raw(np.zeros((self.tick_chunk, RAW.size))), []
        self._nt = 0
        self.spread = False   # observe leaves its linearizations to work() (module doc)
        self._jobs = deque()  # linearizations queued, in order: callables
        self._calls = None    # the linearization's C call, bound to this estimate (_bind)
        self._in_flight = None   # the thread whose queue may hold linearizations of ours (_wait)
        self._failed = 0         # a failure it reported where nothing could raise (release)
        self._it = model.map_driver[1]
        self._it_np = np.dtype(self._it)
        self._slots = np.zeros(64, dtype=self._it_np)   # the slots of the next linearization
        self._row_offsets = np.ascontiguousarray(RAW.offsets, dtype=self._it_np)
        self._pairs_call = None   # _add_block's buffers and their addresses
        # gbmpc_estimator_block's window state (head, n, n_samples, rr, window, refresh, chunk) and
        # its bound arguments (_block_call)
        self._win = np.array([0, 0, 0, 0, self.window, self.refresh, self.chunk], dtype=self._it_np)
        self._block = None
        self._arange = np.arange(W, dtype=self._it_np)

    # ---- the current estimate -----------------------------------------------------------------
    def params(self, theta=None) -> np.ndarray:
        p = self.nominal.copy()
        th = self.theta if theta is None else theta
        p[self.idx] = self._nominal_estimated * (1 + th)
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
        # information() without its copies: this runs at every waypoint, inside a control tick
        theta = _solve(self.H0 + self._H, self._b)
        if np.isfinite(theta).all():   # (np.clip's numbers, without its wrapper)
            self.theta = np.minimum(np.maximum(theta, 1 / BOUND - 1), BOUND - 1)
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
        and u (5,) float64 that nobody changes afterwards, mode "L" or "R" (Controller.step). A sample
        with an entry that is not finite is taken and weighs nothing (the C linearization)."""
        last, self._last = self._last, (t, x, u, mode)
        if last is None or last[3] != mode:
            return
        dt = t - last[0]
        if not DT_MIN < dt < DT_MAX:
            return
        n = self._count
        self._count = n + 1
        if n % self.every:
            return
        i, buf = self._nt, self._rows
        if i == buf.rows.shape[0]:
            buf = self._rows = _Raw(np.concatenate([buf.rows, buf.rows]))   # tick_chunk raised
        row = buf.rows[i]
        row[_X0] = last[1]
        row[_X1] = x
        row[_U] = last[2]
        row[_DT] = dt
        row[_MODE] = mode == "R"
        self._nt = i = i + 1
        if self._pend_n + i >= self.tick_chunk:
            if self.spread:
                self._start_job()
            else:
                self.flush()

    def add(self, t, x, u, mode) -> None:
        """Rows of measurements in time order: t (K,), x (K, 10), u (K, 5) applied from t[k] on, mode
        a string ("L"/"R") for all rows or (K,) of them. Pairs of consecutive rows in one mode, DT_MIN..
        DT_MAX apart, form samples (an impact's rows, at one time, do not)."""
        if type(mode) is str and not (self._jobs or self._nt or self._pend) and _in_form(t, x, u):
            self._add_block_in_c(t, x, u, mode)   # the simulator's blocks: one C call
            return
        self.finish()
        self._drain()   # observe's samples first: the order they came in
        t = np.asarray(t, float).ravel()
        K = t.size
        if K == 0:
            return
        x, u = np.asarray(x, float), np.asarray(u, float)
        if x.shape != (K, 10):
            x = x.reshape(K, 10)
        if u.shape != (K, 5):
            u = u.reshape(K, 5)
        if isinstance(mode, str):   # one mode for every row (the simulator's blocks)
            runs = [(0, K, str(getattr(mode, "value", mode)))]
        else:   # runs of one mode: a pair across a change of mode is no sample
            modes = [str(getattr(m, "value", m)) for m in np.ravel(mode)]
            cuts = [i for i in range(1, K) if modes[i] != modes[i - 1]]
            runs = [(i, j, modes[i]) for i, j in zip([0, *cuts], [*cuts, K])]
        for i, j, md in runs:
            last = self._last
            self._last = (t[j - 1], x[j - 1].copy(), u[j - 1].copy(), md)
            self._add_block(t[i:j], x[i:j], u[i:j], md, last if last is not None and last[3] == md else None,
                            len(runs) == 1)
        if self._pend_n >= self.chunk:
            self.flush()

    def _add_block(self, t, x, u, md, last, alone) -> None:
        """add's rows of one mode (`last`: the measurement before, in that mode, or None): their
        samples' raw rows formed in one C call (codegen/batch.c gbmpc_raw_pairs), pending; or, when
        they are add's only block (alone), nothing else is pending and they fill a chunk, linearized
        from where they were formed (add's flush of them, the same call, without the copy)."""
        t, x, u = (np.ascontiguousarray(a, dtype=np.float64) for a in (t, x, u))
        K = t.size
        raw, prev, prev_p, row_p, right, dt_min, dt_max, every, count, count_p = self._pairs_buffers(K)
        if last is not None:
            prev[0], prev[1:11], prev[11:] = last[0], last[1], last[2]
        it, vp = self._it, ctypes.c_void_p
        count.value = self._count
        n = self.m.raw_pairs_driver(it(K), vp(t.ctypes.data), vp(x.ctypes.data), vp(u.ctypes.data),
                                    prev_p if last is not None else vp(None), right[md], dt_min, dt_max,
                                    every, count_p, row_p, raw.ptr)
        self._count = int(count.value)
        if not n:
            return
        if alone and not self._pend and n >= self.chunk:
            self._store_and_linearize(raw, n)
            return
        self._pend.append(raw.rows[:n].copy())
        self._pend_n += n

    def _pairs_buffers(self, K):
        """The raw rows' buffer for K measurements and gbmpc_raw_pairs' arguments that do not change
        between calls (built again only for a longer block)."""
        c = self._pairs_call
        if c is None or c[0].rows.shape[0] < K:
            raw, prev = _Raw(np.empty((max(K, 64), RAW.size))), np.empty(16)
            it, vp, f64 = self._it, ctypes.c_void_p, ctypes.c_double
            count = it(0)
            c = self._pairs_call = (raw, prev, vp(prev.ctypes.data), vp(self._row_offsets.ctypes.data),
                                    {"L": f64(0.0), "R": f64(1.0)}, f64(DT_MIN), f64(DT_MAX), it(self.every),
                                    count, ctypes.byref(count))
        return c

    def _add_block_in_c(self, t, x, u, md) -> None:
        """add of one block of rows in form (_in_form) with nothing pending or queued: what add and
        _add_block do (the pairs, and the samples into the window and linearized when they fill a
        chunk, else kept pending), in one C call (codegen/batch.c gbmpc_estimator_block): the same
        numbers in the same order."""
        K = t.size
        if K == 0:
            return
        e, has, right = self.block_start(K, md)
        n = self.m.estimator_block_driver(e, self._it(K), ctypes.c_void_p(t.ctypes.data),
                                          ctypes.c_void_p(x.ctypes.data), ctypes.c_void_p(u.ctypes.data),
                                          ctypes.c_int(has), right)
        self.block_end(n, t[K - 1], x[K - 1], u[K - 1], md)

    def block_start(self, K: int, md: str, worker=None):
        """gbmpc_estimator_block's arguments for a block of K rows of mode md (add's C path, and the
        simulator's chunk, codegen/batch.c gbmpc_chunk, which makes the call itself): None when add
        would not take that path (something pending or queued), else (the gbmpc_estimator_t
        reference, has_last, right as a ctypes double). block_end must follow the call. worker: the
        thread gbmpc_chunk queues the linearizations to (runtime/sim/worker.py), None: in line."""
        if self._jobs or self._nt or self._pend or K == 0:
            return None
        last = self._last
        _, prev, _, _, _, _, _, _, count, _ = self._pairs_buffers(K)
        has = last is not None and last[3] == md
        if has:
            prev[0], prev[1:11], prev[11:] = last[0], last[1], last[2]
        e = self._block_call(K)
        self._block[3].worker = worker
        if worker is not None:
            self._in_flight = worker
        st = self._win
        st[0], st[1], st[2], st[3] = self._head, self._n, self._n_samples, self._rr
        st[5], st[6] = self.refresh, self.chunk   # read at every call, as the general path does
        count.value = self._count
        return e, has, self._pairs_call[4][md]

    def block_end(self, n: int, t_last, x_last, u_last, md: str) -> None:
        """After block_start's call: its result n and the block's last row (t, x (10,), u (5,))."""
        self._last = (t_last, x_last.copy(), u_last.copy(), md)
        self._count = int(self._pairs_call[8].value)
        self._head, self._n, self._n_samples, self._rr = self._win[:4].tolist()
        self._window.used = self._n
        if n < 0:
            raise EvaluationError(f"normal_rows: the evaluation of slot {int(self._slots[-n - 1])} failed")
        if 0 < n < self.chunk:   # too few for a chunk: pending, as _add_block leaves them
            self._pend.append(self._pairs_call[0].rows[:n].copy())
            self._pend_n += n

    def _block_call(self, K):
        """gbmpc_estimator_block's arguments (a gbmpc_estimator_t) for a block of K rows, bound to the
        current estimate: built again when the slot buffer, the raw rows or the binding change."""
        need = (self.refresh + 1) * min(K, self.window)
        if self._slots.size < need:   # as _advance grows it
            self._slots = np.zeros(2 * need, dtype=self._it_np)
            self._calls = None
        c = self._calls
        if c is None or c["theta"] is not self.theta:
            c = self._bind()
        pairs = self._pairs_call
        b = self._block
        if b is not None and b[0] is c and b[1] is pairs:
            return b[2]
        self._wait()   # the queue points at the struct this one replaces
        raw, _, prev_p, row_p, _, dt_min, dt_max, every, count, _ = pairs
        row, slots, md, qva, u, ptrs, m, HBi, sqi, HB, scratch, iw, w = c["args"]
        e = _estimator_struct(self._it)(
            last=prev_p.value, dt_min=dt_min.value, dt_max=dt_max.value, every=every.value,
            count=ctypes.addressof(count), row=row_p.value, raw=raw.ptr.value, state=self._win.ctypes.data,
            f=ctypes.addressof(c["fn"]), slots=slots.value, md=md.value, qva=qva.value, u=u.value,
            shared=ctypes.addressof(ptrs), m=m.value, store=HBi.value, sq_store=sqi.value, HB=HB.value,
            scratch=scratch.value, iw=iw.value, w=w.value)
        self._block = (c, pairs, ctypes.byref(e), e)
        return self._block[2]

    def flush(self) -> None:
        """Linearize the pending samples (and re-linearize `refresh` stored ones per new one)."""
        self.finish()
        if not self._pend:   # only observe's rows (Controller.step's case): read in place, no copy
            n, self._nt = self._nt, 0
            self._store_and_linearize(self._rows, n)
            return
        self._drain()
        self._store_and_linearize(self._take_pending())

    def _drain(self) -> None:
        if self._nt:
            self._pend.append(self._rows.rows[:self._nt].copy())
            self._pend_n += self._nt
            self._nt = 0

    def _take_pending(self):
        """The pending raw rows as one _Raw (None when nothing is pending)."""
        pend, self._pend, self._pend_n = self._pend, [], 0
        if not pend:
            return None
        return _Raw(pend[0] if len(pend) == 1 else np.concatenate(pend))

    # ---- a linearization queued and run between ticks (spread) -----------------------------------
    def _start_job(self) -> None:
        """observe's chunk is complete: its linearization joins the queue (the jobs run in order, so
        each sees the window as it would at once); the rows it reads are its own until it has run."""
        raw, n = self._rows, self._nt
        self._rows = self._free.pop() if self._free else _Raw(np.zeros(raw.rows.shape))
        self._nt = 0
        if self._pend:   # what add left pending goes first, as in flush
            self._pend.append(raw.rows[:n].copy())
            self._pend_n += n
            self._free.append(raw)
            self._jobs.append(functools.partial(self._store_and_linearize, self._take_pending()))
        else:
            self._jobs.append(functools.partial(self._rows_job, raw, n))

    def _rows_job(self, raw, n):
        self._store_and_linearize(raw, n)
        self._free.append(raw)

    def work(self, budget: float) -> bool:
        """Run queued linearizations until `budget` seconds have passed (at least one). True when
        none is left."""
        jobs = self._jobs
        if not jobs:
            return True
        clock = time.perf_counter
        end = clock() + budget
        while jobs:
            job = jobs.popleft()
            job()
            if clock() >= end:
                break
        return not jobs

    def finish(self) -> None:
        """Run the queued linearizations (before anything reads or changes the sums)."""
        self._wait()
        jobs = self._jobs
        while jobs:
            jobs.popleft()()

    def _wait(self) -> None:
        """Wait for the linearizations the simulator's chunks queued to a thread (block_start's
        worker, codegen/batch.c gbmpc_worker_wait): before anything reads or changes the window, the
        sums or the shared inputs, or the struct the queue points at goes."""
        self.release()
        if self._failed:
            rc, self._failed = self._failed, 0
            raise EvaluationError(f"normal_rows: evaluation {rc - 1} of a queued block failed")

    def release(self) -> None:
        """The simulator's run ends (or stops on an error): wait for the thread's queue without raising;
        a failure it reports is raised by the next finish."""
        w = self._in_flight
        if w is not None:
            self._in_flight = None
            self._failed = self._failed or self.m.worker_wait_driver(w)

    # ---- the window and the linearization --------------------------------------------------------
    def _store_and_linearize(self, raw, n=None) -> None:
        """The first n (default all) raw rows of `raw` as new samples into the window, then the new
        samples and the round robin's linearized at the current estimate, in one C call
        (codegen/batch.c gbmpc_normal_update: it forms each sample from its raw row)."""
        if raw is None:
            return
        S = raw.rows.shape[0] if n is None else n
        if S == 0:
            return
        W, h = self.window, self._head
        first = 0
        if S > W:   # only the last W fit
            first, S = S - W, W
        slots = range(h, h + S) if h + S <= W else (h + np.arange(S)) % W
        count = self._advance(S, slots)
        self._update(S, raw.ptr if first == 0 else ctypes.c_void_p(raw.rows[first:].ctypes.data), count)

    def _update(self, n_new, raw_ptr, count) -> None:
        """The C call: the first n_new slots of the slot buffer receive the raw rows at raw_ptr, then
        all `count` slots are linearized at the current estimate."""
        self._wait()
        c = self._calls
        if c is None or c["theta"] is not self.theta:   # estimate() replaces theta, never changes it in place
            c = self._bind()
        it = self._it
        rc = self.m.normal_update_driver(c["fn"], it(n_new), raw_ptr, it(count), *c["args"])
        if rc:
            raise EvaluationError(f"normal_rows: the evaluation of slot {int(self._slots[rc - 1])} failed")

    def _advance(self, S, slots) -> int:
        """The window's counters after S samples went into `slots` (a range or an array of slots); the
        slots to linearize (the new ones, then the round robin's) written to the slot buffer: their
        count."""
        W = self.window
        self._head = int((self._head + S) % W)
        self._n = self._window.used = min(self._n + S, W)
        self._n_samples += S
        # Round robin over the stored samples (a slot just written may come again: harmless).
        nre = min(self.refresh * S, self._n)
        rr, n = self._rr, self._n
        self._rr = int((rr + nre) % n)
        if S + nre > self._slots.size:
            self._slots = np.zeros(2 * (S + nre), dtype=self._it_np)
            self._calls = None   # the C call's pointer to the buffer
        buf, ar = self._slots, self._arange
        buf[:S] = ar[slots.start:slots.stop] if isinstance(slots, range) else slots
        if rr + nre <= n:
            buf[S:S + nre] = ar[rr:rr + nre]
        else:
            buf[S:S + n - rr] = ar[rr:n]
            buf[S + n - rr:S + nre] = ar[:rr + nre - n]
        return S + nre

    def _bind(self) -> dict:
        """The C call's arguments for the current estimate: the shared inputs (p, dp, theta, scale)
        written once per estimate, pointers to the slots, the window and the sums (arrays that never
        move; a larger slot buffer binds again)."""
        self._wait()   # a queued linearization reads the shared inputs
        c = self._calls
        if c is None:
            m, it, vp = self.m, self._it, ctypes.c_void_p
            fns = [m.function(n) for n in ("normal_rows_L", "normal_rows_R")]
            k = self.idx.size
            shared = [np.zeros(self.nominal.size), np.zeros(k), np.zeros(k), np.full(1, self.scale)]
            ptrs = (vp * 4)(*[a.ctypes.data for a in shared])
            scratch = np.zeros(2 * k * (k + 1) + 1)
            row = self._row_offsets
            iw = np.zeros(max(max(f._sz_iw for f in fns), 1), dtype=self._it_np)
            w = np.zeros(max(max(f._sz_w for f in fns), 1))
            c = self._calls = dict(
                fn=(vp * 2)(*[f.address for f in fns]), shared=shared, keep=(ptrs, scratch, iw, w),
                args=(vp(row.ctypes.data), vp(self._slots.ctypes.data), vp(self._md.ctypes.data), vp(self._qva.ctypes.data),
                      vp(self._u.ctypes.data), ptrs, it(k), vp(self._HBi.ctypes.data),
                      vp(self._sqi.ctypes.data), vp(self._HB.ctypes.data), vp(scratch.ctypes.data),
                      vp(iw.ctypes.data), vp(w.ctypes.data)),
                theta=None)
        p, dp, th, _ = c["shared"]
        p[...], dp[...], th[...] = self.params(), self.nominal[self.idx], self.theta
        c["theta"] = self.theta
        return c


class _Window:
    """An estimator's window arrays (W samples, n estimated entries), all zero when taken. An
    estimator gone gives them back (weakref.finalize): its first `used` slots are zeroed and they
    wait in _WINDOWS for the next estimator of that size. The simulator waits for the estimator
    thread's queue before a run ends (Estimator.release), so nothing writes them once they are back."""
    __slots__ = ("qva", "u", "md", "HBi", "sqi", "used")

    def __init__(self, W: int, n: int):
        self.qva, self.u, self.md = np.zeros((W, 15)), np.zeros((W, 5)), np.zeros(W, dtype=np.int8)
        self.HBi, self.sqi = np.zeros((W, n, n + 1)), np.zeros(W)
        self.used = 0

    @staticmethod
    def take(W: int, n: int) -> "_Window":
        return _WINDOWS.take((W, n), lambda: _Window(W, n))

    @staticmethod
    def give_back(win: "_Window") -> None:
        k = win.used
        for a in (win.qva, win.u, win.md, win.HBi, win.sqi):
            a[:k] = 0
        win.used = 0
        _WINDOWS.give_back((win.sqi.size, win.HBi.shape[1]), win)


_WINDOWS = Pool(2)   # (window, estimated entries) -> windows no estimator holds


_F64 = np.dtype(np.float64)


def _in_form(t, x, u) -> bool:
    """Rows as the simulator's log hands them over: C-contiguous float64 t (K,), x (K, 10), u (K, 5)."""
    return (type(t) is np.ndarray and type(x) is np.ndarray and type(u) is np.ndarray
            and t.dtype is _F64 and x.dtype is _F64 and u.dtype is _F64 and t.ndim == 1
            and x.shape == (t.size, 10) and u.shape == (t.size, 5)
            and t.flags.c_contiguous and x.flags.c_contiguous and u.flags.c_contiguous)


@functools.lru_cache(maxsize=None)
def _estimator_struct(int_t):
    """codegen/batch.c's gbmpc_estimator_t for the library's casadi_int type."""
    vp, f64 = ctypes.c_void_p, ctypes.c_double
    fields = [("last", vp), ("dt_min", f64), ("dt_max", f64), ("every", int_t), ("count", vp), ("row", vp),
              ("raw", vp), ("state", vp), ("f", vp), ("slots", vp), ("md", vp), ("qva", vp), ("u", vp),
              ("shared", vp), ("m", int_t), ("store", vp), ("sq_store", vp), ("HB", vp), ("scratch", vp),
              ("iw", vp), ("w", vp), ("worker", vp)]
    return type("gbmpc_estimator_t", (ctypes.Structure,), {"_fields_": fields})


class _RawLayout:
    """A raw sample row (contract.layouts.ESTIMATOR_ROW) as slices and offsets by name."""

    def __init__(self):
        off = layouts.estimator_row_offsets()
        width = dict(layouts.ESTIMATOR_ROW)
        for name in width:
            setattr(self, name, off[name] if width[name] == 1 else slice(off[name], off[name] + width[name]))
        self.size = off["size"]
        self.offsets = np.array([off[n] for n in width] + [off["size"]])


RAW = _RawLayout()
_X0, _X1, _U, _DT, _MODE = RAW.x0, RAW.x1, RAW.u, RAW.dt, RAW.mode   # measure's, without the lookups


class _Raw:
    """Raw sample rows and the address the C call reads them at (taken once per buffer)."""
    __slots__ = ("rows", "ptr")

    def __init__(self, rows):
        self.rows = np.ascontiguousarray(rows, dtype=np.float64)
        self.ptr = ctypes.c_void_p(self.rows.ctypes.data)


__all__ = ["Estimator", "estimated_names", "PRIOR"]
