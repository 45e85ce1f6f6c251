"""The offline stage end to end: gaits -> waypoints -> edge candidates -> DP per gamma -> HDF5.

Everything numeric goes through the compiled library (runtime.Model), so the graphs are built by
the same code the controller runs.
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from model.params import LAYOUT

from . import config as cfgmod
from . import fingerprint
from . import dp, edges, feasibility as fz, gaits, gamma as gammamod, graphfile, postures, robustness, stop as stopmod

MARGIN_NAMES = fz.MARGIN_NAMES + ("absorbed_error",)
MARGIN_UNITS = fz.MARGIN_UNITS + ("1 (scaled state: rad and 0.25 s x rad/s)",)
from .errors import GraphBuildError


@dataclass
class GraphSummary:
    name: str
    gamma: float
    cycle: list             # waypoint names of the settled cycle (in effective destinations)
    on_gait: bool
    intended: str           # the gait the cycle should lie on
    entries: dict           # waypoint name -> entry waypoint name into the cycle (None: another cycle)


@dataclass
class BuildResult:
    path: Path | None
    waypoints: edges.WaypointSet
    durations: np.ndarray
    gaits: list
    edges: dict             # feasible edges only
    n_candidates: int
    graphs: dict            # name -> (successor, value)
    summaries: list
    timings: dict = field(default_factory=dict)
    params: np.ndarray | None = None
    stop: stopmod.StopResult | None = None
    refused: dict | None = None     # the refused candidates and why (edges.refusals)
    gammas: dict | None = None      # graph name -> gamma used ("auto" resolved)
    bands: dict | None = None       # graph name -> gamma.Band
    lines: list | None = None       # gamma.CycleLine of every graph's cycle
    auto: tuple = ()                # the graphs whose gamma was "auto"

    @property
    def ok(self):
        return all(s.on_gait for s in self.summaries)


def _progress(total, desc, enabled):
    if not enabled:
        return None, (lambda: None)
    from tqdm import tqdm
    bar = tqdm(total=total, desc=desc, unit="edge" if "edge" in desc else "it", leave=False,
               file=sys.stderr, dynamic_ncols=True)
    return bar.update, bar.close


def limits_of(cfg, params, layout):
    m = cfg.margins
    return fz.Limits(lambda_y_min=m.lambda_y * fz.body_weight(params, layout), cop_fraction=m.cop, friction_max=m.friction,
                     clearance_min=m.clearance, clearance_ramp=m.clearance_ramp, lift_off=m.lift_off,
                     impulse=m.impulse)


def design_limits(lim: fz.Limits, slack: float = 0.05):
    """Tighter limits for the gait design than for the edge check: an optimum sits on the boundary,
    and with no slack a gait would lose its own edges to a denser check grid or a rounding of h."""
    return fz.Limits(lambda_y_min=lim.lambda_y_min * (1 + slack), cop_fraction=lim.cop_fraction * (1 - slack),
                     friction_max=lim.friction_max * (1 - slack), clearance_min=lim.clearance_min * (1 + slack),
                     clearance_ramp=lim.clearance_ramp, lift_off=lim.lift_off, impulse=lim.impulse)


# A polished gait's Nelder-Mead is only the polish's starting point: one run of this many evaluations
# (the default gaits polish to the same optimum from it as from 3 restarts of 4000, in 60-70 % of the
# time, docs/performance.md). A start that fails, or whose polish is not kept or not confirmed, is
# designed again with the full [optimizer] settings.
POLISH_START_EVALS = 1500


def _design_one(model, cfg, params, g):
    layout = list(model.param_layout)
    leg = min(postures.leg_lengths(model, params))
    lim = design_limits(limits_of(cfg, params, layout), cfg.margins.design_slack)
    o = cfg.optimizer
    hip_height = float(np.sqrt((g.extension * leg) ** 2 - (g.stride / 2) ** 2))

    def nelder_mead(restarts, max_evals):
        return gaits.design(model, params, cfg.R, lim, fz.grid(cfg.check_points), name=g.name, stride=g.stride,
                            period=g.period, clearance=g.clearance, hip_height=hip_height,
                            hip_height_swing=g.extension_swing * leg, restarts=restarts, max_evals=max_evals,
                            xatol=o.xatol, fatol=o.fatol, seed=o.seed)

    if not (o.polish if g.polish is None else g.polish):
        return nelder_mead(o.restarts, o.max_evals)
    from .polish import polish   # SLSQP from the Nelder-Mead point (graphbuild/polish.py)
    level = o.robust if g.robust is None else g.robust
    samples = robust_samples(cfg, params, layout, level) if level > 0 else ()
    s_grid = fz.grid(cfg.check_points)
    try:
        result = polish(model, params, cfg.R, lim, s_grid, nelder_mead(0, min(o.max_evals, POLISH_START_EVALS)),
                        *samples)
        if result.info["polished"] and result.info["polish_converged"]:
            return result
    except GraphBuildError:
        pass
    return polish(model, params, cfg.R, lim, s_grid, nelder_mead(o.restarts, o.max_evals), *samples)


def robust_samples(cfg, params, layout, level=None):
    """The robust design's sample robots and their limits ([optimizer] robust, or `level`): the
    model-error sweep's draw, seeded apart from the sweep's robots."""
    from runtime.sim.simulator import perturbed_params
    from .polish import SampleLimits
    o, m = cfg.optimizer, cfg.margins
    rng = np.random.default_rng([o.seed, 7])
    level = o.robust if level is None else level
    samples = np.array([perturbed_params(params, layout, level, rng, o.robust_legs) for _ in range(o.robust_samples)])
    weight = np.array([fz.body_weight(p, layout) for p in samples])
    return samples, SampleLimits(lambda_y_min=m.lambda_y * weight, cop_fraction=o.robust_cop, friction_max=m.friction)


_worker_model = None


def _worker_init(build_dir, parent=None):
    global _worker_model
    from runtime.analysis.threads import one_blas_thread
    from .workers import die_with_parent
    die_with_parent(parent)
    one_blas_thread()
    import runtime
    _worker_model = runtime.load_model(build_dir)


def _worker_design(cfg, params, g):
    return _design_one(_worker_model, cfg, params, g)


def stand_state(model, cfg, params) -> np.ndarray:
    """x_a0: the stand-still waypoint ([stand] extension and lift), at rest."""
    leg = min(postures.leg_lengths(model, params))
    q0 = postures.stand_still(model, params, cfg.stand.extension * leg, cfg.stand.lift)
    return np.r_[q0, np.zeros(5)]


def design_gaits(model, cfg, params, progress=True, log=print, workers=None):
    """x_a0 and every gait of cfg. The gaits are independent optimizations: with more than one
    core they run in worker processes (same results: each design is seeded on its own)."""
    import os
    workers = min(len(cfg.gaits), workers or os.cpu_count() or 1)
    if workers > 1:
        stand, results, _ = _design_in_workers(model, cfg, params, progress, workers, with_stop=False)
        return stand, results
    from runtime.analysis.threads import one_blas_thread
    update, close = _progress(len(cfg.gaits), "gait design", progress)
    try:
        results = []
        with one_blas_thread():
            for g in cfg.gaits:
                results.append(_design_one(model, cfg, params, g))
                if update:
                    update(1)
    finally:
        close()
    return stand_state(model, cfg, params), results


def design_waypoints(model, cfg, params, progress=True, log=print, workers=None):
    """(x_a0, every gait of cfg, the designed stop or None). With more than one core the designs
    run in worker processes, the stop as soon as its gait is done, beside the other gaits (the
    same results as one after the other: each design is seeded on its own)."""
    import os
    workers = min(len(cfg.gaits), workers or os.cpu_count() or 1)
    if workers > 1:
        return _design_in_workers(model, cfg, params, progress, workers, with_stop=True)
    stand, results = design_gaits(model, cfg, params, progress=progress, log=log, workers=1)
    return stand, results, design_stop(model, cfg, params, stand, results)


def _worker_stop(cfg, params, stand, gait_result):
    return _design_stop_from(_worker_model, cfg, params, stand, gait_result)


def _design_in_workers(model, cfg, params, progress, workers, with_stop):
    """design_waypoints (with_stop) or design_gaits in `workers` processes: (x_a0, gaits, stop or None)."""
    import os
    from concurrent.futures import ProcessPoolExecutor
    from .workers import terminate
    stand = stand_state(model, cfg, params)
    stop_name = stop_gait_name(cfg) if with_stop else None
    update, close = _progress(len(cfg.gaits) + (stop_name is not None), "gait design", progress)
    ex = ProcessPoolExecutor(workers, initializer=_worker_init, initargs=(model.build_dir, os.getpid()))
    try:
        # Submitted in order, so the stop queues behind the gaits not yet started.
        futures = [ex.submit(_worker_design, cfg, params, g) for g in cfg.gaits]
        results, stop_future = [], None
        for g, f in zip(cfg.gaits, futures):
            results.append(f.result())
            if update:
                update(1)
            if g.name == stop_name:
                stop_future = ex.submit(_worker_stop, cfg, params, stand, results[-1])
        stop = None if stop_future is None else stop_future.result()
        if update and stop_future is not None:
            update(1)
    except BaseException:   # an error or Ctrl-C: stop the other designs now, not when they end
        terminate(ex)
        raise
    finally:
        close()
    ex.shutdown()
    return stand, results, stop


def stop_gait_name(cfg):
    """The name of the gait the designed stop starts from (None: no designed stop), from the
    configuration alone: "slowest" is the walking gait (one with a gamma) of the least stride / period."""
    s = cfg.stand.stop_from
    if s == "none":
        return None
    if s == "slowest":
        return min((g for g in cfg.gaits if g.gamma is not None), key=lambda g: g.stride / g.period).name
    return s


def stop_gait(cfg, gait_results):
    """The gait result the designed stop starts from (None: no designed stop)."""
    name = stop_gait_name(cfg)
    return None if name is None else next(g for g in gait_results if g.name == name)


def design_stop(model, cfg, params, stand_state, gait_results):
    """The stop waypoint x_s from the chosen gait's landing x_a to x_a0 (graphbuild/stop.py)."""
    from runtime.analysis.threads import one_blas_thread
    g = stop_gait(cfg, gait_results)
    if g is None:
        return None
    with one_blas_thread():
        return _design_stop_from(model, cfg, params, stand_state, g)


