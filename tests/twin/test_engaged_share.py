"""The material the ball engages: a layer boundary is crossed over the chord of the leading half."""

import math

import numpy as np
import pytest

from twin import specimen_from_id
from twin.geometry import CANCELLOUS, CORTICAL, blended_hardness, local_hardness, make_geometry
from twin.response import engaged_layer_share, path_response, replay_path

R_MM, DEPTH_MM, V_MM_S, DT_S = 2.0, 1.0, 4.0, 0.01


def _line(spec, depth_mm=DEPTH_MM):
    x = np.arange(-5.0, 30.0, V_MM_S * DT_S)
    tip = np.stack([x, np.zeros_like(x), np.full_like(x, -depth_mm)], axis=1)
    return x, replay_path(spec, tip, np.full(len(x), 20_000.0), DT_S, R_MM)


def test_share_of_one_layer_inside_it_and_none_in_air():
    geo = make_geometry(spec := specimen_from_id("rib-01"))
    mid = spec.cortical1_mm + 0.5 * spec.cancellous_mm
    s = np.array([mid, -10.0])
    tip = np.array([[mid, 0.0, -1.0], [-10.0, 0.0, -1.0]])
    share = engaged_layer_share(geo, s, np.ones(2), tip, np.array([1.0, 0.0]), R_MM)
    np.testing.assert_array_equal(share, [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    assert engaged_layer_share(geo, np.zeros(0), np.zeros(0), np.zeros((0, 3)), np.zeros(0), R_MM).shape == (0, 4)


def test_crossing_into_cortical_bone_ramps_over_the_chord_not_a_tick():
    spec = specimen_from_id("rib-01")
    x, kin = _line(spec)
    boundary = spec.cortical1_mm + spec.cancellous_mm
    share_cort = kin.layer_share[:, CORTICAL]
    near = (x > boundary - 4.0) & (x < boundary + 0.5)  # the far cortical layer is 2-3.5 mm thick
    # the leading chord at full depth: sqrt(2 R d - d^2) = 1.73 mm; the new layer's share grows from its
    # first point (leading edge at the boundary) to 1 (the tip centre at the boundary)
    chord = math.sqrt(2 * R_MM * DEPTH_MM - DEPTH_MM**2)
    first = x[near][np.argmax(share_cort[near] > 0)]
    full = x[near][np.argmax(share_cort[near] >= 1.0)]
    assert boundary - chord <= first < boundary - 0.6 * chord
    assert boundary - 0.2 <= full <= boundary + 0.1
    assert np.all(np.diff(share_cort[near]) >= 0)
    # so the mean force climbs over ~0.4 s at 4 mm/s: no tick-to-tick jump above 15 % of the step
    f = path_response(kin, spec)["f_mag"]
    step = f[(x > boundary + 0.05) & (x < boundary + 0.5)].mean() - f[(x > boundary - 4.0) & (x < boundary - 3.0)].mean()
    assert step > 8.0
    assert np.max(np.abs(np.diff(f[near]))) < 0.15 * step


def test_blended_hardness_is_the_share_weighted_layer_hardness():
    spec = specimen_from_id("rib-01")
    tex = np.array([0.3, -0.2, 0.0])
    share = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.25, 0.75, 0.0], [0.0, 0.0, 0.0, 0.0]])
    h_cort = local_hardness(spec, np.full(3, CORTICAL), tex)
    h_canc = local_hardness(spec, np.full(3, CANCELLOUS), tex)
    np.testing.assert_allclose(blended_hardness(spec, share, tex), [h_cort[0], 0.25 * h_cort[1] + 0.75 * h_canc[1], 0.0])
    with pytest.raises(ValueError, match="layer_share"):
        blended_hardness(spec, np.ones((3, 3)), tex)
