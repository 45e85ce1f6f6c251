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

import ctypes
import math
from dataclasses import dataclass, field, fields, replace
from typing import Optional

import numpy as np

from contract import layouts
from contract.layouts import EDGE_MARGINS, Feedback, LateRule

from .adaptation import adopt, checked_params, make_estimator, path_targets
from .errors import InputError
from .modes import Mode
from .targets import CORRECTIONS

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
FALLBACK = 1.6   # scope "path": CoP use of a kept plan above which level 2 leaves the path (measured)
SCOPES = ("path", "prefer", "all")
TRACKING_OMEGA = 20.0   # rad/s: the tracking law's error dynamics e'' + 2 w e' + w^2 e = 0 (critical)
# Landings that take time (docs/mujoco.md: a real foot's impact lasts ms and rings), Controller(landing=):
LANDINGS = ("predict", "measured")
LANDING_SETTLE = 0.04   # s: after a predicted landing the law's state moves from the plan to the measurement
LANDING_TOL = 0.3       # rad/s: a landing measured within this of the impact map's prediction is rigid: as is
LANDING_POSTURE_TOL = 0.01  # rad: and a prediction this close in posture (and LANDING_TOL in velocity)
#                             to the landing waypoint is that waypoint's landing (no level-2 search)
LANDING_JUMP = 50.0     # rad/s^2: a measured velocity changing this much faster than planned: an impact
LANDING_LOOKBACK = 0.012  # s: how far back a landing looks for the last state before the impact began
SEARCH_DELAYS = (0, 1, 2)   # Controller(search_delay=): the class doc
WORK_BUDGET = 6e-6  # s: a quiet step runs the estimator's queued linearizations (at least one) for about this long
                    # (docs/performance.md, "The controller's deadline")
_MODES = frozenset(m.value for m in Mode)
_F64 = np.dtype(np.float64)
_SHAPE_X = (layouts.NX,)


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
    clearance_tol: Optional[float] = None   # m: None takes runtime.core.replanning.CLEARANCE_TOL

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
    # Walking on command under model error (docs/robustness.md, "Walking at the commanded speed"):
    estimate: object = None     # online identification: None (on for levels 2/3), bool, Estimator, dict
    targets: object = None      # impact waypoints corrected for the estimate: None ("symmetric" when
                                # estimating), False, or a targets.CORRECTIONS name
    adapt_checks: bool = True   # the region checks and ranking on the estimate too
    adapt_law: bool = True      # the law on the estimate
    scope: str = "path"         # level 2's alternatives: on the active graph's path, "prefer" it, "all"
    fallback: float = FALLBACK  # scope "path": leave the path when the kept plan's CoP use exceeds this
    landing: str = "predict"
    landing_settle: float = LANDING_SETTLE
    search_delay: int = 0       # a waypoint's work and a search in their tick (0), or over the next ticks (1, 2)

    def __post_init__(self):
        if self.landing not in LANDINGS:
            raise InputError(f"unknown landing rule {self.landing!r}; expected one of {', '.join(LANDINGS)}")
        v = self.landing_settle
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not (math.isfinite(v) and 0 <= v <= 1):
            raise InputError(f"landing_settle must be a number of seconds in [0, 1], got {v!r}")
        object.__setattr__(self, "landing_settle", float(v))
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
        if self.targets not in (None, False) + CORRECTIONS:
            raise InputError(f"targets must be None (the law's default), False or one of "
                             f"{', '.join(map(repr, CORRECTIONS))}, got {self.targets!r}")
        if self.scope not in SCOPES:
            raise InputError(f"scope must be one of {', '.join(SCOPES)}, got {self.scope!r}")
        fb = self.fallback
        if isinstance(fb, bool) or not isinstance(fb, (int, float, np.floating)) or not fb > 0:
            raise InputError(f"fallback must be a CoP use > 0 (inf: never), got {fb!r}")
        d = self.search_delay
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or int(d) not in SEARCH_DELAYS:
            raise InputError(f"search_delay must be one of {', '.join(map(str, SEARCH_DELAYS))} (ticks), got {d!r}")
        object.__setattr__(self, "search_delay", int(d))

    @property
    def level(self) -> int:
        return LEVEL[self.law]

    def feedback(self) -> Feedback:
        """The compiled law's options for this configuration."""
        tracked = self.law in ("tracking", "level2", "level3")
        kp, kd = (self.omega**2, 2 * self.omega) if tracked else (0.0, 0.0)
        return Feedback(replan=REPLAN_MIN if self.law == "replan" else 0.0, kp=kp, kd=kd, guard=self.guard,
                        late=LATE[self.late], clamp=self.clamp)


