"""The ADS spindle backend against pyads' AdsTestServer holding the twin's PLC variables."""

import time

import pytest
from pyads.testserver import AdsTestServer  # noqa: E402

from acq.clock import WallClock  # noqa: E402
from acq.devices.base import DeviceError  # noqa: E402
from acq.devices.spindle_ads import AdsSpindle  # noqa: E402
from acq.devices.twins.spindle_plc import TwinSpindlePlc, wait_listening  # noqa: E402

pytestmark = pytest.mark.xdist_group("ads")  # the ADS test server listens on the fixed port 48898: one worker


@pytest.fixture(scope="module")
def plc():
    twin = TwinSpindlePlc(accel_rpm_s=40_000)
    srv = AdsTestServer(twin.handler, ip_address="127.0.0.1", port=48898, logging=False)
    srv.start()
    wait_listening("127.0.0.1", 48898)
    yield twin, srv
    srv.close()


def _spindle(**kw):
    return AdsSpindle(address="127.0.0.1", ams_net_id="127.0.0.1.1.1", ramp_rpm_s=50_000, rate_hz=50,
                      connect_timeout_s=1.0, **kw)


def test_ramped_command_and_batched_readback(plc):
    twin, srv = plc
    sp = _spindle()
    sp.connect()
    sp.start(WallClock())
    sp.set_speed(20_000)
    blocks, t_end = [], time.monotonic() + 0.7
    while time.monotonic() < t_end:
        blocks += sp.read()
        time.sleep(0.005)
    cmd = [float(b.n_cmd[0]) for b in blocks]
    meas = [float(b.n_meas[0]) for b in blocks]
    assert len(blocks) >= 20 and cmd[-1] == pytest.approx(20_000, abs=1)
    assert all(b - a <= 50_000 * 0.06 for a, b in zip(cmd, cmd[1:]))  # the ramp limit holds per poll
    assert 0 < meas[len(meas) // 4] < meas[-1] <= 20_000 + 1
    assert not any(bool(b.fault[0]) for b in blocks)
    sums = [r for r in srv.request_history if r.ams_header.data[:4] == (0xF080).to_bytes(4, "little")]
    assert sums, "reads must be batched ADS sum-reads"
    twin.set_fault()
    time.sleep(0.03)
    (b,) = sp.read()
    assert bool(b.fault[0]) and sp.counters.events[-1][0] == "spindle_fault"
    sp.close()


def test_speeds_outside_the_range_are_refused():
    sp = _spindle(n_min_rpm=15_000, n_max_rpm=30_000)
    with pytest.raises(ValueError, match="outside the spindle's range"):
        sp.set_speed(35_000)
    with pytest.raises(ValueError, match="n=1000"):
        sp.set_speed(1000)


def test_stopped_plc_stops_the_stream(plc):
    twin, srv = plc
    sp = _spindle()
    sp.connect()
    sp.start(WallClock())
    time.sleep(0.03)
    assert sp.read()
    srv.close()
    time.sleep(0.05)
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="spindle at 127.0.0.1.*stream stopped"):
        for _ in range(100):
            time.sleep(0.025)
            sp.read()
    assert time.monotonic() - t0 < 4 and sp.counters.events[-1][0] == "device_lost"
    sp.close()


def test_no_plc_fails_fast_naming_the_address():
    sp = _spindle()
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="spindle.address"):
        sp.connect()
    assert time.monotonic() - t0 < 3
