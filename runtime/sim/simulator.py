"""The hybrid simulator: the plant's stance dynamics with the controller in the loop, impacts located
by root finding, contact checked at every tick.

The hot loop is compiled (model.closed_loop's tick_<mode>, chained by runtime.sim.loop): one call
integrates a segment's control ticks of the *plant* (its own parameters) with the controller's law
inside, RK4 over each tick with the torque held. Python handles what happens between calls:
events, the controller's waypoint bookkeeping, the log; for a law that only follows the graph
(level 1, tracking) the call itself makes the arrivals and landings, which Python then records
(Simulator.HANDOVER, LANDINGS). An impact is the swing ankle reaching the
ground (its height above the stance ankle crossing zero downward), located inside its tick by the
Illinois method on the tick's length, never taken from the schedule. A run ends as a fall (a Failure:
kind, time, detail) when the contact breaks (lambda_y <= 0, the centre of pressure off the sole, the
friction ratio over a bound if one is set), an impact is not a valid one (A.12: no upward impulse, the
old foot does not lift off), the hip drops below `hip_min`, the foot does not land `late_limit` after
the plan, or a number stops being finite.
"""
from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass, field, fields
from typing import NamedTuple, Optional

import numpy as np

from contract.layouts import GROUND_FORCE, IMPACT_MARGINS, STANCE_MARGINS, TORQUES, law_variant

from ..core.command import on_command, tolerance_for
from ..core.controller import DEFAULT_LAW, Controller, ControllerConfig
from ..core.errors import EvaluationError, InputError
from ..core.estimation import RAW
from ..core.modes import Mode, stance_legs
from . import loop, worker
from .result import (MARGIN_NAMES, Event, Failure, FailureKind, PhaseResult, SegmentRecord, SimResult,
                     WaypointVisit, kinetic_energy)
from .scenario import resolve

SM, IM = STANCE_MARGINS, IMPACT_MARGINS
GROUND_TOL = 1e-9   # m: a swing ankle this close to the ground at a tick's start is on it (just lifted)
ROOT_TOL = 1e-12    # s: the impact time's bracket
LATE_CHUNK = 16     # ticks per compiled call past a heel strike's planned time (a late landing)


@dataclass(frozen=True)
class Push:
    """A horizontal (and optionally vertical) impulse on the body's centre of mass at time t (N s)."""

    t: float
    impulse_x: float
    impulse_y: float = 0.0


LEGS = ("alike", "apart")   # how model error treats the two legs (perturbed_params)
PLANTS = ("rigid", "mujoco")   # simulate's plants


def _legs(value, name="legs"):
    if not isinstance(value, str) or value not in LEGS:
        raise InputError(f"{name} must be one of {', '.join(map(repr, LEGS))}, got {value!r}")
    return value


def perturbed_params(nominal: np.ndarray, layout, level: float, rng, legs: str = "alike") -> np.ndarray:
    """Each physical parameter off by a factor uniform in [1 - level, 1 + level]; gravity is not a
    property of the robot and stays. legs="alike" (the paper's Table 1, one row per link kind): a right
    leg's entry (name ending _r) takes its left counterpart's factor, so the robot stays symmetric;
    "apart": every entry on its own. One draw for the whole vector either way, so that "apart"
    repeats the runs made before the choice existed, seed for seed."""
    legs = _legs(legs)
    layout = list(layout)
    p = np.array(nominal, dtype=np.float64)
    f = 1.0 + rng.uniform(-level, level, size=p.shape)
    if legs == "alike":
        idx = {n: i for i, n in enumerate(layout)}
        for i, name in enumerate(layout):
            if name.endswith("_r") and name[:-2] + "_l" in idx:
                f[i] = f[idx[name[:-2] + "_l"]]
    for i, name in enumerate(layout):
        if name != "g":
            p[i] *= f[i]
    return p


def _number(value, name, lo, hi, lo_open=False):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(x) or x > hi or x < lo or (lo_open and x == lo):
        raise InputError(f"{name} must be in {'(' if lo_open else '['}{lo}, {hi}], got {value!r}")
    return x


@dataclass(frozen=True)
class SimConfig:
    """One run's settings, checked once. Units: s, fractions, N s.

    noise: uniform white noise on the controller-to-robot torque, +-noise times its norm, per tick.
    model_error: the plant's physical parameters each off by up to +-model_error (relative), drawn from
    the seed; plant_params overrides it. model_error_legs: "alike" (both legs off by the same factors)
    or "apart". dt: control tick. late_limit: how long after a heel strike's planned time the foot may
    still land; hip_min: the lowest hip height above the stance ankle; friction_limit: None (no bound)
    or the largest friction ratio; max_time: the longest run. controller: the Controller's settings
    (its hold is the tick dt).
    """

    noise: float = 0.0
    model_error: float = 0.0
    model_error_legs: str = "alike"
    seed: int = 0
    dt: float = 1e-3
    plant_params: Optional[tuple] = None
    pushes: tuple = ()
    late_limit: float = 0.15
    hip_min: float = 0.35
    friction_limit: Optional[float] = None
    max_time: float = 120.0
    controller: ControllerConfig = field(default_factory=ControllerConfig)

    def __post_init__(self):
        put = lambda k, v: object.__setattr__(self, k, v)
        put("noise", _number(self.noise, "noise", 0.0, 0.5))
        put("model_error", _number(self.model_error, "model_error", 0.0, 0.5))
        put("model_error_legs", _legs(self.model_error_legs, "model_error_legs"))
        put("dt", _number(self.dt, "dt", 0.0, 0.02, lo_open=True))
        put("late_limit", _number(self.late_limit, "late_limit", 0.0, 5.0))
        put("hip_min", _number(self.hip_min, "hip_min", 0.0, 2.0))
        put("max_time", _number(self.max_time, "max_time", 0.0, 1e5, lo_open=True))
        if self.friction_limit is not None:
            put("friction_limit", _number(self.friction_limit, "friction_limit", 0.0, 100.0, lo_open=True))
        seed = self.seed
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise InputError(f"seed must be a non-negative integer, got {seed!r}")
        put("seed", int(seed))
        pushes = tuple(self.pushes)
        for p in pushes:
            if not isinstance(p, Push):
                raise InputError(f"pushes must be Push objects, got {type(p).__name__}")
        put("pushes", tuple(sorted(pushes, key=lambda p: p.t)))
        if self.plant_params is not None:
            try:
                pp = np.asarray(self.plant_params, dtype=np.float64)
            except (TypeError, ValueError):
                raise InputError(f"plant_params must be numbers, got {self.plant_params!r}") from None
            if pp.ndim != 1 or not np.isfinite(pp).all() or (pp <= 0).any():
                raise InputError("plant_params must be a vector of finite positive numbers")
            put("plant_params", tuple(pp.tolist()))
        if not isinstance(self.controller, ControllerConfig):
            raise InputError(f"controller must be a ControllerConfig, got {type(self.controller).__name__}")
        if self.controller.hold != self.dt:
            put("controller", _with_hold(self.controller, self.dt))

    def settings(self, scenario_name: str) -> dict:
        """The run's settings as SimResult.settings records them."""
        return {"scenario": scenario_name, "noise": self.noise, "model_error": self.model_error,
                "model_error_legs": self.model_error_legs, "seed": self.seed, "dt": self.dt,
                "law": self.controller.law, "late_limit": self.late_limit, "hip_min": self.hip_min,
                "friction_limit": self.friction_limit,
                "pushes": [[p.t, p.impulse_x, p.impulse_y] for p in self.pushes]}


