"""Rig files: validation with file and line, `rig check`, and a recording through the real DAQ protocol."""

import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from acq.cli_rig import check_rig, rig_group
from acq.rigfile import RigFileError, load_rig_file

RIGS = Path(__file__).resolve().parents[2] / "data" / "rigs"


def _edit(tmp_path, old, new, count=1):
    text = (RIGS / "paper.toml").read_text()
    assert old in text
    p = tmp_path / "rig.toml"
    p.write_text(text.replace(old, new, count))
    return p, p.read_text().splitlines()


def test_shipped_rig_files_load_with_defaults():
    paper = load_rig_file(RIGS / "paper.toml")
    assert paper.name == "paper" and paper.backend("daq") == "nidaqmx"
    assert [c["physical"] for c in paper.sections["daq"]["channels"]] == [f"ai{i}" for i in range(7)]
    assert paper.sections["robot"]["stale_s"] == 0.1
    twin = load_rig_file(RIGS / "twin.toml")
    assert twin.sections["daq"]["buffer_s"] == 5.0 and twin.backend("robot") == "twin"


@pytest.mark.parametrize("old,new,key,needle", [
    ('name = "fz"', 'name = "fq"', "daq.channels[2].name", 'name = "fq"'),
    ('unit = "Pa"', 'unit = "V"', "daq.channels[6].unit", 'unit = "V"'),
    ('physical = "ai6"', 'physical = "ai16"', "daq.channels[6].physical", 'physical = "ai16"'),
    ("fs_hz = 51200", "fs_hz = 250000", "daq.fs_hz", "fs_hz = 250000"),
    ("stale_s = 0.1", "stale_sec = 0.1", "robot.stale_sec", "stale_sec = 0.1"),
    ('layout = "p2_yuyv"', 'layout = "p9"', "camera.layout", 'layout = "p9"'),
    ("ams_port = 851", 'ams_port = "851"', "spindle.ams_port", 'ams_port = "851"'),
])
def test_errors_name_the_key_and_the_line(tmp_path, old, new, key, needle):
    path, lines = _edit(tmp_path, old, new)
    with pytest.raises(RigFileError) as err:
        load_rig_file(path)
    line = next(i for i, s in enumerate(lines, 1) if needle in s)
    assert str(err.value).startswith(f"{path}:{line}: {key}: ")
    assert "\n" not in str(err.value)


def test_rig_check_fails_in_seconds_with_one_line_for_an_address_that_does_not_answer(tmp_path):
    path, _ = _edit(tmp_path, 'address = "127.0.0.1:31763"', 'address = "127.0.0.1:1"\nconnect_timeout_s = 1.0')
    t0 = time.monotonic()
    res = CliRunner().invoke(rig_group, ["check", str(path)])
    assert time.monotonic() - t0 < 4
    assert res.exit_code == 1
    lines = [s for s in res.output.splitlines() if s.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: daq cDAQ1Mod1 at 127.0.0.1:1: daq.address")


def test_rig_check_of_a_bad_file_exits_2_naming_the_key(tmp_path):
    path, _ = _edit(tmp_path, 'unit = "Pa"', 'unit = "dB"')
    res = CliRunner().invoke(rig_group, ["check", str(path)])
    assert res.exit_code == 2 and "daq.channels[6].unit" in res.output


def test_rig_check_and_a_recording_through_the_twin_daq_server(tmp_path, idle_machine):
    from acq.devices.twins.daq_server import TwinDaqServer
    from acq.real_rig import RigFromFile
    from acq.recorder import RecordConfig, record

    text = (RIGS / "twin.toml").read_text()
    with TwinDaqServer(source="twin", lifetime_s=20) as srv:
        path = tmp_path / "mixed.toml"
        path.write_text(text.replace('backend = "twin"\nfs_hz = 51200',
                                     f'backend = "nidaqmx"\naddress = "{srv.address}"\nfs_hz = 51200'))
        rows = check_rig(str(path), burst_s=0.3)
        assert rows[0].family == "daq" and rows[0].backend == "nidaqmx" and "fx " in rows[0].ranges
        rig = RigFromFile(path)
        # 2 s: the wall-clock recording's first reads wait for the served task to start, which on a busy
        # machine took once more than half of a 0.8 s recording (10,240 samples of 40,960)
        res = record(RecordConfig(out=tmp_path / "s", duration_s=2.0, realtime=True, session_id="grpc"), rig=rig)
    assert res.error is None and res.manifest.status == "complete"
    assert res.manifest.devices["daq"]["backend"] == "nidaqmx"
    assert res.manifest.counters["samples"]["force"] >= 0.5 * 51200 * 2.0


def test_unplugged_daq_mid_recording_keeps_a_valid_incomplete_session(tmp_path):
    """The DAQ server goes away 1 s into a 4 s recording: the session closes as incomplete, exit 1,
    with the loss in the log and the events; what was recorded stays valid."""
    from acq.cli import main as acq_cli
    from acq.devices.twins.daq_server import TwinDaqServer
    from schemas import open_session

    text = (RIGS / "twin.toml").read_text()
    srv = TwinDaqServer(source="twin", lifetime_s=20).start()
    try:
        path = tmp_path / "mixed.toml"
        path.write_text(text.replace('backend = "twin"\nfs_hz = 51200',
                                     f'backend = "nidaqmx"\naddress = "{srv.address}"\nfs_hz = 51200'))
        import threading
        import time

        def unplug():  # once the recorder has read about a second of data
            t_end = time.monotonic() + 30
            while srv.calls["ReadAnalogF64"] < 10 and time.monotonic() < t_end:
                time.sleep(0.02)
            srv.stop()

        threading.Thread(target=unplug, daemon=True).start()
        res = CliRunner().invoke(acq_cli, ["record", "--rig", str(path), "--duration", "4", "--out",
                                           str(tmp_path / "s"), "--session-id", "unplugged", "--quiet"])
    finally:
        srv.stop()
    assert res.exit_code == 1, res.output
    s = open_session(tmp_path / "s" / "unplugged")
    assert s.manifest.status == "incomplete"
    assert any("device lost" in n for n in s.manifest.notes)
    kinds = s.events["kind"].to_list()
    assert "error" in kinds and kinds[-1] == "stop"
    assert 0.3 * 51200 < len(s.force) < 3.0 * 51200
    assert len(s.robot) >= 50 and len(s.ir) > 0  # the other streams, up to the loss, are kept
    assert CliRunner().invoke(acq_cli, ["check", str(tmp_path / "s" / "unplugged")]).exit_code == 0
