"""`python -m runtime` (console script `gbmpc`): the project's command.

    python -m runtime simulate [--demo] ...   run a scenario in closed loop, print and write its
                                              summary, draw its figures (`gbmpc-simulate` too)
    python -m runtime sweep ...               robustness sweeps (runtime.analysis.sweep)
    python -m runtime graphs info|edges|path|switch|plot   inspect the graph file (docs/inspect.md)

`simulate --demo` is the main job behind `make demo`: the paper's scenario nominal, under signal
noise and under model error, their figures, and success counts over seeds.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Optional, TextIO

from ..core.errors import InputError, LibraryMismatch, LibraryMissing
from contract.graphfile import GraphFileError
from ..core.controller import DEFAULT_LAW, LAWS
from ..sim.simulator import LEGS, simulate

DEMO_NOISE = 0.01         # the paper's Fig. 10(a): +-1 % of the signal's norm
DEMO_MODEL_ERROR = 0.03   # the paper's Fig. 10(b): parameters off by up to +-3 %


def _f(x, fmt="{:.3f}"):
    return "-" if x is None else fmt.format(x)


def table(result, label: str = "", output: Optional[TextIO] = None) -> None:
    """The per-phase summary as a printed table."""
    output = output or sys.stdout  # looked up per call: a test or caller may swap it
    head = ("phase", "graph", "start s", "end s", "steps", "steady m/s", "stride m", "period s",
            "mean m/s", "J/m", "CoP use", "friction")
    rows = []
    for i, p in enumerate(result.phases):
        rows.append((str(i + 1), p.graph, _f(p.start, "{:.2f}"), _f(p.end, "{:.2f}"), str(p.strides),
                     _f(p.steady_speed, "{:.4f}"), _f(p.steady_stride, "{:.4f}"), _f(p.steady_period, "{:.4f}"),
                     _f(p.mean_speed), _f(p.energy_per_m, "{:.0f}"), _f(p.cop_use, "{:.2f}"),
                     _f(p.friction, "{:.2f}")))
    widths = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]
    line = lambda r: "  ".join(c.rjust(w) for c, w in zip(r, widths))
    if label:
        print(label, file=output)
    print(line(head), file=output)
    for r in rows:
        print(line(r), file=output)
    s = result.settings
    legs = f" (legs {s['model_error_legs']})" if s.get("model_error") and s.get("model_error_legs") else ""
    state = "completed" if result.success else f"FELL at t = {result.failure.t:.3f} s: {result.failure.detail}"
    if result.success and result.command is not None:
        state += ", on command" if result.on_command else f", NOT on command ({result.command.reason})"
    print(f"{state}; {len(result.events)} impacts in {result.duration:.2f} s (noise {s.get('noise')}, "
          f"model error {s.get('model_error')}{legs}, seed {s.get('seed')}, law {s.get('law')})", file=output)


def figures(result, out: Path, stem: str, gif: bool = True) -> list:
    """Every single-run figure of `result` into out/, names starting with stem."""
    from . import figures as fig
    # The cause is in each figure's own fall note; the title stays one line.
    title = f"{stem}: " + ("completed" if result.success else f"fell at {result.failure.t:.2f} s ({result.failure.kind.value})")
    paths = [fig.stick_diagram(result, out / f"{stem}_stick.png", title=title),
             fig.phase_curve(result, out / f"{stem}_phase.png", title=title),
             fig.joints(result, out / f"{stem}_joints.png", title=title),
             fig.margins(result, out / f"{stem}_margins.png", title=title)]
    if gif:
        paths.append(fig.animation(result, out / f"{stem}_walk.gif", title=title))
    return paths


def success_counts(scenario, seeds: int, model, graphs, law: str, output: TextIO, legs: str = "alike") -> dict:
    """Runs completed and on command (completed at the commanded speeds) over seeds 0..seeds-1 under the
    demo's noise and model error (legs: as in simulate's model_error_legs)."""
    counts = {}
    for name, kw in (("noise", {"noise": DEMO_NOISE}),
                     ("model_error", {"model_error": DEMO_MODEL_ERROR, "model_error_legs": legs})):
        ok, on, falls, off = 0, 0, [], []
        for seed in range(seeds):
            r = simulate(scenario, seed=seed, model=model, graphs=graphs, law=law, **kw)
            ok += r.success
            on += r.on_command
            if not r.success:
                falls.append({"seed": seed, "time": r.failure.t, "cause": r.failure.detail})
            elif not r.on_command:
                off.append({"seed": seed, "reason": r.command.reason})
        counts[name] = {"level": kw[name], "seeds": seeds, "successes": ok, "on_command": on, "falls": falls,
                        "off_command": off}
        print(f"  {name} +-{kw[name] * 100:g} %: {ok}/{seeds} seeds complete the scenario, "
              f"{on}/{seeds} on command", file=output)
    return counts


def demo(out: Path, scenario=None, seeds: int = 20, law: str = DEFAULT_LAW, gif: bool = True,
         output: Optional[TextIO] = None, legs: str = "alike", draw: bool = True, graphs_path=None) -> dict:
    """The main job: nominal, noise and model-error runs, figures (unless draw is False), success counts.
    Returns the summary."""
    output = output or sys.stdout  # looked up per call: a test or caller may swap it
    from . import figures as fig
    from contract.graphfile import load_graphs
    from ..core.model import load_model

    t0 = time.perf_counter()
    model = load_model()
    graphs = load_graphs(graphs_path, model=model)
    runs = {
        "nominal": simulate(scenario, model=model, graphs=graphs, law=law),
        "noise": simulate(scenario, noise=DEMO_NOISE, seed=0, model=model, graphs=graphs, law=law),
        "model_error": simulate(scenario, model_error=DEMO_MODEL_ERROR, seed=0, model=model, graphs=graphs, law=law,
                                model_error_legs=legs),
    }
    for name, r in runs.items():
        table(r, label=f"\n[{name}]", output=output)
    counts = {}
    for lw in dict.fromkeys(("level1", law)):   # the paper's feedback beside the one run here
        print(f"\nsuccess over {seeds} seeds (law {lw}):", file=output)
        counts[lw] = success_counts(scenario, seeds, model, graphs, lw, output, legs)
    t_sim = time.perf_counter() - t0
    paths = []
    if draw:
        for name, r in runs.items():
            paths += figures(r, out, name, gif=gif and name == "nominal")
        paths.append(fig.phase_curve(list(runs.values()), out / "fig10_phase.png",
                                     labels=[f"{k}" for k in runs],
                                     title="Phase curves: nominal, noise +-1 %, model error +-3 % (seed 0)"))
    summary = {name: r.summary() for name, r in runs.items()}
    summary["success_counts"] = counts
    summary["seconds"] = {"simulation": t_sim, "total": time.perf_counter() - t0}
    from contract.atomic import write_text
    from ..sim.result import _clean
    write_text(out / "summary.json", json.dumps(_clean(summary), indent=1) + "\n")
    print(f"\n{'figures and summary' if draw else 'summary'} in {out.resolve()}/:", file=output)
    for p in paths + [out / "summary.json"]:
        print(f"  {Path(p).name}", file=output)
    return summary


def simulate_main(argv: Optional[list] = None, output: Optional[TextIO] = None) -> int:
    """`python -m runtime simulate`: one run, or the demo."""
    output = output or sys.stdout  # looked up per call: a test or caller may swap it
    ap = argparse.ArgumentParser(prog="python -m runtime simulate",
                                 description="Run a scenario in closed loop; print and write its summary, draw its figures.")
    ap.add_argument("--scenario", default=None, help="a scenario TOML file (default: the paper's)")
    ap.add_argument("--noise", type=float, default=0.0, help="torque noise, fraction of its norm (0.01 = +-1 %%)")
    ap.add_argument("--model-error", type=float, default=0.0, help="plant parameter error, fraction (0.03 = +-3 %%)")
    ap.add_argument("--legs", choices=LEGS, default="alike",
                    help="model error: both legs off alike (default, the paper's symmetric robot) or apart")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--law", default=DEFAULT_LAW, choices=LAWS,
                    help=f"controller variant (default {DEFAULT_LAW}; level1 is the paper's)")
    ap.add_argument("--out", type=Path, default=None,
                    help="folder for the summary and figures (default: out/ for --demo, out/<run name>/ for one run)")
    ap.add_argument("--graphs", type=Path, default=None,
                    help="graph file (default $GBMPC_GRAPHS, else build/graphs.h5); the robot's parameters are the file's")
    ap.add_argument("--demo", action="store_true", help="nominal + noise + model error runs, figures, counts")
    ap.add_argument("--seeds", type=int, default=20, help="seeds for the demo's success counts")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--no-gif", action="store_true")
    a = ap.parse_args(argv)
    try:
        if a.demo:
            demo(a.out or Path("out"), scenario=a.scenario, seeds=a.seeds, law=a.law, gif=not a.no_gif,
                 output=output, legs=a.legs, draw=not a.no_figures, graphs_path=a.graphs)
            return 0
        from contract.graphfile import load_graphs
        from ..core.model import load_model
        from ..sim.scenario import resolve
        sc = resolve(a.scenario)
        # Figures are named for the run: "run" for the paper's scenario, else the scenario's name; a
        # single run's default folder is its own, so it never overwrites the demo's out/summary.json.
        stem = "run" if a.scenario is None else sc.name
        out = a.out if a.out is not None else Path("out") / stem
        model = load_model()
        r = simulate(sc, noise=a.noise, model_error=a.model_error, seed=a.seed, law=a.law,
                     model_error_legs=a.legs, model=model, graphs=load_graphs(a.graphs, model=model))
        table(r, output=output)
        r.to_json(out / "summary.json")
        if not a.no_figures:
            paths = figures(r, out, stem, gif=not a.no_gif)
            print(f"figures in {out.resolve()}/: " + ", ".join(Path(p).name for p in paths), file=output)
        print(f"summary: {(out / 'summary.json').resolve()}", file=output)
        return 0 if r.success else 1
    except (InputError, GraphFileError, LibraryMissing, LibraryMismatch) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _sweep_main(argv, output):
    from .sweep import main as sweep_main
    return sweep_main(argv)


def _graphs_main(argv, output):
    from .graphs import main as graphs_main
    return graphs_main(argv, output)


def _mujoco_main(argv, output) -> int:
    from .mujoco_sweep import main as mujoco_main   # needs mujoco (the test extra)
    return mujoco_main(argv)


COMMANDS = {
    "simulate": (simulate_main, "run a scenario in closed loop (--demo: the main job)"),
    "sweep": (_sweep_main, "robustness sweeps over seeds, per controller variant"),
    "graphs": (_graphs_main, "look inside the graph file: info, edges, path, switch, plot"),
    "mujoco": (_mujoco_main, "the paper's scenario and sweeps on the MuJoCo plant (docs/mujoco.md)"),
}


def main(argv: Optional[list] = None, output: Optional[TextIO] = None) -> int:
    """Dispatch `python -m runtime <command> ...`; `--help` lists the commands."""
    output = output or sys.stdout
    argv = list(sys.argv[1:] if argv is None else argv)
    usage = "usage: python -m runtime <command> [options]   (python -m runtime <command> --help)\n\ncommands:\n" + \
        "\n".join(f"  {name:<10} {text}" for name, (_, text) in COMMANDS.items())
    if not argv or argv[0] in ("-h", "--help"):
        print(usage, file=output if argv else sys.stderr)
        return 0 if argv else 2
    cmd = COMMANDS.get(argv[0])
    if cmd is None:
        print(f"error: unknown command {argv[0]!r}\n{usage}", file=sys.stderr)
        return 2
    return cmd[0](argv[1:], output)


def simulate_script() -> int:
    """The `gbmpc-simulate` console script: `python -m runtime simulate`."""
    return simulate_main()
