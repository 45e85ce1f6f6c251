"""The simulator's hot loop: n control ticks of tick_<mode> chained in one C call.

codegen/batch.c's gbmpc_map evaluates a function n times with strided inputs and outputs, in order. With
the state input at column k of one buffer and the state output at column k + 1 of the same buffer,
call k reads what call k - 1 wrote: an accumulating loop, no padding, any n. Python fills the per-tick
inputs (segment times, tick lengths, noise) and reads the outputs as numpy views. gbmpc_ticks is the
same loop that also writes the ticks' times and checks each row as it comes (run_checked); the
simulator's chunk is gbmpc_chunk (run_chunk), which adds the estimator's block, the region check at
the chunk's end and the chunks after checks that pass, and the impact inside a tick is located by
gbmpc_locate on that tick's inputs (locate). With a Handover the chunk's call also makes the
controller's arrivals at ordinary targets and its planned landings, going on in the other stance's
loop after a landing (both loops bound to the same rows), each side's compiled calls in a Stance.
A caller that keeps the rows (the simulator's log) binds its own arrays (bind): the ticks then write
their states and the outputs in BOUND there, and nothing is copied afterwards.
"""
from __future__ import annotations

import ctypes
import functools
import math
from typing import Optional

import numpy as np

from contract.layouts import IMPACT_MARGINS, SEGMENT_INPUTS, STANCE_MARGINS, TICK_INPUTS, TICK_OUTPUTS

from ..core.errors import EvaluationError
from ..core.modes import Mode, stance_legs
from ..core.pool import Pool

PER_TICK = ("t", "dt", "hold", "w")   # inputs that change every tick; the others hold for a segment
STATE, STATE_NEXT = "x", "x_next"     # the state input and the output chained into it
CHECKED = ("x_next", "u", "margins", "clearance_next", "hip_height_next")   # what run_checked reads
CHECKED_MARGINS = ("lambda_y", "toe_margin", "heel_margin", "friction_ratio")
BOUND = ("u", "lam", "margins", "feet")   # the outputs bind() sends to a caller's rows


