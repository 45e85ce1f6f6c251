"""Stage 4: the compiled model (and later the graphs) without casadi. See runtime/model.py."""
from .errors import EvaluationError, InputError, LibraryMismatch, LibraryMissing
from .model import Model, load_model

__all__ = ["load_model", "Model", "InputError", "LibraryMissing", "LibraryMismatch", "EvaluationError"]
