"""``runtime eval``: the learned policy against constant baselines on a population of twin specimens.

One trial per specimen and policy: the learned policy, then each baseline on the same seed. The unit of
replication is the specimen, so every statistic (:mod:`runtime.stats`) is taken over specimens, one
value per specimen and policy. Baselines:

- ``bundle``: the policy bundle's constant (the mean of its actions over its training dataset);
- ``paper``: the paper's constant (sec. V-A), the temporal mean action of that specimen's learned trial
  (:func:`runtime.baseline.temporal_mean_action`);
- ``unfiltered``: the same learned policy without the safety filter (:mod:`runtime.safety_filter`), to
  measure what the filter costs and buys.

Output folder (``EvalConfig.out``)::

    learned/<session>/      the learned trials (session folders with summary.json)
    bundle/<session>/       the bundle-constant trials (with --baseline bundle or both)
    paper/<session>/        the paper-constant trials (with --baseline paper or both)
    unfiltered/<session>/   the learned policy without the safety filter (with --baseline unfiltered)
    eval.json               config, specimens, per-specimen rows, per-baseline statistics
    eval.md                 the same as tables (:func:`format_markdown`), with the figures
    figures/paired_<baseline>.png, figures/forest.png

A trial whose folder already has a ``summary.json`` from the same configuration is reused; with
``overwrite`` every trial runs again. With ``workers`` > 1, or on Ray (``schemas.executor``), specimens run
in parallel processes (each loads the bundles once); the results do not depend on the number of workers
or the executor.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
from dataclasses import asdict, dataclass
from functools import partial
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from schemas.cli import error_message
from schemas.errors import DataError, SuiteError, UsageError, check_path_component
from schemas.executor import ExecutorConfig, TaskCounts, executor_session, map_tasks
from schemas.manifest import MANIFEST_NAME, write_json_atomic
from training.observer.groove_heat import COOL_TAU_S, GrooveHeatConfig

from .config import TWIN_PROFILES, TrialConfig
from .safety_filter import FilterConfig
from .stats import N_BOOT, paired_summary
from .summary import SUMMARY

FORMAT = "rl-macro-eval/1"
METRICS = {"max_force": ("lower", "N"), "max_dT": ("lower", "C"), "return": ("higher", "reward"),
           "duration_s": ("lower", "s"), "time_over_force_s": ("lower", "s"), "time_over_dT_s": ("lower", "s")}
"""Metric -> (which direction wins, unit). ``max_dT`` is the twin's true temperature rise."""
BASELINES = ("bundle", "paper", "unfiltered")
PROTOCOLS = {"rib": "line", "skull": "spiral"}
_KEPT = ("session", "policy", "specimen", "protocol", "seed", "completed", "end_reason", "session_status", "fault",
         *METRICS, "max_dT_hat", "penalty_activations", "cooling_dwell_s", "dura_breach", "constant_action",
         "constant_source", "max_dT_bound", "transect", "twin_profile", "observer_mae_c",
         "observer_bias_c", "observer_r2", "observer_n", "supervisor_holds", "feed_holds", "filter_ticks",
         "filter_time_s", "filter_share", "filter_mean_dv_f_mm_s", "filter_mean_dn_rpm", "filter_holds",
         "max_dT_hi", "dT_hi_coverage", "cue_coverage", "dT_hi_width_c", "ood_mean", "bound_coverage",
         "max_dT_groove")
_PREFIX = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def population_ids(n: int, kind: str, prefix: str) -> list[str]:
    """``n`` twin specimen ids ``<kind>-<prefix><index>`` (index zero-padded to at least three digits).

    The twin hashes a specimen's parameters from its id, so a new prefix is a population no policy
    was trained on.

    >>> population_ids(3, "rib", "P")
    ['rib-P000', 'rib-P001', 'rib-P002']
    >>> population_ids(1, "skull", "lab7-")
    ['skull-lab7-000']
    """
    if n < 1:
        raise ValueError(f"the population needs at least one specimen, got {n}")
    if kind not in PROTOCOLS:
        raise ValueError(f"kind must be one of {sorted(PROTOCOLS)}, got {kind!r}")
    check_path_component(prefix, "prefix")
    if not _PREFIX.fullmatch(prefix):
        raise UsageError(f"prefix {prefix!r} must start with a letter or digit and hold only letters, digits, "
                         "'_', '.' and '-'")
    width = max(3, len(str(n - 1)))
    return [f"{kind}-{prefix}{i:0{width}d}" for i in range(n)]


