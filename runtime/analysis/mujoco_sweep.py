"""The numbers of docs/mujoco.md: the paper's scenario on the MuJoCo plant per law and landing rule,
sweeps over foot mass and contact time, noise and model error over seeds, pushes (the push sweep's
impulses at its push times, runtime.analysis.sweep) beside the project's own simulator, touchdown
times against the project's own simulator, CoP use, slip and penetration.

    python -m runtime mujoco [--seeds 20] [--push-seeds 5] [--workers 2] [--out out/mujoco]

prints the tables as Markdown and writes them with every run's numbers to OUT/mujoco_sweep.json.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from contract.layouts import GROUND_FORCE, TORQUES

from ..core.feasibility import body_weight

LAWS = ("level1", "tracking", "replan", "level2", "level3")
FOOT_MASSES = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5)
CONTACT_TIMES = (0.005, 0.01, 0.02)
PUSH_NOISE = 0.01       # the pushes over seeds run with this signal noise (nominal: one run, nothing drawn)

_CACHE = {}


def _loaded():
    if not _CACHE:
        import runtime
        m = runtime.load_model()
        _CACHE["m"], _CACHE["g"] = m, runtime.load_graphs(model=m)
    return _CACHE["m"], _CACHE["g"]


def _own_events(law):
    key = ("own", law)
    if key not in _CACHE:
        from ..sim.simulator import simulate
        m, g = _loaded()
        _CACHE[key] = [e[0] for e in simulate(model=m, graphs=g, law=law).events]
    return _CACHE[key]


def _push_kw(kw: dict) -> dict:
    """simulate's arguments of a grid entry: its "push" [t, N s] as runtime's Push."""
    from ..sim.simulator import Push
    kw = dict(kw)
    push = kw.pop("push", None)
    if push is not None and push[1] > 0:
        kw["pushes"] = [Push(float(push[0]), float(push[1]))]
    return kw


def run_one(kw: dict) -> dict:
    """One MuJoCo run of the paper's scenario; its numbers as a dict (JSON-ready). A push run also
    runs the project's own simulator with the same push, law, noise and seed (`own`: completed, on
    command, failure), with the push sweep's friction bound (runtime.analysis.sweep)."""
    from ..sim.mujoco_plant import simulate_mujoco
    from ..sim.worker import threads_off
    m, g = _loaded()
    settings, kw = dict(kw), _push_kw(kw)
    t0 = time.perf_counter()
    r = simulate_mujoco(model=m, graphs=g, **kw)
    wall = time.perf_counter() - t0
    own_push = None
    if "push" in settings:
        from ..sim.simulator import simulate
        from .sweep import FRICTION_LIMIT
        with threads_off():   # the sweep's processes take the cores already
            o = simulate(model=m, graphs=g, friction_limit=FRICTION_LIMIT, **kw)
        own_push = {"success": bool(o.success), "on_command": o.on_command,
                    "failure": None if o.failure is None else [float(o.failure.t), o.failure.detail]}
    # The walking phases' last steps against their gaits' speeds (runtime.core.command); `within_5pct`
    # counts the speeds alone, `on_command` also the gait's waypoints.
    judged = r.command.phases
    speeds = [p.speed for p in judged]
    walking = [p for p in r.phases if p.graph != "stand"]
    within = (r.success and len(judged) == 3
              and all(p.rel_error is not None and p.rel_error <= 0.05 for p in judged))
    own = _own_events(kw.get("law", "level2")) if kw.get("noise", 0) == 0 and kw.get("model_error", 0) == 0 \
        and not kw.get("pushes") else None
    ev = [e[0] for e in r.events]
    dtd = None
    if own is not None and len(ev) == len(own) and ev:
        dtd = float(np.max(np.abs(np.array(ev) - np.array(own))))
    lay = list(g.param_layout)
    pp = dict(zip(lay, r.params_plant))
    lam_y = r.lam[:, GROUND_FORCE.y]
    loaded = lam_y > 0.1 * body_weight(r.params_plant, lay)   # the stance foot carrying a tenth of the weight
    # the ankle torque the controller asked for, as a CoP on the measured load: past 1 the sole cannot
    # carry it (the foot rolls; MuJoCo's measured CoP stays on the sole, its cop_use at most 1)
    cop = r.u[loaded, TORQUES.ankle] / lam_y[loaded]
    demand = np.where(cop >= 0, cop / pp["w_toe"], -cop / pp["w_heel"]) if loaded.any() else np.zeros(1)
    return {
        "settings": settings, "own": own_push,
        "success": bool(r.success), "failure": None if r.failure is None else [float(r.failure.t), r.failure.detail],
        "speeds": [None if s is None else float(s) for s in speeds], "within_5pct": bool(within),
        "on_command": r.on_command,
        "impacts": len(ev), "touchdown_diff_max": dtd,
        "cop_use": max((p.cop_use for p in walking), default=0.0),
        "ankle_demand": float(np.nanmax(demand)),
        "slide_max": r.contact["slide_max"], "slip_max": r.contact["slip_max"],
        "penetration_max": r.contact["penetration_max"], "tilt_max": r.contact["tilt_max"],
        "normal_force_max": r.contact["normal_force_max"], "load_delay_max": r.contact["load_delay_max"],
        "wall_s": wall,
    }


