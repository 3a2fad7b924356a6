"""NI-DAQmx backend for the NI-9220: continuous hardware-timed acquisition of force and microphone.

The task is configured once (AI voltage channels at +-``range_v``, sample clock at ``fs_hz``,
continuous, an input buffer of ``buffer_s`` seconds) and read from a dedicated thread in blocks of
``block_s`` with ``AnalogMultiChannelReader.read_many_sample`` into one preallocated array. Volts are
converted to the module's signed 16-bit codes, so ``value = code * channel.scale`` holds as for every
DAQ backend. The first-sample timestamp of the task gives ``t_first_ns`` (DAQ sample ``i`` is at
``t_first_ns + i / fs``).

Faults never leave a silent hole: a buffer overflow (DAQmx error -200279) restarts the task, places
the resumed samples by the new first-sample timestamp and counts a gap with an event; a read timeout
counts a gap and an event; a lost connection or repeated timeouts stop the stream with an event and
``read()`` raises ``DeviceError`` once the data that did arrive has been handed over.

``address`` ``"host:port"`` talks to an NI gRPC Device Server (or ``acq twin-daq-server``) through
``nidaqmx``'s ``grpc_options``; an empty address uses the local NI-DAQmx driver.
"""

from __future__ import annotations

import queue
import threading
from typing import Any

import numpy as np

from schemas.align import quantise
from schemas.rig import ADC_BITS

from ..clock import Clock
from .base import AnalogBlock, AnalogChannel, DaqDevice, DeviceError

OVERFLOW = -200279  # DAQmx: samples no longer available (input buffer overwritten)
TIMEOUT = -200284  # DAQmx: samples not yet available (read timed out)


def lsb_v(range_v: float) -> float:
    """One code of the NI-9220's converter (``schemas.rig.ADC_BITS``) on the +-``range_v`` range [V]."""
    return 2.0 * range_v / 2**ADC_BITS


def volts_to_codes(volts: np.ndarray, range_v: float) -> np.ndarray:
    """Volts (n, ch) -> signed 16-bit ADC codes (n, ch) on the +-``range_v`` grid (clipped)."""
    return quantise(volts, lsb_v(range_v), ADC_BITS)


def hightime_to_ns(t) -> int:
    """A ``hightime.datetime`` (or ``datetime``) -> int ns since the Unix epoch."""
    from datetime import timezone

    from hightime import datetime as ht_datetime

    d = t - ht_datetime(1970, 1, 1, tzinfo=timezone.utc)
    ns = (d.days * 86_400 + d.seconds) * 10**9 + d.microseconds * 1000
    return ns + int(round(getattr(d, "femtoseconds", 0) / 1e6 + getattr(d, "yoctoseconds", 0) / 1e15))


