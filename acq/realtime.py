"""Real-time scheduling for a control loop's thread (Linux ``SCHED_FIFO``), as a context manager.

A closed loop shares its machine with whatever else runs there: a viewer, a compiler, another trial. Under
the default time-sharing policy any of them may take the loop's core for a scheduler slice (a few ms)
in the middle of a 0.2 ms servo tick. Under ``SCHED_FIFO`` the loop's thread runs whenever it is
runnable, ahead of every time-shared process; robot control stacks run their loops this way.

The policy is per thread. :func:`realtime_priority` sets it on the calling thread and puts the thread's
own policy back on exit; threads started inside inherit it (Linux's default), which is what the loop
needs: its writer and live-view publisher take the interpreter's lock, and one of them descheduled while
holding it would stall the loop anyway. Threads that never take the lock (the live view's server) are
handed back to time sharing by their owner (:func:`time_share`). Processes started inside inherit it too.

By default the kernel keeps 5 % of each second for time-shared work (``/proc/sys/kernel/sched_rt_runtime_us``
of ``sched_rt_period_us``), so a loop that never sleeps (the twin's virtual clock) does not lock a machine
up; where that reserve is turned off (-1), it can.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterator

from schemas.errors import UsageError


def rt_priority_option(command):
    """The ``--rt-priority N`` option of a command that runs a loop (:func:`realtime_priority`)."""
    import click

    return click.option("--rt-priority", type=int, default=None, metavar="1-99",
                        help="Run the loop under real-time scheduling (Linux SCHED_FIFO) at this priority, ahead "
                             "of everything else on the machine (a viewer, other jobs); needs root, CAP_SYS_NICE "
                             "or ulimit -r (docs/live.md).")(command)


def _has_fifo() -> bool:
    return hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_FIFO")


def fifo_priority_range() -> tuple[int, int]:
    """The priorities ``SCHED_FIFO`` takes here (1..99 on Linux); a UsageError where it does not exist."""
    if not _has_fifo():
        raise UsageError("--rt-priority: real-time scheduling (SCHED_FIFO) needs Linux; leave the option out here")
    return os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)


def permitted(priority: int = 1) -> bool:
    """Whether this thread may take ``SCHED_FIFO`` at ``priority`` here (tried, and put back at once)."""
    if not _has_fifo():
        return False
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError:  # PermissionError included
        return False
    os.sched_setscheduler(0, *before)
    return True


@contextmanager
def realtime_priority(priority: int | None) -> Iterator[str]:
    """Run the calling thread, and the threads it starts, under ``SCHED_FIFO`` at ``priority``.

    Parameters
    ----------
    priority : int or None
        1 (lowest) to 99; None changes nothing.

    Yields
    ------
    str
        The calling thread's scheduling inside, as :func:`describe` gives it.

    Raises
    ------
    UsageError
        Off Linux, with a priority out of range, or where this process may not use real-time scheduling
        (it needs root, ``CAP_SYS_NICE`` or an ``RLIMIT_RTPRIO`` of at least ``priority``).
    """
    if priority is None:
        yield describe()
        return
    lo, hi = fifo_priority_range()
    if not lo <= priority <= hi:
        raise UsageError(f"--rt-priority {priority}: SCHED_FIFO priorities are {lo} to {hi}")
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise UsageError(f"--rt-priority {priority}: this process may not use real-time scheduling (run it as "
                         "root, give it CAP_SYS_NICE, or raise its limit: ulimit -r)") from None
    try:
        yield describe()
    finally:
        os.sched_setscheduler(0, *before)


def time_share(thread_ids: set[int], nice: int) -> None:
    """Put native threads of this process (Linux thread ids) on the time-shared policy, at least ``nice``.

    For threads that never take the interpreter's lock (a server's own threads): they yield the CPU to the
    loop. Where the platform or the permissions do not allow it nothing changes."""
    for tid in thread_ids:
        try:
            if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(tid) != os.SCHED_OTHER:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            os.setpriority(os.PRIO_PROCESS, tid, max(os.getpriority(os.PRIO_PROCESS, tid), nice))
        except (OSError, AttributeError):
            pass


def describe(thread_id: int = 0) -> str:
    """A thread's scheduling in words: ``"SCHED_FIFO 20"`` or ``"SCHED_OTHER nice 0"`` (0: the caller)."""
    if not hasattr(os, "sched_getscheduler"):
        return "default"
    policy = os.sched_getscheduler(thread_id) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
    if policy in (os.SCHED_FIFO, os.SCHED_RR):
        name = "SCHED_FIFO" if policy == os.SCHED_FIFO else "SCHED_RR"
        return f"{name} {os.sched_getparam(thread_id).sched_priority}"
    nice = os.getpriority(os.PRIO_PROCESS, thread_id)  # per thread on Linux
    names = {os.SCHED_OTHER: "SCHED_OTHER", getattr(os, "SCHED_BATCH", -1): "SCHED_BATCH",
             getattr(os, "SCHED_IDLE", -2): "SCHED_IDLE"}
    return f"{names.get(policy, f'policy {policy}')} nice {nice}"
