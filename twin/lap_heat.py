"""Heat an earlier pass leaves in the bone where the tool comes back: the groove's memory.

``twin.thermal`` models the heating of the surface next to the tool from the recent cutting history
(two lags), with no notion of where that heat was left. On a craniotomy the spiral comes back over the
same contour one pitch deeper about every 20-40 s, into bone that the previous lap warmed. This module
adds that spatial memory as a superposition of instantaneous point sources in a semi-infinite body
(Carslaw & Jaeger's point-source solution, doubled for the adiabatic surface):

    dT_groove(p, t) = sum_i q_i * 2 exp(-|p - p_i|^2 / (4 alpha tau_i)) / (4 pi alpha tau_i)^(3/2)
                      * exp(-tau_i / tau_cool),          tau_i = t - t_i

Each deposit i is the bulk heat the tool left along the groove over one evaluation step: its volume
times temperature q_i = A * sum(dT_slow * ds) [K mm^3], with ``dT_slow`` the slow (bulk) part of
``ThermalLag`` (the heat the bone around the path holds) and ``ds`` the travel in bone [mm], spread over
the heated cross-section A = pi r_c^2 of the cutter's groove. Summed along a straight groove this is
the line-source solution, A dT_slow exp(-r^2 / 4 alpha tau) / (2 pi alpha tau). Heat of the last
``NEAR_TRAVEL_MM`` of travel is left out: the lags already hold it, so nothing is counted twice. Saline
irrigation cools the exposed groove with the time constant ``COOL_TAU_S`` (dry: no cooling term).

Assumptions, not measurements (docs/twin.md, "Groove heat"): alpha = 0.2 mm^2/s is cortical bone's
diffusivity from typical properties (k ~ 0.5 W/(m K), rho ~ 1.9 g/cm^3, c ~ 1.3 J/(g K)); A and
tau_cool set the size, about 1-2 C at the next lap of a 30 s lap. The switch is off in the suite's
default profile (``twin.profile``: ``realistic-lap-heat`` turns it on).

Evaluated on a fixed grid of ``every_ticks`` plant ticks counted from t = 0, held between grid points,
with carried sums, so the result is bit-identical however the ticks are split into calls.
"""

from __future__ import annotations

import math

import numpy as np

#: thermal diffusivity [mm^2/s] of cortical bone
ALPHA_MM2_S = 0.2
#: travel [mm] of the recent groove whose heat the lumped lags (twin.thermal) already hold
NEAR_TRAVEL_MM = 10.0
#: time constant [s] of the irrigated groove's cooling by the saline
COOL_TAU_S = 30.0
#: deposits older than this many cooling (or, dry, diffusion) times are dropped (their share < 1e-4)
FORGET_TAUS = 9.0
#: plant ticks per evaluation of the field
EVERY_TICKS = 5


def point_source_rise(q_k_mm3: np.ndarray, r2_mm2: np.ndarray, tau_s: np.ndarray, alpha_mm2_s: float = ALPHA_MM2_S,
                      cool_tau_s: float | None = COOL_TAU_S) -> float:
    """Temperature rise [K] at one point from instantaneous sources in a semi-infinite body.

    Parameters
    ----------
    q_k_mm3 : (n,) array
        Source strengths [K mm^3] (heat over the volumetric heat capacity).
    r2_mm2 : (n,) array
        Squared distances [mm^2] from each source to the point.
    tau_s : (n,) array
        Ages [s] of the sources, > 0.
    alpha_mm2_s : float
        Thermal diffusivity [mm^2/s], > 0.
    cool_tau_s : float or None
        Surface cooling time constant [s]; None: no cooling.

    >>> round(point_source_rise(np.array([1.0]), np.array([0.0]), np.array([1.0]), 0.25 / math.pi, None), 6)
    2.0
    """
    tau = np.asarray(tau_s, dtype=float)
    if np.any(tau <= 0):
        raise ValueError("source ages must be > 0")
    four_at = 4.0 * alpha_mm2_s * tau
    g = 2.0 * np.exp(-np.asarray(r2_mm2, dtype=float) / four_at) / (math.pi * four_at) ** 1.5
    if cool_tau_s is not None:
        g = g * np.exp(-tau / cool_tau_s)
    return float(np.dot(np.asarray(q_k_mm3, dtype=float), g))


