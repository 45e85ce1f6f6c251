"""The compiled model: build/libgbmpc.so loaded with ctypes, one fast wrapper per generated function.

Only numpy, ctypes and the standard library: the runtime uses codegen's product (the library and
its manifest), never casadi or the symbolic model.

Speed: each `CFunction` is created once with contiguous float64 input/output buffers, the ctypes
pointer arrays (const double** arg, double** res) and iw/w work arrays prebuilt. A call copies the
inputs into the buffers, calls C, and returns copies of the outputs. Buffers are shared, so one
Model must not be called from several threads at once.

CasADi stores matrices column-major; every buffer holding a matrix is an F-ordered view, so numpy
arrays go in and come out in their usual (row, col) meaning.
"""
from __future__ import annotations

import ctypes
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from contract import isa, layouts
from contract import manifest as mf
from .errors import FIX, EvaluationError, InputError, LibraryMismatch, LibraryMissing

MODES, EVENTS = layouts.MODES, layouts.EVENTS
_P = "p"  # the parameter input's name in every function (its last input)
_F64 = np.dtype(np.float64)
_KEEP_BATCH = 256   # Model.batch keeps the buffers of batches up to this many evaluations

_CTYPES_INT = {"long long int": ctypes.c_longlong, "long long": ctypes.c_longlong,
               "long int": ctypes.c_long, "long": ctypes.c_long, "int": ctypes.c_int}


@dataclass(frozen=True)
class _Wrapper:
    """One checked method of Model over a family of compiled functions: `family` + the mode or event
    (key "mode"/"event"), or the function `family` itself (key None). `pick`: return only that output;
    `defaults`: inputs that may be left out (the value of a Model attribute takes their place)."""

    method: str
    family: str
    key: Optional[str]
    doc: str
    pick: Optional[int] = None
    defaults: tuple = ()


WRAPPERS = (
    _Wrapper("F", "F_", "mode", "F_I(q) (5, 5): u_I -> vdot, so that vdot = F u_I + G."),
    _Wrapper("G", "G_", "mode", "G_I(q, v) (5,)."),
    _Wrapper("H", "H_", "event", "Impact map H (5, 5): v+ = H v-. event 'LR': left stance to right stance "
                                 "(in mode L the swing right foot strikes the ground, the left lifts off, the "
                                 "mode becomes R); 'RL' the same with the legs swapped (docs/conventions.md)."),
    _Wrapper("impact", "impact_", "event", "(v_plus (5,), impulse (2,)) of the impact `event` at posture q "
                                           "with velocity v before it."),
    _Wrapper("forward", "forward_", "mode", "Forward dynamics under u_I: (vdot (5,), lam (2,))."),
    _Wrapper("ground_force", "ground_force_", "mode", "lambda (2,) on the stance foot under u_I."),
    _Wrapper("feet", "feet", None, "(2, 2): rows left, right ankle (x, y) relative to the hip."),
    _Wrapper("feet_velocity", "feet_velocity", None, "(2, 2): rows left, right ankle velocity relative to the hip."),
    _Wrapper("energy", "energy_", "mode", "(kinetic, potential) floats, J."),
    _Wrapper("inverse_dynamics", "inverse_dynamics_", "mode", "u_I (5,) with F u_I + G = u_hat.", pick=0),
    _Wrapper("jstar", "jstar_", "mode", "Optimal inter-waypoint cost J* of the edge xs -> xf in time h; "
                                        "R default identity.", defaults=(("R", "_eye5"),)),
    _Wrapper("trajectory", "trajectory", None, "(q, v, u_hat) at time t of the edge xs -> xf of duration h."),
    _Wrapper("stance_margins", "stance_margins_", "mode", "Margins of S_I, in contract.layouts.STANCE_MARGINS "
                                                          "order (lambda_y, cop, toe, heel, clearance, friction ratio)."),
    _Wrapper("impact_margins", "impact_margins_", "event", "Margins of S_{I-I+}, in "
                                                           "contract.layouts.IMPACT_MARGINS order."),
    _Wrapper("control", "control_", "mode", "Level-1 control law: u_I (5,) at measured state x, time t of the "
                                            "edge (xs, xf, h)."),
)


def _np_shape(shape) -> tuple:
    """(rows, cols) of CasADi as the numpy shape the runtime uses: column vectors 1-D, 1x1 scalar."""
    r, c = shape
    if c == 1:
        return () if r == 1 else (r,)
    return (r, c)


def _mismatch(path: Path, what: str) -> LibraryMismatch:
    return LibraryMismatch(f"{path}: {what}; {FIX}")


def default_build_dir() -> Path:
    env = os.environ.get("GBMPC_BUILD")
    return Path(env) if env else mf.repo_root() / "build"


class _Call(ctypes.Structure):
    """gbmpc_call_t of codegen/batch.c: a function and its prebound arguments."""
    _fields_ = [("f", ctypes.c_void_p), ("arg", ctypes.c_void_p), ("res", ctypes.c_void_p),
                ("iw", ctypes.c_void_p), ("w", ctypes.c_void_p), ("mem", ctypes.c_int)]


