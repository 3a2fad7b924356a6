"""The observer's input vector: every feature column, its unit and its definition (the one place).

Each window of ``window_samples`` DAQ samples yields, in this order:

==================  =====  ==========================================================================
column              unit   definition (``force.py`` / ``audio.py`` function giving the reference)
==================  =====  ==========================================================================
``f_rms``           N      RMS of the resultant force magnitude ``|(fx, fy, fz)|`` (``f_rms``)
``s_ent``           1      normalised Shannon entropy of the density periodogram (``spectral_entropy``)
``fx_rms``          N      RMS of ``fx`` (``force_axis_rms``); likewise ``fy_rms``, ``fz_rms``
``fx_mean``         N      mean of ``fx`` (``force_axis_mean``); likewise ``fy_mean``, ``fz_mean``
``f_peak``          N      peak resultant force magnitude (``force_peak``)
``p_rms``           Pa     RMS sound pressure (``sound_rms``)
``e_rot_h1``        Pa^2   periodogram energy within ``band_halfwidth_hz`` of the spindle rotation
                           frequency ``n/60`` (``band_energy``); ``e_rot_h2``, ``e_rot_h3``: at ``2n/60``,
                           ``3n/60``
``e_tooth``         Pa^2   same, at the tooth-pass frequency ``z n / 60``, ``z = spec.flutes``
``spec_centroid``   Hz     spectral centroid of the magnitude spectrum (``spectral_centroid``, librosa)
``spec_flatness``   1      spectral flatness of the power spectrum (``spectral_flatness``, librosa)
==================  =====  ==========================================================================

``f_rms`` and ``s_ent`` (the paper's ``F_rms``, ``S_ent``) are always present; ``FeatureSpec.descriptors``
selects and orders the others (default: all, in the order above) and ``FeatureSpec.descriptor_names``
lists them. The band energies need the spindle speed ``n`` in rpm of each window. All spectral columns
come from one rfft per window with ``FeatureSpec.entropy_window`` (boxcar by default).

:class:`WindowKernel` computes all columns for a stack of windows; the batch and the streaming extractor
both call it, so they share one code path. Tests check it against the reference functions.
"""

from __future__ import annotations

import numpy as np

from .audio import band_bins, density_scale, window_function

#: name -> (unit, short description) for every optional descriptor, in default order.
DESCRIPTORS: dict[str, tuple[str, str]] = {
    "fx_rms": ("N", "RMS of fx"),
    "fy_rms": ("N", "RMS of fy"),
    "fz_rms": ("N", "RMS of fz"),
    "fx_mean": ("N", "mean of fx"),
    "fy_mean": ("N", "mean of fy"),
    "fz_mean": ("N", "mean of fz"),
    "f_peak": ("N", "peak resultant force magnitude"),
    "p_rms": ("Pa", "RMS sound pressure"),
    "e_rot_h1": ("Pa^2", "band energy at n/60"),
    "e_rot_h2": ("Pa^2", "band energy at 2 n/60"),
    "e_rot_h3": ("Pa^2", "band energy at 3 n/60"),
    "e_tooth": ("Pa^2", "band energy at z n/60"),
    "spec_centroid": ("Hz", "spectral centroid"),
    "spec_flatness": ("1", "spectral flatness"),
}
DEFAULT_DESCRIPTORS: tuple[str, ...] = tuple(DESCRIPTORS)
#: Columns always present, before the descriptors.
CORE_FEATURES: tuple[str, ...] = ("f_rms", "s_ent")
#: Band descriptors: name -> multiple of the rotation frequency (None: the tooth-pass frequency).
BAND_DESCRIPTORS: dict[str, int | None] = {"e_rot_h1": 1, "e_rot_h2": 2, "e_rot_h3": 3, "e_tooth": None}

_AXES = {"fx": 0, "fy": 1, "fz": 2}


def needs_speed(descriptors) -> bool:
    """Whether any of ``descriptors`` needs the spindle speed ``n_rpm``.

    Examples
    --------
    >>> needs_speed(("fx_rms", "e_tooth")), needs_speed(("p_rms",))
    (True, False)
    """
    return any(name in BAND_DESCRIPTORS for name in descriptors)


