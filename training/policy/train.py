"""Algorithm 1: implicit cutting-state construction, then offline dual-head IQL on the belief state."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl
import torch

from schemas.rig import ACTION_RANGES, CUTTER_RADIUS_MM, DT_MAX_C, F_MAX_N
from training import report
from training.bundle import check_target, write_bundle
from training.dataset import Dataset, load_dataset
from training.device import device_label, resolve_device
from training.errors import DataError, UsageError
from training.observer.infer import Observer, load_observer
from training.policy.classifier import RegimeClassifier, fit_classifier
from training.policy.infer import ACTION_LAYOUT, Policy, to_normalised, to_physical
from training.policy.iql import DualHeadIQL, IQLTrainer
from training.policy.kmeans import kmeans
from training.policy.reward import reward
from training.scoped import seeded_torch, torch_threads


@dataclass(frozen=True)
class PolicyConfig:
    """Everything one policy training run depends on (saved into the bundle's config.json).

    Rewards (eqs. 8-9) use ``w_eff``, ``w_safe``, ``f_max_n`` [N], ``dT_max_c`` [C] and
    ``cutter_radius_mm`` [mm] (defaults: ``schemas.rig.F_MAX_N``, ``DT_MAX_C``,
    ``CUTTER_RADIUS_MM``); the IQL sees ``reward_scale * r``. Actions are normalised
    to [-1, 1] between ``action_low`` and ``action_high`` ([v_f mm/s, n rpm, a_p mm]; default
    ``schemas.rig.ACTION_RANGES``, the paper's grid).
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

    ``threads`` is PyTorch's thread count while training (None: whatever the process has). ``device``:
    ``auto``, ``cpu`` or ``cuda`` (``training.device``); the IQL updates run there, the clustering and
    the classifier on the CPU.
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
    f_max_n: float = F_MAX_N
    dT_max_c: float = DT_MAX_C
    cutter_radius_mm: float = CUTTER_RADIUS_MM
    reward_scale: float = 0.1
    action_low: tuple[float, float, float] = tuple(ACTION_RANGES[k][0] for k in ACTION_LAYOUT)
    action_high: tuple[float, float, float] = tuple(ACTION_RANGES[k][1] for k in ACTION_LAYOUT)
    classifier_hidden: int = 32
    classifier_epochs: int = 60
    kmeans_restarts: int = 4
    log_every: int = 100
    threads: int | None = None
    device: str = "auto"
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


@dataclass(frozen=True)
class _Observations:
    """Per feature row: dT_hat [C] (the observer's), F_rms [N], S_ent, and the actions in force (n, 3)."""

    dT_hat: np.ndarray
    f_rms: np.ndarray
    s_ent: np.ndarray
    actions: np.ndarray


@dataclass(frozen=True)
class _CuttingStates:
    """Phase 1: raw [F_rms, S_ent] and their standardisation, k-means labels, the classifier's p."""

    oc: np.ndarray
    oc_mean: np.ndarray
    oc_std: np.ndarray
    labels: np.ndarray
    inertia: float
    classifier_accuracy: float
    p: np.ndarray
    cluster_f_rms: np.ndarray
    hardness_order: np.ndarray


@dataclass(frozen=True)
class _Transitions:
    """Phase 2's data: network beliefs b, normalised actions a, scaled rewards r, next-row index, done."""

    b: torch.Tensor
    a: torch.Tensor
    r: torch.Tensor
    r_phys: np.ndarray
    nxt: torch.Tensor
    done: torch.Tensor
    o_mean: np.ndarray
    o_std: np.ndarray


def _standardise(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column means and standard deviations of ``x`` (n, d); a constant column gets std 1."""
    return x.mean(0), np.where(x.std(0) > 1e-12, x.std(0), 1.0)


def _observations(ds: Dataset, observer: Observer, config: PolicyConfig) -> _Observations:
    """dT_hat from the observer and the frame's F_rms, S_ent and actions; refuse non-finite values."""
    frame = ds.frame
    dT_hat = observer.predict(frame)
    f = frame.get_column("f_rms").to_numpy().astype(np.float64)
    s = frame.get_column("s_ent").to_numpy().astype(np.float64)
    act = frame.select(list(ACTION_LAYOUT)).to_numpy().astype(np.float64)
    if not (np.isfinite(f).all() and np.isfinite(s).all() and np.isfinite(act).all()):
        raise DataError("f_rms, s_ent or the actions contain NaN or infinite values")
    if len(frame) < config.clusters:
        raise DataError(f"dataset has {len(frame)} rows, fewer than {config.clusters} clusters")
    return _Observations(dT_hat, f, s, act)


def _cutting_states(clf: RegimeClassifier, obs: _Observations, config: PolicyConfig) -> _CuttingStates:
    """Phase 1: k-means on standardised [F_rms, S_ent], ``clf`` fitted to its labels, regimes by hardness."""
    oc = np.stack([obs.f_rms, obs.s_ent], 1)
    oc_mean, oc_std = _standardise(oc)
    z = (oc - oc_mean) / oc_std
    _, labels, inertia = kmeans(z, config.clusters, seed=config.seed, n_init=config.kmeans_restarts)
    acc = fit_classifier(clf, z, labels, seed=config.seed, epochs=config.classifier_epochs)
    with torch.inference_mode():
        p = clf.probabilities(torch.as_tensor(z, dtype=torch.float32)).numpy()
    f = obs.f_rms
    cluster_f_rms = np.array([f[labels == k].mean() if np.any(labels == k) else 0.0
                              for k in range(config.clusters)])
    hardness_order = np.argsort(cluster_f_rms, kind="stable")  # softest regime first
    return _CuttingStates(oc, oc_mean, oc_std, labels, inertia, acc, p, cluster_f_rms, hardness_order)


def _transitions(ds: Dataset, obs: _Observations, states: _CuttingStates, config: PolicyConfig) -> _Transitions:
    """Phase 2's transitions: belief b_t, the action chosen after o_t (the next state's row), its reward."""
    o = np.stack([obs.dT_hat, obs.f_rms, obs.s_ent], 1)
    o_mean, o_std = _standardise(o)
    b = torch.as_tensor(np.concatenate([(o - o_mean) / o_std, states.p], 1), dtype=torch.float32)
    nxt, done = transitions(ds.frame, decision_stride(config.decision_period_s, ds.hop_s))
    # the action chosen after o_t is the one in force at the next state's window end; r_t is that window's
    act_t, f_r, dT_r = obs.actions[nxt], obs.f_rms[nxt], obs.dT_hat[nxt]
    a = torch.as_tensor(to_normalised(act_t, np.asarray(config.action_low), np.asarray(config.action_high)),
                        dtype=torch.float32)
    r_phys = reward(act_t[:, 0], act_t[:, 2], f_r, dT_r, config.w_eff, config.w_safe, config.f_max_n,
                    config.dT_max_c, config.cutter_radius_mm)
    r = torch.as_tensor(config.reward_scale * r_phys, dtype=torch.float32)
    return _Transitions(b, a, r, r_phys, torch.as_tensor(nxt), torch.as_tensor(done), o_mean, o_std)


def _train_iql(model: DualHeadIQL, data: _Transitions, hardness_order: np.ndarray, config: PolicyConfig,
               progress: Callable[[dict], None] | None) -> dict:
    """``config.steps`` IQL updates on minibatches drawn with ``config.seed``; returns the loss curves.

    The updates run on the device of ``model``'s parameters; the minibatch indices are drawn on the CPU,
    so every device sees the same minibatches.
    """
    dev = next(model.parameters()).device
    b, a, r, nxt, done = (t.to(dev) for t in (data.b, data.a, data.r, data.nxt, data.done))
    trainer = IQLTrainer(model, gamma=config.gamma, tau=config.expectile_tau, beta=config.beta,
                         w_max=config.w_max, polyak=config.polyak, lr_v=config.lr_value,
                         lr_q=config.lr_critic, lr_pi=config.lr_actor, margin=config.margin,
                         lambda_ap=config.lambda_ap,
                         depth_order=torch.as_tensor(hardness_order, device=dev) if config.diversity == "ordered" else None)
    gen = torch.Generator().manual_seed(config.seed)
    curves = {"step": [], "value_loss": [], "critic_loss": [], "actor_loss": []}
    acc = torch.zeros(3, device=dev)
    for step in range(1, config.steps + 1):
        i = torch.randint(len(b), (config.batch_size,), generator=gen).to(dev)
        j = nxt[i]
        acc += trainer.step(b[i], a[i], r[i], b[j], done[i])
        if step % config.log_every == 0 or step == config.steps:
            vals = (acc / ((step - 1) % config.log_every + 1)).tolist()
            for key, v in zip(("value_loss", "critic_loss", "actor_loss"), vals):
                curves[key].append(v)
            curves["step"].append(step)
            acc.zero_()
            if progress is not None:
                progress({"step": step, "steps": config.steps, "value_loss": vals[0],
                          "critic_loss": vals[1], "actor_loss": vals[2]})
    return curves


def run(config: PolicyConfig, progress: Callable[[dict], None] | None = None) -> dict:
    """Train the classifier and the IQL policy, write the bundle to ``config.out``; return metrics.json.

    The work runs with ``config.threads`` PyTorch threads (None: the process's count) and its initial
    weights are drawn after ``torch.manual_seed(config.seed)``; the process's thread count and random
    generator are left as they were.
    """
    device = _resolve(config.device)
    check_target(Path(config.out), config.overwrite)
    ds = load_dataset(config.dataset)
    observer = load_observer(config.observer, expected_spec_hash=ds.feature_spec_hash)
    with torch_threads(config.threads):
        with seeded_torch(config.seed):  # the initial weights: the classifier's, then the IQL networks'
            clf = RegimeClassifier(config.clusters, config.classifier_hidden)
            model = DualHeadIQL(config.clusters, tuple(config.hidden))
        obs = _observations(ds, observer, config)
        states = _cutting_states(clf, obs, config)
        data = _transitions(ds, obs, states, config)
        curves = _train_iql(model.to(device), data, states.hardness_order, config, progress)
        return _write_policy(config, ds, observer, clf, model.to("cpu"), states, data, curves,
                             device_label(device))


def _resolve(name: str) -> str:
    try:
        return resolve_device(name)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _write_policy(config: PolicyConfig, ds: Dataset, observer: Observer, clf: RegimeClassifier,
                  model: DualHeadIQL, states: _CuttingStates, data: _Transitions, curves: dict,
                  device: str = "cpu") -> dict:
    """Offline evaluation, then the bundle (config, weights, normalisation, metrics, report); returns metrics."""
    low, high = np.asarray(config.action_low), np.asarray(config.action_high)
    model.eval()
    with torch.inference_mode():
        pi = model.actor(data.b)
        q_pi, q_beta = model.q_min(data.b, pi).numpy(), model.q_min(data.b, data.a).numpy()
    mean_act = to_physical(pi.double().numpy(), low, high).mean(0)
    constant = {k: float(v) for k, v in zip(ACTION_LAYOUT, mean_act)}
    cfg = {**dataclasses.asdict(config), "kind": "policy", "feature_spec_hash": ds.feature_spec_hash,
           "dataset_manifest_sha256": ds.manifest_sha256, "constant_action": constant,
           "observer_dataset_manifest_sha256": observer.config.get("dataset_manifest_sha256"),
           "belief_layout": ["dT_hat", "f_rms", "s_ent"] + [f"p_{k}" for k in range(config.clusters)],
           "action_layout": list(ACTION_LAYOUT)}
    norm = {"oc_mean": states.oc_mean, "oc_std": states.oc_std, "obs_mean": data.o_mean, "obs_std": data.o_std,
            "action_low": low, "action_high": high, "reward_scale": config.reward_scale}
    depth = Policy(clf, model.actor, cfg, norm).depth_per_cluster()
    metrics = {"q_improvement_fraction": float(np.mean(q_pi > q_beta)), "constant_action": constant,
               "depth_per_cluster_mm": depth.tolist(), "cluster_sizes": np.bincount(states.labels).tolist(),
               "cluster_mean_f_rms_n": states.cluster_f_rms.tolist(),
               "hardness_order": states.hardness_order.tolist(), "kmeans_inertia": states.inertia,
               "classifier_accuracy": states.classifier_accuracy, "n_transitions": len(data.b),
               "steps": config.steps, "mean_reward": float(data.r_phys.mean()),
               "device": device, "curves": curves}
    state = {f"classifier.{k}": v for k, v in clf.state_dict().items()}
    state.update(model.state_dict())

    def extra(folder: Path):
        if config.write_report:
            report.policy_report(folder, metrics, curves, states.oc, states.labels, q_pi, q_beta)

    write_bundle(config.out, config=cfg, state=state, normalisation=norm, metrics=metrics,
                 feature_spec=ds.manifest.get("feature_spec"), overwrite=config.overwrite, extra=extra)
    return metrics