class CFunction:
    """One generated function with preallocated buffers. Calling it is unchecked (explicitly):
    positional arguments in the manifest's input order, anything numpy can assign into the buffer
    (a float for a scalar input). Returns the output (a copy) for a one-output function, else a tuple;
    1x1 outputs come back as floats, column vectors 1-D, matrices (rows, cols)."""

    def __init__(self, lib: ctypes.CDLL, entry: dict, int_t, path: Path, trampoline):
        name = entry["name"]
        self.name = name
        self.in_names = tuple(i["name"] for i in entry["inputs"])
        self.in_shapes = tuple(_np_shape(i["shape"]) for i in entry["inputs"])
        self.out_names = tuple(o["name"] for o in entry["outputs"])
        self.out_shapes = tuple(_np_shape(o["shape"]) for o in entry["outputs"])
        self._in_sizes = [int(np.prod(i["shape"])) for i in entry["inputs"]]
        self._out_sizes = [int(np.prod(o["shape"])) for o in entry["outputs"]]
        try:
            cfn = getattr(lib, name)
            work = getattr(lib, name + "_work")
            n_in, n_out = getattr(lib, name + "_n_in"), getattr(lib, name + "_n_out")
            sp_in, sp_out = getattr(lib, name + "_sparsity_in"), getattr(lib, name + "_sparsity_out")
        except AttributeError as exc:
            raise _mismatch(path, f"the library has no symbol for function {name!r} ({exc})") from None
        for f in (n_in, n_out):
            f.restype, f.argtypes = int_t, []
        for f in (sp_in, sp_out):
            f.restype, f.argtypes = ctypes.POINTER(int_t), [int_t]
        if (n_in(), n_out()) != (len(self.in_names), len(self.out_names)):
            raise _mismatch(path, f"{name} has {n_in()} inputs and {n_out()} outputs in the library, "
                                  f"{len(self.in_names)} and {len(self.out_names)} in the manifest")
        for kind, sp, shapes in (("input", sp_in, entry["inputs"]), ("output", sp_out, entry["outputs"])):
            for i, s in enumerate(shapes):
                c = sp(i)
                # CasADi's compressed sparsity: {nrow, ncol, 1} is dense.
                if (c[0], c[1], c[2]) != (s["shape"][0], s["shape"][1], 1):
                    raise _mismatch(path, f"{name} {kind} {s['name']!r} is not a dense "
                                          f"{s['shape'][0]}x{s['shape'][1]} in the library")
        work.restype = ctypes.c_int
        work.argtypes = [ctypes.POINTER(int_t)] * 4
        sz = [int_t() for _ in range(4)]
        if work(*[ctypes.byref(s) for s in sz]):
            raise _mismatch(path, f"{name}_work failed")
        sz_arg, sz_res, sz_iw, sz_w = (s.value for s in sz)
        self.sz_arg, self.sz_res = sz_arg, sz_res

        self._entry, self._int_np = entry, np.dtype(int_t)
        self._sz_iw, self._sz_w = sz_iw, sz_w
        cfn.restype = ctypes.c_int
        cfn.argtypes = None  # the fastest ctypes call: arguments are already ctypes objects
        self.address = ctypes.cast(cfn, ctypes.c_void_p).value
        self._cfn = cfn
        self._trampoline = trampoline
        self._alloc_buffers()
        self._call = self._compile_call(checked=False)
        self.checked = self._compile_call(checked=True)

    def _alloc_buffers(self):
        """One contiguous block for all inputs, one for all outputs, views into them per argument,
        the work arrays and the prebound call (the object's own: `bind` gives a copy new ones)."""
        entry = self._entry
        self._in = np.zeros(sum(self._in_sizes))
        self._out = np.zeros(sum(self._out_sizes))
        self._in_views = self._views(self._in, self._in_sizes, entry["inputs"])
        self._out_views = self._views(self._out, self._out_sizes, entry["outputs"])
        self._iw = np.zeros(max(self._sz_iw, 1), dtype=self._int_np)
        self._w = np.zeros(max(self._sz_w, 1))
        base_in, base_out = self._in.ctypes.data, self._out.ctypes.data
        offs_in = np.cumsum([0] + self._in_sizes[:-1]) * 8
        offs_out = np.cumsum([0] + self._out_sizes[:-1]) * 8
        self._arg = (ctypes.c_void_p * max(self.sz_arg, 1))(*[base_in + int(o) for o in offs_in])
        self._res = (ctypes.c_void_p * max(self.sz_res, 1))(*[base_out + int(o) for o in offs_out])
        self._iw_p = ctypes.c_void_p(self._iw.ctypes.data)
        self._w_p = ctypes.c_void_p(self._w.ctypes.data)
        self._closure = _Call(self.address, ctypes.addressof(self._arg), ctypes.addressof(self._res),
                              self._iw.ctypes.data, self._w.ctypes.data, 0)
        self._closure_ref = ctypes.byref(self._closure)

    def bind(self, *free: str) -> "BoundCall":
        """A copy of this function with its own buffers whose inputs other than `free` hold their
        values between calls (set them with BoundCall.set); a call takes the `free` inputs only, in
        that order. For a caller whose inputs mostly change once per segment (the controller's law)."""
        return BoundCall(self, free)

    def on_buffers(self, **arrays: np.ndarray) -> "PinnedCall":
        """This function prebound to a caller's arrays, every input and output by name (C-contiguous
        float64 of its size), with work arrays of its own: for inputs that other code writes in place
        (a tick loop's segment inputs) and an output read there."""
        names = self.in_names + self.out_names
        missing, unknown = [n for n in names if n not in arrays], sorted(set(arrays) - set(names))
        if missing or unknown:
            what = "; ".join(([f"missing {', '.join(missing)}"] if missing else [])
                             + ([f"no input or output {', '.join(unknown)}"] if unknown else []))
            raise InputError(f"{self.name}.on_buffers: {what} (it takes {', '.join(names)})")
        sizes = dict(zip(names, self._in_sizes + self._out_sizes))
        for n, a in arrays.items():
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous
                    and a.size == sizes[n]):
                raise InputError(f"{self.name}.on_buffers: {n} must be a C-contiguous float64 array of "
                                 f"{sizes[n]} entries")
        return PinnedCall(self, arrays)

    @staticmethod
    def _views(block, sizes, specs):
        views, o = [], 0
        for n, s in zip(sizes, specs):
            r, c = s["shape"]
            v = block[o:o + n]
            views.append(v.reshape((r, c), order="F") if c > 1 else v)
            o += n
        return views

    def _compile_call(self, checked: bool, free=None):
        """A closure specialized to this function's arity: the per-call work is only the copies,
        the C call and the output copies (no loops, no attribute lookups). The checked variant also
        refuses non-finite inputs with one dot product of the whole input block with itself: NaN
        stays NaN and inf stays inf without a floating-point warning (inf*inf and inf+inf are exact);
        a finite block gives a finite sum unless some |x| > 1e154, which the slow check then clears."""
        which = range(len(self.in_names)) if free is None else [self.in_names.index(n) for n in free]
        env = {"call_c": self._trampoline, "closure": self._closure_ref,
               "EvaluationError": EvaluationError, "name": self.name, "block": self._in,
               "INF": math.inf, "nonfinite": self._raise_nonfinite}
        args = ", ".join(f"a{i}" for i in which)
        lines = [f"def call({args}):"]
        for i in which:
            env[f"v{i}"] = self._in_views[i]
            lines.append(f"    v{i}[...] = a{i}")
        if checked:
            lines.append("    if not block.dot(block) < INF:")
            lines.append("        nonfinite()")
        lines.append("    if call_c(closure):")
        lines.append("        raise EvaluationError(f'{name} returned a failure code')")
        outs = []
        for j, shape in enumerate(self.out_shapes):
            env[f"o{j}"] = self._out_views[j]
            outs.append(f"o{j}.item()" if shape == () else f"o{j}.copy()")
        lines.append("    return " + (outs[0] if len(outs) == 1 else "(" + ", ".join(outs) + ")"))
        src = "\n".join(lines)
        code = _CALL_CODE.get(src)
        if code is None:   # compiled once per source: a bound call per controller, each its own buffers
            code = _CALL_CODE[src] = compile(src, "<gbmpc call>", "exec")
        exec(code, env)
        return env["call"]

    def _raise_nonfinite(self):
        bad = [(n, v) for n, v in zip(self.in_names, self._in_views) if not np.isfinite(v).all()]
        if bad:
            raise InputError(f"{self.name}: " + "; ".join(
                f"input {n!r} must be finite, got {np.array2string(v, precision=4)}" for n, v in bad))

    def __call__(self, *args):
        return self._call(*args)


