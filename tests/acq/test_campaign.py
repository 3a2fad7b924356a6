import hashlib
import json
from pathlib import Path

import polars as pl
import pytest
from click.testing import CliRunner

from acq.cli import main as acq_cli
from schemas import load_manifest


def test_campaign_records_the_grid_and_resumes(tmp_path):
    args = ["campaign", "--specimens", "rib-01,rib-03", "--out", str(tmp_path), "--duration", "0.4", "--limit", "2"]
    r = CliRunner().invoke(acq_cli, args)
    assert r.exit_code == 0, r.output
    index = json.loads((tmp_path / "campaign.json").read_text())
    ids = sorted(index["sessions"])
    assert ids == ["rib-01_line_vf1_n15000_ap0.5_s0", "rib-01_line_vf2_n15000_ap0.5_s1",
                   "rib-03_line_vf1_n15000_ap0.5_s1000", "rib-03_line_vf2_n15000_ap0.5_s1001"]
    m = load_manifest(tmp_path / ids[1])
    assert (m.protocol["v_f"], m.protocol["n"], m.protocol["a_p"]) == (2.0, 15000.0, 0.5)
    # an interrupted session is recorded again, complete ones are kept
    kept = tmp_path / ids[0] / "force.parquet"
    before = kept.stat().st_mtime_ns
    mp = tmp_path / ids[2] / "session.json"
    d = json.loads(mp.read_text())
    d["status"] = "recording"
    mp.write_text(json.dumps(d))
    r = CliRunner().invoke(acq_cli, args)
    assert r.exit_code == 0, r.output
    index = json.loads((tmp_path / "campaign.json").read_text())
    assert index["sessions"][ids[0]] == "complete (kept)" and index["sessions"][ids[2]] == "complete"
    assert kept.stat().st_mtime_ns == before and load_manifest(tmp_path / ids[2]).status == "complete"


def test_campaign_refuses_bad_specimen_before_recording(tmp_path):
    r = CliRunner().invoke(acq_cli, ["campaign", "--specimens", "rib-01,femur-2", "--out", str(tmp_path / "c")])
    assert r.exit_code == 2 and "femur-2" in r.output
    assert not (tmp_path / "c").exists()


def test_twin_report_prints_the_grid_and_writes_a_plot(tmp_path):
    out = tmp_path / "grid.png"
    r = CliRunner().invoke(acq_cli, ["twin-report", "--out", str(out)])
    assert r.exit_code == (1 if "FAIL" in r.output else 0), r.output  # exit 1 when a literature trend fails
    assert r.exception is None or isinstance(r.exception, SystemExit), r.output
    assert out.stat().st_size > 10_000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "30000" in r.output and "dT cort [C]" in r.output and "F canc [N]" in r.output
    assert sum(1 for line in r.output.splitlines() if line.count("│") == 8) == 60  # the 60 settings


def test_random_grid_steps_actions_within_the_papers_ranges(tmp_path):
    from acq.campaign import CampaignConfig, plan
    from schemas.rig import ACTION_RANGES

    cfg = CampaignConfig(out=tmp_path, specimens=("rib-01", "rib-02"), grid="random", limit=3, seed=5)
    runs = plan(cfg)
    assert [r.session_id for r in runs] == [r.session_id for r in plan(cfg)]  # deterministic
    assert len(runs) == 6 and len({r.seed for r in runs}) == 6
    for r in runs:
        gaps = [b.t_s - a.t_s for a, b in zip(r.schedule, r.schedule[1:])]
        assert len(r.schedule) >= 37 and min(gaps) >= 0.2 - 1e-9 and max(gaps) <= 0.8 + 1e-9
        for v, n, a in [(r.v_f, r.n, r.a_p)] + [(s.v_f, s.n, s.a_p) for s in r.schedule]:
            assert ACTION_RANGES["v_f"][0] <= v <= ACTION_RANGES["v_f"][1]
            assert ACTION_RANGES["n"][0] <= n <= ACTION_RANGES["n"][1]
            assert ACTION_RANGES["a_p"][0] <= a <= ACTION_RANGES["a_p"][1]


