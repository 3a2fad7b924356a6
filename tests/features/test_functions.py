"""Analytic tests of the pure feature functions on signals with exactly known answers."""

import antropy
import numpy as np
import pytest
import scipy.signal

import features as F

FS = 51_200.0
N = 5120  # 100 ms window, 10 Hz bins
T = np.arange(N) / FS


def tone(freq_hz, amp=1.0, phase=0.3):
    return amp * np.sin(2 * np.pi * freq_hz * T + phase)


def test_f_rms_of_rotating_and_sine_force():
    # constant magnitude 5 N rotating in the xy plane: RMS of |F| is exactly 5
    ang = 2 * np.pi * 37 * T
    force = np.column_stack([5 * np.cos(ang), 5 * np.sin(ang), np.zeros(N)])
    assert F.f_rms(force) == pytest.approx(5.0, rel=1e-12)
    # a sine of amplitude A on one axis over whole periods: RMS = A / sqrt(2); moments are ignored
    f6 = np.zeros((N, 6))
    f6[:, 2] = tone(400.0, amp=3.0, phase=np.pi / 2)  # sample 0 sits on the crest
    f6[:, 3:] = 1e3
    assert F.f_rms(f6) == pytest.approx(3.0 / np.sqrt(2), rel=1e-12)
    assert F.force_peak(f6) == pytest.approx(3.0, rel=1e-15)


def test_force_axis_stats_and_batch_dims():
    rng = np.random.default_rng(0)
    force = rng.normal(size=(4, 200, 6)) + np.array([1.0, -2.0, 3.0, 0, 0, 0])
    np.testing.assert_allclose(F.force_axis_mean(force), force[..., :3].mean(axis=1), rtol=1e-14)
    np.testing.assert_allclose(F.force_axis_rms(force), np.sqrt((force[..., :3] ** 2).mean(axis=1)))
    mag = np.linalg.norm(force[..., :3], axis=-1)
    np.testing.assert_allclose(F.f_rms(force), np.sqrt((mag**2).mean(axis=-1)), rtol=1e-14)
    np.testing.assert_allclose(F.force_peak(force), mag.max(axis=-1), rtol=1e-14)
    assert F.f_rms(force).shape == (4,)


@pytest.mark.parametrize("bad", [np.zeros((10, 4)), np.zeros(10), np.zeros((0, 3)), [[np.nan, 0, 0]]])
def test_force_functions_reject_bad_force(bad):
    with pytest.raises(ValueError, match="force"):
        F.f_rms(bad)


@pytest.mark.parametrize("seed", range(4))
def test_spectral_entropy_equals_antropy_on_random_signals(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(64, 3000))
    x = rng.normal(size=n) * rng.uniform(0.01, 10) + rng.uniform(-1, 1)
    fs = float(rng.uniform(1000, 60000))
    ref = antropy.spectral_entropy(x, fs, method="fft", normalize=True)
    assert abs(F.spectral_entropy(x, fs) - ref) <= 1e-12


def test_spectral_entropy_equals_antropy_on_synthetic_batch():
    rng = np.random.default_rng(5)
    x = np.stack([tone(400.0) + 0.1 * tone(1234.5), tone(800.0) + 0.05 * rng.normal(size=N),
                  np.sign(tone(300.0)), rng.normal(size=N) ** 3])
    ref = antropy.spectral_entropy(x, FS, method="fft", normalize=True, axis=-1)
    np.testing.assert_allclose(F.spectral_entropy(x, FS), ref, rtol=0, atol=1e-12)


def test_entropy_of_white_noise_near_one_and_of_pure_tone_near_zero():
    rng = np.random.default_rng(1)
    noise = F.spectral_entropy(rng.normal(size=(8, N)), FS)
    assert np.all(noise > 0.9) and np.all(noise < 1.0)
    assert F.spectral_entropy(tone(1000.0), FS) < 1e-10  # on a bin: all power in one bin
    hann = F.spectral_entropy(tone(1000.0), FS, window="hann")
    assert 0.0 < hann < 0.2  # Hann spreads the tone over three bins: log2(3)-ish / log2(2561)
    assert np.isnan(F.spectral_entropy(np.full(64, 2.0), FS))


