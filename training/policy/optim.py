"""Flat parameter buffers and an Adam step over them (one fused kernel call per learning rate).

A network's parameters are moved into views of one contiguous tensor, and their gradients into
views of a second one, so that the optimiser, the gradient reset and the Polyak average each touch
one tensor instead of one per layer.
"""

from __future__ import annotations

import torch
from torch import nn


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

    Each learning rate gets one ``torch.optim.Adam(..., fused=True)`` over its buffers, so a step is
    one fused CPU kernel call per learning rate. (The functional form ``torch.optim.adam.adam`` skips
    the optimiser object's per-step bookkeeping and is about 3 % faster per IQL update on two cores,
    but ``torch.optim`` does not export it; the public class is used.)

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
        self.optimisers = [torch.optim.Adam(flats, lr=lr, betas=betas, eps=eps, fused=True)
                           for lr, flats in by_lr.items()]

    def step(self) -> None:
        """One Adam update of every buffer from its ``.grad`` (the step counts advance by one)."""
        for opt in self.optimisers:
            opt.step()
