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
    largest value, None without one), ``time_over_force_s``, ``time_over_dT_s``,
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
    if valid:
        v = np.array([d.action[0] for d in valid])
        ap = np.array([d.action[2] for d in valid])
        fr = np.array([d.f_rms for d in valid])
        th = np.array([d.dT_hat for d in valid])
        r = reward(v, ap, fr, th, float(reward_cfg.get("w_eff", 1.0)), float(reward_cfg.get("w_safe", 1.0)),
                   f_max, dT_max, float(reward_cfg.get("cutter_radius_mm", CUTTER_RADIUS_MM)))
        out["return"] = float(r.sum())
        out["penalty_activations"] = int(np.count_nonzero(safety_penalty(fr, th, f_max, dT_max) > 0))
    else:
        out["return"], out["penalty_activations"] = 0.0, 0
    out["decision_dt_s"] = decision_dt_s
    return out
