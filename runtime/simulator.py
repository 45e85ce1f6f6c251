"""The hybrid simulator: the plant's stance dynamics with the controller in the loop, impacts located
by root finding, contact checked at every tick.

The hot loop is compiled (model.closed_loop's tick_<mode>, chained by runtime.loop): one call
integrates a segment's control ticks of the *plant* (its own parameters) with the controller's law
inside, RK4 over each tick with the torque held. Python handles only what happens between calls: events, the controller's waypoint
bookkeeping, the log. An impact is the swing ankle reaching the ground (its height above the stance
ankle crossing zero downward), located inside its tick by the Illinois method on the tick's length,
never taken from the schedule. A run ends as a fall, with its time and cause, when the contact breaks
(lambda_y <= 0, the centre of pressure off the sole, the friction ratio over a bound if one is set), an
impact is not a valid one (A.12: no upward impulse, the old foot does not lift off), the hip drops below
`hip_min`, the foot does not land `late_limit` after the plan, or a number stops being finite.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .controller import DEFAULT_LAW, Controller
from .errors import InputError
from .loop import TickLoop
from .result import MARGIN_NAMES, PhaseResult, SimResult
from .scenario import resolve

EVENT = {"L": "LR", "R": "RL"}
OTHER = {"L": "R", "R": "L"}
LEG = {"L": 0, "R": 1}
GROUND_TOL = 1e-9   # m: a swing ankle this close to the ground at a tick's start is on it (just lifted)
ROOT_TOL = 1e-12    # s: the impact time's bracket


@dataclass(frozen=True)
class Push:
    """A horizontal (and optionally vertical) impulse on the body's centre of mass at time t (N s)."""

    t: float
    impulse_x: float
    impulse_y: float = 0.0


LEGS = ("alike", "apart")   # how model error treats the two legs (perturbed_params)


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


class _Log:
    """Rows appended in chunks; concatenated once at the end."""

    def __init__(self):
        self.t, self.x, self.mode, self.u, self.lam, self.mar, self.sx = [], [], [], [], [], [], []
        self.listener = None   # called with (t, x, u, mode) of every row: the controller's measurements

    def add(self, t, x, mode, u, lam, mar, sx):
        """Copies: the arrays may be views of the hot loop's buffers, which the next run overwrites."""
        n = len(t)
        if self.listener is not None:
            self.listener(t, x, u, mode)
        self.t.append(np.array(t, float))
        self.x.append(np.array(x, float).reshape(n, 10))
        self.mode.append(np.full(n, mode))
        self.u.append(np.array(u, float).reshape(n, 5))
        self.lam.append(np.array(lam, float).reshape(n, 2))
        self.mar.append(np.array(mar, float).reshape(n, 6))
        self.sx.append(np.full(n, sx))

    def arrays(self):
        cat = lambda a, shape: np.concatenate(a) if a else np.zeros(shape)
        return (cat(self.t, (0,)), cat(self.x, (0, 10)), cat(self.mode, (0,)).astype("<U1"),
                cat(self.u, (0, 5)), cat(self.lam, (0, 2)), cat(self.mar, (0, 6)), cat(self.sx, (0,)))


