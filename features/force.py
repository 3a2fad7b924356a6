"""Force features of one dynamometer window (forces ``fx, fy, fz`` in N).

Pure functions of arrays: ``force`` is shaped ``(..., n_samples, 3)`` (forces) or
``(..., n_samples, 6)`` (forces then moments ``mx, my, mz`` in N m, which are ignored); leading axes
are batch axes. Nothing here imports the rest of the project.
"""

from __future__ import annotations

import numpy as np


def _check_force(force, name: str = "force") -> np.ndarray:
    f = np.asarray(force, dtype=np.float64)
    if f.ndim < 2 or f.shape[-1] not in (3, 6):
        raise ValueError(f"{name} must be shaped (..., n_samples, 3) or (..., n_samples, 6), got {f.shape}")
    if f.shape[-2] < 1:
        raise ValueError(f"{name} needs at least one sample, got shape {f.shape}")
    f = f[..., :3]
    if not np.all(np.isfinite(f)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return f


def force_magnitude(force) -> np.ndarray:
    """Resultant force magnitude ``|F| = sqrt(fx^2 + fy^2 + fz^2)`` per sample.

    Parameters
    ----------
    force : array_like, shape (..., n_samples, 3) or (..., n_samples, 6)
        Forces in N (moments, if present, are ignored).

    Returns
    -------
    f_mag : np.ndarray, shape (..., n_samples)
        Magnitude in N.

    Examples
    --------
    >>> force_magnitude([[3.0, 4.0, 0.0]]).tolist()
    [5.0]
    """
    f = _check_force(force)
    return np.sqrt(np.sum(f * f, axis=-1))


def f_rms(force) -> np.ndarray:
    """``F_rms``: RMS over the window of the resultant force magnitude.

    ``sqrt(mean_t(fx^2 + fy^2 + fz^2))``.

    Parameters
    ----------
    force : array_like, shape (..., n_samples, 3) or (..., n_samples, 6)
        Forces in N (moments, if present, are ignored).

    Returns
    -------
    f_rms : np.ndarray, shape (...)
        RMS resultant force in N.

    Examples
    --------
    >>> float(f_rms([[3.0, 4.0, 0.0, 9.0, 9.0, 9.0], [0.0, 0.0, 5.0, 9.0, 9.0, 9.0]]))
    5.0
    """
    f = _check_force(force)
    return np.sqrt(np.mean(np.sum(f * f, axis=-1), axis=-1))


def force_axis_rms(force) -> np.ndarray:
    """RMS of each force component over the window.

    Parameters
    ----------
    force : array_like, shape (..., n_samples, 3) or (..., n_samples, 6)
        Forces in N.

    Returns
    -------
    rms : np.ndarray, shape (..., 3)
        ``(fx_rms, fy_rms, fz_rms)`` in N.

    Examples
    --------
    >>> force_axis_rms([[1.0, 2.0, 0.0], [-1.0, 2.0, 0.0]]).tolist()
    [1.0, 2.0, 0.0]
    """
    f = _check_force(force)
    return np.sqrt(np.mean(f * f, axis=-2))


def force_axis_mean(force) -> np.ndarray:
    """Mean of each force component over the window.

    Parameters
    ----------
    force : array_like, shape (..., n_samples, 3) or (..., n_samples, 6)
        Forces in N.

    Returns
    -------
    mean : np.ndarray, shape (..., 3)
        ``(fx_mean, fy_mean, fz_mean)`` in N.

    Examples
    --------
    >>> force_axis_mean([[1.0, 2.0, 0.0], [-1.0, 4.0, 0.0]]).tolist()
    [0.0, 3.0, 0.0]
    """
    f = _check_force(force)
    return np.mean(f, axis=-2)


def force_peak(force) -> np.ndarray:
    """Peak resultant force magnitude over the window, ``max_t |F|``.

    Parameters
    ----------
    force : array_like, shape (..., n_samples, 3) or (..., n_samples, 6)
        Forces in N.

    Returns
    -------
    f_peak : np.ndarray, shape (...)
        Peak magnitude in N.

    Examples
    --------
    >>> float(force_peak([[3.0, 4.0, 0.0], [1.0, 0.0, 0.0]]))
    5.0
    """
    f = _check_force(force)
    return np.sqrt(np.max(np.sum(f * f, axis=-1), axis=-1))
