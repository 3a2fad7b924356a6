"""The twin's NI-9220 served behind the NI-DAQmx gRPC service (``nidaqmx_grpc.NiDAQmx``): a test twin,
imported by tests and ``acq twin-daq-server``, never by the ``nidaqmx`` backend.


The server implements the subset of the NI gRPC Device Server that a continuous analog-input task
needs, with the service stubs generated inside ``nidaqmx``: create task, add AI voltage channels,
sample-clock timing, input buffer size, start, read analog F64, stop, clear, and the attribute and
error-string calls the stock client makes on the way. The module appears as ``cDAQ1Mod1`` with
``ai0..ai15``; the twin's dynamometer is on ``ai0..ai5`` and its microphone on ``ai6``.

The sample clock is emulated on the wall clock: sample ``k`` of the device exists at
``t_origin + k / fs``; a start after a stop resumes on the same grid, so the first-sample timestamp of
every start places its samples exactly. Reads wait for their samples like the driver does; a read that
finds more unread samples than the input buffer holds gets DAQmx error -200279 until the task is
restarted, and ``inject_overflow()`` forces that condition for tests.
"""

from __future__ import annotations

import math
import re
import threading
from collections import Counter
from concurrent import futures
from dataclasses import dataclass, field

import grpc
import numpy as np
import session_pb2
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc
from nidaqmx.error_codes import DAQmxErrors

from schemas.rig import ADC_LSB_V, ADC_RANGE_V

from ...clock import WallClock

DEVICE_NAME = "cDAQ1Mod1"
N_AI = 16
RANGE_V = ADC_RANGE_V
LSB_V = ADC_LSB_V  # one code of the NI-9220's 16-bit +-10 V converter
MAX_FS_HZ = 100_000.0
DRIVER_VERSION = (23, 8, 0)

_ERRORS = {
    DAQmxErrors.SAMPLES_NO_LONGER_AVAILABLE: "Attempted to read samples that are no longer available: the "
                                             "input buffer overflowed (samples were overwritten).",
    DAQmxErrors.SAMPLES_NOT_YET_AVAILABLE: "Some or all of the samples requested have not yet been acquired "
                                           "(read timed out).",
    DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST: "Physical channel specified does not exist on this device.",
    DAQmxErrors.INVALID_ATTRIBUTE_VALUE: "Requested value is not a supported value for this property.",
    DAQmxErrors.INVALID_TASK: "Task specified is invalid or does not exist.",
}


class SineSource:
    """Deterministic test signal: channel ``ai<k>`` carries ``(9 - 0.5 k) sin(2 pi (50 + 37 k) t)`` V.

    Values depend on the absolute sample time only, so a test can check the timestamps of any block.
    """

    def __init__(self, fs_hz: float):
        self.fs_hz = float(fs_hz)

    @staticmethod
    def expected(t_s: np.ndarray, ai: int) -> np.ndarray:
        return np.rint((9.0 - 0.5 * ai) * np.sin(2 * np.pi * (50.0 + 37.0 * ai) * t_s) / LSB_V) * LSB_V

    def volts(self, first: int, n: int, ai: list[int]) -> np.ndarray:
        t = (first + np.arange(n)) / self.fs_hz
        return np.stack([self.expected(t, k) for k in ai], axis=1) if ai else np.zeros((n, 0))