class TickLoop:
    """Chained ticks of one mode. Not thread-safe (it owns its buffers): a run takes its loops with
    `take` and hands them back with `give_back`, so the next run on the model reuses their buffers."""

    def __init__(self, model, mode: str, capacity: int = 1024, variant: str = ""):
        # variant: a specialized tick (contract.layouts.law_variant of the controller's feedback).
        self.key = (mode, variant)
        self._locate_driver = model.locate_driver   # not the model: the pool's keys are weak
        self.f = model.function("tick_" + variant + mode)
        if self.f.in_names != TICK_INPUTS or self.f.out_names != TICK_OUTPUTS:
            raise EvaluationError(f"tick_{mode} has inputs {self.f.in_names}, outputs {self.f.out_names}; "
                                  "this runtime expects contract.layouts' TICK_INPUTS/TICK_OUTPUTS")
        # Sizes from the manifest's shapes, by name (a scalar has shape ()).
        self.in_size = {n: int(np.prod(s)) for n, s in zip(self.f.in_names, self.f.in_shapes)}
        self.out_size = {n: int(np.prod(s)) for n, s in zip(self.f.out_names, self.f.out_shapes)}
        self.nx = self.in_size[STATE]
        self._driver, self._int_t = model.map_driver
        self._ticks = model.ticks_driver
        self._chunk = model.chunk_driver
        it = self._int_t
        self._col = (it * len(CHECKED))(*(self.f.out_names.index(n) for n in CHECKED))
        self._mi = (it * len(CHECKED_MARGINS))(*(getattr(STANCE_MARGINS, n) for n in CHECKED_MARGINS))
        self._sizes = tuple(it(self.out_size[n]) for n in CHECKED[:3])
        self._iw, self._w = self.f._iw_p, self.f._w_p
        self._fixed = {n: np.zeros(k) for n, k in self.in_size.items() if n not in PER_TICK and n != STATE}
        # seg: the tick's work on the segment's inputs, computed where they are written (set_segment,
        # set_inputs; in C, a hand-over: gbmpc_stance_t's segment)
        seg = model.function("segment_" + variant + mode)
        if seg.in_names != SEGMENT_INPUTS or set(self._fixed) != {*SEGMENT_INPUTS, "seg"}:
            raise EvaluationError(f"{seg.name} has inputs {seg.in_names} and tick_{variant}{mode} holds "
                                  f"{sorted(self._fixed)}; this runtime expects contract.layouts' "
                                  "SEGMENT_INPUTS: rebuild the library with `make codegen`")
        self._segment = seg.on_buffers(**self._fixed)
        self._ix_state, self._ix_next = self.f.in_names.index(STATE), self.f.out_names.index(STATE_NEXT)
        self._ix_bound = tuple(self.f.out_names.index(n) for n in BOUND)
        self._bound = None   # (arrays, rows, x's base address, the outputs' base addresses) from bind()
        self._times = None   # the t column's base address (bind)
        self._alloc(capacity)

    def _alloc(self, capacity: int):
        self.capacity = capacity
        n, nx = capacity, self.nx
        self.S = np.zeros((n + 1, nx))                      # states: row k is tick k's start
        self.per = {nm: np.zeros((n, self.in_size[nm]) if self.in_size[nm] > 1 else n) for nm in PER_TICK}
        self.out = {nm: np.zeros((n, k)) for nm, k in self.out_size.items() if nm != STATE_NEXT}
        args, strides = [], []
        for nm in self.f.in_names:
            if nm == STATE:
                args.append(self.S.ctypes.data)
                strides.append(nx)
            elif nm in PER_TICK:
                args.append(self.per[nm].ctypes.data)
                strides.append(self.in_size[nm])
            else:
                args.append(self._fixed[nm].ctypes.data)
                strides.append(0)
        res, rstr = [], []
        for nm in self.f.out_names:
            # x_next of tick k is written where tick k + 1 reads its state: row k + 1 of S.
            res.append(self.S.ctypes.data + 8 * nx if nm == STATE_NEXT else self.out[nm].ctypes.data)
            rstr.append(self.out_size[nm])
        it = self._int_t
        self._arg = (ctypes.c_void_p * len(args))(*args)
        self._arg_s = (it * len(args))(*strides)
        self._res = (ctypes.c_void_p * len(res))(*res)
        self._res_s = (it * len(res))(*rstr)
        self._n_in, self._n_out = it(len(args)), it(len(res))
        self._fp = ctypes.c_void_p(self.f.address)
        vp = ctypes.c_void_p
        self._per_p = tuple(vp(self.per[nm].ctypes.data) for nm in ("t", "dt", "hold"))
        self._flagged = ctypes.c_int(0)
        # run_chunk's gbmpc_loop_t: run_checked's arguments that hold between calls
        self._loop = _loop_struct(it)(
            f=self.f.address, n_in=len(args), arg=ctypes.addressof(self._arg), arg_stride=ctypes.addressof(self._arg_s),
            n_out=len(res), res=ctypes.addressof(self._res), res_stride=ctypes.addressof(self._res_s),
            iw=self._iw.value, w=self._w.value, t=self.per["t"].ctypes.data, dt=self.per["dt"].ctypes.data,
            hold=self.per["hold"].ctypes.data, col=ctypes.addressof(self._col), nx=nx, nu=self.out_size["u"],
            nm=self.out_size["margins"], mi=ctypes.addressof(self._mi), flagged=ctypes.addressof(self._flagged))
        self._loop_ref = ctypes.byref(self._loop)
        self._sc = np.zeros(8)
        self._sc_p = ctypes.c_void_p(self._sc.ctypes.data)
        self._formed, self._checked = self._int_t(0), ctypes.c_int(-1)
        self._chunk_out = (ctypes.byref(self._formed), ctypes.byref(self._checked))
        self._sched = _schedule_struct(it)(capacity=capacity, w=self.per["w"].ctypes.data, nw=self.in_size["w"])
        for i, j in enumerate((self._ix_state, self._ix_next, *self._ix_bound)):
            self._sched.ix[i] = j
        self._sched_ref = ctypes.byref(self._sched)
        # locate(): one tick's inputs (tick k's rows, its length from _s) and outputs of its own
        self._s, self._b, self._x_out = np.zeros(1), ctypes.c_double(0.0), np.zeros(nx)
        self._one_out = {nm: np.zeros(k) for nm, k in self.out_size.items()}
        self._one_arg = (ctypes.c_void_p * len(args))(*args)
        self._one_arg[self.f.in_names.index("dt")] = self._s.ctypes.data
        self._one_res = (ctypes.c_void_p * len(res))(*(self._one_out[nm].ctypes.data for nm in self.f.out_names))
        self._one_rows = {nm: (self.f.in_names.index(nm), base, 8 * (nx if nm == STATE else self.in_size[nm]))
                          for nm, base in ((STATE, self.S.ctypes.data), ("t", self.per["t"].ctypes.data),
                                           ("hold", self.per["hold"].ctypes.data), ("w", self.per["w"].ctypes.data))}
        self._locate_col = (self._int_t * 3)(*(self.f.out_names.index(n) for n in ("margins", "clearance_next",
                                                                                    STATE_NEXT)))
        self._locate_args = (ctypes.c_void_p(self._s.ctypes.data), self._locate_col, it(STANCE_MARGINS.clearance),
                             it(nx), ctypes.c_void_p(self._x_out.ctypes.data), ctypes.byref(self._b))
        self._own = (self.S.ctypes.data, tuple(self.out[n].ctypes.data for n in BOUND))
        self._x_rows = (self.S, 0)   # the last run's states: (array, its first row) (locate, start_state)

    def handover(self, model, mode: str) -> "Handover":
        """This loop's Handover (made on first use; the loop is pooled across runs, and so is it)."""
        h = self.__dict__.get("_handover")
        if h is None:
            h = self._handover = Handover(model, self, mode)
        return h

    def stance(self, model, mode: str) -> "Stance":
        """This loop's Stance for a Handover (made on first use, pooled with the loop)."""
        st = self.__dict__.get("_stance")
        if st is None:
            st = self._stance = Stance(model, self, mode)
        return st

    def bind(self, x: np.ndarray, t: Optional[np.ndarray] = None, **outs: np.ndarray) -> None:
        """From now on run_checked writes into these arrays at the row it is given (`at`): x (rows,
        nx) the states (row at is the chunk's start, rows at + 1 .. at + n the ticks' ends) and each
        output of BOUND (rows, its size, CasADi's column-major order for a matrix), all C-contiguous
        float64; run_chunk also the rows' times into t (rows,). The loop keeps them alive until
        unbind()."""
        if t is not None and not (isinstance(t, np.ndarray) and t.dtype == np.float64 and t.flags.c_contiguous
                                  and t.ndim == 1 and t.shape[0] >= x.shape[0]):
            raise EvaluationError(f"bind: t must be a C-contiguous float64 array of at least {x.shape[0]} rows")
        if set(outs) != set(BOUND):
            raise EvaluationError(f"bind takes x and {', '.join(BOUND)}, got {', '.join(sorted(outs))}")
        arrays = dict(outs, x=x)
        rows = None
        for nm, a in arrays.items():
            size = self.nx if nm == STATE else self.out_size[nm]
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous and a.ndim == 2
                    and a.shape[1] == size):
                raise EvaluationError(f"bind: {nm} must be a C-contiguous float64 array of shape (rows, {size})")
            rows = a.shape[0] if rows is None else min(rows, a.shape[0])
        self._bound = (arrays, rows, x.ctypes.data, tuple(outs[n].ctypes.data for n in BOUND))
        self._times = None if t is None else t.ctypes.data

    def start_state(self, k: int) -> np.ndarray:
        """Tick k's start state in the last run (a view of the rows it wrote, bound or its own)."""
        rows, at = self._x_rows
        return rows[at + k]

    def unbind(self) -> None:
        """Back to the loop's own buffers (S, out), which run_checked then fills from row 0."""
        self._bound = self._times = None

    def _point(self, at: int, own: bool = False) -> None:
        """The state and BOUND pointers at row `at` of the bound arrays, or (unbound, or own) at row 0
        of the loop's own buffers."""
        nx = self.nx
        if own or self._bound is None:
            xb, bases, at = self._own[0], self._own[1], 0
            self._x_rows = (self.S, 0)
        else:
            arrays, _, xb, bases = self._bound
            self._x_rows = (arrays[STATE], at)
        self._arg[self._ix_state] = xb + 8 * nx * at
        self._res[self._ix_next] = xb + 8 * nx * (at + 1)
        for i, b, nm in zip(self._ix_bound, bases, BOUND):
            self._res[i] = b + 8 * self.out_size[nm] * at

    def reserve(self, n: int):
        if n > self.capacity:
            fixed = {k: v.copy() for k, v in self._fixed.items()}
            self._alloc(max(n, 2 * self.capacity))
            for k, v in fixed.items():
                self._fixed[k][...] = v

    def set_segment(self, **fixed):
        """The inputs that hold over the ticks (SEGMENT_INPUTS: xs, xf, h, fb, pc, pp, u_end), by name;
        then the segment's part of the tick (seg)."""
        if set(fixed) != set(SEGMENT_INPUTS):
            raise EvaluationError(f"set_segment takes {', '.join(sorted(SEGMENT_INPUTS))}, "
                                  f"got {', '.join(sorted(fixed))}")
        self.set_inputs(**fixed)

    def set_inputs(self, **fixed):
        """Some of set_segment's inputs, by name (the law's fb, pc, pp of a loop a call switches to)."""
        bad = sorted(set(fixed) - set(SEGMENT_INPUTS))
        if bad:
            raise EvaluationError(f"set_inputs takes some of {', '.join(sorted(SEGMENT_INPUTS))}, "
                                  f"got {', '.join(bad)}")
        for k, v in fixed.items():
            self._fixed[k][...] = v
        self._segment()

    def run(self, x, n: int) -> None:
        """Run ticks 0..n-1 from state x; per-tick inputs must be in self.per[...][:n] already.
        Afterwards S[k] is tick k's start state (S[n] the end) and out[...][k] its outputs (the loop's
        own buffers, bound or not)."""
        self._point(0, own=True)
        self.S[0] = x
        rc = self._driver(self._fp, self._int_t(n), self._n_in, self._arg, self._arg_s, self._n_out,
                          self._res, self._res_s, self._iw, self._w)
        if rc != 0:
            raise EvaluationError(f"{self.f.name}: tick {rc - 1} failed" if rc > 0
                                  else f"{self.f.name}: the batch driver refused the call ({rc})")

    def _start_at(self, who, x, n, at) -> None:
        """A run of n ticks on the bound arrays from row `at`: the rows checked, x written there, the
        pointers set."""
        arrays, rows = self._bound[:2]
        if not 0 <= at or at + n + 1 > rows:
            raise EvaluationError(f"{who}: rows {at}..{at + n} are outside the bound arrays ({rows} rows)")
        arrays[STATE][at] = x
        self._point(at)

    def run_checked(self, x, n: int, tau: float, step: float, last: Optional[float],
                    friction_limit: Optional[float], hip_min: float, at: int = 0) -> tuple:
        """run() of the simulator's chunk in one C call (codegen/batch.c gbmpc_ticks) that writes the
        ticks' times tau + step k and lengths (step; `last` for the last tick, None: step) into
        per["t"], per["dt"], per["hold"] (per["w"] must be filled), checks each tick's row as it
        comes and stops after the first flagged one: a state, torque or margin not finite, lambda_y
        <= 0, a toe or heel margin < 0, the friction ratio over friction_limit (None: no limit), the
        clearance at the tick's end <= 0 or the hip below hip_min. Returns (ticks run, whether the
        last of them is flagged). at: the first row in the bound arrays (bind); unbound, 0."""
        if self._bound is None:
            if at:
                raise EvaluationError("run_checked: a row offset needs bound arrays (bind)")
            self.S[0] = x
            self._point(0)
        else:
            self._start_at("run_checked", x, n, at)
        it, f64 = self._int_t, ctypes.c_double
        nx, nu, nm = self._sizes
        fl = -1.0 if friction_limit is None else friction_limit
        rc = self._ticks(self._fp, it(n), self._n_in, self._arg, self._arg_s, self._n_out, self._res, self._res_s,
                         self._iw, self._w, *self._per_p, f64(tau), f64(step), f64(-1.0 if last is None else last),
                         self._col, nx, nu, nm, self._mi, f64(fl), f64(hip_min), ctypes.byref(self._flagged))
        if rc < 0:
            raise EvaluationError(f"{self.f.name}: tick {-2 - rc} failed" if rc < -1
                                  else f"{self.f.name}: the batch driver refused the call ({rc})")
        return int(rc), bool(self._flagged.value)

    def run_chunk(self, x, n: int, tau: float, step: float, last: Optional[float],
                  friction_limit: Optional[float], hip_min: float, at: int, t0: float, seg_end: float,
                  est=None, has_last: bool = False, right: float = 0.0, check=None,
                  schedule: Optional[tuple] = None, noise: Optional[np.ndarray] = None,
                  handover: Optional["Handover"] = None) -> tuple:
        """run_checked on bound arrays with a t column (bind), and what follows the chunk in the same
        C call (codegen/batch.c gbmpc_chunk): the rows' times t0 + tau + step k into t; with `est`
        (a gbmpc_estimator_t reference, runtime/core/estimation.py Estimator.block_start) the
        estimator's block of the rows run (has_last, right as gbmpc_estimator_block takes them);
        with `check` (a gbmpc_check_t reference, runtime/core/replanning.py Replanner.bound_check)
        and every tick run unflagged, the region check at the chunk's end, seg_end - (the time after
        the chunk) left. Returns (ticks run, whether the last of them is flagged, the rows the
        estimator formed or its failure (gbmpc_estimator_block's result; None without est), the
        check: 1 within the region, 0 not, -1 not checked).

        schedule: (h, end_cap, check_end, period, max_time, next_check, late) of the segment (the
        simulator's, Simulator._chunk), with `check`: the call goes on with the chunks that follow
        while each one's check is due and passes (gbmpc_chunk's schedule; per["w"] must be zero up
        to the capacity, or `noise` (rows, nw) holds the noise rows drawn ahead, the first chunk's
        first, C-contiguous float64). The return then describes the last chunk run, and `chunked`
        its start (rows before it), the checks passed and the controller's next check time after
        them, whether nothing ran after the last of them, and the noise rows the chunks took.
        handover (a prepared Handover, with a schedule and no check): the call also makes the
        controller's hand-overs at ordinary targets and its planned landings and runs each next
        segment's first chunk (gbmpc_handovers); Handover.arrivals says which. The return then
        describes the last chunk, which Handover.last_loop ran (the other stance's loop after a
        landing: bound to the same arrays)."""
        b = self._bound
        if b is None or self._times is None:
            raise EvaluationError("run_chunk: bind the arrays and a t column first")
        self._start_at("run_chunk", x, n, at)
        self._sc[:] = (tau, step, -1.0 if last is None else last, -1.0 if friction_limit is None else friction_limit,
                       hip_min, t0, seg_end, right)
        vp, nx = ctypes.c_void_p, self.nx
        S = None
        if schedule is not None:
            S, sc = self._sched_ref, self._sched
            sc.h, sc.end_cap, sc.check_end, sc.period, sc.max_time, sc.tc, sc.late = schedule
            sc.rows = b[1] - at
            if noise is None:
                sc.noise, sc.noise_rows = None, 0
            else:
                sc.noise, sc.noise_rows = noise.ctypes.data, noise.shape[0]
            sc.handover = None if handover is None else handover.address
        rc = self._chunk(self._loop_ref, self._int_t(n), self._sc_p, vp(self._times + 8 * at),
                         vp(b[2] + 8 * nx * at), vp(b[3][0] + 8 * self.out_size["u"] * at), est,
                         ctypes.c_int(has_last), self._chunk_out[0], check, self._chunk_out[1], S)
        if rc < 0:
            raise EvaluationError(f"{self.f.name}: tick {-2 - rc} failed" if rc < -1
                                  else f"{self.f.name}: the batch driver refused the call ({rc})")
        last = self if handover is None else handover.last_loop   # the other stance's after a landing
        if S is not None:
            sc = self._sched
            self.chunked = (sc.done, sc.checks, sc.tc, bool(sc.passed), sc.drawn)
            if sc.done:
                last._x_rows = (b[0][STATE], at + sc.done)   # the last chunk's rows (locate)
        return int(rc), bool(last._flagged.value), (None if est is None else int(self._formed.value)), \
            int(self._checked.value)

    def locate(self, k: int, tol: float) -> tuple:
        """The impact inside tick k of the last run (its clearance at the end <= 0): the tick's
        length b in (0, dt[k]] at which the swing ankle reaches the ground, by Illinois root finding
        to `tol` in one C call (codegen/batch.c gbmpc_locate), the tick's state, time, torque hold
        and noise as the run had them. Returns (b, the state at the end of the shortened tick)."""
        arg = self._one_arg
        for i, base, size in self._one_rows.values():
            arg[i] = base + size * k
        rows, at = self._x_rows   # the state rows the last run read
        arg[self._ix_state] = rows.ctypes.data + 8 * self.nx * (at + k)
        s, col, ic, nx, x_out, b = self._locate_args
        rc = self._locate_driver(self._fp, arg, self._one_res, self._iw, self._w, s,
                                 ctypes.c_double(float(self.per["dt"][k])), col, ic, nx, ctypes.c_double(tol), x_out, b)
        if rc < 0:
            raise EvaluationError(f"{self.f.name}: an evaluation failed while locating the impact in tick {k}")
        return self._b.value, self._x_out.copy()


