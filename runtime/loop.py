"""The simulator's hot loop: n control ticks of tick_<mode> chained in one C call.

codegen/batch.c's gbmpc_map evaluates a function n times with strided inputs and outputs, in order. With
the state input at column k of one buffer and the state output at column k + 1 of the same buffer,
call k reads what call k - 1 wrote: an accumulating loop, no padding, any n. Python fills the per-tick
inputs (segment times, tick lengths, noise) and reads the outputs as numpy views.
"""
from __future__ import annotations

import ctypes

import numpy as np

from .errors import EvaluationError
from .model import FB_SIZE

# tick_<mode> inputs and outputs (model/closed_loop.py), in order, with their sizes.
INPUTS = (("x", 10), ("xs", 10), ("xf", 10), ("h", 1), ("t", 1), ("dt", 1), ("hold", 1), ("w", 5),
          ("fb", FB_SIZE), ("pc", None), ("pp", None))
OUTPUTS = (("x_next", 10), ("u", 5), ("lam", 2), ("margins", 6), ("clearance_next", 1), ("hip_height_next", 1))
PER_TICK = ("t", "dt", "hold", "w")


class TickLoop:
    """Chained ticks of one mode. Not thread-safe (it owns its buffers)."""

    def __init__(self, model, mode: str, capacity: int = 1024):
        self.f = model.function("tick_" + mode)
        names = tuple(n for n, _ in INPUTS)
        if self.f.in_names != names or self.f.out_names != tuple(n for n, _ in OUTPUTS):
            raise EvaluationError(f"tick_{mode} has inputs {self.f.in_names}, outputs {self.f.out_names}; "
                                  "this runtime expects another layout")
        self._driver, self._int_t = model.map_driver
        self.n_p = len(model.param_layout)
        self._iw, self._w = self.f._iw_p, self.f._w_p
        self._fixed = {n: np.zeros(s if s else self.n_p) for n, s in INPUTS if n not in PER_TICK and n != "x"}
        self._alloc(capacity)

    def _alloc(self, capacity: int):
        self.capacity = capacity
        n = capacity
        self.S = np.zeros((n + 1, 10))                      # states: row k is tick k's start
        self.per = {"t": np.zeros(n), "dt": np.zeros(n), "hold": np.zeros(n), "w": np.zeros((n, 5))}
        self.out = {nm: np.zeros((n, s)) for nm, s in OUTPUTS if nm != "x_next"}
        args, strides = [], []
        for nm, size in INPUTS:
            if nm == "x":
                args.append(self.S.ctypes.data)
                strides.append(10)
            elif nm in PER_TICK:
                args.append(self.per[nm].ctypes.data)
                strides.append(5 if nm == "w" else 1)
            else:
                args.append(self._fixed[nm].ctypes.data)
                strides.append(0)
        res, rstr = [], []
        for nm, size in OUTPUTS:
            res.append(self.S.ctypes.data + 80 if nm == "x_next" else self.out[nm].ctypes.data)
            rstr.append(size)
        it = self._int_t
        self._arg = (ctypes.c_void_p * len(args))(*args)
        self._arg_s = (it * len(args))(*strides)
        self._res = (ctypes.c_void_p * len(res))(*res)
        self._res_s = (it * len(res))(*rstr)
        self._n_in, self._n_out = it(len(args)), it(len(res))
        self._fp = ctypes.c_void_p(self.f.address)

    def reserve(self, n: int):
        if n > self.capacity:
            fixed = {k: v.copy() for k, v in self._fixed.items()}
            self._alloc(max(n, 2 * self.capacity))
            for k, v in fixed.items():
                self._fixed[k][...] = v

    def set_segment(self, xs, xf, h, fb, pc, pp):
        F = self._fixed
        F["xs"][...] = xs
        F["xf"][...] = xf
        F["h"][0] = h
        F["fb"][...] = fb
        F["pc"][...] = pc
        F["pp"][...] = pp

    def run(self, x, n: int) -> None:
        """Run ticks 0..n-1 from state x; per-tick inputs must be in self.per[...][:n] already.
        Afterwards S[k] is tick k's start state (S[n] the end) and out[...][k] its outputs."""
        self.S[0] = x
        rc = self._driver(self._fp, self._int_t(n), self._n_in, self._arg, self._arg_s, self._n_out,
                          self._res, self._res_s, self._iw, self._w)
        if rc != 0:
            raise EvaluationError(f"{self.f.name}: tick {rc - 1} failed" if rc > 0
                                  else f"{self.f.name}: the batch driver refused the call ({rc})")
