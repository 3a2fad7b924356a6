"""``acq info``, ``acq check`` and ``acq recover``: look at, validate and repair a session."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from schemas import SessionFormatError, load_manifest, open_session, sha256_file
from schemas.manifest import MANIFEST_NAME
from schemas.tables import EVENT_KINDS

from .recorder import RecordResult
from .session import MCAP_NAME, finalise_session


def session_info(path: Path) -> dict:
    """Streams, rates, duration, drops and gaps of a session."""
    s = open_session(path)
    m = s.manifest
    duration = m.duration_s or 0.0
    streams = {}
    for name in ("force", "audio", "ir", "robot", "spindle", "events", "truth"):
        tp = s.table_path(name)
        if not tp.exists():
            continue
        rows = pq.ParquetFile(tp).metadata.num_rows
        t = pq.read_table(tp, columns=["t_ns"]).column("t_ns").to_numpy()
        span = (t[-1] - t[0]) / 1e9 if len(t) > 1 else 0.0
        rate = (len(t) - 1) / span if span > 0 else 0.0
        streams[name] = {"rows": rows, "rate_hz": round(rate, 3), "span_s": round(span, 3),
                         "mb": round(tp.stat().st_size / 1e6, 3)}
    gaps = int(s.events.filter(s.events["kind"] == "gap").height)
    out = {"session_id": m.session_id, "status": m.status, "specimen": m.specimen["id"], "rig": m.rig.get("name"),
           "protocol": m.protocol, "duration_s": round(duration, 3), "streams": streams,
           "drops": m.counters.get("drops", {}), "gaps": m.counters.get("gaps", {}), "gap_events": gaps,
           "mcap_mb": round((s.path / MCAP_NAME).stat().st_size / 1e6, 3)}
    prov = m.provenance or {}
    if prov.get("tool") == "acq import":
        out["imported"] = {"sources": len(prov.get("sources", [])), "mapping": prov.get("mapping", {}).get("path"),
                           "ir_clock": prov.get("alignment", {}).get("thermal", {})}
    return out


def ir_clock_line(al: dict) -> str:
    """One line on how an imported session's IR frames were put on the DAQ clock (``acq info``)."""
    method = str(al.get("method", "none"))
    if method == "trigger":
        return f"IR clock: from the trigger channel {al.get('channel')!r} (within one DAQ sample)"
    if method.startswith("onset"):
        flag = ("; FLAGGED: the fit broke the physical window, not to be trusted" if not al.get("consistent", True)
                else "; WEAK: uncertain by more than one feature hop" if al.get("weak") else "")
        where = ", at the robot's tool tip" if al.get("source") == "tool tip" else ", from the frames' hot spot"
        return (f"IR clock: estimated from the cut, offset {al['offset_s']:+.3f} s +/- {al['uncertainty_s']:.3f} s"
                f"{where}{flag}")
    if method == "declared":
        return f"IR clock: declared in the mapping (offset {al.get('offset_s', 0.0):+.3f} s)"
    return "IR clock: no IR stream"


@dataclass
class CheckReport:
    ok: bool
    faults: list[str]
    checks: list[str]


