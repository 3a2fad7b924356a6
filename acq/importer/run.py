"""``acq import``: one recording made elsewhere -> one session of format v1 (status ``imported``).

The streams go through the project's own MCAP writer (``acq.writer.McapSessionWriter``) in time order,
one DAQ block at a time, and the tables are derived from the messages it writes by
``acq.session.finalise_session``, exactly as a recording's. Everything is written into a temporary
folder next to the target, renamed at the end; on any fault it is removed, so no partial session is left.
"""

from __future__ import annotations

import os
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from schemas import SOFTWARE_VERSION, Manifest, sha256_file
from schemas.errors import DataError, UsageError
from schemas.rig import AUDIO_CHANNEL, IR_HEIGHT, IR_KELVIN_SCALE, IR_WIDTH

from ..derive import audio_scale
from ..devices.base import RobotBlock, ThermalFrame
from ..session import MCAP_NAME, finalise_session
from ..writer import McapSessionWriter, WriterError
from .actions import action_events
from .mapping import Mapping, load_mapping
from .sources import Sources, open_sources


@dataclass(frozen=True)
class ImportConfig:
    """``mapping`` file -> a session in ``out`` (folder ``session_id``, default the mapping's)."""

    mapping: Path
    out: Path
    session_id: str | None = None
    overwrite: bool = False
    block_s: float = 1.0  # DAQ seconds per MCAP block


IMPORT_CHUNK_BYTES = 4 << 20  # raw.mcap's chunk size for an import (a recording's is 1 MiB)


@dataclass
class ImportResult:
    path: Path
    manifest: Manifest
    seconds: float  # wall time of the import [s]
    recording_s: float  # span of the recording [s]


def run_import(cfg: ImportConfig) -> ImportResult:
    """Import one recording. Raises MappingError/UsageError (exit 2) or DataError (exit 1); nothing is
    left in ``cfg.out`` then."""
    t_start = time.perf_counter()
    m = load_mapping(cfg.mapping)
    sid = cfg.session_id or m.session_id
    target = Path(cfg.out) / sid
    if target.exists() and not cfg.overwrite:
        raise UsageError(f"session folder {target} exists (use --overwrite to replace it)")
    try:
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create output folder {cfg.out}: {exc.strerror}") from None
    tmp = Path(cfg.out) / f".{sid}.importing-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        with open_sources(m) as src:
            manifest = write_session(tmp, m, src, sid, cfg.block_s)
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    span = (manifest.stop_ns - manifest.start_ns) / 1e9
    return ImportResult(target, manifest, time.perf_counter() - t_start, span)


def write_session(folder: Path, m: Mapping, src: Sources, sid: str, block_s: float) -> Manifest:
    """The session's folder: manifest, raw.mcap through the session writer, derived tables, hashes."""
    folder.mkdir(parents=True)
    daq = src.daq
    t0 = daq.t_first_ns
    t_stop = int(daq.sample_t_ns(np.array([daq.n_samples]))[0])
    # chunks of 4 MiB closed by size alone: the import is written whole or removed, so no chunk needs closing
    # early for a recovery, and fewer, larger chunks cost less to close (docs/import.md)
    writer = McapSessionWriter(folder / MCAP_NAME, threaded=False, collect=True, chunk_size=IMPORT_CHUNK_BYTES,
                               flush_every_s=None, mcap_thread=True)
    writer.collected.stream_to(folder, daq_t_first_ns=t0, audio_scale=audio_scale(devices(m, src)))
    try:
        # the sources' SHA-256 on the second core while the streams are written (hashlib releases the GIL)
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="sha256") as pool:
            hashes = pool.submit(source_files, m)
            try:
                with writer:
                    writer.add_event(t0, "start", {"session_id": sid, "source": "acq import"})
                    for t, detail in action_events(m, t0):
                        writer.add_event(t, "action", detail)
                    write_streams(writer, src, max(1, int(block_s * daq.fs_hz)))
                    writer.add_event(t_stop, "stop", {"stopped_early": False, "lost": [], "faults": []})
            except WriterError as exc:
                raise DataError(f"writing {folder / MCAP_NAME} failed: {exc}") from None
            manifest = build_manifest(m, src, sid, t0, t_stop, hashes.result())
    except BaseException:
        writer.collected.discard()  # the caller removes the folder; the table threads stop here
        raise
    finalise_session(folder, manifest, status="imported", stop_ns=t_stop, collected=writer.collected)
    return manifest


