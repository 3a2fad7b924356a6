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
from training.bundle import bundle_sha256, check_target, write_bundle
from training.dataset import Dataset, load_dataset
from training.device import device_for_config, device_label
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
class OfflineTransitions:
    """The offline transitions the IQL learns from, in physical units; a features dataset
    (:func:`offline_transitions`) and a Minari dataset (``training.minari_io``) both give one.

    Attributes
    ----------
    states : ndarray (m, 3)
        Observations o = [dT_hat C (the observer's), F_rms N, S_ent] (``OBS_LAYOUT``).
    start, nxt : ndarray (n,) of int
        Row of ``states`` that transition i starts from, and the row it leads to (one decision period on).
    actions : ndarray (n, 3)
        The action chosen after o was observed [v_f mm/s, n rpm, a_p mm] (``ACTION_LAYOUT``).
    rewards : ndarray (n,)
        Eq. 9 of that action and the F_rms and dT_hat of its next state (before ``reward_scale``).
    done : ndarray (n,) of float32
        1 where the episode ends with the step (the value after it is taken as 0).

    From a features dataset, ``states`` holds one row per feature window (every window starts a
    transition: ``start`` is ``arange(n)``).
    """

    states: np.ndarray
    start: np.ndarray
    nxt: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    done: np.ndarray

    @property
    def obs(self) -> np.ndarray:
        """(n, 3) each transition's observation."""
        return self.states[self.start]

    @property
    def next_obs(self) -> np.ndarray:
        """(n, 3) each transition's next observation."""
        return self.states[self.nxt]

    def __len__(self) -> int:
        return len(self.start)


OBS_LAYOUT = ("dT_hat", "f_rms", "s_ent")
"""The columns of ``OfflineTransitions.states``: the belief without the regime probabilities."""


def reward_kwargs(config: PolicyConfig) -> dict:
    """Eq. 9's settings of ``config`` as keyword arguments of ``training.policy.reward.reward``."""
    return {k: float(getattr(config, k)) for k in ("w_eff", "w_safe", "f_max_n", "dT_max_c", "cutter_radius_mm")}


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
    """Phase 2's data: network beliefs b of every state, normalised actions a, scaled rewards r, each
    transition's state and next-state rows, done."""

    b: torch.Tensor
    a: torch.Tensor
    r: torch.Tensor
    r_phys: np.ndarray
    start: torch.Tensor
    nxt: torch.Tensor
    done: torch.Tensor
    o_mean: np.ndarray
    o_std: np.ndarray

    @property
    def b_start(self) -> torch.Tensor:
        """Each transition's belief."""
        return self.b[self.start]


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


def offline_transitions(ds: Dataset, observer: Observer, config: PolicyConfig) -> OfflineTransitions:
    """A features dataset's transitions: o_t from the observer's dT_hat and the rows' F_rms and S_ent; the
    action chosen after o_t is the one in force at the next state's window end; r_t is that window's eq. 9
    (its MRR and the F_rms, dT_hat it produced). Non-finite values or too few rows raise ``DataError``."""
    obs = _observations(ds, observer, config)
    nxt, done = transitions(ds.frame, decision_stride(config.decision_period_s, ds.hop_s))
    act_t, f_r, dT_r = obs.actions[nxt], obs.f_rms[nxt], obs.dT_hat[nxt]
    r_phys = reward(act_t[:, 0], act_t[:, 2], f_r, dT_r, **reward_kwargs(config))
    states = np.stack([obs.dT_hat, obs.f_rms, obs.s_ent], 1)
    return OfflineTransitions(states, np.arange(len(states)), nxt, act_t, r_phys, done)


