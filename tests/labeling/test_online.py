"""The online labeller, frame by frame, agrees with the offline labeller on a recorded twin cut."""

import numpy as np
import pytest

from labeling import label_session
from labeling.labels import FLAG_OK, force_envelope, saline_temp_c
from labeling.online import OnlineLabeller
from schemas import open_session


def _axis(quat):
    x, y, z, w = quat
    return -np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


@pytest.mark.parametrize("name", ["cut-a", "cut-b"])
def test_online_labels_equal_the_offline_ones_where_both_label(rib_cuts, name):
    s = open_session(rib_cuts / name)
    offline = label_session(s).frames
    cam = s.manifest.devices["thermal_camera"]
    lab = OnlineLabeller(cam["calibration"], cam["width"], cam["height"], saline_temp_c(s.manifest.rig or {}))
    robot = s.robot.sort("t_ns")
    rt, tip = robot["t_ns"].to_numpy(), robot.select(["x", "y", "z"]).to_numpy()
    quat = robot.select(["qx", "qy", "qz", "qw"]).to_numpy()
    env_t, env = force_envelope(s.force["t_ns"].to_numpy(), s.force.select(["fx", "fy", "fz"]).to_numpy())
    level = max(1.0, 5 * np.median(env[: max(1, len(env) // 20)]))
    acts = s.actions().sort("t_ns")
    first_cut = env_t[np.argmax(env > level)]
    online = []
    for t, raw in s.iter_ir_frames():
        # the pose at the frame's time, interpolated as the offline labeller does (the nearest robot sample
        # can put a pixel on the other side of the region's edge)
        tip_t = np.array([np.interp(t, rt, tip[:, j]) for j in range(3)])
        quat_t = np.array([np.interp(t, rt, quat[:, j]) for j in range(4)])
        cutting = bool(np.interp(t, env_t, (env > level).astype(float)) > 0.5)
        path = tip[(rt >= first_cut) & (rt <= t)]
        travel = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum() * 1e3) if len(path) > 1 else 0.0
        a_p = float(acts["a_p"].to_numpy()[max(0, np.searchsorted(acts["t_ns"].to_numpy(), t, "right") - 1)])
        online.append(lab.label(int(t), raw, tip_t, _axis(quat_t), a_p, cutting, travel))
    ok_on = np.array([o.ok for o in online])
    ok_off = offline["label_ok"].to_numpy()
    both = ok_on & ok_off
    assert both.sum() > 0.25 * len(online)
    rise_on = np.array([o.rise_c for o in online])
    np.testing.assert_allclose(rise_on[both], offline["rise_k"].to_numpy()[both], atol=1e-9)
    assert np.all(np.isnan(rise_on[~ok_on]))
    # after the cut began, the flags decided from the past agree with the offline ones on almost every frame
    after = [i for i, o in enumerate(online) if o.t_ns > first_cut]
    flags_off = offline["label_flag"].to_list()
    agree = np.mean([online[i].flag == flags_off[i] for i in after])
    assert agree > 0.97
    assert lab.n_ok == ok_on.sum() and lab.baseline_c is not None
    assert all(o.flag != FLAG_OK for o in online[:5])  # before the cut: no label
