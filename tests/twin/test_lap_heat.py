"""The groove's residual heat (twin.lap_heat): the point-source solution, laps, chunking, the profile."""

import math

import numpy as np
import pytest

from twin.lap_heat import ALPHA_MM2_S, COOL_TAU_S, GrooveHeat, point_source_rise
from twin.profile import PROFILES, TwinProfile


def test_a_dense_line_of_point_sources_is_the_line_source_solution():
    # sources q = A T ds along the x axis, all of age tau: A T exp(-r^2 / 4 a tau) / (2 pi a tau) exp(-tau / tc)
    area, temp, tau, r = 12.0, 10.0, 20.0, 1.5
    x = np.arange(-60.0, 60.0, 0.02)
    q = np.full(x.size, area * temp * 0.02)
    r2 = x ** 2 + r ** 2
    got = point_source_rise(q, r2, np.full(x.size, tau), ALPHA_MM2_S, COOL_TAU_S)
    want = area * temp * math.exp(-r ** 2 / (4 * ALPHA_MM2_S * tau)) / (2 * math.pi * ALPHA_MM2_S * tau) \
        * math.exp(-tau / COOL_TAU_S)
    assert got == pytest.approx(want, rel=1e-6)


def test_point_source_rejects_a_source_not_yet_placed():
    with pytest.raises(ValueError, match="ages"):
        point_source_rise(np.ones(1), np.zeros(1), np.zeros(1))


def _circle(laps: float, v_mm_s: float = 3.0, radius_mm: float = 14.0, pitch_mm: float = 1.2, dt: float = 0.01):
    n = int(laps * 2 * math.pi * radius_mm / v_mm_s / dt)
    phi = v_mm_s * np.arange(n) * dt / radius_mm
    return np.c_[radius_mm * np.cos(phi), radius_mm * np.sin(phi), -pitch_mm * phi / (2 * math.pi)]


def _run(tip, chunk: int, slow_k: float = 15.0, irrigated: bool = True, cutting=None):
    g = GrooveHeat(0.01, 2.0, irrigated=irrigated)
    cut = np.ones(len(tip), bool) if cutting is None else cutting
    return np.concatenate([g.step(k, tip[k:k + chunk], np.full(len(tip[k:k + chunk]), slow_k), cut[k:k + chunk])
                           for k in range(0, len(tip), chunk)])


def test_the_next_lap_meets_the_previous_laps_heat_and_a_straight_cut_never_does():
    tip = _circle(2.0)
    out = _run(tip, 37)
    lap = len(tip) // 2
    assert out[: lap // 2].max() < 1e-9  # in the first half lap all heat is behind the tool, moving away
    assert 1.0 < out[-1] < 3.0  # about 2 C from the lap 1.2 mm above, 31 s before
    line = np.c_[np.arange(len(tip)) * 0.03, np.zeros(len(tip)), np.full(len(tip), -1.0)]
    assert _run(line, 37).max() < 1e-9  # sources >= NEAR_TRAVEL_MM behind, moving away


def test_the_field_is_bit_identical_however_the_ticks_are_split():
    tip = _circle(1.4)
    a = _run(tip, 37)
    assert np.array_equal(a, _run(tip, 1)) and np.array_equal(a, _run(tip, 500))


def test_no_heat_is_left_where_the_tool_does_not_cut_and_dry_bone_keeps_more():
    tip = _circle(2.0)
    assert _run(tip, 37, cutting=np.zeros(len(tip), bool)).max() == 0.0
    assert _run(tip, 37, irrigated=False)[-1] > 1.5 * _run(tip, 37)[-1]


def test_the_groove_heat_is_a_profile_of_its_own_and_off_in_realistic():
    assert "realistic-lap-heat" in PROFILES
    lap = TwinProfile.from_name("realistic-lap-heat")
    real = TwinProfile.realistic()
    assert lap.lap_heat and not real.lap_heat and lap.name == "realistic-lap-heat"
    assert {k: v for k, v in lap.to_dict().items() if k not in ("name", "lap_heat")} == \
        {k: v for k, v in real.to_dict().items() if k not in ("name", "lap_heat")}
