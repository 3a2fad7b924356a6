"""Observer training time: one epoch of the CNN-LSTM fit on the CPU and on CUDA (prints; not a test).

The network is the one ``train observer`` builds with its default config (32 conv channels, kernel 3,
dilations 1 and 2, a 2-layer LSTM of 64, H = 40 rows); the epoch is ``training.observer.train``'s own
minibatch loop (batch 256, AdamW, gradient clipping) over synthetic standardised windows. The CUDA
column says "no GPU" where PyTorch sees none.

    python bench/observer_train.py [--windows 20000] [--inputs 6] [--epochs 3] [--threads 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from training.observer.infer import build_net
from training.observer.train import ObserverConfig, _Split, _train_epoch


def synthetic_split(n: int, history: int, inputs: int, seed: int = 0) -> _Split:
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, history, inputs)).astype(np.float32)
    y = (x[:, -10:, 0].mean(1) + 0.1 * rng.standard_normal(n)).astype(np.float32)
    return _Split(x, y, np.ones(n, bool), y.astype(np.float64), np.zeros(n, object), np.arange(n))


def seconds_per_epoch(split: _Split, cfg: ObserverConfig, device: str, epochs: int) -> list[float]:
    torch.manual_seed(0)
    net = build_net(dataclasses.asdict(cfg), split.x.shape[2]).to(device)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    order = np.random.default_rng(0).permutation(len(split.y))
    _train_epoch(net, opt, split, order[:2048], cfg.batch_size)  # warm-up (kernels, allocator)
    times = []
    for _ in range(epochs):
        t0 = time.perf_counter()
        _train_epoch(net, opt, split, order, cfg.batch_size)  # returns a float: the device has finished
        times.append(time.perf_counter() - t0)
    return times


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=20000, help="training windows per epoch")
    ap.add_argument("--inputs", type=int, default=6, help="input columns (the 'both' modality has 6)")
    ap.add_argument("--epochs", type=int, default=3, help="timed epochs per device")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = ObserverConfig(dataset="", out="")
    split = synthetic_split(args.windows, cfg.history, args.inputs)
    cols = {"cpu": float(np.median(seconds_per_epoch(split, cfg, "cpu", args.epochs)))}
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    if gpu:
        cols["cuda"] = float(np.median(seconds_per_epoch(split, cfg, "cuda", args.epochs)))
    print(f"{args.windows} windows of {cfg.history} x {args.inputs}, batch {cfg.batch_size}, "
          f"median of {args.epochs} epochs")
    print(f"\n| observer epoch | CPU ({args.threads} threads) | CUDA{f' ({gpu})' if gpu else ''} |")
    print("|---|---|---|")
    c = cols.get("cuda")
    print(f"| seconds per epoch | {cols['cpu']:.2f} | {f'{c:.3f}' if c else 'no GPU'} |")
    print(f"| windows per second | {args.windows / cols['cpu']:.0f} | {f'{args.windows / c:.0f}' if c else 'no GPU'} |")
    if c:
        print(f"| CUDA speed-up | | {cols['cpu'] / c:.1f}x |")


if __name__ == "__main__":
    main()
