"""The live Foxglove view (``--live``): a client on loopback gets decodable messages of every advertised
schema during a twin recording, the same bytes as the MCAP file where the topic is in both, and a client
that keeps connecting and disconnecting changes nothing in the session."""

import hashlib
import json
import socket
import time

import polars as pl
import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader

from acq.live import LiveAddress, open_live, parse_live
from acq.live_probe import Probe
from acq.realtime import permitted, realtime_priority
from acq.recorder import RecordConfig, record
from schemas.errors import UsageError

from .conftest import run_acq

pytest.importorskip("websockets")

PROTO = {m.DESCRIPTOR.full_name: m for m in (RawImage, JointStates, PoseInFrame, Log, FrameTransforms, SceneUpdate)}


def test_parse_live_takes_port_or_host_port_and_refuses_a_remote_host():
    assert parse_live("8765") == LiveAddress("127.0.0.1", 8765)
    assert parse_live("[::1]:9000") == LiveAddress("::1", 9000)
    assert parse_live("0.0.0.0:9000", allow_remote=True).host == "0.0.0.0"
    for bad in ("x", "70000", "10.1.2.3:8765", "example.org:1"):
        with pytest.raises(UsageError):
            parse_live(bad)


def test_record_refuses_a_busy_port_and_a_remote_host_before_anything_moves(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        busy = run_acq("record", "--duration", "1", "--out", tmp_path, "--quiet", "--live", port)
    remote = run_acq("record", "--duration", "1", "--out", tmp_path, "--quiet", "--live", "192.0.2.1:8765")
    for r in (busy, remote):
        assert r.returncode == 2, r.stderr
        assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: --live"), r.stderr
    assert "in use" in busy.stderr and "--live-allow-remote" in remote.stderr
    assert not any(tmp_path.iterdir())  # no session folder


def _mcap_messages(path, topic):
    with open(path, "rb") as fh:
        out: dict[int, list[bytes]] = {}
        for _, _, m in make_reader(fh).iter_messages(topics=[topic]):
            out.setdefault(m.log_time, []).append(m.data)
        return out


def _recorded(tmp_path, name, view=None, seconds=3.0):
    cfg = RecordConfig(out=tmp_path / name, specimen="rib-01", duration_s=seconds, seed=3, session_id="s")
    res = record(cfg, live=view)
    assert res.error is None and res.manifest.status == "complete"
    return res


def test_a_client_receives_every_schema_and_the_mcap_bytes(tmp_path, idle_machine, live_port):
    view = open_live(LiveAddress("127.0.0.1", live_port))
    with view:
        probe = Probe(view.port).start()
        assert probe.connected()
        time.sleep(0.3)  # the subscription reaches the server
        res = _recorded(tmp_path, "live", view)
        assert view.wait_published()
        time.sleep(0.5)  # the server sends what was published
    got = probe.stop()
    # a recording has no belief (runtime only: tests/runtime/test_live.py); every other channel has messages
    assert set(got.messages) == set(got.channels) - {"/runtime/belief"}
    for topic, msgs in got.messages.items():
        ch, payload = got.channels[topic], msgs[-1][1]
        if ch["encoding"] == "protobuf":
            PROTO[ch["schemaName"]].FromString(payload)
        else:
            assert isinstance(json.loads(payload), dict)
    mcap = res.path / "raw.mcap"
    for topic in ("/thermal/raw", "/robot/joint_states", "/robot/tcp_pose", "/events"):
        in_file = _mcap_messages(mcap, topic)
        live = got.messages[topic]
        assert live and all(data in in_file[t] for t, data in live), topic
    frames = got.messages["/thermal/raw"]
    assert 10 <= len(frames) <= 16  # 5 Hz of 3 s (25 fps recorded)
    assert 100 <= len(got.messages["/robot/joint_states"]) <= 151  # 50 Hz
    force = [json.loads(p) for _, p in got.messages["/live/force"]]
    assert 500 <= len(force) <= 601 and force[-1]["f_max"] == 27.0
    assert "live view: 0 messages dropped (live_drops)" in res.manifest.notes


def test_under_realtime_scheduling_the_client_gets_every_schema_and_the_session_is_the_same(tmp_path,
                                                                                            idle_machine, live_port):
    if not permitted(5):
        pytest.skip("this process may not use SCHED_FIFO")
    plain = _recorded(tmp_path, "plain", seconds=2.0)
    with realtime_priority(5):  # the view's publisher inherits the policy; its server threads do not
        view = open_live(LiveAddress("127.0.0.1", live_port))
    with view:
        probe = Probe(view.port).start()  # the client stays time-shared, as a viewer would
        assert probe.connected()
        time.sleep(0.3)
        with realtime_priority(5):
            live = _recorded(tmp_path, "live", view, seconds=2.0)
        assert view.wait_published()
        time.sleep(0.5)
    got = probe.stop()
    assert set(got.messages) == set(got.channels) - {"/runtime/belief"}
    assert 6 <= len(got.messages["/thermal/raw"]) <= 11  # 5 Hz of 2 s
    assert "live view: 0 messages dropped (live_drops)" in live.manifest.notes
    assert _table_hashes(plain.path) == _table_hashes(live.path)


def _table_hashes(folder):
    start = json.loads((folder / "session.json").read_text())["start_ns"]
    out = {}
    for p in sorted(folder.glob("*.parquet")):
        df = pl.read_parquet(p)
        stamps = [c for c in df.columns if c.endswith("_ns")]  # the session clock's origin: the wall clock
        df = df.with_columns(*(pl.col(c) - start for c in stamps))
        out[p.name] = hashlib.sha256(df.hash_rows(seed=0).to_numpy().tobytes()).hexdigest()
    return out


def test_a_client_that_keeps_reconnecting_changes_nothing_in_the_session(tmp_path, idle_machine, live_port):
    plain = _recorded(tmp_path, "plain", seconds=2.0)
    view = open_live(LiveAddress("127.0.0.1", live_port))
    with view:
        probe = Probe(view.port, churn_s=0.05).start()
        live = _recorded(tmp_path, "live", view, seconds=2.0)
    got = probe.stop()
    assert got.connections >= 2
    assert _table_hashes(plain.path) == _table_hashes(live.path)


def test_the_shipped_layout_is_valid_and_names_only_served_topics():
    import importlib.util
    from pathlib import Path

    from acq.live import JSON_TOPICS, PROTO_TOPICS

    folder = Path(__file__).resolve().parents[2] / "data" / "foxglove"
    text = (folder / "rl-macro-layout.json").read_text()
    layout = json.loads(text)
    topics = set()

    def walk(node):
        if isinstance(node, dict):
            for k, v in node.items():
                if k in ("value", "imageTopic", "topicToRender") and isinstance(v, str):
                    topics.add(v.split(".", 1)[0])  # "/live/force.f" -> "/live/force"
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(layout)
    served = set(JSON_TOPICS) | set(PROTO_TOPICS)
    assert topics and topics <= served, topics - served
    spec = importlib.util.spec_from_file_location("make_layout", folder / "make_layout.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.layout().to_json() + "\n" == text  # the file is what make_layout.py writes


def test_the_force_stream_decimates_to_200_hz_and_takes_f_rms_every_hop():
    import numpy as np

    from acq.live import _ForceStream

    fs = 51_200.0
    stream = _ForceStream(fs, t_first_ns=0)
    force = np.tile([3.0, 4.0, 0.0, 0.1, 0.1, 0.1], (512, 1))
    means, rms = [], []
    for k in range(100):  # 1 s in blocks of 10 ms
        m, r = stream.add(k * 512, force)
        means += m
        rms += r
    assert len(means) == 200 and len(rms) == 20
    assert means[0][1]["f"] == 5.0 and rms[-1][1]["f_rms"] == 5.0
    assert means[0][0] == round(255 * 1e9 / fs) and rms[0][0] == round(2559 * 1e9 / fs)