def _with_hold(cfg: ControllerConfig, hold: float) -> ControllerConfig:
    d = {k: v for k, v in asdict(cfg).items() if k != "replanner"}
    d.update(hold=hold, replanner=cfg.replanner)
    return ControllerConfig(**d)


class Outcome(enum.Enum):
    """What one compiled chunk of ticks ended with."""

    CONTINUE = "continue"   # more ticks of the same stretch follow (a late landing, run in short chunks)
    END = "end"             # the stretch's end was reached without an event
    EVENT = "event"         # an impact was located inside the last tick
    FAIL = "fail"           # the run failed (self.failure is set)


class _Rows(NamedTuple):
    """The log's columns, or a block of its rows (views)."""

    t: np.ndarray
    x: np.ndarray
    mode: np.ndarray
    u: np.ndarray
    lam: np.ndarray
    margins: np.ndarray
    sx: np.ndarray
    feet: np.ndarray   # (K, 2, 2): both ankles relative to the hip (the function `feet`)


class _PhaseMark(NamedTuple):
    phase: int      # index into the scenario's phases
    t: float        # when it began (s)


def _distance(a, b) -> float:
    """|a - b| of two vectors, as np.linalg.norm computes it (the square root of the dot product)."""
    d = a - b
    return math.sqrt(d.dot(d))


def _mean(values: list) -> float:
    """np.mean of a short list, as numpy adds fewer than 8 numbers (left to right); numpy's otherwise."""
    if len(values) >= 8:
        return float(np.mean(values))
    total = 0.0
    for v in values:
        total += v
    return total / len(values)


class _Log:
    """Rows written into preallocated columns (doubled when full). A chunk's ticks write their rows
    into the columns themselves (`columns`, bound to the tick loop; `commit` then fills the rest of
    the rows); single rows are added (`add`). `arrays` gives views of the rows at the end."""

    _MODES = np.array([m.value for m in Mode])

    def __init__(self, capacity: int = 8192):
        self.listener = None   # called with (t, x, u, mode) of every row: the controller's measurements
        self.n = 0
        self.generation = 0   # counts the allocations: columns bound elsewhere are stale when it moves
        self._cols = None
        self._feet_cm = None
        self._capacity = capacity

    def _alloc(self, widths):
        c = self._capacity
        # Uninitialized: rows past n are never read (arrays() and last stop at n), and zeroing the
        # 2 MB of a run's log cost more than its writes.
        e = np.empty
        # The feet as the tick writes them (CasADi's column-major (2, 2): coordinate, then leg); the
        # rows' `feet` is its (leg, coordinate) view.
        self._feet_cm = e((c, 2, 2))
        self._cols = _Rows(e(c), e((c, widths[0])), e(c, np.int8), e((c, widths[1])), e((c, widths[2])),
                           e((c, widths[3])), e(c), self._feet_cm.transpose(0, 2, 1))
        self.generation += 1

    @property
    def room(self) -> int:
        """Rows that fit before the log grows."""
        return self._capacity - self.n

    def reserve(self, k: int, widths) -> int:
        """Room for k more rows (widths: of x, u, lam, margins); the first of them."""
        if self._cols is not None and self.n + k <= self._capacity:
            return self.n
        while self.n + k > self._capacity:
            self._capacity *= 2
        old = self._cols
        self._alloc(widths)
        if old is not None:
            for a, b in zip(self._cols, old):
                a[:self.n] = b[:self.n]
        return self.n

    @property
    def cols(self) -> _Rows:
        """Every column, rows past n included (views)."""
        return self._cols

    def columns(self) -> dict:
        """The columns a tick loop writes (TickLoop.bind), valid until `generation` moves."""
        c = self._cols
        return dict(x=c.x, t=c.t, u=c.u, lam=c.lam, margins=c.margins, feet=self._feet_cm.reshape(len(c.t), 4))

    def commit(self, k, mode, sx, heard: bool = False) -> None:
        """The k rows from n that a bound tick loop wrote, their times included: their mode and sx;
        heard: the listener has had them (the chunk's C call gave them to the estimator)."""
        c, i = self._cols, self.n
        j = i + k
        c.mode[i:j] = Mode(mode).leg
        c.sx[i:j] = sx
        self.n = j
        if self.listener is not None and not heard:
            self.listener(c.t[i:j], c.x[i:j], c.u[i:j], str(mode))

    def row(self, t, x, mode, u, lam, mar, sx, feet):
        """One row written by Python (t a float, the others one row each): a landing's, a push's, the last."""
        if self.listener is not None:
            self.listener([t], x[None], u[None], str(mode))
        i = self.reserve(1, (x.shape[-1], u.shape[-1], lam.shape[-1], mar.shape[-1]))
        c = self._cols
        c.t[i] = t
        c.x[i] = x
        c.mode[i] = Mode(mode).leg
        c.u[i] = u
        c.lam[i] = lam
        c.margins[i] = mar
        c.sx[i] = sx
        c.feet[i] = feet
        self.n = i + 1

    @property
    def last(self) -> Optional[_Rows]:
        """The last row, as a block of one (views)."""
        if not self.n:
            return None
        i = self.n - 1
        return _Rows(*(a[i:i + 1] for a in self._cols))

    def arrays(self) -> _Rows:
        if not self.n:
            return _Rows(np.zeros(0), np.zeros((0, 10)), np.zeros(0, "<U1"), np.zeros((0, len(TORQUES))),
                         np.zeros((0, 2)), np.zeros((0, len(SM))), np.zeros(0), np.zeros((0, 2, 2)))
        rows = _Rows(*(a[:self.n] for a in self._cols))   # views: the log is done when a result is made
        return rows._replace(mode=self._MODES.take(rows.mode))   # "L"/"R" ("<U1") from the legs

    def legs(self) -> np.ndarray:
        """The stance leg of every row (0 left, 1 right; stance_legs of arrays().mode), a view."""
        return self._cols.mode[:self.n] if self.n else np.zeros(0, np.int8)


