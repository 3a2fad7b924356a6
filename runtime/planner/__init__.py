"""Trajectory planners: the rib line cut and the skull spiral (paper eqs. 13-15), as waypoint buffers."""

from .path import APPROACH, CUT, RETRACT, Waypoints, straight
from .rib import LinePlanner
from .spiral import SpiralPlanner, blending_coefficient, depth_function, interpolate_contours

__all__ = ["APPROACH", "CUT", "RETRACT", "LinePlanner", "SpiralPlanner", "Waypoints", "blending_coefficient",
           "depth_function", "interpolate_contours", "straight"]