def _cutting_states(clf: RegimeClassifier, data: OfflineTransitions, config: PolicyConfig) -> _CuttingStates:
    """Phase 1: k-means on the transitions' standardised [F_rms, S_ent], ``clf`` fitted to its labels,
    regimes by hardness; ``p`` is the classifier's for every state."""
    if len(data) < config.clusters:
        raise DataError(f"dataset has {len(data)} transitions, fewer than {config.clusters} clusters")
    obs = data.obs
    oc = np.stack([obs[:, 1], obs[:, 2]], 1)  # a C-order copy: the sums add as they always did (same bundles)
    oc_mean, oc_std = _standardise(oc)
    z = (oc - oc_mean) / oc_std
    _, labels, inertia = kmeans(z, config.clusters, seed=config.seed, n_init=config.kmeans_restarts)
    acc = fit_classifier(clf, z, labels, seed=config.seed, epochs=config.classifier_epochs)
    z_all = (np.stack([data.states[:, 1], data.states[:, 2]], 1) - oc_mean) / oc_std
    with torch.inference_mode():
        p = clf.probabilities(torch.as_tensor(z_all, dtype=torch.float32)).numpy()
    f = oc[:, 0]
    cluster_f_rms = np.array([f[labels == k].mean() if np.any(labels == k) else 0.0
                              for k in range(config.clusters)])
    hardness_order = np.argsort(cluster_f_rms, kind="stable")  # softest regime first
    return _CuttingStates(oc, oc_mean, oc_std, labels, inertia, acc, p, cluster_f_rms, hardness_order)


def _transitions(data: OfflineTransitions, states: _CuttingStates, config: PolicyConfig) -> _Transitions:
    """Phase 2's transitions: the belief of every state (o standardised over the transitions' own, and p),
    the normalised actions and the scaled rewards."""
    o_mean, o_std = _standardise(data.obs)
    b = torch.as_tensor(np.concatenate([(data.states - o_mean) / o_std, states.p], 1), dtype=torch.float32)
    a = torch.as_tensor(to_normalised(data.actions, np.asarray(config.action_low), np.asarray(config.action_high)),
                        dtype=torch.float32)
    r = torch.as_tensor(config.reward_scale * data.rewards, dtype=torch.float32)
    return _Transitions(b, a, r, data.rewards, torch.as_tensor(data.start), torch.as_tensor(data.nxt),
                        torch.as_tensor(data.done), o_mean, o_std)


def _train_iql(model: DualHeadIQL, data: _Transitions, hardness_order: np.ndarray, config: PolicyConfig,
               progress: Callable[[dict], None] | None) -> dict:
    """``config.steps`` IQL updates on minibatches drawn with ``config.seed``; returns the loss curves.

    The updates run on the device of ``model``'s parameters; the minibatch indices are drawn on the CPU,
    so every device sees the same minibatches.
    """
    dev = next(model.parameters()).device
    b, start, a, r, nxt, done = (t.to(dev) for t in (data.b, data.start, data.a, data.r, data.nxt, data.done))
    trainer = IQLTrainer(model, gamma=config.gamma, tau=config.expectile_tau, beta=config.beta,
                         w_max=config.w_max, polyak=config.polyak, lr_v=config.lr_value,
                         lr_q=config.lr_critic, lr_pi=config.lr_actor, margin=config.margin,
                         lambda_ap=config.lambda_ap,
                         depth_order=torch.as_tensor(hardness_order, device=dev) if config.diversity == "ordered" else None)
    gen = torch.Generator().manual_seed(config.seed)
    curves = {"step": [], "value_loss": [], "critic_loss": [], "actor_loss": []}
    acc = torch.zeros(3, device=dev)
    for step in range(1, config.steps + 1):
        i = torch.randint(len(a), (config.batch_size,), generator=gen).to(dev)
        s, j = start[i], nxt[i]
        acc += trainer.step(b[s], a[i], r[i], b[j], done[i])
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


@dataclass(frozen=True)
class OfflineSource:
    """What a policy bundle records of the data it was trained on.

    ``provenance``: config keys naming the data (``dataset_format``, ``dataset_manifest_sha256``: the
    features dataset's; a Minari dataset adds its id and hash); ``observer_sha256``: the observer bundle
    whose dT_hat the data already holds (a Minari dataset; None: computed here with ``--observer``)."""

    feature_spec_hash: str
    feature_spec: dict | None
    provenance: dict
    observer_sha256: str | None = None


def open_source(config: PolicyConfig) -> tuple[OfflineSource, Callable[[Observer], OfflineTransitions]]:
    """``config.dataset`` as a source and the function that gives its transitions (with the observer): a
    features dataset (a folder with ``dataset.json``), else a Minari dataset (``training.minari_io``)."""
    from training import minari_io

    if minari_io.is_minari(config.dataset):
        return minari_io.policy_source(config)
    if not Path(config.dataset).exists():
        raise DataError(f"no dataset.json in {config.dataset} (no such folder), and no Minari dataset of that "
                        f"id under {minari_io.local_root()}")
    ds = load_dataset(config.dataset)
    source = OfflineSource(ds.feature_spec_hash, ds.manifest.get("feature_spec"),
                           {"dataset_format": "features", "dataset_manifest_sha256": ds.manifest_sha256})
    return source, lambda observer: offline_transitions(ds, observer, config)


