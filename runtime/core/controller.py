"""The graph-following controller (paper section 3.4) with level-1 feedback.

It holds the active graph and the current waypoint. At each waypoint it takes the active graph's edge
(source, target, h) and, during it, applies u_I = inverse dynamics of u_hat*(t) on the measured state,
u_hat* being the cubic from the state measured at the waypoint (replacing the stored xs) to the target.
Switching speed is switching the active graph (`set_graph`), at any time; it takes effect at the next
waypoint.

Events that do not come on schedule (documented rule, docs/closed-loop.md):
- an edge to an ordinary waypoint ends when its time h has run out; the measured state is then the
  start of the next edge;
- an edge to an impact waypoint ends when the swing foot lands, early or late. Landing early, the
  controller continues at once from the landing waypoint. Past h, u_hat holds its final value (the
  torque stays continuous; the swing foot keeps descending) until the foot lands; the simulator calls a
  run a fall when it has not landed `late_limit` seconds after h;
- a landing during an edge to an ordinary waypoint (the swing foot scuffs the ground early) is taken
  as the landing the active graph's path was heading for: the controller follows the path from the
  edge's target to its next impact waypoint and continues from that one's landing waypoint.
A landing into a mode that the expected landing waypoint does not have falls back to the nearest
ordinary waypoint of the new mode (state distance).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Optional

import numpy as np

from contract import layouts
from contract.layouts import Feedback, LateRule

from .errors import InputError
from .modes import Mode

LAWS = ("level1", "tracking", "replan", "level2", "level3")
DEFAULT_LAW = "level2"   # docs/robustness.md: the variant that holds the most, measured (level 3 less under model error)
LEVEL = {"level1": 1, "tracking": 1, "replan": 1, "level2": 2, "level3": 3}
REPLAN_MIN = 0.1    # s: the re-planning law re-plans until this long before the arrival, then follows
                    # the last plan (docs/closed-loop.md: the rule for a segment's last instants)
# Past a heel strike's planned time (contract.layouts.LateRule): hold the plan's final acceleration,
# zero the stance ankle torque, or hold the plan's final torque.
LATE = {r.label: r for r in LateRule}
CHECK_PERIOD = 0.02     # s: levels 2 and 3 re-check the segment from the measured state this often
CHECK_TAIL = 0.03       # s: and not in a segment's last instants (a short horizon's plan is no test)
GUARD = layouts.GUARD.cop    # the contact guard's usable fraction of the sole (model/closed_loop.py)
CLAMP = layouts.CLAMP_COP    # the ankle clamp's (docs/robustness.md: measured over 0.8..1.0)
TRACKING_OMEGA = 20.0   # rad/s: the tracking law's error dynamics e'' + 2 w e' + w^2 e = 0 (critical)
_MODES = frozenset(Mode._value2member_map_)
_F64, _SHAPE_X = np.dtype(np.float64), (layouts.NX,)


def _sole_fraction(value, name, default) -> float:
    """A fraction of the sole in [0, 1] (0: off); None takes the law's default."""
    if value is None:
        return float(default)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not (
            np.isfinite(value) and 0 <= value <= 1):
        raise InputError(f"{name} must be a fraction of the sole in [0, 1] (0: off), got {value!r}")
    return float(value)


