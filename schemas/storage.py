"""Locations that may be URLs (``s3://``, ``gs://``, ``abfs://``, ``file://``, fsspec's schemes) for
session roots, datasets, bundles and evaluations, staged through a local cache folder.

The suite's readers and writers work on local folders. A command given a URL stages it:

- an input (:func:`staged_input`) is copied into the cache and the local copy is handed out; a file
  listed in a ``session.json`` is checked against its SHA-256, and a copy is reused while the object
  at the location keeps its size and modification time (and, for a session's files, its SHA-256), so
  a second run downloads nothing;
- an output (:func:`staged_output`) hands out its local copy (holding what the location holds, so an
  incremental writer sees its earlier work); when the block ends without an error, every file the
  block wrote or changed is uploaded, the commit files (:data:`COMMIT_NAMES`) of each folder after the
  rest of it, the outermost last. Nothing is ever deleted at a location.

A folder at a location is what its prefix holds; a prefix without ``session.json`` is not a session.
Names starting with ``.`` (the suite's temporary names) are never copied. Filesystems come from
``pyarrow.fs.FileSystem.from_uri`` (S3 honours ``AWS_ENDPOINT_URL`` / ``AWS_ENDPOINT_URL_S3`` and the
URL's ``?endpoint_override=HOST:PORT&scheme=http``); a scheme pyarrow does not know goes to fsspec.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator
from urllib.parse import parse_qs, urlsplit

from .errors import DataError, UsageError
from .manifest import MANIFEST_NAME, sha256_file, write_json_atomic

CACHE_ENV = "RLMACRO_CACHE"
DEFAULT_CACHE = "~/.cache/rl-macro"
CHUNK_BYTES = 8 << 20
COMMIT_NAMES = ("session.json", "summary.json", "config.json", "dataset.json", "eval.json")
"""Files whose presence says a folder is whole (a session, a trial, a bundle, a dataset, an evaluation):
each is uploaded after the other files of its folder, the deepest first."""


@dataclass(frozen=True)
class Remote:
    """An object at a location: ``size`` [bytes] and modification time ``mtime_ns`` [ns since the epoch]."""

    size: int
    mtime_ns: int | None


@dataclass(frozen=True)
class Location:
    """A local folder or a URL, with the pyarrow filesystem that reaches it.

    ``text`` is what was given, ``path`` the path inside ``fs`` (``bucket/key`` for S3), ``remote`` false
    for a local path or a ``file://`` URL.
    """

    text: str
    fs: object = field(repr=False)
    path: str
    remote: bool

    @property
    def display(self) -> str:
        """The location for messages: the URL without its query or credentials."""
        return display(self.text)

    def __str__(self) -> str:
        return self.display

    def child(self, rel: str) -> "Location":
        """The location ``rel`` (a ``/``-separated relative path) below this one."""
        if "://" not in self.text:
            text = str(Path(self.text) / rel)
        else:
            base, sep, query = self.text.partition("?")
            text = f"{base.rstrip('/')}/{rel}{sep}{query}"
        return Location(text, self.fs, f"{self.path.rstrip('/')}/{rel}", self.remote)

    def local(self) -> Path:
        """The folder of a location that is not remote."""
        if self.remote:
            raise ValueError(f"{self.display} is not a local folder")
        return Path(self.path)


def display(text: str | os.PathLike) -> str:
    """A path or URL as messages show it: a URL without its query or credentials.

    >>> display("s3://key:secret@lab/sessions?endpoint_override=127.0.0.1:9000&scheme=http")
    's3://lab/sessions'
    """
    text = os.fspath(text)
    if "://" not in text:
        return text
    parts = urlsplit(text)
    return f"{parts.scheme}://{parts.netloc.rpartition('@')[2]}{parts.path}"


def is_remote(text: str | os.PathLike) -> bool:
    """True when ``text`` is a URL whose filesystem is not the local one (it must be staged).

    >>> is_remote("data/sessions"), is_remote("file:///tmp/x"), is_remote("s3://lab/sessions")
    (False, False, True)
    """
    text = os.fspath(text)
    if "://" not in text:
        return False
    return urlsplit(text).scheme.lower() != "file"


def parse_location(text: str | os.PathLike) -> Location:
    """A :class:`Location` for a local path or a URL; raises :class:`UsageError` for a URL no
    filesystem serves (naming the schemes that work)."""
    import pyarrow as pa
    import pyarrow.fs as pafs

    text = os.fspath(text)
    if "://" not in text:
        return Location(text, pafs.LocalFileSystem(), str(Path(text)), False)
    scheme = urlsplit(text).scheme.lower()
    try:
        fs, path = pafs.FileSystem.from_uri(text)
    except pa.ArrowInvalid as exc:
        if "Unrecognized filesystem type" not in str(exc):
            raise UsageError(f"location {text}: {exc}") from None
        fs, path = _fsspec_filesystem(text, scheme)
    return Location(text, fs, path.rstrip("/") or path, not isinstance(fs, pafs.LocalFileSystem))


def _fsspec_filesystem(text: str, scheme: str):
    import pyarrow.fs as pafs

    try:
        import fsspec

        fs, path = fsspec.core.url_to_fs(text)
    except (ImportError, ValueError) as exc:
        raise UsageError(f"location {text}: scheme {scheme!r} is served neither by pyarrow (s3, gs, abfs, hdfs, "
                         f"file) nor by an installed fsspec filesystem ({exc})") from None
    return pafs.PyFileSystem(pafs.FSSpecHandler(fs)), path


def cache_root(cache: str | os.PathLike | None = None) -> Path:
    """The cache folder: ``cache``, else the environment's ``RLMACRO_CACHE``, else ``~/.cache/rl-macro``."""
    return Path(cache or os.environ.get(CACHE_ENV) or DEFAULT_CACHE).expanduser()


