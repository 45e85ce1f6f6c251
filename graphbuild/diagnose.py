"""Why a build failed, in words a user can act on, and the diagnostic report written beside the graph
file that was not written.

A graph fails in one of two ways (docs/config.md, "When a build fails"): its cycle lies on another gait
(the gamma or R favours another speed), or some waypoints never reach its cycle. The second splits again:
no chain of feasible edges leads from them to the gait at all (the gaits are too far apart: the robot
cannot speed up, slow down or stop between them), or a chain exists but the optimal path prefers another
cycle.
"""
from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np

from . import dp


def _can_reach(n, src, dest, after_impact, targets) -> np.ndarray:
    """(n,) bool: a chain of feasible edges (and impacts) leads from the waypoint to one of targets."""
    into = [[] for _ in range(n)]
    for s, d in zip(src.tolist(), dest.tolist()):
        into[d].append(s)
    for w, a in enumerate(after_impact.tolist()):
        if a >= 0:
            into[a].append(w)
    ok = np.zeros(n, bool)
    queue = deque(targets)
    ok[list(targets)] = True
    while queue:
        w = queue.popleft()
        for s in into[w]:
            if not ok[s]:
                ok[s] = True
                queue.append(s)
    return ok


def _by_gait(names, gait_of):
    groups = {}
    for nm in names:
        groups.setdefault(gait_of[nm], []).append(nm)
    return "; ".join(f"{g}: {', '.join(v)}" for g, v in groups.items())


def problems(r, cfg) -> list:
    """One sentence per problem of a build result (build.BuildResult); empty when every graph is on its gait."""
    from .build import _effective_cycle
    X = r.waypoints
    n = len(X.names)
    idx = {nm: i for i, nm in enumerate(X.names)}
    gait_of = dict(zip(X.names, X.gaits))
    speed = {"stand": 0.0, **{g.name: g.speed for g in r.gaits}}
    dest = dp.effective_targets(r.edges["target"], X.after_impact)
    out = []
    for s in r.summaries:
        intended = _effective_cycle(X, s.name)
        gait = s.intended
        if sorted(s.cycle) != sorted(intended):
            other = gait_of.get(s.cycle[0]) if s.cycle else None
            if other is None:
                out.append(f"graph {s.name!r}: its path from the gait ends at a waypoint with no feasible edge "
                           "(a dead end): loosen [margins] or add durations (extra_durations)")
                continue
            faster = speed.get(other, 0.0) > speed.get(gait, 0.0)
            where = "[stand] gamma" if gait == "stand" else f"gamma of [[gait]] {gait!r}"
            out.append(f"graph {s.name!r} (gamma {s.gamma:g}) settles on the {other!r} gait's cycle "
                       f"({' -> '.join(s.cycle)}) instead of its own ({' -> '.join(intended)}): its gamma makes "
                       f"the {'faster' if faster else 'slower'} gait cheaper per metre, or no chain of edges "
                       f"leads to its own; {'lower' if faster else 'raise'} {where}, or change R_scale; "
                       "the edge counts between gaits show whether the edges exist (docs/config.md)")
            continue
        never = [nm for nm, e in s.entries.items() if e is None]
        if not never:
            continue
        reach = _can_reach(n, r.edges["source"], dest, X.after_impact, [idx[w] for w in intended])
        cut = [nm for nm in never if not reach[idx[nm]]]
        misled = [nm for nm in never if reach[idx[nm]]]
        if cut:
            slower = [nm for nm in cut if speed.get(gait_of[nm], 0.0) < speed.get(gait, 0.0)]
            verb = ("stop" if gait == "stand" else "slow down to the " + repr(gait) + " gait") if not slower \
                else ("speed up to the " + repr(gait) + " gait" if len(slower) == len(cut)
                      else "reach the " + repr(gait) + " gait")
            out.append(f"graph {s.name!r}: its cycle is right, but from {len(cut)} waypoints ({_by_gait(cut, gait_of)}) "
                       f"no chain of feasible edges leads to it: the robot could not {verb} from there. Add a "
                       "transition gait between those speeds ([[gait]] without gamma, docs/config.md), longer "
                       "or more transition times (extra_durations), or looser [margins]")
        if misled:
            out.append(f"graph {s.name!r}: from {len(misled)} waypoints ({_by_gait(misled, gait_of)}) feasible edges "
                       f"lead to its cycle, but the optimal path settles on another one: raise n_steps "
                       f"(now {cfg.n_steps}) or gamma of the graph's gait")
    return out