def _design_stop_from(model, cfg, params, stand_state, g):
    layout = list(model.param_layout)
    leg = min(postures.leg_lengths(model, params))
    lim = dataclasses.replace(design_limits(limits_of(cfg, params, layout), cfg.margins.design_slack),
                              clearance_min=cfg.stand.stop_clearance)
    o = cfg.optimizer
    return stopmod.design(model, params, cfg.R, lim, fz.grid(cfg.check_points), gait=g.name,
                          xa=g.states["a"], x0=stand_state, hip_height=cfg.stand.extension * leg,
                          lift=cfg.stand.lift, restarts=o.restarts, max_evals=o.max_evals, seed=o.seed)


def durations_of(cfg, gait_results, stop=None):
    """T: the union of the gaits' transition times, the stand self-loop's, the designed stop's and
    the extra ones."""
    T = {cfg.stand.duration, *cfg.extra_durations}
    for g in gait_results:
        T |= {g.T1, g.T - g.T1}
    if stop is not None:
        T |= {stop.h1, stop.h2}
    return np.array(sorted(T))


def run(model, cfg, out=None, progress=True, log=print) -> BuildResult:
    t0 = time.perf_counter()
    params = np.array(cfg.robot.vector())
    if tuple(model.param_layout) != tuple(LAYOUT):
        raise GraphBuildError("the compiled library's parameter layout differs from the model's: run `make codegen`")
    stand_state, results, stop = design_waypoints(model, cfg, params, progress=progress, log=log)
    labels = [g.label or str(i + 1) for i, g in enumerate(cfg.gaits)]
    t_gaits = time.perf_counter()
    extra = []
    if stop is not None:
        label = labels[[g.name for g in results].index(stop.gait)]
        extra.append(("s" + label, "stand", "L", stop.state))
    X = edges.assemble(stand_state, results, labels, extra)
    durations = durations_of(cfg, results, stop)
    lim = limits_of(cfg, params, list(model.param_layout))
    src, _, _ = edges.candidates(X, durations)
    update, close = _progress(src.size, "edge checks", progress)
    ed = edges.check(model, X, durations, lim, cfg.check_points, params, cfg.R, progress=update)
    close()
    # The stand-still self-loop has its own duration only (the DP sums cost per edge, so a
    # shorter loop would make standing cheaper; its duration is a design choice).
    i0 = X.index("a0")
    d0 = int(np.argmin(np.abs(durations - cfg.stand.duration)))
    self_loop = (ed["source"] == i0) & (ed["target"] == i0)
    rule = np.full(ed["source"].size, None, dtype=object)
    rule[ed["feasible"] & self_loop & (ed["duration"] != d0)] = edges.STAND_DURATION
    ed["feasible"] &= ~self_loop | (ed["duration"] == d0)
    # Only the stand-still waypoint loops on itself: a loop elsewhere (the stop's s1 swaying on one
    # foot, say) can be cheaper per edge than standing, and a graph would settle on it.
    other_loop = (ed["source"] == ed["target"]) & (ed["source"] != i0)
    rule[ed["feasible"] & other_loop] = edges.SELF_LOOP
    ed["feasible"] &= ~other_loop
    # The designed stop's waypoint is a stop: entered only from its gait's landing (x_a). Otherwise a
    # graph may start walking through it (a0 -> s1 -> c1, a lift and a hold on one foot) when the
    # stop's design moves a little.
    if stop is not None:
        i_s, i_a = X.index("s" + gait_label(X, stop.gait)), X.index("a" + gait_label(X, stop.gait))
        entry = (ed["target"] == i_s) & (ed["source"] != i_a)
        rule[ed["feasible"] & entry] = edges.STOP_ENTRY
        ed["feasible"] &= ~entry
    # A transition gait cannot form a cycle: its landing waypoints (x_a, x_d) lead to other gaits
    # only, so the robot passes through it (e.g. high -> b3 -> c3 -> d3 -> low) and never stays.
    gait_of = np.array(X.gaits)
    transition = [g.name for g in cfg.gaits if g.gamma is None]
    landing = np.zeros(len(X.names), bool)
    landing[X.after_impact[X.after_impact >= 0]] = True
    internal = (np.isin(gait_of[ed["source"]], transition) & landing[ed["source"]]
                & (gait_of[ed["source"]] == gait_of[ed["target"]]))
    rule[ed["feasible"] & internal] = edges.TRANSITION
    ed["feasible"] &= ~internal
    # A walking gait's own steps (a->b, b->c, d->e, e->f) and the designed stop's two edges keep their
    # designed durations only. The DP takes, per pair of waypoints, the duration of least J* (the travel
    # is the pair's); a design at a fixed period need not be that one for each part, and another
    # design's duration a few ms away would then set the cycle's period or the stop's timing in place
    # of its own (docs/graph-build.md).
    other = gait_duration_mismatch(cfg, X, results, durations, ed, stop)
    rule[ed["feasible"] & other] = edges.GAIT_DURATION
    ed["feasible"] &= ~other
    n_candidates = ed["source"].size
    keep = ed.pop("feasible")
    refused = edges.refusals(model, X, durations, lim, cfg.check_points, params, ed, ~keep, rule)
    ed = {k: v[keep] for k, v in ed.items()}
    t_edges = time.perf_counter()
    # How large a state error each feasible edge absorbs under level 1 (an extra margins column).
    ab = robustness.absorbed(model, X, durations, ed, lim, cfg.check_points, params)
    ed["margins"] = np.column_stack([ed["margins"], ab])
    t_robust = time.perf_counter()

    dest = dp.effective_targets(ed["target"], X.after_impact)
    n = len(X.names)
    dp.check_connectivity(n, ed["source"], dest, after_impact=X.after_impact, names=X.names)
    gammas, bands, lines = resolve_gammas(cfg, X, ed, dest)
    t_bands = time.perf_counter()
    graphs, summaries = {}, []
    for name, gamma in gammas.items():
        succ, value = solve_gamma(cfg, X, ed, dest, gamma)
        graphs[name] = (succ, value)
        summaries.append(summarize(name, gamma, X, succ, dest))
    t_dp = time.perf_counter()
    result = BuildResult(out, X, durations, results, ed, n_candidates, graphs, summaries,
                         dict(gaits=t_gaits - t0, edges=t_edges - t_gaits, robustness=t_robust - t_edges,
                              bands=t_bands - t_robust, dp=t_dp - t_bands))
    result.params = params
    result.stop = stop
    result.refused, result.gammas, result.bands, result.lines = refused, gammas, bands, lines
    result.auto = tuple(g for g, v in cfg.graph_gammas().items() if v == gammamod.AUTO)
    if out is not None:
        write(out, model, cfg, result)
    result.timings["total"] = time.perf_counter() - t0
    return result


