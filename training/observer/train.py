"""Training the observer: session splits, normalisation on the train split, masked MSE, early stop."""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from training import report
from training.bundle import check_target, write_bundle
from training.dataset import Dataset, history_windows, load_dataset, modality_columns, split_sessions
from training.device import device_for_config, device_label
from training.errors import DataError, UsageError
from training.metrics import regression_metrics
from training.observer.force_model import fit_force_model
from training.observer.infer import Observer, build_net
from training.observer.thermal_bound import ThermalBound, fit_thermal_bound
from training.observer.uncertainty import calibrate, coverage, disagreement, fit_ood
from training.scoped import deterministic_torch, seeded_torch, torch_threads


@dataclass(frozen=True)
class ObserverConfig:
    """Everything one observer training run depends on (saved into the bundle's config.json).

    ``history`` is H in rows (40 rows = 2 s at the 50 ms hop). ``modality``: ``both``, ``force``
    or ``sound`` (the dataset manifest's ``observer_modalities``; see ``training.dataset.modality_columns``).
    ``threads`` is PyTorch's thread count while training (None: whatever the process has). ``device``:
    ``auto``, ``cpu`` or ``cuda`` (``training.device``); only the network's fitting runs there.
    """

    dataset: str
    out: str
    modality: str = "both"
    holdout_specimen: str | None = None
    epochs: int = 30
    seed: int = 0
    history: int = 40
    batch_size: int = 256
    lr: float = 2e-3
    weight_decay: float = 1e-4
    patience: int = 6
    conv_channels: int = 32
    kernel_size: int = 3
    dilations: tuple[int, ...] = (1, 2)
    lstm_hidden: int = 64
    lstm_layers: int = 2
    dropout: float = 0.1
    val_fraction: float = 0.15
    test_fraction: float = 0.15
    threads: int | None = None
    device: str = "auto"
    overwrite: bool = False
    write_report: bool = True
    upper_alpha: float = 0.01
    ood_gain: float = 1.0
    ood_cap: float = 2.0
    bound_disagreement: bool = True  # dT_hi widens where the thermal bound reads hotter than the network

    @property
    def holdout_specimens(self) -> tuple[str, ...]:
        """The held-out specimen ids (``holdout_specimen`` is one id or several, comma-separated)."""
        if not self.holdout_specimen:
            return ()
        return tuple(dict.fromkeys(p.strip() for p in self.holdout_specimen.split(",") if p.strip()))

    def __post_init__(self):
        if self.holdout_specimen is not None and not self.holdout_specimens:
            raise UsageError(f"holdout_specimen names no specimen: {self.holdout_specimen!r}")
        if self.epochs < 1:
            raise UsageError(f"epochs must be >= 1, got {self.epochs}")
        if self.history < 1:
            raise UsageError(f"history must be >= 1, got {self.history}")
        if self.batch_size < 1:
            raise UsageError(f"batch_size must be >= 1, got {self.batch_size}")


@dataclass
class _Split:
    x: np.ndarray        # (n, H, c) float32, standardised
    y: np.ndarray        # (n,) float32, standardised target (0 where not ok)
    ok: np.ndarray       # (n,) bool
    truth: np.ndarray    # (n,) float64 deg C
    session: np.ndarray  # (n,) str
    t_ns: np.ndarray     # (n,) int64


def _cut(ds: Dataset, sessions: list[str], cols: list[str], mean, std, t_mean, t_std, history) -> _Split:
    f = ds.frame.filter(ds.frame["session_id"].is_in(sessions))
    xs, ys, oks, truths, sids, ts = [], [], [], [], [], []
    for (sid,), g in f.group_by(["session_id"], maintain_order=True):
        x = (g.select(cols).to_numpy().astype(np.float64) - mean) / std
        xs.append(history_windows(x.astype(np.float32), history))
        truth = g.get_column("dT_label").cast(float).fill_null(np.nan).to_numpy()
        ok = g.get_column("label_ok").to_numpy().astype(bool) & np.isfinite(truth)
        ys.append(np.where(ok, (np.nan_to_num(truth) - t_mean) / t_std, 0.0).astype(np.float32))
        oks.append(ok)
        truths.append(truth)
        sids.append(np.full(len(g), sid, dtype=object))
        ts.append(g.get_column("t_ns").to_numpy())
    if not xs:
        return _Split(np.zeros((0, history, len(cols)), np.float32), *(np.zeros(0),) * 5)
    return _Split(np.concatenate(xs), np.concatenate(ys), np.concatenate(oks), np.concatenate(truths),
                  np.concatenate(sids), np.concatenate(ts))


