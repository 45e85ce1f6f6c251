"""Waypoint set X, transition times T and the edge candidates E over X x X x T (docs/graph-method.md, 'Waypoints' and 'Edges').

A waypoint's mode is the stance mode in which edges leave or reach it. Impact waypoints (x_c, x_f)
are reached in the mode before the impact and are never edge sources: the state jumps at no time
and cost to the waypoint their impact lands on (x_d, x_a), given by `after_impact`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import feasibility as fz

LETTERS = "abcdef"
MODE_OF_LETTER = {"a": "L", "b": "L", "c": "L", "d": "R", "e": "R", "f": "R"}
IMPACT_LANDING = {"c": "d", "f": "a"}


@dataclass
class WaypointSet:
    states: np.ndarray      # (n, 10)
    names: list
    gaits: list
    modes: list
    after_impact: np.ndarray  # (n,) int

    def index(self, name):
        return self.names.index(name)


def assemble(stand_state, gait_results, labels, extra=()):
    """X = {x_a0}, the six waypoints of every gait, then `extra` (name, gait, mode, state) ordinary
    waypoints (the designed stop), in that order."""
    states, names, gaits, modes = [stand_state], ["a0"], ["stand"], ["L"]
    for g, label in zip(gait_results, labels):
        for letter in LETTERS:
            states.append(g.states[letter])
            names.append(letter + label)
            gaits.append(g.name)
            modes.append(MODE_OF_LETTER[letter])
    for name, gait, mode, state in extra:
        states.append(np.asarray(state, float))
        names.append(name)
        gaits.append(gait)
        modes.append(mode)
    after = np.full(len(names), -1, dtype=np.int64)
    for i, nm in enumerate(names):
        if nm[0] in IMPACT_LANDING and nm[1:] in labels:
            after[i] = names.index(IMPACT_LANDING[nm[0]] + nm[1:])
    return WaypointSet(np.array(states), names, gaits, modes, after)


def travel(model, mode, qs, qf, params):
    """Horizontal travel of the body, from the stance ankle's displacement (paper eq. 20)."""
    k = 0 if mode == "L" else 1
    fs = model.batch("feet", q=qs, p=params)[0]
    ff = model.batch("feet", q=qf, p=params)[0]
    return fs[:, k, 0] - ff[:, k, 0]


def candidates(X: WaypointSet, durations):
    """All (source, target, duration index) with both ends in one mode.

    Sources are not impact waypoints (the state leaves them at once through the impact), and
    targets are not landing waypoints (x_a, x_d: their swing foot is on the ground moving up, so
    arriving there other than by an impact would mean coming up through the ground).
    """
    n, m = len(X.names), len(durations)
    src, dst, dur = np.meshgrid(np.arange(n), np.arange(n), np.arange(m), indexing="ij")
    src, dst, dur = src.ravel(), dst.ravel(), dur.ravel()
    modes = np.array(X.modes)
    landing = np.zeros(n, bool)
    landing[X.after_impact[X.after_impact >= 0]] = True
    keep = (X.after_impact[src] < 0) & (modes[src] == modes[dst]) & ~landing[dst]
    return src[keep], dst[keep], dur[keep]


def check(model, X: WaypointSet, durations, limits: fz.Limits, n_points, params, R, chunk=4000,
          progress=None):
    """Feasibility, margins, J* and travel of every candidate edge. Returns a dict of arrays
    (source, target, duration, jstar, travel, margins, feasible) over all candidates."""
    src, dst, dur = candidates(X, durations)
    h = np.asarray(durations, float)[dur]
    s = fz.grid(n_points)
    margins = np.empty((src.size, len(fz.MARGIN_NAMES)))
    jstar = np.empty(src.size)
    modes = np.array(X.modes)
    for mode in ("L", "R"):
        idx = np.flatnonzero(modes[src] == mode)
        for lo in range(0, idx.size, chunk):
            sel = idx[lo:lo + chunk]
            xs, xf = X.states[src[sel]], X.states[dst[sel]]
            margins[sel] = fz.edge_margins(model, mode, xs, xf, h[sel], s, params, limits.clearance)
            jstar[sel] = model.batch("jstar_" + mode, xs=xs, xf=xf, h=h[sel], R=R, p=params)[0].ravel()
            if progress is not None:
                progress(sel.size)
    ok = fz.satisfied(margins, limits) & np.isfinite(jstar)
    # An edge into a heel-strike waypoint must arrive with the impact conditions (checked once per
    # waypoint: they depend on the target state only).
    for i in np.flatnonzero(X.after_impact >= 0):
        event = "LR" if X.modes[i] == "L" else "RL"
        good, _ = fz.impact_ok(model, event, X.states[i, :5], X.states[i, 5:], params)
        if not good:
            ok &= dst != i
    trav = np.empty(src.size)
    for mode in ("L", "R"):
        sel = np.flatnonzero(modes[src] == mode)
        trav[sel] = travel(model, mode, X.states[src[sel], :5], X.states[dst[sel], :5], params)
    return dict(source=src, target=dst, duration=dur, jstar=jstar, travel=trav, margins=margins,
                feasible=ok)