class Simulator:
    """One run of `scenario` under `config`. Use `simulate()`; this class holds the loop's state."""

    # The chunk's C call also takes the estimator's block, the region check at its end and the chunks
    # after checks that pass (_chunk). False: a chunk at a time, the estimator through the log's
    # listener and the checks in Python, the reference the tests compare the one call with.
    ONE_CALL = True
    # With ONE_CALL, a law that acts at a waypoint only by taking the graph's next edge (no estimator,
    # no search, no re-anchoring) hands over at ordinary targets in the same C call, without noise or
    # pushes left, up to an arrival that ends a phase or the run (loop.Handover). False: every
    # arrival in Python.
    HANDOVER = True
    # With HANDOVER, the same call also makes the planned landings (the next phase begun at one that
    # ends a walking phase, all but the scenario's last) and an impact edge's late stretch, going on
    # in the other stance's loop (loop.Handover). False: the call stops at every landing, Python
    # locates and makes it.
    LANDINGS = True

    def __init__(self, model, graphs, scenario, config: SimConfig):
        self._plant_and_controller(model, graphs, scenario, config)
        # The tick specialized to the controller's law (the same numbers as the general tick_<mode>).
        var = law_variant(self.ctrl.feedback)
        self.loops = {m: loop.take(model, m, var) for m in Mode}   # given back when run() ends
        self.tick = {m: (model.function("segment_" + var + m), model.function("tick_" + var + m)) for m in Mode}
        self._loaded = {m: None for m in Mode}   # the segment whose fixed inputs each loop holds
        self._bound = {m: None for m in Mode}    # the log's generation each loop writes into
        self.log = _Log()
        if self.ctrl.estimator is not None:   # the controller measures what the log records
            self.log.listener = self.ctrl.observe
        # the chunk's linearizations on a second thread (the same numbers; runtime/sim/worker.py)
        self._worker = worker.estimator_thread(model, RAW.size) \
            if self.ONE_CALL and self.ctrl.estimator is not None else None
        self.events: list[Event] = []
        self.waypoints: list[WaypointVisit] = []
        self.segments: list[SegmentRecord] = []
        self.phase_marks: list[_PhaseMark] = []
        self.failure: Optional[Failure] = None
        idx = {n: i for i, n in enumerate(graphs.param_layout)}
        self.w_toe, self.w_heel = self.pp[idx["w_toe"]], self.pp[idx["w_heel"]]
        node = graphs.index(scenario.start)
        self.x = np.array(graphs.waypoints[node], dtype=np.float64)
        self.mode = Mode(str(graphs.modes[node]))
        self.t, self.sx = 0.0, 0.0     # time, and the stance ankle's world x
        self.phase, self.phase_impacts, self.rest_since = 0, 0, None
        self.u_at_event = np.zeros(len(TORQUES))
        self._within = None   # the region check the last chunk made at its end (_chunk)
        self._w_zero = {m: None for m in Mode}   # the noise rows known to be zero (_chunk)
        self._law_in = {m: None for m in Mode}   # the (fb, params) each loop's law inputs hold (_chunk)
        self._stance_pair = None                 # both loops' loop.Stance, by leg (_stances)
        self._start = node

    def _plant_and_controller(self, model, graphs, scenario, config: SimConfig):
        """What every plant's run shares: the settings, the controller's and the plant's parameters
        (model error drawn from the seed, so each plant sees the same robot), the noise generator,
        the controller."""
        self.m, self.g, self.sc, self.cfg = model, graphs, scenario, config
        self.pc = np.array(graphs.params, dtype=np.float64)
        self._rng = None   # the torque noise's generator, made at its first draw (rng)
        if config.plant_params is not None:
            self.pp = np.array(config.plant_params, dtype=np.float64)
        elif config.model_error > 0:
            self.pp = perturbed_params(self.pc, graphs.param_layout, config.model_error,
                                       np.random.default_rng([config.seed, 1]), config.model_error_legs)
        else:
            self.pp = self.pc.copy()
        self.ctrl = Controller(model, graphs, graph=scenario.phases[0].graph, config=config.controller)

    @property
    def rng(self) -> np.random.Generator:
        """The torque noise's generator, from the seed (made when first asked for: seeding it costs
        more than a noise-free run's set-up otherwise does)."""
        if self._rng is None:
            self._rng = np.random.default_rng([self.cfg.seed, 2])
        return self._rng

    # ---- the loop ---------------------------------------------------------------------------
    def run(self) -> SimResult:
        try:
            return self._run()
        finally:
            if self.ctrl.estimator is not None:   # nothing of its window left queued to the thread
                self.ctrl.estimator.release()
            for lp in self.loops.values():
                loop.give_back(self.m, lp)

    def _run(self) -> SimResult:
        g, ctrl, cfg = self.g, self.ctrl, self.cfg
        self.phase_marks.append(_PhaseMark(0, 0.0))
        seg = ctrl.start(0.0, self.x, self.mode, self._start)
        self._note_segment(seg)
        self.waypoints.append(WaypointVisit(0.0, g.waypoint_names[self._start], 0.0))
        pushes, push_i = cfg.pushes, 0
        while self.failure is None:
            seg = ctrl.segment
            tau = self.t - seg.t0
            end = seg.h if not seg.impact else seg.h + cfg.late_limit
            if push_i < len(pushes):
                end = min(end, pushes[push_i].t - seg.t0)
            tr = ctrl.resolve_time()   # a search left to the next tick (Controller search_delay)
            if tr is not None:
                end = min(end, tr - seg.t0)
            cap = end
            for tc in (ctrl.anchor_time(), ctrl.check_time()):
                if tc is not None:
                    end = min(end, tc - seg.t0)
            if self.t >= cfg.max_time:
                self._fail(FailureKind.MAX_TIME, self.t,
                           f"the scenario did not finish within max_time = {cfg.max_time} s")
                break
            outcome = self._chunk(seg, tau, end, cap, handover=self._hands_over(push_i < len(pushes)))
            seg = ctrl.segment   # another one when the chunk's call handed over at a target
            if outcome is Outcome.CONTINUE:
                continue
            if outcome is Outcome.EVENT:
                if self._impact(seg):
                    continue
                break
            if outcome is Outcome.FAIL:
                break
            # Outcome.END: reached `end` without an event.
            if ctrl.resolve_due(self.t):
                params = ctrl.params
                if ctrl.resolve(self.t) is not seg:
                    self._note_segment(ctrl.segment)
                elif ctrl.params is not params:   # an estimate adopted: the loop's inputs again
                    self._loaded = {m: None for m in Mode}
                continue
            if ctrl.anchor_due(self.t):
                ctrl.reanchor(self.t, self.x)
                continue
            if ctrl.check_due(self.t):
                self._recheck(seg, self._within)
                continue
            if push_i < len(pushes) and abs(self.t - pushes[push_i].t) < 1e-12:
                self._push(pushes[push_i])
                push_i += 1
                # The measured velocity jumps: levels 2/3 re-check at this tick, not at the next period.
                if self.failure is None and ctrl.check_time() is not None:
                    self._recheck(seg)
                continue
            if seg.impact:
                self._fail(FailureKind.LATE, self.t,
                           f"no landing within {cfg.late_limit} s after the planned {seg.h:.4f} s edge "
                           f"{g.waypoint_names[seg.source]}->{g.waypoint_names[seg.target]}")
                break
            if self._arrive(seg):
                break
        self._final_row()
        return self.judged(self.result())

    def _hands_over(self, pushes_left: bool) -> bool:
        """Whether the next chunk's C call may make the controller's arrivals at ordinary targets
        (Controller.arrive) itself: the law takes the graph's edge there and nothing else (no
        estimator, search, re-anchoring, pending search or graph switch), and _run would do nothing
        else at them (no noise to draw per chunk, no push left; a rest phase's clock goes with the
        call, which stops at an arrival that would end the phase or the run)."""
        ctrl = self.ctrl
        return (self.ONE_CALL and self.HANDOVER and ctrl.estimator is None and ctrl.replanner is None
                and ctrl.feedback.replan <= 0 and ctrl.requested is None and ctrl.resolve_time() is None
                and not pushes_left and self.cfg.noise == 0)

    def _stances(self) -> tuple:
        """Both tick loops' loop.Stance, by leg (a Handover's)."""
        st = self._stance_pair
        if st is None:
            by = {m.leg: self.loops[m].stance(self.m, str(m)) for m in Mode}
            st = self._stance_pair = (by[0], by[1])
        return st

    def _chunk(self, seg, tau, end, cap=None, handover: bool = False) -> Outcome:
        """Run the ticks from segment time tau toward `end` in one C call (past the planned end of an
        impact edge, LATE_CHUNK at a time); log them; detect problems and the impact. cap: the end
        before the controller's checks and anchor (the segment's, or a push): for levels 2/3 without
        re-anchoring the same C call goes on to the chunks after checks that pass, toward cap, as
        _run would (codegen/batch.c gbmpc_chunk's schedule; the noise drawn ahead). handover
        (_hands_over): a chunk that reaches its segment's end at an ordinary target goes on in the same
        call with the controller's next segment (loop.Handover), whose arrivals are then made again
        here for the records, and the outcome is the last segment's; with LANDINGS the call's planned
        landings too (Simulator._landed), after which the last chunk ran in the other stance's loop."""
        dt = self.cfg.dt
        self._within = None
        left = end - tau
        if left <= 1e-12:
            return Outcome.END
        k_need = int(math.ceil(left / dt - 1e-9))
        # Up to the planned end in one go; past it (a late landing) in short runs.
        to_h = seg.h - tau
        k = k_need if to_h <= 1e-12 and k_need <= LATE_CHUNK \
            else min(k_need, max(int(math.ceil(to_h / dt - 1e-9)), LATE_CHUNK))
        lp = self.loops[self.mode]
        lp.reserve(k)
        ctrl, md = self.ctrl, str(self.mode)
        chk = sched = None
        hand = None
        if self.ONE_CALL and k == k_need and ctrl.replanner is not None and ctrl.check_time() is not None:
            chk = ctrl.replanner.bound_check(md, seg.xf)
            if cap is not None and ctrl.anchor_time() is None:
                tc, period, check_end = ctrl.check_plan()
                sched = (seg.h, cap, check_end, period, self.cfg.max_time, tc, LATE_CHUNK)
        elif handover and (k == k_need if not seg.impact else self.LANDINGS):
            hand = lp.handover(self.m, md)
            ph = self.sc.phases[self.phase]
            hand.prepare(self.g, ctrl.active, ctrl.waypoints, ctrl.params, seg.target, self.mode.leg,
                         self.cfg.late_limit, seg.source,
                         None if ph.rest is None else (ph.rest, ph.settle, self.rest_since, self.phase_start()),
                         h=seg.h, stances=self._stances(), plant=self.pp, phases=self.sc.phases, phase=self.phase,
                         impacts=self.phase_impacts, full=k == k_need, landings=self.LANDINGS,
                         tolerances=(GROUND_TOL, ROOT_TOL))
            sched = (seg.h, cap, 0.0, 1.0, self.cfg.max_time, 0.0, LATE_CHUNK)
        # The ticks write their rows straight into the log (and the state after the last one into
        # the row after them, which the next row written replaces); the schedule's chunks after it.
        log = self.log
        if hand is not None:   # the hand-overs' chunks in the log's room, never a larger log
            rows = max(k + 1, log.room)
        else:
            rows = k + 1 if sched is None else k + 1 + int((cap - tau) / dt) + 2 * int((cap - tau) / period) + 8
        at = log.reserve(rows, (lp.nx, lp.out_size["u"], lp.out_size["lam"], lp.out_size["margins"]))
        modes = (self.mode, self.mode.other) if hand is not None else (self.mode,)   # a landing in the
        for m in modes:                                                             # call goes on in the other loop
            if self._bound[m] != log.generation:
                self.loops[m].bind(**log.columns())
                self._bound[m] = log.generation
        per = lp.per
        noise = None
        if self.cfg.noise > 0 and sched is not None:
            # Drawn ahead for the schedule's chunks; the generator then goes back and on by the rows
            # they took, so that every later draw is the one a chunk at a time would see.
            bg = self.rng.bit_generator
            saved = bg.state
            noise = self.rng.uniform(-self.cfg.noise, self.cfg.noise, size=(rows, len(TORQUES)))
            per["w"][:k] = noise[:k]
        elif self.cfg.noise > 0:
            per["w"][:k] = self.rng.uniform(-self.cfg.noise, self.cfg.noise, size=(k, len(TORQUES)))
        else:   # zero up to the capacity once (the schedule's chunks, a landing's in the other loop)
            for m in modes:
                w = self.loops[m].per["w"]
                if self._w_zero[m] is not w:
                    w[:] = 0.0
                    self._w_zero[m] = w
        if self._loaded[self.mode] is not seg:
            lp.set_segment(xs=seg.xs, xf=seg.xf, h=seg.h, fb=self.ctrl.fb, pc=self.ctrl.params, pp=self.pp,
                           u_end=self.ctrl.final_torque(seg, self.mode))
            self._loaded[self.mode] = seg
        if hand is not None:   # the other loop's law inputs, for a segment the call begins there
            other, law = self.mode.other, (self.ctrl.fb, self.ctrl.params)
            held = self._law_in[other]
            if held is None or held[0] is not law[0] or held[1] is not law[1]:
                self.loops[other].set_inputs(fb=law[0], pc=law[1], pp=self.pp)
                self._law_in[other] = law
        # The ticks and the checks of their rows in one C call, which stops after the first row with a
        # problem at its start, an impact or a stuck foot at its end, or the hip low; in the same call
        # the estimator's block of the rows (what the log's listener would do with them) and, when the
        # chunk ends at a time levels 2/3 may re-check, their region check there (_run decides
        # whether it is due and passes the decision on: self._within).
        fl = self.cfg.friction_limit
        est = blk = None
        if self.ONE_CALL and self.log.listener is not None:
            blk = ctrl.estimator.block_start(lp.capacity if sched is not None else k, md, self._worker)
            if blk is not None:
                est = blk[0]
        last = left - dt * (k - 1) if k == k_need else None
        if self.ONE_CALL:
            n, flagged, formed, within = lp.run_chunk(
                self.x, k, tau, dt, last, fl, self.cfg.hip_min, at, seg.t0, seg.t0 + seg.h, est,
                False if blk is None else blk[1], 0.0 if blk is None else blk[2].value, chk, sched, noise, hand)
        else:   # the reference: the ticks alone, their times in numpy
            n, flagged = lp.run_checked(self.x, k, tau, dt, last, fl, self.cfg.hip_min, at)
            formed, within = None, -1
            log.cols.t[at:at + n] = seg.t0 + per["t"][:n]
        done, passed = 0, False
        if sched is not None:
            done, checks, tc, passed, drawn = lp.chunked
            if noise is not None:
                bg.state = saved
                bg.advance(drawn * len(TORQUES))
            if checks:
                ctrl.checks_passed(checks, tc)
            at += done   # the last chunk's rows
        c = log.cols
        reached = bool(done) or k == k_need
        if hand is not None:
            if hand.s.arrivals:
                seg = self._replay(hand, seg, at - done)
                lp = self.loops[self.mode]   # the last chunk's loop (the other stance's after a landing)
                per = lp.per
            reached = bool(hand.s.full)
        taus, dts = per["t"][:n], per["dt"][:n]
        out = lp.out
        starts, X = c.x[at:at + n], c.x[at + 1:at + n + 1]
        U, mar = c.u[at:at + n], c.margins[at:at + n]
        ts = c.t[at:at + n]
        if blk is not None:
            ctrl.estimator.block_end(formed, ts[n - 1], starts[n - 1], U[n - 1], md)
        log.commit(at + n - log.n, self.mode, self.sx, heard=blk is not None)
        if within >= 0:
            self._within = bool(within)
        if not flagged:
            self.x = X[n - 1].copy()
            self.t = seg.t0 + taus[n - 1] + dts[n - 1]
            if passed:   # its check passed and was taken: _run goes on from the top
                return Outcome.CONTINUE
            return Outcome.END if reached else Outcome.CONTINUE
        kk = n - 1
        m = mar[kk]
        finite = bool(np.isfinite(X[kk]).all() and np.isfinite(U[kk]).all() and np.isfinite(m).all())
        problem = (not finite or m[SM.lambda_y] <= 0 or m[SM.toe_margin] < 0 or m[SM.heel_margin] < 0
                   or (fl is not None and m[SM.friction_ratio] > fl))
        ended = out["clearance_next"][kk, 0] <= 0
        if problem:
            # A problem at a tick's start ends the run there.
            self.x, self.t = starts[kk].copy(), ts[kk]
            kind, detail = self._cause(m, finite)
            self._fail(kind, ts[kk], detail)
            return Outcome.FAIL
        if ended and not m[SM.clearance] > GROUND_TOL:
            self.x, self.t = starts[kk].copy(), ts[kk]
            self._fail(FailureKind.SCUFF, ts[kk], "the swing ankle is on or below the ground without a "
                                                  "landing (it did not lift off, or started below the ground)")
            return Outcome.FAIL
        if ended:
            # An impact inside tick kk: located in C, by the swing ankle's height (never the schedule).
            b, self.x = lp.locate(kk, ROOT_TOL)
            self.t = seg.t0 + taus[kk] + b
            self.u_at_event = U[kk].copy()
            return Outcome.EVENT
        self.x, self.t = X[kk].copy(), ts[kk] + dts[kk]
        self._fail(FailureKind.HIP_LOW, self.t, f"the hip dropped below {self.cfg.hip_min} m above the stance ankle")
        return Outcome.FAIL

    def _replay(self, hand, seg, first):
        """The arrivals and landings a chunk's call made (loop.Handover), made again in order for the
        records with the same calls on the same numbers; the rows up to each landing's committed
        with the stance and ankle position they were run in. first: the call's first row. Returns
        the last segment."""
        ctrl, c = self.ctrl, self.log.cols
        times, rows, kinds = hand.arrivals
        landed = False
        for ti, ri, ki in zip(times, rows.tolist(), kinds.tolist()):   # np.float64 times, as the chunk-at-a-time path has them
            if ki == hand.LANDING:
                self.log.commit(first + ri + 1 - self.log.n, self.mode, self.sx)   # the landing's row too
                seg = self._landed(ti, first + ri)
                landed = True
                continue
            self.t, self.x = ti, c.x[first + ri].copy()
            if self._arrival(seg, self.x):   # the visit and a rest phase's clock; never an end here
                raise EvaluationError("the chunk's call handed over at an arrival that ends the run "
                                      "(codegen/batch.c gbmpc_handovers and Simulator._arrival disagree)")
            seg = ctrl.arrive(self.t, self.x)
            self._note_segment(seg)
        if landed:   # the other loop ran segments since the ones these record
            self._loaded = {m: None for m in Mode}
        self._loaded[self.mode] = seg   # the last loop holds its inputs (the call wrote them)
        return seg

    def _landed(self, t, row):
        """A landing the chunk's call made at time t, made again here (_landing): its row (the state
        before the impact, the plant's contact and feet there) at `row` of the log, the state after it
        on the next. Returns its segment."""
        self.t = t
        seg = self._landing(self.log.cols.feet[row], self.log.cols.x[row + 1].copy())
        if seg is None:
            raise EvaluationError("the chunk's call made a landing that ends the run "
                                  "(codegen/batch.c gbmpc_handovers and Simulator._impact disagree)")
        return seg

    def _tick_at(self, seg, x0, tau, s, hold, w) -> dict:
        """One tick of the plant from x0 at segment time tau, integrated over s (<= hold); outputs by name."""
        segment, f = self.tick[self.mode]
        ins = dict(x=x0, xs=seg.xs, xf=seg.xf, h=seg.h, t=tau, dt=s, hold=hold, w=w, fb=self.ctrl.fb,
                   pc=self.ctrl.params, pp=self.pp, u_end=self.ctrl.final_torque(seg, self.mode))
        ins["seg"] = segment(*(ins[n] for n in segment.in_names))
        out = f(*(ins[n] for n in f.in_names))
        return dict(zip(f.out_names, out))

    def _log_state(self, u):
        """One row at (t, x) under torque u, with the plant's contact and margins there."""
        q, v = self.x[:5], self.x[5:]
        _, lam = self.m.function("forward_" + self.mode)(q, v, u, self.pp)
        mar = self.m.function("stance_margins_" + self.mode)(q, v, u, self.pp)
        feet = self.m.function("feet")(q, self.pp)
        self.log.row(self.t, self.x, self.mode, u, lam, mar, self.sx, feet)
        return feet

    def _impact(self, seg) -> bool:
        """Apply the impact at (self.t, self.x); False (and a failure) if it is not a valid one."""
        m, ev = self.m, self.mode.event
        q, v = self.x[:5], self.x[5:]
        feet = self._log_state(self.u_at_event)
        im = m.function("impact_margins_" + ev)(q, v, self.pp)
        if not np.isfinite(im).all():
            self._fail(FailureKind.NON_FINITE, self.t, "non-finite state at the impact")
            return False
        if im[IM.impulse_y] <= 0:
            self._fail(FailureKind.IMPULSE, self.t,
                       f"impact {ev}: the vertical impulse {im[IM.impulse_y]:.3g} N s is not upward")
            return False
        if im[IM.lift_off_speed] <= 0:
            self._fail(FailureKind.NO_LIFT_OFF, self.t, f"impact {ev}: the old stance foot does not lift off "
                                                        f"(lift-off speed {im[IM.lift_off_speed]:.3g} m/s)")
            return False
        v_plus, _ = m.function("impact_" + ev)(q, v, self.pp)
        return self._landing(feet, np.concatenate([q, v_plus])) is not None

    def _landing(self, feet, x):
        """What follows a valid impact at self.t: the stance ankle's x from both feet before it
        (`feet`, (leg, coordinate)), the state x after it, the other stance, the event; the phase
        bookkeeping (a switch takes effect at the landing); Controller.land's segment, its visit
        and record. Returns the segment, or None when the run ends there (the scenario complete, or
        a rest phase that does not settle)."""
        old = self.mode
        new = old.other
        self.sx += feet[new.leg, 0] - feet[old.leg, 0]
        self.x = x
        self.mode = new
        self.events.append(Event(self.t, old.event))
        self.phase_impacts += 1
        ph = self.sc.phases[self.phase]
        if ph.strides is not None and self.phase_impacts >= ph.strides:
            if not self._next_phase():
                return None
        # A rest phase that still steps: caught here too (a robot walking on may never arrive at an
        # ordinary waypoint by time, only land).
        if self._unsettled():
            return None
        seg = self.ctrl.land(self.t, self.x, new)
        node = seg.source
        self.waypoints.append(WaypointVisit(self.t, self.g.waypoint_names[node],
                                            _distance(self.x, self.g.waypoints[node])))
        self._note_segment(seg)
        return seg

    def _arrive(self, seg) -> bool:
        """The segment's time ran out at an ordinary target. True when the scenario is over."""
        if self._arrival(seg, self.x):
            return True
        seg2 = self.ctrl.arrive(self.t, self.x)
        self._note_segment(seg2)
        return False

    def _arrival(self, seg, x) -> bool:
        """The bookkeeping of an arrival at state x (the visit, a rest phase's clock), before the
        controller continues. True when the scenario is over (or a rest phase failed to settle)."""
        g = self.g
        err = _distance(x, g.waypoints[seg.target])
        self.waypoints.append(WaypointVisit(self.t, g.waypoint_names[seg.target], err))
        ph = self.sc.phases[self.phase]
        if ph.rest is not None:
            if seg.source == seg.target:
                if self.rest_since is None:
                    self.rest_since = seg.t0
                if self.t - self.rest_since >= ph.rest - 1e-9:
                    if not self._next_phase():
                        return True
            else:
                self.rest_since = None
                if self._unsettled():
                    return True
        return False

    def _unsettled(self) -> bool:
        """True (and a failure) when a rest phase has not come to rest within its settle time."""
        ph = self.sc.phases[self.phase]
        if ph.rest is None or self.t - self.phase_start() <= ph.settle:
            return False
        self._fail(FailureKind.UNSETTLED, self.t,
                   f"phase {self.phase + 1} ({ph.graph}) did not come to rest within {ph.settle} s")
        return True

    def phase_start(self) -> float:
        return self.phase_marks[-1].t

    def _next_phase(self) -> bool:
        """Move to the next phase (request its graph). False when the scenario is complete."""
        if self.phase + 1 >= len(self.sc.phases):
            return False
        self.phase += 1
        self.phase_impacts, self.rest_since = 0, None
        self.phase_marks.append(_PhaseMark(self.phase, self.t))
        self.ctrl.set_graph(self.sc.phases[self.phase].graph)
        return True

    def _push(self, push):
        q, v = self.x[:5], self.x[5:]
        self._log_state(self.log.last.u[-1])
        v_plus, Lam = self.m.function("push_" + self.mode)(q, v, np.array([push.impulse_x, push.impulse_y]),
                                                          self.pp)
        if Lam[GROUND_FORCE.y] < 0:
            self._fail(FailureKind.PUSH_LIFTS, self.t,
                       f"the push ({push.impulse_x:g}, {push.impulse_y:g}) N s lifts the stance foot")
        self.x = np.concatenate([q, v_plus])

    def _recheck(self, seg, within=None):
        """Levels 2/3 re-check now (within: the region check at this state made already); a new
        continuation is logged as a segment."""
        if self.ctrl.recheck(self.t, self.x, within) is not seg:
            self._note_segment(self.ctrl.segment)

    def _note_segment(self, seg):
        g = self.g
        self.segments.append(SegmentRecord(seg.t0, seg.edge, g.waypoint_names[seg.source],
                                           g.waypoint_names[seg.target], seg.h, seg.graph))

    def _cause(self, mar, finite) -> tuple:
        """(kind, detail) of a problem at a tick's start."""
        if not finite:
            return FailureKind.NON_FINITE, "non-finite state or torque (numerical failure)"
        if mar[SM.lambda_y] <= 0:
            return FailureKind.LIFT_OFF, f"lambda_y = {mar[SM.lambda_y]:.3g} N <= 0: the stance foot lifts off"
        if mar[SM.toe_margin] < 0:
            return FailureKind.TOE, (f"centre of pressure at {mar[SM.cop]:+.3f} m from the ankle, beyond the "
                                     f"toe ({self.w_toe:.3f} m)")
        if mar[SM.heel_margin] < 0:
            return FailureKind.HEEL, (f"centre of pressure at {mar[SM.cop]:+.3f} m from the ankle, behind the "
                                      f"heel ({-self.w_heel:.3f} m)")
        return FailureKind.SLIP, (f"friction ratio {mar[SM.friction_ratio]:.3f} over the limit "
                                  f"{self.cfg.friction_limit}")

    def _fail(self, kind: FailureKind, t, detail: str):
        if self.failure is None:
            self.failure = Failure(kind, float(t), detail)

    def _final_row(self):
        """The state the run ended in, with the law's torque there (noise-free)."""
        seg = self.ctrl.segment
        out = self._tick_at(seg, self.x, self.t - seg.t0, 0.0, self.cfg.dt, np.zeros(len(TORQUES)))
        last = self.log.last
        if last is not None and last.t[-1] == self.t and np.array_equal(last.x[-1], self.x):
            return
        self.log.row(self.t, self.x, self.mode, out["u"], out["lam"], out["margins"], self.sx, out["feet"])

    # ---- the result -------------------------------------------------------------------------
    def judged(self, result: SimResult) -> SimResult:
        """The result with its user's task judged: on command (runtime.core.command) or not, at the
        speed tolerance of this run's model error."""
        result.command = on_command(result, self.g, tolerance_for(self.cfg.model_error))
        return result

    def result(self) -> SimResult:
        rows = self.log.arrays()
        t, x, mode, u, lam, mar, sx, feet = rows
        m, pp = self.m, self.pp
        K = len(t)
        legs = self.log.legs()
        left = legs == 0   # the stance ankle's coordinates, one column at a time
        hip = np.empty((K, 2))
        np.subtract(sx, np.where(left, feet[:, 0, 0], feet[:, 1, 0]), out=hip[:, 0])
        np.negative(np.where(left, feet[:, 0, 1], feet[:, 1, 1]), out=hip[:, 1])
        ankles = hip[:, None, :] + feet
        phases = self._phases(t, x, mode, u, mar, hip, ankles, legs)
        return SimResult(t=t, x=x, mode=mode, u=u, lam=lam, margins=mar, hip=hip, ankles=ankles,
                         kinetic=lambda: kinetic_energy(m, x, mode, pp), events=list(self.events), waypoints=list(self.waypoints),
                         segments=list(self.segments), phases=phases, success=self.failure is None,
                         failure=self.failure, params_plant=pp.copy(), params_controller=np.array(self.ctrl.params, dtype=np.float64),
                         settings=self.cfg.settings(self.sc.name))

    def _phases(self, t, x, mode, u, mar, hip, ankles, legs=None) -> list:
        """The phases' records; legs: stance_legs(mode), when the caller has it."""
        out = []
        t_end = float(t[-1]) if len(t) else 0.0
        ev_t = np.array([e.t for e in self.events])
        # Landing foot positions: the new stance ankle at each impact (the row just before it).
        if self.events:
            rows_at = np.searchsorted(t, ev_t, side="left")
            land_x = ankles[rows_at, [Mode.of(e.event[1]).leg for e in self.events], 0]
        else:
            land_x = np.zeros(0)
        dtk = np.zeros_like(t)
        np.subtract(t[1:], t[:-1], out=dtk[:-1])   # np.diff, the last row's 0 appended
        st = stance_legs(mode) if legs is None else legs
        v = x[:, 5:]
        # Joint rates in the torque order; the stance ankle's is the sole's rate relative to the shank.
        omega = (v[:, 1], v[:, 2], v[:, 3], v[:, 4], v[:, 0] + np.where(st == 0, v[:, 1] + v[:, 3], v[:, 2] + v[:, 4]))
        # |u_j omega_j| summed over the joints in order, column by column: a row sum's numbers (numpy
        # adds a short row left to right) without its per-row loop; times each row's length.
        power = np.abs(u[:, 0] * omega[0])
        for j in range(1, len(omega)):
            power += np.abs(u[:, j] * omega[j])
        power *= dtk
        cop = mar[:, SM.cop]
        cop_use = np.where(cop >= 0, cop / self.w_toe, -cop / self.w_heel)
        # Every phase's bounds at once: its rows t0 <= t <= t1 (the log's times never decrease), the
        # hip there, and its impacts t0 < t_e <= t1 (1e-12 in from each bound; the events are in order).
        marks = self.phase_marks
        t0s = np.array([pm.t for pm in marks], dtype=np.float64)
        t1s = np.append(t0s[1:], t_end)
        r0s, r1s = np.searchsorted(t, t0s, "left").tolist(), np.searchsorted(t, t1s, "right").tolist()
        e0s = np.searchsorted(ev_t, t0s + 1e-12, "right").tolist()
        e1s = np.searchsorted(ev_t, t1s + 1e-12, "right").tolist()
        # The walking phases' gait from their landings (lists: a few numbers each), and the hip at
        # every phase's bounds and at each walking phase's last two landings in one interpolation.
        lx, evl = land_x.tolist(), ev_t.tolist()
        gait, at = {}, [*t0s.tolist(), *t1s.tolist()]
        for i, (pi, _) in enumerate(marks):
            e0, e1 = e0s[i], e1s[i]   # the phase's impacts: e0 .. e1 - 1
            if self.sc.phases[pi].strides is not None and e1 > e0:
                first = e0 - 1 if e0 > 0 else e0   # the impact before the phase's first, when there is one
                if e1 - first >= 2:
                    gait[i] = ([b - a for a, b in zip(lx[first:e1 - 1], lx[first + 1:e1])],
                               [b - a for a, b in zip(evl[first:e1 - 1], evl[first + 1:e1])], len(at))
                    at += (evl[e1 - 2], evl[e1 - 1])
        hxs = np.interp(at, t, hip[:, 0]).tolist() if len(t) else [0.0] * len(at)
        nm = len(marks)
        for i, (pi, t0) in enumerate(marks):
            t1 = float(t1s[i])
            completed = i + 1 < len(marks) or self.failure is None
            ph = self.sc.phases[pi]
            rows = slice(r0s[i], r1s[i])
            some = rows.stop > rows.start
            dur = t1 - t0
            travel = hxs[nm + i] - hxs[i]
            stride = period = steady = s_stride = s_period = None
            # A rest phase (the robot stops) has no steady gait: its steps are the stop itself, and its
            # work per metre of a few stopping centimetres says nothing about a gait's cost.
            walking = ph.strides is not None
            if i in gait:
                strides, periods, j = gait[i]
                stride, period = _mean(strides), _mean(periods)
                s_stride, s_period = strides[-1], periods[-1]
                steady = (hxs[j + 1] - hxs[j]) / (evl[e1s[i] - 1] - evl[e1s[i] - 2])
            work = float(power[rows].sum()) if some else 0.0
            out.append(PhaseResult(
                graph=ph.graph, start=float(t0), end=float(t1), strides=e1s[i] - e0s[i],
                mean_speed=float(travel / dur) if dur > 0 else 0.0, stride=stride, period=period,
                steady_speed=steady, steady_stride=s_stride, steady_period=s_period,
                energy_per_m=work / travel if walking and travel > 1e-6 else None,
                # fmax.reduce: nanmax's answer (NaNs skipped, NaN when all are) without its copies
                cop_use=float(np.fmax.reduce(cop_use[rows])) if some else 0.0,
                friction=float(np.fmax.reduce(mar[rows, SM.friction_ratio])) if some else 0.0,
                completed=bool(completed)))
        return out


