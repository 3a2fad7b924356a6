"""Batch extractor: every window of a recorded session at once (datasets, offline analysis).

Windows end at DAQ sample ``window_samples + k * hop_samples`` (exclusive), ``k = 0, 1, ...``; window
``k`` covers samples ``[k * hop, k * hop + window)``. The windows are strided views of the signals
(``sliding_window_view``, no copies) processed in chunks of :data:`CHUNK_WINDOWS` windows so that every
temporary stays in cache; each chunk is one :class:`~features.descriptors.WindowKernel` call (one rfft
over all its windows). There is no Python loop per window.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .descriptors import WindowKernel
from .spec import FeatureSpec

#: Windows per kernel call; 64 windows of 5120 samples keep the temporaries near 3 MB each.
CHUNK_WINDOWS = 64


def check_force_audio(force, audio, name_force: str = "force", name_audio: str = "audio"):
    """Validate shapes of a force/audio pair on one clock; return float64 ``(n, 3|6)`` and ``(n,)`` arrays.

    Finiteness is checked by the callers on the samples they use (in cache, chunk by chunk).
    """
    f = np.asarray(force, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] not in (3, 6):
        raise ValueError(f"{name_force} must be shaped (n_samples, 3) or (n_samples, 6), got {f.shape}")
    a = np.asarray(audio, dtype=np.float64)
    if a.ndim == 2 and a.shape[1] == 1:
        a = a[:, 0]
    if a.ndim != 1:
        raise ValueError(f"{name_audio} must be shaped (n_samples,) or (n_samples, 1), got {a.shape}")
    if a.shape[0] != f.shape[0]:
        raise ValueError(
            f"{name_force} has {f.shape[0]} samples but {name_audio} has {a.shape[0]}; "
            "they must share the DAQ clock"
        )
    return f, a


def _finite(chans, name: str = "force or audio") -> None:
    if not all(np.isfinite(c).all() for c in chans):
        raise ValueError(f"{name} contains NaN or infinite values")


def check_speed(n_rpm, n_windows: int, required: bool, name: str = "n_rpm"):
    """Validate the spindle speed per window; return a float64 ``(n_windows,)`` array or ``None``."""
    if n_rpm is None:
        if required and n_windows > 0:
            raise ValueError(f"{name} (spindle speed in rpm per window) is required by the band descriptors")
        return None
    n = np.asarray(n_rpm, dtype=np.float64)
    if n.ndim == 0:
        n = np.full(n_windows, float(n))
    if n.shape != (n_windows,):
        raise ValueError(f"{name} must be a scalar or have one value per window ({n_windows}), got shape {n.shape}")
    if not np.all(np.isfinite(n)) or np.any(n <= 0):
        raise ValueError(f"{name} must be finite and > 0 rpm")
    return n


def extract_batch(force, audio, spec: FeatureSpec, n_rpm=None) -> dict[str, np.ndarray]:
    """Features of every complete window of a session.

    Parameters
    ----------
    force : array_like, shape (n_samples, 6) or (n_samples, 3)
        ``fx fy fz [mx my mz]`` in N (N m), on the DAQ clock; moments are ignored. Column-major
        (Fortran-ordered, as ``polars.DataFrame.to_numpy`` returns) avoids a strided gather.
    audio : array_like, shape (n_samples,) or (n_samples, 1)
        Sound pressure in Pa on the same clock.
    spec : FeatureSpec
        Window, hop and feature options.
    n_rpm : float or array_like, shape (n_windows,), optional
        Spindle speed per window in rpm; required when ``spec`` selects a band descriptor.

    Returns
    -------
    columns : dict of str to np.ndarray, shape (n_windows,)
        ``window_end_index`` (int64, exclusive end DAQ index), then ``spec.feature_names`` (float64),
        in ``spec.columns`` order. Fewer samples than one window give empty arrays.

    Examples
    --------
    >>> spec = FeatureSpec(descriptors=("p_rms",))
    >>> t = np.arange(51_200) / 51_200
    >>> force = np.column_stack([np.full_like(t, 3.0), np.full_like(t, 4.0), np.zeros((t.size, 4))])
    >>> out = extract_batch(force, np.sin(2 * np.pi * 1000 * t), spec)
    >>> list(out), len(out["f_rms"]), int(out["window_end_index"][0]), float(out["f_rms"][0])
    (['window_end_index', 'f_rms', 's_ent', 'p_rms'], 19, 5120, 5.0)
    """
    if not isinstance(spec, FeatureSpec):
        raise ValueError(f"spec must be a FeatureSpec, got {type(spec).__name__}")
    f, a = check_force_audio(force, audio)  # NaN/inf are checked chunk by chunk below
    n_win = spec.n_windows(a.shape[0])
    kernel = WindowKernel(spec)
    speed = check_speed(n_rpm, n_win, kernel.needs_speed)
    win, hop = spec.window_samples, spec.hop_samples
    out = {name: np.empty(n_win) for name in spec.feature_names}
    for k0 in range(0, n_win, CHUNK_WINDOWS):
        k1 = min(k0 + CHUNK_WINDOWS, n_win)
        s0, s1 = k0 * hop, (k1 - 1) * hop + win
        chans = [np.ascontiguousarray(f[s0:s1, i]) for i in range(3)] + [a[s0:s1]]
        _finite(chans)
        views = [sliding_window_view(c, win)[::hop] for c in chans]
        cols = kernel(*views, None if speed is None else speed[k0:k1])
        for name in out:
            out[name][k0:k1] = cols[name]
    ends = spec.window_end_index(np.arange(n_win, dtype=np.int64))
    return {"window_end_index": ends, **out}
