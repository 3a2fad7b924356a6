"""Derive the Parquet tables of a session from its messages (at stop, and by ``acq recover``).

One collector (``TableCollector``) builds the tables from the messages, in the order they were written,
whether they are read back from ``raw.mcap`` (``derive_tables``: a truncated tail, as a killed recorder
leaves, ends the read at the last whole chunk) or handed over by the session writer as it writes them
(``McapSessionWriter(collect=True)``): a protobuf message and its decoded bytes hold the same values, so
both give the same tables (tested), and the second skips reading the file back. Tables go to temporary
names, then are renamed; they are written side by side in threads (Parquet encoding releases the GIL).
"""

from __future__ import annotations

import os
import threading
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from schemas import tables as S
from schemas import topics as T
from schemas.rig import AUDIO_CHANNEL, FORCE_CHANNELS

from .spool import TableSpool, parquet_options, row_group_size
from .tare import ForceTare, tare_offsets


@dataclass
class Derived:
    tables: dict[str, pa.Table]
    last_t_ns: int
    truncated: bool
    messages: int
    counts: dict[str, int] = field(default_factory=dict)
    force_tare: dict | None = None  # ``acq.tare.ForceTare.to_dict()`` of the offsets taken off the force table
    written: list[str] = field(default_factory=list)  # files of the tables a streaming collector wrote (not in ``tables``)


def _read_messages(path: Path):
    """Yield ``(topic, decoded, log_time)``; returns True via StopIteration value if the file ended early."""
    factory = DecoderFactory()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decoders = {}
    with open(path, "rb") as fh:
        reader = StreamReader(fh, skip_magic=False, emit_chunks=False)
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = channels[rec.channel_id]
                    dec = decoders.get(rec.channel_id)
                    if dec is None:
                        dec = factory.decoder_for(ch.message_encoding, schemas[ch.schema_id])
                        decoders[rec.channel_id] = dec
                    yield ch.topic, dec(rec.data), rec.log_time
        except (McapError, EOFError, ValueError, KeyError, OSError) as exc:  # truncated or damaged tail
            yield "__truncated__", str(exc), 0


