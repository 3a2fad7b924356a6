import json

import pytest

from schemas import Manifest, SessionFormatError, UnsupportedVersionError, load_manifest
from schemas.rig import check_action, paper_grid


def _manifest(**kw):
    base = dict(
        session_id="s1", specimen={"id": "rib-01", "kind": "rib"}, rig={"name": "twin"},
        devices={"daq": {"fs_hz": 51200, "channels": [{"name": "fx", "unit": "N", "scale": 0.01}]},
                 "thermal_camera": {"width": 256, "height": 192, "fps": 25, "calibration": {}},
                 "robot": {}, "spindle": {}},
        protocol={"name": "line"}, clock={"kind": "virtual"}, software={"name": "rl-macro"},
    )
    base.update(kw)
    return Manifest(**base)


def test_round_trip(tmp_path):
    m = _manifest(status="complete", start_ns=5, stop_ns=2_000_000_005)
    m.save(tmp_path)
    back = load_manifest(tmp_path)
    assert back == m
    assert back.duration_s == pytest.approx(2.0)


def test_unknown_major_version_refused(tmp_path):
    d = _manifest().to_dict()
    d["format_version"] = "2.0"
    (tmp_path / "session.json").write_text(json.dumps(d))
    with pytest.raises(UnsupportedVersionError, match="version '2.0' is not supported"):
        load_manifest(tmp_path)


def test_minor_version_accepted(tmp_path):
    d = _manifest().to_dict()
    d["format_version"] = "1.7"
    (tmp_path / "session.json").write_text(json.dumps(d))
    assert load_manifest(tmp_path).format_version == "1.7"


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.pop("devices"), "missing key 'devices'"),
    (lambda d: d.update(status="weird"), "status 'weird'"),
    (lambda d: d["devices"].pop("robot"), "devices.robot is missing"),
    (lambda d: d["devices"]["daq"].update(fs_hz=0), "fs_hz must be positive"),
    (lambda d: d["files"].update({"raw.mcap": {"sha256": "abc"}}), "files.raw.mcap.sha256"),
])
def test_invalid_manifest_names_the_fault(tmp_path, mutate, message):
    d = _manifest().to_dict()
    mutate(d)
    (tmp_path / "session.json").write_text(json.dumps(d))
    with pytest.raises(SessionFormatError, match=message):
        load_manifest(tmp_path)


def test_not_json(tmp_path):
    (tmp_path / "session.json").write_text("{nope")
    with pytest.raises(SessionFormatError, match="not valid JSON"):
        load_manifest(tmp_path)


def test_paper_grid_has_60_settings():
    grid = paper_grid()
    assert len(grid) == 60 and len(set(grid)) == 60
    assert {g[0] for g in grid} == {1, 2, 3, 4, 5}
    assert {g[1] for g in grid} == {15000, 20000, 25000, 30000}
    assert {g[2] for g in grid} == {0.5, 1.0, 1.5}


@pytest.mark.parametrize("args, name", [((9, 20000, 1), "v_f"), ((3, 50000, 1), "n"), ((3, 20000, 2.5), "a_p")])
def test_check_action_names_the_value(args, name):
    with pytest.raises(ValueError, match=f"^{name}="):
        check_action(*args)