def _device_of(net) -> torch.device:
    return next(net.parameters()).device


def _masked_loss(net, split: _Split, batch: int) -> float:
    idx = np.flatnonzero(split.ok)
    if len(idx) == 0:
        return float("nan")
    total = 0.0
    dev = _device_of(net)
    with torch.inference_mode():
        for i in range(0, len(idx), 4096):
            j = idx[i:i + 4096]
            pred = net(torch.from_numpy(split.x[j]).to(dev))[:, -1]
            total += float(((pred - torch.from_numpy(split.y[j]).to(dev)) ** 2).sum())
    return total / len(idx)


def _bound_runs(ds: Dataset, sessions: list[str]):
    """(f_rms, n, v_f, dT_label, label_ok) per session, in time order, for the thermal bound."""
    f = ds.frame.filter(ds.frame["session_id"].is_in(sessions))
    for _, g in f.group_by("session_id", maintain_order=True):
        g = g.sort("t_ns")
        yield (g["f_rms"].to_numpy(), g["n"].to_numpy(), g["v_f"].to_numpy(),
               g["dT_label"].cast(float).fill_null(np.nan).to_numpy(), g["label_ok"].to_numpy())


def _bound_windows(ds: Dataset, split: _Split, bound: ThermalBound) -> np.ndarray:
    """The thermal bound [C] at each window of ``split``, run causally over each session in time order."""
    out = np.full(len(split.session), np.nan)
    f = ds.frame.filter(ds.frame["session_id"].is_in(list(dict.fromkeys(split.session.tolist()))))
    for (sid,), g in f.group_by(["session_id"], maintain_order=True):
        idx = np.flatnonzero(split.session == sid)
        order = np.argsort(split.t_ns[idx], kind="stable")
        g = g.sort("t_ns")
        if len(g) != len(idx) or not np.array_equal(g["t_ns"].to_numpy(), split.t_ns[idx][order]):
            raise DataError(f"session {sid}: the bound's rows do not match the observer's windows")
        out[idx[order]] = bound.predict(g["f_rms"].to_numpy(), g["n"].to_numpy(), g["v_f"].to_numpy())
    return out


