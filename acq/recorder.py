"""``acq record``: one session from a rig into MCAP, then Parquet tables and the manifest.

Keep the CLI thin: options -> ``RecordConfig`` -> ``record(config)``.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import threading
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from schemas import SOFTWARE_VERSION, Manifest, sha256_file
from schemas.rig import check_action

from .clock import Clock, VirtualClock, WallClock
from .derive import audio_scale, derive_tables, write_tables
from .devices.base import DeviceError
from .rig import Rig
from .writer import McapSessionWriter, WriterError

log = logging.getLogger("acq")

MCAP_NAME = "raw.mcap"


class UsageError(ValueError):
    """Bad input from the user (exit code 2)."""


@dataclass(frozen=True)
class ScheduleStep:
    t_s: float  # since the start of the session
    v_f: float  # mm/s
    n: float  # rpm
    a_p: float  # mm


@dataclass(frozen=True)
class RecordConfig:
    out: Path
    specimen: str = "rib-01"
    rig: str = "twin"
    protocol: str = "line"
    v_f: float = 3.0
    n: float = 20000.0
    a_p: float = 1.0
    duration_s: float | None = None
    seed: int = 0
    realtime: bool = False
    schedule: tuple[ScheduleStep, ...] = ()
    session_id: str | None = None
    overwrite: bool = False
    block_s: float | None = None  # loop period [s]; default 0.1 (wall clock) or 0.5 (virtual)
    flush_every_s: float = 0.5

    def to_dict(self) -> dict:
        d = asdict(self)
        d["out"] = str(self.out)
        return d


@dataclass
class Progress:
    elapsed_s: float
    duration_s: float
    samples: int
    drops: int
    mb_written: float


@dataclass
class RecordResult:
    path: Path
    manifest: Manifest
    stopped_early: bool = False
    error: str | None = None
    derived_counts: dict = field(default_factory=dict)


def default_session_id(cfg: RecordConfig) -> str:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
    return f"{cfg.specimen}_{cfg.protocol}_vf{cfg.v_f:g}_n{cfg.n:g}_ap{cfg.a_p:g}_s{cfg.seed}_{stamp}"


def validate_config(cfg: RecordConfig) -> None:
    """Raise ``UsageError`` naming the first bad value; touches nothing on disk."""
    try:
        check_action(cfg.v_f, cfg.n, cfg.a_p)
        for step in cfg.schedule:
            check_action(step.v_f, step.n, step.a_p)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if cfg.duration_s is not None and not cfg.duration_s > 0:
        raise UsageError(f"--duration must be positive, got {cfg.duration_s:g} s")
    if cfg.protocol not in ("line",):
        raise UsageError(f"unknown protocol {cfg.protocol!r} (acq record knows: line)")
    out = Path(cfg.out)
    probe = out
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise UsageError(f"output folder {out} is not a folder ({probe} is a file)")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise UsageError(f"output folder {probe} is not writable")


def make_rig(cfg: RecordConfig) -> Rig:
    """``twin`` (the embedded default) or a TOML rig file (``data/rigs/paper.toml``)."""
    if str(cfg.rig).endswith(".toml"):
        from .real_rig import RigFromFile
        from .rigfile import RigFileError

        try:
            return RigFromFile(cfg.rig, specimen=cfg.specimen, seed=cfg.seed)
        except (RigFileError, OSError) as exc:
            raise UsageError(str(exc)) from None
    if cfg.rig == "twin":
        from .devices.twin import TwinRig

        try:
            return TwinRig(cfg.specimen, seed=cfg.seed, v_f=cfg.v_f, n=cfg.n, a_p=cfg.a_p, protocol=cfg.protocol)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    raise UsageError(f"unknown rig {cfg.rig!r} (use 'twin' or a rig file such as data/rigs/paper.toml)")


class _Stop:
    """Turns SIGINT/SIGTERM into a flag the loop checks, so the session is closed cleanly."""

    def __init__(self):
        self.flag = threading.Event()
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, lambda *_: self.flag.set())
        return self

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def record(cfg: RecordConfig, progress: Callable[[Progress], None] | None = None,
           rig: Rig | None = None) -> RecordResult:
    """Record one session. Raises ``UsageError`` before creating anything when the input is bad."""
    validate_config(cfg)
    rig = rig or make_rig(cfg)
    session_id = cfg.session_id or default_session_id(cfg)
    folder = Path(cfg.out) / session_id
    if folder.exists():
        if not cfg.overwrite:
            raise UsageError(f"session folder {folder} exists (use --overwrite to replace it)")
        shutil.rmtree(folder)
    duration = float(cfg.duration_s or rig.protocol_duration_s())
    clock: Clock = WallClock() if (cfg.realtime or rig.needs_wall_clock) else VirtualClock()
    try:
        folder.mkdir(parents=True)
    except OSError as exc:
        raise UsageError(f"cannot create session folder {folder}: {exc.strerror}") from None
    handler = logging.FileHandler(folder / "acq.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    try:
        return _record(cfg, rig, session_id, folder, duration, clock, progress)
    finally:
        log.removeHandler(handler)
        handler.close()


def _record(cfg, rig, session_id, folder, duration, clock, progress) -> RecordResult:
    t0 = clock.now_ns()
    manifest = Manifest(
        session_id=session_id,
        specimen={"id": cfg.specimen, "kind": cfg.specimen.split("-")[0]},
        rig=rig.describe(),
        devices={d.family: d.describe() for d in rig.devices if d.family != "truth"},
        protocol={"name": cfg.protocol, "v_f": cfg.v_f, "n": cfg.n, "a_p": cfg.a_p, "duration_s": duration,
                  "schedule": [asdict(s) for s in cfg.schedule]},
        clock=clock.describe(),
        software={"name": "rl-macro", "version": SOFTWARE_VERSION, "config": cfg.to_dict()},
        seed=cfg.seed,
        start_ns=t0,
    )
    manifest.save(folder)
    log.info("recording %s for %.2f s on %s", session_id, duration, rig.name)
    writer = McapSessionWriter(folder / MCAP_NAME, flush_every_s=cfg.flush_every_s)
    writer.start()
    error: str | None = None
    stopped_early = False
    samples = 0
    schedule = sorted(cfg.schedule, key=lambda s: s.t_s)
    with _Stop() as stop:
        try:
            for dev in rig.devices:
                dev.connect()
                dev.start(clock)
            manifest.devices["daq"]["t_first_ns"] = rig.daq.t_first_ns
            manifest.save(folder)
            writer.add_event(t0, "start", {"session_id": session_id})
            writer.add_event(t0, "action", {"v_f": cfg.v_f, "n": cfg.n, "a_p": cfg.a_p, "source": "protocol"})
            t_end = t0 + int(round(duration * 1e9))
            block_ns = int(round((cfg.block_s or (0.1 if cfg.realtime else 0.5)) * 1e9))
            t = t0
            while t < t_end:
                if stop.flag.is_set():
                    stopped_early = True
                    log.warning("stop requested at %.2f s; closing the session", (t - t0) / 1e9)
                    break
                t_next = min(t + block_ns, t_end)
                while schedule and t0 + int(schedule[0].t_s * 1e9) <= t_next:
                    step = schedule.pop(0)
                    t_step = max(t, t0 + int(step.t_s * 1e9))
                    rig.poll(t_step)
                    samples += _drain(rig, writer)
                    rig.apply_action(step.v_f, step.n, step.a_p)
                    writer.add_event(t_step, "action", {"v_f": step.v_f, "n": step.n, "a_p": step.a_p,
                                                        "source": "schedule"})
                clock.sleep_until(t_next)
                rig.poll(t_next)
                samples += _drain(rig, writer)
                t = t_next
                if progress:
                    progress(Progress((t - t0) / 1e9, duration, samples, _drops(rig),
                                      writer.file_bytes / 1e6))
        except (WriterError, OSError) as exc:
            error = f"I/O error while recording: {exc}"
        except DeviceError as exc:  # a device lost mid-run: keep the rest, close as incomplete
            stopped_early = True
            message = f"device lost: {exc}"
            log.error("%s; the other streams are kept and the session is closed as incomplete", message)
            manifest.notes.append(message)
            try:
                for dev in rig.devices:
                    for kind, level, detail in dev.counters.take_events():
                        writer.add_event(clock.now_ns(), kind, {"device": dev.family, **detail}, level)
                writer.add_event(clock.now_ns(), "error", {"message": message}, "error")
            except WriterError as werr:
                error = f"I/O error while recording: {werr}"
        finally:
            for dev in rig.devices:
                try:
                    dev.stop()
                    dev.close()
                except Exception as exc:  # a failing close must not lose the session
                    log.error("closing %s failed: %s", dev.family, exc)
    t_stop = clock.now_ns()
    if error is None:
        try:
            writer.add_event(t_stop, "stop", {"stopped_early": stopped_early})
        except WriterError as exc:
            error = f"I/O error while recording: {exc}"
    try:
        writer.finish()
    except WriterError as exc:
        error = error or f"I/O error while recording: {exc}"
    if error is not None:
        log.error("%s; the data written so far is kept, run `acq recover %s`", error, folder)
        manifest.status = "failed"
        manifest.stop_ns = t_stop
        manifest.notes.append(error)
        _try_save(manifest, folder)
        return RecordResult(folder, manifest, stopped_early, error)
    result = finalise_session(folder, manifest, status="incomplete" if stopped_early else "complete",
                              stop_ns=t_stop)
    result.stopped_early = stopped_early
    for dev in rig.devices:
        manifest.counters["drops"][dev.family] = dev.counters.drops
        manifest.counters["gaps"][dev.family] = dev.counters.gaps
    manifest.save(folder)
    log.info("session %s %s: %s", session_id, manifest.status, result.derived_counts)
    return result


def finalise_session(folder: Path, manifest: Manifest, *, status: str, stop_ns: int | None = None) -> RecordResult:
    """Derive the tables from ``raw.mcap``, hash every file, and save the manifest with ``status``."""
    derived = derive_tables(folder / MCAP_NAME, daq_t_first_ns=manifest.devices["daq"].get("t_first_ns"),
                            audio_scale=audio_scale(manifest.devices))
    names = write_tables(folder, derived.tables)
    manifest.status = status
    manifest.stop_ns = stop_ns if stop_ns is not None else derived.last_t_ns
    manifest.counters["samples"] = derived.counts
    manifest.files = {n: {"sha256": sha256_file(folder / n), "bytes": (folder / n).stat().st_size}
                      for n in [MCAP_NAME] + sorted(names)}
    if derived.truncated:
        manifest.notes.append("raw.mcap ended in an incomplete chunk; data after the last whole chunk is lost")
    manifest.save(folder)
    return RecordResult(folder, manifest, derived_counts=derived.counts)


def _drain(rig: Rig, writer: McapSessionWriter) -> int:
    n = 0
    daq = rig.daq
    force_idx = [i for i, c in enumerate(daq.channels) if c.name != "p"]
    audio_idx = [i for i, c in enumerate(daq.channels) if c.name == "p"]
    for blk in daq.read():
        t_first = daq.t_first_ns + round(blk.first_index * 1e9 / daq.fs_hz)
        writer.add_force(t_first, blk.first_index, daq.fs_hz, [daq.channels[i] for i in force_idx],
                         blk.codes[:, force_idx])
        if audio_idx:
            writer.add_audio(t_first, daq.fs_hz, blk.codes[:, audio_idx[0]])
        n += len(blk.codes)
    for fr in rig.camera.read():
        if not writer.add_ir(fr, block=not isinstance(rig.camera.clock, WallClock)):
            rig.camera.counters.drops += 1
            rig.camera.counters.events.append(("drop", "warning", {"stream": "ir", "frame": fr.frame_index}))
    for rb in rig.robot.read():
        writer.add_robot(rb)
    for sb in rig.spindle.read():
        writer.add_spindle(sb)
    if rig.truth is not None:
        for tb in rig.truth.read():
            writer.add_truth(tb)
        for ft in rig.truth.read_frames():
            writer.add_frame_truth(ft)
    for dev in rig.devices:
        for kind, level, detail in dev.counters.take_events():
            writer.add_event(rig.daq.clock.now_ns(), kind, {"device": dev.family, **detail}, level)
    return n


def _drops(rig: Rig) -> int:
    return sum(d.counters.drops for d in rig.devices)


def _try_save(manifest: Manifest, folder: Path) -> None:
    try:
        manifest.save(folder)
    except OSError as exc:
        log.error("could not update the manifest: %s", exc)