@pytest.mark.parametrize("window", ["boxcar", "hann"])
def test_periodogram_equals_scipy(window):
    x = np.random.default_rng(2).normal(size=(3, 999)) + 0.5
    f_ref, p_ref = scipy.signal.periodogram(x, FS, window=window)
    f, p = F.periodogram(x, FS, window)
    np.testing.assert_allclose(f, f_ref, rtol=1e-15)
    np.testing.assert_allclose(p, p_ref, rtol=1e-10, atol=1e-20)


def test_band_energy_of_tone_at_harmonics():
    n_rpm, amp = 24_000.0, 0.2  # rotation 400 Hz, tooth pass (2 flutes) 800 Hz
    f_rot, f_tooth = F.rotation_frequency_hz(n_rpm), F.tooth_pass_frequency_hz(n_rpm, flutes=2)
    assert (f_rot, f_tooth) == (400.0, 800.0)
    x = tone(f_rot, amp) + tone(f_tooth, 2 * amp)
    assert F.band_energy(x, FS, f_rot) == pytest.approx(amp**2 / 2, rel=1e-9)
    assert F.band_energy(x, FS, f_tooth) == pytest.approx(2 * amp**2, rel=1e-9)
    assert F.band_energy(x, FS, 3 * f_rot) < 1e-20
    # Hann: the tone's main lobe (3 bins) lies within +-25 Hz, so the band keeps all its power
    assert F.band_energy(tone(f_rot, amp), FS, f_rot, window="hann") == pytest.approx(amp**2 / 2, rel=1e-9)
    # band edges are inclusive: a tone 20 Hz off centre is inside +-25 Hz, 30 Hz off is not
    assert F.band_energy(tone(420.0), FS, f_rot) == pytest.approx(0.5, rel=1e-9)
    assert F.band_energy(tone(430.0), FS, f_rot) < 1e-20


def test_band_and_speed_arguments_are_checked():
    with pytest.raises(ValueError, match="half_width_hz"):
        F.band_energy(tone(400.0), FS, 400.0, half_width_hz=4.0)
    with pytest.raises(ValueError, match="f_center_hz"):
        F.band_energy(tone(400.0), FS, -1.0)
    with pytest.raises(ValueError, match="n_rpm"):
        F.rotation_frequency_hz(0.0)
    with pytest.raises(ValueError, match="flutes"):
        F.tooth_pass_frequency_hz(20000.0, flutes=0)
    with pytest.raises(ValueError, match="fs"):
        F.spectral_entropy(tone(400.0), -1.0)
    with pytest.raises(ValueError, match="window"):
        F.spectral_entropy(tone(400.0), FS, window="hamming")
    with pytest.raises(ValueError, match="audio"):
        F.spectral_entropy([1.0], FS)


def test_sound_rms_centroid_and_flatness():
    assert F.sound_rms(tone(400.0, amp=2.0)) == pytest.approx(np.sqrt(2.0), rel=1e-12)
    assert F.spectral_centroid(tone(1500.0), FS) == pytest.approx(1500.0, rel=1e-9)
    two = tone(1000.0) + tone(3000.0)  # equal magnitudes: centroid midway
    assert F.spectral_centroid(two, FS) == pytest.approx(2000.0, rel=1e-9)
    noise = np.random.default_rng(3).normal(size=N)
    flat_noise, flat_tone = F.spectral_flatness(noise), F.spectral_flatness(tone(1000.0) + 1e-3 * noise)
    assert 0.4 < flat_noise < 0.7  # exponential periodogram: exp(-gamma) = 0.56
    assert flat_tone < 0.01
    assert F.magnitude_spectrum(tone(1000.0))[100] == pytest.approx(N / 2, rel=1e-9)
