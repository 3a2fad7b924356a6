"""IR frames from a 16-bit TIFF stack (``tifffile``), a raw Y16 file (``numpy.memmap`` with a declared
header, frame header and size) or an HDF5 dataset ``(n, height, width)``; read one frame at a time."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator

import h5py
import numpy as np
import tifffile

from schemas.errors import DataError
from schemas.rig import IR_KELVIN_SCALE

from .mapping import ThermalMap


@dataclass
class FrameSource:
    """``n_frames`` frames of ``(height, width)``; ``frame(i)`` is uint16 Kelvin x 64."""

    n_frames: int
    height: int
    width: int
    read: Callable[[int], np.ndarray]
    close: Callable[[], None] = lambda: None

    def frames(self) -> Iterator[np.ndarray]:
        for i in range(self.n_frames):
            yield self.read(i)


def open_frames(m: ThermalMap) -> FrameSource:
    """The frames the mapping names, converted to Kelvin x 64 unless the file already holds it."""
    opener = {"tiff": _tiff, "y16": _y16, "hdf5": _hdf5}[m.reader]
    src = opener(m)
    if m.width is not None and (m.width, m.height) != (src.width, src.height):
        raise DataError(f"{m.file}: frames are {src.width}x{src.height}, the mapping says {m.width}x{m.height}")
    native = abs(m.kelvin_per_count * IR_KELVIN_SCALE - 1.0) < 1e-12 and m.kelvin_offset == 0.0
    if native:
        return src
    raw = src.read

    def converted(i: int) -> np.ndarray:
        kelvin = raw(i).astype(np.float64) * m.kelvin_per_count + m.kelvin_offset
        return np.clip(np.rint(kelvin * IR_KELVIN_SCALE), 0, 65535).astype(np.uint16)

    return FrameSource(src.n_frames, src.height, src.width, converted, src.close)


def _check(frame: np.ndarray, i: int, shape: tuple[int, int], where: str) -> np.ndarray:
    if frame.shape != shape:
        raise DataError(f"{where}: mismatched frame sizes: frame {i} is {frame.shape[-1]}x{frame.shape[0]}, "
                        f"frame 0 is {shape[1]}x{shape[0]}")
    if frame.dtype != np.uint16:
        raise DataError(f"{where}: frame {i} is {frame.dtype}, expected 16-bit unsigned (Y16)")
    return frame


def _tiff(m: ThermalMap) -> FrameSource:
    """Page headers are read once, before anything is written, so a mismatch is found first. Pages stored
    as they are (uncompressed, contiguous 16-bit: what radiometric cameras and ``tifffile`` write) are then
    read through one ``numpy.memmap`` at the offsets their headers give; other pages through ``tifffile``."""
    try:
        tif = tifffile.TiffFile(m.file)
        pages = tif.pages
        first = pages[0]
    except (tifffile.TiffFileError, OSError, IndexError) as exc:
        raise DataError(f"{m.file}: not a readable TIFF stack ({exc})") from None
    shape = tuple(first.shape[:2])
    n = len(pages)
    offsets = np.empty(n, np.int64)
    direct, file_bytes, frame_bytes = True, m.file.stat().st_size, 2 * shape[0] * shape[1]
    for i in range(n):
        page = pages[i]
        p = tuple(page.shape)
        if p != shape:
            tif.close()
            raise DataError(f"{m.file}: mismatched frame sizes: page {i} is {p[-1]}x{p[0]}, "
                            f"page 0 is {shape[1]}x{shape[0]}")
        if direct and page.is_final and page.is_contiguous and page.dtype == np.uint16:
            offsets[i] = page.dataoffsets[0]
            if offsets[i] + frame_bytes > file_bytes:
                tif.close()
                raise DataError(f"{m.file}: truncated: page {i}'s pixels run past the end of the file")
        else:
            direct = False
    if not direct:
        return FrameSource(n, shape[0], shape[1], lambda i: _check(pages[i].asarray(), i, shape, str(m.file)),
                           tif.close)
    dtype = np.dtype(f"{tif.byteorder}u2")
    tif.close()
    mm = np.memmap(m.file, dtype=np.uint8, mode="r")

    def read(i: int) -> np.ndarray:
        # a read-only view of the file's pixels where they are native uint16 (no copy), else a converted copy
        return mm[offsets[i]:offsets[i] + frame_bytes].view(dtype).reshape(shape).astype(np.uint16, copy=False)

    return FrameSource(n, shape[0], shape[1], read)


def _y16(m: ThermalMap) -> FrameSource:
    w, h = int(m.width), int(m.height)
    stride = m.frame_header_bytes + 2 * w * h
    size = m.file.stat().st_size - m.header_bytes
    if size < 0 or size % stride:
        raise DataError(f"{m.file}: {size} bytes after the {m.header_bytes}-byte header are not a whole number of "
                        f"{stride}-byte frames ({w}x{h} Y16 + {m.frame_header_bytes}-byte frame header); "
                        "check width, height, header_bytes and frame_header_bytes")
    n = size // stride
    mm = np.memmap(m.file, dtype=np.uint8, mode="r", offset=m.header_bytes, shape=(n, stride)) if n else None

    def read(i: int) -> np.ndarray:
        px = mm[i, m.frame_header_bytes:].view(f"{m.byteorder}u2").reshape(h, w)
        return px.astype(np.uint16)

    return FrameSource(n, h, w, read)


def _hdf5(m: ThermalMap) -> FrameSource:
    f = h5py.File(m.file, "r")
    if m.dataset not in f:
        f.close()
        raise DataError(f"{m.file}: no dataset {m.dataset!r}")
    d = f[m.dataset]
    if d.ndim != 3:
        got = d.shape  # read before the file closes
        f.close()
        raise DataError(f"{m.file}: dataset {m.dataset!r} has shape {got}, expected (frames, height, width)")
    shape = tuple(d.shape[1:])
    return FrameSource(d.shape[0], shape[0], shape[1], lambda i: _check(np.asarray(d[i]), i, shape, str(m.file)),
                       f.close)
