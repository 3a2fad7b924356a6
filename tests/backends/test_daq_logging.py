"""DAQmx's built-in TDMS logging (``in_stream.configure_logging``) through the stock nidaqmx client against
the twin NI-9220 server: the file the server writes is read back with nptdms and checked against what
``task.read`` returned and against ``SineSource`` at the device sample indices the samples belong to."""

import time
from datetime import timezone

import hightime
import nidaqmx
import numpy as np
import pytest
from nidaqmx.constants import AcquisitionType, LoggingMode, LoggingOperation
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.errors import DaqError

from acq.devices.twins.daq_logging import timestamp_ns
from acq.devices.twins.daq_server import LSB_V, SineSource

nptdms = pytest.importorskip("nptdms")
TdmsFile = nptdms.TdmsFile

DEV = "cDAQ1Mod1"
FS = 10_000.0


def _want(first, n, ai):
    return SineSource.expected((first + np.arange(n)) / FS, ai)


def _continuous(task, phys=f"{DEV}/ai0:2", **kw):
    task.ai_channels.add_ai_voltage_chan(phys, name_to_assign_to_channel="F", **kw)
    # a 10 s buffer: a test process held off by the busy machine for a second or two does not overflow it
    task.timing.cfg_samp_clk_timing(FS, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=int(10 * FS))


def _hightime_ns(ts) -> int:
    d = ts - hightime.datetime(1970, 1, 1, tzinfo=timezone.utc)
    return (d.days * 86400 + d.seconds) * 10**9 + d.microseconds * 1000 + d.femtoseconds // 10**6


