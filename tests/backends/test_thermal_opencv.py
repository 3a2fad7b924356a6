"""The OpenCV thermal camera reading recorded raw frames (made from twin output) through cv2.VideoCapture."""

import time

import cv2  # noqa: E402
import numpy as np
import pytest

from acq.clock import WallClock  # noqa: E402
from acq.devices.base import DeviceError  # noqa: E402
from acq.devices.thermal_opencv import LAYOUTS, OpenCVThermalCamera, decode_frame, encode_p2_frame  # noqa: E402


@pytest.fixture(scope="module")
def twin_frames():
    from twin import LineProtocol, TwinPlant, TwinRig, specimen_from_id

    plant = TwinPlant(specimen_from_id("rib-01"), seed=3, rig=TwinRig())
    raw = plant.advance_to(0.25, controller=LineProtocol(v_f=3.0, n=20000, a_p=1.0)).ir_raw
    assert raw.shape[1:] == (192, 256) and raw.dtype == np.uint16 and len(raw) >= 5
    return raw


def _play(tmp_path, frames, layout, fps=100.0):
    for i, f in enumerate(frames):
        assert cv2.imwrite(str(tmp_path / f"f_{i:04d}.png"), f)
    cam = OpenCVThermalCamera(str(tmp_path / "f_%04d.png"), layout=layout, fps=fps, latency_s=0.05)
    cam.connect()
    cam.start(WallClock())
    out = []
    with pytest.raises(DeviceError, match="stream stopped"):  # the recording ends like an unplugged camera
        for _ in range(400):
            out += cam.read()
            time.sleep(0.01)
    cam.stop()
    cam.close()
    return cam, out


def test_16bit_sequence_round_trips(tmp_path, twin_frames):
    cam, out = _play(tmp_path, twin_frames, "raw16")
    assert len(out) == len(twin_frames)
    for fr, raw in zip(out, twin_frames):
        np.testing.assert_array_equal(fr.raw, raw)
    assert [f.frame_index for f in out] == list(range(len(out)))
    assert all(b.t_ns > a.t_ns for a, b in zip(out, out[1:]))
    assert cam.describe()["layout"] == "raw16" and any(e[0] == "device_lost" for e in cam.counters.events)


def test_p2_split_yuyv_sequence_decodes_the_lower_half_and_counts_duplicates(tmp_path, twin_frames):
    split = [encode_p2_frame(r) for r in twin_frames]
    split.insert(2, split[1].copy())  # the camera repeated a frame
    cam, out = _play(tmp_path, split, "p2_yuyv")
    assert len(out) == len(twin_frames) and cam.duplicates == 1
    for fr, raw in zip(out, twin_frames):
        np.testing.assert_array_equal(fr.raw, raw)
    assert sum(e[0] == "duplicate" for e in cam.counters.events) == 1


def test_decode_accepts_v4l2_bytes_and_refuses_a_wrong_size(twin_frames):
    words = encode_p2_frame(twin_frames[0])
    as_bytes = words.view(np.uint8).reshape(384, 256, 2)  # what V4L2 hands over with RGB conversion off
    np.testing.assert_array_equal(decode_frame(as_bytes, LAYOUTS["p2_yuyv"]), twin_frames[0])
    np.testing.assert_array_equal(decode_frame(as_bytes.reshape(1, -1), LAYOUTS["p2_yuyv"]), twin_frames[0])
    with pytest.raises(ValueError, match="p2_yuyv"):
        decode_frame(as_bytes[:200], LAYOUTS["p2_yuyv"])


def test_missing_device_fails_naming_the_address(tmp_path):
    cam = OpenCVThermalCamera(str(tmp_path / "none_%04d.png"), layout="raw16")
    with pytest.raises(DeviceError, match="camera.address"):
        cam.connect()
