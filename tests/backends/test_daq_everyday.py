"""A lab's everyday nidaqmx calls, unchanged, through the stock client's gRPC session against the twin
NI-9220 server: values are checked against ``SineSource`` at the device sample indices they belong to."""

import threading
import time
from datetime import datetime

import grpc
import nidaqmx
import numpy as np
import pytest
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc
from nidaqmx.constants import READ_ALL_AVAILABLE, AcquisitionType, SampleTimingType
from nidaqmx.errors import DaqError
from nidaqmx.stream_readers import AnalogMultiChannelReader, AnalogSingleChannelReader
from nidaqmx.system import System

from acq.devices.twins.daq_server import LSB_V, SineSource, TwinDaqServer
from acq.devices.twins.daq_servicer import SERVICE

DEV = "cDAQ1Mod1"


def _want(first, n, fs, ai):
    """SineSource's values of input ``ai`` at device samples first .. first + n - 1."""
    return SineSource.expected((first + np.arange(n)) / fs, ai)


def _continuous(task, fs, phys=f"{DEV}/ai0:6", **kw):
    """A continuous task with a 10 s buffer (samps_per_chan sizes a continuous task's buffer, as in DAQmx),
    so a test process the busy 2-core machine holds off for a second or two does not overflow it; the
    automatic buffer (1-2 s) is what test_the_users_script_reads_7_channels_continuously uses."""
    task.ai_channels.add_ai_voltage_chan(phys, min_val=-10.0, max_val=10.0, **kw)
    task.timing.cfg_samp_clk_timing(fs, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=int(10 * fs))


def test_the_users_script_reads_7_channels_continuously(sine_server, session, server_task):
    with nidaqmx.Task(grpc_options=session) as task:
        task.ai_channels.add_ai_voltage_chan(f"{DEV}/ai0:6")
        task.timing.cfg_samp_clk_timing(51200, sample_mode=AcquisitionType.CONTINUOUS)
        task.start()
        first = server_task(sine_server).idx_start
        blocks = [task.read(number_of_samples_per_channel=5120) for _ in range(3)]
    for b, block in enumerate(blocks):
        assert len(block) == 7 and all(len(ch) == 5120 for ch in block)
        for ai in range(7):
            np.testing.assert_array_equal(block[ai], _want(first + b * 5120, 5120, 51200, ai))


def test_read_returns_the_shapes_nidaqmx_documents(sine_server, session, server_task):
    fs = 10_000
    with nidaqmx.Task(grpc_options=session) as task:
        _continuous(task, fs, f"{DEV}/ai1:3")
        task.start()
        pos = server_task(sine_server).idx_start
        many = task.read()  # N channels, one sample: a list of floats
        assert isinstance(many, list) and len(many) == 3 and all(isinstance(v, float) for v in many)
        assert many == [_want(pos, 1, fs, ai)[0] for ai in (1, 2, 3)]
        pos += 1
        block = task.read(number_of_samples_per_channel=1)  # N channels, samples set: a list of lists
        assert [len(ch) for ch in block] == [1, 1, 1]
        pos += 1
        task.in_stream.channels_to_read = task.ai_channels[f"{DEV}/ai2"]
        one = task.read()  # one channel, one sample: a scalar
        assert isinstance(one, float) and one == _want(pos, 1, fs, 2)[0]
        pos += 1
        series = task.read(number_of_samples_per_channel=40)  # one channel, samples set: a list
        assert isinstance(series, list) and series == _want(pos, 40, fs, 2).tolist()


def test_stream_readers_fill_their_arrays(sine_server, session, server_task):
    fs = 20_000
    with nidaqmx.Task(grpc_options=session) as task:
        _continuous(task, fs)
        task.start()
        pos = server_task(sine_server).idx_start
        data = np.zeros((7, 1000))
        assert AnalogMultiChannelReader(task.in_stream).read_many_sample(data, 1000, timeout=2.0) == 1000
        for ai in range(7):
            np.testing.assert_array_equal(data[ai], _want(pos, 1000, fs, ai))
        pos += 1000
        task.in_stream.channels_to_read = task.ai_channels[5]
        single = AnalogSingleChannelReader(task.in_stream)
        buf = np.zeros(256)
        assert single.read_many_sample(buf, 256) == 256
        np.testing.assert_array_equal(buf, _want(pos, 256, fs, 5))
        assert single.read_one_sample() == _want(pos + 256, 1, fs, 5)[0]