def run(config: PolicyConfig, progress: Callable[[dict], None] | None = None) -> dict:
    """Train the classifier and the IQL policy, write the bundle to ``config.out``; return metrics.json.

    ``config.dataset`` is a features dataset or a Minari dataset (``training.minari_io``: the same
    transitions, written by ``features export --format minari``). The work runs with ``config.threads``
    PyTorch threads (None: the process's count) and its initial weights are drawn after
    ``torch.manual_seed(config.seed)``; the process's thread count and random generator are left as they were.
    """
    device = device_for_config(config.device)
    check_target(Path(config.out), config.overwrite)
    source, load = open_source(config)
    observer = load_observer(config.observer, expected_spec_hash=source.feature_spec_hash)
    if source.observer_sha256 is not None and bundle_sha256(config.observer) != source.observer_sha256:
        raise UsageError(f"{config.dataset} holds dT_hat of the observer bundle {source.observer_sha256[:12]}, "
                         f"not of {config.observer}; pass that observer with --observer")
    with torch_threads(config.threads):
        with seeded_torch(config.seed):  # the initial weights: the classifier's, then the IQL networks'
            clf = RegimeClassifier(config.clusters, config.classifier_hidden)
            model = DualHeadIQL(config.clusters, tuple(config.hidden))
        offline = load(observer)
        states = _cutting_states(clf, offline, config)
        data = _transitions(offline, states, config)
        curves = _train_iql(model.to(device), data, states.hardness_order, config, progress)
        return _write_policy(config, source, observer, clf, model.to("cpu"), states, data, curves,
                             device_label(device))



def _write_policy(config: PolicyConfig, source: OfflineSource, observer: Observer, clf: RegimeClassifier,
                  model: DualHeadIQL, states: _CuttingStates, data: _Transitions, curves: dict,
                  device: str = "cpu") -> dict:
    """Offline evaluation, then the bundle (config, weights, normalisation, metrics, report); returns metrics."""
    low, high = np.asarray(config.action_low), np.asarray(config.action_high)
    model.eval()
    b = data.b_start
    with torch.inference_mode():
        pi = model.actor(b)
        q_pi, q_beta = model.q_min(b, pi).numpy(), model.q_min(b, data.a).numpy()
    mean_act = to_physical(pi.double().numpy(), low, high).mean(0)
    constant = {k: float(v) for k, v in zip(ACTION_LAYOUT, mean_act)}
    cfg = {**dataclasses.asdict(config), "kind": "policy", "feature_spec_hash": source.feature_spec_hash,
           **source.provenance, "constant_action": constant,
           "observer_dataset_manifest_sha256": observer.config.get("dataset_manifest_sha256"),
           "belief_layout": list(OBS_LAYOUT) + [f"p_{k}" for k in range(config.clusters)],
           "action_layout": list(ACTION_LAYOUT)}
    norm = {"oc_mean": states.oc_mean, "oc_std": states.oc_std, "obs_mean": data.o_mean, "obs_std": data.o_std,
            "action_low": low, "action_high": high, "reward_scale": config.reward_scale}
    depth = Policy(clf, model.actor, cfg, norm).depth_per_cluster()
    metrics = {"q_improvement_fraction": float(np.mean(q_pi > q_beta)), "constant_action": constant,
               "depth_per_cluster_mm": depth.tolist(), "cluster_sizes": np.bincount(states.labels).tolist(),
               "cluster_mean_f_rms_n": states.cluster_f_rms.tolist(),
               "hardness_order": states.hardness_order.tolist(), "kmeans_inertia": states.inertia,
               "classifier_accuracy": states.classifier_accuracy, "n_transitions": len(data.a),
               "steps": config.steps, "mean_reward": float(data.r_phys.mean()),
               "device": device, "curves": curves}
    state = {f"classifier.{k}": v for k, v in clf.state_dict().items()}
    state.update(model.state_dict())

    def extra(folder: Path):
        if config.write_report:
            report.policy_report(folder, metrics, curves, states.oc, states.labels, q_pi, q_beta)

    write_bundle(config.out, config=cfg, state=state, normalisation=norm, metrics=metrics,
                 feature_spec=source.feature_spec, overwrite=config.overwrite, extra=extra)
    return metrics
