"""Shared fixtures: whole twin line cuts, recorded once per test process.

Each test process computes on one core: the suite runs as ``pytest -n 2`` on two cores, and the wall-clock
tests (the served rig) must not be starved by a training test in the other worker asking for two
threads. The session sets PyTorch to one thread; the trainers' configs default to ``threads=None``, which
keeps the process's count, so a training run asks for more only where a test passes ``threads``.
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest  # noqa: E402

FIXED_TEST_PORTS = (48898,)
"""Ports the tests' servers must have to themselves: ADS (AMS/TCP) listens on 48898, fixed by the protocol."""


def free_port() -> int:
    """A free loopback TCP port, never one of ``FIXED_TEST_PORTS`` (a server on an ephemeral port drawn by
    chance as 48898 would make the ADS tests fail to bind)."""
    import socket

    while True:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port not in FIXED_TEST_PORTS:
            return port


@pytest.fixture
def live_port() -> int:
    """A port for a test's live view (``free_port``: port 0 could draw ADS's 48898)."""
    return free_port()


@pytest.fixture(autouse=True, scope="session")
def _one_compute_thread_per_test_process():
    from training.scoped import torch_threads

    with torch_threads(1):
        yield


@pytest.fixture(scope="session")
def rib_cuts(tmp_path_factory):
    """Two complete line cuts (rib-01 at 3 mm/s, rib-02 at 2 mm/s with a depth step) -> folder of sessions."""
    from acq.recorder import RecordConfig, ScheduleStep, record

    out = tmp_path_factory.mktemp("rib_cuts")
    record(RecordConfig(out=out, specimen="rib-01", v_f=3.0, n=20000, a_p=1.0, seed=11, session_id="cut-a"))
    record(RecordConfig(out=out, specimen="rib-02", v_f=2.0, n=25000, a_p=1.5, seed=12, session_id="cut-b",
                        schedule=(ScheduleStep(7.0, 4.0, 15000, 1.5),)))
    return out


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Every test that asks for ``idle_machine`` is marked ``realtime``, before ``-m`` selects: the README's
    test command runs them alone after the others (``-m "not realtime"`` on two workers, then ``-m
    realtime`` on one), so CI runs them on a machine the rest of the suite no longer keeps busy."""
    for item in items:
        if "idle_machine" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.realtime)


def busy_share(interval_s: float = 0.5) -> float:
    """Share of the machine's CPU time spent busy over the next ``interval_s`` (Linux ``/proc/stat``; the
    1-minute load average elsewhere, per core). The load average lags a minute: right after the parallel
    tests it still reads them."""
    import time

    def sample():
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        idle = v[3] + (v[4] if len(v) > 4 else 0)  # idle + iowait
        return sum(v), idle

    try:
        t0, i0 = sample()
        time.sleep(interval_s)
        t1, i1 = sample()
    except OSError:
        return os.getloadavg()[0] / (os.cpu_count() or 1)
    return 1.0 - (i1 - i0) / max(1, t1 - t0)


@pytest.fixture
def idle_machine():
    """Skip a wall-clock real-time test (a served twin or a continuous acquisition that must keep pace
    with real time) on a machine whose cores are busy: there it measures the machine, not the code.
    The reason names the load."""
    busy = busy_share()
    if busy > 0.6:
        pytest.skip(f"wall-clock real-time test on a busy machine: {busy:.0%} of its CPU time busy "
                    f"over half a second")


@pytest.fixture(scope="session")
def s3_server():
    """A real S3-compatible server (moto's server mode) on loopback for the object-storage tests, with a
    bucket ``lab``. Returns a function ``url(prefix) -> "s3://KEY:SECRET@lab/<prefix>?endpoint_override=..."``
    that reaches it without any environment variable; ``url.endpoint`` is ``http://127.0.0.1:PORT``."""
    import logging

    import boto3
    from moto.server import ThreadedMotoServer

    quiet = logging.getLogger("werkzeug")  # the server's per-request lines
    level = quiet.level
    quiet.setLevel(logging.WARNING)
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=free_port(), verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    endpoint = f"http://{host}:{port}"
    boto3.client("s3", endpoint_url=endpoint, aws_access_key_id="test", aws_secret_access_key="test",
                 region_name="us-east-1").create_bucket(Bucket="lab")

    def url(prefix: str) -> str:
        return f"s3://test:test@lab/{prefix}?endpoint_override={host}:{port}&scheme=http&region=us-east-1"

    url.endpoint = endpoint
    yield url
    server.stop()
    quiet.setLevel(level)


@pytest.fixture(scope="session")
def ray_cluster():
    """A Ray head of 2 CPUs on this machine (``ray start --head --block``, its own temp dir) -> its address,
    which the tests' ``--ray-address`` joins as a driver joins a cluster. Shared by the tests marked
    ``xdist_group("ray")`` (one test process); stopped by ending that one ``ray start`` process."""
    import secrets
    import shutil
    import socket
    import subprocess
    import sys
    import tempfile
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    port = free_port()
    # every port Ray would otherwise draw from the ephemeral range is fixed here, away from ADS's 48898
    fixed = [f"--{name}={free_port()}" for name in ("node-manager-port", "object-manager-port", "metrics-export-port",
                                                      "dashboard-agent-grpc-port", "dashboard-agent-listen-port",
                                                      "runtime-env-agent-port", "ray-client-server-port")]
    temp = tempfile.mkdtemp(prefix="rt-ray-", dir="/tmp")  # short: Ray's socket paths must stay < 108 bytes
    # Ray 2.61 and later refuse a cluster without an authentication token: the head and this process (and
    # the commands the tests start) read one from a file of the cluster's own; earlier Rays ignore it
    token = Path(temp) / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    before = os.environ.get("RAY_AUTH_TOKEN_PATH")
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]),
           "RAY_USAGE_STATS_ENABLED": "0"}
    head = subprocess.Popen([str(Path(sys.executable).with_name("ray")), "start", "--head", "--block", "--num-cpus",
                             "2", f"--port={port}", *fixed, "--include-dashboard=false", f"--temp-dir={temp}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=root)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if head.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"the Ray head did not start (exit {head.poll()})") from None
                time.sleep(0.2)
        yield f"127.0.0.1:{port}"
    finally:
        head.terminate()
        try:
            head.wait(30)
        except subprocess.TimeoutExpired:
            head.kill()
            head.wait()
        if before is None:
            os.environ.pop("RAY_AUTH_TOKEN_PATH", None)
        else:
            os.environ["RAY_AUTH_TOKEN_PATH"] = before
        shutil.rmtree(temp, ignore_errors=True)
