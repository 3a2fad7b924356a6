"""Classifier-guided dual-head IQL (paper sec. IV-B, Algorithm 1): losses, networks, one update.

Belief states are ``b = [o_std; p]`` with ``o_std`` the standardised [dT_hat, F_rms, S_ent] and ``p``
the frozen classifier's K probabilities; actions are normalised to [-1, 1] in the order
[v_f, n, a_p].

The update differentiates by hand: every network is a ReLU MLP, so its backward pass is three
matrix products per layer, written straight into one flat gradient buffer per optimiser group.
Each loss has its gradient beside it as a pure function; the tests check both the pieces and the
whole update against ``torch.autograd``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from training.policy.optim import FlatAdam, flatten_parameters

N_OBS = 3  # [dT_hat, F_rms, S_ent]


# ---------------------------------------------------------------- losses and their gradients
def expectile_loss(diff: torch.Tensor, tau: float) -> torch.Tensor:
    """Mean of |tau - 1(diff < 0)| * diff^2, with ``diff = Q - V`` (IQL value loss), shape () ."""
    if not 0 < tau < 1:
        raise ValueError(f"tau must be in (0, 1), got {tau}")
    weight = torch.where(diff < 0, 1.0 - tau, tau)
    return (weight * diff.square()).mean()


def expectile_loss_grad(diff: torch.Tensor, tau: float) -> torch.Tensor:
    """d expectile_loss / d diff, same shape as ``diff``."""
    if not 0 < tau < 1:
        raise ValueError(f"tau must be in (0, 1), got {tau}")
    return torch.where(diff < 0, 1.0 - tau, tau) * diff * (2.0 / diff.numel())


def advantage_weights(adv: torch.Tensor, beta: float, w_max: float) -> torch.Tensor:
    """w = clip(exp(A / beta), 0, w_max), computed without overflow."""
    if beta <= 0 or w_max <= 0:
        raise ValueError("beta and w_max must be > 0")
    return torch.exp(torch.clamp(adv / beta, max=math.log(w_max)))


def awr_loss(pi: torch.Tensor, a: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """E[w ||pi(b) - a||^2]; ``pi``, ``a`` (batch, 3), ``w`` (batch,)."""
    return (w * (pi - a).square().sum(-1)).mean()


def awr_loss_grad(pi: torch.Tensor, a: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """d awr_loss / d pi (weights held fixed), shape of ``pi``."""
    return (pi - a) * (w * (2.0 / len(w))).unsqueeze(-1)


def diversity_loss(depth_per_cluster: torch.Tensor, margin: float) -> torch.Tensor:
    """Eq. 12: (1/|C|) sum_{i<j} max(0, m - |h_p(e_i) - h_p(e_j)|).

    ``depth_per_cluster`` (K,) is the depth head's (tanh) output for each one-hot cluster vector.
    """
    k = depth_per_cluster.shape[0]
    gap = (depth_per_cluster[:, None] - depth_per_cluster[None, :]).abs()
    iu = torch.triu_indices(k, k, offset=1)
    return torch.relu(margin - gap[iu[0], iu[1]]).sum() / k


def diversity_loss_grad(depth_per_cluster: torch.Tensor, margin: float) -> torch.Tensor:
    """d diversity_loss / d depth_per_cluster, (K,): each active pair pushes its two depths apart."""
    k = depth_per_cluster.shape[0]
    gap = depth_per_cluster[:, None] - depth_per_cluster[None, :]
    active = (gap.abs() < margin).to(gap.dtype)  # the diagonal has gap 0 but sign 0
    return -(torch.sign(gap) * active).sum(1) / k


def ordered_diversity_loss(depth_per_cluster: torch.Tensor, margin: float, order: torch.Tensor) -> torch.Tensor:
    """Eq. 12 with the sign of each gap fixed: (1/|C|) sum_{i<j} max(0, m - (h_p(e_{o_i}) - h_p(e_{o_j}))).

    ``order`` (K,) lists the clusters from the softest regime to the hardest, so every harder regime's depth
    must lie at least ``m`` below every softer one's. Eq. 12 itself only keeps the depths apart; when the
    advantage-weighted fit leaves two of them close, which one ends up deeper is then left to the seed.
    """
    d = depth_per_cluster[order]
    k = d.shape[0]
    gap = d[:, None] - d[None, :]
    iu = torch.triu_indices(k, k, offset=1)
    return torch.relu(margin - gap[iu[0], iu[1]]).sum() / k


def ordered_diversity_loss_grad(depth_per_cluster: torch.Tensor, margin: float, order: torch.Tensor) -> torch.Tensor:
    """d ordered_diversity_loss / d depth_per_cluster, (K,): each short pair lifts the softer depth and
    lowers the harder one."""
    d = depth_per_cluster[order]
    k = d.shape[0]
    active = torch.triu((d[:, None] - d[None, :] < margin).to(d.dtype), diagonal=1)
    g = torch.empty_like(depth_per_cluster)
    g[order] = (active.sum(0) - active.sum(1)) / k
    return g


# ---------------------------------------------------------------- networks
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
    """Value net V, twin critics Q1, Q2 with Polyak targets, dual-head actor."""

    def __init__(self, n_clusters: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        d_b = N_OBS + n_clusters
        self.value = mlp(d_b, hidden, 1)
        self.critics = nn.ModuleList([mlp(d_b + 3, hidden, 1) for _ in range(2)])
        self.critic_targets = nn.ModuleList([mlp(d_b + 3, hidden, 1) for _ in range(2)])
        self.critic_targets.load_state_dict(self.critics.state_dict())
        self.critic_targets.requires_grad_(False)
        self.actor = DualHeadActor(n_clusters, hidden)

    def q_min(self, b: torch.Tensor, a: torch.Tensor, target: bool = False) -> torch.Tensor:
        """min_i Q_i(b, a), (batch,)."""
        nets = self.critic_targets if target else self.critics
        ba = torch.cat([b, a], dim=-1)
        return torch.minimum(nets[0](ba), nets[1](ba)).squeeze(-1)


# ---------------------------------------------------------------- hand-differentiated MLP passes
class MLPPass:
    """Forward and backward passes of a ReLU ``nn.Sequential`` of ``nn.Linear`` layers, by hand.

    Holds views of each layer's weight, its transpose, bias and gradients, taken once: build it
    after the parameters have reached their final storage (``flatten_parameters``).
    """

    def __init__(self, net: nn.Sequential):
        self.layers = [(m.weight, m.weight.t(), m.bias, m.weight.grad, m.bias.grad)
                       for m in net if isinstance(m, nn.Linear)]

    @torch.no_grad()
    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Inputs of every layer plus the output: [x, h1, ..., out] (ReLU applied in place)."""
        acts, h, last = [x], x, len(self.layers) - 1
        for i, (_, w_t, bias, _, _) in enumerate(self.layers):
            h = torch.addmm(bias, h, w_t)
            if i < last:
                h.relu_()
            acts.append(h)
        return acts

    @torch.no_grad()
    def backward(self, acts: list[torch.Tensor], g_out: torch.Tensor) -> None:
        """Write dL/dW and dL/db of every layer into its ``.grad`` (overwriting) from dL/d out.

        Only the first ``len(g_out)`` rows of ``acts`` take part, so a forward pass may carry extra
        rows that are not trained (the value net's V(b') rows).
        """
        rows = len(g_out)
        if rows != len(acts[0]):
            acts = [h[:rows] for h in acts]
        g = g_out
        for i in range(len(self.layers) - 1, -1, -1):
            w, _, _, grad_w, grad_b = self.layers[i]
            torch.mm(g.t(), acts[i], out=grad_w)
            torch.sum(g, 0, out=grad_b)
            if i:
                g = torch.ops.aten.threshold_backward(torch.mm(g, w), acts[i], 0.0)


