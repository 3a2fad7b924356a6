"""``runtime eval`` end to end on a tiny rib population, and ``runtime compare``'s unit of replication."""

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from click.testing import CliRunner
from scipy import stats

from runtime.cli import main
from runtime.compare import compare_result, per_specimen_stats
from runtime.evaluate import EvalConfig, format_markdown, population_ids

SPECIMENS = ["rib-T000", "rib-T001"]


def _eval(bundles_dir, out, *extra):
    obs, pol = bundles_dir
    return CliRunner().invoke(main, ["eval", "--population", "2", "--kind", "rib", "--prefix", "T", "--policy", str(pol),
                                     "--observer", str(obs), "--out", str(out), "--max-duration", "3", *extra])


def _numbers(result: dict, out) -> str:
    """rows and stats with the output folder taken out of the paths (to compare two runs)."""
    return json.dumps({k: result[k] for k in ("rows", "stats", "failed")}).replace(str(out), "OUT")


@pytest.fixture(scope="module")
def evaluated(bundles_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "a"
    return out, _eval(bundles_dir, out)


def test_eval_writes_the_layout_and_the_specimen_statistics(evaluated):
    out, r = evaluated
    # 3 s is short of the line: every trial times out; each is a failed trial (exit 1), still evaluated
    assert r.exit_code == 1, r.output
    assert r.stderr.count("trial learned/rib-T00") == 2 and r.stderr.count("trial paper/rib-T00") == 2
    assert r.stderr.count(": retract on timeout:") == 4
    for s in SPECIMENS:
        assert (out / "learned" / f"{s}_line_learned_r0_s0" / "summary.json").is_file()
        assert (out / "paper" / f"{s}_line_constant_r0_s0" / "summary.json").is_file()
    assert not (out / "bundle").exists()  # --baseline paper is the default
    assert {p.name for p in (out / "figures").iterdir()} == {"paired_paper.png", "forest.png"}
    res = json.loads((out / "eval.json").read_text())
    assert res["unit"] == "specimen" and res["n"] == 2 and res["specimens"] == SPECIMENS
    assert res["protocol"] == "line" and res["policies"] == ["learned", "paper"]
    assert set(res["stats"]) == {"paper"}
    assert set(res["stats"]["paper"]) == {"max_force", "max_dT", "return", "duration_s", "time_over_force_s",
                                          "time_over_dT_s"}
    st = res["stats"]["paper"]["max_force"]
    assert st["n"] == 2 and st["better"] == "lower" and st["specimens"] == SPECIMENS
    assert {"learned_mean", "baseline_mean", "diff_mean", "diff_ci95", "t_p", "wilcoxon_p", "wins", "d_z"} <= set(st)
    x = [row["learned"]["max_force"] for row in res["rows"]]
    y = [row["paper"]["max_force"] for row in res["rows"]]
    assert st["diff_mean"] == pytest.approx(np.mean(x) - np.mean(y), rel=1e-12)
    assert res["stats"]["paper"]["return"]["better"] == "higher"
    assert res["n_failed"] == 4 and {f["session_status"] for f in res["failed"]} == {"incomplete"}
    assert res["rows"][0]["learned"]["fault"].startswith("retract on timeout")
    md = (out / "eval.md").read_text()
    assert "unit of replication is the specimen" in md and "| max_force [N]" in md and "figures/forest.png" in md
    assert md == format_markdown(res, ["figures/paired_paper.png", "figures/forest.png"])


def test_the_paper_constant_is_the_learned_trials_temporal_mean_action(evaluated):
    out, _ = evaluated
    for s in SPECIMENS:
        ev = pl.read_parquet(out / "learned" / f"{s}_line_learned_r0_s0" / "events.parquet")
        acts = [(d["v_f"], d["n"], d["a_p"]) for d in map(json.loads, ev.filter(pl.col("kind") == "action")["detail"])
                if d["source"] == "learned"]
        assert len(acts) > 3
        paper = json.loads((out / "paper" / f"{s}_line_constant_r0_s0" / "summary.json").read_text())
        got = [paper["constant_action"][k] for k in ("v_f", "n", "a_p")]
        assert np.allclose(got, np.mean(acts, axis=0), rtol=1e-12)
        assert f"{s}_line_learned_r0_s0" in paper["constant_source"]


def test_a_rerun_reuses_trials_and_workers_do_not_change_the_numbers(evaluated, bundles_dir, tmp_path):
    out, _ = evaluated
    first = json.loads((out / "eval.json").read_text())
    r = _eval(bundles_dir, out)
    assert r.exit_code == 1 and r.stdout.count(": reused, ") == 4, r.output
    again = json.loads((out / "eval.json").read_text())
    assert again["reused"] == 4 and _numbers(again, out) == _numbers(first, out)
    r = _eval(bundles_dir, out, "--seed", "1")  # another configuration into the same folder
    assert r.exit_code == 2 and "another seed" in r.output and len(r.output.strip().splitlines()) == 1
    par = tmp_path / "par"
    r = _eval(bundles_dir, par, "--workers", "2")
    assert r.exit_code == 1 and r.stdout.count(": timeout, ") == 4, r.output
    assert _numbers(json.loads((par / "eval.json").read_text()), par) == _numbers(first, out)


def test_an_evaluation_from_before_the_groove_term_is_not_resumed_as_one_with_it(evaluated, bundles_dir, tmp_path):
    out, _ = evaluated
    old = json.loads((out / "eval.json").read_text())
    assert old["config"]["groove_heat"] is True  # the default
    del old["config"]["groove_heat"], old["config"]["groove_cool_tau_s"]  # as written before the term existed
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "eval.json").write_text(json.dumps(old))
    r = _eval(bundles_dir, tmp_path / "old")
    assert r.exit_code == 2 and "another groove_heat" in r.output, r.output
    r = _eval(bundles_dir, tmp_path / "old", "--no-groove-heat", "--max-duration", "0.5")  # only the time differs
    assert r.exit_code == 2 and "another max_duration_s:" in r.output and "groove" not in r.output, r.output