class Simulator:
    """One run. Use `simulate()`; this class holds the loop's state."""

    def __init__(self, model, graphs, scenario, noise, model_error, seed, dt, law, plant_params,
                 pushes, late_limit, hip_min, friction_limit, max_time, controller_options=None,
                 model_error_legs="alike"):
        self.m, self.g = model, graphs
        self.sc = scenario
        self.noise, self.dt = noise, dt
        self.late_limit, self.hip_min, self.friction_limit, self.max_time = late_limit, hip_min, friction_limit, max_time
        self.pc = np.array(graphs.params, dtype=np.float64)
        rng_p = np.random.default_rng([seed, 1])
        self.rng = np.random.default_rng([seed, 2])
        if plant_params is not None:
            self.pp = np.array(plant_params, dtype=np.float64)
        elif model_error > 0:
            self.pp = perturbed_params(self.pc, graphs.param_layout, model_error, rng_p, model_error_legs)
        else:
            self.pp = self.pc.copy()
        self.ctrl = Controller(model, graphs, graph=scenario.phases[0].graph, law=law, hold=dt,
                               **(controller_options or {}))
        self.pushes = sorted(pushes, key=lambda p: p.t)
        self.loops = {m: TickLoop(model, m) for m in "LR"}
        self._segment_loaded = {}
        self.tick = {m: model.function("tick_" + m) for m in "LR"}
        self.log = _Log()
        if getattr(self.ctrl, "estimator", None) is not None:
            self.log.listener = self.ctrl.observe
        self.events, self.waypoints, self.segments = [], [], []
        self.phase_marks = []   # (phase index, start time)
        self.failure: Optional[tuple] = None
        idx = {n: i for i, n in enumerate(graphs.param_layout)}
        self.w_toe, self.w_heel = self.pp[idx["w_toe"]], self.pp[idx["w_heel"]]

    # ---- the loop ---------------------------------------------------------------------------
    def execute(self):
        g, ctrl = self.g, self.ctrl
        node = g.index(self.sc.start)
        self.x = np.array(g.waypoints[node], dtype=np.float64)
        self.mode = str(g.modes[node])
        self.t, self.sx = 0.0, 0.0
        self.phase, self.phase_impacts, self.rest_since = 0, 0, None
        self.phase_marks.append((0, 0.0))
        seg = ctrl.start(0.0, self.x, self.mode, node)
        self._note_segment(seg)
        self.waypoints.append((0.0, g.waypoint_names[node], 0.0))
        push_i = 0
        while self.failure is None:
            seg = ctrl.segment
            tau = self.t - seg.t0
            end = seg.h if not seg.impact else seg.h + self.late_limit
            if push_i < len(self.pushes):
                end = min(end, self.pushes[push_i].t - seg.t0)
            for tc in (ctrl.anchor_time(), ctrl.check_time()):
                if tc is not None:
                    end = min(end, tc - seg.t0)
            if self.t >= self.max_time:
                self._fail(self.t, f"the scenario did not finish within max_time = {self.max_time} s")
                break
            result = self._chunk(seg, tau, end)
            if result == "continue":
                continue
            if result == "event":
                if self._impact(seg):
                    continue
                break
            if result == "fail":
                break
            # Reached `end` without an event.
            if ctrl.anchor_due(self.t):
                ctrl.reanchor(self.t, self.x)
                continue
            if ctrl.check_due(self.t):
                self._recheck(seg)
                continue
            if push_i < len(self.pushes) and abs(self.t - self.pushes[push_i].t) < 1e-12:
                self._push(self.pushes[push_i])
                push_i += 1
                # The measured velocity jumps: levels 2/3 re-check at this tick, not at the next period.
                if self.failure is None and ctrl.check_time() is not None:
                    self._recheck(seg)
                continue
            if seg.impact:
                self._fail(self.t, f"no landing within {self.late_limit} s after the planned "
                                   f"{seg.h:.4f} s edge {g.waypoint_names[seg.source]}->"
                                   f"{g.waypoint_names[seg.target]}")
                break
            if self._arrive(seg):
                break
        self._final_row()

    def _chunk(self, seg, tau, end):
        """Run the ticks from segment time tau toward `end` in one C call (past the planned end of an
        impact edge, a few at a time); log them; detect problems and the impact."""
        dt = self.dt
        left = end - tau
        if left <= 1e-12:
            return "end"
        k_need = int(math.ceil(left / dt - 1e-9))
        # Up to the planned end in one go; past it (a late landing) in short runs.
        to_h = seg.h - tau
        k = k_need if to_h <= 1e-12 and k_need <= 16 else min(k_need, max(int(math.ceil(to_h / dt - 1e-9)), 16))
        loop = self.loops[self.mode]
        loop.reserve(k)
        per = loop.per
        taus = per["t"][:k]
        taus[:] = tau + dt * np.arange(k)
        dts = per["dt"][:k]
        dts[:] = dt
        if k == k_need:
            dts[k - 1] = left - dt * (k - 1)
        per["hold"][:k] = dts
        w = per["w"][:k]
        if self.noise > 0:
            w[:] = self.rng.uniform(-self.noise, self.noise, size=(k, 5))
        else:
            w[:] = 0.0
        if self._segment_loaded.get(self.mode) is not seg:
            loop.set_segment(seg.xs, seg.xf, seg.h, self.ctrl.fb, self.ctrl.params, self.pp)
            self._segment_loaded[self.mode] = seg
        loop.run(self.x, k)
        S, out = loop.S, loop.out
        starts, X = S[:k], S[1:k + 1]
        U, LAM, mar = out["u"][:k], out["lam"][:k], out["margins"][:k]
        clr, hip = out["clearance_next"][:k, 0], out["hip_height_next"][:k, 0]
        # One pass: any row with a problem at its start, an impact or a stuck foot at its end.
        finite = np.isfinite(X).all(1) & np.isfinite(U).all(1) & np.isfinite(mar).all(1)
        problem = ~finite | (mar[:, 0] <= 0) | (mar[:, 2] < 0) | (mar[:, 3] < 0)
        if self.friction_limit is not None:
            problem |= mar[:, 5] > self.friction_limit
        lifted = mar[:, 4] > GROUND_TOL
        ended = clr <= 0
        low = hip < self.hip_min
        flags = problem | ended | low
        ts = seg.t0 + taus
        if not flags.any():
            self.log.add(ts, starts, self.mode, U, LAM, mar, self.sx)
            self.x = X[k - 1].copy()
            self.t = seg.t0 + taus[k - 1] + dts[k - 1]
            return "end" if k == k_need else "continue"
        kk = int(np.argmax(flags))
        self.log.add(ts[:kk + 1], starts[:kk + 1], self.mode, U[:kk + 1], LAM[:kk + 1], mar[:kk + 1], self.sx)
        if problem[kk]:
            # A problem at a tick's start ends the run there.
            self.x, self.t = starts[kk].copy(), ts[kk]
            self._fail(ts[kk], self._cause(mar[kk], finite[kk], X[kk], U[kk]))
            return "fail"
        if ended[kk] and not lifted[kk]:
            self.x, self.t = starts[kk].copy(), ts[kk]
            self._fail(ts[kk], "the swing ankle is on or below the ground without a landing "
                               "(it did not lift off, or started below the ground)")
            return "fail"
        if ended[kk]:
            # An impact inside tick kk: locate it.
            self._locate(seg, starts[kk].copy(), taus[kk], dts[kk], w[kk].copy(), U[kk].copy())
            return "event"
        self.x, self.t = X[kk].copy(), ts[kk] + dts[kk]
        self._fail(self.t, f"the hip dropped below {self.hip_min} m above the stance ankle")
        return "fail"

    def _locate(self, seg, x0, tau, dt, w, u):
        """Illinois root finding of the clearance over the tick's length s in (0, dt], the tick's torque
        held (its hold stays dt)."""
        tick = self.tick[self.mode]
        args = lambda s: tick(x0, seg.xs, seg.xf, seg.h, tau, s, dt, w, self.ctrl.fb, self.ctrl.params, self.pp)
        a, b = 0.0, dt
        fa = float(args(0.0)[3][4])
        out = args(b)
        fb = float(out[4])
        side = 0
        for _ in range(100):
            if b - a < ROOT_TOL:
                break
            c = b - fb * (b - a) / (fb - fa) if fb != fa else 0.5 * (a + b)
            if not a < c < b:
                c = 0.5 * (a + b)
            oc = args(c)
            fc = float(oc[4])
            if abs(fc) < 1e-13:
                b, out = c, oc
                break
            if fc <= 0:
                b, fb, out = c, fc, oc
                if side == -1:
                    fa *= 0.5
                side = -1
            else:
                a, fa = c, fc
                if side == 1:
                    fb *= 0.5
                side = 1
        self.x = np.array(out[0], dtype=np.float64)
        self.t = seg.t0 + tau + b
        self.u_at_event = np.array(u, dtype=np.float64)

    def _impact(self, seg) -> bool:
        """Apply the impact at (self.t, self.x); False (and a failure) if it is not a valid one."""
        m, old = self.m, self.mode
        new, ev = OTHER[old], EVENT[old]
        q, v = self.x[:5], self.x[5:]
        u = self.u_at_event
        _, lam = m.function("forward_" + old)(q, v, u, self.pp)
        mar = m.function("stance_margins_" + old)(q, v, u, self.pp)
        self.log.add([self.t], self.x[None], old, u[None], lam[None], mar[None], self.sx)
        im = m.function("impact_margins_" + ev)(q, v, self.pp)
        if not np.isfinite(im).all():
            self._fail(self.t, "non-finite state at the impact")
            return False
        if im[2] <= 0:
            self._fail(self.t, f"impact {ev}: the vertical impulse {im[2]:.3g} N s is not upward")
            return False
        if im[3] <= 0:
            self._fail(self.t, f"impact {ev}: the old stance foot does not lift off "
                               f"(lift-off speed {im[3]:.3g} m/s)")
            return False
        feet = m.function("feet")(q, self.pp)
        self.sx += feet[LEG[new], 0] - feet[LEG[old], 0]
        v_plus, _ = m.function("impact_" + ev)(q, v, self.pp)
        self.x = np.concatenate([q, v_plus])
        self.mode = new
        self.events.append((self.t, ev))
        # Phase bookkeeping before the controller continues: a switch takes effect at the landing.
        self.phase_impacts += 1
        ph = self.sc.phases[self.phase]
        if ph.strides is not None and self.phase_impacts >= ph.strides:
            if not self._next_phase():
                return False
        # A rest phase that still steps: caught here too (a robot walking on may never arrive at an
        # ordinary waypoint by time, only land).
        if self._unsettled():
            return False
        seg2 = self.ctrl.land(self.t, self.x, new)
        node = seg2.source
        err = float(np.linalg.norm(self.x - self.g.waypoints[node]))
        self.waypoints.append((self.t, self.g.waypoint_names[node], err))
        self._note_segment(seg2)
        return True

    def _arrive(self, seg) -> bool:
        """The segment's time ran out at an ordinary target. True when the scenario is over."""
        g = self.g
        err = float(np.linalg.norm(self.x - g.waypoints[seg.target]))
        self.waypoints.append((self.t, g.waypoint_names[seg.target], err))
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
        seg2 = self.ctrl.arrive(self.t, self.x)
        self._note_segment(seg2)
        return False

    def _unsettled(self) -> bool:
        """True (and a failure) when a rest phase has not come to rest within its settle time."""
        ph = self.sc.phases[self.phase]
        if ph.rest is None or self.t - self.phase_start() <= ph.settle:
            return False
        self._fail(self.t, f"phase {self.phase + 1} ({ph.graph}) did not come to rest within {ph.settle} s")
        return True

    def phase_start(self) -> float:
        return self.phase_marks[-1][1]

    def _next_phase(self) -> bool:
        """Move to the next phase (request its graph). False when the scenario is complete."""
        if self.phase + 1 >= len(self.sc.phases):
            self.done = True
            return False
        self.phase += 1
        self.phase_impacts, self.rest_since = 0, None
        self.phase_marks.append((self.phase, self.t))
        self.ctrl.set_graph(self.sc.phases[self.phase].graph)
        return True

    def _push(self, push):
        q, v = self.x[:5], self.x[5:]
        u = self.log.u[-1][-1]
        _, lam = self.m.function("forward_" + self.mode)(q, v, u, self.pp)
        mar = self.m.function("stance_margins_" + self.mode)(q, v, u, self.pp)
        self.log.add([self.t], self.x[None], self.mode, u[None], lam[None], mar[None], self.sx)
        v_plus, Lam = self.m.function("push_" + self.mode)(q, v, np.array([push.impulse_x, push.impulse_y]),
                                                          self.pp)
        if Lam[1] < 0:
            self._fail(self.t, f"the push ({push.impulse_x:g}, {push.impulse_y:g}) N s lifts the stance foot")
        self.x = np.concatenate([q, v_plus])

    def _recheck(self, seg):
        """Levels 2/3 re-check now; a new continuation is logged as a segment."""
        if self.ctrl.recheck(self.t, self.x) is not seg:
            self._note_segment(self.ctrl.segment)

    def _note_segment(self, seg):
        g = self.g
        self.segments.append((seg.t0, seg.edge, g.waypoint_names[seg.source], g.waypoint_names[seg.target],
                              seg.h, seg.graph))

    def _cause(self, mar, finite, x, u) -> str:
        if not finite:
            return "non-finite state or torque (numerical failure)"
        if mar[0] <= 0:
            return f"lambda_y = {mar[0]:.3g} N <= 0: the stance foot lifts off"
        if mar[2] < 0:
            return f"centre of pressure at {mar[1]:+.3f} m from the ankle, beyond the toe ({self.w_toe:.3f} m)"
        if mar[3] < 0:
            return f"centre of pressure at {mar[1]:+.3f} m from the ankle, behind the heel ({-self.w_heel:.3f} m)"
        return f"friction ratio {mar[5]:.3f} over the limit {self.friction_limit}"

    def _fail(self, t, cause):
        if self.failure is None:
            self.failure = (float(t), cause)

    def _final_row(self):
        """The state the run ended in, with the law's torque there (noise-free)."""
        seg = self.ctrl.segment
        tk = self.tick[self.mode]
        out = tk(self.x, seg.xs, seg.xf, seg.h, self.t - seg.t0, 0.0, self.dt, np.zeros(5), self.ctrl.fb,
                 self.ctrl.params, self.pp)
        if self.log.t and self.log.t[-1][-1] == self.t and np.array_equal(self.log.x[-1][-1], self.x):
            return
        self.log.add([self.t], self.x[None], self.mode, out[1][None], out[2][None], out[3][None], self.sx)

    # ---- the result -------------------------------------------------------------------------
    def result(self) -> SimResult:
        t, x, mode, u, lam, mar, sx = self.log.arrays()
        m, pp = self.m, self.pp
        K = len(t)
        (feet,) = m.batch("feet", q=x[:, :5], p=pp) if K else (np.zeros((0, 2, 2)),)
        st = np.where(mode == "L", 0, 1)
        hip = np.stack([sx - feet[np.arange(K), st, 0], -feet[np.arange(K), st, 1]], axis=1)
        ankles = hip[:, None, :] + feet
        kin = np.zeros(K)
        for md in "LR":
            sel = mode == md
            if sel.any():
                k_, _ = m.batch("energy_" + md, q=x[sel, :5], v=x[sel, 5:], p=pp)
                kin[sel] = k_
        success = self.failure is None
        phases = self._phases(t, x, mode, u, mar, hip, ankles)
        return SimResult(t=t, x=x, mode=mode, u=u, lam=lam, margins=mar, hip=hip, ankles=ankles,
                         kinetic=kin, events=list(self.events), waypoints=list(self.waypoints),
                         segments=list(self.segments), phases=phases, success=success,
                         failure=self.failure, params_plant=pp.copy(), params_controller=np.array(self.ctrl.params, dtype=np.float64),
                         settings=dict(self.settings))

    def _phases(self, t, x, mode, u, mar, hip, ankles) -> list:
        out = []
        t_end = float(t[-1]) if len(t) else 0.0
        ev_t = np.array([e[0] for e in self.events])
        # Landing foot positions: the new stance ankle at each impact (the row just before it).
        land_x = []
        for te, ev in self.events:
            i = int(np.searchsorted(t, te, side="left"))
            land_x.append(ankles[i, LEG[ev[1]], 0])
        land_x = np.array(land_x)
        dtk = np.diff(t, append=t[-1]) if len(t) else t
        st = np.where(mode == "L", 0, 1)
        v = x[:, 5:]
        omega = np.stack([v[:, 1], v[:, 2], v[:, 3], v[:, 4], v[:, 0] + np.where(st == 0, v[:, 1] + v[:, 3],
                                                                                 v[:, 2] + v[:, 4])], axis=1)
        power = np.abs(u * omega).sum(axis=1)
        cop = mar[:, 1]
        cop_use = np.where(cop >= 0, cop / self.w_toe, -cop / self.w_heel)
        for i, (pi, t0) in enumerate(self.phase_marks):
            t1 = self.phase_marks[i + 1][1] if i + 1 < len(self.phase_marks) else t_end
            completed = i + 1 < len(self.phase_marks) or self.failure is None
            ph = self.sc.phases[pi]
            sel = (t >= t0) & (t <= t1)
            rows = np.flatnonzero(sel)
            hx = np.interp([t0, t1], t, hip[:, 0]) if len(t) else np.zeros(2)
            dur = t1 - t0
            travel = hx[1] - hx[0]
            ie = np.flatnonzero((ev_t > t0 + 1e-12) & (ev_t <= t1 + 1e-12)) if len(ev_t) else np.array([], int)
            stride = period = steady = s_stride = s_period = None
            if len(ie) >= 1:
                prev = np.concatenate([[ie[0] - 1] if ie[0] > 0 else [], ie]).astype(int)
                if len(prev) >= 2:
                    strides = np.diff(land_x[prev])
                    periods = np.diff(ev_t[prev])
                    stride, period = float(strides.mean()), float(periods.mean())
                    a, b = prev[-2], prev[-1]
                    s_stride, s_period = float(strides[-1]), float(periods[-1])
                    ha, hb = np.interp([ev_t[a], ev_t[b]], t, hip[:, 0])
                    steady = float((hb - ha) / (ev_t[b] - ev_t[a]))
            work = float((power[rows] * dtk[rows]).sum()) if len(rows) else 0.0
            out.append(PhaseResult(
                graph=ph.graph, start=float(t0), end=float(t1), strides=int(len(ie)),
                mean_speed=float(travel / dur) if dur > 0 else 0.0, stride=stride, period=period,
                steady_speed=steady, steady_stride=s_stride, steady_period=s_period,
                energy_per_m=work / travel if travel > 1e-6 else None,
                cop_use=float(np.nanmax(cop_use[rows])) if len(rows) else 0.0,
                friction=float(np.nanmax(mar[rows, 5])) if len(rows) else 0.0, completed=bool(completed)))
        return out