def _fmt_run(o) -> str:
    if not o["success"]:
        return f"falls {o['failure'][0]:.2f} s"
    sp = "/".join("-" if s is None else f"{s:.3f}" for s in o["speeds"])
    return f"completes {sp}" + ("" if o["on_command"] else " (off command)")


def tables(runs: list, seeds: int) -> str:
    out = []
    out.append("### The paper's scenario per law (foot 0.05 kg, contact 10 ms)\n")
    out.append("| law | landing=measured | landing=predict (default) | touchdowns vs own sim | CoP use | "
               "ankle demand | slide | penetration | foot tilt |")
    out.append("|---|---|---|---|---|---|---|---|---|")
    for law in LAWS:
        row = {}
        for landing in ("measured", "predict"):
            sel = [o for o in runs if o["settings"].get("law") == law
                   and o["settings"].get("controller_options", {}).get("landing", "predict") == landing
                   and "foot_mass" not in o["settings"] and "noise" not in o["settings"]
                   and "model_error" not in o["settings"] and "push" not in o["settings"]]
            row[landing] = sel[0] if sel else None
        p = row["predict"]
        if p is None:
            continue
        td = "-" if p["touchdown_diff_max"] is None else f"{p['touchdown_diff_max'] * 1e3:.1f} ms"
        out.append(f"| {law} | {_fmt_run(row['measured']) if row['measured'] else '-'} | {_fmt_run(p)} | {td} | "
                   f"{p['cop_use']:.2f} | {p['ankle_demand']:.2f} | {p['slide_max'] * 1e3:.1f} mm | "
                   f"{p['penetration_max'] * 1e3:.1f} mm | {np.degrees(p['tilt_max']):.1f} deg |")
    out.append("\n### Foot mass and contact time constant (level 2, landing=predict)\n")
    out.append("| foot mass (kg) | " + " | ".join(f"contact {c * 1e3:g} ms" for c in CONTACT_TIMES) + " |")
    out.append("|---|" + "---|" * len(CONTACT_TIMES))
    for fm in FOOT_MASSES:
        cells = []
        for c in CONTACT_TIMES:
            sel = [o for o in runs if o["settings"].get("foot_mass") == fm and o["settings"].get("contact_time") == c]
            if not sel:
                cells.append("-")
                continue
            o = sel[0]
            td = "" if o["touchdown_diff_max"] is None else f", td {o['touchdown_diff_max'] * 1e3:.0f} ms"
            cells.append(_fmt_run(o) + td + f", slide {o['slide_max'] * 1e3:.0f} mm")
        out.append(f"| {fm:g} | " + " | ".join(cells) + " |")
    out.append(f"\n### Noise and model error over {seeds} seeds (foot 0.05 kg, contact 10 ms)\n")
    # on command: completed, every walking phase's last step within 5 % and on its gait's waypoints
    out.append("| law | noise +-1 %: complete | on command | model error +-3 %: complete | on command |")
    out.append("|---|---|---|---|---|")
    for law in ("level1", "level2"):
        cells = []
        for key, lev in (("noise", 0.01), ("model_error", 0.03)):
            sel = [o for o in runs if o["settings"].get(key) == lev and o["settings"].get("law") == law
                   and "push" not in o["settings"]]
            if not sel:
                cells += ["-", "-"]
                continue
            cells += [f"{sum(o['success'] for o in sel)}/{len(sel)}", f"{sum(o['on_command'] for o in sel)}/{len(sel)}"]
        out.append(f"| {law} | " + " | ".join(cells) + " |")
    fails = [o for o in runs if not o["success"] and ("noise" in o["settings"] or "model_error" in o["settings"])
             and "push" not in o["settings"]]
    if fails:
        out.append("\nFailures: " + "; ".join(
            f"{o['settings'].get('law')} seed {o['settings'].get('seed')} "
            f"{'noise' if 'noise' in o['settings'] else 'model error'}: {o['failure'][1]} at {o['failure'][0]:.2f} s"
            for o in fails))
    out += _push_tables(runs)
    return "\n".join(out) + "\n"


