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
from dataclasses import dataclass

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
Layers = list[tuple[torch.Tensor, torch.Tensor]]


def linear_layers(net: nn.Sequential) -> Layers:
    """``(weight.T, bias)`` of each ``nn.Linear`` in ``net``, in order (the transposes are views)."""
    return [(m.weight.t(), m.bias) for m in net if isinstance(m, nn.Linear)]


def mlp_forward(layers: Layers, x: torch.Tensor) -> list[torch.Tensor]:
    """The ReLU MLP's forward pass: the input of every layer plus the output, ``[x, h_1, ..., out]``.

    ``layers`` are ``(weight.T, bias)`` pairs (``linear_layers``); each layer is ``h @ weight.T + bias``
    (``nn.Linear``'s arithmetic for a batch), with a ReLU (in place) after every layer but the last. The one
    definition of the pass: ``MLP.forward`` returns the last entry, the hand-differentiated update keeps
    all of them for ``MLPPass.backward``.
    """
    acts, h, last = [x], x, len(layers) - 1
    for i, (weight_t, bias) in enumerate(layers):
        h = torch.addmm(bias, h, weight_t)
        if i < last:
            h = h.relu_()
        acts.append(h)
    return acts


class MLP(nn.Sequential):
    """Linear layers with ReLU between them, evaluated by ``mlp_forward``.

    The ``nn.Sequential`` layout (Linear, ReLU, ..., Linear) fixes the state-dict keys (``0.weight``,
    ``2.weight``, ...) and is what ``training.lean.LeanMLP`` reads.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (batch, d_in) -> (batch, d_out)."""
        return mlp_forward(linear_layers(self), x)[-1]


def mlp(d_in: int, hidden: tuple[int, ...], d_out: int) -> MLP:
    """A ReLU MLP ``d_in -> hidden... -> d_out`` (PyTorch's default initialisation, global generator)."""
    layers, d = [], d_in
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    layers.append(nn.Linear(d, d_out))
    return MLP(*layers)


