"""The CNN-LSTM temperature observer of paper sec. IV-A (eqs. 5-7).

Input ``(batch, H, n_inputs)`` normalised descriptor sequences, output ``(batch, H)`` normalised
temperature rise at every step; every step depends only on its own and earlier steps.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class CausalConvBlock(nn.Module):
    """Conv1D -> LayerNorm over channels -> GELU -> Dropout (eq. 5), strictly left-padded.

    Parameters
    ----------
    c_in, c_out : int
        Channels in and out.
    kernel_size : int
        Taps of the convolution.
    dilation : int
        Dilation; the left pad is ``(kernel_size - 1) * dilation`` so output ``t`` sees inputs
        ``t - (kernel_size - 1) * dilation .. t`` only.
    dropout : float
        Dropout probability.
    """

    def __init__(self, c_in: int, c_out: int, kernel_size: int, dilation: int, dropout: float):
        super().__init__()
        if kernel_size < 1 or dilation < 1:
            raise ValueError("kernel_size and dilation must be >= 1")
        self.left_pad = (kernel_size - 1) * dilation
        self.conv = nn.Conv1d(c_in, c_out, kernel_size, dilation=dilation)
        self.norm = nn.LayerNorm(c_out)
        self.drop = nn.Dropout(dropout)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        """``h`` (batch, channels, time) -> (batch, c_out, time)."""
        y = self.conv(F.pad(h, (self.left_pad, 0)))
        y = self.norm(y.transpose(1, 2)).transpose(1, 2)
        return self.drop(F.gelu(y))


class GatedResidualFusion(nn.Module):
    """G = sigmoid(W_g [H_c; R] + b_g), Z = G * H_c + (1 - G) * R (eqs. 6-7), per time step.

    ``R`` is a linear projection of the block input to the conv width.
    """

    def __init__(self, c_in: int, c_hidden: int):
        super().__init__()
        self.residual = nn.Linear(c_in, c_hidden)
        self.gate = nn.Linear(2 * c_hidden, c_hidden)

    def forward(self, x: torch.Tensor, hc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x`` (batch, time, c_in), ``hc`` (batch, time, c_hidden) -> (Z, G), both (batch, time, c_hidden)."""
        r = self.residual(x)
        g = torch.sigmoid(self.gate(torch.cat([hc, r], dim=-1)))
        return g * hc + (1.0 - g) * r, g


class ObserverNet(nn.Module):
    """Causal conv blocks (dilations as given), gated residual fusion, 2-layer LSTM, linear head."""

    def __init__(self, n_inputs: int, conv_channels: int = 32, kernel_size: int = 3,
                 dilations: tuple[int, ...] = (1, 2), lstm_hidden: int = 64, lstm_layers: int = 2,
                 dropout: float = 0.1):
        super().__init__()
        if n_inputs < 1:
            raise ValueError(f"n_inputs must be >= 1, got {n_inputs}")
        blocks, c = [], n_inputs
        for d in dilations:
            blocks.append(CausalConvBlock(c, conv_channels, kernel_size, d, dropout))
            c = conv_channels
        self.blocks = nn.Sequential(*blocks)
        self.fusion = GatedResidualFusion(n_inputs, conv_channels)
        self.lstm = nn.LSTM(conv_channels, lstm_hidden, num_layers=lstm_layers, batch_first=True,
                            dropout=dropout if lstm_layers > 1 else 0.0)
        self.head = nn.Linear(lstm_hidden, 1)

    def forward(self, x: torch.Tensor, return_gate: bool = False):
        """``x`` (batch, time, n_inputs) -> dT (batch, time) [normalised]; with the gate if asked."""
        if x.ndim != 3:
            raise ValueError(f"x must be (batch, time, n_inputs), got {tuple(x.shape)}")
        hc = self.blocks(x.transpose(1, 2)).transpose(1, 2)
        z, g = self.fusion(x, hc)
        out, _ = self.lstm(z)
        y = self.head(out).squeeze(-1)
        return (y, g) if return_gate else y
