"""Stage 4: the compiled model and the graph files, without casadi (numpy, h5py, ctypes).

    m = runtime.load_model()      # build/libgbmpc.so from `make codegen`
    gs = runtime.load_graphs()    # build/graphs.h5 from `make graphs`
"""
from .errors import EvaluationError, InputError, LibraryMismatch, LibraryMissing
from .graphs import GraphFileError, GraphSet, load_graphs
from .model import Model, load_model

__all__ = ["load_model", "Model", "load_graphs", "GraphSet", "GraphFileError", "InputError",
           "LibraryMissing", "LibraryMismatch", "EvaluationError"]
