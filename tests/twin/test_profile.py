"""Twin profiles: the ideal plant is today's plant bit for bit, and each lab nuisance acts as documented.

Each nuisance test runs the plant with only that nuisance on against the ideal plant with the same seed:
the two share every other random draw, so their difference is the nuisance alone. Runs are short
(2.6-3 s of plant time).
"""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from twin import PROFILES, LineProtocol, TwinPlant, TwinProfile, TwinRig, cutting, specimen_from_id, thermal
from twin.ir import apparent_k, surface_from_apparent_k

RIG = TwinRig()
IDEAL = TwinProfile.ideal()
REAL = TwinProfile.realistic()


def _run(profile, seed=5, spec_id="rib-01", t_end=2.6, rig=RIG, tool_wear_mm3=0.0, v_f=5.0):
    plant = TwinPlant(specimen_from_id(spec_id), seed=seed, rig=rig, profile=profile, tool_wear_mm3=tool_wear_mm3)
    proto = LineProtocol(v_f=v_f, n=20_000, a_p=1.0, pre_cut_s=0.4, settle_s=0.1)
    return plant, plant.advance_to(t_end, controller=proto)


def _air(profile, seed=5, t_end=3.0, n_rpm=20_000.0):
    """The spindle running (or not) with the tip parked in air: no cut."""
    plant = TwinPlant(specimen_from_id("rib-01"), seed=seed, rig=RIG, profile=profile)
    if n_rpm:
        plant.command_spindle(n_rpm)
    return plant, plant.advance_to(t_end)


def _phys(block):
    return block.daq_volts.astype(np.float64) / RIG.channel_scale()


# ---- ideal = the plant before profiles ---------------------------------------------------------------
_FIELDS = ["daq_volts", "ir_raw", "ir_t_s", "ir_occluded", "q", "q_cmd", "tcp_pos", "n_meas", "dT", "layer",
           "hardness", "depth_mm", "cutting", "robot_t_s", "spindle_t_s", "force_mean_n"]
#: Per field of the blocks of three cuts: (size, sum, sum of |x|, sum of x^2) of the plant before profiles
#: existed (commit 1f52f62), with three changes of the physics since, in both profiles: the cutting zone's
#: heating settles over a travel, not a time (``twin.thermal.ThermalLag``), the hardness is that of the
#: mix of layers the ball's leading half engages (``twin.response.engaged_layer_share``), and the frames
#: and the truth stamped at a tick's start show the rise there, not the one its power leads to at its end
#: (``TwinPlant._physics``; ``ir_raw`` and ``dT`` moved, nothing else). Until 2026-12 they
#: were SHA-256 digests of the bytes, which another CPU breaks: numpy's vector code rounds a last bit
#: differently on an AVX2 machine than on an AVX-512 one, and the recursions carry it on. These sums were
#: recorded (``python tests/twin/test_profile.py --record``) from the code that had matched the digests,
#: and are compared to 1e-7: a changed constant or equation moves them by far more, a last bit (or an IR
#: count rounded the other way) by far less.
REFERENCE = Path(__file__).with_name("ideal_plant_reference.json")
CUTS = {"rib-01 seed 5 5.0 mm/s irrigated": ("rib-01", 5, 5.0, True),
        "rib-02 seed 1 3.0 mm/s irrigated": ("rib-02", 1, 3.0, True),
        "rib-03 seed 2 4.0 mm/s dry": ("rib-03", 2, 4.0, False)}


def _summary(block) -> dict[str, list[float]]:
    out = {}
    for name in _FIELDS:
        a = np.asarray(getattr(block, name), dtype=np.float64).ravel()
        out[name] = [float(a.size), float(a.sum()), float(np.abs(a).sum()), float(np.dot(a, a))]
    return out


def _cut(key, profile):
    spec_id, seed, v_f, irrigated = CUTS[key]
    rig = TwinRig() if irrigated else TwinRig(irrigation=False)
    n, a_p = (20_000, 1.0) if irrigated else (25_000, 1.5)
    plant = TwinPlant(specimen_from_id(spec_id), seed=seed, rig=rig, profile=profile)
    return plant.advance_to(2.6, controller=LineProtocol(v_f=v_f, n=n, a_p=a_p, pre_cut_s=0.4, settle_s=0.1))