def test_an_unfinished_trial_folder_is_not_replaced_silently(bundles_dir, tmp_path):
    (tmp_path / "learned" / "rib-T001_line_learned_r0_s0").mkdir(parents=True)  # the last specimen's
    r = _eval(bundles_dir, tmp_path)
    assert r.exit_code == 2 and "exists without summary.json" in r.output and "--overwrite" in r.output
    assert not (tmp_path / "eval.json").exists()
    # refused before any trial ran: the first specimen's trials were not started
    assert sorted(p.name for p in (tmp_path / "learned").iterdir()) == ["rib-T001_line_learned_r0_s0"]


@pytest.mark.parametrize("args, message", [
    (["--specimens", "rib-a", "--population", "2", "--prefix", "P"], "exactly one of --specimens and --population"),
    ([], "exactly one of --specimens and --population"),
    (["--population", "2", "--prefix", "../x"], "prefix '../x' must be one folder name"),
    (["--population", "2", "--prefix", "a b"], "prefix 'a b' must start with a letter or digit"),
    (["--population", "2"], "--population needs --prefix"),
    (["--specimens", "rib-a,skull-b"], "evaluate one kind at a time"),
    (["--specimens", "rib-a,rib-a"], "named twice"),
])
def test_usage_errors_are_one_line_and_exit_2(args, message, tmp_path):
    r = CliRunner().invoke(main, ["eval", *args, "--policy", str(tmp_path), "--observer", str(tmp_path),
                                  "--out", str(tmp_path / "o")])
    assert r.exit_code == 2, r.output
    assert r.output.startswith("error:") and message in r.output and len(r.output.strip().splitlines()) == 1


def test_eval_help_has_examples():
    out = CliRunner().invoke(main, ["eval", "--help"]).output
    assert "Examples" in out and "--population" in out and "--baseline" in out