def test_in_stream_properties(sine_server, session, server_task):
    fs = 10_000
    with nidaqmx.Task(grpc_options=session) as task:
        _continuous(task, fs)
        assert task.in_stream.channels_to_read.channel_names == [f"{DEV}/ai{k}" for k in range(7)]
        task.in_stream.channels_to_read = task.ai_channels[f"{DEV}/ai4, {DEV}/ai1"]
        assert task.in_stream.channels_to_read.channel_names == [f"{DEV}/ai4", f"{DEV}/ai1"]
        assert task.in_stream.read_all_avail_samp is False
        task.start()
        pos = server_task(sine_server).idx_start
        time.sleep(0.1)
        avail = task.in_stream.avail_samp_per_chan
        assert 0.08 * fs <= avail <= 0.5 * fs
        got = task.read(READ_ALL_AVAILABLE)  # continuous: what is there, in the channels-to-read order
        assert len(got) == 2 and len(got[0]) >= avail
        np.testing.assert_array_equal(got[0], _want(pos, len(got[0]), fs, 4))
        np.testing.assert_array_equal(got[1], _want(pos, len(got[0]), fs, 1))
        del task.in_stream.channels_to_read
        assert len(task.in_stream.channels_to_read.channel_names) == 7


def test_read_all_available_of_a_finite_task(sine_server, session, server_task):
    fs = 1000
    with nidaqmx.Task(grpc_options=session) as task:
        task.ai_channels.add_ai_voltage_chan(f"{DEV}/ai3")
        task.timing.cfg_samp_clk_timing(fs, sample_mode=AcquisitionType.FINITE, samps_per_chan=400)
        task.in_stream.read_all_avail_samp = True
        assert task.in_stream.read_all_avail_samp is True
        task.start()
        t = server_task(sine_server)
        time.sleep(0.1)
        part = task.read(READ_ALL_AVAILABLE)  # what is there now, not the whole 400
        assert 50 <= len(part) < 400 and part == _want(t.idx_start, len(part), fs, 3).tolist()
        task.wait_until_done(timeout=2.0)
        assert task.is_task_done()
        rest = task.read(READ_ALL_AVAILABLE)
        assert len(part) + len(rest) == 400 and rest == _want(t.idx_start + len(part), len(rest), fs, 3).tolist()
        with pytest.raises(DaqError) as err:
            task.read(number_of_samples_per_channel=1, timeout=0.2)
        assert err.value.error_code == -200278


def test_finite_read_all_auto_starts_and_waits_for_every_sample(sine_server, session):
    with nidaqmx.Task(grpc_options=session) as task:
        task.ai_channels.add_ai_voltage_chan(f"{DEV}/ai0:1")
        task.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.FINITE, samps_per_chan=50)
        data = task.read(READ_ALL_AVAILABLE)
        assert [len(ch) for ch in data] == [50, 50]
        np.testing.assert_array_equal(data[1], _want(0, 50, 1000, 1))  # the first start is sample 0
        assert task.is_task_done()  # an implicit start ends with the read


def test_channel_and_timing_properties(sine_server, session):
    with nidaqmx.Task(grpc_options=session) as task:
        task.ai_channels.add_ai_voltage_chan(f"{DEV}/ai2")
        task.ai_channels.add_ai_voltage_chan(f"{DEV}/ai6", name_to_assign_to_channel="mic", min_val=-2.0,
                                             max_val=3.0)
        assert task.timing.samp_timing_type == SampleTimingType.ON_DEMAND
        a, mic = task.ai_channels[0], task.ai_channels[1]
        assert (a.name, a.physical_channel.name, a.ai_min, a.ai_max) == (f"{DEV}/ai2", f"{DEV}/ai2", -5.0, 5.0)
        assert (mic.name, mic.physical_channel.name, mic.ai_min, mic.ai_max) == ("mic", f"{DEV}/ai6", -2.0, 3.0)
        mic.ai_max = 4.0
        assert mic.ai_max == 4.0 and task.channel_names == [f"{DEV}/ai2", "mic"]
        task.timing.cfg_samp_clk_timing(25_600, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=3000)
        tm = task.timing
        assert (tm.samp_clk_rate, tm.samp_quant_samp_mode, tm.samp_quant_samp_per_chan, tm.samp_clk_src) == (
            25_600.0, AcquisitionType.CONTINUOUS, 3000, "")
        assert tm.samp_timing_type == SampleTimingType.SAMPLE_CLOCK and tm.samp_clk_max_rate == 100_000.0
        tm.samp_clk_rate = 12_800
        tm.samp_quant_samp_mode = AcquisitionType.FINITE
        assert (tm.samp_clk_rate, tm.samp_quant_samp_mode) == (12_800.0, AcquisitionType.FINITE)
        assert task.in_stream.input_buf_size == 3000


