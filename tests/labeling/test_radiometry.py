import numpy as np
import pytest

from labeling import CameraModel, celsius_to_raw, raw_to_celsius


@pytest.mark.parametrize("eps", [1.0, 0.95, 0.7])
def test_round_trip_within_one_count(eps):
    t = np.linspace(15.0, 120.0, 50)
    back = raw_to_celsius(celsius_to_raw(t, emissivity=eps), emissivity=eps)
    assert np.max(np.abs(back - t)) < 1.0 / 64 / eps  # one raw count is 1/64 K apparent


def test_emissivity_below_one_reads_hotter_than_apparent():
    raw = np.array([int(330.0 * 64)])
    assert raw_to_celsius(raw, emissivity=1.0)[0] == pytest.approx(330.0 - 273.15)
    assert raw_to_celsius(raw, emissivity=0.9)[0] > raw_to_celsius(raw, emissivity=1.0)[0]


def test_surface_at_reflected_temperature_reads_the_same_for_any_emissivity():
    t_refl = 300.0
    raw = np.array([int(round(t_refl * 64))])
    for eps in (0.5, 0.8, 1.0):
        assert raw_to_celsius(raw, emissivity=eps, reflected_temp_k=t_refl)[0] == pytest.approx(t_refl - 273.15)


def test_bad_emissivity():
    with pytest.raises(ValueError, match="emissivity"):
        raw_to_celsius(np.zeros(1), emissivity=0.0)


def test_projection_of_the_optical_axis_is_the_principal_point():
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.2]
    cam = CameraModel(500.0, 510.0, 128.0, 96.0, T, 256, 192)
    uv, z = cam.project(np.array([[0.0, 0.0, 0.0], [0.002, 0.001, 0.0]]))
    assert uv[0] == pytest.approx([128.0, 96.0]) and z[0] == pytest.approx(0.2)
    assert uv[1] == pytest.approx([128.0 + 500 * 0.01, 96.0 + 510 * 0.005])
    assert cam.in_view(uv, z).all()
