"""Symbolic model of the planar biped (CasADi): dynamics, impacts, regions, inter-waypoint control."""
from .errors import ParamError
from .params import LAYOUT, Params

__all__ = ["LAYOUT", "Params", "ParamError"]
