"""``schemas.executor``: the executor options' checks, and on both executors which failures are retried."""

import json
import sys

import pytest
from click.testing import CliRunner

from acq.cli import main as acq_cli
from features.cli import main as features_cli
from schemas.errors import UsageError
from schemas.executor import ExecutorConfig, TaskCounts, TaskFailed, check_ray_address, map_tasks


def test_executor_config_refuses_what_cannot_run():
    with pytest.raises(UsageError, match="executor must be one of local, ray"):
        ExecutorConfig(kind="dask")
    with pytest.raises(UsageError, match="--ray-address goes with --executor ray"):
        ExecutorConfig(ray_address="head:6379")
    with pytest.raises(UsageError, match="retries >= 0"):
        ExecutorConfig(kind="ray", retries=-1)
    with pytest.raises(UsageError, match="must be HOST:PORT"):
        check_ray_address("head:port")
    with pytest.raises(UsageError, match="no Ray cluster answers there"):
        check_ray_address("127.0.0.1:1")  # nothing listens on port 1


def _one_line_usage_error(r, *words):
    assert r.exit_code == 2, r.output
    assert r.output.startswith("error:") and len(r.output.strip().splitlines()) == 1, r.output
    for w in words:
        assert w in r.output, r.output


def test_ray_missing_or_a_bad_address_is_one_line_and_exit_2_before_any_work(tmp_path, monkeypatch):
    out = tmp_path / "c"
    campaign = ["campaign", "--specimens", "rib-01", "--limit", "1", "--duration", "0.2", "--out", str(out)]
    _one_line_usage_error(CliRunner().invoke(acq_cli, campaign + ["--executor", "ray", "--ray-address", "127.0.0.1:1"]),
                          "--ray-address 127.0.0.1:1", "no Ray cluster")
    _one_line_usage_error(CliRunner().invoke(acq_cli, campaign + ["--ray-address", "127.0.0.1:1"]),
                          "--ray-address goes with --executor ray")
    sessions = tmp_path / "sessions" / "s"
    sessions.mkdir(parents=True)
    (sessions / "session.json").write_text(json.dumps({}))
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as without the extra
    _one_line_usage_error(CliRunner().invoke(acq_cli, campaign + ["--executor", "ray"]), "pip install -e '.[ray]'")
    _one_line_usage_error(CliRunner().invoke(features_cli, ["build", str(tmp_path / "sessions"), "--out",
                                                            str(tmp_path / "ds"), "--executor", "ray"]),
                          "pip install -e '.[ray]'")
    assert not out.exists() and not (tmp_path / "ds").exists()


@pytest.mark.xdist_group("ray")
def test_on_ray_a_crash_or_a_dead_worker_is_retried_and_a_data_fault_is_not(ray_cluster, tmp_path):
    marks = tmp_path / "attempts"
    marks.mkdir()

    def init(where):  # once per worker process: one file per process
        import os
        import pathlib

        pathlib.Path(where, f"init-{os.getpid()}").touch(exist_ok=False)

    def task(x):  # a local function: Ray pickles it by value
        import os
        import signal
        import tempfile

        tempfile.mkstemp(dir=marks, prefix=f"{x}-")
        attempt = sum(1 for p in marks.iterdir() if p.name.startswith(f"{x}-"))
        if x == 2:
            raise ValueError("bad data in item 2")  # a fault: reported, never retried
        if x == 3 and attempt == 1 or x == 6:
            raise RuntimeError(f"crash in item {x}")  # a crash: retried
        if x == 4 and attempt == 1 or x == 5:
            os.kill(os.getpid(), signal.SIGKILL)  # the worker dies: retried
        return x * x, os.getpid()

    counts = []
    cfg = ExecutorConfig(kind="ray", workers=2, ray_address=ray_cluster, retries=1)
    got = dict(map_tasks(task, range(7), cfg, faults=(ValueError,), initializer=init, initargs=(str(tmp_path),),
                         progress=counts.append))
    attempts = {x: sum(1 for p in marks.iterdir() if p.name.startswith(f"{x}-")) for x in range(7)}
    assert attempts == {0: 1, 1: 1, 2: 1, 3: 2, 4: 2, 5: 2, 6: 2}
    assert [got[x][0] for x in (0, 1, 3, 4)] == [0, 1, 9, 16]
    assert type(got[2]) is ValueError and str(got[2]) == "bad data in item 2"
    assert isinstance(got[5], TaskFailed) and "task 5 failed 2 time(s)" in str(got[5])
    assert isinstance(got[6], RuntimeError) and "crash in item 6" in str(got[6])
    assert counts[-1] == TaskCounts(done=4, running=0, failed=3, total=7)
    assert max(c.running for c in counts) == 2
    initialised = {int(p.name.split("-")[1]) for p in tmp_path.iterdir() if p.name.startswith("init-")}
    assert {got[x][1] for x in (0, 1, 3, 4)} <= initialised  # a second init in a process would have failed


