"""The implicit state classifier C_phi: an MLP from standardised [F_rms, S_ent] to K regime probabilities."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from training.policy.iql import mlp


class RegimeClassifier(nn.Module):
    """MLP ``(batch, 2)`` standardised [F_rms, S_ent] -> logits ``(batch, K)``."""

    def __init__(self, n_clusters: int, hidden: int = 32):
        super().__init__()
        if n_clusters < 2:
            raise ValueError(f"n_clusters must be >= 2, got {n_clusters}")
        self.net = mlp(2, (hidden, hidden), n_clusters)

    def forward(self, oc: torch.Tensor) -> torch.Tensor:
        return self.net(oc)

    def probabilities(self, oc: torch.Tensor) -> torch.Tensor:
        """Softmax probabilities ``p`` (batch, K)."""
        return torch.softmax(self(oc), dim=-1)


def fit_classifier(clf: RegimeClassifier, oc: np.ndarray, labels: np.ndarray, seed: int = 0, epochs: int = 60,
                   lr: float = 1e-2, batch: int = 512) -> float:
    """Fit ``clf`` (its initial weights as given) on k-means pseudo-labels, then freeze it.

    Parameters
    ----------
    clf : RegimeClassifier
        Trained in place; left in eval mode with ``requires_grad`` off.
    oc : ndarray, shape (n, 2)
        Standardised [F_rms, S_ent].
    labels : ndarray of int, shape (n,)
        Pseudo-labels in 0..K-1.
    seed : int
        Seeds the generator of the minibatch order (its own, not PyTorch's global one).
    epochs, lr, batch
        Passes over the data, Adam's learning rate, minibatch rows.

    Returns
    -------
    float
        Agreement with the pseudo-labels on the training points.
    """
    if oc.ndim != 2 or oc.shape[1] != 2:
        raise ValueError(f"oc must have shape (n, 2), got {oc.shape}")
    if labels.shape != (len(oc),):
        raise ValueError(f"labels must have shape ({len(oc)},), got {labels.shape}")
    opt = torch.optim.Adam(clf.parameters(), lr=lr)
    x = torch.as_tensor(oc, dtype=torch.float32)
    y = torch.as_tensor(labels, dtype=torch.long)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        perm = torch.randperm(len(x), generator=gen)
        for i in range(0, len(x), batch):
            j = perm[i:i + batch]
            loss = nn.functional.cross_entropy(clf(x[j]), y[j])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    clf.eval()
    for p in clf.parameters():
        p.requires_grad_(False)
    with torch.inference_mode():
        return float((clf(x).argmax(-1) == y).float().mean())
