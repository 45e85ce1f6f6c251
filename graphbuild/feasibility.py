"""The edge check lives in the runtime (runtime/feasibility.py): the offline build and the online
re-planning (level 2 and 3) judge a segment by the same code. Re-exported here for the build."""
from runtime.feasibility import (MARGIN_NAMES, MARGIN_UNITS, Limits, edge_margins, grid, impact_ok,  # noqa: F401
                                 satisfied, violation)
