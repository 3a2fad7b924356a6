"""The lean NumPy passes of the decision tick against the PyTorch networks they are built from."""

import numpy as np
import pytest
import torch
from torch import nn

from training.lean import LeanDualHeadActor, LeanMLP, LeanObserverNet, check_close
from training.observer.infer import load_observer
from training.observer.model import ObserverNet
from training.policy.classifier import RegimeClassifier
from training.policy.iql import DualHeadActor


@pytest.mark.parametrize("kw", [dict(), dict(conv_channels=8, kernel_size=2, dilations=(1, 2, 4), lstm_hidden=16,
                                             lstm_layers=1)])
def test_lean_observer_equals_the_network_at_the_last_step(kw):
    torch.manual_seed(3)
    net = ObserverNet(5, **kw).eval()
    lean = LeanObserverNet(net)
    x = np.random.default_rng(1).standard_normal((6, 40, 5)).astype(np.float32) * 2.0
    with torch.inference_mode():
        ref = net(torch.from_numpy(x))[:, -1].double().numpy()
    got = np.array([lean(w) for w in x])
    assert np.max(np.abs(got - ref)) < 1e-5
    assert np.ptp(ref) > 0.01  # the windows differ, so agreement is not a constant
    with torch.inference_mode():  # a window shorter than the history
        short = float(net(torch.from_numpy(x[:1, -7:]))[0, -1])
    assert lean(x[0, -7:]) == pytest.approx(short, abs=1e-5)


def test_lean_mlp_equals_classifier_and_actor():
    torch.manual_seed(0)
    clf, actor = RegimeClassifier(4, 16).eval(), DualHeadActor(4, (32, 32)).eval()
    z = np.random.default_rng(2).standard_normal((9, 7)).astype(np.float32)
    with torch.inference_mode():
        check_close("classifier", LeanMLP(clf.net)(z[:, :2]), clf(torch.from_numpy(z[:, :2])), atol=1e-5)
        check_close("actor", LeanDualHeadActor(actor)(z), actor(torch.from_numpy(z)), atol=1e-5)
        z2 = z.copy()
        z2[:, :3] += 5.0  # the depth comes from p alone, in both passes
        assert np.array_equal(LeanDualHeadActor(actor)(z2)[:, 2], LeanDualHeadActor(actor)(z)[:, 2])
    assert LeanMLP(clf.net)(z[0, :2]).shape == (4,)  # one input, no batch axis


def test_lean_refuses_what_it_cannot_run_and_reports_a_mismatch():
    with pytest.raises(TypeError, match="Tanh"):
        LeanMLP(nn.Sequential(nn.Linear(2, 3), nn.Tanh()))
    with pytest.raises(ValueError, match="differs from the PyTorch network by 1.00e-02"):
        check_close("x", np.zeros(3), torch.tensor([0.0, 0.01, 0.0]))


def test_a_loaded_observer_answers_one_history_with_the_lean_pass(trained_observer):
    obs = load_observer(trained_observer[0])
    x = np.random.default_rng(4).standard_normal((obs.history, obs.n_inputs)) * obs._std + obs._mean
    with torch.inference_mode():
        ref = float(obs.net(torch.from_numpy(obs.normalise(x)[None]))[0, -1]) * obs._t_std + obs._t_mean
    assert obs.predict_latest(x) == pytest.approx(ref, abs=1e-4)
    assert obs.predict_latest(x) == pytest.approx(float(obs.predict_windows(obs.normalise(x)[None])[0]), abs=1e-4)


def test_one_belief_through_the_lean_pass_equals_the_batch_pass(trained_observer, synth_dataset, tmp_path):
    from training.policy.infer import load_policy
    from training.policy.train import PolicyConfig, run

    out = tmp_path / "policy"
    run(PolicyConfig(dataset=str(synth_dataset), observer=str(trained_observer[0]), out=str(out), steps=40,
                     hidden=(32, 32), batch_size=64, classifier_epochs=5, write_report=False))
    pol = load_policy(out)
    g = np.random.default_rng(5)
    dT, f, s = g.uniform(0, 40, 25), g.uniform(0, 40, 25), g.uniform(0.3, 0.9, 25)
    batch_b, batch_a = pol.belief(dT, f, s), pol.act(pol.belief(dT, f, s))
    for i in range(25):
        b = pol.belief(dT[i], f[i], s[i])  # one belief: the decision tick's lean path
        assert np.allclose(b, batch_b[i], atol=1e-6)
        assert np.allclose(pol.act(b), batch_a[i], rtol=1e-6, atol=1e-6 * 30000)
    assert np.ptp(batch_a[:, 0]) > 0  # the actions differ, so agreement is not a constant