class TableCollector:
    """Messages of a session gathered per table, one method per topic: ``add`` each message in the order
    it is written (or, for the IR frames and the robot and spindle blocks the writer encodes itself,
    ``add_ir`` / ``add_robot`` / ``add_spindle`` with the values it encoded: the same rows, without
    decoding the messages back), then ``result`` builds the tables.

    After ``stream_to(folder, ...)`` the three tables that grow with the recording's length (force and
    audio at the DAQ rate, the IR frames) are written to their Parquet files as their messages arrive
    (``acq.spool.TableSpool``), so memory stays flat however long a session runs; ``result`` then closes
    those files and builds the small tables. The files hold the same rows as the tables built at the end.
    ``add`` and ``stream_to`` may be called from different threads (the session writer's, the session's).
    """

    LEVELS = {1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}

    def __init__(self) -> None:
        self.last_t_ns = 0
        self.messages = 0
        self.force_tare: dict | None = None
        self.force_blocks, self.audio_blocks, self.ir_rows = [], [], []
        self.rob, self.spin, self.truth = defaultdict(list), defaultdict(list), defaultdict(list)
        self.events, self.tir = defaultdict(list), defaultdict(list)
        self.handlers = {T.TOPIC_FORCE: self.force, T.TOPIC_AUDIO: self.audio, T.TOPIC_IR: self.ir,
                         T.TOPIC_JOINTS: self.joints, T.TOPIC_JOINTS_CMD: self.joints_cmd, T.TOPIC_TCP: self.tcp,
                         T.TOPIC_TCP_CMD: self.tcp_cmd, T.TOPIC_SPINDLE: self.spindle, T.TOPIC_TRUTH: self.truth_row,
                         T.TOPIC_TRUTH_IR: self.truth_ir, T.TOPIC_EVENTS: self.event}
        self._lock = threading.Lock()
        self._stream: _Stream | None = None

    def add(self, topic: str, msg, log_time_ns: int) -> None:
        """One message of ``topic`` (a decoded or a freshly built protobuf message) at ``log_time_ns``."""
        with self._lock:
            self._count(1, log_time_ns)
            handler = self.handlers.get(topic)
            if handler is not None:
                handler(msg)

    def _count(self, messages: int, t_ns: int) -> None:
        """``messages`` more added, the latest at ``t_ns`` [ns] (under the lock)."""
        self.messages += messages
        self.last_t_ns = max(self.last_t_ns, t_ns)

    def stream_to(self, folder: Path, *, daq_t_first_ns: int, audio_scale: float = 1.0) -> None:
        """Write force, audio and IR into ``folder`` from now on (what was added before goes first).

        ``daq_t_first_ns`` [ns] is the DAQ's first sample time and ``audio_scale`` [Pa per code] the
        microphone's, as ``result`` would be given them; both must be known before the first block."""
        with self._lock:
            if self._stream is not None:
                raise ValueError("the collector already streams its tables")
            self._stream = _Stream(Path(folder), int(daq_t_first_ns), float(audio_scale))
            blocks, self.force_blocks = self.force_blocks, []
            for b in blocks:
                self._stream.force(b)
            blocks, self.audio_blocks = self.audio_blocks, []
            for b in blocks:
                self._stream.audio(b)
            rows, self.ir_rows = self.ir_rows, []
            for r in rows:
                self._stream.ir(r)

    def result(self, *, daq_t_first_ns: int | None = None, audio_scale: float = 1.0,
               truncated: bool = False) -> Derived:
        """Every table of the messages added so far (see ``derive_tables`` for the arguments); when
        streaming, the streamed files are closed and named in ``Derived.written``."""
        with self._lock:
            written: dict[str, int] = {}
            if self._stream is not None:
                st = self._stream
                if daq_t_first_ns is not None and int(daq_t_first_ns) != st.t_first_ns:
                    st.abort()
                    raise ValueError(f"streamed with the DAQ's first sample at {st.t_first_ns} ns, "
                                     f"finished with {daq_t_first_ns} ns")
                written, self.force_tare = st.close(), st.tare_dict()
                tables = self._small_tables()
            else:
                tables = self.tables(daq_t_first_ns, audio_scale)
        counts = {**written, **{k: v.num_rows for k, v in tables.items()}}  # force, audio, ir first either way
        return Derived(tables=tables, last_t_ns=self.last_t_ns, truncated=truncated, messages=self.messages,
                       counts=counts, force_tare=self.force_tare, written=[f"{k}.parquet" for k in written])

    def discard(self) -> None:
        """Remove the streamed tables' temporary files (a session that failed: ``acq recover`` redoes them)."""
        with self._lock:
            if self._stream is not None:
                self._stream.abort()

    def force(self, msg) -> None:
        codes = np.frombuffer(msg.data, dtype="<i2").reshape(-1, len(msg.channels))
        block = (int(msg.first_index), T.stamp_ns(msg.timestamp), msg.sample_rate, list(msg.channels),
                 np.asarray(msg.scale), codes)
        if self._stream is not None:
            self._stream.force(block)
        else:
            self.force_blocks.append(block)

    def audio(self, msg) -> None:
        block = (T.stamp_ns(msg.timestamp), msg.sample_rate, np.frombuffer(msg.data, "<i2"))
        if self._stream is not None:
            self._stream.audio(block)
        else:
            self.audio_blocks.append(block)

    def ir(self, msg) -> None:
        self._ir_row((T.stamp_ns(msg.timestamp), int(msg.frame_id.split(":")[-1]), msg.width, msg.height, msg.data))

    def _ir_row(self, row: tuple) -> None:
        if self._stream is not None:
            self._stream.ir(row)
        else:
            self.ir_rows.append(row)

    def add_ir(self, t_ns: int, frame_index: int, width: int, height: int, raw: bytes) -> None:
        """One IR frame's row, as ``add`` of its ``/thermal/raw`` message would give it."""
        with self._lock:
            self._count(1, int(t_ns))
            self._ir_row((int(t_ns), int(frame_index), int(width), int(height), raw))

    def add_robot(self, t_ns, q, q_cmd, tcp_pos, tcp_quat, tcp_pos_cmd) -> None:
        """The rows of ``len(t_ns)`` robot states at once, as ``add`` of their four messages each
        (``/robot/joint_states``, ``_commands``, ``/robot/tcp_pose``, ``_cmd``) would give them."""
        n = len(t_ns)
        if n == 0:
            return
        with self._lock:
            self._count(4 * n, int(np.max(t_ns)))
            self.rob["t_ns"].extend(np.asarray(t_ns, dtype=np.int64).tolist())
            self.rob["q"].extend(np.asarray(q, dtype=np.float64).tolist())
            self.rob["q_cmd"].extend(np.asarray(q_cmd, dtype=np.float64).tolist())
            pose = np.concatenate([np.asarray(tcp_pos, dtype=np.float64), np.asarray(tcp_quat, dtype=np.float64)], axis=1)
            self.rob["pose"].extend(map(tuple, pose.tolist()))
            self.rob["pos_cmd"].extend(map(tuple, np.asarray(tcp_pos_cmd, dtype=np.float64).tolist()))

    def add_spindle(self, t_ns, n_cmd, n_meas, fault) -> None:
        """The rows of ``len(t_ns)`` spindle states at once, as ``add`` of their messages would give them."""
        n = len(t_ns)
        if n == 0:
            return
        with self._lock:
            self._count(n, int(np.max(t_ns)))
            for k, v in (("t_ns", np.asarray(t_ns, dtype=np.int64)), ("n_cmd", np.asarray(n_cmd, dtype=np.float64)),
                         ("n_meas", np.asarray(n_meas, dtype=np.float64)), ("fault", np.asarray(fault, dtype=bool))):
                self.spin[k].extend(v.tolist())

    def joints(self, msg) -> None:
        self.rob["q"].append([j.position for j in msg.joints])
        self.rob["t_ns"].append(T.stamp_ns(msg.timestamp))

    def joints_cmd(self, msg) -> None:
        self.rob["q_cmd"].append([j.position for j in msg.joints])

    def tcp(self, msg) -> None:
        p, o = msg.pose.position, msg.pose.orientation
        self.rob["pose"].append((p.x, p.y, p.z, o.x, o.y, o.z, o.w))

    def tcp_cmd(self, msg) -> None:
        p = msg.pose.position
        self.rob["pos_cmd"].append((p.x, p.y, p.z))

    def spindle(self, msg) -> None:
        for k, v in (("t_ns", T.stamp_ns(msg.timestamp)), ("n_cmd", msg.n_cmd), ("n_meas", msg.n_meas),
                     ("fault", msg.fault)):
            self.spin[k].append(v)

    def truth_row(self, msg) -> None:
        for k in ("dT", "layer", "hardness", "depth_mm", "cutting"):
            self.truth[k].append(getattr(msg, k))
        self.truth["t_ns"].append(T.stamp_ns(msg.timestamp))

    def truth_ir(self, msg) -> None:
        self.tir["t_ns"].append(T.stamp_ns(msg.timestamp))
        self.tir["exposure_t_ns"].append(T.stamp_ns(msg.exposure))
        self.tir["occluded"].append(msg.occluded)

    def event(self, msg) -> None:
        self.events["t_ns"].append(T.stamp_ns(msg.timestamp))
        self.events["kind"].append(msg.name)
        self.events["level"].append(self.LEVELS.get(msg.level, "info"))
        self.events["detail"].append(msg.message)

    def tables(self, daq_t_first_ns: int | None, audio_scale: float) -> dict[str, pa.Table]:
        out: dict[str, pa.Table] = {}
        out["force"], self.force_tare = _force_table(self.force_blocks, daq_t_first_ns)
        out["audio"] = _audio_table(self.audio_blocks, self.force_blocks, daq_t_first_ns, audio_scale)
        out["ir"] = pa.Table.from_arrays(
            [pa.array([r[i] for r in self.ir_rows], type=f.type) for i, f in enumerate(S.IR)], schema=S.IR)
        return {**out, **self._small_tables()}

    def _small_tables(self) -> dict[str, pa.Table]:
        out = {"robot": _robot_table(self.rob),
               "spindle": pa.Table.from_pydict({k: self.spin[k] for k in S.SPINDLE.names}, schema=S.SPINDLE),
               "events": pa.Table.from_pydict({k: self.events[k] for k in S.EVENTS.names}, schema=S.EVENTS)}
        if self.truth["t_ns"]:
            out["truth"] = pa.Table.from_pydict({k: self.truth[k] for k in S.TRUTH.names}, schema=S.TRUTH)
        if self.tir["t_ns"]:
            out["truth_ir"] = pa.Table.from_pydict({k: self.tir[k] for k in S.TRUTH_IR.names}, schema=S.TRUTH_IR)
        return out


