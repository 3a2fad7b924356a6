"""Seeded k-means with k-means++ seeding (numpy), for the implicit cutting-state pseudo-labels."""

from __future__ import annotations

import numpy as np


def _sq_dist(x: np.ndarray, c: np.ndarray) -> np.ndarray:
    return ((x[:, None, :] - c[None, :, :]) ** 2).sum(-1)


def kmeans_plus_plus(x: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding: first centre uniform, each next one drawn with probability ~ D(x)^2.

    Parameters
    ----------
    x : ndarray, shape (n, d)
    k : int
        Number of centres, 1 <= k <= n.
    rng : numpy Generator

    Returns
    -------
    ndarray, shape (k, d)
    """
    centres = [x[rng.integers(len(x))]]
    d2 = _sq_dist(x, np.asarray(centres)).min(1)
    for _ in range(1, k):
        total = d2.sum()
        idx = rng.integers(len(x)) if total <= 0 else rng.choice(len(x), p=d2 / total)
        centres.append(x[idx])
        d2 = np.minimum(d2, _sq_dist(x, x[idx][None]).ravel())
    return np.asarray(centres)


def kmeans(x: np.ndarray, k: int, seed: int = 0, n_init: int = 4, max_iter: int = 100,
           tol: float = 1e-8) -> tuple[np.ndarray, np.ndarray, float]:
    """Lloyd's k-means from k-means++ starts; keep the run with least inertia.

    Clusters are relabelled in ascending order of their centre's first coordinate, so that the
    labels do not depend on the draw (for [F_rms, S_ent], cluster 0 is the lowest force).

    Parameters
    ----------
    x : ndarray, shape (n, d)
        Points (standardised features).
    k : int
        Number of clusters.
    seed : int
    n_init : int
        Restarts.

    Returns
    -------
    centres : ndarray, shape (k, d)
    labels : ndarray of int, shape (n,)
    inertia : float
        Sum of squared distances to the assigned centre.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"x must be 2-D (n, d), got shape {x.shape}")
    if not 1 <= k <= len(x):
        raise ValueError(f"k must be in 1..{len(x)}, got {k}")
    if n_init < 1:
        raise ValueError(f"n_init must be >= 1, got {n_init}")
    rng = np.random.default_rng(seed)
    best = None
    for _ in range(n_init):
        c = kmeans_plus_plus(x, k, rng)
        for _ in range(max_iter):
            labels = _sq_dist(x, c).argmin(1)
            new = np.array([x[labels == j].mean(0) if np.any(labels == j) else c[j] for j in range(k)])
            shift = float(((new - c) ** 2).sum())
            c = new
            if shift <= tol:
                break
        labels = _sq_dist(x, c).argmin(1)
        inertia = float(((x - c[labels]) ** 2).sum())
        if best is None or inertia < best[2]:
            best = (c, labels, inertia)
    c, labels, inertia = best
    order = np.argsort(c[:, 0], kind="stable")
    remap = np.empty(k, dtype=np.int64)
    remap[order] = np.arange(k)
    return c[order], remap[labels], inertia
