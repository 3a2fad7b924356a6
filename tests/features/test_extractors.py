"""Batch and streaming extractors: window alignment, agreement with the reference functions and with
each other at every window (hypothesis, random block sizes)."""

import librosa
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import features as F
from features.descriptors import WindowKernel

SMALL = F.FeatureSpec(window_s=0.05, hop_s=0.02, fs_daq=8000, flutes=3)  # 400-sample windows, hop 160


def signals(spec, seconds, seed=0):
    rng = np.random.default_rng(seed)
    n = int(seconds * spec.fs_daq)
    t = np.arange(n) / spec.fs_daq
    force = rng.normal(size=(n, 6)) * [2, 1, 3, 0.1, 0.1, 0.1] + [5, -1, 10, 0, 0, 0]
    force[:, 2] += 4 * np.sin(2 * np.pi * 7 * t)
    audio = 0.2 * np.sin(2 * np.pi * 400 * t) + 0.05 * rng.normal(size=n) * (1 + np.sin(2 * np.pi * t))
    n_rpm = 12_000 + 6_000 * rng.random(spec.n_windows(n))
    return force, audio, n_rpm


def reference_row(force, audio, spec, k, n_rpm):
    """Window k's features from the public reference functions (librosa for centroid/flatness)."""
    s = slice(k * spec.hop_samples, k * spec.hop_samples + spec.window_samples)
    fw, aw, fs, win = force[s], audio[s], spec.fs_daq, spec.entropy_window
    row = {"f_rms": F.f_rms(fw), "s_ent": F.spectral_entropy(aw, fs, win), "f_peak": F.force_peak(fw),
           "p_rms": F.sound_rms(aw), "spec_centroid": F.spectral_centroid(aw, fs, win),
           "spec_flatness": F.spectral_flatness(aw, win)}
    for i, c in enumerate("xyz"):
        row[f"f{c}_rms"], row[f"f{c}_mean"] = F.force_axis_rms(fw)[i], F.force_axis_mean(fw)[i]
    f_rot = F.rotation_frequency_hz(n_rpm)
    for h in (1, 2, 3):
        row[f"e_rot_h{h}"] = F.band_energy(aw, fs, h * f_rot, spec.band_halfwidth_hz, win)
    row["e_tooth"] = F.band_energy(aw, fs, F.tooth_pass_frequency_hz(n_rpm, spec.flutes),
                                   spec.band_halfwidth_hz, win)
    return row


@pytest.mark.parametrize("window", ["boxcar", "hann"])
def test_batch_matches_reference_functions_at_every_window(window):
    spec = F.FeatureSpec(window_s=0.05, hop_s=0.02, fs_daq=8000, entropy_window=window)
    force, audio, n_rpm = signals(spec, 0.5)
    out = F.extract_batch(force, audio, spec, n_rpm=n_rpm)
    assert list(out) == list(spec.columns)
    n_win = spec.n_windows(audio.size)
    assert n_win == 23 and all(v.shape == (n_win,) for v in out.values())
    np.testing.assert_array_equal(out["window_end_index"], 400 + 160 * np.arange(n_win))
    for k in range(n_win):
        ref = reference_row(force, audio, spec, k, n_rpm[k])
        for name in spec.feature_names:
            assert out[name][k] == pytest.approx(ref[name], rel=1e-10, abs=1e-15), (name, k)


def test_batch_default_spec_entropy_is_antropys_and_chunks_join_seamlessly():
    import antropy

    spec = F.FeatureSpec(descriptors=("p_rms",))
    force, audio, _ = signals(spec, 2.0, seed=3)  # 39 windows of 5120 samples
    out = F.extract_batch(force, audio, spec)
    k = np.arange(out["s_ent"].size)
    frames = np.stack([audio[i * 2560 : i * 2560 + 5120] for i in k])
    ref = antropy.spectral_entropy(frames, spec.fs_daq, method="fft", normalize=True, axis=-1)
    np.testing.assert_allclose(out["s_ent"], ref, rtol=0, atol=1e-12)
    # the result must not depend on how windows are chunked internally
    from features import batch

    old = batch.CHUNK_WINDOWS
    try:
        batch.CHUNK_WINDOWS = 5
        again = F.extract_batch(force, audio, spec)
    finally:
        batch.CHUNK_WINDOWS = old
    for name in spec.columns:
        np.testing.assert_allclose(again[name], out[name], rtol=1e-13)


def test_kernel_centroid_and_flatness_are_librosas():
    spec = F.FeatureSpec(descriptors=("spec_centroid", "spec_flatness"))
    rng = np.random.default_rng(7)
    p = rng.normal(size=(6, spec.window_samples)) * np.array([1e-3, 1e-2, 0.1, 1, 10, 100])[:, None]
    zeros = np.zeros_like(p)
    cols = WindowKernel(spec)(zeros, zeros, zeros, p)
    s_mag = np.abs(np.fft.rfft(p, axis=-1))[..., None]
    freqs = np.fft.rfftfreq(spec.window_samples, 1 / spec.fs_daq)
    ref_c = librosa.feature.spectral_centroid(S=s_mag, freq=freqs)[:, 0, 0]
    ref_f = librosa.feature.spectral_flatness(S=s_mag)[:, 0, 0]
    np.testing.assert_allclose(cols["spec_centroid"], ref_c, rtol=1e-12)
    np.testing.assert_allclose(cols["spec_flatness"], ref_f, rtol=1e-12)


