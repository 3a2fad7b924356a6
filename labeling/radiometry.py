"""Radiometry: raw InfiRay pixels (Kelvin x 64) to object temperature [deg C].

The camera reports the apparent (black-body equivalent) temperature ``T_app = raw / 64`` [K]. For a
grey surface of emissivity ``e`` facing surroundings at ``T_refl``, with the broadband Stefan-Boltzmann
approximation (no atmosphere at a 0.15 m working distance):

    T_app^4 = e * T_obj^4 + (1 - e) * T_refl^4   =>   T_obj = ((T_app^4 - (1 - e) T_refl^4) / e)^(1/4)

Bone emissivity 0.95 (wet cortical bone, IR thermography of bone drilling literature); the reflected
temperature is the room's.
"""

from __future__ import annotations

import numpy as np

KELVIN_0C = 273.15


def raw_to_celsius(raw, *, emissivity: float = 0.95, reflected_temp_k: float = 295.15,
                   raw_per_kelvin: float = 64.0) -> np.ndarray:
    """Object temperature [deg C] of raw radiometric pixels.

    Parameters
    ----------
    raw : array_like of uint16, any shape
        Raw pixels, Kelvin x ``raw_per_kelvin``.
    emissivity : float
        Surface emissivity in (0, 1].
    reflected_temp_k : float
        Temperature of the surroundings the surface reflects [K].
    raw_per_kelvin : float
        Raw counts per kelvin (64 for InfiRay radiometric streams).

    Returns
    -------
    ndarray of float64, same shape as ``raw``

    Examples
    --------
    >>> float(raw_to_celsius(np.array([19850]), emissivity=1.0)[0].round(3))  # 19850 / 64 K
    37.006
    """
    if not 0.0 < emissivity <= 1.0:
        raise ValueError(f"emissivity must be in (0, 1], got {emissivity}")
    if reflected_temp_k <= 0:
        raise ValueError(f"reflected_temp_k must be positive [K], got {reflected_temp_k}")
    t_app = np.asarray(raw, dtype=np.float64) / raw_per_kelvin
    t4 = (t_app**4 - (1.0 - emissivity) * reflected_temp_k**4) / emissivity
    return np.sqrt(np.sqrt(np.maximum(t4, 0.0))) - KELVIN_0C


def celsius_to_raw(t_c, *, emissivity: float = 0.95, reflected_temp_k: float = 295.15,
                   raw_per_kelvin: float = 64.0) -> np.ndarray:
    """Inverse of :func:`raw_to_celsius` (rounded to uint16).

    Examples
    --------
    >>> int(celsius_to_raw(37.0, emissivity=1.0))
    19850
    """
    t_obj = np.asarray(t_c, dtype=np.float64) + KELVIN_0C
    t_app = (emissivity * t_obj**4 + (1.0 - emissivity) * reflected_temp_k**4) ** 0.25
    return np.clip(np.rint(t_app * raw_per_kelvin), 0, 65535).astype(np.uint16)
