"""The graph build's own errors (subclasses of the builtins, so callers may catch either)."""


class GraphBuildError(ValueError):
    """The graph build cannot go on: bad inputs, a waypoint without a path, a file that cannot be written.

    Attributes (filled where they apply, else empty):
    ``no_outgoing``  waypoint indices without an outgoing edge,
    ``unreachable``  waypoint indices from which no path reaches the required cycle,
    ``other``        further problems, as text.
    """

    def __init__(self, message, *, no_outgoing=(), unreachable=(), other=()):
        super().__init__(message)
        self.no_outgoing = tuple(int(i) for i in no_outgoing)
        self.unreachable = tuple(int(i) for i in unreachable)
        self.other = tuple(other)
