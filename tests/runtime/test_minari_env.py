"""Minari datasets and the Gymnasium environments (``training.minari_io``, ``runtime.envs``):
``recover_environment()`` builds an exported dataset's env in a fresh process; an episode recorded through
the env replays exactly with its seed and actions; an exported episode (a session of ``acq record``, not
made by the env) replays within the tolerance ``docs/interfaces.md`` ("Minari datasets") documents."""

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import minari
import numpy as np
import pytest

import runtime.envs
from runtime.envs import RIB_LINE, MillingEnv, record_minari
from schemas.rig import DT_MAX_C, F_MAX_N
from training import minari_io
from training.policy.reward import reward

ROOT = Path(__file__).resolve().parents[2]
DATASET_ID = "rlmacro/ribline/twin-v0"
#: the documented tolerance of a replayed exported episode (docs/interfaces.md, "Minari datasets")
REWARD_TOL = 1e-6  # on the steps where neither run is over F_max or dT_max
F_RMS_MEAN_TOL_N, DT_HAT_MEAN_TOL_C = 3.0, 0.1  # mean |difference| over the steps both runs make

REPLAY = """
import json, sys, numpy as np, minari
ds = minari.load_dataset(sys.argv[1])
env = ds.recover_environment()
meta = [m for m in ds.storage.get_episode_metadata(range(ds.total_episodes)) if m["options"]["specimen"] == "rib-04"][0]
ep = ds[int(meta["id"])]
obs, info = env.reset(seed=int(meta["seed"]), options={k: v.item() if hasattr(v, "item") else v
                                                        for k, v in meta["options"].items()})
rewards, observations, end = [], [obs.tolist()], None
for a in ep.actions[:int(sys.argv[2])]:  # the episode's first steps (the whole one takes 105)
    obs, r, te, tr, info = env.step(a)
    rewards.append(r); observations.append(obs.tolist())
    if te or tr:
        end = info["end_reason"]; break
print(json.dumps({"spaces": [env.observation_space == ds.observation_space, env.action_space == ds.action_space],
                  "seed": int(meta["seed"]), "options": {k: str(v) for k, v in meta["options"].items()},
                  "env": {k: str(v) for k, v in env.spec.kwargs.items()}, "rewards": rewards,
                  "obs": observations, "recorded_rewards": ep.rewards.tolist(), "recorded_obs": ep.observations.tolist(),
                  "end": end}))
env.close()
"""


@pytest.fixture(scope="module")
def exported(bundles_made, tmp_path_factory):
    obs, _, dataset = bundles_made
    root = tmp_path_factory.mktemp("minari_rt")
    return root, minari_io.export(dataset, obs, root, dataset_id=DATASET_ID)


def test_the_export_names_this_packages_env_and_spaces(bundles_dir):
    assert (minari_io.ENV_ID, minari_io.ENV_ENTRY_POINT) == (runtime.envs.RIB_LINE, runtime.envs.ENTRY_POINT)
    env = MillingEnv(observer=bundles_dir[0], policy=None, specimen="rib-04", reward={"w_safe": 2.0})
    try:
        assert (env.observation_space, env.action_space) == minari_io.spaces()
        assert env.reward_kwargs["w_safe"] == 2.0 and env.bundles.policy.n_clusters == 0
        obs, _ = env.reset(seed=1)
        obs, r, _, _, info = env.step(np.array([3.0, 20000.0, 1.0], np.float32))
        assert np.array_equal(obs, np.array([info["dT_hat"], info["f_rms"], info["s_ent"]], np.float32))
        assert r == float(reward(3.0, 1.0, info["f_rms"], info["dT_hat"], **env.reward_kwargs))
    finally:
        env.close()


def test_an_exported_episode_replays_in_the_recovered_env_of_a_fresh_process(exported, bundles_dir):
    root, res = exported
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MINARI_DATASETS_PATH": str(root)}
    out = subprocess.run([sys.executable, "-c", REPLAY, DATASET_ID, "60"], capture_output=True, text=True, env=env,
                         cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["spaces"] == [True, True]
    assert got["seed"] == 102 and got["options"] == {"specimen": "rib-04", "transect": "0"}  # the session's
    assert got["env"]["observer"] == str(bundles_dir[0]) and got["env"]["policy"] == "None"
    r_env, r_rec = np.array(got["rewards"]), np.array(got["recorded_rewards"])[: len(got["rewards"])]
    o_env, o_rec = np.array(got["obs"]), np.array(got["recorded_obs"])[: len(got["obs"])]
    assert len(r_env) == 60
    # eq. 9's efficiency term is the action's own: where neither run is over a threshold, the rewards agree
    safe = ((o_env[1:, 1] <= F_MAX_N) & (o_env[1:, 0] <= DT_MAX_C) & (o_rec[1:, 1] <= F_MAX_N)
            & (o_rec[1:, 0] <= DT_MAX_C))
    assert safe.sum() > 50 and np.abs(r_env - r_rec)[safe].max() <= REWARD_TOL
    # the states the replay reaches are the twin's under another protocol: close, not equal
    assert 0 < np.abs(o_env[1:, 1] - o_rec[1:, 1]).mean() <= F_RMS_MEAN_TOL_N
    assert np.abs(o_env[1:, 0] - o_rec[1:, 0]).mean() <= DT_HAT_MEAN_TOL_C


def test_an_episode_recorded_through_the_env_replays_exactly_and_trains(bundles_dir, tmp_path, monkeypatch):
    obs_dir, _ = bundles_dir
    env = gym.make(f"runtime.envs:{RIB_LINE}", observer=str(obs_dir), policy=None, specimen="rib-04",
                   max_duration_s=3.0)
    rng = np.random.default_rng(0)
    try:
        path = record_minari(env, lambda o: rng.uniform([1.0, 15000.0, 0.5], [5.0, 30000.0, 1.5]), seeds=[7],
                             dataset_id="lab/agent-v1", out=tmp_path / "root", options={"transect": 1}, max_steps=20)
    finally:
        env.close()
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "root"))
    ds = minari.load_dataset("lab/agent-v1")
    assert path == tmp_path / "root" / "lab" / "agent-v1" and ds.total_steps == 20
    ep, meta = ds[0], next(ds.storage.get_episode_metadata([0]))
    assert meta["seed"] == 7 and ep.truncations[-1] and not ep.terminations.any()
    again = ds.recover_environment()
    try:
        o, _ = again.reset(seed=int(meta["seed"]), options={"transect": int(meta["options"]["transect"])})
        replay_obs, replay_r = [o], []
        for a in ep.actions:
            o, r, _, _, _ = again.step(a)
            replay_obs.append(o)
            replay_r.append(r)
    finally:
        again.close()
    assert np.abs(np.array(replay_r) - ep.rewards).max() <= 1e-6
    assert np.array_equal(np.array(replay_obs), ep.observations)
    # a dataset without row infos trains a policy as well (episode after episode)
    from training.policy.train import PolicyConfig, run

    m = run(PolicyConfig(dataset="lab/agent-v1", observer=str(obs_dir), out=str(tmp_path / "pol"), steps=10,
                         hidden=(16, 16), batch_size=16, classifier_epochs=5, kmeans_restarts=1, write_report=False))
    assert m["n_transitions"] == 20
