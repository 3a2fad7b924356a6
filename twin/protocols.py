"""Open-loop protocols that drive a :class:`twin.TwinPlant` through its ``on_tick`` hook."""

from __future__ import annotations

import math

import numpy as np

from .kinematics import Q_SEED, R_TOOL_DOWN, ik_dls
from .specimen import Specimen

#: rig action limits (contract, docs/interfaces.md)
V_F_LIMITS_MM_S = (0.2, 8.0)
N_LIMITS_RPM = (5_000.0, 40_000.0)
A_P_LIMITS_MM = (0.1, 2.0)
#: IK knot grid spacing [mm] of the joint-space interpolation
KNOT_MM = 1.0
_KNOTS: dict[tuple, np.ndarray] = {}


def _toward_root(ix: int, iz: int) -> tuple[int, int]:
    """The knot one step nearer (0, 0): along x first, then along z."""
    if ix:
        return ix - 1 if ix > 0 else ix + 1, iz
    return 0, iz - 1 if iz > 0 else iz + 1


def _check_action(v_f: float, n: float, a_p: float) -> tuple[float, float, float]:
    for name, val, (lo, hi) in (("v_f", v_f, V_F_LIMITS_MM_S), ("n", n, N_LIMITS_RPM), ("a_p", a_p, A_P_LIMITS_MM)):
        if not (isinstance(val, (int, float, np.floating, np.integer)) and lo <= float(val) <= hi):
            raise ValueError(f"{name}={val!r} is outside the rig limits [{lo}, {hi}]")
    return float(v_f), float(n), float(a_p)


class LineProtocol:
    """Line cut across a rib at constant depth ``a_p`` and feed ``v_f``, tool pointing down.

    Timeline: the spindle is commanded to ``n`` at t = 0; the tip moves from where it is to the start
    point (in air, ``pre_cut_s`` of feed before the cutter reaches the bone edge) at ``approach_mm_s``,
    waits until ``settle_s`` has passed, then feeds along +x at ``v_f`` across cortical / cancellous /
    cortical bone and on into air for ``post_cut_s``, where it stops.

    Parameters
    ----------
    v_f, n, a_p : float
        Feed [mm/s], spindle speed [rpm], depth of cut [mm] (rig limits 0.2..8, 5000..40000, 0.1..2).
    pre_cut_s, post_cut_s : float
        Air time before the bone edge and after the exit [s].
    y_mm : float
        Lateral position of the line in the bone frame [mm].
    """

    def __init__(self, v_f: float = 3.0, n: float = 20_000.0, a_p: float = 1.0, pre_cut_s: float = 1.5,
                 post_cut_s: float = 1.0, y_mm: float = 0.0, approach_mm_s: float = 10.0,
                 settle_s: float = 0.3, radius_mm: float = 2.0) -> None:
        self.v_f, self.n, self.a_p = _check_action(v_f, n, a_p)
        if pre_cut_s < 0 or post_cut_s < 0 or approach_mm_s <= 0:
            raise ValueError("pre_cut_s, post_cut_s must be >= 0 and approach_mm_s > 0")
        self.pre_cut_s, self.post_cut_s, self.y_mm = pre_cut_s, post_cut_s, y_mm
        self.approach_mm_s, self.settle_s, self.radius_mm = approach_mm_s, settle_s, radius_mm
        self.x_start = -radius_mm - pre_cut_s * self.v_f
        self._x: float | None = None
        self._p0: np.ndarray | None = None
        self._t_app = 0.0
        self._x_stop = math.inf
        self._plant = None

    @property
    def action(self) -> tuple[float, float, float]:
        """Current (v_f [mm/s], n [rpm], a_p [mm])."""
        return self.v_f, self.n, self.a_p

    def set_action(self, v_f: float, n: float, a_p: float) -> None:
        """Change feed, speed and depth from the next tick on (for action schedules)."""
        self.v_f, self.n, self.a_p = _check_action(v_f, n, a_p)

    def default_duration_s(self, spec: Specimen | None = None) -> float:
        """Plant time [s] to cross the rib (``spec``; None: the widest hashed rib, 25 mm) and exit."""
        width = spec.rib_width_mm if spec is not None else 25.0
        travel = width + 2 * self.radius_mm + (self.post_cut_s + self.pre_cut_s) * self.v_f
        return self.settle_s + 1.0 + travel / self.v_f

    # ---- joint-space interpolation over a cached IK knot grid ---------------------------------
    def _knot(self, plant, ix: int, iz: int) -> np.ndarray:
        """IK of knot (ix, iz), seeded from its neighbour one step towards knot (0, 0), which is seeded
        from ``Q_SEED``: every knot's solution is a function of its key alone, so a session's motion does
        not depend on what ran before it in the process (the cache only saves time)."""
        base = (tuple(plant.origin_m.tolist()), self.y_mm)
        q = _KNOTS.get((*base, ix, iz))
        if q is None:
            chain = [(ix, iz)]  # walk towards (0, 0) until a cached knot or past the root
            while chain[-1] != (0, 0) and (*base, *_toward_root(*chain[-1])) not in _KNOTS:
                chain.append(_toward_root(*chain[-1]))
            seed = Q_SEED if chain[-1] == (0, 0) else _KNOTS[(*base, *_toward_root(*chain[-1]))]
            if len(_KNOTS) > 20_000:
                _KNOTS.clear()
            for jx, jz in reversed(chain):
                p = plant.bone_to_world(np.array([jx * KNOT_MM, self.y_mm, jz * KNOT_MM]))
                seed = q = ik_dls(p, R_TOOL_DOWN, seed)
                _KNOTS[(*base, jx, jz)] = q
        return q

    def joints_for(self, plant, x_mm: float, z_mm: float) -> np.ndarray:
        """Joint angles [rad] for the tip at bone (x, y_mm, z) [mm], bilinear over 1 mm IK knots."""
        gx, gz = x_mm / KNOT_MM, z_mm / KNOT_MM
        ix, iz = math.floor(gx), math.floor(gz)
        fx, fz = gx - ix, gz - iz
        q00, q10 = self._knot(plant, ix, iz), self._knot(plant, ix + 1, iz)
        q01, q11 = self._knot(plant, ix, iz + 1), self._knot(plant, ix + 1, iz + 1)
        return (1 - fz) * ((1 - fx) * q00 + fx * q10) + fz * ((1 - fx) * q01 + fx * q11)

    # ---- controller hook ---------------------------------------------------------------------
    def on_tick(self, state) -> None:
        """Command the spindle and the joints for this tick (called by ``TwinPlant.advance_to``)."""
        plant = state.plant
        if self._p0 is None:
            self._p0 = plant.world_to_bone_mm(state.tcp_pos())
            start = np.array([self.x_start, self.y_mm, -self.a_p])
            self._t_app = float(np.linalg.norm(start - self._p0)) / self.approach_mm_s
            self._x = self.x_start
            self._t0 = state.t_s
            width = plant.geo.width_mm if plant.geo.kind == "rib" else 0.0
            self._x_stop = width + self.radius_mm + self.post_cut_s * self.v_f
        t = state.t_s - self._t0
        if t < self._t_app:
            w = t / self._t_app
            p = (1 - w) * self._p0 + w * np.array([self.x_start, self.y_mm, -self.a_p])
            x, z = float(p[0]), float(p[2])
        else:
            if t >= max(self.settle_s, self._t_app) and self._x < self._x_stop:
                self._x = min(self._x + self.v_f * plant.dt, self._x_stop)
            x, z = self._x, -self.a_p
        plant.command_joints(self.joints_for(plant, x, z))
        plant.command_spindle(self.n)
