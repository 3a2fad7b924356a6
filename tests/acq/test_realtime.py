"""Real-time scheduling of the loop's thread (``acq.realtime``): set, inherited by its threads, restored."""

import os
import threading

import pytest

from acq.live import LiveAddress, _thread_ids, open_live
from acq.realtime import describe, realtime_priority, time_share
from schemas.errors import UsageError

linux = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="SCHED_FIFO is Linux's")


def _permitted(priority: int = 1) -> bool:
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return False
    os.sched_setscheduler(0, *before)
    return True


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
    if not _permitted(7):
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


@linux
def test_the_live_views_server_threads_are_time_shared_and_its_publisher_is_not():
    if not _permitted(7):
        pytest.skip("this process may not use SCHED_FIFO")
    before = _thread_ids()
    with realtime_priority(7):
        view = open_live(LiveAddress("127.0.0.1", 0))
    try:
        new = _thread_ids() - before
        publisher = view._thread.native_id
        assert publisher in new and describe(publisher) == "SCHED_FIFO 7"
        server = new - {publisher}
        assert server, "the server starts threads of its own"
        for tid in server:
            assert describe(tid).startswith("SCHED_OTHER nice "), (tid, describe(tid))
            assert int(describe(tid).rsplit(" ", 1)[1]) >= 10
    finally:
        view.close()


@linux
def test_time_share_hands_a_fifo_thread_back_and_lowers_it():
    if not _permitted(7):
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
