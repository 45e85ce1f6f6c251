"""Build configuration: dataclasses with the paper's values as defaults, loaded from TOML.

Unknown keys and impossible values are refused with ConfigError naming the section and field.
Units: lengths m, times s, forces as fractions of body weight, R in (N m)^-2 per unit of u_I.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
import tomllib
from pathlib import Path

from contract.layouts import DESIGN
from model.errors import ParamError
from model.params import Params



class ConfigError(ValueError):
    """A build configuration key is unknown or its value impossible."""


@dataclass(frozen=True)
class Gait:
    """A steady gait (paper Table 2) and its posture choices."""

    name: str
    stride: float           # m, one step's length
    period: float           # s, one step's duration
    clearance: float        # m, swing ankle height at mid-swing
    gamma: float | str | None = None   # weight of travel in its own graph; None: a transition gait
    # (no graph of its own, and no edges between its own waypoints: it is passed, never cycled);
    # "auto": the middle of the band of gamma where the DP settles on this gait's cycle (docs/inspect.md)
    extension: float = 0.95      # hip-to-ankle distance / leg length, stance leg at heel strike
    extension_swing: float = 0.97  # same for the stance leg at mid-swing
    label: str = ""         # waypoint suffix ("1" gives a1..f1); defaults to the gait's position
    polish: bool | None = None   # SLSQP after Nelder-Mead for this gait; None: [optimizer] polish
    robust: float | None = None  # the sample robots' spread for this gait's polish; None: [optimizer] robust


@dataclass(frozen=True)
class Stand:
    """The stand-still waypoint x_a0 (single support, centre of mass over the stance ankle)."""

    extension: float = 0.97  # hip-to-ankle distance / leg length of the stance leg
    lift: float = 0.03       # m, swing ankle height
    duration: float = 0.23   # s, the self-loop's duration (docs/config.md: why 0.23)
    gamma: float = 0.0
    # The designed stop (graphbuild/stop.py): one more waypoint between a gait's landing and x_a0,
    # found with the swing ankle `stop_clearance` clear. "slowest": from the slowest gait with a
    # gamma; a gait's name; "none": no designed stop (only direct edges into x_a0).
    stop_from: str = "slowest"
    stop_clearance: float = 0.025  # m


@dataclass(frozen=True)
class Margins:
    """Safety margins kept by every designed gait and every edge."""

    lambda_y: float = DESIGN.lambda_y    # smallest lambda_y as a fraction of body weight (0.2)
    cop: float = DESIGN.cop              # usable fraction of the heel and toe lengths (0.8)
    friction: float = DESIGN.friction    # largest |lambda_x| / lambda_y (0.8)
    clearance: float = 0.0   # m, swing-ankle height kept inside an edge (runtime/core/feasibility.py's profile)
    clearance_ramp: float = 0.1  # s, the profile's quadratic ramp from an end on the ground
    lift_off: float = 1e-3   # m/s, smallest approach and lift-off speeds at a designed heel strike
    impulse: float = 1e-3    # N s, smallest vertical impulse at a designed heel strike
    design_slack: float = 0.05  # the gait design's limits are this much tighter than the edge check's


@dataclass(frozen=True)
class Optimizer:
    """Nelder-Mead settings of the gait design."""

    restarts: int = 3
    max_evals: int = 4000    # per run
    xatol: float = 1e-6
    fatol: float = 1e-6
    seed: int = 0
    # A design whose final simplex is wider than this (largest vertex difference, in the design
    # variables' units: rad/s, s), or whose restarts never found its optimum again, has not converged:
    # the build warns, naming the gait (docs/config.md).
    spread_limit: float = 1e-2
    # SLSQP from the Nelder-Mead optimum with the limits as smooth constraints (graphbuild/polish.py):
    # stable to small changes of a gait's numbers. A gait's own `polish` key overrides it: the default
    # braking gaits say false (polished, they sit on their limits and the graphs lose the edges that
    # slow the robot down, docs/config.md).
    polish: bool = True
    # A robust design (graphbuild/polish.py, docs/config.md): a polished gait's cycle edges keep the
    # CoP within robust_cop of the sole, and the friction and lambda_y margins, for robust_samples
    # robots each parameter off by a factor uniform in [1 - robust, 1 + robust]; robust_legs "alike":
    # a right leg's factor is its left counterpart's, "apart": every entry on its own. 0: off.
    robust: float = 0.05
    robust_samples: int = 96
    robust_cop: float = 0.9
    robust_legs: str = "apart"


@dataclass(frozen=True)
class BuildConfig:
    robot: Params = field(default_factory=Params)
    gaits: tuple = ()
    stand: Stand = field(default_factory=Stand)
    margins: Margins = field(default_factory=Margins)
    optimizer: Optimizer = field(default_factory=Optimizer)
    n_steps: int = 100
    R_scale: float = 4.0            # R = R_scale * identity on u_I (docs/graph-build.md: why 4)
    check_points: int = 40          # grid points per edge in the feasibility check
    tail_value: bool = True         # DP terminal value from relative values (dp.tail_value); false: zeros
    extra_durations: tuple = (0.6, 0.8, 0.9)  # s, slow transitions: a stop from walking needs 0.9 s
    # Where the gait list came from, in words the build prints (not part of the configuration proper).
    gaits_note: str = field(default="the default gaits", compare=False)

    @property
    def R(self):
        import numpy as np
        return self.R_scale * np.eye(5)

    def graph_gammas(self):
        """Graph name -> gamma: 'stand' plus every gait that has a gamma."""
        out = {"stand": self.stand.gamma}
        out.update({g.name: g.gamma for g in self.gaits if g.gamma is not None})
        return out


# Paper Table 2 and 3, plus intermediate gaits the graph needs to slow down and stop
# (docs/graph-build.md gives the evidence). The walking gaits are robust designs ([optimizer] polish
# and robust) and take gamma = "auto": the band of gamma moves with the design (docs/config.md).
DEFAULT_GAITS = (
    # low's samples spread wider (7 %): its steps then keep their length on a robot with unequal legs
    Gait("low", stride=0.20, period=0.40, clearance=0.03, gamma="auto", label="1", robust=0.07),
    Gait("high", stride=0.40, period=0.50, clearance=0.05, gamma="auto", label="2"),
    # Braking between high and low speed: no edge from a high-speed waypoint reaches a low-speed
    # one within the CoP limit, so the robot could never slow down. Transition gaits (gamma None):
    # their waypoints are stepping stones from faster to slower gaits, never a cycle of their own.
    Gait("mid", stride=0.30, period=0.45, clearance=0.04, gamma=None, label="3", polish=False),
    Gait("midlow", stride=0.25, period=0.42, clearance=0.035, gamma=None, label="4", polish=False),
)


def default() -> BuildConfig:
    return validate(BuildConfig(gaits=DEFAULT_GAITS))


def _typed(cls, data, where):
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; known: {sorted(names)}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        value = data[f.name]
        if f.type in ("float", "float | None", "float | str | None") and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        kwargs[f.name] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def load(path=None, overrides: dict | None = None) -> BuildConfig:
    """The defaults, updated by a TOML file and then by overrides ({"n_steps": 50, ...})."""
    data = {}
    if path is not None:
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"configuration file {path} does not exist") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"configuration file {path} is not valid TOML: {exc}") from None
        except OSError as exc:
            raise ConfigError(f"configuration file {path} cannot be read: {exc}") from None
    data.update(overrides or {})
    return from_mapping(data, where=str(path or "configuration"))


# How [[gait]] tables combine with DEFAULT_GAITS: the top-level key `gaits` must say (docs/config.md).
GAIT_MODES = ("extend", "replace")
# Upper bounds that keep a typo from starting hours of work (the defaults are far below them).
MAX_N_STEPS = 10_000
MAX_CHECK_POINTS = 1_000
MAX_EVALS = 1_000_000
MAX_RESTARTS = 100
MAX_ROBUST_SAMPLES = 1_000


def _combine_gaits(mode, given, where):
    """The gait list and its note for gaits = mode and the given [[gait]] tables."""
    names = ", ".join(g.name for g in given)
    if mode == "replace":
        return tuple(given), f"only the configuration's gaits {names} (gaits = \"replace\": the defaults dropped)"
    out = list(DEFAULT_GAITS)
    replaced, added = [], []
    for g in given:
        i = next((k for k, d in enumerate(out) if d.name == g.name), None)
        if i is None:
            if not g.label:   # its default label is its position in the combined list
                g = dataclasses.replace(g, label=str(len(out) + 1))
            out.append(g)
            added.append(g.name)
        else:
            out[i] = g if g.label else dataclasses.replace(g, label=out[i].label)
            replaced.append(g.name)
    words = [f"added {', '.join(added)}"] if added else []
    words += [f"replaced the default {', '.join(replaced)}"] if replaced else []
    return tuple(out), f"the default gaits, {' and '.join(words)} (gaits = \"extend\")"


def from_mapping(data: dict, where="configuration") -> BuildConfig:
    top = {f.name for f in dataclasses.fields(BuildConfig)} - {"gaits_note"} | {"gait"}
    unknown = sorted(set(data) - top)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; known: {sorted(top)}")
    base = default()
    kw = {}
    if "robot" in data:
        try:
            kw["robot"] = Params.from_mapping(data["robot"], where=f"{where} [robot]")
        except ParamError as exc:
            raise ConfigError(str(exc)) from None
    mode = data.get("gaits")
    if mode is not None and mode not in GAIT_MODES:
        raise ConfigError(f"{where}: gaits must be \"extend\" (add the [[gait]] tables to the default gaits) "
                          f"or \"replace\" (use only them), got {mode!r}")
    if "gait" in data:
        gaits = data["gait"]
        if not isinstance(gaits, list):
            raise ConfigError(f"{where}: [[gait]] must be an array of tables")
        given = tuple(_typed(Gait, g, f"{where} [[gait]] #{i + 1}") for i, g in enumerate(gaits))
        validate(dataclasses.replace(base, gaits=given, stand=Stand(stop_from="none")))  # each table's values
        if mode is None:
            raise ConfigError(f"{where}: [[gait]] tables given without saying how they combine with the default "
                              f"gaits ({', '.join(g.name for g in DEFAULT_GAITS)}): add gaits = \"extend\" "
                              "(keep the defaults, add these; one with a default's name replaces it) or "
                              "gaits = \"replace\" (only these) at the top of the file (docs/config.md)")
        kw["gaits"], kw["gaits_note"] = _combine_gaits(mode, given, where)
    elif mode == "replace":
        raise ConfigError(f"{where}: gaits = \"replace\" but no [[gait]] table: the build would have no gait")
    for name, cls in (("stand", Stand), ("margins", Margins), ("optimizer", Optimizer)):
        if name in data:
            kw[name] = _typed(cls, data[name], f"{where} [{name}]")
    for name in ("n_steps", "R_scale", "check_points", "extra_durations", "tail_value"):
        if name in data:
            value = data[name]
            if name == "extra_durations":
                if not isinstance(value, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                          for x in value):
                    raise ConfigError(f"{where}: extra_durations must be a list of durations in seconds, "
                                      f"e.g. [0.6, 0.8], got {value!r}")
                value = tuple(float(x) for x in value)
            kw[name] = value
    return validate(dataclasses.replace(base, **kw))


def _positive(value, where, name, integer=False, most=None):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0
    if integer:
        ok = ok and isinstance(value, int)
    if most is not None:
        ok = ok and value <= most
    if not ok:
        kind = "a positive integer" if integer else "a positive finite number"
        if most is not None:
            kind += f" at most {most:,}".replace(",", "_")
        raise ConfigError(f"{where}: {name} must be {kind}, got {value!r}")


def _spread_ok(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and 0 <= value < 0.5


def validate(cfg: BuildConfig) -> BuildConfig:
    P = cfg.robot
    leg = min(P.l_thigh_l + P.l_shank_l, P.l_thigh_r + P.l_shank_r)
    names = set()
    for i, g in enumerate(cfg.gaits):
        where = f"gait {g.name!r}"
        if not isinstance(g.name, str) or not g.name or g.name in names or g.name == "stand":
            raise ConfigError(f"gait #{i + 1}: name must be a unique non-empty string other than 'stand'")
        names.add(g.name)
        for fname in ("stride", "period", "clearance", "extension", "extension_swing"):
            _positive(getattr(g, fname), where, fname)
        if g.gamma is not None and g.gamma != "auto" and not (
                isinstance(g.gamma, (int, float)) and not isinstance(g.gamma, bool) and g.gamma >= 0):
            raise ConfigError(f"{where}: gamma must be a non-negative number or \"auto\", got {g.gamma!r}")
        for fname in ("extension", "extension_swing"):
            if getattr(g, fname) >= 1.0:
                raise ConfigError(f"{where}: {fname} must be below 1 (a straight leg is singular)")
        if g.stride / 2 >= g.extension * leg:
            raise ConfigError(f"{where}: stride {g.stride} m is beyond the legs' reach "
                              f"(at most {2 * g.extension * leg:.3f} m with extension {g.extension})")
        if g.clearance >= g.extension_swing * leg:
            raise ConfigError(f"{where}: clearance {g.clearance} m is above the leg length")
        if g.robust is not None and not _spread_ok(g.robust):
            raise ConfigError(f"{where}: robust is the sample robots' relative parameter spread, from 0 (none) "
                              f"to below 0.5 (or left out: [optimizer] robust), got {g.robust!r}")
        if g.polish is not None and not isinstance(g.polish, bool):
            raise ConfigError(f"{where}: polish must be true or false (or left out: [optimizer] polish), "
                              f"got {g.polish!r}")
    s = cfg.stand
    for fname in ("extension", "lift", "duration"):
        _positive(getattr(s, fname), "[stand]", fname)
    if s.extension >= 1.0:
        raise ConfigError("[stand]: extension must be below 1 (a straight leg is singular)")
    if s.lift >= s.extension * leg:
        raise ConfigError(f"[stand]: lift {s.lift} m is above the leg length")
    if not isinstance(s.stop_from, str) or (s.stop_from not in ("slowest", "none") and s.stop_from not in names):
        raise ConfigError(f"[stand]: stop_from must be \"slowest\", \"none\" or a gait's name "
                          f"({sorted(names)}), got {s.stop_from!r}")
    if s.stop_from == "slowest" and not any(g.gamma is not None for g in cfg.gaits):
        raise ConfigError("[stand]: stop_from = \"slowest\" needs a gait with a gamma; name a gait or use \"none\"")
    if not (isinstance(s.stop_clearance, (int, float)) and not isinstance(s.stop_clearance, bool)
            and math.isfinite(s.stop_clearance) and 0 <= s.stop_clearance < s.extension * leg):
        raise ConfigError(f"[stand]: stop_clearance must be a height in metres >= 0 and below the leg length, "
                          f"got {s.stop_clearance!r}")
    m = cfg.margins
    for fname in ("lambda_y", "cop", "friction"):
        _positive(getattr(m, fname), "[margins]", fname)
    if m.cop > 1:
        raise ConfigError(f"[margins]: cop is a fraction of the sole and must be <= 1, got {m.cop}")
    if not (isinstance(m.clearance, (int, float)) and m.clearance >= 0):
        raise ConfigError(f"[margins]: clearance must be >= 0, got {m.clearance!r}")
    if not (isinstance(m.clearance_ramp, (int, float)) and math.isfinite(m.clearance_ramp) and m.clearance_ramp >= 0):
        raise ConfigError(f"[margins]: clearance_ramp must be a number of seconds >= 0, got {m.clearance_ramp!r}")
    _positive(cfg.n_steps, "configuration", "n_steps", integer=True, most=MAX_N_STEPS)
    _positive(cfg.check_points, "configuration", "check_points", integer=True, most=MAX_CHECK_POINTS)
    _positive(cfg.R_scale, "configuration", "R_scale")
    if not isinstance(cfg.tail_value, bool):
        raise ConfigError(f"configuration: tail_value must be true or false, got {cfg.tail_value!r}")
    for d in cfg.extra_durations:
        _positive(d, "configuration", "extra_durations entry")
    o = cfg.optimizer
    _positive(o.max_evals, "[optimizer]", "max_evals", integer=True, most=MAX_EVALS)
    _positive(o.spread_limit, "[optimizer]", "spread_limit")
    if not isinstance(o.polish, bool):
        raise ConfigError(f"[optimizer]: polish must be true or false, got {o.polish!r}")
    if not _spread_ok(o.robust):
        raise ConfigError(f"[optimizer]: robust is the sample robots' relative parameter spread, from 0 (off) "
                          f"to below 0.5, got {o.robust!r}")
    _positive(o.robust_samples, "[optimizer]", "robust_samples", integer=True, most=MAX_ROBUST_SAMPLES)
    _positive(o.robust_cop, "[optimizer]", "robust_cop")
    if o.robust_legs not in ("alike", "apart"):
        raise ConfigError(f"[optimizer]: robust_legs must be \"alike\" or \"apart\", got {o.robust_legs!r}")
    if o.robust_cop > 1:
        raise ConfigError(f"[optimizer]: robust_cop is a fraction of the sole and must be <= 1, got {o.robust_cop}")
    if not (isinstance(o.restarts, int) and not isinstance(o.restarts, bool) and 0 <= o.restarts <= MAX_RESTARTS):
        raise ConfigError(f"[optimizer]: restarts must be an integer from 0 to {MAX_RESTARTS}, got {o.restarts!r}")
    labels = [g.label or str(i + 1) for i, g in enumerate(cfg.gaits)]
    if len(set(labels)) != len(labels) or "0" in labels:
        raise ConfigError(f"gait labels must be unique and not '0' (the stand-still waypoint), got {labels}")
    return cfg


def to_toml(cfg: BuildConfig) -> str:
    """The configuration as TOML text (stored in every graph file)."""
    def val(v):
        if isinstance(v, str):
            return '"' + v.replace('"', '\\"') + '"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (tuple, list)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else repr(v)

    lines = ['gaits = "replace"', f"n_steps = {cfg.n_steps}", f"R_scale = {val(cfg.R_scale)}",
             f"check_points = {cfg.check_points}", f"extra_durations = {val(cfg.extra_durations)}",
             f"tail_value = {val(cfg.tail_value)}", ""]
    lines.append("[robot]")
    lines += [f"{k} = {val(v)}" for k, v in dataclasses.asdict(cfg.robot).items()]
    for name in ("stand", "margins", "optimizer"):
        lines += ["", f"[{name}]"]
        lines += [f"{k} = {val(v)}" for k, v in dataclasses.asdict(getattr(cfg, name)).items()]
    for g in cfg.gaits:
        lines += ["", "[[gait]]"]
        lines += [f"{k} = {val(v)}" for k, v in dataclasses.asdict(g).items() if v is not None]
    return "\n".join(lines) + "\n"
