"""Every layout the stages hand each other, defined once: the compiled functions' inputs and outputs,
the control law's feedback options, the margin columns, and the contact limits.

model/ builds its symbols with these names, codegen checks the generated functions against
`signatures()` and writes `manifest()` into build/manifest.json, and the runtime and the graph build
read entries by name (`Layout.<name>`), never by position. Pure standard library, so the runtime
can depend on it without casadi.
"""
from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass

NQ = 5      # q = [theta_body, hip_l, hip_r, knee_l, knee_r] (docs/conventions.md)
NX = 10     # x = [q; v]
NU = 5      # u_I: hip_l, hip_r, knee_l, knee_r, stance ankle
NLAM = 2    # lambda: ground force on the stance foot (x, y)


class Layout:
    """Named entries of a vector: `L.name` is the entry's index, `L.names` their order.

    >>> M = Layout("stance_margins", ("lambda_y", "cop"))
    >>> M.cop, len(M), M.unpack([3.0, 0.1])["cop"]
    (1, 2, 0.1)
    """

    __slots__ = ("kind", "names", "_index")

    def __init__(self, kind: str, names):
        names = tuple(names)
        if len(set(names)) != len(names) or not all(n.isidentifier() for n in names):
            raise ValueError(f"layout {kind!r}: names must be distinct identifiers, got {names}")
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(names)})

    def __getattr__(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise AttributeError(f"layout {self.kind!r} has no entry {name!r}; it has "
                                 f"{', '.join(self.names)}") from None

    def __setattr__(self, name, value):
        raise AttributeError("a Layout is immutable")

    def index(self, name: str) -> int:
        return getattr(self, name)

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self):
        return iter(self.names)

    def __eq__(self, other) -> bool:
        return isinstance(other, Layout) and (self.kind, self.names) == (other.kind, other.names)

    def __hash__(self) -> int:
        return hash((self.kind, self.names))

    def __repr__(self) -> str:
        return f"Layout({self.kind!r}, {self.names})"

    def unpack(self, vec) -> dict:
        """{name: entry} of a vector (or symbolic vector) in this layout."""
        n = vec.shape[0] if hasattr(vec, "shape") else len(vec)
        if n != len(self.names):
            raise ValueError(f"layout {self.kind!r} has {len(self.names)} entries, got {n}")
        return {n: vec[i] for i, n in enumerate(self.names)}


# u_I, the torque vector of a stance mode: the four leg joints, then the stance ankle.
TORQUES = Layout("torques", ("hip_l", "hip_r", "knee_l", "knee_r", "ankle"))
# lambda, the ground force on the stance foot (world x, y).
GROUND_FORCE = Layout("ground_force", ("x", "y"))


# ---- margins --------------------------------------------------------------------------------------
# S_I under u_I (model/regions.py, the tick's `margins`): lambda_y (N), cop (m ahead of the stance ankle),
# toe_margin = w_toe - cop, heel_margin = cop + w_heel (m), clearance: swing ankle above the stance
# ankle (m), friction_ratio |lambda_x| / lambda_y.
STANCE_MARGINS = Layout("stance_margins",
                        ("lambda_y", "cop", "toe_margin", "heel_margin", "clearance", "friction_ratio"))
# S_{I-I+} (model/regions.py): new stance ankle above the old (m, 0 at the event), approach speed (m/s,
# > 0), vertical impulse (N s, > 0), old ankle's lift-off speed after the impact (m/s, > 0).
IMPACT_MARGINS = Layout("impact_margins", ("height", "approach_speed", "impulse_y", "lift_off_speed"))
# An edge's check (runtime/core/feasibility.py, region_<mode>): smallest clearance above the profile,
# smallest lambda_y, largest CoP use (fraction of the sole), largest friction ratio.
EDGE_MARGINS = Layout("edge_margins", ("clearance_min", "lambda_y_min", "cop_use_max", "friction_max"))
EDGE_MARGIN_UNITS = {"clearance_min": "m", "lambda_y_min": "N", "cop_use_max": "1", "friction_max": "1"}
# One point of that check (region_point_<mode>): lambda_y, CoP use, friction ratio, swing-ankle clearance.
REGION_POINT = Layout("region_point", ("lambda_y", "cop_use", "friction", "clearance"))