class NidaqmxDaq(DaqDevice):
    """NI-9220 through ``nidaqmx`` (see the module docstring).

    Parameters
    ----------
    channels : list of dict
        Each ``{"name", "physical" ("ai0".."ai15"), "unit", "volts_per_unit"}`` in the order recorded.
    fs_hz : float
        Sample rate per channel [Hz].
    address : str
        ``"host:port"`` of a NI-DAQmx gRPC server, or ``""`` for the local driver.
    block_s, buffer_s : float
        Read block and input buffer lengths [s].
    timeout_s : float
        Read timeout [s]; ``max_timeouts`` consecutive timeouts mean the device is lost.
    """

    def __init__(self, channels: list[dict], *, fs_hz: float, address: str = "", device: str = "cDAQ1Mod1",
                 model: str = "NI-9220", block_s: float = 0.1, buffer_s: float = 5.0, range_v: float = 10.0,
                 timeout_s: float = 2.0, connect_timeout_s: float = 3.0, max_timeouts: int = 3,
                 latency_s: float = 0.0):
        super().__init__()
        if not channels:
            raise ValueError("channels must name at least one input")
        if not fs_hz > 0:
            raise ValueError(f"fs_hz must be positive, got {fs_hz}")
        if not 0 < block_s < buffer_s:
            raise ValueError(f"need 0 < block_s < buffer_s, got {block_s}, {buffer_s}")
        self.fs_hz, self.address, self.device, self.model = float(fs_hz), address, device, model
        self.block_n = max(1, int(round(block_s * fs_hz)))
        self.buffer_n = int(round(buffer_s * fs_hz))
        self.range_v, self.timeout_s, self.connect_timeout_s = float(range_v), float(timeout_s), connect_timeout_s
        self.max_timeouts, self.latency_s = int(max_timeouts), float(latency_s)
        lsb = lsb_v(range_v)
        self.channels = tuple(AnalogChannel(c["name"], f"{device}/{c['physical']}", c["unit"],
                                            lsb / float(c["volts_per_unit"]), float(c["volts_per_unit"]))
                              for c in channels)
        self._task = self._grpc_channel = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._blocks: queue.Queue = queue.Queue()
        self._events: queue.Queue = queue.Queue()
        self._fatal: str | None = None
        self._t_first_dev_ns: int | None = None
        self.stats = {"blocks": 0, "samples": 0, "latency_s": float("nan"), "timestamps": "device"}

    @classmethod
    def from_rig_section(cls, s: dict[str, Any]) -> "NidaqmxDaq":
        return cls(s["channels"], fs_hz=s["fs_hz"], address=s["address"], device=s["device"], model=s["model"],
                   block_s=s["block_s"], buffer_s=s["buffer_s"], range_v=s["range_v"], timeout_s=s["timeout_s"],
                   connect_timeout_s=s["connect_timeout_s"], latency_s=s["latency_s"])

    def _where(self) -> str:
        return f"daq {self.device}" + (f" at {self.address}" if self.address else " (local NI-DAQmx)")

    def describe(self) -> dict[str, Any]:
        return {"backend": "nidaqmx", "model": self.model, "address": self.address or "local", "device": self.device,
                "fs_hz": self.fs_hz, "bits": 16, "range_v": self.range_v, "block_samples": self.block_n,
                "buffer_samples": self.buffer_n, "channels": [c.to_dict() for c in self.channels]}

    # -- lifecycle ----------------------------------------------------------------------------------
    def connect(self) -> None:
        import nidaqmx
        from nidaqmx.constants import AcquisitionType
        from nidaqmx.errors import DaqError, RpcError

        options = None
        if self.address:
            import grpc

            self._grpc_channel = grpc.insecure_channel(self.address)
            try:
                grpc.channel_ready_future(self._grpc_channel).result(timeout=self.connect_timeout_s)
            except grpc.FutureTimeoutError:
                self.close()
                raise DeviceError(f"{self._where()}: daq.address: no NI-DAQmx gRPC server answers within "
                                  f"{self.connect_timeout_s:g} s") from None
            options = nidaqmx.GrpcSessionOptions(self._grpc_channel, "")
        try:
            self._task = nidaqmx.Task(grpc_options=options)
        except (DaqError, RpcError) as exc:
            self.close()
            raise DeviceError(f"{self._where()}: cannot create a task: {_first_line(exc)}") from None
        for i, ch in enumerate(self.channels):
            try:
                self._task.ai_channels.add_ai_voltage_chan(ch.physical_channel, ch.name, min_val=-self.range_v,
                                                           max_val=self.range_v)
            except (DaqError, RpcError) as exc:
                self.close()
                raise DeviceError(f"{self._where()}: daq.channels[{i}].physical: {ch.physical_channel!r} "
                                  f"refused: {_first_line(exc)}") from None
        try:
            self._task.timing.cfg_samp_clk_timing(self.fs_hz, sample_mode=AcquisitionType.CONTINUOUS,
                                                  samps_per_chan=self.buffer_n)
            self._task.in_stream.input_buf_size = self.buffer_n
            actual = float(self._task.timing.samp_clk_rate)
        except (DaqError, RpcError) as exc:
            self.close()
            raise DeviceError(f"{self._where()}: daq.fs_hz: {_first_line(exc)}") from None
        if abs(actual - self.fs_hz) > 1e-6 * self.fs_hz:
            self.close()
            raise DeviceError(f"{self._where()}: daq.fs_hz: the device runs at {actual:g} Hz, not {self.fs_hz:g} Hz")

    def start(self, clock: Clock) -> None:
        super().start(clock)
        if self._task is None:
            raise DeviceError(f"{self._where()}: start() before connect()")
        from nidaqmx.stream_readers import AnalogMultiChannelReader

        self._reader = AnalogMultiChannelReader(self._task.in_stream)
        self._task.start()
        self._next = 0
        self._t_first_dev_ns = self._first_sample_ns()
        self.t_first_ns = self._to_session_ns(self._t_first_dev_ns)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"daq {self.device}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(self.timeout_s + 1.0)
            self._thread = None
        if self._task is not None:
            try:
                self._task.stop()
            except Exception:  # the device may be gone; stopping is best effort
                pass

    def close(self) -> None:
        if self._task is not None:
            try:
                self._task.close()
            except Exception:
                pass
            self._task = None
        if self._grpc_channel is not None:
            self._grpc_channel.close()
            self._grpc_channel = None

    # -- data -----------------------------------------------------------------------------------------
    def read(self) -> list[AnalogBlock]:
        out = []
        while True:
            try:
                out.append(self._blocks.get_nowait())
            except queue.Empty:
                break
        while True:
            try:
                kind, level, detail = self._events.get_nowait()
            except queue.Empty:
                break
            if kind == "gap":
                self.counters.gaps += 1
            self.counters.events.append((kind, level, detail))
        if not out and self._fatal is not None and (self._thread is None or not self._thread.is_alive()):
            raise DeviceError(self._fatal)
        return out

    def _first_sample_ns(self) -> int:
        """Device time of the first sample of the current start [ns, Unix epoch]."""
        from nidaqmx.errors import DaqError

        try:
            return hightime_to_ns(self._task.timing.first_samp_timestamp_val)
        except DaqError:  # modules without timestamps: the host's estimate at start
            self.stats["timestamps"] = "host"
            return self.clock.now_ns() if self.clock.kind == "wall" else self.clock.origin_unix_ns

    def _to_session_ns(self, t_dev_ns: int) -> int:
        # the session clock runs on the Unix epoch; a virtual clock has no relation to device time
        return t_dev_ns if self.clock.kind == "wall" else self.clock.now_ns()

    def _run(self) -> None:
        from nidaqmx.errors import DaqError, DaqReadError, RpcError

        buf = np.zeros((len(self.channels), self.block_n))
        timeouts = 0
        while not self._stop.is_set():
            try:
                n = self._reader.read_many_sample(buf, self.block_n, timeout=self.timeout_s)
                self._push(buf[:, :n])
                timeouts = 0
            except (DaqReadError, DaqError) as exc:
                if self._stop.is_set():
                    break
                if exc.error_code == OVERFLOW:
                    if not self._restart_after_overflow():
                        break
                elif exc.error_code == TIMEOUT:
                    k = getattr(exc, "samps_per_chan_read", 0) or 0
                    if k:
                        self._push(buf.ravel()[: k * len(self.channels)].reshape(len(self.channels), k))
                    timeouts += 1
                    self._events.put(("gap", "warning", {"stream": "daq", "reason": "read_timeout",
                                                         "daqmx_error": TIMEOUT, "index": self._next,
                                                         "timeout_s": self.timeout_s}))
                    if timeouts >= self.max_timeouts:
                        self._lose(f"no samples for {timeouts} reads of {self.timeout_s:g} s")
                        break
                else:
                    self._lose(f"DAQmx error {exc.error_code}: {_first_line(exc)}")
                    break
            except RpcError as exc:
                if not self._stop.is_set():
                    self._lose(f"connection lost ({_first_line(exc)})")
                break
            except Exception as exc:  # never die silently on the acquisition thread
                self._lose(f"{type(exc).__name__}: {exc}")
                break

    def _push(self, volts_ch_major: np.ndarray) -> None:
        codes = volts_to_codes(volts_ch_major.T, self.range_v)
        self._blocks.put(AnalogBlock(self._next, codes))
        self._next += len(codes)
        self.stats["blocks"] += 1
        self.stats["samples"] += len(codes)
        if self.clock.kind == "wall":
            t_last = self.t_first_ns + round((self._next - 1) * 1e9 / self.fs_hz)
            self.stats["latency_s"] = (self.clock.now_ns() - t_last) / 1e9

    def _restart_after_overflow(self) -> bool:
        from nidaqmx.errors import DaqError, RpcError

        expected = self._next
        try:
            self._task.stop()
            self._task.start()
            t_dev = self._first_sample_ns()
        except (DaqError, RpcError) as exc:
            self._lose(f"restart after buffer overflow failed: {_first_line(exc)}")
            return False
        resume = int(round((t_dev - self._t_first_dev_ns) * self.fs_hz / 1e9))
        resume = max(resume, expected)
        self._events.put(("gap", "warning", {"stream": "daq", "reason": "buffer_overflow", "daqmx_error": OVERFLOW,
                                             "expected_index": expected, "resume_index": resume,
                                             "lost_samples": resume - expected}))
        self._next = resume
        return True

    def _lose(self, why: str) -> None:
        self._fatal = f"{self._where()}: stream stopped: {why}"
        self._events.put(("device_lost", "error", {"stream": "daq", "message": self._fatal,
                                                   "last_index": self._next}))


def _first_line(exc: Exception) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