def _upper_bound(config: ObserverConfig, cut: dict, p_test, p_hold, spec_of: dict[str, str],
                 bound_of: Callable[[_Split], np.ndarray] | None = None, margin_c: float | None = None):
    """The conformal upper bound (``training.observer.uncertainty``), calibrated on the held-out specimens
    (each its own quantile, the largest kept; else the test sessions), and its figures: coverage and mean
    width per split and per held-out specimen, mean OOD score per split. (None, {"error": ...}) when there
    are too few labels to calibrate. ``bound_of`` (the thermal bound per window of a split) and the
    bound's ``margin_c`` [C] add the physics model's disagreement to the width (``config.bound_disagreement``)."""
    ood = fit_ood(cut["train"].x, seed=config.seed)
    use_holdout = p_hold is not None
    cal, pred = (cut["holdout"], p_hold) if use_holdout else (cut["test"], p_test)
    if pred is None:
        return None, {"error": "no labelled held-out or test windows to calibrate on"}
    use_d = bound_of is not None and margin_c is not None

    bounds: dict[int, np.ndarray] = {}

    def dis(sp, p):
        if not use_d:
            return None
        if id(sp) not in bounds:
            bounds[id(sp)] = bound_of(sp)
        return disagreement(p, bounds[id(sp)], margin_c)

    held = config.holdout_specimens
    name = (f"held-out specimen{'s' if len(held) > 1 else ''} {', '.join(held)}" if use_holdout
            else "test sessions (known specimens)")
    ok = cal.ok
    spec = np.asarray([spec_of[s] for s in cal.session]) if use_holdout else None  # per calibration window
    groups = spec[ok] if use_holdout else None
    d_cal = dis(cal, pred)
    try:
        ub = calibrate(cal.truth[ok], pred[ok], ood.score(cal.x[ok]), ood, config.upper_alpha, config.ood_gain, name,
                       config.ood_cap, groups=groups, disagreement_c=None if d_cal is None else d_cal[ok])
    except ValueError as exc:
        return None, {"error": str(exc)}
    out = {"calibration": name, "alpha": ub.alpha, "q_c": ub.q_c, "ood_gain": ub.ood_gain, "n_cal": ub.n_cal,
           "ood_d_ref": ood.d_ref, "physics": ub.physics, "splits": {}}

    def figures(sp, p, keep):
        score = ood.score(sp.x[keep])
        d = dis(sp, p)
        d = None if d is None else d[keep]
        fig = {"coverage": coverage(sp.truth[keep], ub.upper(p[keep], score, d)),
               "width_mean_c": float(ub.width(score, d).mean()), "ood_score_mean": float(score.mean()),
               "ood_share_outside": float((score > 1).mean()), "n": int(keep.sum())}
        if d is not None:  # how much of the width the physics model's disagreement gave
            fig["disagreement_mean_c"] = float(d.mean())
            fig["disagreement_share"] = float((d > 0).mean())
        return fig

    for split_name, sp, p in (("test", cut["test"], p_test), ("holdout", cut["holdout"], p_hold)):
        if p is None or sp is None or not sp.ok.any():
            continue
        out["splits"][split_name] = figures(sp, p, sp.ok)
    if use_holdout and len(held) > 1:
        out["holdout_specimens"] = {h: figures(cal, pred, cal.ok & (spec == h)) for h in held
                                    if (cal.ok & (spec == h)).any()}
    return ub, out


def _force_model(ds: Dataset, sessions: list[str]) -> dict | None:
    """The safety filter's force exponents fitted on ``sessions`` (one intercept per specimen); None when
    the sessions do not vary feed, speed and depth enough to fit them (the filter then uses Kienzle's)."""
    f = ds.frame.filter(ds.frame["session_id"].is_in(sessions))
    try:
        return fit_force_model(f["f_rms"], f["v_f"], f["n"], f["a_p"], f["specimen"]).to_dict()
    except ValueError:
        return None


def bound_metrics(bound: ThermalBound, runs) -> dict:
    """MAE of the bound without its margin, and the share of labels at or below the bound."""
    err, below = [], []
    for f, n, v, d, ok in runs:
        ok = np.asarray(ok, bool)
        est = bound.predict(f, n, v)[ok]
        err.append(est - bound.margin_c - d[ok])
        below.append(d[ok] <= est)
    e, b = np.concatenate(err), np.concatenate(below)
    return {"mae": float(np.abs(e).mean()) if e.size else None, "coverage": float(b.mean()) if b.size else None}


def fit_normalisation(ds: Dataset, sessions: list[str], cols: list[str]) -> dict:
    """Mean/std per input column (all rows) and of dT_label (label_ok rows) on ``sessions`` only."""
    f = ds.frame.filter(ds.frame["session_id"].is_in(sessions))
    x = f.select(cols).to_numpy().astype(np.float64)
    if not np.isfinite(x).all():
        bad = [c for c, ok in zip(cols, np.isfinite(x).all(axis=0)) if not ok]
        raise DataError(f"observer inputs contain NaN or infinite values in: {', '.join(bad)}")
    y = f.filter(f["label_ok"]).get_column("dT_label").cast(float).drop_nulls().drop_nans().to_numpy()
    if len(y) < 2:
        raise DataError("the training split has fewer than 2 rows with label_ok")
    std = x.std(axis=0)
    return {"input_columns": cols, "mean": x.mean(axis=0).tolist(),
            "std": np.where(std > 1e-12, std, 1.0).tolist(),
            "target_mean": float(y.mean()), "target_std": float(max(y.std(), 1e-6))}