def test_on_demand_reads_are_the_next_samples(sine_server, session):
    with nidaqmx.Task(grpc_options=session) as task:
        task.ai_channels.add_ai_voltage_chan(f"{DEV}/ai5")
        first = task.read()
        more = task.read(number_of_samples_per_channel=8)
        assert first == _want(0, 1, 1000, 5)[0] and more == _want(1, 8, 1000, 5).tolist()
        raw = task.in_stream.read(number_of_samples_per_channel=4)
        assert raw.dtype == np.int16 and raw.tolist() == np.rint(_want(9, 4, 1000, 5) / LSB_V).tolist()


def test_read_waveform_carries_timing_and_channel(sine_server, session, server_task):
    with nidaqmx.Task(grpc_options=session) as task:
        task.ai_channels.add_ai_voltage_chan(f"{DEV}/ai4")
        task.timing.cfg_samp_clk_timing(2000.0, sample_mode=AcquisitionType.FINITE, samps_per_chan=64)
        wfm = task.read_waveform()
        np.testing.assert_array_equal(wfm.scaled_data, _want(0, 64, 2000, 4))
        assert wfm.channel_name == f"{DEV}/ai4" and wfm.units == "Volts"
        assert wfm.timing.sample_interval.total_seconds() == 0.0005
        t0 = wfm.timing.start_time
        t0_s = datetime(t0.year, t0.month, t0.day, t0.hour, t0.minute, t0.second, t0.microsecond, t0.tzinfo).timestamp()
        assert abs(t0_s - server_task(sine_server).t_origin_ns / 1e9) < 2e-6  # the first sample's device time


def test_system_devices_and_physical_channels(sine_server, session):
    system = System.remote(session)
    assert tuple(system.driver_version)[:2] == (23, 8)
    assert system.devices.device_names == [DEV]
    (dev,) = list(system.devices)
    assert dev.name == DEV and dev.product_type == "NI 9220"
    assert dev.ai_physical_chans.channel_names == [f"{DEV}/ai{k}" for k in range(16)]
    assert dev.ai_max_single_chan_rate == 100_000.0 and dev.compact_daq_chassis_device.name == "cDAQ1"
    with pytest.raises(DaqError) as err:
        _ = nidaqmx.system.Device("cDAQ1Mod9", grpc_options=session).product_type
    assert err.value.error_code == -200220


def test_every_n_samples_event_streams_and_reads_contiguous_blocks(sine_server, session, server_task):
    fs, n = 10_000, 1000
    got, done = [], threading.Event()
    with nidaqmx.Task(grpc_options=session) as task:
        _continuous(task, fs, f"{DEV}/ai3")

        def callback(task_handle, event_type, number_of_samples, callback_data):
            got.append(task.read(number_of_samples_per_channel=number_of_samples))
            if len(got) == 4:
                done.set()
            return 0

        task.register_every_n_samples_acquired_into_buffer_event(n, callback)
        with pytest.raises(DaqError) as err:
            task.register_every_n_samples_acquired_into_buffer_event(n, callback)
        assert err.value.error_code == -200966
        task.start()
        first = server_task(sine_server).idx_start
        assert done.wait(3.0)
        task.stop()
    blocks = got[:4]
    assert all(len(b) == n for b in blocks)
    np.testing.assert_array_equal(np.concatenate(blocks), _want(first, 4 * n, fs, 3))


