"""Where independent tasks run: this process, a local process pool, or a Ray cluster.

``acq campaign`` (one burr's chain of sessions per task), ``features build`` (one session's feature rows)
and ``runtime eval`` (one specimen's trials) map a task function over their units with
:func:`map_tasks`, which yields ``(item, result or exception)`` as tasks finish.

- ``local`` (the default): ``workers`` 1 runs the tasks one after the other in this process; more start a
  ``ProcessPoolExecutor`` of that many processes (spawned, not forked, while this process is connected to
  Ray), with at most ``workers`` tasks in flight. A task that raises anything but one of the caller's
  ``faults`` runs again, up to ``retries`` more times, then yields its exception. A worker that dies
  breaks the pool: a new pool is started and the tasks that were in flight run again one at a time, so
  the task whose run kills its worker is the one charged (``TaskFailed`` after ``1 + retries`` deaths).
- ``ray``: each task is a Ray task of one CPU, at most ``workers`` of them in flight. :func:`executor_session`
  starts a local Ray of ``workers`` CPUs (no ``ray_address``) or joins the cluster at ``ray_address``, and
  shuts down only a Ray it started. A task whose worker dies, or that raises anything but one of the
  caller's ``faults``, runs again, up to ``retries`` more times (Ray's ``max_retries`` with
  ``retry_exceptions``); a fault (bad input data, reported as such by the caller) is never retried.

Ray is an optional extra (``pip install -e '.[ray]'``); this module imports it only for ``kind="ray"``.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import socket
import sys
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator

from .errors import DataError, UsageError

log = logging.getLogger(__name__)

EXECUTORS = ("local", "ray")
RAY_FIX = "pip install -e '.[ray]'"
CONNECT_TIMEOUT_S = 3.0
"""How long :func:`check_ray_address` waits for a TCP connection to the cluster's head [s]."""


@dataclass(frozen=True)
class ExecutorConfig:
    """``kind``: ``local`` or ``ray``; ``workers``: processes (local) or tasks in flight, and the CPUs of a
    Ray it starts (ray); ``ray_address``: a cluster to join (``HOST:PORT``, ``ray://HOST:PORT`` or
    ``auto``; None starts a local Ray); ``retries``: extra attempts of a task that crashed or whose worker
    died (on either executor)."""

    kind: str = "local"
    workers: int = 1
    ray_address: str | None = None
    retries: int = 2

    def __post_init__(self):
        if self.kind not in EXECUTORS:
            raise UsageError(f"executor must be one of {', '.join(EXECUTORS)}, got {self.kind!r}")
        if self.workers < 1 or self.retries < 0:
            raise UsageError(f"workers must be >= 1 and retries >= 0, got {self.workers}, {self.retries}")
        if self.ray_address is not None and self.kind != "ray":
            raise UsageError("--ray-address goes with --executor ray")


@dataclass(frozen=True)
class TaskCounts:
    """Tasks finished well (``done``), submitted and not finished (``running``), finished with an
    exception (``failed``), of ``total``."""

    done: int
    running: int
    failed: int
    total: int

    def describe(self) -> str:
        """One line for a progress display.

        >>> TaskCounts(3, 2, 1, 8).describe()
        'tasks 3/8 done, 2 running, 1 failed'
        """
        return f"tasks {self.done}/{self.total} done, {self.running} running, {self.failed} failed"


class TaskFailed(DataError):
    """A task that did not finish in ``1 + retries`` attempts for a reason other than its own exception
    (its worker process or node died; on Ray also: it could not be scheduled)."""


def _import_ray():
    try:
        import ray
    except ImportError:
        raise UsageError(f"--executor ray needs Ray, which is not installed: {RAY_FIX}") from None
    return ray


def check_ray_address(address: str) -> None:
    """Refuse, in a few seconds, a ``--ray-address`` that no Ray head answers on (``UsageError``);
    ``auto`` is left to Ray, which fails at once when it finds no cluster.

    >>> check_ray_address("no-port")
    Traceback (most recent call last):
    ...
    schemas.errors.UsageError: --ray-address 'no-port' must be HOST:PORT, ray://HOST:PORT or auto
    """
    if address == "auto":
        return
    hostport = address.removeprefix("ray://")
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"--ray-address {address!r} must be HOST:PORT, ray://HOST:PORT or auto")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise UsageError(f"--ray-address {address}: no Ray cluster answers there ({exc.strerror or exc})") from None