@functools.lru_cache(maxsize=None)
def _loop_struct(int_t):
    """codegen/batch.c's gbmpc_loop_t for the library's casadi_int type."""
    vp = ctypes.c_void_p
    fields = [("f", vp), ("n_in", int_t), ("arg", vp), ("arg_stride", vp), ("n_out", int_t), ("res", vp),
              ("res_stride", vp), ("iw", vp), ("w", vp), ("t", vp), ("dt", vp), ("hold", vp), ("col", vp),
              ("nx", int_t), ("nu", int_t), ("nm", int_t), ("mi", vp), ("flagged", vp)]
    return type("gbmpc_loop_t", (ctypes.Structure,), {"_fields_": fields})


@functools.lru_cache(maxsize=None)
def _schedule_struct(int_t):
    """codegen/batch.c's gbmpc_schedule_t for the library's casadi_int type."""
    f64 = ctypes.c_double
    fields = [("h", f64), ("end_cap", f64), ("check_end", f64), ("period", f64), ("max_time", f64), ("tc", f64),
              ("late", int_t), ("capacity", int_t), ("rows", int_t), ("ix", int_t * 6), ("w", ctypes.c_void_p),
              ("noise", ctypes.c_void_p), ("nw", int_t), ("noise_rows", int_t), ("done", int_t),
              ("checks", int_t), ("drawn", int_t), ("passed", ctypes.c_int), ("handover", ctypes.c_void_p)]
    return type("gbmpc_schedule_t", (ctypes.Structure,), {"_fields_": fields})


