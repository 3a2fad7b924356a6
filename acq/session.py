"""One session from a rig, through the one write path: the pipeline ``acq record`` and ``runtime run`` share.

Lifecycle (:class:`SessionRun`, also a context manager)::

    run = SessionRun(folder, rig, clock, manifest, threaded=...)
    run.open()              # the folder, the manifest (status "recording"), acq.log and the MCAP writer
    run.start_devices()     # connect and start every device; a failure closes what opened (DataError)
    while ...:
        got = run.route(t_ns)   # every device's new blocks -> the writer; returned to the caller
        run.pump()              # an unthreaded writer encodes here, in the caller's slack
    outcome = run.finish()  # devices stopped, stop event, tables derived, manifest with status and counters

Routing policy, the same for every caller: on a virtual clock the writer's queue may block (no data is
ever dropped); on the wall clock data blocks are offered without blocking, so a full queue can never
stall a loop, and each block refused is counted as a drop (a DAQ block also as a gap) with an event.
Events are always queued, blocking if need be: they are rare and must not be lost.

``record=False`` runs the same pipeline without recording (``acq.writer.NullWriter``): the folder holds
the manifest and ``acq.log`` only, and ``finish`` derives no tables.

A device whose ``read`` raises ``DeviceError`` is lost: it delivers nothing more, the loss is an
``error`` and a ``gap`` event, a note in the manifest and a gap in its counters, and the session ends
``incomplete``. ``acq record`` stops there; the runtime's watchdogs hold and retract first.
"""

from __future__ import annotations

import logging
import shutil
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from schemas import Manifest, sha256_file
from schemas.errors import DataError, UsageError
from schemas.rig import AUDIO_CHANNEL

from .clock import Clock, WallClock
from .derive import TableCollector, audio_scale, derive_tables, write_tables
from .devices.base import AnalogBlock, DeviceError, RobotBlock, SpindleBlock, ThermalFrame, TruthBlock
from .rig import Rig
from .tare import ForceTare
from .writer import McapSessionWriter, NullWriter, WriterError

log = logging.getLogger("acq")

MCAP_NAME = "raw.mcap"


class DeviceStartError(DataError):
    """A device failed to connect or start; nothing moved, and the session is closed as incomplete."""


@dataclass(frozen=True)
class DaqLayout:
    """Which DAQ channels are force (dynamometer) and which is the microphone, and every channel's scale."""

    force_idx: np.ndarray  # (n_force,) int column indices
    audio_idx: int | None
    scale: np.ndarray  # (n_channels,) code -> physical unit
    force_channels: tuple  # the AnalogChannel of each force column

    @classmethod
    def of(cls, daq) -> "DaqLayout":
        names = [c.name for c in daq.channels]
        audio = names.index(AUDIO_CHANNEL) if AUDIO_CHANNEL in names else None
        force = [i for i, n in enumerate(names) if n != AUDIO_CHANNEL]
        return cls(np.array(force, dtype=np.intp), audio, np.array([c.scale for c in daq.channels], dtype=float),
                   tuple(daq.channels[i] for i in force))


@dataclass
class Delivered:
    """What one :meth:`SessionRun.route` read: DAQ blocks as (t_first_ns, block), frames, state blocks."""

    daq: list[tuple[int, AnalogBlock]] = field(default_factory=list)
    frames: list[ThermalFrame] = field(default_factory=list)
    robot: list[RobotBlock] = field(default_factory=list)
    spindle: list[SpindleBlock] = field(default_factory=list)
    truth: list[TruthBlock] = field(default_factory=list)

    @property
    def samples(self) -> int:
        """DAQ samples delivered."""
        return sum(len(b.codes) for _, b in self.daq)


@dataclass
class SessionOutcome:
    """How a session ended: ``status`` (complete, incomplete, failed), the I/O ``error`` if it failed,
    the devices ``lost`` (family -> message) and the derived table row counts."""

    path: Path
    manifest: Manifest
    status: str
    error: str | None = None
    lost: dict[str, str] = field(default_factory=dict)
    derived_counts: dict = field(default_factory=dict)


