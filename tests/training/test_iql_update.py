"""The hand-differentiated IQL update against torch.autograd, and FlatAdam against torch.optim.Adam."""

import copy

import pytest
import torch
from torch import nn

from training.policy.iql import (
    N_OBS,
    DualHeadIQL,
    IQLTrainer,
    MLPPass,
    advantage_weights,
    awr_loss,
    awr_loss_grad,
    diversity_loss,
    diversity_loss_grad,
    expectile_loss,
    expectile_loss_grad,
    mlp,
    ordered_diversity_loss,
    ordered_diversity_loss_grad,
)
from training.policy.optim import FlatAdam, flatten_parameters

torch.set_default_dtype(torch.float32)


def _autograd(fn, x):
    x = x.clone().requires_grad_(True)
    fn(x).backward()
    return x.grad


def test_loss_gradients_match_autograd():
    g = torch.Generator().manual_seed(1)
    diff = torch.randn(50, generator=g, dtype=torch.float64)
    assert torch.allclose(expectile_loss_grad(diff, 0.7), _autograd(lambda d: expectile_loss(d, 0.7), diff))
    pi, a = torch.randn(20, 3, generator=g, dtype=torch.float64), torch.randn(20, 3, generator=g, dtype=torch.float64)
    w = torch.rand(20, generator=g, dtype=torch.float64) * 5
    assert torch.allclose(awr_loss_grad(pi, a, w), _autograd(lambda p: awr_loss(p, a, w), pi))
    for depths in ([0.1, 0.3, 0.9, -0.2], [0.0, 0.05, 0.6], [-0.9, 0.0, 0.9]):
        d = torch.tensor(depths, dtype=torch.float64)
        assert torch.allclose(diversity_loss_grad(d, 0.5), _autograd(lambda x: diversity_loss(x, 0.5), d))
        order = torch.arange(len(depths)).flip(0)  # any order: the last cluster the softest
        assert torch.allclose(ordered_diversity_loss_grad(d, 0.5, order),
                              _autograd(lambda x: ordered_diversity_loss(x, 0.5, order), d))
    with pytest.raises(ValueError, match="tau"):
        expectile_loss_grad(diff, 0.0)


def test_mlp_pass_matches_autograd_and_ignores_extra_rows():
    torch.manual_seed(0)
    net = mlp(5, (16, 12), 2).double()
    ref = copy.deepcopy(net)
    flatten_parameters(list(net.parameters()))
    x = torch.randn(10, 5, dtype=torch.float64)
    extra = torch.randn(4, 5, dtype=torch.float64)
    g_out = torch.randn(10, 2, dtype=torch.float64)
    mp = MLPPass(net)
    acts = mp.forward(torch.cat([x, extra]))
    assert torch.allclose(acts[-1], ref(torch.cat([x, extra])))
    mp.backward(acts, g_out)
    (ref(x) * g_out).sum().backward()
    for p, q in zip(net.parameters(), ref.parameters()):
        assert torch.allclose(p.grad, q.grad)


def _autograd_losses(m: DualHeadIQL, b, a, r, b2, done, tr: IQLTrainer):
    """Algorithm 1's losses written with autograd, as a reference for the hand-derived update."""
    with torch.no_grad():
        q_t = m.q_min(b, a, target=True)
        y = r + tr.gamma * (1.0 - done) * m.value(b2).squeeze(-1)
    v = m.value(b).squeeze(-1)
    value_loss = expectile_loss(q_t - v, tr.tau)
    ba = torch.cat([b, a], -1)
    critic_loss = sum((q(ba).squeeze(-1) - y).square().mean() for q in m.critics)
    w = advantage_weights(q_t - v.detach(), tr.beta, tr.w_max)
    eye = torch.eye(m.actor.n_clusters, dtype=b.dtype)
    depth = m.actor.depth(eye)
    div = (diversity_loss(depth, tr.margin) if tr.depth_order is None
           else ordered_diversity_loss(depth, tr.margin, tr.depth_order))
    actor_loss = awr_loss(m.actor(b), a, w) + tr.lambda_ap * div
    return value_loss, critic_loss, actor_loss