@functools.lru_cache(maxsize=None)
def _stance_struct(int_t):
    """codegen/batch.c's gbmpc_stance_t for the library's casadi_int type."""
    vp, n = ctypes.c_void_p, len(LANDING)
    fields = [("loop", vp), ("capacity", int_t), ("seg_xs", vp), ("seg_xf", vp), ("seg_h", vp), ("seg_u", vp),
              ("seg", vp), ("nseg", int_t), ("segment", vp), ("seg_new", vp),
              ("final", vp), ("f_xs", vp), ("f_xf", vp), ("f_h", vp), ("f_u", vp), ("nu_end", int_t),
              ("fn", vp * n), ("q_in", vp * n), ("v_in", vp * n), ("u_in", vp * n), ("out", vp * n),
              ("n_out", int_t * n), ("one_res", vp), ("s", vp), ("locate_col", vp), ("dt_arg", int_t),
              ("clearance", int_t), ("x_out", vp)]
    return type("gbmpc_stance_t", (ctypes.Structure,), {"_fields_": fields})


@functools.lru_cache(maxsize=None)
def _handover_struct(int_t):
    """codegen/batch.c's gbmpc_handover_t for the library's casadi_int type."""
    f64, vp = ctypes.c_double, ctypes.c_void_p
    fields = [("next", vp), ("next_h", vp), ("impact", vp), ("mode", vp), ("dest", vp), ("wp", vp),
              ("stance", vp * 2), ("target", int_t), ("loop_mode", int_t), ("h", f64), ("late_limit", f64),
              ("full", int_t), ("max_arrivals", int_t), ("arrivals", int_t), ("arrival_t", vp),
              ("arrival_row", vp), ("arrival_kind", vp), ("source", int_t), ("rest_phase", int_t), ("rest", f64),
              ("settle", f64), ("rest_since", f64), ("phase_start", f64), ("landings", int_t), ("phases", vp),
              ("n_phases", int_t), ("phase", int_t), ("impacts", int_t), ("ground_tol", f64), ("root_tol", f64),
              ("impulse_y", int_t), ("lift_off", int_t)]
    return type("gbmpc_handover_t", (ctypes.Structure,), {"_fields_": fields})


