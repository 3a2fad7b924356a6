"""Figures of closed-loop trials: traces with thresholds and hard-bone shading, cumulative reward, and
the 3D tool path coloured by depth (colour) and feed (line width).

Drawn with matplotlib's object-oriented API (``matplotlib.figure.Figure`` and ``fig.savefig``): no
pyplot, no backend selection, so importing or calling this module changes no process-wide state.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from schemas import open_session
from schemas.rig import DT_MAX_C, F_MAX_N


def _events(s, kind: str):
    ev = s.events.filter(s.events["kind"] == kind)
    t = (ev["t_ns"].to_numpy() - s.manifest.start_ns) / 1e9
    return t, [json.loads(d) for d in ev["detail"]]


def trial_traces(folder: Path) -> dict:
    """Time series of one trial session: belief, actions, truth layer (hard = cortical) and tool path."""
    s = open_session(folder)
    t0 = s.manifest.start_ns
    tb, bel = _events(s, "belief")
    ta, act = _events(s, "action")
    out = {"t_belief": tb, "f_rms": np.array([b["f_rms"] for b in bel]), "dT_hat": np.array([b["dT_hat"] for b in bel]),
           "t_action": ta, "v_f": np.array([a["v_f"] for a in act]), "n": np.array([a["n"] for a in act]),
           "a_p": np.array([a["a_p"] for a in act])}
    if s.truth is not None:
        out["t_truth"] = (s.truth["t_ns"].to_numpy() - t0) / 1e9
        out["hard"] = (s.truth["layer"].to_numpy() == "cortical") & s.truth["cutting"].to_numpy()
        out["dT_true"] = s.truth["dT"].to_numpy()
    r = s.robot
    out["tcp_mm"] = r.select(["x", "y", "z"]).to_numpy() * 1e3 if {"x", "y", "z"} <= set(r.columns) else None
    return out


def _shade(ax, t, mask):
    if t is None or mask is None or not mask.any():
        return
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="0.85", lw=0)


def plot_pair(learned: Path, constant: Path, out_png: Path, f_max: float = F_MAX_N, dT_max: float = DT_MAX_C,
              reward_fn=None) -> Path:
    """Closed-loop traces of a learned/constant pair (F_rms, dT_hat, v_f, n, a_p) and cumulative reward."""
    fig = Figure(figsize=(9, 11))
    axes = fig.subplots(5, 1, sharex=True)
    for folder, style, name in ((learned, "-", "learned"), (constant, "--", "constant")):
        tr = trial_traces(folder)
        if name == "learned":
            for ax in axes:
                _shade(ax, tr.get("t_truth"), tr.get("hard"))
        axes[0].plot(tr["t_belief"], tr["f_rms"], style, label=name)
        axes[1].plot(tr["t_belief"], tr["dT_hat"], style, label=f"{name} dT_hat")
        if "dT_true" in tr:
            axes[1].plot(tr["t_truth"], tr["dT_true"], style, alpha=0.4, label=f"{name} dT (truth)")
        axes[2].plot(tr["t_action"], tr["v_f"], style, label=name)
        axes[3].plot(tr["t_action"], tr["n"], style, label=name)
        if reward_fn is not None and len(tr["t_belief"]):
            m = min(len(tr["t_belief"]), len(tr["v_f"]) - 1)
            r = reward_fn(tr["v_f"][1:m + 1], tr["a_p"][1:m + 1], tr["f_rms"][:m], tr["dT_hat"][:m])
            axes[4].plot(tr["t_belief"][:m], np.cumsum(r), style, label=name)
    axes[0].axhline(f_max, color="r", lw=0.8)
    axes[1].axhline(dT_max, color="r", lw=0.8)
    for ax, lab in zip(axes, ("F_rms [N]", "dT [C]", "v_f [mm/s]", "n [rpm]", "cumulative reward")):
        ax.set_ylabel(lab)
        ax.legend(fontsize=7, loc="upper left")
    axes[-1].set_xlabel("t [s] (grey: hard cortical bone)")
    fig.tight_layout()
    fig.savefig(out_png, dpi=90)
    return out_png


def plot_path(folder: Path, out_png: Path) -> Path | None:
    """3D tool path of one trial coloured by commanded depth a_p, line width by feed v_f."""
    tr = trial_traces(folder)
    p = tr["tcp_mm"]
    if p is None or len(p) < 2 or len(tr["t_action"]) == 0:
        return None
    s = open_session(folder)
    t = (s.robot["t_ns"].to_numpy() - s.manifest.start_ns) / 1e9
    idx = np.clip(np.searchsorted(tr["t_action"], t, side="right") - 1, 0, len(tr["t_action"]) - 1)
    ap, vf = tr["a_p"][idx], tr["v_f"][idx]
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    fig = Figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    step = max(1, len(p) // 1500)
    norm = Normalize(float(ap.min()), float(ap.max()) + 1e-9)
    cmap = colormaps["viridis"]
    for i in range(0, len(p) - step, step):
        ax.plot(*p[i:i + step + 1].T, color=cmap(norm(ap[i])), lw=0.5 + 0.6 * vf[i])
    sm = ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.6, label="a_p [mm] (line width: v_f)")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    fig.savefig(out_png, dpi=90)
    return out_png


def _reward_fn(folder: Path):
    """Eq. 9 with the reward settings the trial's policy bundle was trained with."""
    from training.policy.reward import reward

    cfg = json.loads((folder / "session.json").read_text())["software"]["config"]
    pc = json.loads((Path(cfg["policy"]) / "config.json").read_text()) if Path(cfg["policy"]).is_dir() else {}
    kw = {k: pc[k] for k in ("w_eff", "w_safe", "f_max_n", "dT_max_c", "cutter_radius_mm") if k in pc}
    return lambda v, a, f, t: reward(v, a, f, t, **kw)


def write_figures(pairs, fig_dir: Path) -> Path:
    """Traces of every learned/constant pair and the learned tool path, as PNGs in ``fig_dir``."""
    fig_dir = Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    for a, b in pairs:
        tag = f"{a['specimen']}_{a['protocol']}_r{a['repeat']}"
        plot_pair(Path(a["_folder"]), Path(b["_folder"]), fig_dir / f"traces_{tag}.png",
                  reward_fn=_reward_fn(Path(a["_folder"])))
        plot_path(Path(a["_folder"]), fig_dir / f"path_{tag}_learned.png")
    return fig_dir