def test_batch_argument_checks():
    force, audio, n_rpm = signals(SMALL, 0.2)
    with pytest.raises(ValueError, match="n_rpm"):
        F.extract_batch(force, audio, SMALL)  # band descriptors need the spindle speed
    with pytest.raises(ValueError, match="n_rpm"):
        F.extract_batch(force, audio, SMALL, n_rpm=n_rpm[:-1])
    with pytest.raises(ValueError, match="share the DAQ clock"):
        F.extract_batch(force[:-1], audio, SMALL, n_rpm=20000)
    with pytest.raises(ValueError, match="force"):
        F.extract_batch(force[:, :4], audio, SMALL, n_rpm=20000)
    bad = audio.copy()
    bad[100] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        F.extract_batch(force, bad, SMALL, n_rpm=20000)
    with pytest.raises(ValueError, match="spec"):
        F.extract_batch(force, audio, {"window_s": 0.1})
    empty = F.extract_batch(force[:399], audio[:399], SMALL)
    assert all(v.size == 0 for v in empty.values()) and list(empty) == list(SMALL.columns)
    scalar = F.extract_batch(force, audio, SMALL, n_rpm=20000)
    vector = F.extract_batch(force, audio, SMALL, n_rpm=np.full(n_rpm.size, 20000.0))
    np.testing.assert_array_equal(scalar["e_tooth"], vector["e_tooth"])


def assert_same(batch, stream, columns):
    for name in columns:
        b, s = batch[name], stream[name]
        assert b.shape == s.shape, name
        np.testing.assert_allclose(s, b, rtol=1e-9, atol=1e-12, err_msg=name)


FORCE, AUDIO, N_RPM = signals(SMALL, 0.6, seed=11)
BATCH = F.extract_batch(FORCE, AUDIO, SMALL, n_rpm=N_RPM)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=900), min_size=1, max_size=40))
def test_streaming_push_equals_batch_for_random_block_sizes(sizes):
    ex = F.StreamingExtractor(SMALL)
    rows, pos, n = [], 0, AUDIO.size
    for size in sizes + [n]:  # the last block delivers the rest
        end = min(pos + size, n)
        k0 = ex.n_windows_completed
        m = ex.windows_completed_by(end - pos)
        rows.append(ex.push(FORCE[pos:end], AUDIO[pos:end], n_rpm=N_RPM[k0 : k0 + m]))
        pos = end
        if pos == n:
            break
    stream = {c: np.concatenate([r[c] for r in rows]) for c in SMALL.columns}
    assert_same(BATCH, stream, SMALL.columns)
    last = ex.latest()
    assert last["window_end_index"] == BATCH["window_end_index"][-1]
    assert last["s_ent"] == pytest.approx(BATCH["s_ent"][-1], rel=1e-9)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=700), min_size=1, max_size=30))
def test_streaming_feed_latest_equals_batch_newest_window(sizes):
    ex = F.StreamingExtractor(SMALL)
    pos = 0
    assert ex.latest() is None
    for size in sizes:
        end = min(pos + size, AUDIO.size)
        k0 = ex.n_windows_completed
        m = ex.windows_completed_by(end - pos)
        ex.feed(FORCE[pos:end], AUDIO[pos:end], n_rpm=N_RPM[k0 : k0 + m])
        pos = end
        k = ex.n_windows_completed - 1
        row = ex.latest()
        if k < 0:
            assert row is None
            continue
        assert row["window_end_index"] == BATCH["window_end_index"][k]
        for name in SMALL.feature_names:
            assert row[name] == pytest.approx(BATCH[name][k], rel=1e-9, abs=1e-12), name


def test_streaming_default_spec_and_checks():
    spec = F.FeatureSpec()
    force, audio, n_rpm = signals(spec, 1.0, seed=4)
    batch = F.extract_batch(force, audio, spec, n_rpm=n_rpm)
    ex = F.StreamingExtractor(spec)
    with pytest.raises(ValueError, match="n_rpm"):
        ex.push(force[:6000], audio[:6000])  # completes a window: speed needed
    assert ex.n_samples_seen == 0  # a refused block leaves the state untouched
    with pytest.raises(ValueError, match="share the DAQ clock"):
        ex.push(force[:10], audio[:11])
    rows = [ex.push(force[s : s + 5120], audio[s : s + 5120], n_rpm=n_rpm[max(s // 2560 - 1, 0) : s // 2560 + 1])
            for s in range(0, audio.size, 5120)]
    stream = {c: np.concatenate([r[c] for r in rows]) for c in spec.columns}
    assert_same(batch, stream, spec.columns)
    ex.reset()
    assert ex.latest() is None and ex.n_samples_seen == 0
