"""``macro demo``: the whole suite on the twin, end to end, and a report that reads like a results section.

Stages (each skipped when its output is already there, so a second run only rebuilds the report):

1. campaign: the paper's grid (every ``every``-th setting) and random-action runs on the training ribs;
2. ``features build``: one dataset with IR labels;
3. ``train observer`` (the training ribs, ``holdout`` left out) and ``train policy``;
4. trials: learned and constant policy on ribs none of the training data came from, and on a skull; on
   the ribs also the paper's constant (the learned trials' temporal mean action, ``--constant-from``);
5. ``runtime compare`` and the report (Markdown, PNG figures, HTML) in ``<out>/report``.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

from schemas.errors import DataError

PAPER_CONSTANT = "trials_paper_constant"  # constant trials at the learned trials' temporal mean action


@dataclass(frozen=True)
class DemoConfig:
    out: Path = Path("data/demo")
    workers: int = 2
    train_specimens: tuple[str, ...] = ("rib-01", "rib-02", "rib-03")
    holdout: str = "rib-03"
    trial_specimens: tuple[str, ...] = ("rib-04", "rib-05", "rib-06")
    skull: str | None = "skull-a"
    every: int = 3  # every 3rd paper setting: 20 settings per rib, spanning the grid
    random_runs: int = 12
    observer_epochs: int = 15
    policy_steps: int = 6000
    trials: int = 3  # paired repeats per unseen rib: 9 pairs, as the paper
    skull_max_s: float | None = None  # None: cut the whole flap
    skull_trials: int = 1
    seed: int = 0


STAGES: tuple[tuple[str, str], ...] = (
    ("campaign", "campaign on the twin: paper grid and random-action runs"),
    ("features", "features build"),
    ("training", "train observer (held-out {holdout}) and policy"),
    ("trials", "closed-loop trials: learned and constant, unseen ribs and a skull"),
    ("report", "comparison and report"),
)
"""(key, title) of the demo's stages in order; ``run`` announces stage k as ``[k/len(STAGES)] title``."""


def run(cfg: DemoConfig, say: Callable[[str], None] = print) -> Path:
    """Run every stage; return the report's Markdown path."""
    demo = _Demo(cfg, say)
    for k, (key, title) in enumerate(STAGES, 1):
        say(f"[{k}/{len(STAGES)}] {title.format(holdout=cfg.holdout)}")
        t = time.monotonic()
        getattr(demo, key)()
        demo.timings[key] = time.monotonic() - t
    say(f"report: {demo.report_path} (and {demo.report_path.with_suffix('.html')})")
    return demo.report_path


