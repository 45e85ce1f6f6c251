"""Feasibility of explicit inter-waypoint trajectories, evaluated in the compiled code in batches.

Used offline (graphbuild: every edge candidate) and online (the controller's level 2 and 3: a
re-planned segment from the measured state).

An edge (xs -> xf in time h, mode I) is feasible when along a dense grid of its cubic trajectory,
under the inverse-dynamics torque:
  - lambda_y >= lambda_min (N), the CoP within the allowed part of the sole, |lambda_x|/lambda_y <= mu,
    at the grid points and at both ends (the torque just before a heel strike is where the CoP runs
    furthest toward the toe: without the end points the closed loop met the toe at 0.997 of its
    length in the high gait);
  - the swing ankle stays above a clearance profile at every interior grid point (a touchdown on the
    way is an unplanned impact): `clearance_min` away from the ground, ramping up quadratically over
    `clearance_ramp` seconds from an end where the foot is on the ground (an impact's landing state, a
    heel strike). A profile of 0 is the bare "above the ground"; with it, edges skimmed the ground at
    0.5 mm for 0.15 s (the stop a1 -> a0) and any plant a little different scuffed there;
  - when the target is an impact waypoint, the impact conditions of S_{I-I+} hold there (A.12).
Margins are recorded for every checked edge: smallest clearance above the profile (the bare smallest
clearance when the profile is 0), smallest lambda_y, largest CoP use (fraction of the sole), largest
friction ratio.
"""
from __future__ import annotations

import ctypes
import functools
from dataclasses import dataclass

import numpy as np

from contract.layouts import EDGE_MARGIN_UNITS, EDGE_MARGINS, GROUND_FORCE, IMPACT_MARGINS, TORQUES

from .errors import EvaluationError, InputError
from .modes import Mode

M = EDGE_MARGINS   # the columns of every edge-margins array, by name
# The heel strike's entries of the impact margins that the gait design holds above floors
AT_STRIKE = (IMPACT_MARGINS.approach_speed, IMPACT_MARGINS.impulse_y, IMPACT_MARGINS.lift_off_speed)
MARGIN_NAMES = EDGE_MARGINS.names
MARGIN_UNITS = tuple(EDGE_MARGIN_UNITS[n] for n in MARGIN_NAMES)


@dataclass(frozen=True)
class Limits:
    lambda_y_min: float   # N
    cop_fraction: float   # usable fraction of heel and toe lengths
    friction_max: float   # bound on |lambda_x| / lambda_y
    clearance_min: float  # m, the clearance profile's height away from a ground end
    clearance_ramp: float = 0.1  # s, its quadratic ramp from an end where the foot is on the ground
    lift_off: float = 1e-3       # m/s, gait design only: approach and lift-off speeds at a heel strike
    impulse: float = 1e-3        # N s, gait design only: vertical impulse at a heel strike

    @property
    def clearance(self):
        return (self.clearance_min, self.clearance_ramp)


def body_weight(params, layout) -> float:
    """The robot's weight (N): the contact limits are fractions of it."""
    P = dict(zip(layout, np.asarray(params, dtype=np.float64).tolist()))   # Python floats: float64's sums
    return float((P["m_body"] + P["m_thigh_l"] + P["m_thigh_r"] + P["m_shank_l"] + P["m_shank_r"]) * P["g"])


def grid(n_points: int) -> np.ndarray:
    """Normalized times of the check, interior points only (the ends are checked separately)."""
    return (np.arange(1, n_points + 1) - 0.5) / n_points


def clearance_profile(s, h, c_start, c_end, height, ramp):
    """Required swing-ankle height at normalized times s (E, S) of edges of duration h (E,): `height`,
    ramping up as (t / ramp)^2 from an end whose clearance (c_start, c_end: (E,)) is on the ground."""
    t0 = np.where(np.abs(c_start)[:, None] < 1e-6, s * h[:, None], np.inf)
    t1 = np.where(np.abs(c_end)[:, None] < 1e-6, (1 - s) * h[:, None], np.inf)
    t = np.minimum(t0, t1)
    return height * np.minimum(1.0, (t / ramp) ** 2) if ramp > 0 else np.full_like(t, height)


