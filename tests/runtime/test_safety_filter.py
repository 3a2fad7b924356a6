"""Safety filter: the closest admissible action, force from Kienzle exponents, heat from the thermal bound."""

import numpy as np
import pytest

from runtime.safety_filter import FilterConfig, SafetyFilter
from training.observer.force_model import ForceModel, fit_force_model
from training.observer.thermal_bound import ThermalBound

CUR = (4.0, 20000.0, 1.0)


def test_an_admissible_policy_action_passes_unchanged():
    flt = SafetyFilter(FilterConfig(), f_max_n=27.0, dT_max_c=30.0)
    out = flt.choose(CUR, CUR, f_now_n=20.0, cue_now_c=None)
    assert not out.filtered and out.action == CUR and out.predicted_force_n == pytest.approx(20.0)


def test_force_above_threshold_slows_the_feed_just_enough():
    cfg = FilterConfig(force_margin_n=0.5, speed_steps=0, feed_steps=40)
    flt = SafetyFilter(cfg, f_max_n=27.0, dT_max_c=30.0, force_model=ForceModel(e_v=0.5, e_n=-0.5, e_a=1.0))
    out = flt.choose(CUR, CUR, f_now_n=30.0, cue_now_c=None)
    # F ~ v^0.5: 26.5 N needs v <= 4 (26.5 / 30)^2 = 3.12 mm/s; the grid's closest feed at or below it
    assert out.filtered and out.admissible and not out.hold
    assert out.action[0] == pytest.approx(3.1) and out.action[1:] == CUR[1:]
    assert out.predicted_force_n <= 26.5


def test_the_closest_admissible_candidate_may_change_the_speed_instead():
    # force falls with speed (e_n < 0): 1000 rpm more (1/15 of the speed range) at the policy's feed is closer
    # than the nearest slower feed (0.5 mm/s, 1/8 of the feed range)
    cfg = FilterConfig(force_margin_n=0.0, speed_steps=2, speed_step_rpm=1000.0, feed_steps=8)
    flt = SafetyFilter(cfg, 27.0, 30.0, ForceModel(e_v=0.7, e_n=-0.7, e_a=1.0))
    out = flt.choose(CUR, CUR, f_now_n=27.5, cue_now_c=None)  # 27.5 (21 / 20)^-0.7 = 26.6 N
    assert out.filtered and out.action[0] == CUR[0] and out.action[1] == 21000.0


def test_predicted_heat_limits_the_feed_and_nothing_admissible_sends_the_coolest():
    tb = ThermalBound(taus_s=(0.6, 4.0), coefs=(0.3, 0.3), margin_c=1.0, hop_s=0.05)
    state = tb.filter()
    for _ in range(200):  # 10 s at 20 N: the lags charge up
        state.update(20.0, 20000.0, 4.0)

    def predict(cand, force, horizon_s):
        return state.predict_change(force, cand[:, 1], cand[:, 0], horizon_s)

    flt = SafetyFilter(FilterConfig(force_margin_n=0.0), 27.0, 30.0, ForceModel(), predict)
    near = flt.choose(CUR, CUR, f_now_n=20.0, cue_now_c=29.5)  # above 29: the barrier wants it at 29.25 in 1 s
    assert flt.cue_limit(29.5) == pytest.approx(29.25)
    assert near.filtered and near.admissible and near.action[0] < CUR[0] and near.predicted_cue_c <= 29.25
    assert flt.choose(CUR, CUR, f_now_n=20.0, cue_now_c=20.0).filtered is False  # far below: the policy's own
    hot = flt.choose(CUR, CUR, f_now_n=20.0, cue_now_c=45.0)  # no action cools it below 29 within 1 s
    assert hot.filtered and not hot.admissible and hot.hold and hot.action[0] == FilterConfig().feed_floor_mm_s
    cooling = state.predict_change(np.zeros(1), np.array([20000.0]), np.array([4.0]), 1.0)
    assert cooling[0] < 0  # no cutting: the bound falls