def check_session(path: Path) -> CheckReport:
    """Validate a session: manifest, schemas, hashes, timestamps, sample counts, MCAP readability."""
    faults: list[str] = []
    checks: list[str] = []
    try:
        s = open_session(path, verify_hashes=True)
    except SessionFormatError as exc:
        return CheckReport(False, [str(exc)], checks)
    checks.append("manifest, table schemas and SHA-256 of every file")
    m = s.manifest
    for name in ("force", "audio", "ir", "robot", "spindle", "truth"):
        tp = s.table_path(name)
        if not tp.exists():
            continue
        t = pq.read_table(tp, columns=["t_ns"]).column("t_ns").to_numpy()
        if len(t) == 0:
            faults.append(f"{tp.name}: no rows")
            continue
        d = np.diff(t)
        if len(d) and d.min() <= 0:
            k = int(np.argmin(d))
            faults.append(f"{tp.name}: timestamps not strictly increasing at row {k + 1}")
    checks.append("timestamps strictly increase in every stream")
    unknown = sorted(set(s.events["kind"].to_list()) - set(EVENT_KINDS))
    if unknown:
        faults.append(f"events.parquet: unknown event kind {unknown[0]!r}")
    checks.append("every event kind is one of the format's")
    if m.status == "complete" and m.duration_s:
        fs = float(m.devices["daq"]["fs_hz"])
        n_force = len(s.force)
        t_first = m.devices["daq"].get("t_first_ns") or m.start_ns
        expected = int(round((m.stop_ns - t_first) * fs / 1e9))
        gaps = sum(m.counters.get("gaps", {}).values())
        # a real DAQ delivers in blocks: the last block may still be in its buffer at stop
        if gaps == 0 and not (expected - 0.15 * fs <= n_force <= expected + 1):
            faults.append(f"force.parquet: {n_force} samples, expected {expected} (rate x duration)")
        if len(s.audio) != n_force:
            faults.append(f"audio.parquet: {len(s.audio)} samples but force has {n_force}")
        checks.append("DAQ sample count equals rate x duration")
    try:
        from mcap.reader import make_reader

        with open(s.path / MCAP_NAME, "rb") as fh:
            summary = make_reader(fh).get_summary()
        if summary is None or summary.statistics is None:
            faults.append(f"{MCAP_NAME}: no summary section (recorder did not finish; run acq recover)")
        checks.append("raw.mcap opens with the official mcap reader")
    except Exception as exc:  # noqa: BLE001 - any reader failure is a fault to report
        faults.append(f"{MCAP_NAME}: {exc}")
    return CheckReport(not faults, faults, checks)


def recover_session(path: Path) -> RecordResult:
    """Rebuild the tables and the manifest of a session whose recorder was killed or failed."""
    path = Path(path)
    if not (path / MANIFEST_NAME).is_file():
        raise SessionFormatError(f"{path}: no {MANIFEST_NAME} (not a session folder)")
    if not (path / MCAP_NAME).is_file():
        raise SessionFormatError(f"{path}: no {MCAP_NAME} to recover from")
    manifest = load_manifest(path)
    if manifest.status == "complete":
        stored = manifest.files.get(MCAP_NAME, {}).get("sha256")
        if stored == sha256_file(path / MCAP_NAME):
            raise SessionFormatError(f"{path}: session is complete; nothing to recover")
    partial = path / "raw.partial.mcap"
    if not partial.exists():
        os.replace(path / MCAP_NAME, partial)  # keep what the recorder wrote, untouched
    kept, lost_bytes = rewrite_mcap(partial, path / MCAP_NAME)
    manifest.notes.append(f"recovered from status {manifest.status!r}: {kept} messages kept, "
                          f"{lost_bytes} bytes of an unfinished tail dropped (original kept as {partial.name})")
    for stale in path.glob(".*.parquet.tmp-*"):  # tables a killed recorder was streaming: derived anew
        stale.unlink()
    counts = finalise_session(path, manifest, status="recovered")
    return RecordResult(path, manifest, derived_counts=counts)


def rewrite_mcap(src: Path, dst: Path) -> tuple[int, int]:
    """Copy every readable record of ``src`` into a complete, indexed MCAP at ``dst``.

    Returns (messages kept, bytes of ``src`` after the last whole record that was read)."""
    tmp = dst.with_name(f".{dst.name}.tmp-{os.getpid()}")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    kept = 0
    with open(src, "rb") as fin, open(tmp, "wb") as fout:
        w = Writer(fout, compression=CompressionType.ZSTD)
        w.start(profile="", library="rl-macro recover")
        reader = StreamReader(fin, skip_magic=False, emit_chunks=False)
        good_until = 0
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel):
                    channel_ids[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                             schema_ids.get(rec.schema_id, 0), rec.metadata)
                elif isinstance(rec, Message) and rec.channel_id in channel_ids:
                    w.add_message(channel_ids[rec.channel_id], rec.log_time, rec.data, rec.publish_time,
                                  rec.sequence)
                    kept += 1
                good_until = fin.tell()
        except (McapError, EOFError, ValueError, KeyError, OSError):
            pass
        w.finish()
    os.replace(tmp, dst)
    return kept, max(0, src.stat().st_size - good_until)


def format_json(d: dict) -> str:
    return json.dumps(d, indent=2)