def depth_forward(depth_layers: Layers, p: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
    """The depth head h_p: regime probabilities ``p`` (batch, K) -> (its activations, tanh depth (batch,))."""
    acts = mlp_forward(depth_layers, p)
    return acts, torch.tanh(acts[-1].squeeze(-1))


@dataclass(frozen=True)
class ActorPass:
    """One forward pass of the dual-head actor and the activations its backward pass needs.

    ``action`` (batch, 3) normalised [v_f, n, a_p]; ``depth`` (batch + m,) the tanh depth of every
    depth-head input (the batch's p, then the ``m`` extra rows); ``*_acts`` as ``mlp_forward`` returns them.
    """

    action: torch.Tensor
    depth: torch.Tensor
    feed_speed_acts: list[torch.Tensor]
    depth_acts: list[torch.Tensor]


def actor_forward(feed_speed_layers: Layers, depth_layers: Layers, b: torch.Tensor,
                  depth_extra: torch.Tensor | None = None) -> ActorPass:
    """The dual-head actor (eq. 10): depth head h_p on p = ``b[:, N_OBS:]`` only, h_vn on all of ``b``.

    Parameters
    ----------
    feed_speed_layers, depth_layers : Layers
        The two heads' ``(weight.T, bias)`` (``linear_layers``).
    b : Tensor, shape (batch, 3 + K)
        Network inputs: standardised [dT_hat, F_rms, S_ent], then p.
    depth_extra : Tensor, shape (m, K), optional
        More depth-head inputs evaluated in the same pass (the update's one-hot regime vectors).

    Returns
    -------
    ActorPass
        ``action = [tanh h_vn(b), tanh h_p(p)]``, the one definition of the actor's output, used by
        ``DualHeadActor.forward`` (inference) and by ``IQLTrainer.step`` (training).
    """
    p = b[:, N_OBS:]
    vn_acts = mlp_forward(feed_speed_layers, b)
    d_acts, depth = depth_forward(depth_layers, p if depth_extra is None else torch.cat([p, depth_extra]))
    action = torch.cat([torch.tanh(vn_acts[-1]), depth[:len(b)].unsqueeze(-1)], dim=-1)
    return ActorPass(action, depth, vn_acts, d_acts)


class DualHeadActor(nn.Module):
    """Depth head h_p on p only, feed/speed head h_vn on the full belief b (eq. 10); tanh outputs.

    ``forward(b)``: (batch, 3 + K) -> (batch, 3) normalised [v_f, n, a_p] (``actor_forward``).
    """

    def __init__(self, n_clusters: int, hidden: tuple[int, ...]):
        super().__init__()
        self.n_clusters = n_clusters
        self.depth_head = mlp(n_clusters, hidden, 1)
        self.feed_speed_head = mlp(N_OBS + n_clusters, hidden, 2)

    def depth(self, p: torch.Tensor) -> torch.Tensor:
        """tanh(h_p(p)), (batch,)."""
        return depth_forward(linear_layers(self.depth_head), p)[1]

    def forward(self, b: torch.Tensor) -> torch.Tensor:
        return actor_forward(linear_layers(self.feed_speed_head), linear_layers(self.depth_head), b).action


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
    """The forward (``mlp_forward``) and backward passes of an ``MLP``, by hand.

    Holds the layers' parameters, the weights' transposes and the gradients, taken once: build it
    after the parameters have reached their final storage (``flatten_parameters``).
    """

    def __init__(self, net: nn.Sequential):
        self.layers = linear_layers(net)
        linears = [m for m in net if isinstance(m, nn.Linear)]
        self.weights = [m.weight for m in linears]
        self.grads = [(m.weight.grad, m.bias.grad) for m in linears]

    @torch.no_grad()
    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Inputs of every layer plus the output: [x, h1, ..., out] (``mlp_forward``)."""
        return mlp_forward(self.layers, x)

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
            grad_w, grad_b = self.grads[i]
            torch.mm(g.t(), acts[i], out=grad_w)
            torch.sum(g, 0, out=grad_b)
            if i:  # through the ReLU: its output acts[i] >= 0, so sign() is its derivative, 1 or 0
                g = torch.mm(g, self.weights[i]).mul_(acts[i].sign())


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
        flats = [flatten_parameters(list(net.parameters()))[0]
                 for net in (model.value, model.critics, model.actor)]
        self._critic_flat = flats[1]
        self._target_flat = flatten_parameters(list(model.critic_targets.parameters()))[0]
        self.opt = FlatAdam(list(zip(flats, (lr_v, lr_q, lr_pi))))
        self.value = MLPPass(model.value)
        self.critics = [MLPPass(q) for q in model.critics]
        self.targets = [MLPPass(q) for q in model.critic_targets]
        self.vn_head = MLPPass(model.actor.feed_speed_head)
        self.depth_head = MLPPass(model.actor.depth_head)
        self._eye = torch.eye(model.actor.n_clusters, device=self._critic_flat.device)

    @torch.no_grad()
    def step(self, b, a, r, b2, done) -> torch.Tensor:
        """One update on a batch; returns tensor [value_loss, critic_loss, actor_loss]."""
        ba = torch.cat([b, a], dim=-1)
        q_t = torch.minimum(*(t.forward(ba)[-1] for t in self.targets)).squeeze(-1)
        value_loss, critic_loss, diff = self._value_and_critic_grads(b, ba, r, b2, done, q_t)
        actor_loss = self._actor_grads(b, a, advantage_weights(diff, self.beta, self.w_max))
        self.opt.step()
        self._target_flat.lerp_(self._critic_flat, self.polyak)
        return torch.stack([value_loss, critic_loss, actor_loss])

    def _value_and_critic_grads(self, b, ba, r, b2, done, q_t):
        """Gradients of L_V and L_Q into the flat buffers; returns (L_V, L_Q, A = minQ_target - V)."""
        n = len(b)
        v_acts = self.value.forward(torch.cat([b, b2]))  # V(b) trains, V(b') is the target
        v, v2 = v_acts[-1].squeeze(-1).split(n)
        y = r + self.gamma * (1.0 - done) * v2
        diff = q_t - v
        value_loss = expectile_loss(diff, self.tau)
        self.value.backward(v_acts, -expectile_loss_grad(diff, self.tau).unsqueeze(-1))
        critic_loss = torch.zeros((), device=b.device)
        for q_net in self.critics:
            q_acts = q_net.forward(ba)
            err = q_acts[-1].squeeze(-1) - y
            critic_loss += err.square().mean()
            q_net.backward(q_acts, (err * (2.0 / n)).unsqueeze(-1))
        return value_loss, critic_loss, diff

    def _diversity(self, depth_per_cluster):
        """L_div and its gradient with respect to the one-hot regimes' depths (ordered or eq. 12)."""
        if self.depth_order is None:
            return (diversity_loss(depth_per_cluster, self.margin),
                    diversity_loss_grad(depth_per_cluster, self.margin))
        return (ordered_diversity_loss(depth_per_cluster, self.margin, self.depth_order),
                ordered_diversity_loss_grad(depth_per_cluster, self.margin, self.depth_order))

    def _actor_grads(self, b, a, w):
        """Gradient of L_pi into the actor's flat buffer, through the cached ``actor_forward`` pass; returns L_pi."""
        n = len(b)
        fwd = actor_forward(self.vn_head.layers, self.depth_head.layers, b, self._eye)
        pi, depth = fwd.action, fwd.depth
        div, g_div = self._diversity(depth[n:])
        actor_loss = awr_loss(pi, a, w) + self.lambda_ap * div
        g_pi = awr_loss_grad(pi, a, w)
        g_depth = torch.cat([g_pi[:, 2], self.lambda_ap * g_div])
        self.vn_head.backward(fwd.feed_speed_acts, g_pi[:, :2] * (1.0 - pi[:, :2].square()))
        self.depth_head.backward(fwd.depth_acts, (g_depth * (1.0 - depth.square())).unsqueeze(-1))
        return actor_loss
