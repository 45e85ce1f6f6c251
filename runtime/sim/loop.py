"""The simulator's hot loop: n control ticks of tick_<mode> chained in one C call.

codegen/batch.c's gbmpc_map evaluates a function n times with strided inputs and outputs, in order. With
the state input at column k of one buffer and the state output at column k + 1 of the same buffer,
call k reads what call k - 1 wrote: an accumulating loop, no padding, any n. Python fills the per-tick
inputs (segment times, tick lengths, noise) and reads the outputs as numpy views. The simulator's
chunk is gbmpc_ticks, the same loop that also writes the ticks' times and checks each row as it comes
(run_checked), and the impact inside a tick is located by gbmpc_locate on that tick's inputs (locate).
"""
from __future__ import annotations

import ctypes
import weakref
from typing import Optional

import numpy as np

from contract.layouts import STANCE_MARGINS, TICK_INPUTS, TICK_OUTPUTS

from ..core.errors import EvaluationError

PER_TICK = ("t", "dt", "hold", "w")   # inputs that change every tick; the others hold for a segment
STATE, STATE_NEXT = "x", "x_next"     # the state input and the output chained into it
CHECKED = ("x_next", "u", "margins", "clearance_next", "hip_height_next")   # what run_checked reads
CHECKED_MARGINS = ("lambda_y", "toe_margin", "heel_margin", "friction_ratio")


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
        it = self._int_t
        self._col = (it * len(CHECKED))(*(self.f.out_names.index(n) for n in CHECKED))
        self._mi = (it * len(CHECKED_MARGINS))(*(getattr(STANCE_MARGINS, n) for n in CHECKED_MARGINS))
        self._sizes = tuple(it(self.out_size[n]) for n in CHECKED[:3])
        self._iw, self._w = self.f._iw_p, self.f._w_p
        self._fixed = {n: np.zeros(k) for n, k in self.in_size.items() if n not in PER_TICK and n != STATE}
        self._alloc(capacity)

    def _alloc(self, capacity: int):
        self.capacity = capacity
        n, nx = capacity, self.nx
        self.S = np.zeros((n + 1, nx))                      # states: row k is tick k's start
        self.per = {nm: np.zeros((n, self.in_size[nm]) if self.in_size[nm] > 1 else n) for nm in PER_TICK}
        self.out = {nm: np.zeros((n, k)) for nm, k in self.out_size.items() if nm != STATE_NEXT}
        # out["feet"] per tick as (leg, coordinate): CasADi's (2, 2) is column-major
        self.feet = self.out["feet"].reshape(n, 2, 2).transpose(0, 2, 1)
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

    def reserve(self, n: int):
        if n > self.capacity:
            fixed = {k: v.copy() for k, v in self._fixed.items()}
            self._alloc(max(n, 2 * self.capacity))
            for k, v in fixed.items():
                self._fixed[k][...] = v

    def set_segment(self, **fixed):
        """The inputs that hold over the ticks (xs, xf, h, fb, pc, pp, u_end), by name."""
        if set(fixed) != set(self._fixed):
            raise EvaluationError(f"set_segment takes {', '.join(sorted(self._fixed))}, got {', '.join(sorted(fixed))}")
        for k, v in fixed.items():
            self._fixed[k][...] = v

    def run(self, x, n: int) -> None:
        """Run ticks 0..n-1 from state x; per-tick inputs must be in self.per[...][:n] already.
        Afterwards S[k] is tick k's start state (S[n] the end) and out[...][k] its outputs."""
        self.S[0] = x
        rc = self._driver(self._fp, self._int_t(n), self._n_in, self._arg, self._arg_s, self._n_out,
                          self._res, self._res_s, self._iw, self._w)
        if rc != 0:
            raise EvaluationError(f"{self.f.name}: tick {rc - 1} failed" if rc > 0
                                  else f"{self.f.name}: the batch driver refused the call ({rc})")

    def run_checked(self, x, n: int, tau: float, step: float, last: Optional[float],
                    friction_limit: Optional[float], hip_min: float) -> tuple:
        """run() of the simulator's chunk in one C call (codegen/batch.c gbmpc_ticks) that writes the
        ticks' times tau + step k and lengths (step; `last` for the last tick, None: step) into
        per["t"], per["dt"], per["hold"] (per["w"] must be filled), checks each tick's row as it
        comes and stops after the first flagged one: a state, torque or margin not finite, lambda_y
        <= 0, a toe or heel margin < 0, the friction ratio over friction_limit (None: no limit), the
        clearance at the tick's end <= 0 or the hip below hip_min. Returns (ticks run, whether the
        last of them is flagged)."""
        self.S[0] = x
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

    def locate(self, k: int, tol: float) -> tuple:
        """The impact inside tick k of the last run (its clearance at the end <= 0): the tick's
        length b in (0, dt[k]] at which the swing ankle reaches the ground, by Illinois root finding
        to `tol` in one C call (codegen/batch.c gbmpc_locate), the tick's state, time, torque hold
        and noise as the run had them. Returns (b, the state at the end of the shortened tick)."""
        arg = self._one_arg
        for i, base, size in self._one_rows.values():
            arg[i] = base + size * k
        it = self._int_t
        rc = self._locate_driver(self._fp, arg, self._one_res, self._iw, self._w,
                                 ctypes.c_void_p(self._s.ctypes.data), ctypes.c_double(float(self.per["dt"][k])),
                                 self._locate_col, it(STANCE_MARGINS.clearance), it(self.nx),
                                 ctypes.c_double(tol), ctypes.c_void_p(self._x_out.ctypes.data), ctypes.byref(self._b))
        if rc < 0:
            raise EvaluationError(f"{self.f.name}: an evaluation failed while locating the impact in tick {k}")
        return self._b.value, self._x_out.copy()


_FREE = weakref.WeakKeyDictionary()   # model -> {(mode, variant): [loops no run holds]}
KEEP = 2   # free loops kept per model, mode and variant


def take(model, mode: str, variant: str = "") -> TickLoop:
    """A TickLoop of `model` for this mode and variant: one an earlier run gave back, else a new one.
    Every input a run reads is written by the run (the segment's by set_segment, the ticks' before
    each call), so a loop carries nothing from one run into the next."""
    free = _FREE.get(model, {}).get((mode, variant))
    return free.pop() if free else TickLoop(model, mode, variant=variant)


def give_back(model, loop: TickLoop) -> None:
    """The run holding `loop` is over: the next take() of its kind may have it."""
    free = _FREE.setdefault(model, {}).setdefault(loop.key, [])
    if len(free) < KEEP and loop not in free:
        free.append(loop)
