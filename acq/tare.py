"""Force tare: the dynamometer's zero offsets, taken at the start of every session, as labs do.

A charge amplifier is never reset exactly to zero, so each session starts with a small offset per channel.
Before the tool reaches the bone (the first ``TARE_WINDOW_S`` of the DAQ stream: the tool in air), the
mean of each force channel is that offset. The raw MCAP keeps the codes as the DAQ gave them; the derived
``force`` table and the runtime's live force are the codes times the scale minus these offsets. Drift that
builds up later in the session (the sensor warming up) is not removed: a tare cannot know it.
"""

from __future__ import annotations

import numpy as np

#: length of the tare window from the first DAQ sample [s]
TARE_WINDOW_S = 0.2


def tare_offsets(sample_index: np.ndarray, values: np.ndarray, fs_hz: float,
                 window_s: float = TARE_WINDOW_S) -> np.ndarray | None:
    """Mean of each channel over the samples with index < ``window_s * fs_hz``.

    Parameters
    ----------
    sample_index : array (n,) int
        DAQ sample index of each row (0 = the session's first sample).
    values : array (n, c) float
        Channel values in physical units (N, N m).
    fs_hz : float
        Sample rate [Hz].

    Returns
    -------
    array (c,) float64 or None
        The offsets, or None when the data does not cover the whole window (a session that short has no
        tare, and its force is left as recorded).

    Examples
    --------
    >>> idx = np.arange(10)
    >>> tare_offsets(idx, np.c_[np.full(10, 0.5), np.arange(10.0)], fs_hz=10.0, window_s=0.4).tolist()
    [0.5, 1.5]
    """
    if not fs_hz > 0 or not window_s > 0:
        raise ValueError(f"fs_hz and window_s must be > 0, got {fs_hz}, {window_s}")
    idx = np.asarray(sample_index)
    n_window = int(round(window_s * fs_hz))
    inside = idx < n_window
    if np.count_nonzero(inside) < n_window:
        return None
    return np.asarray(values, dtype=np.float64)[inside].mean(axis=0)


class ForceTare:
    """The tare taken while a session streams: feed DAQ force blocks until the window is covered.

    Parameters
    ----------
    names : sequence of str
        The force channel names (fx, fy, fz, mx, my, mz).
    scale : array (c,)
        Physical units per ADC code of each channel.
    fs_hz : float
        Sample rate [Hz].
    """

    def __init__(self, names, scale: np.ndarray, fs_hz: float, window_s: float = TARE_WINDOW_S) -> None:
        self.names, self.scale = tuple(names), np.asarray(scale, dtype=np.float64)
        self.fs_hz, self.window_s = float(fs_hz), float(window_s)
        self.offsets: np.ndarray | None = None
        self._idx: list[np.ndarray] = []
        self._codes: list[np.ndarray] = []
        self._need = int(round(window_s * fs_hz))

    @property
    def window_samples(self) -> int:
        """Samples in the tare window (the first ``window_s`` of the session)."""
        return self._need

    def add(self, first_index: int, codes: np.ndarray) -> bool:
        """Take a block (n, c) of codes starting at sample ``first_index``; True when this block completed
        the tare (``offsets`` is then set)."""
        if self.offsets is not None or first_index >= self._need:
            return False
        self._idx.append(first_index + np.arange(len(codes)))
        self._codes.append(np.asarray(codes))
        idx = np.concatenate(self._idx)
        if np.count_nonzero(idx < self._need) < self._need:
            return False
        values = np.concatenate(self._codes).astype(np.float64) * self.scale
        self.offsets = tare_offsets(idx, values, self.fs_hz, self.window_s)
        self._idx, self._codes = [], []
        return True

    def to_dict(self) -> dict:
        """The manifest's record of the tare: window [s] and offset per channel [N, N m]."""
        offs = None if self.offsets is None else dict(zip(self.names, (float(v) for v in self.offsets)))
        return {"window_s": self.window_s, "offsets": offs}