_CALL_CODE: dict = {}   # CFunction._compile_call's code objects by their source


class BoundCall:
    """CFunction.bind: one compiled function with its own buffers, some inputs held between calls.
    Unchecked, like CFunction's call."""

    def __init__(self, f: CFunction, free):
        unknown = [n for n in free if n not in f.in_names]
        if unknown:
            raise InputError(f"{f.name} has no input {', '.join(unknown)}; inputs {', '.join(f.in_names)}")
        import copy
        self._f = copy.copy(f)
        self._f._alloc_buffers()
        self.name, self.free = f.name, tuple(free)
        self._views = dict(zip(f.in_names, self._f._in_views))
        self.call = self._f._compile_call(checked=False, free=self.free)   # the fastest way in

    def set(self, **fixed) -> None:
        """Inputs that hold for the calls that follow, by name."""
        for k, v in fixed.items():
            self._views[k][...] = v

    def for_c(self) -> tuple:
        """What a C caller needs to make this call itself: the address of its prebound gbmpc_call_t
        (codegen/batch.c gbmpc_call), its input buffers by name and its output buffers (views that
        the call reads and writes)."""
        return ctypes.addressof(self._f._closure), dict(self._views), tuple(self._f._out_views)

    def __call__(self, *args):
        return self.call(*args)