@functools.lru_cache(maxsize=None)
def _phase_struct(int_t):
    """codegen/batch.c's gbmpc_phase_t for the library's casadi_int type."""
    f64, vp = ctypes.c_double, ctypes.c_void_p
    fields = [("next", vp), ("next_h", vp), ("strides", int_t), ("rest", f64), ("settle", f64)]
    return type("gbmpc_phase_t", (ctypes.Structure,), {"_fields_": fields})


# A landing's compiled calls in the call (Simulator._impact's, in its order): the function (its
# stance's name, or its impact event's), the inputs the call writes, the output it reads and the
# tick output whose row that fills (None: read, not logged).
LANDING = (("forward_{mode}", ("q", "v", "u"), "lam", "lam"),
           ("stance_margins_{mode}", ("q", "v", "u"), "margins", "margins"),
           ("feet", ("q",), "feet", "feet"),
           ("impact_margins_{event}", ("q", "v"), "margins", None),
           ("impact_{event}", ("q", "v"), "v_plus", None))


class Stance:
    """One stance mode's side of a Handover (codegen/batch.c gbmpc_stance_t): its tick loop, its
    final torque (final_torque_<mode>, the controller's parameters bound) and a landing's calls in
    this stance (LANDING, the plant's parameters bound), and the loop's scratch for locating an
    impact. Made once per tick loop and pooled with it; `refresh` before each call."""

    def __init__(self, model, tick_loop: TickLoop, mode: str):
        it = tick_loop._int_t
        self.tick_loop = tick_loop
        self.leg = Mode(mode).leg
        self._final = model.function("final_torque_" + mode).bind("xs", "xf", "h")
        closure, f_ins, f_outs = self._final.for_c()
        self.s = s = _stance_struct(it)(final=closure, f_xs=f_ins["xs"].ctypes.data, f_xf=f_ins["xf"].ctypes.data,
                                        f_h=f_ins["h"].ctypes.data, f_u=f_outs[0].ctypes.data, nu_end=f_outs[0].size)
        event = Mode(mode).event
        self._landing = []
        for j, (name, free, out, logged) in enumerate(LANDING):
            f = model.function(name.format(mode=mode, event=event))
            call = f.bind(*free)
            closure, ins, outs = call.for_c()
            o = outs[f.out_names.index(out)]
            if logged is not None and o.size != tick_loop.out_size[logged]:
                raise EvaluationError(f"{f.name}'s {out} has {o.size} entries; the tick's {logged} has "
                                      f"{tick_loop.out_size[logged]}: rebuild the library with `make codegen`")
            s.fn[j], s.out[j], s.n_out[j] = closure, o.ctypes.data, o.size
            s.q_in[j] = ins["q"].ctypes.data
            s.v_in[j] = ins["v"].ctypes.data if "v" in ins and "v" in free else None
            s.u_in[j] = ins["u"].ctypes.data if "u" in ins and "u" in free else None
            self._landing.append(call)
        fixed = tick_loop._fixed
        s.seg_xs, s.seg_xf, s.seg_h, s.seg_u = (fixed[n].ctypes.data for n in ("xs", "xf", "h", "u_end"))
        # A new segment's seg, from the final torque's inputs and output, before the call commits to it
        self._seg_new = np.zeros(fixed["seg"].size)
        self._segment = model.function("segment_" + tick_loop.key[1] + mode).on_buffers(
            xs=f_ins["xs"], xf=f_ins["xf"], h=f_ins["h"], u_end=f_outs[0], fb=fixed["fb"], pc=fixed["pc"],
            pp=fixed["pp"], seg=self._seg_new)
        s.seg, s.nseg = fixed["seg"].ctypes.data, fixed["seg"].size
        s.segment, s.seg_new = self._segment.address, self._seg_new.ctypes.data
        s.dt_arg, s.clearance = tick_loop.f.in_names.index("dt"), STANCE_MARGINS.clearance
        self.address = ctypes.addressof(s)
        self._params = self._plant = self._struct = None

    def refresh(self, params: np.ndarray, plant: np.ndarray) -> None:
        """The loop's buffers as they are now (they move when it grows), the controller's parameters
        for the final torque and the plant's for the landing's calls."""
        lp = self.tick_loop
        if self._struct is not lp._loop:   # a new allocation: its loop struct and scratch
            s = self.s
            s.loop, s.capacity = ctypes.addressof(lp._loop), lp.capacity
            s.one_res, s.s = ctypes.addressof(lp._one_res), lp._s.ctypes.data
            s.locate_col, s.x_out = ctypes.addressof(lp._locate_col), lp._x_out.ctypes.data
            self._struct = lp._loop
        if self._params is not params:
            self._final.set(p=params)
            self._params = params
        if self._plant is not plant:
            for call in self._landing:
                call.set(p=plant)
            self._plant = plant