@dataclass(frozen=True)
class EvalConfig:
    """One ``runtime eval``. Paths are bundle folders and the output folder; ``max_duration_s`` is the
    time limit per trial [s] (None: the trial's default); ``seed`` is every trial's seed and the
    bootstrap's; ``n_boot`` the bootstrap resamples; ``prefix`` records a derived population."""

    policy: Path
    observer: Path
    out: Path
    specimens: tuple[str, ...]
    kind: str = "rib"
    baselines: tuple[str, ...] = ("paper",)
    workers: int = 1
    seed: int = 0
    twin_profile: str = "realistic"
    max_duration_s: float | None = None
    overwrite: bool = False
    n_boot: int = N_BOOT
    prefix: str | None = None
    safety_filter: bool = True
    groove_heat: bool = True
    groove_cool_tau_s: float = COOL_TAU_S

    def __post_init__(self):
        if self.kind not in PROTOCOLS:
            raise ValueError(f"kind must be one of {sorted(PROTOCOLS)}, got {self.kind!r}")
        if not self.specimens:
            raise ValueError("no specimens to evaluate")
        if len(set(self.specimens)) != len(self.specimens):
            raise ValueError("a specimen is named twice")
        for s in self.specimens:
            check_path_component(s, "specimen")
            if not s.startswith(f"{self.kind}-"):
                raise ValueError(f"specimen {s!r} is not a {self.kind} (ids start with '{self.kind}-'); "
                                 "evaluate one kind at a time")
        if not self.baselines or any(b not in BASELINES for b in self.baselines) or len(set(self.baselines)) != len(
                self.baselines):
            raise ValueError(f"baselines must be distinct values of {BASELINES}, got {self.baselines}")
        if "unfiltered" in self.baselines and not self.safety_filter:
            raise ValueError("the 'unfiltered' baseline compares against the filtered policy: drop --no-filter")
        if self.workers < 1 or self.seed < 0 or self.n_boot < 1:
            raise ValueError("workers and n_boot must be >= 1 and seed >= 0")
        if self.twin_profile not in TWIN_PROFILES:
            raise ValueError(f"twin_profile must be one of {TWIN_PROFILES}, got {self.twin_profile!r}")
        if self.max_duration_s is not None and not self.max_duration_s > 0:
            raise ValueError(f"max_duration_s must be > 0, got {self.max_duration_s}")

    @property
    def protocol(self) -> str:
        return PROTOCOLS[self.kind]

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(policy=str(self.policy), observer=str(self.observer), out=str(self.out),
                 specimens=list(self.specimens), baselines=list(self.baselines), protocol=self.protocol)
        return d

    def identity(self) -> dict:
        """What decides the results (not ``workers`` or ``overwrite``): a resumed run must match it."""
        d = self.to_dict()
        for k in ("workers", "overwrite", "out"):
            d.pop(k)
        d.update(policy=str(Path(self.policy).resolve()), observer=str(Path(self.observer).resolve()))
        return d

    def trial_config(self, specimen: str, policy: str) -> TrialConfig:
        """The ``TrialConfig`` of one trial (``policy``: ``learned`` or a baseline)."""
        filtered = self.safety_filter and policy == "learned"
        return TrialConfig(policy=Path(self.policy), observer=Path(self.observer), out=Path(self.out) / policy,
                           specimen=specimen, trials=1, constant=not _is_learned(policy), protocol=self.protocol,
                           seed=self.seed, max_duration_s=self.max_duration_s, overwrite=self.overwrite,
                           twin_profile=self.twin_profile, filter=FilterConfig(enabled=filtered),
                           groove_heat=GrooveHeatConfig(enabled=self.groove_heat, cool_tau_s=self.groove_cool_tau_s),
                           constant_from=Path(self.out) / "learned" if policy == "paper" else None)

    def session_id(self, specimen: str, policy: str) -> str:
        """The trial's folder name, as ``runtime.trial.prepare_trial`` names it (repeat 0)."""
        return f"{specimen}_{self.protocol}_{'learned' if _is_learned(policy) else 'constant'}_r0_s{self.seed}"


