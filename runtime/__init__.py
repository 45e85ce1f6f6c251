"""Stage 4: the compiled model and the graph files, without casadi (numpy, h5py, ctypes), the
graph-following controller and the hybrid simulator.

    m = runtime.load_model()      # build/libgbmpc.so from `make codegen`
    gs = runtime.load_graphs()    # build/graphs.h5 from `make graphs`
    r = runtime.simulate()        # the paper's scenario in closed loop (runtime.simulator)
    from runtime.sweep import sweep   # robustness sweeps (local processes or Dask)
"""
from .errors import EvaluationError, InputError, LibraryMismatch, LibraryMissing
from .graphs import GraphFileError, GraphSet, load_graphs
from .model import Model, load_model
from .controller import Controller, ControllerError, Segment
from .result import PhaseResult, SimResult
from .scenario import PAPER, Phase, Scenario, ScenarioError
from .simulator import Push
from . import simulate  # a callable module: runtime.simulate(...) runs runtime.simulator.simulate

__all__ = ["load_model", "Model", "load_graphs", "GraphSet", "GraphFileError", "InputError",
           "LibraryMissing", "LibraryMismatch", "EvaluationError", "Controller", "ControllerError",
           "Segment", "SimResult", "PhaseResult", "Scenario", "Phase", "PAPER", "ScenarioError", "Push",
           "simulate"]