# The parts of the work search_delay spreads over ticks (_Pending.stage): a waypoint's estimate,
# adoption and check; a failed check's ranking, level 2, level 3.
_WAYPOINT, _RANK, _LEVEL2, _LEVEL3 = 1, 2, 3, 4


class _Pending:
    """Work left to a later tick (Controller search_delay): a waypoint's, or a level-2/3 search's
    after a failed check. The waypoint's or the check's time, state, mode and margins, the search's
    tag, source waypoint and limits, the segment it holds, the time of
    the tick that last took it up (asked) and the part to run next (stage)."""
    __slots__ = ("t", "x", "mode", "tag", "node", "no_later", "mg", "allowed", "seg", "asked", "stage",
                 "edge", "on_graph")

    def __init__(self, t, x, mode, tag, node, no_later, mg, allowed):
        self.t, self.x, self.mode, self.tag, self.node = t, x, mode, tag, node
        self.no_later, self.mg, self.allowed = no_later, mg, allowed
        self.seg, self.asked, self.stage = None, t, _RANK
        self.edge, self.on_graph = -1, False   # a waypoint's (stage 1): the graph's edge, the landing's


def _check_time(t) -> None:
    if isinstance(t, bool) or not isinstance(t, (int, float, np.floating, np.integer)) or not math.isfinite(t):
        raise InputError(f"t must be a finite number of seconds, got {t!r}")


