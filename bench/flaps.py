"""Shared by the skull-flap benches: run one learned flap per skull with the suite's own command, reuse
finished ones, and print two conditions side by side over skulls (the unit of replication)."""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from runtime.stats import wilcoxon_p  # noqa: E402

BIN = Path(sys.executable).parent
ROWS = (  # (summary key, label, format, lower is better)
    ("dT_hi_coverage", "dT_hi coverage", "{:.3f}", False),
    ("dT_hi_width_c", "dT_hi mean width [C]", "{:.1f}", True),
    ("observer_mae_c", "observer MAE [C]", "{:.2f}", True),
    ("observer_bias_c", "observer bias [C]", "{:+.2f}", None),
    ("cue_coverage", "safety cue coverage", "{:.3f}", False),
    ("max_dT", "max true dT [C]", "{:.1f}", True),
    ("time_over_dT_s", "time > 30 C [s]", "{:.2f}", True),
    ("time_over_force_s", "time > 27 N [s]", "{:.2f}", True),
    ("feed_holds", "feed holds", "{:.1f}", True),
    ("duration_s", "cut time [s]", "{:.0f}", True),
)


def sh(*args: str) -> None:
    """Run one of the suite's commands; stop on failure with its output."""
    cmd = [str(BIN / args[0]), *args[1:]]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode:
        sys.exit(f"failed ({res.returncode}): {' '.join(cmd)}\n{res.stdout[-2000:]}{res.stderr[-2000:]}")


def learned_flaps(policy: Path, observer: Path, out: Path, specimens: list[str], workers: int,
                  extra: tuple[str, ...] = (), protocol: str = "spiral") -> list[dict]:
    """One flap (or, with ``protocol="line"``, one rib line) of the learned policy behind the filter per
    specimen (``runtime run ... extra``), into ``out``; finished trials there are reused. The summaries,
    in specimen order."""
    def one(spec: str) -> dict:
        done = sorted(out.glob(f"{spec}_{protocol}_learned_r0_s0/summary.json"))
        if not done:
            sh("runtime", "run", "--specimen", spec, "--protocol", protocol, "--trials", "1",
               "--policy", str(policy), "--observer", str(observer), "--out", str(out), *extra)
            done = sorted(out.glob(f"{spec}_{protocol}_learned_r0_s0/summary.json"))
        return json.loads(done[0].read_text())

    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(one, specimens))


def flap_table(a: list[dict], b: list[dict], label_a: str, label_b: str, rows=ROWS) -> list[str]:
    """Markdown rows: per measure the mean (range) over skulls under each condition, b / a as a ratio, on
    how many skulls b is better, and the paired Wilcoxon p (b against a)."""
    lines = [f"| measure (mean over skulls; range) | {label_a} | {label_b} | ratio | better on | Wilcoxon p |",
             "|---|---|---|---|---|---|"]
    for key, label, fmt, lower in rows:
        x = np.array([s.get(key) if s.get(key) is not None else np.nan for s in a], float)
        y = np.array([s.get(key) if s.get(key) is not None else np.nan for s in b], float)

        def cell(v):
            if not np.isfinite(v).any():
                return "-"
            return f"{fmt.format(np.nanmean(v))} ({fmt.format(np.nanmin(v))} to {fmt.format(np.nanmax(v))})"

        ratio = f"{np.nanmean(y) / np.nanmean(x):.3f}x" if np.isfinite(x).any() and np.nanmean(x) else "-"
        if lower is None:
            wins = "-"
        else:
            better = (y < x) if lower else (y > x)
            wins = f"{int(better.sum())}/{len(x)}"
        keep = np.isfinite(x) & np.isfinite(y)
        p = wilcoxon_p(y[keep], x[keep]) if keep.any() else None
        lines.append(f"| {label} | {cell(x)} | {cell(y)} | {ratio} | {wins} | {'-' if p is None else f'{p:.2g}'} |")
    return lines
