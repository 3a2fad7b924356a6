"""``runtime compare``: pair learned and constant trials (specimen, protocol, repeat); paired t-tests."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from .summary import load_summaries  # noqa: F401  (part of this module's interface)

METRICS = ("max_force", "max_dT", "time_over_force_s", "time_over_dT_s", "penalty_activations", "return",
           "duration_s")


def pair_trials(summaries: list[dict]) -> list[tuple[dict, dict]]:
    """(learned, constant) pairs sharing specimen, protocol and repeat, in a stable order."""
    by = {}
    for s in summaries:
        by.setdefault((s["specimen"], s["protocol"], int(s["repeat"])), {})[s["policy"]] = s
    return [(v["learned"], v["constant"]) for k, v in sorted(by.items()) if "learned" in v and "constant" in v]


def paired_stats(pairs: list[tuple[dict, dict]], metrics=METRICS) -> dict:
    """``{metric: {"learned": mean, "constant": mean, "p": p, "n": pairs}}`` (scipy.stats.ttest_rel;
    ``p`` is None with fewer than two pairs or identical differences)."""
    out = {}
    for m in metrics:
        rows = [(a[m], b[m]) for a, b in pairs if a.get(m) is not None and b.get(m) is not None]
        n = len(rows)
        if n == 0:
            out[m] = {"learned": None, "constant": None, "p": None, "n": 0}
            continue
        x, y = np.array(rows, dtype=float).T
        p = None
        if n >= 2 and np.std(x - y) > 0:
            p = float(stats.ttest_rel(x, y).pvalue)
            p = None if math.isnan(p) else p
        out[m] = {"learned": float(x.mean()), "constant": float(y.mean()), "p": p, "n": n}
    return out


def format_table(result: dict) -> str:
    """Plain-text table of :func:`paired_stats`."""
    lines = [f"{'metric':<22}{'learned':>12}{'constant':>12}{'p':>10}{'n':>4}"]
    for m, r in result.items():
        f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
        star = "" if r["p"] is None else "***" if r["p"] < 1e-3 else "**" if r["p"] < 1e-2 else "*" if r["p"] < 0.05 else ""
        lines.append(f"{m:<22}{f(r['learned']):>12}{f(r['constant']):>12}{f(r['p']) + star:>10}{r['n']:>4}")
    return "\n".join(lines)