# Names of the refusals that are not an edge margin (those are named by contract.layouts.EDGE_MARGINS).
JSTAR = "jstar"                    # J* not finite (a singular plan)
IMPACT = "impact_conditions"       # the target is a heel strike whose impact conditions fail
STAND_DURATION = "stand_duration"  # build rule: the stand-still self-loop keeps its own duration only
TRANSITION = "transition_gait"     # build rule: no edges inside a transition gait from its landings
GAIT_DURATION = "gait_duration"    # build rule: a walking gait's steps and the designed stop keep their own durations
SELF_LOOP = "self_loop"            # build rule: only the stand-still waypoint loops on itself
STOP_ENTRY = "stop_entry"          # build rule: the designed stop's waypoint is entered from its gait's landing only
REFUSALS = fz.MARGIN_NAMES + (JSTAR, IMPACT, STAND_DURATION, TRANSITION, GAIT_DURATION, SELF_LOOP, STOP_ENTRY)


def refusals(model, X: WaypointSet, durations, limits: fz.Limits, n_points, params, ed, refused, rule):
    """Why each refused candidate was refused: the first check it fails (docs/graph-file.md, /refused).

    ``ed``: `check`'s output over all candidates; ``refused`` (C,) bool; ``rule`` (C,) object array, the
    build rule's name where one removed the candidate (else None). Returns a dict over the refused
    candidates: source, target, duration, jstar, travel, margins (the edge margins), constraint (names
    from REFUSALS), at (normalized time along the edge; NaN for a build rule or J*), value, limit (NaN
    where not a measured quantity). Contact checks come first (the earliest failing point in time),
    then J*, the impact conditions (at the end, 1.0), the build rules.
    """
    idx = np.flatnonzero(refused)
    src, dst, dur = ed["source"][idx], ed["target"][idx], ed["duration"][idx]
    h = np.asarray(durations, float)[dur]
    constraint = np.full(idx.size, -1)
    at, value, limit = (np.full(idx.size, np.nan) for _ in range(3))
    modes = np.array(X.modes)
    s = fz.grid(n_points)
    for mode in ("L", "R"):
        sel = np.flatnonzero(modes[src] == mode)
        if sel.size:
            c, a, v, lm = fz.first_failure(model, mode, X.states[src[sel]], X.states[dst[sel]], h[sel], s,
                                           params, limits)
            constraint[sel], at[sel], value[sel], limit[sel] = c, a, v, lm
    names = np.array([REFUSALS[c] if c >= 0 else None for c in constraint], dtype=object)
    rest = constraint < 0
    bad_impact = np.zeros(len(X.names), bool)
    for i in np.flatnonzero(X.after_impact >= 0):
        event = "LR" if X.modes[i] == "L" else "RL"
        bad_impact[i] = not fz.impact_ok(model, event, X.states[i, :5], X.states[i, 5:], params)[0]
    for cond, name, where in ((~np.isfinite(ed["jstar"][idx]), JSTAR, np.nan), (bad_impact[dst], IMPACT, 1.0)):
        hit = rest & cond
        names[hit], at[hit] = name, where
        rest &= ~hit
    names[rest] = np.asarray(rule, dtype=object)[idx][rest]
    if any(n is None for n in names):
        raise ValueError("a refused candidate has no reason: the edge check and refusals disagree")
    return dict(source=src, target=dst, duration=dur, jstar=ed["jstar"][idx], travel=ed["travel"][idx],
                margins=ed["margins"][idx], constraint=names, at=at, value=value, limit=limit)
