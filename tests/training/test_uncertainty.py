"""The observer's conformal upper bound and OOD score: coverage, widening, the bundle's copy."""

import numpy as np
import pytest

from training.observer import uncertainty as unc
from training.observer.uncertainty import UpperBound, auroc, calibrate, coverage, fit_ood


def test_split_conformal_covers_new_draws_of_the_same_error():
    rng = np.random.default_rng(0)
    train = rng.standard_normal((2000, 6, 3)).astype(np.float32)
    ood = fit_ood(train)
    cal_err, new_err = rng.normal(1.0, 2.0, 2000), rng.normal(1.0, 2.0, 20000)
    ub = calibrate(cal_err, np.zeros(2000), np.zeros(2000), ood, alpha=0.05, calibration="synthetic")
    assert ub.q_c == pytest.approx(1.0 + 1.645 * 2.0, abs=0.25)
    assert coverage(new_err, ub.upper(np.zeros(20000), np.zeros(20000))) == pytest.approx(0.95, abs=0.01)
    assert ub.n_cal == 2000 and ub.calibration == "synthetic"


def test_width_grows_only_outside_the_support():
    rng = np.random.default_rng(1)
    train = rng.standard_normal((3000, 8, 2)).astype(np.float32)
    ood = fit_ood(train)
    inside, far = ood.score(train[:500]), ood.score(train[:500] + 4.0)
    assert np.mean(inside <= 1.0) >= 0.98 and far.min() > 2.0
    ub = UpperBound(q_c=2.0, ood=ood, ood_gain=1.0, ood_cap=3.0)
    assert ub.width(0.5) == 2.0 and ub.width(1.0) == 2.0 and ub.width(2.0) == pytest.approx(4.0)
    assert ub.width(3.0) == pytest.approx(6.0) and ub.width(9.0) == pytest.approx(6.0)  # capped
    assert auroc(inside, far) == 1.0


def test_round_trip_and_window_summary():
    rng = np.random.default_rng(2)
    ood = fit_ood(rng.standard_normal((200, 5, 2)))
    ub = calibrate(rng.normal(0, 1, 300), np.zeros(300), ood.score(rng.standard_normal((300, 5, 2))), ood, 0.01)
    again = UpperBound.from_dict(ub.to_dict())
    x = rng.standard_normal((7, 5, 2))
    np.testing.assert_array_equal(again.ood.score(x), ub.ood.score(x))
    assert again.q_c == ub.q_c and again.alpha == 0.01
    s = unc.window_summary(np.arange(12.0).reshape(1, 3, 4))
    np.testing.assert_array_equal(s, [[4, 5, 6, 7, 8, 9, 10, 11]])


def test_refusals():
    rng = np.random.default_rng(3)
    ood = fit_ood(rng.standard_normal((50, 4, 2)))
    with pytest.raises(ValueError, match="at least 20"):
        calibrate(np.zeros(10), np.zeros(10), np.zeros(10), ood)
    with pytest.raises(ValueError, match="too few"):
        calibrate(np.zeros(50), np.zeros(50), np.zeros(50), ood, alpha=0.01)
    with pytest.raises(ValueError, match="alpha"):
        unc.conformal_quantile(np.zeros(5), 1.5)
    assert auroc([], [1.0]) is None


def test_the_observer_bundle_carries_a_calibrated_upper_bound(trained_observer, synth_dataset):
    from training.dataset import load_dataset
    from training.observer.infer import load_observer

    path, metrics = trained_observer
    ub = metrics["upper_bound"]
    assert ub["calibration"] == "held-out specimen rib-03" and ub["q_c"] >= 0
    hold = ub["splits"]["holdout"]
    assert hold["coverage"] >= 0.99 - 1e-9  # calibrated on these very windows: conformal by construction
    assert hold["width_mean_c"] >= ub["q_c"]
    obs = load_observer(path)
    assert obs.upper_bound is not None and obs.upper_bound.q_c == ub["q_c"]
    ds = load_dataset(synth_dataset)
    g = ds.frame.filter(ds.frame["session_id"] == ds.sessions[0])
    rows = g.select(obs.input_columns).to_numpy()[:30]
    dT_hat = obs.predict_latest(rows)
    hi, score = obs.upper_latest(rows, dT_hat)
    assert hi >= dT_hat and score >= 0.0


def test_per_specimen_calibration_takes_the_worst_specimen():
    rng = np.random.default_rng(4)
    ood = fit_ood(rng.standard_normal((100, 3, 2)))
    # specimen a: many small errors; b (another domain): fewer, larger, shifted
    r = np.concatenate([rng.normal(0.0, 1.0, 4000), rng.normal(3.0, 2.0, 400)])
    g = np.array(["a"] * 4000 + ["b"] * 400)
    z = np.zeros(len(r))
    pooled = calibrate(r, z, z, ood, alpha=0.05)
    per = calibrate(r, z, z, ood, alpha=0.05, groups=g)
    only_b = calibrate(r[g == "b"], z[g == "b"], z[g == "b"], ood, alpha=0.05)
    assert per.q_c == only_b.q_c > pooled.q_c
    assert coverage(r[g == "b"], per.upper(z[g == "b"], z[g == "b"])) >= 0.95
    assert coverage(r[g == "b"], pooled.upper(z[g == "b"], z[g == "b"])) < 0.9  # pooled: a decides
    with pytest.raises(ValueError, match="of b are too few"):
        calibrate(r[:4050], z[:4050], z[:4050], ood, alpha=0.01, groups=g[:4050])
    with pytest.raises(ValueError, match="one entry per residual"):
        calibrate(r, z, z, ood, groups=g[:10])


