"""Cutting, thermal and grid behaviour of the model functions and the characterisation."""

import numpy as np

from schemas.rig import DT_MAX_C, F_MAX_N
from twin import characterise, cutting, thermal
from twin.geometry import CANCELLOUS, CORTICAL


def test_force_rises_with_depth_and_feed_falls_with_speed():
    def f(v, n, a):
        return float(cutting.mean_forces(v, n, a, 1.0)["f_mag"])

    assert f(3, 20000, 0.5) < f(3, 20000, 1.0) < f(3, 20000, 1.5)
    assert f(1, 20000, 1.0) < f(3, 20000, 1.0) < f(5, 20000, 1.0)
    assert f(3, 15000, 1.0) > f(3, 25000, 1.0) > f(3, 30000, 1.0)
    assert f(3, 20000, 1.0) > 2 * float(cutting.mean_forces(3, 20000, 1.0, 0.4)["f_mag"])


def test_mrr_matches_paper_eq8():
    r, a, v = 2.0, 1.0, 3.0
    theta = 2 * np.arccos((r - a) / r)
    assert np.isclose(cutting.mrr_mm3_s(v, a, r), 0.5 * r**2 * (theta - np.sin(theta)) * v)


def test_thermal_step_is_gradual_over_seconds():
    lag = thermal.ThermalLag(0.01)
    y = lag.step(np.full(2000, 10.0))
    assert y[9] < 1.0          # 0.1 s after the step: under 10 %
    assert 3.0 < y[99] < 7.0   # 1 s: partial
    assert y[-1] > 9.5         # 20 s: settled, unit DC gain


def test_same_input_different_history_gives_different_dt():
    a, b = thermal.ThermalLag(0.01), thermal.ThermalLag(0.01)
    ya = a.step(np.r_[np.zeros(300), np.full(100, 20.0)])
    yb = b.step(np.r_[np.full(300, 40.0), np.full(100, 20.0)])
    assert yb[-1] - ya[-1] > 5.0


def test_grid_spans_thresholds_from_both_sides():
    rows = characterise("rib-01", f_max_n=F_MAX_N, dT_max_k=DT_MAX_C)
    assert len(rows) == 60
    f = np.array([[r["f_rms_cortical"], r["f_rms_cancellous"]] for r in rows])
    dt = np.array([[r["dT_cortical"], r["dT_cancellous"]] for r in rows])
    assert f.min() < 27.0 - 15 and f.max() > 27.0 + 15
    assert dt.min() < 30.0 - 20 and dt.max() > 30.0 + 20
    # cortical alone also crosses both thresholds
    assert f[:, 0].min() < 27 < f[:, 0].max() and dt[:, 0].min() < 30 < dt[:, 0].max()
    # cortical harder and hotter than cancellous at every setting
    assert np.all(f[:, 0] > 1.8 * f[:, 1]) and np.all(dt[:, 0] > 1.8 * dt[:, 1])
    assert rows[0]["over_force_cortical"] == (rows[0]["f_rms_cortical"] > F_MAX_N)
    assert "over_force_cortical" not in characterise("rib-01")[0]  # no limit given, no flag


def test_steady_rise_is_history_free_and_layer_dependent():
    p = np.array([20.0, 20.0])
    r = thermal.steady_rise_k(p, np.array([3.0, 3.0]), np.array([CORTICAL, CANCELLOUS]))
    assert r[0] > r[1] > 0


def test_twin_report_writes_png(tmp_path, capsys):
    from acq.twin_report import twin_report

    out = tmp_path / "grid.png"
    rows = twin_report(out, seed=0)
    assert len(rows) == 60 and out.stat().st_size > 10_000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "F cort" in printed and "rib-01" in printed
