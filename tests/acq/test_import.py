"""``acq import``: a twin session exported with the real writers (TDMS, TIFF, ROS 2 bag) comes back as
the same session; bad input is one line, an exit code and nothing left behind."""

import dataclasses
import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import tifffile

from acq.importer import ImportConfig, MappingError, run_import
from acq.importer.export_fixture import ExportOptions, daq_codes, export_session
from acq.importer.templates import KINDS, template
from features.build import session_rows
from features.spec import FeatureSpec
from schemas import open_session, sha256_file

from .conftest import run_acq


@pytest.fixture(scope="module")
def cut(tmp_path_factory):
    """A 6 s twin line cut (the cut starts at about 2.2 s)."""
    from acq.recorder import RecordConfig, record

    out = tmp_path_factory.mktemp("orig")
    return record(RecordConfig(out=out, specimen="rib-01", duration_s=6.0, seed=2, session_id="orig")).path


@pytest.fixture(scope="module")
def exported(cut, tmp_path_factory):
    return export_session(cut, tmp_path_factory.mktemp("foreign") / "raw-sqlite")


@pytest.fixture(scope="module")
def imported(exported, tmp_path_factory):
    return run_import(ImportConfig(mapping=exported, out=tmp_path_factory.mktemp("imported")))


def _same_streams(a, b, t_tol_ns=0):
    assert np.array_equal(daq_codes(a.path / "raw.mcap")[0], daq_codes(b.path / "raw.mcap")[0])  # int16 codes
    assert np.array_equal(daq_codes(a.path / "raw.mcap")[1], daq_codes(b.path / "raw.mcap")[1])
    for name in ("force", "audio"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.drop("t_ns").equals(y.drop("t_ns"))
        assert np.abs(x["t_ns"].to_numpy() - y["t_ns"].to_numpy()).max() <= t_tol_ns
    assert len(a.ir) == len(b.ir) and all(np.array_equal(a.ir_frame(i), b.ir_frame(i)) for i in range(len(a.ir)))
    for name in ("robot", "spindle"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.array_equal(x["t_ns"].to_numpy(), y["t_ns"].to_numpy())
        assert np.abs(x.drop("t_ns").to_numpy().astype(float) - y.drop("t_ns").to_numpy().astype(float)).max() <= 1e-9


def test_round_trip_gives_the_same_session_and_the_same_feature_rows(cut, exported, imported):
    a, b = open_session(cut), open_session(imported.path, verify_hashes=True)
    assert b.manifest.status == "imported"
    _same_streams(a, b)
    assert np.array_equal(a.ir["t_ns"].to_numpy(), b.ir["t_ns"].to_numpy())
    ra, _ = session_rows(a.path, FeatureSpec())
    rb, _ = session_rows(b.path, FeatureSpec())
    assert ra.height == rb.height > 50
    for c in ra.columns:
        if c in ("session_id", "episode"):
            continue
        x, y = ra[c].to_numpy(), rb[c].to_numpy()
        if x.dtype.kind == "f":
            assert np.allclose(x, y, rtol=0, atol=1e-9, equal_nan=True), c
        else:
            assert np.array_equal(x, y), c
    prov = b.manifest.provenance
    srcs = {p["path"].split("/")[-1]: p["sha256"] for p in prov["sources"]}
    assert srcs["daq.tdms"] == sha256_file(exported.parent / "daq.tdms") and "ir.tif" in srcs
    assert tomllib.loads(prov["mapping"]["text"])["daq"]["reader"] == "tdms"


def test_acq_check_and_info_accept_the_imported_session(imported):
    assert run_acq("check", imported.path).returncode == 0
    info = json.loads(run_acq("info", imported.path, "--json").stdout)
    assert info["status"] == "imported" and info["streams"]["force"]["rows"] == 6 * 51_200


def test_scaled_tdms_mcap_bag_and_a_trigger_channel(cut, tmp_path):
    opts = ExportOptions(tdms_layout="scaled", storage="mcap", trigger=True)
    res = run_import(ImportConfig(mapping=export_session(cut, tmp_path / "x", opts), out=tmp_path / "s"))
    a, b = open_session(cut), open_session(res.path)
    _same_streams(a, b)
    dt = np.abs(a.ir["t_ns"].to_numpy() - b.ir["t_ns"].to_numpy())
    assert dt.max() <= 1e9 / 51_200  # frame times from the trigger's edges: within one DAQ sample
    assert b.manifest.provenance["alignment"]["thermal"]["method"] == "trigger"


@pytest.fixture(scope="module")
def long_cut(tmp_path_factory):
    """A 10 s twin line cut: the alignment fits the frames from 2.5 s after the onset (about 2.2 s)."""
    from acq.recorder import RecordConfig, record

    out = tmp_path_factory.mktemp("long")
    return record(RecordConfig(out=out, specimen="rib-11", duration_s=10.0, seed=23, session_id="long")).path


def test_onset_alignment_recovers_an_injected_offset_within_10_ms(long_cut, tmp_path):
    exposed = pl.read_parquet(long_cut / "truth_ir.parquet")["exposure_t_ns"].to_numpy()
    stamped_late_s = float(np.median(open_session(long_cut).ir["t_ns"].to_numpy() - exposed)) / 1e9
    assert abs(stamped_late_s - 0.020) < 1e-6
    for off in (0.05, -0.35, 0.8):  # a non-zero offset: the export then declares a clock of its own
        p = export_session(long_cut, tmp_path / f"x{off}", ExportOptions(ir_offset_s=off))
        if off > 0.5:  # through the command line, which says the offset was estimated
            r = run_acq("import", p, "--out", tmp_path / "cli")
            assert r.returncode == 0 and "IR clock offset estimated from the cut" in r.stderr
            path = Path(r.stdout.strip().splitlines()[-1])
            shown = run_acq("info", path).stdout  # and acq info says so when the session is opened later
            n_sources = len(open_session(path).manifest.provenance["sources"])
            assert f"imported by acq import from {n_sources} files" in shown
            assert "IR clock: estimated from the cut, offset" in shown
            assert "FLAGGED" not in shown and "WEAK" not in shown and "warning" not in r.stderr
        else:
            path = run_import(ImportConfig(mapping=p, out=tmp_path / "s", overwrite=True)).path
        a = open_session(path).manifest.provenance["alignment"]["thermal"]
        assert a["method"].startswith("onset") and a["source"] == "tool tip"
        # a good fit: the profile and the candidates that fit about as well are within a few tens of ms
        assert 0 < a["statistical_uncertainty_s"] < 0.04 and a["near_candidates_s"] < 0.04
        assert 0.02 <= a["uncertainty_s"] < 0.045  # with half the 25 Hz frame period in quadrature
        # the frames' content on the force's clock: within 10 ms of when each frame was exposed
        ir = open_session(path).ir["t_ns"].to_numpy()
        assert np.abs(ir - exposed).max() < 10_000_000, (off, a)
        # the clocks' true offset is -off; the estimate also carries the 20 ms of latency the twin's rig
        # leaves undeclared, which no estimate from the frames' content can tell from a clock offset
        assert abs(-a["offset_s"] - off - stamped_late_s) < 0.010, (off, a)


def test_without_a_robot_pose_or_calibration_the_hot_spot_alone_aligns(long_cut, tmp_path):
    p = export_session(long_cut, tmp_path / "x", ExportOptions(ir_offset_s=0.3))
    text = p.read_text()
    a, b = text.index("[thermal.calibration]"), text.index("[robot]")
    p.write_text(text[:a] + '[thermal.calibration]\nkind = "none"\n\n' + text[b:])
    a = run_import(ImportConfig(mapping=p, out=tmp_path / "s")).manifest.provenance["alignment"]["thermal"]
    assert a["source"] == "hot spot" and "hot_spot_offset_s" not in a
    assert a["method"] == "onset of cutting (force rise vs IR hot spot, refined by a fit after the cut settles)"


def _copy(exported, tmp_path):
    dst = tmp_path / "src"
    shutil.copytree(exported.parent, dst)
    return dst / "mapping.toml"


def _edit(path, old, new):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


def _truncate(m):
    f = m.parent / "daq.tdms"
    f.write_bytes(f.read_bytes()[: f.stat().st_size - 5000])


def _bad_frame(m):
    pages = list(tifffile.imread(m.parent / "ir.tif"))
    with tifffile.TiffWriter(m.parent / "ir.tif") as tw:
        for i, p in enumerate(pages):
            tw.write(p[:-2] if i == 7 else p, contiguous=False)


def _swap_times(m):
    lines = (m.parent / "ir_times.csv").read_text().splitlines()
    lines[5], lines[6] = lines[6], lines[5]
    (m.parent / "ir_times.csv").write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("damage, code, needle, cli", [
    (_truncate, 1, "truncated TDMS file", True),
    (lambda m: _edit(m, 'source = "cDAQ1Mod1/ai2"', 'source = "cDAQ1Mod1/ai9"'), 1, "no channel 'cDAQ1Mod1/ai9'", False),
    (lambda m: _edit(m, 'pose = "/iiwa/tool_pose"', 'pose = "/tcp"'), 1, "no topic '/tcp'", False),
    (lambda m: _edit(m, 'n_cmd = "/spindle/speed_cmd"', 'n_cmd = "/speed"'), 1,
     "/spindle/speed_cmd); fix [spindle.topics] n_cmd in the mapping", False),
    (_bad_frame, 1, "mismatched frame sizes: page 7", False),
    (_swap_times, 1, "ir_times.csv: IR frame times: timestamps not increasing at frame 5", False),
    (lambda m: _edit(m, 'reader = "tiff"', 'reader = "tif"'), 2, "[thermal] reader: 'tif' is not one of", True),
    (lambda m: _edit(m, "[daq.time]", "[daq.time]\nrate = 3"), 2, "[daq.time] rate: unknown key", False),
])
def test_bad_input_is_one_line_an_exit_code_and_no_session(exported, tmp_path, damage, code, needle, cli):
    from schemas.errors import SuiteError

    m = _copy(exported, tmp_path)
    damage(m)
    out = tmp_path / "sessions"
    if cli:  # as a user sees it: one line, the exit code
        r = run_acq("import", m, "--out", out)
        assert r.returncode == code, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], r.stderr
    else:
        with pytest.raises(SuiteError) as exc:
            run_import(ImportConfig(mapping=m, out=out))
        assert exc.value.exit_code == code and needle in str(exc.value) and "\n" not in str(exc.value)
    assert not out.exists() or list(out.iterdir()) == []


def test_an_existing_session_is_kept_unless_overwrite(exported, imported):
    with pytest.raises(Exception, match="exists"):
        run_import(ImportConfig(mapping=exported, out=imported.path.parent))
    assert open_session(imported.path).manifest.status == "imported"


def test_templates_parse_and_name_the_mapping_file_and_key(tmp_path):
    for kind in KINDS:
        data = tomllib.loads(template(kind))
        assert data["import"]["format"] == 1 and len(data["daq"]["channels"]) == 7
    r = run_acq("import", "--template", "lab", "--out", tmp_path / "m.toml")
    assert r.returncode == 0 and (tmp_path / "m.toml").read_text() == template("lab")
    with pytest.raises(MappingError, match=r"m\.toml: \[daq\] file: 'force.tdms' does not exist"):
        run_import(ImportConfig(mapping=tmp_path / "m.toml", out=tmp_path / "s"))


def test_robot_and_spindle_topics_of_one_bag_are_read_in_one_pass(exported, monkeypatch):
    """The robot's and the spindle's topics come from the same bag: it is opened and deserialised once,
    with the same messages as two separate reads, and a missing topic names its own mapping section."""
    from acq.importer import rosbag
    from acq.importer.mapping import load_mapping
    from schemas.errors import DataError

    m = load_mapping(exported)
    alone = {"robot": rosbag.read_topics(m.robot.file, m.robot.topics, m.robot.time.kind),
             "spindle": rosbag.read_topics(m.spindle.file, m.spindle.topics, m.spindle.time.kind)}
    calls = []
    real = rosbag.read_topics
    monkeypatch.setattr(rosbag, "read_topics", lambda *a, **k: calls.append(a[1]) or real(*a, **k))
    shared = rosbag.read_state_topics({"robot": m.robot, "spindle": m.spindle})
    assert len(calls) == 1 and len(calls[0]) == len(m.robot.topics) + len(m.spindle.topics)
    for sec in ("robot", "spindle"):
        assert shared[sec].keys() == alone[sec].keys()
        for key, rows in alone[sec].items():
            assert [t for t, _ in shared[sec][key]] == [t for t, _ in rows] and len(rows) > 100
            assert repr(shared[sec][key][-1][1]) == repr(rows[-1][1])
    bad = dataclasses.replace(m.spindle, topics={**m.spindle.topics, "n_cmd": "/speed"})
    monkeypatch.setattr(rosbag, "read_topics", real)
    with pytest.raises(DataError, match=r"no topic '/speed' .*fix \[spindle\.topics\] n_cmd in the mapping"):
        rosbag.read_state_topics({"robot": m.robot, "spindle": bad})


def test_the_tool_tip_search_recovers_from_a_hot_spot_answer_far_off(long_cut, tmp_path, monkeypatch):
    """The tool tip's candidates span the whole search window: a hot-spot fit 0.6 s off (as on some ribs,
    docs/import.md) does not pull the answer with it."""
    import dataclasses

    import acq.importer.sources as sources

    real = sources.estimate_offset
    monkeypatch.setattr(sources, "estimate_offset", lambda *a, **k: dataclasses.replace(
        real(*a, **k), offset_ns=real(*a, **k).offset_ns + 600_000_000))
    p = export_session(long_cut, tmp_path / "x", ExportOptions(ir_offset_s=-0.2))
    path = run_import(ImportConfig(mapping=p, out=tmp_path / "s")).path
    a = open_session(path).manifest.provenance["alignment"]["thermal"]
    exposed = pl.read_parquet(long_cut / "truth_ir.parquet")["exposure_t_ns"].to_numpy()
    assert a["source"] == "tool tip" and abs(a["hot_spot_offset_s"] - a["offset_s"]) > 0.5
    assert np.abs(open_session(path).ir["t_ns"].to_numpy() - exposed).max() < 10_000_000


def test_the_tool_tip_answer_is_never_before_the_force_by_more_than_the_margin(long_cut, tmp_path, monkeypatch):
    """Heat is not seen before the burr touches the bone: with the hot spot's onset pushed 0.8 s later on
    its own clock (so the true offset lies 0.8 s before the onsets' difference), the answer stops at the
    earliest one allowed instead of reading the warm trail behind the tool."""
    import acq.importer.sources as sources
    from acq.importer.align_tool import EARLIEST_S

    real = sources.estimate_offset
    monkeypatch.setattr(sources, "estimate_offset", lambda *a, **k: dataclasses.replace(
        real(*a, **k), ir_onset_ns=real(*a, **k).ir_onset_ns - 800_000_000))
    p = export_session(long_cut, tmp_path / "x", ExportOptions(ir_offset_s=0.3))
    a = open_session(run_import(ImportConfig(mapping=p, out=tmp_path / "s")).path).manifest.provenance[
        "alignment"]["thermal"]
    onsets_s = (a["force_onset_ns"] - a["ir_onset_own_clock_ns"]) / 1e9
    assert a["source"] == "tool tip" and a["offset_s"] >= onsets_s + EARLIEST_S - 1e-9


def test_a_weak_fit_at_a_slow_feed_says_how_uncertain_it_is(tmp_path):
    """At 2 mm/s over 12 s the frames' changes are mostly noise and candidates far apart fit about as well
    (on this development rib, answers 0.33 s apart; an earlier version chose one 0.37 s off and said
    30 ms): the uncertainty spans them and covers the error."""
    from acq.recorder import RecordConfig, record

    rec = record(RecordConfig(out=tmp_path / "rec", specimen="rib-14", v_f=2.0, duration_s=12.0, seed=113,
                              session_id="slow")).path
    p = export_session(rec, tmp_path / "x", ExportOptions(ir_offset_s=-0.839))
    r = run_acq("import", p, "--out", tmp_path / "s")
    assert r.returncode == 0 and "warning: the IR clock is uncertain by more than one feature hop" in r.stderr
    path = Path(r.stdout.strip().splitlines()[-1])
    assert "WEAK" in run_acq("info", path).stdout
    a = open_session(path).manifest.provenance["alignment"]["thermal"]
    exposed = pl.read_parquet(rec / "truth_ir.parquet")["exposure_t_ns"].to_numpy()
    err_s = float(np.median(open_session(path).ir["t_ns"].to_numpy() - exposed)) / 1e9
    assert a["source"] == "tool tip" and a["explained"] < 0.5
    assert a["near_candidates_s"] > 0.1 and a["statistical_uncertainty_s"] >= a["near_candidates_s"]
    assert abs(err_s) <= 2 * a["uncertainty_s"] and a["weak"]
