"""The one write path: a writer thread that turns device blocks into MCAP messages.

Lifecycle (after foxglove's ``mcap`` writer): ``start()`` opens the file and the thread, ``add_*``
enqueue, ``finish()`` drains the queue and writes the summary. It is a context manager, so nothing is
left to ``__del__``. Chunks are zstd-compressed and closed at least every ``flush_every_s`` of session
time, so a killed recorder leaves a file that ``acq recover`` reads up to about that much before the end
(``flush_every_s=None``: by size only, for a file that is written whole or not at all, as an import's).

A loop on a virtual clock (no idle time) starts the writer with ``threaded=False`` and calls ``pump()``
after its ticks: encoding and chunk compression then never run beside a tick. (With the thread, the
twin's rib trial on 2 cores had servo-tick p99 0.72 ms; pumped, 0.39 ms.) On a wall clock the thread is
the better choice: it works while the loop sleeps.

``mcap_thread=True`` hands the encoded messages, a batch per block, to a thread of their own that adds
them to the MCAP file: chunk compression (zstd releases the GIL) then runs on the second core while the
next block is encoded. It is for a writer that has nothing to share the cores with (``acq import``).

With ``collect=True`` every message is also handed to an ``acq.derive.TableCollector`` as it is written,
so the session's tables are ready at ``finish()`` (``writer.collected``) without reading ``raw.mcap``
back; ``acq recover`` still derives them from the file.
"""

from __future__ import annotations

import json
import queue
import threading
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.JointState_pb2 import JointState
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawAudio_pb2 import RawAudio
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.well_known import MessageEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from schemas import topics as T

from .derive import TableCollector
from .devices.base import AnalogChannel, FrameTruth, RobotBlock, SpindleBlock, ThermalFrame, TruthBlock

# batches (a block each, 1 s of an import: about 4 MB with the IR camera) the MCAP thread may lag behind
# before the encoder waits: the thread gets the interpreter lock less often than the encoder, and an
# encoder that waits for it while it compresses wastes the core (20 s import: 0.91 s against 1.18 s with 4)
MCAP_THREAD_BATCHES = 64
LEVELS = {"debug": Log.DEBUG, "info": Log.INFO, "warning": Log.WARNING, "error": Log.ERROR, "fatal": Log.FATAL}
JOINT_NAMES = [f"iiwa_joint_{i}" for i in range(1, 8)]


class WriterError(RuntimeError):
    """The writer thread failed (disk full, I/O error); the message says what happened."""


class NullWriter:
    """The writer's interface, writing nothing: every block and event is accepted and dropped
    (``SessionRun(record=False)``, for runs that need the pipeline's routing but not the recording)."""

    def start(self) -> "NullWriter":
        return self

    def pump(self) -> None:
        pass

    def finish(self) -> None:
        pass

    def _accept(self, *args, **kwargs) -> bool:
        return True

    add_force = add_audio = add_ir = add_robot = add_spindle = add_truth = add_frame_truth = add_event = _accept