class PinnedCall:
    """CFunction.on_buffers: one compiled function whose inputs and outputs are a caller's arrays."""

    def __init__(self, f: CFunction, arrays: dict):
        self.name, self._arrays = f.name, arrays   # kept alive while the call's pointers are
        self._arg = (ctypes.c_void_p * max(f.sz_arg, 1))(*[arrays[n].ctypes.data for n in f.in_names])
        self._res = (ctypes.c_void_p * max(f.sz_res, 1))(*[arrays[n].ctypes.data for n in f.out_names])
        self._iw = np.zeros(max(f._sz_iw, 1), dtype=f._int_np)
        self._w = np.zeros(max(f._sz_w, 1))
        self._closure = _Call(f.address, ctypes.addressof(self._arg), ctypes.addressof(self._res),
                              self._iw.ctypes.data, self._w.ctypes.data, 0)
        self._ref, self._call_c = ctypes.byref(self._closure), f._trampoline
        self.address = ctypes.addressof(self._closure)   # the gbmpc_call_t a C caller makes the call with

    def __call__(self) -> None:
        if self._call_c(self._ref):
            raise EvaluationError(f"{self.name} returned a failure code")


class BatchCall:
    """Model.batch_call: n evaluations of one function in one C call (gbmpc_map) with its own buffers and
    pointer arrays built once, so that a repeated batch costs the C calls and no Python set-up.
    The inputs named in `stacked` hold n rows each, the others one value; `set` writes inputs by name,
    `run` evaluates and returns the outputs (views into buffers the next run overwrites), each with a
    leading axis n."""

    def __init__(self, model: "Model", f: CFunction, n: int, stacked):
        unknown = [s for s in stacked if s not in f.in_names]
        if unknown:
            raise InputError(f"{f.name} has no input {', '.join(unknown)}; inputs {', '.join(f.in_names)}")
        self.name, self.n = f.name, int(n)
        self._map, it = model.map_driver
        self._map_until_fn, self._it = model._map_until, it
        self._out_names = f.out_names
        # Matrices stored column-major per row: (n, cols, rows); set() and the outputs transpose.
        store = lambda shape: shape[::-1] if len(shape) == 2 else shape
        self._in = {nm: np.zeros(((self.n,) if nm in stacked else ()) + store(sh))
                    for nm, sh in zip(f.in_names, f.in_shapes)}
        self._in_shapes = dict(zip(f.in_names, f.in_shapes))
        self._out = [np.zeros((self.n,) + store(sh)) for sh in f.out_shapes]
        self._views = tuple(o.swapaxes(-1, -2) if len(sh) == 2 else o for o, sh in zip(self._out, f.out_shapes))
        size = lambda sh: int(np.prod(sh)) if sh else 1
        self._arg = (ctypes.c_void_p * len(f.in_names))(*[self._in[nm].ctypes.data for nm in f.in_names])
        self._arg_s = (it * len(f.in_names))(*[size(sh) if nm in stacked else 0
                                               for nm, sh in zip(f.in_names, f.in_shapes)])
        self._res = (ctypes.c_void_p * len(self._out))(*[o.ctypes.data for o in self._out])
        self._res_s = (it * len(self._out))(*[size(sh) for sh in f.out_shapes])
        self._args = (ctypes.c_void_p(f.address), it(self.n), it(len(f.in_names)), self._arg, self._arg_s,
                      it(len(self._out)), self._res, self._res_s, f._iw_p, f._w_p)

    def set(self, **values) -> None:
        for k, v in values.items():
            buf = self._in[k]
            buf[...] = np.swapaxes(v, -1, -2) if len(self._in_shapes[k]) == 2 else v

    def until(self, output: str, lo, strict, hi) -> None:
        """Bounds for `first`: row k of output `output` (a vector) is within them when lo < y (strict)
        or lo <= y, and y <= hi, entry by entry."""
        if output not in self._out_names:
            raise InputError(f"{self.name} has no output {output!r}; outputs {', '.join(self._out_names)}")
        j = self._out_names.index(output)
        m = self._out[j].shape[1] if self._out[j].ndim == 2 else 1
        self._lo = np.ascontiguousarray(lo, dtype=np.float64)
        self._hi = np.ascontiguousarray(hi, dtype=np.float64)
        self._strict = np.ascontiguousarray(strict, dtype=np.intc)
        if not (self._lo.shape == self._hi.shape == self._strict.shape == (m,)):
            raise InputError(f"{self.name}: bounds on {output!r} need {m} entries each")
        it = self._it
        f, _, n_in, arg, arg_s, n_out, res, res_s, iw, w = self._args
        self._until = (f, n_in, arg, arg_s, n_out, res, res_s, iw, w, it(j), it(m),
                       ctypes.c_void_p(self._lo.ctypes.data), ctypes.c_void_p(self._strict.ctypes.data),
                       ctypes.c_void_p(self._hi.ctypes.data))

    def first(self, start: int = 0, n: Optional[int] = None) -> int:
        """Evaluate rows start, start + 1, ... (up to n, default all) in one C call and stop at the first
        whose output is within the bounds of `until`: its index, or n when there is none. The outputs
        of the rows evaluated are in the views `run` returns."""
        it = self._it
        f, n_in, arg, arg_s, n_out, res, res_s, iw, w, j, m, lo, strict, hi = self._until
        n = self.n if n is None else min(int(n), self.n)
        k = self._map_until_fn(f, it(start), it(n), n_in, arg, arg_s, n_out, res, res_s, iw, w, j, m, lo, strict, hi)
        if k < 0:
            raise EvaluationError(f"{self.name}: batch evaluation {-2 - k} failed" if k < -1
                                  else f"{self.name}: the batch driver refused the call")
        return int(k)

    @property
    def inputs(self) -> dict:
        """The input buffers by name (a stacked input: (n, ...) rows to fill in place; matrices
        column-major, as `set` writes them)."""
        return self._in

    @property
    def outputs(self) -> tuple:
        """The output buffers, each (n, ...): what the last run or first wrote."""
        return self._views

    def run(self) -> tuple:
        rc = self._map(*self._args)
        if rc != 0:
            raise EvaluationError(f"{self.name}: batch evaluation {rc - 1} failed" if rc > 0
                                  else f"{self.name}: the batch driver refused the call ({rc})")
        return self._views