def designed_steps(cfg, X, results, stop=None):
    """[(source name, target name, designed duration)]: each walking gait's four cycle edges and the
    designed stop's two (a -> s, s -> a0)."""
    walking = {g.name for g in cfg.gaits if g.gamma is not None}
    out = []
    for r in results:
        if r.name in walking:
            for (a, b), h in zip(cycle_pairs(X, r.name), (r.T1, r.T - r.T1) * 2):   # a->b, b->c, d->e, e->f
                out.append((a, b, h))
    if stop is not None:
        label = gait_label(X, stop.gait)
        out += [("a" + label, "s" + label, stop.h1), ("s" + label, "a0", stop.h2)]
    return out


def gait_duration_mismatch(cfg, X, results, durations, ed, stop=None):
    """(C,) bool: candidates along a designed step (designed_steps) at another duration than its own."""
    index = {nm: i for i, nm in enumerate(X.names)}
    out = np.zeros(ed["source"].size, bool)
    for a, b, h in designed_steps(cfg, X, results, stop):
        d = int(np.argmin(np.abs(durations - h)))
        out |= (ed["source"] == index[a]) & (ed["target"] == index[b]) & (ed["duration"] != d)
    return out


def solve_gamma(cfg, X, ed, dest, gamma, plan=None):
    """The graph for one gamma: (successor, value), as the file stores it. plan: a dp.Plan of the
    edges (ed["source"], dest), for many gammas."""
    n = len(X.names)
    cost = dp.edge_costs(ed["jstar"], ed["travel"], gamma)
    tail = dp.tail_value(n, ed["source"], dest, cost, cfg.n_steps, plan=plan) if cfg.tail_value else None
    return dp.solve(n, ed["source"], dest, cost, cfg.n_steps, terminal=tail, after_impact=X.after_impact, plan=plan)


