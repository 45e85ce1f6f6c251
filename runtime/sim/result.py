"""What a closed-loop run returns: the log of the plant's true trajectory and its summary."""
from __future__ import annotations

import enum
import json
import math
from dataclasses import asdict, dataclass, field
from typing import NamedTuple, Optional

import numpy as np

from contract.layouts import STANCE_MARGINS

MARGIN_NAMES = STANCE_MARGINS.names


class FailureKind(str, enum.Enum):
    """Why a run ended before its scenario did."""

    LIFT_OFF = "lift-off"                  # lambda_y <= 0: the stance foot lifts off
    TOE = "cop-beyond-toe"                 # the centre of pressure beyond the toe
    HEEL = "cop-behind-heel"               # behind the heel
    SLIP = "friction"                      # friction ratio over the limit
    NON_FINITE = "non-finite"              # a state, torque or margin stopped being finite
    SCUFF = "swing-foot-on-ground"         # the swing ankle on or below the ground without a landing
    HIP_LOW = "hip-low"                    # the hip dropped below hip_min
    IMPULSE = "impact-impulse"             # an impact whose vertical impulse is not upward
    NO_LIFT_OFF = "impact-no-lift-off"     # an impact after which the old stance foot does not lift off
    LATE = "no-landing"                    # the swing foot did not land late_limit after the plan
    PUSH_LIFTS = "push-lifts-foot"         # a push that would lift the stance foot
    UNSETTLED = "did-not-rest"             # a rest phase that did not come to rest within its settle time
    MAX_TIME = "max-time"                  # the scenario did not finish within max_time

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class Failure:
    """How a run failed: its kind, the time (s) and a sentence with the numbers."""

    kind: FailureKind
    t: float
    detail: str

    def __str__(self) -> str:
        return f"{self.detail} (t = {self.t:.3f} s)"

    def to_dict(self) -> dict:
        return {"kind": self.kind.value, "time": float(self.t), "cause": self.detail}


class Event(NamedTuple):
    """An impact: its time (s) and event ('LR' or 'RL')."""

    t: float
    event: str


class WaypointVisit(NamedTuple):
    """A waypoint the controller reached: time (s), name, |x - waypoint| (after an impact: the state
    after it against the landing waypoint)."""

    t: float
    name: str
    error: float


class SegmentRecord(NamedTuple):
    """An edge the controller began: start time (s), edge index (-1: a level-2/3 continuation),
    source and target names, duration (s), active graph."""

    t0: float
    edge: int
    source: str
    target: str
    h: float
    graph: str


@dataclass
class PhaseResult:
    """One phase of a scenario. Times in s, lengths in m, speeds in m/s.

    mean_speed: hip travel over the phase's duration; stride: mean step length (distance between
    successive landing feet); period: mean time between the phase's impacts; steady_speed: hip travel
    over the phase's last step divided by its time (None with fewer than one full step, and for a rest
    phase); energy_per_m: absolute joint work per metre of hip travel (J/m; None for a rest phase); cop_use: the largest
    |CoP| / (toe or heel length); friction: the largest |lambda_x| / lambda_y.
    """

    graph: str
    start: float
    end: float
    strides: int
    mean_speed: float
    stride: Optional[float]
    period: Optional[float]
    steady_speed: Optional[float]
    steady_stride: Optional[float]
    steady_period: Optional[float]
    energy_per_m: Optional[float]
    cop_use: float
    friction: float
    completed: bool

    def to_dict(self) -> dict:
        return asdict(self)


class Lazy:
    """A result field that may be given as a function and is computed when first read (then kept):
    what a run's verdict does not need (the kinetic energy of every row) costs nothing to a sweep
    that never reads it. A dataclass field with this as its default: __init__ stores what it is given,
    an array or a function of no arguments."""

    def __set_name__(self, owner, name):
        self.slot = "_lazy_" + name

    def __get__(self, obj, owner=None):
        if obj is None:
            return None   # the dataclass's default: a field left out is None
        value = obj.__dict__[self.slot]
        if callable(value):
            value = obj.__dict__[self.slot] = value()
        return value

    def __set__(self, obj, value):
        obj.__dict__[self.slot] = value


def kinetic_energy(model, x, mode, params):
    """The kinetic energy (J) of every row: states x (K, 10), stance modes (K,), plant parameters."""
    from ..core.modes import Mode
    kin = np.zeros(len(x))
    for md in Mode:
        sel = mode == md.value
        if sel.any():
            k_, _ = model.batch("energy_" + md, q=x[sel, :5], v=x[sel, 5:], p=params)
            kin[sel] = k_
    return kin


@dataclass
class SimResult:
    """A simulated run (runtime.simulate). K logged rows: every tick start, plus the state just before
    and just after each impact (same t). Row k's u is the torque the plant received from t[k] on
    (noise included); lam and margins hold at row k (margins as MARGIN_NAMES, plant parameters).

    hip (K, 2) and ankles (K, 2, 2) (rows left, right) are world positions; the first stance ankle
    starts at the origin. events: Event records (t, event "LR"/"RL"); waypoints: WaypointVisit
    records (t, name, error) at every waypoint the controller reached; segments: SegmentRecord
    (t0, edge, source, target, h, graph) per edge begun. failure: None or a Failure (kind, t, detail).
    command: the on-command verdict (OnCommand: ok, per walking phase the last step's speed against
    its gait's, reason); `on_command` its bool. kinetic (K,) is computed when first read.
    """

    t: np.ndarray
    x: np.ndarray
    mode: np.ndarray
    u: np.ndarray
    lam: np.ndarray
    margins: np.ndarray
    hip: np.ndarray
    ankles: np.ndarray
    events: list
    waypoints: list
    segments: list
    phases: list
    success: bool
    failure: Optional[tuple]
    params_plant: np.ndarray
    params_controller: np.ndarray   # the controller's model at the run's end (its online estimate, if on)
    settings: dict = field(default_factory=dict)
    command: Optional[object] = None   # runtime.core.command.OnCommand: the user's task, judged
    kinetic: np.ndarray = Lazy()   # (K,) J; a function of no arguments is called when first read

    def __getstate__(self):
        # pickled (or deep-copied) with its lazy fields computed: their functions hold the model
        state = dict(self.__dict__)
        for k, v in state.items():
            if k.startswith("_lazy_") and callable(v):
                state[k] = v()
        return state

    @property
    def on_command(self) -> bool:
        """Completed, and every walking phase's last step at its gait's speed on its gait's waypoints
        (runtime.core.command; docs/robustness.md)."""
        return bool(self.command is not None and self.command.ok)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    def summary(self) -> dict:
        """JSON-ready summary: settings, success, failure, per-phase numbers."""
        fail = None if self.failure is None else self.failure.to_dict()
        return _clean({
            "settings": self.settings,
            "success": bool(self.success),
            "on_command": self.on_command,
            "command": None if self.command is None else {
                "ok": bool(self.command.ok), "reason": self.command.reason, "tolerance": self.command.tol,
                "phases": [asdict(p) for p in self.command.phases]},
            "failure": fail,
            "duration": self.duration,
            "impacts": len(self.events),
            "largest_waypoint_error": max((w.error for w in self.waypoints), default=0.0),
            "phases": [p.to_dict() for p in self.phases],
        })

    def to_json(self, path) -> None:
        """Write summary() atomically."""
        from contract.atomic import write_text
        write_text(path, json.dumps(self.summary(), indent=1) + "\n")


def _clean(obj):
    """numpy scalars to Python, non-finite floats to None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
