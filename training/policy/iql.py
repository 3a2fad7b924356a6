"""Classifier-guided dual-head IQL (paper sec. IV-B, Algorithm 1): losses, networks, one update.

Belief states are ``b = [o_std; p]`` with ``o_std`` the standardised [dT_hat, F_rms, S_ent] and ``p``
the frozen classifier's K probabilities; actions are normalised to [-1, 1] in the order
[v_f, n, a_p].
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn

N_OBS = 3  # [dT_hat, F_rms, S_ent]


# ---------------------------------------------------------------- losses (pure functions)
def expectile_loss(diff: torch.Tensor, tau: float) -> torch.Tensor:
    """Mean of |tau - 1(diff < 0)| * diff^2, with ``diff = Q - V`` (IQL value loss), shape () ."""
    if not 0 < tau < 1:
        raise ValueError(f"tau must be in (0, 1), got {tau}")
    weight = torch.where(diff < 0, 1.0 - tau, tau)
    return (weight * diff.square()).mean()


def advantage_weights(adv: torch.Tensor, beta: float, w_max: float) -> torch.Tensor:
    """w = clip(exp(A / beta), 0, w_max), computed without overflow."""
    if beta <= 0 or w_max <= 0:
        raise ValueError("beta and w_max must be > 0")
    return torch.exp(torch.clamp(adv / beta, max=math.log(w_max)))


def awr_loss(pi: torch.Tensor, a: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """E[w ||pi(b) - a||^2]; ``pi``, ``a`` (batch, 3), ``w`` (batch,)."""
    return (w * (pi - a).square().sum(-1)).mean()


def diversity_loss(depth_per_cluster: torch.Tensor, margin: float) -> torch.Tensor:
    """Eq. 12: (1/|C|) sum_{i<j} max(0, m - |h_p(e_i) - h_p(e_j)|).

    ``depth_per_cluster`` (K,) is the depth head's (tanh) output for each one-hot cluster vector.
    """
    k = depth_per_cluster.shape[0]
    gap = (depth_per_cluster[:, None] - depth_per_cluster[None, :]).abs()
    iu = torch.triu_indices(k, k, offset=1)
    return torch.relu(margin - gap[iu[0], iu[1]]).sum() / k


# ---------------------------------------------------------------- networks
class StackedMLP(nn.Module):
    """``E`` independent ReLU MLPs evaluated in one batched matmul per layer (``torch.baddbmm``).

    ``forward(x)``: x (batch, d_in) -> (E, batch, d_out).
    """

    def __init__(self, n_members: int, d_in: int, hidden: tuple[int, ...], d_out: int):
        super().__init__()
        dims = (d_in, *hidden, d_out)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for i, o in itertools.pairwise(dims):
            bound = 1.0 / math.sqrt(i)
            self.weights.append(nn.Parameter(torch.empty(n_members, i, o).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(n_members, 1, o).uniform_(-bound, bound)))
        self.n_members = n_members

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = x.unsqueeze(0).expand(self.n_members, *x.shape)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = torch.relu(h)
        return h


def mlp(d_in: int, hidden: tuple[int, ...], d_out: int) -> nn.Sequential:
    layers, d = [], d_in
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    layers.append(nn.Linear(d, d_out))
    return nn.Sequential(*layers)


class DualHeadActor(nn.Module):
    """Depth head h_p on p only, feed/speed head h_vn on the full belief b (eq. 10); tanh outputs.

    ``forward(b)``: (batch, 3 + K) -> (batch, 3) normalised [v_f, n, a_p].
    """

    def __init__(self, n_clusters: int, hidden: tuple[int, ...]):
        super().__init__()
        self.n_clusters = n_clusters
        self.depth_head = mlp(n_clusters, hidden, 1)
        self.feed_speed_head = mlp(N_OBS + n_clusters, hidden, 2)

    def depth(self, p: torch.Tensor) -> torch.Tensor:
        """tanh(h_p(p)), (batch,)."""
        return torch.tanh(self.depth_head(p)).squeeze(-1)

    def forward(self, b: torch.Tensor) -> torch.Tensor:
        vn = torch.tanh(self.feed_speed_head(b))
        return torch.cat([vn, self.depth(b[:, N_OBS:]).unsqueeze(-1)], dim=-1)


class DualHeadIQL(nn.Module):
    """Value net V, twin critics Q1, Q2 (stacked) with a Polyak target, dual-head actor."""

    def __init__(self, n_clusters: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        d_b = N_OBS + n_clusters
        self.value = mlp(d_b, hidden, 1)
        self.critic = StackedMLP(2, d_b + 3, hidden, 1)
        self.critic_target = StackedMLP(2, d_b + 3, hidden, 1)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.actor = DualHeadActor(n_clusters, hidden)

    def q_min(self, b: torch.Tensor, a: torch.Tensor, target: bool = False) -> torch.Tensor:
        """min_i Q_i(b, a), (batch,)."""
        net = self.critic_target if target else self.critic
        return net(torch.cat([b, a], dim=-1)).squeeze(-1).amin(0)


class IQLTrainer:
    """One fused optimisation step for V, Q1, Q2 and the actor (disjoint parameters, one backward).

    Per step (Algorithm 1): L_V = expectile(minQ_target(b, a) - V(b)); y = r + gamma (1 - d) V(b');
    L_Q = sum_i E[(Q_i(b, a) - y)^2]; A = minQ_target(b, a) - V(b); w = clip(exp(A / beta), 0, w_max);
    L_pi = E[w ||pi(b) - a||^2] + lambda_ap L_div. Targets and weights use the networks before the
    step. Then the target critics move by Polyak averaging. Returns losses as tensors (no sync).
    """

    def __init__(self, model: DualHeadIQL, *, gamma: float = 0.99, tau: float = 0.7, beta: float = 1.0,
                 w_max: float = 100.0, polyak: float = 0.005, lr_v: float = 3e-4, lr_q: float = 3e-4,
                 lr_pi: float = 3e-4, margin: float = 0.3, lambda_ap: float = 1.0):
        self.m = model
        self.gamma, self.tau, self.beta, self.w_max = gamma, tau, beta, w_max
        self.polyak, self.margin, self.lambda_ap = polyak, margin, lambda_ap
        groups = [{"params": list(model.value.parameters()), "lr": lr_v},
                  {"params": list(model.critic.parameters()), "lr": lr_q},
                  {"params": list(model.actor.parameters()), "lr": lr_pi}]
        try:
            self.opt = torch.optim.Adam(groups, fused=True)
        except (RuntimeError, TypeError):
            self.opt = torch.optim.Adam(groups, foreach=True)
        self._online = list(model.critic.parameters())
        self._target = list(model.critic_target.parameters())
        self._eye = torch.eye(model.actor.n_clusters)

    def step(self, b, a, r, b2, done) -> torch.Tensor:
        """One update on a batch; returns tensor [value_loss, critic_loss, actor_loss]."""
        m = self.m
        with torch.no_grad():
            q_t = m.q_min(b, a, target=True)
            y = r + self.gamma * (1.0 - done) * m.value(b2).squeeze(-1)
        v = m.value(b).squeeze(-1)
        value_loss = expectile_loss(q_t - v, self.tau)
        q = m.critic(torch.cat([b, a], dim=-1)).squeeze(-1)
        critic_loss = (q - y).square().mean(-1).sum()
        w = advantage_weights(q_t - v.detach(), self.beta, self.w_max)
        actor_loss = awr_loss(m.actor(b), a, w) + self.lambda_ap * diversity_loss(
            m.actor.depth(self._eye), self.margin)
        self.opt.zero_grad(set_to_none=True)
        (value_loss + critic_loss + actor_loss).backward()
        self.opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self._target, self._online, self.polyak)
        return torch.stack([value_loss.detach(), critic_loss.detach(), actor_loss.detach()])