def _profile(model, mode, xs, xf, h, s, params, clearance):
    """The contact quantities at every check point of many edges: a dict of (E, S+2) arrays over
    [s..., 0, 1] (lam_y N, cop_use, friction) and of (E, S) arrays over the interior points (clear m,
    need m: the profile's required height)."""
    xs, xf, h = np.atleast_2d(xs), np.atleast_2d(xf), np.atleast_1d(h)
    n_grid = s.size
    s = np.concatenate([s, [0.0, 1.0]])  # the ends: contact margins only (clearance is 0 at a touchdown)
    E, S = xs.shape[0], s.size
    rep = lambda a: np.repeat(a, S, axis=0)
    u, lam, feet, _ = model.batch("probe_" + mode, xs=rep(xs), xf=rep(xf), h=np.repeat(h, S),
                                  s=np.tile(s, E), p=params)
    lay = model.param_layout
    return _quantities(u, lam, feet, E, s, n_grid, h, Mode.of(mode).leg,
                       params[lay.index("w_heel")], params[lay.index("w_toe")], clearance)


def _quantities(u, lam, feet, E, s, n_grid, h, leg, w_heel, w_toe, clearance):
    """_profile's dict from the probe's outputs (rows edge by edge, each over the points s)."""
    S = s.size
    clr = (feet[:, 1 - leg, 1] - feet[:, leg, 1]).reshape(E, S)
    lam = lam.reshape(E, S, 2)
    lam_y = lam[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        cop = u[:, TORQUES.ankle].reshape(E, S) / lam_y
        cop_use = np.where(cop >= 0, cop / w_toe, -cop / w_heel)
        cop_use = np.where(lam_y > 0, cop_use, np.inf)
        fric = np.where(lam_y > 0, np.abs(lam[..., 0]) / lam_y, np.inf)
    need = clearance_profile(np.broadcast_to(s[:n_grid], (E, n_grid)), h, clr[:, n_grid], clr[:, n_grid + 1],
                             *clearance)
    return dict(s=s, clear=clr[:, :n_grid], need=need, lam_y=lam_y, cop_use=cop_use, fric=fric)


def _margins(p) -> np.ndarray:
    cols = dict(clearance_min=(p["clear"] - p["need"]).min(1), lambda_y_min=p["lam_y"].min(1),
                cop_use_max=p["cop_use"].max(1), friction_max=p["fric"].max(1))
    return np.stack([cols[n] for n in M.names], axis=1)


def edge_margins(model, mode, xs, xf, h, s, params, clearance=(0.0, 0.1)):
    """Margins of many edges at once. xs, xf: (E, 10); h: (E,); s: (S,) normalized times;
    clearance: the profile (height m, ramp s; Limits.clearance).

    Returns (E, 4) margins, columns as EDGE_MARGINS.
    """
    return _margins(_profile(model, mode, xs, xf, h, s, params, clearance))


class EdgeMargins:
    """edge_margins for a fixed mode, number of edges, grid, parameters and clearance profile, in one
    C call (codegen/batch.c gbmpc_edge_check): the probe at every point, the quantities, the clearance
    profile and the reductions. A design's objective calls it thousands of times with two edges, where
    numpy's small calls around the probe cost several times the probe (docs/performance.md, "The graph
    build"). With `limits`, `check` also gives the edges' violation summed (violation(...).sum()); with
    R, their J* summed (Model.jstar); with `impact` (an event), the impact margins at the last edge's end
    and, with `limits`, its shortfall below the heel strike's floors (`impact_floors`) added to the
    violation. The same numbers as those functions, bit for bit (tests/test_design_paths.py)."""

    def __init__(self, model, mode, n_edges, s, params, clearance=(0.0, 0.1), limits: "Limits | None" = None,
                 R=None, impact: str | None = None):
        self._model, self._mode, self._s, self._clearance = model, mode, np.asarray(s, dtype=np.float64), clearance
        self._params = np.array(model.checked_params(params))   # the C call reads it by pointer
        self._limits, self._impact = limits, impact
        self._R = None if R is None else np.array(R, dtype=np.float64)
        self.E = int(n_edges)
        if self._s.ndim != 1 or self._s.size < 1 or self.E < 1:
            raise InputError(f"EdgeMargins needs a grid of at least one point and at least one edge, got "
                             f"{self._s.size} and {n_edges}")
        if limits is not None and self.E >= 8:
            raise InputError(f"EdgeMargins with limits sums the edges' violations left to right, as numpy does "
                             f"for fewer than 8 terms: give at most 7 edges, got {n_edges}")
        if self._R is not None and self._R.shape != (5, 5):
            raise InputError(f"EdgeMargins: R must be 5 x 5, got shape {self._R.shape}")
        self._s_all = np.concatenate([self._s, [0.0, 1.0]])
        self._fns = {"probe": model.function("probe_" + mode)}
        if self._R is not None:
            self._fns["jstar"] = model.function("jstar_" + mode)
        if impact is not None:
            self._fns["impact"] = model.function("impact_margins_" + impact)
        self._xs, self._xf = np.zeros((self.E, 10)), np.zeros((self.E, 10))
        self._h = np.zeros(self.E)
        self._J, self._bad = np.zeros(1), np.zeros(1)
        self._margins, self._imp = np.zeros((self.E, len(M))), np.zeros(len(IMPACT_MARGINS))
        self._pts = np.zeros(4 * self._s_all.size)
        self._Rc = np.zeros(25) if self._R is None else np.ascontiguousarray(self._R.ravel(order="F"))
        self._struct = self._build_struct()
        vp = ctypes.c_void_p
        ptr = lambda a: vp(a.ctypes.data)
        self._args = (ctypes.byref(self._struct), ptr(self._xs), ptr(self._xf), ptr(self._h), ptr(self._J),
                      ptr(self._margins), ptr(self._bad), ptr(self._imp))
        self._driver = model.edge_check_driver

    def _build_struct(self):
        model, lim = self._model, self._limits
        it = model.map_driver[1]
        D = _edges_struct(it)()
        vp = ctypes.c_void_p
        for name in ("probe", "jstar", "impact"):
            f = self._fns.get(name)
            if f is None:
                continue
            if max(f.sz_arg, f.sz_res) > model.map_max_arg:
                raise InputError(f"{f.name} has more arguments than the library's drivers take; run `make codegen`")
            setattr(D, name, vp(f.address))
            setattr(D, name + "_iw", f._iw_p)
            setattr(D, name + "_w", f._w_p)
        D.E, D.S, D.n_grid = self.E, self._s_all.size, self._s.size
        D.s, D.p, D.R, D.pts = (vp(a.ctypes.data) for a in (self._s_all, self._params, self._Rc, self._pts))
        lay = model.param_layout
        D.leg, D.ankle = Mode.of(self._mode).leg, TORQUES.ankle
        D.lam_x, D.lam_y = GROUND_FORCE.x, GROUND_FORCE.y
        D.w_heel, D.w_toe = self._params[lay.index("w_heel")], self._params[lay.index("w_toe")]
        D.height, D.ramp = float(self._clearance[0]), float(self._clearance[1])
        D.mi[:] = [M.clearance_min, M.lambda_y_min, M.cop_use_max, M.friction_max]
        D.violation = lim is not None
        if lim is not None:
            D.lim[:] = [lim.lambda_y_min, lim.cop_fraction, lim.friction_max, lim.lift_off, lim.impulse]
        D.ii[:] = list(AT_STRIKE)
        return D

    def _fill(self, xs, xf, h) -> bool:
        """The edges into the C call's buffers; False when they are not E finite edges (the general path's
        checks and errors then apply)."""
        xs, xf, h = np.asarray(xs, dtype=np.float64), np.asarray(xf, dtype=np.float64), np.asarray(h, dtype=np.float64)
        if xs.shape != self._xs.shape or xf.shape != xs.shape or h.shape != (self.E,):
            return False
        self._xs[...] = xs
        self._xf[...] = xf
        self._h[...] = h
        return True

    def _run(self) -> bool:
        rc = self._driver(*self._args)
        if rc < -1:
            raise EvaluationError(f"the edge check's evaluation {-2 - rc} failed")
        return rc == 0

    def __call__(self, xs, xf, h) -> np.ndarray:
        if not (self._fill(xs, xf, h) and self._run()):
            # edge_margins' own checks and errors
            return edge_margins(self._model, self._mode, xs, xf, h, self._s, self._params, self._clearance)
        return self._margins.copy()

    def check(self, xs, xf, h):
        """(J, margins, bad, impact margins) of the edges: J the sum of their J* (None without R), bad the
        sum of their violations plus the impact's floors (None without limits), the impact margins at
        the last edge's end (None without an impact). The general path's functions when the edges are
        not E finite ones (their errors then apply)."""
        if self._fill(xs, xf, h) and self._run():
            return (None if self._R is None else float(self._J[0]), self._margins.copy(),
                    None if self._limits is None else float(self._bad[0]),
                    None if self._impact is None else self._imp.copy())
        return self.general(xs, xf, h)

    def general(self, xs, xf, h):
        """`check` by the general path: edge_margins, violation, Model.jstar and impact_margins."""
        m = self._model
        J = bad = imp = None
        if self._R is not None:
            for e in range(self.E):
                Je = m.jstar(self._mode, xs[e], xf[e], h[e], self._R, self._params)
                J = Je if e == 0 else J + Je
        mg = edge_margins(m, self._mode, xs, xf, h, self._s, self._params, self._clearance)
        if self._limits is not None:
            bad = violation(mg, self._limits).sum()
        if self._impact is not None:
            x = np.asarray(xf[-1], dtype=np.float64)
            imp = m.impact_margins(self._impact, x[:5], x[5:], self._params)
            if self._limits is not None:
                bad += impact_floors(imp, self._limits)
        return J, mg, bad, imp


@functools.lru_cache(maxsize=None)
def _edges_struct(int_t):
    """codegen/batch.c's gbmpc_edges_t for the library's casadi_int type."""
    vp, d = ctypes.c_void_p, ctypes.c_double
    fields = [("probe", vp), ("probe_iw", vp), ("probe_w", vp), ("jstar", vp), ("jstar_iw", vp), ("jstar_w", vp),
              ("impact", vp), ("impact_iw", vp), ("impact_w", vp), ("E", int_t), ("S", int_t), ("n_grid", int_t),
              ("s", vp), ("p", vp), ("R", vp), ("leg", int_t), ("ankle", int_t), ("lam_x", int_t),
              ("lam_y", int_t), ("w_heel", d), ("w_toe", d), ("height", d), ("ramp", d), ("mi", int_t * 4),
              ("violation", int_t), ("lim", d * 5), ("ii", int_t * 3), ("pts", vp)]
    return type("gbmpc_edges_t", (ctypes.Structure,), {"_fields_": fields})


def impact_floors(imp, limits: "Limits") -> float:
    """How far a heel strike's impact margins fall below the design's floors (approach and lift-off
    speed limits.lift_off, impulse limits.impulse), times 100: the gait objective's penalty term."""
    at_strike = imp[list(AT_STRIKE)]
    floor = np.array([limits.lift_off, limits.impulse, limits.lift_off])
    return np.sum(np.maximum(floor - at_strike, 0)) * 100


def first_failure(model, mode, xs, xf, h, s, params, limits: "Limits"):
    """Where each edge first leaves the region the edge check demands, in time along the edge.

    Returns (constraint, at, value, limit), each (E,): ``constraint`` the EDGE_MARGINS column index of
    the first failing check (-1: none fails), ``at`` its normalized time in [0, 1], ``value`` the measured
    quantity there (clearance_min: the swing ankle's height m; lambda_y_min: lambda_y N; cop_use_max,
    friction_max: the ratio) and ``limit`` what the check demands there (clearance: the profile's
    height). Among failures at one time the EDGE_MARGINS order decides. The same quantities and
    limits as ``edge_margins`` + ``satisfied``: an edge fails there exactly when some point fails here.
    """
    p = _profile(model, mode, xs, xf, h, s, params, limits.clearance)
    s_all, n_grid = p["s"], s.size
    E = p["lam_y"].shape[0]
    S = s_all.size
    inf = np.full((E, S - n_grid), np.inf)
    value = np.empty((len(M), E, S))
    limit = np.empty((len(M), E, S))
    fails = np.zeros((len(M), E, S), dtype=bool)
    value[M.clearance_min] = np.concatenate([p["clear"], inf], axis=1)
    limit[M.clearance_min] = np.concatenate([p["need"], -inf], axis=1)
    fails[M.clearance_min] = ~(value[M.clearance_min] - limit[M.clearance_min] > 0)
    value[M.lambda_y_min], limit[M.lambda_y_min] = p["lam_y"], limits.lambda_y_min
    fails[M.lambda_y_min] = ~(p["lam_y"] >= limits.lambda_y_min)
    value[M.cop_use_max], limit[M.cop_use_max] = p["cop_use"], limits.cop_fraction
    fails[M.cop_use_max] = ~(p["cop_use"] <= limits.cop_fraction)
    value[M.friction_max], limit[M.friction_max] = p["fric"], limits.friction_max
    fails[M.friction_max] = ~(p["fric"] <= limits.friction_max)
    order = np.argsort(s_all, kind="stable")        # the points in time order
    any_fail = fails[:, :, order].any(0)             # (E, S) in time order
    failing = any_fail.any(1)
    first_pt = order[np.argmax(any_fail, axis=1)]    # (E,) point index
    rows = np.arange(E)
    which = np.argmax(fails[:, rows, first_pt], axis=0)
    constraint = np.where(failing, which, -1)
    at = np.where(failing, s_all[first_pt], np.nan)
    val = np.where(failing, value[which, rows, first_pt], np.nan)
    lim = np.where(failing, limit[which, rows, first_pt], np.nan)
    return constraint, at, val, lim


def satisfied(margins, limits: Limits):
    """Boolean per edge: every recorded margin within its limit."""
    m = np.atleast_2d(margins)
    return ((m[:, M.clearance_min] > 0) & (m[:, M.lambda_y_min] >= limits.lambda_y_min)
            & (m[:, M.cop_use_max] <= limits.cop_fraction) & (m[:, M.friction_max] <= limits.friction_max))


def violation(margins, limits: Limits):
    """A non-negative measure of how far each edge is outside the limits (0 when feasible)."""
    m = np.atleast_2d(margins)
    parts = np.empty((m.shape[0], 4))
    np.maximum(-m[:, M.clearance_min], 0, out=parts[:, 0])
    parts[:, 0] /= 0.01
    np.maximum(limits.lambda_y_min - m[:, M.lambda_y_min], 0, out=parts[:, 1])
    parts[:, 1] /= 0.05 * max(limits.lambda_y_min, 1.0)
    np.maximum(m[:, M.cop_use_max] - limits.cop_fraction, 0, out=parts[:, 2])
    parts[:, 2] /= 0.1
    np.maximum(m[:, M.friction_max] - limits.friction_max, 0, out=parts[:, 3])
    parts[:, 3] /= 0.1
    # NaN and +inf count as 1e6 each (the parts are never negative)
    np.copyto(parts, 1e6, where=~(parts < np.inf))
    return parts.sum(1)


def impact_ok(model, event, q, v, params, lift_min=0.0):
    """Impact conditions at a heel-strike waypoint (A.12): (ok, margins)."""
    mg = model.impact_margins(event, q, v, params)
    return impact_conditions(mg, lift_min), mg


def impact_conditions(mg, lift_min=0.0) -> bool:
    """impact_ok's verdict on impact margins mg (contract.layouts.IMPACT_MARGINS order)."""
    I = IMPACT_MARGINS
    return bool(abs(mg[I.height]) < 1e-9 and mg[I.approach_speed] > 0 and mg[I.impulse_y] > 0
                and mg[I.lift_off_speed] > lift_min)