IR_BATCH = 16  # IR rows appended to their spool at a time: a third of the cost of one at a time


class _Stream:
    """The force, audio and IR spools of a streaming collector. Force blocks wait until the tare window
    is covered (``acq.tare``), then every block is tared and written as it comes."""

    def __init__(self, folder: Path, t_first_ns: int, audio_scale: float) -> None:
        self.t_first_ns, self.audio_scale = t_first_ns, audio_scale
        self.spools = {name: TableSpool(folder / f"{name}.parquet", schema, row_group_size(name))
                       for name, schema in (("force", S.FORCE), ("audio", S.AUDIO), ("ir", S.IR))}
        self.tare: ForceTare | None = None
        self.head: tuple | None = None  # (fs, names, scale) of the first force block
        self.waiting: list = []  # force blocks before the tare is known
        self.ir_rows: list = []  # IR rows not yet appended (IR_BATCH at a time)

    def force(self, block) -> None:
        first, _, fs, names, scale, codes = block
        if self.tare is None:
            self.head = (fs, names, scale)
            self.tare = ForceTare(names, scale, fs)
        if self.waiting is not None:
            self.waiting.append(block)
            self.tare.add(first, codes)
            if self.tare.offsets is None and first + len(codes) < self.tare.window_samples:
                return
            blocks, self.waiting = self.waiting, None
        else:
            blocks = [block]
        self.spools["force"].append(_force_columns(blocks, self.head, self.t_first_ns, self.tare.offsets))

    def audio(self, block) -> None:
        self.spools["audio"].append(_audio_columns([block], self.t_first_ns, self.audio_scale))

    def ir(self, row) -> None:
        self.ir_rows.append(row)
        if len(self.ir_rows) >= IR_BATCH:
            self._ir_out()

    def _ir_out(self) -> None:
        rows, self.ir_rows = self.ir_rows, []
        self.spools["ir"].append({f.name: [r[k] for r in rows] for k, f in enumerate(S.IR)})

    def close(self) -> dict[str, int]:
        if self.ir_rows:
            self._ir_out()
        if self.waiting:  # the session ended inside the tare window: no tare, force as recorded
            self.spools["force"].append(_force_columns(self.waiting, self.head, self.t_first_ns, None))
        self.waiting = None
        try:
            for spool in self.spools.values():
                spool.close()
            return {name: spool.rows for name, spool in self.spools.items()}
        except BaseException:
            self.abort()
            raise

    def tare_dict(self) -> dict | None:
        return None if self.tare is None else self.tare.to_dict()

    def abort(self) -> None:
        for spool in self.spools.values():
            spool.abort()