def test_predict_change_matches_stepping_the_filter():
    tb = ThermalBound(taus_s=(0.6, 4.0), coefs=(0.3, 0.2), margin_c=0.5, hop_s=0.05)
    a, b = tb.filter(), tb.filter()
    for _ in range(40):
        a.update(15.0, 20000.0, 3.0)
        b.update(15.0, 20000.0, 3.0)
    now = a.update(15.0, 20000.0, 3.0)
    b.update(15.0, 20000.0, 3.0)
    pred = b.predict_change(np.array([25.0]), np.array([25000.0]), np.array([2.0]), 1.0)[0]
    for _ in range(20):  # 1 s of windows at the candidate
        later = a.update(25.0, 25000.0, 2.0)
    assert pred == pytest.approx(later - now, rel=1e-9)


def test_a_disabled_filter_sends_the_policys_action():
    out = SafetyFilter(FilterConfig(enabled=False), 27.0, 30.0).choose(CUR, CUR, 80.0, 80.0)
    assert not out.filtered and out.action == CUR


def test_force_model_fit_recovers_known_exponents_with_specimen_offsets():
    rng = np.random.default_rng(0)
    n = 600
    v, sp, ap = rng.uniform(1, 5, n), rng.uniform(15000, 30000, n), rng.uniform(0.5, 1.5, n)
    group = rng.integers(0, 3, n)
    hardness = np.array([1.0, 1.3, 0.8])[group]
    f = 4.0 * hardness * v ** 0.55 * (sp / 2e4) ** -0.6 * ap ** 0.9 * np.exp(rng.normal(0, 0.01, n))
    m = fit_force_model(f, v, sp, ap, group)
    assert (m.e_v, m.e_n, m.e_a) == pytest.approx((0.55, -0.6, 0.9), abs=0.02)
    assert m.r2 > 0.99 and m.n_windows == int((f > 3.0).sum())
    assert ForceModel.from_dict(m.to_dict()) == m
    with pytest.raises(ValueError, match="at least 20"):
        fit_force_model(f[:10], v[:10], sp[:10], ap[:10], group[:10])
    with pytest.raises(ValueError, match="vary"):
        fit_force_model(f, np.full(n, 3.0), sp, ap, group)


def test_config_refuses_nonsense():
    with pytest.raises(ValueError, match="horizon_s"):
        FilterConfig(horizon_s=0.0)
    with pytest.raises(ValueError, match="feed_floor"):
        FilterConfig(feed_floor_mm_s=0.01)


def test_heat_is_predicted_from_f_heat_while_the_force_constraint_looks_ahead():
    seen = {}

    def predict(cand, force, horizon_s):
        seen["force"] = np.array(force)
        return np.zeros(len(cand))

    model = ForceModel(e_v=0.5, e_n=-0.5, e_a=1.0)
    flt = SafetyFilter(FilterConfig(), 27.0, 30.0, model, predict)
    out = flt.choose(CUR, CUR, f_now_n=30.0, cue_now_c=20.0, f_heat_n=15.0)
    cand = flt.candidates(CUR)
    assert np.allclose(seen["force"], 15.0 * model.scale(cand, CUR))  # heat from the measured force
    assert out.filtered and out.predicted_force_n <= 26.5  # the constraint from the look-ahead force
    flt.choose(CUR, CUR, f_now_n=30.0, cue_now_c=20.0)
    assert np.allclose(seen["force"], 30.0 * model.scale(cand, CUR))  # no f_heat_n: the same force


def test_a_feed_cap_ramps_the_feed_back_and_the_floor_stays_admissible():
    flt = SafetyFilter(FilterConfig(), 27.0, 30.0)
    out = flt.choose(CUR, CUR, f_now_n=10.0, cue_now_c=None, feed_cap_mm_s=1.3)
    assert out.filtered and out.admissible and out.action == (1.3, CUR[1], CUR[2])  # the cap itself, same speed
    low = flt.choose(CUR, CUR, f_now_n=10.0, cue_now_c=None, feed_cap_mm_s=0.1)  # a cap below the floor
    assert low.action[0] == FilterConfig().feed_floor_mm_s and low.hold
    assert not flt.choose(CUR, CUR, f_now_n=10.0, cue_now_c=None, feed_cap_mm_s=5.0).filtered  # above the policy
    with pytest.raises(ValueError, match="feed_rise"):
        FilterConfig(feed_rise_mm_s2=0.0)