def _specimen_of(ds: Dataset) -> dict[str, str]:
    """Session id -> specimen id."""
    return dict(zip(ds.frame["session_id"].to_list(), ds.frame["specimen"].to_list()))


def _session_splits(ds: Dataset, config: ObserverConfig) -> dict[str, list[str]]:
    """Sessions per split: the holdout specimens', then train / val / test of the others (by session)."""
    spec_of = _specimen_of(ds)
    held = set(config.holdout_specimens)
    pool = [s for s in ds.sessions if spec_of[s] not in held]
    holdout = [s for s in ds.sessions if spec_of[s] in held]
    train_s, val_s, test_s = split_sessions(pool, config.seed, config.val_fraction, config.test_fraction)
    return {"train": train_s, "val": val_s, "test": test_s, "holdout": holdout}


def _train_epoch(net, opt, split: _Split, order: np.ndarray, batch_size: int) -> float:
    """One pass over ``order`` (label_ok rows of ``split``) in minibatches; returns the mean training MSE."""
    net.train()
    total = 0.0
    dev = _device_of(net)
    for i in range(0, len(order), batch_size):
        j = np.sort(order[i:i + batch_size])
        pred = net(torch.from_numpy(split.x[j]).to(dev))[:, -1]
        loss = torch.mean((pred - torch.from_numpy(split.y[j]).to(dev)) ** 2)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
        opt.step()
        total += float(loss.detach()) * len(j)
    net.eval()
    return total / len(order)


def _fit(net, tr: _Split, va: _Split, config: ObserverConfig,
         progress: Callable[[dict], None] | None) -> tuple[dict, float]:
    """AdamW with early stopping on the validation loss; leaves ``net`` at its best epoch.

    Returns the loss curves and the best validation loss.
    """
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    rng = np.random.default_rng(config.seed)
    train_idx = np.flatnonzero(tr.ok)
    curves = {"epoch": [], "train_loss": [], "val_loss": []}
    best, best_state, stale = float("inf"), copy.deepcopy(net.state_dict()), 0
    for epoch in range(1, config.epochs + 1):
        train_loss = _train_epoch(net, opt, tr, rng.permutation(train_idx), config.batch_size)
        v = _masked_loss(net, va, config.batch_size)
        curves["epoch"].append(epoch)
        curves["train_loss"].append(train_loss)
        curves["val_loss"].append(v)
        if progress is not None:
            progress({"epoch": epoch, "epochs": config.epochs, "train_loss": train_loss, "val_loss": v})
        if v < best - 1e-6 or not np.isfinite(best):
            best, best_state, stale = v, copy.deepcopy(net.state_dict()), 0
        else:
            stale += 1
            if stale >= config.patience:
                break
    net.load_state_dict(best_state)
    return curves, best