def _is_learned(policy: str) -> bool:
    """The learned policy's trials: ``learned`` (filtered unless --no-filter) and ``unfiltered``."""
    return policy in ("learned", "unfiltered")


# ---------------------------------------------------------------------------------------------- trials


def _same_trial_config(then: dict, now: TrialConfig) -> list[str]:
    """Keys where a recorded trial's config differs from ``now`` (paths compared resolved)."""
    want = json.loads(json.dumps(now.to_dict()))
    diff = []
    for k, v in want.items():
        if k in ("out", "overwrite", "constant_from"):
            continue
        old = then.get(k)
        if k in ("policy", "observer") and old is not None:
            old, v = str(Path(old).resolve()), str(Path(v).resolve())
        if old != v:
            diff.append(k)
    return diff


def reusable_summary(folder: Path, tc: TrialConfig, constant_action=None) -> dict | None:
    """The summary of a finished trial in ``folder`` to reuse, or None when there is none yet.

    Raises
    ------
    UsageError
        When the folder holds an unfinished trial (no ``summary.json``) or one run with another
        configuration or constant action: it is replaced only with ``overwrite``.
    """
    if not (folder / SUMMARY).is_file():
        if folder.exists():
            raise UsageError(f"trial folder {folder} exists without {SUMMARY} (an interrupted trial?): "
                             "use --overwrite to run it again")
        return None
    summary = json.loads((folder / SUMMARY).read_text())
    then = json.loads((folder / MANIFEST_NAME).read_text())["software"]["config"]
    diff = _same_trial_config(then, tc)
    if constant_action is not None and summary.get("constant_action") != dict(zip(("v_f", "n", "a_p"),
                                                                                   constant_action)):
        diff.append("constant_action")
    if diff:
        raise UsageError(f"{folder} was run with another {', '.join(diff)}: use --overwrite to run it again, "
                         "or another --out")
    return summary


def paper_constant(cfg: EvalConfig, specimen: str) -> tuple[tuple[float, float, float], str]:
    """The paper's constant for ``specimen``: its learned trial's temporal mean action (v_f mm/s, n rpm,
    a_p mm), and where it came from."""
    from .baseline import BaselineError, temporal_mean_action

    where, want = Path(cfg.out) / "learned", cfg.session_id(specimen, "learned")
    try:
        action, sessions = temporal_mean_action(where, specimen, cfg.protocol)
    except BaselineError as exc:
        raise DataError(str(exc)) from None
    if sessions != [want]:
        others = ", ".join(s for s in sessions if s != want)
        raise UsageError(f"{where} holds other learned trials of {specimen} ({others}); the paper constant would "
                         "average them: use another --out")
    return action, f"temporal mean of 1 learned trial(s) in {where}: {want}"


