"""Tables written while their rows arrive: the same file content as the table written whole."""

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from acq.derive import TableCollector, _read_messages, audio_scale, derive_tables
from acq.spool import TableSpool
from schemas.manifest import load_manifest

SCHEMA = pa.schema([("t_ns", pa.int64()), ("fz", pa.float32())])


def _columns(a, b):
    return {"t_ns": np.arange(a, b, dtype=np.int64), "fz": np.arange(a, b, dtype=np.float32) / 7}


def test_spool_writes_the_rows_in_the_row_groups_of_the_whole_table(tmp_path):
    spool = TableSpool(tmp_path / "force.parquet", SCHEMA, row_group=100)
    edges = [0, 1, 37, 137, 138, 400, 401, 655]  # batches smaller and larger than a row group
    for a, b in zip(edges[:-1], edges[1:]):
        spool.append(_columns(a, b))
    assert not (tmp_path / "force.parquet").exists()  # the final name appears only at close
    assert spool.close() == "force.parquet"
    whole = pa.Table.from_pydict(_columns(0, 655), schema=SCHEMA)
    pq.write_table(whole, tmp_path / "whole.parquet", compression="zstd", row_group_size=100)
    got, ref = pq.ParquetFile(tmp_path / "force.parquet"), pq.ParquetFile(tmp_path / "whole.parquet")
    assert [got.metadata.row_group(i).num_rows for i in range(got.num_row_groups)] == [100] * 6 + [55]
    assert got.read().equals(ref.read())
    assert spool.rows == 655
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_spool_abort_leaves_nothing_and_refuses_more_rows(tmp_path):
    spool = TableSpool(tmp_path / "audio.parquet", SCHEMA, row_group=10)
    spool.append(_columns(0, 25))
    spool.abort()
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="append after close"):
        spool.append(_columns(25, 30))


def test_spool_rejects_a_batch_that_does_not_fit_its_schema(tmp_path):
    spool = TableSpool(tmp_path / "x.parquet", SCHEMA, row_group=10)
    with pytest.raises((KeyError, pa.ArrowInvalid, pa.ArrowTypeError)):
        spool.append({"t_ns": np.arange(3)})  # a column missing
    spool.abort()


@pytest.mark.parametrize("stream_after", [0, 40, None])
def test_streaming_collector_gives_the_tables_built_at_the_end(twin_session, tmp_path, stream_after):
    """Whether streaming starts before the first message, after some were held (the session writer's
    thread may add before the session calls ``stream_to``), or never, the files hold the same tables."""
    m = load_manifest(twin_session)
    kw = {"daq_t_first_ns": m.devices["daq"]["t_first_ns"], "audio_scale": audio_scale(m.devices)}
    whole = derive_tables(twin_session / "raw.mcap", **kw)
    got = TableCollector()
    for k, (topic, msg, t) in enumerate(_read_messages(twin_session / "raw.mcap")):
        if k == stream_after:
            got.stream_to(tmp_path, **kw)
        got.add(topic, msg, t)
    res = got.result(**kw)
    streamed = {"force", "audio", "ir"} if stream_after is not None else set()
    assert set(res.written) == {f"{n}.parquet" for n in streamed}
    assert set(res.tables) == set(whole.tables) - streamed
    for name, table in whole.tables.items():
        back = pq.read_table(tmp_path / f"{name}.parquet") if name in streamed else res.tables[name]
        assert back.num_rows == table.num_rows > 0, name
        assert back.equals(table), name
    assert res.counts == whole.counts and list(res.counts) == list(whole.counts)
    assert res.force_tare == whole.force_tare and res.force_tare["offsets"] is not None


def test_a_session_shorter_than_the_tare_window_streams_its_force_untared(twin_session, tmp_path):
    m = load_manifest(twin_session)
    kw = {"daq_t_first_ns": m.devices["daq"]["t_first_ns"], "audio_scale": audio_scale(m.devices)}
    short, whole = TableCollector(), TableCollector()
    short.stream_to(tmp_path, **kw)
    for topic, msg, t in _read_messages(twin_session / "raw.mcap"):
        if topic == "/daq/force":
            if msg.first_index > 0:
                continue
            msg.data = msg.data[:1000 * 2 * len(msg.channels)]  # 1000 samples: well inside the window
        short.add(topic, msg, t)
        whole.add(topic, msg, t)
    res, ref = short.result(**kw), whole.result(**kw)
    assert res.force_tare["offsets"] is None and ref.force_tare == res.force_tare
    assert pq.read_table(tmp_path / "force.parquet").equals(ref.tables["force"])


def test_streaming_collector_refuses_a_different_first_sample_time_and_cleans_up(twin_session, tmp_path):
    got = TableCollector()
    got.stream_to(tmp_path, daq_t_first_ns=1000, audio_scale=1.0)
    for k, (topic, msg, t) in enumerate(_read_messages(twin_session / "raw.mcap")):
        got.add(topic, msg, t)
        if k > 50:
            break
    with pytest.raises(ValueError, match="first sample"):
        got.result(daq_t_first_ns=2000)
    assert list(tmp_path.iterdir()) == []