def edge_counts(r) -> list:
    """Lines of a table: feasible edges from each gait's waypoints to each gait's."""
    X = r.waypoints
    order = list(dict.fromkeys(X.gaits))
    gi = {g: i for i, g in enumerate(order)}
    dest = dp.effective_targets(r.edges["target"], X.after_impact)
    M = np.zeros((len(order), len(order)), int)
    for s, d in zip(r.edges["source"].tolist(), dest.tolist()):
        M[gi[X.gaits[s]], gi[X.gaits[d]]] += 1
    w = max(8, *(len(g) for g in order))
    lines = ["feasible edges from the gait of a row's waypoints to the gait of a column's:",
             " " * w + " " + " ".join(f"{g:>{w}}" for g in order)]
    lines += [f"{g:>{w}} " + " ".join(f"{M[i, j]:>{w}d}" for j in range(len(order))) for i, g in enumerate(order)]
    return lines


def report_path(out) -> Path:
    out = Path(out)
    return out.with_name(out.name + ".failed.txt")


def write_report(out, r, cfg, build_report_lines, found) -> Path:
    """The diagnostic report beside `out` (the graph file that was not written): the problems, the
    build's own report, the gait-to-gait edge counts and the configuration used."""
    from contract.atomic import write_text
    from . import config as cfgmod
    lines = ["gbmpc graph build FAILED: no graph file written.", "", "Problems:"]
    lines += [f"  - {p}" for p in found] or ["  (none found)"]
    lines += ["", "The build's report:"] + [f"  {x}" for x in build_report_lines]
    lines += [""] + edge_counts(r)
    lines += ["", f"Gaits: {cfg.gaits_note}", "", "Configuration (TOML):", cfgmod.to_toml(cfg)]
    path = report_path(out)
    write_text(path, "\n".join(lines) + "\n")
    return path


def gait_warnings(r, cfg) -> list:
    """One warning per gait whose design did not converge (cfg.optimizer.spread_limit, docs/config.md)."""
    out = []
    lim = cfg.optimizer.spread_limit
    for g in r.gaits:
        why = []
        if "polish_message" in g.info:   # polished: the simplex no longer describes the result
            if not g.info["polished"]:
                out.append(f"WARNING: gait {g.name!r}: its polish was not kept (SLSQP: {g.info['polish_message']}), "
                           "so it is Nelder-Mead's design, not the constrained optimum (nor robust to the "
                           "sample robots); move stride or period a little, or loosen [optimizer] robust_cop "
                           "(docs/config.md)")
            elif not g.info.get("polish_converged", True):
                out.append(f"WARNING: gait {g.name!r}: the polish stopped before it converged (SLSQP: "
                           f"{g.info['polish_message']}): its J* {g.jstar:.1f} and waypoints may change with a "
                           "small change of its numbers; move stride or period a little (docs/config.md)")
            continue
        if g.simplex_spread > lim:
            why.append(f"its final simplex spread {g.simplex_spread:.1e} is above spread_limit {lim:g}")
        if not g.info.get("found_again", True):
            why.append(f"no restart found its optimum again ({g.restarts} restarts, {g.evaluations} evaluations)")
        if why:
            out.append(f"WARNING: gait {g.name!r}: the design did not converge ({'; '.join(why)}): its J* "
                       f"{g.jstar:.1f} and waypoints may change with a small change of its numbers; raise "
                       "[optimizer] max_evals or restarts, or move stride or period a little (docs/config.md)")
    return out