class _Demo:
    """The stages of ``run`` (one method per ``STAGES`` key) over the folders under ``cfg.out``."""

    def __init__(self, cfg: DemoConfig, say: Callable[[str], None]):
        self.cfg, self.say, self.out = cfg, say, Path(cfg.out)
        self.sessions, self.dataset, self.trials_dir = self.out / "sessions", self.out / "dataset", self.out / "trials"
        self.obs, self.pol = self.out / "models" / "observer", self.out / "models" / "policy"
        self.timings: dict[str, float] = {}
        self.report_path: Path | None = None

    def campaign(self) -> None:
        from acq.campaign import CampaignConfig, run_campaign

        cfg = self.cfg
        for grid, extra in (("paper", {"every": cfg.every}), ("random", {"limit": cfg.random_runs})):
            done = run_campaign(CampaignConfig(out=self.sessions / grid, specimens=cfg.train_specimens, grid=grid,
                                               seed=cfg.seed, workers=cfg.workers, **extra),
                                lambda sid, st: self.say(f"    {st:<16} {sid}"))
            bad = [k for k, v in done.items() if not v.startswith("complete")]
            if bad:
                raise DataError(f"campaign sessions failed: {', '.join(bad)}")

    def features(self) -> None:
        from features.build import BuildConfig, build_dataset

        skipped = {}
        for grid in ("paper", "random"):
            rep = build_dataset(BuildConfig(sessions=self.sessions / grid, out=self.dataset, workers=self.cfg.workers))
            skipped |= rep.skipped
        if skipped:
            raise DataError(f"sessions skipped by features build: {skipped}")

    def training(self) -> None:
        from training.observer.train import ObserverConfig
        from training.observer.train import run as train_observer
        from training.policy.train import PolicyConfig
        from training.policy.train import run as train_policy

        cfg = self.cfg
        if not (self.obs / "metrics.json").exists():
            train_observer(ObserverConfig(dataset=str(self.dataset), out=str(self.obs), holdout_specimen=cfg.holdout,
                                          epochs=cfg.observer_epochs, seed=cfg.seed),
                           lambda p: self.say(f"    observer epoch {p.get('epoch')}: "
                                              f"val {p.get('val_loss', float('nan')):.4f}"))
        if not (self.pol / "metrics.json").exists():
            train_policy(PolicyConfig(dataset=str(self.dataset), observer=str(self.obs), out=str(self.pol),
                                      steps=cfg.policy_steps, seed=cfg.seed))

    def trials(self) -> None:
        from runtime.config import TrialConfig
        from runtime.trial import run as run_trials

        cfg = self.cfg
        jobs = [(s, "line", None, cfg.trials) for s in cfg.trial_specimens]
        if cfg.skull:
            jobs.append((cfg.skull, "spiral", cfg.skull_max_s, cfg.skull_trials))
        for specimen, protocol, max_s, repeats in jobs:
            for constant in (False, True):
                if _trials_done(self.trials_dir, specimen, protocol, constant, repeats):
                    continue
                tc = TrialConfig(policy=self.pol, observer=self.obs, out=self.trials_dir, specimen=specimen,
                                 trials=repeats, constant=constant, protocol=protocol, seed=cfg.seed,
                                 max_duration_s=max_s)
                for s in run_trials(tc):
                    self.say(f"    {s['policy']:<8} {specimen:<8} {protocol:<6} completed={s['completed']} "
                             f"{_fmt_outcome(s)}")
        paper = self.out / PAPER_CONSTANT
        for specimen in cfg.trial_specimens:  # the paper's baseline: the learned trials' own mean operating point
            if _trials_done(paper, specimen, "line", True, cfg.trials):
                continue
            tc = TrialConfig(policy=self.pol, observer=self.obs, out=paper, specimen=specimen, trials=cfg.trials,
                             constant=True, constant_from=self.trials_dir, protocol="line", seed=cfg.seed)
            for s in run_trials(tc):
                self.say(f"    constant {specimen:<8} line   (learned trials' mean "
                         f"{_fmt_action(s['constant_action'])}) {_fmt_outcome(s)}")

    def report(self) -> None:
        self.report_path = write_report(self.cfg, self.out, self.timings)


def _fmt_outcome(s: dict) -> str:
    return f"max F {s['max_force']:.1f} N, max dT {_num(s['max_dT'])} C, return {s['return']:.0f}"


def _trials_done(trials: Path, specimen: str, protocol: str, constant: bool, n: int) -> bool:
    if not trials.exists():
        return False
    name = "constant" if constant else "learned"
    found = 0
    for f in trials.glob("*/summary.json"):
        s = json.loads(f.read_text())
        found += s.get("specimen") == specimen and s.get("protocol") == protocol and s.get("policy") == name
    return found >= n


