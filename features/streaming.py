"""Streaming extractor: the runtime's features, fed block by block through preallocated ring buffers.

Windows are the batch extractor's (ends at ``window_samples + k * hop_samples``) and every window is
computed by the same :class:`~features.descriptors.WindowKernel`, so :func:`features.extract_batch` and
:class:`StreamingExtractor` agree at every window (a property test proves it for random block sizes).

Two ways to use it:

* :meth:`StreamingExtractor.push` computes and returns every window a block completes (recording,
  replay);
* :meth:`StreamingExtractor.feed` only buffers; :meth:`StreamingExtractor.latest` then computes the newest
  completed window once (the decision tick: no FFT for windows nobody reads).
"""

from __future__ import annotations

import numpy as np

from .batch import _finite, check_force_audio, check_speed
from .descriptors import WindowKernel
from .spec import FeatureSpec


class StreamingExtractor:
    """Ring-buffered feature extractor for live force and audio blocks on the DAQ clock.

    Parameters
    ----------
    spec : FeatureSpec
        Window, hop and feature options (the same object the batch extractor uses).

    Examples
    --------
    >>> spec = FeatureSpec(descriptors=("p_rms",))
    >>> ex = StreamingExtractor(spec)
    >>> force, audio = np.zeros((2560, 6)), np.ones(2560)
    >>> len(ex.push(force, audio)["f_rms"]), len(ex.push(force, audio)["f_rms"])
    (0, 1)
    >>> row = ex.latest()
    >>> row["window_end_index"], row["p_rms"]
    (5120, 1.0)
    """

    def __init__(self, spec: FeatureSpec) -> None:
        if not isinstance(spec, FeatureSpec):
            raise ValueError(f"spec must be a FeatureSpec, got {type(spec).__name__}")
        self.spec = spec
        self._kernel = WindowKernel(spec)
        self._win = spec.window_samples
        self._hop = spec.hop_samples
        # The newest completed window starts at most window + hop - 1 samples before the newest sample.
        self._cap = self._win + self._hop
        # Each sample i is stored at i % cap and i % cap + cap, so every window is one contiguous slice.
        self._buf = np.zeros((4, 2 * self._cap))
        self.reset()

    def reset(self) -> None:
        """Forget all samples (the buffers stay allocated)."""
        self._total = 0
        self._latest_n: float | None = None
        self._cached: dict | None = None

    @property
    def n_samples_seen(self) -> int:
        """DAQ samples received since construction or :meth:`reset`."""
        return self._total

    @property
    def n_windows_completed(self) -> int:
        """Windows completed so far (the next window has index ``k = n_windows_completed``)."""
        return self.spec.n_windows(self._total)

    def windows_completed_by(self, n_new_samples: int) -> int:
        """How many windows a block of ``n_new_samples`` samples would complete (the length ``n_rpm``
        must have when given per window)."""
        if int(n_new_samples) != n_new_samples or n_new_samples < 0:
            raise ValueError(f"n_new_samples must be an integer >= 0, got {n_new_samples!r}")
        return self.spec.n_windows(self._total + int(n_new_samples)) - self.n_windows_completed

    def _write(self, f: np.ndarray, a: np.ndarray) -> None:
        """Append samples to the ring buffer (only the last ``cap`` can matter)."""
        n = a.shape[0]
        start = self._total
        if n > self._cap:
            f, a = f[-self._cap :], a[-self._cap :]
            start += n - self._cap
        cap, buf = self._cap, self._buf
        r = start % cap
        first = min(cap - r, a.shape[0])
        for lo, seg in ((r, slice(0, first)), (0, slice(first, a.shape[0]))):
            m = seg.stop - seg.start
            if m <= 0:
                continue
            for base in (lo, lo + cap):
                buf[0:3, base : base + m] = f[seg].T
                buf[3, base : base + m] = a[seg]
        self._total += n

    def _compute(self, end: int, n_rpm) -> dict[str, np.ndarray]:
        r = (end - self._win) % self._cap
        views = [self._buf[c, r : r + self._win][None, :] for c in range(4)]
        speed = None if n_rpm is None else np.array([n_rpm], dtype=np.float64)
        cols = self._kernel(*views, speed)
        return {"window_end_index": np.array([end], dtype=np.int64), **cols}

    def _prepare(self, force_block, audio_block, n_rpm):
        f, a = check_force_audio(force_block, audio_block, "force_block", "audio_block")
        f = f[:, :3]
        _finite((f, a), "force_block or audio_block")
        count = self.windows_completed_by(a.shape[0])
        speed = check_speed(n_rpm, count, self._kernel.needs_speed)
        return f, a, count, speed

    def push(self, force_block, audio_block, n_rpm=None) -> dict[str, np.ndarray]:
        """Append a block and return the features of every window it completes.

        Parameters
        ----------
        force_block : array_like, shape (n, 6) or (n, 3)
            Forces in N (moments ignored), the next ``n`` DAQ samples.
        audio_block : array_like, shape (n,) or (n, 1)
            Sound pressure in Pa, the same samples.
        n_rpm : float or array_like, shape (windows_completed_by(n),), optional
            Spindle speed in rpm of the completed windows; required with band descriptors.

        Returns
        -------
        rows : dict of str to np.ndarray, shape (m,)
            ``spec.columns`` for the ``m >= 0`` completed windows, oldest first.
        """
        f, a, count, speed = self._prepare(force_block, audio_block, n_rpm)
        rows = []
        pos = 0
        first_k = self.n_windows_completed
        for j in range(count):
            end = self.spec.window_end_index(first_k + j)
            upto = end - self._total + pos
            self._write(f[pos:upto], a[pos:upto])
            pos = upto
            n_j = None if speed is None else float(speed[j])
            rows.append(self._compute(end, n_j))
            self._latest_n = n_j
        self._write(f[pos:], a[pos:])
        if rows:
            self._cached = {k: v[0].item() for k, v in rows[-1].items()}
        if not rows:
            return {name: np.empty(0, dtype=np.int64 if name == "window_end_index" else np.float64)
                    for name in self.spec.columns}
        return {name: np.concatenate([r[name] for r in rows]) for name in self.spec.columns}

    def feed(self, force_block, audio_block, n_rpm=None) -> int:
        """Append a block without computing features; return the number of windows it completed.

        ``n_rpm`` is as in :meth:`push`; the last window's value is kept for :meth:`latest`.
        """
        f, a, count, speed = self._prepare(force_block, audio_block, n_rpm)
        self._write(f, a)
        if count:
            self._latest_n = None if speed is None else float(speed[-1])
            self._cached = None
        return count

    def latest(self) -> dict[str, float | int] | None:
        """Features of the newest completed window (computed at most once), or ``None`` before the first.

        Returns
        -------
        row : dict of str to float, or None
            ``window_end_index`` (int) and every feature column (float) of that window.
        """
        k = self.n_windows_completed
        if k == 0:
            return None
        if self._cached is None:
            cols = self._compute(self.spec.window_end_index(k - 1), self._latest_n)
            self._cached = {name: cols[name][0].item() for name in self.spec.columns}
        return dict(self._cached)