def run_one(cfg: EvalConfig, bundles, specimen: str, policy: str, live=None) -> dict:
    """One trial (run, or reused when finished) -> its record: ``specimen``, ``policy``, ``session``,
    ``folder`` and ``reused`` + ``summary`` (the figures :data:`_KEPT`), or ``error`` (one line) when
    the trial could not run (a ``DataError``; usage errors propagate)."""
    from .trial import run_trial

    tc = cfg.trial_config(specimen, policy)
    sid = cfg.session_id(specimen, policy)
    rec = {"specimen": specimen, "policy": policy, "session": sid, "folder": str(Path(tc.out) / sid)}
    try:
        action, source = paper_constant(cfg, specimen) if policy == "paper" else (None, "bundle")
        summary = None if cfg.overwrite else reusable_summary(Path(tc.out) / sid, tc, action)
        reused = summary is not None
        if summary is None:
            Path(tc.out).mkdir(parents=True, exist_ok=True)
            summary = run_trial(tc, bundles, 0, constant=not _is_learned(policy), constant_action=action,
                                constant_source=source, live=live)
    except DataError as exc:
        return {**rec, "error": error_message(exc)}
    return {**rec, "reused": reused, "summary": {k: summary.get(k) for k in _KEPT if k in summary}}


def run_specimen(cfg: EvalConfig, bundles, specimen: str, live=None) -> list[dict]:
    """The learned trial of ``specimen``, then each baseline's (records of :func:`run_one`, in order)."""
    return [run_one(cfg, bundles, specimen, p, live) for p in ("learned", *cfg.baselines)]


_WORKER: dict = {}
"""A worker process's bundles (set by :func:`_init_worker`, only in the pool's or Ray's worker processes)."""


def _init_worker(cfg: EvalConfig) -> None:
    from .trial import load_bundles

    _WORKER["bundles"] = load_bundles(cfg.trial_config(cfg.specimens[0], "learned"))


def _work(cfg: EvalConfig, specimen: str) -> list[dict]:
    return run_specimen(cfg, _WORKER["bundles"], specimen)


def _work_again(cfg: EvalConfig, specimen: str) -> list[dict]:
    """:func:`_work` for a task that may be a retry (either executor): a trial folder without
    ``summary.json`` is the one a failed or killed attempt left (:func:`check_unfinished` refused any
    before the first task), so it is replaced."""
    for policy in ("learned", *cfg.baselines):
        folder = Path(cfg.trial_config(specimen, policy).out) / cfg.session_id(specimen, policy)
        if folder.is_dir() and not (folder / SUMMARY).is_file():
            shutil.rmtree(folder)
    return _work(cfg, specimen)


def run_trials(cfg: EvalConfig, bundles, progress=None, live=None, executor: ExecutorConfig | None = None,
               on_tasks=None) -> list[dict]:
    """Every trial's record, in specimen order whatever the executor; ``progress(record)`` once per
    finished trial (with several workers, as each specimen's trials finish). One specimen's trials are
    one task of ``executor`` (default: ``cfg.workers`` local processes; each worker loads the bundles
    once); ``on_tasks(TaskCounts)`` sees the tasks done, running and failed. ``live`` (a live view) runs
    every trial in this process, whatever the executor."""
    executor = executor or ExecutorConfig(workers=cfg.workers)
    n = len(cfg.specimens)
    if live is not None or (executor.kind == "local" and (executor.workers == 1 or n == 1)):
        out = []
        for i, s in enumerate(cfg.specimens):
            if on_tasks:
                on_tasks(TaskCounts(i, 1, 0, n))
            for rec in run_specimen(cfg, bundles, s, live):
                out.append(rec)
                if progress:
                    progress(rec)
        if on_tasks:
            on_tasks(TaskCounts(n, 0, 0, n))
        return out
    if executor.kind == "ray":
        check_unfinished(cfg)
    done: dict[str, list[dict]] = {}
    task = partial(_work_again, cfg)  # either executor retries a task (--retries)
    with executor_session(executor):
        for specimen, outcome in map_tasks(task, cfg.specimens, executor, faults=(SuiteError,), initializer=_init_worker,
                                           initargs=(cfg,), mp_context=get_context("spawn"), progress=on_tasks):
            if isinstance(outcome, BaseException):
                raise outcome
            done[specimen] = outcome
            for rec in outcome:
                if progress:
                    progress(rec)
    return [rec for s in cfg.specimens for rec in done[s]]


# ----------------------------------------------------------------------------------------- evaluation