def list_files(loc: Location) -> dict[str, Remote]:
    """Every file below ``loc`` by its relative path (``/``-separated), leaving out hidden names."""
    from pyarrow.fs import FileSelector, FileType

    base = loc.path.rstrip("/") + "/"
    found = {}
    for info in loc.fs.get_file_info(FileSelector(loc.path, recursive=True, allow_not_found=True)):
        if info.type != FileType.File or not info.path.startswith(base):
            continue
        rel = info.path[len(base):]
        if not any(part.startswith(".") for part in rel.split("/")):
            found[rel] = Remote(int(info.size), info.mtime_ns)
    return found


def upload_file(src: Path, loc: Location, rel: str, on_bytes: Callable[[int], None] | None = None) -> str:
    """Copy the local file ``src`` to ``rel`` below ``loc``; returns the SHA-256 of what was sent.

    An object store's object appears whole when its upload ends; on a local filesystem the file is
    written under a temporary name, then renamed.
    """
    dst = loc.child(rel).path
    target = dst
    if not loc.remote:
        parent, _, name = dst.rpartition("/")
        loc.fs.create_dir(parent, recursive=True)
        target = f"{parent}/.{name}.part-{os.getpid()}"
    h = hashlib.sha256()
    with open(src, "rb") as fh, loc.fs.open_output_stream(target, compression=None) as out:
        while block := fh.read(CHUNK_BYTES):
            h.update(block)
            out.write(block)
            if on_bytes:
                on_bytes(len(block))
    if target != dst:
        loc.fs.move(target, dst)
    return h.hexdigest()


