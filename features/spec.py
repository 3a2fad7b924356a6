"""``FeatureSpec``: the frozen description of how windows and features are computed.

Its :meth:`FeatureSpec.hash` travels with every dataset and model bundle; the runtime refuses a model
whose hash differs from its own features. Any change to a field, or to ``version`` when a formula
changes, changes the hash.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

from .audio import WINDOWS
from .descriptors import CORE_FEATURES, DEFAULT_DESCRIPTORS, DESCRIPTORS


def _samples(seconds: float, fs: int, name: str) -> int:
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds):
        raise ValueError(f"{name} must be a finite number of seconds, got {seconds!r}")
    exact = seconds * fs
    count = round(exact)
    if abs(exact - count) > 1e-6:
        raise ValueError(f"{name}={seconds} s is not a whole number of samples at fs_daq={fs} Hz")
    return int(count)


@dataclasses.dataclass(frozen=True)
class FeatureSpec:
    """Window, hop and feature options shared by the batch and the streaming extractor.

    Parameters
    ----------
    window_s : float
        Window length in s (a whole number of DAQ samples; >= 16 samples).
    hop_s : float
        Hop between window ends in s (a whole number of DAQ samples, >= 1).
    fs_daq : int
        DAQ sampling rate in Hz; force and audio share this clock on the paper rig.
    descriptors : tuple of str
        Optional descriptor columns after ``f_rms, s_ent``, in order; see :mod:`features.descriptors`.
    flutes : int
        Cutting edges ``z`` of the cutter (tooth-pass frequency ``z n / 60``).
    entropy_window : {"boxcar", "hann"}
        Analysis window of every audio spectrum (boxcar: ``S_ent`` equals antropy's).
    band_halfwidth_hz : float
        Half width in Hz of the harmonic bands (at least half the bin spacing ``fs_daq / window``).
    version : int
        Feature algorithm version; bumped whenever a formula changes.

    Examples
    --------
    >>> spec = FeatureSpec()
    >>> spec.window_samples, spec.hop_samples, spec.descriptor_names[:2]
    (5120, 2560, ('fx_rms', 'fy_rms'))
    >>> FeatureSpec.from_dict(spec.to_dict()).hash() == spec.hash()
    True
    """

    window_s: float = 0.1
    hop_s: float = 0.05
    fs_daq: int = 51_200
    descriptors: tuple[str, ...] = DEFAULT_DESCRIPTORS
    flutes: int = 2
    entropy_window: str = "boxcar"
    band_halfwidth_hz: float = 25.0
    version: int = 1

    def __post_init__(self) -> None:
        for name in ("fs_daq", "flutes", "version"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        win = _samples(self.window_s, self.fs_daq, "window_s")
        hop = _samples(self.hop_s, self.fs_daq, "hop_s")
        if win < 16:
            raise ValueError(f"window_s gives {win} samples; at least 16 are needed")
        if hop < 1:
            raise ValueError(f"hop_s must be at least one sample, got {self.hop_s!r}")
        if isinstance(self.descriptors, str) or not all(isinstance(d, str) for d in self.descriptors):
            raise ValueError(f"descriptors must be a sequence of names, got {self.descriptors!r}")
        names = tuple(self.descriptors)
        unknown = [d for d in names if d not in DESCRIPTORS]
        if unknown:
            raise ValueError(f"descriptors has unknown names {unknown}; known: {list(DESCRIPTORS)}")
        if len(set(names)) != len(names):
            raise ValueError(f"descriptors has duplicates: {list(names)}")
        object.__setattr__(self, "descriptors", names)
        if self.entropy_window not in WINDOWS:
            raise ValueError(f"entropy_window must be one of {WINDOWS}, got {self.entropy_window!r}")
        hw = self.band_halfwidth_hz
        if isinstance(hw, bool) or not isinstance(hw, (int, float)) or not math.isfinite(hw):
            raise ValueError(f"band_halfwidth_hz must be a finite number of Hz, got {hw!r}")
        if hw < 0.5 * self.fs_daq / win:
            raise ValueError(
                f"band_halfwidth_hz={hw} is below half the bin spacing ({0.5 * self.fs_daq / win} Hz)"
            )

    @property
    def window_samples(self) -> int:
        """Window length in DAQ samples."""
        return _samples(self.window_s, self.fs_daq, "window_s")

    @property
    def hop_samples(self) -> int:
        """Hop in DAQ samples."""
        return _samples(self.hop_s, self.fs_daq, "hop_s")

    @property
    def descriptor_names(self) -> tuple[str, ...]:
        """The descriptor columns after ``f_rms, s_ent``, in output order."""
        return self.descriptors

    @property
    def feature_names(self) -> tuple[str, ...]:
        """All feature columns: ``("f_rms", "s_ent", *descriptor_names)``."""
        return CORE_FEATURES + self.descriptors

    @property
    def columns(self) -> tuple[str, ...]:
        """Extractor output columns: ``window_end_index`` then :attr:`feature_names`."""
        return ("window_end_index",) + self.feature_names

    def n_windows(self, n_samples: int) -> int:
        """Number of complete windows in ``n_samples`` DAQ samples.

        Examples
        --------
        >>> FeatureSpec().n_windows(51_200)
        19
        """
        if n_samples < self.window_samples:
            return 0
        return (int(n_samples) - self.window_samples) // self.hop_samples + 1

    def window_end_index(self, k):
        """Exclusive end DAQ index of window ``k``: ``window_samples + k * hop_samples``.

        Examples
        --------
        >>> int(FeatureSpec().window_end_index(2))
        10240
        """
        return self.window_samples + k * self.hop_samples

    def to_dict(self) -> dict:
        """JSON-ready dictionary of every field (tuples as lists)."""
        d = dataclasses.asdict(self)
        d["descriptors"] = list(self.descriptors)
        return d

    @classmethod
    def from_dict(cls, data: dict) -> FeatureSpec:
        """Inverse of :meth:`to_dict`; missing keys take defaults, unknown keys raise ValueError."""
        if not isinstance(data, dict):
            raise ValueError(f"data must be a dict, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"FeatureSpec.from_dict: unknown keys {unknown}; known keys: {sorted(known)}")
        kwargs = dict(data)
        if "descriptors" in kwargs and isinstance(kwargs["descriptors"], list):
            kwargs["descriptors"] = tuple(kwargs["descriptors"])
        return cls(**kwargs)

    def hash(self) -> str:
        """Stable 16-hex-digit id: sha256 of the canonical JSON of :meth:`to_dict` (sorted keys)."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]

    def save(self, path) -> None:
        """Write :meth:`to_dict` as JSON (with the hash, for people reading the file) to ``path``."""
        payload = {"feature_spec": self.to_dict(), "hash": self.hash()}
        Path(path).write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path) -> FeatureSpec:
        """Read a file written by :meth:`save`; ValueError if its stored hash does not match."""
        payload = json.loads(Path(path).read_text(encoding="utf-8"))
        if not isinstance(payload, dict) or "feature_spec" not in payload:
            raise ValueError(f"{path}: not a FeatureSpec file (no 'feature_spec' key)")
        spec = cls.from_dict(payload["feature_spec"])
        stored = payload.get("hash")
        if stored is not None and stored != spec.hash():
            raise ValueError(f"{path}: stored hash {stored} does not match the spec's hash {spec.hash()}")
        return spec