def test_random_grid_hold_is_configurable_and_checked(tmp_path):
    from acq.campaign import CampaignConfig, plan

    runs = plan(CampaignConfig(out=tmp_path, specimens=("rib-01",), grid="random", limit=1, hold_s=(1.5, 3.0)))
    gaps = [b.t_s - a.t_s for a, b in zip(runs[0].schedule, runs[0].schedule[1:])]
    assert min(gaps) >= 1.5 - 1e-9 and max(gaps) <= 3.0 + 1e-9
    r = CliRunner().invoke(acq_cli, ["campaign", "--grid", "random", "--hold", "0.8,0.2", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "hold_s must be (lo, hi)" in r.output and not (tmp_path / "x").exists()
    r = CliRunner().invoke(acq_cli, ["campaign", "--grid", "random", "--hold", "fast", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "--hold must be LO,HI" in r.output


def test_each_session_cuts_its_own_line_and_a_burr_carries_its_wear(tmp_path):
    """Session i cuts transect i; a burr serves --tool-life sessions (a tool_change event on each new one),
    and each session starts with the volume the burr removed before it."""
    from schemas import open_session

    args = ["campaign", "--specimens", "rib-01", "--out", str(tmp_path), "--every", "20", "--limit", "3",
            "--tool-life", "2", "--first-transect", "5"]
    r = CliRunner().invoke(acq_cli, args)
    assert r.exit_code == 0, r.output
    ids = sorted(json.loads((tmp_path / "campaign.json").read_text())["sessions"], key=lambda s: int(s.split("_s")[-1]))
    ms = [load_manifest(tmp_path / i) for i in ids]
    assert [m.specimen["transect"] for m in ms] == [5, 6, 7]
    tools = [m.protocol["tool"] for m in ms]
    assert [t["changed"] for t in tools] == [True, False, True] and tools[0]["id"] == tools[1]["id"] != tools[2]["id"]
    assert tools[0]["removed_mm3_at_start"] == 0.0 < tools[0]["removed_mm3_at_end"]
    assert tools[1]["removed_mm3_at_start"] == tools[0]["removed_mm3_at_end"] < tools[1]["removed_mm3_at_end"]
    assert tools[2]["removed_mm3_at_start"] == 0.0  # a new burr
    kinds = [open_session(tmp_path / i).events["kind"].to_list() for i in ids]
    assert ["tool_change" in k for k in kinds] == [True, False, True]
    assert all("tare" in k for k in kinds)


WALL_CLOCK = ("start_ns", "stop_ns", "clock", "files")
"""Manifest fields that hold the wall clock (``files``: digests of files whose times are wall-clock based)."""


def session_digest(folder: Path) -> dict[str, str]:
    """Every Parquet table's content (``*_ns`` columns relative to the session's start) and the manifest
    without its wall-clock fields and output folder: equal for two recordings of the same session."""
    m = json.loads((folder / "session.json").read_text())
    out = {}
    for p in sorted(folder.glob("*.parquet")):
        df = pl.read_parquet(p)
        df = df.with_columns(pl.col(c) - m["start_ns"] for c in df.columns if c.endswith("_ns"))
        out[p.name] = str(df.schema) + hashlib.sha256(df.hash_rows(seed=0).to_numpy().tobytes()).hexdigest()
    m = {k: v for k, v in m.items() if k not in WALL_CLOCK}
    m["devices"]["daq"].pop("t_first_ns")
    m["software"]["config"].pop("out")
    return {**out, "session.json": json.dumps(m, sort_keys=True)}


def campaign_digest(out: Path) -> dict[str, dict[str, str]]:
    return {p.parent.name: session_digest(p.parent) for p in sorted(out.glob("*/session.json"))}


@pytest.mark.xdist_group("ray")
def test_a_campaign_on_ray_records_what_the_local_one_does_through_a_killed_worker_and_a_resume(
        tmp_path, ray_cluster):
    from schemas.executor import ExecutorConfig, executor_session

    args = ["campaign", "--specimens", "rib-01,rib-02", "--duration", "1", "--limit", "2", "--tool-life", "1",
            "--workers", "2"]
    r = CliRunner().invoke(acq_cli, args + ["--out", str(tmp_path / "local")])
    assert r.exit_code == 0, r.output
    local = campaign_digest(tmp_path / "local")
    assert len(local) == 4
    ray = ExecutorConfig("ray", 2, ray_cluster, retries=1)
    with executor_session(ray):  # one connection (and its workers) for the three runs below
        _on_ray(tmp_path, args + ["--executor", "ray", "--ray-address", ray_cluster], ray, local)


def _on_ray(tmp_path: Path, args: list[str], ray, local: dict) -> None:
    from acq.campaign import CampaignConfig, _tool_chains, plan
    from schemas.executor import map_tasks

    r = CliRunner().invoke(acq_cli, args + ["--out", str(tmp_path / "ray")])
    assert r.exit_code == 0, r.output
    assert campaign_digest(tmp_path / "ray") == local
    assert (tmp_path / "ray" / "campaign.json").read_text() == (tmp_path / "local" / "campaign.json").read_text()

    # a worker killed half way through a session: the retried task records that session again
    victim, seen = sorted(local)[1], tmp_path / "killed-at"

    def dying(chain):  # a local function (Ray pickles it by value): a test hook, outside the library
        import os
        import signal
        from dataclasses import replace

        from acq.campaign import _chain
        from acq.recorder import record

        def kill(_):
            seen.write_text(json.loads((Path(chain[0].out) / victim / "session.json").read_text())["status"])
            os.kill(os.getpid(), signal.SIGKILL)

        if chain[0].session_id == victim and not seen.exists():
            record(replace(chain[0], overwrite=True), progress=kill)
        return _chain(chain)

    chains = _tool_chains(plan(CampaignConfig(out=tmp_path / "killed", specimens=("rib-01", "rib-02"), duration_s=1.0,
                                              limit=2, tool_life=1)))
    outcomes = [o for _, o in map_tasks(dying, chains, ray)]
    assert seen.read_text() == "recording" and sorted(sid for o in outcomes for sid, _ in o) == sorted(local)
    assert campaign_digest(tmp_path / "killed") == local

    # a campaign stopped midway (a session left recording, a table cut short) resumes on Ray as locally
    folder = tmp_path / "ray" / victim
    m = json.loads((folder / "session.json").read_text())
    (folder / "session.json").write_text(json.dumps({**m, "status": "recording"}))
    (folder / "force.parquet").write_bytes((folder / "force.parquet").read_bytes()[:1000])
    r = CliRunner().invoke(acq_cli, args + ["--out", str(tmp_path / "ray")])
    assert r.exit_code == 0, r.output
    status = json.loads((tmp_path / "ray" / "campaign.json").read_text())["sessions"]
    assert status[victim] == "complete" and sum(v == "complete (kept)" for v in status.values()) == 3
    assert campaign_digest(tmp_path / "ray") == local
