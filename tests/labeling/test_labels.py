import numpy as np
import polars as pl
import pytest

from labeling import LabelConfig, SessionLabels, label_session, labels_at
from labeling.labels import _flag_jumps
from schemas import open_session


@pytest.fixture(scope="module")
def labelled(rib_cuts):
    out = {}
    for name in ("cut-a", "cut-b"):
        s = open_session(rib_cuts / name)
        lab = label_session(s)
        exp = s.truth_ir["exposure_t_ns"].to_numpy()
        truth = np.interp(exp, s.truth["t_ns"].to_numpy(), s.truth["dT"].to_numpy())
        true_latency = float(np.median(s.truth_ir["t_ns"].to_numpy() - exp)) / 1e9
        out[name] = (s, lab, truth, s.truth_ir["occluded"].to_numpy(), true_latency)
    return out


@pytest.mark.parametrize("name", ["cut-a", "cut-b"])
def test_labels_match_the_twin_truth(labelled, name):
    _, lab, truth, occluded, _ = labelled[name]
    ok = lab.frames["label_ok"].to_numpy()
    err = lab.frames["dT_label"].to_numpy()[ok] - truth[ok]
    assert ok.sum() > 0.3 * len(ok)
    assert np.mean(np.abs(err)) <= 0.5
    assert truth[ok].max() > 5.0  # the labelled frames include the heated cut, not just ambient


@pytest.mark.parametrize("name", ["cut-a", "cut-b"])
def test_no_label_on_an_occluded_frame(labelled, name):
    _, lab, _, occluded, _ = labelled[name]
    ok = lab.frames["label_ok"].to_numpy()
    assert occluded.any()  # the twin did splash saline during this cut
    assert not np.any(ok & occluded)
    assert np.all(np.isnan(lab.frames["dT_label"].to_numpy()[~ok]))


@pytest.mark.parametrize("name", ["cut-a", "cut-b"])
def test_latency_estimate_within_one_frame(labelled, name):
    s, lab, _, _, true_latency = labelled[name]
    frame_s = 1.0 / s.manifest.devices["thermal_camera"]["fps"]
    assert abs(lab.latency_s - true_latency) <= frame_s
    shift = lab.frames["t_ns_recorded"].to_numpy() - lab.frames["t_ns"].to_numpy()
    assert np.all(shift == round(lab.latency_s * 1e9))


def _labels(times_s, values, ok=None):
    t = (np.asarray(times_s) * 1e9).astype(np.int64)
    ok = np.ones(len(t), bool) if ok is None else np.asarray(ok)
    frames = pl.DataFrame({"t_ns": t, "t_ns_recorded": t, "rise_k": values,
                           "dT_label": np.where(ok, values, np.nan), "label_ok": ok,
                           "label_flag": np.where(ok, "ok", "occluded")})
    return SessionLabels(frames, 0.0, 22.0)


def test_labels_at_never_looks_past_the_window_end():
    lab = _labels([0.00, 0.04, 0.08], [1.0, 2.0, 3.0])
    t = (np.array([-0.01, 0.0, 0.039, 0.04, 0.079, 0.2]) * 1e9).astype(np.int64)
    dT, ok, flag = labels_at(lab, t)
    assert flag.tolist() == ["no_frame", "ok", "ok", "ok", "ok", "stale"]
    assert dT[1:5].tolist() == [1.0, 1.0, 2.0, 2.0]
    assert not ok[0] and not ok[-1] and np.isnan(dT[-1])


def test_labels_at_carries_the_frame_flag():
    lab = _labels([0.0, 0.04], [1.0, 2.0], ok=[True, False])
    dT, ok, flag = labels_at(lab, np.array([int(0.05e9)]))
    assert flag.tolist() == ["occluded"] and not ok[0] and np.isnan(dT[0])


def test_jump_flag_catches_a_drop_no_cooling_makes():
    t = (np.arange(6) * 0.04e9).astype(np.int64)
    rise = np.array([20.0, 20.2, 3.0, 3.1, 19.9, 19.8])
    flag = np.array(["ok"] * 6, dtype=object)
    _flag_jumps(t, rise, flag, LabelConfig())
    assert flag.tolist() == ["ok", "ok", "jump", "jump", "ok", "ok"]
