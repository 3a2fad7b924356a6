"""`acq twin-serve`: one twin behind all four real protocols, checked with `acq rig check`'s code path."""

import subprocess
import sys
import time

import pytest

from acq.cli_rig import check_rig

pytestmark = pytest.mark.xdist_group("ads")  # the ADS server takes the fixed port 48898: one worker


def test_twin_serve_answers_every_backend_of_its_rig_file(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "acq.cli", "twin-serve", "--specimen", "rib-04", "--dir",
                             str(tmp_path), "--dds-domain", "191", "--duration", "20"],
                            stderr=subprocess.PIPE, text=True)
    try:
        rig = tmp_path / "rig.toml"
        t_end = time.monotonic() + 30
        while not rig.exists() and time.monotonic() < t_end and proc.poll() is None:
            time.sleep(0.1)
        assert rig.exists(), proc.stderr.read() if proc.poll() is not None else "no rig file"
        time.sleep(0.2)
        rows = {r.family: r for r in check_rig(str(rig), burst_s=0.5)}
        again = {r.family: r for r in check_rig(str(rig), burst_s=0.5)}  # a second client session: fresh streams
    finally:
        proc.terminate()
        proc.wait(10)
    assert {f: r.backend for f, r in rows.items()} == {"daq": "nidaqmx", "camera": "opencv", "spindle": "ads",
                                                        "robot": "dds"}
    assert "fx " in rows["daq"].ranges and "p " in rows["daq"].ranges
    assert rows["camera"].rate.endswith("256x192") and "degC" in rows["camera"].ranges
    assert again["camera"].rate.endswith("256x192") and "fx " in again["daq"].ranges
    assert 80 <= float(rows["robot"].rate.split()[0]) <= 120 and rows["spindle"].ranges.startswith("n_meas")


def test_twin_serve_refuses_a_folder_that_is_not_empty(tmp_path):
    (tmp_path / "x").write_text("keep")
    res = subprocess.run([sys.executable, "-m", "acq.cli", "twin-serve", "--dir", str(tmp_path), "--duration", "1"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "is not empty" in res.stderr and (tmp_path / "x").read_text() == "keep"
