"""``acq import``'s file readers on synthetic files with answers known exactly: CSV and HDF5 columns
(group of datasets, compound dataset), DAQ tables read in blocks, raw Y16 (file and frame headers, both
byte orders), HDF5 and TIFF frame stacks, and the one-line faults of each."""

from pathlib import Path

import h5py
import numpy as np
import pytest
import tifffile

from acq.importer.mapping import ChannelMap, DaqMap, ThermalMap, TimeBase
from acq.importer.table import open_table_daq, read_columns, to_ns
from acq.importer.thermal import open_frames
from schemas.errors import DataError
from schemas.rig import IR_KELVIN_SCALE

FS = 1000.0
N = 2500  # samples: 2.5 s at 1 kHz, read in blocks that do not divide it


def _codes(k: int) -> np.ndarray:
    """Channel k's int16 codes: a ramp that wraps, distinct per channel."""
    return (((np.arange(N) * (k + 3)) % 60001) - 30000).astype(np.int16)


def _chans(scales=(0.01, 0.02)) -> tuple[ChannelMap, ...]:
    return tuple(ChannelMap(name, src, "N", s) for name, src, s in zip(("fx", "fy"), ("ai0", "ai1"), scales))


def _blocks(src, size=1000) -> np.ndarray:
    parts = list(src.blocks(size))
    assert [first for first, _ in parts] == list(range(0, src.n_samples, size))
    return np.concatenate([c for _, c in parts])


def test_to_ns_keeps_integers_exact_and_rounds_floats():
    assert to_ns(np.array([1_700_000_000_123_456_789]), "ns")[0] == 1_700_000_000_123_456_789
    assert to_ns(np.array([3]), "s")[0] == 3_000_000_000
    assert to_ns(np.array([0.0015]), "ms")[0] == 1500
    assert to_ns(np.array([1.5e-6]), "s")[0] == 1500


def test_csv_columns_and_a_daq_table_with_a_time_column(tmp_path):
    t0 = 1_700_000_000_000_000_000
    t = t0 + np.arange(N, dtype=np.int64) * 1_000_000  # 1 kHz in ns
    vals = {f"ai{k}": _codes(k) * s for k, s in enumerate((0.01, 0.02))}
    path = tmp_path / "daq.csv"
    lines = ["t_ns,ai0,ai1,extra"] + [f"{t[i]},{vals['ai0'][i]:.2f},{vals['ai1'][i]:.2f},7" for i in range(N)]
    path.write_text("\n".join(lines) + "\n")
    cols = read_columns(path, ["ai1", "t_ns"])
    assert set(cols) == {"ai1", "t_ns"} and cols["t_ns"][0] == t0
    src = open_table_daq(DaqMap("csv", path, None, _chans(), TimeBase("column", column="t_ns", unit="ns")))
    assert (src.fs_hz, src.t_first_ns, src.n_samples) == (FS, t0, N)
    codes = _blocks(src)
    np.testing.assert_array_equal(codes[:, 0], _codes(0))
    np.testing.assert_array_equal(codes[:, 1], _codes(1))
    assert src.sample_t_ns(np.array([N - 1]))[0] == t[-1]
    with pytest.raises(DataError, match="no column"):
        read_columns(path, ["ai7"])


def test_hdf5_group_of_int16_datasets_is_sliced_and_a_rate_time_base(tmp_path):
    path = tmp_path / "daq.h5"
    with h5py.File(path, "w") as f:
        g = f.create_group("force")
        for k in range(2):
            g.create_dataset(f"ai{k}", data=_codes(k))
    tb = TimeBase("rate", start_ns=5_000_000_000, rate_hz=FS)
    src = open_table_daq(DaqMap("hdf5", path, "force", _chans(), tb))
    try:
        assert (src.fs_hz, src.t_first_ns, src.n_samples) == (FS, 5_000_000_000, N)
        codes = _blocks(src, 700)
        np.testing.assert_array_equal(codes, np.stack([_codes(0), _codes(1)], 1))  # int16 kept as is
        np.testing.assert_allclose(src.read_values("ai1", 10, 3), _codes(1)[10:13].astype(float))
    finally:
        src.close()
    with pytest.raises(DataError, match="has no dataset 'ai9'"):
        open_table_daq(DaqMap("hdf5", path, "force", (ChannelMap("fx", "ai9", "N", 0.01),), tb))


def test_hdf5_compound_dataset_fields_and_a_truncated_channel(tmp_path):
    path = tmp_path / "compound.h5"
    rec = np.zeros(N, dtype=[("ai0", "<f8"), ("ai1", "<f8")])
    rec["ai0"], rec["ai1"] = _codes(0) * 0.01, _codes(1) * 0.02
    with h5py.File(path, "w") as f:
        f.create_dataset("table", data=rec)
        g = f.create_group("short")
        g.create_dataset("ai0", data=_codes(0))
        g.create_dataset("ai1", data=_codes(1)[:-5])
    cols = read_columns(path, ["ai0", "ai1"], dataset="table")
    np.testing.assert_array_equal(cols["ai1"], rec["ai1"])
    tb = TimeBase("rate", start_ns=0, rate_hz=FS)
    src = open_table_daq(DaqMap("hdf5", path, "table", _chans(), tb))
    try:
        np.testing.assert_array_equal(_blocks(src), np.stack([_codes(0), _codes(1)], 1))  # values -> codes
    finally:
        src.close()
    with pytest.raises(DataError, match="has no field 'ai5'"):
        read_columns(path, ["ai5"], dataset="table")
    with pytest.raises(DataError, match="differ in length.*truncated"):
        open_table_daq(DaqMap("hdf5", path, "short", _chans(), tb))