def download_file(loc: Location, rel: str, dst: Path, on_bytes: Callable[[int], None] | None = None) -> str:
    """Copy ``rel`` below ``loc`` to the local ``dst`` (temporary name, then rename); returns its SHA-256."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.part-{os.getpid()}")
    h = hashlib.sha256()
    try:
        with loc.fs.open_input_stream(loc.child(rel).path, compression=None) as src, open(tmp, "wb") as out:
            while block := src.read(CHUNK_BYTES):
                h.update(block)
                out.write(block)
                if on_bytes:
                    on_bytes(len(block))
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)
    return h.hexdigest()


def remote_sha256(loc: Location, rel: str, on_bytes: Callable[[int], None] | None = None) -> str:
    """The SHA-256 of the object ``rel`` below ``loc``, read back in full."""
    h = hashlib.sha256()
    with loc.fs.open_input_stream(loc.child(rel).path, compression=None) as src:
        while block := src.read(CHUNK_BYTES):
            h.update(block)
            if on_bytes:
                on_bytes(len(block))
    return h.hexdigest()


def commit_order(rels) -> list[str]:
    """``rels`` in upload order: ordinary files first, then :data:`COMMIT_NAMES`, the deepest first.

    >>> commit_order(["eval.json", "learned/t/session.json", "learned/t/force.parquet", "eval.md"])
    ['eval.md', 'learned/t/force.parquet', 'learned/t/session.json', 'eval.json']
    """
    def key(rel: str):
        marker = rel.rsplit("/", 1)[-1] in COMMIT_NAMES
        return (marker, -rel.count("/") if marker else 0, rel)

    return sorted(rels, key=key)


def session_files(files: dict[str, Remote]) -> dict[str, Remote]:
    """The files of sessions among ``files``: the root's when it holds ``session.json``, else those of
    each first-level folder that holds one (a prefix without ``session.json`` is not a session)."""
    if MANIFEST_NAME in files:
        return dict(files)
    heads = {rel.split("/")[0] for rel in files if rel.count("/") == 1 and rel.endswith("/" + MANIFEST_NAME)}
    return {rel: r for rel, r in files.items() if rel.split("/")[0] in heads}


# ------------------------------------------------------------------------------------------- staging


@dataclass
class Transfers:
    """What a staging step moved: files and bytes down and up, files reused, cache copies removed,
    objects kept at the location though the run removed them, seconds [s]."""

    downloaded: int = 0
    bytes_down: int = 0
    uploaded: int = 0
    bytes_up: int = 0
    reused: int = 0
    removed: int = 0  # cache copies of objects deleted at the location
    kept: int = 0  # objects the run removed locally, left at the location
    seconds: float = 0.0

    def line(self, what: str, where: str) -> str:
        """One line for a log: ``staged s3://lab/x: 3 files down (12.1 MB), 4 reused, 0.4 s (30.2 MB/s)``."""
        parts = [f"{_files(self.downloaded)} down ({self.bytes_down / 1e6:.1f} MB)" if self.downloaded else "",
                 f"{_files(self.uploaded)} up ({self.bytes_up / 1e6:.1f} MB)" if self.uploaded else "",
                 f"{self.reused} reused" if self.reused else "",
                 f"{_files(self.removed)} gone there dropped from the cache" if self.removed else "",
                 f"{_files(self.kept)} the run removed kept there" if self.kept else ""]
        rate = (self.bytes_down + self.bytes_up) / 1e6 / self.seconds if self.seconds > 0 else 0.0
        moved = ", ".join(p for p in parts if p) or "nothing to copy"
        return f"{what} {where}: {moved}, {self.seconds:.1f} s ({rate:.1f} MB/s)"