def test_unsupported_calls_answer_a_daqmx_error_naming_the_call(sine_server, session):
    with nidaqmx.Task(grpc_options=session) as task:
        task.ai_channels.add_ai_voltage_chan(f"{DEV}/ai0")
        for call, rpc in ((lambda: task.ai_channels.add_ai_accel_chan(f"{DEV}/ai2"), "CreateAIAccelChan"),
                          (lambda: task.triggers.start_trigger.cfg_dig_edge_start_trig("/cDAQ1/PFI0"),
                           "CfgDigEdgeStartTrig"),
                          (lambda: task.ai_channels.add_ai_thrmcpl_chan(f"{DEV}/ai1"), "CreateAIThrmcplChan")):
            with pytest.raises(DaqError) as err:
                call()
            assert err.value.error_code == -209876
            assert str(err.value).startswith(f"RL-MACRO twin DAQ server: {rpc} is not supported")
        with pytest.raises(DaqError) as err:
            _ = task.timing.ai_conv_rate
        assert err.value.error_code == -200197 and "GetTimingAttributeDouble attribute 0x1848" in str(err.value)


def test_every_rpc_of_the_service_answers_with_a_daqmx_code(sine_server):
    """No call of the service descriptor is left to gRPC's bare UNIMPLEMENTED or UNKNOWN."""
    channel = grpc.insecure_channel(sine_server.address)
    stub = pb_grpc.NiDAQmxStub(channel)
    for m in SERVICE.methods:
        request = getattr(pb, m.input_type.name)()
        try:
            out = getattr(stub, m.name)(request, timeout=5)
            if m.server_streaming:
                list(out)
        except grpc.RpcError as e:
            codes = [v for k, v in e.trailing_metadata() or () if k == "ni-error"]
            assert e.code() != grpc.StatusCode.UNIMPLEMENTED and codes and int(codes[0]) < 0, (m.name, e.details())
            assert "Traceback" not in e.details() and "Exception calling application" not in e.details()
    channel.close()


def test_an_exception_in_the_server_is_a_daqmx_error_with_a_clear_message():
    class Broken:
        def volts(self, first, n, ai):
            raise ValueError("the source broke")

    with TwinDaqServer(source=lambda fs: Broken(), lifetime_s=20) as srv:
        with grpc.insecure_channel(srv.address) as channel:
            with nidaqmx.Task(grpc_options=nidaqmx.GrpcSessionOptions(channel, "")) as task:
                task.ai_channels.add_ai_voltage_chan(f"{DEV}/ai0")
                with pytest.raises(DaqError) as err:
                    task.read()
    assert err.value.error_code == -50150
    assert str(err.value).startswith("RL-MACRO twin DAQ server: internal error in ReadAnalogF64: ValueError: "
                                     "the source broke")


@pytest.mark.parametrize("fs", [1000, 2000, 12_800, 100_000])
def test_the_twin_plant_streams_at_any_rate(fs):
    """The twin plant synthesises only content below Nyquist at every rate (1 kS/s used to crash)."""
    with TwinDaqServer(source="twin", lifetime_s=30) as srv:
        with grpc.insecure_channel(srv.address) as channel:
            with nidaqmx.Task(grpc_options=nidaqmx.GrpcSessionOptions(channel, "")) as task:
                _continuous(task, fs)
                task.start()
                data = np.asarray(task.read(number_of_samples_per_channel=int(0.2 * fs)))
                assert task.timing.samp_clk_rate == fs
    assert data.shape == (7, int(0.2 * fs)) and np.isfinite(data).all() and np.abs(data).max() <= 10.0


def test_7_channels_at_51k2_stay_contiguous_through_task_read(sine_server, session, server_task):
    fs, n, seconds = 51_200, 5120, 2.5
    with nidaqmx.Task(grpc_options=session) as task:
        _continuous(task, fs)
        task.start()
        pos = server_task(sine_server).idx_start
        t_start = time.monotonic()
        t_end = t_start + seconds
        blocks = 0
        while time.monotonic() < t_end:
            block = np.asarray(task.read(number_of_samples_per_channel=n))
            for ai in (0, 3, 6):
                np.testing.assert_array_equal(block[ai], _want(pos, n, fs, ai))
            pos, blocks = pos + n, blocks + 1
        # the server acquired in real time: what was read plus what waits in its buffer (a client slowed by a
        # busy machine reads less, the acquisition does not fall behind)
        acquired = blocks * n + task.in_stream.avail_samp_per_chan
        elapsed = time.monotonic() - t_start
    assert blocks >= 0.5 * seconds * fs / n
    assert acquired >= 0.9 * elapsed * fs and sine_server.overflows == 0
