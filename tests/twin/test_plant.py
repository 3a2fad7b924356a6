"""TwinPlant behaviour on a full rib line cut and on chunked runs."""

import numpy as np
import pytest
from scipy.signal import periodogram

from twin import LineProtocol, TwinPlant, TwinProfile, TwinRig, specimen_from_id
from twin.ir import surface_from_apparent_k

from .conftest import physical

RIG = TwinRig()
IDEAL = TwinProfile.ideal()


def _run(spec_id, seed, chunks, t_end=2.6, profile=IDEAL, **kw):
    plant = TwinPlant(specimen_from_id(spec_id), seed=seed, rig=RIG, profile=profile)
    proto = LineProtocol(v_f=kw.get("v_f", 5.0), n=20_000, a_p=1.0, pre_cut_s=0.4, settle_s=0.1)
    blocks = [plant.advance_to(t, controller=proto) for t in list(chunks) + [t_end]]
    return blocks


def _cat(blocks, name):
    return np.concatenate([getattr(b, name) for b in blocks])


FIELDS = ["daq_volts", "ir_raw", "ir_t_s", "q", "q_cmd", "tcp_pos", "n_meas", "dT", "layer", "hardness",
          "depth_mm", "cutting", "robot_t_s", "irrigation_flow_ml_min", "n_actual"]


@pytest.mark.parametrize("profile", ["ideal", "realistic", "realistic-lap-heat"])
def test_chunking_is_bit_identical(profile):
    rng = np.random.default_rng(1)
    cuts = np.sort(rng.uniform(0, 2.6, 9)).round(3)
    cuts = np.sort(np.r_[cuts, cuts[3], cuts[6], cuts[6]])  # repeated times: calls that advance no tick
    prof = TwinProfile.from_name(profile)
    one = _run("rib-01", 5, [], profile=prof)
    many = _run("rib-01", 5, cuts, profile=prof)
    assert _cat(many, "cutting").any()
    for name in FIELDS:
        a, b = _cat(one, name), _cat(many, name)
        assert a.shape == b.shape and np.array_equal(a, b), name
    assert many[0].daq_first_index == 0
    idx = np.cumsum([0] + [b.daq_volts.shape[0] for b in many[:-1]])
    assert [b.daq_first_index for b in many] == idx.tolist()


def test_the_groove_heat_only_adds_to_the_rise_and_a_line_never_meets_it():
    """The lap-heat profile is realistic plus the groove's residual field in dT (the IR frames render
    from dT): on a rib line, which never comes back, every other stream, the IR frames included, is the
    same bit for bit and dT differs by less than 1e-9 K."""
    real = _run("rib-01", 5, [], profile=TwinProfile.realistic())
    lap = _run("rib-01", 5, [], profile=TwinProfile.from_name("realistic-lap-heat"))
    assert _cat(lap, "cutting").any()
    for name in FIELDS:
        a, b = _cat(real, name), _cat(lap, name)
        if name == "dT":
            continue
        assert np.array_equal(a, b), name
    d = _cat(lap, "dT") - _cat(real, "dT")
    assert d.min() >= 0.0 and d.max() < 1e-9


def test_deferred_physics_is_bit_identical_and_the_robot_comes_every_tick():
    """A closed loop reads the robot every tick and the sensors in blocks: advance_kinematics_to, then
    flush_physics every 5 ticks, gives advance_to's output, and the robot read-out before the physics."""
    prof = TwinProfile.realistic()
    one = _run("rib-01", 5, [], profile=prof)[0]
    plant = TwinPlant(specimen_from_id("rib-01"), seed=5, rig=RIG, profile=prof)
    proto = LineProtocol(v_f=5.0, n=20_000, a_p=1.0, pre_cut_s=0.4, settle_s=0.1)
    robots, blocks = [], []
    for k in range(1, 261):
        r = plant.advance_kinematics_to(k * plant.dt, controller=proto)
        assert len(r.robot_t_s) == 1 and plant.tick == k
        robots.append(r)
        if k % 5 == 0 or k == 260:
            blocks.append(plant.flush_physics())
            assert len(blocks[-1].truth_t_s) == 5
    assert len(plant.flush_physics().truth_t_s) == 0  # nothing left: an empty block
    assert _cat(blocks, "cutting").any()
    for name in FIELDS:
        assert np.array_equal(_cat(blocks, name), getattr(one, name)), name
    for name in ("robot_t_s", "q", "q_cmd", "tcp_pos", "tcp_quat", "tcp_pos_cmd"):
        assert np.array_equal(_cat(robots, name), getattr(one, name)), name
    # advance_to after deferred ticks delivers them first
    plant = TwinPlant(specimen_from_id("rib-01"), seed=5, rig=RIG, profile=prof)
    proto = LineProtocol(v_f=5.0, n=20_000, a_p=1.0, pre_cut_s=0.4, settle_s=0.1)
    plant.advance_kinematics_to(1.23, controller=proto)
    rest = plant.advance_to(2.6, controller=proto)
    assert np.array_equal(rest.daq_volts, one.daq_volts) and np.array_equal(rest.dT, one.dT)