def derive_tables(mcap_path: Path, *, daq_t_first_ns: int | None = None, audio_scale: float = 1.0,
                  out: Path | None = None) -> Derived:
    """Read ``raw.mcap`` and build every table (see ``schemas.tables``).

    ``audio_scale`` [Pa per code] converts the pcm-s16 microphone codes (the manifest's audio channel).
    With ``out`` (a folder) and ``daq_t_first_ns`` known, force, audio and IR are written there as they
    are read (``TableCollector.stream_to``) and named in ``Derived.written``; the rest is returned.
    """
    got = TableCollector()
    if out is not None and daq_t_first_ns is not None:
        got.stream_to(out, daq_t_first_ns=daq_t_first_ns, audio_scale=audio_scale)
    truncated = False
    try:
        for topic, msg, log_time in _read_messages(Path(mcap_path)):
            if topic == "__truncated__":
                truncated = True
                break
            got.add(topic, msg, log_time)
    except BaseException:
        got.discard()
        raise
    return got.result(daq_t_first_ns=daq_t_first_ns, audio_scale=audio_scale, truncated=truncated)


def _t_first(force_blocks, daq_t_first_ns):
    if daq_t_first_ns is not None:
        return int(daq_t_first_ns)
    first, ts, fs = force_blocks[0][:3]
    return ts - round(first * 1e9 / fs)


def _force_table(blocks, daq_t_first_ns) -> tuple[pa.Table, dict | None]:
    """The force table in N / N m, tared (``acq.tare``), and the tare's record (None without force data)."""
    if not blocks:
        return S.FORCE.empty_table(), None
    t_first = _t_first(blocks, daq_t_first_ns)
    fs, names, scale = head = blocks[0][2:5]
    idx = np.concatenate([first + np.arange(len(c), dtype=np.int64) for first, _, _, _, _, c in blocks])
    codes = np.concatenate([c for *_, c in blocks])
    tare = ForceTare(names, scale, fs)
    early = idx < int(round(tare.window_s * fs))  # only the tare window is needed in float64
    tare.offsets = tare_offsets(idx[early], codes[early].astype(np.float64) * np.asarray(scale, dtype=np.float64), fs,
                                tare.window_s)
    del idx, codes
    return pa.Table.from_pydict(_force_columns(blocks, head, t_first, tare.offsets), schema=S.FORCE), tare.to_dict()


