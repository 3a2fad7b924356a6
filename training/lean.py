"""Lean NumPy inference of the trained networks, one input at a time, for the runtime's decision tick.

The decision tick evaluates three small networks once per 100 ms, between bursts of other work (the
twin's plant on the virtual clock, device I/O and sleeping on a rig). PyTorch's per-operator path is
long, and it runs cold there: on the twin's rib trial (2 cores) the observer took p50 2.2 ms, p99 4.0 ms
inside the loop against 0.7 ms called back to back. These NumPy passes compute the same float32
arithmetic with a short code path: p50 1.5 ms, p99 2.2 ms for the observer in the same loop.

The PyTorch modules stay the reference: each lean pass is built from the module's weights when the
bundle is loaded and checked against it on probe inputs, so a mismatch fails the load, never a trial.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.special import erf
from torch import nn

CHECK_ATOL = 1e-4  # float32 passes in another operation order agree to about 1e-6 on these networks


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy().astype(np.float32)


class LeanMLP:
    """A ``nn.Sequential`` of ``nn.Linear`` layers with ReLU between them, as NumPy matrix products.

    Parameters
    ----------
    seq : nn.Sequential
        Linear and ReLU layers only (the project's ``mlp`` and the regime classifier).
    """

    def __init__(self, seq: nn.Sequential) -> None:
        self.layers: list[tuple[np.ndarray, np.ndarray]] = []
        for m in seq:
            if isinstance(m, nn.Linear):
                self.layers.append((np.ascontiguousarray(_np(m.weight).T), _np(m.bias)))
            elif not isinstance(m, nn.ReLU):
                raise TypeError(f"LeanMLP takes Linear and ReLU layers, got {type(m).__name__}")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``x`` (..., d_in) -> (..., d_out), float32."""
        h = np.asarray(x, dtype=np.float32)
        last = len(self.layers) - 1
        for i, (w, b) in enumerate(self.layers):
            h = h @ w + b
            if i < last:
                np.maximum(h, 0.0, out=h)
        return h


class LeanDualHeadActor:
    """The dual-head actor (``training.policy.iql.actor_forward``): tanh of [h_vn(z), h_p(p)].

    Parameters
    ----------
    actor : training.policy.iql.DualHeadActor
        Its ``feed_speed_head`` and ``depth_head`` become ``LeanMLP`` passes; the depth head reads p,
        the last K values of the input.
    """

    def __init__(self, actor: nn.Module) -> None:
        self.feed_speed = LeanMLP(actor.feed_speed_head)
        self.depth = LeanMLP(actor.depth_head)
        self.n_clusters = int(actor.n_clusters)

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """Network inputs ``z`` (n, 3 + K) float32 -> normalised actions (n, 3) [v_f, n, a_p]."""
        return np.tanh(np.concatenate([self.feed_speed(z), self.depth(z[:, -self.n_clusters:])], -1))


class LeanObserverNet:
    """The observer's CNN-LSTM (``training.observer.model.ObserverNet``) for the last step of one window.

    The LSTM gates are reordered to (i, f, o, g) and the sigmoid gates' weights halved, so one ``tanh``
    per step gives all four gates: sigmoid(x) = (1 + tanh(x / 2)) / 2.
    """

    def __init__(self, net: nn.Module) -> None:
        self.blocks = []
        for blk in net.blocks:
            conv, norm = blk.conv, blk.norm
            self.blocks.append((_np(conv.weight), _np(conv.bias), int(conv.dilation[0]), _np(norm.weight),
                                _np(norm.bias), float(norm.eps)))
        self.res_w, self.res_b = np.ascontiguousarray(_np(net.fusion.residual.weight).T), _np(net.fusion.residual.bias)
        self.gate_w, self.gate_b = np.ascontiguousarray(_np(net.fusion.gate.weight).T), _np(net.fusion.gate.bias)
        h = int(net.lstm.hidden_size)
        order = np.r_[0:h, h:2 * h, 3 * h:4 * h, 2 * h:3 * h]  # torch (i, f, g, o) -> (i, f, o, g)
        scale = np.r_[np.full(3 * h, 0.5), np.ones(h)].astype(np.float32)
        self.lstm = []
        for k in range(int(net.lstm.num_layers)):
            w_ih = _np(getattr(net.lstm, f"weight_ih_l{k}"))[order] * scale[:, None]
            w_hh = _np(getattr(net.lstm, f"weight_hh_l{k}"))[order] * scale[:, None]
            b = (_np(getattr(net.lstm, f"bias_ih_l{k}")) + _np(getattr(net.lstm, f"bias_hh_l{k}")))[order] * scale
            self.lstm.append((np.ascontiguousarray(w_ih.T), np.ascontiguousarray(w_hh.T), b))
        self.hidden = h
        self.head_w, self.head_b = _np(net.head.weight)[0], float(_np(net.head.bias)[0])

    def __call__(self, window: np.ndarray) -> float:
        """Standardised window (H, n_inputs) float32 -> the network's output at its last step."""
        x = np.asarray(window, dtype=np.float32)
        h = x
        for w, b, d, g, beta, eps in self.blocks:
            n_t, k = len(h), w.shape[2]
            pad = (k - 1) * d
            hp = np.concatenate([np.zeros((pad, h.shape[1]), np.float32), h])
            y = hp[0:n_t] @ w[:, :, 0].T + b
            for j in range(1, k):
                y += hp[j * d:j * d + n_t] @ w[:, :, j].T
            y -= y.mean(-1, keepdims=True)
            y /= np.sqrt((y * y).mean(-1, keepdims=True) + eps)
            y = y * g + beta
            h = (0.5 * y * (1.0 + erf(y * np.float32(1.0 / math.sqrt(2.0))))).astype(np.float32)
        r = x @ self.res_w + self.res_b
        gate = np.tanh((np.concatenate([h, r], -1) @ self.gate_w + self.gate_b) * 0.5) * 0.5 + 0.5  # sigmoid
        z = gate * h + (1.0 - gate) * r
        n_h = self.hidden
        for w_ih, w_hh, b in self.lstm:
            xi = z @ w_ih + b
            hs = np.zeros(n_h, np.float32)
            cs = np.zeros(n_h, np.float32)
            out = np.empty((len(z), n_h), np.float32)
            for t in range(len(z)):
                a = np.tanh(xi[t] + hs @ w_hh)
                ifo = a[:3 * n_h] * 0.5 + 0.5
                cs = ifo[n_h:2 * n_h] * cs + ifo[:n_h] * a[3 * n_h:]
                hs = ifo[2 * n_h:] * np.tanh(cs)
                out[t] = hs
            z = out
        return float(z[-1] @ self.head_w + self.head_b)


def check_close(name: str, lean: np.ndarray, reference: torch.Tensor, atol: float = CHECK_ATOL) -> None:
    """Raise ``ValueError`` when a lean pass and its PyTorch reference disagree by more than ``atol``."""
    err = float(np.max(np.abs(np.asarray(lean, dtype=np.float64) - reference.detach().double().numpy())))
    if not err <= atol:
        raise ValueError(f"lean {name} pass differs from the PyTorch network by {err:.2e} (> {atol:g})")


__all__ = ["CHECK_ATOL", "LeanDualHeadActor", "LeanMLP", "LeanObserverNet", "check_close"]
