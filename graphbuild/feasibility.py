"""The edge check lives in the runtime (runtime/feasibility.py): the offline build and the online
re-planning (level 2 and 3) judge a segment by the same code. Re-exported here for the build."""
from runtime.feasibility import (MARGIN_NAMES, MARGIN_UNITS, Limits, body_weight, edge_margins, grid,  # noqa: F401
                                 impact_ok, satisfied, violation)
