"""Trial summary (``summary.json``): safety and efficiency figures of one closed-loop trial."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from schemas.rig import CUTTER_RADIUS_MM, DT_MAX_C, F_MAX_N

from .belief import Decision

SUMMARY = "summary.json"


def load_summaries(root: Path) -> list[dict]:
    """Every ``summary.json`` directly under ``root`` (one per trial folder), sorted by folder name."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root} is not a folder")
    out = []
    for p in sorted(root.glob(f"*/{SUMMARY}")):
        s = json.loads(p.read_text())
        s["_folder"] = str(p.parent)
        out.append(s)
    return out


def reward_settings(reward_cfg: dict) -> dict:
    """The policy bundle's eq. 9 settings as keyword arguments of ``training.policy.reward.reward``:
    ``w_eff``, ``w_safe``, ``f_max_n`` [N], ``dT_max_c`` [C], ``cutter_radius_mm`` [mm] (defaults: 1, 1 and
    ``schemas.rig``'s thresholds and cutter radius)."""
    return {"w_eff": float(reward_cfg.get("w_eff", 1.0)), "w_safe": float(reward_cfg.get("w_safe", 1.0)),
            "f_max_n": float(reward_cfg.get("f_max_n", F_MAX_N)), "dT_max_c": float(reward_cfg.get("dT_max_c", DT_MAX_C)),
            "cutter_radius_mm": float(reward_cfg.get("cutter_radius_mm", CUTTER_RADIUS_MM))}


def trial_metrics(decisions: list[Decision], window_f_rms: np.ndarray, hop_s: float, dT_true: np.ndarray | None,
                  dT_dt_s: float, reward_cfg: dict, decision_dt_s: float) -> dict:
    """Figures of one trial.

    Parameters
    ----------
    decisions : valid and invalid decision ticks, in time order
    window_f_rms : (m,) [N] F_rms of every feature window (``hop_s`` apart)
    dT_true : (k,) [C] temperature rise samples ``dT_dt_s`` apart (twin truth or IR labels), or None
    reward_cfg : the policy bundle's reward settings (``w_eff``, ``w_safe``, ``f_max_n``, ``dT_max_c``,
        ``cutter_radius_mm``)
    decision_dt_s : decision period [s]

    Returns
    -------
    dict with ``max_force``, ``max_dT``, ``max_dT_hat``, ``max_dT_bound`` (the thermal bound's
    largest value, None without one), ``max_dT_groove`` (its groove-heat term's, None without one), ``max_dT_hi`` (the observer's upper bound's, None without one), ``time_over_force_s``, ``time_over_dT_s``,
    ``return`` (sum of eq. 9 rewards over the valid decision ticks), ``penalty_activations``.
    """
    from training.policy.reward import reward, safety_penalty

    f_max, dT_max = float(reward_cfg.get("f_max_n", F_MAX_N)), float(reward_cfg.get("dT_max_c", DT_MAX_C))
    f = np.asarray(window_f_rms, dtype=float)
    valid = [d for d in decisions if d.valid]
    out = {"max_force": float(f.max()) if f.size else 0.0,
           "time_over_force_s": float(np.count_nonzero(f > f_max) * hop_s)}
    if dT_true is not None and len(dT_true):
        d = np.asarray(dT_true, dtype=float)
        d = d[np.isfinite(d)]
        out["max_dT"] = float(d.max()) if d.size else None
        out["time_over_dT_s"] = float(np.count_nonzero(d > dT_max) * dT_dt_s)
    else:
        out["max_dT"], out["time_over_dT_s"] = None, None
    out["max_dT_hat"] = float(max(d.dT_hat for d in valid)) if valid else None
    bounds = [d.dT_bound for d in decisions if d.dT_bound is not None and np.isfinite(d.dT_bound)]
    out["max_dT_bound"] = float(max(bounds)) if bounds else None
    grooves = [d.dT_groove for d in decisions if d.dT_groove is not None and np.isfinite(d.dT_groove)]
    out["max_dT_groove"] = float(max(grooves)) if grooves else None
    his = [d.dT_hi for d in valid if d.dT_hi is not None and np.isfinite(d.dT_hi)]
    out["max_dT_hi"] = float(max(his)) if his else None
    if valid:
        v = np.array([d.action[0] for d in valid])
        ap = np.array([d.action[2] for d in valid])
        fr = np.array([d.f_rms for d in valid])
        th = np.array([d.dT_hat for d in valid])
        r = reward(v, ap, fr, th, **reward_settings(reward_cfg))
        out["return"] = float(r.sum())
        out["penalty_activations"] = int(np.count_nonzero(safety_penalty(fr, th, f_max, dT_max) > 0))
    else:
        out["return"], out["penalty_activations"] = 0.0, 0
    out["decision_dt_s"] = decision_dt_s
    return out


