"""One Parquet table written while its rows arrive, in fixed row groups, so a long recording's large
tables (force and audio at the DAQ rate, the IR frames) never sit whole in memory.

Lifecycle: ``TableSpool(path, schema, row_group)``, then ``append`` columns as often as rows arrive, then
``close()`` (the file goes to its final name) or ``abort()`` (the temporary file is removed). Row groups
are encoded on the spool's own thread (Parquet encoding releases the GIL), at most ``pending`` of them
queued, so the producer is held back rather than memory growing. The file holds the same rows, in the
same row groups, as ``pyarrow.parquet.write_table(table, row_group_size=row_group)`` of the whole table.
"""

from __future__ import annotations

import os
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq


def row_group_size(table: str) -> int:
    """Rows per Parquet row group of a session table: 64 IR frames (about 2.5 s at 25 Hz), 2^18 rows of
    force or audio (5.1 s at 51.2 kS/s: encoded while the recording goes on, not all at its end), else
    2^20 rows."""
    return {"ir": 64, "force": 1 << 18, "audio": 1 << 18}.get(table, 1 << 20)


def parquet_options(schema: pa.Schema) -> dict:
    """Keyword arguments of ``pyarrow.parquet.write_table`` / ``ParquetWriter`` for a session table: zstd;
    the clock and counter columns (int64 ``*_ns``, ``frame_index``), which only grow, delta-encoded
    (``DELTA_BINARY_PACKED``) instead of dictionary-encoded; the rest as pyarrow's defaults (dictionary
    where it pays, a float32 of int16 codes has at most 65,536 values).

    Against dictionary-encoded clocks, force.parquet is 2-3x and audio.parquet 7-10x smaller, encoded in
    about a half and a fifth of the CPU time (docs/import.md); every Parquet reader reads it.
    """
    delta = [f.name for f in schema if pa.types.is_int64(f.type) and (f.name.endswith("_ns") or f.name == "frame_index")]
    rest = [f.name for f in schema if f.name not in delta]
    return {"compression": "zstd", "use_dictionary": rest,
            "column_encoding": dict.fromkeys(delta, "DELTA_BINARY_PACKED")}


class TableSpool:
    """Rows of one table appended in batches and written to ``path`` in row groups of ``row_group``.

    Parameters
    ----------
    path : Path
        The final file; rows go to a hidden temporary name beside it until ``close()``.
    schema : pyarrow.Schema
        The table's schema; every batch is converted to it.
    row_group : int
        Rows per row group (the last one holds the rest).
    pending : int
        Row groups that may wait for the encoding thread before ``append`` waits for the oldest.
    """

    def __init__(self, path: Path, schema: pa.Schema, row_group: int, *, pending: int = 2) -> None:
        if row_group < 1 or pending < 1:
            raise ValueError(f"row_group and pending must be >= 1, got {row_group}, {pending}")
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self.schema, self.row_group, self.pending = schema, int(row_group), int(pending)
        self.rows = 0
        self._batches: list[pa.RecordBatch] = []
        self._buffered = 0
        self._writer = pq.ParquetWriter(self.tmp, schema, **parquet_options(schema))
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"spool-{self.path.stem}")
        self._queued: deque[Future] = deque()
        self._closed = False

    def append(self, columns: dict) -> None:
        """Add rows: ``columns`` maps every field of the schema to an array (or list) of equal length."""
        if self._closed:
            raise ValueError(f"{self.path.name}: append after close")
        batch = pa.RecordBatch.from_pydict(columns, schema=self.schema)
        if batch.num_rows == 0:
            return
        self._batches.append(batch)
        self._buffered += batch.num_rows
        self.rows += batch.num_rows
        while self._buffered >= self.row_group:
            table = pa.Table.from_batches(self._batches, schema=self.schema)
            self._submit(table.slice(0, self.row_group))
            rest = table.slice(self.row_group)
            self._batches = rest.to_batches()
            self._buffered = rest.num_rows

    def close(self) -> str:
        """Write the last rows, close the file and give it its final name; returns that name."""
        if not self._closed:
            if self._buffered:
                self._submit(pa.Table.from_batches(self._batches, schema=self.schema))
            self._batches, self._buffered = [], 0
            self._finish()
            os.replace(self.tmp, self.path)
        return self.path.name

    def abort(self) -> None:
        """Stop writing and remove the temporary file (what was appended is lost)."""
        if self._closed:
            return
        self._batches, self._buffered = [], 0
        try:
            self._finish()
        except Exception:  # noqa: BLE001 - aborting: the file is removed whatever failed in it
            pass
        self.tmp.unlink(missing_ok=True)

    def _submit(self, table: pa.Table) -> None:
        while len(self._queued) >= self.pending:
            self._queued.popleft().result()  # raises the encoding thread's error here
        self._queued.append(self._pool.submit(self._writer.write_table, table, row_group_size=self.row_group))

    def _finish(self) -> None:
        self._closed = True
        try:
            while self._queued:
                self._queued.popleft().result()
        finally:
            self._pool.shutdown(wait=True)
            self._writer.close()