class TwinPlantSource:
    """The twin plant cutting a line (``twin.LineProtocol``): the 7 paper channels in volts on ai0..ai6,
    the unused inputs carry about one code of noise."""

    def __init__(self, fs_hz: float, specimen: str = "rib-01", seed: int = 0, v_f: float = 3.0,
                 n: float = 20000.0, a_p: float = 1.0):
        from twin import LineProtocol, TwinPlant, TwinRig, specimen_from_id

        self.params = TwinRig(daq_fs_hz=int(fs_hz))
        self.plant = TwinPlant(specimen_from_id(specimen), seed=seed, rig=self.params)
        self.driver = LineProtocol(v_f=v_f, n=n, a_p=a_p)
        self.fs_hz = float(fs_hz)
        self._rng = np.random.default_rng(seed + 9220)
        self._buf = np.zeros((0, 7))
        self._buf_first = 0
        self._phys = [int(p[2:]) for p in self.params.daq_physical_channels]

    def volts(self, first: int, n: int, ai: list[int]) -> np.ndarray:
        if first < self._buf_first:
            raise ValueError(f"first={first} was already streamed (the twin plant only runs forward)")
        end = first + n
        while self._buf_first + len(self._buf) < end:
            t_s = (end + self.params.samples_per_tick) / self.fs_hz
            blk = self.plant.advance_to(t_s, controller=self.driver)
            self._buf = np.concatenate([self._buf, blk.daq_volts.astype(np.float64)])
        lo = first - self._buf_first
        part = self._buf[lo:lo + n]
        self._buf, self._buf_first = self._buf[lo:], first
        return route_inputs(part, self._phys, ai, self._rng)


def route_inputs(part: np.ndarray, phys: list[int], ai: list[int], rng: np.random.Generator) -> np.ndarray:
    """The columns of ``part`` (the plant's channels on inputs ``phys``) that a task reads on inputs ``ai``;
    an input no plant channel is wired to carries about one code of noise."""
    out = np.empty((len(part), len(ai)))
    for j, k in enumerate(ai):
        out[:, j] = part[:, phys.index(k)] if k in phys else np.rint(rng.normal(0.0, 1.0, len(part))) * LSB_V
    return out


@dataclass
class _Task:
    name: str
    channels: list[tuple[str, int]] = field(default_factory=list)  # (virtual name, ai index)
    fs_hz: float = 1000.0
    buffer_samps: int = 10_000
    running: bool = False
    overflowed: bool = False
    t_origin_ns: int | None = None  # sample clock grid origin (first start)
    idx_start: int = 0  # device sample index of the first sample of the current start
    read_pos: int = 0  # next device sample index to read
    source: object = None


class _CallCounter(grpc.ServerInterceptor):
    """Counts the RPCs the client makes (by method name), to show what the stock client calls."""

    def __init__(self, calls: Counter):
        self.calls = calls

    def intercept_service(self, continuation, handler_call_details):
        self.calls[handler_call_details.method.rsplit("/", 1)[-1]] += 1
        return continuation(handler_call_details)