class Model:
    """The compiled biped model (see `load_model`).

    Every checked method takes the compiled functions' own inputs by name and in order, after the
    mode ('L'/'R') or event ('LR'/'RL') where the function has one, then `params` (default: the
    manifest's defaults) and `check`: e.g. ``m.F(mode, q)``, ``m.jstar(mode, xs, xf, h, R=None)``,
    ``m.impact(event, q, v)``. The methods are generated from the manifest (WRAPPERS names them),
    so an input renamed in the model is renamed here too. Not thread-safe: each function owns its
    buffers."""

    def __init__(self, build_dir: Path, lib: ctypes.CDLL, manifest: dict, int_t):
        self.build_dir = build_dir
        self.manifest = manifest
        self.manifest_hash = manifest["source_hash"]
        self.param_layout = tuple(manifest["param_layout"])
        self._defaults = np.array(manifest["param_defaults"], dtype=np.float64)
        self._np = len(self.param_layout)
        self._lib = lib
        self._int_t = int_t
        path = build_dir / mf.LIBRARY_NAME
        def driver(name, restype, what):
            """A hand-written C function of codegen/batch.c (arguments prebuilt as ctypes objects)."""
            try:
                f = getattr(lib, name)
            except AttributeError as exc:
                raise _mismatch(path, f"the library has no {what} ({exc})") from None
            f.restype, f.argtypes = restype, None
            return f

        trampoline = driver("gbmpc_call", ctypes.c_int, "call trampoline")
        self._fns = {e["name"]: CFunction(lib, e, int_t, path, trampoline) for e in manifest["functions"]}
        self._pairs = {}
        for name in self.param_layout:
            if name.endswith("_l") and name[:-2] + "_r" in self.param_layout:
                self._pairs[name[:-2]] = (name, name[:-2] + "_r")
        self._index = {n: i for i, n in enumerate(self.param_layout)}
        self._eye5 = np.eye(5)
        self._plans = {}   # batch(): per function, what does not change between calls
        self._batches = {}  # batch(): prebuilt BatchCalls by (function, n, which inputs are stacked)
        self._map = driver("gbmpc_map", ctypes.c_int, "batch driver")
        max_arg = driver("gbmpc_map_max_arg", ctypes.c_int, "batch driver")
        max_arg.argtypes = []
        self._map_max = max_arg()
        self._map_until = driver("gbmpc_map_until", int_t, "batch driver with an early exit")
        # runtime.core.replanning's early-exit check; runtime.core.estimation's linearization
        self.region_first_driver = driver("gbmpc_region_first", int_t, "early-exit region check")
        self.normal_update_driver = driver("gbmpc_normal_update", ctypes.c_int, "estimator driver")
        self.raw_pairs_driver = driver("gbmpc_raw_pairs", int_t, "estimator driver")
        self.estimator_block_driver = driver("gbmpc_estimator_block", int_t, "estimator driver")
        self.impact_scan_driver = driver("gbmpc_impact_scan", int_t, "landing scan")   # Controller.pre_impact
        self.ticks_driver = driver("gbmpc_ticks", int_t, "checked tick loop")   # runtime.sim.loop
        self.chunk_driver = driver("gbmpc_chunk", int_t, "simulator chunk")   # runtime.sim.loop
        self.worker_new_driver = driver("gbmpc_worker_new", ctypes.c_void_p, "estimator thread")   # runtime.sim.worker
        self.worker_free_driver = driver("gbmpc_worker_free", None, "estimator thread")
        self.worker_wait_driver = driver("gbmpc_worker_wait", ctypes.c_int, "estimator thread")
        self.worker_jobs_driver = driver("gbmpc_worker_jobs", int_t, "estimator thread")
        self.locate_driver = driver("gbmpc_locate", int_t, "impact location")   # runtime.sim.loop
        self.place_swing_driver = driver("gbmpc_place_swing", int_t, "target placement")   # core/targets.py
        self.edge_check_driver = driver("gbmpc_edge_check", int_t, "edge check")   # core/feasibility.py
        self.map_grid_driver = driver("gbmpc_map_grid", ctypes.c_int, "batch driver on a grid")   # lane variants
        self._lanes = {}   # contract.layouts.LANED's functions -> their lane variant's address
        for name in layouts.LANED:
            sym = f"{name}_x{layouts.LANES}"
            self._lanes[name] = ctypes.cast(driver(sym, ctypes.c_int, f"lane variant {sym}"), ctypes.c_void_p).value
        for w in WRAPPERS:
            setattr(self, w.method, self._wrap(w))

    # ---- parameters -------------------------------------------------------------------------
    @property
    def params(self) -> np.ndarray:
        """The default parameter vector (paper Table 1), in param_layout order; a copy."""
        return self._defaults.copy()

    def make_params(self, **fields) -> np.ndarray:
        """Defaults with named fields changed. Names: param_layout, or a paired name (m_thigh,
        m_shank, l_thigh, l_shank) that sets both legs. Values must be finite and positive."""
        p = self._defaults.copy()
        for name, value in fields.items():
            targets = self._pairs.get(name) or ((name,) if name in self._index else None)
            if targets is None:
                raise InputError(f"unknown parameter field {name!r}; expected one of "
                                 f"{', '.join(self.param_layout)} or {', '.join(self._pairs)}")
            try:
                x = float(value)
            except (TypeError, ValueError):
                raise InputError(f"parameter {name!r} must be a number, got {value!r}") from None
            if isinstance(value, bool) or not math.isfinite(x) or x <= 0.0:
                raise InputError(f"parameter {name!r} must be finite and positive, got {value!r}")
            for t in targets:
                p[self._index[t]] = x
        return p

    # ---- raw access -------------------------------------------------------------------------
    def function(self, name: str) -> CFunction:
        """The raw fast callable for hot loops (unchecked: no shape or finiteness checks)."""
        try:
            return self._fns[name]
        except KeyError:
            raise InputError(f"unknown function {name!r}; the library has {', '.join(self._fns)}") from None

    @property
    def map_driver(self):
        """(gbmpc_map, casadi_int ctypes type): the batch driver, for loops built on it (runtime.sim.loop)."""
        return self._map, self._int_t

    def lane_address(self, name: str) -> int:
        """The address of function `name`'s lane variant, contract.layouts.LANES evaluations per call
        (codegen/lanes.py: its inputs and outputs' layout), for gbmpc_map_grid (map_grid_driver)."""
        try:
            return self._lanes[name]
        except KeyError:
            raise InputError(f"{name!r} has no lane variant; the library has them for "
                             f"{', '.join(self._lanes)} (contract.layouts.LANED)") from None

    @property
    def map_max_arg(self) -> int:
        """The most inputs or outputs a function called by codegen/batch.c's drivers may have."""
        return self._map_max

    @property
    def function_names(self) -> tuple:
        return tuple(self._fns)

    # ---- the checked methods, generated from the manifest ------------------------------------------
    def _wrap(self, w: _Wrapper):
        """A method for wrapper `w` with the compiled functions' own input names, in their order:
        (key, inputs..., params=None, check=True). Checked: each input to its manifest shape, params
        positive, all finite; unchecked: straight to C. Generated as source so that each call costs
        only what a hand-written wrapper would."""
        keys = {"mode": MODES, "event": EVENTS, None: ("",)}[w.key]
        table = {k: self._fns[w.family + k] for k in keys}
        f0 = table[keys[0]]
        for f in table.values():
            if (f.in_names, f.in_shapes) != (f0.in_names, f0.in_shapes):
                raise _mismatch(self.build_dir, f"{f.name} and {f0.name} have different inputs")
        names = [n for n in f0.in_names if n != _P]
        has_p = _P in f0.in_names
        if has_p and f0.in_names[-1] != _P:
            raise _mismatch(self.build_dir, f"{f0.name}: the parameter input is not the last")
        opt = dict(w.defaults)
        env = {"table": table, "pick": self._pick, "arr": self._arr, "P": self._p, "D": self._defaults,
               "self": self}
        sig = ([w.key] if w.key else []) + [n + ("=None" if n in opt else "") for n in names]
        sig += ["params=None", "check=True"] if has_p else ["check=True"]
        lines = [f"def {w.method}({', '.join(sig)}):"]
        lines.append(f"    f = pick(table, {w.key}, {w.key!r})" if w.key else "    f = table['']")
        for n in names:
            if n in opt:
                lines.append(f"    {n} = self.{opt[n]} if {n} is None else {n}")
        raw = ", ".join(names + (["D if params is None else params"] if has_p else []))
        checked = ", ".join([f"arr({n}, {f0.in_shapes[f0.in_names.index(n)]!r}, {n!r})" for n in names]
                            + (["P(params)"] if has_p else []))
        tail = "" if w.pick is None else f"[{w.pick}]"
        lines += ["    if not check:", f"        return f({raw}){tail}", f"    return f.checked({checked}){tail}"]
        exec("\n".join(lines), env)
        fn = env[w.method]
        fn.__doc__ = w.doc
        return fn

    # ---- checking helpers -------------------------------------------------------------------
    @staticmethod
    def _pick(table: dict, key, what: str):
        f = table.get(key)
        if f is None:
            raise InputError(f"{what} must be one of {', '.join(repr(k) for k in table)}, got {key!r}")
        return f

    @staticmethod
    def _arr(x, shape: tuple, name: str) -> np.ndarray:
        if type(x) is np.ndarray and x.shape == shape and x.dtype is _F64:
            return x  # the common case, in ~0.1 us
        if shape == () and type(x) is float:
            return x  # a scalar input as a Python float (finiteness is checked with the block)
        if isinstance(x, np.ndarray) and x.dtype.kind not in "fiub":
            raise InputError(f"{name} must be real numbers, got dtype {x.dtype}")
        try:
            a = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{name} must be real numbers of shape {shape}, got {x!r}") from None
        if a.shape != shape:
            if shape == () and a.shape == (1,):
                return a.reshape(())
            raise InputError(f"{name} must have shape {shape}, got shape {a.shape}")
        return a

    def checked_params(self, params) -> np.ndarray:
        """params as the checked methods take them: the defaults for None, else (param_layout,) positive
        and finite (InputError otherwise)."""
        return self._p(params)

    def _p(self, params):
        if params is None:
            return self._defaults
        p = self._arr(params, (self._np,), "params")
        if not p.min() > 0.0:  # min is NaN when any is NaN; +inf is caught with the other inputs
            bad = [f"{n}={x!r}" for n, x in zip(self.param_layout, p.tolist()) if not x > 0.0]
            raise InputError(f"params must be positive and finite; bad: {', '.join(bad)}")
        return p

    # ---- batch ------------------------------------------------------------------------------
    def batch_call(self, name: str, n: int, stacked) -> BatchCall:
        """A prebuilt batch of n evaluations of `name`, the inputs in `stacked` with n rows (BatchCall).
        It shares the function's work arrays: not for use from several threads."""
        f = self.function(name)
        if f.sz_arg > self._map_max or f.sz_res > self._map_max:
            raise InputError(f"{name} has too many arguments for the batch driver")
        return BatchCall(self, f, n, tuple(stacked))

    def batch(self, name: str, check: bool = True, **inputs):
        """Many evaluations of function `name` in one C call (gbmpc_map).

        Each input (by its manifest name) is one value (broadcast to every evaluation) or a stack
        with a leading axis n. A missing `p` means the default parameters. Returns a tuple of
        arrays with leading axis n, one per output: (n,) for scalars, (n, rows) for vectors,
        (n, rows, cols) for matrices. check=False skips the finiteness check (shapes are always
        needed to find n and the strides)."""
        plan = self._plans.get(name)
        if plan is None:
            plan = self._plans[name] = self._plan(name)
        f, in_specs, out_specs, arg_t, res_t = plan
        if _P in f.in_names and _P not in inputs:
            inputs[_P] = self._defaults
        if len(inputs) != len(in_specs) or any(nm not in inputs for nm, *_ in in_specs):
            unknown = set(inputs) - set(f.in_names)
            missing = [n for n in f.in_names if n not in inputs]
            raise InputError(f"{name} takes inputs {', '.join(f.in_names)}; "
                             + (f"unknown: {', '.join(sorted(unknown))}" if unknown else "")
                             + ("; " if unknown and missing else "")
                             + (f"missing: {', '.join(missing)}" if missing else ""))
        n = None
        arrays, stacked = [], []
        for nm, shape, size, nd in in_specs:
            a = np.asarray(inputs[nm], dtype=np.float64)
            if a.shape == shape or (nd == 0 and a.shape == (1,)):
                st = False
                a = a.reshape(shape)
            elif a.ndim == nd + 1 and a.shape[1:] == shape:
                st = True
                if n is None:
                    n = a.shape[0]
                elif a.shape[0] != n:
                    raise InputError(f"{name}: input {nm!r} has {a.shape[0]} rows, another input has {n}")
            else:
                raise InputError(f"{name}: input {nm!r} must have shape {shape} (one value) or "
                                 f"(n, {', '.join(map(str, shape))}) (a stack), got {a.shape}")
            if check and not np.isfinite(a).all():
                raise InputError(f"{name}: input {nm!r} must be finite")
            arrays.append(a)
            stacked.append(st)
        if n is None:
            n = 1
        # The buffers and pointer arrays of a small batch of this size and stacking are built once (a
        # BatchCall, the last few kept): a repeated batch costs the copies in and out and the C call.
        key = (name, n, tuple(stacked))
        bc = self._batches.pop(key, None)
        if bc is None:
            bc = BatchCall(self, f, n, tuple(nm for (nm, *_), st in zip(in_specs, stacked) if st))
        if n <= _KEEP_BATCH:
            if len(self._batches) >= 32:
                self._batches.pop(next(iter(self._batches)))
            self._batches[key] = bc   # most recently used last
        bufs = bc.inputs
        for (nm, _, _, nd), a in zip(in_specs, arrays):
            bufs[nm][...] = a.swapaxes(-1, -2) if nd == 2 else a   # matrices column-major
        outs = bc.run()
        return tuple(np.ascontiguousarray(o) if mat else o.copy() for o, (_, _, mat) in zip(outs, out_specs))

    def _plan(self, name):
        """What batch() needs of function `name` that does not change between calls."""
        f = self.function(name)
        if f.sz_arg > self._map_max or f.sz_res > self._map_max:
            raise InputError(f"{name} has too many arguments for the batch driver")
        size = lambda shape: int(np.prod(shape)) if shape else 1
        in_specs = tuple((nm, shape, size(shape), len(shape)) for nm, shape in zip(f.in_names, f.in_shapes))
        out_specs = tuple((shape[::-1] if len(shape) == 2 else shape, size(shape), len(shape) == 2)
                          for shape in f.out_shapes)
        return f, in_specs, out_specs, ctypes.c_void_p * len(in_specs), ctypes.c_void_p * len(out_specs)