def test_seed_determinism_and_difference():
    a, b, c = _run("rib-02", 1, [], 1.2)[0], _run("rib-02", 1, [], 1.2)[0], _run("rib-02", 2, [], 1.2)[0]
    assert np.array_equal(a.daq_volts, b.daq_volts) and np.array_equal(a.ir_raw, b.ir_raw)
    assert not np.array_equal(a.daq_volts, c.daq_volts) and not np.array_equal(a.ir_raw, c.ir_raw)


def test_a_session_does_not_depend_on_what_ran_before_it_in_the_process():
    """The protocol's IK knot cache must only save time: a run alone equals the same run after a run
    at another depth (whose knots would otherwise seed this one's)."""
    from twin import protocols

    def run(a_p):
        plant = TwinPlant(specimen_from_id("rib-03"), seed=4, rig=RIG, profile=IDEAL)
        proto = LineProtocol(v_f=5.0, n=20_000, a_p=a_p, pre_cut_s=0.4, settle_s=0.1)
        return plant.advance_to(1.5, controller=proto)

    protocols._KNOTS.clear()
    alone = run(0.6)
    protocols._KNOTS.clear()
    run(1.45)  # other knots first
    after = run(0.6)
    for name in ("q_cmd", "daq_volts", "dT"):
        assert np.array_equal(getattr(alone, name), getattr(after, name)), name


def test_quantisation_grid_and_clipping():
    from twin.sensors import quantise
    v = quantise(np.array([-25.0, -10.0, 0.1234, 9.99999, 12.0]), RIG.lsb_v)
    assert v[0] == -10.0 and v[-1] == 10.0 - RIG.lsb_v and v[-2] == 10.0 - RIG.lsb_v


def test_block_streams(line_run):
    b, plant = line_run["block"], line_run["plant"]
    n_ticks = b.truth_t_s.size
    assert b.daq_volts.shape == (n_ticks * 512, 7) and b.q.shape == (n_ticks, 7)
    codes = b.daq_volts.astype(np.float64) / RIG.lsb_v
    assert np.array_equal(codes, np.round(codes)) and np.abs(b.daq_volts).max() <= 10.0
    assert b.ir_raw.dtype == np.uint16 and b.ir_raw.shape[1:] == (192, 256)
    np.testing.assert_allclose(b.ir_t_s - b.ir_exposure_t_s, RIG.ir_latency_s)
    assert b.ir_t_s.max() <= plant.t_s + 1e-9
    assert set(np.unique(b.layer)) == {0, 1, 2}
    assert b.tcp_quat.shape == (n_ticks, 4) and b.n_meas[-1] > 19_000


def test_cortical_harder_hotter_and_force_matches_characterise(line_run):
    b = line_run["block"]
    fmag = np.linalg.norm(b.force_mean_n, axis=1)
    cort, canc = (b.layer == 1) & (b.depth_mm > 0.9), (b.layer == 2) & (b.depth_mm > 0.9)
    assert b.hardness[cort].mean() > 2 * b.hardness[canc].mean()
    assert fmag[cort].mean() > 2 * fmag[canc].mean()
    # heat: the late part of the first cortical layer vs the cancellous core after it settled
    assert b.dT[cort][:150].max() > b.dT[canc][-100:].mean()
    # F_rms over 100 ms windows of dequantised force in the cancellous core vs characterise
    from twin import characterise
    row = [r for r in characterise(line_run["spec"]) if (r["v_f"], r["n"], r["a_p"]) == (3.0, 20000.0, 1.0)][0]
    f = physical(b, RIG)[:, :3].reshape(-1, 512, 3)[canc]
    f_rms = np.sqrt(np.mean(np.sum(f**2, axis=2)))
    assert abs(f_rms / row["f_rms_cancellous"] - 1) < 0.15


def _entropy(x):
    _, p = periodogram(x, fs=RIG.daq_fs_hz)
    p = p / p.sum()
    p = p[p > 0]
    return float(-(p * np.log2(p)).sum() / np.log2(len(_)))


