"""Policy: transitions, tiny IQL run end to end, bundle loading, belief and action ranges."""

import json

import numpy as np
import polars as pl
import pytest
import torch
from safetensors.torch import load_file

import training
from training.dataset import load_dataset
from training.errors import UsageError
from training.policy.infer import to_normalised
from training.policy.iql import DualHeadActor, DualHeadIQL, IQLTrainer
from training.policy.train import PolicyConfig, decision_stride, run, transitions


def test_transitions_stay_in_episode():
    f = pl.DataFrame({"session_id": ["a", "a", "a", "b", "b"], "episode": [0, 0, 1, 0, 0],
                      "episode_end": [False, False, True, False, True]})
    nxt, done = transitions(f)
    assert nxt.tolist() == [1, 1, 2, 4, 4]
    assert done.tolist() == [0, 1, 1, 0, 1]


def test_transitions_span_a_decision_period():
    f = pl.DataFrame({"session_id": ["a"] * 5 + ["b"] * 3, "episode": [0] * 8,
                      "episode_end": [False] * 4 + [True] + [False] * 2 + [True]})
    nxt, done = transitions(f, stride=2)
    assert nxt.tolist() == [2, 3, 4, 4, 4, 7, 7, 7]
    assert done.tolist() == [0, 0, 0, 1, 1, 0, 1, 1]  # a step past the last row ends the episode
    assert decision_stride(0.1, 0.05) == 2 and decision_stride(0.05, 0.05) == 1
    with pytest.raises(UsageError, match="whole number"):
        decision_stride(0.12, 0.05)


def test_q_min_is_the_smaller_critic():
    torch.manual_seed(0)
    m = DualHeadIQL(2, (8, 8))
    b, a = torch.randn(5, 5), torch.rand(5, 3)
    ba = torch.cat([b, a], -1)
    want = torch.minimum(m.critics[0](ba), m.critics[1](ba)).squeeze(-1)
    assert torch.equal(m.q_min(b, a), want)
    assert torch.equal(m.q_min(b, a, target=True), want)  # targets start as copies


def test_depth_head_sees_p_only():
    actor = DualHeadActor(3, (16,))
    b = torch.randn(5, 6)
    b2 = b.clone()
    b2[:, :3] += 5.0  # change o only
    assert torch.equal(actor(b)[:, 2], actor(b2)[:, 2])
    assert not torch.allclose(actor(b)[:, :2], actor(b2)[:, :2])
    assert float(actor(1e3 * b).detach().abs().max()) == 1.0  # tanh: large inputs saturate at the bound, not past it


def test_iql_step_reduces_critic_loss():
    torch.manual_seed(0)
    m = DualHeadIQL(2, (32, 32))
    tr = IQLTrainer(m, lr_v=1e-3, lr_q=1e-3, lr_pi=1e-3)
    b = torch.cat([torch.randn(64, 3), torch.softmax(torch.randn(64, 2), -1)], 1)
    a = torch.rand(64, 3) * 2 - 1
    r = b[:, 0] + 2 * a[:, 0]  # a learnable reward; terminal transitions, so y = r
    first = tr.step(b, a, r, b, torch.ones(64))
    for _ in range(150):
        last = tr.step(b, a, r, b, torch.ones(64))
    assert last[1] < 0.2 * first[1]
    assert torch.isfinite(last).all()


def test_learned_actions_beat_the_behaviour_where_the_best_action_is_known():
    # one-step episodes with r = -||a - a*||^2 under uniform behaviour: the best action is a* in every state,
    # so a learned policy must beat almost every behaviour action under its own critics; an untrained one does not
    torch.manual_seed(0)
    k, n = 2, 512
    m = DualHeadIQL(k, (32, 32))
    tr = IQLTrainer(m, beta=0.1, lambda_ap=0.0, lr_v=1e-3, lr_q=1e-3, lr_pi=1e-3)
    g = torch.Generator().manual_seed(0)
    b = torch.cat([torch.randn(n, 3, generator=g), torch.softmax(torch.randn(n, k, generator=g), -1)], 1)
    a = torch.rand(n, 3, generator=g) * 2 - 1
    a_star = torch.tensor([0.5, -0.4, 0.3])
    r = -(a - a_star).square().sum(-1)

    def improvement_and_distance():
        with torch.no_grad():
            pi = m.actor(b)
            return float((m.q_min(b, pi) > m.q_min(b, a)).float().mean()), float((pi - a_star).norm(dim=-1).mean())

    assert improvement_and_distance()[0] < 0.7
    for _ in range(400):
        i = torch.randint(n, (128,), generator=g)
        tr.step(b[i], a[i], r[i], b[i], torch.ones(128))
    fraction, distance = improvement_and_distance()
    assert fraction > 0.9
    assert distance < 0.4 * float((a - a_star).norm(dim=-1).mean())