def gait_label(X, gait):
    """The waypoint suffix of a gait ("1" for a1..f1)."""
    return next(nm[1:] for nm, g in zip(X.names, X.gaits) if g == gait)


def cycle_pairs(X, gait):
    """The intended cycle as raw (source, target) name pairs: a->b, b->c, d->e, e->f; a0->a0 for stand."""
    if gait == "stand":
        return [("a0", "a0")]
    label = gait_label(X, gait)
    return [(a + label, b + label) for a, b in ("ab", "bc", "de", "ef")]


def resolve_gammas(cfg, X, ed, dest):
    """Every graph's gamma band (graphbuild/gamma.py), and the gammas to build with: a gait's
    ``gamma = "auto"`` becomes the middle of its band. Returns (gammas, bands, lines)."""
    wanted = cfg.graph_gammas()
    names = list(wanted)
    lines = [gammamod.cycle_line(g, cycle_pairs(X, g), X.names, ed["source"], ed["target"], ed["jstar"],
                                 ed["travel"]) for g in names]
    per_m = [ln.jstar / ln.travel for ln in lines if ln.missing is None and ln.travel > 0]
    fixed = [float(v) for v in wanted.values() if v != gammamod.AUTO]
    # the scan's top: twice the largest of the gaits' J* per metre, the fixed gammas and the envelope's
    # breakpoints (beyond them the cycle of the largest travel per edge wins)
    breaks = [c for span in gammamod.envelope(lines, 1e12).values() if span for c in span
              if math.isfinite(c) and c < 1e12]
    top = 2.0 * max(per_m + fixed + breaks + [1.0])
    env = gammamod.envelope(lines, top)
    spans = [s for s in env.values() if s is not None]
    hints = [0.5 * (a + min(b, top)) for a, b in spans] + [c for a, b in spans for c in (a, b) if math.isfinite(c)]

    plan = dp.Plan(len(X.names), ed["source"], dest)   # one layout of the edges for every gamma scanned

    def on_cycle(gamma):
        succ, _ = solve_gamma(cfg, X, ed, dest, gamma, plan)
        return {g: summarize(g, gamma, X, succ, dest).on_gait for g in names}

    memo, bands = {}, {}
    for ln in lines:
        b = gammamod.band(ln.gait, on_cycle, top, hints, memo=memo)
        b.envelope = env[ln.gait]
        if not b.exists:
            if ln.missing is not None:
                b.reason = f"its cycle lacks a feasible edge {ln.missing}"
            elif env[ln.gait] is None:
                b.reason = gammamod.why_dominated(ln, lines, top)
            else:
                lo, hi = env[ln.gait]
                b.reason = (f"its cycle is the cheapest per edge for gamma in [{lo:.0f}, {hi:.0f}], but there the "
                            "DP settles elsewhere or some waypoint does not enter it (cycles mixing gaits, entries)")
        bands[ln.gait] = b
    gammas = {}
    for g, v in wanted.items():
        if v == gammamod.AUTO:
            if bands[g].exists:
                gammas[g] = float(round(bands[g].auto))
            else:
                # No band: build on with the middle of the span where its cycle is cheapest per edge (or
                # 0), so that the failed build's report shows where each waypoint's path goes instead.
                span = env[g]
                gammas[g] = float(round(0.5 * (span[0] + min(span[1], top)))) if span else 0.0
        else:
            gammas[g] = float(v)
    return gammas, bands, lines


