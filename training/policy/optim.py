"""Flat parameter buffers and an Adam step over them (one fused kernel call per learning rate).

A network's parameters are moved into views of one contiguous tensor, and their gradients into
views of a second one, so that the optimiser, the gradient reset and the Polyak average each touch
one tensor instead of one per layer.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.optim.adam import adam


def flatten_parameters(params: list[nn.Parameter]) -> tuple[torch.Tensor, torch.Tensor]:
    """Move ``params`` (values) and their ``.grad`` (zeros) into two contiguous buffers; return both.

    After the call every parameter is a view of the first buffer and its gradient a view of the
    second, so writing either buffer writes the parameters (and the other way round). The second
    buffer is also the first one's ``.grad``, so an optimiser can be handed the flat buffer.
    """
    if not params:
        raise ValueError("no parameters to flatten")
    flat = torch.cat([p.detach().reshape(-1) for p in params])
    grad = torch.zeros_like(flat)
    at = 0
    for p in params:
        n = p.numel()
        p.data = flat[at:at + n].view_as(p)
        p.grad = grad[at:at + n].view_as(p)
        at += n
    flat.grad = grad
    return flat, grad


class FlatAdam:
    """Adam (Kingma & Ba 2015, bias-corrected, no weight decay) over flat buffers.

    Each ``step()`` calls ``torch.optim.adam.adam``, the public functional form of ``torch.optim.Adam``,
    with its fused CPU kernel: the same update as ``torch.optim.Adam(..., fused=True)`` without the
    optimiser object's per-step bookkeeping (about 3 % of an IQL update on two cores).

    Parameters
    ----------
    groups : list of (flat, lr)
        Buffers from ``flatten_parameters`` (their ``.grad`` is the gradient buffer, which the caller
        overwrites each update) and their learning rates (> 0). Buffers that share a learning rate are
        updated by one kernel call.
    betas, eps
        Adam's moment decays and denominator offset.
    """

    def __init__(self, groups: list[tuple[torch.Tensor, float]], *, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8):
        if not groups:
            raise ValueError("no parameter groups")
        by_lr: dict[float, list[torch.Tensor]] = {}
        for flat, lr in groups:
            if not lr > 0:
                raise ValueError(f"learning rate must be > 0, got {lr}")
            if flat.grad is None:
                raise ValueError("a flat buffer has no .grad; build it with flatten_parameters")
            by_lr.setdefault(float(lr), []).append(flat)
        self.beta1, self.beta2 = betas
        self.eps = eps
        # per learning rate: the buffers, their gradients, first and second moments, step counts
        self.groups = [(lr, flats, [f.grad for f in flats], [torch.zeros_like(f) for f in flats],
                        [torch.zeros_like(f) for f in flats], [torch.zeros(()) for _ in flats])
                       for lr, flats in by_lr.items()]

    def step(self) -> None:
        """One Adam update of every buffer from its ``.grad`` (the step counts advance by one)."""
        for lr, flats, grads, exp_avgs, exp_avg_sqs, steps in self.groups:
            adam(flats, grads, exp_avgs, exp_avg_sqs, [], steps, fused=True, amsgrad=False, beta1=self.beta1,
                 beta2=self.beta2, lr=lr, weight_decay=0.0, eps=self.eps, maximize=False)