# ---- the control law's feedback options -----------------------------------------------------------
class LateRule(enum.IntEnum):
    """What the law does past a heel strike's planned time while the foot has not landed."""

    ACCELERATION = 0   # hold the plan's final acceleration (the paper's level 1)
    FREE_ANKLE = 1     # zero the stance ankle torque
    TORQUE = 2         # hold the plan's final torque (docs/robustness.md: measured best)

    @property
    def label(self) -> str:
        return self.name.lower().replace("_", "-")

    @classmethod
    def from_label(cls, label: str) -> "LateRule":
        for r in cls:
            if r.label == label:
                return r
        raise ValueError(f"unknown late-landing rule {label!r}; expected one of "
                         f"{', '.join(r.label for r in cls)}")


@dataclass(frozen=True)
class Feedback:
    """The compiled law's selector (model/closed_loop.py): one function serves every variant.

    replan: re-plan every tick while more than this many seconds are left (0: off); kp, kd: joint-space
    tracking gains (1/s^2, 1/s); guard: the contact guard's usable fraction of the sole (0: off);
    late: LateRule; clamp: the ankle clamp's fraction of the sole (0: off).
    """

    replan: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    guard: float = 0.0
    late: LateRule = LateRule.ACCELERATION
    clamp: float = 0.0

    def vector(self) -> list:
        """The entries in FEEDBACK order, as floats (the compiled `fb` input)."""
        return [float(getattr(self, n)) for n in FEEDBACK.names]


FEEDBACK = Layout("feedback", tuple(f.name for f in dataclasses.fields(Feedback)))


# Specialized copies of the law and tick (model/closed_loop.py): each fixes which branches of the law
# run, so the generated C computes only those; the feedback's values (gains, fractions) stay inputs.
# "" (tick_L, law_L) serves every Feedback.
LAW_VARIANTS = {
    "plain_": dict(replan=False, guard=False, clamp=False, late=LateRule.ACCELERATION),    # level1's
    "guarded_": dict(replan=False, guard=True, clamp=True, late=LateRule.TORQUE),          # level2's
}


def law_variant(fb: Feedback) -> str:
    """The name prefix of the specialized law/tick that computes what `fb` selects ("" for the general
    one): tick_<variant><mode>, law_<variant><mode>."""
    flags = dict(replan=fb.replan > 0, guard=fb.guard > 0, clamp=fb.clamp > 0, late=LateRule(int(fb.late)))
    for name, want in LAW_VARIANTS.items():
        if flags == want:
            return name
    return ""


# ---- contact limits -------------------------------------------------------------------------------
@dataclass(frozen=True)
class ContactLimits:
    """Contact bounds: lambda_y as a fraction of body weight, the usable fraction of heel and toe, and
    the largest friction ratio |lambda_x| / lambda_y."""

    lambda_y: float
    cop: float
    friction: float


# The law's contact guard: lambda_y and friction are compiled into it; cop is the default of its
# `guard` option. CLAMP_COP: the ankle clamp's default fraction (docs/robustness.md measured 0.8-1.0).
GUARD = ContactLimits(lambda_y=0.05, cop=0.9, friction=0.9)
CLAMP_COP = 0.85
# Levels 2/3 judge a segment about to be flown: looser than the build's design margins, with room
# for the plant's differences.
ONLINE = ContactLimits(lambda_y=0.1, cop=0.9, friction=0.9)
# The graph build's default design margins (graphbuild/config.py Margins).
DESIGN = ContactLimits(lambda_y=0.2, cop=0.8, friction=0.8)
# The friction ratio over which a sweep counts a run as slipped (runtime.simulate's friction_limit).
SWEEP_FRICTION_LIMIT = 1.0


