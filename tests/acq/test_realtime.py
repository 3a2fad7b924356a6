"""Real-time scheduling of the loop's thread (``acq.realtime``): set, inherited by its threads, restored."""

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from acq.realtime import describe, permitted, realtime_priority, time_share
from schemas.errors import UsageError

linux = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="SCHED_FIFO is Linux's")


def _policy_of_a_new_thread() -> str:
    seen = []
    t = threading.Thread(target=lambda: seen.append(describe()))
    t.start()
    t.join()
    return seen[0]


def test_none_changes_nothing():
    before = describe()
    with realtime_priority(None) as inside:
        assert inside == before == describe()
    assert describe() == before


@linux
def test_a_priority_out_of_range_is_refused_before_anything_changes():
    before = describe()
    for bad in (0, 100):
        with pytest.raises(UsageError, match=rf"--rt-priority {bad}: SCHED_FIFO priorities are 1 to 99"):
            with realtime_priority(bad):
                pass
    assert describe() == before


@linux
def test_without_the_permission_one_line_says_how_to_get_it(monkeypatch):
    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with pytest.raises(UsageError, match=r"may not use real-time scheduling \(run it as root, give it CAP_SYS_NICE"):
        with realtime_priority(20):
            pass


@linux
def test_the_thread_and_the_threads_it_starts_run_fifo_and_the_policy_comes_back():
    if not permitted(7):
        pytest.skip("this process may not use SCHED_FIFO")
    before = describe()
    assert before != "SCHED_FIFO 7"
    with realtime_priority(7) as inside:
        assert inside == describe() == "SCHED_FIFO 7"
        assert _policy_of_a_new_thread() == "SCHED_FIFO 7"
    assert describe() == before and _policy_of_a_new_thread() == before
    with pytest.raises(RuntimeError, match="boom"):  # restored on an exception as well
        with realtime_priority(7):
            raise RuntimeError("boom")
    assert describe() == before


_VIEW_UNDER_FIFO = """
import json, sys
from acq.live import LiveAddress, _thread_ids, open_live
from acq.realtime import describe, realtime_priority
before = _thread_ids()
with realtime_priority(7):
    view = open_live(LiveAddress("127.0.0.1", int(sys.argv[1])))
print(json.dumps({"publisher": describe(view._thread.native_id), "main": describe(),
                  "server": [describe(t) for t in _thread_ids() - before - {view._thread.native_id}]}))
view.close()
"""


@linux
def test_the_live_views_server_threads_are_time_shared_and_its_publisher_is_not(live_port):
    if not permitted(7):
        pytest.skip("this process may not use SCHED_FIFO")
    # a fresh interpreter: the SDK starts its server's threads once per process
    out = subprocess.run([sys.executable, "-c", _VIEW_UNDER_FIFO, str(live_port)], capture_output=True, text=True, timeout=60,
                         env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}, check=True)
    seen = json.loads(out.stdout.strip().splitlines()[-1])
    assert seen["publisher"] == "SCHED_FIFO 7" and seen["main"] != "SCHED_FIFO 7"
    assert seen["server"], "the server starts threads of its own"
    for s in seen["server"]:
        assert s.startswith("SCHED_OTHER nice ") and int(s.rsplit(" ", 1)[1]) >= 10, seen


@linux
def test_time_share_hands_a_fifo_thread_back_and_lowers_it():
    if not permitted(7):
        pytest.skip("this process may not use SCHED_FIFO")
    ready, done, tid = threading.Event(), threading.Event(), []

    def worker():
        tid.append(threading.get_native_id())
        ready.set()
        done.wait(5)

    with realtime_priority(7):
        t = threading.Thread(target=worker)
        t.start()
    ready.wait(5)
    assert describe(tid[0]) == "SCHED_FIFO 7"
    time_share({tid[0]}, 5)
    after = describe(tid[0])
    assert after.startswith("SCHED_OTHER nice ") and int(after.rsplit(" ", 1)[1]) >= 5, after
    done.set()
    t.join()
