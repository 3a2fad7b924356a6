"""IQL update throughput: this implementation vs d3rlpy 2.8.1 on the same transitions (prints; not a test).

Both run batch 256 with two hidden layers of 256 units for value, critics and actor, on the CPU with
the same thread count, and again on CUDA when PyTorch sees a GPU (the CUDA column says "no GPU"
otherwise). The machine's 256x256 float32 matmul rate is measured in the same run, and the update's
matmul FLOPs are counted from the layer shapes, to print the fraction of that limit.

    python bench/iql.py [--updates 200] [--rounds 5] [--threads 2] [--clusters 3] [--rows 20000]

Transitions are synthetic belief states (K regimes, 100-row episodes), the same arrays for both.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from training.policy.iql import N_OBS, DualHeadIQL, IQLTrainer

B, HID = 256, 256


def synthetic(n: int, k: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    o = rng.standard_normal((n, N_OBS)).astype(np.float32)
    logits = rng.standard_normal((n, k))
    p = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    b = np.concatenate([o, p], 1).astype(np.float32)
    a = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
    r = (o[:, 0] - np.abs(a).sum(1)).astype(np.float32)
    done = np.zeros(n, np.float32)
    done[99::100] = 1.0
    return b, a, r, done



def layer_flops(shapes, batch, backward, members=1):
    """Matmul FLOPs of an MLP: forward 2*B*i*o per layer; backward adds dW and dX (no dX for layer 0)."""
    total = 0
    for li, (i, o) in enumerate(shapes):
        f = 2 * batch * i * o
        total += f
        if backward:
            total += f + (f if li > 0 else 0)
    return members * total


def our_update_flops(k: int) -> int:
    d_b = N_OBS + k
    q = [(d_b + 3, HID), (HID, HID), (HID, 1)]
    v = [(d_b, HID), (HID, HID), (HID, 1)]
    dep = [(k, HID), (HID, HID), (HID, 1)]
    vn = [(d_b, HID), (HID, HID), (HID, 2)]
    return (layer_flops(q, B, False, 2) + layer_flops(v, B, False) + layer_flops(v, B, True)
            + layer_flops(q, B, True, 2) + layer_flops(dep, B, True) + layer_flops(dep, k, True)
            + layer_flops(vn, B, True))


def d3rlpy_update_flops(k: int) -> int:
    d_b = N_OBS + k
    q = [(d_b + 3, HID), (HID, HID), (HID, 1)]
    v = [(d_b, HID), (HID, HID), (HID, 1)]
    pi = [(d_b, HID), (HID, HID), (HID, 3)]
    return (layer_flops(q, B, False, 2) + layer_flops(v, B, False) + layer_flops(v, B, True)
            + layer_flops(q, B, True, 2) + layer_flops(pi, B, True))


def matmul_gflops(seconds: float = 1.0) -> float:
    x, w = torch.randn(256, 256), torch.randn(256, 256)
    for _ in range(50):
        torch.mm(x, w)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(100):
            torch.mm(x, w)
        n += 100
    return n * 2 * 256**3 / (time.perf_counter() - t0) / 1e9


def ours_runner(data, k: int, device: str = "cpu"):
    """Build this implementation's trainer on ``device``; return ``run(n)`` -> seconds for n updates
    (minibatch indices drawn on the CPU and moved, as ``training.policy.train`` does)."""
    b, a, r, done = (torch.from_numpy(x).to(device) for x in data)
    idx = torch.arange(len(b), device=device)
    nxt = torch.where(done > 0, idx, torch.clamp(idx + 1, max=len(b) - 1))
    torch.manual_seed(0)
    tr = IQLTrainer(DualHeadIQL(k, (HID, HID)).to(device))
    gen = torch.Generator().manual_seed(0)

    def run(n: int) -> float:
        t0 = time.perf_counter()
        acc = torch.zeros(3, device=device)
        for _ in range(n):
            i = torch.randint(len(b), (B,), generator=gen).to(device)
            acc += tr.step(b[i], a[i], r[i], b[nxt[i]], done[i])
        acc.tolist()  # waits for the device
        return time.perf_counter() - t0

    return run


def d3rlpy_runner(data, device: str = "cpu"):
    """Build d3rlpy's IQL on the same transitions; return ``run(n)`` -> seconds for n updates."""
    import d3rlpy
    from d3rlpy.models.encoders import VectorEncoderFactory

    b, a, r, done = data
    ds = d3rlpy.dataset.MDPDataset(observations=b, actions=a, rewards=r[:, None], terminals=done[:, None])
    enc = VectorEncoderFactory(hidden_units=[HID, HID])
    algo = d3rlpy.algos.IQLConfig(batch_size=B, actor_encoder_factory=enc, critic_encoder_factory=enc,
                                  value_encoder_factory=enc).create(device=f"{device}:0")
    algo.build_with_dataset(ds)

    def run(n: int) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            algo.update(ds.sample_transition_batch(B))
        return time.perf_counter() - t0

    return run