# ---- the compiled functions -----------------------------------------------------------------------
MODES = ("L", "R")
EVENTS = ("LR", "RL")
TICK_INPUTS = ("x", "xs", "xf", "h", "t", "dt", "hold", "w", "fb", "pc", "pp", "u_end", "seg")
# The tick's work that depends on these inputs alone (they hold over a segment) is computed once per
# segment by segment_<variant><mode>, into `seg`: SEGMENT_SIZE entries, the unused ones zero.
SEGMENT_INPUTS = ("xs", "xf", "h", "fb", "pc", "pp", "u_end")
SEGMENT_SIZE = 80
TICK_OUTPUTS = ("x_next", "u", "lam", "margins", "clearance_next", "hip_height_next", "feet")
REGION_GRID = 12   # interior points of the online region check (plus both ends)
# contact_<mode>'s work that depends on the planned point (q, v, u_hat) alone is computed once per point
# by contact_terms_<mode>, into `terms`: CONTACT_TERMS entries, the unused ones zero.
CONTACT_TERMS = 40
# The functions codegen also writes for LANES evaluations per call (<name>_x<LANES>, codegen/lanes.py):
# name -> the inputs that differ between the lanes, the others shared by all of them.
LANES = 4
LANED = {"contact_" + m: ("p",) for m in MODES}
JSTAR_DURATIONS = 16   # durations per jstar_grid_<mode> call (the level-2 ranking: one target, all of T)


# The parameters the online estimator fits (runtime/core/estimation.py): the masses and lengths. The
# sole does not enter the dynamics and gravity is not the robot's: both stay as given.
ESTIMATED_PREFIXES = ("m_", "l_")


def estimated(param_layout) -> tuple:
    """The estimated entries' names, in the parameter layout's order."""
    return tuple(n for n in param_layout if n.startswith(ESTIMATED_PREFIXES))


# One raw sample of the estimator (runtime/core/estimation.py writes it, codegen/batch.c
# gbmpc_normal_update reads it at the offsets it is given): the measured states at both ends of a
# tick, the torque applied over it, the tick's length and the stance mode (0: L, 1: R).
ESTIMATOR_ROW = (("x0", NX), ("x1", NX), ("u", NU), ("dt", 1), ("mode", 1))


def estimator_row_offsets() -> dict:
    """name -> offset of each field of ESTIMATOR_ROW, and "size": the row's length."""
    out, k = {}, 0
    for name, width in ESTIMATOR_ROW:
        out[name], k = k, k + width
    out["size"] = k
    return out


