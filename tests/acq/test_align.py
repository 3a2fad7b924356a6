"""``acq.importer.align`` on synthetic signals with known answers: the hot spot's onset, and an estimate
that says when the frames carry no timing."""

import numpy as np
import pytest

from acq.importer.align import _onset, estimate_offset, physical_window


def test_a_warm_shank_step_is_not_an_onset_but_a_growing_hot_spot_is():
    fps = 25
    hot = np.zeros(250)
    hot[50:70] = 1.7  # the shank crosses the view: a step of 0.8 s that does not grow
    hot[150:] = np.linspace(0.0, 10.0, 100)  # the cut: the hot spot grows from frame 150
    i = _onset(hot, 0.5, 25, hold_samples=fps)
    assert i is not None and 150 <= i <= 155
    assert _onset(hot, 0.5, 25) == 50  # without the hold rule the step is taken


def test_a_stream_shorter_than_the_hold_is_judged_on_what_it_has():
    rising = np.r_[np.zeros(3), np.linspace(1, 5, 12)]  # 15 frames, all but 3 above from frame 3
    assert _onset(rising, 0.5, 3, hold_samples=25) == 3
    assert _onset(np.zeros(15), 0.5, 3, hold_samples=25) is None


def test_frames_without_timing_give_an_estimate_that_says_so():
    env_t = np.arange(0, 12_000_000_000, 5_000_000)  # 5 ms blocks over 12 s
    env = np.where(env_t >= 2_000_000_000, 15.0, 0.02)
    ir_t = np.arange(0, 12_000_000_000, 40_000_000)
    hot = np.clip((ir_t - 2.2e9) / 1e9, 0, None)
    hot = np.minimum(hot, 1.0)  # saturates before the fit's frames begin: flat from 3.2 s
    a = estimate_offset(env_t, env, ir_t, hot * 5.0)
    assert a.uncertainty_s >= 1.0  # nothing in the frames can tell one offset from another


def test_the_physical_window_from_the_onsets_and_the_end_of_the_cut():
    fps = 25.0
    env_t = np.arange(0, 12_000_000_000, 5_000_000)  # 5 ms envelope blocks
    above = (env_t >= 2_000_000_000) & (env_t < 8_000_000_000)  # cutting from 2 s to 8 s (last block 7.995 s)
    ir_t = np.arange(0, 12_000_000_000, 40_000_000)
    hot = np.exp(-((ir_t - 7.5e9) / 1e9) ** 2)  # peak at frame 187 (7.48 s), cooling after it
    lo, hi = physical_window(env_t, above, ir_t, hot, int(np.argmax(above)), 60, fps)  # hot onset 2.4 s
    assert lo == pytest.approx(2.0 - 2.4 - 0.04)  # onset no earlier than one frame before the force's
    assert hi == pytest.approx(7.995 - 7.48 + 0.04 + 0.005)  # peak no later than a frame after the end
    still_cutting = env_t >= 2_000_000_000  # the force never ends: the upper side is open
    assert physical_window(env_t, still_cutting, ir_t, hot, 400, 60, fps)[1] == np.inf
    late_peak = np.r_[hot[:-10], np.full(10, 2.0)]  # the peak in the last frames: no cooling seen yet
    assert physical_window(env_t, above, ir_t, late_peak, 400, 60, fps)[1] == np.inf


def _cut(offset_s=0.0):
    """A 12 s cut (force 2-8 s) and a hot spot of a 1 s lag of it, hidden for the first 0.3 s of the cut
    (the shank's shadow), its frames stamped on a clock ``offset_s`` behind the DAQ's."""
    env_t = np.arange(0, 12_000_000_000, 5_000_000)
    env = np.where((env_t >= 2e9) & (env_t < 8e9), 15.0, 0.02)
    ir_t = np.arange(0, 12_000_000_000, 40_000_000)
    dt = 0.005
    y = np.zeros_like(env)
    for k in range(1, len(env)):
        y[k] = y[k - 1] + dt / 1.0 * (env[k] - y[k - 1])
    hot = np.interp(ir_t / 1e9, env_t / 1e9, y) * 0.5 * (ir_t >= 2.3e9)
    return env_t, env, ir_t - int(offset_s * 1e9), hot


def test_a_fit_outside_the_window_is_kept_but_flagged_and_its_uncertainty_spans_the_window(monkeypatch):
    env_t, env, ir_t, hot = _cut(offset_s=0.25)
    a = estimate_offset(env_t, env, ir_t, hot)
    assert a.consistent and abs(a.offset_ns / 1e9 - 0.25) < 0.005
    assert a.window_s[0] <= a.offset_ns / 1e9 <= a.window_s[1]
    assert a.uncertainty_s == pytest.approx(np.hypot(a.statistical_s, 0.02))  # half the 25 Hz frame period

    import acq.importer.align as align

    def wrong(grid, *args):  # a fit that puts the hot spot 0.3 s before the force rises
        return -0.3, 0.004

    monkeypatch.setattr(align, "_search", wrong)
    b = estimate_offset(env_t, env, ir_t, hot)
    lo, hi = b.window_s
    coarse_s = (b.force_onset_ns - b.ir_onset_ns) / 1e9  # the fit's offsets are relative to the onset difference
    assert not b.consistent and "note" in b.to_dict()
    assert b.offset_ns / 1e9 == pytest.approx(coarse_s - 0.3)  # kept, not moved into the window
    assert b.offset_ns / 1e9 < lo
    assert b.unwidened_s == pytest.approx(np.hypot(0.004, 0.02))
    assert b.uncertainty_s >= hi - b.offset_ns / 1e9 - 1e-9  # the whole window within one uncertainty
    assert b.to_dict()["unwidened_uncertainty_s"] == b.unwidened_s


def test_acq_info_names_how_the_ir_clock_was_found():
    from acq.inspect import ir_clock_line

    est = {"method": "onset of cutting", "offset_s": -0.25, "uncertainty_s": 0.021, "consistent": True}
    assert ir_clock_line(est) == "IR clock: estimated from the cut, offset -0.250 s +/- 0.021 s, from the frames' hot spot"
    assert ir_clock_line(est | {"source": "tool tip"}).endswith("0.021 s, at the robot's tool tip")
    assert "FLAGGED" in ir_clock_line(est | {"consistent": False, "uncertainty_s": 0.54})
    assert ir_clock_line(est | {"weak": True, "uncertainty_s": 0.2}).endswith("WEAK: uncertain by more than one feature hop")
    assert "trigger channel 'cam_trigger'" in ir_clock_line({"method": "trigger", "channel": "cam_trigger"})
    assert ir_clock_line({"method": "declared", "offset_s": 0.1}) == "IR clock: declared in the mapping (offset +0.100 s)"
    assert ir_clock_line({"method": "none"}) == "IR clock: no IR stream"


def test_an_estimate_is_weak_beyond_one_feature_hop():
    from acq.importer.align import WEAK_S, Alignment
    from features.spec import FeatureSpec

    assert WEAK_S == FeatureSpec().hop_s
    assert not Alignment(0, WEAK_S, 0, 0, 10).to_dict()["weak"]
    assert Alignment(0, WEAK_S + 1e-3, 0, 0, 10).to_dict()["weak"]