# Controller keywords a simulation passes through (ControllerConfig's fields but those it sets itself).
CONTROLLER_OPTIONS = tuple(f.name for f in fields(ControllerConfig) if f.name not in ("law", "hold", "replanner")) \
    + ("replanner_options",)


def sim_config(*, law: str = DEFAULT_LAW, controller_options: Optional[dict] = None, dt=1e-3, **settings) -> SimConfig:
    """A SimConfig from simulate's keywords: `settings` are SimConfig fields, controller_options the
    Controller's keywords (CONTROLLER_OPTIONS); the controller's hold is the tick dt."""
    opts = dict(controller_options or {})
    bad = sorted(set(opts) - set(CONTROLLER_OPTIONS))
    if bad:
        raise InputError(f"unknown controller option(s) {', '.join(bad)}; expected {', '.join(CONTROLLER_OPTIONS)}")
    replanner = opts.pop("replanner_options", None)
    from ..core.controller import ReplannerConfig
    hold = float(dt) if isinstance(dt, (int, float)) and not isinstance(dt, bool) else 0.0
    ctrl = ControllerConfig(law=law, hold=hold if math.isfinite(hold) and hold >= 0 else 0.0,
                            replanner=ReplannerConfig.of(replanner), **opts)
    settings["pushes"] = tuple(settings.get("pushes", ()))
    return SimConfig(dt=dt, controller=ctrl, **settings)


