"""Eqs. 16-20 as pure functions, the IK, and servo tracking on the twin."""

import math

import numpy as np
import pytest

from runtime.kinematics import IiwaKinematics, hemisphere_consistent, rot_to_quat, slerp
from runtime.servo import (
    adaptive_gain,
    clamp_period,
    composite_arc,
    interpolation_ratio,
    smooth_speed,
    speed_ema,
)


def test_clamp_period():
    assert clamp_period(0.001, 0.005, 0.02) == 0.005
    assert clamp_period(0.5, 0.005, 0.02) == 0.02
    assert clamp_period(0.0123, 0.005, 0.02) == 0.0123
    with pytest.raises(ValueError):
        clamp_period(0.01, 0.02, 0.01)


def test_smooth_speed_is_acceleration_limited():
    v, trace = 0.0, []
    for _ in range(30):
        v = smooth_speed(v, 3.0, a_max=20.0, dt_s=0.01)
        trace.append(v)
    assert np.allclose(np.diff(trace[:14]), 0.2)  # a_max dt per tick until the reference
    assert trace[-1] == 3.0
    assert smooth_speed(3.0, 0.0, 20.0, 0.01) == pytest.approx(2.8)
    with pytest.raises(ValueError):
        smooth_speed(0, 1, 0.0, 0.01)


def test_composite_arc_and_ratio():
    assert composite_arc(3.0, 0.8, 5.0) == pytest.approx(5.0)  # sqrt(9 + 16)
    assert composite_arc(0.0, 0.0, 5.0) == 0.0
    assert interpolation_ratio(0.03, 0.1) == pytest.approx(0.3)
    assert interpolation_ratio(0.3, 0.1) == 1.0
    assert interpolation_ratio(0.0, 0.0) == 0.0
    with pytest.raises(ValueError):
        interpolation_ratio(-1.0, 1.0)


def test_speed_ema_and_adaptive_gain():
    assert speed_ema(0.03, 0.01, 2.0, 0.2) == pytest.approx(0.2 * 3.0 + 0.8 * 2.0)
    # measured slower than commanded -> gain rises, clipped at k_max
    k = 1.0
    for _ in range(200):
        k = adaptive_gain(3.0, 1.0, k, 0.1, 0.8, 1.25)
    assert k == pytest.approx(1.25, abs=1e-6)
    assert adaptive_gain(3.0, 3.0, 1.0, 0.5, 0.8, 1.25) == pytest.approx(1.0)
    assert adaptive_gain(3.0, 0.0, 1.0, 1.0, 0.8, 1.25) == pytest.approx(1.25)  # eps guard


def test_ik_matches_fk_and_limits():
    kin = IiwaKinematics()
    q = np.array([0.1, 0.6, -0.1, -1.4, 0.2, 1.0, 0.3])
    p, r = kin.fk(q)
    q2, err = kin.ik(p + [0.002, -0.001, 0.001], r, q, max_iters=10)
    assert err < 1e-9
    p2, _ = kin.fk(q2)
    assert np.allclose(p2, p + [0.002, -0.001, 0.001], atol=1e-9)
    assert np.allclose(kin.last_ik_position_m, p2, atol=1e-12)  # the solution's pose, kept for the loop
    q3, err3 = kin.ik(p + [0.02, 0.0, 0.0], r, q, max_iters=1)  # one Newton step from 20 mm away
    assert err3 > 1e-6
    assert np.allclose(kin.last_ik_position_m, kin.fk(q3)[0], atol=1e-12)
    assert kin.within_limits(q2, q, 0.01) is None
    bad = q.copy()
    bad[1] = 2.5
    assert "a2" in kin.within_limits(bad, bad, 0.01)
    assert "velocity" in kin.within_limits(q + 0.1, q, 0.01)


def test_quaternion_hemisphere_and_slerp():
    q = np.array([[0, 0, 0, 1.0], [0, 0, 0, -1.0], [0, 0, 0.1, -0.995]])
    h = hemisphere_consistent(q)
    assert np.all(np.sum(h[1:] * h[:-1], axis=1) >= 0)
    a, b = rot_to_quat(np.eye(3)), np.array([0, 0, math.sin(0.25), math.cos(0.25)])
    m = slerp(a, -b, 0.5)  # shortest arc even from the far hemisphere
    assert 2 * math.acos(abs(m @ a)) == pytest.approx(0.25, abs=1e-9)
