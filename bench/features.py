"""Benchmark of the feature extractors on paper-rig signals (prints figures; not a test).

Run: ``python bench/features.py [--seconds 60]``. Signals: 6 force channels and one microphone at
51.2 kS/s (the paper rig), 100 ms windows, 50 ms hop, the default FeatureSpec (all descriptors).

Measures on one core:

1. batch extractor throughput in recorded seconds per wall second (target >= 200x real time);
2. its speed-up over a plain per-window Python loop computing the same feature set with
   ``librosa.stft`` / ``scipy.signal.periodogram`` / librosa descriptors / numpy (target >= 10x); the loop's
   output is checked against the batch output so the comparison is like for like;
3. the streaming extractor's cost per decision tick (feed 100 ms of samples, compute the latest window):
   p50 and p99 (target p99 < 1 ms).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from features import FeatureSpec, StreamingExtractor, extract_batch
from features.audio import band_bins
from features.descriptors import BAND_DESCRIPTORS


def rig_signals(seconds: float, spec: FeatureSpec, seed: int = 0):
    """Synthetic cutting signals: force with tooth-pass ripple, sound with spindle harmonics and noise."""
    rng = np.random.default_rng(seed)
    fs = spec.fs_daq
    n = int(seconds * fs)
    t = np.arange(n) / fs
    n_rpm_t = 20_000 + 5_000 * np.sin(2 * np.pi * t / 20.0)  # slow speed schedule, rpm
    phase = 2 * np.pi * np.cumsum(n_rpm_t / 60.0) / fs
    load = 8 + 6 * (np.sin(2 * np.pi * t / 7.0) > 0)  # cortical / cancellous alternation, N
    force = np.empty((n, 6))
    for i, (gain, offset) in enumerate([(0.6, 1.0), (0.4, -0.5), (1.0, -2.0)]):
        ripple = np.sin(spec.flutes * phase + i)
        force[:, i] = offset + gain * load * (1 + 0.3 * ripple) + 0.2 * rng.standard_normal(n)
    force[:, 3:] = 0.01 * force[:, :3] + 0.002 * rng.standard_normal((n, 3))
    audio = (0.05 * np.sin(phase) + 0.02 * np.sin(2 * phase) + 0.01 * np.sin(3 * phase)
             + 0.04 * np.sin(spec.flutes * phase) + 0.01 * load / 14 * rng.standard_normal(n))
    k = np.arange(spec.n_windows(n))
    n_rpm_win = n_rpm_t[spec.window_end_index(k) - 1]
    return force, audio, n_rpm_win


def loop_baseline(force, audio, spec: FeatureSpec, n_rpm) -> dict[str, np.ndarray]:
    """The same feature set, one window at a time with librosa / scipy / numpy calls."""
    import librosa
    from scipy.signal import periodogram

    win, hop, fs = spec.window_samples, spec.hop_samples, spec.fs_daq
    rows = {name: [] for name in spec.feature_names}
    freqs = np.fft.rfftfreq(win, 1.0 / fs)
    for k in range(spec.n_windows(audio.shape[0])):
        fw = force[k * hop : k * hop + win, :3]
        aw = audio[k * hop : k * hop + win]
        mag2 = np.sum(fw * fw, axis=1)
        rows["f_rms"].append(np.sqrt(mag2.mean()))
        _, psd = periodogram(aw, fs)
        q = psd / psd.sum()
        rows["s_ent"].append(-np.sum(q[q > 0] * np.log2(q[q > 0])) / np.log2(q.size))
        s_mag = np.abs(librosa.stft(aw, n_fft=win, hop_length=win, window="boxcar", center=False))
        for i, c in enumerate("xyz"):
            rows[f"f{c}_rms"].append(np.sqrt(np.mean(fw[:, i] ** 2)))
            rows[f"f{c}_mean"].append(fw[:, i].mean())
        rows["f_peak"].append(np.sqrt(mag2).max())
        rows["p_rms"].append(np.sqrt(np.mean(aw**2)))
        for name, harmonic in BAND_DESCRIPTORS.items():
            fc = (spec.flutes if harmonic is None else harmonic) * n_rpm[k] / 60.0
            lo, hi = band_bins(fc, spec.band_halfwidth_hz, fs / win, freqs.size)
            rows[name].append(psd[int(lo) : int(hi) + 1].sum() * fs / win)
        rows["spec_centroid"].append(librosa.feature.spectral_centroid(S=s_mag, freq=freqs)[0, 0])
        rows["spec_flatness"].append(librosa.feature.spectral_flatness(S=s_mag)[0, 0])
    return {name: np.asarray(v) for name, v in rows.items()}


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="recorded seconds to synthesise")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    spec = FeatureSpec()
    force, audio, n_rpm = rig_signals(args.seconds, spec)
    n_win = spec.n_windows(audio.shape[0])
    print(f"signals: {args.seconds:g} s, 6 force ch + mic at {spec.fs_daq} S/s, {n_win} windows "
          f"({spec.window_samples} samples, hop {spec.hop_samples}), {len(spec.feature_names)} features")

    out = extract_batch(force, audio, spec, n_rpm=n_rpm)  # warm-up (FFT plans, imports)
    t_batch = best_of(lambda: extract_batch(force, audio, spec, n_rpm=n_rpm), args.repeats)
    print(f"(1) batch, row-major force: {t_batch * 1e3:.1f} ms -> {args.seconds / t_batch:.0f}x real time "
          "(target >= 200x)")
    force_f = np.asfortranarray(force)  # the layout polars' DataFrame.to_numpy() gives
    t_batch_f = best_of(lambda: extract_batch(force_f, audio, spec, n_rpm=n_rpm), args.repeats)
    print(f"    batch, column-major force (polars to_numpy layout): {t_batch_f * 1e3:.1f} ms -> "
          f"{args.seconds / t_batch_f:.0f}x real time")

    head = 20 * spec.hop_samples + spec.window_samples
    loop_baseline(force[:head], audio[:head], spec, n_rpm)  # warm-up
    t0 = time.perf_counter()
    ref = loop_baseline(force, audio, spec, n_rpm)
    t_loop = time.perf_counter() - t0
    worst = max(float(np.max(np.abs(ref[c] - out[c]) / np.maximum(np.abs(out[c]), 1e-12)))
                for c in spec.feature_names)
    print(f"(2) per-window loop: {t_loop * 1e3:.0f} ms ({t_loop / n_win * 1e6:.0f} us/window); batch is "
          f"{t_loop / t_batch:.1f}x (row-major) / {t_loop / t_batch_f:.1f}x (column-major) faster "
          f"(target >= 10x); max relative difference loop vs batch {worst:.1e}")

    tick = spec.window_samples  # 100 ms of samples per decision tick (10 Hz)
    for mode in ("feed+latest", "push"):
        ex = StreamingExtractor(spec)
        costs = []
        for i in range(audio.shape[0] // tick):
            s = slice(i * tick, (i + 1) * tick)
            t0 = time.perf_counter()
            if mode == "push":
                ex.push(force[s], audio[s], n_rpm=float(n_rpm[max(i * 2 - 1, 0)]))
            else:
                ex.feed(force[s], audio[s], n_rpm=float(n_rpm[max(i * 2 - 1, 0)]))
            ex.latest()
            costs.append(time.perf_counter() - t0)
        c = np.asarray(costs[5:]) * 1e3
        print(f"(3) streaming tick ({mode}, 100 ms block): p50 {np.percentile(c, 50):.3f} ms, "
              f"p99 {np.percentile(c, 99):.3f} ms, max {c.max():.3f} ms over {c.size} ticks (target p99 < 1 ms)")


if __name__ == "__main__":
    main()