def prepare(model, graphs, scenario, config: SimConfig):
    """The model, graphs (defaults: load them) and the resolved scenario of a run, checked together."""
    from contract import graphfile
    from ..core.model import load_model

    model = load_model() if model is None else model
    graphs = graphfile.load_graphs(model=model) if graphs is None else graphs
    sc = resolve(scenario)
    sc.check(graphs)
    if config.plant_params is not None and len(config.plant_params) != graphs.params.shape[0]:
        raise InputError(f"plant_params must be {graphs.params.shape[0]} finite positive numbers "
                         f"in the layout {', '.join(graphs.param_layout)}")
    return model, graphs, sc


def simulate(scenario=None, noise: float = 0.0, model_error: float = 0.0, seed: int = 0, *, model=None,
             graphs=None, dt: float = 1e-3, law: str = DEFAULT_LAW, plant_params=None, pushes=(),
             late_limit: float = 0.15, hip_min: float = 0.35, friction_limit: Optional[float] = None,
             max_time: float = 120.0, controller_options: Optional[dict] = None,
             model_error_legs: str = "alike", config: Optional[SimConfig] = None, plant: str = "rigid",
             plant_options: Optional[dict] = None) -> SimResult:
    """Simulate a scenario in closed loop, on the project's rigid-contact plant or on MuJoCo.

    Parameters
    ----------
    scenario : None (the paper's), a Scenario, a mapping, or a TOML path
    noise : float
        Uniform white noise on the controller-to-robot torque, +-noise times its norm, per tick.
    model_error : float
        The plant's physical parameters each off by up to +-model_error (relative), drawn from seed.
    seed : int
        Seeds the model error, the noise and level 3's sampling.
    model, graphs : Model, GraphSet, optional
        Default: runtime.load_model() and runtime.load_graphs(model=model).
    dt : float
        The control tick (s); the controller holds each torque over it.
    law : str
        A controller variant (runtime.Controller; default DEFAULT_LAW, "level1" is the paper's).
    plant_params : array, optional
        The plant's parameter vector (overrides model_error).
    pushes : sequence of Push
    late_limit, hip_min, friction_limit, max_time : float
        The simulator's checks (SimConfig).
    controller_options : dict, optional
        More Controller keywords (omega, guard, clamp, late, seed, replanner_options).
    model_error_legs : "alike" (default, the paper's symmetric robot) or "apart" (each leg on its own).
    config : SimConfig, optional
        All of the above at once (then the keywords other than scenario, model and graphs are unused).
    plant : "rigid" or "mujoco"
        "rigid" (default): the model the controller was derived from (pinned stance foot, massless
        feet, instantaneous impacts). "mujoco": a soft-contact MuJoCo plant with massive feet, fed to
        the controller as a robot's sensors would (runtime.sim.mujoco_plant; docs/mujoco.md; needs
        the `mujoco` package).
    plant_options : dict, optional
        The MuJoCo plant's settings (foot_mass, contact_time, timestep, friction, tilt_limit).

    Returns
    -------
    SimResult

    Raises
    ------
    InputError
        Bad numbers, an unknown law, model_error_legs, option, graph or start waypoint.
    """
    if plant not in PLANTS:
        raise InputError(f"plant must be one of {', '.join(map(repr, PLANTS))}, got {plant!r}")
    if plant == "mujoco":
        if friction_limit is not None:
            raise InputError("friction_limit does not apply to the MuJoCo plant (its friction is MuJoCo's: "
                             "plant_options={'friction': ...})")
        from .mujoco_plant import simulate_mujoco
        return simulate_mujoco(scenario, noise, model_error, seed, model=model, graphs=graphs, dt=dt, law=law,
                               plant_params=plant_params, pushes=pushes, late_limit=late_limit, hip_min=hip_min,
                               max_time=max_time, controller_options=controller_options,
                               model_error_legs=model_error_legs, config=config, **(plant_options or {}))
    if plant_options:
        raise InputError("plant_options apply to plant='mujoco' only")
    if config is None:
        config = sim_config(noise=noise, model_error=model_error, model_error_legs=model_error_legs, seed=seed,
                            dt=dt, law=law, plant_params=plant_params, pushes=pushes, late_limit=late_limit,
                            hip_min=hip_min, friction_limit=friction_limit, max_time=max_time,
                            controller_options=controller_options)
    model, graphs, sc = prepare(model, graphs, scenario, config)
    return Simulator(model, graphs, sc, config).run()


__all__ = ["simulate", "SimConfig", "Push", "perturbed_params", "Simulator", "Outcome", "MARGIN_NAMES"]