def _check_manifest(path: Path, data: dict) -> None:
    if data.get("schema_version") != mf.SCHEMA_VERSION:
        raise _mismatch(path, f"manifest schema version {data.get('schema_version')!r}, "
                              f"this runtime reads version {mf.SCHEMA_VERSION}")
    for key in ("library_sha256", "source_hash", "param_layout", "param_defaults", "functions", "layouts",
                "casadi_int", "solver", "casadi_version", "compiler_version", "flags"):
        if key not in data:
            raise _mismatch(path, f"manifest has no {key!r}")
    n_p = len(data["param_layout"])
    if len(data["param_defaults"]) != n_p:
        raise _mismatch(path, f"{len(data['param_defaults'])} default parameters for a layout of {n_p}")
    if data.get("layouts") != layouts.manifest():
        raise _mismatch(path, "the library was generated with other layouts (feedback options, margins, "
                              "contact limits) than this runtime's contract/layouts.py")
    have = {}
    for e in data["functions"]:
        have[e["name"]] = (tuple((i["name"], tuple(i["shape"])) for i in e["inputs"]),
                           tuple((o["name"], tuple(o["shape"])) for o in e["outputs"]))
    for name, sig in layouts.signatures(data["param_layout"]).items():
        if name not in have:
            raise _mismatch(path, f"the library has no function {name!r}")
        if have[name] != sig:
            raise _mismatch(path, f"function {name!r} has inputs/outputs {have[name]}, "
                                  f"the runtime needs {sig}")


