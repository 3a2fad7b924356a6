"""Heat: temperature rise of the freshly cut surface next to the tool, with thermal inertia.

Steady rise for cutting power P [W] at feed v_f (moving heat source, Jaeger):

    dT_ss = G_TH * kappa_layer * P * (V_REF / max(v_f, V_MIN))^PSI * c_irr

with c_irr = irrigation attenuation (0.35, paper ref. [29]) when irrigation is on, else 1. The dynamic
rise is dT_ss through two parallel first-order lags (fast local heating tau_1, slow bulk heating
tau_2), so dT depends on the cutting history over seconds:

    dT = W_FAST * lag(dT_ss, TAU_FAST_S) + (1 - W_FAST) * lag(dT_ss, TAU_SLOW_S)

Each lag is y_k = a y_{k-1} + (1 - a) u_k, a = exp(-dt / tau), run with scipy.signal.lfilter and a
carried state, so the result is bit-identical however the ticks are split.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

#: lumped thermal gain [K/W] of the uncooled freshly cut surface (calibrated, docs/twin.md)
G_TH_K_PER_W = 2.3
#: feed exponent of the moving-heat-source correction and its reference / floor feed [mm/s]
PSI = 0.3
V_REF_MM_S = 3.0
V_MIN_MM_S = 0.3
#: relative thermal response per layer code (air, cortical, cancellous, diploe)
KAPPA_LAYER = np.array([0.0, 1.0, 0.8, 0.85])
#: time constants [s] and fast weight of the two-lag response
TAU_FAST_S = 0.6
TAU_SLOW_S = 4.0
W_FAST = 0.4


def steady_rise_k(
    power_w: np.ndarray, v_f_mm_s: np.ndarray, layer: np.ndarray, irrigation_scale: float = 0.35
) -> np.ndarray:
    """Steady surface temperature rise dT_ss [K] for cutting power [W], feed [mm/s] and layer code."""
    if irrigation_scale <= 0:
        raise ValueError(f"irrigation_scale must be > 0, got {irrigation_scale}")
    v = np.maximum(np.asarray(v_f_mm_s, dtype=float), V_MIN_MM_S)
    kappa = KAPPA_LAYER[np.asarray(layer, dtype=np.int64)]
    return G_TH_K_PER_W * kappa * np.asarray(power_w, dtype=float) * (V_REF_MM_S / v) ** PSI * irrigation_scale


class ThermalLag:
    """Two-time-constant lag with carried state (chunk-invariant)."""

    def __init__(self, dt_s: float) -> None:
        if dt_s <= 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        self.dt_s = dt_s
        self._a = (np.exp(-dt_s / TAU_FAST_S), np.exp(-dt_s / TAU_SLOW_S))
        self._zi = [np.zeros(1), np.zeros(1)]

    def step(self, dt_ss_k: np.ndarray) -> np.ndarray:
        """Advance over the per-tick steady rises ``dt_ss_k`` (m,) [K]; returns dT (m,) [K]."""
        u = np.asarray(dt_ss_k, dtype=float)
        out = np.zeros_like(u)
        if u.size == 0:  # lfilter returns a wrong final state for an empty input
            return out
        for i, (a, w) in enumerate(zip(self._a, (W_FAST, 1.0 - W_FAST))):
            y, self._zi[i] = lfilter([1.0 - a], [1.0, -a], u, zi=self._zi[i])
            out += w * y
        return out