def _network_inputs(pol, bundle, dataset, observer_path):
    """Raw beliefs, network beliefs and normalised behaviour actions of a run, rebuilt from dataset and bundles."""
    ds = load_dataset(dataset)
    frame = ds.frame
    raw = pol.belief(training.load_observer(observer_path).predict(frame), frame["f_rms"].to_numpy(),
                     frame["s_ent"].to_numpy())
    nm = json.loads((bundle / "normalisation.json").read_text())
    z = np.concatenate([(raw[:, :3] - nm["obs_mean"]) / nm["obs_std"], raw[:, 3:]], 1).astype(np.float32)
    nxt, _ = transitions(frame, decision_stride(pol.config["decision_period_s"], ds.hop_s))
    act = frame.select(["v_f", "n", "a_p"]).to_numpy()[nxt]
    a = to_normalised(act, pol.action_low, pol.action_high).astype(np.float32)
    return raw, torch.from_numpy(z), torch.from_numpy(a)


def test_policy_end_to_end(trained_observer, synth_dataset, tmp_path):
    obs_path, _ = trained_observer
    out = tmp_path / "policy"
    m = run(PolicyConfig(dataset=str(synth_dataset), observer=str(obs_path), out=str(out), steps=150,
                         hidden=(32, 32), batch_size=128, classifier_epochs=15, log_every=50))
    assert len(m["curves"]["value_loss"]) == 3 and np.isfinite(m["curves"]["critic_loss"]).all()
    assert sum(m["cluster_sizes"]) == m["n_transitions"] and len(m["cluster_sizes"]) == 3
    pol = training.load_policy(out, expected_spec_hash="synthetic-spec-0001")
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["q_improvement_fraction"] == m["q_improvement_fraction"]
    # the metrics are what they say: recomputed from the dataset with the saved networks
    raw, z, a = _network_inputs(pol, out, synth_dataset, obs_path)
    iql = DualHeadIQL(3, (32, 32))
    iql.load_state_dict({k: v for k, v in load_file(str(out / "model.safetensors")).items()
                         if not k.startswith("classifier.")})
    with torch.inference_mode():
        q_pi, q_beta = iql.q_min(z, iql.actor(z)), iql.q_min(z, a)
    assert m["q_improvement_fraction"] == float((q_pi > q_beta).double().mean())
    assert pol.constant_action == pytest.approx(tuple(pol.act(raw).mean(0)), rel=1e-6)
    b = pol.belief(25.0, 20.0, 0.6)
    assert b.shape == (6,) and b[3:].sum() == pytest.approx(1.0, abs=1e-5)
    assert len(pol.act(b)) == 3
    bs = pol.belief(np.array([5.0, 35.0]), np.array([8.0, 30.0]), np.array([0.7, 0.55]))
    assert pol.act(bs).shape == (2, 3)
    assert pol.depth_per_cluster() == pytest.approx(m["depth_per_cluster_mm"])
    # ordered diversity (the default): depth falls from the softest regime (lowest mean F_rms) to the hardest
    f_mean = np.array(m["cluster_mean_f_rms_n"])
    assert m["hardness_order"] == np.argsort(f_mean).tolist()
    assert np.all(np.diff(np.array(m["depth_per_cluster_mm"])[m["hardness_order"]]) < 0)
    for f in ("report.md", "clusters.png", "iql_losses.png", "q_values.png"):
        assert (out / f).is_file()
    with pytest.raises(training.SpecMismatchError):
        training.load_policy(out, expected_spec_hash="nope")
    with pytest.raises(training.DataError, match="policy"):
        training.load_observer(out)


def test_training_is_bit_reproducible(trained_observer, synth_dataset, tiny_observer_config, tmp_path):
    from training.observer.train import run as run_observer

    obs_path, _ = trained_observer
    again = tmp_path / "observer"
    run_observer(tiny_observer_config(synth_dataset, again, holdout_specimen="rib-03"))
    assert (again / "model.safetensors").read_bytes() == (obs_path / "model.safetensors").read_bytes()
    outs = []
    for k in range(2):
        out = tmp_path / f"policy{k}"
        run(PolicyConfig(dataset=str(synth_dataset), observer=str(obs_path), out=str(out), steps=60,
                         hidden=(16, 16), batch_size=64, classifier_epochs=5, log_every=30, write_report=False))
        outs.append((out / "model.safetensors").read_bytes())
    assert outs[0] == outs[1]