def test_log_and_read_logs_the_samples_read_in_daqmx_layout(sine_server, session, tmp_path, server_task):
    path = tmp_path / "cut.tdms"
    with nidaqmx.Task(grpc_options=session) as task:
        _continuous(task)
        task.in_stream.configure_logging(path, LoggingMode.LOG_AND_READ, group_name="cut 7",
                                         operation=LoggingOperation.CREATE_OR_REPLACE)
        ins = task.in_stream
        assert (ins.logging_file_path, ins.logging_mode, ins.logging_tdms_group_name, ins.logging_tdms_operation,
                ins.logging_samps_per_file) == (path, LoggingMode.LOG_AND_READ, "cut 7",
                                                LoggingOperation.CREATE_OR_REPLACE, 0)
        task.start()
        srv_task = server_task(sine_server)
        first, t_first = srv_task.idx_start, sine_server.sample_time_ns(srv_task, srv_task.idx_start)
        t_client = _hightime_ns(task.timing.first_samp_timestamp_val)
        blocks = [np.array(task.read(number_of_samples_per_channel=1000))]
        assert len(TdmsFile.read(path)["cut 7"]["F0"]) == 1000  # logged as read, not at the stop
        blocks.append(np.array(task.read(number_of_samples_per_channel=2000)))
        task.in_stream.channels_to_read = task.ai_channels["F1"]
        one = task.read(number_of_samples_per_channel=500)  # every channel of the task is still logged
        task.stop()
    read = np.concatenate(blocks, axis=1)
    f = TdmsFile.read(path, raw_timestamps=True)
    assert f.properties["name"] == "cut" and [g.name for g in f.groups()] == ["cut 7"]
    chans = f["cut 7"].channels()
    assert [c.name for c in chans] == ["F0", "F1", "F2"]
    np.testing.assert_array_equal(chans[1][3000:], one)
    for ai, c in enumerate(chans):
        assert c.data_type.__name__ == "Int16"
        np.testing.assert_array_equal(c[:3000], read[ai])
        np.testing.assert_array_equal(c.read_data(scaled=True), _want(first, 3500, ai))
        np.testing.assert_array_equal(c.read_data(scaled=False), np.rint(_want(first, 3500, ai) / LSB_V))
        p = c.properties
        assert p["NI_ChannelName"] == f"F{ai}" and p["unit_string"] == "Volts" and p["wf_samples"] == 3500
        assert p["wf_increment"] == 1 / FS and p["wf_start_offset"] == 0.0
        assert timestamp_ns(p["wf_start_time"]) == t_first == t_client
    assert (tmp_path / "cut.tdms_index").exists()
    assert TdmsFile.read(path)["cut 7"]["F0"].properties["wf_start_time"] == np.datetime64(t_first // 1000, "us")


def test_log_mode_logs_in_blocks_as_acquired_and_refuses_reads(sine_server, session, tmp_path, server_task):
    path = tmp_path / "log.tdms"
    with nidaqmx.Task("logger", grpc_options=session) as task:
        _continuous(task, f"{DEV}/ai3:4")
        task.in_stream.configure_logging(path, LoggingMode.LOG, operation=LoggingOperation.CREATE)
        task.in_stream.logging_file_write_size = 500
        task.start()
        first = server_task(sine_server).idx_start
        seen, t_end = [], time.monotonic() + 3.0
        while (not seen or seen[-1] < 1500) and time.monotonic() < t_end:
            seen.append(len(TdmsFile.read(path)["logger"]["F0"]))
            time.sleep(0.02)
        with pytest.raises(DaqError) as err:
            task.read(number_of_samples_per_channel=10)
        assert err.value.error_code == DAQmxErrors.READ_NOT_SUPPORTED_FOR_LOGGING_MODE == -201301
        acquired = task.in_stream.total_samp_per_chan_acquired
        task.stop()
    assert seen[-1] >= 1500 and all(n % 500 == 0 for n in seen)  # whole blocks while it runs
    chans = TdmsFile.read(path)["logger"].channels()  # group named as the task
    n = len(chans[0])
    assert n >= acquired and chans[0].properties["wf_samples"] == n
    for ai, c in zip((3, 4), chans):
        np.testing.assert_array_equal(c[:], _want(first, n, ai))


def test_log_mode_of_a_finite_task_logs_every_sample(sine_server, session, tmp_path, server_task):
    path = tmp_path / "finite.tdms"
    with nidaqmx.Task(grpc_options=session) as task:
        task.ai_channels.add_ai_voltage_chan(f"{DEV}/ai5")
        task.timing.cfg_samp_clk_timing(FS, sample_mode=AcquisitionType.FINITE, samps_per_chan=1234)
        task.in_stream.configure_logging(str(path), LoggingMode.LOG, group_name="g")
        task.start()
        first = server_task(sine_server).idx_start
        task.wait_until_done(timeout=5.0)
    (c,) = TdmsFile.read(path)["g"].channels()
    np.testing.assert_array_equal(c[:], _want(first, 1234, 5))


def test_open_or_create_appends_a_group_numbered_as_daqmx_does(sine_server, session, tmp_path, server_task):
    path = tmp_path / "runs.tdms"
    got, firsts = [], []
    for _ in range(3):
        with nidaqmx.Task(grpc_options=session) as task:
            _continuous(task, f"{DEV}/ai0")
            task.in_stream.configure_logging(path, group_name="run", operation=LoggingOperation.OPEN_OR_CREATE)
            task.start()
            firsts.append(server_task(sine_server).idx_start)
            got.append(task.read(number_of_samples_per_channel=200 + len(got)))
    f = TdmsFile.read(path, raw_timestamps=True)
    assert [g.name for g in f.groups()] == ["run", "run #1", "run #2"] and f.properties["name"] == "runs"
    starts = []
    for g, block, first in zip(f.groups(), got, firsts):
        (c,) = g.channels()
        np.testing.assert_array_equal(c[:], block)
        np.testing.assert_array_equal(c[:], _want(first, len(block), 0))
        starts.append(timestamp_ns(c.properties["wf_start_time"]))
    assert starts == sorted(starts) and len(set(starts)) == 3


def test_create_on_an_existing_file_and_open_on_a_missing_one_answer_daqmx_errors(session, tmp_path):
    path = tmp_path / "exists.tdms"
    path.write_bytes(b"not yours")
    for file, op, code in ((path, LoggingOperation.CREATE, DAQmxErrors.GENERIC_FILE_IO),
                           (tmp_path / "missing.tdms", LoggingOperation.OPEN, DAQmxErrors.TDMS_NOT_FOUND),
                           (tmp_path / "no_dir" / "x.tdms", LoggingOperation.CREATE, DAQmxErrors.FILE_PATH_INVALID)):
        with nidaqmx.Task(grpc_options=session) as task:
            _continuous(task, f"{DEV}/ai0")
            task.in_stream.configure_logging(file, LoggingMode.LOG_AND_READ, operation=op)
            with pytest.raises(DaqError) as err:
                task.start()
            assert err.value.error_code == code
            assert task.is_task_done()  # the task stays stopped
    assert path.read_bytes() == b"not yours" and not (tmp_path / "missing.tdms").exists()


def test_logging_needs_a_sample_clock_and_does_not_span_files(session, tmp_path):
    with nidaqmx.Task(grpc_options=session) as task:
        task.ai_channels.add_ai_voltage_chan(f"{DEV}/ai0")
        task.in_stream.configure_logging(tmp_path / "x.tdms", LoggingMode.LOG_AND_READ)
        with pytest.raises(DaqError) as err:
            task.read()
        assert err.value.error_code == DAQmxErrors.LOGGING_MODE_NOT_SUPPORTED_NON_BUFFERED
        with pytest.raises(DaqError):
            task.in_stream.logging_samps_per_file = 1000
        del task.in_stream.logging_mode
        assert task.in_stream.logging_mode == LoggingMode.OFF and task.read() == SineSource.expected(
            np.zeros(1), 0)[0]


def test_start_new_file_goes_on_logging_in_the_next_file(sine_server, session, tmp_path, server_task):
    a, b = tmp_path / "a.tdms", tmp_path / "b.tdms"
    with nidaqmx.Task(grpc_options=session) as task:
        _continuous(task, f"{DEV}/ai2")
        task.in_stream.configure_logging(a, LoggingMode.LOG_AND_READ, group_name="g")
        task.start()
        srv_task = server_task(sine_server)
        first = srv_task.idx_start
        x = task.read(number_of_samples_per_channel=300)
        task.in_stream.start_new_file(b)
        assert task.in_stream.logging_file_path == b
        y = task.read(number_of_samples_per_channel=400)
        t_b = sine_server.sample_time_ns(srv_task, first + 300)
    ca, cb = TdmsFile.read(a)["g"]["F"], TdmsFile.read(b, raw_timestamps=True)["g"]["F"]
    np.testing.assert_array_equal(ca[:], x)
    np.testing.assert_array_equal(cb[:], y)
    np.testing.assert_array_equal(cb[:], _want(first + 300, 400, 2))
    assert timestamp_ns(cb.properties["wf_start_time"]) == t_b
