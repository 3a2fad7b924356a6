"""The thermal bound's groove-heat term: zero on a line, the previous lap's heat on a spiral, the twin's
physics reproduced from the runtime's own inputs, and the bound unchanged without it."""

import math

import numpy as np
import pytest

from training.observer.groove_heat import GrooveHeatConfig
from training.observer.thermal_bound import ThermalBound
from twin.lap_heat import GrooveHeat

HOP = 0.05


def _spiral(laps: float, dt: float, v_mm_s: float = 3.0, radius_mm: float = 14.0, pitch_mm: float = 1.2):
    n = int(laps * 2 * math.pi * radius_mm / v_mm_s / dt)
    phi = v_mm_s * np.arange(n) * dt / radius_mm
    return np.c_[radius_mm * np.cos(phi), radius_mm * np.sin(phi), -pitch_mm * phi / (2 * math.pi)]


def test_the_runtime_term_matches_the_twins_field_given_the_same_path_and_slow_heat():
    # the runtime sees the path every 50 ms window, the twin every 10 ms tick: the same physics
    laps = 2.0
    fine = _spiral(laps, 0.01)
    twin = GrooveHeat(0.01, 2.0)
    truth = twin.step(0, fine, np.full(len(fine), 15.0), np.ones(len(fine), bool))
    g = GrooveHeatConfig(cutter_radius_mm=2.0).state()
    coarse = fine[::5]
    est = np.array([g.update(p, 15.0, True, k * HOP) for k, p in enumerate(coarse)])
    late = slice(len(coarse) * 3 // 4, None)
    assert np.allclose(est[late], truth[::5][late], rtol=0.05, atol=0.05)
    assert est[-1] > 1.0


def test_a_straight_line_never_meets_its_own_heat_and_an_idle_tool_leaves_none():
    g = GrooveHeatConfig().state()
    line = [g.update(np.array([0.15 * k, 0.0, -1.0]), 20.0, True, k * HOP) for k in range(2000)]
    assert max(line) < 1e-9
    g = GrooveHeatConfig().state()
    idle = [g.update(p, 20.0, False, k * HOP) for k, p in enumerate(_spiral(2.0, HOP))]
    assert max(idle) == 0.0


def test_the_bound_adds_the_term_and_without_a_position_or_a_config_is_unchanged():
    tb = ThermalBound(taus_s=(0.6, 4.0), coefs=(0.3, 0.3), margin_c=1.0, hop_s=HOP)
    plain, with_cfg, fed = tb.filter(), tb.filter(GrooveHeatConfig()), tb.filter(GrooveHeatConfig())
    assert not plain.has_groove and with_cfg.has_groove
    path = _spiral(2.0, HOP)
    a = [plain.update(12.0, 20000.0, 3.0) for _ in path]
    b = [with_cfg.update(12.0, 20000.0, 3.0) for _ in path]
    c = [fed.update(12.0, 20000.0, 3.0, p, True) for p in path]
    assert a == b  # no positions: nothing to superpose
    extra = np.array(c) - np.array(a)
    assert extra.min() >= 0.0 and extra[-1] > 0.5 and fed.groove_c == pytest.approx(extra[-1])
    assert not tb.filter(GrooveHeatConfig(enabled=False)).has_groove


@pytest.mark.parametrize("field, value", [("alpha_mm2_s", 0.0), ("cool_tau_s", -1.0), ("near_travel_mm", math.nan)])
def test_bad_constants_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        GrooveHeatConfig(**{field: value})