class TwinDaqServicer(pb_grpc.NiDAQmxServicer):
    def __init__(self, server: "TwinDaqServer"):
        self.srv = server

    # -- helpers ------------------------------------------------------------------------------
    def _fail(self, context, code: int, detail: str = ""):
        context.set_trailing_metadata((("ni-error", str(int(code))),))
        context.abort(grpc.StatusCode.UNKNOWN, detail or _ERRORS.get(code, "DAQmx error"))

    def _task(self, session, context) -> _Task:
        t = self.srv.tasks.get(session.name)
        if t is None:
            self._fail(context, DAQmxErrors.INVALID_TASK)
        return t

    # -- system and task lifetime ---------------------------------------------------------------
    def GetSystemInfoAttributeUInt32(self, request, context):
        versions = {0x1272: DRIVER_VERSION[0], 0x1923: DRIVER_VERSION[1], 0x2F22: DRIVER_VERSION[2]}
        if request.attribute_raw not in versions:
            self._fail(context, DAQmxErrors.INVALID_ATTRIBUTE_VALUE)
        return pb.GetSystemInfoAttributeUInt32Response(status=0, value=versions[request.attribute_raw])

    def GetErrorString(self, request, context):
        return pb.GetErrorStringResponse(status=0, error_string=_ERRORS.get(request.error_code, ""))

    def CreateTask(self, request, context):
        with self.srv.lock:
            self.srv.n_created += 1
            name = request.session_name or f"_twin_task{self.srv.n_created}"
            if name in self.srv.tasks:
                self._fail(context, DAQmxErrors.INVALID_TASK, f"a task named {name!r} exists")
            self.srv.tasks[name] = _Task(name)
        return pb.CreateTaskResponse(status=0, task=session_pb2.Session(name=name),
                                     new_session_initialized=True)

    def ClearTask(self, request, context):
        self._task(request.task, context)
        with self.srv.lock:
            self.srv.tasks.pop(request.task.name, None)
        return pb.ClearTaskResponse(status=0)

    # -- configuration ---------------------------------------------------------------------------
    def CreateAIVoltageChan(self, request, context):
        task = self._task(request.task, context)
        names = [s.strip() for s in request.name_to_assign_to_channel.split(",") if s.strip()]
        phys = []
        for item in request.physical_channel.split(","):
            m = re.fullmatch(rf"\s*{DEVICE_NAME}/ai(\d+)(?::(\d+))?\s*", item)
            if not m or int(m.group(2) or m.group(1)) >= N_AI:
                self._fail(context, DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST,
                           f"Physical channel {item.strip()!r} does not exist (device {DEVICE_NAME} has "
                           f"ai0..ai{N_AI - 1}).")
            a, b = int(m.group(1)), int(m.group(2) or m.group(1))
            phys.extend(range(a, b + 1) if b >= a else range(a, b - 1, -1))
        if not (-RANGE_V - 0.5 <= request.min_val < request.max_val <= RANGE_V + 0.5):
            self._fail(context, DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                       f"min_val/max_val {request.min_val:g}/{request.max_val:g} V exceed the NI-9220's +-10 V")
        if names and len(names) != len(phys):
            names = [f"{names[0]}{i}" for i in range(len(phys))]
        for i, k in enumerate(phys):
            task.channels.append((names[i] if names else f"{DEVICE_NAME}/ai{k}", k))
        return pb.CreateAIVoltageChanResponse(status=0)

    def CfgSampClkTiming(self, request, context):
        task = self._task(request.task, context)
        if not 0 < request.rate <= MAX_FS_HZ:
            self._fail(context, DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                       f"sample rate {request.rate:g} Hz is outside (0, {MAX_FS_HZ:g}] Hz")
        task.fs_hz = float(request.rate)
        task.buffer_samps = max(task.buffer_samps, int(request.samps_per_chan))
        return pb.CfgSampClkTimingResponse(status=0)

    def SetBufferAttributeUInt32(self, request, context):
        task = self._task(request.task, context)
        if request.attribute_raw != 0x186C:
            self._fail(context, DAQmxErrors.INVALID_ATTRIBUTE_VALUE)
        task.buffer_samps = int(request.value)
        return pb.SetBufferAttributeUInt32Response(status=0)

    def GetBufferAttributeUInt32(self, request, context):
        task = self._task(request.task, context)
        return pb.GetBufferAttributeUInt32Response(status=0, value=task.buffer_samps)

    def SetTimingAttributeBool(self, request, context):
        self._task(request.task, context)  # first-sample timestamps are always on
        return pb.SetTimingAttributeBoolResponse(status=0)

    def GetTaskAttributeString(self, request, context):
        task = self._task(request.task, context)
        values = {0x1276: task.name, 0x1273: ", ".join(n for n, _ in task.channels), 0x230E: DEVICE_NAME}
        if request.attribute_raw not in values:
            self._fail(context, DAQmxErrors.INVALID_ATTRIBUTE_VALUE)
        return pb.GetTaskAttributeStringResponse(status=0, value=values[request.attribute_raw])

    def GetTaskAttributeUInt32(self, request, context):
        task = self._task(request.task, context)
        values = {0x2181: len(task.channels), 0x29BA: 1}
        if request.attribute_raw not in values:
            self._fail(context, DAQmxErrors.INVALID_ATTRIBUTE_VALUE)
        return pb.GetTaskAttributeUInt32Response(status=0, value=values[request.attribute_raw])

    def GetTimingAttributeDouble(self, request, context):
        task = self._task(request.task, context)
        if request.attribute_raw != 0x1344:
            self._fail(context, DAQmxErrors.INVALID_ATTRIBUTE_VALUE)
        return pb.GetTimingAttributeDoubleResponse(status=0, value=task.fs_hz)

    def GetTimingAttributeTimestamp(self, request, context):
        task = self._task(request.task, context)
        if request.attribute_raw != 0x313A or task.t_origin_ns is None:
            self._fail(context, DAQmxErrors.INVALID_ATTRIBUTE_VALUE)
        resp = pb.GetTimingAttributeTimestampResponse(status=0)
        resp.value.FromNanoseconds(self.srv.sample_time_ns(task, task.idx_start))
        return resp

    def GetReadAttributeUInt32(self, request, context):
        task = self._task(request.task, context)
        values = {0x1223: max(0, self.srv.acquired(task) - task.read_pos), 0x217B: len(task.channels)}
        if request.attribute_raw not in values:
            self._fail(context, DAQmxErrors.INVALID_ATTRIBUTE_VALUE)
        return pb.GetReadAttributeUInt32Response(status=0, value=int(values[request.attribute_raw]))

    def GetReadAttributeUInt64(self, request, context):
        task = self._task(request.task, context)
        values = {0x192A: self.srv.acquired(task) - task.idx_start, 0x1221: task.read_pos - task.idx_start}
        if request.attribute_raw not in values:
            self._fail(context, DAQmxErrors.INVALID_ATTRIBUTE_VALUE)
        return pb.GetReadAttributeUInt64Response(status=0, value=int(values[request.attribute_raw]))

    # -- acquisition -----------------------------------------------------------------------------
    def StartTask(self, request, context):
        task = self._task(request.task, context)
        if not task.channels:
            self._fail(context, DAQmxErrors.INVALID_TASK, "the task has no channels")
        srv = self.srv
        if task.source is None:
            task.source = srv.make_source(task.fs_hz)
        now = srv.clock.now_ns()
        if task.t_origin_ns is None:
            task.t_origin_ns = now
            if hasattr(task.source, "bind"):  # a source driven by a live plant aligns its sample 0
                task.source.bind(task.t_origin_ns)
        task.idx_start = int(math.ceil((now - task.t_origin_ns) * task.fs_hz / 1e9))
        task.read_pos, task.running, task.overflowed = task.idx_start, True, False
        return pb.StartTaskResponse(status=0)

    def StopTask(self, request, context):
        task = self._task(request.task, context)
        task.running = False
        return pb.StopTaskResponse(status=0)

    def ReadAnalogF64(self, request, context):
        task = self._task(request.task, context)
        srv = self.srv
        n_ch = len(task.channels)
        if not task.running:
            self._fail(context, DAQmxErrors.INVALID_TASK, "the task is not running")
        if srv.overflow_requested.is_set():
            srv.overflow_requested.clear()
            task.overflowed = True
        if task.overflowed or srv.acquired(task) - task.read_pos > task.buffer_samps:
            task.overflowed = True
            srv.overflows += 1
            return pb.ReadAnalogF64Response(status=DAQmxErrors.SAMPLES_NO_LONGER_AVAILABLE, samps_per_chan_read=0)
        cap = request.array_size_in_samps // max(n_ch, 1)
        want = request.num_samps_per_chan
        if want < 0:  # DAQmx_Val_Auto: all available
            want = min(cap, srv.acquired(task) - task.read_pos)
        want = min(want, cap)
        status = 0
        t_need = srv.sample_time_ns(task, task.read_pos + want)
        wait_s = (t_need - srv.clock.now_ns()) / 1e9
        if wait_s > 0:
            if wait_s > request.timeout >= 0:
                srv.stopping.wait(request.timeout)
                status = DAQmxErrors.SAMPLES_NOT_YET_AVAILABLE
            elif srv.stopping.wait(wait_s):
                context.abort(grpc.StatusCode.UNAVAILABLE, "server shutting down")
        got = min(want, srv.acquired(task) - task.read_pos)
        volts = task.source.volts(task.read_pos, got, [k for _, k in task.channels]) if got else np.zeros((0, n_ch))
        task.read_pos += got
        if request.fill_mode_raw == 1:  # GroupByScanNumber (interleaved)
            flat = np.ascontiguousarray(volts).ravel()
        else:  # GroupByChannel
            flat = np.ascontiguousarray(volts.T).ravel()
        return pb.ReadAnalogF64Response(status=int(status), read_array=flat, samps_per_chan_read=got)