def _matches(summary, reference) -> list[str]:
    """The fields whose statistics differ from the reference's by more than 1e-7 (relative)."""
    return [k for k, ref in reference.items() if not np.allclose(summary[k], ref, rtol=1e-7, atol=1e-9)]


@pytest.mark.parametrize("key", list(CUTS))
def test_ideal_profile_is_the_plant_before_profiles(key):
    reference = json.loads(REFERENCE.read_text())[key]
    block = _cut(key, IDEAL)
    assert block.cutting.sum() > 100
    assert _matches(_summary(block), reference) == []
    # and the realistic plant is a different one
    assert {"daq_volts", "ir_raw", "dT", "n_meas"} <= set(_matches(_summary(_cut(key, REAL)), reference))


def test_every_switch_gates_its_nuisance():
    """The realistic parameters with every switch off give the ideal plant exactly."""
    _, a = _run(IDEAL, t_end=1.8)
    _, b = _run(REAL.with_only(), t_end=1.8)
    for name in _FIELDS + ["irrigation_flow_ml_min", "n_actual"]:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


# ---- the profile object --------------------------------------------------------------------------
def test_profile_constructors_names_and_manifest_dict():
    switches = ("burr_wear", "irrigation_variation", "force_drift", "acoustic_background", "spindle_droop",
                "emissivity_uncertainty")
    assert PROFILES == ("realistic", "ideal", "realistic-lap-heat")
    assert all(getattr(REAL, s) for s in switches) and not any(getattr(IDEAL, s) for s in switches)
    assert not REAL.lap_heat and not IDEAL.lap_heat  # physics of its own profile (tests/twin/test_lap_heat.py)
    assert TwinProfile.from_name("realistic") == REAL and TwinProfile.from_name("ideal") == IDEAL
    with pytest.raises(ValueError, match="realistic, ideal, realistic-lap-heat") as e:
        TwinProfile.from_name("lab")
    assert "'lab'" in str(e.value)
    d = json.loads(json.dumps(REAL.to_dict()))
    assert d["name"] == "realistic" and d["burr_wear"] is True and d["emissivity_range"] == [0.90, 0.98]
    with pytest.raises(ValueError, match="wear_gain"):
        TwinProfile("x", wear_gain=-0.1)
    with pytest.raises(ValueError, match="emissivity_range"):
        TwinProfile("x", emissivity_range=(0.99, 0.9))
    with pytest.raises(ValueError, match="switch"):
        REAL.with_only("wear")
    with pytest.raises((AttributeError, TypeError)):
        REAL.burr_wear = False  # frozen


def test_plant_defaults_to_realistic_and_checks_its_arguments():
    spec = specimen_from_id("rib-01")
    plant = TwinPlant(spec, seed=0)
    assert plant.profile == REAL and plant.tool_removed_mm3 == 0.0
    assert TwinPlant(spec, seed=0, tool_wear_mm3=250.0).tool_removed_mm3 == 250.0
    with pytest.raises(ValueError, match="tool_wear_mm3"):
        TwinPlant(spec, seed=0, tool_wear_mm3=-1.0)
    with pytest.raises(ValueError, match="profile"):
        TwinPlant(spec, seed=0, profile="realistic")
    with pytest.raises(ValueError, match="irrigation_flow_ml_min"):
        TwinRig(irrigation_flow_ml_min=0.0)


def test_realistic_run_is_chunk_invariant_in_its_state_too():
    plant_a, _ = _run(REAL, t_end=2.6)
    plant_b = TwinPlant(specimen_from_id("rib-01"), seed=5, rig=RIG, profile=REAL)
    proto = LineProtocol(v_f=5.0, n=20_000, a_p=1.0, pre_cut_s=0.4, settle_s=0.1)
    for t in (0.37, 0.9, 0.9, 1.51, 2.02, 2.6):
        plant_b.advance_to(t, controller=proto)
    assert plant_a.tool_removed_mm3 == plant_b.tool_removed_mm3 > 5.0
    assert plant_a.nuisance.dyn_temp_k == plant_b.nuisance.dyn_temp_k > 0.0


