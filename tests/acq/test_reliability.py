"""Reliability of the recorder: killed, interrupted, or out of disk, the data written stays usable."""

import json
import os
import resource
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq

from schemas import load_manifest, open_session

from .conftest import ROOT, run_acq


def _start_realtime(out, session_id, duration=30, preexec=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "acq.cli", "record", "--realtime", "--duration", str(duration),
                             "--out", str(out), "--session-id", session_id, "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, preexec_fn=preexec)


def _on_disk(folder):
    """(last force message time [ns], 0 if none; IR frames) in the chunks of raw.mcap the running recorder
    has closed so far, read with mcap's stream reader up to the chunk still being written."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    from schemas import topics as T

    last, frames, topics = 0, 0, {}
    try:
        with open(folder / "raw.mcap", "rb") as fh:
            for rec in StreamReader(fh, skip_magic=False, emit_chunks=False).records:
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    topic = topics.get(rec.channel_id)
                    last = max(last, rec.log_time) if topic == T.TOPIC_FORCE else last
                    frames += topic == T.TOPIC_IR
    except (FileNotFoundError, McapError, EOFError, ValueError, KeyError):
        pass  # not created yet, or the chunk being written
    return last, frames


def _wait_for_data(folder, seconds, timeout=120):
    """Wait until the chunks the recorder has closed hold ``seconds`` of force data and some IR frames
    (session time, not the wall clock: a recorder held off by a busy machine is behind the wall clock)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if (folder / "session.json").exists():
            t_first = load_manifest(folder).devices["daq"].get("t_first_ns")
            last, frames = _on_disk(folder)
            if t_first and frames and last - t_first >= seconds * 1e9:
                return
        time.sleep(0.1)
    raise AssertionError(f"the recorder did not write {seconds} s of data in {timeout} s")


def _closed_chunk_steps(folder, seconds):
    """The steps [s of session time] by which the last force time on disk advanced, polled for ``seconds``."""
    ends = [_on_disk(folder)[0]]
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        time.sleep(0.05)
        last = _on_disk(folder)[0]
        if last > ends[-1]:
            ends.append(last)
    return np.diff(ends) / 1e9


def test_sigkill_then_recover_keeps_all_but_the_last_second(tmp_path):
    folder = tmp_path / "killed"
    proc = _start_realtime(tmp_path, "killed")
    _wait_for_data(folder, 2.0)
    # chunks close every 0.5 s of session time, so a kill loses at most about that (and what is in flight)
    steps = _closed_chunk_steps(folder, 1.5)
    assert len(steps) >= 1 and np.median(steps) <= 0.65, steps
    on_disk_ns = _on_disk(folder)[0]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert load_manifest(folder).status == "recording"
    assert list(folder.glob(".force.parquet.tmp-*"))  # the recorder was streaming its force table
    r = run_acq("recover", folder)
    assert r.returncode == 0, r.stderr
    m = load_manifest(folder)
    assert m.status == "recovered"
    force_t = pq.read_table(folder / "force.parquet", columns=["t_ns"]).column("t_ns").to_numpy()
    assert force_t[0] == m.devices["daq"]["t_first_ns"]
    assert force_t[-1] >= on_disk_ns  # every closed chunk's data is recovered
    assert np.all(np.diff(force_t) > 0)
    assert (folder / "raw.partial.mcap").exists()  # what the recorder wrote is kept untouched
    assert not list(folder.glob(".*.tmp-*"))  # no table the killed recorder left half-written
    r = run_acq("check", folder)
    assert r.returncode == 0, r.stderr + r.stdout
    s = open_session(folder)
    assert len(s.ir) > 0 and len(s.robot) > 0


def test_ctrl_c_closes_an_incomplete_but_valid_session(tmp_path):
    folder = tmp_path / "interrupted"
    proc = _start_realtime(tmp_path, "interrupted")
    _wait_for_data(folder, 1.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    m = load_manifest(folder)
    assert m.status == "incomplete"
    assert 1.0 < m.duration_s < 20
    assert run_acq("check", folder).returncode == 0
    kinds = open_session(folder).events["kind"].to_list()
    assert kinds[0] == "start" and kinds[-1] == "stop"


def _limit_file_size():
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
    resource.setrlimit(resource.RLIMIT_FSIZE, (4_000_000, 4_000_000))


def test_full_disk_stops_cleanly_and_stays_recoverable(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "acq.cli", "record", "--duration", "10", "--out", str(tmp_path),
                        "--session-id", "full", "--quiet"], capture_output=True, text=True, env=env,
                       preexec_fn=_limit_file_size, timeout=120)
    folder = tmp_path / "full"
    assert r.returncode == 1
    assert "I/O error" in r.stderr and "acq recover" in r.stderr
    assert "I/O error" in (folder / "acq.log").read_text()
    m = load_manifest(folder)
    assert m.status == "failed" and any("I/O error" in n for n in m.notes)
    r = run_acq("recover", folder)
    assert r.returncode == 0, r.stderr
    s = open_session(folder)
    assert s.manifest.status == "recovered"
    assert len(s.force) > 51_200  # more than a second of data survived
    assert run_acq("check", folder).returncode == 0
    detail = json.loads(s.events["detail"][0])
    assert detail["session_id"] == "full"