@contextmanager
def executor_session(cfg: ExecutorConfig) -> Iterator[None]:
    """Inside, tasks of ``cfg`` can run: for ``ray``, Ray is connected (joined if this process already is,
    else started or joined at ``cfg.ray_address``) and shut down on leaving only if it was started here.
    Raises ``UsageError`` (before any work) when Ray is not installed or the address answers no cluster."""
    if cfg.kind != "ray":
        yield
        return
    ray = _import_ray()
    if ray.is_initialized():
        yield
        return
    if cfg.ray_address is not None:
        check_ray_address(cfg.ray_address)
    kwargs = {"num_cpus": cfg.workers} if cfg.ray_address is None else {}
    try:
        ray.init(address=cfg.ray_address or "local", include_dashboard=False, log_to_driver=False,
                 logging_level=logging.WARNING, **kwargs)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        where = "cannot start a local Ray" if cfg.ray_address is None else f"--ray-address {cfg.ray_address}"
        raise UsageError(f"{where}: {(str(exc) or type(exc).__name__).splitlines()[0]}") from None
    try:
        yield
    finally:
        ray.shutdown()


def map_tasks(fn: Callable[[Any], Any], items: Iterable, cfg: ExecutorConfig, *,
              faults: tuple[type[BaseException], ...] = (), initializer: Callable | None = None,
              initargs: tuple = (), mp_context=None, progress: Callable[[TaskCounts], None] | None = None,
              label: Callable[[Any], str] = repr) -> Iterator[tuple[Any, Any]]:
    """Run ``fn(item)`` for every item; yield ``(item, result or exception)`` as each finishes.

    ``fn`` (and ``initializer``) must be picklable (a module-level function or a ``functools.partial`` of
    one) when the tasks leave this process. ``initializer(*initargs)`` runs once per worker process
    before its first task (not in this process: ``workers`` 1 of ``local`` calls ``fn`` as it is).
    ``faults``: the exceptions that mean bad input, never retried. ``mp_context``: the local pool's
    multiprocessing context. ``progress`` is called with the :class:`TaskCounts` at each change;
    ``label(item)`` names an item in a :class:`TaskFailed` message.
    """
    items = list(items)
    if cfg.kind == "ray":
        with executor_session(cfg):
            yield from _map_ray(fn, items, cfg, faults, initializer, initargs, progress, label)
        return
    counts = _Counter(len(items), progress)
    if cfg.workers <= 1:
        for item in items:
            counts.started(1)
            for attempt in range(1 + cfg.retries):
                try:
                    outcome = fn(item)
                except Exception as exc:  # noqa: BLE001 - the caller sorts faults from bugs
                    outcome = exc
                if not _retry(outcome, faults, attempt + 1, cfg.retries):
                    break
                log.warning("task %s raised %s; running it again", label(item), type(outcome).__name__)
            counts.finished(outcome, 0)
            yield item, outcome
        return
    if mp_context is None and _ray_connected():  # a forked child of a process with Ray's threads can hang
        mp_context = multiprocessing.get_context("spawn")
    yield from _map_pool(fn, items, cfg, faults, initializer, initargs, mp_context, counts, label)


def _retry(outcome, faults: tuple, attempts: int, retries: int) -> bool:
    """Whether a task that ended with ``outcome`` after ``attempts`` runs gets another."""
    return isinstance(outcome, Exception) and not isinstance(outcome, faults) and attempts <= retries


def _map_pool(fn, items: list, cfg: ExecutorConfig, faults, initializer, initargs, mp_context, counts,
              label) -> Iterator[tuple[Any, Any]]:
    """The local process pool, at most ``workers`` tasks in flight. A task that raises anything but a
    fault runs again, up to ``retries`` more times. A worker that dies breaks the pool: a new one is
    started, and the tasks that were in flight run again one at a time, so the one whose run kills its
    worker is found and charged (``TaskFailed`` after ``1 + retries`` deaths) and the others are not."""
    workers = min(cfg.workers, max(1, len(items)))
    waiting = deque(range(len(items)))  # not started yet (or to run again after an exception)
    suspects: deque[int] = deque()  # in flight when a pool broke: each runs alone
    attempts = [0] * len(items)
    in_flight: dict[Any, int] = {}
    alone: set[int] = set()  # the suspects taken so far: while one is in flight, nothing runs beside it
    pool = None
    try:
        while waiting or suspects or in_flight:
            if pool is None:
                pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp_context, initializer=initializer,
                                           initargs=initargs)
            while ((suspects or waiting) and len(in_flight) < (1 if suspects else workers)
                   and not alone.intersection(in_flight.values())):
                if suspects:
                    i = suspects.popleft()
                    alone.add(i)
                else:
                    i = waiting.popleft()
                in_flight[pool.submit(fn, items[i])] = i
            counts.started(len(in_flight))
            done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
            died = []
            for fut in done:
                i = in_flight.pop(fut)
                exc = fut.exception()
                if isinstance(exc, BrokenProcessPool):
                    died.append(i)
                    continue
                attempts[i] += 1
                outcome = exc if exc is not None else fut.result()
                if _retry(outcome, faults, attempts[i], cfg.retries):
                    log.warning("task %s raised %s; running it again", label(items[i]), type(outcome).__name__)
                    waiting.appendleft(i)
                    continue
                counts.finished(outcome, len(in_flight))
                yield items[i], outcome
            if not died:
                continue
            died += in_flight.values()  # the rest of the broken pool's tasks
            in_flight.clear()
            pool.shutdown(wait=True, cancel_futures=True)
            pool = None
            if len(died) > 1:
                log.warning("a worker process died with %d tasks in flight; running them again one at a time",
                            len(died))
                suspects.extend(died)
                continue
            i = died[0]  # it ran alone: its own run killed the worker
            attempts[i] += 1
            if attempts[i] <= cfg.retries:
                log.warning("task %s: its worker process died; running it again", label(items[i]))
                suspects.appendleft(i)
                continue
            failed = TaskFailed(f"task {label(items[i])} failed {attempts[i]} time(s): its worker process died")
            counts.finished(failed, 0)
            yield items[i], failed
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def _ray_connected() -> bool:
    ray = sys.modules.get("ray")
    return ray is not None and ray.is_initialized()