def simulate(scenario=None, noise: float = 0.0, model_error: float = 0.0, seed: int = 0, *, model=None,
             graphs=None, dt: float = 1e-3, law: str = DEFAULT_LAW, plant_params=None, pushes=(),
             late_limit: float = 0.15, hip_min: float = 0.35, friction_limit: Optional[float] = None,
             max_time: float = 120.0, controller_options: Optional[dict] = None,
             model_error_legs: str = "alike") -> SimResult:
    """Simulate a scenario (None: the paper's) in closed loop; see SimResult for what comes back.

    noise: uniform white noise on the controller-to-robot torque, +-noise times its norm, per tick.
    model_error: the plant's physical parameters each off by up to +-model_error (relative), drawn from
    the seed; plant_params overrides it. model_error_legs: "alike" (default, the paper's symmetric
    robot: both legs off by the same factors) or "apart" (each leg on its own; the draw before this
    choice existed). dt: control tick (s). law: a controller variant (runtime.Controller;
    default DEFAULT_LAW, "level1" is the paper's);
    controller_options: more keywords for runtime.Controller (omega, guard, clamp, late, ...). pushes: Push objects.
    Refused with InputError: bad numbers, an unknown model_error_legs, graph or start waypoint.
    """
    from . import graphs as graphs_mod
    from .model import load_model

    noise = _number(noise, "noise", 0.0, 0.5)
    model_error = _number(model_error, "model_error", 0.0, 0.5)
    model_error_legs = _legs(model_error_legs, "model_error_legs")
    dt = _number(dt, "dt", 0.0, 0.02, lo_open=True)
    late_limit = _number(late_limit, "late_limit", 0.0, 5.0)
    hip_min = _number(hip_min, "hip_min", 0.0, 2.0)
    max_time = _number(max_time, "max_time", 0.0, 1e5, lo_open=True)
    if friction_limit is not None:
        friction_limit = _number(friction_limit, "friction_limit", 0.0, 100.0, lo_open=True)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    pushes = tuple(pushes)
    for p in pushes:
        if not isinstance(p, Push):
            raise InputError(f"pushes must be Push objects, got {type(p).__name__}")
    model = load_model() if model is None else model
    graphs = graphs_mod.load_graphs(model=model) if graphs is None else graphs
    sc = resolve(scenario)
    sc.check(graphs)
    if plant_params is not None:
        plant_params = np.asarray(plant_params, dtype=np.float64)
        if plant_params.shape != graphs.params.shape or not np.isfinite(plant_params).all() \
                or (plant_params <= 0).any():
            raise InputError(f"plant_params must be {graphs.params.shape[0]} finite positive numbers "
                             f"in the layout {', '.join(graphs.param_layout)}")
    sim = Simulator(model, graphs, sc, noise, model_error, int(seed), dt, law, plant_params, pushes,
                    late_limit, hip_min, friction_limit, max_time, controller_options, model_error_legs)
    sim.settings = {"scenario": sc.name, "noise": noise, "model_error": model_error,
                    "model_error_legs": model_error_legs, "seed": int(seed),
                    "dt": dt, "law": law, "late_limit": late_limit, "hip_min": hip_min,
                    "friction_limit": friction_limit,
                    "pushes": [[p.t, p.impulse_x, p.impulse_y] for p in pushes]}
    sim.execute()
    return sim.result()


__all__ = ["simulate", "Push", "perturbed_params", "Simulator", "MARGIN_NAMES"]
