"""Flat parameter buffers and an Adam step over them (one fused kernel call per buffer).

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
    second, so writing either buffer writes the parameters (and the other way round).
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
    return flat, grad


class FlatAdam:
    """Adam (Kingma & Ba 2015, bias-corrected, no weight decay) over flat (value, grad) buffers.

    ``groups`` is a list of ``(flat, grad, lr)``. ``step()`` reads the gradients as they are (the
    caller overwrites them each update). It uses ATen's fused CPU Adam kernel where this torch has
    it, else the same arithmetic with ``torch._foreach`` ops; both match ``torch.optim.Adam``.
    """

    def __init__(self, groups: list[tuple[torch.Tensor, torch.Tensor, float]], *, betas=(0.9, 0.999),
                 eps: float = 1e-8):
        if not groups:
            raise ValueError("no parameter groups")
        for _, _, lr in groups:
            if not lr > 0:
                raise ValueError(f"learning rate must be > 0, got {lr}")
        self.groups = groups
        self.beta1, self.beta2 = betas
        self.eps = eps
        self.m = [torch.zeros_like(p) for p, _, _ in groups]
        self.v = [torch.zeros_like(p) for p, _, _ in groups]
        self.steps = [torch.zeros(()) for _ in groups]
        self._fused = hasattr(torch, "_fused_adam_")

    def step(self) -> None:
        torch._foreach_add_(self.steps, 1.0)
        for (p, g, lr), m, v, t in zip(self.groups, self.m, self.v, self.steps):
            if self._fused:
                torch._fused_adam_([p], [g], [m], [v], [], [t], lr=lr, beta1=self.beta1,
                                   beta2=self.beta2, weight_decay=0.0, eps=self.eps, amsgrad=False,
                                   maximize=False)
            else:
                self._reference(p, g, lr, m, v, float(t))

    def _reference(self, p, g, lr, m, v, t: float) -> None:
        m.lerp_(g, 1.0 - self.beta1)
        v.mul_(self.beta2).addcmul_(g, g, value=1.0 - self.beta2)
        denom = (v / (1.0 - self.beta2 ** t)).sqrt_().add_(self.eps)
        p.addcdiv_(m, denom, value=-lr / (1.0 - self.beta1 ** t))
