"""The session writer without its thread: what a real-time loop pumps between its ticks."""

import threading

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