def signatures(param_layout) -> dict:
    """name -> (((input, (rows, cols)), ...), ((output, (rows, cols)), ...)) of every function the
    library holds. param_layout: the parameter vector's names (model/params.py's layout)."""
    n_p, n_e = len(param_layout), len(estimated(param_layout))
    col = lambda n: (n, 1)
    q, v, u, p = ("q", col(NQ)), ("v", col(NQ)), ("u", col(NU)), ("p", col(n_p))
    xs, xf, h, t = ("xs", col(NX)), ("xf", col(NX)), ("h", (1, 1)), ("t", (1, 1))
    lam = ("lam", col(NLAM))
    sig = {
        "feet": ((q, p), (("feet", (2, 2)),)),
        "feet_velocity": ((q, v, p), (("feet_velocity", (2, 2)),)),
        "trajectory": ((xs, xf, h, t), (("q", col(NQ)), ("v", col(NQ)), ("u_hat", col(NQ)))),
        "trajectory_s": ((xs, xf, h, ("s", (1, 1))), (("q", col(NQ)), ("v", col(NQ)), ("u_hat", col(NQ)))),
    }
    tick_in = dict((("x", col(NX)), xs, xf, h, t, ("dt", (1, 1)), ("hold", (1, 1)), ("w", col(NU)),
                    ("fb", col(len(FEEDBACK))), ("pc", col(n_p)), ("pp", col(n_p)), ("u_end", col(NU)),
                    ("seg", col(SEGMENT_SIZE))))
    tick_out = {"x_next": col(NX), "u": col(NU), "lam": col(NLAM), "margins": col(len(STANCE_MARGINS)),
                "clearance_next": (1, 1), "hip_height_next": (1, 1), "feet": (2, 2)}
    for m in MODES:
        sig.update({
            "F_" + m: ((q, p), (("F", (NQ, NU)),)),
            "G_" + m: ((q, v, p), (("G", col(NQ)),)),
            "FG_" + m: ((q, v, p), (("F", (NQ, NU)), ("G", col(NQ)))),
            "forward_" + m: ((q, v, u, p), (("vdot", col(NQ)), lam)),
            "ground_force_" + m: ((q, v, u, p), (lam,)),
            "inverse_dynamics_" + m: ((q, v, ("u_hat", col(NQ)), p), (("u", col(NU)), lam)),
            "energy_" + m: ((q, v, p), (("kinetic", (1, 1)), ("potential", (1, 1)))),
            "stance_margins_" + m: ((q, v, u, p), (("margins", col(len(STANCE_MARGINS))),)),
            "jstar_" + m: ((xs, xf, h, ("R", (NU, NU)), p), (("J", (1, 1)),)),
            "control_" + m: ((("x", col(NX)), xs, xf, h, t, p), (("u", col(NU)),)),
            "probe_" + m: ((xs, xf, h, ("s", (1, 1)), p),
                           (("u", col(NU)), lam, ("feet", (2, 2)), ("feet_velocity", (2, 2)))),
            "contact_terms_" + m: ((q, v, ("u_hat", col(NQ))), (("terms", col(CONTACT_TERMS)),)),
            "contact_" + m: ((q, v, ("u_hat", col(NQ)), ("terms", col(CONTACT_TERMS)), p),
                             (("ankle", (1, 1)), lam)),
            # the online estimator's normal equations of one sample (model/identification.py)
            "normal_rows_" + m: ((q, v, ("u_hat", col(NQ)), u, p, ("dp", col(n_e)), ("theta", col(n_e)),
                                  ("scale", (1, 1))),
                                 (("H", (n_e, n_e)), ("b", col(n_e)), ("sq", (1, 1)))),
            "law_" + m: (tuple((n, tick_in[n]) for n in ("x", "xs", "xf", "h", "t", "hold", "fb")) + (p,)
                         + (("u_end", col(NU)),), (("u", col(NU)),)),
            # the plan's final torque, once per segment: the law's and the tick's u_end
            "final_torque_" + m: ((xs, xf, h, p), (("u_end", col(NU)),)),
            "tick_" + m: (tuple((n, tick_in[n]) for n in TICK_INPUTS),
                          tuple((n, tick_out[n]) for n in TICK_OUTPUTS)),
            "segment_" + m: (tuple((n, tick_in[n]) for n in SEGMENT_INPUTS), (("seg", tick_in["seg"]),)),
            "region_point_" + m: ((xs, xf, h, ("s", (1, 1)), p), (("point", col(len(REGION_POINT))),)),
            "jstar_grid_" + m: ((xs, xf, ("h", col(JSTAR_DURATIONS)), ("R", (NU, NU)), p),
                                (("J", col(JSTAR_DURATIONS)),)),
            "push_" + m: ((q, v, ("impulse", col(2)), p), (("v_plus", col(NQ)), ("ground_impulse", col(2)))),
            "region_" + m: ((xs, xf, h, ("clearance", col(2)), p), (("margins", col(len(EDGE_MARGINS))),)),
        })
        for var in LAW_VARIANTS:
            sig["law_" + var + m] = sig["law_" + m]
            sig["tick_" + var + m] = sig["tick_" + m]
            sig["segment_" + var + m] = sig["segment_" + m]
    for e in EVENTS:
        sig.update({
            "H_" + e: ((q, p), (("H", (NQ, NQ)),)),
            "impact_" + e: ((q, v, p), (("v_plus", col(NQ)), ("impulse", col(2)))),
            "impact_margins_" + e: ((q, v, p), (("margins", col(len(IMPACT_MARGINS))),)),
        })
    return sig


LAYOUTS = (STANCE_MARGINS, IMPACT_MARGINS, EDGE_MARGINS, REGION_POINT, FEEDBACK)


def manifest() -> dict:
    """The layouts as the manifest records them (codegen writes it; the runtime refuses a library
    whose manifest differs)."""
    return {
        "vectors": {L.kind: list(L.names) for L in LAYOUTS},
        "late_rules": {r.label: int(r) for r in LateRule},
        "guard": dataclasses.asdict(GUARD),
        "region_grid": REGION_GRID,
        "jstar_durations": JSTAR_DURATIONS,
        "contact_terms": CONTACT_TERMS,
        "lanes": {"size": LANES, "functions": {k: list(v) for k, v in LANED.items()}},
        "law_variants": {k: {f: (int(v) if isinstance(v, LateRule) else v) for f, v in d.items()}
                         for k, d in LAW_VARIANTS.items()},
    }
