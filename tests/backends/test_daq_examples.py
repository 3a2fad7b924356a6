"""NI's own analog-input examples (nidaqmx-python ``examples/analog_in``, copied in ``ni_examples/`` with
only the device name and the session changed) run in a subprocess against the twin NI-9220 server."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from acq.devices.twins.daq_server import SineSource, TwinDaqServer

HERE = Path(__file__).parent / "ni_examples"


def _signals(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/status") as f:
            return " ".join(line.split()[0] + line.split()[1] for line in f if line.startswith(("SigBlk", "SigIgn")))
    except OSError:
        return "(gone)"


#: starts an example with Ctrl+C raising KeyboardInterrupt, as in a terminal, whatever this process was given:
#: a process started with SIGINT ignored (as a job a non-interactive shell starts in the background is)
#: passes that on through exec, and an example started so read on through every Ctrl+C (seen in CI;
#: reproduced by ignoring SIGINT here). Done in the example's own interpreter, not through ``preexec_fn``
#: (forking through one aborted an example: grpc's fork handlers).
_AS_FROM_A_TERMINAL = ("import runpy, signal, sys; signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT}); "
                       "signal.signal(signal.SIGINT, signal.default_int_handler); sys.argv = sys.argv[1:]; "
                       "runpy.run_path(sys.argv[0], run_name='__main__')")


def _run(srv, name, *, stop_after_s=None, stdin=None, timeout_s=30.0, cwd=HERE):
    """Run example ``name`` in ``cwd``; an example that runs until stopped gets SIGINT or ``stdin`` after
    ``stop_after_s``."""
    env = dict(os.environ, RL_MACRO_TWIN_DAQ=srv.address, PYTHONPATH=str(HERE), MPLBACKEND="Agg",
               GRPC_VERBOSITY="NONE")
    proc = subprocess.Popen([sys.executable, "-c", _AS_FROM_A_TERMINAL, str(HERE / f"{name}.py")], cwd=cwd,
                            env=env, text=True, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    if stop_after_s is not None:
        # the example's clock starts when its task does (a loaded machine may take seconds to import it)
        deadline = time.monotonic() + timeout_s
        while not any(t.running for t in list(srv.tasks.values())) and proc.poll() is None:
            if time.monotonic() > deadline:
                break
            time.sleep(0.05)
        time.sleep(stop_after_s)
        if stdin is None:
            proc.send_signal(signal.SIGINT)  # Ctrl+C
    states = f"example {_signals(proc.pid)}, this process {_signals(os.getpid())}"
    try:
        out, err = proc.communicate(stdin, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{name} did not end; signal masks: {states}") from None
    finally:
        proc.kill()
    return proc.returncode, out, err


def _floats(text):
    return np.array([float(v) for v in re.findall(r"-?\d+\.\d+", text)])


def test_voltage_sample(sine_server):
    rc, out, err = _run(sine_server, "voltage_sample")
    assert rc == 0, err
    assert out.strip() == f"Acquired data: {SineSource.expected(np.zeros(1), 0)[0]:f}"


def test_voltage_acq_int_clk(sine_server):
    rc, out, err = _run(sine_server, "voltage_acq_int_clk")
    assert rc == 0, err
    np.testing.assert_allclose(_floats(out), SineSource.expected(np.arange(50) / 1000.0, 0), atol=5e-7)


def test_voltage_acq_int_clk_wfm(sine_server):
    rc, out, err = _run(sine_server, "voltage_acq_int_clk_wfm")
    assert rc == 0, err
    assert "Channel name: cDAQ1Mod1/ai0" in out and "Units: Volts" in out and "dt: 0:00:00.001" in out
    assert re.search(r"t0: \d{4}-\d\d-\d\d", out)


def test_voltage_acq_int_clk_plot_data(sine_server):
    pytest.importorskip("matplotlib")
    rc, out, err = _run(sine_server, "voltage_acq_int_clk_plot_data")
    assert rc == 0, err


def test_voltage_acq_int_clk_tdms_logging(tmp_path):
    """The example logs 10 samples (Log and Read) into TestData.tdms, where the server takes relative paths
    from and the example runs, reads the file back with nptdms, prints the values and removes the files."""
    pytest.importorskip("nptdms")
    with TwinDaqServer(source="sine", lifetime_s=20, log_dir=tmp_path) as srv:
        rc, out, err = _run(srv, "voltage_acq_int_clk_tdms_logging", cwd=tmp_path)
    assert rc == 0, err
    assert out.startswith("Read data from TDMS file: [") and out.count("Read data") == 1
    np.testing.assert_allclose(_floats(out), SineSource.expected(np.arange(10) / 1000.0, 0), atol=5e-7)
    assert not list(tmp_path.iterdir())  # TestData.tdms and its .tdms_index, removed by the example


def test_ai_raw(sine_server):
    rc, out, err = _run(sine_server, "ai_raw")
    assert rc == 0, err
    assert out.count("array(") == 4 and "dtype=int16" in out


def test_cont_voltage_acq_int_clk(sine_server, idle_machine):
    # started from a process that ignores SIGINT, as CI's once did: the example still stops at Ctrl+C
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        rc, out, err = _run(sine_server, "cont_voltage_acq_int_clk", stop_after_s=2.5)
    finally:
        signal.signal(signal.SIGINT, old)
    assert rc == 0, err
    total = int(re.search(r"Acquired (\d+) total samples", out).group(1))
    assert total >= 1000 and total % 1000 == 0


def test_cont_voltage_acq_int_clk_every_n_samples_event(sine_server, idle_machine):
    rc, out, err = _run(sine_server, "cont_voltage_acq_int_clk_every_n_samples_event", stop_after_s=2.5,
                        stdin="\n")
    assert rc == 0, err
    total = int(re.search(r"Acquired (\d+) total samples", out).group(1))
    assert total >= 1000 and total % 1000 == 0 and "Acquired data: 1000 samples" in out


@pytest.mark.parametrize("name, rpc", [("thrmcpl_sample", "CreateAIThrmcplChan"),
                                       ("cont_voltage_acq_int_clk_dig_start", "CfgDigEdgeStartTrig"),
                                       ("voltage_acq_int_clk_dig_ref", "CfgDigEdgeRefTrig")])
def test_examples_the_ni9220_twin_lacks_fail_with_an_ni_error(sine_server, name, rpc):
    rc, out, err = _run(sine_server, name)
    assert rc == 1
    assert f"nidaqmx.errors.DaqError: RL-MACRO twin DAQ server: {rpc} is not supported" in err
    assert "Status Code: -209876" in err