def _flaky(x, marks):
    """A task that leaves one file per attempt in ``marks``; items 2 to 6 fail in their own ways."""
    import os
    import signal
    import tempfile
    from pathlib import Path

    tempfile.mkstemp(dir=marks, prefix=f"{x}-")
    attempt = sum(1 for p in Path(marks).iterdir() if p.name.startswith(f"{x}-"))
    if x == 2:
        raise ValueError("bad data in item 2")  # a fault: reported, never retried
    if x == 3 and attempt == 1 or x == 6:
        raise RuntimeError(f"crash in item {x}")  # a crash: retried
    if x == 4 and attempt == 1 or x == 5:
        os.kill(os.getpid(), signal.SIGKILL)  # the worker dies: retried
    return x * x


@pytest.mark.parametrize("workers", [1, 2])
def test_on_the_local_executor_a_crash_or_a_dead_worker_is_retried_and_a_data_fault_is_not(tmp_path, workers):
    """Item 5 kills its worker on every run and item 4 on its first: a pool that breaks with two tasks in
    flight runs them again one at a time, so only the task that kills its worker is charged."""
    import functools
    import multiprocessing

    marks = tmp_path / "attempts"
    marks.mkdir()
    items = range(7) if workers > 1 else [0, 1, 2, 3, 6]  # in this process a killed task would kill the test
    counts = []
    cfg = ExecutorConfig(kind="local", workers=workers, retries=1)
    got = dict(map_tasks(functools.partial(_flaky, marks=str(marks)), items, cfg, faults=(ValueError,),
                         mp_context=multiprocessing.get_context("fork"), progress=counts.append))
    attempts = {x: sum(1 for p in marks.iterdir() if p.name.startswith(f"{x}-")) for x in items}
    assert [got[x] for x in (0, 1, 3)] == [0, 1, 9]
    assert type(got[2]) is ValueError and str(got[2]) == "bad data in item 2" and attempts[2] == 1
    assert isinstance(got[6], RuntimeError) and "crash in item 6" in str(got[6])
    # a task in flight beside one that kills the pool runs once more than its own failures ask (uncharged)
    slack = int(workers > 1)
    assert 2 <= attempts[3] <= 2 + slack and 2 <= attempts[6] <= 2 + slack
    if workers > 1:
        assert got[4] == 16 and attempts[4] == 2
        assert isinstance(got[5], TaskFailed) and "task 5 failed 2 time(s): its worker process died" in str(got[5])
        assert 2 <= attempts[5] <= 3  # charged for the deaths of its runs alone
        assert all(attempts[x] <= 2 for x in (0, 1))  # a neighbour of a dying task runs again, never fails
    assert counts[-1] == TaskCounts(done=len(items) - 2 - (workers > 1), running=0, failed=2 + (workers > 1),
                                    total=len(items))
    assert max(c.running for c in counts) == workers
