"""Aligning session streams in time: the value in force at a time, never a later one."""

from __future__ import annotations

import numpy as np


def asof(t_src: np.ndarray, v_src: np.ndarray, t: np.ndarray, default: float) -> np.ndarray:
    """Value in force at each ``t``: the last source sample at or before it, else ``default``.

    Parameters
    ----------
    t_src : (n,) int64 or float, sorted ascending (e.g. session-clock ns)
    v_src : (n,) values at ``t_src``
    t : (m,) query times on the same clock
    default : value where no source sample is at or before ``t`` (also for an empty source)

    Returns
    -------
    (m,) float64

    >>> asof(np.array([10, 20]), np.array([1.0, 2.0]), np.array([5, 10, 15, 25]), default=-1.0)
    array([-1.,  1.,  1.,  2.])
    >>> asof(np.array([]), np.array([]), np.array([5]), default=0.5)
    array([0.5])
    """
    t_src, v_src, t = np.asarray(t_src), np.asarray(v_src, dtype=np.float64), np.asarray(t)
    if len(t_src) != len(v_src):
        raise ValueError(f"t_src has {len(t_src)} samples, v_src {len(v_src)}")
    if len(v_src) == 0:
        return np.full(t.shape, default, dtype=np.float64)
    i = np.searchsorted(t_src, t, side="right") - 1
    return np.where(i >= 0, v_src[np.clip(i, 0, None)], default).astype(np.float64)


def quantise(volts: np.ndarray, lsb_v: float, bits: int = 16) -> np.ndarray:
    """Signed ADC codes of ``volts`` on a converter with step ``lsb_v`` [V], clipped to the end codes.

    >>> quantise(np.array([0.0, 1e-3, 20.0, -20.0]), lsb_v=20 / 2**16)
    array([     0,      3,  32767, -32768], dtype=int16)
    """
    lo, hi = -(2 ** (bits - 1)), 2 ** (bits - 1) - 1
    dtype = np.int16 if bits <= 16 else np.int32
    return np.clip(np.rint(np.asarray(volts) / lsb_v), lo, hi).astype(dtype)