def test_spectral_entropy_differs_between_layers(line_run):
    b = line_run["block"]
    p = physical(b, RIG)[:, 6]
    audio = p[: p.size // 5120 * 5120].reshape(-1, 5120)  # 100 ms windows
    lay = b.layer[: audio.shape[0] * 10].reshape(-1, 10)
    ent = {k: [_entropy(w) for w, lw in zip(audio, lay) if np.all(lw == k)] for k in (1, 2)}
    assert len(ent[1]) >= 3 and len(ent[2]) >= 20
    assert np.mean(ent[2]) - np.mean(ent[1]) > 0.1


def test_ir_reproduces_surface_temperature(line_run):
    b, plant = line_run["block"], line_run["plant"]
    rig = RIG
    surf = surface_from_apparent_k(b.ir_raw.astype(np.float64) / 64, rig.ir_emissivity, rig.ir_reflected_temp_k)
    surf_c = surf - 273.15
    pre = surf_c[:20].reshape(20, -1)
    assert abs(np.median(pre) - rig.ambient_temp_c) < 0.02
    netd = 1.4826 * np.median(np.abs(pre - np.median(pre)))
    assert 0.035 < netd < 0.07
    k_tick = np.round(b.ir_exposure_t_s / rig.tick_s).astype(int)
    roi = plant.ir.roi
    checked = 0
    x_bone_mm = (b.tcp_pos[:, 0] - plant.origin_m[0]) * 1e3
    for i, k in enumerate(k_tick):
        # the freshly exposed surface (EXPOSE_MM behind the tip) must lie on the bone
        if b.cutting[k] and not b.ir_occluded[i] and b.dT[k] > 3 and 4.0 < x_bone_mm[k] < line_run["spec"].rib_width_mm - 2.0:
            hot = np.sort(surf_c[i].reshape(-1)[roi])[-3:].mean() - rig.ambient_temp_c
            assert abs(hot - b.dT[k]) < 0.2 + 0.03 * b.dT[k], (i, hot, b.dT[k])
            checked += 1
    assert checked > 50
    assert b.ir_occluded.any()


def test_tool_tip_follows_line_with_lag_and_jitter(line_run):
    b = line_run["block"]
    on = b.truth_t_s > 1.5
    err = (b.tcp_pos_cmd - b.tcp_pos)[on]
    assert np.abs(err[:, 1]).max() < 2e-5 and np.abs(b.tcp_pos[on, 2] - b.tcp_pos[on, 2].mean()).max() < 2e-5
    lag_m = err[:, 0].mean()
    assert 0.5 * 3e-3 * RIG.robot_lag_s < lag_m < 2 * 3e-3 * RIG.robot_lag_s
    assert err[:, 0].std() > 1e-7
    assert np.std(np.diff(b.robot_t_s)) > 1e-5


def test_bad_arguments():
    with pytest.raises(ValueError, match="seed"):
        TwinPlant(specimen_from_id("rib-01"), seed=-1)
    plant = TwinPlant(specimen_from_id("rib-01"), seed=0)
    with pytest.raises(ValueError, match="n_rpm"):
        plant.command_spindle(1e6)
    with pytest.raises(ValueError, match="v_f"):
        LineProtocol(v_f=20.0)


def test_skull_contours_and_cut():
    plant = TwinPlant(specimen_from_id("skull-e"), seed=0, profile=IDEAL)
    phi = np.linspace(0, 2 * np.pi, 50)
    ro, zo, ri, zi = plant.geo.contours(phi)
    assert np.all(zo > zi) and np.all(ri < ro) and np.ptp(zo - zi) > 0.2
    # plunge 1 mm into the outer table at phi = 0: cortical, with a depth
    rho = plant.spec.crani_radius_mm
    plant = TwinPlant(plant.spec, seed=0, q0=plant.ik(np.array([rho, 0.0, float(zo[0]) + 0.5])), profile=IDEAL)
    plant.command_joints(plant.ik(np.array([rho, 0.0, float(zo[0]) - 0.8])))
    plant.command_spindle(20_000)
    blk = plant.advance_to(3.0)
    assert blk.ir_occluded.mean() > 0.6
    assert blk.layer[-1] == 1 and 0.6 < blk.depth_mm[-1] < 1.1
    assert blk.cutting[-1] and np.all(blk.dT >= 0)



def test_the_rise_stamped_at_a_tick_has_none_of_that_ticks_heat():
    """A tick's cutting power heats the surface over the tick, so the rise stamped at its start (truth and
    frames alike) is the one after the tick before: the thermal lag's output one tick later, 0 at first."""
    plant = TwinPlant(specimen_from_id("rib-01"), seed=3, rig=RIG, profile=IDEAL)
    lag_out, step = [], plant.thermal.step

    def recorded_step(*args, **kwargs):
        lag_out.append(step(*args, **kwargs))
        return lag_out[-1]

    plant.thermal.step = recorded_step
    proto = LineProtocol(v_f=3.0, n=20_000, a_p=1.0, pre_cut_s=0.4, settle_s=0.1)
    blocks = [plant.advance_to(t, controller=proto) for t in (1.3, 2.0, 3.2)]  # split: carried across calls
    d_t, lag = _cat(blocks, "dT"), np.concatenate(lag_out)
    assert lag.max() > 1.0 and d_t.shape == lag.shape
    np.testing.assert_array_equal(d_t, np.r_[0.0, lag[:-1]])
