"""The NI-DAQmx backend against the twin NI-9220 served behind the real gRPC protocol."""

import time

import numpy as np
import pytest

from acq.clock import WallClock
from acq.devices.base import DeviceError
from acq.devices.daq_nidaqmx import NidaqmxDaq
from acq.devices.twins.daq_server import LSB_V, SineSource, TwinDaqServer


def _collect(daq, seconds, during=None):
    blocks, t_end = [], time.monotonic() + seconds
    while time.monotonic() < t_end:
        time.sleep(0.02)
        blocks += daq.read()
        if during:
            during(blocks)
    return blocks


def _check_sine(daq, blocks):
    """Every sample equals the test tone at its own timestamp t_first + i / fs (to the ADC's code)."""
    for b in blocks:
        t_s = (b.first_index + np.arange(len(b.codes))) / daq.fs_hz
        for j, ch in enumerate(daq.channels):
            ai = int(ch.physical_channel.rsplit("ai", 1)[1])
            want = np.rint(SineSource.expected(t_s, ai) / LSB_V)
            assert np.max(np.abs(b.codes[:, j] - want)) <= 1, (b.first_index, ch.name)


def test_stock_client_streams_contiguous_blocks_at_their_timestamps(sine_server, channels):
    daq = NidaqmxDaq(channels, fs_hz=51200, address=sine_server.address, block_s=0.05, buffer_s=1.0)
    daq.connect()
    daq.start(WallClock())
    blocks = _collect(daq, 0.5)
    daq.stop()
    blocks += daq.read()
    daq.close()
    n = sum(len(b.codes) for b in blocks)
    assert n >= 0.3 * 51200 and all(len(b.codes) == 2560 for b in blocks)
    assert [b.first_index for b in blocks] == [i * 2560 for i in range(len(blocks))]
    assert daq.counters.gaps == 0 and daq.stats["timestamps"] == "device"
    assert abs(daq.t_first_ns - time.time_ns()) < 5e9
    _check_sine(daq, blocks)
    for rpc in ("CreateTask", "CreateAIVoltageChan", "CfgSampClkTiming", "SetBufferAttributeUInt32", "StartTask",
                "GetTimingAttributeTimestamp", "ReadAnalogF64", "StopTask", "ClearTask"):
        assert sine_server.calls[rpc] >= 1, rpc
    assert sine_server.calls["CreateAIVoltageChan"] == 7


def test_injected_overflow_is_a_counted_gap_and_later_timestamps_stay_right(sine_server, channels):
    daq = NidaqmxDaq(channels, fs_hz=51200, address=sine_server.address, block_s=0.05, buffer_s=1.0)
    daq.connect()
    daq.start(WallClock())

    def inject(blocks):
        if len(blocks) >= 3 and not sine_server.overflows and not sine_server.overflow_requested.is_set():
            time.sleep(0.03)  # samples pile up while the read is refused: they are lost
            sine_server.inject_overflow()

    blocks = _collect(daq, 0.6, inject)
    daq.stop()
    daq.close()
    assert sine_server.overflows == 1 and daq.counters.gaps == 1
    (gap,) = [e for e in daq.counters.events if e[0] == "gap"]
    assert gap[2]["reason"] == "buffer_overflow" and gap[2]["daqmx_error"] == -200279
    assert gap[2]["lost_samples"] > 0
    firsts = [b.first_index for b in blocks]
    jumps = [(a, b) for a, b, blk in zip(firsts, firsts[1:], blocks) if b != a + len(blk.codes)]
    assert len(jumps) == 1 and jumps[0][1] == gap[2]["resume_index"]
    assert firsts.index(jumps[0][1]) < len(blocks) - 1  # data continued after the gap
    _check_sine(daq, blocks)


def test_unplugged_server_stops_the_stream_with_an_event_and_an_error(channels):
    srv = TwinDaqServer(source="twin", lifetime_s=20).start()
    daq = NidaqmxDaq(channels, fs_hz=51200, address=srv.address, block_s=0.05, buffer_s=1.0, timeout_s=0.5)
    daq.connect()
    daq.start(WallClock())
    got = _collect(daq, 0.3)
    assert got and np.abs(np.concatenate([b.codes for b in got])).max() > 0
    srv.stop()
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="daq cDAQ1Mod1 at 127.0.0.1:.*stream stopped"):
        while time.monotonic() - t0 < 5:
            daq.read()
            time.sleep(0.02)
    assert time.monotonic() - t0 < 3
    assert any(e[0] == "device_lost" for e in daq.counters.events)
    daq.stop()
    daq.close()


def test_address_that_does_not_answer_fails_fast(channels):
    daq = NidaqmxDaq(channels, fs_hz=51200, address="127.0.0.1:1", connect_timeout_s=1.0)
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="daq.address"):
        daq.connect()
    assert time.monotonic() - t0 < 3


def test_unknown_module_is_refused_naming_the_channel_key(sine_server, channels):
    daq = NidaqmxDaq(channels, fs_hz=51200, address=sine_server.address, device="cDAQ1Mod2")
    with pytest.raises(DeviceError, match=r"daq.channels\[0\].physical: 'cDAQ1Mod2/ai0'"):
        daq.connect()


def test_rate_above_the_ni9220_is_refused(sine_server, channels):
    daq = NidaqmxDaq(channels, fs_hz=200_000, address=sine_server.address)
    with pytest.raises(DeviceError, match="daq.fs_hz"):
        daq.connect()