class _Stage:
    """The local copy of one location under the cache, and what is known of each file's last copy:
    ``{rel: {size, mtime_ns, remote_size, remote_mtime_ns, sha256}}`` in ``<cache>/sync/<id>.json``."""

    def __init__(self, loc: Location, cache: Path):
        self.loc = loc
        parts = urlsplit(loc.text)
        endpoint = parse_qs(parts.query).get("endpoint_override", [""])[0]
        top = parts.scheme + (f"+{endpoint}".replace(":", "_").replace("/", "_") if endpoint else "")
        rel = [p for p in loc.path.strip("/").split("/") if p]
        if any(p in (".", "..") for p in rel):
            raise UsageError(f"location {loc.display}: '.' and '..' are not allowed in its path")
        self.root = cache / "data" / top / Path(*rel) if rel else cache / "data" / top
        key = hashlib.sha256(f"{top}/{loc.path}".encode()).hexdigest()[:24]
        self.state_file = cache / "sync" / f"{key}.json"
        self.state: dict[str, dict] = {}
        if self.state_file.is_file():
            self.state = json.loads(self.state_file.read_text()).get("files", {})
        self.moved = Transfers()

    def save(self) -> None:
        self.state_file.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.state_file, {"location": self.loc.display, "root": str(self.root), "files": self.state})

    def _stat(self, rel: str) -> tuple[int, int] | None:
        try:
            st = (self.root / rel).stat()
        except FileNotFoundError:
            return None
        return st.st_size, st.st_mtime_ns

    def _record(self, rel: str, remote: Remote | None, sha: str) -> None:
        size, mtime_ns = self._stat(rel)
        self.state[rel] = {"size": size, "mtime_ns": mtime_ns, "remote_size": remote and remote.size,
                           "remote_mtime_ns": remote and remote.mtime_ns, "sha256": sha}

    def _local_same(self, rel: str) -> bool:
        st = self.state.get(rel)
        return st is not None and self._stat(rel) == (st["size"], st["mtime_ns"])

    def _remote_same(self, rel: str, remote: Remote) -> bool:
        st = self.state.get(rel)
        return st is not None and (st["remote_size"], st["remote_mtime_ns"]) == (remote.size, remote.mtime_ns)

    def pull(self, include=None, sessions: bool = False, keep_local: bool = False) -> set[str]:
        """Make the local copy hold what the location holds (``include``: basename patterns; ``sessions``:
        only the files of sessions; ``keep_local``: keep a local change to a file the location did not
        change, an output's unsent work). Returns the files now known to be at the location."""
        start = time.perf_counter()
        remote = list_files(self.loc)
        if sessions:
            remote = session_files(remote)
        if include:
            remote = {r: v for r, v in remote.items() if _matches(r, include)}
        expected: dict[str, str] = {}
        for rel in sorted(remote, key=lambda r: (r.rsplit("/", 1)[-1] != MANIFEST_NAME, r)):
            self._pull_one(rel, remote[rel], expected.get(rel), keep_local)
            if rel.rsplit("/", 1)[-1] == MANIFEST_NAME:
                expected.update(_manifest_hashes(self.root / rel, rel))
        for rel in [r for r in self.state if r not in remote and (not include or _matches(r, include))]:
            if self._local_same(rel):  # gone from the location: drop the cache's copy of it
                (self.root / rel).unlink()
                del self.state[rel]
                self.moved.removed += 1
        self.save()
        self.moved.seconds += time.perf_counter() - start
        return set(remote)

    def _pull_one(self, rel: str, remote: Remote, want: str | None, keep_local: bool) -> None:
        st = self.state.get(rel)
        if self._local_same(rel) and self._remote_same(rel, remote) and want in (None, st["sha256"]):
            self.moved.reused += 1
            return
        if keep_local and st is not None and self._remote_same(rel, remote) and self._stat(rel) is not None:
            return  # changed here, unchanged there: the output's own work, sent by push
        sha = download_file(self.loc, rel, self.root / rel)
        if want is not None and sha != want:
            (self.root / rel).unlink()
            raise DataError(f"{self.loc.child(rel).display}: SHA-256 differs from its session.json (the copy at "
                            "the location is damaged; push the session again)")
        self._record(rel, remote, sha)
        self.moved.downloaded += 1
        self.moved.bytes_down += remote.size

    def push(self, known: set[str]) -> None:
        """Upload what changed locally since the pull (commit files last). Files of ``known`` (at the
        location) that the run removed locally are left at the location and counted in ``kept``."""
        start = time.perf_counter()
        local = set()
        if self.root.is_dir():
            local = {p.relative_to(self.root).as_posix() for p in self.root.rglob("*") if p.is_file()}
            local = {r for r in local if not any(part.startswith(".") for part in r.split("/"))}
        for rel in commit_order(r for r in local if not self._local_same(r)):
            st = self.state.get(rel)
            if st and rel in known and st["remote_size"] is not None and sha256_file(self.root / rel) == st["sha256"]:
                self._record(rel, Remote(st["remote_size"], st["remote_mtime_ns"]), st["sha256"])
                continue  # written again with the same content (a manifest rewritten unchanged)
            sha = upload_file(self.root / rel, self.loc, rel)
            self._record(rel, None, sha)  # the object's time comes from the listing below
            self.save()  # an interrupted push resumes from here
            self.moved.uploaded += 1
            self.moved.bytes_up += self.state[rel]["size"]
        listed = list_files(self.loc) if self.moved.uploaded else {}
        for rel, remote in listed.items():
            if rel in self.state and self.state[rel]["remote_size"] is None:
                self.state[rel].update(remote_size=remote.size, remote_mtime_ns=remote.mtime_ns)
        for rel in known - local:  # removed by the run (--overwrite): kept at the location, never deleted there
            self.state.pop(rel, None)
            self.moved.kept += 1
        self.save()
        self.moved.seconds += time.perf_counter() - start