def write_streams(writer: McapSessionWriter, src: Sources, block: int) -> None:
    """Every stream in time order: each DAQ block, then the frames and states up to its end."""
    daq = src.daq
    names = [c.name for c in daq.channels]
    audio = names.index(AUDIO_CHANNEL)
    force = [i for i in range(len(names)) if i != audio]
    chans = [daq.channels[i] for i in force]
    frames = src.frames.frames() if src.frames is not None else iter(())
    cursor = {"ir": 0, "robot": 0, "spindle": 0}
    for first, codes in daq.blocks(block):
        t_first = int(daq.sample_t_ns(np.array([first]))[0])
        writer.add_force(t_first, first, daq.fs_hz, chans, codes[:, force])
        writer.add_audio(t_first, daq.fs_hz, codes[:, audio])
        end = int(daq.sample_t_ns(np.array([first + len(codes)]))[0])
        _upto(writer, src, frames, cursor, end)
        writer.pump()
    _upto(writer, src, frames, cursor, np.iinfo(np.int64).max)
    writer.pump()


def _upto(writer: McapSessionWriter, src: Sources, frames, cursor: dict, end: int) -> None:
    """Write the frames and state rows before ``end`` [ns] not yet written."""
    t = src.frame_t_ns
    while cursor["ir"] < len(t) and t[cursor["ir"]] < end:
        k = cursor["ir"]
        writer.add_ir(ThermalFrame(int(t[k]), k, next(frames)))
        cursor["ir"] += 1
    for key, blk in (("robot", src.robot), ("spindle", src.spindle)):
        a = cursor[key]
        b = int(np.searchsorted(blk.t_ns, end, side="left"))
        if b > a:
            part = type(blk)(*(getattr(blk, f)[a:b] for f in blk.__dataclass_fields__))
            (writer.add_robot if isinstance(blk, RobotBlock) else writer.add_spindle)(part)
            cursor[key] = b


def build_manifest(m: Mapping, src: Sources, sid: str, t0: int, t_stop: int, sources: list[dict]) -> Manifest:
    steps = [{"t_s": s[0], "v_f": s[1], "n": s[2], "a_p": s[3]} for s in m.actions.steps]
    first = steps[0] if steps else {"v_f": None, "n": None, "a_p": None}
    return Manifest(
        session_id=sid, specimen=dict(m.specimen), rig=dict(m.rig), devices=devices(m, src),
        protocol={"name": "imported", "v_f": first["v_f"], "n": first["n"], "a_p": first["a_p"],
                  "duration_s": (t_stop - t0) / 1e9, "schedule": steps[1:],
                  "tool": {"id": m.rig.get("tool_id"), "removed_mm3_at_start": None, "changed": False}},
        clock={"kind": "wall", "origin_unix_ns": t0, "source": "imported: the DAQ's clock"},
        software={"name": "rl-macro", "version": SOFTWARE_VERSION,
                  "config": {"command": "acq import", "mapping": str(m.path)}},
        start_ns=t0, status="recording", provenance=provenance(m, src, sources))


def devices(m: Mapping, src: Sources) -> dict:
    daq, fr = src.daq, src.frames
    t = src.frame_t_ns
    fps = m.thermal.fps or (round(1e9 / float(np.median(np.diff(t))), 6) if len(t) > 1 else 0.0)
    cal = dict(m.thermal.calibration) | {"raw_per_kelvin": IR_KELVIN_SCALE}
    rate = lambda b: round(1e9 / float(np.median(np.diff(b.t_ns))), 6) if len(b.t_ns) > 1 else 0.0  # noqa: E731
    return {
        "daq": {"backend": "import", "model": m.daq.model, "fs_hz": daq.fs_hz, "bits": 16, "t_first_ns": daq.t_first_ns,
                "channels": [c.to_dict() for c in daq.channels]},
        "thermal_camera": {"backend": "import", "model": m.thermal.model, "width": fr.width if fr else IR_WIDTH,
                           "height": fr.height if fr else IR_HEIGHT, "fps": fps, "layout": "raw16",
                           "calibration": cal},
        "robot": {"backend": "import", "model": m.robot.model, "rate_hz": rate(src.robot)},
        "spindle": {"backend": "import", "model": m.spindle.model, "rate_hz": rate(src.spindle)},
    }


def source_files(m: Mapping) -> list[dict]:
    """Each source file the mapping names, with its SHA-256 and size."""
    return [{"path": str(p), "sha256": sha256_file(p), "bytes": p.stat().st_size} for p in m.source_files()]


def provenance(m: Mapping, src: Sources, files: list[dict]) -> dict:
    """The source files (``source_files``), the mapping (path, SHA-256, text) and the streams' alignment."""
    return {"tool": "acq import", "mapping": {"path": str(m.path), "sha256": sha256_file(m.path), "text": m.text},
            "sources": files, "readers": {"daq": m.daq.reader, "thermal": m.thermal.reader,
                                          "robot": m.robot.reader, "spindle": m.spindle.reader},
            "alignment": src.alignment}


__all__ = ["ImportConfig", "ImportResult", "run_import"]
