"""``train`` CLI: bad input exits with one clear line and code 1 (data) or 2 (usage)."""

import json
import shutil

import polars as pl
from click.testing import CliRunner

from training.cli import main


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_missing_dataset_json(tmp_path):
    r = _run("observer", tmp_path, "--out", tmp_path / "o")
    assert r.exit_code == 1 and "no dataset.json" in r.output


def test_unknown_holdout_specimen(synth_dataset, tmp_path):
    r = _run("observer", synth_dataset, "--out", tmp_path / "o", "--holdout-specimen", "rib-99")
    assert r.exit_code == 2 and "rib-99" in r.output and not (tmp_path / "o").exists()


def test_missing_columns_and_no_labels(synth_dataset, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(synth_dataset, bad)
    man = json.loads((bad / "dataset.json").read_text())
    man["observer_columns"] = man["observer_columns"] + ["f_missing"]
    (bad / "dataset.json").write_text(json.dumps(man))
    r = _run("observer", bad, "--out", tmp_path / "o")
    assert r.exit_code == 1 and "f_missing" in r.output
    nolab = tmp_path / "nolab"
    shutil.copytree(synth_dataset, nolab)
    for p in nolab.glob("**/*.parquet"):
        pl.read_parquet(p).with_columns(label_ok=pl.lit(False)).write_parquet(p)
    r = _run("observer", nolab, "--out", tmp_path / "o")
    assert r.exit_code == 1 and "label_ok" in r.output


def test_existing_bundle_refused(trained_observer, synth_dataset):
    out, _ = trained_observer
    r = _run("observer", synth_dataset, "--out", out)
    assert r.exit_code == 2 and "--overwrite" in r.output
    r = _run("policy", synth_dataset, "--observer", out, "--out", out)
    assert r.exit_code == 2


def test_policy_with_missing_observer(synth_dataset, tmp_path):
    r = _run("policy", synth_dataset, "--observer", tmp_path / "none", "--out", tmp_path / "p")
    assert r.exit_code == 1 and "not a model bundle" in r.output


def test_observer_cli_trains(synth_dataset, tmp_path):
    r = _run("observer", synth_dataset, "--out", tmp_path / "o", "--epochs", 2, "--history", 8,
             "--modality", "force", "--seed", 1)
    assert r.exit_code == 0, r.output
    cfg = json.loads((tmp_path / "o" / "config.json").read_text())
    assert cfg["modality"] == "force" and cfg["input_columns"] == ["f_rms", "f_peak", "f_z_mean"]


def test_policy_options_are_checked_before_anything_is_written(synth_dataset, tmp_path):
    for opt, val, msg in (("--gamma", 1.0, "gamma must be in (0, 1)"), ("--beta", 0.0, "beta must be > 0"),
                          ("--expectile", 1.5, "expectile_tau must be in (0, 1)"),
                          ("--decision-period", -1.0, "decision_period_s must be > 0"),
                          ("--w-safe", -1.0, "w_safe must be >= 0"),
                          ("--diversity-margin", -0.1, "margin must be >= 0"),
                          ("--diversity-weight", -2.0, "lambda_ap must be >= 0")):
        r = _run("policy", synth_dataset, "--observer", tmp_path / "none", "--out", tmp_path / "p", opt, val)
        assert r.exit_code == 2 and msg in r.output, (opt, r.output)
        assert not (tmp_path / "p").exists()


def test_policy_reward_and_diversity_options_reach_the_bundle(trained_observer, synth_dataset, tmp_path):
    obs, _ = trained_observer
    r = _run("policy", synth_dataset, "--observer", obs, "--out", tmp_path / "p", "--steps", "30", "--w-safe", "2.5",
             "--diversity-margin", "0.2", "--diversity-weight", "0", "--diversity", "symmetric")
    assert r.exit_code == 0, r.output
    cfg = json.loads((tmp_path / "p" / "config.json").read_text())
    assert (cfg["w_safe"], cfg["margin"], cfg["lambda_ap"], cfg["diversity"]) == (2.5, 0.2, 0.0, "symmetric")
    assert "depth per regime" in r.output and r.output.strip().endswith("mm")