def write_report(cfg: DemoConfig, out: Path, timings: dict[str, float]) -> Path:
    """The Markdown and HTML report with its figures under ``<out>/report``."""
    from runtime.compare import load_summaries, pair_trials
    from runtime.figures import write_figures

    rdir = out / "report"
    figs = rdir / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    for name in ("tracking.png", "scatter.png", "residuals.png", "loss_curves.png"):
        _copy(out / "models" / "observer" / name, figs / f"observer_{name}")
    for name in ("clusters.png", "q_values.png", "iql_losses.png"):
        _copy(out / "models" / "policy" / name, figs / f"policy_{name}")
    summaries = load_summaries(out / "trials")
    write_figures(pair_trials(summaries), figs)
    md = ["# RL-MACRO on the twin: results", "",
          f"Generated by `macro demo` in {sum(timings.values()):.0f} s "
          f"({', '.join(f'{k} {v:.0f} s' for k, v in timings.items())}).", ""]
    md += _data_section(cfg, out)
    md += _observer_section(cfg, json.loads((out / "models" / "observer" / "metrics.json").read_text()))
    md += _policy_section(json.loads((out / "models" / "policy" / "metrics.json").read_text()))
    md += _closed_loop_section(out, summaries, figs)
    md += _skull_section(summaries, figs)
    md += ["", "## Configuration", "", "```json", json.dumps({k: str(v) if isinstance(v, Path) else v
                                                            for k, v in asdict(cfg).items()}, indent=2), "```"]
    path = rdir / "report.md"
    path.write_text("\n".join(md) + "\n")
    path.with_suffix(".html").write_text(_to_html("\n".join(md)))
    return path


def _data_section(cfg: DemoConfig, out: Path) -> list[str]:
    from features.build import load_dataset

    manifest, df = load_dataset(out / "dataset")
    latency = [v.get("latency_s") for v in manifest["inputs"].values() if v.get("latency_s") is not None]
    ok = df["label_ok"].to_numpy()
    return ["## Data", "",
            f"- {df['session_id'].n_unique()} sessions on {', '.join(cfg.train_specimens)}: the paper's grid "
            f"({'all 60 settings' if cfg.every == 1 else f'every {_ordinal(cfg.every)} setting'}) and "
            f"{cfg.random_runs} random-action runs per rib (a new random setting every 0.2-0.8 s).",
            f"- {df.height:,} feature windows (100 ms, 50 ms hop); IR labels on {ok.mean():.1%} of them "
            f"(the rest flagged: occluded, tool not yet clear of the cut, tool out of the bone, jumps).",
            f"- Camera latency left after its configured value, estimated per session against the force: median "
            f"{1e3 * sorted(latency)[len(latency) // 2]:.0f} ms." if latency else "- no latency estimate", ""]


def _observer_section(cfg: DemoConfig, obs_m: dict) -> list[str]:
    md = ["## Temperature observer (paper IV-A)", "",
          "| split | R^2 | MAE [C] | bias [C] |", "|---|---|---|---|"]
    for split in ("test", "holdout"):
        m = obs_m.get(split)
        if m:
            label = split if split == "test" else f"held-out {cfg.holdout}"
            md.append(f"| {label} | {m['r2']:.3f} | {m['mae']:.3f} | {m['bias']:+.3f} |")
    tb = obs_m.get("thermal_bound") or {}
    tb_line = []
    if tb.get("train"):
        ho = tb.get("holdout") or {}
        tb_line = [f"- Thermal bound (the supervisor's second temperature cue, a grey-box heat model): fit MAE "
                   f"{tb['train']['mae']:.2f} C, margin {tb['train']['margin_c']:.2f} C; on held-out {cfg.holdout} "
                   f"MAE {_num(ho.get('mae'))} C, {_num(ho.get('coverage'))} of labels at or below the bound.", ""]
    return md + ["", "Paper: R^2 0.939, MAE 1.717 C offline; 0.927, 2.105 C on unseen ribs.", "", *tb_line,
                 "![tracking](figures/observer_tracking.png)", "![scatter](figures/observer_scatter.png)", ""]


def _policy_section(pol_m: dict) -> list[str]:
    return ["## Policy (paper IV-B)", "",
            f"- States where min Q(b, pi(b)) > min Q(b, a_behaviour): {pol_m['q_improvement_fraction']:.1%} "
            "(paper 60.6%).",
            f"- Constant baseline (temporal mean of the policy's actions): "
            f"{_fmt_action(pol_m.get('constant_action'))}.", "",
            "![clusters](figures/policy_clusters.png)", ""]