def _force_columns(blocks, head, t_first: int, offsets) -> dict[str, np.ndarray]:
    """Columns of the force table for ``blocks``: time [ns] and the six channels [N, N m], less the tare
    ``offsets`` (None: as recorded); ``head`` is (fs, names, scale) of the session's first block."""
    fs, names, scale = head
    idx = np.concatenate([first + np.arange(len(c), dtype=np.int64) for first, _, _, _, _, c in blocks])
    codes = blocks[0][5] if len(blocks) == 1 else np.concatenate([c for *_, c in blocks])
    scale32 = np.asarray(scale).astype(np.float32)
    offsets32 = None if offsets is None else offsets.astype(np.float32)
    cols = {"t_ns": t_first + np.round(idx * (1e9 / fs)).astype(np.int64)}
    del idx
    for ch in FORCE_CHANNELS:  # one channel at a time: no (n, 6) float copy beside the codes
        k = names.index(ch)
        v = codes[:, k].astype(np.float32) * scale32[k]
        if offsets32 is not None:
            v -= offsets32[k]
        cols[ch] = v
    return cols


def _audio_table(blocks, force_blocks, daq_t_first_ns, scale) -> pa.Table:
    if not blocks:
        return S.AUDIO.empty_table()
    t_first = _t_first(force_blocks, daq_t_first_ns) if force_blocks else blocks[0][0]
    return pa.Table.from_pydict(_audio_columns(blocks, t_first, scale), schema=S.AUDIO)


def _audio_columns(blocks, t_first: int, scale: float) -> dict[str, np.ndarray]:
    """Columns of the audio table for ``blocks``: time [ns] and sound pressure [Pa]."""
    fs = blocks[0][1]
    idx = np.concatenate([round((ts - t_first) * fs / 1e9) + np.arange(len(c), dtype=np.int64)
                          for ts, _, c in blocks])
    codes = np.concatenate([c for *_, c in blocks])
    return {"t_ns": t_first + np.round(idx * (1e9 / fs)).astype(np.int64),
            "p": codes.astype(np.float32) * np.float32(scale)}


def _robot_table(rob) -> pa.Table:
    m = min(len(rob["t_ns"]), len(rob["q_cmd"]), len(rob["pose"]), len(rob["pos_cmd"]))
    if m == 0:
        return S.ROBOT.empty_table()
    q = np.asarray(rob["q"][:m])
    qc = np.asarray(rob["q_cmd"][:m])
    pose = np.asarray(rob["pose"][:m])
    pc = np.asarray(rob["pos_cmd"][:m])
    cols = {"t_ns": np.asarray(rob["t_ns"][:m], dtype=np.int64)}
    for i in range(7):
        cols[f"q{i + 1}"] = q[:, i]
    for i in range(7):
        cols[f"q{i + 1}_cmd"] = qc[:, i]
    for i, c in enumerate(("x", "y", "z", "qx", "qy", "qz", "qw")):
        cols[c] = pose[:, i]
    for i, c in enumerate(("x_cmd", "y_cmd", "z_cmd")):
        cols[c] = pc[:, i]
    return pa.Table.from_pydict(cols, schema=S.ROBOT)


def write_tables(folder: Path, tables: dict[str, pa.Table], *, threads: int = 3) -> list[str]:
    """Write each table as ``<name>.parquet`` (temporary name, then rename), up to ``threads`` at once.
    Returns the file names, in the order of ``tables``."""
    def write(name: str, table: pa.Table) -> str:
        final = Path(folder) / f"{name}.parquet"
        tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}")
        pq.write_table(table, tmp, row_group_size=row_group_size(name), **parquet_options(table.schema))
        os.replace(tmp, final)
        return final.name

    if threads <= 1 or len(tables) <= 1:
        return [write(n, t) for n, t in tables.items()]
    # the largest first, so the small ones fill in beside them
    order = sorted(tables, key=lambda n: -tables[n].nbytes)
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="parquet") as pool:
        done = {n: pool.submit(write, n, tables[n]) for n in order}
        return [done[n].result() for n in tables]


def audio_scale(manifest_devices: dict) -> float:
    """Pa per ADC code of the microphone channel (``schemas.rig.AUDIO_CHANNEL``)."""
    for ch in manifest_devices["daq"]["channels"]:
        if ch["name"] == AUDIO_CHANNEL:
            return float(ch["scale"])
    raise KeyError(f"the DAQ has no microphone channel {AUDIO_CHANNEL!r}")