class Handover:
    """Controller.arrive and Controller.land inside a tick loop's chunk call (codegen/batch.c
    gbmpc_handovers): at an ordinary target the next segment from the arrival's state and time to the
    target of the active graph's edge, in its duration, its final torque from final_torque_<mode>
    (the controller's parameters); at a planned landing the landing's row, the impact and the segment
    from the waypoint after it on the other stance's loop; an impact edge's late stretch; and each
    new segment's first chunk, in the same C call. `prepare` loads the tables for a graph, waypoints
    and parameters; after a run_chunk `arrivals` gives the (time, row, kind) of each hand-over made,
    which the caller makes again in Python for its records (the same numbers: the same compiled calls
    on the same inputs)."""

    MAX_ARRIVALS = 64
    ARRIVAL, LANDING = 0, 1   # the kinds `arrivals` gives

    def __init__(self, model, tick_loop: TickLoop, mode: str):
        it = tick_loop._int_t
        self._int_np = np.dtype(it)
        self._t = np.zeros(self.MAX_ARRIVALS)
        self._rows = np.zeros(self.MAX_ARRIVALS, dtype=self._int_np)
        self._kinds = np.zeros(self.MAX_ARRIVALS, dtype=self._int_np)
        self._loop = tick_loop
        self.s = _handover_struct(it)(max_arrivals=self.MAX_ARRIVALS, arrival_t=self._t.ctypes.data,
                                      arrival_row=self._rows.ctypes.data, arrival_kind=self._kinds.ctypes.data,
                                      impulse_y=IMPACT_MARGINS.impulse_y, lift_off=IMPACT_MARGINS.lift_off_speed)
        self.address = ctypes.addressof(self.s)
        self._tables = {}      # (graph file's id, graph name) -> (graph file, (next, next_h, impact, mode, dest))
        self._for = None       # (graph file, graph name, waypoints, tables) the struct holds
        self._stances = (None, None)
        self._int_t = it
        self._phases_for = None   # (graph file, phases, their gbmpc_phase_t array, tables) the struct holds

    def _table(self, graphs, graph: str) -> tuple:
        """Graph `graph`'s tables (next, next_h) and the graph file's (impact, mode, dest), with
        their addresses: made once per graph file and graph."""
        key = (id(graphs), graph)
        tab = self._tables.get(key)
        if tab is not None and tab[0] is graphs:
            return tab[1]
        succ = np.asarray(graphs.graphs[graph].successor)
        E = graphs.edges
        has = succ >= 0
        nxt = np.where(has, np.asarray(E.target)[np.where(has, succ, 0)], -1).astype(self._int_np)
        nh = np.where(has, np.asarray(E.duration, dtype=np.float64)[np.where(has, succ, 0)], 0.0)
        after = np.asarray(graphs.after_impact)
        imp = (after >= 0).astype(self._int_np)
        legs = stance_legs(graphs.modes).astype(self._int_np)
        arrays = (nxt, np.ascontiguousarray(nh), imp, legs, after.astype(self._int_np))
        tab = (arrays, tuple(a.ctypes.data for a in arrays))   # the addresses with their arrays
        if len(self._tables) >= 16:
            self._tables.clear()
        self._tables[key] = (graphs, tab)
        return tab

    def prepare(self, graphs, graph: str, waypoints: np.ndarray, params: np.ndarray, target: int,
                mode_leg: int, late_limit: float, source: int = -1, rest: Optional[tuple] = None, *,
                h: float, stances: tuple, plant: np.ndarray, phases: tuple, phase: int, impacts: int,
                full: bool = True, landings: bool = False, tolerances: tuple = (0.0, 0.0)) -> None:
        """The tables of graph `graph` (the controller's active one) of graph file `graphs`, the
        controller's waypoints (n, nx) C-contiguous float64 and parameters, the segment's target,
        duration h and whether the chunk about to run reaches its end (full), the loop's stance leg
        and the late limit; the segment's source and, in a scenario's phase that rests, (rest,
        settle, rest_since or None, the phase's start) as Simulator._arrival keeps them. stances: the
        two legs' Stance (this loop's at mode_leg), plant: the plant's parameters; phases: the
        scenario's (scenario.Phase), the run in `phase` after `impacts` of its impacts; landings:
        whether the call makes landings and late stretches; tolerances: (the ground's, the impact
        time's) as Simulator's GROUND_TOL and ROOT_TOL."""
        s, held = self.s, self._for
        if held is None or held[0] is not graphs or held[1] != graph:
            tab = self._table(graphs, graph)
            s.next, s.next_h, s.impact, s.mode, s.dest = tab[1]
            held = self._for = (graphs, graph, None, tab)   # the tables stay alive with it
        if self._phases_for is None or self._phases_for[0] is not graphs or self._phases_for[1] is not phases:
            P = (_phase_struct(self._int_t) * len(phases))()
            tabs = []
            for i, ph in enumerate(phases):
                tab = self._table(graphs, ph.graph)
                tabs.append(tab)
                P[i].next, P[i].next_h = tab[1][:2]
                P[i].strides = -1 if ph.strides is None else int(ph.strides)
                P[i].rest, P[i].settle = (0.0 if ph.rest is None else float(ph.rest)), float(ph.settle)
            self._phases_for = (graphs, phases, P, tabs)   # the phases' tables stay alive with it
            s.phases, s.n_phases = ctypes.addressof(P), len(phases)
        if held[2] is not waypoints:
            if not (waypoints.flags.c_contiguous and waypoints.dtype == np.float64):
                raise EvaluationError("Handover: the waypoints must be a C-contiguous float64 array")
            s.wp = waypoints.ctypes.data
            self._for = (graphs, graph, waypoints, held[3])
        if stances[mode_leg].tick_loop is not self._loop:
            raise EvaluationError("Handover.prepare: stances[mode_leg] must be this loop's Stance")
        for st in stances:
            st.refresh(params, plant)
        if self._stances is not stances:
            s.stance[0], s.stance[1] = stances[0].address, stances[1].address
            self._stances = stances   # their structs stay alive with it
        s.target, s.full, s.loop_mode, s.late_limit, s.h = int(target), int(full), int(mode_leg), float(late_limit), float(h)
        s.source, s.arrivals, s.landings = int(source), 0, int(bool(landings))
        s.max_arrivals = min(self.MAX_ARRIVALS, self._t.size)   # (a test lowers it)
        s.phase, s.impacts = int(phase), int(impacts)
        s.ground_tol, s.root_tol = tolerances
        if rest is None:
            s.rest_phase = 0
        else:
            s.rest_phase = 1
            s.rest, s.settle, since, s.phase_start = rest
            s.rest_since = math.nan if since is None else since

    @property
    def arrivals(self) -> tuple:
        """The hand-overs the last chunk call made: (times, rows from its first row, kinds: ARRIVAL,
        or LANDING with the row of the landing's state before the impact)."""
        k = self.s.arrivals
        return self._t[:k], self._rows[:k], self._kinds[:k]

    @property
    def last_loop(self) -> TickLoop:
        """The tick loop that ran the last chunk of the last call (the other stance's after a landing)."""
        return self._stances[self.s.loop_mode].tick_loop


KEEP = 2   # free loops kept per model, mode and variant
_LOOPS = Pool(KEEP)   # model -> (mode, variant) -> loops no run holds


def take(model, mode: str, variant: str = "") -> TickLoop:
    """A TickLoop of `model` for this mode and variant: one an earlier run gave back, else a new one.
    Every input a run reads is written by the run (the segment's by set_segment, the ticks' before
    each call), so a loop carries nothing from one run into the next."""
    return _LOOPS.take((mode, variant), lambda: TickLoop(model, mode, variant=variant), owner=model)


def give_back(model, loop: TickLoop) -> None:
    """The run holding `loop` is over: the next take() of its kind may have it."""
    loop.unbind()   # the run's arrays are its own
    _LOOPS.give_back(loop.key, loop, owner=model)