def load_model(build_dir=None, *, source_root=None) -> Model:
    """Load the compiled model (the library and manifest `make codegen` builds).

    Parameters
    ----------
    build_dir : path, optional
        The build folder (default $GBMPC_BUILD, else <repo>/build).
    source_root : path, optional
        Where the model's sources are, to check the library was built from them (default: the
        checkout that holds this runtime; an installed runtime without sources skips the check).

    Returns
    -------
    Model
        One checked method per compiled function family (F, G, H, impact, forward, ground_force,
        feet, feet_velocity, energy, inverse_dynamics, jstar, trajectory, stance_margins,
        impact_margins, control), `batch` for many evaluations in one C call, `function` for the raw
        unchecked callables, `params` and `make_params` for parameter vectors.

    Raises
    ------
    LibraryMissing
        The library or manifest is absent.
    LibraryMismatch
        The manifest's schema or layouts are not this runtime's, the library's sha256 differs from
        the manifest, a needed function is missing or shaped otherwise, the library was built from
        other sources, or for an instruction set this CPU lacks (contract.isa). The message names
        `make codegen`.
    """
    build_dir = Path(build_dir) if build_dir is not None else default_build_dir()
    lib_path, man_path = build_dir / mf.LIBRARY_NAME, build_dir / mf.MANIFEST_NAME
    for p in (lib_path, man_path):
        if not p.is_file():
            raise LibraryMissing(f"{p} not found; {FIX} (or set GBMPC_BUILD to a build folder)")
    try:
        data = mf.read_manifest(man_path)
    except (OSError, ValueError) as exc:
        raise _mismatch(man_path, f"manifest unreadable ({exc})") from None
    _check_manifest(man_path, data)
    if mf.sha256_file(lib_path) != data["library_sha256"]:
        raise _mismatch(lib_path, "the library's sha256 differs from the manifest's")
    root = Path(source_root) if source_root is not None else mf.repo_root()
    if mf.sources_present(root):
        h = mf.source_hash(root, casadi_version=data["casadi_version"],
                           compiler_version=data["compiler_version"], flags=data["flags"],
                           solver=data["solver"])
        if h != data["source_hash"]:
            raise _mismatch(lib_path, f"built from other sources than those in {root} "
                                      f"(source hash {data['source_hash'][:12]}, sources {h[:12]})")
    target = data.get("isa", isa.BASELINE)
    if target not in isa.TARGETS:
        raise _mismatch(man_path, f"unknown instruction set {target!r} (this runtime knows {', '.join(isa.TARGETS)})")
    lacking = isa.missing(target)
    if lacking:
        raise LibraryMismatch(f"{lib_path}: built for {target}, which this CPU cannot run (it lacks "
                              f"{', '.join(lacking)}); rebuild it on this machine with `make codegen`, or "
                              f"with `{isa.ENV}=baseline make codegen` for a library any CPU runs")
    int_t = _CTYPES_INT.get(data["casadi_int"])
    if int_t is None:
        raise _mismatch(man_path, f"unknown casadi_int type {data['casadi_int']!r}")
    try:
        lib = ctypes.CDLL(str(lib_path.resolve()))
    except OSError as exc:
        raise _mismatch(lib_path, f"cannot load the library ({exc})") from None
    return Model(build_dir, lib, data, int_t)
