"""Scenarios: a schedule of phases, each an active graph held for a number of strides or, for a graph
that stands still, until the robot has rested for a time.

A stride is one step: one impact (as the paper's Table 2 stride is one step's length). A phase with
`strides = n` ends at its n-th impact; the next phase's graph is requested then and takes effect at
once, at the landing waypoint. A phase with `rest = s` ends once the controller has held a waypoint on
a self-loop edge (standing still) for at least s seconds, ending at a waypoint; it fails if the robot
has not come to rest within `settle` seconds.

TOML form (see scenarios/paper.toml):

    name = "paper"
    start = "a0"           # the waypoint the robot starts at, exactly, at t = 0
    [[phase]]
    graph = "stand"
    rest = 0.54
    [[phase]]
    graph = "low"
    strides = 3
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from ..core.errors import InputError

import tomllib


class ScenarioError(InputError):
    """A scenario that cannot run: unknown keys, missing or bad values, an unknown graph."""


@dataclass(frozen=True)
class Phase:
    graph: str
    strides: Optional[int] = None   # impacts in this phase
    rest: Optional[float] = None    # seconds standing still at the end of this phase (s)
    settle: float = 6.0             # s allowed to come to rest (rest phases only)

    def __post_init__(self):
        if not isinstance(self.graph, str) or not self.graph:
            raise ScenarioError(f"phase graph must be a non-empty string, got {self.graph!r}")
        if (self.strides is None) == (self.rest is None):
            raise ScenarioError(f"phase {self.graph!r}: give exactly one of strides (a walking phase) "
                                f"or rest (seconds standing still), got strides={self.strides!r}, rest={self.rest!r}")
        if self.strides is not None and (isinstance(self.strides, bool) or not isinstance(self.strides, int)
                                         or self.strides < 1):
            raise ScenarioError(f"phase {self.graph!r}: strides must be an integer >= 1, got {self.strides!r}")
        for name in ("rest", "settle"):
            v = getattr(self, name)
            if v is None and name == "rest":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ScenarioError(f"phase {self.graph!r}: {name} must be a finite number of seconds >= 0, "
                                    f"got {v!r}")


@dataclass(frozen=True)
class Scenario:
    phases: tuple
    start: str = "a0"
    name: str = "custom"

    def __post_init__(self):
        phases = tuple(self.phases)
        if not phases:
            raise ScenarioError("a scenario needs at least one phase")
        for ph in phases:
            if not isinstance(ph, Phase):
                raise ScenarioError(f"phases must be Phase objects, got {type(ph).__name__}")
        object.__setattr__(self, "phases", phases)
        if not isinstance(self.start, str) or not self.start:
            raise ScenarioError(f"start must be a waypoint name, got {self.start!r}")

    def check(self, graphs) -> None:
        """Refuse graphs or a start waypoint that the graph file does not have."""
        for ph in self.phases:
            if ph.graph not in graphs.graphs:
                raise ScenarioError(f"scenario {self.name!r}: no graph {ph.graph!r} in {graphs.path}; "
                                    f"it has {', '.join(graphs.graphs)}")
        if self.start not in graphs.waypoint_names:
            raise ScenarioError(f"scenario {self.name!r}: no start waypoint {self.start!r}; "
                                f"waypoints are {', '.join(graphs.waypoint_names)}")

    def to_dict(self) -> dict:
        return {"name": self.name, "start": self.start,
                "phase": [{k: v for k, v in vars(p).items() if v is not None} for p in self.phases]}


# The paper's experiment (section 4.2, Fig. 8): stand, low speed, high speed, low speed, stand.
PAPER = Scenario(phases=(Phase("stand", rest=0.54), Phase("low", strides=3), Phase("high", strides=3),
                         Phase("low", strides=3), Phase("stand", rest=0.54)), start="a0", name="paper")

_PHASE_KEYS = {"graph", "strides", "rest", "settle"}
_TOP_KEYS = {"name", "start", "phase"}


def from_mapping(data: dict, name: str = "custom") -> Scenario:
    """A Scenario from parsed TOML (or any mapping of the same shape); unknown keys are refused."""
    if not isinstance(data, dict):
        raise ScenarioError(f"a scenario must be a table, got {type(data).__name__}")
    extra = set(data) - _TOP_KEYS
    if extra:
        raise ScenarioError(f"unknown scenario keys {sorted(extra)}; expected {sorted(_TOP_KEYS)}")
    rows = data.get("phase")
    if not isinstance(rows, list) or not rows:
        raise ScenarioError("a scenario needs [[phase]] tables, each with graph and strides or rest")
    phases = []
    for i, row in enumerate(rows):
        if not isinstance(row, dict):
            raise ScenarioError(f"phase {i + 1} must be a table, got {type(row).__name__}")
        bad = set(row) - _PHASE_KEYS
        if bad:
            raise ScenarioError(f"phase {i + 1}: unknown keys {sorted(bad)}; expected {sorted(_PHASE_KEYS)}")
        if "graph" not in row:
            raise ScenarioError(f"phase {i + 1}: missing graph")
        phases.append(Phase(**row))
    return Scenario(tuple(phases), start=data.get("start", "a0"), name=data.get("name", name))


def load(path) -> Scenario:
    """Read a scenario TOML file; errors name the file and the problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read scenario file {path}: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario file {path} is not valid TOML: {exc}") from None
    try:
        return from_mapping(data, name=path.stem)
    except ScenarioError as exc:
        raise ScenarioError(f"scenario file {path}: {exc}") from None
    except TypeError as exc:
        raise ScenarioError(f"scenario file {path}: {exc}") from None


def resolve(scenario) -> Scenario:
    """None -> the paper's scenario; a path or str -> loaded from TOML; a Scenario as is."""
    if scenario is None:
        return PAPER
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, (str, Path)):
        if str(scenario) == "paper":
            return PAPER
        return load(scenario)
    if isinstance(scenario, dict):
        return from_mapping(scenario)
    raise ScenarioError(f"scenario must be None, a Scenario, a mapping or a TOML path, got {type(scenario).__name__}")
