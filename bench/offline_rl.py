"""Offline-RL baselines on one Minari dataset of rib line cuts, evaluated on unseen ribs (prints; not a test).

Trained on the same dataset (``features export --format minari``) with the same number of updates:

* this suite's classifier-guided dual-head IQL (``train policy`` reading the Minari dataset);
* d3rlpy 2.8.1's IQL, CQL and TD3+BC (256x256 MLPs, batch 256, observations standardised, actions
  scaled to the rig's limits, rewards times the suite's ``reward_scale``);
* behaviour cloning (d3rlpy's deterministic BC).

Each policy then drives ``rlmacro/RibLine-v0`` once on each of ``--ribs`` rib ids that appear in no
campaign, dataset or test (``rib-bench-000`` ...), with the same twin seed per rib for every policy. The
environment's observation is the belief vector [dT_hat, F_rms, S_ent, p_1..p_K] (the suite's observer and
classifier, as in the dataset), so every policy sees the same inputs. Per policy: return (eq. 9 summed),
max F_rms [N], max true dT [C] (the twin's, not the observer's), summed safety cost, completed cuts, and
paired comparisons against this suite's IQL over ribs (Wilcoxon signed-rank; ribs are the unit).

    python bench/offline_rl.py --dataset data/demo/dataset --observer data/demo/models/observer \\
        [--steps 3000] [--ribs 8] [--out /tmp/offline_rl] [--write docs/benchmark.md]

Needs the ``bench`` extra (``pip install -c constraints.txt -e '.[bench]'``: d3rlpy pins Gymnasium 1.0,
so use a virtual environment of its own). The dataset and observer come from ``macro demo``.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import json
import sys
import time
from pathlib import Path

import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [str(_ROOT)] + [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

METRICS = (("return", "higher"), ("max_f_rms_n", "lower"), ("max_dT_true_c", "lower"), ("cost", "lower"))
HIDDEN = [256, 256]
BATCH = 256


# ------------------------------------------------------------------------------------------ training
def d3rlpy_policies(data, low, high, reward_scale: float, gamma: float, steps: int, seed: int) -> dict:
    """d3rlpy's IQL, CQL, TD3+BC and BC fitted on ``data`` (``training.minari_io.Transitions``); each
    returned as (``obs (3,) -> action (3,)`` [physical units], training seconds)."""
    import d3rlpy
    from d3rlpy.models.encoders import VectorEncoderFactory
    from d3rlpy.preprocessing import MinMaxActionScaler, MultiplyRewardScaler, StandardObservationScaler

    ds = d3rlpy.dataset.MDPDataset(observations=data.obs, actions=data.actions,
                                   rewards=data.rewards.astype(np.float32)[:, None],
                                   terminals=data.terminals.astype(np.float32)[:, None],
                                   timeouts=_episode_ends(data).astype(np.float32)[:, None])
    enc = VectorEncoderFactory(hidden_units=HIDDEN)
    common = {"batch_size": BATCH, "gamma": gamma, "observation_scaler": StandardObservationScaler(),
              "action_scaler": MinMaxActionScaler(minimum=np.asarray(low), maximum=np.asarray(high))}
    rl = {**common, "reward_scaler": MultiplyRewardScaler(reward_scale)}
    configs = {
        "d3rlpy IQL": d3rlpy.algos.IQLConfig(**rl, actor_encoder_factory=enc, critic_encoder_factory=enc,
                                             value_encoder_factory=enc, expectile=0.7),
        "d3rlpy CQL": d3rlpy.algos.CQLConfig(**rl, actor_encoder_factory=enc, critic_encoder_factory=enc),
        "d3rlpy TD3+BC": d3rlpy.algos.TD3PlusBCConfig(**rl, actor_encoder_factory=enc, critic_encoder_factory=enc),
        "BC (d3rlpy)": d3rlpy.algos.BCConfig(**common, encoder_factory=enc),
    }
    out = {}
    for name, cfg in configs.items():
        d3rlpy.seed(seed)
        algo = cfg.create(device="cpu:0")
        t0 = time.perf_counter()
        algo.fit(ds, n_steps=steps, n_steps_per_epoch=steps, show_progress=False, save_interval=10 ** 9,
                 logger_adapter=d3rlpy.logging.NoopAdapterFactory())
        took = time.perf_counter() - t0
        out[name] = (lambda obs, _a=algo: _a.predict(np.asarray(obs, np.float32)[None])[0], took)
        print(f"  trained {name}: {took:.0f} s", flush=True)
    return out


def _episode_ends(data) -> np.ndarray:
    """True at each Minari episode's last transition that is not a termination (d3rlpy's timeouts)."""
    last = np.r_[data.episode[1:] != data.episode[:-1], True]
    return last & ~data.terminals


def our_policy(minari_path: str, observer: str, out: Path, steps: int, seed: int):
    """This suite's dual-head IQL trained by ``train policy`` on the Minari dataset."""
    from training.policy.infer import load_policy
    from training.policy.train import PolicyConfig, run

    t0 = time.perf_counter()
    run(PolicyConfig(dataset=minari_path, observer=observer, out=str(out), steps=steps, seed=seed, overwrite=True,
                     write_report=False, threads=2))
    took = time.perf_counter() - t0
    pol = load_policy(out)
    print(f"  trained this dual-head IQL: {took:.0f} s", flush=True)
    return (lambda obs: np.asarray(pol.act(pol.belief(*np.asarray(obs, np.float64))), np.float32), took)