def _files(n: int) -> str:
    return f"{n} file" if n == 1 else f"{n} files"


def _matches(rel: str, patterns) -> bool:
    name = rel.rsplit("/", 1)[-1]
    return any(fnmatch.fnmatchcase(name, p) for p in patterns)


def _manifest_hashes(path: Path, rel: str) -> dict[str, str]:
    """``{relative path: sha256}`` of the files a session's ``session.json`` lists."""
    prefix = rel[: -len(MANIFEST_NAME)]
    try:
        files = json.loads(path.read_text()).get("files", {})
    except (json.JSONDecodeError, AttributeError):
        raise DataError(f"{path}: not a session manifest (JSON object)") from None
    return {prefix + name: str(entry.get("sha256")) for name, entry in files.items() if isinstance(entry, dict)}


@contextmanager
def staged_input(location: str | os.PathLike, cache: str | os.PathLike | None = None, *, include=None,
                 sessions: bool = False, log: Callable[[str], None] | None = None) -> Iterator[Path]:
    """A local folder holding what ``location`` holds (the location itself when it is local).

    Parameters
    ----------
    location : a path or URL of a folder (a session root, a dataset, a bundle).
    cache : the cache folder (:func:`cache_root`).
    include : basename patterns (``("session.json", "*.parquet")``) of the files to copy; None: all.
    sessions : copy only the files of sessions (see :func:`session_files`).
    log : receives one line saying what moved.

    Raises
    ------
    DataError
        When a copied file differs from the SHA-256 its ``session.json`` lists.
    """
    loc = parse_location(location)
    if not loc.remote:
        yield loc.local()
        return
    stage = _Stage(loc, cache_root(cache))
    stage.pull(include=include, sessions=sessions)
    if log:
        log(stage.moved.line("staged", loc.display))
    yield stage.root


@contextmanager
def staged_output(location: str | os.PathLike, cache: str | os.PathLike | None = None, *,
                  log: Callable[[str], None] | None = None) -> Iterator[Path]:
    """A local folder for an output at ``location`` (the location itself when it is local).

    The folder holds what the location holds (it does not exist when the location is empty). When the
    block ends without an error its new and changed files go to the location (commit files last, see
    :func:`commit_order`); a file the block deleted stays at the location. After an error nothing is
    sent; the folder keeps the work, and the next run with the same cache resumes from it.
    """
    loc = parse_location(location)
    if not loc.remote:
        yield loc.local()
        return
    stage = _Stage(loc, cache_root(cache))
    known = stage.pull(keep_local=True)
    stage.root.parent.mkdir(parents=True, exist_ok=True)
    yield stage.root
    stage.push(known)
    if log:
        log(stage.moved.line("stored", loc.display))
