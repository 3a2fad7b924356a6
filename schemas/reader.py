"""Read a recorded session: validated manifest, polars frames per stream, lazy IR frames."""

from __future__ import annotations

import json
from functools import cached_property
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from .manifest import Manifest, SessionFormatError, load_manifest, sha256_file
from .tables import REQUIRED_TABLES, TABLES, conforms


class Session:
    """A session folder opened for reading. Frames load on first use; IR pixels load per frame."""

    def __init__(self, path: Path, manifest: Manifest):
        self.path = Path(path)
        self.manifest = manifest

    def __repr__(self) -> str:
        return f"Session({self.manifest.session_id!r}, status={self.manifest.status!r})"

    @property
    def session_id(self) -> str:
        return self.manifest.session_id

    def table_path(self, name: str) -> Path:
        return self.path / f"{name}.parquet"

    def _read(self, name: str, columns: list[str] | None = None) -> pl.DataFrame:
        path = self.table_path(name)
        try:
            table = pq.read_table(path, columns=columns)
        except (OSError, pa.ArrowInvalid) as exc:
            raise SessionFormatError(f"{path}: cannot be read as Parquet ({exc})") from None
        return pl.from_arrow(table)

    @cached_property
    def force(self) -> pl.DataFrame:
        """``t_ns, fx, fy, fz [N], mx, my, mz [N m]`` at the DAQ rate."""
        return self._read("force")

    @cached_property
    def audio(self) -> pl.DataFrame:
        """``t_ns, p [Pa]`` at the DAQ rate."""
        return self._read("audio")

    @cached_property
    def ir(self) -> pl.DataFrame:
        """IR frame times and metadata (``t_ns, frame_index, width, height``), without pixels."""
        return self._read("ir", columns=["t_ns", "frame_index", "width", "height"])

    @cached_property
    def robot(self) -> pl.DataFrame:
        return self._read("robot")

    @cached_property
    def spindle(self) -> pl.DataFrame:
        return self._read("spindle")

    @cached_property
    def events(self) -> pl.DataFrame:
        return self._read("events")

    @cached_property
    def truth(self) -> pl.DataFrame | None:
        """The twin's hidden ground truth, or ``None`` for a real rig. Never a feature."""
        return self._read("truth") if self.table_path("truth").exists() else None

    @cached_property
    def truth_ir(self) -> pl.DataFrame | None:
        """Twin only: per IR frame, its true exposure time and whether irrigation occluded it."""
        return self._read("truth_ir") if self.table_path("truth_ir").exists() else None

    @cached_property
    def _ir_file(self) -> pq.ParquetFile:
        return pq.ParquetFile(self.table_path("ir"))

    def ir_frame(self, i: int) -> np.ndarray:
        """IR frame ``i`` as ``(height, width)`` uint16 raw (Kelvin x 64)."""
        n = len(self.ir)
        if not 0 <= i < n:
            raise IndexError(f"IR frame {i} out of range (session has {n})")
        meta = self._ir_file.metadata
        start = 0
        for g in range(meta.num_row_groups):
            rows = meta.row_group(g).num_rows
            if i < start + rows:
                col = self._ir_file.read_row_group(g, columns=["raw"]).column("raw")
                return self._decode(col[i - start].as_py(), i)
            start += rows
        raise IndexError(i)  # unreachable: row groups cover every row

    def iter_ir_frames(self):
        """Yield ``(t_ns, frame)`` for every IR frame, one row group in memory at a time."""
        t = self.ir["t_ns"].to_numpy()
        k = 0
        for g in range(self._ir_file.metadata.num_row_groups):
            for raw in self._ir_file.read_row_group(g, columns=["raw"]).column("raw").to_pylist():
                yield int(t[k]), self._decode(raw, k)
                k += 1

    def _decode(self, raw: bytes, i: int) -> np.ndarray:
        w, h = int(self.ir["width"][i]), int(self.ir["height"][i])
        if len(raw) != 2 * w * h:
            raise SessionFormatError(f"{self.table_path('ir')}: frame {i} has {len(raw)} bytes, expected {2 * w * h}")
        return np.frombuffer(raw, dtype="<u2").reshape(h, w)

    def actions(self) -> pl.DataFrame:
        """Action schedule as applied: ``t_ns, v_f [mm/s], n [rpm], a_p [mm]`` from ``action`` events."""
        ev = self.events.filter(pl.col("kind") == "action")
        rows = [dict(t_ns=t, **{k: float(v) for k, v in json.loads(d).items() if k in ("v_f", "n", "a_p")})
                for t, d in zip(ev["t_ns"], ev["detail"])]
        schema = {"t_ns": pl.Int64, "v_f": pl.Float64, "n": pl.Float64, "a_p": pl.Float64}
        return pl.DataFrame(rows, schema=schema)

    def calibration(self) -> dict:
        """The thermal camera's calibration (intrinsics, pose, emissivity, latency)."""
        return dict(self.manifest.devices["thermal_camera"]["calibration"])


def open_session(path: str | Path, *, verify_hashes: bool = False) -> Session:
    """Open and validate a session folder.

    Checks the manifest (refusing an unknown major format version), the presence of every required
    table and each table's schema; with ``verify_hashes`` also every file's SHA-256.

    Raises
    ------
    SessionFormatError
        Naming the file and the fault.
    """
    path = Path(path)
    manifest = load_manifest(path)
    if manifest.status == "recording":
        raise SessionFormatError(
            f"{path}: the session was not stopped cleanly (status 'recording'); run `acq recover {path}`")
    optional = tuple(n for n in ("truth", "truth_ir") if (path / f"{n}.parquet").exists())
    for name in REQUIRED_TABLES + optional:
        tp = path / f"{name}.parquet"
        if not tp.is_file():
            raise SessionFormatError(f"{path}: missing stream table {tp.name}")
        try:
            schema = pq.read_schema(tp)
        except (OSError, pa.ArrowInvalid) as exc:
            raise SessionFormatError(f"{tp}: corrupt Parquet file ({exc})") from None
        fault = conforms(schema.empty_table(), TABLES[name])
        if fault:
            raise SessionFormatError(f"{tp}: {fault}")
    if verify_hashes:
        for fname, entry in manifest.files.items():
            fp = path / fname
            if not fp.is_file():
                raise SessionFormatError(f"{path}: file {fname} listed in the manifest is missing")
            if sha256_file(fp) != entry["sha256"]:
                raise SessionFormatError(f"{fp}: SHA-256 differs from the manifest (file changed or corrupt)")
    return Session(path, manifest)
