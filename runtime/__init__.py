"""Stage 4: the compiled model and the graph files without casadi (numpy, h5py, ctypes), the
graph-following controller, the hybrid simulator, and the analysis on top of them.

    m = runtime.load_model()      # build/libgbmpc.so from `make codegen`
    gs = runtime.load_graphs()    # build/graphs.h5 from `make graphs`
    c = runtime.Controller(m, gs) # the control core a robot's process needs (runtime.core)
    r = runtime.simulate()        # the paper's scenario in closed loop (runtime.sim)
    runtime.sweep(...)            # robustness sweeps, local processes or Dask (runtime.analysis)

Layers, each importing only those above it: `runtime.core` (compiled model, graph file, feasibility,
controller), `runtime.sim` (simulator, tick loop, scenarios, results), `runtime.analysis` (the command
`python -m runtime`, sweeps, figures). Names load on first use, so `import runtime` costs neither the
simulator nor matplotlib.
"""
from __future__ import annotations

import importlib

# name -> module that defines it
_EXPORTS = {
    "load_model": "runtime.core.model", "Model": "runtime.core.model",
    "load_graphs": "contract.graphfile", "GraphSet": "contract.graphfile",
    "GraphFileError": "contract.graphfile",
    "InputError": "runtime.core.errors", "LibraryMissing": "runtime.core.errors",
    "LibraryMismatch": "runtime.core.errors", "EvaluationError": "runtime.core.errors",
    "Controller": "runtime.core.controller", "ControllerError": "runtime.core.controller",
    "ControllerConfig": "runtime.core.controller", "Segment": "runtime.core.controller",
    "Mode": "runtime.core.modes",
    "SimResult": "runtime.sim.result", "PhaseResult": "runtime.sim.result", "Failure": "runtime.sim.result",
    "FailureKind": "runtime.sim.result",
    "Scenario": "runtime.sim.scenario", "Phase": "runtime.sim.scenario", "PAPER": "runtime.sim.scenario",
    "ScenarioError": "runtime.sim.scenario",
    "simulate": "runtime.sim.simulator", "Push": "runtime.sim.simulator", "SimConfig": "runtime.sim.simulator",
    "sweep": "runtime.analysis.sweep",
    "simulate_mujoco": "runtime.sim.mujoco_plant",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'runtime' has no attribute {name!r}")
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
