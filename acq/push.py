"""``acq push``: upload recorded sessions to a folder or URL, verified by SHA-256 and resumable.

A session is recorded locally (the safe place for a live write) and pushed once it is complete. Each
file goes to ``DEST/<session id>/``; ``session.json`` goes last, after every other file was uploaded
and read back with the SHA-256 its manifest lists (files the manifest does not list, such as
``acq.log`` or ``summary.json``, with the SHA-256 of the local file), so a reader never sees a session
that is not whole (a prefix without ``session.json`` is not a session). Run again after an
interruption, a push reads back what is already there and uploads only the files that are missing or
differ.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from schemas import MANIFEST_NAME, SessionFormatError, load_manifest, open_session, sha256_file
from schemas.errors import DataError, UsageError
from schemas.storage import Location, list_files, parse_location, remote_sha256, upload_file

PUSHABLE = ("complete", "imported")
"""Statuses of a finished session: recorded to its end, or imported whole from a recording made elsewhere."""


@dataclass(frozen=True)
class PushConfig:
    """``source``: a session folder or a folder of sessions; ``dest``: the folder or URL that receives
    ``<session id>/`` for each."""

    source: Path
    dest: str


@dataclass
class PushReport:
    """What a push did: ``uploaded`` and ``verified`` (already there and correct) files as
    ``<session>/<file>``, bytes [B] and seconds [s] of each, and ``skipped`` sessions with the reason."""

    sessions: list[str] = field(default_factory=list)
    uploaded: list[str] = field(default_factory=list)
    verified: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    bytes_up: int = 0
    bytes_checked: int = 0
    seconds: float = 0.0

    def rate_mb_s(self) -> float:
        """Bytes uploaded and read back per second [MB/s]."""
        return (2 * self.bytes_up + self.bytes_checked) / 1e6 / self.seconds if self.seconds > 0 else 0.0


def session_folders(source: Path) -> list[Path]:
    """``source`` if it is a session, else its sub-folders that hold ``session.json``."""
    source = Path(source)
    if (source / MANIFEST_NAME).is_file():
        return [source]
    return sorted(p.parent for p in source.glob(f"*/{MANIFEST_NAME}"))


def local_hashes(folder: Path) -> dict[str, str]:
    """``{file: sha256}`` of every file of a finished session, ``session.json`` last.

    Raises
    ------
    UsageError
        When the session is not finished (status not ``complete`` or ``imported``), or a file its
        manifest lists is missing or differs from its SHA-256.
    """
    try:
        m = load_manifest(folder)
        if m.status not in PUSHABLE:
            raise UsageError(f"{folder}: session status is {m.status!r}, not complete; only a finished session "
                             "is pushed")
        open_session(folder, verify_hashes=True)  # every file the manifest lists, against its SHA-256
    except SessionFormatError as exc:
        raise UsageError(f"{exc}; not pushed") from None
    hashes = {name: entry["sha256"] for name, entry in m.files.items()}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        rel = path.relative_to(folder).as_posix()
        if rel not in hashes and rel != MANIFEST_NAME and not any(s.startswith(".") for s in rel.split("/")):
            hashes[rel] = sha256_file(path)
    hashes[MANIFEST_NAME] = sha256_file(folder / MANIFEST_NAME)
    return hashes


def push_session(folder: Path, hashes: dict[str, str], dest: Location, report: PushReport,
                 on_bytes: Callable[[int], None] | None = None,
                 on_file: Callable[[str, str], None] | None = None) -> None:
    """Push one session with its :func:`local_hashes` to ``dest`` (its own folder there), calling
    ``on_bytes(n)`` per block sent or read back and ``on_file(name, "uploaded" | "verified")`` per file."""
    there = list_files(dest)
    if MANIFEST_NAME in there and remote_sha256(dest, MANIFEST_NAME) != hashes[MANIFEST_NAME]:
        raise UsageError(f"{dest.display} holds another session (its session.json differs); not pushed")
    for rel, sha in hashes.items():  # session.json is the last key
        size = (folder / rel).stat().st_size
        if rel in there and there[rel].size == size and remote_sha256(dest, rel, on_bytes) == sha:
            report.verified.append(f"{folder.name}/{rel}")
            report.bytes_checked += size
            what = "verified"
        else:
            sent = upload_file(folder / rel, dest, rel, on_bytes)
            if sent != sha or remote_sha256(dest, rel, on_bytes) != sha:
                raise DataError(f"{dest.child(rel).display}: the uploaded copy differs from {folder / rel} "
                                "(changed during the upload, or damaged on the way); push again")
            report.uploaded.append(f"{folder.name}/{rel}")
            report.bytes_up += size
            what = "uploaded"
        if on_file:
            on_file(f"{folder.name}/{rel}", what)
    report.sessions.append(folder.name)


def push(cfg: PushConfig, on_bytes: Callable[[int], None] | None = None,
         on_file: Callable[[str, str], None] | None = None) -> PushReport:
    """Push the session ``cfg.source``, or each session in it, to ``cfg.dest``.

    A single session that is not finished or whose files differ from its manifest is refused
    (``UsageError``) before anything is sent; in a folder of sessions such a session is skipped and
    named in ``report.skipped``.
    """
    source = Path(cfg.source)
    folders = session_folders(source)
    if not folders:
        raise UsageError(f"{source}: no session (no session.json in it or in its sub-folders)")
    dest = parse_location(cfg.dest)
    report = PushReport()
    start = time.perf_counter()
    for folder in folders:
        try:
            hashes = local_hashes(folder)
        except UsageError as exc:
            if len(folders) == 1:
                raise
            report.skipped[folder.name] = str(exc)
            continue
        push_session(folder, hashes, dest.child(folder.name), report, on_bytes, on_file)
    report.seconds = time.perf_counter() - start
    return report