def _batch(n, k, seed=0):
    g = torch.Generator().manual_seed(seed)
    p = torch.softmax(torch.randn(n, k, generator=g, dtype=torch.float64), -1)
    b = torch.cat([torch.randn(n, N_OBS, generator=g, dtype=torch.float64), p], 1)
    b2 = torch.cat([torch.randn(n, N_OBS, generator=g, dtype=torch.float64), p.flip(0)], 1)
    a = torch.rand(n, 3, generator=g, dtype=torch.float64) * 2 - 1
    r = torch.randn(n, generator=g, dtype=torch.float64)
    done = (torch.rand(n, generator=g, dtype=torch.float64) < 0.2).double()
    return b, a, r, b2, done


@pytest.mark.parametrize("depth_order", [None, (2, 0, 1)])
def test_iql_step_gradients_and_losses_equal_autograd(depth_order):
    torch.manual_seed(3)
    model = DualHeadIQL(3, (24, 16)).double()
    # make the target critics differ from the online ones, as they do after the first step
    with torch.no_grad():
        for p in model.critic_targets.parameters():
            p.add_(0.05 * torch.randn_like(p))
    ref = copy.deepcopy(model)
    tr = IQLTrainer(model, lambda_ap=0.7, margin=0.4, beta=0.5,
                    depth_order=None if depth_order is None else torch.tensor(depth_order))
    batch = _batch(32, 3)
    losses = _autograd_losses(ref, *batch, tr)
    sum(losses).backward()
    before = {n: p.detach().clone() for n, p in model.named_parameters()}
    got = tr.step(*batch)
    assert torch.allclose(got, torch.stack([x.detach() for x in losses]).to(got.dtype))
    for (name, p), q in zip(model.named_parameters(), ref.parameters()):
        if name.startswith("critic_targets"):
            continue
        assert torch.allclose(p.grad, q.grad, atol=1e-12), name
        assert not torch.equal(p.detach(), before[name]), f"{name} did not move"
    # Polyak: target <- (1 - rho) target + rho online(after the step)
    for name, p in model.critic_targets.named_parameters():
        online = dict(model.critics.named_parameters())[name]
        want = before[f"critic_targets.{name}"].lerp(online.detach(), tr.polyak)
        assert torch.allclose(p, want, atol=1e-12)


@pytest.mark.parametrize("lrs", [(1e-2, 3e-3), (1e-2, 1e-2)])
def test_flat_adam_matches_per_parameter_torch_adam(lrs):
    torch.manual_seed(0)
    nets = [nn.Linear(6, 4), nn.Linear(4, 2)]
    refs = copy.deepcopy(nets)
    flats = [flatten_parameters(list(n.parameters())) for n in nets]
    opt = FlatAdam([(flats[0][0], lrs[0]), (flats[1][0], lrs[1])])
    assert len(opt.optimisers) == len(set(lrs))  # one fused call per learning rate
    ref_opt = torch.optim.Adam([{"params": refs[0].parameters(), "lr": lrs[0]},
                                {"params": refs[1].parameters(), "lr": lrs[1]}], foreach=False)
    start = [p.detach().clone() for n in nets for p in n.parameters()]
    x = torch.randn(8, 6)
    for _ in range(5):
        ref_opt.zero_grad()
        refs[1](refs[0](x)).square().sum().backward()
        ref_opt.step()
        with torch.no_grad():
            for _, grad in flats:
                grad.zero_()
        nets[1](nets[0](x)).square().sum().backward()  # accumulates into the flat gradient views
        opt.step()
    got = [p for n in nets for p in n.parameters()]
    for p, q, p0 in zip(got, [q for n in refs for q in n.parameters()], start):
        assert torch.allclose(p, q, atol=1e-6)
        assert (p - p0).abs().min() > 1e-3  # every parameter took five steps of about lr
    # bit for bit the update of torch.optim.Adam(fused=True) on the same buffers
    twins = [f.detach().clone() for f, _ in flats]
    for twin, (_, grad) in zip(twins, flats):
        twin.grad = grad
    fused = torch.optim.Adam([{"params": [twins[0]], "lr": lrs[0]}, {"params": [twins[1]], "lr": lrs[1]}], fused=True)
    mine = FlatAdam([(flats[0][0], lrs[0]), (flats[1][0], lrs[1])])
    for _ in range(3):
        mine.step()
        fused.step()
    assert all(torch.equal(f, twin) for (f, _), twin in zip(flats, twins))
    with pytest.raises(ValueError, match="learning rate"):
        FlatAdam([(flats[0][0], 0.0)])
    with pytest.raises(ValueError, match="no .grad"):
        FlatAdam([(torch.zeros(3), 1e-3)])