def _effective_cycle(X, gait):
    """The intended cycle in effective destinations: a, b, d, e of a gait (c, f jump on); a0 for stand."""
    if gait == "stand":
        return ["a0"]
    label = gait_label(X, gait)
    return [c + label for c in "abde"]


def summarize(name, gamma, X, succ, dest):
    start = X.index("a0") if name == "stand" else X.gaits.index(name)
    cyc = dp.settled_cycle(succ, dest, start, after_impact=X.after_impact)
    cyc_names = [X.names[i] for i in cyc] if cyc is not None else []
    intended = sorted(_effective_cycle(X, name))
    ent = dp.entries(succ, dest, after_impact=X.after_impact)
    entries_by_name = {}
    cyc_set = set(cyc or [])
    for i, nm in enumerate(X.names):
        if X.after_impact[i] >= 0:
            continue
        c = int(ent.cycle_of[i])
        same = c >= 0 and set(ent.cycles[c]) == cyc_set
        e = int(ent.entry[i])
        entries_by_name[nm] = X.names[e] if (e >= 0 and same) else None
    on_gait = sorted(cyc_names) == intended and all(v is not None for v in entries_by_name.values())
    return GraphSummary(name, gamma, cyc_names, on_gait, name, entries_by_name)


def write(path, model, cfg, r: BuildResult):
    params = r.params
    graphfile.write(
        path,
        waypoints=r.waypoints.states, names=r.waypoints.names, gaits=r.waypoints.gaits,
        modes=r.waypoints.modes, after_impact=r.waypoints.after_impact, durations=r.durations,
        edges=dict(source=r.edges["source"], target=r.edges["target"], duration=r.edges["duration"],
                   jstar=r.edges["jstar"], travel=r.edges["travel"], margins=r.edges["margins"],
                   margin_names=list(MARGIN_NAMES)),
        graphs={name: dict(gamma=float(g), n_steps=cfg.n_steps, successor=r.graphs[name][0],
                           value=r.graphs[name][1]) for name, g in r.gammas.items()},
        refused=r.refused,
        params=params, param_layout=list(model.param_layout), R=cfg.R,
        library_hash=model.manifest_hash, config=cfgmod.to_toml(cfg),
        extra={fingerprint.BUILDER_HASH: fingerprint.builder_hash(), "gamma_bands": json.dumps(band_table(r)), "gait_summary": json.dumps(gait_table(r)), "stop_summary": json.dumps(stop_row(r)), "margin_units": json.dumps(dict(
            zip(MARGIN_NAMES, MARGIN_UNITS))), "absorbed_error": json.dumps(dict(
                ladder=list(robustness.LADDER), samples=robustness.SAMPLES, v_scale=robustness.V_SCALE))},
    )