def _checked_state(x) -> np.ndarray:
    try:
        x = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"x must be {layouts.NX} real numbers [q; v], got {x!r}") from None
    if x.shape != _SHAPE_X:
        raise InputError(f"x must be {layouts.NX} numbers [q; v], got shape {x.shape}")
    if not np.isfinite(x).all():
        bad = np.flatnonzero(~np.isfinite(x)).tolist()
        raise InputError(f"x must be finite; entries {bad} are {x[bad].tolist()} (x = [q; v], "
                         "q = theta_body, hip_l, hip_r, knee_l, knee_r)")
    return x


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
    estimate, targets, adapt_checks, adapt_law, scope, fallback
        Walking on command under model error (ControllerConfig; docs/robustness.md): the online
        estimate (default on for levels 2/3), the heel-strike targets corrected for it (None: the
        law's default, "symmetric" when estimating, from the first landing on; False; or a
        runtime.core.targets.CORRECTIONS name), what runs on the estimate, level 2's alternatives.
    landing : str
        What `step` does at a landing (a change of stance mode; docs/mujoco.md). "measured" starts
        the next edge from the state handed over, as it is. "predict" (the default) starts it from the
        controller's impact map applied to the last state measured before the impact began (the
        posture as measured), when the measurement is farther than LANDING_TOL from that prediction:
        a real foot's impact takes milliseconds and rings, and the velocities measured meanwhile are
        not the rigid post-impact ones the graph was planned for. For `landing_settle` s the law then
        runs on the plan's state blended into the measurement (weight smoothstep(t / settle)): the
        plan's own torques through the impact, the feedback back in as the contact settles. The edge
        that starts there absorbs the landing: levels 2/3 check it at its start (from the prediction;
        not even then when the prediction lies within LANDING_POSTURE_TOL and LANDING_TOL of the
        landing waypoint: the graph's own landing, otherwise judged by the estimate's error), not
        during it (its tracking error is the landing's, decaying; a re-plan over the edge's last tens
        of ms would read it as a plan leaving the region). A rigid impact (the project's simulator,
        which calls `land` itself) is measured within the tolerance and nothing changes.
    landing_settle : float
        The blend's window (s), default LANDING_SETTLE.
    search_delay : int
        For a real-time loop's deadline (docs/closed-loop.md, docs/performance.md "The worst step"):
        0 (the default) does a waypoint's work in its tick: the estimate adopted, the region check,
        the level-2/3 search when it fails. 1 runs the graph's edge for that tick on the parameters
        in use, adopts the estimate and makes the check at the next call of step (from the
        waypoint's time and state), and runs a failed check's search at the call after it (a
        re-check's search at the call after the re-check); a continuation found starts at the
        waypoint's or the check's time. 2 also spreads the search: its ranking, level 2's
        candidates and level 3's samples at a call each. The simulator runs the same schedule.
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
                 replanner_options: Optional[dict] = None, landing: str = "predict",
                 landing_settle: float = LANDING_SETTLE, *, config: Optional[ControllerConfig] = None,
                 estimate=None, targets=None, adapt_checks: bool = True, adapt_law: bool = True,
                 scope: str = "path", fallback: float = FALLBACK, search_delay: int = 0):
        self.model = model
        self.graphs = graphs
        if config is None:
            config = ControllerConfig(law=law, hold=hold, omega=omega, guard=guard, clamp=clamp, late=late,
                                      seed=seed, replanner=ReplannerConfig.of(replanner_options),
                                      landing=landing, landing_settle=landing_settle,
                                      estimate=estimate, targets=targets, adapt_checks=adapt_checks,
                                      adapt_law=adapt_law, scope=scope, fallback=fallback,
                                      search_delay=search_delay)
        self.config = config
        self.law, self.hold = config.law, config.hold
        # The compiled law's selector: the paper's law as it is; the others guard the contact and let
        # the foot fall in when late.
        self.feedback = config.feedback()
        self.fb = np.array(self.feedback.vector())
        self._last_t = -math.inf
        self.landing, self.landing_settle = config.landing, config.landing_settle
        self._recent: list = []        # (t, x, segment) in the current mode, the last LANDING_LOOKBACK s
        self._scan = None              # pre_impact's buffers and C arguments (_scan_buffers)
        self._idle_driven = False      # the loop calls idle(): step leaves the background work to it
        self._settle_from: Optional[float] = None   # a predicted landing's time, while its window lasts
        self.last_landing: Optional[dict] = None    # step's last landing: measured, predicted, used
        self._absorbing: Optional[Segment] = None   # the edge from a predicted landing (no mid checks)
        self._on_graph = False   # a predicted landing within its uncertainty of the landing waypoint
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
        # The law specialized to this feedback (contract.layouts.law_variant): the same numbers, only
        # the branches this feedback takes.
        self._law = {m: model.function("law_" + layouts.law_variant(self.feedback) + m) for m in Mode}
        # step's law with its own buffers, the segment's inputs written when it begins (_bind_law);
        # made at the first step (a simulation never calls step)
        self._bound_law = None
        self._bound = (None, None, None, None)   # (segment, fb, params, hold) the held inputs are for
        self._due = (None, None, None, None, None)   # step's anchor and check times (_due_times)
        # the plan's final torque per segment and parameters (the law's u_end; final_torque)
        self._final = {m: model.function("final_torque_" + m) for m in Mode}
        self._final_of = (None, None, None)   # (segment, params, {mode: u_end}) of the last final_torque
        self._traj = model.function("trajectory")
        self._H = {e: model.function("H_" + e) for e in ("LR", "RL")}
        self.level = config.level
        self.replanner = None
        self._next_check = np.inf
        if self.level >= 2:
            from .replanning import Replanner
            rc = config.replanner
            extra = {} if rc.clearance_tol is None else {"clearance_tol": rc.clearance_tol}
            self.replanner = Replanner(model, graphs, self.params, limits=rc.limits, candidates=rc.candidates,
                                       samples=rc.samples, batch=rc.batch, seed=config.seed, **extra)
            # step's quiet ticks draw a level-3 search's random numbers ahead of it (the same numbers)
            self.replanner.draws_ahead = self.level >= 3
        self._draws = self.replanner if self.level >= 3 else None   # step's quiet ticks look at it
        # Online identification (runtime/core/estimation.py, docs/robustness.md): the law, the checks
        # and the ranking run on the estimate, adopted at waypoints. Default on for levels 2 and 3.
        self.estimator = make_estimator(model, self.params, graphs.param_layout, config.estimate,
                                        default=self.level >= 2)
        self.fast = True   # step's fast path (False: the general one, the same numbers; for comparison)
        targets = ("symmetric" if self.estimator is not None else False) if config.targets is None else config.targets
        self.correct_targets = targets or None
        self._nominal_params = self.params.copy()
        self._abs_nominal = np.abs(self._nominal_params)
        self.adapt_checks, self.adapt_law = bool(config.adapt_checks), bool(config.adapt_law)
        self.estimate_params = None   # the estimate last adopted (None: none yet)
        self.landings = 0             # landings so far (target correction waits for the first)
        self.targets_corrected = False   # the impact targets corrected for an estimate yet
        self.scope, self.fallback = config.scope, float(config.fallback)
        self.search_delay = config.search_delay
        self._pending: Optional[_Pending] = None   # work left to a later tick (search_delay)
        self._paths = {}
        if self.correct_targets and params is not None:
            self.set_params(self.params, force=True)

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
        self._pending = None   # a search still pending was for the segment that ends here
        # search_delay: the waypoint's estimate, adoption and check at the next tick (resolve)
        later = bool(self.search_delay) and (self.estimator is not None or self.replanner is not None)
        if self.estimator is not None and not later:
            adopt(self, self.estimator.estimate())   # finite and positive by construction
        if self.requested is not None:
            self.active, self.requested = self.requested, None
        e = self.graphs.edge_of(self.active, node)
        if e < 0:
            raise ControllerError(f"graph {self.active!r} has no edge from waypoint "
                                  f"{self.graphs.waypoint_names[node]}")
        E = self.graphs.edges
        target, h, xf = int(E.target[e]), float(E.duration[e]), self._wp[int(E.target[e])].copy()
        mode = str(self._modes[node])
        if later:
            p = self._pending = _Pending(float(t), np.array(x, dtype=np.float64), mode, "", node, None, None, None)
            p.stage, p.asked, p.edge, p.on_graph = _WAYPOINT, self._tick_of(t), e, self._on_graph
        elif self.replanner is not None and not self._on_graph:
            choice = self._search(t, x, mode, xf, h, "", node)
            if choice is not None:
                e, target, h, xf = -1, choice.target, choice.h, choice.xf
        self.node = node
        self._next_check = float(t) + CHECK_PERIOD
        seg = self._set_segment(e, node, target, mode, h, t, x, xf)
        if self._pending is not None:
            self._pending.seg = seg
        return seg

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
        if self.replanner is None or seg is None or self._next_check > seg.t0 + seg.h - CHECK_TAIL \
                or seg is self._absorbing:
            return None
        return self._next_check

    def check_plan(self) -> Optional[tuple]:
        """(the next check's time, the period, the latest time a check may come) of levels 2/3 in the
        current segment, for a caller that makes the checks that pass itself (the simulator's chunk,
        codegen/batch.c gbmpc_chunk; checks_passed); None when check_time is."""
        tc = self.check_time()
        if tc is None:
            return None
        seg = self.segment
        return tc, CHECK_PERIOD, seg.t0 + seg.h - CHECK_TAIL

    def checks_passed(self, n: int, next_check: float) -> None:
        """n re-checks made by such a caller (check_plan) found the plan within the region, as recheck
        would (nothing changes but the count and the time of the next one, next_check)."""
        self._next_check = float(next_check)
        self.replanner.stats["checks"] += int(n)

    def check_due(self, t) -> bool:
        tc = self.check_time()
        return tc is not None and t >= tc - 1e-12

    def recheck(self, t: float, x, within: Optional[bool] = None) -> Segment:
        """Levels 2/3 during a segment: the plan from the measured state to the same target and arrival
        time; when it would leave the region, continue now toward the best feasible alternative.
        within: the region check of that plan already made by a caller (the simulator's chunk, on
        Replanner.bound_check), whose margins the replanner holds (bound_margins)."""
        seg = self._need()
        self._next_check = float(t) + CHECK_PERIOD
        before = self._pending
        choice = self._search(t, x, seg.mode, seg.xf, seg.t0 + seg.h - t, "-mid", seg.source,
                              (seg.target, seg.t0 + seg.h - t), within)
        if self._pending is not before:
            self._pending.seg = seg
        if choice is None:
            return seg
        return self._set_segment(-1, seg.source, choice.target, seg.mode, choice.h, t, x, choice.xf)

    def _search(self, t, x, mode, xf, h, tag, node=None, no_later=None, within=None, now=None):
        """Level 2/3: None when the plan from the measured state to xf in h stays in the region, else
        the continuation found (module runtime.core.replanning), or None when there is none. History
        entries "level2"/"level3"/"no-alternative", plus `tag` ("-mid" during a segment). within:
        that check made already (recheck). now: the time of the tick making the check (default t;
        search_delay leaves the search to the tick after it)."""
        rp = self.replanner
        x = np.asarray(x, dtype=np.float64)
        if within is None:
            ok, mg = rp.check_margins(mode, x, xf, float(h))
            if ok:
                return None
        else:
            rp.stats["checks"] += 1
            if within:
                return None
            mg = rp.bound_margins(mode)
        allowed = None
        if self.scope in ("path", "prefer") and node is not None:
            allowed = path_targets(self, self.active, node)
        p = _Pending(float(t), x, mode, tag, node, no_later, mg, allowed)
        if self.search_delay:   # held: the plan that failed runs this tick, the search at the next
            p.x, p.asked = x.copy(), self._tick_of(t if now is None else now)
            self._pending = p
            return None
        with rp.searching():   # one ranking for all the searches below
            choice = self._level2(p)
            if choice is None and self.level >= 3:
                choice = rp.level3(self.active, mode, x, allowed=allowed)
        return self._searched(p, choice)

    def _level2(self, p) -> Optional[object]:
        rp = self.replanner
        choice = rp.level2(self.active, p.mode, p.x, allowed=p.allowed, no_later=p.no_later)
        if choice is None and p.allowed is not None and (
                self.scope == "prefer" or float(p.mg[0, EDGE_MARGINS.cop_use_max]) > self.fallback):
            choice = rp.level2(self.active, p.mode, p.x)   # off the path: the kept plan would tip the foot
        return choice

    def _searched(self, p, choice):
        how = "no-alternative" if choice is None else "level%d" % choice.level
        self.history.append((p.t, -1 if choice is None else choice.target, how + p.tag))
        return choice

    # ---- work left to the next ticks (search_delay) ----------------------------------------------
    def resolve_time(self) -> Optional[float]:
        """When the pending work's next part runs (None: none is pending): the tick after the one
        that left it (hold after it, for a caller that runs ticks of `hold`, the simulator)."""
        p = self._pending
        if p is None or p.seg is not self.segment:
            return None
        return p.asked + self.hold

    def _tick_of(self, t) -> float:
        """The time of the tick doing work at time t: t, or step's own time when it is later (an
        arrival begins at the segment's end, inside the step that finds it)."""
        return max(float(t), self._last_t)

    def resolve_due(self, t) -> bool:
        tr = self.resolve_time()
        return tr is not None and t >= tr - 1e-12

    def resolve(self, t: float) -> Segment:
        """Run the pending work's next part at time t (a later tick than the one that left it): a
        waypoint's estimate, adoption and check (its search, when the check fails, at the tick
        after); a search: with search_delay 1 all of it, with 2 the ranking, then level 2 at the
        next tick and level 3 (when level 2 finds nothing) at the one after. A continuation found
        begins at the waypoint's or the check's time and state, as it would have then."""
        seg = self._need()
        new = self._resolve(t, seg)
        if new is not seg and self._absorbing is seg:   # a predicted landing's edge, replaced: so is its role
            self._absorbing = new
        return new

    def _resolve(self, t, seg) -> Segment:
        p = self._pending
        if p is None or p.seg is not seg:
            self._pending = None
            return seg
        if p.stage == _WAYPOINT:   # the estimate adopted, the target's state for it, the check
            self._pending = None
            if self.estimator is not None:
                adopt(self, self.estimator.estimate())
            xf = self._wp[seg.target].copy()
            if not np.array_equal(xf, seg.xf):   # corrected for the estimate: the segment as it would begin
                seg = self._set_segment(p.edge, p.node, seg.target, p.mode, seg.h, p.t, p.x, xf)
            if self.replanner is not None and not p.on_graph:
                self._search(p.t, p.x, p.mode, xf, seg.h, "", p.node, now=t)
                if self._pending is not None:
                    self._pending.seg = seg
            return seg
        rp, choice = self.replanner, None
        apart = self.search_delay >= 2   # each part at its own tick
        with rp.searching(resume=p.stage > _RANK):   # one ranking for the parts of one search
            if p.stage == _RANK:
                rp.ranked(self.active, p.mode, p.x)
                p.stage = _LEVEL2
                if apart:
                    p.asked = self._tick_of(t)
                    return seg
            if p.stage == _LEVEL2:
                choice = self._level2(p)
                p.stage = _LEVEL3
                if choice is None and self.level >= 3 and apart:
                    p.asked = self._tick_of(t)
                    return seg
            if choice is None and self.level >= 3:
                choice = rp.level3(self.active, p.mode, p.x, allowed=p.allowed)
        self._pending = None
        self._searched(p, choice)
        if choice is None:
            return seg
        return self._set_segment(-1, p.node, choice.target, p.mode, choice.h, p.t, p.x, choice.xf)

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
        self.landings += 1
        return self._begin(t, x, node)

    @property
    def waypoints(self) -> np.ndarray:
        """The waypoint states (n, 10) the controller's segments end at: the graph file's, or with the
        impact waypoints' postures corrected for the estimate (runtime/core/targets.py). The array in
        use (replaced when the estimate moves, never changed in place): read it, do not write it."""
        return self._wp

    def _need(self) -> Segment:
        if self.segment is None:
            raise ControllerError("the controller has not started; call start() or step()")
        return self.segment

    def set_params(self, params, force: bool = False) -> bool:
        """Run on another model of the robot from the next segment on: the law, the region checks and
        (when target correction is on) the impact waypoints' postures (runtime/core/targets.py).
        Adopted only when some entry moved by more than adaptation.ADOPT (relative to nominal) from
        the estimate in use, or `force`. True when adopted."""
        return adopt(self, checked_params(self, params), force)

    def observe(self, t, x, u, mode) -> None:
        """Measurements for the estimator: rows t (K,), x (K, 10), u (K, 5) applied from t on, mode
        (a string or (K,)); a no-op without an estimator."""
        if self.estimator is not None:
            self.estimator.add(t, x, u, mode)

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
        if not self.fast:
            return self._step_general(t, x, mode)
        if mode not in _MODES:
            raise InputError(f"mode must be 'L' or 'R', got {mode!r}")
        # The common case first (a float t, a float64 vector x), each check as cheap as it can be.
        if not (type(t) is float or type(t) is np.float64) or not -math.inf < t < math.inf:
            _check_time(t)
        if t < self._last_t:
            self._refuse_backwards(t)
        # finite: a sum of finite floats is finite unless it overflows (then the full check clears it)
        if not (type(x) is np.ndarray and x.dtype is _F64 and x.shape == _SHAPE_X
                and -math.inf < sum(x.tolist()) < math.inf):
            x = _checked_state(x)
        self._last_t = float(t)
        seg, raw, quiet = self.segment, x, True
        if seg is None:
            seg, quiet = self.start(t, x, mode), False
        elif mode != seg.mode:
            seg, quiet = self._landing(t, x, mode), False
        elif not seg.impact and t - seg.t0 >= seg.h - 1e-12:
            x, quiet = self._settled(t, x), False
            while not seg.impact and t - seg.t0 >= seg.h - 1e-12:
                seg = self.arrive(seg.t0 + seg.h, x)
        if self._pending is not None and t > self._pending.asked:
            seg, quiet = self.resolve(t), False
        x = raw if self._settle_from is None else self._settled(t, raw)
        kept = self._remember(t, raw)
        due = self._due
        if due[0] is not seg or due[1] != self._next_check or due[2] is not self._absorbing:
            due = self._due = self._due_times(seg)
        # anchor_due(t) and check_due(t), from the times cached for this segment
        if due[3] is not None and t >= due[3] - 1e-12:
            seg, quiet = self.reanchor(t, x), False
            due = self._due = self._due_times(seg)
        if due[4] is not None and t >= due[4] - 1e-12:
            seg, quiet = self.recheck(t, x), False
        b = self._bound
        if b[0] is not seg or b[1] is not self.fb or b[2] is not self.params or b[3] != self.hold:
            self._bind_law(seg)
        u = self._bound_law[mode].call(x, t - seg.t0)
        est = self.estimator
        if est is not None:
            # its own copies (the caller may change x and u): the one _remember kept when x is it
            est.spread = True
            est.measure(self._last_t, kept if x is raw and kept is not None else x.copy(), u.copy(),
                        mode if type(mode) is str else str(getattr(mode, "value", mode)))
            if quiet and not self._idle_driven:   # the queued linearizations, on steps that do nothing else
                rp = self._draws
                if rp is not None and rp.ahead_wanted:   # or, once after a level-3 search, its next numbers
                    rp.draw_ahead()
                else:
                    est.work(WORK_BUDGET)
        return u

    def idle(self, budget: float = WORK_BUDGET) -> bool:
        """The background work of a real-time loop, for the time left in a tick after step's torque is
        out: the estimator's queued linearizations, for about `budget` seconds (at least one), and
        after a level-3 search the next one's random numbers (Replanner.draw_ahead). Once a
        loop calls idle, step leaves that work to it (docs/performance.md, "The controller's
        deadline"). The numbers are the same whether the work runs here or in step, or waits: whatever
        reads the estimate runs what is still queued first. True when nothing is left."""
        self._idle_driven = True
        rp = self.replanner
        if rp is not None and rp.ahead_wanted:
            rp.draw_ahead()
        est = self.estimator
        return True if est is None else est.work(budget)

    def _step_general(self, t, x, mode) -> np.ndarray:
        """step without its fast path: every check in full, the law called with all its inputs, the
        estimator's linearizations at once."""
        if mode not in Mode._value2member_map_:
            raise InputError(f"mode must be 'L' or 'R', got {mode!r}")
        _check_time(t)
        if t < self._last_t:
            self._refuse_backwards(t)
        x = _checked_state(x)
        self._last_t = float(t)
        seg = self.segment
        raw = x
        if seg is None:
            seg = self.start(t, x, mode)
        elif mode != seg.mode:
            seg = self._landing(t, x, mode)
        else:
            x = self._settled(t, x)
            while not seg.impact and t - seg.t0 >= seg.h - 1e-12:
                seg = self.arrive(seg.t0 + seg.h, x)
        if self._pending is not None and t > self._pending.asked:
            seg = self.resolve(t)
        x = self._settled(t, raw)
        self._remember(t, raw)
        if self.anchor_due(t):
            seg = self.reanchor(t, x)
        if self.check_due(t):
            seg = self.recheck(t, x)
        u = self._law[mode](x, seg.xs, seg.xf, seg.h, t - seg.t0, self.hold, self.fb, self.params,
                            self.final_torque(seg, mode))
        if self.estimator is not None:
            self.estimator.spread = False
            self.estimator.observe(t, x, u, mode)
        return u

    def _refuse_backwards(self, t):
        raise InputError(f"t = {t!r} s is earlier than the previous step's {self._last_t!r} s; "
                         "time must not go backwards (start a new Controller for a new run)")

    def _due_times(self, seg) -> tuple:
        return seg, self._next_check, self._absorbing, self.anchor_time(), self.check_time()

    def _bind_law(self, seg) -> None:
        """Write the segment's inputs into its mode's law (again whenever the segment, fb, params or
        hold is replaced; a step in the other mode is a landing, which begins another segment)."""
        if self._bound_law is None:
            self._bound_law = {m: f.bind("x", "t") for m, f in self._law.items()}
        self._bound_law[seg.mode].set(xs=seg.xs, xf=seg.xf, h=seg.h, hold=self.hold, fb=self.fb, p=self.params,
                                      u_end=self.final_torque(seg))
        self._bound = (seg, self.fb, self.params, self.hold)

    def final_torque(self, seg: Optional[Segment] = None, mode: Optional[str] = None) -> np.ndarray:
        """The plan's torque at the end of segment `seg` (default: the current one) for the stance
        mode `mode` (default: the segment's) with the controller's parameters: what the law's late rule
        TORQUE holds past the segment's end (its input u_end), computed once per segment and parameters."""
        seg = self.segment if seg is None else seg
        mode = seg.mode if mode is None else str(getattr(mode, "value", mode))
        s, p, done = self._final_of
        if s is not seg or p is not self.params:
            done = {}
            self._final_of = (seg, self.params, done)
        if mode not in done:
            done[mode] = np.asarray(self._final[mode](seg.xs, seg.xf, seg.h, self.params), dtype=np.float64).ravel()
        return done[mode]

    # ---- landings that take time (the `landing` option) ------------------------------------------
    def _remember(self, t, x) -> Optional[np.ndarray]:
        """Keep a copy of the measurement with the segment it came in (pre_impact evaluates the plan's
        acceleration there, at a landing only); the copy, or None when the rule does not keep any."""
        if self.landing != "predict":
            return None
        rec, kept = self._recent, x.copy()
        rec.append((float(t), kept, self.segment))
        cutoff = t - LANDING_LOOKBACK - 1e-12
        while rec[0][0] < cutoff:
            del rec[0]
        return kept

    def pre_impact(self, t) -> Optional[tuple]:
        """(time, state, planned acceleration) of the last measurement before an impact under way
        began: the earliest tick in the recent measurements whose velocity changed by more than
        LANDING_JUMP from what the plan's acceleration explains, the one before it; with none the
        latest. None without measurements in the current mode. Measurements within one segment (the
        common case) are scanned in one C call (codegen/batch.c gbmpc_impact_scan), others by
        `impact_scan`: the same numbers."""
        rec = self._recent
        if not rec:
            return None
        seg = rec[0][2]
        if rec[-1][2] is not seg:   # (segments are only ever replaced: first is last means one)
            i, A = self.impact_scan(rec)
            return rec[i][0], rec[i][1], A[i]
        n = len(rec)
        b = self._scan
        if b is None or b[0].shape[0] < n:
            b = self._scan_buffers(n)
        ts, X, S, A, args, it = b
        ts[:n] = [r[0] for r in rec]
        X[:n] = [r[1] for r in rec]
        S[0], S[1] = seg.xs, seg.xf
        f64 = ctypes.c_double
        i = self.model.impact_scan_driver(args[0], it(n), args[1], args[2], args[3], args[4], f64(seg.h),
                                          f64(seg.t0), f64(LANDING_JUMP), args[5], args[6], args[7])
        if i < 0:
            raise ControllerError(f"trajectory: evaluation {-2 - i} of the landing scan failed")
        return rec[i][0], rec[i][1], A[i].copy()

    def _scan_buffers(self, n: int) -> tuple:
        """pre_impact's buffers for at least n measurements and the C call's pointers to them."""
        N = max(n, int(LANDING_LOOKBACK / self.hold) + 3 if self.hold > 0 else 16)
        ts, X, S, A = np.zeros(N), np.zeros((N, 10)), np.zeros((2, 10)), np.zeros((N, 5))
        f, vp = self._traj, ctypes.c_void_p
        args = (vp(f.address), vp(ts.ctypes.data), vp(X.ctypes.data), vp(S[0].ctypes.data),
                vp(S[1].ctypes.data), vp(A.ctypes.data), f._iw_p, f._w_p)
        self._scan = (ts, X, S, A, args, self.model.map_driver[1])
        return self._scan

    def impact_scan(self, rec) -> tuple:
        """pre_impact's scan in numpy, for measurements (t, x, segment) of any segments: (i, the plan's
        accelerations (n, 5))."""
        ts = np.array([r[0] for r in rec])
        V = np.array([r[1] for r in rec])[:, 5:]
        A = self._planned_accelerations(rec, ts)
        # every consecutive pair at once, the same comparisons as one pair at a time
        dt = ts[1:] - ts[:-1]
        jump = np.abs(V[1:] - V[:-1] - 0.5 * dt[:, None] * (A[:-1] + A[1:])).max(1, initial=-np.inf)
        hit = np.flatnonzero((dt > 0) & (jump > LANDING_JUMP * dt))
        return (int(hit[0]) if hit.size else len(rec) - 1), A

    def _planned_accelerations(self, rec, ts) -> np.ndarray:
        """The plan's acceleration at each remembered (t, x, segment), ts their times: the trajectory of
        its segment at t (clamped to the segment), one batch call for all."""
        segs = [r[2] for r in rec]
        (_, _, acc) = self.model.batch("trajectory", check=False, xs=np.array([s.xs for s in segs]),
                                       xf=np.array([s.xf for s in segs]), h=np.array([s.h for s in segs]),
                                       t=np.array([min(max(tk - s.t0, 0.0), s.h) for tk, _, s in rec]))
        return acc.reshape(len(rec), 5)

    def prepare(self) -> None:
        """Build now what step would build at its first use: the law's bound call, the landing rule's
        buffers (for as many measurements as LANDING_LOOKBACK keeps at this hold). Call it before a
        real-time loop, so that the loop's first step or landing does not pay for it (docs/performance.md);
        the numbers are the same either way."""
        if self._bound_law is None:
            self._bound_law = {m: f.bind("x", "t") for m, f in self._law.items()}
        if self.landing == "predict" and self._scan is None:
            self._scan_buffers(1)
        if self.replanner is not None and self.replanner.ahead_wanted:
            self.replanner.draw_ahead()

    def _landing(self, t, x, mode) -> Segment:
        """step's landing: the `landing` rule (class doc), then land()."""
        seg = self.segment
        pre = self.pre_impact(t) if self.landing == "predict" else None
        self._recent, self._settle_from = [], None
        if pre is None:
            self.last_landing = {"t": float(t), "measured": x.copy(), "used": x.copy(), "predicted": None}
            return self.land(t, x, mode)
        tp, xp, acc = pre
        # the velocity just before the impact: the last clean measurement, on with the plan's acceleration
        v_minus = xp[5:] + (t - tp) * acc
        H = self._H[seg.mode + mode](x[:5], self.params)
        pred = np.concatenate([x[:5], np.asarray(H) @ v_minus])
        use = x if np.abs(x[5:] - pred[5:]).max() <= LANDING_TOL else pred
        self.last_landing = {"t": float(t), "measured": x.copy(), "predicted": pred, "used": use.copy()}
        if use is pred:
            # A prediction as close to the landing waypoint as its own uncertainty: the landing the graph
            # planned; levels 2/3 then take the graph's edge (a region check from an estimate that
            # close judges the estimate's error, not the plan: the edges' margins are thinner).
            node, _ = self.landing_waypoint(mode)
            if node >= 0:
                d = pred - self._wp[node]
                self._on_graph = bool(np.abs(d[:5]).max() <= LANDING_POSTURE_TOL
                                      and np.abs(d[5:]).max() <= LANDING_TOL)
        try:
            seg = self.land(t, use, mode)
        finally:
            self._on_graph = False
        if use is pred:
            self._absorbing = seg
            if self.landing_settle > 0:
                self._settle_from = float(t)
        return seg

    def _settled(self, t, x) -> np.ndarray:
        """The state the law is evaluated on: within a predicted landing's window, the plan's state
        blended into the measurement; else the measurement."""
        t0 = self._settle_from
        if t0 is None:
            return x
        s = (t - t0) / self.landing_settle
        if s >= 1:
            self._settle_from = None
            return x
        seg = self.segment
        q, v, _ = self._traj(seg.xs, seg.xf, seg.h, min(max(t - seg.t0, 0.0), seg.h))
        ref = np.concatenate([np.asarray(q).ravel(), np.asarray(v).ravel()])
        w = max(s, 0.0) ** 2 * (3 - 2 * max(s, 0.0))
        return ref + w * (x - ref)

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
