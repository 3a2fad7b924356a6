"""Minari datasets (``training.minari_io``, ``features export --format minari``): the export writes the
transitions ``train policy`` trains on, Minari opens it, ``train policy`` reads it back into the same
policy, and bad input is refused in one line. The environment side (``recover_environment``, replays) is
in ``tests/runtime/test_minari_env.py``."""

import json
import os
import shutil

import minari
import numpy as np
import polars as pl
import pytest
from click.testing import CliRunner
from safetensors.torch import load_file

import training
from features.cli import main as features_main
from training import minari_io
from training.cli import main as train_main
from training.dataset import load_dataset
from training.policy.train import PolicyConfig, offline_transitions, run

DATASET_ID = "rlmacro/ribline/synth-v0"
SMALL = dict(steps=120, hidden=(32, 32), batch_size=128, classifier_epochs=15, kmeans_restarts=2, log_every=40,
             write_report=False)


@pytest.fixture(scope="module")
def varied(synth_dataset, tmp_path_factory):
    """The synthetic dataset with the feed changing every 0.35 s within each session (its sessions hold one
    action each), so that an action paired with the wrong step shows."""
    out = tmp_path_factory.mktemp("varied") / "synth"
    shutil.copytree(synth_dataset, out)
    for f in out.glob("**/*.parquet"):
        df = pl.read_parquet(f)
        k = pl.int_range(pl.len()).over("session_id")
        df.with_columns(v_f=(1.0 + (k // 7) % 5).cast(pl.Float64)).write_parquet(f)
    return out


@pytest.fixture(scope="module")
def exported(trained_observer, varied, tmp_path_factory):
    """The varied synthetic dataset exported with the trained observer: (Minari root, dataset folder, result)."""
    root = tmp_path_factory.mktemp("minari")
    before = os.environ.get("MINARI_DATASETS_PATH")
    res = minari_io.export(varied, trained_observer[0], root, dataset_id=DATASET_ID)
    assert os.environ.get("MINARI_DATASETS_PATH") == before  # the root was set for the call only
    return root, res.path, res


def test_minari_opens_the_export_and_it_holds_the_trainers_transitions(exported, trained_observer, varied,
                                                                        monkeypatch):
    root, path, res = exported
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    ds = minari.load_dataset(DATASET_ID)
    assert path == root / DATASET_ID and ds.total_steps == res.steps and ds.total_episodes == res.episodes
    feats = load_dataset(varied)
    want = offline_transitions(feats, training.load_observer(trained_observer[0]),
                               PolicyConfig(dataset="", observer="", out=""))
    assert res.steps == feats.frame.height == len(want)  # every feature window starts one transition
    assert res.episodes == 2 * len(feats.sessions)  # two interleaved chains of 0.1 s per 50 ms-hop session
    t = minari_io.transitions(ds)
    i = t.row
    assert np.array_equal(np.sort(i), np.arange(len(want)))  # each transition exactly once
    assert np.array_equal(t.obs, want.states[i].astype(np.float32))
    assert np.array_equal(t.next_obs, want.states[want.nxt[i]].astype(np.float32))
    assert np.array_equal(t.next_row, want.nxt[i])
    assert np.array_equal(t.actions, want.actions[i].astype(np.float32))
    assert np.array_equal(t.rewards, want.rewards[i])  # eq. 9 as the trainer computed it
    assert np.array_equal(t.terminals, want.done[i] > 0) and not t.truncations.any()
    assert t.terminals.sum() == res.episodes  # each episode ends with its one terminal step
    ep = ds[0]
    assert ep.observations.dtype == np.float32 and set(ep.infos) == set(minari_io.INFO_KEYS)
    assert len(ep.infos["cost"]) == len(ep.rewards) + 1 and ep.infos["cost"][0] == 0.0
    assert (t.costs > 0).any() and np.all(t.costs >= 0)  # the synthetic cuts pass F_max at times
    f_next = t.next_obs[:, 1]
    assert np.all(t.costs[f_next > 27.001] > 0)  # a step that ends over F_max has a force cost


def test_the_metadata_names_spec_source_observer_and_environment(exported, trained_observer, varied):
    _, path, _ = exported
    ds = minari_io.open_dataset(path)
    meta = minari_io.metadata(ds)
    feats = load_dataset(varied)
    assert meta["feature_spec_hash"] == feats.feature_spec_hash == "synthetic-spec-0001"
    assert meta["source_dataset_manifest_sha256"] == feats.manifest_sha256
    assert meta["observer_sha256"] == training.bundle.bundle_sha256(trained_observer[0])
    assert meta["reward"]["w_safe"] == 1.0 and meta["decision_period_s"] == 0.1
    spec = ds.env_spec
    assert spec.id == minari_io.ENV_ID and spec.entry_point == minari_io.ENV_ENTRY_POINT
    assert spec.kwargs["observer"] == str(trained_observer[0]) and spec.kwargs["policy"] is None
    assert ds.observation_space == minari_io.spaces()[0] and ds.action_space == minari_io.spaces()[1]
    episode = next(ds.storage.get_episode_metadata([0]))
    assert episode["options"]["specimen"] == "rib-01" and episode["session_id"] == "rib-01-s00"


def test_train_policy_reads_the_minari_dataset_into_the_same_policy(exported, trained_observer, varied,
                                                                    tmp_path):
    _, path, _ = exported
    obs = str(trained_observer[0])
    m_f = run(PolicyConfig(dataset=str(varied), observer=obs, out=str(tmp_path / "f"), **SMALL))
    m_m = run(PolicyConfig(dataset=str(path), observer=obs, out=str(tmp_path / "m"), **SMALL))
    # the same transitions, observations rounded to float32: the same clusters, nearly the same weights
    assert m_m["cluster_sizes"] == m_f["cluster_sizes"] and m_m["n_transitions"] == m_f["n_transitions"]
    assert m_m["mean_reward"] == m_f["mean_reward"]
    assert np.allclose(m_m["depth_per_cluster_mm"], m_f["depth_per_cluster_mm"], atol=1e-4)
    w_f, w_m = load_file(str(tmp_path / "f" / "model.safetensors")), load_file(str(tmp_path / "m" / "model.safetensors"))
    assert max(float((w_f[k] - w_m[k]).abs().max()) for k in w_f) < 1e-3
    cfg = json.loads((tmp_path / "m" / "config.json").read_text())
    ds = minari_io.open_dataset(path)
    assert cfg["dataset_format"] == "minari" and cfg["minari_dataset_id"] == DATASET_ID
    assert cfg["minari_dataset_sha256"] == minari_io.dataset_sha256(ds)
    assert cfg["dataset_manifest_sha256"] == load_dataset(varied).manifest_sha256
    assert json.loads((tmp_path / "f" / "config.json").read_text())["dataset_format"] == "features"
    training.load_policy(tmp_path / "m", expected_spec_hash="synthetic-spec-0001")  # a bundle like any other


def test_train_policy_takes_a_dataset_id_in_the_local_root(exported, trained_observer, tmp_path, monkeypatch):
    root, _, _ = exported
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    r = CliRunner().invoke(train_main, ["policy", DATASET_ID, "--observer", str(trained_observer[0]),
                                        "--out", str(tmp_path / "p"), "--steps", "20"])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "p" / "config.json").read_text())["minari_dataset_id"] == DATASET_ID


def test_train_policy_refuses_another_observer_or_other_rewards(exported, trained_observer, tmp_path):
    _, path, _ = exported
    other = tmp_path / "other-observer"
    shutil.copytree(trained_observer[0], other)
    (other / "metrics.json").write_text("{}")  # another bundle (same FeatureSpec)
    for extra, word in ((["--observer", other], "observer"),
                        (["--observer", trained_observer[0], "--w-safe", "2"], "w_safe"),
                        (["--observer", trained_observer[0], "--decision-period", "0.15"], "decision_period_s")):
        r = CliRunner().invoke(train_main, ["policy", str(path), "--out", str(tmp_path / "p"), "--steps", "5",
                                            *map(str, extra)])
        lines = r.output.strip().splitlines()
        assert r.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error:") and word in lines[0], r.output
        assert not (tmp_path / "p").exists()


def test_features_export_on_a_mismatched_observer_is_one_line_and_exit_2(trained_observer, synth_dataset, tmp_path):
    bad = tmp_path / "observer-other-spec"
    shutil.copytree(trained_observer[0], bad)
    cfg = json.loads((bad / "config.json").read_text())
    cfg["feature_spec_hash"] = "another-spec-0002"
    (bad / "config.json").write_text(json.dumps(cfg))
    r = CliRunner().invoke(features_main, ["export", str(synth_dataset), "--format", "minari", "--observer", str(bad),
                                           "--out", str(tmp_path / "root")])
    lines = r.output.strip().splitlines()
    assert r.exit_code == 2 and len(lines) == 1, r.output
    assert lines[0].startswith("error:") and "another-spec-0002" in lines[0] and "synthetic-spec-0001" in lines[0]
    assert not (tmp_path / "root").exists()


def test_features_export_command_refuses_to_replace_without_overwrite(exported, trained_observer, synth_dataset,
                                                                      tmp_path):
    args = ["export", str(synth_dataset), "--format", "minari", "--observer", str(trained_observer[0]),
            "--out", str(tmp_path), "--id", "lab/ribs-v3"]
    r = CliRunner().invoke(features_main, args)
    assert r.exit_code == 0, r.output
    assert r.stdout.strip() == str(tmp_path / "lab" / "ribs-v3")
    assert (tmp_path / "lab" / "ribs-v3" / "data" / "metadata.json").is_file()
    again = CliRunner().invoke(features_main, args)
    assert again.exit_code == 2 and "--overwrite" in again.output
    assert CliRunner().invoke(features_main, args + ["--overwrite"]).exit_code == 0
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporary roots left
    bad_id = CliRunner().invoke(features_main, args[:-1] + ["not a minari id"])
    assert bad_id.exit_code == 2 and "Minari id" in bad_id.output


def test_chains_cover_every_transition_once():
    nxt = np.array([2, 3, 4, 4, 4, 7, 7, 7])  # the trainer's stride-2 transitions of two sessions
    done = np.array([0, 0, 0, 1, 1, 0, 1, 1])
    chains = minari_io.chains(nxt, done)
    assert [c.tolist() for c in chains] == [[0, 2, 4], [1, 3], [5, 7], [6]]
    with pytest.raises(training.DataError):
        minari_io.chains(np.array([1, 1, 1]), np.array([0, 0, 1]))  # a transition reached twice