# ---- 1. burr wear --------------------------------------------------------------------------------
def test_burr_wear_raises_force_and_heat_with_the_volume_removed():
    prof = REAL.with_only("burr_wear")
    _, ideal = _run(IDEAL)
    new_plant, new = _run(prof, tool_wear_mm3=0.0)
    worn_plant, worn = _run(prof, tool_wear_mm3=3000.0)
    on = ideal.cutting & (np.linalg.norm(ideal.force_mean_n, axis=1) > 0)
    f0, f_new, f_worn = (np.linalg.norm(b.force_mean_n, axis=1)[on] for b in (ideal, new, worn))
    # documented factor 1 + 0.30 (1 - exp(-V / 1500 mm^3)); V = 3000 mm^3: +25.9 %
    expect = 1 + REAL.wear_gain * (1 - math.exp(-3000.0 / REAL.wear_scale_mm3))
    np.testing.assert_allclose(f_worn / f0, expect, rtol=2e-3)
    heated = on & (ideal.dT > 0)
    np.testing.assert_allclose(worn.dT[heated] / ideal.dT[heated], expect, rtol=2e-3)
    # a new burr starts sharp and dulls by the volume of this one cut (~13 mm^3: +0.3 %)
    r_new = f_new / f0
    assert 1.0 <= r_new[0] < 1.001 and 1.001 < r_new[-1] < 1.005 and np.all(np.diff(r_new) > -1e-12)
    # the removed volume: MRR dt over the cutting ticks, about slot area x feed x cutting time
    removed = new_plant.tool_removed_mm3
    assert worn_plant.tool_removed_mm3 == pytest.approx(3000.0 + removed)
    approx = float(cutting.slot_area_mm2(1.0)) * 5.0 * 0.01 * on.sum()
    assert 0.75 * approx < removed < 1.05 * approx


# ---- 2. irrigation flow --------------------------------------------------------------------------
def test_irrigation_attenuation_saturates_with_flow():
    c = thermal.irrigation_attenuation
    q_nom, c_nom = RIG.irrigation_flow_ml_min, RIG.irrigation_attenuation
    assert q_nom == thermal.IRR_REF_FLOW_ML_MIN == 20.0
    assert c(q_nom, c_nom) == c_nom == 0.35 and c(0.0, c_nom) == 1.0 and thermal.rig_attenuation(RIG) == 0.35
    assert thermal.rig_attenuation(TwinRig(irrigation=False)) == 1.0
    assert thermal.rig_attenuation(TwinRig(irrigation_flow_ml_min=40.0)) == pytest.approx(1 - 0.712, abs=0.005)
    q = np.array([0.5, 1.6, 5.0, 10.0, 20.0, 40.0, 80.0])
    red = 1 - c(q, c_nom)
    assert np.all(np.diff(red) > 0)
    assert 0.10 < red[1] < 0.15                   # the low end of the published range (~11 %)
    assert 0.70 < red[-1] < 0.75                  # the high end (> 70 %)
    assert red[-1] - red[4] < 0.08                # above a moderate flow, little more
    assert red[4] - red[1] > 0.5