def prepare_folder(folder: Path, overwrite: bool) -> None:
    """Create a new session folder; an existing one is replaced only with ``overwrite`` (else UsageError)."""
    if folder.exists():
        if not overwrite:
            raise UsageError(f"session folder {folder} exists (use --overwrite to replace it)")
        shutil.rmtree(folder)
    try:
        folder.mkdir(parents=True)
    except OSError as exc:
        raise UsageError(f"cannot create session folder {folder}: {exc.strerror}") from None


class SessionRun:
    """One session of ``rig`` on ``clock`` into ``folder`` (see the module docstring for the lifecycle).

    Parameters
    ----------
    folder : Path
        The session folder; it must not exist unless ``overwrite``.
    manifest : Manifest
        The session's manifest, filled by the caller (protocol, config); saved at open and at finish.
    threaded : bool
        The writer's own thread (best on the wall clock, where it works while the loop sleeps), or
        ``pump()`` from the caller's loop (best on a virtual clock: nothing runs beside a tick).
    record : bool
        Write the MCAP file and derive the tables (False: route only; see the module docstring).
    live : acq.live.LiveView, optional
        A live Foxglove view (``--live``): it is shown what is routed and every event, off the loop
        thread; its drops land in the manifest's notes. None (the default): no view, nothing changes.
    """

    def __init__(self, folder: Path, rig: Rig, clock: Clock, manifest: Manifest, *, overwrite: bool = False,
                 threaded: bool = True, flush_every_s: float = 0.5, record: bool = True, live=None) -> None:
        self.folder, self.rig, self.clock, self.manifest = Path(folder), rig, clock, manifest
        self.record = record
        self.overwrite, self.threaded, self.flush_every_s = overwrite, threaded, flush_every_s
        self.block = not isinstance(clock, WallClock)  # the routing policy (module docstring)
        self.lost: dict[str, str] = {}
        self.faults: list[str] = []
        self.writer: McapSessionWriter | NullWriter | None = None
        self.layout = DaqLayout.of(rig.daq)
        self.tare = ForceTare([c.name for c in self.layout.force_channels], self.layout.scale[self.layout.force_idx],
                              rig.daq.fs_hz)
        self._started: list = []
        self._handler: logging.Handler | None = None
        self._last_ns: dict[str, int] = {}
        self.outcome: SessionOutcome | None = None
        self.live = live
        self.live_drops: int | None = None  # the live view's drops in this session (None: no view)

    # ---- lifecycle --------------------------------------------------------------------------
    def open(self) -> "SessionRun":
        prepare_folder(self.folder, self.overwrite)
        self._handler = logging.FileHandler(self.folder / "acq.log")
        self._handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        log.addHandler(self._handler)
        self.manifest.save(self.folder)
        self.writer = (McapSessionWriter(self.folder / MCAP_NAME, flush_every_s=self.flush_every_s,
                                         threaded=self.threaded, collect=True) if self.record else NullWriter())
        self.writer.start()
        return self

    def start_devices(self) -> None:
        """Connect and start every device. On a ``DeviceError`` the devices that opened are closed, the
        session is finished as incomplete and :class:`DeviceStartError` is raised."""
        try:
            for dev in self.rig.devices:
                dev.connect()
                self._started.append(dev)
                dev.start(self.clock)
        except DeviceError as exc:
            message = f"device failed at start: {exc}"
            log.error("%s", message)
            self.event(self.clock.now_ns(), "error", {"message": str(exc)}, "error")
            self.faults.append(message)
            self.finish()
            raise DeviceStartError(str(exc)) from None
        self.manifest.devices["daq"]["t_first_ns"] = self.rig.daq.t_first_ns
        self.manifest.save(self.folder)
        if self.record:  # the long tables go to their files as they are written
            self.writer.collected.stream_to(self.folder, daq_t_first_ns=self.rig.daq.t_first_ns,
                                            audio_scale=audio_scale(self.manifest.devices))
        if self.live is not None:
            self.live.attach(self.layout, self.rig.daq.fs_hz, self.rig.daq.t_first_ns)

    def __enter__(self) -> "SessionRun":
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        if self.outcome is None:  # the caller's loop raised: close the session file with what it has
            if exc is not None:
                self.faults.append(f"stopped by {exc_type.__name__}: {exc}")
            self.finish()

    # ---- while it runs ----------------------------------------------------------------------
    def event(self, t_ns: int, kind: str, detail: dict | None = None, level: str = "info") -> None:
        self.writer.add_event(t_ns, kind, detail, level)
        if self.live is not None:
            self.live.event(t_ns, kind, detail, level)

    def pump(self) -> None:
        self.writer.pump()
        if self.live is not None:
            self.live.slack()

    def fault(self, message: str) -> None:
        """The caller ended the run on a fault (e.g. the runtime's retract): the session is incomplete."""
        self.faults.append(message)

    def route(self, t_ns: int) -> Delivered:
        """Read every device, write what it delivered, count what the writer refused; return it all."""
        rig, got = self.rig, Delivered()
        for blk in self._read(rig.daq):
            got.daq.append((self._write_daq(blk), blk))
        for fr in self._read(rig.camera):
            self._offer(rig.camera, self.writer.add_ir(fr, block=self.block), "ir", frame=fr.frame_index)
            got.frames.append(fr)
            self._last_ns["camera"] = fr.t_ns
        for rb in self._read(rig.robot):
            self._offer(rig.robot, self.writer.add_robot(rb, block=self.block), "robot", rows=len(rb.t_ns))
            got.robot.append(rb)
        for sb in self._read(rig.spindle):
            self._offer(rig.spindle, self.writer.add_spindle(sb, block=self.block), "spindle", rows=len(sb.t_ns))
            got.spindle.append(sb)
        if rig.truth is not None:
            for tb in rig.truth.read():
                self.writer.add_truth(tb)
                got.truth.append(tb)
            for ft in rig.truth.read_frames():
                self.writer.add_frame_truth(ft)
        for dev in rig.devices:
            for kind, level, detail in dev.counters.take_events():
                self.event(t_ns, kind, {"device": dev.family, **detail}, level)
        if self.live is not None:
            self.live.delivered(got, self.tare.offsets)
        return got

    def _read(self, dev) -> list:
        if dev.family in self.lost:
            return []
        try:
            return dev.read()
        except DeviceError as exc:
            self._lose(dev, str(exc))
            return []

    def _lose(self, dev, message: str) -> None:
        t = self.clock.now_ns()
        self.lost[dev.family] = message
        dev.counters.gaps += 1
        log.error("device lost: %s: %s; the other streams are kept and the session will be incomplete",
                  dev.family, message)
        self.event(t, "error", {"device": dev.family, "message": message}, "error")
        self.event(t, "gap", {"device": dev.family, "reason": "device lost",
                              "last_t_ns": self._last_ns.get(dev.family)}, "warning")

    def _write_daq(self, blk: AnalogBlock) -> int:
        daq, lay, w = self.rig.daq, self.layout, self.writer
        t_first = daq.t_first_ns + round(blk.first_index * 1e9 / daq.fs_hz)
        ok = w.add_force(t_first, blk.first_index, daq.fs_hz, list(lay.force_channels), blk.codes[:, lay.force_idx],
                         block=self.block)
        if ok and lay.audio_idx is not None:
            ok = w.add_audio(t_first, daq.fs_hz, blk.codes[:, lay.audio_idx], block=self.block)
        if not ok:
            daq.counters.gaps += 1
        self._offer(daq, ok, "daq", first_index=blk.first_index, samples=len(blk.codes))
        if self.tare.add(blk.first_index, blk.codes[:, lay.force_idx]):
            self.event(t_first, "tare", self.tare.to_dict())
        if len(blk.codes):
            self._last_ns["daq"] = t_first
        return t_first

    @staticmethod
    def _offer(dev, accepted: bool, stream: str, **detail) -> None:
        if not accepted:
            dev.counters.drops += 1
            dev.counters.events.append(("drop", "warning", {"stream": stream, **detail}))

    # ---- the end ----------------------------------------------------------------------------
    def finish(self, *, stopped_early: bool = False) -> SessionOutcome:
        """Stop the devices, write the stop event, close the MCAP file, derive the tables and save the
        manifest: ``complete`` unless stopped early, a device was lost or a fault was reported
        (``incomplete``), or writing failed (``failed``, the data so far kept for ``acq recover``)."""
        if self.outcome is not None:
            return self.outcome
        # the session ends when it stops acquiring, not when the devices have closed: closing four served
        # devices on a busy machine takes longer than the DAQ block that acq check allows for at the end
        t_stop = self.clock.now_ns()
        self._close_devices()
        error = self._close_writer(t_stop, stopped_early)
        notes = self.manifest.notes
        notes.extend(f"device lost: {fam}: {msg}" for fam, msg in self.lost.items())
        notes.extend(self.faults)
        if self.live is not None:
            self.live_drops = self.live.detach()
            notes.append(f"live view: {self.live_drops} messages dropped (live_drops)")
        if error is not None:
            if self.record:
                self.writer.collected.discard()  # acq recover derives the tables from raw.mcap
            self.outcome = self._failed(error, t_stop)
        else:
            status = "incomplete" if stopped_early or self.lost or self.faults else "complete"
            if self.record:
                derived = finalise_session(self.folder, self.manifest, status=status, stop_ns=t_stop,
                                           collected=self.writer.collected)
            else:
                self.manifest.status, self.manifest.stop_ns, derived = status, t_stop, {}
            self._save_counters()
            self.outcome = SessionOutcome(self.folder, self.manifest, self.manifest.status, None, dict(self.lost),
                                          derived)
            log.info("session %s %s: %s", self.manifest.session_id, self.manifest.status, derived)
        if self.record:
            self.writer.collected = None  # the messages are in the tables (or the session failed): let them go
        self._detach_log()
        return self.outcome

    def _close_devices(self) -> None:
        for dev in self._started:
            try:
                dev.stop()
                dev.close()
            except Exception as exc:  # noqa: BLE001 - a failing close must not lose the session
                log.error("closing %s failed: %s", dev.family, exc)
        self._started = []

    def _close_writer(self, t_stop: int, stopped_early: bool) -> str | None:
        error = None
        try:
            self.event(t_stop, "stop", {"stopped_early": bool(stopped_early), "lost": sorted(self.lost),
                                        "faults": list(self.faults)})
        except WriterError as exc:
            error = f"I/O error while recording: {exc}"
        try:
            self.writer.finish()
        except WriterError as exc:
            error = error or f"I/O error while recording: {exc}"
        return error

    def _failed(self, error: str, t_stop: int) -> SessionOutcome:
        log.error("%s; the data written so far is kept, run `acq recover %s`", error, self.folder)
        m = self.manifest
        m.status, m.stop_ns = "failed", t_stop
        m.notes.append(error)
        self._save_counters()
        return SessionOutcome(self.folder, m, "failed", error, dict(self.lost))

    def _save_counters(self) -> None:
        for dev in self.rig.devices:
            self.manifest.counters["drops"][dev.family] = dev.counters.drops
            self.manifest.counters["gaps"][dev.family] = dev.counters.gaps
        try:
            self.manifest.save(self.folder)
        except OSError as exc:
            log.error("could not update the manifest: %s", exc)

    def _detach_log(self) -> None:
        if self._handler is not None:
            log.removeHandler(self._handler)
            self._handler.close()
            self._handler = None