def run(config: ObserverConfig, progress: Callable[[dict], None] | None = None) -> dict:
    """Train one observer, write its bundle (and report) to ``config.out``; return metrics.json.

    The work runs with ``config.threads`` PyTorch threads (None: the process's count), deterministic
    algorithms (on the CPU) and ``torch.manual_seed(config.seed)``; the process's thread count, determinism
    mode and random generator are left as they were. The network is fitted on ``config.device`` and
    brought back to the CPU before it is evaluated and written.
    """
    device = device_for_config(config.device)
    check_target(Path(config.out), config.overwrite)
    ds = load_dataset(config.dataset)
    cols = modality_columns(ds.observer_columns, config.modality, ds.manifest.get("observer_modalities"))
    missing = [h for h in config.holdout_specimens if h not in ds.specimens]
    if missing:
        raise UsageError(f"holdout specimen {missing[0]!r} is not in the dataset "
                         f"(specimens: {', '.join(ds.specimens)})")
    with torch_threads(config.threads), seeded_torch(config.seed), deterministic_torch(device == "cpu"):
        splits = _session_splits(ds, config)
        norm = fit_normalisation(ds, splits["train"], cols)
        args = (cols, np.asarray(norm["mean"]), np.asarray(norm["std"]), norm["target_mean"],
                norm["target_std"], config.history)
        cut = {name: _cut(ds, splits[name], *args) for name in ("train", "val", "test")}
        cut["holdout"] = _cut(ds, splits["holdout"], *args) if splits["holdout"] else None
        if not cut["train"].ok.any():
            raise DataError("no label_ok rows in the training sessions")
        cfg = dataclasses.asdict(config)
        net = build_net(cfg, len(cols)).to(device)  # the weights are drawn on the CPU, then moved
        curves, best = _fit(net, cut["train"], cut["val"], config, progress)
        return _write_observer(config, ds, cols, norm, net.to("cpu"), splits, cut, curves, best,
                               device_label(device))



def _predictions(obs: Observer, split: _Split | None):
    """(regression metrics, dT_hat per window) of ``split``'s label_ok rows; (None, None) without any."""
    if split is None or not split.ok.any():
        return None, None
    pred = obs.predict_windows(split.x)
    return regression_metrics(split.truth[split.ok], pred[split.ok]), pred


def _write_observer(config: ObserverConfig, ds: Dataset, cols: list[str], norm: dict, net, splits: dict,
                    cut: dict, curves: dict, best: float, device: str = "cpu") -> dict:
    """Fit the thermal bound, evaluate on test and holdout, write the bundle and report; returns metrics."""
    bound = fit_thermal_bound(_bound_runs(ds, splits["train"]), ds.hop_s)
    full_cfg = {**dataclasses.asdict(config), "kind": "observer", "feature_spec_hash": ds.feature_spec_hash,
                "thermal_bound": bound.to_dict(), "force_model": _force_model(ds, splits["train"]),
                "dataset_manifest_sha256": ds.manifest_sha256, "input_columns": cols, "splits": splits}
    obs = Observer(net, full_cfg, norm)
    m_test, p_test = _predictions(obs, cut["test"])
    m_hold, p_hold = _predictions(obs, cut["holdout"])
    holdout = splits["holdout"]
    bound_of = (lambda sp: _bound_windows(ds, sp, bound)) if config.bound_disagreement else None
    upper, upper_metrics = _upper_bound(config, cut, p_test, p_hold, _specimen_of(ds), bound_of, bound.margin_c)
    if upper is not None:
        full_cfg["upper_bound"] = upper.to_dict()
    metrics = {"test": m_test, "holdout": m_hold, "best_val_loss": best, "upper_bound": upper_metrics,
               "thermal_bound": {"train": {"r2": bound.r2, "mae": bound.mae_c, "margin_c": bound.margin_c},
                                 "holdout": bound_metrics(bound, _bound_runs(ds, holdout)) if holdout else None},
               "epochs_run": len(curves["epoch"]), "curves": curves, "modality": config.modality,
               "device": device}

    def extra(folder: Path):
        if not config.write_report:
            return
        shown = (cut["holdout"], p_hold, "holdout") if p_hold is not None else (cut["test"], p_test, "test")
        if shown[1] is None:
            report.observer_report(folder, metrics, curves, None, None, None, None, None, hop_s=ds.hop_s)
            return
        sp, pred, name = shown
        report.observer_report(folder, metrics, curves, sp.truth, pred, sp.ok, sp.session, name, hop_s=ds.hop_s)

    write_bundle(config.out, config=full_cfg, state=net.state_dict(), normalisation=norm, metrics=metrics,
                 feature_spec=ds.manifest.get("feature_spec"), overwrite=config.overwrite, extra=extra)
    return metrics