def test_irrigation_flow_varies_between_and_within_sessions_and_sets_the_rise():
    prof = REAL.with_only("irrigation_variation")
    means, ratios = [], []
    _, ideal = _run(IDEAL, seed=1)
    on = ideal.cutting & (ideal.dT > 1.0)
    for seed in (1, 2):
        plant, b = _run(prof, seed=seed)
        flow = b.irrigation_flow_ml_min
        means.append(flow.mean())
        assert np.ptp(flow) > 0.01 * flow.mean()                        # varies within the session
        step = np.abs(np.diff(np.log(flow)))
        assert step.max() < 0.02 and np.ptp(np.log(flow)) > 5 * np.median(step)   # slowly
        if seed == 1:
            c = thermal.irrigation_attenuation(flow, RIG.irrigation_attenuation)
            ratio = b.dT[on] / ideal.dT[on]
            # the rise is a lagged mix of past inputs: its ratio lies within the attenuation's range
            assert c.min() / 0.35 - 1e-9 <= ratio.min() and ratio.max() <= c.max() / 0.35 + 1e-9
            ratios.append(ratio.mean())
    assert abs(means[0] / means[1] - 1) > 0.1                            # session means differ
    assert abs(ratios[0] - 1) > 0.02
    # dry stays dry: attenuation 1, no flow
    dry = TwinRig(irrigation=False)
    _, a = _run(prof, rig=dry, t_end=1.8)
    _, b = _run(IDEAL, rig=dry, t_end=1.8)
    assert np.array_equal(a.dT, b.dT) and not a.irrigation_flow_ml_min.any()


# ---- 3. dynamometer offset and thermal drift -----------------------------------------------------
def test_force_offset_is_there_from_t0_and_a_tare_leaves_the_thermal_drift():
    prof = REAL.with_only("force_drift")
    plant, on = _air(prof)
    _, off = _air(IDEAL)
    d = (_phys(on) - _phys(off))[:, :6]
    win = d.reshape(-1, 5120, 6).mean(axis=1)  # 0.1 s windows
    off_draw = plant.nuisance.force_offset
    assert np.all(np.abs(off_draw[:3]) <= 0.30) and np.abs(off_draw[:3]).max() > 0.1
    assert np.all(np.abs(win[0] - off_draw) < np.repeat([3e-3, 3e-4], 3))
    # tare: the mean of the first 0.2 s, as the suite does before the cut
    tared = d - d[:10240].mean(axis=0)
    late = tared[-5120:].mean(axis=0)
    theta = plant.nuisance.dyn_temp_k
    # the dynamometer warms towards 3 K with tau 60 s: about 0.13 K after 3 s at 20 krpm
    assert 0.10 < theta < 3.0 * (1 - math.exp(-3.0 / 60.0))
    sens = plant.nuisance.thermal_sens
    c = int(np.argmax(np.abs(sens[:3])))
    assert abs(sens[c]) > 0.03
    assert late[c] == pytest.approx(sens[c] * theta, rel=0.15)
    assert abs(late[c]) > 3 * abs(tared[5120:10240, c].mean())           # grows with running time


# ---- 4. acoustic background ----------------------------------------------------------------------
def _spl_db(p):
    return 20 * np.log10(np.sqrt(np.mean(np.square(p), axis=-1)) / 20e-6)


def test_acoustic_background_is_loud_low_frequency_and_slowly_varying():
    _, on = _air(REAL.with_only("acoustic_background"), n_rpm=0.0)
    _, off = _air(IDEAL, n_rpm=0.0)
    p_on, p_off = _phys(on)[:, 6], _phys(off)[:, 6]
    assert _spl_db(p_off) < 50                                          # quiet lab, spindle off
    level = _spl_db(p_on.reshape(-1, 25600))                            # 0.5 s windows
    assert abs(level.mean() - REAL.background_spl_db) < 3 * REAL.background_level_sd_db
    assert np.ptp(level) > 1.0 and np.abs(np.diff(level)).max() < 3.0  # varies, slowly
    spec = np.abs(np.fft.rfft(p_on - p_off)) ** 2
    f = np.fft.rfftfreq(p_on.size, 1 / RIG.daq_fs_hz)
    assert spec[f < 1000].sum() / spec.sum() > 0.5                     # white noise would give 4 %


