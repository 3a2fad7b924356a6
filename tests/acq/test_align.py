"""``acq.importer.align`` on synthetic signals with known answers: the hot spot's onset, and an estimate
that says when the frames carry no timing."""

import numpy as np

from acq.importer.align import _onset, estimate_offset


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
