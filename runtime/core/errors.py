"""The runtime's exception types. Each subclasses the builtin a caller would naturally catch."""
from __future__ import annotations

FIX = "run `make codegen` to rebuild it"


class LibraryMissing(FileNotFoundError):
    """The compiled library or its manifest is not there."""


class LibraryMismatch(RuntimeError):
    """The compiled library is there but does not fit: stale, tampered with, or of another layout."""


class InputError(ValueError):
    """An argument has the wrong shape, a non-finite value, or an unknown mode, event or name."""


class EvaluationError(RuntimeError):
    """A compiled function returned a failure code."""
