"""``acq campaign``: many sessions per specimen, as fast as the twin allows, resumable.

Grids: ``paper``, the paper's 60 constant settings (v_f 1..5 mm/s, n 15..30 krpm, a_p 0.5/1.0/1.5 mm);
``random``, runs whose action steps to a new random setting within the paper's ranges after a hold of
0.2 to 0.8 s (2 to 8 decision periods), so that the action that follows a cutting state is often not
the one that produced it. An offline RL policy learns what to do next from exactly those rows: with
long holds, the state (F_rms above all) nearly determines the action in force, and the policy learns
to repeat the action that produced the state instead of correcting it.

Every session is a line of its own across the rib: session i on a specimen cuts transect
``first_transect + i``. A burr serves ``tool_life`` sessions of one specimen and is then replaced: the
first session on a new burr records a ``tool_change`` event, and each session starts with the volume
the burr removed in the sessions before it (``protocol.tool`` in the manifest). The sessions of one burr
run in order in one task; different burrs run in parallel (local processes or Ray, ``schemas.executor``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

from schemas import SessionFormatError, load_manifest, write_json_atomic
from schemas.errors import SuiteError
from schemas.executor import ExecutorConfig, TaskCounts, executor_session, map_tasks
from schemas.rig import paper_grid

from .recorder import RecordConfig, ScheduleStep, UsageError, record, rig_for, validate_config


@dataclass(frozen=True)
class CampaignConfig:
    out: Path
    specimens: tuple[str, ...] = ("rib-01", "rib-02", "rib-03")
    grid: str = "paper"
    seed: int = 0
    workers: int = 1
    duration_s: float | None = None
    limit: int | None = None  # first N settings per specimen (pilot runs)
    every: int = 1  # every k-th setting of the paper grid (a reduced grid that still spans it)
    hold_s: tuple[float, float] = (0.2, 0.8)  # random grid: each setting is held for U(lo, hi) s
    first_transect: int = 0  # session i on a specimen cuts transect first_transect + i
    tool_life: int = 10  # sessions per burr
    twin_profile: str = "realistic"

    def __post_init__(self):
        if self.first_transect < 0 or self.tool_life < 1:
            raise UsageError(f"first_transect must be >= 0 and tool_life >= 1, got {self.first_transect}, "
                             f"{self.tool_life}")
        if len(self.hold_s) != 2 or not 0 < self.hold_s[0] <= self.hold_s[1]:
            raise UsageError(f"hold_s must be (lo, hi) with 0 < lo <= hi, got {self.hold_s}")


def session_id_for(specimen: str, v_f: float, n: float, a_p: float, seed: int) -> str:
    return f"{specimen}_line_vf{v_f:g}_n{n:g}_ap{a_p:g}_s{seed}"


RANDOM_RUNS = 20
"""Runs per specimen of the ``random`` grid unless ``limit`` says otherwise."""


def _random_runs(cfg: CampaignConfig, k: int, spec: str) -> list[RecordConfig]:
    import numpy as np

    from schemas.rig import ACTION_RANGES

    runs = []
    for i in range(cfg.limit or RANDOM_RUNS):
        seed = cfg.seed + 1000 * k + i
        rng = np.random.default_rng([cfg.seed, k, i, 7])

        def draw():
            return tuple(round(float(rng.uniform(*ACTION_RANGES[a])), 3 if a != "n" else -1)
                         for a in ("v_f", "n", "a_p"))

        v, n, a = draw()
        steps, t = [], float(rng.uniform(*cfg.hold_s))
        while t < 30.0:
            steps.append(ScheduleStep(round(t, 3), *draw()))
            t += float(rng.uniform(*cfg.hold_s))
        runs.append(RecordConfig(out=Path(cfg.out), specimen=spec, v_f=v, n=n, a_p=a, seed=seed,
                                 duration_s=cfg.duration_s, schedule=tuple(steps),
                                 session_id=f"{spec}_random_{i:03d}_s{seed}", **_twin_fields(cfg, spec, i)))
    return runs


def _twin_fields(cfg: CampaignConfig, spec: str, i: int) -> dict:
    """Transect, profile and burr of the i-th session on ``spec`` (its starting wear is filled in when the
    burr's earlier sessions are done)."""
    return {"transect": cfg.first_transect + i, "twin_profile": cfg.twin_profile,
            "tool_id": f"burr-{cfg.grid}-{spec}-{i // cfg.tool_life:02d}", "tool_change": i % cfg.tool_life == 0}


def plan(cfg: CampaignConfig) -> list[RecordConfig]:
    if cfg.grid not in ("paper", "random"):
        raise UsageError(f"unknown grid {cfg.grid!r} (available: paper, random)")
    if cfg.grid == "random":
        return [rc for k, spec in enumerate(cfg.specimens) for rc in _random_runs(cfg, k, spec)]
    runs = []
    for k, spec in enumerate(cfg.specimens):
        for i, (v, n, a) in enumerate(paper_grid()[:: max(1, cfg.every)][: cfg.limit]):
            seed = cfg.seed + 1000 * k + i
            runs.append(RecordConfig(out=Path(cfg.out), specimen=spec, v_f=v, n=n, a_p=a, seed=seed,
                                     duration_s=cfg.duration_s, session_id=session_id_for(spec, v, n, a, seed),
                                     **_twin_fields(cfg, spec, i)))
    return runs


def is_done(folder: Path) -> bool:
    try:
        return load_manifest(folder).status == "complete"
    except SessionFormatError:
        return False


def _tool_chains(runs: list[RecordConfig]) -> list[list[RecordConfig]]:
    """The planned sessions grouped by burr, each group in recording order."""
    chains: dict[str, list[RecordConfig]] = {}
    for rc in runs:
        chains.setdefault(rc.tool_id, []).append(rc)
    return list(chains.values())


def _wear_after(folder: Path, start_mm3: float) -> float:
    """The burr's removed volume at the end of a recorded session (its start if the manifest lacks it)."""
    tool = load_manifest(folder).protocol.get("tool") or {}
    return float(tool.get("removed_mm3_at_end", start_mm3))


def _chain(runs: list[RecordConfig]) -> list[tuple[str, str]]:
    """Record one burr's sessions in order, each starting with the wear the ones before it left."""
    out, wear = [], 0.0
    for rc in runs:
        rc = replace(rc, tool_wear_mm3=0.0 if rc.tool_change else wear)
        folder = Path(rc.out) / rc.session_id
        if is_done(folder):
            out.append((rc.session_id, "complete (kept)"))
        else:  # an unfinished leftover from an interrupted campaign is recorded again
            res = record(replace(rc, overwrite=True))
            out.append((rc.session_id, res.manifest.status if res.error is None else f"failed: {res.error}"))
        wear = _wear_after(folder, rc.tool_wear_mm3) if is_done(folder) else wear
    return out


def run_campaign(cfg: CampaignConfig, on_done: Callable[[str, str], None] | None = None,
                 executor: ExecutorConfig | None = None,
                 on_tasks: Callable[[TaskCounts], None] | None = None) -> dict[str, str]:
    """Record every planned session that is not already complete. Returns session id -> status.

    Each burr's chain of sessions is one task of ``executor`` (default: ``cfg.workers`` local processes);
    ``on_tasks`` sees the tasks done, running and failed. A chain that a worker's death or a crash cut short
    runs again: its complete sessions are kept, the unfinished one is recorded again."""
    executor = executor or ExecutorConfig(workers=cfg.workers)
    runs = plan(cfg)
    for rc in runs:  # validate everything before recording anything
        validate_config(rc)
        rig_for(rc)
    results: dict[str, str] = {}
    chains = sorted(_tool_chains(runs), key=len, reverse=True)  # longest first: the workers finish together
    with executor_session(executor):
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
        for _, outcome in map_tasks(_chain, chains, executor, faults=(SuiteError,), progress=on_tasks,
                                    label=lambda c: c[0].tool_id):
            if isinstance(outcome, BaseException):
                raise outcome
            for sid, status in outcome:
                results[sid] = status
                if on_done:
                    on_done(sid, status)
    write_json_atomic(Path(cfg.out) / "campaign.json",
                      {"grid": cfg.grid, "specimens": list(cfg.specimens), "seed": cfg.seed,
                       "twin_profile": cfg.twin_profile, "tool_life": cfg.tool_life,
                       "sessions": {k: results[k] for k in sorted(results)}})
    return results
