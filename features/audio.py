"""Sound features of one microphone window (sound pressure ``p`` in Pa).

Pure functions of arrays in the style of :mod:`librosa.feature`: the time axis is the last axis,
any leading axes are batch axes (for example ``(n_windows, n_samples)``). Nothing here imports the
rest of the project.

Spectra follow two conventions, both computed from the same windowed frame:

* the **density periodogram** (``Pa^2/Hz``), exactly as :func:`scipy.signal.periodogram` computes it
  by default: mean removed (``detrend='constant'``), window applied (boxcar by default), one-sided,
  ``scaling='density'``. Spectral entropy and band energies use it.
* the **magnitude spectrum** ``S = |rfft(w * p)|`` (no mean removal, no scaling), which is the frame
  :func:`librosa.stft` yields with ``center=False``; spectral centroid and flatness use it, computed by
  librosa from ``S=``.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import get_window

#: Window names understood by the spectral functions (scipy's periodic windows).
WINDOWS = ("boxcar", "hann")


def _check_audio(audio, name: str = "audio", min_samples: int = 2) -> np.ndarray:
    x = np.asarray(audio, dtype=np.float64)
    if x.ndim < 1:
        raise ValueError(f"{name} must have at least one axis (..., n_samples), got a scalar")
    if x.shape[-1] < min_samples:
        raise ValueError(f"{name} needs at least {min_samples} samples on its last axis, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return x


def _check_fs(fs) -> float:
    try:
        fs_f = float(fs)
    except (TypeError, ValueError):
        raise ValueError(f"fs must be a positive sampling rate in Hz, got {fs!r}") from None
    if not np.isfinite(fs_f) or fs_f <= 0:
        raise ValueError(f"fs must be a positive sampling rate in Hz, got {fs!r}")
    return fs_f


def window_function(window: str, n_samples: int) -> np.ndarray:
    """Periodic analysis window, as :func:`scipy.signal.get_window` returns it.

    Parameters
    ----------
    window : {"boxcar", "hann"}
        Window name.
    n_samples : int
        Window length in samples, >= 2.

    Returns
    -------
    w : np.ndarray, shape (n_samples,)
        Window weights (dimensionless).

    Examples
    --------
    >>> window_function("hann", 4).round(3).tolist()
    [0.0, 0.5, 1.0, 0.5]
    """
    if window not in WINDOWS:
        raise ValueError(f"window must be one of {WINDOWS}, got {window!r}")
    if int(n_samples) != n_samples or n_samples < 2:
        raise ValueError(f"n_samples must be an integer >= 2, got {n_samples!r}")
    return np.asarray(get_window(window, int(n_samples), fftbins=True), dtype=np.float64)


def density_scale(n_samples: int, fs: float, w: np.ndarray) -> np.ndarray:
    """One-sided density scaling per rfft bin: ``|X_k|^2 * scale_k`` is the PSD in unit^2/Hz.

    Parameters
    ----------
    n_samples : int
        Frame length.
    fs : float
        Sampling rate in Hz.
    w : np.ndarray, shape (n_samples,)
        Analysis window.

    Returns
    -------
    scale : np.ndarray, shape (n_samples // 2 + 1,)
        ``2 / (fs * sum(w^2))``, except DC (and Nyquist for even ``n_samples``), which are not doubled.

    Examples
    --------
    >>> density_scale(4, 2.0, np.ones(4)).tolist()
    [0.125, 0.25, 0.125]
    """
    scale = np.full(n_samples // 2 + 1, 2.0 / (fs * float(np.sum(w * w))))
    scale[0] *= 0.5
    if n_samples % 2 == 0:
        scale[-1] *= 0.5
    return scale


def periodogram(audio, fs, window: str = "boxcar") -> tuple[np.ndarray, np.ndarray]:
    """One-sided density periodogram, equal to ``scipy.signal.periodogram(audio, fs, window)``.

    Parameters
    ----------
    audio : array_like, shape (..., n_samples)
        Sound pressure in Pa (any unit ``u`` works; the PSD is then in ``u^2/Hz``).
    fs : float
        Sampling rate in Hz.
    window : {"boxcar", "hann"}
        Analysis window; the mean of each frame is removed before windowing.

    Returns
    -------
    freqs_hz : np.ndarray, shape (n_samples // 2 + 1,)
        Bin frequencies in Hz.
    psd : np.ndarray, shape (..., n_samples // 2 + 1)
        Power spectral density in Pa^2/Hz.

    Examples
    --------
    >>> t = np.arange(100) / 100.0
    >>> f, pxx = periodogram(np.sin(2 * np.pi * 10 * t), 100.0)
    >>> float(f[pxx.argmax()]), round(float(pxx.sum() * (f[1] - f[0])), 6)
    (10.0, 0.5)
    """
    x = _check_audio(audio)
    fs_f = _check_fs(fs)
    n = x.shape[-1]
    w = window_function(window, n)
    spec = np.fft.rfft((x - x.mean(axis=-1, keepdims=True)) * w, axis=-1)
    psd = (spec.real**2 + spec.imag**2) * density_scale(n, fs_f, w)
    return np.fft.rfftfreq(n, 1.0 / fs_f), psd


def entropy_from_psd(psd: np.ndarray) -> np.ndarray:
    """Normalised Shannon entropy of a power spectrum along its last axis.

    Parameters
    ----------
    psd : np.ndarray, shape (..., n_bins)
        Non-negative power per bin (any scaling).

    Returns
    -------
    h : np.ndarray, shape (...)
        ``-sum(q log2 q) / log2(n_bins)`` with ``q = psd / sum(psd)``, in [0, 1]; NaN where the total
        power is zero (the entropy of an empty spectrum is undefined).

    Examples
    --------
    >>> float(entropy_from_psd(np.ones(8)))
    1.0
    """
    total = psd.sum(axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = psd / total
        qlogq = np.where(q > 0, q * np.log2(q), 0.0)
    h = -qlogq.sum(axis=-1) / np.log2(psd.shape[-1])
    return np.where(total[..., 0] > 0, h, np.nan)


def spectral_entropy(audio, fs, window: str = "boxcar") -> np.ndarray:
    """Normalised Shannon spectral entropy ``S_ent`` of each window.

    The density periodogram (see :func:`periodogram`) is normalised to sum 1 and
    ``-sum(p log2 p) / log2(n_bins)`` is returned. With ``window="boxcar"`` this equals
    ``antropy.spectral_entropy(audio, fs, method="fft", normalize=True)``.

    Parameters
    ----------
    audio : array_like, shape (..., n_samples)
        Sound pressure in Pa.
    fs : float
        Sampling rate in Hz.
    window : {"boxcar", "hann"}
        Periodogram window.

    Returns
    -------
    s_ent : np.ndarray, shape (...)
        Entropy in [0, 1] (dimensionless): near 1 for white noise, near 0 for a pure tone on a bin;
        NaN for a constant window.

    Examples
    --------
    >>> t = np.arange(1000) / 1000.0
    >>> round(float(spectral_entropy(np.sin(2 * np.pi * 50 * t), 1000.0)), 6)
    0.0
    """
    _, psd = periodogram(audio, fs, window)
    return entropy_from_psd(psd)


def sound_rms(audio) -> np.ndarray:
    """RMS sound pressure of each window, ``sqrt(mean(p^2))`` (the mean is not removed).

    Parameters
    ----------
    audio : array_like, shape (..., n_samples)
        Sound pressure in Pa.

    Returns
    -------
    p_rms : np.ndarray, shape (...)
        RMS sound pressure in Pa.

    Examples
    --------
    >>> float(sound_rms([3.0, -3.0, 3.0, -3.0]))
    3.0
    """
    x = _check_audio(audio, min_samples=1)
    return np.sqrt(np.mean(x * x, axis=-1))


def rotation_frequency_hz(n_rpm):
    """Spindle rotation frequency ``n / 60`` in Hz.

    Parameters
    ----------
    n_rpm : float or array_like
        Spindle speed in rpm, > 0.

    Returns
    -------
    f_rot_hz : np.ndarray
        Rotation frequency in Hz, same shape as ``n_rpm``.

    Examples
    --------
    >>> float(rotation_frequency_hz(24000))
    400.0
    """
    n = np.asarray(n_rpm, dtype=np.float64)
    if not np.all(np.isfinite(n)) or np.any(n <= 0):
        raise ValueError(f"n_rpm must be finite and > 0 rpm, got {n_rpm!r}")
    return n / 60.0


def tooth_pass_frequency_hz(n_rpm, flutes: int = 2):
    """Tooth-pass frequency ``z * n / 60`` in Hz for a cutter with ``z = flutes``.

    Parameters
    ----------
    n_rpm : float or array_like
        Spindle speed in rpm, > 0.
    flutes : int
        Number of cutting edges ``z`` (>= 1).

    Returns
    -------
    f_tooth_hz : np.ndarray
        Tooth-pass frequency in Hz, same shape as ``n_rpm``.

    Examples
    --------
    >>> float(tooth_pass_frequency_hz(24000, flutes=2))
    800.0
    """
    if isinstance(flutes, bool) or int(flutes) != flutes or flutes < 1:
        raise ValueError(f"flutes must be an integer >= 1, got {flutes!r}")
    return int(flutes) * rotation_frequency_hz(n_rpm)


def band_bins(f_center_hz, half_width_hz: float, df_hz: float, n_bins: int):
    """First and last rfft bin (inclusive) with ``|f_k - f_center| <= half_width`` (1e-9 bin tolerance).

    Parameters
    ----------
    f_center_hz : array_like
        Band centres in Hz.
    half_width_hz : float
        Band half width in Hz.
    df_hz : float
        Bin spacing ``fs / n_samples`` in Hz.
    n_bins : int
        Number of one-sided bins.

    Returns
    -------
    lo, hi : np.ndarray of int
        Bin range, clipped to ``[0, n_bins - 1]``; empty (``hi < lo``) above Nyquist.

    Examples
    --------
    >>> [int(v) for v in band_bins(100.0, 25.0, 10.0, 51)]
    [8, 12]
    """
    fc = np.asarray(f_center_hz, dtype=np.float64)
    lo = np.ceil((fc - half_width_hz) / df_hz - 1e-9).astype(np.int64)
    hi = np.floor((fc + half_width_hz) / df_hz + 1e-9).astype(np.int64)
    return np.clip(lo, 0, n_bins), np.clip(hi, -1, n_bins - 1)


def band_energy(audio, fs, f_center_hz, half_width_hz: float = 25.0, window: str = "boxcar") -> np.ndarray:
    """Energy of the density periodogram in the band ``f_center +- half_width``.

    Parameters
    ----------
    audio : array_like, shape (..., n_samples)
        Sound pressure in Pa.
    fs : float
        Sampling rate in Hz.
    f_center_hz : float or array_like, broadcastable to shape (...)
        Band centre in Hz, for example :func:`rotation_frequency_hz` or :func:`tooth_pass_frequency_hz`.
    half_width_hz : float
        Band half width in Hz; must be at least half the bin spacing ``fs / n_samples``.
    window : {"boxcar", "hann"}
        Periodogram window.

    Returns
    -------
    e_band : np.ndarray, shape (...)
        ``sum(psd_k) * df`` over the band's bins, in Pa^2 (mean-square pressure in the band): ``A^2/2``
        for a tone of amplitude ``A`` Pa on a bin inside the band.

    Examples
    --------
    >>> t = np.arange(5120) / 51200.0
    >>> round(float(band_energy(2.0 * np.sin(2 * np.pi * 400.0 * t), 51200.0, 400.0)), 9)
    2.0
    """
    x = _check_audio(audio)
    fs_f = _check_fs(fs)
    df = fs_f / x.shape[-1]
    if not np.isfinite(half_width_hz) or half_width_hz < 0.5 * df:
        raise ValueError(f"half_width_hz must be >= half the bin spacing ({0.5 * df} Hz), got {half_width_hz!r}")
    fc = np.asarray(f_center_hz, dtype=np.float64)
    if not np.all(np.isfinite(fc)) or np.any(fc < 0):
        raise ValueError(f"f_center_hz must be finite and >= 0 Hz, got {f_center_hz!r}")
    _, psd = periodogram(x, fs_f, window)
    lo, hi = band_bins(fc, half_width_hz, df, psd.shape[-1])
    k = np.arange(psd.shape[-1])
    mask = (k >= lo[..., None]) & (k <= hi[..., None])
    return np.sum(np.where(mask, psd, 0.0), axis=-1) * df


def magnitude_spectrum(audio, window: str = "boxcar") -> np.ndarray:
    """Magnitude spectrum ``|rfft(w * p)|`` of each window (librosa's stft frame with ``center=False``).

    Parameters
    ----------
    audio : array_like, shape (..., n_samples)
        Sound pressure in Pa.
    window : {"boxcar", "hann"}
        Analysis window.

    Returns
    -------
    S : np.ndarray, shape (..., n_samples // 2 + 1)
        Magnitude in Pa (unnormalised DFT).

    Examples
    --------
    >>> magnitude_spectrum([1.0, 1.0, 1.0, 1.0]).tolist()
    [4.0, 0.0, 0.0]
    """
    x = _check_audio(audio)
    return np.abs(np.fft.rfft(x * window_function(window, x.shape[-1]), axis=-1))


def spectral_centroid(audio, fs, window: str = "boxcar") -> np.ndarray:
    """Spectral centroid of each window, computed by ``librosa.feature.spectral_centroid(S=...)``.

    Parameters
    ----------
    audio : array_like, shape (..., n_samples)
        Sound pressure in Pa.
    fs : float
        Sampling rate in Hz.
    window : {"boxcar", "hann"}
        Analysis window of the magnitude spectrum (:func:`magnitude_spectrum`).

    Returns
    -------
    centroid_hz : np.ndarray, shape (...)
        Magnitude-weighted mean frequency in Hz.

    Examples
    --------
    >>> t = np.arange(1000) / 1000.0
    >>> round(float(spectral_centroid(np.sin(2 * np.pi * 125 * t), 1000.0)), 6)
    125.0
    """
    import librosa

    fs_f = _check_fs(fs)
    s_mag = magnitude_spectrum(audio, window)
    n = 2 * (s_mag.shape[-1] - 1) + (np.shape(audio)[-1] % 2)
    freqs = np.fft.rfftfreq(n, 1.0 / fs_f)
    return librosa.feature.spectral_centroid(S=s_mag[..., None], freq=freqs)[..., 0, 0]


def spectral_flatness(audio, window: str = "boxcar", amin: float = 1e-10) -> np.ndarray:
    """Spectral flatness of each window, computed by ``librosa.feature.spectral_flatness(S=...)``.

    Geometric over arithmetic mean of the power spectrum ``max(amin, S^2)``.

    Parameters
    ----------
    audio : array_like, shape (..., n_samples)
        Sound pressure in Pa.
    window : {"boxcar", "hann"}
        Analysis window of the magnitude spectrum (:func:`magnitude_spectrum`).
    amin : float
        Floor on the power ``S^2`` in Pa^2 (librosa's default), > 0.

    Returns
    -------
    flatness : np.ndarray, shape (...)
        Dimensionless, in (0, 1]: near 0 for a tone, larger for noise.

    Examples
    --------
    >>> round(float(spectral_flatness(np.eye(8)[0])), 6)
    1.0
    """
    import librosa

    if not np.isfinite(amin) or amin <= 0:
        raise ValueError(f"amin must be > 0, got {amin!r}")
    s_mag = magnitude_spectrum(audio, window)
    return librosa.feature.spectral_flatness(S=s_mag[..., None], amin=amin, power=2.0)[..., 0, 0]
