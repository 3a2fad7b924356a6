"""Grey-box thermal bound: recovery of a known heat law, streaming = batch, coverage, bad input."""

import numpy as np
import pytest

from training.observer.thermal_bound import ThermalBound, fit_thermal_bound, heat_input, lagged


def _runs(rng, taus=(0.6, 4.0), coefs=(0.25, 0.35), noise=0.0, n_runs=12, rows=300):
    runs = []
    for _ in range(n_runs):
        f = np.clip(rng.uniform(3, 30) + rng.standard_normal(rows), 0, None)
        f[:40] = 0.0  # in air first
        n = np.full(rows, rng.uniform(15000, 30000))
        v = np.full(rows, rng.uniform(1, 5))
        d = lagged(heat_input(f, n, v), taus, 0.05) @ np.asarray(coefs) + noise * rng.standard_normal(rows)
        ok = rng.random(rows) > 0.3
        runs.append((f, n, v, d, ok))
    return runs


def test_fit_recovers_the_heat_law_exactly():
    runs = _runs(np.random.default_rng(0))
    tb = fit_thermal_bound(runs, 0.05)
    assert tb.taus_s == (0.6, 4.0)
    assert tb.coefs == pytest.approx((0.25, 0.35), rel=1e-6)
    assert tb.margin_c == pytest.approx(0.0, abs=1e-6) and tb.r2 == pytest.approx(1.0)


def test_margin_covers_the_quantile_and_streaming_equals_batch():
    rng = np.random.default_rng(1)
    tb = fit_thermal_bound(_runs(rng, noise=0.5), 0.05, quantile=0.95)
    assert tb.margin_c == pytest.approx(0.5 * 1.645, rel=0.15)  # normal 95 % point of the noise
    test = _runs(np.random.default_rng(2), noise=0.5)
    below = np.concatenate([d[ok] <= tb.predict(f, n, v)[ok] for f, n, v, d, ok in test])
    assert 0.92 <= below.mean() <= 0.98
    f, n, v, _, _ = test[0]
    filt = tb.filter()
    stream = [filt.update(a, b, c) for a, b, c in zip(f, n, v)]
    assert np.allclose(stream, tb.predict(f, n, v), atol=1e-9)
    assert ThermalBound.from_dict(tb.to_dict()) == tb


def test_bad_input():
    with pytest.raises(ValueError, match="quantile"):
        fit_thermal_bound(_runs(np.random.default_rng(0)), 0.05, quantile=1.0)
    with pytest.raises(ValueError, match="no runs"):
        fit_thermal_bound([], 0.05)
    with pytest.raises(ValueError, match="hop_s"):
        lagged(np.ones(3), (1.0,), 0.0)