class IQLTrainer:
    """One optimisation step for V, Q1, Q2 and the actor, differentiated by hand.

    Per step (Algorithm 1): L_V = expectile(minQ_target(b, a) - V(b)); y = r + gamma (1 - d) V(b');
    L_Q = sum_i E[(Q_i(b, a) - y)^2]; A = minQ_target(b, a) - V(b); w = clip(exp(A / beta), 0, w_max);
    L_pi = E[w ||pi(b) - a||^2] + lambda_ap L_div. Targets and weights use the networks before the
    step. Then the target critics move by Polyak averaging. Returns losses as tensors (no sync).
    """

    def __init__(self, model: DualHeadIQL, *, gamma: float = 0.99, tau: float = 0.7, beta: float = 1.0,
                 w_max: float = 100.0, polyak: float = 0.005, lr_v: float = 3e-4, lr_q: float = 3e-4,
                 lr_pi: float = 3e-4, margin: float = 0.3, lambda_ap: float = 1.0,
                 depth_order: torch.Tensor | None = None):
        self.m = model
        self.gamma, self.tau, self.beta, self.w_max = gamma, tau, beta, w_max
        self.polyak, self.margin, self.lambda_ap = polyak, margin, lambda_ap
        self.depth_order = depth_order  # clusters softest -> hardest: the ordered form; None: eq. 12 as published
        flats = [flatten_parameters(list(net.parameters()))
                 for net in (model.value, model.critics, model.actor)]
        self._critic_flat = flats[1][0]
        self._target_flat = flatten_parameters(list(model.critic_targets.parameters()))[0]
        self.opt = FlatAdam([(f, g, lr) for (f, g), lr in zip(flats, (lr_v, lr_q, lr_pi))])
        self.value = MLPPass(model.value)
        self.critics = [MLPPass(q) for q in model.critics]
        self.targets = [MLPPass(q) for q in model.critic_targets]
        self.vn_head = MLPPass(model.actor.feed_speed_head)
        self.depth_head = MLPPass(model.actor.depth_head)
        self._eye = torch.eye(model.actor.n_clusters)

    @torch.no_grad()
    def step(self, b, a, r, b2, done) -> torch.Tensor:
        """One update on a batch; returns tensor [value_loss, critic_loss, actor_loss]."""
        n = len(b)
        ba = torch.cat([b, a], dim=-1)
        q_t = torch.minimum(*(t.forward(ba)[-1] for t in self.targets)).squeeze(-1)
        v_acts = self.value.forward(torch.cat([b, b2]))  # V(b) trains, V(b') is the target
        v, v2 = v_acts[-1].squeeze(-1).split(n)
        y = r + self.gamma * (1.0 - done) * v2
        diff = q_t - v
        value_loss = expectile_loss(diff, self.tau)
        self.value.backward(v_acts, -expectile_loss_grad(diff, self.tau).unsqueeze(-1))

        critic_loss = torch.zeros(())
        for q_net in self.critics:
            q_acts = q_net.forward(ba)
            err = q_acts[-1].squeeze(-1) - y
            critic_loss += err.square().mean()
            q_net.backward(q_acts, (err * (2.0 / n)).unsqueeze(-1))

        w = advantage_weights(diff, self.beta, self.w_max)
        vn_acts = self.vn_head.forward(b)
        d_acts = self.depth_head.forward(torch.cat([b[:, N_OBS:], self._eye]))
        vn, depth = vn_acts[-1].tanh(), d_acts[-1].squeeze(-1).tanh()
        pi = torch.cat([vn, depth[:n].unsqueeze(-1)], dim=-1)
        if self.depth_order is None:
            div, g_div = diversity_loss(depth[n:], self.margin), diversity_loss_grad(depth[n:], self.margin)
        else:
            div = ordered_diversity_loss(depth[n:], self.margin, self.depth_order)
            g_div = ordered_diversity_loss_grad(depth[n:], self.margin, self.depth_order)
        actor_loss = awr_loss(pi, a, w) + self.lambda_ap * div
        g_pi = awr_loss_grad(pi, a, w)
        g_depth = torch.cat([g_pi[:, 2], self.lambda_ap * g_div])
        self.vn_head.backward(vn_acts, g_pi[:, :2] * (1.0 - vn.square()))
        self.depth_head.backward(d_acts, (g_depth * (1.0 - depth.square())).unsqueeze(-1))

        self.opt.step()
        self._target_flat.lerp_(self._critic_flat, self.polyak)
        return torch.stack([value_loss, critic_loss, actor_loss])