def evaluation(cfg: EvalConfig, records: list[dict]) -> dict:
    """``eval.json``'s content from the trial records (see ``docs/interfaces.md``)."""
    rows = []
    for s in cfg.specimens:
        row = {"specimen": s}
        for rec in (r for r in records if r["specimen"] == s):
            row[rec["policy"]] = rec["summary"] if "summary" in rec else {"session": rec["session"],
                                                                          "error": rec["error"]}
        rows.append(row)
    stats = {b: {m: metric_stats(rows, b, m, cfg.n_boot, cfg.seed) for m in METRICS} for b in cfg.baselines}
    failed = [{"policy": r["policy"], "specimen": r["specimen"], "session": r["session"],
               "session_status": r["summary"].get("session_status", "complete"), "fault": r["summary"].get("fault")}
              for r in records if "summary" in r and (r["summary"].get("session_status", "complete") != "complete"
                                                      or r["summary"].get("fault") is not None)]
    errors = [{k: r[k] for k in ("policy", "specimen", "session", "error")} for r in records if "error" in r]
    return {"format": FORMAT, "unit": "specimen", "n": len(cfg.specimens), "kind": cfg.kind,
            "protocol": cfg.protocol, "config": cfg.to_dict(), "specimens": list(cfg.specimens),
            "policies": ["learned", *cfg.baselines],
            "metrics": {m: {"better": b, "unit": u} for m, (b, u) in METRICS.items()},
            "rows": rows, "stats": stats, "observer": observer_in_loop(rows, ["learned", *cfg.baselines]),
            "n_failed": len(failed), "failed": failed, "n_errors": len(errors),
            "errors": errors, "reused": sum(bool(r.get("reused")) for r in records)}


def observer_in_loop(rows: list[dict], policies: list[str]) -> dict:
    """Per policy, the observer's error against the twin's truth in the loop, over specimens: the mean,
    min and max of each trial's ``observer_mae_c``, ``observer_bias_c`` and ``observer_r2`` [C, C, -]."""
    out = {}
    for pol in policies:
        per = {}
        for key in ("observer_mae_c", "observer_bias_c", "observer_r2"):
            v = [r[pol][key] for r in rows if r.get(pol, {}).get(key) is not None]
            per[key] = {"mean": float(np.mean(v)), "min": float(min(v)), "max": float(max(v)), "n": len(v)} if v else None
        out[pol] = per
    return out


def metric_stats(rows: list[dict], baseline: str, metric: str, n_boot: int, seed: int) -> dict:
    """:func:`runtime.stats.paired_summary` of ``metric`` over the specimens with both values, plus the
    ``specimens`` used."""
    used, x, y = [], [], []
    for row in rows:
        a, b = row.get("learned", {}), row.get(baseline, {})
        if a.get(metric) is not None and b.get(metric) is not None:
            used.append(row["specimen"])
            x.append(float(a[metric]))
            y.append(float(b[metric]))
    return {**paired_summary(x, y, METRICS[metric][0] == "lower", n_boot, seed), "specimens": used}


