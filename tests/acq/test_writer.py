"""The session writer without its thread: what a real-time loop pumps between its ticks."""

import threading
import time

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from acq.writer import McapSessionWriter
from schemas import topics as T


def _events(path):
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        return [(m.log_time, p.name) for _, ch, m, p in reader.iter_decoded_messages() if ch.topic == T.TOPIC_EVENTS]


def test_unthreaded_writer_writes_only_when_pumped_and_never_blocks_the_producer(tmp_path):
    before = {t.name for t in threading.enumerate()}
    w = McapSessionWriter(tmp_path / "raw.mcap", queue_blocks=8, threaded=False).start()
    assert {t.name for t in threading.enumerate()} == before  # no writer thread
    producer = threading.Thread(target=lambda: [w.add_event(1000 + i, f"e{i}") for i in range(50)])
    producer.start()  # far more than queue_blocks: a producer with no thread behind it must not wait
    producer.join(timeout=10)
    assert not producer.is_alive()
    assert w.messages == 0  # nothing encoded until the loop's slack
    w.pump()
    assert w.messages == 50
    for i in range(50, 60):
        w.add_event(1000 + i, f"e{i}")
    w.finish()  # finish pumps what is left
    assert _events(tmp_path / "raw.mcap") == [(1000 + i, f"e{i}") for i in range(60)]


def test_threaded_writer_ignores_pump(tmp_path):
    with McapSessionWriter(tmp_path / "raw.mcap") as w:
        w.add_event(5, "only")
        w.pump()  # the thread writes; pumping changes nothing
    assert _events(tmp_path / "raw.mcap") == [(5, "only")]


def test_tables_collected_while_writing_equal_those_read_back_from_the_file(twin_session):
    """A recording's tables come from the writer's collector; ``acq recover`` reads raw.mcap back. Every
    table (force, audio, IR, robot, spindle, events and the twin's truth) must be the same either way."""
    import pyarrow.parquet as pq

    from acq.derive import audio_scale, derive_tables
    from schemas.manifest import load_manifest

    m = load_manifest(twin_session)
    back = derive_tables(twin_session / "raw.mcap", daq_t_first_ns=m.devices["daq"]["t_first_ns"],
                         audio_scale=audio_scale(m.devices))
    assert set(back.tables) == {p.stem for p in twin_session.glob("*.parquet")}
    assert {"force", "audio", "ir", "robot", "spindle", "events", "truth", "truth_ir"} <= set(back.tables)
    for name, table in back.tables.items():
        written = pq.read_table(twin_session / f"{name}.parquet")
        assert written.num_rows == table.num_rows > 0, name
        assert written.equals(table), name
    assert m.counters["samples"] == back.counts
    assert m.devices["daq"]["tare"] == back.force_tare


def _chunk_count(path):
    with open(path, "rb") as fh:
        return len(make_reader(fh).get_summary().chunk_indexes)


def test_chunks_close_by_session_time_or_by_size_alone(tmp_path):
    """A recording's chunks close every ``flush_every_s`` of session time (what ``acq recover`` can read
    after a crash); with ``flush_every_s=None`` (an import, written whole or removed) only by size."""
    for name, every in (("timed", 0.5), ("by-size", None)):
        with McapSessionWriter(tmp_path / f"{name}.mcap", threaded=False, flush_every_s=every) as w:
            for i in range(40):  # 40 events over 3.9 s of session time, a few hundred bytes in all
                w.add_event(i * 100_000_000, f"e{i}")
                w.pump()
        assert _events(tmp_path / f"{name}.mcap") == [(i * 100_000_000, f"e{i}") for i in range(40)]
    assert _chunk_count(tmp_path / "timed.mcap") >= 7  # 3.9 s / 0.5 s
    assert _chunk_count(tmp_path / "by-size.mcap") == 1


def test_an_mcap_thread_writes_the_same_file_and_its_errors_reach_the_producer(tmp_path):
    """``mcap_thread=True`` (an import's writer) adds the messages on a thread of their own: the file has
    the same bytes, chunks included, as the one written in the caller's thread; a write that fails there
    is raised by the producer's next call."""
    import pytest

    from acq.writer import WriterError

    for name, thread in (("caller", False), ("thread", True)):
        before = {t.name for t in threading.enumerate()}
        w = McapSessionWriter(tmp_path / f"{name}.mcap", threaded=False, flush_every_s=0.5, mcap_thread=thread)
        with w:
            assert ("mcap-chunks" in {t.name for t in threading.enumerate()} - before) == thread
            for i in range(40):
                w.add_event(i * 100_000_000, f"e{i}")
                w.pump()
        assert {t.name for t in threading.enumerate()} == before  # the thread ends with the file
    assert (tmp_path / "thread.mcap").read_bytes() == (tmp_path / "caller.mcap").read_bytes()
    assert _chunk_count(tmp_path / "thread.mcap") >= 7

    w = McapSessionWriter(tmp_path / "broken.mcap", threaded=False, flush_every_s=0.5, mcap_thread=True).start()
    w._fh.close()  # the file goes away under the MCAP thread (a disk pulled out): its first chunk fails
    with pytest.raises(WriterError, match="broken.mcap"):
        for i in range(10_000):  # the thread's error reaches a later call of the producer
            w.add_event(i * 100_000_000, f"e{i}")
            w.pump()
            time.sleep(0.001)
    with pytest.raises(WriterError):
        w.finish()


def test_joint_and_pose_messages_from_templates_are_the_messages_built_field_by_field():
    import numpy as np
    import pytest
    from foxglove_schemas_protobuf.JointState_pb2 import JointState
    from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    from acq.writer import JOINT_NAMES, joints_message, pose_message

    q = np.array([0.1, -0.2, 0.3, -1.4, 0.5, 0.6, -0.7])
    want = JointStates(timestamp=T.stamp(1_500_000_123), joints=[JointState(name=n, position=float(p))
                                                                   for n, p in zip(JOINT_NAMES, q)])
    assert joints_message(1_500_000_123, q) == want
    assert joints_message(7, q * 2).joints[3].position == -2.8  # a copy of the template, not the template
    pos, quat = np.array([0.61, 0.02, 0.24]), np.array([0.0, 1.0, 0.0, 0.0])
    want = PoseInFrame(timestamp=T.stamp(42), frame_id="iiwa_link_0", pose=Pose(
        position=Vector3(x=0.61, y=0.02, z=0.24), orientation=Quaternion(x=0.0, y=1.0, z=0.0, w=0.0)))
    assert pose_message(42, pos, quat).SerializeToString() == want.SerializeToString()
    with pytest.raises(ValueError, match="7 joint positions, got 6"):
        joints_message(0, q[:6])