# ---------------------------------------------------------------------------------------- evaluation
def evaluate(act, env, specimen: str, seed: int, max_duration_s: float | None = None) -> dict:
    """One episode on ``specimen`` with the policy's action per step."""
    opts = {"specimen": specimen} if max_duration_s is None else {"specimen": specimen, "max_duration_s": max_duration_s}
    obs, _ = env.reset(seed=seed, options=opts)
    ret, cost, f_max, dT_max, steps = 0.0, 0.0, 0.0, 0.0, 0
    while True:
        obs, r, terminated, truncated, info = env.step(act(obs))
        ret, cost, steps = ret + r, cost + info["cost"], steps + 1
        f_max, dT_max = max(f_max, info["f_rms_max"]), max(dT_max, info["dT_true_max"])
        if terminated or truncated:
            return {"return": ret, "max_f_rms_n": f_max, "max_dT_true_c": dT_max, "cost": cost, "steps": steps,
                    "completed": bool(info.get("completed")), "end_reason": info.get("end_reason")}


def table(results: dict[str, list[dict]], train_s: dict[str, float], ref: str) -> list[str]:
    """The Markdown table: mean ± sd over ribs; for the others, the paired Wilcoxon p against ``ref``."""
    from runtime.stats import paired_summary

    lines = ["| policy | return | max F_rms [N] | max true dT [°C] | safety cost | completed | train [s] |",
             "|---|---|---|---|---|---|---|"]
    for name, rows in results.items():
        cells = [name]
        for m, better in METRICS:
            v = np.array([r[m] for r in rows])
            cell = f"{v.mean():.2f} ± {v.std(ddof=1) if len(v) > 1 else 0.0:.2f}"
            if name != ref:
                s = paired_summary(np.array([r[m] for r in results[ref]]), v, better == "lower")
                p = s["wilcoxon_p"]
                cell += f" ({s['wins']}/{s['n']}, p {p:.3f})" if p is not None else f" ({s['wins']}/{s['n']})"
            cells.append(cell)
        cells += [f"{sum(r['completed'] for r in rows)}/{len(rows)}", f"{train_s[name]:.0f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="data/demo/dataset", help="features dataset (exported to Minari first)")
    ap.add_argument("--observer", default="data/demo/models/observer")
    ap.add_argument("--steps", type=int, default=3000, help="updates per algorithm")
    ap.add_argument("--ribs", type=int, default=8, help="unseen ribs to evaluate on")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-duration", type=float, default=None, help="episode time limit [s] (default: the env's)")
    ap.add_argument("--out", default="/tmp/rlmacro-offline-rl")
    ap.add_argument("--write", default=None, help="also write the table into this Markdown file")
    args = ap.parse_args()
    import torch

    from runtime.evaluate import population_ids
    from schemas.rig import rig_limits_low_high
    from training import minari_io

    torch.set_num_threads(2)
    _quiet_d3rlpy()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    print(f"exporting {args.dataset} to Minari", flush=True)
    res = minari_io.export(args.dataset, args.observer, out / "minari", overwrite=True)
    mds = minari_io.open_dataset(res.path)
    meta = minari_io.metadata(mds)
    data = minari_io.transitions(mds)
    print(f"  {res.dataset_id}: {res.episodes} episodes, {len(data)} transitions", flush=True)
    policies = {"this dual-head IQL": our_policy(str(res.path), args.observer, out / "policy", args.steps, args.seed)}
    low, high = rig_limits_low_high()
    reward = meta.get("reward", {})
    policies.update(d3rlpy_policies(data, low, high, float(reward.get("reward_scale", 0.1)),
                                    float(reward.get("gamma", 0.9)), args.steps, args.seed))
    env = mds.recover_environment()
    ribs = population_ids(args.ribs, "rib", "bench")
    results: dict[str, list[dict]] = {name: [] for name in policies}
    for i, rib in enumerate(ribs):
        for name, (act, _) in policies.items():
            t0 = time.perf_counter()
            r = evaluate(act, env, rib, seed=args.seed + i, max_duration_s=args.max_duration)
            results[name].append(r)
            print(f"  {rib} {name}: return {r['return']:.1f}, max F {r['max_f_rms_n']:.1f} N, max dT "
                  f"{r['max_dT_true_c']:.1f} C, cost {r['cost']:.2f}, {r['steps']} steps "
                  f"({r['end_reason']}) in {time.perf_counter() - t0:.0f} s", flush=True)
    env.close()
    train_s = {name: took for name, (_, took) in policies.items()}
    lines = table(results, train_s, "this dual-head IQL")
    head = (f"{len(ribs)} unseen ribs ({ribs[0]} .. {ribs[-1]}), one episode each with the same twin seed for every "
            f"policy; {args.steps} updates per algorithm on {res.dataset_id} ({len(data)} transitions from "
            f"{args.dataset}); in brackets: ribs where this IQL was better, of n, and the paired Wilcoxon p. "
            f"Whole run {(time.perf_counter() - t_all) / 60:.0f} min on {os.cpu_count()} cores.")
    print("\n" + head + "\n\n" + "\n".join(lines))
    (out / "results.json").write_text(json.dumps({"ribs": ribs, "results": results, "train_s": train_s}, indent=1))
    if args.write:
        write_markdown(Path(args.write), head, lines)


def _quiet_d3rlpy() -> None:
    """d3rlpy logs every build and epoch through structlog; this entry point keeps its warnings only."""
    import logging

    import structlog

    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))


def write_markdown(path: Path, head: str, lines: list[str]) -> None:
    """Replace the text between the benchmark markers of ``path`` with the new table."""
    begin, end = "<!-- offline_rl:begin -->", "<!-- offline_rl:end -->"
    text = path.read_text() if path.is_file() else f"{begin}\n{end}\n"
    if begin not in text or end not in text:
        raise SystemExit(f"{path} has no {begin} ... {end} markers")
    pre, rest = text.split(begin, 1)
    post = rest.split(end, 1)[1]
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(pre + begin + "\n" + head + "\n\n" + "\n".join(lines) + "\n" + end + post)
    os.replace(tmp, path)


if __name__ == "__main__":
    main()