# ---- 5. spindle droop ----------------------------------------------------------------------------
def test_spindle_droop_under_the_previous_torque_feeds_back_into_the_cut():
    _, ideal = _run(IDEAL)
    _, on = _run(REAL.with_only("spindle_droop"))
    droop = ideal.n_actual - on.n_actual                                 # ideal: the ramped speed
    f_on = np.linalg.norm(on.force_mean_n, axis=1)
    torque = f_on / math.sqrt(cutting.RATIO_FEED**2 + cutting.RATIO_CROSS**2 + cutting.RATIO_AXIAL**2) \
        * cutting.effective_radius_mm(on.depth_mm) * 1e-3
    # 200 rpm per N cm of the previous tick's torque
    np.testing.assert_allclose(droop[1:], REAL.droop_rpm_per_n_cm * 100 * torque[:-1], rtol=1e-6, atol=1e-6)
    cut = ideal.cutting & (np.linalg.norm(ideal.force_mean_n, axis=1) > 0)
    assert 100 < droop[cut].max() < 1000                                 # a few hundred rpm under ~2 N cm
    ratio = f_on[cut] / np.linalg.norm(ideal.force_mean_n, axis=1)[cut]
    expect = (on.n_actual[cut] / ideal.n_actual[cut]) ** -(1 - cutting.M_C)
    np.testing.assert_allclose(ratio, expect, rtol=1e-9)                  # slower cutter: more force
    assert ratio.max() > 1.005
    # the spindle reports the speed it turns at
    assert np.abs(on.n_meas - on.n_actual).max() < 50


# ---- 6. emissivity -------------------------------------------------------------------------------
def test_true_emissivity_differs_per_session_and_biases_the_decoded_temperature():
    prof = REAL.with_only("emissivity_uncertainty")
    eps = [TwinPlant(specimen_from_id("rib-01"), seed=s, profile=prof).ir.emissivity for s in range(6)]
    assert all(0.90 <= e <= 0.98 for e in eps) and np.ptp(eps) > 0.02
    plant, on = _run(prof, seed=1)  # seed 1 draws 0.904
    _, off = _run(IDEAL, seed=1)
    e_true, e_lab, tr = plant.ir.emissivity, RIG.ir_emissivity, RIG.ir_reflected_temp_k
    assert abs(e_true - e_lab) > 0.01 and plant.rig.to_dict()["camera_calibration"]["emissivity"] == e_lab
    roi = plant.ir.roi
    dec_on = surface_from_apparent_k(on.ir_raw.reshape(len(on.ir_raw), -1)[:, roi] / 64.0, e_lab, tr)
    dec_off = surface_from_apparent_k(off.ir_raw.reshape(len(off.ir_raw), -1)[:, roi] / 64.0, e_lab, tr)
    hot = dec_off.max(axis=1) > RIG.ambient_temp_c + 273.15 + 5
    assert hot.sum() > 5
    t_true = dec_off.max(axis=1)[hot]                                     # ideal: decodes to the truth
    predicted = surface_from_apparent_k(apparent_k(t_true, e_true, tr), e_lab, tr)
    np.testing.assert_allclose(dec_on.max(axis=1)[hot], predicted, atol=0.1)
    bias = dec_on.max(axis=1)[hot] - t_true
    assert np.all(np.sign(bias) == np.sign(e_true - e_lab)) and np.abs(bias).min() > 0.1


# ---- the twin rig of acq passes the profile through ----------------------------------------------
def test_acq_twin_rig_passes_profile_and_wear_and_describes_them():
    from acq.devices.twin import TwinRig as AcqTwinRig
    from acq.rig import TwinOptions

    rig = AcqTwinRig("rib-01", seed=2, options=TwinOptions(transect=3, profile="ideal", tool_wear_mm3=120.0))
    assert rig.plant.profile == IDEAL and rig.plant.tool_removed_mm3 == 120.0
    d = rig.describe()
    assert d["profile"] == IDEAL.to_dict() and d["tool_wear_mm3"] == 120.0 and d["specimen"]["transect"] == 3
    json.dumps(d)
    assert AcqTwinRig("rib-01", seed=2).describe()["profile"]["name"] == "realistic"


if __name__ == "__main__" and sys.argv[1:] == ["--record"]:
    REFERENCE.write_text(json.dumps({k: _summary(_cut(k, IDEAL)) for k in CUTS}, indent=1) + "\n")
    print(f"wrote {REFERENCE}")
