"""The thermal bound's spatial memory: heat an earlier lap left where the tool cuts now.

The grey-box bound (:mod:`training.observer.thermal_bound`) knows the cutting history in time only. On a
craniotomy the spiral comes back over the same contour one pitch deeper, into bone the previous lap
warmed, and a time-only model cannot tell a new contour from a revisited one. This term adds what the
runtime knows and the bound lacks: where the tool is. It needs no training data of its own.

Every feature window the tool moved ``ds`` [mm] through bone (from the robot's measured pose in the
registered bone frame), the bound's slow lag (``c_2 lag(u, tau_2)`` [C], the heat it holds for the bone
around the recent path) is left behind as a point source of strength ``A * slow * ds`` [C mm^3], with A
the groove's cross-section pi r_c^2. The term at the tool is the superposition of those sources in a
semi-infinite body (Carslaw & Jaeger's instantaneous point source, doubled at the adiabatic surface):

    dT_groove(p) = sum_i q_i 2 exp(-|p - p_i|^2 / (4 alpha tau_i)) / (4 pi alpha tau_i)^(3/2) exp(-tau_i / tau_cool)

Sources from the last ``near_travel_mm`` of travel are the lags' own and are left out. The constants are
physical, not fitted: alpha = 0.2 mm^2/s is cortical bone's diffusivity from typical properties
(k ~ 0.5 W/(m K), rho ~ 1.9 g/cm^3, c ~ 1.3 J/(g K)); tau_cool is the irrigated groove's cooling time.
Along a straight line no source is ever near the tool again, so on a rib the term stays at zero.

>>> g = GrooveHeatConfig(cutter_radius_mm=2.0).state()
>>> r = 14.0  # two laps round a 14 mm circle at 3 mm/s, one window every 0.05 s, 15 C in the slow lag
>>> vals = [g.update(np.array([r * np.cos(a), r * np.sin(a), -1.2 * a / (2 * np.pi)]), 15.0, True, 0.05 * k)
...         for k, a in enumerate(np.arange(0, 4 * np.pi, 0.05 * 3.0 / r))]
>>> round(max(vals[:400]), 6), round(vals[-1], 1)  # nothing over most of lap 1; about 2 C at the end of lap 2
(0.0, 2.0)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from schemas.rig import CUTTER_RADIUS_MM

#: the irrigated groove's cooling time [s] (an assumption; a lab sets its own: ``--groove-cool-tau``)
COOL_TAU_S = 30.0


@dataclass(frozen=True)
class GrooveHeatConfig:
    """Constants of the groove-heat term (units in the names); ``enabled`` False: the term is zero."""

    enabled: bool = True
    alpha_mm2_s: float = 0.2
    cool_tau_s: float = COOL_TAU_S
    cutter_radius_mm: float = CUTTER_RADIUS_MM
    near_travel_mm: float = 10.0

    def __post_init__(self) -> None:
        for name in ("alpha_mm2_s", "cool_tau_s", "cutter_radius_mm", "near_travel_mm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"groove heat: {name} must be a finite number > 0, got {v!r}")

    def state(self) -> "GrooveHeatState":
        """A fresh streaming state (one per trial)."""
        return GrooveHeatState(self)

    def to_dict(self) -> dict:
        return asdict(self)


class GrooveHeatState:
    """``update(p_bone_mm, slow_c, cutting, t_s)`` once per feature window -> the term [C] at ``p``.

    Sources are kept in time order, and their travel only grows, so the ones that count (younger than the
    forget time, farther back than the near travel) are one contiguous slice of preallocated columns."""

    def __init__(self, cfg: GrooveHeatConfig) -> None:
        self.cfg = cfg
        self._area = math.pi * cfg.cutter_radius_mm ** 2
        self._forget_s = 9.0 * cfg.cool_tau_s  # older sources hold less than 1e-4 of what they had
        self._src = np.zeros((6, 1024))  # rows x, y, z [mm], t [s], q [C mm^3], travel at deposit [mm]
        self._lo = self._n = 0  # live sources: columns lo .. n - 1
        self._prev: np.ndarray | None = None
        self._travel = 0.0
        self.value_c = 0.0

    def update(self, p_bone_mm: np.ndarray, slow_c: float, cutting: bool, t_s: float) -> float:
        p = np.asarray(p_bone_mm, dtype=float)
        ds = float(np.linalg.norm(p - self._prev)) if (cutting and self._prev is not None) else 0.0
        self._prev = p
        if not self.cfg.enabled:
            return 0.0
        self._travel += ds
        q = self._area * max(slow_c, 0.0) * ds
        if q > 0.0:
            self._append(p, t_s, q)
        src = self._src
        self._lo += int(np.searchsorted(src[3, self._lo:self._n], t_s - self._forget_s, side="right"))
        lo = self._lo
        hi = lo + int(np.searchsorted(src[5, lo:self._n], self._travel - self.cfg.near_travel_mm, side="left"))
        if hi == lo:
            self.value_c = 0.0
            return 0.0
        tau = t_s - src[3, lo:hi]
        four_at = 4.0 * self.cfg.alpha_mm2_s * tau
        dx, dy, dz = src[0, lo:hi] - p[0], src[1, lo:hi] - p[1], src[2, lo:hi] - p[2]
        r2 = dx * dx + dy * dy + dz * dz
        g = 2.0 * np.exp(-r2 / four_at - tau / self.cfg.cool_tau_s) / (math.pi * four_at) ** 1.5
        self.value_c = float(src[4, lo:hi] @ g)
        return self.value_c

    def _append(self, p: np.ndarray, t_s: float, q: float) -> None:
        if self._n == self._src.shape[1]:
            live = self._src[:, self._lo:self._n].copy()
            self._src = np.zeros((6, max(1024, 2 * live.shape[1])))
            self._src[:, :live.shape[1]] = live
            self._lo, self._n = 0, live.shape[1]
        self._src[:, self._n] = (p[0], p[1], p[2], t_s, q, self._travel)
        self._n += 1


__all__ = ["COOL_TAU_S", "GrooveHeatConfig", "GrooveHeatState"]