def _push_tables(runs: list) -> list:
    """Per law and impulse, MuJoCo beside the project's own simulator: "on" completed on command,
    "off" completed off command, "falls"; over seeds (with noise), the counts completed (on command)."""
    push = [o for o in runs if "push" in o["settings"]]
    if not push:
        return []
    levels = sorted({o["settings"]["push"][1] for o in push})
    word = lambda ok, on: "on" if on else ("off" if ok else "falls")
    out = ["\n### Pushes (MuJoCo / the project's simulator)\n",
           "| push (N s) | " + " | ".join(f"{lv:g}" for lv in levels) + " |", "|---|" + "---|" * len(levels)]
    for law in LAWS:
        cells = []
        for lv in levels:
            sel = [o for o in push if o["settings"]["law"] == law and o["settings"]["push"][1] == lv
                   and "noise" not in o["settings"]]
            cells.append("-" if not sel else
                         f"{word(sel[0]['success'], sel[0]['on_command'])} / "
                         f"{word(sel[0]['own']['success'], sel[0]['own']['on_command'])}")
        if any(c != "-" for c in cells):
            out.append(f"| {law} | " + " | ".join(cells) + " |")
    noisy = [o for o in push if "noise" in o["settings"]]
    for law in LAWS:
        sel_law = [o for o in noisy if o["settings"]["law"] == law]
        if not sel_law:
            continue
        n = len({o["settings"]["seed"] for o in sel_law})
        cells = []
        for lv in levels:
            sel = [o for o in sel_law if o["settings"]["push"][1] == lv]
            cells.append(f"{sum(o['success'] for o in sel)} ({sum(o['on_command'] for o in sel)}) / "
                         f"{sum(o['own']['success'] for o in sel)} ({sum(o['own']['on_command'] for o in sel)})")
        out.append(f"| {law}, noise +-{PUSH_NOISE * 100:g} %, {n} seeds: completed (on command) | "
                   + " | ".join(cells) + " |")
    fails = [o for o in push if not o["success"] and "noise" not in o["settings"]]
    if fails:
        out.append("\nMuJoCo push failures: " + "; ".join(
            f"{o['settings']['law']} {o['settings']['push'][1]:g} N s: {o['failure'][1]} at {o['failure'][0]:.2f} s"
            for o in fails))
    return out


def push_grid(push_seeds: int = 5) -> list:
    """The push sweep's impulses (runtime.analysis.sweep AXES["push"]) at its push times (the middle of
    the second high-speed step of each law's nominal run on the project's simulator): every law
    nominal, and the default law with noise over `push_seeds` seeds."""
    from ..core.controller import DEFAULT_LAW
    from .sweep import AXES, push_time
    runs = []
    for law in LAWS:
        pt = push_time(law)
        for lv in AXES["push"]:
            runs.append({"law": law, "push": [pt, lv]})
            if law == DEFAULT_LAW:
                runs += [{"law": law, "push": [pt, lv], "noise": PUSH_NOISE, "seed": s} for s in range(push_seeds)]
    return runs


def grid(seeds: int = 20) -> list:
    runs = []
    for law in LAWS:
        for landing in ("measured", "predict"):
            runs.append({"law": law, "controller_options": {"landing": landing}})
    for fm in FOOT_MASSES:
        for c in CONTACT_TIMES:
            runs.append({"law": "level2", "foot_mass": fm, "contact_time": c})
    for law in ("level1", "level2"):
        for s in range(seeds):
            runs.append({"law": law, "noise": 0.01, "seed": s})
            runs.append({"law": law, "model_error": 0.03, "seed": s})
    return runs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m runtime.analysis.mujoco_sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--push-seeds", type=int, default=5,
                    help=f"seeds of the default law's pushes with noise +-{PUSH_NOISE * 100:g} %%")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="out/mujoco")
    a = ap.parse_args(argv)
    jobs = grid(a.seeds) + push_grid(a.push_seeds)
    t0 = time.perf_counter()
    from runtime.analysis.threads import one_blas_thread
    with ProcessPoolExecutor(a.workers, initializer=one_blas_thread) as ex:
        runs = list(ex.map(run_one, jobs, chunksize=1))
    text = tables(runs, a.seeds)
    print(text)
    print(f"({len(runs)} runs, {time.perf_counter() - t0:.0f} s wall on {a.workers} workers)", file=sys.stderr)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    from contract.atomic import write_text
    write_text(out / "mujoco_sweep.json", json.dumps({"runs": runs, "tables": text}, indent=1) + "\n")
    write_text(out / "mujoco_sweep.md", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