def observer_error(decisions: list[Decision], truth_t_ns: np.ndarray, truth_dT: np.ndarray,
                   min_rise_c: float = 0.5) -> dict:
    """How well the observer knew the temperature in the loop: its estimate dT_hat at each valid decision
    against the true rise at that time (the twin's truth, linearly interpolated), over the decisions where
    the true rise is at least ``min_rise_c`` [C] (the tool in the bone).

    Returns
    -------
    dict
        ``observer_mae_c``, ``observer_bias_c`` (mean of dT_hat - true) [C], ``observer_r2`` (1 - SSE/SST
        over those decisions; None with fewer than two or a constant truth), ``observer_n``.

    Examples
    --------
    >>> d = [Decision(t_ns=t, dT_hat=h, f_rms=1.0, s_ent=0.5, p=(1.0,), action=(3.0, 2e4, 1.0))
    ...      for t, h in ((0, 1.0), (10, 3.0), (20, 4.0))]
    >>> observer_error(d, np.array([0, 10, 20]), np.array([1.0, 2.0, 4.0]))["observer_mae_c"]
    0.3333333333333333
    """
    valid = [d for d in decisions if d.valid]
    t = np.asarray(truth_t_ns, dtype=np.int64)
    none = {"observer_mae_c": None, "observer_bias_c": None, "observer_r2": None, "observer_n": 0,
            **_bound_coverage([], np.zeros(0))}
    if not valid or t.size == 0:
        return none
    t0 = t[0]
    true = np.interp([float(d.t_ns - t0) for d in valid], (t - t0).astype(float), np.asarray(truth_dT, dtype=float))
    est = np.array([d.dT_hat for d in valid], dtype=float)
    keep = np.isfinite(true) & np.isfinite(est) & (true >= min_rise_c)
    if not keep.any():
        return none
    err, true_k = est[keep] - true[keep], true[keep]
    sst = float(np.sum((true_k - true_k.mean()) ** 2))
    r2 = 1.0 - float(np.sum(err ** 2)) / sst if keep.sum() >= 2 and sst > 0 else None
    out = {"observer_mae_c": float(np.mean(np.abs(err))), "observer_bias_c": float(np.mean(err)),
           "observer_r2": r2, "observer_n": int(keep.sum())}
    return {**out, **_bound_coverage([d for d, k in zip(valid, keep) if k], true_k)}


def _bound_coverage(decisions: list[Decision], true: np.ndarray) -> dict:
    """Over the same decisions: how often the truth was at or below dT_hi, the thermal bound and the
    supervisor's cue max(dT_hi, thermal bound), dT_hi's mean width over dT_hat [C] and the mean OOD score."""
    hi = np.array([np.nan if d.dT_hi is None else d.dT_hi for d in decisions], dtype=float)
    bound = np.array([np.nan if d.dT_bound is None else d.dT_bound for d in decisions], dtype=float)
    has_bound = np.isfinite(bound)
    bound_cov = float(np.mean(true[has_bound] <= bound[has_bound])) if has_bound.any() else None
    if not len(hi) or not np.isfinite(hi).any():
        return {"dT_hi_coverage": None, "cue_coverage": None, "dT_hi_width_c": None, "ood_mean": None,
                "bound_coverage": bound_cov}
    cue = np.fmax(hi, bound)
    ok = np.isfinite(hi)
    width = hi[ok] - np.array([d.dT_hat for d in decisions])[ok]
    ood = np.array([np.nan if d.ood is None else d.ood for d in decisions], dtype=float)
    return {"dT_hi_coverage": float(np.mean(true[ok] <= hi[ok])), "cue_coverage": float(np.mean(true[ok] <= cue[ok])),
            "dT_hi_width_c": float(width.mean()), "ood_mean": float(np.nanmean(ood)) if np.isfinite(ood).any() else None,
            "bound_coverage": bound_cov}


def ood_scores(folder: Path, min_force_n: float = 2.0) -> np.ndarray:
    """The observer's OOD score at each decision of a trial while cutting (F_rms above ``min_force_n``),
    from its ``belief`` events; empty when the observer had no OOD model."""
    import polars as pl

    ev = pl.read_parquet(Path(folder) / "events.parquet").filter(pl.col("kind") == "belief")
    out = []
    for d in ev["detail"].to_list():
        x = json.loads(d)
        if x.get("ood") is not None and (x.get("f_rms") or 0.0) > min_force_n:
            out.append(float(x["ood"]))
    return np.asarray(out, dtype=float)


def ood_separation(negative_folders, positive_folders) -> dict:
    """AUROC of the OOD score between the cutting decisions of two sets of trials (e.g. ribs, the
    observer's domain, against skulls), with each set's median score; None where a set has no scores."""
    from training.observer.uncertainty import auroc

    neg = np.concatenate([ood_scores(f) for f in negative_folders] or [np.zeros(0)])
    pos = np.concatenate([ood_scores(f) for f in positive_folders] or [np.zeros(0)])
    return {"auroc": auroc(neg, pos), "median_negative": float(np.median(neg)) if neg.size else None,
            "median_positive": float(np.median(pos)) if pos.size else None, "n_negative": int(neg.size),
            "n_positive": int(pos.size)}
