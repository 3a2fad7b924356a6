"""Material removal rate (paper eq. 8) and the safety-efficiency reward (eq. 9)."""

from __future__ import annotations

import numpy as np

from schemas.rig import CUTTER_RADIUS_MM, DT_MAX_C, F_MAX_N


def contact_angle(a_p_mm, cutter_radius_mm: float = CUTTER_RADIUS_MM):
    """Contact angle theta = 2 arccos((R - a_p) / R) [rad] of a ball-end cutter of radius R.

    Parameters
    ----------
    a_p_mm : float or ndarray
        Depth of cut [mm], 0 <= a_p <= 2R.
    cutter_radius_mm : float
        R [mm] (the paper's 4 mm cutter: R = 2 mm).
    """
    a = np.asarray(a_p_mm, dtype=np.float64)
    if cutter_radius_mm <= 0:
        raise ValueError(f"cutter_radius_mm must be > 0, got {cutter_radius_mm}")
    if np.any(a < 0) or np.any(a > 2 * cutter_radius_mm):
        raise ValueError(f"a_p_mm must lie in [0, {2 * cutter_radius_mm}] mm")
    return 2.0 * np.arccos((cutter_radius_mm - a) / cutter_radius_mm)


def mrr(v_f_mm_s, a_p_mm, cutter_radius_mm: float = CUTTER_RADIUS_MM):
    """MRR = 0.5 R^2 (theta - sin theta) v_f [mm^3/s] (eq. 8): segment area times feed."""
    theta = contact_angle(a_p_mm, cutter_radius_mm)
    return 0.5 * cutter_radius_mm**2 * (theta - np.sin(theta)) * np.asarray(v_f_mm_s, dtype=np.float64)


def safety_penalty(f_rms_n, dT_hat_c, f_max_n: float = F_MAX_N, dT_max_c: float = DT_MAX_C):
    """(F_rms - F_max)_+^2 + (dT_hat - dT_max)_+^2 [N^2 + C^2], before the weight w_safe.

    The limits default to the paper's (``schemas.rig.F_MAX_N`` [N], ``DT_MAX_C`` [C]).
    """
    f = np.maximum(np.asarray(f_rms_n, dtype=np.float64) - f_max_n, 0.0)
    t = np.maximum(np.asarray(dT_hat_c, dtype=np.float64) - dT_max_c, 0.0)
    return f**2 + t**2


def reward(v_f_mm_s, a_p_mm, f_rms_n, dT_hat_c, w_eff: float = 1.0, w_safe: float = 1.0,
           f_max_n: float = F_MAX_N, dT_max_c: float = DT_MAX_C, cutter_radius_mm: float = CUTTER_RADIUS_MM):
    """r = w_eff MRR - w_safe [(F_rms - F_max)_+^2 + (dT_hat - dT_max)_+^2] (eqs. 8-9), per row."""
    return (w_eff * mrr(v_f_mm_s, a_p_mm, cutter_radius_mm)
            - w_safe * safety_penalty(f_rms_n, dT_hat_c, f_max_n, dT_max_c))