def _worst(margins) -> dict:
    """The worst of each edge-margin column over the rows (smallest of the lower bounds, largest of
    the upper), by name."""
    M = fz.M
    return dict(clearance_min=float(margins[:, M.clearance_min].min()),
                lambda_y_min=float(margins[:, M.lambda_y_min].min()),
                cop_use_max=float(margins[:, M.cop_use_max].max()),
                friction_max=float(margins[:, M.friction_max].max()))


def band_table(r: BuildResult):
    """One row per graph: its gamma, the band where the DP settles on its cycle, the cycle's line."""
    rows = []
    lines = {ln.gait: ln for ln in r.lines or []}
    for name, b in (r.bands or {}).items():
        ln = lines[name]
        rows.append(dict(graph=name, gamma=r.gammas[name], from_auto=name in (r.auto or ()),
                         inside=b.contains(r.gammas[name]), jstar_per_edge=None if ln.missing else ln.jstar,
                         travel_per_edge=None if ln.missing else ln.travel, **b.as_dict()))
    return rows


def outside_bands(r: BuildResult) -> list:
    """'low: gamma 6000 is outside its band [3569, 5157]: set gamma = "auto" or ...' for every graph whose
    gamma is out of its band, or that has no band, each with what to change."""
    out = []
    for row in band_table(r):
        if row["lo"] is not None and not row["inside"]:
            hi = "inf" if row["open"] else f"{row['hi']:.0f}"
            out.append(f"{row['graph']}: gamma {row['gamma']:.0f} is outside its band [{row['lo']:.0f}, {hi}]: "
                       'set gamma = "auto" or a value in the band')
        elif row["lo"] is None:
            what = ("it has gamma = \"auto\", and the build used " if row["from_auto"] else "at ") + \
                f"gamma {row['gamma']:.0f}"
            fix = ("change the stand posture ([stand]) or see the problems above" if row["graph"] == "stand" else
                   "change the gait's numbers, add a transition gait, or make it a transition gait (no gamma)")
            out.append(f"{row['graph']}: no gamma settles on its cycle ({row['reason']}; {what}): {fix}")
    return out