def rates_per_device(data, k: int, args, device: str) -> dict[str, list[float]]:
    """Updates/s per round for each implementation on ``device``, the two alternated within a round."""
    runners = {"ours": ours_runner(data, k, device)}
    try:
        runners["d3rlpy"] = d3rlpy_runner(data, device)
    except ImportError:
        print("d3rlpy not installed: pip install -c constraints.txt d3rlpy==2.8.1 (extra 'bench')")
    for run in runners.values():
        run(30)  # warm-up
    rates = {name: [] for name in runners}
    for _ in range(args.rounds):  # alternate the two, so a slow spell of the machine hits both
        for name, run in runners.items():
            rates[name].append(args.updates / run(args.updates))
    return rates


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=200, help="timed updates per round and implementation")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--clusters", type=int, default=3)
    ap.add_argument("--rows", type=int, default=20000)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    k = args.clusters
    data = synthetic(args.rows, k)
    gf = matmul_gflops()
    cuda = torch.cuda.is_available()
    per_device = {"cpu": rates_per_device(data, k, args, "cpu")}
    if cuda:
        per_device["cuda"] = rates_per_device(data, k, args, "cuda")
    med = {d: {name: float(np.median(v)) for name, v in r.items()} for d, r in per_device.items()}
    rates = per_device["cpu"]
    ours, theirs = med["cpu"]["ours"], med["cpu"].get("d3rlpy", float("nan"))
    pair_ratios = [o / t for o, t in zip(rates["ours"], rates.get("d3rlpy", []))]
    f_ours, f_d3 = our_update_flops(k), d3rlpy_update_flops(k)
    print(f"threads {args.threads}, batch {B}, hidden {HID}x{HID}, {args.rounds} rounds of "
          f"{args.updates} timed updates each, medians")
    print(f"256x256 float32 matmul (CPU): {gf:.1f} GFLOP/s")
    print(f"this IQL  : {ours:8.1f} updates/s  {f_ours / 1e6:6.1f} MFLOP/update  "
          f"{ours * f_ours / 1e9:6.1f} GFLOP/s = {ours * f_ours / 1e9 / gf:5.1%} of matmul limit")
    print(f"d3rlpy IQL: {theirs:8.1f} updates/s  {f_d3 / 1e6:6.1f} MFLOP/update  "
          f"{theirs * f_d3 / 1e9:6.1f} GFLOP/s = {theirs * f_d3 / 1e9 / gf:5.1%} of matmul limit")
    print(f"speed-up (updates/s): {ours / theirs:.2f}x  (target >= 2x); per round: "
          + ", ".join(f"{x:.2f}x" for x in pair_ratios))
    gpu = torch.cuda.get_device_name(0) if cuda else None
    print(f"\n| IQL updates/s (batch {B}) | CPU ({args.threads} threads) | CUDA{f' ({gpu})' if gpu else ''} |")
    print("|---|---|---|")
    for name, label in (("ours", "this dual-head IQL"), ("d3rlpy", "d3rlpy 2.8.1 IQL")):
        if name in med["cpu"]:
            g = f"{med['cuda'][name]:.1f}" if cuda and name in med["cuda"] else "no GPU"
            print(f"| {label} | {med['cpu'][name]:.1f} | {g} |")


if __name__ == "__main__":
    main()
