"""The model package's own errors (subclasses of the builtins, so callers may catch either)."""


class ParamError(ValueError):
    """A physical parameter is unknown, missing or non-physical."""