class WindowKernel:
    """All feature columns of a stack of equally long windows (vectorised, float64).

    Parameters
    ----------
    spec : FeatureSpec
        Supplies ``window_samples``, ``fs_daq``, ``entropy_window``, ``band_halfwidth_hz``, ``flutes``
        and ``descriptor_names``.
    """

    def __init__(self, spec) -> None:
        n = spec.window_samples
        self.n = n
        self.fs = float(spec.fs_daq)
        self.df = self.fs / n
        self.names = tuple(spec.descriptor_names)
        self.flutes = int(spec.flutes)
        self.half_width = float(spec.band_halfwidth_hz)
        self.w = window_function(spec.entropy_window, n)
        self.boxcar = spec.entropy_window == "boxcar"
        self.n_bins = n // 2 + 1
        self.scale = density_scale(n, self.fs, self.w)
        self.freqs = np.fft.rfftfreq(n, 1.0 / self.fs)
        w_spec = np.fft.rfft(self.w)
        # rfft(w * (p - mean)) = rfft(w * p) - mean * rfft(w); rfft(w) of the boxcar and the periodic Hann
        # window is exactly zero except at a few low bins, so only those bins are corrected.
        mag = np.abs(w_spec)
        self.corr_bins = np.flatnonzero(mag > 1e-9 * mag.max())
        self.corr_w = w_spec[self.corr_bins]
        self.log2_bins = np.log2(self.n_bins)
        self.needs_speed = needs_speed(self.names)
        self.band_width_bins = int(np.floor(2.0 * self.half_width / self.df)) + 2

    def __call__(self, fx, fy, fz, p, n_rpm=None) -> dict[str, np.ndarray]:
        """Features of ``m`` windows.

        Parameters
        ----------
        fx, fy, fz : np.ndarray, shape (m, window_samples)
            Force components in N.
        p : np.ndarray, shape (m, window_samples)
            Sound pressure in Pa.
        n_rpm : np.ndarray, shape (m,), optional
            Spindle speed per window in rpm (required when a band descriptor is selected).

        Returns
        -------
        columns : dict of str to np.ndarray, shape (m,)
            ``f_rms``, ``s_ent`` and the selected descriptors.
        """
        out: dict[str, np.ndarray] = {}
        sq = [fx * fx, fy * fy, fz * fz]
        mag2 = sq[0] + sq[1] + sq[2]
        out["f_rms"] = np.sqrt(mag2.mean(axis=-1))
        spectrum = np.fft.rfft(p if self.boxcar else p * self.w, axis=-1)
        s_mag = np.abs(spectrum)
        power = s_mag * s_mag
        psd = power.copy()
        p_mean = p.mean(axis=-1)
        for k, wk in zip(self.corr_bins, self.corr_w):
            xk = spectrum[:, k] - p_mean * wk
            psd[:, k] = xk.real**2 + xk.imag**2
        psd *= self.scale
        total = psd.sum(axis=-1)
        # -sum(q log2 q) with q = psd / total equals log2(total) - sum(psd log2 psd) / total (0 log 0 = 0).
        log_psd = np.log2(psd, out=np.zeros_like(psd), where=psd > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            h = (np.log2(total) - np.einsum("ij,ij->i", psd, log_psd) / total) / self.log2_bins
        out["s_ent"] = np.where(total > 0, h, np.nan)
        chans = {"fx": fx, "fy": fy, "fz": fz}
        for name in self.names:
            if name.endswith("_rms") and name[:2] in _AXES:
                out[name] = np.sqrt(sq[_AXES[name[:2]]].mean(axis=-1))
            elif name.endswith("_mean"):
                out[name] = chans[name[:2]].mean(axis=-1)
            elif name == "f_peak":
                out[name] = np.sqrt(mag2.max(axis=-1))
            elif name == "p_rms":
                out[name] = np.sqrt((p * p).mean(axis=-1))
            elif name in BAND_DESCRIPTORS:
                out[name] = self._band(psd, name, n_rpm)
            elif name == "spec_centroid":
                s_sum = s_mag.sum(axis=-1)
                num = s_mag @ self.freqs
                out[name] = np.where(s_sum > np.finfo(float).tiny, num / np.where(s_sum > 0, s_sum, 1.0), 0.0)
            elif name == "spec_flatness":
                thresh = np.maximum(1e-10, power)
                out[name] = np.exp(np.log(thresh).mean(axis=-1)) / thresh.mean(axis=-1)
            else:  # pragma: no cover - FeatureSpec validates names
                raise ValueError(f"unknown descriptor {name!r}")
        return out

    def _band(self, psd: np.ndarray, name: str, n_rpm) -> np.ndarray:
        harmonic = BAND_DESCRIPTORS[name]
        multiple = self.flutes if harmonic is None else harmonic
        fc = multiple * np.asarray(n_rpm, dtype=np.float64) / 60.0
        lo, hi = band_bins(fc, self.half_width, self.df, self.n_bins)
        idx = lo[:, None] + np.arange(self.band_width_bins)
        inside = idx <= hi[:, None]
        vals = np.take_along_axis(psd, np.minimum(idx, self.n_bins - 1), axis=-1)
        return np.where(inside, vals, 0.0).sum(axis=-1) * self.df