def gait_table(r: BuildResult):
    rows = []
    for g in r.gaits:
        rows.append(dict(gait=g.name, stride=g.stride, period=g.T, T1=g.T1, speed=g.speed,
                         jstar=g.jstar, jstar_per_m=g.jstar / g.stride, torque_cost=g.torque_cost,
                         **_worst(g.margins), simplex_spread=g.simplex_spread, evaluations=g.evaluations))
    return rows


def stop_row(r: BuildResult):
    """The designed stop for the file and the report (None when the build has none)."""
    if r.stop is None:
        return None
    st = r.stop
    name = r.waypoints.names[-1]
    return dict(waypoint=name, gait=st.gait, h1=st.h1, h2=st.h2, jstar=st.jstar,
                **{("clearance_above_profile" if k == "clearance_min" else k): v for k, v in _worst(st.margins).items()},
                evaluations=st.evaluations)


def report(r: BuildResult, out=print, cfg=None):
    out("Gaits (one step; J* and the torque-cost quadrature in (N m)^2 s with R):")
    out(f"{'gait':>6} {'T1 s':>7} {'speed':>6} {'J*':>8} {'J*/m':>8} {'quad':>8} {'clear m':>8} "
        f"{'lam_y N':>8} {'CoP':>5} {'fric':>5} {'spread':>8}")
    for row in gait_table(r):
        out(f"{row['gait']:>6} {row['T1']:7.4f} {row['speed']:6.3f} {row['jstar']:8.1f} {row['jstar_per_m']:8.0f} "
            f"{row['torque_cost']:8.1f} {row['clearance_min']:8.4f} {row['lambda_y_min']:8.1f} "
            f"{row['cop_use_max']:5.2f} {row['friction_max']:5.2f} {row['simplex_spread']:8.1e}")
    if cfg is not None:
        from .diagnose import gait_warnings
        for w in gait_warnings(r, cfg):
            out(w)
    st = stop_row(r)
    if st is not None:
        out(f"Stop from {st['gait']}: {st['waypoint']} ({st['h1']:.3f} s + {st['h2']:.3f} s), J* {st['jstar']:.1f}, "
            f"clear of its profile by {st['clearance_above_profile'] * 1000:.2f} mm, CoP {st['cop_use_max']:.2f}, "
            f"friction {st['friction_max']:.2f}")
    out(f"Waypoints {len(r.waypoints.names)}, durations {len(r.durations)}, "
        f"edges {r.edges['source'].size} feasible of {r.n_candidates} candidates")
    out("Gamma bands (where the DP settles on the graph's cycle; (N m)^2 s per m):")
    for row in band_table(r):
        if row["lo"] is None:
            out(f"  {row['graph']:>6}: no band: {row['reason']}")
            continue
        hi = "inf" if row["open"] else f"{row['hi']:.0f}"
        more = "".join(f" and [{a:.0f}, {'inf' if b is None or math.isinf(b) else f'{b:.0f}'}]" for a, b in row["others"])
        flag = "" if row["inside"] else "  OUTSIDE ITS BAND"
        out(f"  {row['graph']:>6}: [{row['lo']:.0f}, {hi}]{more}, middle {row['auto']:.0f}; "
            f"gamma {row['gamma']:.0f}{' (auto)' if row['from_auto'] else ''}{flag}")
    out("Graphs:")
    for s in r.summaries:
        never = sum(v is None for v in s.entries.values())
        status = ("on its gait" if s.on_gait else "MISSES ITS GAIT" if sorted(s.cycle) != sorted(
            _effective_cycle(r.waypoints, s.name)) else f"cycle on its gait, but {never} waypoints never reach it")
        out(f"  {s.name:>6} gamma {s.gamma:>8.0f}: cycle {' -> '.join(s.cycle) or '(none)'}  [{status}]")
        ent = ", ".join(f"{k}->{v if v is not None else 'never'}" for k, v in s.entries.items())
        out(f"         entries: {ent}")
    out("  (entries: the waypoint where each waypoint's path joins the graph's cycle; 'never': it settles on "
        "another cycle)")
    if r.timings:
        out("Time: " + ", ".join(f"{k} {v:.2f} s" for k, v in r.timings.items()))