class GrooveHeat:
    """The residual heat field of the groove, stepped with the plant (carried state, chunk-invariant).

    Parameters
    ----------
    dt_s : float
        Plant tick [s].
    cutter_radius_mm : float
        Cutter radius r_c [mm]; the heated cross-section is pi r_c^2.
    irrigated : bool
        Whether saline cools the groove (``COOL_TAU_S``).
    """

    def __init__(self, dt_s: float, cutter_radius_mm: float, irrigated: bool = True,
                 alpha_mm2_s: float = ALPHA_MM2_S, every_ticks: int = EVERY_TICKS) -> None:
        if not dt_s > 0 or not cutter_radius_mm > 0 or not alpha_mm2_s > 0 or every_ticks < 1:
            raise ValueError("dt_s, cutter_radius_mm and alpha_mm2_s must be > 0 and every_ticks >= 1")
        self.dt_s, self.every = float(dt_s), int(every_ticks)
        self.area_mm2 = math.pi * cutter_radius_mm ** 2
        self.alpha = float(alpha_mm2_s)
        self.cool_tau_s = COOL_TAU_S if irrigated else None
        self._forget_s = FORGET_TAUS * (COOL_TAU_S if irrigated else 60.0)
        self._prev_tip: np.ndarray | None = None
        self._travel = 0.0  # cumulative travel in bone [mm]
        self._heat = 0.0  # cumulative sum of dT_slow * ds [K mm]
        self._heat_at_grid = 0.0
        self._held = 0.0  # the field's value since the last grid point [K]
        self._dep = np.zeros((256, 6))  # deposits: x, y, z [mm], t [s], q [K mm^3], travel [mm]
        self._lo = self._n = 0  # live deposits are rows lo .. n - 1

    def step(self, k0: int, tip_mm: np.ndarray, slow_k: np.ndarray, cutting: np.ndarray) -> np.ndarray:
        """The field at the tip [K] for ticks k0 .. k0 + m - 1: tip (m, 3) [mm, bone frame], the lags' slow
        part (m,) [K] and the cutting flags (m,)."""
        tip = np.asarray(tip_mm, dtype=float)
        m = len(tip)
        out = np.empty(m)
        if m == 0:
            return out
        prev = tip[:1] if self._prev_tip is None else self._prev_tip[None, :]
        ds = np.where(np.asarray(cutting, bool), np.linalg.norm(np.diff(np.vstack([prev, tip]), axis=0), axis=1), 0.0)
        travel = np.cumsum(np.r_[self._travel, ds])[1:]
        heat = np.cumsum(np.r_[self._heat, np.asarray(slow_k, dtype=float) * ds])[1:]
        start = 0
        for i in range((-k0) % self.every, m, self.every):  # the grid points in these ticks
            out[start:i] = self._held
            self._grid((k0 + i) * self.dt_s, tip[i], float(heat[i]), float(travel[i]))
            start = i
        out[start:] = self._held
        self._prev_tip, self._travel, self._heat = tip[-1].copy(), float(travel[-1]), float(heat[-1])
        return out

    def _grid(self, t_s: float, p: np.ndarray, heat: float, travel: float) -> None:
        q = self.area_mm2 * (heat - self._heat_at_grid)
        self._heat_at_grid = heat
        if q > 0.0:
            if self._n == len(self._dep):
                live = self._dep[self._lo:self._n]
                self._dep = np.zeros((max(256, 2 * len(live)), 6))
                self._dep[:len(live)] = live
                self._lo, self._n = 0, len(live)
            self._dep[self._n] = (p[0], p[1], p[2], t_s, q, travel)
            self._n += 1
        a = self._dep[self._lo:self._n]
        self._lo += int(np.searchsorted(a[:, 3], t_s - self._forget_s, side="left"))
        a = self._dep[self._lo:self._n]
        a = a[(travel - a[:, 5] > NEAR_TRAVEL_MM) & (a[:, 3] < t_s)]
        if len(a) == 0:
            self._held = 0.0
            return
        r2 = ((a[:, :3] - p[None, :]) ** 2).sum(axis=1)
        self._held = point_source_rise(a[:, 4], r2, t_s - a[:, 3], self.alpha, self.cool_tau_s)


__all__ = ["ALPHA_MM2_S", "COOL_TAU_S", "GrooveHeat", "NEAR_TRAVEL_MM", "point_source_rise"]