class _Counter:
    def __init__(self, total: int, progress):
        self.total, self.progress = total, progress
        self.done = self.failed = self.running = 0

    @property
    def n_finished(self) -> int:
        return self.done + self.failed

    def started(self, running: int) -> None:
        self.running = running
        self._show()

    def finished(self, outcome, running: int) -> None:
        if isinstance(outcome, BaseException):
            self.failed += 1
        else:
            self.done += 1
        self.running = running
        self._show()

    def _show(self) -> None:
        if self.progress:
            self.progress(TaskCounts(self.done, self.running, self.failed, self.total))


# ------------------------------------------------------------------------------------------------ ray


@dataclass(frozen=True)
class _Fault:
    """A task's exception that is one of the caller's faults, returned as a value so Ray does not retry it."""

    exc: BaseException


_INITIALISED: set[str] = set()
"""The initializers this (worker) process has run, each with its arguments."""


@contextmanager
def _working_dir(path: str) -> Iterator[None]:
    """The driver's working directory for one task (a worker of a joined cluster starts in its node's
    own), so that relative paths mean what they mean to the command; restored after the task."""
    before = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(before)


def _ray_task(fn, item, initializer, initargs, faults, cwd):
    """What a Ray worker runs, in the driver's working directory ``cwd``: the initializer once per process
    and arguments, then ``fn(item)``; a fault is returned (as :class:`_Fault`), not raised."""
    if not os.path.isdir(cwd):
        return _Fault(DataError(f"the working directory {cwd} does not exist on Ray node {socket.gethostname()}: "
                                "give every node the same filesystem at the same path"))
    with _working_dir(cwd):
        try:
            if initializer is not None:
                key = f"{initializer.__module__}.{initializer.__qualname__}{initargs!r}"
                if key not in _INITIALISED:
                    initializer(*initargs)
                    _INITIALISED.add(key)
            return fn(item)
        except faults as exc:
            return _Fault(exc)


def _map_ray(fn, items, cfg, faults, initializer, initargs, progress, label):
    ray = _import_ray()
    from ray.exceptions import RayError, RayTaskError

    remote = ray.remote(_ray_task).options(num_cpus=1, max_retries=cfg.retries, retry_exceptions=True)
    counts = _Counter(len(items), progress)
    pending: dict = {}
    todo, cwd = iter(items), os.getcwd()

    def submit() -> None:
        for item in todo:
            pending[remote.remote(fn, item, initializer, initargs, tuple(faults), cwd)] = item
            if len(pending) >= cfg.workers:
                break

    submit()
    counts.started(len(pending))
    try:
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            item = pending.pop(ref)
            try:
                outcome = ray.get(ref)
                outcome = outcome.exc if isinstance(outcome, _Fault) else outcome
            except RayTaskError as exc:  # the task's own exception, after its retries (an instance of it)
                outcome = exc
            except RayError as exc:
                outcome = TaskFailed(f"task {label(item)} failed {cfg.retries + 1} time(s): "
                                     f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}")
            submit()
            counts.finished(outcome, len(pending))
            yield item, outcome
    finally:
        for ref in pending:
            ray.cancel(ref)


__all__ = ["EXECUTORS", "ExecutorConfig", "RAY_FIX", "TaskCounts", "TaskFailed", "check_ray_address",
           "executor_session", "map_tasks"]
