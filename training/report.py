"""Training reports: PNG plots and a short Markdown summary per bundle.

Figures are ``matplotlib.figure.Figure`` objects saved directly (the Agg renderer for PNG), so no
pyplot state and no process-wide backend are touched.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure


def _fmt(m: dict | None) -> str:
    if not m:
        return "n/a"
    return f"R^2 {m['r2']:.3f}, MAE {m['mae']:.3f} C, bias {m['bias']:+.3f} C (n={m['n']})"


def _axes(figsize: tuple[float, float], ncols: int = 1):
    """A new figure of ``figsize`` [inch] and its axes (an array of them when ``ncols`` > 1)."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(1, ncols)


def _save(fig: Figure, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def upper_bound_lines(ub: dict | None) -> list[str]:
    """Markdown lines on the observer's conformal upper bound dT_hi (``metrics.json: upper_bound``)."""
    if not ub or "q_c" not in ub:
        return [f"- upper bound dT_hi: not calibrated ({(ub or {}).get('error', 'no figures')})"]
    q = f"{ub['q_c']:.2f} C"
    form = (f"max(dT_hat + {q} x w(OOD score), thermal bound - its margin + {q})" if ub.get("physics")
            else f"dT_hat + {q} x w(OOD score)")
    out = [f"- upper bound dT_hi = {form}, split-conformal at alpha "
           f"{ub['alpha']:g} on the {ub['calibration']} ({ub['n_cal']} labels)"]
    rows = [(name, sp) for name, sp in ub.get("splits", {}).items()]
    rows += [(f"held-out {spec}", sp) for spec, sp in ub.get("holdout_specimens", {}).items()]
    for name, sp in rows:
        out.append(f"  - {name}: coverage {sp['coverage']:.3f}, mean width {sp['width_mean_c']:.2f} C, mean OOD score "
                   f"{sp['ood_score_mean']:.2f} ({sp['ood_share_outside']:.1%} of windows outside the support)"
                   + (f"; the thermal bound hotter on {sp['disagreement_share']:.1%}, by {sp['disagreement_mean_c']:.2f} C "
                      "on average" if "disagreement_share" in sp else ""))
    return out


def observer_report(folder: Path, metrics: dict, curves: dict, truth, pred, ok, session, split_name, *,
                    hop_s: float) -> None:
    """Write loss_curves.png, tracking.png, scatter.png, residuals.png and report.md into ``folder``.

    ``truth``, ``pred`` [C], ``ok`` and ``session`` are per window of the split named ``split_name``
    (all None: only the loss curves); rows of a session are ``hop_s`` [s] apart.
    """
    fig, ax = _axes((5, 3.2))
    ax.plot(curves["epoch"], curves["train_loss"], label="train")
    ax.plot(curves["epoch"], curves["val_loss"], label="validation")
    ax.set(xlabel="epoch", ylabel="MSE (standardised dT)", yscale="log", title="Observer loss")
    ax.legend()
    _save(fig, folder / "loss_curves.png")
    lines = ["# Observer report", "", f"- modality: {metrics.get('modality')}",
             f"- test: {_fmt(metrics.get('test'))}", f"- holdout specimen: {_fmt(metrics.get('holdout'))}",
             f"- epochs run: {metrics.get('epochs_run')}, best validation loss {metrics.get('best_val_loss'):.4g}",
             *upper_bound_lines(metrics.get("upper_bound")), "", "![loss](loss_curves.png)"]
    if truth is not None:
        ok = np.asarray(ok, bool)
        sessions, counts = np.unique(session[ok], return_counts=True)
        run = sessions[np.argmax(counts)]
        sel = session == run
        fig, ax = _axes((7, 3.2))
        k = np.arange(sel.sum()) * hop_s
        ax.plot(k, np.where(ok[sel], truth[sel], np.nan), label="IR label")
        ax.plot(k, pred[sel], label="observer")
        ax.set(xlabel=f"time in run [s] ({hop_s * 1e3:g} ms rows)", ylabel="dT [C]", title=f"Tracking, {split_name} run {run}")
        ax.legend()
        _save(fig, folder / "tracking.png")
        t, p = truth[ok], pred[ok]
        fig, ax = _axes((4, 4))
        ax.scatter(t, p, s=3, alpha=0.4)
        lim = [min(t.min(), p.min()), max(t.max(), p.max())]
        ax.plot(lim, lim, "k--", lw=1)
        ax.set(xlabel="IR label dT [C]", ylabel="observer dT [C]", title=f"Regression ({split_name})")
        _save(fig, folder / "scatter.png")
        fig, ax = _axes((4.5, 3.2))
        ax.hist(p - t, bins=50)
        ax.set(xlabel="prediction - label [C]", ylabel="rows", title=f"Residuals ({split_name})")
        _save(fig, folder / "residuals.png")
        lines += ["![tracking](tracking.png)", "![scatter](scatter.png)", "![residuals](residuals.png)"]
    (folder / "report.md").write_text("\n".join(lines) + "\n")


def policy_report(folder: Path, metrics: dict, curves: dict, oc: np.ndarray, labels: np.ndarray,
                  q_pi: np.ndarray, q_beta: np.ndarray) -> None:
    """Write iql_losses.png, clusters.png, q_values.png and report.md into ``folder``."""
    fig, axes = _axes((10, 3), 3)
    for ax, key in zip(axes, ("value_loss", "critic_loss", "actor_loss")):
        ax.plot(curves["step"], curves[key])
        ax.set(xlabel="update", title=key.replace("_", " "), yscale="log" if key != "actor_loss" else "linear")
    _save(fig, folder / "iql_losses.png")
    fig, ax = _axes((4.5, 3.6))
    for k in np.unique(labels):
        s = labels == k
        ax.scatter(oc[s, 0], oc[s, 1], s=3, alpha=0.5, label=f"cluster {k}")
    ax.set(xlabel="F_rms [N]", ylabel="S_ent", title="Implicit cutting states")
    ax.legend(markerscale=4)
    _save(fig, folder / "clusters.png")
    fig, ax = _axes((4, 4))
    ax.scatter(q_beta, q_pi, s=3, alpha=0.4)
    lim = [min(q_beta.min(), q_pi.min()), max(q_beta.max(), q_pi.max())]
    ax.plot(lim, lim, "k--", lw=1)
    ax.set(xlabel="min Q(b, a_behaviour)", ylabel="min Q(b, pi(b))", title="Offline policy evaluation")
    _save(fig, folder / "q_values.png")
    f_mean = metrics.get("cluster_mean_f_rms_n") or [None] * len(metrics["depth_per_cluster_mm"])
    depth = ", ".join(f"cluster {k}: {v:.3f} mm" + ("" if f is None else f" (mean F_rms {f:.1f} N)")
                      for k, (v, f) in enumerate(zip(metrics["depth_per_cluster_mm"], f_mean)))
    c = metrics["constant_action"]
    lines = ["# Policy report", "",
             (f"- q_improvement_fraction: {metrics['q_improvement_fraction']:.3f} "
             f"(states where min Q(b, pi(b)) > min Q(b, a_behaviour))"),
             f"- depth per cluster: {depth}",
             f"- constant baseline: v_f {c['v_f']:.3f} mm/s, n {c['n']:.0f} rpm, a_p {c['a_p']:.3f} mm",
             f"- transitions: {metrics['n_transitions']}, updates: {metrics['steps']}", "",
             "![losses](iql_losses.png)", "![clusters](clusters.png)", "![q](q_values.png)"]
    (folder / "report.md").write_text("\n".join(lines) + "\n")


def ablation_table(results: dict[str, dict]):
    """A rich Table of test (and holdout) R^2 / MAE / bias per modality."""
    from rich.table import Table

    table = Table(title="Observer ablation")
    for col in ("modality", "split", "R^2", "MAE [C]", "bias [C]"):
        table.add_column(col)
    for modality, m in results.items():
        for split in ("test", "holdout"):
            if m.get(split):
                s = m[split]
                table.add_row(modality, split, f"{s['r2']:.3f}", f"{s['mae']:.3f}", f"{s['bias']:+.3f}")
    return table