def _closed_loop_section(out: Path, summaries: list[dict], figs: Path) -> list[str]:
    from runtime.compare import load_summaries, pair_trials, paired_stats

    md = ["## Closed loop on unseen ribs (paper V-A)", ""]
    rib_pairs = [p for p in pair_trials(summaries) if p[0]["protocol"] == "line"]
    stats = paired_stats(rib_pairs) if rib_pairs else {}
    paper_summaries = load_summaries(out / PAPER_CONSTANT) if (out / PAPER_CONSTANT).is_dir() else []
    paper_pairs = pair_trials([s for s in summaries if s["policy"] == "learned"] + paper_summaries)
    paper_stats = paired_stats(paper_pairs) if paper_pairs else {}
    if stats:
        md += ["Against the bundle's constant (the mean of the policy's actions over its training dataset):", ""]
        md += _stats_table(stats)
    if paper_stats:
        held = sorted({(s["specimen"], _fmt_action(s["constant_action"])) for s in paper_summaries})
        md += ["", "Against the paper's constant, the temporal mean of the learned trials' own actions on each rib "
               "(`runtime run --constant --constant-from`), which keeps the same average operating point: "
               + "; ".join(f"{sp} {a}" for sp, a in held) + ".", ""]
        md += _stats_table(paper_stats)
    return md + [""] + [f"![{p.name}](figures/{p.name})" for p in sorted(figs.glob("traces_*line*.png"))]


def _skull_section(summaries: list[dict], figs: Path) -> list[str]:
    md = ["", "## Skull (paper V-B)", "", "| policy | specimen | completed | dura breach | max F [N] | "
          "max dT [C] | max dT_hat [C] | max bound [C] | cooling dwell [s] | duration [s] | interventions |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in summaries:
        if s["protocol"] == "spiral":
            md.append(f"| {s['policy']} | {s['specimen']} | {s['completed']} | {s['dura_breach']} | "
                      f"{_num(s['max_force'])} | {_num(s['max_dT'])} | {_num(s.get('max_dT_hat'))} | "
                      f"{_num(s.get('max_dT_bound'))} | {s.get('cooling_dwell_s', 0.0):.1f} | "
                      f"{s['duration_s']:.1f} | {len(s.get('interventions', []))} |")
    return md + [""] + [f"![{p.name}](figures/{p.name})" for p in sorted(figs.glob("*spiral*.png"))]


def _stats_table(stats: dict) -> list[str]:
    rows = ["| metric | learned | constant | p (paired t) | pairs |", "|---|---|---|---|---|"]
    return rows + [f"| {k} | {_num(v['learned'])} | {_num(v['constant'])} | {_num(v['p'])} | {v['n']} |"
                   for k, v in stats.items()]


def _ordinal(k: int) -> str:
    return {2: "2nd", 3: "3rd"}.get(k, f"{k}th")


def _num(x) -> str:
    """3 significant digits, or n/a (a p-value needs at least two pairs)."""
    return "n/a" if x is None or x != x else f"{x:.3g}"


def _fmt_action(a) -> str:
    if not a:
        return "n/a"
    if isinstance(a, dict):
        a = (a["v_f"], a["n"], a["a_p"])
    return f"v_f {a[0]:.2f} mm/s, n {a[1]:.0f} rpm, a_p {a[2]:.2f} mm"


def _copy(src: Path, dst: Path) -> None:
    if src.exists():
        shutil.copyfile(src, dst)


def _to_html(md: str) -> str:
    """The report's Markdown (CommonMark with tables, via ``markdown-it-py``) as a standalone page; raw HTML in
    the text is escaped, images scale to the page width."""
    from markdown_it import MarkdownIt

    body = MarkdownIt("commonmark", {"html": False}).enable("table").render(md)
    style = ("body{font-family:sans-serif;max-width:60em;margin:2em auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:.2em .6em}img{max-width:100%}")
    return f"<!doctype html><html><head><meta charset='utf-8'><title>RL-MACRO demo</title><style>{style}</style>" \
           f"</head><body>{body}</body></html>\n"
