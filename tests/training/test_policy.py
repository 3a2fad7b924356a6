"""Policy: transitions, tiny IQL run end to end, bundle loading, belief and action ranges."""

import json

import numpy as np
import polars as pl
import pytest
import torch

import training
from training.errors import UsageError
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
    assert float(actor(b).detach().abs().max()) <= 1.0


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


def test_policy_end_to_end(trained_observer, synth_dataset, tmp_path):
    obs_path, _ = trained_observer
    out = tmp_path / "policy"
    m = run(PolicyConfig(dataset=str(synth_dataset), observer=str(obs_path), out=str(out), steps=150,
                         hidden=(32, 32), batch_size=128, classifier_epochs=15, log_every=50))
    assert 0.0 <= m["q_improvement_fraction"] <= 1.0
    assert len(m["curves"]["value_loss"]) == 3 and np.isfinite(m["curves"]["critic_loss"]).all()
    assert sum(m["cluster_sizes"]) == m["n_transitions"] and len(m["cluster_sizes"]) == 3
    pol = training.load_policy(out, expected_spec_hash="synthetic-spec-0001")
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["q_improvement_fraction"] == m["q_improvement_fraction"]
    b = pol.belief(25.0, 20.0, 0.6)
    assert b.shape == (6,) and b[3:].sum() == pytest.approx(1.0, abs=1e-5)
    v_f, n, a_p = pol.act(b)
    assert 1.0 <= v_f <= 5.0 and 15000 <= n <= 30000 and 0.5 <= a_p <= 1.5
    bs = pol.belief(np.array([5.0, 35.0]), np.array([8.0, 30.0]), np.array([0.7, 0.55]))
    assert pol.act(bs).shape == (2, 3)
    lo, hi = np.array([1, 15000, 0.5]), np.array([5, 30000, 1.5])
    assert np.all((np.array(pol.constant_action) >= lo) & (np.array(pol.constant_action) <= hi))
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
