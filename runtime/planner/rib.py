"""Rib protocol: a straight line cut at depth a_p across the specimen, tool pointing down.

Bone frame [mm]: the rib top is z = 0 over 0 <= x < width; the line runs along +x at y = ``y_mm`` from
``x_start`` (in air, ``pre_cut_mm`` before the cutter reaches the bone edge, as ``twin.protocols``
does) to ``x_stop`` (``post_cut_mm`` past the far edge). A depth command re-plans the rest of the line at
the new depth from the current reference pose: a straight ramp of slope ``ramp_slope`` (dz/dx) from the
current point, then the line. The first waypoint of a re-plan is the current pose (C0).
"""

from __future__ import annotations

import numpy as np

from schemas.rig import CUTTER_RADIUS_MM, RIG_LIMITS

from .path import APPROACH, CUT, Waypoints, straight


class LinePlanner:
    """Plans and re-plans the rib line cut.

    Parameters
    ----------
    width_mm : float
        Rib width along the cut [mm].
    origin_mm : (3,) array
        Bone-frame origin in the robot base frame [mm].
    cutter_radius_mm, pre_cut_mm, post_cut_mm, y_mm, spacing_mm, ramp_slope, a_p_limits_mm
        Geometry of the line [mm], waypoint spacing [mm], depth ramp slope (dz/dx), allowed depths [mm].
    """

    kind = "line"

    def __init__(self, width_mm: float, origin_mm: np.ndarray, cutter_radius_mm: float = CUTTER_RADIUS_MM,
                 pre_cut_mm: float = 4.0, post_cut_mm: float = 3.0, y_mm: float = 0.0, spacing_mm: float = 0.1,
                 ramp_slope: float = 0.5, a_p_limits_mm: tuple[float, float] = RIG_LIMITS["a_p"]) -> None:
        if not width_mm > 0:
            raise ValueError(f"width_mm must be > 0, got {width_mm}")
        if not 0 < ramp_slope <= 1:
            raise ValueError(f"ramp_slope must be in (0, 1], got {ramp_slope}")
        self.width_mm, self.origin_mm = float(width_mm), np.asarray(origin_mm, dtype=float)
        self.x_start = -cutter_radius_mm - pre_cut_mm
        self.x_stop = width_mm + cutter_radius_mm + post_cut_mm
        self.y_mm, self.spacing, self.slope, self.a_p_limits = y_mm, spacing_mm, ramp_slope, a_p_limits_mm
        self.a_p: float | None = None

    def _check(self, a_p: float) -> None:
        lo, hi = self.a_p_limits
        if not lo <= a_p <= hi:
            raise ValueError(f"a_p={a_p} mm is outside [{lo}, {hi}] mm")

    def initial(self, p_now_bone_mm: np.ndarray, a_p: float) -> Waypoints:
        """Approach from the current tip position to the start point (in air), then the line at ``a_p``."""
        self._check(a_p)
        self.a_p = float(a_p)
        start = np.array([self.x_start, self.y_mm, -a_p])
        app = straight(p_now_bone_mm, start, self.spacing)
        cut = straight(start, [self.x_stop, self.y_mm, -a_p], self.spacing)[1:]
        return Waypoints.from_bone(app, self.origin_mm, kind=APPROACH).concat(
            Waypoints.from_bone(cut, self.origin_mm, kind=CUT))

    def accumulated_depth(self, p_bone_mm: np.ndarray) -> float:
        """D_j [mm]: depth of the tip below the rib top (z = 0) at the current pose."""
        return float(-p_bone_mm[2])

    def replan(self, p_ref_bone_mm: np.ndarray, a_p: float, cutting: bool) -> Waypoints | str:
        """New buffer for depth ``a_p`` from the current reference pose, or the reason it is rejected."""
        try:
            self._check(a_p)
        except ValueError as exc:
            return str(exc)
        p = np.asarray(p_ref_bone_mm, dtype=float)
        if not cutting:
            return self.initial(p, a_p)
        if p[0] >= self.x_stop:
            return "the line is finished"
        self.a_p = float(a_p)
        dz = -a_p - p[2]
        x_ramp = min(p[0] + abs(dz) / self.slope, self.x_stop)
        ramp = straight(p, [x_ramp, self.y_mm, -a_p], self.spacing)
        rest = straight([x_ramp, self.y_mm, -a_p], [self.x_stop, self.y_mm, -a_p], self.spacing)[1:]
        pts = np.vstack([ramp, rest]) if len(rest) else ramp
        return Waypoints.from_bone(pts, self.origin_mm, kind=CUT)

    def dura_limit_z_mm(self, p_bone_mm: np.ndarray, margin_mm: float = 0.0) -> float:
        """Lowest allowed tip height [mm] at this point: the deepest allowed cut. There is no dura under a
        rib, so the dura margin does not apply."""
        return -self.a_p_limits[1]

    def follow(self, waypoints: Waypoints, i_next: int) -> None:
        """A line needs no tracking of its progress."""
