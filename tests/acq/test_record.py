import json
from collections import Counter

import numpy as np
import polars as pl
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from acq.recorder import RecordConfig, ScheduleStep, UsageError, record
from schemas import open_session
from schemas import topics as T

from .conftest import run_acq


def test_session_reads_back_with_official_readers(twin_session):
    with open(twin_session / "raw.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        topics = Counter(ch.topic for _, ch, _, _ in reader.iter_decoded_messages())
        summary = make_reader(open(twin_session / "raw.mcap", "rb")).get_summary()
    assert {s.name for s in summary.schemas.values()} >= {"foxglove.RawImage", "foxglove.RawAudio",
                                                          "foxglove.JointStates", "foxglove.PoseInFrame",
                                                          "foxglove.Log", "rlmacro.AnalogBlock"}
    assert 73 <= topics[T.TOPIC_IR] <= 75  # 3 s at 25 Hz, less frames still in flight (latency)
    assert topics[T.TOPIC_JOINTS] == 300 and topics[T.TOPIC_SPINDLE] == 300
    force = pl.read_parquet(twin_session / "force.parquet")
    assert force.columns == ["t_ns", "fx", "fy", "fz", "mx", "my", "mz"]


def test_counts_equal_rate_times_duration_and_time_increases(twin_session):
    s = open_session(twin_session, verify_hashes=True)
    assert s.manifest.status == "complete"
    assert len(s.force) == len(s.audio) == 3 * 51_200
    assert 73 <= len(s.ir) <= 75 and len(s.robot) == 300 and len(s.spindle) == 300 and len(s.truth) == 300
    for frame in (s.force, s.audio, s.ir, s.robot, s.spindle, s.truth):
        assert np.all(np.diff(frame["t_ns"].to_numpy()) > 0)
    dt = np.diff(s.force["t_ns"].to_numpy())
    assert abs(dt.mean() - 1e9 / 51_200) < 1e-3
    img = s.ir_frame(10)
    assert img.shape == (192, 256) and img.dtype == np.uint16
    assert 280 * 64 < np.median(img) < 320 * 64  # room-temperature scene in Kelvin x 64


def test_acq_check_and_info_pass(twin_session):
    r = run_acq("check", twin_session)
    assert r.returncode == 0, r.stderr
    r = run_acq("info", twin_session, "--json")
    info = json.loads(r.stdout)
    assert info["streams"]["force"]["rate_hz"] == pytest.approx(51_200, rel=1e-6)
    assert info["streams"]["ir"]["rate_hz"] == pytest.approx(25, rel=1e-3)


def test_same_seed_same_data_other_seed_other_noise(tmp_path):
    a = record(RecordConfig(out=tmp_path, duration_s=1.0, seed=3, session_id="a"))
    b = record(RecordConfig(out=tmp_path, duration_s=1.0, seed=3, session_id="b"))
    c = record(RecordConfig(out=tmp_path, duration_s=1.0, seed=4, session_id="c"))
    fa, fb, fc = (open_session(r.path).force.drop("t_ns").to_numpy() for r in (a, b, c))
    assert np.array_equal(fa, fb)
    assert not np.array_equal(fa, fc)


def test_schedule_steps_become_action_events(tmp_path):
    steps = (ScheduleStep(0.5, 4.0, 25000, 1.0), ScheduleStep(1.2, 2.0, 15000, 0.5))
    r = record(RecordConfig(out=tmp_path, duration_s=2.0, schedule=steps, session_id="sched"))
    acts = open_session(r.path).actions()
    assert acts["v_f"].to_list() == [3.0, 4.0, 2.0]
    t = (acts["t_ns"].to_numpy() - r.manifest.start_ns) / 1e9
    assert t == pytest.approx([0.0, 0.5, 1.2], abs=1e-6)
    sp = open_session(r.path).spindle
    late = sp.filter(pl.col("t_ns") > r.manifest.start_ns + int(1.9e9))
    assert late["n_cmd"].to_numpy() == pytest.approx(15000)


@pytest.mark.parametrize("args, message", [
    (["--specimen", "femur-01"], "femur-01"),
    (["--vf", "12"], "v_f=12"),
    (["--n", "80000"], "n=80000"),
    (["--ap", "3"], "a_p=3"),
    (["--duration", "-1"], "--duration"),
])
def test_bad_input_exit_2_one_line_nothing_created(tmp_path, args, message):
    out = tmp_path / "out"
    r = run_acq("record", "--out", out, "--duration", "1", "--quiet", *args)
    assert r.returncode == 2
    assert message in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_existing_session_not_overwritten(tmp_path):
    args = ("record", "--out", tmp_path, "--duration", "0.3", "--session-id", "x", "--quiet")
    assert run_acq(*args).returncode == 0
    before = (tmp_path / "x" / "session.json").read_bytes()
    r = run_acq(*args)
    assert r.returncode == 2 and "exists" in r.stderr
    assert (tmp_path / "x" / "session.json").read_bytes() == before
    assert run_acq(*args, "--overwrite").returncode == 0


def test_unwritable_output_folder(tmp_path):
    f = tmp_path / "afile"
    f.write_text("")
    r = run_acq("record", "--out", f / "sub", "--duration", "0.3", "--quiet")
    assert r.returncode == 2 and "not a folder" in r.stderr
    r = run_acq("record", "--out", "/proc/rl-macro-test", "--duration", "0.3", "--quiet")
    assert r.returncode == 2 and "/proc/rl-macro-test" in r.stderr


def test_usage_error_raised_before_anything_exists(tmp_path):
    with pytest.raises(UsageError, match="skull- or rib-|rib-|skull-"):
        record(RecordConfig(out=tmp_path / "o", specimen="tibia-9", duration_s=1))
    assert not (tmp_path / "o").exists()


def test_check_refuses_an_unknown_event_kind(twin_session, tmp_path):
    import shutil

    import pyarrow.parquet as pq

    from schemas import load_manifest, sha256_file

    folder = tmp_path / "odd"
    shutil.copytree(twin_session, folder)
    ev = pq.read_table(folder / "events.parquet")
    kinds = ev.column("kind").to_pylist()
    kinds[-1] = "teleport"
    pq.write_table(ev.set_column(1, ev.schema.field("kind"), [kinds]), folder / "events.parquet")
    m = load_manifest(folder)
    m.files["events.parquet"]["sha256"] = sha256_file(folder / "events.parquet")
    m.save(folder)
    r = run_acq("check", folder)
    assert r.returncode == 1 and "unknown event kind 'teleport'" in r.stderr
