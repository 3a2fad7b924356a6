import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def run_acq(*args, check=False, **kw):
    """Run the real ``acq`` entry point in a subprocess (as a user would)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "acq.cli", *map(str, args)], capture_output=True, text=True,
                          env=env, check=check, **kw)


@pytest.fixture(scope="session")
def twin_session(tmp_path_factory):
    """One 3 s twin session shared by read-only tests."""
    from acq.recorder import RecordConfig, record

    out = tmp_path_factory.mktemp("sessions")
    res = record(RecordConfig(out=out, specimen="rib-01", v_f=3, n=20000, a_p=1.0, duration_s=3.0, seed=1,
                              session_id="shared"))
    assert res.error is None
    return res.path