def finalise_session(folder: Path, manifest: Manifest, *, status: str, stop_ns: int | None = None,
                     collected: TableCollector | None = None) -> dict:
    """Derive the tables (from ``collected``, the writer's collector, or else by reading ``raw.mcap``),
    hash every file, and save the manifest with ``status``. Returns the derived row counts per table."""
    kw = {"daq_t_first_ns": manifest.devices["daq"].get("t_first_ns"), "audio_scale": audio_scale(manifest.devices)}
    derived = (collected.result(**kw) if collected is not None
               else derive_tables(folder / MCAP_NAME, out=folder, **kw))
    names = derived.written + write_tables(folder, derived.tables)
    manifest.status = status
    if derived.force_tare is not None:
        manifest.devices["daq"]["tare"] = derived.force_tare
    manifest.stop_ns = stop_ns if stop_ns is not None else derived.last_t_ns
    manifest.counters["samples"] = derived.counts
    files = [MCAP_NAME] + sorted(names)
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="sha256") as pool:  # hashlib releases the GIL
        digests = list(pool.map(lambda n: sha256_file(folder / n), files))
    manifest.files = {n: {"sha256": d, "bytes": (folder / n).stat().st_size} for n, d in zip(files, digests)}
    if derived.truncated:
        manifest.notes.append("raw.mcap ended in an incomplete chunk; data after the last whole chunk is lost")
    manifest.save(folder)
    return derived.counts