class McapSessionWriter:
    def __init__(self, path: Path, *, chunk_size: int = 1 << 20, flush_every_s: float | None = 0.5,
                 queue_blocks: int = 256, threaded: bool = True, collect: bool = False, mcap_thread: bool = False):
        self.path = Path(path)
        self.collected: TableCollector | None = TableCollector() if collect else None
        self.chunk_size = chunk_size
        self.flush_every_ns = None if flush_every_s is None else int(flush_every_s * 1e9)
        self.threaded = threaded
        # unthreaded, nothing drains the queue but pump(): it must not block the producer
        self._queue: queue.Queue = queue.Queue(maxsize=queue_blocks if threaded else 0)
        self._thread: threading.Thread | None = None
        self.mcap_thread = mcap_thread
        self._sink: queue.Queue | None = None  # batches for the MCAP thread (mcap_thread=True)
        self._sink_thread: threading.Thread | None = None
        self._batch: list = []
        self._channels: dict[str, int] = {}
        self.error: BaseException | None = None
        self.bytes_in = 0
        self.messages = 0
        self._last_flush_ns: int | None = None
        self._last_t_ns = 0
        self._finished = False

    # lifecycle ---------------------------------------------------------------------------------
    def start(self) -> "McapSessionWriter":
        self._fh = open(self.path, "xb")  # buffered: the mcap writer needs it; flush() pushes chunks out
        self._mcap = Writer(self._fh, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
        self._mcap.start(profile="", library="rl-macro")
        if self.mcap_thread:
            self._sink = queue.Queue(maxsize=MCAP_THREAD_BATCHES)
            self._sink_thread = threading.Thread(target=self._run_sink, name="mcap-chunks", daemon=True)
            self._sink_thread.start()
        if self.threaded:
            self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
            self._thread.start()
        return self

    def pump(self) -> None:
        """Write everything queued, in the caller's thread, for a writer started with ``threaded=False``
        (with its thread, the thread writes and this does nothing). A write failure is kept and raised by
        the next ``add_*`` or by ``finish()``. Unthreaded, the queue is unbounded (nothing else drains it),
        so ``add_*`` never blocks and never returns False."""
        if self.threaded:
            return
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if self.error is None:
                self._process(item)

    def finish(self) -> None:
        """Drain, write the summary and close. Raises ``WriterError`` if writing failed. A second call
        does nothing (but raise the same error)."""
        if self._finished:
            if self.error is not None:
                raise WriterError(f"writing {self.path} failed: {self.error}") from self.error
            return
        self._finished = True
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        elif not self.threaded:
            self.pump()
        if self._sink_thread is not None:
            self._sink.put(None)
            self._sink_thread.join()
            self._sink_thread = None
        if self.error is None:
            try:
                self._mcap.finish()
            except OSError as exc:
                self.error = exc
        try:
            self._fh.close()
        except OSError as exc:  # close can fail on a full disk too
            self.error = self.error or exc
        if self.error is not None:
            raise WriterError(f"writing {self.path} failed: {self.error}") from self.error

    def __enter__(self) -> "McapSessionWriter":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.finish()

    @property
    def file_bytes(self) -> int:
        try:
            return self._fh.tell()
        except (OSError, ValueError):
            return 0

    # producers -----------------------------------------------------------------------------------
    def _put(self, item, block: bool = True) -> bool:
        if self.error is not None:
            raise WriterError(f"writing {self.path} failed: {self.error}") from self.error
        try:
            self._queue.put(item, block=block)
            return True
        except queue.Full:
            return False

    def add_force(self, t_first_ns: int, first_index: int, fs_hz: float, channels: list[AnalogChannel],
                  codes: np.ndarray, block: bool = True) -> bool:
        return self._put(("force", t_first_ns, first_index, fs_hz, channels, codes), block)

    def add_audio(self, t_first_ns: int, fs_hz: float, codes: np.ndarray, block: bool = True) -> bool:
        return self._put(("audio", t_first_ns, fs_hz, codes), block)

    def add_ir(self, frame: ThermalFrame, block: bool = True) -> bool:
        return self._put(("ir", frame), block)

    def add_robot(self, rb: RobotBlock, block: bool = True) -> bool:
        return self._put(("robot", rb), block)

    def add_spindle(self, sb: SpindleBlock, block: bool = True) -> bool:
        return self._put(("spindle", sb), block)

    def add_truth(self, tb: TruthBlock) -> bool:
        return self._put(("truth", tb))

    def add_frame_truth(self, ft: FrameTruth) -> bool:
        return self._put(("frame_truth", ft))

    def add_event(self, t_ns: int, kind: str, detail: dict | None = None, level: str = "info") -> bool:
        return self._put(("event", int(t_ns), kind, level, json.dumps(detail or {}, sort_keys=True)))

    # the thread ----------------------------------------------------------------------------------
    def _channel(self, topic: str, msg_type) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = register_schema(self._mcap, msg_type)
            cid = self._mcap.register_channel(topic=topic, message_encoding=MessageEncoding.Protobuf,
                                              schema_id=sid)
            self._channels[topic] = cid
        return cid

    def _write(self, topic: str, msg, t_ns: int, collect: bool = True) -> None:
        """Encode ``msg`` and add it to the file; ``collect=False``: its caller collects the rows itself."""
        data = msg.SerializeToString()
        if self._sink is not None:
            self._batch.append((topic, type(msg), t_ns, data))
        else:
            self._mcap.add_message(channel_id=self._channel(topic, type(msg)), log_time=t_ns, publish_time=t_ns,
                                   data=data)
        if collect and self.collected is not None:
            self.collected.add(topic, msg, t_ns)
        self.bytes_in += len(data)
        self.messages += 1
        self._last_t_ns = max(self._last_t_ns, t_ns)

    def _run(self) -> None:
        self._drain(self._queue, self._process)

    def _drain(self, q: queue.Queue, handle) -> None:
        """``handle`` each item of ``q`` up to ``None``; after an error, drain without handling, so whoever
        puts never blocks on a dead writer."""
        while (item := q.get()) is not None:
            if self.error is None:
                handle(item)

    def _process(self, item) -> None:
        try:
            self._handle(item)
            if self.flush_every_ns is not None:  # else chunks close by size alone
                if self._last_flush_ns is None:
                    self._last_flush_ns = self._last_t_ns
                elif self._last_t_ns - self._last_flush_ns >= self.flush_every_ns:
                    if self._sink is not None:
                        self._batch.append(None)
                    else:
                        self._mcap.flush()
                    self._last_flush_ns = self._last_t_ns
            if self._batch:
                batch, self._batch = self._batch, []
                self._sink.put(batch)
        except Exception as exc:  # kept, and raised by the next add_* or finish(), never lost in a thread
            self.error = exc

    def _run_sink(self) -> None:
        self._drain(self._sink, self._add_batch)

    def _add_batch(self, batch: list) -> None:
        """The MCAP thread's work: a batch's messages (``None``: close the chunk) into the file, in order."""
        try:
            for entry in batch:
                if entry is None:
                    self._mcap.flush()
                    continue
                topic, msg_type, t_ns, data = entry
                self._mcap.add_message(channel_id=self._channel(topic, msg_type), log_time=t_ns,
                                       publish_time=t_ns, data=data)
        except Exception as exc:  # kept like the encoding thread's
            self.error = exc

    def _handle(self, item) -> None:
        handler = getattr(self, f"_on_{item[0]}", None)
        if handler is None:  # pragma: no cover - programming error
            raise ValueError(f"unknown writer item {item[0]!r}")
        handler(*item[1:])

    def _on_force(self, t0: int, first: int, fs: float, chans: list[AnalogChannel], codes: np.ndarray) -> None:
        msg = T.AnalogBlock(timestamp=T.stamp(t0), first_index=int(first), sample_rate=float(fs),
                            channels=[c.name for c in chans], units=[c.unit for c in chans],
                            scale=[c.scale for c in chans], data=np.ascontiguousarray(codes, dtype="<i2").tobytes())
        self._write(T.TOPIC_FORCE, msg, t0)

    def _on_audio(self, t0: int, fs: float, codes: np.ndarray) -> None:
        msg = RawAudio(timestamp=T.stamp(t0), data=np.ascontiguousarray(codes, dtype="<i2").tobytes(),
                       format="pcm-s16", sample_rate=int(fs), number_of_channels=1)
        self._write(T.TOPIC_AUDIO, msg, t0)

    def _on_ir(self, fr: ThermalFrame) -> None:
        data = ir_bytes(fr)  # one copy of the pixels, shared by the message and the collected row
        self._write(T.TOPIC_IR, ir_message(fr, data), fr.t_ns, collect=False)
        if self.collected is not None:
            h, w = fr.raw.shape
            self.collected.add_ir(fr.t_ns, fr.frame_index, w, h, data)

    # IR frames, robot and spindle blocks are collected as rows (the same rows as their messages'), not
    # decoded back from the messages: a tenth of the collector's calls of a recording, no copy of the pixels
    def _on_robot(self, rb: RobotBlock) -> None:
        for i in range(len(rb.t_ns)):
            t = int(rb.t_ns[i])
            for topic, q in ((T.TOPIC_JOINTS, rb.q[i]), (T.TOPIC_JOINTS_CMD, rb.q_cmd[i])):
                self._write(topic, joints_message(t, q), t, collect=False)
            for topic, pos in ((T.TOPIC_TCP, rb.tcp_pos[i]), (T.TOPIC_TCP_CMD, rb.tcp_pos_cmd[i])):
                self._write(topic, pose_message(t, pos, rb.tcp_quat[i]), t, collect=False)
        if self.collected is not None:
            self.collected.add_robot(rb.t_ns, rb.q, rb.q_cmd, rb.tcp_pos, rb.tcp_quat, rb.tcp_pos_cmd)

    def _on_spindle(self, sb: SpindleBlock) -> None:
        for i in range(len(sb.t_ns)):
            t = int(sb.t_ns[i])
            self._write(T.TOPIC_SPINDLE, T.SpindleState(timestamp=T.stamp(t), n_cmd=float(sb.n_cmd[i]),
                                                        n_meas=float(sb.n_meas[i]), fault=bool(sb.fault[i])), t,
                        collect=False)
        if self.collected is not None:
            self.collected.add_spindle(sb.t_ns, sb.n_cmd, sb.n_meas, sb.fault)

    def _on_truth(self, tb: TruthBlock) -> None:
        for i in range(len(tb.t_ns)):
            t = int(tb.t_ns[i])
            self._write(T.TOPIC_TRUTH, T.TwinTruth(timestamp=T.stamp(t), dT=float(tb.dT[i]), layer=tb.layer[i],
                                                   hardness=float(tb.hardness[i]), depth_mm=float(tb.depth_mm[i]),
                                                   cutting=bool(tb.cutting[i])), t)

    def _on_frame_truth(self, ft: FrameTruth) -> None:
        self._write(T.TOPIC_TRUTH_IR, T.TwinFrameTruth(timestamp=T.stamp(ft.t_ns), exposure=T.stamp(ft.exposure_t_ns),
                                                       occluded=bool(ft.occluded)), ft.t_ns)

    def _on_event(self, t: int, ev_kind: str, level: str, detail: str) -> None:
        self._write(T.TOPIC_EVENTS, log_message(t, ev_kind, level, detail), t)


# the messages of the Foxglove-schema topics, shared with the live view (acq.live) so both carry the same bytes
def ir_message(fr: ThermalFrame, data: bytes | None = None) -> RawImage:
    """``/thermal/raw``: the frame as ``foxglove.RawImage`` mono16 (Kelvin x 64); ``data``: its pixels as
    little-endian bytes, if the caller has them already (``ir_bytes``)."""
    h, w = fr.raw.shape
    return RawImage(timestamp=T.stamp(fr.t_ns), frame_id=f"thermal:{fr.frame_index}", width=w, height=h,
                    encoding="mono16", step=2 * w, data=ir_bytes(fr) if data is None else data)


def ir_bytes(fr: ThermalFrame) -> bytes:
    """The frame's pixels as little-endian uint16 bytes, row-major (``RawImage.data``, ``ir.parquet``'s raw)."""
    return np.ascontiguousarray(fr.raw, dtype="<u2").tobytes()


# templates copied into each message and filled in: a half (joints) to a third (pose) of the cost of building
# the nested messages anew
_JOINTS_TEMPLATE = JointStates(joints=[JointState(name=n) for n in JOINT_NAMES])


def joints_message(t_ns: int, q: np.ndarray) -> JointStates:
    """``/robot/joint_states`` (or ``_commands``): the seven joint positions [rad]."""
    positions = np.asarray(q, dtype=np.float64).tolist()
    if len(positions) != len(JOINT_NAMES):
        raise ValueError(f"expected {len(JOINT_NAMES)} joint positions, got {len(positions)}")
    msg = JointStates()
    msg.CopyFrom(_JOINTS_TEMPLATE)
    msg.timestamp.CopyFrom(T.stamp(t_ns))
    for joint, p in zip(msg.joints, positions):
        joint.position = p
    return msg


_POSE_TEMPLATE = PoseInFrame(frame_id="iiwa_link_0")


def pose_message(t_ns: int, pos: np.ndarray, quat: np.ndarray) -> PoseInFrame:
    """``/robot/tcp_pose`` (or ``_cmd``): the tool tip [m] in ``iiwa_link_0``."""
    msg = PoseInFrame()
    msg.CopyFrom(_POSE_TEMPLATE)
    msg.timestamp.CopyFrom(T.stamp(t_ns))
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = np.asarray(pos, dtype=np.float64).tolist()
    o.x, o.y, o.z, o.w = np.asarray(quat, dtype=np.float64).tolist()
    return msg


def log_message(t_ns: int, kind: str, level: str, detail: str) -> Log:
    """``/events``: one event as ``foxglove.Log`` (``name`` = kind, ``message`` = JSON detail)."""
    return Log(timestamp=T.stamp(t_ns), level=LEVELS.get(level, Log.INFO), name=kind, message=detail,
               file="rl-macro")