class TwinDaqServer:
    """The twin NI-9220 on ``host:port`` (loopback by default; port 0 picks a free one).

    Parameters
    ----------
    port : int
        TCP port; 0 lets the OS choose (see ``.port`` after ``start()``).
    source : {"twin", "sine"} or callable
        ``"twin"``: the twin plant cutting a line; ``"sine"``: ``SineSource`` (timestamp checks); or a
        factory ``fs_hz -> source`` (``source.volts(first, n, ai)``, and ``source.bind(t_origin_ns)``
        if it has one, called when the task first starts).
    lifetime_s : float or None
        Stop by itself after this many seconds (tests and benches never leave a server behind).
    """

    def __init__(self, port: int = 0, *, host: str = "127.0.0.1", source: str = "twin", specimen: str = "rib-01",
                 seed: int = 0, lifetime_s: float | None = None, max_workers: int = 8):
        if not callable(source) and source not in ("twin", "sine"):
            raise ValueError(f"source must be 'twin', 'sine' or a factory, got {source!r}")
        if lifetime_s is not None and not lifetime_s > 0:
            raise ValueError(f"lifetime_s must be positive, got {lifetime_s}")
        self.host, self.requested_port, self.source = host, int(port), source
        self.specimen, self.seed, self.lifetime_s = specimen, int(seed), lifetime_s
        self.clock = WallClock(spin_ns=0)
        self.tasks: dict[str, _Task] = {}
        self.lock = threading.Lock()
        self.calls: Counter = Counter()
        self.n_created = 0
        self.overflows = 0
        self.overflow_requested = threading.Event()
        self.stopping = threading.Event()
        self.stopped = threading.Event()
        self._server = grpc.server(futures.ThreadPoolExecutor(max_workers=max_workers),
                                   interceptors=[_CallCounter(self.calls)],
                                   options=[("grpc.max_send_message_length", 64 << 20)])
        pb_grpc.add_NiDAQmxServicer_to_server(TwinDaqServicer(self), self._server)
        self.port: int | None = None
        self._timer: threading.Timer | None = None

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def make_source(self, fs_hz: float):
        if callable(self.source):
            return self.source(fs_hz)
        if self.source == "sine":
            return SineSource(fs_hz)
        return TwinPlantSource(fs_hz, specimen=self.specimen, seed=self.seed)

    def sample_time_ns(self, task: _Task, index: int) -> int:
        """Device time [ns, Unix epoch] of device sample ``index`` of ``task``."""
        return task.t_origin_ns + int(round(index * 1e9 / task.fs_hz))

    def acquired(self, task: _Task) -> int:
        """Device samples that exist now (one past the newest) for a running task."""
        if not task.running:
            return task.read_pos
        return int(math.floor((self.clock.now_ns() - task.t_origin_ns) * task.fs_hz / 1e9)) + 1

    def inject_overflow(self) -> None:
        """Make the next read of a running task fail with DAQmx error -200279 (buffer overflow)."""
        self.overflow_requested.set()

    def start(self) -> "TwinDaqServer":
        port = self._server.add_insecure_port(f"{self.host}:{self.requested_port}")
        if port == 0:
            raise OSError(f"twin DAQ server: cannot bind {self.host}:{self.requested_port}")
        self.port = port
        self._server.start()
        if self.lifetime_s is not None:
            self._timer = threading.Timer(self.lifetime_s, self.stop)
            self._timer.daemon = True
            self._timer.start()
        return self

    def stop(self) -> None:
        """Stop serving (in-flight reads end at once, as when the chassis is unplugged)."""
        self.stopping.set()
        if self._timer is not None:
            self._timer.cancel()
        self._server.stop(grace=None).wait(2.0)
        self.stopped.set()

    def wait(self, timeout: float | None = None) -> bool:
        return self.stopped.wait(timeout)

    def __enter__(self) -> "TwinDaqServer":
        return self.start() if self.port is None else self

    def __exit__(self, *exc) -> None:
        self.stop()