def _frames(n=4, h=3, w=5) -> np.ndarray:
    """Frames in Kelvin x 64: frame i, pixel j is 300 K + i K + j/64 K."""
    return (IR_KELVIN_SCALE * (300 + np.arange(n))[:, None, None]
            + np.arange(h * w).reshape(h, w)[None]).astype(np.uint16)


@pytest.mark.parametrize("byteorder", ["<", ">"])
def test_y16_with_file_and_frame_headers(tmp_path, byteorder):
    frames = _frames()
    path = tmp_path / "ir.y16"
    with open(path, "wb") as f:
        f.write(b"H" * 32)  # file header
        for i, fr in enumerate(frames):
            f.write(bytes([i]) * 8)  # frame header
            f.write(fr.astype(f"{byteorder}u2").tobytes())
    m = ThermalMap("y16", Path(path), width=5, height=3, header_bytes=32, frame_header_bytes=8, byteorder=byteorder)
    src = open_frames(m)
    assert (src.n_frames, src.height, src.width) == (4, 3, 5)
    got = np.stack(list(src.frames()))
    assert got.dtype == np.uint16
    np.testing.assert_array_equal(got, frames)
    bad = ThermalMap("y16", Path(path), width=6, height=3, header_bytes=32, frame_header_bytes=8)
    with pytest.raises(DataError, match="not a whole number of .*-byte frames"):
        open_frames(bad)


def test_y16_in_raw_counts_is_converted_to_kelvin_x64(tmp_path):
    # a camera that counts centi-Kelvin: K = raw * 0.01
    kelvin = np.array([[[300.0, 310.5], [295.25, 400.0]]])
    raw = np.rint(kelvin * 100).astype("<u2")
    path = tmp_path / "centi.y16"
    path.write_bytes(raw.tobytes())
    m = ThermalMap("y16", path, width=2, height=2, kelvin_per_count=0.01)
    np.testing.assert_array_equal(open_frames(m).read(0), np.rint(kelvin[0] * IR_KELVIN_SCALE).astype(np.uint16))


def test_hdf5_and_tiff_frame_stacks(tmp_path):
    frames = _frames()
    h5 = tmp_path / "ir.h5"
    with h5py.File(h5, "w") as f:
        f.create_dataset("ir/frames", data=frames)
        f.create_dataset("flat", data=frames[0])
    src = open_frames(ThermalMap("hdf5", h5, dataset="ir/frames"))
    try:
        np.testing.assert_array_equal(np.stack(list(src.frames())), frames)
    finally:
        src.close()
    with pytest.raises(DataError, match="expected \\(frames, height, width\\)"):
        open_frames(ThermalMap("hdf5", h5, dataset="flat"))
    with pytest.raises(DataError, match="no dataset 'nope'"):
        open_frames(ThermalMap("hdf5", h5, dataset="nope"))
    with pytest.raises(DataError, match="the mapping says 6x3"):
        open_frames(ThermalMap("hdf5", h5, dataset="ir/frames", width=6, height=3))
    tif = tmp_path / "ir.tif"
    with tifffile.TiffWriter(tif) as w:
        for fr in frames:
            w.write(fr)
        w.write(np.zeros((4, 5), np.uint16))  # a page of another size
    with pytest.raises(DataError, match="mismatched frame sizes: page 4 is 5x4"):
        open_frames(ThermalMap("tiff", tif))
    (tmp_path / "not.tif").write_bytes(b"not a tiff at all")
    with pytest.raises(DataError, match="not a readable TIFF stack"):
        open_frames(ThermalMap("tiff", tmp_path / "not.tif"))


@pytest.mark.parametrize("kw", [{}, {"byteorder": ">"}, {"compression": "zlib"}, {"tile": (16, 16)}],
                         ids=["plain", "big-endian", "zlib", "tiled"])
def test_tiff_stack_read_as_stored(tmp_path, kw):
    """Plain pages are read through a memmap at their header's offsets, the rest through tifffile: the
    frames are the same either way (a multi-page stack of separately written pages, as a camera's)."""
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 65535, size=(5, 32, 48), dtype=np.uint16)
    tif = tmp_path / "ir.tif"
    byteorder = kw.pop("byteorder", "<")
    with tifffile.TiffWriter(tif, byteorder=byteorder) as w:
        for fr in frames:
            w.write(fr, **kw)
    src = open_frames(ThermalMap("tiff", tif))
    try:
        got = [src.read(i) for i in (4, 0, 2)]  # any order
        for g, i in zip(got, (4, 0, 2)):
            assert g.dtype == np.uint16 and g.dtype.isnative
            np.testing.assert_array_equal(g, frames[i])
    finally:
        src.close()


def test_a_truncated_tiff_stack_is_named_before_anything_is_read(tmp_path):
    tif = tmp_path / "ir.tif"
    with tifffile.TiffWriter(tif) as w:
        for fr in _frames(n=3, h=8, w=8):
            w.write(fr)
    data = tif.read_bytes()
    with tifffile.TiffFile(tif) as t:
        last = t.pages[2].dataoffsets[0]
    tif.write_bytes(data[: last + 10])  # the last page's pixels cut short (its header kept)
    with pytest.raises(DataError, match="truncated: page 2"):
        open_frames(ThermalMap("tiff", tif))
