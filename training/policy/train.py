"""Algorithm 1: implicit cutting-state construction, then offline dual-head IQL on the belief state."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl
import torch

from training import report
from training.bundle import check_target, write_bundle
from training.dataset import load_dataset
from training.errors import DataError, UsageError
from training.observer.infer import load_observer
from training.policy.classifier import train_classifier
from training.policy.infer import Policy, to_normalised, to_physical
from training.policy.iql import DualHeadIQL, IQLTrainer
from training.policy.kmeans import kmeans
from training.policy.reward import reward


@dataclass(frozen=True)
class PolicyConfig:
    """Everything one policy training run depends on (saved into the bundle's config.json).

    Rewards (eqs. 8-9) use ``w_eff``, ``w_safe``, ``f_max_n`` [N], ``dT_max_c`` [C] and
    ``cutter_radius_mm``; the IQL sees ``reward_scale * r``. Actions are normalised to [-1, 1]
    between ``action_low`` and ``action_high`` ([v_f mm/s, n rpm, a_p mm], the paper's grid).
    ``beta`` is the temperature in w = clip(exp(A / beta), 0, w_max); ``margin`` is m of eq. 12 in
    normalised depth units, weighted by ``lambda_ap``. ``diversity`` "ordered" (default) keeps eq. 12's
    hinge but orders it: regimes sorted by their mean F_rms in the dataset, a harder regime's depth must lie
    ``margin`` below a softer one's. "symmetric" is eq. 12 as published, which only keeps the depths apart
    (on the demo dataset the fit leaves cancellous and cortical depths within 0.03 mm, so the sign of their
    separation, and with it which regime gets the shallow cut, was the seed's: 3 seeds of 4 cut cortex deeper).

    One transition spans ``decision_period_s`` (the runtime's decision period, a whole number of
    feature hops) and ``gamma`` discounts per transition (0.9: a horizon of about 1 s). The action of
    transition t is the one applied *after* o_t was observed (in force at the end of the next
    window), and r_t is the reward of that window (its MRR and the F_rms, dT_hat it produced): the
    action is paired with the state it was chosen in and with its own consequence, as in the closed
    loop, never with the window it produced.
    """

    dataset: str
    observer: str
    out: str
    steps: int = 20000
    clusters: int = 3
    seed: int = 0
    batch_size: int = 256
    hidden: tuple[int, ...] = (256, 256)
    gamma: float = 0.9
    expectile_tau: float = 0.7
    beta: float = 0.3
    w_max: float = 100.0
    polyak: float = 0.005
    lr_value: float = 3e-4
    lr_critic: float = 3e-4
    lr_actor: float = 3e-4
    margin: float = 0.3
    decision_period_s: float = 0.1
    lambda_ap: float = 1.0
    diversity: str = "ordered"
    w_eff: float = 1.0
    w_safe: float = 1.0
    f_max_n: float = 27.0
    dT_max_c: float = 30.0
    cutter_radius_mm: float = 2.0
    reward_scale: float = 0.1
    action_low: tuple[float, float, float] = (1.0, 15000.0, 0.5)
    action_high: tuple[float, float, float] = (5.0, 30000.0, 1.5)
    classifier_hidden: int = 32
    classifier_epochs: int = 60
    kmeans_restarts: int = 4
    log_every: int = 100
    threads: int = 2
    overwrite: bool = False
    write_report: bool = True

    def __post_init__(self):
        if self.steps < 1:
            raise UsageError(f"steps must be >= 1, got {self.steps}")
        if self.clusters < 2:
            raise UsageError(f"clusters must be >= 2, got {self.clusters}")
        if any(h <= lo for lo, h in zip(self.action_low, self.action_high)):
            raise UsageError("action_high must exceed action_low in every component")
        if not self.decision_period_s > 0:
            raise UsageError(f"decision_period_s must be > 0, got {self.decision_period_s}")
        if not 0 < self.gamma < 1:
            raise UsageError(f"gamma must be in (0, 1), got {self.gamma}")
        if not 0 < self.expectile_tau < 1:
            raise UsageError(f"expectile_tau must be in (0, 1), got {self.expectile_tau}")
        if not self.beta > 0:
            raise UsageError(f"beta must be > 0, got {self.beta}")
        if self.diversity not in ("ordered", "symmetric"):
            raise UsageError(f"diversity must be 'ordered' or 'symmetric', got {self.diversity!r}")
        for name in ("w_safe", "w_eff", "margin", "lambda_ap"):
            if not getattr(self, name) >= 0:
                raise UsageError(f"{name} must be >= 0, got {getattr(self, name)}")


def decision_stride(decision_period_s: float, hop_s: float) -> int:
    """Feature rows per decision period; refuse a period that is not a whole number of hops."""
    k = round(decision_period_s / hop_s)
    if k < 1 or abs(k * hop_s - decision_period_s) > 1e-6:
        raise UsageError(f"decision_period_s {decision_period_s:g} s is not a whole number of the dataset's "
                         f"{hop_s:g} s feature hops")
    return int(k)


def transitions(frame: pl.DataFrame, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Next-state index and done flag per row: ``stride`` rows on in the same (session, episode).

    ``frame`` must be sorted by session then time. A row whose step would pass its episode's last row
    points at that row and is done; the last row points at itself.
    """
    sid = frame.get_column("session_id").cast(pl.Utf8).to_numpy()
    ep = frame.get_column("episode").to_numpy()
    n = len(frame)
    idx = np.arange(n)
    same_next = np.zeros(n, dtype=bool)
    same_next[:-1] = (sid[1:] == sid[:-1]) & (ep[1:] == ep[:-1])
    done = ~same_next | frame.get_column("episode_end").to_numpy().astype(bool)
    nxt1 = np.where(done, idx, np.minimum(idx + 1, n - 1))
    nxt, done = nxt1.copy(), done.astype(np.float32)
    for _ in range(stride - 1):  # a step of ``stride`` rows; done once any row on the way ends the episode
        done = np.maximum(done, done[nxt])
        nxt = np.where(done > 0, nxt, nxt1[nxt])
    return nxt, done


def run(config: PolicyConfig, progress: Callable[[dict], None] | None = None) -> dict:
    """Train the classifier and the IQL policy, write the bundle to ``config.out``; return metrics.json."""
    check_target(Path(config.out), config.overwrite)
    ds = load_dataset(config.dataset)
    observer = load_observer(config.observer, expected_spec_hash=ds.feature_spec_hash)
    torch.set_num_threads(max(1, config.threads))
    torch.manual_seed(config.seed)
    frame = ds.frame
    dT_hat = observer.predict(frame)
    f = frame.get_column("f_rms").to_numpy().astype(np.float64)
    s = frame.get_column("s_ent").to_numpy().astype(np.float64)
    act = frame.select(["v_f", "n", "a_p"]).to_numpy().astype(np.float64)
    if not (np.isfinite(f).all() and np.isfinite(s).all() and np.isfinite(act).all()):
        raise DataError("f_rms, s_ent or the actions contain NaN or infinite values")
    if len(frame) < config.clusters:
        raise DataError(f"dataset has {len(frame)} rows, fewer than {config.clusters} clusters")

    # Phase 1: implicit cutting states
    oc = np.stack([f, s], 1)
    oc_mean, oc_std = oc.mean(0), np.where(oc.std(0) > 1e-12, oc.std(0), 1.0)
    z = (oc - oc_mean) / oc_std
    _, labels, inertia = kmeans(z, config.clusters, seed=config.seed, n_init=config.kmeans_restarts)
    clf, clf_acc = train_classifier(z, labels, config.clusters, seed=config.seed,
                                    epochs=config.classifier_epochs, hidden=config.classifier_hidden)
    with torch.inference_mode():
        p = clf.probabilities(torch.as_tensor(z, dtype=torch.float32)).numpy()

    # Phase 2: offline IQL on the belief state
    o = np.stack([dT_hat, f, s], 1)
    o_mean, o_std = o.mean(0), np.where(o.std(0) > 1e-12, o.std(0), 1.0)
    b = torch.as_tensor(np.concatenate([(o - o_mean) / o_std, p], 1), dtype=torch.float32)
    low, high = np.asarray(config.action_low), np.asarray(config.action_high)
    nxt, done = transitions(frame, decision_stride(config.decision_period_s, ds.hop_s))
    # the action chosen after o_t is the one in force at the next state's window end; r_t is that window's
    act_t, f_r, dT_r = act[nxt], f[nxt], dT_hat[nxt]
    a = torch.as_tensor(to_normalised(act_t, low, high), dtype=torch.float32)
    r_phys = reward(act_t[:, 0], act_t[:, 2], f_r, dT_r, config.w_eff, config.w_safe, config.f_max_n,
                    config.dT_max_c, config.cutter_radius_mm)
    r = torch.as_tensor(config.reward_scale * r_phys, dtype=torch.float32)
    nxt_t, done_t = torch.as_tensor(nxt), torch.as_tensor(done)

    cluster_f_rms = np.array([f[labels == k].mean() if np.any(labels == k) else 0.0 for k in range(config.clusters)])
    hardness_order = np.argsort(cluster_f_rms, kind="stable")  # softest regime first
    model = DualHeadIQL(config.clusters, tuple(config.hidden))
    trainer = IQLTrainer(model, gamma=config.gamma, tau=config.expectile_tau, beta=config.beta,
                         w_max=config.w_max, polyak=config.polyak, lr_v=config.lr_value,
                         lr_q=config.lr_critic, lr_pi=config.lr_actor, margin=config.margin,
                         lambda_ap=config.lambda_ap,
                         depth_order=torch.as_tensor(hardness_order) if config.diversity == "ordered" else None)
    gen = torch.Generator().manual_seed(config.seed)
    curves = {"step": [], "value_loss": [], "critic_loss": [], "actor_loss": []}
    acc = torch.zeros(3)
    for step in range(1, config.steps + 1):
        i = torch.randint(len(b), (config.batch_size,), generator=gen)
        j = nxt_t[i]
        acc += trainer.step(b[i], a[i], r[i], b[j], done_t[i])
        if step % config.log_every == 0 or step == config.steps:
            n_acc = (step - 1) % config.log_every + 1
            vals = (acc / n_acc).tolist()
            for key, v in zip(("value_loss", "critic_loss", "actor_loss"), vals):
                curves[key].append(v)
            curves["step"].append(step)
            acc.zero_()
            if progress is not None:
                progress({"step": step, "steps": config.steps, "value_loss": vals[0],
                          "critic_loss": vals[1], "actor_loss": vals[2]})

    # offline evaluation
    model.eval()
    with torch.inference_mode():
        pi = model.actor(b)
        q_pi, q_beta = model.q_min(b, pi).numpy(), model.q_min(b, a).numpy()
    q_frac = float(np.mean(q_pi > q_beta))
    mean_act = to_physical(pi.double().numpy(), low, high).mean(0)
    constant = {"v_f": float(mean_act[0]), "n": float(mean_act[1]), "a_p": float(mean_act[2])}
    cfg = {**dataclasses.asdict(config), "kind": "policy", "feature_spec_hash": ds.feature_spec_hash,
           "dataset_manifest_sha256": ds.manifest_sha256, "constant_action": constant,
           "observer_dataset_manifest_sha256": observer.config.get("dataset_manifest_sha256"),
           "belief_layout": ["dT_hat", "f_rms", "s_ent"] + [f"p_{k}" for k in range(config.clusters)],
           "action_layout": ["v_f", "n", "a_p"]}
    norm = {"oc_mean": oc_mean, "oc_std": oc_std, "obs_mean": o_mean, "obs_std": o_std,
            "action_low": low, "action_high": high, "reward_scale": config.reward_scale}
    policy = Policy(clf, model.actor, cfg, norm)
    depth = policy.depth_per_cluster()
    metrics = {"q_improvement_fraction": q_frac, "constant_action": constant,
               "depth_per_cluster_mm": depth.tolist(), "cluster_sizes": np.bincount(labels).tolist(),
               "cluster_mean_f_rms_n": cluster_f_rms.tolist(), "hardness_order": hardness_order.tolist(),
               "kmeans_inertia": inertia, "classifier_accuracy": clf_acc, "n_transitions": len(b),
               "steps": config.steps, "mean_reward": float(r_phys.mean()), "curves": curves}
    state = {f"classifier.{k}": v for k, v in clf.state_dict().items()}
    state.update(model.state_dict())

    def extra(folder: Path):
        if config.write_report:
            report.policy_report(folder, metrics, curves, oc, labels, q_pi, q_beta)

    write_bundle(config.out, config=cfg, state=state, normalisation=norm, metrics=metrics,
                 feature_spec=ds.manifest.get("feature_spec"), overwrite=config.overwrite, extra=extra)
    return metrics
