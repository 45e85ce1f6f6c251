"""Robustness sweeps: success rate of a scenario over seeded Monte Carlo runs, per controller variant,
versus signal noise, model error (both legs off alike, the paper's symmetric robot; or
"model_error_apart", each leg on its own) or a push.

    python -m runtime sweep --axis noise --seeds 100 --out out/sweeps
    python -m runtime sweep --all --scheduler tcp://host:8786      # on a Dask cluster

Runs go through a concurrent.futures executor: local processes by default, a Dask distributed
cluster's executor when a scheduler address is given (each worker loads the compiled library and the
graph file once). A run succeeds when the scenario completes with the contact valid throughout
(lambda_y > 0, the CoP on the sole, the friction ratio under `friction_limit`) and every planned
impact landing (runtime.simulate's checks). A push is a horizontal impulse on the body at a set phase
of a set step: `push_phase` of the way through step `push_step` of the nominal run (default: the
middle of the second step at high speed), forward for a positive level.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from contract import layouts

from ..core.errors import InputError, LibraryMismatch, LibraryMissing
from contract.graphfile import GraphFileError

MODEL_ERROR_LEVELS = (0.0, 0.02, 0.03, 0.04, 0.06, 0.08, 0.10)
AXES = {
    "noise": (0.0, 0.01, 0.02, 0.03, 0.04, 0.05),
    "model_error": MODEL_ERROR_LEVELS,
    "model_error_apart": MODEL_ERROR_LEVELS,
    "push": (0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0),
}
UNITS = {"noise": "fraction of |u|", "model_error": "fraction of each parameter",
         "model_error_apart": "fraction of each parameter", "push": "N s"}
# The model-error axes and how each treats the legs (simulate's model_error_legs).
MODEL_ERROR_LEGS = {"model_error": "alike", "model_error_apart": "apart"}
TITLES = {"model_error": "model error, legs alike", "model_error_apart": "model error, legs apart"}
DEFAULT_LAWS = ("level1", "tracking", "replan", "level2", "level3")
FRICTION_LIMIT = layouts.SWEEP_FRICTION_LIMIT


def _title(axis: str) -> str:
    """The axis as tables and plots name it (which legs a model error moves)."""
    return TITLES.get(axis, axis.replace("_", " "))


@dataclass(frozen=True)
class Task:
    axis: str
    level: float
    seed: int
    law: str
    build_dir: Optional[str]
    graphs_path: Optional[str]
    friction_limit: float
    push_time: Optional[float] = None
    push_sign: float = 1.0
    search_delay: int = 0   # the controllers' (runtime.Controller search_delay): work spread over ticks


_CACHE: dict = {}


def _loaded(build_dir, graphs_path):
    """The model and graphs of this process (loaded once per worker)."""
    key = (build_dir, graphs_path)
    if key not in _CACHE:
        from contract.graphfile import load_graphs
        from ..core.model import load_model
        model = load_model(build_dir)
        _CACHE.clear()
        _CACHE[key] = (model, load_graphs(graphs_path, model=model))
    return _CACHE[key]


def run_task(task: Task) -> dict:
    """One run (top level, so process and Dask workers can import it)."""
    from ..sim.simulator import Push, simulate
    from ..sim.worker import threads_off
    model, graphs = _loaded(task.build_dir, task.graphs_path)
    kw = dict(model=model, graphs=graphs, law=task.law, seed=task.seed, friction_limit=task.friction_limit)
    if task.search_delay:
        kw["controller_options"] = {"search_delay": task.search_delay}
    if task.axis == "noise":
        kw["noise"] = task.level
    elif task.axis in MODEL_ERROR_LEGS:
        kw["model_error"] = task.level
        kw["model_error_legs"] = MODEL_ERROR_LEGS[task.axis]
    elif task.axis == "push":
        if task.level > 0:
            kw["pushes"] = [Push(task.push_time, task.push_sign * task.level)]
        # a push sweep varies the push alone; the seed then draws nothing, so one seed suffices
    t0 = time.perf_counter()
    with threads_off():   # the sweep's processes take the cores already
        r = simulate(**kw)
    return {"axis": task.axis, "level": task.level, "seed": task.seed, "law": task.law,
            "success": bool(r.success), "failure": None if r.failure is None else [float(r.failure.t), r.failure.detail],
            "failure_kind": None if r.failure is None else r.failure.kind.value,
            "on_command": r.on_command, "command_reason": None if r.command is None else r.command.reason,
            "impacts": len(r.events), "seconds": time.perf_counter() - t0}


def push_time(law, step: int = 2, phase: float = 0.5, graph: str = "high", build_dir=None, graphs_path=None) -> float:
    """When the push lands: `phase` of the way through step `step` (1-based) of phase `graph`'s
    first walking phase, in the nominal run of `law`."""
    from ..sim.simulator import simulate
    model, graphs = _loaded(build_dir, graphs_path)
    r = simulate(model=model, graphs=graphs, law=law)
    if not r.success:
        raise InputError(f"the nominal run of law {law!r} fails ({r.failure}); no push phase to place")
    ph = next((p for p in r.phases if p.graph == graph and p.strides > 0), None)
    if ph is None:
        raise InputError(f"the nominal run has no walking phase on graph {graph!r}")
    # Step k of a phase runs from its (k-1)-th impact (the phase start for k = 1) to its k-th.
    impacts = [t for t, _ in r.events if ph.start - 1e-9 <= t <= ph.end + 1e-9]
    bounds = [ph.start] + [t for t in impacts if t > ph.start + 1e-9]
    if step < 1 or step >= len(bounds):
        raise InputError(f"phase {graph!r} has {len(bounds) - 1} steps; push_step must be 1..{len(bounds) - 1}")
    return float(bounds[step - 1] + phase * (bounds[step] - bounds[step - 1]))


@dataclass
class SweepResult:
    axis: str
    levels: list
    laws: list
    seeds: int
    successes: dict                   # law -> [completed runs per level]
    runs: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    on_command: dict = field(default_factory=dict)   # law -> [runs on command per level]

    def rate(self, law, on_command: bool = False):
        n = 1 if self.axis == "push" else self.seeds
        return [s / n for s in (self.on_command if on_command else self.successes)[law]]

    def table(self) -> str:
        """Per law and level: runs completed / on command (the user's task: completed at the commanded
        speeds, runtime.core.command) out of the runs."""
        n = 1 if self.axis == "push" else self.seeds
        head = f"{_title(self.axis)} ({UNITS[self.axis]})"
        w = max(28, len(head))
        cell = max(11, 2 * len(str(n)) + 6)
        lines = [f"{head:>{w}} " + " ".join(f"{lv:>{cell}g}" for lv in self.levels),
                 f"{'completed / on command of ' + str(n):>{w}}"]
        for law in self.laws:
            cells = [f"{s}/{c}".rjust(cell) for s, c in zip(self.successes[law], self.on_command[law])]
            lines.append(f"{law:>{w}} " + " ".join(cells))
        return "\n".join(lines)

    def to_dict(self):
        return {"axis": self.axis, "units": UNITS[self.axis], "levels": self.levels, "laws": self.laws,
                "seeds": self.seeds, "successes": self.successes, "on_command": self.on_command,
                "settings": self.settings, "runs": self.runs}


CONNECT_TIMEOUT = 10.0   # s to reach a Dask scheduler before giving up
DASK_FIX = ("start one with `dask scheduler` (it prints its address, tcp://HOST:8786) and, on each machine, "
            "`dask worker tcp://HOST:8786` run in this checkout; or leave out --scheduler to use local processes")


def executor_for(scheduler: Optional[str] = None, workers: Optional[int] = None,
                 connect_timeout: float = CONNECT_TIMEOUT):
    """(executor, closer). scheduler: a Dask scheduler address ("tcp://host:8786"), or a
    distributed.Client; None: local processes. An unreachable scheduler is an InputError naming the
    address and how to start one, after connect_timeout seconds."""
    if scheduler is None:
        from runtime.analysis.threads import one_blas_thread
        ex = ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1, initializer=one_blas_thread)
        return ex, ex.shutdown
    try:
        from distributed import Client
    except ImportError:
        raise InputError("a Dask scheduler was given but dask.distributed is not installed: "
                         "pip install -e '.[dask]'") from None
    if isinstance(scheduler, Client):
        client = scheduler
    else:
        try:
            client = Client(scheduler, timeout=connect_timeout)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            why = "is not a scheduler address" if isinstance(exc, (ValueError, TypeError)) \
                else f"did not answer within {connect_timeout:g} s"
            raise InputError(f"Dask scheduler {scheduler!r} {why}: {DASK_FIX}") from None
    ex = client.get_executor(pure=False)
    close = (lambda: None) if isinstance(scheduler, Client) else client.close
    return ex, close


def sweep(axis: str, levels: Optional[Sequence[float]] = None, seeds: int = 20,
          laws: Sequence[str] = DEFAULT_LAWS, *, executor: Optional[Executor] = None,
          scheduler=None, workers: Optional[int] = None, build_dir=None, graphs_path=None,
          friction_limit: float = FRICTION_LIMIT, push_step: int = 2, push_phase: float = 0.5,
          push_sign: float = 1.0, progress=None, connect_timeout: float = CONNECT_TIMEOUT,
          search_delay: int = 0) -> SweepResult:
    """Success counts of the paper's scenario per law and level (seeds 0..seeds-1; one run per
    level for a push, which draws nothing random).

    Parameters
    ----------
    axis : str
        One of AXES: "noise", "model_error" (legs alike), "model_error_apart", "push".
    levels : sequence of float, optional
        The axis' levels (default AXES[axis]): fractions for noise and model error, N s for a push.
    seeds : int
        Runs per law and level (seeds 0..seeds-1).
    laws : sequence of str
        Controller variants (runtime.Controller's LAWS).
    executor, scheduler, workers
        Where runs go: a concurrent.futures Executor, a Dask scheduler address or Client, or local
        processes (default one per core).
    build_dir, graphs_path : path, optional
        The compiled library and the graph file the workers load (default: build/).
    friction_limit : float
        The friction ratio over which a run counts as slipped.
    push_step, push_phase, push_sign
        Where and which way the push lands: push_phase of the way through step push_step of the
        nominal run's high-speed phase, forward for a positive sign.
    progress : callable, optional
        Called with (done, total) as runs finish.
    search_delay : int
        The controllers' search_delay (runtime.Controller): 0, or a waypoint's work and a search spread over
        the next 1 or 2 ticks.

    Returns
    -------
    SweepResult
        Per-run records (`runs`), per law and level the runs completed (`successes`) and on command
        (`on_command`: completed at the commanded speeds, runtime.core.command), `table()`.

    Raises
    ------
    InputError
        An unknown axis or law, bad levels or seeds.
    """
    if axis not in AXES:
        raise InputError(f"unknown sweep axis {axis!r}; expected one of {', '.join(AXES)}")
    from ..core.controller import LAWS
    bad = [law for law in laws if law not in LAWS]
    if bad:
        raise InputError(f"unknown control law(s) {bad}; expected from {', '.join(LAWS)}")
    levels = [float(v) for v in (AXES[axis] if levels is None else levels)]
    if any(not np.isfinite(v) or v < 0 for v in levels):
        raise InputError(f"sweep levels must be finite and >= 0, got {levels}")
    if not (isinstance(seeds, int) and seeds >= 1):
        raise InputError(f"seeds must be a positive integer, got {seeds!r}")
    from ..core.controller import ControllerConfig
    search_delay = ControllerConfig(search_delay=search_delay).search_delay   # checked as the controller does
    bd = None if build_dir is None else str(build_dir)
    gp = None if graphs_path is None else str(graphs_path)
    own = executor is None
    if own:   # before any run: an unreachable scheduler is reported at once
        executor, close = executor_for(scheduler, workers, connect_timeout)
    try:
        tasks = []
        for law in laws:
            pt = push_time(law, push_step, push_phase, build_dir=bd, graphs_path=gp) if axis == "push" else None
            for lv in levels:
                for seed in (range(1) if axis == "push" else range(seeds)):
                    tasks.append(Task(axis, lv, seed, law, bd, gp, friction_limit, pt, push_sign, search_delay))
        futures = [executor.submit(run_task, t) for t in tasks]
        runs = []
        for f in futures:
            runs.append(f.result())
            if progress:
                progress(1)
    finally:
        if own:
            close()
    count = lambda key: {law: [sum(r[key] for r in runs if r["law"] == law and r["level"] == lv) for lv in levels]
                         for law in laws}
    return SweepResult(axis, levels, list(laws), seeds, count("success"), runs,
                       {"friction_limit": friction_limit, "push_step": push_step, "push_phase": push_phase,
                        "push_sign": push_sign, "model_error_legs": MODEL_ERROR_LEGS.get(axis),
                        "graphs": gp, "build_dir": bd, "search_delay": search_delay}, on_command=count("on_command"))


def plot(result: SweepResult, path):
    """Completed (solid) and on-command (dashed) rates versus level, per law (PNG, written atomically)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from contract.atomic import target
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for law in result.laws:
        line, = ax.plot(result.levels, np.array(result.rate(law)) * 100, marker="o", label=f"{law} completed")
        ax.plot(result.levels, np.array(result.rate(law, on_command=True)) * 100, marker="s", ls="--",
                color=line.get_color(), label=f"{law} on command")
    ax.set_xlabel(f"{_title(result.axis)} ({UNITS[result.axis]})")
    ax.set_ylabel("runs (%)")
    n = "one run per level" if result.axis == "push" else f"{result.seeds} seeds per level"
    ax.set_title(f"success versus {_title(result.axis)} ({n})")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    with target(path, ".png") as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)
    return Path(path)


