"""The edge check lives in the runtime (runtime/core/feasibility.py): the offline build and the online
re-planning (level 2 and 3) judge a segment by the same code. Re-exported here for the build."""
from runtime.core.feasibility import (AT_STRIKE, MARGIN_NAMES, MARGIN_UNITS, EdgeMargins, M, Limits, body_weight,
                                      edge_margins,  # noqa: F401
                                      first_failure, grid, impact_conditions, impact_floors, impact_ok, satisfied,
                                      violation)
