"""Heat: temperature rise of the freshly cut surface next to the tool, with thermal inertia.

Steady rise for cutting power P [W] at feed v_f (moving heat source, Jaeger):

    dT_ss = G_TH * kappa_layer * P * (V_REF / max(v_f, V_MIN))^PSI * c_irr

with c_irr = irrigation attenuation when irrigation is on, else 1: a saturating function of the saline
flow (:func:`irrigation_attenuation`) that equals the rig's ``irrigation_attenuation`` (0.35, paper ref.
[29]) at the reference flow of 20 ml/min, the rig's default flow. The dynamic
rise is dT_ss through two parallel first-order lags (fast local heating tau_1, slow bulk heating
tau_2), so dT depends on the cutting history over seconds:

    dT = W_FAST * lag(dT_ss, TAU_FAST_S) + (1 - W_FAST) * lag(dT_ss, TAU_SLOW_S)

Each lag is y_k = a y_{k-1} + (1 - a) u_k, a = exp(-dt / tau), run with a carried state
(``twin.recursion.lag1``, bit for bit ``scipy.signal.lfilter``), so the result is bit-identical however
the ticks are split.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .recursion import lag1

#: lumped thermal gain [K/W] of the uncooled freshly cut surface (calibrated, docs/twin.md)
G_TH_K_PER_W = 2.3
#: feed exponent of the moving-heat-source correction and its reference / floor feed [mm/s]
PSI = 0.3
V_REF_MM_S = 3.0
V_MIN_MM_S = 0.3
#: relative thermal response per layer code (air, cortical, cancellous, diploe)
KAPPA_LAYER = np.array([0.0, 1.0, 0.8, 0.85])
#: flow scale Q_s [ml/min] of the saturating irrigation effect g(Q) = 1 - exp(-Q / Q_s), and the reference
#: flow Q_ref [ml/min] at which the attenuation is the rig's ``irrigation_attenuation`` (docs/twin.md)
IRR_FLOW_SCALE_ML_MIN = 8.5
IRR_REF_FLOW_ML_MIN = 20.0
#: time constants [s] and fast weight of the two-lag response
TAU_FAST_S = 0.6
#: travel [mm] over which the cutting zone's heating settles (TAU_FAST_S at V_REF_MM_S) and the fast lag's clip [s]
L_FAST_MM = TAU_FAST_S * V_REF_MM_S
TAU_FAST_RANGE_S = (0.15, 3.0)
TAU_SLOW_S = 4.0
W_FAST = 0.4


@dataclass(frozen=True)
class ThermalParams:
    """The calibrated thermal constants of one plant (defaults: the module constants above).

    Parameters
    ----------
    gain_k_per_w : float
        Thermal gain G_TH [K/W] of the uncooled freshly cut surface, > 0.
    fast_travel_mm : float
        Travel L_FAST [mm] over which the cutting zone's heating settles (fast lag tau = L / v_f), > 0.
    tau_slow_s : float
        Time constant [s] of the slow (bulk) lag, > 0.
    w_fast : float
        Weight of the fast lag, in [0, 1].
    """

    gain_k_per_w: float = G_TH_K_PER_W
    fast_travel_mm: float = L_FAST_MM
    tau_slow_s: float = TAU_SLOW_S
    w_fast: float = W_FAST

    def __post_init__(self) -> None:
        for name in ("gain_k_per_w", "fast_travel_mm", "tau_slow_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.w_fast, (int, float)) and 0.0 <= self.w_fast <= 1.0):
            raise ValueError(f"w_fast must be in [0, 1], got {self.w_fast!r}")


def steady_rise_k(
    power_w: np.ndarray, v_f_mm_s: np.ndarray, layer: np.ndarray, irrigation_scale: float = 0.35,
    gain_k_per_w: float = G_TH_K_PER_W,
) -> np.ndarray:
    """Steady surface temperature rise dT_ss [K] for cutting power [W], feed [mm/s] and layer code.

    ``irrigation_scale`` is c_irr: a scalar or one value per tick (m,), each > 0. ``gain_k_per_w`` is
    G_TH [K/W] (``ThermalParams.gain_k_per_w``).
    """
    if np.any(np.asarray(irrigation_scale) <= 0):
        raise ValueError(f"irrigation_scale must be > 0, got {irrigation_scale}")
    v = np.maximum(np.asarray(v_f_mm_s, dtype=float), V_MIN_MM_S)
    kappa = KAPPA_LAYER[np.asarray(layer, dtype=np.int64)]
    return gain_k_per_w * kappa * np.asarray(power_w, dtype=float) * (V_REF_MM_S / v) ** PSI * irrigation_scale


def irrigation_attenuation(flow_ml_min, ref_attenuation: float, ref_flow_ml_min: float = IRR_REF_FLOW_ML_MIN,
                           flow_scale_ml_min: float = IRR_FLOW_SCALE_ML_MIN):
    """Heat attenuation c_irr of saline irrigation at flow Q, a saturating function of Q.

        c(Q) = c_ref + (1 - c_ref) (1 - g(Q) / g(Q_ref)),   g(Q) = 1 - exp(-Q / Q_s)

    so c(0) = 1 (dry), c(Q_ref) = c_ref exactly, and c falls towards 1 - (1 - c_ref) / g(Q_ref) at high
    flow: with c_ref = 0.35, Q_ref = 20 and Q_s = 8.5 ml/min the reduction of the rise runs from 0 (dry)
    through 12 % at 1.6 ml/min and 50 % at 10 ml/min to at most 72 % (docs/twin.md).

    Parameters
    ----------
    flow_ml_min : float or array
        Saline flow [ml/min], >= 0.
    ref_attenuation : float
        c_ref in (0, 1]: the attenuation at ``ref_flow_ml_min`` (the rig's ``irrigation_attenuation``).
    ref_flow_ml_min : float
        Q_ref [ml/min], > 0.
    flow_scale_ml_min : float
        Q_s [ml/min], > 0.

    Returns
    -------
    float or array
        c_irr in (0, 1], same shape as ``flow_ml_min``.
    """
    if not ref_flow_ml_min > 0 or not flow_scale_ml_min > 0:
        raise ValueError(f"ref_flow_ml_min and flow_scale_ml_min must be > 0, got "
                         f"{ref_flow_ml_min}, {flow_scale_ml_min}")
    if not 0 < ref_attenuation <= 1:
        raise ValueError(f"ref_attenuation must be in (0, 1], got {ref_attenuation}")
    q = np.asarray(flow_ml_min, dtype=float)
    if np.any(q < 0) or not np.all(np.isfinite(q)):
        raise ValueError(f"flow_ml_min must be finite and >= 0, got {flow_ml_min}")
    g = -np.expm1(-q / flow_scale_ml_min)
    g_ref = -np.expm1(-ref_flow_ml_min / flow_scale_ml_min)
    c = ref_attenuation + (1.0 - ref_attenuation) * (1.0 - g / g_ref)
    return float(c) if c.ndim == 0 else c


def rig_attenuation(rig) -> float:
    """c_irr of a rig at its set flow: ``irrigation_attenuation(rig.irrigation_flow_ml_min, ...)``, 1 if dry."""
    if not rig.irrigation:
        return 1.0
    return irrigation_attenuation(rig.irrigation_flow_ml_min, rig.irrigation_attenuation)


class ThermalLag:
    """Two-time-constant lag with carried state (chunk-invariant).

    The fast lag is the cutting zone's own heating: it settles once the tool has travelled about
    ``L_FAST_MM`` through the bone, so its time constant is ``L_FAST_MM / v_f`` (``TAU_FAST_S`` at
    ``V_REF_MM_S``), clipped to ``TAU_FAST_RANGE_S``. The slow lag is heat diffusing into the bulk around
    the path, a fixed ``TAU_SLOW_S``. ``params`` (:class:`ThermalParams`) overrides the travel, the slow
    time constant and the weight; the defaults are the module constants.
    """

    def __init__(self, dt_s: float, params: ThermalParams | None = None) -> None:
        if dt_s <= 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        self.dt_s = dt_s
        self.params = params = params or ThermalParams()
        self._l_fast, self._w_fast = params.fast_travel_mm, params.w_fast
        self._a_slow = np.exp(-dt_s / params.tau_slow_s)
        self._y_fast = 0.0
        self._zi = np.zeros(1)
        #: the slow (bulk) part of the last ``step``'s output, (1 - w_fast) * lag(dT_ss, tau_slow) (m,) [K]
        self.last_slow = np.zeros(0)

    def step(self, dt_ss_k: np.ndarray, v_f_mm_s: np.ndarray | float = V_REF_MM_S) -> np.ndarray:
        """Advance over the per-tick steady rises ``dt_ss_k`` (m,) [K] at feeds ``v_f_mm_s`` (m,) or scalar
        [mm/s]; returns dT (m,) [K]."""
        u = np.asarray(dt_ss_k, dtype=float)
        out = np.zeros_like(u)
        if u.size == 0:
            self.last_slow = out
            return out
        tau = np.clip(self._l_fast / np.maximum(np.broadcast_to(np.asarray(v_f_mm_s, dtype=float), u.shape),
                                             V_MIN_MM_S), *TAU_FAST_RANGE_S)
        a_fast = np.exp(-self.dt_s / tau).tolist()
        y, fast = self._y_fast, np.empty_like(u)
        for i, (a, x) in enumerate(zip(a_fast, u.tolist())):
            y = a * y + (1.0 - a) * x
            fast[i] = y
        self._y_fast = y
        slow, self._zi = lag1(u, self._a_slow, 1.0 - self._a_slow, self._zi)
        self.last_slow = (1.0 - self._w_fast) * slow
        return self._w_fast * fast + self.last_slow