def _floats(text):
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m runtime sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("--axis", choices=sorted(AXES), help="what to vary")
    ap.add_argument("--all", action="store_true", help="every axis with its default levels")
    ap.add_argument("--levels", type=_floats, help="comma-separated levels (default per axis)")
    ap.add_argument("--seeds", type=int, default=20, help="seeds per level (noise, model error)")
    ap.add_argument("--laws", default=",".join(DEFAULT_LAWS), help="comma-separated controller variants")
    ap.add_argument("--friction-limit", type=float, default=FRICTION_LIMIT)
    ap.add_argument("--search-delay", type=int, default=0, choices=(0, 1, 2),
                    help="a waypoint's work and a level-2/3 search spread over the next ticks (runtime.Controller search_delay; default 0)")
    ap.add_argument("--push-step", type=int, default=2, help="push during this step of the high-speed phase")
    ap.add_argument("--push-phase", type=float, default=0.5, help="fraction of that step")
    ap.add_argument("--scheduler", help="Dask scheduler address, e.g. tcp://HOST:8786 (default: local processes; "
                    "start a cluster with `dask scheduler` and `dask worker tcp://HOST:8786`)")
    ap.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT,
                    help=f"seconds to reach the scheduler (default {CONNECT_TIMEOUT:g})")
    ap.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    ap.add_argument("--out", type=Path, default=Path("out") / "sweeps")
    ap.add_argument("--graphs", type=Path, default=None,
                    help="graph file (default $GBMPC_GRAPHS, else build/graphs.h5); the robot's parameters are the file's")
    a = ap.parse_args(argv)
    if not a.all and a.axis is None:
        ap.error("give --axis or --all")
    axes = sorted(AXES) if a.all else [a.axis]
    try:
        a.out.mkdir(parents=True, exist_ok=True)
        from contract.atomic import write_text
        for axis in axes:
            t0 = time.perf_counter()
            laws = [s.strip() for s in a.laws.split(",") if s.strip()]
            res = sweep(axis, a.levels if not a.all else None, a.seeds, laws, scheduler=a.scheduler,
                        workers=a.workers, friction_limit=a.friction_limit, push_step=a.push_step,
                        push_phase=a.push_phase, connect_timeout=a.connect_timeout, search_delay=a.search_delay,
                        graphs_path=None if a.graphs is None else str(a.graphs.resolve()))
            print(f"\n[{axis}] {len(res.runs)} runs in {time.perf_counter() - t0:.1f} s")
            print(res.table())
            write_text(a.out / f"sweep_{axis}.json", json.dumps(res.to_dict(), indent=1))
            print(f"  -> {plot(res, a.out / f'sweep_{axis}.png')}")
    except (InputError, GraphFileError, LibraryMissing, LibraryMismatch) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