def _no_nan(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _no_nan(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_no_nan(v) for v in obj]
    return obj


def _write_text_atomic(path: Path, text: str) -> Path:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def check_out(cfg: EvalConfig) -> None:
    """Refuse an output folder that holds an evaluation of another configuration (unless ``overwrite``)."""
    p = Path(cfg.out) / "eval.json"
    if cfg.overwrite or not p.is_file():
        return
    try:
        then = json.loads(p.read_text())["config"]
    except (json.JSONDecodeError, KeyError, TypeError):
        raise UsageError(f"{p} exists and is not an evaluation: use another --out, or --overwrite") from None
    then.setdefault("groove_heat", False)  # evaluations from before the groove-heat term ran without it
    old = EvalConfig(**{**{k: v for k, v in then.items() if k != "protocol"},
                        "specimens": tuple(then["specimens"]), "baselines": tuple(then["baselines"])})
    diff = [k for k, v in cfg.identity().items() if old.identity().get(k) != v]
    if diff:
        raise UsageError(f"{Path(cfg.out)} holds an evaluation with another {', '.join(diff)}: use another --out, "
                         "or --overwrite")


def check_unfinished(cfg: EvalConfig) -> None:
    """Refuse, before any trial runs, an output folder holding interrupted trials (a trial folder without
    ``summary.json``): they are replaced only with ``overwrite``, and finding them after an hour of
    trials would waste the hour."""
    if cfg.overwrite:
        return
    bad = [Path(cfg.trial_config(s, p).out) / cfg.session_id(s, p)
           for s in cfg.specimens for p in ("learned", *cfg.baselines)]
    bad = [f for f in bad if f.exists() and not (f / SUMMARY).is_file()]
    if bad:
        more = f" and {len(bad) - 1} more" if len(bad) > 1 else ""
        raise UsageError(f"trial folder {bad[0]}{more} exists without {SUMMARY} (an interrupted trial?): remove "
                         "it, or use --overwrite to run every trial again")


def run(cfg: EvalConfig, progress=None, live=None, executor: ExecutorConfig | None = None, on_tasks=None) -> dict:
    """Run (or resume) the evaluation: every trial, then ``eval.json``, ``eval.md`` and the figures under
    ``cfg.out``. Returns ``eval.json``'s content; trials that failed are in its ``failed`` and ``errors``.
    ``executor`` and ``on_tasks``: :func:`run_trials`."""
    from .trial import load_bundles

    check_out(cfg)
    check_unfinished(cfg)
    bundles = load_bundles(cfg.trial_config(cfg.specimens[0], "learned"))  # refuses bad bundles before any trial
    result = _no_nan(evaluation(cfg, run_trials(cfg, bundles, progress, live, executor, on_tasks)))
    write_outputs(cfg, result)
    return result


def write_outputs(cfg: EvalConfig, result: dict) -> None:
    """``eval.json``, ``figures/*.png`` and ``eval.md``, each written under a temporary name and renamed."""
    from .eval_figures import write_eval_figures

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    json.dumps(result, allow_nan=False)  # raises before anything is written if a NaN slipped through
    write_json_atomic(out / "eval.json", result)
    figs = write_eval_figures(result, out / "figures")
    _write_text_atomic(out / "eval.md", format_markdown(result, [p.relative_to(out).as_posix() for p in figs]))


# ------------------------------------------------------------------------------------------- markdown


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "-"
    return f"{v:.{digits}g}" if abs(v) < 1e-2 and v != 0 else f"{v:.{digits}f}".rstrip("0").rstrip(".") or "0"


def _p(v) -> str:
    return "-" if v is None else f"{v:.2g}"


def stats_table(stats: dict, metrics: dict, baseline: str) -> list[str]:
    """Markdown table of one baseline's statistics (one row per metric)."""
    lines = [f"| metric | learned mean | {baseline} mean | diff [95 % CI] | t p | Wilcoxon p | wins/n | d_z |",
             "|---|---|---|---|---|---|---|---|"]
    for m, st in stats.items():
        ci = st["diff_ci95"]
        diff = _fmt(st["diff_mean"]) + ("" if ci is None else f" [{_fmt(ci[0])}, {_fmt(ci[1])}]")
        lines.append(f"| {m} [{metrics[m]['unit']}] ({metrics[m]['better']} is better) | {_fmt(st['learned_mean'])} | "
                     f"{_fmt(st['baseline_mean'])} | {diff} | {_p(st['t_p'])} | {_p(st['wilcoxon_p'])} | "
                     f"{st['wins']}/{st['n']} | {_fmt(st['d_z'], 2)} |")
    return lines


BASELINE_TEXT = {"bundle": "the policy bundle's constant (its mean action over the training dataset)",
                 "paper": "the paper's constant (each specimen's learned trial's own temporal mean action)",
                 "unfiltered": "the same learned policy without the safety filter"}


SPECIMEN_COLUMNS = (("completed", "completed", None), ("dura_breach", "dura breach", None),
                    ("max_dT", "max true dT [C]", 1), ("time_over_dT_s", "time > 30 C [s]", 2),
                    ("time_over_force_s", "time > 27 N [s]", 2), ("max_force", "max F [N]", 1),
                    ("dT_hi_coverage", "dT_hi coverage", 3), ("bound_coverage", "bound coverage", 3),
                    ("cue_coverage", "cue coverage", 3), ("max_dT_groove", "max groove term [C]", 1),
                    ("observer_mae_c", "observer MAE [C]", 2), ("feed_holds", "feed holds", None),
                    ("filter_time_s", "filtered [s]", 1), ("duration_s", "cut time [s]", 1))
"""(summary key, heading, decimals or None for as-is) of the per-specimen table."""


def specimen_table(result: dict) -> list[str]:
    """One row per specimen and policy: the safety and efficiency figures of its trial (n/a where a trial
    did not run or a figure does not apply)."""
    head = "| specimen | policy | " + " | ".join(h for _, h, _ in SPECIMEN_COLUMNS) + " |"
    out = [head, "|" + "---|" * (len(SPECIMEN_COLUMNS) + 2)]
    for row in result["rows"]:
        for pol in result["policies"]:
            s = row.get(pol) or {}
            cells = []
            for key, _, dec in SPECIMEN_COLUMNS:
                v = s.get(key)
                cells.append("n/a" if v is None else (f"{v:.{dec}f}" if dec is not None else str(v)))
            out.append(f"| {row['specimen']} | {pol} | " + " | ".join(cells) + " |")
    return out


def format_markdown(result: dict, figures: list[str] = ()) -> str:
    """``eval.md``: one table per baseline, the unit of replication, failed trials and the figures
    (``figures``: paths relative to the Markdown file)."""
    cfg = result["config"]
    md = [f"# Population evaluation: {result['n']} {result['kind']}s ({result['protocol']})", "",
          f"Policy `{cfg['policy']}`, observer `{cfg['observer']}`, seed {cfg['seed']}, twin profile "
          f"{cfg['twin_profile']}. Specimens: {', '.join(result['specimens'])}.", "",
          f"The unit of replication is the specimen: each of the {result['n']} specimens contributes one trial per "
          "policy, and every mean, interval and test is taken over specimens (diff = learned - baseline; "
          "95 % CI: percentile bootstrap over specimens; t: paired t-test; Wilcoxon: signed-rank, two-sided; "
          "d_z = mean diff / sd diff).", ""]
    for b, stats in result["stats"].items():
        md += [f"## Against {BASELINE_TEXT[b]}", ""] + stats_table(stats, result["metrics"], b) + [""]
    obs = (result.get("observer") or {}).get("learned") or {}
    if obs.get("observer_mae_c"):
        mae, r2 = obs["observer_mae_c"], obs.get("observer_r2")
        md += [f"Observer in the loop (learned trials, its dT_hat at each decision against the twin's true rise "
               f"while cutting): MAE {mae['mean']:.2f} C (specimens {mae['min']:.2f}-{mae['max']:.2f})"
               + ("" if not r2 else f", R^2 {r2['mean']:.3f} ({r2['min']:.3f}-{r2['max']:.3f})") + ".", ""]
    md += ["## Per specimen", ""] + specimen_table(result) + [""]
    bad = [f"- `{f['session']}` ({f['policy']}): {f['fault'] or f['session_status']}" for f in result["failed"]]
    bad += [f"- `{e['session']}` ({e['policy']}): did not run: {e['error']}" for e in result["errors"]]
    if bad:
        md += [f"{len(bad)} trial(s) did not complete as planned; completed or not, each trial that ran is a row "
               "with its summary's values:", "", *bad, ""]
    md += [f"![{Path(f).stem}]({f})" for f in figures]
    return "\n".join(md) + "\n"


__all__ = ["BASELINES", "EvalConfig", "METRICS", "evaluation", "format_markdown", "population_ids", "run",
           "run_one", "run_specimen", "run_trials", "specimen_table"]