def test_two_held_out_specimens_each_calibrate_the_bound(synth_dataset, tiny_observer_config, tmp_path):
    from training.observer.train import ObserverConfig, run

    m = run(tiny_observer_config(synth_dataset, tmp_path / "o2", holdout_specimen="rib-03, rib-02", epochs=2,
                                 history=6))
    ub = m["upper_bound"]
    assert ub["calibration"] == "held-out specimens rib-03, rib-02"
    per = ub["holdout_specimens"]
    assert set(per) == {"rib-02", "rib-03"} and all(v["coverage"] >= 0.99 - 1e-9 for v in per.values())
    assert m["holdout"]["n"] == sum(v["n"] for v in per.values())
    from training.report import upper_bound_lines
    lines = upper_bound_lines(ub)
    assert any(line.strip().startswith("- held-out rib-02: coverage") for line in lines)
    assert ObserverConfig("d", "o", holdout_specimen="a,b,a").holdout_specimens == ("a", "b")
    from training.errors import UsageError
    with pytest.raises(UsageError, match="names no specimen"):
        ObserverConfig("d", "o", holdout_specimen=" , ")


def test_the_physics_disagreement_widens_the_bound_where_the_network_reads_low():
    """Calibration windows where the physics model mostly agrees, use windows of a shifted domain where
    the network reads low by about as much as the physics model says: only the bound with the physics
    branch keeps the coverage."""
    rng = np.random.default_rng(5)
    ood = fit_ood(rng.standard_normal((200, 3, 2)))
    n = 4000
    d_cal = rng.exponential(0.5, n)  # disagreement [C] on the calibration specimen: small
    r_cal = d_cal + rng.normal(0.0, 1.0, n)  # the network's error follows it, plus noise
    d_new = rng.uniform(4.0, 10.0, n)  # the new domain: the physics model reads much hotter
    r_new = d_new + rng.normal(0.0, 1.0, n)
    z = np.zeros(n)
    plain = calibrate(r_cal, z, z, ood, alpha=0.01)
    with_d = calibrate(r_cal, z, z, ood, alpha=0.01, disagreement_c=d_cal)
    assert with_d.physics and not plain.physics
    assert coverage(r_cal, with_d.upper(z, z, d_cal)) >= 0.99
    assert coverage(r_new, plain.upper(z, z)) < 0.5
    assert coverage(r_new, with_d.upper(z, z, d_new)) >= 0.98  # 0.99 up to the draw of 4000
    assert with_d.q_c < plain.q_c  # the disagreement explains part of the calibration error
    # dT_hi = dT_hat + max(q w(s), d + q) exactly; no (or a negative) disagreement adds nothing
    q = with_d.q_c
    assert with_d.width(0.0, 6.0) == pytest.approx(q + 6.0)
    assert with_d.width(2.0, 6.0) == pytest.approx(max(2 * q, q + 6.0))  # the OOD widening: network branch only
    assert with_d.width(2.0, 0.5) == pytest.approx(max(2 * q, q + 0.5))
    assert with_d.width(0.0, -3.0) == with_d.width(0.0, None) == q
    # the score: covered exactly when one branch covers
    hi = with_d.upper(z, z, d_cal)
    assert np.array_equal(r_cal <= hi, (r_cal <= q) | (r_cal - d_cal <= q))
    assert plain.width(0.0, 6.0) == plain.q_c  # a bound calibrated without it ignores it
    same = calibrate(r_cal, z, z, ood, alpha=0.01, disagreement_c=z)
    assert same.q_c == plain.q_c
    gaps = np.where(np.arange(n) % 7 == 0, np.nan, d_cal)  # no thermal bound at some windows: no branch
    assert calibrate(r_cal, z, z, ood, alpha=0.01, disagreement_c=gaps).q_c == calibrate(
        r_cal, z, z, ood, alpha=0.01, disagreement_c=np.nan_to_num(gaps)).q_c
    with pytest.raises(ValueError, match="one entry per residual"):
        calibrate(r_cal, z, z, ood, disagreement_c=d_cal[:10])


def test_the_physics_flag_round_trips_and_old_bundles_have_it_off():
    rng = np.random.default_rng(6)
    ood = fit_ood(rng.standard_normal((50, 3, 2)))
    ub = UpperBound(q_c=2.0, ood=ood, physics=True)
    assert UpperBound.from_dict(ub.to_dict()) == ub
    old = ub.to_dict()
    del old["physics"]
    assert UpperBound.from_dict(old).physics is False
    assert UpperBound.from_dict(old).width(0.0, 10.0) == 2.0


def test_the_bundle_widens_dT_hi_by_the_thermal_bounds_disagreement(trained_observer, synth_dataset):
    from training.dataset import load_dataset
    from training.observer.infer import load_observer

    path, metrics = trained_observer
    obs = load_observer(path)
    ub, tb = obs.upper_bound, obs.thermal_bound
    assert ub.physics and metrics["upper_bound"]["physics"]
    assert 0.0 <= metrics["upper_bound"]["splits"]["holdout"]["disagreement_share"] <= 1.0
    ds = load_dataset(synth_dataset)
    rows = ds.frame.filter(ds.frame["session_id"] == ds.sessions[0]).select(obs.input_columns).to_numpy()[:30]
    dT_hat = obs.predict_latest(rows)
    plain, score = obs.upper_latest(rows, dT_hat)
    hot, _ = obs.upper_latest(rows, dT_hat, dT_bound=dT_hat + tb.margin_c + 3.0)  # physics reads 3 C hotter
    cool, _ = obs.upper_latest(rows, dT_hat, dT_bound=dT_hat + tb.margin_c - 1.0)  # within its margin
    assert cool == plain
    assert hot - plain == pytest.approx(3.0)