def test_population_ids_and_config_validation():
    assert population_ids(2, "skull", "S") == ["skull-S000", "skull-S001"]
    assert population_ids(1001, "rib", "P")[-1] == "rib-P1000"
    with pytest.raises(ValueError, match="at least one"):
        population_ids(0, "rib", "P")
    with pytest.raises(ValueError, match="kind"):
        population_ids(1, "femur", "P")
    cfg = EvalConfig(policy="p", observer="o", out="x", specimens=("skull-a",), kind="skull", baselines=("bundle",))
    assert cfg.protocol == "spiral" and cfg.trial_config("skull-a", "bundle").constant
    assert cfg.trial_config("skull-a", "bundle").twin_profile == "realistic"
    with pytest.raises(ValueError, match="baselines"):
        EvalConfig(policy="p", observer="o", out="x", specimens=("rib-a",), baselines=("mean",))


def _pair(spec, rep, learned_f, constant_f):
    base = {"specimen": spec, "protocol": "line", "repeat": rep}
    return {**base, "policy": "learned", "max_force": learned_f}, {**base, "policy": "constant", "max_force": constant_f}


def test_compare_tests_the_per_specimen_means_and_warns_about_pooled_repeats():
    # three ribs, three repeats each; the learned force is lower on every rib
    pairs = [_pair(f"rib-{s}", k, 20.0 + s + 0.1 * k, 22.0 + 1.1 * s + 0.3 * k) for s in range(3) for k in range(3)]
    res = compare_result(pairs)
    assert res["pairs"]["unit"] == "trial pair" and res["pairs"]["n"] == 9
    assert res["per_specimen"]["unit"] == "specimen" and res["per_specimen"]["n"] == 3
    assert res["warning"].startswith("9 pairs come from 3 specimen(s): repeats on one specimen are not independent")
    ps = per_specimen_stats(pairs, ("max_force",))["max_force"]
    assert ps["n"] == 3 and ps["learned"] == pytest.approx(21.1) and ps["constant"] == pytest.approx(23.4)
    assert ps["wilcoxon_p"] == pytest.approx(0.25)  # three negative differences: 2 / 2**3
    assert ps["t_p"] == pytest.approx(stats.ttest_rel([21.1, 22.1, 23.1], [23.3, 24.4, 25.5]).pvalue)
    assert res["pairs"]["metrics"]["max_force"]["p"] < ps["t_p"] / 10  # pooled repeats look far more certain
    one_each = [_pair(f"rib-{s}", 0, 20.0 + s, 22.0 + s * 1.1) for s in range(3)]
    assert compare_result(one_each)["warning"] is None


@pytest.mark.xdist_group("ray")
def test_an_evaluation_on_ray_is_the_local_one(evaluated, bundles_dir, tmp_path, ray_cluster):
    out, _ = evaluated
    r = _eval(bundles_dir, tmp_path, "--executor", "ray", "--ray-address", ray_cluster, "--workers", "2")
    assert r.exit_code == 1 and r.stdout.count(": timeout, ") == 4, r.output  # as locally: every trial times out
    assert "tasks 2/2 done, 0 running, 0 failed" in r.stderr

    def comparable(folder):
        result = json.loads((folder / "eval.json").read_text().replace(str(folder), "OUT"))
        result["config"].pop("workers")
        result.pop("reused")  # the local folder was evaluated twice above
        return result

    assert comparable(tmp_path) == comparable(out)


def test_a_retried_specimen_task_replaces_what_its_failed_attempt_left(tmp_path, monkeypatch):
    """Either executor runs a crashed task again (--retries): the trial folder a failed attempt left
    (no summary.json) is removed first, and a finished trial's folder is kept."""
    from runtime import evaluate

    cfg = EvalConfig(policy="p", observer="o", out=tmp_path, specimens=("rib-a",), baselines=("paper",))
    left = Path(cfg.trial_config("rib-a", "learned").out) / cfg.session_id("rib-a", "learned")
    kept = Path(cfg.trial_config("rib-a", "paper").out) / cfg.session_id("rib-a", "paper")
    for folder in (left, kept):
        folder.mkdir(parents=True)
        (folder / "raw.mcap").write_bytes(b"half")
    (kept / evaluate.SUMMARY).write_text("{}")
    seen = []
    monkeypatch.setattr(evaluate, "_work", lambda c, s: seen.append((left.exists(), kept.exists())) or ["ran"])
    assert evaluate._work_again(cfg, "rib-a") == ["ran"]
    assert seen == [(False, True)]