@dataclass(frozen=True)
class ReplannerConfig:
    """The level-2/3 search's budgets (runtime.core.replanning): stored candidates ranked and checked,
    sampled targets, segments per compiled call; limits: the online region (None: ONLINE limits)."""

    candidates: int = 16
    samples: int = 16
    batch: int = 8
    limits: Optional[object] = None

    def __post_init__(self):
        for f in ("candidates", "samples", "batch"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < (1 if f == "batch" else 0):
                raise InputError(f"replanner {f} must be an integer >= {1 if f == 'batch' else 0}, got {v!r}")

    @classmethod
    def of(cls, options) -> "ReplannerConfig":
        if isinstance(options, cls):
            return options
        options = dict(options or {})
        known = {f.name for f in fields(cls)}
        bad = sorted(set(options) - known)
        if bad:
            raise InputError(f"unknown replanner option(s) {', '.join(bad)}; expected {', '.join(sorted(known))}")
        return cls(**options)


@dataclass(frozen=True)
class ControllerConfig:
    """How a Controller runs, checked once (see Controller for each field's meaning).

    guard, clamp, late: None takes the law's default (level1: none, "acceleration"; the others:
    GUARD, CLAMP, "torque")."""

    law: str = DEFAULT_LAW
    hold: float = 0.0
    omega: float = TRACKING_OMEGA
    guard: Optional[float] = None
    clamp: Optional[float] = None
    late: Optional[str] = None
    seed: int = 0
    replanner: ReplannerConfig = field(default_factory=ReplannerConfig)

    def __post_init__(self):
        if self.law not in LAWS:
            raise InputError(f"unknown control law {self.law!r}; expected one of {', '.join(LAWS)}")
        for name in ("hold", "omega"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not (math.isfinite(v) and v >= 0):
                unit = "seconds" if name == "hold" else "rad/s"
                raise InputError(f"{name} must be a finite number of {unit} >= 0, got {v!r}")
        if self.late is not None and self.late not in LATE:
            raise InputError(f"unknown late-landing rule {self.late!r}; expected one of {', '.join(LATE)}")
        paper = self.law == "level1"
        object.__setattr__(self, "guard", _sole_fraction(self.guard, "guard", 0.0 if paper else GUARD))
        object.__setattr__(self, "clamp", _sole_fraction(self.clamp, "clamp", 0.0 if paper else CLAMP))
        object.__setattr__(self, "late", self.late or ("acceleration" if paper else "torque"))
        object.__setattr__(self, "hold", float(self.hold))
        object.__setattr__(self, "omega", float(self.omega))
        object.__setattr__(self, "replanner", ReplannerConfig.of(self.replanner))

    @property
    def level(self) -> int:
        return LEVEL[self.law]

    def feedback(self) -> Feedback:
        """The compiled law's options for this configuration."""
        tracked = self.law in ("tracking", "level2", "level3")
        kp, kd = (self.omega**2, 2 * self.omega) if tracked else (0.0, 0.0)
        return Feedback(replan=REPLAN_MIN if self.law == "replan" else 0.0, kp=kp, kd=kd, guard=self.guard,
                        late=LATE[self.late], clamp=self.clamp)


class ControllerError(RuntimeError):
    """The controller cannot continue: no edge from a waypoint in the active graph."""


@dataclass(frozen=True)
class Segment:
    """The edge being executed. t0: its start (controller clock, s); xs: the state measured there."""

    edge: int
    source: int
    target: int
    dest: int           # the waypoint the controller continues from after this edge
    mode: str
    impact: bool        # the target is an impact waypoint: the edge ends at the landing
    h: float
    t0: float
    xs: np.ndarray
    xf: np.ndarray
    graph: str
    anchored: bool = False  # re-planning law: xs re-anchored for the segment's last REPLAN_MIN s


class Controller:
    """Graph-following controller (docs/graph-method.md, 'Following a graph online').

    Parameters
    ----------
    model : Model
        The compiled library (runtime.load_model()).
    graphs : GraphSet
        The graph file (runtime.load_graphs()).
    graph : str, optional
        The active graph at the start (default "stand" when the file has it, else its first).
    params : array, optional
        The controller's model of the robot (default: the graph file's parameters).
    law : str
        "level1" (the paper: feedback only at waypoints), "tracking" (the same plan tracked with
        joint-space feedback of natural frequency `omega`, critically damped), "replan" (re-plan every
        tick toward the same target and arrival time, until REPLAN_MIN before it), "level2" (the
        default: tracking, and another stored target/duration when the graph's edge from the measured
        state would leave the region), "level3" (level 2, then sampled targets when no stored one is
        feasible); runtime/core/replanning.py has the search.
    hold : float
        How long the caller holds each torque (its control period, s); 0 for a continuous-time law.
        With a hold the law is evaluated at the hold's midpoint (model/closed_loop.py says why).
    omega : float
        The tracking laws' natural frequency (rad/s).
    guard : float, optional
        The contact guard: the feedback is scaled down where it would move the predicted CoP beyond
        this fraction of the sole (default GUARD for every law but level1; 0 turns it off).
    clamp : float, optional
        The ankle clamp: the stance ankle torque limited so that the predicted CoP stays within this
        fraction of the sole, where the plan itself would tip the foot (default CLAMP for every law
        but level1; 0 turns it off).
    late : str, optional
        What the law does past a heel strike's planned time while the foot has not landed (LATE:
        "acceleration", the default of level1; "torque", the others' default; "free-ankle").
    seed : int
        Seeds level 3's sampling.
    replanner_options : dict, optional
        ReplannerConfig fields (candidates, samples, batch, limits).
    config : ControllerConfig, optional
        All of law..replanner_options at once (then those keywords are unused).

    Raises
    ------
    InputError
        An unknown law, late rule or replanner option, a bad number, an unknown graph.
    """

    def __init__(self, model, graphs, graph: Optional[str] = None, params=None, law: str = DEFAULT_LAW,
                 hold: float = 0.0, omega: float = TRACKING_OMEGA, guard: Optional[float] = None,
                 clamp: Optional[float] = None, late: Optional[str] = None, seed: int = 0,
                 replanner_options: Optional[dict] = None, *, config: Optional[ControllerConfig] = None):
        self.model = model
        self.graphs = graphs
        if config is None:
            config = ControllerConfig(law=law, hold=hold, omega=omega, guard=guard, clamp=clamp, late=late,
                                      seed=seed, replanner=ReplannerConfig.of(replanner_options))
        self.config = config
        self.law, self.hold = config.law, config.hold
        # The compiled law's selector: the paper's law as it is; the others guard the contact and let
        # the foot fall in when late.
        self.feedback = config.feedback()
        self.fb = np.array(self.feedback.vector())
        self._last_t = -math.inf
        self.params = np.array(graphs.params if params is None else params, dtype=np.float64)
        names = list(graphs.graphs)
        # A robot starts standing: "stand" when the file has it, else its first graph.
        self.active = graph if graph is not None else ("stand" if "stand" in names else names[0])
        self._check_graph(self.active)
        self.requested: Optional[str] = None
        self.node: Optional[int] = None
        self.segment: Optional[Segment] = None
        self.history: list = []   # (time, waypoint index, how): "start", "arrive", "land", "land-early",
        #   "level2", "level3" (a continuation other than the graph's edge), "no-alternative"
        wp = graphs.waypoints
        self._impact = np.asarray(graphs.after_impact) >= 0
        self._modes = np.asarray(graphs.modes)
        self._wp = np.asarray(wp, dtype=np.float64)
        # The law with its own buffers: a segment's inputs are written when it begins (see _bound_law),
        # a step writes only x and t.
        # It is the law specialized to this feedback (contract.layouts.law_variant): the same numbers,
        # only the branches this feedback takes.
        var = layouts.law_variant(self.feedback)
        self._law = {m: model.function("law_" + var + m).bind("x", "t") for m in Mode}
        self._bound = None      # (segment, fb, params) the law's held inputs were written for
        self._due = None        # (segment, next check, anchor time, check time) of the fast path
        self.level = config.level
        self.replanner = None
        self._next_check = np.inf
        if self.level >= 2:
            from .replanning import Replanner
            rc = config.replanner
            self.replanner = Replanner(model, graphs, self.params, limits=rc.limits, candidates=rc.candidates,
                                       samples=rc.samples, batch=rc.batch, seed=config.seed)

    # ---- graph switching --------------------------------------------------------------------
    def _check_graph(self, name):
        if name not in self.graphs.graphs:
            raise InputError(f"no graph {name!r}; the graph file has {', '.join(self.graphs.graphs)}")

    def set_graph(self, name: str) -> None:
        """Request the active graph; it takes effect at the next waypoint."""
        self._check_graph(name)
        self.requested = name

    # ---- waypoints and edges ----------------------------------------------------------------
    def nearest(self, x, mode: str) -> int:
        """The ordinary waypoint of `mode` closest to state x (Euclidean in x)."""
        ok = (~self._impact) & (self._modes == mode)
        if not ok.any():
            raise ControllerError(f"the graph file has no ordinary waypoint in mode {mode}")
        idx = np.flatnonzero(ok)
        d = np.linalg.norm(self._wp[idx] - np.asarray(x, float), axis=1)
        return int(idx[np.argmin(d)])

    def start(self, t: float, x, mode: str, waypoint=None) -> Segment:
        """Begin at a waypoint (name or index; default the nearest ordinary one of `mode`)."""
        if waypoint is None:
            node = self.nearest(x, mode)
        elif isinstance(waypoint, str):
            node = self.graphs.index(waypoint)
        else:
            node = int(waypoint)
        if self._impact[node]:
            raise InputError(f"waypoint {self.graphs.waypoint_names[node]} is an impact waypoint; "
                             "start at an ordinary one")
        if self._modes[node] != mode:
            raise InputError(f"waypoint {self.graphs.waypoint_names[node]} is in mode "
                             f"{self._modes[node]}, the robot is in mode {mode}")
        self.history.append((float(t), node, "start"))
        return self._begin(t, x, node)

    def _begin(self, t, x, node) -> Segment:
        if self.requested is not None:
            self.active, self.requested = self.requested, None
        e = self.graphs.edge_of(self.active, node)
        if e < 0:
            raise ControllerError(f"graph {self.active!r} has no edge from waypoint "
                                  f"{self.graphs.waypoint_names[node]}")
        E = self.graphs.edges
        target, h, xf = int(E.target[e]), float(E.duration[e]), self._wp[int(E.target[e])].copy()
        mode = str(self._modes[node])
        if self.replanner is not None:
            choice = self._search(t, x, mode, xf, h, "")
            if choice is not None:
                e, target, h, xf = -1, choice.target, choice.h, choice.xf
        self.node = node
        self._next_check = float(t) + CHECK_PERIOD
        return self._set_segment(e, node, target, mode, h, t, x, xf)

    def _set_segment(self, edge, source, target, mode, h, t, x, xf) -> Segment:
        impact = bool(self._impact[target])
        dest = int(self.graphs.after_impact[target]) if impact else int(target)
        self.segment = Segment(edge=edge, source=source, target=int(target), dest=dest, mode=mode,
                               impact=impact, h=float(h), t0=float(t), xs=np.array(x, dtype=np.float64),
                               xf=xf, graph=self.active)
        return self.segment

    def check_time(self) -> Optional[float]:
        """When levels 2/3 next re-check the segment from the measured state (None: no more checks)."""
        seg = self.segment
        if self.replanner is None or seg is None or self._next_check > seg.t0 + seg.h - CHECK_TAIL:
            return None
        return self._next_check

    def check_due(self, t) -> bool:
        tc = self.check_time()
        return tc is not None and t >= tc - 1e-12

    def recheck(self, t: float, x) -> Segment:
        """Levels 2/3 during a segment: the plan from the measured state to the same target and arrival
        time; when it would leave the region, continue now toward the best feasible alternative."""
        seg = self._need()
        self._next_check = float(t) + CHECK_PERIOD
        choice = self._search(t, x, seg.mode, seg.xf, seg.t0 + seg.h - t, "-mid")
        if choice is None:
            return seg
        return self._set_segment(-1, seg.source, choice.target, seg.mode, choice.h, t, x, choice.xf)

    def _search(self, t, x, mode, xf, h, tag):
        """Level 2/3: None when the plan from the measured state to xf in h stays in the region, else
        the continuation found (module runtime.core.replanning), or None when there is none. History
        entries "level2"/"level3"/"no-alternative", plus `tag` ("-mid" during a segment)."""
        rp = self.replanner
        x = np.asarray(x, dtype=np.float64)
        if rp.check(mode, x, xf, h):
            return None
        choice = rp.search(self.active, mode, x, self.level)
        how = "no-alternative" if choice is None else "level%d" % choice.level
        self.history.append((float(t), -1 if choice is None else choice.target, how + tag))
        return choice

    def arrive(self, t: float, x) -> Segment:
        """The segment's time has run out at an ordinary target: continue from it."""
        seg = self._need()
        if seg.impact:
            raise ControllerError("arrive() at an impact target; the segment ends at the landing (land())")
        self.history.append((float(t), seg.target, "arrive"))
        return self._begin(t, x, seg.target)

    def landing_waypoint(self, mode: str) -> tuple:
        """(waypoint, how) the controller continues from after a landing into `mode` (module doc)."""
        seg = self._need()
        if seg.impact:
            node, how = seg.dest, "land"
        else:
            # Follow the active graph's path from the target to its next impact waypoint.
            node, how, seen = seg.target, "land-early", set()
            while not self._impact[node] and node not in seen:
                seen.add(node)
                e = self.graphs.edge_of(self.active, node)
                if e < 0:
                    break
                node = int(self.graphs.edges.target[e])
            node = int(self.graphs.after_impact[node]) if self._impact[node] else -1
        if node < 0 or self._modes[node] != mode:
            return -1, how + "-nearest"
        return node, how

    def land(self, t: float, x, mode: str) -> Segment:
        """The swing foot has landed; x is the state just after the impact, mode the new stance."""
        node, how = self.landing_waypoint(mode)
        if node < 0:
            node = self.nearest(x, mode)
        self.history.append((float(t), node, how))
        return self._begin(t, x, node)

    def _need(self) -> Segment:
        if self.segment is None:
            raise ControllerError("the controller has not started; call start() or step()")
        return self.segment

    # ---- one step at a time -----------------------------------------------------------------
    def step(self, t: float, x, mode: str) -> np.ndarray:
        """u_I for the measured state x in stance mode `mode` at time t, for a user's own loop.

        Parameters
        ----------
        t : float
            The controller's clock (s): finite, never earlier than the previous call's.
        x : array (10,)
            The measured state [q; v] (docs/conventions.md), finite.
        mode : "L" or "R"
            Which foot is on the ground.

        Returns
        -------
        ndarray (5,)
            u_I: hip_l, hip_r, knee_l, knee_r torques and the stance ankle's (N m).

        Raises
        ------
        InputError
            A bad t, x or mode. ControllerError: the active graph has no edge from a waypoint.


        The first call starts at the nearest waypoint. A change of mode is taken as a landing; an
        ordinary target is reached when t passes the segment's end.
        """
        if mode not in _MODES:
            raise InputError(f"mode must be 'L' or 'R', got {mode!r}")
        # The common case first (a float t, a float64 vector x), each check as cheap as it can be.
        if not (type(t) is float or type(t) is np.float64) or not -math.inf < t < math.inf:
            if isinstance(t, bool) or not isinstance(t, (int, float, np.floating, np.integer)) or not math.isfinite(t):
                raise InputError(f"t must be a finite number of seconds, got {t!r}")
        if t < self._last_t:
            raise InputError(f"t = {t!r} s is earlier than the previous step's {self._last_t!r} s; "
                             "time must not go backwards (start a new Controller for a new run)")
        if not (type(x) is np.ndarray and x.dtype is _F64 and x.shape == _SHAPE_X and x.dot(x) < math.inf):
            x = self._checked_state(x)
        self._last_t = float(t)
        seg = self.segment
        if seg is None:
            seg = self.start(t, x, mode)
        elif mode != seg.mode:
            seg = self.land(t, x, mode)
        else:
            while not seg.impact and t - seg.t0 >= seg.h - 1e-12:
                seg = self.arrive(seg.t0 + seg.h, x)
        due = self._due
        if due is None or due[0] is not seg or due[1] != self._next_check:
            due = self._due = (seg, self._next_check, self.anchor_time(), self.check_time())
        # anchor_due(t) and check_due(t), from the times cached for this segment
        if due[2] is not None and t >= due[2] - 1e-12:
            seg = self.reanchor(t, x)
            due = self._due = (seg, self._next_check, self.anchor_time(), self.check_time())
        if due[3] is not None and t >= due[3] - 1e-12:
            seg = self.recheck(t, x)
        if self._bound is None or self._bound[0] is not seg or self._bound[1] is not self.fb \
                or self._bound[2] is not self.params:
            self._bind_law(seg)
        return self._law[mode].call(x, t - seg.t0)

    def _bind_law(self, seg) -> None:
        """Write the segment's inputs into both modes' laws (read again whenever the segment, fb or
        params is replaced by another object)."""
        for law in self._law.values():
            law.set(xs=seg.xs, xf=seg.xf, h=seg.h, hold=self.hold, fb=self.fb, p=self.params)
        self._bound = (seg, self.fb, self.params)

    @staticmethod
    def _checked_state(x) -> np.ndarray:
        try:
            x = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"x must be {layouts.NX} real numbers [q; v], got {x!r}") from None
        if x.shape != (layouts.NX,):
            raise InputError(f"x must be {layouts.NX} numbers [q; v], got shape {x.shape}")
        if not np.isfinite(x).all():
            bad = np.flatnonzero(~np.isfinite(x)).tolist()
            raise InputError(f"x must be finite; entries {bad} are {x[bad].tolist()} (x = [q; v], "
                             "q = theta_body, hip_l, hip_r, knee_l, knee_r)")
        return x

    def anchor_time(self) -> Optional[float]:
        """When the re-planning law stops re-planning in the current segment (None: it does not)."""
        seg = self.segment
        replan = self.feedback.replan
        if seg is None or replan <= 0 or seg.anchored or seg.h <= replan:
            return None
        return seg.t0 + seg.h - replan

    def anchor_due(self, t) -> bool:
        ta = self.anchor_time()
        return ta is not None and t >= ta - 1e-12

    def reanchor(self, t: float, x) -> Segment:
        """The re-planning law's last instants: from now on follow the plan from the state measured
        now to the same target and arrival time (no more re-planning in this segment)."""
        seg = self._need()
        self.segment = replace(seg, xs=np.array(x, dtype=np.float64), t0=float(t),
                               h=float(seg.t0 + seg.h - t), anchored=True)
        return self.segment
