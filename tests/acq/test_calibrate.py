"""Specimen files and ``acq twin-calibrate``: the fit recovers the constants twin sessions were recorded with.

Six 6 s sessions of the ideal twin (different feeds, speeds, depths, transects and seeds) are recorded
with a specimen file of randomly drawn constants; ``acq twin-calibrate`` must recover each within 5 %, and
the twin recorded with the file it writes must reproduce two held-out sessions' F_rms and dT at R^2 >= 0.9.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from acq.calibrate.data import load_trace
from acq.calibrate.draws import random_specimen_file
from acq.calibrate.fit import r_squared
from acq.recorder import RecordConfig, record
from acq.specimen_file import SpecimenFile, SpecimenFileError
from tests.acq.conftest import run_acq

#: (v_f mm/s, n rpm, a_p mm) of the fitted sessions, then of the two held-out ones
ACTIONS = [(3.0, 20000, 1.0), (4.0, 15000, 1.4), (5.0, 25000, 0.7), (3.5, 30000, 1.2), (4.5, 18000, 0.9),
           (2.5, 22000, 1.5)]
HELD_OUT = [(4.0, 24000, 1.1), (3.0, 16000, 0.8)]
DURATION_S = 6.0


def _truth(seed: int = 7) -> SpecimenFile:
    return random_specimen_file(seed)


def _record(out, file, actions, first):
    paths = []
    for i, (v, n, a) in enumerate(actions, start=first):
        res = record(RecordConfig(out=out, specimen="rib-01", v_f=v, n=n, a_p=a, duration_s=DURATION_S, seed=i,
                                  transect=i, session_id=f"s{i}", twin_profile="ideal", specimen_file=file))
        assert res.error is None
        paths.append(res.path)
    return paths


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    root = tmp_path_factory.mktemp("calib")
    truth = _truth()
    truth.save(root / "truth.toml")
    paths = _record(root / "sessions", root / "truth.toml", ACTIONS, 0)
    proc = run_acq("twin-calibrate", *paths, "--out", root / "fit.toml")
    assert proc.returncode == 0, proc.stderr
    return {"root": root, "truth": truth, "paths": paths, "stdout": proc.stdout,
            "fit": tomllib.loads((root / "fit.toml").read_text())}


def test_specimen_file_round_trips_exactly(tmp_path):
    sf = _truth(3)
    back = SpecimenFile.load(sf.save(tmp_path / "s.toml", header="a comment"))
    assert back.specimen == sf.specimen and back.twin == sf.twin and back.specimen_id == "rib-01"
    spec = back.specimen_for(transect=None)
    assert spec.hardness_cortical == sf.specimen["hardness_cortical"]
    assert back.plant_constants().thermal.tau_slow_s == sf.twin["tau_slow_s"]
    assert back.plant_constants().force_noise_n == tuple(sf.twin["force_noise_n"])


def test_a_bad_specimen_file_names_every_bad_key_and_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[specimen]\nid = "rib-01"\nhardnes_cortical = 1.0\nporosity = "x"\n[twin]\ntau_slow_s = -1\n'
                   '[extra]\n')
    with pytest.raises(SpecimenFileError, match="extra"):
        SpecimenFile.load(bad)
    bad.write_text('[specimen]\nid = "rib-01"\nhardnes_cortical = 1.0\nporosity = "x"\n[twin]\ntau_slow_s = -1\n')
    with pytest.raises(SpecimenFileError) as exc:
        SpecimenFile.load(bad)
    for key in ("specimen.hardnes_cortical", "specimen.porosity", "twin.tau_slow_s"):
        assert key in str(exc.value)
    proc = run_acq("record", "--specimen-file", bad, "--duration", "0.5", "--out", tmp_path / "s", "--quiet")
    assert proc.returncode == 2
    assert proc.stderr.count("error:") == 1 and "twin.tau_slow_s" in proc.stderr
    good = _truth().save(tmp_path / "good.toml")
    proc = run_acq("record", "--specimen", "rib-02", "--specimen-file", good, "--duration", "0.5",
                   "--out", tmp_path / "s", "--quiet")
    assert proc.returncode == 2 and "give --specimen rib-01" in proc.stderr


def test_the_runtime_twin_takes_the_specimen_file(tmp_path):
    from runtime.config import TrialConfig
    from runtime.trial import closed_loop_rig

    sf = _truth(5)
    cfg = TrialConfig(policy=tmp_path, observer=tmp_path, out=tmp_path, specimen="rib-01",
                      specimen_file=sf.save(tmp_path / "s.toml"))
    plant = closed_loop_rig(cfg, seed=0, transect=2).plant
    assert plant.constants.thermal.gain_k_per_w == sf.twin["thermal_gain_k_per_w"]
    assert plant.spec.hardness_cortical == SpecimenFile.load(tmp_path / "s.toml").specimen_for(2).hardness_cortical


def test_twin_calibrate_recovers_every_constant_within_5_percent(calibrated):
    truth, fit = calibrated["truth"], calibrated["fit"]
    errors = {k: fit["specimen"][k] / v - 1 for k, v in truth.specimen.items()}
    errors.update({k: fit["twin"][k] / v - 1 for k, v in truth.twin.items() if k != "force_noise_n"})
    errors.update({f"force_noise_{c}": a / b - 1 for c, a, b in zip("xyz", fit["twin"]["force_noise_n"],
                                                                     truth.twin["force_noise_n"])})
    worst = max(errors, key=lambda k: abs(errors[k]))
    assert abs(errors[worst]) < 0.05, errors
    out = calibrated["stdout"]
    assert "hardness_cancellous" in out and "95 % interval" in out and "R^2 force" in out
    assert "0 labels taken as the burr left the bone left out" in out  # 6 s cuts end inside the bone
    assert (calibrated["root"] / "fit.png").stat().st_size > 10_000


def test_the_calibrated_twin_reproduces_held_out_sessions(calibrated):
    root = calibrated["root"]
    measured = _record(root / "held-out", root / "truth.toml", HELD_OUT, 10)
    twin = _record(root / "replayed", root / "fit.toml", HELD_OUT, 10)
    for a, b in zip(measured, twin):
        ta, tb = load_trace(a), load_trace(b)
        assert r_squared(ta.f_rms, tb.f_rms) >= 0.9
        t_common = np.intersect1d(np.round(ta.label_tick, 3), np.round(tb.label_tick, 3))
        assert len(t_common) > 40
        da = ta.dT[np.isin(np.round(ta.label_tick, 3), t_common)]
        db = tb.dT[np.isin(np.round(tb.label_tick, 3), t_common)]
        assert r_squared(da, db) >= 0.9


def test_labels_taken_while_the_burr_leaves_the_bone_are_left_out():
    from acq.calibrate.data import TICK_S, _leaving

    ticks = np.arange(1000)
    tip = np.c_[ticks * 4.0 * TICK_S, np.zeros(1000), np.zeros(1000)]  # 4 mm/s along x
    starts = np.arange(0, 990, 5)
    win_ticks = np.c_[starts, starts + 10]
    f_win = np.where((win_ticks[:, 1] > 200) & (win_ticks[:, 1] <= 700), 15.0, 0.02)  # the cut ends at tick 700
    labels = np.arange(0, 1000, 4.0)
    out = _leaving(labels, f_win, win_ticks, tip, radius_mm=2.0, cutting_force_n=1.0)
    # 2 mm at 4 mm/s = 0.5 s = 50 ticks either side of the end
    assert np.array_equal(labels[out], labels[(labels >= 650) & (labels <= 750)])


def test_a_hold_before_the_exit_does_not_stretch_what_is_left_out():
    from acq.calibrate.data import TICK_S, _leaving

    x = np.r_[np.arange(650) * 4.0 * TICK_S, np.full(350, 649 * 4.0 * TICK_S)]  # 4 mm/s, held from tick 650
    tip = np.c_[x, np.zeros(1000), np.zeros(1000)]
    starts = np.arange(0, 990, 5)
    win_ticks = np.c_[starts, starts + 10]
    f_win = np.where((win_ticks[:, 1] > 200) & (win_ticks[:, 1] <= 700), 15.0, 0.02)
    labels = np.arange(0, 1000, 4.0)
    out = _leaving(labels, f_win, win_ticks, tip, radius_mm=2.0, cutting_force_n=1.0)
    assert np.array_equal(labels[out], labels[(labels >= 650) & (labels <= 750)])  # the feed of the cut, 4 mm/s
